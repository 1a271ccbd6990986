//! The MR-TASN environment: state, scenario generation, and the step.
//!
//! `Env::step` runs in RVO2's order and documents its stages:
//! 1. apply macro-actions (new targets) and clip local actions to `v_pref`;
//! 2. pedestrian behaviour (goal reached → new goal; periodic random redraw);
//! 3. compute every pedestrian's new velocity by ORCA (from the state at the
//!    start of the step);
//! 4. integrate everyone;
//! 5. detect events with swept checks (collisions, POI visits, discomfort,
//!    all visited, time limit);
//! 6. the per-robot reward as a fold over those events ([`crate::reward`]);
//! 7. decision flags for the next step, history frame.

use std::collections::VecDeque;

use glam::DVec2;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{CollisionRule, CollisionSharing, Crowd, SimConfig};
use crate::controller::Action;
use crate::event::{Collider, Event};
use crate::geom::{dist_sq_point_segment, segment_distance, swept_distance};
use crate::orca::{self, Obstacles, OrcaAgent, OrcaNeighbor, OrcaParams, OrcaScratch};
use crate::reward::{self, CrashCost};

/// RNG stream of scenario generation and pedestrian behaviour (ChaCha
/// streams keep training, test and controller randomness apart).
pub const STREAM_ENV: u64 = 0;

/// Maximum rejection-sampling attempts per entity before giving up.
const MAX_TRIES: usize = 10_000;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Robot {
    pub position: DVec2,
    pub velocity: DVec2,
    /// Current macro-action: index of the target POI.
    pub target: Option<usize>,
    /// Whether the robot must receive a new target this step.
    pub needs_decision: bool,
    /// Distance driven so far (m).
    pub path_length: f64,
    /// Whether a pedestrian was within `decisions.pedestrian_near_target`
    /// of this robot's target after the last step (the trigger is its rising edge).
    pub pedestrian_near_target: bool,
}

impl Robot {
    /// A robot at rest at `p`, without a target, waiting for its first decision.
    pub fn at(p: DVec2) -> Self {
        Self { position: p, velocity: DVec2::ZERO, target: None, needs_decision: true, path_length: 0.0, pedestrian_near_target: false }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Human {
    pub position: DVec2,
    pub velocity: DVec2,
    pub goal: DVec2,
    /// Preferred speed towards the current goal (m/s).
    pub v_pref: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Poi {
    pub position: DVec2,
    /// The robot that visited it, once visited.
    pub visited_by: Option<usize>,
}

/// Positions and velocities of all moving entities at one step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub robot_pos: Vec<DVec2>,
    pub robot_vel: Vec<DVec2>,
    pub human_pos: Vec<DVec2>,
    pub human_vel: Vec<DVec2>,
}

/// Result of one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepOutcome {
    pub events: Vec<Event>,
    /// The paper's reward, one per robot.
    pub rewards: Vec<f64>,
    /// The episode ended by its own dynamics (all visited, or a collision
    /// under `on_collision = "terminate"`): no bootstrapping.
    pub terminated: bool,
    /// The episode was cut by the time limit: bootstrap from the last state.
    pub truncated: bool,
    /// Per robot: a teammate's collision ended the episode under
    /// `collision_sharing = "collider_bootstrap"` and this robot did not
    /// collide, so its return is cut, not ended: learners bootstrap it from
    /// the last state. All false otherwise.
    pub bystanders: Vec<bool>,
    /// Per robot, the minimum surface distance to any pedestrian during the
    /// step (swept); infinite without pedestrians.
    pub min_human_distance: Vec<f64>,
    /// Per robot, the minimum surface distance to any other robot during
    /// the step (swept); infinite for a robot alone.
    pub min_robot_distance: Vec<f64>,
}

/// A hand-made initial state (tests, demonstrations): replaces the random
/// placement; pedestrian behaviour afterwards still draws from the seed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scenario {
    pub robots: Vec<DVec2>,
    /// (position, goal, preferred speed) per pedestrian.
    pub humans: Vec<(DVec2, DVec2, f64)>,
    pub pois: Vec<DVec2>,
}

