//! Scripted encounters: one robot driving to its target meets one
//! pedestrian, every other entity parked far away, and the robot is driven
//! in closed loop by the policy (deterministic) and by Greedy-ORCA. The
//! learned policies' pedestrian collisions are the robot's doing (the
//! `collisions` example: it closes the gap at ~0.6 m/s where Greedy-ORCA's
//! pedestrians walk into a robot that yields); this says in which
//! geometries the local head fails to yield.
//!
//! Robot 0 starts at A = (−20, 10) at v_pref towards its target at
//! B = (−5, 10) and would pass M = (−15, 10) after 5 s. Pedestrian 0 walks
//! through M from a direction `angle` (0° = head-on, 90° = from the robot's
//! left, 180° = from behind) at `speed`, timed to be at M `offset` seconds
//! after the robot would be; a standing pedestrian at M is the first case.
//! Pedestrians do not see robots (the paper's configs). Each case runs until
//! robot 0 reaches B, a collision, or 25 s. Goal redraws are off
//! (`goal_change_prob = 0`) so every case is the same for both drivers.
//!
//! `scripts/with-libtorch cargo run --release -p hsam-train --example encounters -- RUN_DIR`

use std::error::Error;

use hsam_baselines::{BaselineConfig, Method};
use hsam_sim::{Action, Collider, Controller, DVec2, Env, EnvState, Event, SimConfig, StepOutcome};
use hsam_train::{ActionMode, LearnedController};
use tch::Device;

mod common;

const START: DVec2 = DVec2::new(-20.0, 10.0);
const TARGET: DVec2 = DVec2::new(-5.0, 10.0);
const MEET: DVec2 = DVec2::new(-15.0, 10.0);
/// When the robot would pass `MEET` at v_pref (s).
const MEET_TIME: f64 = 5.0;
const LIMIT: f64 = 25.0;

struct Case {
    angle: f64,
    speed: f64,
    offset: f64,
}

impl Case {
    fn name(&self) -> String {
        if self.speed == 0.0 {
            "standing at M".to_string()
        } else {
            format!("{:4.0} deg {:.1} m/s {:+.0} s", self.angle, self.speed, self.offset)
        }
    }

    /// The pedestrian's start and goal.
    fn pedestrian(&self) -> (DVec2, DVec2) {
        if self.speed == 0.0 {
            // A goal at the pedestrian's own position would be redrawn at once.
            return (MEET, MEET + DVec2::new(0.0, 1.0));
        }
        // The direction from M towards where the pedestrian comes from.
        let from = DVec2::from_angle(self.angle.to_radians());
        (MEET + from * self.speed * (MEET_TIME + self.offset), MEET - from * 30.0)
    }
}

fn cases() -> Vec<Case> {
    let mut all = vec![Case { angle: 0.0, speed: 0.0, offset: 0.0 }];
    for angle in [0.0, 45.0, 90.0, 135.0, 180.0, -45.0, -90.0, -135.0] {
        for speed in [0.5, 1.0, 1.5] {
            for offset in [-1.0, 0.0, 1.0] {
                all.push(Case { angle, speed, offset });
            }
        }
    }
    all
}

/// The state of `case`: robot 0 at `START` heading for POI 0 at `TARGET`,
/// pedestrian 0 as the case says, the other robots and pedestrians parked in
/// other corners, the other POIs along the left edge; `history` frames of
/// constant-velocity motion before it.
fn state(env: &Env, case: &Case, history: usize) -> EnvState {
    let mut s = env.state();
    let dt = env.config().time_step;
    let v_pref = env.config().robots.v_pref;
    // Robot i > 0 starts at (x_i, -5) and drives down to its POI i at (x_i, -24).
    let parked = |i: usize| 22.0 - 6.0 * (i - 1) as f64;
    let n = s.robots.len();
    for (k, p) in s.pois.iter_mut().enumerate() {
        p.visited_by = None;
        p.position = match k {
            0 => TARGET,
            k if k < n => DVec2::new(parked(k), -24.0),
            _ => DVec2::new(-24.0, -22.0 + 2.0 * k as f64),
        };
    }
    for (i, r) in s.robots.iter_mut().enumerate() {
        r.target = Some(i);
        r.needs_decision = false;
        r.pedestrian_near_target = false;
        (r.position, r.velocity) = match i {
            0 => (START, DVec2::new(v_pref, 0.0)),
            _ => (DVec2::new(parked(i), -5.0), DVec2::ZERO),
        };
    }
    let (start, goal) = case.pedestrian();
    for (j, h) in s.humans.iter_mut().enumerate() {
        if j == 0 {
            h.position = start;
            h.goal = goal;
            h.v_pref = case.speed;
            h.velocity = (goal - start).normalize_or_zero() * case.speed;
        } else {
            h.position = DVec2::new(22.0 - 4.0 * ((j - 1) % 2) as f64, 22.0 - 4.0 * ((j - 1) / 2) as f64);
            h.goal = h.position + DVec2::new(1.0, 0.0);
            h.v_pref = 0.0;
            h.velocity = DVec2::ZERO;
        }
    }
    s.step = 40;
    s.done = false;
    s.history = (0..history)
        .rev()
        .map(|back| {
            let t = back as f64 * dt;
            let mut f = hsam_sim::Frame::default();
            f.robot_pos.extend(s.robots.iter().map(|r| r.position - r.velocity * t));
            f.robot_vel.extend(s.robots.iter().map(|r| r.velocity));
            f.human_pos.extend(s.humans.iter().map(|h| h.position - h.velocity * t));
            f.human_vel.extend(s.humans.iter().map(|h| h.velocity));
            f
        })
        .collect();
    s
}

