//! MAPPO for the Dec-POSMDP (paper §IV-C, Algorithm 1). [`Trainer::iterate`]
//! sequences the stages in the order of the algorithm:
//!
//! - 1, the rollout (`rollout.rs`): `num_envs` envs × `num_steps` steps,
//!   local transitions per step, semi-MDP macro transitions per decision;
//! - 2–3, advantages (`update.rs`): GAE on both levels (termination and the
//!   time limit end a return, see [`episode_end`]), value normalisation,
//!   advantage normalisation over active agents;
//! - 4, the PPO update (`update.rs`): `update_epochs` epochs over shuffled
//!   minibatches, clipped surrogate + entropy bonus + clipped Huber value
//!   loss, both levels, one Adam step per minibatch.
//!
//! A macro transition still open at the end of a rollout completes in a
//! later one, so its log-probability may be one update old (PPO's ratio then
//! corrects towards the behaviour policy).
//!
//! Every random draw (scenario seeds, actions, minibatch order) comes from
//! the trainer's ChaCha8 stream: a run is reproducible for a seed, on one
//! device and thread count.

use std::collections::VecDeque;
use std::time::Instant;

use hsam_baselines::OrcaPlanner;
use hsam_eval::{Split, scenario_seed};
use hsam_policy::{ActorCritic, InputScales, Laps, LearnedMethod, PolicyConfig};
use hsam_sim::obs::ObsLayout;
use hsam_sim::{SimConfig, SimError, StepOutcome};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::config::TrainConfig;
use crate::gae::End;
use crate::imitate::ImitationReport;
use crate::rollout::{Slot, SlotState};
use crate::value_norm::ValueNorm;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Sim(#[from] SimError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("iteration {iteration}: the loss is not finite ({what}); stopping, the last checkpoint is the last good state")]
    NonFinite { iteration: u64, what: String },
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("config: {0}")]
    Config(String),
    #[error("{0}")]
    Eval(#[from] hsam_eval::EvalError),
}

/// PPO diagnostics of one level (local or macro), averaged over minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LevelStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    /// Of the critic's values (before the update) for the GAE returns.
    pub explained_variance: f64,
}

impl LevelStats {
    /// One minibatch's losses (explained variance is filled in per update).
    pub(crate) fn of_losses(policy_loss: &Tensor, value_loss: &Tensor, entropy: &Tensor, approx_kl: f64, clipfrac: f64) -> Self {
        Self {
            policy_loss: policy_loss.double_value(&[]),
            value_loss: value_loss.double_value(&[]),
            entropy: entropy.double_value(&[]),
            approx_kl,
            clipfrac,
            explained_variance: f64::NAN,
        }
    }

    pub(crate) fn add(&mut self, o: &LevelStats) {
        self.policy_loss += o.policy_loss;
        self.value_loss += o.value_loss;
        self.entropy += o.entropy;
        self.approx_kl += o.approx_kl;
        self.clipfrac += o.clipfrac;
    }
    pub(crate) fn scaled(mut self, k: f64) -> Self {
        self.policy_loss *= k;
        self.value_loss *= k;
        self.entropy *= k;
        self.approx_kl *= k;
        self.clipfrac *= k;
        self
    }
}

/// What one iteration measured.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationStats {
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    /// Episodes that ended during this iteration's rollout.
    pub episodes_ended: u64,
    /// Mean team return of episodes finished in the last 100.
    pub mean_return: f64,
    pub local: LevelStats,
    pub macro_level: LevelStats,
    /// Standard deviation of the local-action Gaussian (m/s, mean of x and y).
    pub local_std: f64,
    pub macro_samples: usize,
    /// The local critic's explained variance for the macro returns, at the decision states
    /// (NaN without decisions); beside `macro_level.explained_variance`, whether the macro
    /// critic or its target is what fits badly.
    #[serde(default)]
    pub macro_explained_variance_by_local: f64,
    pub sps: f64,
    pub rollout_s: f64,
    pub update_s: f64,
    /// Matrix-product FLOPs of the update, when counting is enabled on this
    /// thread (`hsam_policy::profile::flops`; `hsam bench train`), else 0.
    #[serde(default)]
    pub update_flop: u64,
    /// The hypergraph diffusion's iterations in the rollout's inference calls
    /// (one call per step; iterations until every row of the step converged or
    /// K_max); zero calls for MLP-SAMARL, which has no diffusion.
    #[serde(default)]
    pub diffusion_iterations: DiffusionIterations,
    /// `[train.guide]`'s weight this iteration and its term (mean squared
    /// distance to the demonstrated velocity, v_pref² units, averaged over
    /// minibatches); `None` without a guide.
    #[serde(default)]
    pub guide_weight: Option<f64>,
    #[serde(default)]
    pub guide_loss: Option<f64>,
}

