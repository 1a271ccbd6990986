//! A trained policy as a [`Controller`], so the evaluation harness, the
//! renderer and the benchmarks drive it like any classical method.

use std::sync::{Mutex, PoisonError};

use hsam_baselines::Allocator;
use hsam_baselines::planner::{OrcaPlanner, OrcaPlannerConfig};
use hsam_eval::BatchController;
use hsam_policy::ActorCritic;
use hsam_policy::model::MASKED_LOGIT;
use hsam_sim::obs::{self, Observation};
use hsam_sim::{Action, Controller, ControllerError, DVec2, Env};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use tch::{Device, Kind};

use crate::{LoadedPolicy, TrainError};

/// How actions are drawn from the policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionMode {
    /// Most likely POI, mean velocity (evaluation).
    Deterministic,
    /// Sampled (as in training), from the controller's seeded stream.
    Stochastic,
}

/// Samples a masked categorical given its logits (`-1e9` entries never win).
pub fn sample_categorical(logits: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|&l| f64::from(l - max).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    w.iter().rposition(|&x| x > 0.0).unwrap_or(0)
}

/// Robot `robot`'s macro-action logits at a decision step with every POI it
/// may not take masked: those its observation masked (the network's
/// logits) and those [`Env::may_target`] refuses (under exclusive targets
/// also the POIs robots before it chose on this step, already in `action`);
/// `None` when no POI is legal (the robot waits and decides again next step).
pub fn legal_logits(env: &Env, robot: usize, action: &Action, logits: &[f32]) -> Option<Vec<f32>> {
    let masked = MASKED_LOGIT as f32;
    let row: Vec<f32> =
        logits.iter().enumerate().map(|(k, &l)| if l > masked / 2.0 && env.may_target(robot, k, action) { l } else { masked }).collect();
    row.iter().any(|&l| l > masked / 2.0).then_some(row)
}

/// Index of the largest logit (lowest index on ties).
pub fn argmax(logits: &[f32]) -> usize {
    logits.iter().enumerate().fold((0, f32::NEG_INFINITY), |best, (i, &l)| if l > best.1 { (i, l) } else { best }).0
}

/// A standard normal draw from the controller's stream.
pub fn normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample(StandardNormal)
}

/// Where a learned policy's robot velocities come from at inference.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Local {
    /// The policy's local head: the method as trained.
    #[default]
    Policy,
    /// The policy's velocity as ORCA's preferred velocity: ORCA moves each
    /// robot at the velocity closest to it that it deems collision-free
    /// against pedestrians and other robots (a safety layer of ours, not in
    /// the paper; `hsam eval --local shield`).
    Shield(OrcaPlannerConfig),
    /// ORCA straight to the policy's targets, the local head unused: the
    /// learned allocation alone, navigated as Greedy-ORCA navigates
    /// (`hsam eval --local orca`).
    Orca(OrcaPlannerConfig),
    /// The local head's velocities, except that a robot with no target left
    /// (none, or its target visited; under exclusive targets, when fewer
    /// POIs remain than robots) stands still, as a classical controller's
    /// robot does with no POI to drive to (ours, not in the paper; `hsam
    /// eval --local stop-idle`).
    StopIdle,
}

/// One episode's state inside a [`LearnedController`].
struct Episode {
    obs: Vec<Observation>,
    rta: Option<Allocator>,
    rng: ChaCha8Rng,
}

/// A trained policy as a controller: for one episode ([`Controller`]) or
/// for several in lockstep with one batched inference call per step
/// ([`BatchController`], `hsam_eval::evaluate_lockstep`).
pub struct LearnedController<'a> {
    net: &'a ActorCritic,
    mode: ActionMode,
    device: Device,
    slots: Vec<Option<Episode>>,
    local: Local,
    planner: OrcaPlanner,
}

impl<'a> LearnedController<'a> {
    pub fn new(net: &'a ActorCritic, mode: ActionMode, device: Device) -> Self {
        Self { net, mode, device, slots: Vec::new(), local: Local::Policy, planner: OrcaPlanner::default() }
    }

    /// The same controller with its velocities from `local`.
    pub fn with_local(mut self, local: Local) -> Self {
        if let Local::Shield(cfg) | Local::Orca(cfg) = &local {
            self.planner = OrcaPlanner::new(cfg.clone());
        }
        self.local = local;
        self
    }
}