/// Errors of the simulator: infeasible scenario, invalid action.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("invalid config: {0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("could not place {what} after {tries} tries (seed {seed}): the world is too crowded for this config")]
    Placement { what: String, tries: usize, seed: u64 },
    #[error("invalid action for robot {robot}: {reason}")]
    InvalidAction { robot: usize, reason: String },
    #[error("the episode is over; call reset")]
    Done,
    #[error("saved episode state does not fit the config: {0}")]
    InvalidState(String),
}

/// The plain state of an episode in progress: everything of an [`Env`]
/// but its config and the scratch buffers it rebuilds (rapier's split), so
/// that an episode can be saved (e.g. in a training checkpoint) and
/// continued bit for bit by [`Env::from_state`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvState {
    pub seed: u64,
    /// The ChaCha8 stream position: seed words, stream, word position.
    pub rng_seed: [u8; 32],
    pub rng_stream: u64,
    pub rng_word_pos: u128,
    pub robots: Vec<Robot>,
    pub humans: Vec<Human>,
    pub pois: Vec<Poi>,
    pub robot_starts: Vec<DVec2>,
    pub step: u32,
    pub done: bool,
    /// History frames, oldest first.
    pub history: Vec<Frame>,
}

/// The environment. Deterministic in (config, seed): every random draw comes
/// from one ChaCha8 stream seeded at [`Env::new`] / [`Env::reset`].
#[derive(Clone, Debug)]
pub struct Env {
    cfg: SimConfig,
    seed: u64,
    rng: ChaCha8Rng,
    obstacles: Obstacles,
    robots: Vec<Robot>,
    humans: Vec<Human>,
    pois: Vec<Poi>,
    robot_starts: Vec<DVec2>,
    step: u32,
    done: bool,
    history: VecDeque<Frame>,
    // Scratch buffers, rebuilt every step.
    scratch: OrcaScratch,
    neighbor_idx: Vec<(f64, usize)>,
    neighbors: Vec<OrcaNeighbor>,
    obstacle_idx: Vec<(f64, usize)>,
    obstacle_ids: Vec<usize>,
    new_human_vel: Vec<DVec2>,
    prev_robot_pos: Vec<DVec2>,
    prev_human_pos: Vec<DVec2>,
}

impl Env {
    /// Validates `cfg` and generates the scenario of `seed`.
    pub fn new(cfg: SimConfig, seed: u64) -> Result<Self, SimError> {
        cfg.validate()?;
        let obstacles =
            Obstacles::new(&cfg.world.obstacles.iter().map(|p| p.iter().map(|v| DVec2::new(v[0], v[1])).collect()).collect::<Vec<_>>());
        let mut env = Self {
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            obstacles,
            robots: Vec::new(),
            humans: Vec::new(),
            pois: Vec::new(),
            robot_starts: Vec::new(),
            step: 0,
            done: false,
            history: VecDeque::with_capacity(cfg.observation.history),
            scratch: OrcaScratch::default(),
            neighbor_idx: Vec::new(),
            neighbors: Vec::new(),
            obstacle_idx: Vec::new(),
            obstacle_ids: Vec::new(),
            new_human_vel: Vec::new(),
            prev_robot_pos: Vec::new(),
            prev_human_pos: Vec::new(),
            cfg,
        };
        env.reset(seed)?;
        Ok(env)
    }

    /// An env that starts from `scenario` instead of a random placement; the
    /// entity counts must match the config.
    pub fn from_scenario(cfg: SimConfig, scenario: &Scenario, seed: u64) -> Result<Self, SimError> {
        let mut env = Self::new(cfg, seed)?;
        let c = &env.cfg;
        if scenario.robots.len() != c.robots.count || scenario.humans.len() != c.humans.count || scenario.pois.len() != c.pois.count {
            return Err(SimError::Placement {
                what: format!(
                    "the scenario's {} robots, {} pedestrians and {} POIs (config: {}, {}, {})",
                    scenario.robots.len(),
                    scenario.humans.len(),
                    scenario.pois.len(),
                    c.robots.count,
                    c.humans.count,
                    c.pois.count
                ),
                tries: 0,
                seed,
            });
        }
        env.robot_starts.clone_from(&scenario.robots);
        env.robots = scenario.robots.iter().map(|&p| Robot::at(p)).collect();
        env.humans = scenario.humans.iter().map(|&(p, g, v)| Human { position: p, velocity: DVec2::ZERO, goal: g, v_pref: v }).collect();
        env.pois = scenario.pois.iter().map(|&p| Poi { position: p, visited_by: None }).collect();
        env.history.clear();
        let frame = env.frame();
        env.history.push_back(frame);
        Ok(env)
    }

