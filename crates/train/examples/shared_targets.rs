//! How often a trained policy's robots head for the same POI, and whether
//! its robot–robot collisions are between such robots (README, "Exclusive
//! targets"). Plays validation scenarios of base seed 0 greedily on the
//! checkpoint's own config.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example shared_targets -- RUN_DIR [EPISODES]`

use std::error::Error;

use hsam_eval::{Split, TrajectoryFrame, record_episode, scenario_seeds};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

/// Whether robots `i` and `j` head for the same unvisited POI in frame `f`.
fn shared(f: &TrajectoryFrame, i: usize, j: usize) -> bool {
    f.targets[i].is_some_and(|t| !f.visited[t] && f.targets[j] == Some(t))
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, episodes) = common::args("shared_targets RUN_DIR [EPISODES]", 200)?;
    let policy = common::load(&dir)?;
    let cfg = policy.meta.sim.clone();
    let (mut steps, mut shared_steps, mut robot_collisions, mut at_shared_target) = (0usize, 0usize, 0usize, 0usize);
    for seed in scenario_seeds(Split::Validation, 0, episodes) {
        let mut c = LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu);
        let (m, traj) = record_episode(&cfg, &mut c, seed)?;
        let n = cfg.robots.count;
        let pairs = || (0..n).flat_map(move |i| (i + 1..n).map(move |j| (i, j)));
        for f in &traj.frames {
            steps += 1;
            shared_steps += usize::from(pairs().any(|(i, j)| shared(f, i, j)));
        }
        if m.collisions_by_kind.robot > 0 {
            robot_collisions += 1;
            // The closest pair at the end, and whether it shared a target just before.
            let last = &traj.frames[traj.frames.len() - 1];
            let before = &traj.frames[traj.frames.len().saturating_sub(2)];
            let dist = |(i, j): (usize, usize)| (last.robots[i] - last.robots[j]).length();
            if let Some((i, j)) = pairs().min_by(|&a, &b| dist(a).total_cmp(&dist(b))) {
                at_shared_target += usize::from(shared(before, i, j));
            }
        }
    }
    println!(
        "{dir}: {} validation episodes, exclusive_targets = {}: a shared target on {shared_steps} of {steps} steps ({:.1} %); \
         {robot_collisions} episodes ended by a robot-robot collision, {at_shared_target} of them between robots heading for the same POI",
        episodes,
        cfg.decisions.exclusive_targets,
        100.0 * shared_steps as f64 / steps.max(1) as f64
    );
    Ok(())
}