/// Iterations of the diffusion over a rollout's inference calls.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiffusionIterations {
    /// Inference calls that ran the diffusion.
    pub calls: u64,
    /// Iterations summed over those calls.
    pub total: u64,
    /// The most iterations of one call.
    pub max: u64,
}

impl DiffusionIterations {
    /// Counts one call's `iterations` (0: the policy has no diffusion, not counted).
    pub fn add(&mut self, iterations: i64) {
        let Ok(k) = u64::try_from(iterations) else { return };
        if k > 0 {
            self.calls += 1;
            self.total += k;
            self.max = self.max.max(k);
        }
    }

    /// Iterations per call (`None` without calls).
    pub fn mean(&self) -> Option<f64> {
        (self.calls > 0).then(|| self.total as f64 / self.calls as f64)
    }
}

/// Everything about a run that is not a tensor (saved as JSON beside the weights).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub method: LearnedMethod,
    pub seed: u64,
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub next_scenario: u64,
    pub adam_steps: i64,
    /// The ChaCha8 stream position: (seed words, stream, word position).
    pub rng_seed: [u8; 32],
    pub rng_stream: u64,
    pub rng_word_pos: u128,
    pub local_norm: ValueNorm,
    pub macro_norm: ValueNorm,
    pub recent_returns: Vec<f64>,
    /// The imitation warm start the run began with (`hsam train --init imitate:M`).
    #[serde(default)]
    pub imitation: Option<ImitationReport>,
    /// The episodes in progress, one per env, so that they continue across a
    /// checkpoint; empty: a resumed run starts fresh episodes.
    #[serde(default)]
    pub open_episodes: Vec<SlotState>,
}

pub struct Trainer {
    pub sim: SimConfig,
    /// The rollout envs' config: `sim` with `train.start_ring_radius` applied.
    pub(crate) rollout_sim: SimConfig,
    pub policy: PolicyConfig,
    pub train: TrainConfig,
    pub method: LearnedMethod,
    pub seed: u64,
    pub device: Device,
    pub vs: VarStore,
    pub net: ActorCritic,
    pub(crate) layout: ObsLayout,
    pub(crate) opt: Adam,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) slots: Vec<Slot>,
    pub(crate) local_norm: ValueNorm,
    pub(crate) macro_norm: ValueNorm,
    /// The imitation warm start this run began with, if any.
    pub imitation: Option<ImitationReport>,
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub(crate) next_scenario: u64,
    pub(crate) recent_returns: VecDeque<f64>,
    /// Stage timings (`hsam bench train --profile`); off unless enabled.
    pub laps: Laps,
    /// The ORCA safety layer of `[train.shield]`, if any.
    pub(crate) shield: Option<OrcaPlanner>,
    /// The demonstrating planner of `[train.guide]`, if any.
    pub(crate) guide: Option<OrcaPlanner>,
}

