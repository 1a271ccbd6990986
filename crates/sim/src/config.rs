//! Typed simulator configuration: every constant is a named field with a doc
//! line; defaults are the reference values of DESIGN.md §2–3.
//!
//! The configuration is plain data (`serde`), parsed once by the caller (the
//! CLI reads the TOML file) and checked by [`SimConfig::validate`], which names
//! the offending field.

use serde::{Deserialize, Serialize};

/// A whole scenario family: world, robots, pedestrians, POIs, reward,
/// observation layout and episode rules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Short name used in reports (e.g. "3r5h10p").
    pub name: String,
    /// Simulation time step (s).
    #[serde(default = "d_time_step")]
    pub time_step: f64,
    /// Episode time limit (s); reaching it with POIs left truncates the episode.
    pub time_limit: f64,
    #[serde(default)]
    pub world: WorldConfig,
    pub robots: RobotConfig,
    pub humans: HumanConfig,
    pub pois: PoiConfig,
    #[serde(default)]
    pub reward: RewardConfig,
    #[serde(default)]
    pub observation: ObservationConfig,
    /// What a collision does to the episode.
    #[serde(default)]
    pub on_collision: CollisionRule,
    /// Extra decision steps (reallocation) besides the start and visits.
    #[serde(default)]
    pub decisions: DecisionConfig,
}

/// How robots choose targets (macro-actions).
///
/// `exclusive_targets` (default on): a POI is the target of at most one
/// robot, so allocating a POI assigns it; another robot's target is masked
/// out of a robot's macro-action mask, and robots deciding on the same step
/// choose in index order, each with the earlier ones' choices masked. Off,
/// any unvisited POI is legal, and robots may head for the same POI (the
/// loser then decides again when the other visits it). Measured on an
/// MLP-SAMARL policy trained without it: two robots shared a target on 73 %
/// of steps, and 29 of 34 robot-robot collisions were between robots
/// heading for the same POI (README, "Exclusive targets").
///
/// Reallocation: when a robot that still has an unvisited target gets a
/// decision step (it may keep its target or take another). By default
/// neither trigger is on, so a robot is asked only at the start and when its
/// target is visited. Off in the shipped configs (measured on MLP-SAMARL:
/// README, "Reallocation").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecisionConfig {
    /// A POI is the target of at most one robot (see above).
    #[serde(default = "d_exclusive")]
    pub exclusive_targets: bool,
    /// A decision when a pedestrian comes within this distance (m, centre
    /// to POI) of the robot's target, on the step it enters; absent: never.
    #[serde(default)]
    pub pedestrian_near_target: Option<f64>,
    /// A decision every this many seconds (rounded to whole steps); absent: never.
    #[serde(default)]
    pub interval: Option<f64>,
}

fn d_exclusive() -> bool {
    true
}

impl Default for DecisionConfig {
    fn default() -> Self {
        Self { exclusive_targets: d_exclusive(), pedestrian_near_target: None, interval: None }
    }
}

/// Where pedestrians walk.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Crowd {
    /// The paper's crowd: starts on a circle of `circle_radius`, antipodal first goals,
    /// later goals uniform in its disc (CrowdNav's circle crossing).
    #[default]
    Circle,
    /// Starts and goals uniform over the whole world (clear of obstacles), so
    /// pedestrians cross the robots' paths anywhere, not only near the start.
    Roaming,
}

