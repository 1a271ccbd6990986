//! Observations for learned policies: per robot, fixed-capacity entity sets
//! with masks, over a history window; and the global state for centralized
//! critics. Plain `f32` arrays in row-major order, no tensors.
//!
//! Conventions:
//! - positions are relative to the observing robot's *current* position (the
//!   ego frame) for every history frame; velocities are in the world frame;
//! - frames are oldest first; at the start of an episode the missing older
//!   frames repeat the first frame;
//! - other robots and pedestrians farther than `sensor_range` in a frame are
//!   masked out in that frame; POIs are the task and always known;
//! - target features use the robots' current targets in every frame.

use crate::config::SimConfig;
use crate::env::{Env, Frame};

/// Robot features before the one-hot identity:
/// `[dx, dy, vx, vy, radius, target_dx, target_dy, has_target]`.
pub const ROBOT_BASE_FEATURES: usize = 8;
/// Pedestrian features: `[dx, dy, vx, vy, radius]`.
pub const HUMAN_FEATURES: usize = 5;
/// POI features: `[dx, dy, visited, my_target, others_target]`.
pub const POI_FEATURES: usize = 5;
/// Global state per robot slot: `[px, py, vx, vy, target_x, target_y, has_target, present]`.
pub const STATE_ROBOT: usize = 8;
/// Global state per pedestrian slot: `[px, py, vx, vy, present]`.
pub const STATE_HUMAN: usize = 5;
/// Global state per POI slot: `[px, py, visited, present]`.
pub const STATE_POI: usize = 4;

/// Shapes of the observation arrays, from the config.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObsLayout {
    pub history: usize,
    pub robot_capacity: usize,
    pub human_capacity: usize,
    pub poi_capacity: usize,
}

impl ObsLayout {
    pub fn new(cfg: &SimConfig) -> Self {
        let (robot_capacity, human_capacity, poi_capacity) = cfg.capacities();
        Self { history: cfg.observation.history, robot_capacity, human_capacity, poi_capacity }
    }

    /// Width of a robot row: base features then a one-hot robot identity.
    pub fn robot_features(&self) -> usize {
        ROBOT_BASE_FEATURES + self.robot_capacity
    }

    /// Length of the global state: `[time / time_limit]`, then robot,
    /// pedestrian and POI slots.
    pub fn state_len(&self) -> usize {
        1 + self.robot_capacity * STATE_ROBOT + self.human_capacity * STATE_HUMAN + self.poi_capacity * STATE_POI
    }
}

/// One robot's observation.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Observation {
    /// `[history, robot_capacity, robot_features]`; slot 0 is the observing
    /// robot, then the others in index order.
    pub robots: Vec<f32>,
    /// `[history, robot_capacity]`: present and within sensor range.
    pub robot_mask: Vec<bool>,
    /// `[history, human_capacity, HUMAN_FEATURES]`.
    pub humans: Vec<f32>,
    /// `[history, human_capacity]`: present and within sensor range.
    pub human_mask: Vec<bool>,
    /// `[poi_capacity, POI_FEATURES]`, current frame.
    pub pois: Vec<f32>,
    /// `[poi_capacity]`: present (not padding).
    pub poi_mask: Vec<bool>,
    /// `[poi_capacity]`: legal macro-actions (present and unvisited; under
    /// `sim.decisions.exclusive_targets` also not another robot's target).
    pub action_mask: Vec<bool>,
    /// Whether this robot must choose a new target now.
    pub needs_decision: bool,
}

impl Observation {
    pub fn new(layout: &ObsLayout) -> Self {
        let h = layout.history;
        Self {
            robots: vec![0.0; h * layout.robot_capacity * layout.robot_features()],
            robot_mask: vec![false; h * layout.robot_capacity],
            humans: vec![0.0; h * layout.human_capacity * HUMAN_FEATURES],
            human_mask: vec![false; h * layout.human_capacity],
            pois: vec![0.0; layout.poi_capacity * POI_FEATURES],
            poi_mask: vec![false; layout.poi_capacity],
            action_mask: vec![false; layout.poi_capacity],
            needs_decision: false,
        }
    }
}

fn frame_at<'a>(env: &'a Env, layout: &ObsLayout, f: usize) -> &'a Frame {
    let hist = env.history();
    let missing = layout.history.saturating_sub(hist.len());
    &hist[f.saturating_sub(missing).min(hist.len() - 1)]
}

