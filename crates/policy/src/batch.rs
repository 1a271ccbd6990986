//! Observations (plain arrays from `hsam_sim::obs`) as batched tensors.

use hsam_sim::obs::{HUMAN_FEATURES, ObsLayout, Observation, POI_FEATURES};
use tch::{Device, Kind, Tensor};

/// A batch of robot observations.
///
/// # Shapes
/// - `robots`: `[B, H, R, F_r]`, `robot_mask`: `[B, H, R]` (bool)
/// - `humans`: `[B, H, M, 5]`, `human_mask`: `[B, H, M]`
/// - `pois`: `[B, P, 5]`, `poi_mask`: `[B, P]`, `action_mask`: `[B, P]`
///
/// with H the history, R / M / P the robot / pedestrian / POI capacities.
#[derive(Debug)]
pub struct ObsBatch {
    pub robots: Tensor,
    pub robot_mask: Tensor,
    pub humans: Tensor,
    pub human_mask: Tensor,
    pub pois: Tensor,
    pub poi_mask: Tensor,
    pub action_mask: Tensor,
}

fn floats(v: &[f32], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(v).view(shape).to_device(device)
}

fn bools(v: &[bool], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(v).view(shape).to_device(device)
}

impl ObsBatch {
    /// Stacks observations shaped by `layout`.
    pub fn new(obs: &[&Observation], layout: &ObsLayout, device: Device) -> Self {
        let b = obs.len() as i64;
        let (h, r, m, p) = (layout.history as i64, layout.robot_capacity as i64, layout.human_capacity as i64, layout.poi_capacity as i64);
        let fr = layout.robot_features() as i64;
        let cat_f = |f: &dyn Fn(&Observation) -> &[f32]| obs.iter().flat_map(|o| f(o).iter().copied()).collect::<Vec<f32>>();
        let cat_b = |f: &dyn Fn(&Observation) -> &[bool]| obs.iter().flat_map(|o| f(o).iter().copied()).collect::<Vec<bool>>();
        Self {
            robots: floats(&cat_f(&|o| &o.robots), &[b, h, r, fr], device),
            robot_mask: bools(&cat_b(&|o| &o.robot_mask), &[b, h, r], device),
            humans: floats(&cat_f(&|o| &o.humans), &[b, h, m, HUMAN_FEATURES as i64], device),
            human_mask: bools(&cat_b(&|o| &o.human_mask), &[b, h, m], device),
            pois: floats(&cat_f(&|o| &o.pois), &[b, p, POI_FEATURES as i64], device),
            poi_mask: bools(&cat_b(&|o| &o.poi_mask), &[b, p], device),
            action_mask: bools(&cat_b(&|o| &o.action_mask), &[b, p], device),
        }
    }

    pub fn len(&self) -> i64 {
        self.robots.size()[0]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Vertex positions at the current frame, ego frame: `[B, N, 2]` with
    /// N = R + M + P (robots, pedestrians, POIs), and their validity `[B, N]`.
    pub fn current_positions(&self) -> (Tensor, Tensor) {
        let last = self.robots.size()[1] - 1;
        let rp = self.robots.select(1, last).narrow(-1, 0, 2);
        let hp = self.humans.select(1, last).narrow(-1, 0, 2);
        let pp = self.pois.narrow(-1, 0, 2);
        let valid = Tensor::cat(&[self.robot_mask.select(1, last), self.human_mask.select(1, last), self.poi_mask.shallow_clone()], 1);
        (Tensor::cat(&[rp, hp, pp], 1), valid)
    }

    /// The float version of a bool mask.
    pub fn float(mask: &Tensor) -> Tensor {
        mask.to_kind(Kind::Float)
    }
}
