//! Robots that leave the world: plays validation scenarios of base seed 0
//! greedily on the checkpoint's own config (as `hsam eval --split
//! validation` does) and counts, per episode, the robots that drove more
//! than [`MARGIN`] outside the square world (the sim has no walls; every POI
//! lies inside it, robots overshoot the ones at the edge a little), how far
//! out they went, and how much of their driving time with an unvisited
//! target they moved away from it (velocity against the direction to the
//! target). Prints each episode with an excursion and a summary, timeouts
//! apart: a policy whose timeouts are robots driving off the map away from
//! their last POI shows it here.
//!
//! A third argument `stochastic` samples the actions as in training (each
//! episode's own seeded stream) instead of the greedy play, and a fourth, a
//! start ring radius (m), starts the robots there (e.g. a run's
//! `[train] start_ring_radius`), so the training episodes' conditions can
//! be told apart from evaluation's.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example excursions -- RUN_DIR [EPISODES [deterministic|stochastic [RING]]]`

use std::error::Error;

use hsam_eval::{MetricsFold, Outcome, Split, scenario_seeds};
use hsam_sim::{Action, Controller, Env, StepOutcome};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

/// Distance (m) outside the world from which a robot counts as having left it.
const MARGIN: f64 = 1.0;

/// One robot along one episode.
#[derive(Clone, Copy, Default)]
struct Track {
    /// Largest distance (m) outside the world's square.
    out: f64,
    /// Steps with an unvisited target, and of those, steps moving away from it.
    with_target: usize,
    away: usize,
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, episodes) = common::args("excursions RUN_DIR [EPISODES [deterministic|stochastic [RING]]]", 200)?;
    let mode = match std::env::args().nth(3).as_deref() {
        None | Some("deterministic") => ActionMode::Deterministic,
        Some("stochastic") => ActionMode::Stochastic,
        Some(other) => return Err(format!("expected deterministic or stochastic, got {other:?}").into()),
    };
    let policy = common::load(&dir)?;
    let mut cfg = policy.meta.sim.clone();
    if let Some(ring) = std::env::args().nth(4) {
        cfg.robots.start_ring_radius = ring.parse()?;
        cfg.validate()?;
    }
    let half = cfg.world.size / 2.0;
    let (mut timeouts, mut timeouts_out, mut episodes_out) = (0usize, 0usize, 0usize);
    let (mut with_target, mut away) = (0usize, 0usize);
    for (index, seed) in scenario_seeds(Split::Validation, 0, episodes).into_iter().enumerate() {
        let mut env = Env::new(cfg.clone(), seed)?;
        let mut ctrl = LearnedController::new(&policy.net, mode, Device::Cpu);
        ctrl.reset(&env, seed).map_err(|e| e.to_string())?;
        let n = env.robots().len();
        let (mut action, mut out) = (Action::zeros(n), StepOutcome::default());
        let mut tracks = vec![Track::default(); n];
        let mut fold = MetricsFold::new(&env);
        while !env.is_done() {
            action.clear(n);
            ctrl.act(&env, &mut action).map_err(|e| e.to_string())?;
            env.step_into(&action, &mut out)?;
            fold.observe(&env, &out);
            for (t, r) in tracks.iter_mut().zip(env.robots()) {
                t.out = t.out.max(r.position.x.abs().max(r.position.y.abs()) - half);
                if env.is_unvisited(r.target) {
                    let goal = r.target.and_then(|k| env.pois().get(k)).map(|p| p.position).unwrap_or(r.position);
                    t.with_target += 1;
                    t.away += usize::from(r.velocity.dot(goal - r.position) < 0.0);
                }
            }
        }
        let timeout = fold.finish(&env, seed).outcome == Outcome::Timeout;
        let left: Vec<usize> = tracks.iter().enumerate().filter(|(_, t)| t.out > MARGIN).map(|(i, _)| i).collect();
        timeouts += usize::from(timeout);
        episodes_out += usize::from(!left.is_empty());
        timeouts_out += usize::from(timeout && !left.is_empty());
        with_target += tracks.iter().map(|t| t.with_target).sum::<usize>();
        away += tracks.iter().map(|t| t.away).sum::<usize>();
        if !left.is_empty() {
            let what: Vec<String> = left
                .iter()
                .map(|&i| {
                    format!(
                        "robot {i} {:.1} m out, away from its target {:.0} % of {} steps",
                        tracks[i].out,
                        pct(tracks[i].away, tracks[i].with_target),
                        tracks[i].with_target
                    )
                })
                .collect();
            println!("episode {index}{}: {}", if timeout { " (timeout)" } else { "" }, what.join("; "));
        }
    }
    println!(
        "{episodes} episodes: a robot left the world in {episodes_out}; timeouts {timeouts}, of which with a robot outside {timeouts_out}; robots moved away from their unvisited target on {:.1} % of {with_target} robot-steps",
        pct(away, with_target)
    );
    Ok(())
}

fn pct(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { 100.0 * a as f64 / b as f64 }
}
