//! How fast a policy's robots close in on their targets where nobody is
//! near (every pedestrian and other robot farther than `CLEAR` metres), and
//! what velocity the policy asks for there (before the env clips it to
//! v_pref): the learned policies' time efficiency stays below Greedy-ORCA's
//! (0.88–0.97 against 1.00), and this says whether it is lost in free space
//! (a slow or crooked velocity) or around people.
//! Plays validation scenarios of base seed 0 greedily on the checkpoint's
//! own config, and Greedy-ORCA on the same scenarios.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example free_speed -- RUN_DIR [EPISODES]`

use std::error::Error;

use hsam_baselines::{BaselineConfig, Method};
use hsam_eval::{Split, record_episode, scenario_seeds};
use hsam_sim::{Action, Controller, ControllerError, DVec2, Env};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

const CLEAR: f64 = 3.0;

/// Sums over free-space robot-steps of the commanded velocity: its norm,
/// its component towards the target after clipping to v_pref, the angle to
/// the target (unsigned and signed, counter-clockwise +), and how often a
/// component is at its bound (≥ 0.99 v_pref) in world axes and in target axes
/// (along and across the direction to the target: where a target-axes
/// policy's square mean saturates).
#[derive(Default)]
struct Free {
    steps: usize,
    norm: f64,
    progress: f64,
    angle: f64,
    signed_angle: f64,
    saturated: usize,
    saturated_target_axes: usize,
    along: f64,
    across: f64,
}

impl Free {
    fn observe(&mut self, env: &Env, velocities: &[DVec2]) {
        let v_pref = env.config().robots.v_pref;
        for (i, r) in env.robots().iter().enumerate() {
            let Some(t) = r.target.filter(|&t| env.pois()[t].visited_by.is_none()) else { continue };
            let mut near = env
                .humans()
                .iter()
                .map(|h| h.position)
                .chain(env.robots().iter().enumerate().filter(|&(j, _)| j != i).map(|(_, o)| o.position));
            if near.any(|p| (p - r.position).length() < CLEAR) {
                continue;
            }
            let to = (env.pois()[t].position - r.position).normalize_or_zero();
            let v = velocities[i];
            self.steps += 1;
            self.norm += v.length();
            self.progress += v.clamp_length_max(v_pref).dot(to);
            let signed = if v == DVec2::ZERO { 0.0 } else { to.angle_to(v).to_degrees() };
            self.angle += if v == DVec2::ZERO { 180.0 } else { signed.abs() };
            self.signed_angle += signed;
            self.saturated += usize::from(v.x.abs().max(v.y.abs()) >= 0.99 * v_pref);
            let (along, across) = (v.dot(to), to.perp_dot(v));
            self.along += along;
            self.across += across;
            self.saturated_target_axes += usize::from(along.abs().max(across.abs()) >= 0.99 * v_pref);
        }
    }

    fn line(&self, who: &str) -> String {
        let n = self.steps.max(1) as f64;
        format!(
            "{who}: {} free robot-steps; commanded |v| {:.3} m/s, progress after clipping {:.3} m/s, angle to target {:.1} deg (signed, counter-clockwise +: {:+.1}), a component at its bound on {:.1} % (world axes), {:.1} % (target axes); mean commanded velocity in target axes ({:.3}, {:+.3}) m/s (along, across: counter-clockwise +)",
            self.steps,
            self.norm / n,
            self.progress / n,
            self.angle / n,
            self.signed_angle / n,
            100.0 * self.saturated as f64 / n,
            100.0 * self.saturated_target_axes as f64 / n,
            self.along / n,
            self.across / n
        )
    }
}

/// `inner`, its commanded velocities measured.
struct Measured<'a, C> {
    inner: C,
    free: &'a mut Free,
}

impl<C: Controller> Controller for Measured<'_, C> {
    fn reset(&mut self, env: &Env, seed: u64) -> Result<(), ControllerError> {
        self.inner.reset(env, seed)
    }
    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError> {
        self.inner.act(env, action)?;
        self.free.observe(env, &action.velocities);
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, episodes) = common::args("free_speed RUN_DIR [EPISODES]", 50)?;
    let policy = common::load(&dir)?;
    let cfg = policy.meta.sim.clone();
    let (mut learned, mut greedy) = (Free::default(), Free::default());
    for seed in scenario_seeds(Split::Validation, 0, episodes) {
        let inner = LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu);
        record_episode(&cfg, &mut Measured { inner, free: &mut learned }, seed)?;
        let inner = Method::GreedyOrca.build(&BaselineConfig::default());
        record_episode(&cfg, &mut Measured { inner, free: &mut greedy }, seed)?;
    }
    println!("{dir}, {episodes} validation episodes, nobody within {CLEAR} m:");
    println!("  {}", learned.line("policy (deterministic)"));
    println!("  {}", greedy.line("greedy-orca"));
    Ok(())
}