struct Outcome {
    collided: bool,
    /// Smallest surface distance between robot 0 and pedestrian 0 (m).
    min_gap: f64,
    /// When robot 0 reached its target (s).
    reached: Option<f64>,
}

fn play(cfg: &SimConfig, s: &EnvState, ctrl: &mut dyn Controller) -> Result<Outcome, Box<dyn Error>> {
    let mut env = Env::from_state(cfg.clone(), s)?;
    ctrl.reset(&env, s.seed).map_err(|e| e.to_string())?;
    let contact = cfg.robots.radius + cfg.humans.radius;
    let n = env.robots().len();
    let (mut action, mut out) = (Action::zeros(n), StepOutcome::default());
    let mut o = Outcome { collided: false, min_gap: f64::INFINITY, reached: None };
    let steps = (LIMIT / cfg.time_step).round() as u32;
    for k in 1..=steps {
        action.clear(n);
        ctrl.act(&env, &mut action).map_err(|e| e.to_string())?;
        env.step_into(&action, &mut out)?;
        o.min_gap = o.min_gap.min(env.robots()[0].position.distance(env.humans()[0].position) - contact);
        o.collided |= out.events.iter().any(|e| matches!(e, Event::Collision { robot: 0, with: Collider::Human(0) }));
        if out.events.iter().any(|e| matches!(e, Event::PoiVisited { robot: 0, .. })) {
            o.reached = Some(f64::from(k) * cfg.time_step);
        }
        if o.collided || o.reached.is_some() || env.is_done() {
            break;
        }
    }
    Ok(o)
}

fn main() -> Result<(), Box<dyn Error>> {
    let (dir, _) = common::args("encounters RUN_DIR", 0)?;
    let policy = common::load(&dir)?;
    let mut cfg = policy.meta.sim.clone();
    cfg.humans.goal_change_prob = 0.0;
    let env = Env::new(cfg.clone(), 1)?;
    let mut learned = LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu);
    let mut orca = Method::GreedyOrca.build(&BaselineConfig::default());
    let (mut hits, mut gaps, mut times) = ([0usize; 2], [0.0f64; 2], [vec![], vec![]]);
    let all = cases();
    println!("{:<22} {:>24} {:>24}", "case", "policy: gap / reached", "Greedy-ORCA: gap / reached");
    for case in &all {
        let s = state(&env, case, cfg.observation.history);
        let outcomes = [play(&cfg, &s, &mut learned)?, play(&cfg, &s, &mut orca)?];
        let cell = |o: &Outcome| match (o.collided, o.reached) {
            (true, _) => format!("COLLISION ({:.2})", o.min_gap),
            (false, Some(t)) => format!("{:.2} m / {t:.1} s", o.min_gap),
            (false, None) => format!("{:.2} m / not in {LIMIT} s", o.min_gap),
        };
        println!("{:<22} {:>24} {:>24}", case.name(), cell(&outcomes[0]), cell(&outcomes[1]));
        for (w, o) in outcomes.iter().enumerate() {
            hits[w] += usize::from(o.collided);
            gaps[w] += o.min_gap.max(0.0);
            times[w].extend(o.reached);
        }
    }
    for (w, who) in ["policy", "Greedy-ORCA"].iter().enumerate() {
        let mean_time = times[w].iter().sum::<f64>() / times[w].len().max(1) as f64;
        println!(
            "{who}: {} of {} cases collide; mean smallest gap {:.2} m; reached the target in {} cases, mean {mean_time:.1} s ({:.1} s at v_pref)",
            hits[w],
            all.len(),
            gaps[w] / all.len() as f64,
            times[w].len(),
            START.distance(TARGET) / cfg.robots.v_pref
        );
    }
    Ok(())
}