/// What happens after a collision.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionRule {
    /// The episode terminates (CrowdNav semantics; the outcome is "collision").
    #[default]
    Terminate,
    /// The episode goes on; the collision is penalised and counted.
    Continue,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// Side of the square world [-size/2, size/2]² (m); POIs are placed inside it.
    #[serde(default = "d_world_size")]
    pub size: f64,
    /// Static polygon obstacles, each counter-clockwise, at least two vertices [[x, y], ...].
    #[serde(default)]
    pub obstacles: Vec<Vec<[f64; 2]>>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Number of robots.
    pub count: usize,
    /// Robot radius (m).
    #[serde(default = "d_radius")]
    pub radius: f64,
    /// Preferred (and maximum) robot speed (m/s); actions are clipped to it.
    #[serde(default = "d_v_pref")]
    pub v_pref: f64,
    /// Sensor range (m): other robots and pedestrians beyond it are masked out.
    #[serde(default = "d_sensor_range")]
    pub sensor_range: f64,
    /// Robots start evenly spaced on a ring of this radius (m) around the centre.
    #[serde(default = "d_robot_ring")]
    pub start_ring_radius: f64,
    /// Uniform noise (m) added to each coordinate of a robot's start.
    #[serde(default = "d_start_noise")]
    pub start_noise: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HumanConfig {
    /// Number of pedestrians.
    pub count: usize,
    /// Pedestrian radius (m).
    #[serde(default = "d_radius")]
    pub radius: f64,
    /// Where pedestrians walk: `circle` (the paper: a small disc in the middle) or
    /// `roaming` (between random goals across the whole world).
    #[serde(default)]
    pub crowd: Crowd,
    /// Radius of the circle pedestrians start on (m); new goals are drawn in its disc
    /// (`crowd = "circle"`). POIs keep clear of this disc in either crowd.
    #[serde(default = "d_circle_radius")]
    pub circle_radius: f64,
    /// Uniform noise (m) on each coordinate of circle starts and antipodal goals.
    #[serde(default = "d_start_noise")]
    pub start_noise: f64,
    /// Lowest preferred speed (m/s), drawn uniformly on each new goal.
    #[serde(default = "d_speed_min")]
    pub speed_min: f64,
    /// Highest preferred speed (m/s).
    #[serde(default = "d_speed_max")]
    pub speed_max: f64,
    /// Every this many seconds each pedestrian may redraw its goal.
    #[serde(default = "d_goal_change_interval")]
    pub goal_change_interval: f64,
    /// Probability of redrawing the goal at each interval.
    #[serde(default = "d_goal_change_prob")]
    pub goal_change_prob: f64,
    /// A goal counts as reached within this distance (m); a new one is drawn.
    #[serde(default = "d_goal_tolerance")]
    pub goal_tolerance: f64,
    /// Whether pedestrians see (and avoid) robots; the paper's setting is false.
    #[serde(default)]
    pub robots_visible: bool,
    #[serde(default)]
    pub orca: PedestrianOrca,
}

/// ORCA parameters of the pedestrians (RVO2 names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PedestrianOrca {
    /// Agents closer than this (m) are considered.
    #[serde(default = "d_neighbor_dist")]
    pub neighbor_dist: f64,
    /// At most this many agent neighbours; absent means all.
    #[serde(default)]
    pub max_neighbors: Option<usize>,
    /// Time horizon against agents (s).
    #[serde(default = "d_time_horizon")]
    pub time_horizon: f64,
    /// Time horizon against static obstacles (s).
    #[serde(default = "d_time_horizon")]
    pub time_horizon_obst: f64,
    /// Added to the pedestrian radius inside ORCA (m).
    #[serde(default = "d_safety_space")]
    pub safety_space: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoiConfig {
    /// Number of points of interest.
    pub count: usize,
    /// A robot visits its target POI when its path passes within this distance (m) of it.
    #[serde(default = "d_radius")]
    pub visit_radius: f64,
    /// POIs keep at least this distance (m) from the pedestrian circle.
    #[serde(default = "d_poi_margin")]
    pub circle_margin: f64,
    /// Minimum distance (m) between two POIs and between a POI and a robot start.
    #[serde(default = "d_poi_separation")]
    pub min_separation: f64,
}

