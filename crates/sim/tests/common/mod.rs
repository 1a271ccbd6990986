//! Shared helpers of the simulator's integration tests.
#![allow(dead_code)]

use hsam_sim::{Action, DVec2, Env, SimConfig};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

#[derive(Deserialize)]
struct File {
    sim: SimConfig,
}

/// The shipped paper configurations.
pub fn shipped() -> Vec<SimConfig> {
    [
        include_str!("../../../../configs/3r5h10p.toml"),
        include_str!("../../../../configs/5r5h10p.toml"),
        include_str!("../../../../configs/5r10h20p.toml"),
    ]
    .iter()
    .map(|t| toml::from_str::<File>(t).expect("shipped config parses").sim)
    .collect()
}

/// The shipped roaming-crowd configurations (beyond the paper).
pub fn roaming() -> Vec<SimConfig> {
    [include_str!("../../../../configs/3r20h10p-roaming.toml"), include_str!("../../../../configs/5r40h20p-roaming.toml")]
        .iter()
        .map(|t| toml::from_str::<File>(t).expect("shipped config parses").sim)
        .collect()
}

/// Random actions: a random unvisited target for robots that need one, a
/// random velocity up to 1.2 · v_pref (so clipping is exercised).
#[derive(Clone)]
pub struct RandomActions {
    pub rng: ChaCha8Rng,
}

impl RandomActions {
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    pub fn act(&mut self, env: &Env, action: &mut Action) {
        let n = env.robots().len();
        action.clear(n);
        for i in env.needs_decision().collect::<Vec<_>>() {
            let legal: Vec<usize> = env.legal_targets(i, action).collect();
            if !legal.is_empty() {
                action.targets[i] = Some(legal[self.rng.random_range(0..legal.len())]);
            }
        }
        let v = env.config().robots.v_pref * 1.2;
        for i in 0..n {
            // Mostly head for the target, sometimes wander.
            let r = &env.robots()[i];
            let target = action.targets[i].or(r.target).map(|t| env.pois()[t].position);
            action.velocities[i] = match target {
                Some(t) if self.rng.random_bool(0.7) => (t - r.position).normalize_or_zero() * v,
                _ => DVec2::new(self.rng.random_range(-v..v), self.rng.random_range(-v..v)),
            };
        }
    }
}
