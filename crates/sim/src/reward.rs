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
//! | otherwise | `progress_weight` · Δd_goal − `time_penalty` · t |
//!
//! Δd_goal is the decrease of the distance to the robot's target during the
//! step (0 without a target), t the elapsed episode time after the step.

use crate::config::RewardConfig;
use crate::event::Event;

/// Rewards of `n` robots for one step. `min_human_distance` and `progress`
/// have one entry per robot; `time` is the episode time after the step.
pub fn per_robot_into(
    w: &RewardConfig,
    n: usize,
    events: &[Event],
    min_human_distance: &[f64],
    progress: &[f64],
    time: f64,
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
        } else if reached {
            w.poi_reached
        } else if collided {
            w.collision
        } else if timeout {
            w.timeout
        } else if d <= w.discomfort_dist {
            (-1.0 / d).max(w.discomfort_floor)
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
        per_robot_into(&RewardConfig::default(), 1, events, &[d], &[progress], time, &mut out);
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
    fn progress_minus_time_penalty() {
        let v = r(&[], 0.46, 0.25, 10.0);
        assert!((v - (0.5 * 0.25 - 0.001 * 10.0)).abs() < 1e-12);
        let v = r(&[], FAR, -0.25, 0.0);
        assert_eq!(v, -0.125);
    }
}