    /// Starts a new episode: the scenario is a function of (config, seed) only.
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        self.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(STREAM_ENV);
        self.step = 0;
        self.done = false;
        self.place_robots()?;
        self.place_humans()?;
        self.place_pois()?;
        self.history.clear();
        let frame = self.frame();
        self.history.push_back(frame);
        Ok(())
    }

    /// The episode's plain state (see [`EnvState`]).
    pub fn state(&self) -> EnvState {
        EnvState {
            seed: self.seed,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
            robots: self.robots.clone(),
            humans: self.humans.clone(),
            pois: self.pois.clone(),
            robot_starts: self.robot_starts.clone(),
            step: self.step,
            done: self.done,
            history: self.history.iter().cloned().collect(),
        }
    }

    /// An env of `cfg` that continues the episode saved as `state` exactly as
    /// the env that saved it would. Counts that do not match `cfg` are refused.
    pub fn from_state(cfg: SimConfig, state: &EnvState) -> Result<Self, SimError> {
        let mut env = Self::new(cfg, state.seed)?;
        let c = &env.cfg;
        let (r, h, p) = (c.robots.count, c.humans.count, c.pois.count);
        let frames_ok = state
            .history
            .iter()
            .all(|f| f.robot_pos.len() == r && f.robot_vel.len() == r && f.human_pos.len() == h && f.human_vel.len() == h);
        if state.robots.len() != r || state.robot_starts.len() != r || state.humans.len() != h || state.pois.len() != p || !frames_ok {
            return Err(SimError::InvalidState(format!(
                "{} robots, {} pedestrians, {} POIs saved; the config has {r}, {h}, {p}",
                state.robots.len(),
                state.humans.len(),
                state.pois.len()
            )));
        }
        if state.history.is_empty() || state.history.len() > c.observation.history {
            return Err(SimError::InvalidState(format!(
                "{} history frames saved; expected 1 to {}",
                state.history.len(),
                c.observation.history
            )));
        }
        if let Some((i, t)) = state.robots.iter().enumerate().find_map(|(i, rb)| rb.target.filter(|&t| t >= p).map(|t| (i, t))) {
            return Err(SimError::InvalidState(format!("robot {i} targets POI {t} of {p}")));
        }
        env.rng = ChaCha8Rng::from_seed(state.rng_seed);
        env.rng.set_stream(state.rng_stream);
        env.rng.set_word_pos(state.rng_word_pos);
        env.robots.clone_from(&state.robots);
        env.humans.clone_from(&state.humans);
        env.pois.clone_from(&state.pois);
        env.robot_starts.clone_from(&state.robot_starts);
        env.step = state.step;
        env.done = state.done;
        env.history = state.history.iter().cloned().collect();
        Ok(env)
    }

    fn clear_of_obstacles(&self, p: DVec2, clearance: f64) -> bool {
        let v = &self.obstacles.vertices;
        v.iter().all(|a| dist_sq_point_segment(a.point, v[a.next].point, p) > clearance * clearance)
            && !self.cfg.world.obstacles.iter().any(|poly| point_in_polygon(p, poly))
    }

    fn place_robots(&mut self) -> Result<(), SimError> {
        let r = self.cfg.robots.clone();
        let n = r.count;
        let rotation = self.rng.random_range(0.0..std::f64::consts::TAU);
        self.robots.clear();
        self.robot_starts.clear();
        for i in 0..n {
            let angle = rotation + std::f64::consts::TAU * i as f64 / n as f64;
            let base = r.start_ring_radius * DVec2::new(angle.cos(), angle.sin());
            let mut placed = None;
            for _ in 0..MAX_TRIES {
                let p = base + self.noise(r.start_noise);
                let free = self.robot_starts.iter().all(|q| q.distance(p) > 2.0 * r.radius) && self.clear_of_obstacles(p, r.radius);
                if free {
                    placed = Some(p);
                    break;
                }
            }
            let p = placed.ok_or_else(|| self.placement_error(&format!("robot {i}")))?;
            self.robot_starts.push(p);
            self.robots.push(Robot::at(p));
        }
        Ok(())
    }

    fn place_humans(&mut self) -> Result<(), SimError> {
        let h = self.cfg.humans.clone();
        let gap = 2.0 * h.radius + self.cfg.reward.discomfort_dist;
        let robot_gap = h.radius + self.cfg.robots.radius + self.cfg.reward.discomfort_dist;
        self.humans.clear();
        for i in 0..h.count {
            let mut placed = None;
            for _ in 0..MAX_TRIES {
                let (p, g) = match h.crowd {
                    Crowd::Circle => {
                        let angle = self.rng.random_range(0.0..std::f64::consts::TAU);
                        let on_circle = h.circle_radius * DVec2::new(angle.cos(), angle.sin());
                        (on_circle + self.noise(h.start_noise), -on_circle + self.noise(h.start_noise))
                    }
                    Crowd::Roaming => (self.world_point(h.radius), self.world_point(h.radius)),
                };
                let free = self.humans.iter().all(|o| o.position.distance(p) > gap && o.goal.distance(g) > gap)
                    && self.robots.iter().all(|r| r.position.distance(p) > robot_gap)
                    && self.clear_of_obstacles(p, h.radius)
                    && (h.crowd == Crowd::Circle || self.clear_of_obstacles(g, h.radius));
                if free {
                    placed = Some((p, g));
                    break;
                }
            }
            let (p, g) = placed.ok_or_else(|| self.placement_error(&format!("pedestrian {i}")))?;
            let v_pref = self.draw_speed();
            self.humans.push(Human { position: p, velocity: DVec2::ZERO, goal: g, v_pref });
        }
        Ok(())
    }

    fn place_pois(&mut self) -> Result<(), SimError> {
        let p = self.cfg.pois.clone();
        let half = self.cfg.world.size / 2.0;
        let inner = self.cfg.humans.circle_radius + p.circle_margin;
        self.pois.clear();
        for i in 0..p.count {
            let mut placed = None;
            for _ in 0..MAX_TRIES {
                let q = DVec2::new(self.rng.random_range(-half..half), self.rng.random_range(-half..half));
                let free = q.length() > inner
                    && self.pois.iter().all(|o| o.position.distance(q) > p.min_separation)
                    && self.robot_starts.iter().all(|s| s.distance(q) > p.min_separation)
                    && self.clear_of_obstacles(q, p.visit_radius + self.cfg.robots.radius);
                if free {
                    placed = Some(q);
                    break;
                }
            }
            let q = placed.ok_or_else(|| self.placement_error(&format!("POI {i}")))?;
            self.pois.push(Poi { position: q, visited_by: None });
        }
        Ok(())
    }

    fn placement_error(&self, what: &str) -> SimError {
        SimError::Placement { what: what.to_string(), tries: MAX_TRIES, seed: self.seed }
    }

    fn noise(&mut self, amplitude: f64) -> DVec2 {
        if amplitude > 0.0 {
            DVec2::new(self.rng.random_range(-amplitude..amplitude), self.rng.random_range(-amplitude..amplitude))
        } else {
            DVec2::ZERO
        }
    }

    fn draw_speed(&mut self) -> f64 {
        let h = &self.cfg.humans;
        if h.speed_max > h.speed_min { self.rng.random_range(h.speed_min..h.speed_max) } else { h.speed_min }
    }

    /// A pedestrian's next goal: uniform in its disc (`circle`) or in the
    /// world, clear of obstacles (`roaming`).
    fn draw_goal(&mut self) -> DVec2 {
        match self.cfg.humans.crowd {
            Crowd::Circle => {
                let r = self.cfg.humans.circle_radius * self.rng.random::<f64>().sqrt();
                let a = self.rng.random_range(0.0..std::f64::consts::TAU);
                r * DVec2::new(a.cos(), a.sin())
            }
            Crowd::Roaming => {
                let radius = self.cfg.humans.radius;
                let mut q = self.world_point(radius);
                for _ in 1..MAX_TRIES {
                    if self.clear_of_obstacles(q, radius) {
                        break;
                    }
                    q = self.world_point(radius);
                }
                q
            }
        }
    }

    /// A uniform point of the world at least `margin` inside its border.
    fn world_point(&mut self, margin: f64) -> DVec2 {
        let half = self.cfg.world.size / 2.0 - margin;
        DVec2::new(self.rng.random_range(-half..half), self.rng.random_range(-half..half))
    }

    fn frame(&self) -> Frame {
        let mut f = Frame::default();
        self.write_frame(&mut f);
        f
    }

    fn write_frame(&self, f: &mut Frame) {
        f.robot_pos.clear();
        f.robot_pos.extend(self.robots.iter().map(|r| r.position));
        f.robot_vel.clear();
        f.robot_vel.extend(self.robots.iter().map(|r| r.velocity));
        f.human_pos.clear();
        f.human_pos.extend(self.humans.iter().map(|h| h.position));
        f.human_vel.clear();
        f.human_vel.extend(self.humans.iter().map(|h| h.velocity));
    }

    /// Advances one time step. `action` holds one velocity per robot; a target
    /// may be given only to robots that need a decision (`None` leaves such a
    /// robot idle without a task, and it is asked again next step).
    pub fn step(&mut self, action: &Action) -> Result<StepOutcome, SimError> {
        let mut out = StepOutcome::default();
        self.step_into(action, &mut out)?;
        Ok(out)
    }

    /// [`Env::step`] writing into a reused outcome (no allocation per step).
    pub fn step_into(&mut self, action: &Action, out: &mut StepOutcome) -> Result<(), SimError> {
        if self.done {
            return Err(SimError::Done);
        }
        self.validate_action(action)?;
        let dt = self.cfg.time_step;

        // 1. Macro-actions, clipped local actions.
        for (i, robot) in self.robots.iter_mut().enumerate() {
            if let Some(t) = action.targets[i] {
                robot.target = Some(t);
                robot.needs_decision = false;
            }
        }
        let prev_dist: Vec<f64> = (0..self.robots.len()).map(|i| self.target_distance(i)).collect();

        // 2. Pedestrian behaviour.
        self.update_human_goals();

        // 3. New pedestrian velocities by ORCA, all from the same state.
        self.compute_human_velocities();

        // 4. Integrate.
        self.prev_robot_pos.clear();
        self.prev_robot_pos.extend(self.robots.iter().map(|r| r.position));
        self.prev_human_pos.clear();
        self.prev_human_pos.extend(self.humans.iter().map(|h| h.position));
        let v_max = self.cfg.robots.v_pref;
        for (robot, v) in self.robots.iter_mut().zip(&action.velocities) {
            robot.velocity = v.clamp_length_max(v_max);
            robot.position += robot.velocity * dt;
            robot.path_length += robot.velocity.length() * dt;
        }
        for (human, v) in self.humans.iter_mut().zip(&self.new_human_vel) {
            human.velocity = *v;
            human.position += *v * dt;
        }
        self.step += 1;

        // 5. Events.
        out.events.clear();
        self.detect_events(out);

        // 6. Reward.
        let progress: Vec<f64> = (0..self.robots.len()).map(|i| prev_dist[i] - self.target_distance_of(i, self.robots[i].target)).collect();
        let collided = out.events.iter().any(|e| matches!(e, Event::Collision { .. }));
        let ends_by_collision = collided && self.cfg.on_collision == CollisionRule::Terminate;
        let crash = if !ends_by_collision {
            CrashCost::None
        } else {
            let p = || reward::team_collision_penalty(&self.cfg.reward, self.step, self.cfg.max_steps(), dt);
            match self.cfg.reward.collision_sharing {
                CollisionSharing::Team => CrashCost::Team(p()),
                CollisionSharing::Collider => CrashCost::None,
                CollisionSharing::ColliderBootstrap => CrashCost::Colliders(p()),
            }
        };
        reward::per_robot_into(
            &self.cfg.reward,
            self.robots.len(),
            &out.events,
            &out.min_human_distance,
            &out.min_robot_distance,
            &progress,
            self.time(),
            crash,
            &mut out.rewards,
        );

        // 7. Episode end, decisions, history.
        let all_visited = out.events.iter().any(|e| matches!(e, Event::AllVisited));
        out.terminated = all_visited || ends_by_collision;
        out.bystanders.clear();
        out.bystanders.resize(self.robots.len(), false);
        if matches!(crash, CrashCost::Colliders(_)) && !all_visited {
            for (i, b) in out.bystanders.iter_mut().enumerate() {
                *b = !out.events.iter().any(|e| matches!(e, Event::Collision { robot, .. } if *robot == i));
            }
        }
        out.truncated = !out.terminated && self.step >= self.cfg.max_steps();
        self.done = out.terminated || out.truncated;
        let any_left = self.pois.iter().any(|p| p.visited_by.is_none());
        let dc = &self.cfg.decisions;
        let every = dc.interval.map(|iv| ((iv / dt).round() as u32).max(1));
        for i in 0..self.robots.len() {
            let free = !self.is_unvisited(self.robots[i].target);
            let robot = &mut self.robots[i];
            // Reallocation: a pedestrian newly near the current target, or the interval.
            let near = match (robot.target, dc.pedestrian_near_target) {
                (Some(t), Some(d)) if !free => self.humans.iter().any(|h| h.position.distance(self.pois[t].position) <= d),
                _ => false,
            };
            let pedestrian_arrived = near && !robot.pedestrian_near_target;
            robot.pedestrian_near_target = near;
            let interval_due = !free && every.is_some_and(|k| self.step.is_multiple_of(k));
            robot.needs_decision = !self.done && any_left && (free || pedestrian_arrived || interval_due);
            if free && !any_left {
                robot.target = None;
            }
        }
        let mut frame = if self.history.len() >= self.cfg.observation.history {
            self.history.pop_front().unwrap_or_default()
        } else {
            Frame::default()
        };
        self.write_frame(&mut frame);
        self.history.push_back(frame);
        Ok(())
    }

    fn validate_action(&self, action: &Action) -> Result<(), SimError> {
        let n = self.robots.len();
        let bad = |robot: usize, reason: String| Err(SimError::InvalidAction { robot, reason });
        if action.velocities.len() != n || action.targets.len() != n {
            return bad(0, format!("expected {n} velocities and targets, got {} and {}", action.velocities.len(), action.targets.len()));
        }
        for (i, robot) in self.robots.iter().enumerate() {
            let v = action.velocities[i];
            if !v.is_finite() {
                return bad(i, format!("velocity {v} is not finite"));
            }
            match action.targets[i] {
                Some(t) if !robot.needs_decision => return bad(i, format!("target {t} given but the robot needs no decision")),
                Some(t) if t >= self.pois.len() => return bad(i, format!("target {t} out of range (0..{})", self.pois.len())),
                Some(t) if self.pois[t].visited_by.is_some() => return bad(i, format!("target {t} is already visited")),
                // Robots deciding on the same step choose in index order.
                Some(t) if self.claimed(i, t, &action.targets, i) => {
                    return bad(i, format!("target {t} is another robot's target (sim.decisions.exclusive_targets)"));
                }
                _ => {}
            }
        }
        Ok(())
    }

    fn target_distance_of(&self, i: usize, target: Option<usize>) -> f64 {
        target.map_or(0.0, |t| self.robots[i].position.distance(self.pois[t].position))
    }

    fn target_distance(&self, i: usize) -> f64 {
        self.target_distance_of(i, self.robots[i].target)
    }

    fn update_human_goals(&mut self) {
        let tol = self.cfg.humans.goal_tolerance;
        for i in 0..self.humans.len() {
            if self.humans[i].position.distance(self.humans[i].goal) < tol {
                self.humans[i].goal = self.draw_goal();
                self.humans[i].v_pref = self.draw_speed();
            }
        }
        // Periodic redraw, counted in whole steps so that float accumulation
        // cannot shift a redraw by one step.
        let every = (self.cfg.humans.goal_change_interval / self.cfg.time_step).round().max(1.0) as u32;
        if self.step > 0 && self.step.is_multiple_of(every) {
            let p = self.cfg.humans.goal_change_prob;
            for i in 0..self.humans.len() {
                if self.rng.random_bool(p) {
                    self.humans[i].goal = self.draw_goal();
                    self.humans[i].v_pref = self.draw_speed();
                }
            }
        }
    }

    fn compute_human_velocities(&mut self) {
        let h = &self.cfg.humans;
        let params =
            OrcaParams { time_step: self.cfg.time_step, time_horizon: h.orca.time_horizon, time_horizon_obst: h.orca.time_horizon_obst };
        let orca_radius = h.radius + h.orca.safety_space;
        let robot_radius = self.cfg.robots.radius + h.orca.safety_space;
        let n_h = self.humans.len();
        let max_neighbors = h.orca.max_neighbors.unwrap_or(usize::MAX);
        self.new_human_vel.clear();
        for i in 0..n_h {
            let me = &self.humans[i];
            let others = self.humans.iter().enumerate().filter(|&(j, _)| j != i).map(|(j, o)| (j, o.position));
            let robots = self.robots.iter().enumerate().filter(|_| h.robots_visible).map(|(j, r)| (n_h + j, r.position));
            orca::select_neighbors(me.position, others.chain(robots), h.orca.neighbor_dist, max_neighbors, &mut self.neighbor_idx);
            self.neighbors.clear();
            for &(_, j) in &self.neighbor_idx {
                let (position, velocity, radius) = if j < n_h {
                    (self.humans[j].position, self.humans[j].velocity, orca_radius)
                } else {
                    let r = &self.robots[j - n_h];
                    (r.position, r.velocity, robot_radius)
                };
                self.neighbors.push(OrcaNeighbor { position, velocity, radius, responsibility: 0.5 });
            }
            self.obstacle_ids.clear();
            if !self.obstacles.is_empty() {
                let range = h.orca.time_horizon_obst * me.v_pref + orca_radius;
                self.obstacles.neighbors_into(me.position, range, &mut self.obstacle_idx);
                self.obstacle_ids.extend(self.obstacle_idx.iter().map(|x| x.1));
            }
            let agent = OrcaAgent {
                position: me.position,
                velocity: me.velocity,
                radius: orca_radius,
                max_speed: me.v_pref,
                pref_velocity: (me.goal - me.position).clamp_length_max(me.v_pref),
            };
            let v = orca::compute_new_velocity(&agent, &self.neighbors, &self.obstacles, &self.obstacle_ids, &params, &mut self.scratch);
            self.new_human_vel.push(v);
        }
    }

    fn detect_events(&mut self, out: &mut StepOutcome) {
        let rr = self.cfg.robots.radius;
        let hr = self.cfg.humans.radius;
        let n = self.robots.len();
        out.min_human_distance.clear();
        out.min_human_distance.resize(n, f64::INFINITY);
        out.min_robot_distance.clear();
        out.min_robot_distance.resize(n, f64::INFINITY);
        for i in 0..n {
            let (a0, a1) = (self.prev_robot_pos[i], self.robots[i].position);
            let mut collided = None;
            let mut nearest = (f64::INFINITY, 0);
            for (j, h) in self.humans.iter().enumerate() {
                let d = swept_distance(a0, a1, self.prev_human_pos[j], h.position) - rr - hr;
                if d < nearest.0 {
                    nearest = (d, j);
                }
            }
            out.min_human_distance[i] = nearest.0;
            if nearest.0 < 0.0 {
                collided = Some(Collider::Human(nearest.1));
            }
            let mut first_robot = None;
            for j in (0..n).filter(|&j| j != i) {
                let d = swept_distance(a0, a1, self.prev_robot_pos[j], self.robots[j].position) - 2.0 * rr;
                out.min_robot_distance[i] = out.min_robot_distance[i].min(d);
                if d < 0.0 && first_robot.is_none() {
                    first_robot = Some(Collider::Robot(j));
                }
            }
            if collided.is_none() {
                collided = first_robot;
            }
            if collided.is_none() {
                let v = &self.obstacles.vertices;
                if v.iter().any(|o| segment_distance(a0, a1, o.point, v[o.next].point) < rr) {
                    collided = Some(Collider::Obstacle);
                }
            }
            if let Some(with) = collided {
                out.events.push(Event::Collision { robot: i, with });
            } else if nearest.0 <= self.cfg.reward.discomfort_dist {
                out.events.push(Event::Discomfort { robot: i, human: nearest.1, distance: nearest.0 });
            }
        }
        // POI visits: a robot visits its own target when its path passes
        // within the visit radius; the lowest-index robot wins a tie.
        let vr = self.cfg.pois.visit_radius;
        for i in 0..n {
            if let Some(t) = self.robots[i].target {
                let poi = &self.pois[t];
                if poi.visited_by.is_none()
                    && dist_sq_point_segment(self.prev_robot_pos[i], self.robots[i].position, poi.position) < vr * vr
                {
                    self.pois[t].visited_by = Some(i);
                    out.events.push(Event::PoiVisited { robot: i, poi: t });
                }
            }
        }
        if self.pois.iter().all(|p| p.visited_by.is_some()) {
            out.events.push(Event::AllVisited);
        } else if self.step >= self.cfg.max_steps() {
            out.events.push(Event::TimeLimit);
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn robots(&self) -> &[Robot] {
        &self.robots
    }
    pub fn humans(&self) -> &[Human] {
        &self.humans
    }
    pub fn pois(&self) -> &[Poi] {
        &self.pois
    }
    pub fn obstacles(&self) -> &Obstacles {
        &self.obstacles
    }
    /// Where each robot started this episode.
    pub fn robot_starts(&self) -> &[DVec2] {
        &self.robot_starts
    }
    /// Steps taken in this episode.
    pub fn step_count(&self) -> u32 {
        self.step
    }
    /// Elapsed episode time (s).
    pub fn time(&self) -> f64 {
        self.step as f64 * self.cfg.time_step
    }
    pub fn is_done(&self) -> bool {
        self.done
    }
    /// Robots that need a macro-action (a new target) this step.
    pub fn needs_decision(&self) -> impl Iterator<Item = usize> + '_ {
        self.robots.iter().enumerate().filter(|(_, r)| r.needs_decision).map(|(i, _)| i)
    }
    /// The last `observation.history` frames, oldest first (fewer at the
    /// start of an episode).
    pub fn history(&self) -> &VecDeque<Frame> {
        &self.history
    }
    /// Whether `target` is a POI that no robot has visited yet (`None` or an
    /// index out of range: no).
    pub fn is_unvisited(&self, target: Option<usize>) -> bool {
        target.is_some_and(|t| self.pois.get(t).is_some_and(|p| p.visited_by.is_none()))
    }
    pub fn unvisited(&self) -> impl Iterator<Item = usize> + '_ {
        self.pois.iter().enumerate().filter(|(_, p)| p.visited_by.is_none()).map(|(i, _)| i)
    }
    /// Whether robot `robot` may take POI `poi` as its target this step: the
    /// POI exists and is unvisited, and under `decisions.exclusive_targets`
    /// no other robot has it, counting the targets already set in `action`
    /// (robots that decided earlier on this step).
    pub fn may_target(&self, robot: usize, poi: usize, action: &Action) -> bool {
        self.pois.get(poi).is_some_and(|p| p.visited_by.is_none()) && !self.claimed(robot, poi, &action.targets, self.robots.len())
    }

    /// Whether `poi` is another robot's target under exclusive targets: a new
    /// target in `decided` of a robot before `upto`, else a current one.
    fn claimed(&self, robot: usize, poi: usize, decided: &[Option<usize>], upto: usize) -> bool {
        self.cfg.decisions.exclusive_targets
            && (0..self.robots.len())
                .any(|j| j != robot && decided.get(j).copied().flatten().filter(|_| j < upto).or(self.robots[j].target) == Some(poi))
    }
    /// The POIs robot `robot` may take as its target this step (see [`Env::may_target`]).
    pub fn legal_targets<'a>(&'a self, robot: usize, action: &'a Action) -> impl Iterator<Item = usize> + 'a {
        (0..self.pois.len()).filter(move |&k| self.may_target(robot, k, action))
    }
}

fn point_in_polygon(p: DVec2, poly: &[[f64; 2]]) -> bool {
    if poly.len() < 3 {
        return false;
    }
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p.y) != (b[1] > p.y) && p.x < (b[0] - a[0]) * (p.y - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
        j = i;
    }
    inside
}
