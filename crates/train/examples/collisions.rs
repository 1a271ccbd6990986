//! Who collides, and doing what: plays validation scenarios of base seed 0
//! greedily on the checkpoint's own config (as `hsam eval --split
//! validation` does) and, for every episode-ending collision, prints the
//! time, the POIs left, and for each robot involved whether it had a target
//! (an unvisited POI it was driving to) or was idle (no POI left for it
//! under exclusive targets), and its speed. Learned policies' robot–robot
//! collisions cluster late in episodes, when most POIs are taken and some
//! robots have nothing to do; this says whether idle robots are involved.
//!
//! For a pedestrian collision it also says who closed the gap on the
//! colliding step: the robot's and the pedestrian's speed along the line
//! between them (pedestrians do not see robots, so some collisions cannot
//! be avoided by slowing down). With a classical method as the third
//! argument, that method plays the run's config instead of the policy.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example collisions -- RUN_DIR [EPISODES] [METHOD]`

use std::error::Error;

use hsam_baselines::{BaselineConfig, Method};
use hsam_eval::{Split, scenario_seeds};
use hsam_sim::{Action, Collider, Controller, Env, Event, StepOutcome};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

/// Whether robot `i` had no unvisited target on the last step (`out`).
fn idle(env: &Env, out: &StepOutcome, i: usize) -> bool {
    let just_visited = out.events.iter().any(|e| matches!(e, Event::PoiVisited { robot, .. } if *robot == i));
    !just_visited && !env.is_unvisited(env.robots()[i].target)
}

/// "with a target" or "idle", and the speed, of robot `i` on the last step.
fn state(env: &Env, out: &StepOutcome, i: usize) -> String {
    let what = if idle(env, out, i) { "idle" } else { "with a target" };
    format!("robot {i} {what} at {:.2} m/s", env.robots()[i].velocity.length())
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, episodes) = common::args("collisions RUN_DIR [EPISODES [METHOD]]", 200)?;
    let method = std::env::args().nth(3).map(|m| m.parse::<Method>()).transpose()?;
    let policy = common::load(&dir)?;
    let cfg = policy.meta.sim.clone();
    let (mut robot_kinds, mut human_kinds) = ([0usize; 3], [0usize; 2]);
    let mut closing = Closing::default();
    for seed in scenario_seeds(Split::Validation, 0, episodes) {
        let mut env = Env::new(cfg.clone(), seed)?;
        let mut ctrl: Box<dyn Controller> = match method {
            Some(m) => Box::new(m.build(&BaselineConfig::default())),
            None => Box::new(LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu)),
        };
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
                    let (r, p) = closing.add(&env, *robot, *h);
                    println!(
                        "t {:6.2} s, {left} POIs left: {} hit pedestrian {h}; closing speeds robot {r:.2}, pedestrian {p:.2} m/s",
                        env.time(),
                        state(&env, &out, *robot)
                    );
                }
                _ => {}
            }
        }
    }
    println!(
        "{dir}, {episodes} validation episodes: robot–robot collisions between two robots with targets {}, one idle {}, both idle {}; pedestrian collisions of robots with a target {}, idle {}",
        robot_kinds[0], robot_kinds[1], robot_kinds[2], human_kinds[0], human_kinds[1]
    );
    closing.report();
    Ok(())
}

/// Closing speeds on the colliding steps of pedestrian collisions.
#[derive(Default)]
struct Closing {
    /// (robot's, pedestrian's) speed towards the other (m/s).
    speeds: Vec<(f64, f64)>,
    /// Collision times (s).
    times: Vec<f64>,
}

impl Closing {
    /// Records robot `i` hitting pedestrian `h` on the last step; returns the two closing speeds.
    fn add(&mut self, env: &Env, i: usize, h: usize) -> (f64, f64) {
        let (r, p) = (&env.robots()[i], &env.humans()[h]);
        let towards = (p.position - r.position).normalize_or_zero();
        let speeds = (r.velocity.dot(towards), -p.velocity.dot(towards));
        self.speeds.push(speeds);
        self.times.push(env.time());
        speeds
    }

    fn report(&self) {
        let n = self.speeds.len();
        if n == 0 {
            return;
        }
        let mean = |f: fn(&(f64, f64)) -> f64| self.speeds.iter().map(f).sum::<f64>() / n as f64;
        let robot_faster = self.speeds.iter().filter(|(r, p)| r > p).count();
        let robot_still = self.speeds.iter().filter(|(r, _)| *r <= 0.1).count();
        let early = self.times.iter().filter(|&&t| t <= 10.0).count();
        println!(
            "pedestrian collisions {n}: mean closing speed robot {:.2}, pedestrian {:.2} m/s; the robot closed faster in {robot_faster}, \
             closed at <= 0.1 m/s in {robot_still}; {early} in the first 10 s",
            mean(|s| s.0),
            mean(|s| s.1)
        );
    }
}