/// Weights of the paper's per-robot reward (§III-D); the first matching case wins.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Every POI visited (given to every robot).
    #[serde(default = "d_all_visited")]
    pub all_visited: f64,
    /// This robot reached its target POI.
    #[serde(default = "d_poi_reached")]
    pub poi_reached: f64,
    /// This robot collided (with a pedestrian, a robot or an obstacle).
    #[serde(default = "d_collision")]
    pub collision: f64,
    /// The time limit was reached with POIs left (given to every robot).
    #[serde(default = "d_timeout")]
    pub timeout: f64,
    /// Surface distance to a pedestrian (m) at or under which discomfort is penalised.
    #[serde(default = "d_discomfort_dist")]
    pub discomfort_dist: f64,
    /// Lower bound of the discomfort penalty max(-1/d, floor).
    #[serde(default = "d_discomfort_floor")]
    pub discomfort_floor: f64,
    /// Weight of the progress term: weight · (decrease of distance to target).
    #[serde(default = "d_progress_weight")]
    pub progress_weight: f64,
    /// κ_t of the time penalty κ_t · t, t the elapsed episode time (s).
    #[serde(default = "d_time_penalty")]
    pub time_penalty: f64,
    /// Who pays for a collision that ends the episode (`on_collision = "terminate"`).
    #[serde(default)]
    pub collision_sharing: CollisionSharing,
    /// Surface distance to the nearest other robot (m) at or under which
    /// robot proximity is penalised like pedestrian discomfort, max(−1/d,
    /// `discomfort_floor`), when no pedestrian is that close. Not in the
    /// paper (its discomfort is about pedestrians only): 0, the default,
    /// turns the case off.
    #[serde(default)]
    pub robot_discomfort_dist: f64,
}

/// Who pays for a collision that ends the episode.
///
/// The paper's table gives −100 to the robot that collided; read literally,
/// a collision then *saves* its teammates the −100 time-limit penalty and
/// the growing time penalty, and costs the collider no more than a timeout:
/// policies learn to crash. `Team` closes that loophole while keeping the
/// paper's weights: the episode ends with POIs left, so every robot gets the
/// `timeout` case, plus `collision`, plus the time penalty κ_t · t of every
/// step left until the time limit. A collision therefore pays less than
/// standing still until the time limit (by `collision`), for every robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionSharing {
    /// Every robot: collision + timeout + κ_t · Σ t over the steps left (our default).
    #[default]
    Team,
    /// Only the colliding robot gets `collision`; the others their usual case (the paper, literally).
    Collider,
    /// The colliding robots pay what `Team` gives every robot; the others get their usual case
    /// and are *bystanders* ([`crate::StepOutcome::bystanders`]): their own future was not
    /// decided by the crash, so learners bootstrap their returns from the critic at the last
    /// state, as at a cut. No robot gains by a crash, and a crash's cost lands on the robots
    /// that caused it instead of on every robot's return.
    ColliderBootstrap,
}

/// Observation layout for learned policies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationConfig {
    /// Frames of history per observation (1 = current frame only).
    #[serde(default = "d_history")]
    pub history: usize,
    /// Robot slots (padding beyond the robot count); absent means the robot count.
    #[serde(default)]
    pub robot_capacity: Option<usize>,
    /// Pedestrian slots; absent means the pedestrian count.
    #[serde(default)]
    pub human_capacity: Option<usize>,
    /// POI slots; absent means the POI count.
    #[serde(default)]
    pub poi_capacity: Option<usize>,
}