impl Trainer {
    /// A fresh run. Training scenarios come from [`Split::Train`] seeds of
    /// `seed`, so they never coincide with evaluation scenarios.
    pub fn new(
        sim: SimConfig,
        policy: PolicyConfig,
        train: TrainConfig,
        method: LearnedMethod,
        seed: u64,
        device: Device,
    ) -> Result<Self, TrainError> {
        tch::set_num_threads(train.threads);
        let rollout_sim = train.rollout_sim(&sim).map_err(|e| TrainError::Config(format!("train.{e}")))?;
        let layout = ObsLayout::new(&sim);
        let (vs, net) = hsam_policy::init::seeded(seed as i64, || {
            let vs = VarStore::new(device);
            let net = ActorCritic::new(&vs.root(), method, &policy, &layout, InputScales::new(&sim));
            (vs, net)
        });
        let opt = Adam::new(&vs, train.learning_rate, train.adam_eps);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(7);
        let shield = train.shield.clone().map(OrcaPlanner::new);
        let guide = train.guide.as_ref().map(|g| OrcaPlanner::new(g.orca.clone()));
        let mut t = Self {
            sim,
            rollout_sim,
            policy,
            train,
            method,
            seed,
            device,
            vs,
            net,
            layout,
            opt,
            rng,
            slots: Vec::new(),
            local_norm: ValueNorm::default(),
            macro_norm: ValueNorm::default(),
            iteration: 0,
            env_steps: 0,
            episodes: 0,
            next_scenario: 0,
            recent_returns: VecDeque::new(),
            imitation: None,
            laps: Laps::default(),
            shield,
            guide,
        };
        t.reset_envs()?;
        Ok(t)
    }

    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    fn reset_envs(&mut self) -> Result<(), TrainError> {
        self.slots.clear();
        for _ in 0..self.train.num_envs {
            let s = self.new_slot()?;
            self.slots.push(s);
        }
        Ok(())
    }

    pub(crate) fn next_seed(&mut self) -> u64 {
        let s = scenario_seed(Split::Train, self.seed, self.next_scenario);
        self.next_scenario += 1;
        s
    }

    /// One iteration of Algorithm 1: rollout, advantages, PPO update.
    pub fn iterate(&mut self) -> Result<IterationStats, TrainError> {
        self.iteration += 1;
        let start = Instant::now();
        self.opt.lr = learning_rate(&self.train, self.env_steps);
        // 1. Rollout (rollout.rs).
        let (episodes_ended, diffusion_iterations) = self.rollout()?;
        let rollout_s = start.elapsed().as_secs_f64();
        // 2.–3. Advantages and returns (update.rs).
        let batch = self.advantages()?;
        // 4. PPO update (update.rs).
        let (update_start, flop_start) = (Instant::now(), hsam_policy::profile::flops::total());
        let (local, macro_level, guide_loss) = self.update(&batch)?;
        let update_s = update_start.elapsed().as_secs_f64();
        let update_flop = hsam_policy::profile::flops::total() - flop_start;
        let local_std = tch::no_grad(|| self.net.actor_log_std().exp().mean(Kind::Float).double_value(&[]));
        let steps = (self.train.num_envs * self.train.num_steps) as f64;
        Ok(IterationStats {
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes: self.episodes,
            episodes_ended,
            mean_return: if self.recent_returns.is_empty() {
                f64::NAN
            } else {
                self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64
            },
            local,
            macro_level,
            local_std,
            macro_samples: batch.macros.len(),
            macro_explained_variance_by_local: batch.ev_macro_by_local,
            sps: steps / start.elapsed().as_secs_f64(),
            rollout_s,
            update_s,
            update_flop,
            diffusion_iterations,
            guide_weight: self.guide_weight(),
            guide_loss,
        })
    }

    /// `[train.guide]`'s weight at this iteration, if there is a guide.
    pub(crate) fn guide_weight(&self) -> Option<f64> {
        self.train.guide.as_ref().map(|g| g.weight_at(self.iteration))
    }

    /// The non-tensor state (for checkpoints).
    pub fn state(&self) -> TrainState {
        TrainState {
            method: self.method,
            seed: self.seed,
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes: self.episodes,
            next_scenario: self.next_scenario,
            adam_steps: self.opt.steps,
            rng_seed: self.rng.get_seed(),
            rng_stream: self.rng.get_stream(),
            rng_word_pos: self.rng.get_word_pos(),
            local_norm: self.local_norm.clone(),
            macro_norm: self.macro_norm.clone(),
            recent_returns: self.recent_returns.iter().copied().collect(),
            imitation: self.imitation.clone(),
            open_episodes: self.slots.iter().map(Slot::state).collect(),
        }
    }

