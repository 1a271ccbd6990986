//! Training hyper-parameters (`[train]` in an experiment file). Defaults: the
//! paper's values where it gives them (lr 5e-4, PPO epochs 5, clip 0.2,
//! entropy 0.01, 1e7 steps), marlbenchmark/on-policy's elsewhere.

use serde::{Deserialize, Serialize};

use hsam_baselines::planner::OrcaPlannerConfig;
use hsam_sim::SimConfig;

use crate::controller::Local;
use crate::imitate::ImitationConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment steps to train for, summed over parallel envs (paper: 1e7).
    #[serde(default = "d_total")]
    pub total_steps: u64,
    /// Parallel environments per rollout. 32 (× 128 steps: ~8–14 episodes end
    /// per update on 3r5h10p) learned better than 8 and 64 at equal env steps
    /// on the validation split (results/recipe/README.md).
    #[serde(default = "d_envs")]
    pub num_envs: usize,
    /// Steps per environment per rollout.
    #[serde(default = "d_steps")]
    pub num_steps: usize,
    /// Adam learning rate, actors and critics (paper: 5e-4).
    #[serde(default = "d_lr")]
    pub learning_rate: f64,
    /// Anneal the learning rate linearly from `learning_rate` to 0 over
    /// `total_steps` (CleanRL's `anneal_lr`; default off: the paper gives a
    /// constant 5e-4). Each iteration's rate follows from the env steps
    /// before it, so `--steps` on resume re-stretches what is left.
    #[serde(default)]
    pub anneal_lr: bool,
    /// Adam epsilon.
    #[serde(default = "d_adam_eps")]
    pub adam_eps: f64,
    /// PPO epochs per rollout (paper: 5).
    #[serde(default = "d_epochs")]
    pub update_epochs: usize,
    /// Minibatches per epoch.
    #[serde(default = "d_minibatches")]
    pub num_minibatches: usize,
    /// Whether to bootstrap V(s_T) at the time limit. The paper makes t_max a
    /// reward case (−100), so by default it ends the return like a termination.
    #[serde(default)]
    pub bootstrap_time_limit: bool,
    /// Discount γ.
    #[serde(default = "d_gamma")]
    pub gamma: f64,
    /// GAE λ.
    #[serde(default = "d_lambda")]
    pub gae_lambda: f64,
    /// GAE λ of the macro level, per decision (a decision spans tens of env
    /// steps); absent: `gae_lambda`. Smaller values make the macro returns
    /// lean on the macro critic's value at the next decision sooner
    /// (results/macro-critic/README.md).
    #[serde(default)]
    pub macro_gae_lambda: Option<f64>,
    /// The ring (m) robots start on in training episodes only (the rollout's
    /// envs), in place of `sim.robots.start_ring_radius`: a curriculum that
    /// starts robots among the pedestrians more often (results/encounters/README.md).
    /// Validation, evaluation, the imitation warm start's demonstrations and
    /// the checkpoint's sim config keep the sim's ring. Absent: the sim's.
    #[serde(default)]
    pub start_ring_radius: Option<f64>,
    /// PPO ratio clip ε (paper: 0.2).
    #[serde(default = "d_clip")]
    pub clip_coef: f64,
    /// Entropy coefficient κ (paper: 0.01).
    #[serde(default = "d_ent")]
    pub ent_coef: f64,
    /// Entropy coefficient of the local (velocity) level alone, when it
    /// should differ from `ent_coef` (which then applies to the macro level
    /// only). Unset: `ent_coef` for both, as in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub local_ent_coef: Option<f64>,
    /// Value-loss coefficient.
    #[serde(default = "d_vf")]
    pub vf_coef: f64,
    /// Clip of the value change ε' (normalised units).
    #[serde(default = "d_clip")]
    pub value_clip: f64,
    /// Huber threshold δ of the value loss.
    #[serde(default = "d_huber")]
    pub huber_delta: f64,
    /// Global gradient-norm clip.
    #[serde(default = "d_grad")]
    pub max_grad_norm: f64,
    /// Write a checkpoint every this many iterations (and at the end).
    #[serde(default = "d_ckpt")]
    pub checkpoint_every: u64,
    /// Validation episodes (allocation and social score) per logged iteration.
    #[serde(default = "d_val")]
    pub validation_episodes: usize,
    /// Validate every this many iterations.
    #[serde(default = "d_val_every")]
    pub validate_every: u64,
    /// libtorch intra-op threads.
    #[serde(default = "d_threads")]
    pub threads: i32,
    /// Behaviour cloning for `hsam train --init imitate:METHOD`.
    #[serde(default)]
    pub imitation: ImitationConfig,
    /// An ORCA safety layer between the local head and the env (`[train.shield]`,
    /// ours, not in the paper): each robot moves at the velocity closest to
    /// the one its policy sampled that ORCA deems collision-free against
    /// pedestrians and the other robots. PPO keeps the sampled velocity as
    /// the action (the shield is part of the env the policy learns in), and
    /// the trained policy is evaluated with the same shield. Absent: the
    /// paper's method, the local head's velocity goes to the env as it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shield: Option<OrcaPlannerConfig>,
    /// A demonstrator's velocities kept in the PPO loss (`[train.guide]`,
    /// ours, not in the paper): the decaying behaviour-cloning term of DAPG
    /// (Rajeswaran et al., 2018) on the local level. Absent: the paper's loss.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guide: Option<GuideConfig>,
}

