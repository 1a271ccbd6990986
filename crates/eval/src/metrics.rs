//! Per-episode metrics, each a fold over the env's event stream, and their
//! aggregates with 95 % confidence intervals.
//!
//! Social score (ours; the paper's exact formula is not public):
//!
//! SS = 100 · TE · (1 − DF) · (1 − DS) · (1 − C)
//!
//! - TE, time efficiency ∈ [0, 1]: per robot that visited at least one POI,
//!   (length of the straight polyline start → its visited POIs in visit order
//!   / v_pref) divided by the time of its last visit, capped at 1; averaged
//!   over those robots; 0 when no POI was visited.
//! - DF, discomfort frequency ∈ [0, 1]: share of robot-steps whose swept
//!   minimum surface distance to a pedestrian is ≤ the discomfort distance
//!   (0.45 m), collisions included.
//! - DS, discomfort severity ∈ [0, 1]: mean over those robot-steps of
//!   (d_disc − d) / d_disc, d clipped to [0, d_disc].
//! - C ∈ {0, 1}: whether the episode had any collision.
//!
//! Collisions are also counted by kind (pedestrian, robot, obstacle): a
//! robot–robot collision is one event per robot involved.
//!
//! Allocation score AS = 100 · (POIs visited) / (POIs total).

use hsam_sim::{Collider, Env, Event, StepOutcome};
use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Every POI visited.
    Success,
    /// At least one collision (and not every POI visited).
    Collision,
    /// Time limit reached with POIs left, without collision.
    Timeout,
}

/// Everything measured on one episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    pub seed: u64,
    pub outcome: Outcome,
    pub allocation_score: f64,
    pub social_score: f64,
    pub time_efficiency: f64,
    pub discomfort_frequency: f64,
    pub discomfort_severity: f64,
    pub collisions: u32,
    /// Collision events with a pedestrian, another robot, an obstacle.
    pub collisions_by_kind: CollisionKinds,
    /// Episode duration (s).
    pub time: f64,
    /// Mean distance driven per robot (m).
    pub path_length: f64,
    /// Minimum robot-pedestrian surface distance over the episode (m);
    /// `None` without pedestrians.
    pub min_human_distance: Option<f64>,
    /// Sum of rewards over steps, averaged over robots.
    pub team_return: f64,
}

/// Collision events of one episode, by what the robot hit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CollisionKinds {
    pub human: u32,
    pub robot: u32,
    pub obstacle: u32,
}

/// Accumulates one episode's metrics from its step outcomes.
#[derive(Clone, Debug)]
pub struct MetricsFold {
    /// Per robot: (visit time, POI) in order.
    visits: Vec<Vec<(f64, usize)>>,
    robot_steps: u64,
    intrusions: u64,
    severity_sum: f64,
    collisions: u32,
    kinds: CollisionKinds,
    min_dist: f64,
    reward_sum: f64,
    any_collision: bool,
}

impl MetricsFold {
    pub fn new(env: &Env) -> Self {
        Self {
            visits: vec![Vec::new(); env.robots().len()],
            robot_steps: 0,
            intrusions: 0,
            severity_sum: 0.0,
            collisions: 0,
            kinds: CollisionKinds::default(),
            min_dist: f64::INFINITY,
            reward_sum: 0.0,
            any_collision: false,
        }
    }

    /// Folds one step (`env` is the state after it).
    pub fn observe(&mut self, env: &Env, step: &StepOutcome) {
        let dd = env.config().reward.discomfort_dist;
        for e in &step.events {
            match *e {
                Event::PoiVisited { robot, poi } => self.visits[robot].push((env.time(), poi)),
                Event::Collision { with, .. } => {
                    self.collisions += 1;
                    match with {
                        Collider::Human(_) => self.kinds.human += 1,
                        Collider::Robot(_) => self.kinds.robot += 1,
                        Collider::Obstacle => self.kinds.obstacle += 1,
                    }
                    self.any_collision = true;
                }
                _ => {}
            }
        }
        for &d in &step.min_human_distance {
            self.robot_steps += 1;
            self.min_dist = self.min_dist.min(d);
            if d <= dd {
                self.intrusions += 1;
                self.severity_sum += if dd > 0.0 { ((dd - d.max(0.0)) / dd).clamp(0.0, 1.0) } else { 1.0 };
            }
        }
        self.reward_sum += step.rewards.iter().sum::<f64>() / step.rewards.len().max(1) as f64;
    }

