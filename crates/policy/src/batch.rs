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

/// A packed group has at least this many rows (or is the fully padded one).
const MIN_GROUP: usize = 32;

/// Rows of a batch in groups, each group with the robots and pedestrians
/// present in some frame of its rows moved to the front of their slots and
/// the slots no row of the group uses cut off (`entity_slots = "packed"`).
/// Attention and the hypergraph are permutation-equivariant over entities
/// and ignore masked slots, so a packed batch computes what the padded one
/// does for every present entity, on far fewer tokens: at 3r5h10p most
/// robots see no pedestrian and no teammate most of the time.
#[derive(Debug)]
pub struct Packed {
    pub groups: Vec<ObsBatch>,
    /// `[B]` (int64): where row i of the input is in the groups' concatenation
    /// (`None`: in place, one group in input order).
    pub inverse: Option<Tensor>,
}

impl Packed {
    /// One group holding `batch` as it is.
    pub fn whole(batch: ObsBatch) -> Self {
        Packed { groups: vec![batch], inverse: None }
    }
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

    /// The rows of `obs` packed into groups (see [`Packed`]).
    pub fn packed(obs: &[&Observation], layout: &ObsLayout, device: Device) -> Packed {
        let (h, r, m) = (layout.history, layout.robot_capacity, layout.human_capacity);
        // Per row: the robot slots (the observer first) and pedestrian slots present in some frame.
        let present = |mask: &[bool], slots: usize, k: usize| (0..h).any(|f| mask[f * slots + k]);
        let used: Vec<(Vec<usize>, Vec<usize>)> = obs
            .iter()
            .map(|o| {
                let robots = (0..r).filter(|&k| k == 0 || present(&o.robot_mask, r, k)).collect();
                let humans = (0..m).filter(|&k| present(&o.human_mask, m, k)).collect();
                (robots, humans)
            })
            .collect();
        // Slots per group: the next power of two (at most the capacity), so a group pads at most 2x.
        let bucket = |n: usize, cap: usize| if n == 0 { 0 } else { n.next_power_of_two().min(cap) };
        let mut groups: std::collections::BTreeMap<(usize, usize), Vec<usize>> = std::collections::BTreeMap::new();
        for (i, (robots, humans)) in used.iter().enumerate() {
            groups.entry((bucket(robots.len(), r), bucket(humans.len(), m))).or_default().push(i);
        }
        // Groups too small to pay for their own encoder call join the fully padded one.
        let small: Vec<(usize, usize)> =
            groups.iter().filter(|(k, rows)| rows.len() < MIN_GROUP && **k != (r, m)).map(|(k, _)| *k).collect();
        for k in small {
            if let Some(rows) = groups.remove(&k) {
                groups.entry((r, m)).or_default().extend(rows);
            }
        }
        let fr = layout.robot_features();
        let mut order = Vec::with_capacity(obs.len());
        let groups = groups
            .into_iter()
            .map(|((rg, mg), rows)| {
                // The group's rows, shaped like an observation with rg robot and mg pedestrian slots.
                let mut g = Observation::default();
                for &i in &rows {
                    let (o, (robots, humans)) = (obs[i], &used[i]);
                    for f in 0..h {
                        for k in 0..rg {
                            match robots.get(k) {
                                Some(&slot) => {
                                    g.robots.extend_from_slice(&o.robots[(f * r + slot) * fr..(f * r + slot + 1) * fr]);
                                    g.robot_mask.push(o.robot_mask[f * r + slot]);
                                }
                                None => {
                                    g.robots.extend(std::iter::repeat_n(0.0, fr));
                                    g.robot_mask.push(false);
                                }
                            }
                        }
                        for k in 0..mg {
                            match humans.get(k) {
                                Some(&slot) => {
                                    g.humans
                                        .extend_from_slice(&o.humans[(f * m + slot) * HUMAN_FEATURES..(f * m + slot + 1) * HUMAN_FEATURES]);
                                    g.human_mask.push(o.human_mask[f * m + slot]);
                                }
                                None => {
                                    g.humans.extend(std::iter::repeat_n(0.0, HUMAN_FEATURES));
                                    g.human_mask.push(false);
                                }
                            }
                        }
                    }
                    g.pois.extend_from_slice(&o.pois);
                    g.poi_mask.extend_from_slice(&o.poi_mask);
                    g.action_mask.extend_from_slice(&o.action_mask);
                }
                order.extend_from_slice(&rows);
                let (b, hh, rg, mg, p) = (rows.len() as i64, h as i64, rg as i64, mg as i64, layout.poi_capacity as i64);
                ObsBatch {
                    robots: floats(&g.robots, &[b, hh, rg, fr as i64], device),
                    robot_mask: bools(&g.robot_mask, &[b, hh, rg], device),
                    humans: floats(&g.humans, &[b, hh, mg, HUMAN_FEATURES as i64], device),
                    human_mask: bools(&g.human_mask, &[b, hh, mg], device),
                    pois: floats(&g.pois, &[b, p, POI_FEATURES as i64], device),
                    poi_mask: bools(&g.poi_mask, &[b, p], device),
                    action_mask: bools(&g.action_mask, &[b, p], device),
                }
            })
            .collect();
        let mut inverse = vec![0i64; obs.len()];
        for (pos, &i) in order.iter().enumerate() {
            inverse[i] = pos as i64;
        }
        Packed { groups, inverse: Some(Tensor::from_slice(&inverse).to_device(device)) }
    }

    /// The float version of a bool mask.
    pub fn float(mask: &Tensor) -> Tensor {
        mask.to_kind(Kind::Float)
    }
}