impl BatchController for LearnedController<'_> {
    fn reset(&mut self, slot: usize, env: &Env, seed: u64) -> Result<(), ControllerError> {
        let layout = *self.net.layout();
        let cfg = env.config();
        let (r, h, p) = cfg.capacities();
        if (r, h, p, cfg.observation.history) != (layout.robot_capacity, layout.human_capacity, layout.poi_capacity, layout.history) {
            return Err(format!(
                "the policy was built for {} robot / {} pedestrian / {} POI slots and history {}, the config {} has {r} / {h} / {p} and {}",
                layout.robot_capacity, layout.human_capacity, layout.poi_capacity, layout.history, cfg.name, cfg.observation.history
            )
            .into());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(hsam_baselines::alloc::STREAM_CONTROLLER);
        let mut rta = (!self.net.method.learns_allocation()).then(Allocator::rta);
        if let Some(a) = &mut rta {
            a.reset(env, seed);
        }
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        self.slots[slot] = Some(Episode { obs: vec![Observation::new(&layout); env.robots().len()], rta, rng });
        Ok(())
    }

    fn act(&mut self, live: &[(usize, &Env)], actions: &mut [Action]) -> Result<(), ControllerError> {
        let layout = *self.net.layout();
        for &(slot, env) in live {
            let ep = self.slots.get_mut(slot).and_then(Option::as_mut).ok_or_else(|| format!("slot {slot} acts before its reset"))?;
            for (i, o) in ep.obs.iter_mut().enumerate() {
                obs::observe_into(env, &layout, i, o);
            }
        }
        let rows: Vec<&Observation> = live.iter().filter_map(|&(slot, _)| self.slots[slot].as_ref()).flat_map(|ep| &ep.obs).collect();
        let batch = self.net.pack(&rows, self.device, INFER_PACK_MIN_ROWS);
        let out = tch::no_grad(|| self.net.actor_packed(&batch));
        let p = layout.poi_capacity;
        let logits: Vec<f32> = out.macro_logits.to_device(Device::Cpu).to_kind(Kind::Float).view([-1]).try_into()?;
        let mean: Vec<f32> = out.local_mean.to_device(Device::Cpu).to_kind(Kind::Float).view([-1]).try_into()?;
        let log_std: Vec<f32> = out.local_log_std.to_device(Device::Cpu).to_kind(Kind::Float).try_into()?;
        let mut first = 0;
        for (&(slot, env), action) in live.iter().zip(actions.iter_mut()) {
            let Some(ep) = self.slots[slot].as_mut() else { continue };
            match &mut ep.rta {
                Some(a) => a.assign(env, &mut action.targets),
                None => {
                    for i in env.needs_decision().collect::<Vec<_>>() {
                        let Some(row) = legal_logits(env, i, action, &logits[(first + i) * p..(first + i + 1) * p]) else { continue };
                        action.targets[i] = Some(match self.mode {
                            ActionMode::Deterministic => argmax(&row),
                            ActionMode::Stochastic => sample_categorical(&row, &mut ep.rng),
                        });
                    }
                }
            }
            for (i, v) in action.velocities.iter_mut().enumerate() {
                let (mx, my) = (mean[2 * (first + i)], mean[2 * (first + i) + 1]);
                *v = match self.mode {
                    ActionMode::Deterministic => DVec2::new(f64::from(mx), f64::from(my)),
                    ActionMode::Stochastic => DVec2::new(
                        f64::from(mx + log_std[0].exp() * normal(&mut ep.rng)),
                        f64::from(my + log_std[1].exp() * normal(&mut ep.rng)),
                    ),
                };
            }
            first += ep.obs.len();
            match &self.local {
                Local::Policy => {}
                Local::Shield(_) => self.planner.shield(env, &mut action.velocities),
                Local::Orca(_) => self.planner.plan(env, &action.targets, &mut action.velocities),
                Local::StopIdle => stop_idle(env, &action.targets, &mut action.velocities),
            }
        }
        Ok(())
    }
}

/// Zero velocity for every robot with no unvisited target (`targets[i]`, a
/// decision of this step, else the robot's own).
fn stop_idle(env: &Env, targets: &[Option<usize>], velocities: &mut [DVec2]) {
    for ((r, t), v) in env.robots().iter().zip(targets).zip(velocities) {
        if !env.is_unvisited(t.or(r.target)) {
            *v = DVec2::ZERO;
        }
    }
}

/// Episodes a trained policy plays at once in [`evaluate_policy`]: 128
/// episodes' robots make batches that are packed (measured, BENCHMARKS.md:
/// 500 episodes of 5r5h10p 1.3x faster than 32 at a time).
pub const EVAL_WIDTH: usize = 128;

