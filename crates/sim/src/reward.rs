//! The paper's per-robot reward (§III-D) as a fold over one step's events.
//! The first matching case wins:
//!
//! | case | reward |
//! |---|---|
//! | every POI visited | `all_visited` (+100) |
//! | this robot reached its target POI | `poi_reached` (+25) |
//! | this robot collided | `collision` (−100) |
//! | time limit with POIs left | `timeout` (−100) |
//! | nearest pedestrian at surface distance d ≤ `discomfort_dist` | max(−1/d, `discomfort_floor`) |
//! | nearest other robot at surface distance d ≤ `robot_discomfort_dist` (0: off, the paper) | max(−1/d, `discomfort_floor`) |
//! | otherwise | `progress_weight` · Δd_goal − `time_penalty` · t |
//!
//! Δd_goal is the decrease of the distance to the robot's target during the
//! step (0 without a target), t the elapsed episode time after the step.
//!
//! Under `collision_sharing = "team"` a collision that ends the episode
//! gives every robot [`team_collision_penalty`] instead of its case (only
//! "every POI visited" still wins); under `"collider_bootstrap"` only the
//! colliding robots get it; see [`crate::config::CollisionSharing`].

use crate::config::RewardConfig;
use crate::event::Event;

/// What every robot gets when a collision ends the episode after step
/// `step` (1-based) of `max_steps` under `collision_sharing = "team"`:
/// `collision + timeout − κ_t · Σ_{s = step+1}^{max_steps} s · dt`.
pub fn team_collision_penalty(w: &RewardConfig, step: u32, max_steps: u32, dt: f64) -> f64 {
    let tri = |k: u32| f64::from(k) * (f64::from(k) + 1.0) / 2.0;
    let rest = if max_steps > step { tri(max_steps) - tri(step) } else { 0.0 };
    w.collision + w.timeout - w.time_penalty * dt * rest
}

/// Who gets [`team_collision_penalty`] on a step whose collision ends the episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CrashCost {
    /// No collision ended the episode, or the paper's collider-only case applies.
    None,
    /// Every robot gets it (`collision_sharing = "team"`).
    Team(f64),
    /// The colliding robots get it (`collision_sharing = "collider_bootstrap"`).
    Colliders(f64),
}

