//! What happened in one step. Rewards and every metric are folds over this
//! stream, so the two can never disagree.

use serde::{Deserialize, Serialize};

/// What a robot collided with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Collider {
    Human(usize),
    Robot(usize),
    Obstacle,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Event {
    /// `robot` came within the visit radius of its target `poi`, first.
    PoiVisited { robot: usize, poi: usize },
    /// Surface distance below zero during the step (swept check).
    Collision { robot: usize, with: Collider },
    /// No collision, but the nearest pedestrian came within the discomfort
    /// distance; `distance` is the swept minimum surface distance (m).
    Discomfort { robot: usize, human: usize, distance: f64 },
    /// Every POI has been visited: the episode terminates.
    AllVisited,
    /// The time limit was reached with POIs left: the episode is truncated.
    TimeLimit,
}
