//! Network inputs at O(1): the raw observation arrays (metres, m/s) are
//! rescaled, target offsets become a direction and a distance, and the local
//! heads get explicit avoidance features (the nearest teammate and the
//! nearest pedestrian). Raw, the 30–50 m POI offsets saturated the first
//! tanh layers and the attention logits (the ego token attended one-hot to a
//! POI); see the init test at the bottom.
//!
//! Scales: positions of robots and pedestrians ÷ the sensor range ("near"),
//! POI offsets and distances to targets ÷ half the world size ("far"),
//! velocities ÷ v_pref. The hypergraph keeps reading positions in metres
//! (`ObsBatch::current_positions`).

use hsam_sim::SimConfig;
use hsam_sim::obs::{HUMAN_FEATURES, ObsLayout, POI_FEATURES, STATE_HUMAN, STATE_POI, STATE_ROBOT};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::batch::ObsBatch;
use crate::config::{Axes, LocalFeatures};

/// Width of a scaled robot row: the observation's, plus one (the target
/// offset `[dx, dy]` becomes `[ux, uy, distance]`).
pub fn robot_width(layout: &ObsLayout) -> i64 {
    layout.robot_features() as i64 + 1
}
/// Width of a scaled pedestrian row (unchanged).
pub const HUMAN_WIDTH: i64 = HUMAN_FEATURES as i64;
/// Width of a scaled POI row: `[dx, dy, ux, uy, distance, visited, mine, others]`.
pub const POI_WIDTH: i64 = POI_FEATURES as i64 + 3;
/// Explicit local features of `kind` ([`LocalFeatures::Nearest`]: own
/// velocity (2); target direction (2), distance (1), has-target (1);
/// nearest teammate and nearest pedestrian, each relative position (2),
/// relative velocity (2), proximity (1), present (1). [`LocalFeatures::Threat`]
/// adds the most threatening teammate and pedestrian, each relative
/// position (2), relative velocity (2), predicted proximity (1), time to the
/// closest approach ÷ [`THREAT_HORIZON`] (1), present (1)).
pub const fn local_features(kind: LocalFeatures) -> i64 {
    match kind {
        LocalFeatures::Nearest => 18,
        LocalFeatures::Threat => 32,
    }
}

/// How far ahead (s) [`LocalFeatures::Threat`] extrapolates constant velocities.
pub const THREAT_HORIZON: f64 = 3.0;

/// Proximity is 1 at contact and falls linearly to 0 at this surface distance (m).
const PROXIMITY_RANGE: f64 = 2.0;
/// Distance given to absent entities when looking for the nearest (m).
const ABSENT: f64 = 1e6;

/// The three scales, from the simulator config.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputScales {
    /// Robot and pedestrian positions (m): the sensor range.
    pub near: f64,
    /// POI offsets and target distances (m): half the world size.
    pub far: f64,
    /// Velocities (m/s): v_pref.
    pub speed: f64,
}

impl InputScales {
    pub fn new(cfg: &SimConfig) -> Self {
        Self { near: cfg.robots.sensor_range, far: cfg.world.size / 2.0, speed: cfg.robots.v_pref }
    }
}

/// Scaled observation tensors.
///
/// # Shapes
/// `robots`: `[B, H, R, robot_width]`, `humans`: `[B, H, M, 5]`,
/// `pois`: `[B, P, 8]`, `local`: `[B, local_features(kind)]`, `turn`:
/// `[B, 2]`.
#[derive(Debug)]
pub struct Scaled {
    pub robots: Tensor,
    pub humans: Tensor,
    pub pois: Tensor,
    pub local: Tensor,
    /// Under [`Axes::Target`], each row's x axis in world axes (the unit
    /// direction to the ego robot's target; (1, 0) without a target): the
    /// rows above are in these axes. `None` under [`Axes::World`].
    pub turn: Option<Tensor>,
}