    /// Weights and optimiser moments as named tensors (for checkpoints).
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().map(|(k, t)| (format!("{MODEL_PREFIX}{k}"), t)).collect();
        v.extend(self.opt.state());
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Restores a run from [`Trainer::state`] and [`Trainer::tensors`],
    /// including the episodes in progress, so a resumed run continues
    /// exactly as the uninterrupted run does (a state without episodes, as
    /// older checkpoints have, starts fresh ones at the saved scenario counter).
    pub fn restore(&mut self, state: &TrainState, tensors: &[(String, Tensor)]) -> Result<(), TrainError> {
        if state.method != self.method {
            return Err(TrainError::Checkpoint(format!("the checkpoint is of method {}, not {}", state.method.name(), self.method.name())));
        }
        load_weights(&self.vs, tensors)?;
        self.opt.load_state(tensors, state.adam_steps).map_err(TrainError::Checkpoint)?;
        self.iteration = state.iteration;
        self.env_steps = state.env_steps;
        self.episodes = state.episodes;
        self.local_norm = state.local_norm.clone();
        self.macro_norm = state.macro_norm.clone();
        self.recent_returns = state.recent_returns.iter().copied().collect();
        self.imitation = state.imitation.clone();
        self.rng = ChaCha8Rng::from_seed(state.rng_seed);
        self.rng.set_stream(state.rng_stream);
        self.rng.set_word_pos(state.rng_word_pos);
        self.next_scenario = state.next_scenario;
        if state.open_episodes.is_empty() {
            self.reset_envs()?;
        } else if state.open_episodes.len() != self.train.num_envs {
            return Err(TrainError::Checkpoint(format!(
                "{} saved episodes for num_envs = {}",
                state.open_episodes.len(),
                self.train.num_envs
            )));
        } else {
            self.slots = state.open_episodes.iter().map(|e| Slot::from_state(&self.rollout_sim, e)).collect::<Result<_, _>>()?;
        }
        Ok(())
    }
}

/// Copies the checkpoint's `model.*` tensors into `vs`, naming every
/// missing, extra or mis-shaped weight.
fn load_weights(vs: &VarStore, tensors: &[(String, Tensor)]) -> Result<(), TrainError> {
    let vars = vs.variables();
    for (name, var) in &vars {
        let key = format!("{MODEL_PREFIX}{name}");
        let t = tensors
            .iter()
            .find(|(n, _)| *n == key)
            .map(|(_, t)| t)
            .ok_or_else(|| TrainError::Checkpoint(format!("weight `{name}` is missing (another method or config shape?)")))?;
        if t.size() != var.size() {
            return Err(TrainError::Checkpoint(format!(
                "weight `{name}` has shape {:?} in the checkpoint, {:?} for this config",
                t.size(),
                var.size()
            )));
        }
        let mut v = var.shallow_clone();
        tch::no_grad(|| v.copy_(t));
    }
    if let Some((n, _)) = tensors.iter().find(|(n, _)| n.strip_prefix(MODEL_PREFIX).is_some_and(|k| !vars.contains_key(k))) {
        return Err(TrainError::Checkpoint(format!(
            "the checkpoint has weight `{n}` that this model lacks (another method or config shape?)"
        )));
    }
    Ok(())
}

/// Whether a finished episode's last transition is bootstrapped for robot
/// `robot`: at the time limit only under `bootstrap_time_limit` (else the
/// paper's −100 case ends the return), and for a bystander of a teammate's
/// crash under `collision_sharing = "collider_bootstrap"`.
pub fn bootstraps(outcome: &StepOutcome, train: &TrainConfig, robot: usize) -> bool {
    (outcome.truncated && train.bootstrap_time_limit) || outcome.bystanders.get(robot).copied().unwrap_or(false)
}

/// How robot `robot`'s last transition of a finished episode is valued: a
/// truncation bootstrapped from `final_value()`, the critic's value of the
/// state where the episode was cut, where [`bootstraps`]; else the return ends.
pub fn episode_end(outcome: &StepOutcome, train: &TrainConfig, robot: usize, final_value: impl FnOnce() -> f32) -> End {
    if bootstraps(outcome, train, robot) { End::Truncated(final_value()) } else { End::Terminated }
}

