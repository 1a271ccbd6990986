//! Who collides, and doing what: plays validation scenarios of base seed 0
//! greedily on the checkpoint's own config (as `hsam eval --split
//! validation` does) and, for every episode-ending collision, prints the
//! time, the POIs left, and for each robot involved whether it had a target
//! (an unvisited POI it was driving to) or was idle (no POI left for it
//! under exclusive targets), and its speed. Learned policies' robot–robot
//! collisions cluster late in episodes, when most POIs are taken and some
//! robots have nothing to do; this says whether idle robots are involved.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example collisions -- RUN_DIR [EPISODES]`

use std::error::Error;

use hsam_eval::{Split, scenario_seeds};
use hsam_sim::{Action, Collider, Controller, Env, Event, StepOutcome};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

/// Whether robot `i` had no unvisited target on the last step (`out`).
fn idle(env: &Env, out: &StepOutcome, i: usize) -> bool {
    let just_visited = out.events.iter().any(|e| matches!(e, Event::PoiVisited { robot, .. } if *robot == i));
    !just_visited && env.robots()[i].target.is_none_or(|t| env.pois()[t].visited_by.is_some())
}

/// "with a target" or "idle", and the speed, of robot `i` on the last step.
fn state(env: &Env, out: &StepOutcome, i: usize) -> String {
    let what = if idle(env, out, i) { "idle" } else { "with a target" };
    format!("robot {i} {what} at {:.2} m/s", env.robots()[i].velocity.length())
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, episodes) = common::args("collisions", 200)?;
    let policy = common::load(&dir)?;
    let cfg = policy.meta.sim.clone();
    let (mut robot_kinds, mut human_kinds) = ([0usize; 3], [0usize; 2]);
    for seed in scenario_seeds(Split::Validation, 0, episodes) {
        let mut env = Env::new(cfg.clone(), seed)?;
        let mut ctrl = LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu);
        ctrl.reset(&env, seed).map_err(|e| e.to_string())?;
        let n = env.robots().len();
        let (mut action, mut out) = (Action::zeros(n), StepOutcome::default());
        while !env.is_done() {
            action.clear(n);
            ctrl.act(&env, &mut action).map_err(|e| e.to_string())?;
            env.step_into(&action, &mut out)?;
        }
        let left = env.pois().iter().filter(|p| p.visited_by.is_none()).count();
        for e in &out.events {
            let Event::Collision { robot, with } = e else { continue };
            match with {
                Collider::Robot(j) if robot < j => {
                    robot_kinds[usize::from(idle(&env, &out, *robot)) + usize::from(idle(&env, &out, *j))] += 1;
                    println!("t {:6.2} s, {left} POIs left: {} hit {}", env.time(), state(&env, &out, *robot), state(&env, &out, *j));
                }
                Collider::Human(h) => {
                    human_kinds[usize::from(idle(&env, &out, *robot))] += 1;
                    println!("t {:6.2} s, {left} POIs left: {} hit pedestrian {h}", env.time(), state(&env, &out, *robot));
                }
                _ => {}
            }
        }
    }
    println!(
        "{dir}, {episodes} validation episodes: robot–robot collisions between two robots with targets {}, one idle {}, both idle {}; pedestrian collisions of robots with a target {}, idle {}",
        robot_kinds[0], robot_kinds[1], robot_kinds[2], human_kinds[0], human_kinds[1]
    );
    Ok(())
}