/// The unit direction `[B, 2]` of the ego robot's target in the current
/// frame of `robots` (`[B, H, R, F]`, raw), (1, 0) where it has none.
fn target_axis(robots: &Tensor) -> Tensor {
    let h = robots.size()[1];
    let offset = robots.select(1, h - 1).select(1, 0).narrow(-1, 5, 2);
    let (dir, norm) = direction(&offset);
    let x_axis = Tensor::from_slice(&[1.0f32, 0.0]).to_device(robots.device()).expand_as(&dir);
    dir.where_self(&norm.gt(1e-6), &x_axis)
}

/// `turn` `[B, 2]` viewed to broadcast against `[B, .., 2]` of `dims` dims, split in (cos, sin).
fn cos_sin(turn: &Tensor, dims: usize) -> (Tensor, Tensor) {
    let mut shape = vec![turn.size()[0]];
    shape.extend(std::iter::repeat_n(1, dims.saturating_sub(2)));
    shape.push(1);
    (turn.narrow(-1, 0, 1).view(shape.as_slice()), turn.narrow(-1, 1, 1).view(shape.as_slice()))
}

/// The pairs of columns `pairs` (start columns of `[x, y]`) of `x`
/// (`[B, .., F]`) in the axes `turn` (`[B, 2]`, see [`Scaled::turn`]).
fn into_axes(x: &Tensor, turn: &Tensor, pairs: &[i64]) -> Tensor {
    let (c, s) = cos_sin(turn, x.dim());
    let out = x.copy();
    for &col in pairs {
        let (vx, vy) = (x.narrow(-1, col, 1), x.narrow(-1, col + 1, 1));
        out.narrow(-1, col, 2).copy_(&Tensor::cat(&[&c * &vx + &s * &vy, &c * &vy - &s * &vx], -1));
    }
    out
}

/// Velocities `v` `[B, 2]` given in the axes `turn` back in world axes.
pub fn out_of_axes(v: &Tensor, turn: &Tensor) -> Tensor {
    let (c, s) = cos_sin(turn, 2);
    let (vx, vy) = (v.narrow(-1, 0, 1), v.narrow(-1, 1, 1));
    Tensor::cat(&[&c * &vx - &s * &vy, &s * &vx + &c * &vy], -1)
}

/// `[x, y]` (last dim 2) → (`[ux, uy]`, norm), with a zero direction at 0.
fn direction(xy: &Tensor) -> (Tensor, Tensor) {
    let norm = xy.square().sum_dim_intlist(-1, true, Kind::Float).sqrt();
    (xy / norm.clamp_min(1e-6), norm)
}

/// The valid entity with the lowest `score` (`[B, L]`, one per entity of
/// each row; absent entities never win): its score `[B]`, its index, and
/// whether any entity was valid (`present`, `[B, 1]`, 0 or 1).
struct Lowest {
    score: Tensor,
    idx: Tensor,
    present: Tensor,
}

impl Lowest {
    fn of(score: &Tensor, valid: &Tensor) -> Self {
        let (score, idx) = score.masked_fill(&valid.logical_not(), ABSENT).min_dim(1, false);
        let present = score.lt(ABSENT / 2.0).to_kind(Kind::Float).unsqueeze(-1);
        Self { score, idx, present }
    }

    /// The chosen entity's row of `x` (`[B, L, k]` → `[B, k]`).
    fn take(&self, x: &Tensor) -> Tensor {
        let (b, k) = (x.size()[0], x.size()[2]);
        x.gather(1, &self.idx.view([b, 1, 1]).expand([b, 1, k], false), false).squeeze_dim(1)
    }
}

/// Nearest valid entity of `rows` (`[B, L, F]` in metres, columns
/// `[dx, dy, vx, vy, radius, ..]`, relative to the ego robot at the origin)
/// → `[B, 6]`: relative position, relative velocity, proximity, present.
fn nearest(rows: &Tensor, valid: &Tensor, own_vel: &Tensor, own_radius: &Tensor, s: &InputScales) -> Tensor {
    let b = rows.size()[0];
    if rows.size()[1] == 0 {
        return Tensor::zeros([b, 6], (Kind::Float, rows.device()));
    }
    let pos = rows.narrow(-1, 0, 2);
    let near = Lowest::of(&pos.square().sum_dim_intlist(-1, false, Kind::Float).sqrt(), valid);
    let row = near.take(rows);
    let rel_pos = row.narrow(-1, 0, 2) / s.near;
    let rel_vel = (row.narrow(-1, 2, 2) - own_vel) / s.speed;
    let surface = near.score.unsqueeze(-1) - row.narrow(-1, 4, 1) - own_radius;
    let prox = (surface / -PROXIMITY_RANGE + 1.0).clamp(0.0, 1.0);
    Tensor::cat(&[rel_pos, rel_vel, prox, near.present.shallow_clone()], -1) * &near.present
}