/// Seeds per task of [`evaluate_policy`]: each task plays its seeds in
/// lockstep at [`EVAL_WIDTH`] on one worker thread.
pub const EVAL_CHUNK: usize = 128;

/// A [`LearnedController`] packs batches from this many rows on (measured
/// at [`EVAL_WIDTH`]: 9 % faster than from `PACK_MIN_ROWS`, so that the
/// batches stay packed as episodes end). Training's validation (8 episodes
/// by default: 24–40 rows on the shipped configs) stays below it; the
/// training rollouts keep `PACK_MIN_ROWS`. Packing changes no value.
pub const INFER_PACK_MIN_ROWS: usize = 64;

/// A trained policy's greedy play of the episodes of `seeds` (`hsam eval
/// --checkpoint`, `hsam reproduce`, the learning benchmark), on the CPU.
/// The seeds are cut into chunks of [`EVAL_CHUNK`]; each chunk is played on
/// a worker of `pool` with its own copy of the network,
/// [`EVAL_WIDTH`] episodes in lockstep (one batched inference call per step).
/// libtorch is set to one intra-op thread here, so the results (in seed
/// order) depend only on the config, the seeds and the weights, not on the
/// number of workers.
pub fn evaluate_policy(
    policy: &LoadedPolicy,
    cfg: &hsam_sim::SimConfig,
    seeds: &[u64],
    pool: &rayon::ThreadPool,
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<hsam_eval::EpisodeMetrics>, TrainError> {
    tch::set_num_threads(1);
    let prototype = Mutex::new(policy.try_clone()?);
    let spare: Mutex<Vec<LoadedPolicy>> = Mutex::new(Vec::new());
    let play = |chunk: &[u64]| {
        let copy = spare.lock().unwrap_or_else(PoisonError::into_inner).pop();
        let copy = match copy {
            Some(c) => c,
            None => prototype.lock().unwrap_or_else(PoisonError::into_inner).try_clone()?,
        };
        let mut ctrl = LearnedController::new(&copy.net, ActionMode::Deterministic, Device::Cpu).with_local(copy.local.clone());
        let played = hsam_eval::evaluate_lockstep(cfg, &mut ctrl, chunk, EVAL_WIDTH, tick);
        spare.lock().unwrap_or_else(PoisonError::into_inner).push(copy);
        Ok(played?)
    };
    let chunks: Vec<Result<Vec<hsam_eval::EpisodeMetrics>, TrainError>> = pool.install(|| seeds.par_chunks(EVAL_CHUNK).map(play).collect());
    let mut out = Vec::with_capacity(seeds.len());
    for c in chunks {
        out.extend(c?);
    }
    Ok(out)
}

impl Controller for LearnedController<'_> {
    fn reset(&mut self, env: &Env, seed: u64) -> Result<(), ControllerError> {
        BatchController::reset(self, 0, env, seed)
    }

    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError> {
        BatchController::act(self, &[(0, env)], std::slice::from_mut(action))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A POI the observation masked stays masked even where the env would
    /// now allow it (its holder switched away on this step), and a robot
    /// with nothing legal left gets no row (no uniform draw over masked ones).
    #[test]
    fn legal_logits_keep_the_observations_mask() {
        let cfg: hsam_sim::SimConfig =
            toml::from_str("name = \"t\"\ntime_limit = 30.0\nrobots = { count = 2 }\nhumans = { count = 0 }\npois = { count = 2 }\n")
                .unwrap();
        let env = Env::new(cfg, 0).unwrap();
        let mut a = Action::zeros(2);
        a.targets[0] = Some(0);
        let masked = MASKED_LOGIT as f32;
        assert_eq!(legal_logits(&env, 1, &a, &[0.5, 1.5]), Some(vec![masked, 1.5]));
        assert_eq!(legal_logits(&env, 1, &a, &[0.5, masked]), None);
        assert_eq!(legal_logits(&env, 0, &Action::zeros(2), &[masked, 2.0]), Some(vec![masked, 2.0]));
    }

    #[test]
    fn masked_entries_are_never_sampled() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let logits = [-1e9, 0.0, 1.0, -1e9];
        let mut counts = [0; 4];
        for _ in 0..2000 {
            counts[sample_categorical(&logits, &mut rng)] += 1;
        }
        assert_eq!((counts[0], counts[3]), (0, 0));
        // p(2) = e / (1 + e) ≈ 0.731
        let p2 = f64::from(counts[2]) / 2000.0;
        assert!((p2 - 0.731).abs() < 0.04, "{p2}");
        assert_eq!(argmax(&logits), 2);
    }
}