fn d_time_step() -> f64 {
    0.25
}
fn d_world_size() -> f64 {
    50.0
}
fn d_radius() -> f64 {
    0.3
}
fn d_v_pref() -> f64 {
    1.0
}
fn d_sensor_range() -> f64 {
    10.0
}
fn d_robot_ring() -> f64 {
    7.0
}
fn d_start_noise() -> f64 {
    0.5
}
fn d_circle_radius() -> f64 {
    4.0
}
fn d_speed_min() -> f64 {
    0.5
}
fn d_speed_max() -> f64 {
    1.5
}
fn d_goal_change_interval() -> f64 {
    5.0
}
fn d_goal_change_prob() -> f64 {
    0.5
}
fn d_goal_tolerance() -> f64 {
    0.3
}
fn d_neighbor_dist() -> f64 {
    10.0
}
fn d_time_horizon() -> f64 {
    5.0
}
fn d_safety_space() -> f64 {
    0.15
}
fn d_poi_margin() -> f64 {
    1.0
}
fn d_poi_separation() -> f64 {
    1.5
}
fn d_all_visited() -> f64 {
    100.0
}
fn d_poi_reached() -> f64 {
    25.0
}
fn d_collision() -> f64 {
    -100.0
}
fn d_timeout() -> f64 {
    -100.0
}
fn d_discomfort_dist() -> f64 {
    0.45
}
fn d_discomfort_floor() -> f64 {
    -5.0
}
fn d_progress_weight() -> f64 {
    0.5
}
fn d_time_penalty() -> f64 {
    0.001
}
fn d_history() -> usize {
    4
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self { size: d_world_size(), obstacles: Vec::new() }
    }
}

impl Default for PedestrianOrca {
    fn default() -> Self {
        Self {
            neighbor_dist: d_neighbor_dist(),
            max_neighbors: None,
            time_horizon: d_time_horizon(),
            time_horizon_obst: d_time_horizon(),
            safety_space: d_safety_space(),
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            all_visited: d_all_visited(),
            poi_reached: d_poi_reached(),
            collision: d_collision(),
            timeout: d_timeout(),
            discomfort_dist: d_discomfort_dist(),
            discomfort_floor: d_discomfort_floor(),
            progress_weight: d_progress_weight(),
            time_penalty: d_time_penalty(),
            collision_sharing: CollisionSharing::default(),
            robot_discomfort_dist: 0.0,
        }
    }
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self { history: d_history(), robot_capacity: None, human_capacity: None, poi_capacity: None }
    }
}

/// A configuration value that is out of range: names the field (dotted TOML
/// path) and what was expected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: expected {expected}, got {got}")]
pub struct ConfigError {
    pub field: String,
    pub expected: String,
    pub got: String,
}

fn err(field: &str, expected: &str, got: impl std::fmt::Display) -> ConfigError {
    ConfigError { field: field.to_string(), expected: expected.to_string(), got: got.to_string() }
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(err(field, "a finite number > 0", v)) }
}

fn non_negative(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(err(field, "a finite number >= 0", v)) }
}

fn finite(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() { Ok(()) } else { Err(err(field, "a finite number", v)) }
}

/// Upper bounds of sizes that can only be mistakes (each entity count and
/// slot capacity, the history window, the episode length in steps): past
/// them observations and networks would not fit in memory.
pub const MAX_ENTITIES: usize = 10_000;
pub const MAX_HISTORY: usize = 64;
pub const MAX_EPISODE_STEPS: f64 = 1_000_000.0;

fn at_most(field: &str, v: usize, max: usize) -> Result<(), ConfigError> {
    if v <= max { Ok(()) } else { Err(err(field, &format!("at most {max}"), v)) }
}

fn capacity(field: &str, cap: Option<usize>, count: usize) -> Result<usize, ConfigError> {
    match cap {
        None => Ok(count),
        Some(c) if c > MAX_ENTITIES => Err(err(field, &format!("at most {MAX_ENTITIES} slots"), c)),
        Some(c) if c >= count => Ok(c),
        Some(c) => Err(err(field, &format!("at least the entity count {count}"), c)),
    }
}