/// Rewards of `n` robots for one step. `min_human_distance`,
/// `min_robot_distance` and `progress` have one entry per robot; `time` is the episode time after the step;
/// `crash` says who pays [`team_collision_penalty`].
#[allow(clippy::too_many_arguments)]
pub fn per_robot_into(
    w: &RewardConfig,
    n: usize,
    events: &[Event],
    min_human_distance: &[f64],
    min_robot_distance: &[f64],
    progress: &[f64],
    time: f64,
    crash: CrashCost,
    out: &mut Vec<f64>,
) {
    let all_visited = events.iter().any(|e| matches!(e, Event::AllVisited));
    let timeout = events.iter().any(|e| matches!(e, Event::TimeLimit));
    out.clear();
    out.extend((0..n).map(|i| {
        let reached = events.iter().any(|e| matches!(e, Event::PoiVisited { robot, .. } if *robot == i));
        let collided = events.iter().any(|e| matches!(e, Event::Collision { robot, .. } if *robot == i));
        let d = min_human_distance[i];
        if all_visited {
            w.all_visited
        } else if let CrashCost::Team(p) = crash {
            p
        } else if let (CrashCost::Colliders(p), true) = (crash, collided) {
            p
        } else if reached {
            w.poi_reached
        } else if collided {
            w.collision
        } else if timeout {
            w.timeout
        } else if d <= w.discomfort_dist {
            (-1.0 / d).max(w.discomfort_floor)
        } else if w.robot_discomfort_dist > 0.0 && min_robot_distance[i] <= w.robot_discomfort_dist {
            (-1.0 / min_robot_distance[i]).max(w.discomfort_floor)
        } else {
            w.progress_weight * progress[i] - w.time_penalty * time
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::event::Collider;

    fn r(events: &[Event], d: f64, progress: f64, time: f64) -> f64 {
        let mut out = Vec::new();
        per_robot_into(&RewardConfig::default(), 1, events, &[d], &[FAR], &[progress], time, CrashCost::None, &mut out);
        out[0]
    }

    const FAR: f64 = f64::INFINITY;

    #[test]
    fn all_visited_wins_over_everything() {
        let ev = [Event::PoiVisited { robot: 0, poi: 0 }, Event::Collision { robot: 0, with: Collider::Robot(1) }, Event::AllVisited];
        assert_eq!(r(&ev, 0.1, 1.0, 3.0), 100.0);
    }

    #[test]
    fn reaching_own_poi() {
        assert_eq!(r(&[Event::PoiVisited { robot: 0, poi: 2 }], 0.1, 0.2, 3.0), 25.0);
        // Another robot's visit is not ours.
        assert_eq!(r(&[Event::PoiVisited { robot: 1, poi: 2 }], FAR, 0.2, 0.0), 0.1);
    }

    #[test]
    fn collision() {
        assert_eq!(r(&[Event::Collision { robot: 0, with: Collider::Human(3) }, Event::TimeLimit], -0.1, 0.2, 3.0), -100.0);
    }

    #[test]
    fn timeout_with_pois_left() {
        assert_eq!(r(&[Event::TimeLimit], 0.2, 0.2, 100.0), -100.0);
    }

    #[test]
    fn discomfort_is_inverse_distance_with_floor() {
        assert_eq!(r(&[], 0.4, 0.2, 3.0), -2.5);
        assert_eq!(r(&[], 0.45, 0.2, 3.0), -1.0 / 0.45);
        assert_eq!(r(&[], 0.1, 0.2, 3.0), -5.0);
    }

    #[test]
    fn team_penalty_is_collision_timeout_and_the_time_penalty_left() {
        let w = RewardConfig::default();
        // 4 steps of 0.25 s; a collision at step 2 leaves steps 3 and 4 (t = 0.75, 1.0).
        let p = team_collision_penalty(&w, 2, 4, 0.25);
        assert!((p - (-100.0 - 100.0 - 0.001 * (0.75 + 1.0))).abs() < 1e-12);
        assert_eq!(team_collision_penalty(&w, 4, 4, 0.25), -200.0);
        let mut out = Vec::new();
        let ev = [Event::Collision { robot: 1, with: Collider::Human(0) }, Event::PoiVisited { robot: 0, poi: 1 }];
        per_robot_into(&w, 2, &ev, &[FAR, -0.1], &[FAR, FAR], &[0.2, 0.2], 0.5, CrashCost::Team(p), &mut out);
        assert_eq!(out, vec![p, p]);
        // Collider-bootstrap: the collider pays it, the teammate keeps its own case.
        per_robot_into(&w, 2, &ev, &[FAR, -0.1], &[FAR, FAR], &[0.2, 0.2], 0.5, CrashCost::Colliders(p), &mut out);
        assert_eq!(out, vec![25.0, p]);
    }

    #[test]
    fn robot_proximity_is_penalised_only_when_enabled_and_no_pedestrian_is_near() {
        let mut out = Vec::new();
        let paper = RewardConfig::default();
        per_robot_into(&paper, 1, &[], &[FAR], &[0.2], &[0.25], 10.0, CrashCost::None, &mut out);
        assert!((out[0] - (0.5 * 0.25 - 0.001 * 10.0)).abs() < 1e-12, "off by default: {}", out[0]);
        let w = RewardConfig { robot_discomfort_dist: 0.45, ..paper };
        per_robot_into(&w, 1, &[], &[FAR], &[0.4], &[0.25], 10.0, CrashCost::None, &mut out);
        assert_eq!(out[0], -2.5);
        per_robot_into(&w, 1, &[], &[FAR], &[0.1], &[0.25], 10.0, CrashCost::None, &mut out);
        assert_eq!(out[0], -5.0);
        per_robot_into(&w, 1, &[], &[FAR], &[0.46], &[0.25], 10.0, CrashCost::None, &mut out);
        assert!(out[0] > 0.0);
        // A pedestrian's discomfort comes first; a visit wins over both.
        per_robot_into(&w, 1, &[], &[0.4], &[0.1], &[0.25], 10.0, CrashCost::None, &mut out);
        assert_eq!(out[0], -2.5);
        per_robot_into(&w, 1, &[Event::PoiVisited { robot: 0, poi: 0 }], &[FAR], &[0.1], &[0.25], 10.0, CrashCost::None, &mut out);
        assert_eq!(out[0], 25.0);
    }

    #[test]
    fn progress_minus_time_penalty() {
        let v = r(&[], 0.46, 0.25, 10.0);
        assert!((v - (0.5 * 0.25 - 0.001 * 10.0)).abs() < 1e-12);
        let v = r(&[], FAR, -0.25, 0.0);
        assert_eq!(v, -0.125);
    }
}