/// `[train.guide]`: at iteration k (from 1) the loss adds
/// `weight · decay^(k−1)` times the mean squared distance, in units of
/// v_pref², between the local head's mean velocity and ORCA's velocity at
/// the same state towards the robot's current target (Greedy-ORCA's local
/// planner, `orca`). RL alone gives the heading a weak signal (½ · progress
/// per step, a few per cent of the reward between 0° and 15°:
/// results/squash/README.md), and the learned policies drive up to 22° off
/// their targets in free space (results/identity/README.md); the
/// demonstrator's velocity is a direct signal, which `decay` hands back to RL.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuideConfig {
    /// The term's weight at the first iteration.
    pub weight: f64,
    /// The weight's factor per iteration, in (0, 1]; 1 keeps it constant.
    #[serde(default = "d_decay")]
    pub decay: f64,
    /// The demonstrating planner.
    #[serde(default)]
    pub orca: OrcaPlannerConfig,
}

fn d_decay() -> f64 {
    1.0
}

impl GuideConfig {
    /// The term's weight at iteration `k` (from 1).
    pub fn weight_at(&self, k: u64) -> f64 {
        self.weight * self.decay.powf(k.saturating_sub(1) as f64)
    }
}

fn d_total() -> u64 {
    10_000_000
}
fn d_envs() -> usize {
    32
}
fn d_steps() -> usize {
    128
}
fn d_lr() -> f64 {
    5e-4
}
fn d_adam_eps() -> f64 {
    1e-5
}
fn d_epochs() -> usize {
    5
}
fn d_minibatches() -> usize {
    4
}
fn d_gamma() -> f64 {
    0.99
}
fn d_lambda() -> f64 {
    0.95
}
fn d_clip() -> f64 {
    0.2
}
fn d_ent() -> f64 {
    0.01
}
fn d_vf() -> f64 {
    1.0
}
fn d_huber() -> f64 {
    10.0
}
fn d_grad() -> f64 {
    10.0
}
fn d_ckpt() -> u64 {
    10
}
fn d_val() -> usize {
    8
}
fn d_val_every() -> u64 {
    5
}
fn d_threads() -> i32 {
    2
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            total_steps: d_total(),
            num_envs: d_envs(),
            num_steps: d_steps(),
            learning_rate: d_lr(),
            anneal_lr: false,
            adam_eps: d_adam_eps(),
            update_epochs: d_epochs(),
            num_minibatches: d_minibatches(),
            bootstrap_time_limit: false,
            gamma: d_gamma(),
            gae_lambda: d_lambda(),
            macro_gae_lambda: None,
            start_ring_radius: None,
            clip_coef: d_clip(),
            ent_coef: d_ent(),
            local_ent_coef: None,
            vf_coef: d_vf(),
            value_clip: d_clip(),
            huber_delta: d_huber(),
            max_grad_norm: d_grad(),
            checkpoint_every: d_ckpt(),
            validation_episodes: d_val(),
            validate_every: d_val_every(),
            threads: d_threads(),
            imitation: ImitationConfig::default(),
            shield: None,
            guide: None,
        }
    }
}

/// A training value out of range; names the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: expected {expected}, got {got}")]
pub struct TrainConfigError {
    pub field: String,
    pub expected: &'static str,
    pub got: String,
}