/// Checkpoint metadata (`checkpoint.json`); the tensors live beside it in
/// `checkpoint.safetensors` (weights as `model.*`, Adam moments as `adam.*`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Format version of this file.
    pub format: u32,
    pub sim: SimConfig,
    pub policy: PolicyConfig,
    pub train: TrainConfig,
    pub state: TrainState,
    /// SHA-256 (hex) of the `checkpoint.safetensors` saved with this file,
    /// checked on load: the two files are renamed one after the other, so a
    /// kill between the renames would otherwise pair new weights with old
    /// metadata silently. Absent in checkpoints saved before it (not checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_sha256: Option<String>,
}

/// Current checkpoint format. Format 3 added `policy.poi_tokens`,
/// `policy.precision` and `policy.diffusion.gradient` (same weights); format
/// 4 `sim.decisions.exclusive_targets`.
pub const CHECKPOINT_FORMAT: u32 = 4;

impl CheckpointMeta {
    /// The metadata in the current format, keeping what older formats
    /// computed (the new fields' defaults would silently change what their
    /// weights do): format 2 had no POI-token, precision or
    /// diffusion-gradient choice (POI tokens with history, unrolled
    /// gradients, fp32); formats 2 and 3 let robots share a target.
    pub fn upgraded(&self) -> Result<CheckpointMeta, TrainError> {
        let mut meta = self.clone();
        match meta.format {
            CHECKPOINT_FORMAT => {}
            2 | 3 => {
                if meta.format == 2 {
                    meta.policy = meta.policy.paper_literal();
                }
                meta.sim.decisions.exclusive_targets = false;
                meta.format = CHECKPOINT_FORMAT;
            }
            f => return Err(TrainError::Checkpoint(format!("format {f} is not supported (expected 2 to {CHECKPOINT_FORMAT})"))),
        }
        Ok(meta)
    }
}

impl Trainer {
    pub fn checkpoint_meta(&self) -> CheckpointMeta {
        CheckpointMeta {
            format: CHECKPOINT_FORMAT,
            sim: self.sim.clone(),
            policy: self.policy.clone(),
            train: self.train.clone(),
            state: self.state(),
            weights_sha256: None,
        }
    }

    /// A trainer that continues the run saved in (`meta`, `tensors`).
    pub fn resume(meta: &CheckpointMeta, tensors: &[(String, Tensor)], device: Device) -> Result<Self, TrainError> {
        let meta = &meta.upgraded()?;
        let mut t = Self::new(meta.sim.clone(), meta.policy.clone(), meta.train.clone(), meta.state.method, meta.state.seed, device)?;
        t.restore(&meta.state, tensors)?;
        Ok(t)
    }
}

/// The prefix of the network's weights among a checkpoint's tensors (the
/// others are optimizer moments and training state).
pub const MODEL_PREFIX: &str = "model.";

/// A trained policy loaded for inference.
pub struct LoadedPolicy {
    pub vs: VarStore,
    pub net: ActorCritic,
    pub meta: CheckpointMeta,
    /// Where its velocities come from when it is evaluated (default: as
    /// trained, its local head, through its shield if it was trained with one).
    pub local: crate::controller::Local,
}

impl LoadedPolicy {
    /// Builds the network the checkpoint describes and loads its weights;
    /// every mismatch is named.
    pub fn new(meta: CheckpointMeta, tensors: &[(String, Tensor)], device: Device) -> Result<Self, TrainError> {
        let meta = meta.upgraded()?;
        meta.sim.validate().map_err(|e| TrainError::Checkpoint(format!("its sim config: {e}")))?;
        meta.policy.validate().map_err(|e| TrainError::Checkpoint(format!("its policy config: {e}")))?;
        let layout = ObsLayout::new(&meta.sim);
        let (vs, net) = hsam_policy::init::unseeded(|| {
            let vs = VarStore::new(device);
            let net = ActorCritic::new(&vs.root(), meta.state.method, &meta.policy, &layout, InputScales::new(&meta.sim));
            (vs, net)
        });
        load_weights(&vs, tensors)?;
        let local = meta.train.local();
        Ok(Self { vs, net, meta, local })
    }