    pub fn finish(&self, env: &Env, seed: u64) -> EpisodeMetrics {
        let cfg = env.config();
        let total = env.pois().len();
        let visited: usize = self.visits.iter().map(Vec::len).sum();
        let allocation_score = 100.0 * visited as f64 / total as f64;
        let v = cfg.robots.v_pref;
        let per_robot: Vec<f64> = self
            .visits
            .iter()
            .zip(env.robot_starts())
            .filter(|(vs, _)| !vs.is_empty())
            .map(|(vs, &start)| {
                let mut len = 0.0;
                let mut at = start;
                for &(_, poi) in vs {
                    let p = env.pois()[poi].position;
                    len += at.distance(p);
                    at = p;
                }
                let t_last = vs.last().map_or(0.0, |x| x.0);
                if t_last > 0.0 { (len / v / t_last).min(1.0) } else { 1.0 }
            })
            .collect();
        let time_efficiency = if per_robot.is_empty() { 0.0 } else { per_robot.iter().sum::<f64>() / per_robot.len() as f64 };
        let discomfort_frequency = if self.robot_steps > 0 { self.intrusions as f64 / self.robot_steps as f64 } else { 0.0 };
        let discomfort_severity = if self.intrusions > 0 { self.severity_sum / self.intrusions as f64 } else { 0.0 };
        let c = f64::from(u8::from(self.any_collision));
        let social_score = 100.0 * time_efficiency * (1.0 - discomfort_frequency) * (1.0 - discomfort_severity) * (1.0 - c);
        let outcome = if visited == total {
            Outcome::Success
        } else if self.any_collision {
            Outcome::Collision
        } else {
            Outcome::Timeout
        };
        EpisodeMetrics {
            seed,
            outcome,
            allocation_score,
            social_score,
            time_efficiency,
            discomfort_frequency,
            discomfort_severity,
            collisions: self.collisions,
            collisions_by_kind: self.kinds,
            time: env.time(),
            path_length: env.robots().iter().map(|r| r.path_length).sum::<f64>() / env.robots().len() as f64,
            min_human_distance: self.min_dist.is_finite().then_some(self.min_dist),
            team_return: self.reward_sum,
        }
    }
}

/// Mean with the half-width of its 95 % confidence interval (Student t).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    pub mean: f64,
    pub ci95: f64,
    pub n: usize,
}

impl Stat {
    /// Mean and CI of `values`, summed in the given order (deterministic).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self { mean: f64::NAN, ci95: f64::NAN, n };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Self { mean, ci95: 0.0, n };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Self { mean, ci95: t975(n - 1) * (var / n as f64).sqrt(), n }
    }
}

/// Two-sided 95 % Student-t quantile for `df` degrees of freedom (table to 30,
/// then the large-sample limit; beyond 30 the error is under 2 %).
fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101,
        2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        31..=60 => 2.000,
        61..=120 => 1.980,
        _ => 1.960,
    }
}

/// Aggregates of one method on one config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub method: String,
    pub config: String,
    pub episodes: usize,
    pub allocation_score: Stat,
    pub social_score: Stat,
    pub time_efficiency: Stat,
    pub discomfort_frequency: Stat,
    pub discomfort_severity: Stat,
    pub success_rate: Stat,
    pub collision_rate: Stat,
    /// Share of episodes with a collision with a pedestrian (any outcome).
    pub collision_rate_human: Stat,
    /// Share of episodes with a robot–robot collision (any outcome).
    pub collision_rate_robot: Stat,
    /// Share of episodes with an obstacle collision (any outcome).
    pub collision_rate_obstacle: Stat,
    pub timeout_rate: Stat,
    pub time: Stat,
    pub path_length: Stat,
    pub min_human_distance: Stat,
    pub team_return: Stat,
}

impl Summary {
    pub fn of(method: &str, config: &str, eps: &[EpisodeMetrics]) -> Self {
        let s = |f: &dyn Fn(&EpisodeMetrics) -> f64| Stat::of(&eps.iter().map(f).collect::<Vec<_>>());
        let rate = |o: Outcome| s(&|e| f64::from(u8::from(e.outcome == o)));
        Self {
            method: method.to_string(),
            config: config.to_string(),
            episodes: eps.len(),
            allocation_score: s(&|e| e.allocation_score),
            social_score: s(&|e| e.social_score),
            time_efficiency: s(&|e| e.time_efficiency),
            discomfort_frequency: s(&|e| e.discomfort_frequency),
            discomfort_severity: s(&|e| e.discomfort_severity),
            success_rate: rate(Outcome::Success),
            collision_rate: rate(Outcome::Collision),
            collision_rate_human: s(&|e| f64::from(u8::from(e.collisions_by_kind.human > 0))),
            collision_rate_robot: s(&|e| f64::from(u8::from(e.collisions_by_kind.robot > 0))),
            collision_rate_obstacle: s(&|e| f64::from(u8::from(e.collisions_by_kind.obstacle > 0))),
            timeout_rate: rate(Outcome::Timeout),
            time: s(&|e| e.time),
            path_length: s(&|e| e.path_length),
            min_human_distance: Stat::of(&eps.iter().filter_map(|e| e.min_human_distance).collect::<Vec<_>>()),
            team_return: s(&|e| e.team_return),
        }
    }

    /// (name, stat) for every aggregate, in report order.
    pub fn stats(&self) -> [(&'static str, Stat); 15] {
        [
            ("allocation_score", self.allocation_score),
            ("social_score", self.social_score),
            ("time_efficiency", self.time_efficiency),
            ("discomfort_frequency", self.discomfort_frequency),
            ("discomfort_severity", self.discomfort_severity),
            ("success_rate", self.success_rate),
            ("collision_rate", self.collision_rate),
            ("collision_rate_human", self.collision_rate_human),
            ("collision_rate_robot", self.collision_rate_robot),
            ("collision_rate_obstacle", self.collision_rate_obstacle),
            ("timeout_rate", self.timeout_rate),
            ("time", self.time),
            ("path_length", self.path_length),
            ("min_human_distance", self.min_human_distance),
            ("team_return", self.team_return),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_of_known_sample() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        // sd = sqrt(5/3), se = sd / 2, t(3) = 3.182
        assert!((s.ci95 - 3.182 * (5.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-12);
        assert_eq!(Stat::of(&[7.0]).ci95, 0.0);
        assert!(Stat::of(&[]).mean.is_nan());
    }
}