/// The valid entity of `rows` (as in [`nearest`]) that comes closest to
/// the ego robot within [`THREAT_HORIZON`] if both keep their velocities
/// → `[B, 7]`: relative position, relative velocity, predicted proximity
/// (1 at contact, 0 from [`PROXIMITY_RANGE`] on), time to the closest
/// approach ÷ the horizon, present.
fn threat(rows: &Tensor, valid: &Tensor, own_vel: &Tensor, own_radius: &Tensor, s: &InputScales) -> Tensor {
    let b = rows.size()[0];
    if rows.size()[1] == 0 {
        return Tensor::zeros([b, 7], (Kind::Float, rows.device()));
    }
    let pos = rows.narrow(-1, 0, 2);
    let vel = rows.narrow(-1, 2, 2) - own_vel.unsqueeze(1);
    let speed_sq = vel.square().sum_dim_intlist(-1, true, Kind::Float);
    let t = (-(&pos * &vel).sum_dim_intlist(-1, true, Kind::Float) / speed_sq.clamp_min(1e-9)).clamp(0.0, THREAT_HORIZON);
    let closest =
        (&pos + &vel * &t).square().sum_dim_intlist(-1, true, Kind::Float).sqrt() - rows.narrow(-1, 4, 1) - own_radius.unsqueeze(1);
    let worst = Lowest::of(&closest.squeeze_dim(-1), valid);
    let prox = (worst.score.unsqueeze(-1) / -PROXIMITY_RANGE + 1.0).clamp(0.0, 1.0);
    let parts =
        [worst.take(&pos) / s.near, worst.take(&vel) / s.speed, prox, worst.take(&t) / THREAT_HORIZON, worst.present.shallow_clone()];
    Tensor::cat(&parts, -1) * &worst.present
}

/// Rescales a batch, in the axes `axes`, and computes the explicit local features of `kind`.
pub fn scale(batch: &ObsBatch, s: &InputScales, kind: LocalFeatures, axes: Axes) -> Scaled {
    let turn = match axes {
        Axes::World => None,
        Axes::Target => Some(target_axis(&batch.robots)),
    };
    let (raw_robots, raw_humans, raw_pois) = match &turn {
        None => (batch.robots.shallow_clone(), batch.humans.shallow_clone(), batch.pois.shallow_clone()),
        Some(t) => (into_axes(&batch.robots, t, &[0, 2, 5]), into_axes(&batch.humans, t, &[0, 2]), into_axes(&batch.pois, t, &[0])),
    };
    let sz = raw_robots.size();
    let (h, r) = (sz[1], sz[2]);
    let r_pos = raw_robots.narrow(-1, 0, 2) / s.near;
    let r_vel = raw_robots.narrow(-1, 2, 2) / s.speed;
    let r_rad = raw_robots.narrow(-1, 4, 1);
    let (t_dir, t_dist) = direction(&raw_robots.narrow(-1, 5, 2));
    let r_rest = raw_robots.narrow(-1, 7, sz[3] - 7);
    let robots = Tensor::cat(&[r_pos, r_vel, r_rad, t_dir.shallow_clone(), t_dist / s.far, r_rest], -1);
    let humans =
        Tensor::cat(&[raw_humans.narrow(-1, 0, 2) / s.near, raw_humans.narrow(-1, 2, 2) / s.speed, raw_humans.narrow(-1, 4, 1)], -1);
    let (p_dir, p_dist) = direction(&raw_pois.narrow(-1, 0, 2));
    let pois = Tensor::cat(&[raw_pois.narrow(-1, 0, 2) / s.far, p_dir, p_dist / s.far, raw_pois.narrow(-1, 2, 3)], -1);

    // Explicit local features, current frame.
    let now = raw_robots.select(1, h - 1);
    let me = now.select(1, 0);
    let own_vel = me.narrow(-1, 2, 2);
    let own_radius = me.narrow(-1, 4, 1);
    let (dir, dist) = direction(&me.narrow(-1, 5, 2));
    let has_target = me.narrow(-1, 7, 1);
    let mates = now.narrow(1, 1, r - 1);
    let mate_valid = batch.robot_mask.select(1, h - 1).narrow(1, 1, r - 1);
    let ped = raw_humans.select(1, h - 1);
    let ped_valid = batch.human_mask.select(1, h - 1);
    let mut parts = vec![
        &own_vel / s.speed,
        dir,
        dist / s.far,
        has_target,
        nearest(&mates, &mate_valid, &own_vel, &own_radius, s),
        nearest(&ped, &ped_valid, &own_vel, &own_radius, s),
    ];
    if kind == LocalFeatures::Threat {
        parts.push(threat(&mates, &mate_valid, &own_vel, &own_radius, s));
        parts.push(threat(&ped, &ped_valid, &own_vel, &own_radius, s));
    }
    let local = Tensor::cat(&parts, -1);
    Scaled { robots, humans, pois, local, turn }
}