impl SimConfig {
    /// Checks every range and the feasibility of placing the entities; the
    /// error names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() {
            return Err(err("name", "a non-empty name", "\"\""));
        }
        positive("time_step", self.time_step)?;
        positive("time_limit", self.time_limit)?;
        if self.time_limit < self.time_step {
            return Err(err("time_limit", "at least one time step", self.time_limit));
        }
        if self.time_limit / self.time_step > MAX_EPISODE_STEPS {
            return Err(err("time_limit", &format!("at most {MAX_EPISODE_STEPS} time steps of {} s", self.time_step), self.time_limit));
        }
        at_most("robots.count", self.robots.count, MAX_ENTITIES)?;
        at_most("humans.count", self.humans.count, MAX_ENTITIES)?;
        at_most("pois.count", self.pois.count, MAX_ENTITIES)?;
        at_most("observation.history", self.observation.history, MAX_HISTORY)?;
        positive("world.size", self.world.size)?;
        for (i, poly) in self.world.obstacles.iter().enumerate() {
            if poly.len() < 2 {
                return Err(err(&format!("world.obstacles[{i}]"), "at least two vertices", poly.len()));
            }
            for (j, v) in poly.iter().enumerate() {
                finite(&format!("world.obstacles[{i}][{j}]"), v[0])?;
                finite(&format!("world.obstacles[{i}][{j}]"), v[1])?;
                let w = poly[(j + 1) % poly.len()];
                if w == *v {
                    return Err(err(&format!("world.obstacles[{i}][{j}]"), "distinct consecutive vertices", format!("{v:?} twice")));
                }
            }
        }

        let r = &self.robots;
        if r.count == 0 {
            return Err(err("robots.count", "at least 1 robot", 0));
        }
        positive("robots.radius", r.radius)?;
        positive("robots.v_pref", r.v_pref)?;
        positive("robots.sensor_range", r.sensor_range)?;
        non_negative("robots.start_ring_radius", r.start_ring_radius)?;
        non_negative("robots.start_noise", r.start_noise)?;
        if r.count > 1 {
            let spacing = 2.0 * r.start_ring_radius * (std::f64::consts::PI / r.count as f64).sin();
            if spacing <= 2.0 * r.radius + 2.0 * r.start_noise {
                return Err(err(
                    "robots.start_ring_radius",
                    &format!("a ring wide enough for {} robots of radius {} with noise {}", r.count, r.radius, r.start_noise),
                    r.start_ring_radius,
                ));
            }
        }

        let h = &self.humans;
        positive("humans.radius", h.radius)?;
        positive("humans.circle_radius", h.circle_radius)?;
        non_negative("humans.start_noise", h.start_noise)?;
        positive("humans.speed_min", h.speed_min)?;
        positive("humans.speed_max", h.speed_max)?;
        if h.speed_max < h.speed_min {
            return Err(err("humans.speed_max", &format!("at least humans.speed_min = {}", h.speed_min), h.speed_max));
        }
        positive("humans.goal_change_interval", h.goal_change_interval)?;
        if !(0.0..=1.0).contains(&h.goal_change_prob) {
            return Err(err("humans.goal_change_prob", "a probability in [0, 1]", h.goal_change_prob));
        }
        positive("humans.goal_tolerance", h.goal_tolerance)?;
        positive("humans.orca.neighbor_dist", h.orca.neighbor_dist)?;
        positive("humans.orca.time_horizon", h.orca.time_horizon)?;
        positive("humans.orca.time_horizon_obst", h.orca.time_horizon_obst)?;
        non_negative("humans.orca.safety_space", h.orca.safety_space)?;
        if h.count > 0 && h.crowd == Crowd::Roaming {
            // Uniform starts over the world: their exclusion discs must cover at most a fifth of it.
            let gap = 2.0 * h.radius + self.reward.discomfort_dist;
            let covered = h.count as f64 * std::f64::consts::PI * gap * gap;
            if covered > 0.2 * self.world.size * self.world.size {
                let most = (0.2 * self.world.size * self.world.size / (std::f64::consts::PI * gap * gap)).floor();
                return Err(err(
                    "humans.count",
                    &format!("at most {most} roaming pedestrians of radius {} in a {} m world", h.radius, self.world.size),
                    h.count,
                ));
            }
        }
        if h.count > 0 && h.crowd == Crowd::Circle {
            // Circle starts: the arc length per pedestrian must leave room.
            let per = 2.0 * std::f64::consts::PI * h.circle_radius / h.count as f64;
            if per < 2.0 * h.radius {
                return Err(err(
                    "humans.count",
                    &format!(
                        "at most {} pedestrians of radius {} on a circle of radius {}",
                        (2.0 * std::f64::consts::PI * h.circle_radius / (2.0 * h.radius)).floor(),
                        h.radius,
                        h.circle_radius
                    ),
                    h.count,
                ));
            }
        }

        let p = &self.pois;
        if p.count == 0 {
            return Err(err("pois.count", "at least 1 POI", 0));
        }
        positive("pois.visit_radius", p.visit_radius)?;
        non_negative("pois.circle_margin", p.circle_margin)?;
        non_negative("pois.min_separation", p.min_separation)?;
        let half = self.world.size / 2.0;
        let inner = h.circle_radius + p.circle_margin;
        if inner >= half {
            return Err(err(
                "world.size",
                &format!("more than twice humans.circle_radius + pois.circle_margin = {inner}"),
                self.world.size,
            ));
        }
        if r.start_ring_radius + r.start_noise + r.radius > half {
            return Err(err("robots.start_ring_radius", &format!("a ring inside the world (half size {half})"), r.start_ring_radius));
        }
        // Area argument: discs of diameter min_separation must fit (random
        // sequential packing fills at most ~55 % of the plane; keep well under).
        let area = self.world.size * self.world.size - std::f64::consts::PI * inner * inner;
        let disc = std::f64::consts::PI * (p.min_separation / 2.0).powi(2);
        if disc * p.count as f64 > 0.3 * area {
            return Err(err(
                "pois.count",
                &format!(
                    "at most {} POIs with separation {} in this world",
                    (0.3 * area / disc.max(f64::MIN_POSITIVE)).floor(),
                    p.min_separation
                ),
                p.count,
            ));
        }

        let w = &self.reward;
        for (f, v) in [
            ("reward.all_visited", w.all_visited),
            ("reward.poi_reached", w.poi_reached),
            ("reward.collision", w.collision),
            ("reward.timeout", w.timeout),
            ("reward.discomfort_floor", w.discomfort_floor),
            ("reward.progress_weight", w.progress_weight),
        ] {
            finite(f, v)?;
        }
        non_negative("reward.discomfort_dist", w.discomfort_dist)?;
        non_negative("reward.robot_discomfort_dist", w.robot_discomfort_dist)?;
        non_negative("reward.time_penalty", w.time_penalty)?;

        if let Some(d) = self.decisions.pedestrian_near_target {
            positive("decisions.pedestrian_near_target", d)?;
        }
        if let Some(iv) = self.decisions.interval {
            positive("decisions.interval", iv)?;
            if iv < self.time_step {
                return Err(err("decisions.interval", "at least one time step", iv));
            }
        }
        let o = &self.observation;
        if o.history == 0 {
            return Err(err("observation.history", "at least 1 frame", 0));
        }
        capacity("observation.robot_capacity", o.robot_capacity, r.count)?;
        capacity("observation.human_capacity", o.human_capacity, h.count)?;
        capacity("observation.poi_capacity", o.poi_capacity, p.count)?;
        Ok(())
    }

    /// Robot, pedestrian and POI slots of an observation.
    pub fn capacities(&self) -> (usize, usize, usize) {
        let o = &self.observation;
        (
            o.robot_capacity.unwrap_or(self.robots.count),
            o.human_capacity.unwrap_or(self.humans.count),
            o.poi_capacity.unwrap_or(self.pois.count),
        )
    }

    /// Number of simulation steps before truncation.
    pub fn max_steps(&self) -> u32 {
        (self.time_limit / self.time_step).round().max(1.0) as u32
    }
}