impl TrainConfig {
    /// The sim config of the rollout's envs: `sim` with [`TrainConfig::start_ring_radius`]
    /// applied, validated like any sim config (the ring must fit the robots and the world).
    pub fn rollout_sim(&self, sim: &SimConfig) -> Result<SimConfig, TrainConfigError> {
        let Some(r) = self.start_ring_radius else { return Ok(sim.clone()) };
        let mut rollout = sim.clone();
        rollout.robots.start_ring_radius = r;
        rollout.validate().map_err(|e| TrainConfigError {
            field: "start_ring_radius".to_string(),
            expected: "a start ring that sim.robots.start_ring_radius could be",
            got: format!("{r} (as sim.{e})"),
        })?;
        Ok(rollout)
    }

    pub fn validate(&self) -> Result<(), TrainConfigError> {
        let e = |field: &str, expected, got: &dyn std::fmt::Display| {
            Err(TrainConfigError { field: field.to_string(), expected, got: got.to_string() })
        };
        for (f, v) in [
            ("total_steps", self.total_steps),
            ("num_envs", self.num_envs as u64),
            ("num_steps", self.num_steps as u64),
            ("update_epochs", self.update_epochs as u64),
            ("num_minibatches", self.num_minibatches as u64),
            ("checkpoint_every", self.checkpoint_every),
            ("validate_every", self.validate_every),
        ] {
            if v == 0 {
                return e(f, "at least 1", &v);
            }
        }
        // Sizes that can only be mistakes (past them a run would not fit in memory or time).
        for (f, v, max) in [
            ("num_envs", self.num_envs, 4096),
            ("num_steps", self.num_steps, 100_000),
            ("update_epochs", self.update_epochs, 1000),
            ("num_minibatches", self.num_minibatches, 100_000),
            ("validation_episodes", self.validation_episodes, 100_000),
            ("imitation.episodes", self.imitation.episodes, 1_000_000),
            ("imitation.epochs", self.imitation.epochs, 10_000),
            ("imitation.batch_size", self.imitation.batch_size, 1_000_000),
            ("imitation.dagger_rounds", self.imitation.dagger_rounds, 100),
        ] {
            if v > max {
                return Err(TrainConfigError {
                    field: f.to_string(),
                    expected: "a value within its bound",
                    got: format!("{v} (bound {max})"),
                });
            }
        }
        for (f, v) in [
            ("learning_rate", self.learning_rate),
            ("adam_eps", self.adam_eps),
            ("clip_coef", self.clip_coef),
            ("value_clip", self.value_clip),
            ("huber_delta", self.huber_delta),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return e(f, "a finite number > 0", &v);
            }
        }
        for (f, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda), ("macro_gae_lambda", self.macro_gae_lambda.unwrap_or(0.0))] {
            if !(0.0..=1.0).contains(&v) {
                return e(f, "a number in [0, 1]", &v);
            }
        }
        for (f, v) in [("ent_coef", self.ent_coef), ("local_ent_coef", self.local_ent_coef.unwrap_or(0.0)), ("vf_coef", self.vf_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return e(f, "a finite number >= 0", &v);
            }
        }
        if self.threads < 1 {
            return e("threads", "at least 1", &self.threads);
        }
        let im = &self.imitation;
        for (f, v) in [("imitation.episodes", im.episodes), ("imitation.epochs", im.epochs), ("imitation.batch_size", im.batch_size)] {
            if v == 0 {
                return e(f, "at least 1", &v);
            }
        }
        if !(im.learning_rate.is_finite() && im.learning_rate > 0.0) {
            return e("imitation.learning_rate", "a finite number > 0", &im.learning_rate);
        }
        if !(0.0..1.0).contains(&im.held_out) {
            return e("imitation.held_out", "a share in [0, 1)", &im.held_out);
        }
        if let Some(Err((f, expected, v))) = self.shield.as_ref().map(OrcaPlannerConfig::check) {
            return e(&format!("shield.{f}"), expected, &v);
        }
        if let Some(g) = &self.guide {
            if !(g.weight.is_finite() && g.weight > 0.0) {
                return e("guide.weight", "a finite number > 0", &g.weight);
            }
            if !(g.decay > 0.0 && g.decay <= 1.0) {
                return e("guide.decay", "a number in (0, 1]", &g.decay);
            }
            if let Err((f, expected, v)) = g.orca.check() {
                return e(&format!("guide.orca.{f}"), expected, &v);
            }
        }
        Ok(())
    }

    /// Where the velocities of a policy trained with this config come from:
    /// its local head, through the shield when there is one.
    pub fn local(&self) -> Local {
        self.shield.clone().map_or(Local::Policy, Local::Shield)
    }
}