/// Scaled robot rows `robots` (`[B, H, R, robot_width]`, see [`scale`])
/// with every row's one-hot identity (its last `capacity` columns) moved to
/// the next robot's: robot i reads as robot i + 1, the last as robot 0
/// ([`crate::Ablation::Identity`]).
pub fn relabel_robots(robots: &Tensor, capacity: i64) -> Tensor {
    map_identities(robots, capacity, |ids| ids.roll([1], [-1]))
}

/// `robots` with its last `capacity` columns (the one-hot identities) replaced by `f` of them.
fn map_identities(robots: &Tensor, capacity: i64, f: impl Fn(&Tensor) -> Tensor) -> Tensor {
    let w = robots.size()[3];
    Tensor::cat(&[robots.narrow(-1, 0, w - capacity), f(&robots.narrow(-1, w - capacity, capacity))], -1)
}

/// Scaled robot rows `robots` (as in [`relabel_robots`]) with their one-hot
/// identities (the last `capacity` columns) zeroed ([`crate::RobotIdentity::Hidden`]).
pub fn hide_identities(robots: &Tensor, capacity: i64) -> Tensor {
    map_identities(robots, capacity, Tensor::zeros_like)
}

/// Per-column factors of a critic input (global state, the robot one-hot,
/// the robot's view): positions, targets, offsets and distances ÷ far,
/// velocities ÷ speed, flags × 1.
pub fn critic_scale(layout: &ObsLayout, s: &InputScales) -> Vec<f32> {
    let (far, speed) = ((1.0 / s.far) as f32, (1.0 / s.speed) as f32);
    let mut v = vec![1.0f32];
    for _ in 0..layout.robot_capacity {
        v.extend_from_slice(&[far, far, speed, speed, far, far, 1.0, 1.0]);
    }
    for _ in 0..layout.human_capacity {
        v.extend_from_slice(&[far, far, speed, speed, 1.0]);
    }
    for _ in 0..layout.poi_capacity {
        v.extend_from_slice(&[far, far, 1.0, 1.0]);
    }
    debug_assert_eq!(
        v.len(),
        1 + layout.robot_capacity * STATE_ROBOT + layout.human_capacity * STATE_HUMAN + layout.poi_capacity * STATE_POI
    );
    v.extend(std::iter::repeat_n(1.0, layout.robot_capacity));
    v.extend(std::iter::repeat_n(far, 3 * (1 + layout.robot_capacity + layout.human_capacity + layout.poi_capacity)));
    v
}

#[cfg(test)]
mod tests {
    use hsam_sim::obs::Observation;
    use tch::Device;

    use super::*;

