//! Python actions into [`Action`]s, and events out, with the rules of the
//! Python action space (`target: Discrete(p + 1)`, `p` = keep).

use hsam_sim::{Action, Collider, DVec2, Env, Event};

/// Fills `action` from one env's `targets` (`[robots]`, POI slot or `p` =
/// keep) and `velocities` (`[robots, 2]`, m/s). A target another robot took
/// earlier on this same step (robots in index order, under exclusive
/// targets) is dropped: that robot keeps its target, or stays without one and
/// is asked again next step; `conflicts[i]` says so. Anything the target
/// mask did not allow is an error naming the robot.
pub fn fill(env: &Env, targets: &[i64], velocities: &[f64], action: &mut Action, conflicts: &mut [bool]) -> Result<(), String> {
    let n = env.robots().len();
    let keep = env.config().capacities().2 as i64;
    action.clear(n);
    // No new targets: `may_target` then judges against the robots' current targets only (no allocation).
    let current_only = Action::default();
    for i in 0..n {
        let (vx, vy) = (velocities[2 * i], velocities[2 * i + 1]);
        if !vx.is_finite() || !vy.is_finite() {
            return Err(format!("robot_{i}: velocity ({vx}, {vy}) is not finite"));
        }
        action.velocities[i] = DVec2::new(vx, vy);
        conflicts[i] = false;
        let t = targets[i];
        if t == keep {
            continue;
        }
        if !(0..keep).contains(&t) {
            return Err(format!("robot_{i}: target {t} is outside 0..={keep} (0..{keep} a POI, {keep} = keep)"));
        }
        let poi = t as usize;
        if !env.robots()[i].needs_decision {
            return Err(format!("robot_{i}: target {t} given, but the robot needs no decision this step (give {keep} = keep)"));
        }
        if !env.may_target(i, poi, &current_only) {
            return Err(format!("robot_{i}: target {t} is not allowed (visited, absent, or another robot's target; see action_mask)"));
        }
        if env.may_target(i, poi, action) {
            action.targets[i] = Some(poi);
        } else {
            conflicts[i] = true;
        }
    }
    Ok(())
}

/// One event for Python: (robot or -1, kind, other index or -1, distance or NaN).
pub type PyEvent = (i64, &'static str, i64, f64);

pub fn events(events: &[Event]) -> Vec<PyEvent> {
    events
        .iter()
        .map(|e| match *e {
            Event::PoiVisited { robot, poi } => (robot as i64, "poi_visited", poi as i64, f64::NAN),
            Event::Collision { robot, with: Collider::Human(h) } => (robot as i64, "collision_pedestrian", h as i64, f64::NAN),
            Event::Collision { robot, with: Collider::Robot(j) } => (robot as i64, "collision_robot", j as i64, f64::NAN),
            Event::Collision { robot, with: Collider::Obstacle } => (robot as i64, "collision_obstacle", -1, f64::NAN),
            Event::Discomfort { robot, human, distance } => (robot as i64, "discomfort", human as i64, distance),
            Event::AllVisited => (-1, "all_visited", -1, f64::NAN),
            Event::TimeLimit => (-1, "time_limit", -1, f64::NAN),
        })
        .collect()
}