/// Writes robot `me`'s observation into `obs` (shaped by [`Observation::new`]).
pub fn observe_into(env: &Env, layout: &ObsLayout, me: usize, obs: &mut Observation) {
    let cfg = env.config();
    let robots = env.robots();
    let pois = env.pois();
    let origin = robots[me].position;
    let range_sq = cfg.robots.sensor_range * cfg.robots.sensor_range;
    let rf = layout.robot_features();
    let (rc, hc) = (layout.robot_capacity, layout.human_capacity);
    obs.robots.fill(0.0);
    obs.robot_mask.fill(false);
    obs.humans.fill(0.0);
    obs.human_mask.fill(false);

    for f in 0..layout.history {
        let frame = frame_at(env, layout, f);
        let me_now = frame.robot_pos[me];
        // Robot slots: me first, then the others in index order.
        for (slot, j) in std::iter::once(me).chain((0..robots.len()).filter(|&j| j != me)).enumerate() {
            let p = frame.robot_pos[j];
            if j != me && (p - me_now).length_squared() > range_sq {
                continue;
            }
            let v = frame.robot_vel[j];
            let row = &mut obs.robots[(f * rc + slot) * rf..(f * rc + slot + 1) * rf];
            let rel = p - origin;
            row[0] = rel.x as f32;
            row[1] = rel.y as f32;
            row[2] = v.x as f32;
            row[3] = v.y as f32;
            row[4] = cfg.robots.radius as f32;
            if let Some(t) = robots[j].target {
                let d = pois[t].position - p;
                row[5] = d.x as f32;
                row[6] = d.y as f32;
                row[7] = 1.0;
            }
            row[ROBOT_BASE_FEATURES + j] = 1.0;
            obs.robot_mask[f * rc + slot] = true;
        }
        for (j, (&p, &v)) in frame.human_pos.iter().zip(&frame.human_vel).enumerate() {
            if (p - me_now).length_squared() > range_sq {
                continue;
            }
            let row = &mut obs.humans[(f * hc + j) * HUMAN_FEATURES..(f * hc + j + 1) * HUMAN_FEATURES];
            let rel = p - origin;
            row.copy_from_slice(&[rel.x as f32, rel.y as f32, v.x as f32, v.y as f32, cfg.humans.radius as f32]);
            obs.human_mask[f * hc + j] = true;
        }
    }

    obs.pois.fill(0.0);
    obs.poi_mask.fill(false);
    obs.action_mask.fill(false);
    let my_target = robots[me].target;
    let exclusive = cfg.decisions.exclusive_targets;
    for (k, poi) in pois.iter().enumerate() {
        let rel = poi.position - origin;
        let others = robots.iter().enumerate().any(|(j, r)| j != me && r.target == Some(k));
        let row = &mut obs.pois[k * POI_FEATURES..(k + 1) * POI_FEATURES];
        row.copy_from_slice(&[
            rel.x as f32,
            rel.y as f32,
            f32::from(poi.visited_by.is_some()),
            f32::from(my_target == Some(k)),
            f32::from(others),
        ]);
        obs.poi_mask[k] = true;
        obs.action_mask[k] = poi.visited_by.is_none() && !(exclusive && others);
    }
    obs.needs_decision = robots[me].needs_decision;
}

/// Writes the global state (see [`ObsLayout::state_len`]) into `out`.
pub fn global_state_into(env: &Env, layout: &ObsLayout, out: &mut Vec<f32>) {
    out.clear();
    out.resize(layout.state_len(), 0.0);
    let cfg = env.config();
    out[0] = (env.time() / cfg.time_limit) as f32;
    let mut o = 1;
    for (j, r) in env.robots().iter().enumerate() {
        let s = &mut out[o + j * STATE_ROBOT..o + (j + 1) * STATE_ROBOT];
        let (tx, ty, has) = r.target.map_or((0.0, 0.0, 0.0), |t| {
            let p = env.pois()[t].position;
            (p.x as f32, p.y as f32, 1.0)
        });
        s.copy_from_slice(&[r.position.x as f32, r.position.y as f32, r.velocity.x as f32, r.velocity.y as f32, tx, ty, has, 1.0]);
    }
    o += layout.robot_capacity * STATE_ROBOT;
    for (j, h) in env.humans().iter().enumerate() {
        let s = &mut out[o + j * STATE_HUMAN..o + (j + 1) * STATE_HUMAN];
        s.copy_from_slice(&[h.position.x as f32, h.position.y as f32, h.velocity.x as f32, h.velocity.y as f32, 1.0]);
    }
    o += layout.human_capacity * STATE_HUMAN;
    for (j, p) in env.pois().iter().enumerate() {
        let s = &mut out[o + j * STATE_POI..o + (j + 1) * STATE_POI];
        s.copy_from_slice(&[p.position.x as f32, p.position.y as f32, f32::from(p.visited_by.is_some()), 1.0]);
    }
}