    /// A config of `robots` robots, `humans` pedestrians, two POIs and `history` frames.
    fn config(robots: usize, humans: usize, history: usize) -> SimConfig {
        let text = format!(
            "name = \"t\"\ntime_limit = 30.0\nrobots = {{ count = {robots} }}\nhumans = {{ count = {humans} }}\npois = {{ count = 2 }}\nobservation = {{ history = {history} }}\n"
        );
        toml::from_str(&text).unwrap()
    }

    /// Three robots: each row's identity moves one robot on (the last to
    /// robot 0), every other column stays.
    #[test]
    fn relabelling_moves_each_identity_to_the_next_robot() {
        let cfg = config(3, 1, 2);
        let layout = ObsLayout::new(&cfg);
        let width = layout.robot_features();
        let mut o = Observation::new(&layout);
        o.robot_mask.fill(true);
        for frame in 0..2 {
            for slot in 0..3 {
                let row = &mut o.robots[(frame * 3 + slot) * width..(frame * 3 + slot + 1) * width];
                row[0] = slot as f32 + 1.0;
                row[4] = 0.3;
                // The observing robot is robot 1: slot 0 is itself, then robots 0 and 2.
                row[8 + [1, 0, 2][slot]] = 1.0;
            }
        }
        let batch = ObsBatch::new(&[&o], &layout, Device::Cpu);
        let x = scale(&batch, &InputScales::new(&cfg), LocalFeatures::Nearest, Axes::World);
        let moved = relabel_robots(&x.robots, 3);
        let w = robot_width(&layout);
        assert_eq!(moved.size(), x.robots.size());
        let before = x.robots.narrow(-1, 0, w - 3);
        assert!(moved.narrow(-1, 0, w - 3).equal(&before), "the features before the identity stay");
        let ids: Vec<f32> = moved.narrow(-1, w - 3, 3).select(1, 1).reshape([-1]).try_into().unwrap();
        assert_eq!(ids, [0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0], "robot 1 reads as 2, robot 0 as 1, robot 2 as 0");
    }

    /// One robot alone with two pedestrians: A 2 m away walking away from
    /// it, B 4 m away walking straight at it at 1.5 m/s.
    #[test]
    fn threat_is_the_pedestrian_on_a_collision_course_not_the_nearest() {
        let cfg = config(2, 2, 1);
        let layout = ObsLayout::new(&cfg);
        let mut o = Observation::new(&layout);
        o.robots[4] = 0.3;
        o.robot_mask[0] = true;
        o.humans[..5].copy_from_slice(&[2.0, 0.0, 1.0, 0.0, 0.3]);
        o.humans[5..10].copy_from_slice(&[0.0, 4.0, 0.0, -1.5, 0.3]);
        o.human_mask.fill(true);
        let batch = ObsBatch::new(&[&o], &layout, Device::Cpu);
        let s = InputScales::new(&cfg);
        let near: Vec<f32> = scale(&batch, &s, LocalFeatures::Nearest, Axes::World).local.view([-1]).try_into().unwrap();
        let all: Vec<f32> = scale(&batch, &s, LocalFeatures::Threat, Axes::World).local.view([-1]).try_into().unwrap();
        assert_eq!((near.len() as i64, all.len() as i64), (local_features(LocalFeatures::Nearest), local_features(LocalFeatures::Threat)));
        assert_eq!(near[..], all[..near.len()], "threat features are appended to the nearest ones");
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5);
        // Nearest pedestrian: A, at 2 m (÷ the 10 m sensor range), surface 1.4 m → proximity 0.3.
        assert!(close(&all[12..18], &[0.2, 0.0, 1.0, 0.0, 0.3, 1.0]), "{:?}", &all[12..18]);
        // No teammate in view: the threat teammate block is zero, present 0.
        assert!(all[18..25].iter().all(|&x| x == 0.0), "{:?}", &all[18..25]);
        // Threat pedestrian: B, contact in 4 / 1.5 s → predicted proximity 1, time 2.667 / 3.
        assert!(close(&all[25..32], &[0.0, 0.4, 0.0, -1.5, 1.0, 4.0 / 1.5 / THREAT_HORIZON as f32, 1.0]), "{:?}", &all[25..32]);
    }
}