    /// Another copy of the network with its own weights (same values,
    /// ablation switch and velocity source), e.g. for another thread.
    pub fn try_clone(&self) -> Result<Self, TrainError> {
        let layout = ObsLayout::new(&self.meta.sim);
        let (mut vs, mut net) = hsam_policy::init::unseeded(|| {
            let vs = VarStore::new(self.vs.device());
            let net = ActorCritic::new(&vs.root(), self.meta.state.method, &self.meta.policy, &layout, InputScales::new(&self.meta.sim));
            (vs, net)
        });
        vs.copy(&self.vs)?;
        net.ablation = self.net.ablation;
        Ok(Self { vs, net, meta: self.meta.clone(), local: self.local.clone() })
    }
}

/// Adam's learning rate for an iteration that starts after `env_steps`.
fn learning_rate(train: &TrainConfig, env_steps: u64) -> f64 {
    if train.anneal_lr {
        train.learning_rate * (1.0 - env_steps as f64 / train.total_steps.max(1) as f64).max(0.0)
    } else {
        train.learning_rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gae::{Transition, gae};

    #[test]
    fn an_annealed_learning_rate_falls_linearly_to_zero_over_the_budget() {
        let constant = TrainConfig { learning_rate: 4e-4, total_steps: 1000, ..TrainConfig::default() };
        let annealed = TrainConfig { anneal_lr: true, ..constant.clone() };
        for (steps, rate) in [(0, 4e-4), (250, 3e-4), (900, 4e-5), (1000, 0.0), (1200, 0.0)] {
            assert_eq!(learning_rate(&constant, steps), 4e-4);
            assert!((learning_rate(&annealed, steps) - rate).abs() < 1e-12, "{steps}: {}", learning_rate(&annealed, steps));
        }
    }

    #[test]
    fn the_time_limit_ends_the_return_unless_bootstrapping_is_asked_for() {
        let timeout = StepOutcome { truncated: true, rewards: vec![-100.0], ..StepOutcome::default() };
        let collision = StepOutcome { terminated: true, rewards: vec![-100.0], ..StepOutcome::default() };
        let paper = TrainConfig::default();
        assert!(!paper.bootstrap_time_limit);
        let boot = TrainConfig { bootstrap_time_limit: true, ..TrainConfig::default() };
        assert_eq!(episode_end(&timeout, &paper, 0, || 7.0), End::Terminated);
        assert_eq!(episode_end(&timeout, &boot, 0, || 7.0), End::Truncated(7.0));
        assert_eq!(episode_end(&collision, &boot, 0, || 7.0), End::Terminated);
        // A bystander of a teammate's crash (collider_bootstrap) is cut, the collider's return ends.
        let crash = StepOutcome { terminated: true, rewards: vec![5.0, -200.0], bystanders: vec![true, false], ..StepOutcome::default() };
        assert_eq!(episode_end(&crash, &paper, 0, || 7.0), End::Truncated(7.0));
        assert_eq!(episode_end(&crash, &paper, 1, || 7.0), End::Terminated);
        // GAE on the last two steps of an episode cut by the time limit
        // (γ = 0.9, λ = 1): the −100 is the whole story, V(s_T) = 50 is not added.
        let stream = |end| {
            [
                Transition { reward: 1.0, value: 0.0, discount: 0.9, end: End::Continue },
                Transition { reward: -100.0, value: -20.0, discount: 0.9, end },
            ]
        };
        let (adv, ret) = gae(&stream(episode_end(&timeout, &paper, 0, || 50.0)), 0.0, 1.0);
        assert!((adv[1] - (-80.0)).abs() < 1e-4 && (ret[0] - (1.0 - 90.0)).abs() < 1e-4, "{adv:?} {ret:?}");
        let (adv, _) = gae(&stream(episode_end(&timeout, &boot, 0, || 50.0)), 0.0, 1.0);
        assert!((adv[1] - (-80.0 + 45.0)).abs() < 1e-4, "{adv:?}");
    }
}
