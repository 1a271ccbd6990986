//! Imitation warm start (CrowdNav's recipe before RL): demonstrations from a
//! classical method, then behaviour cloning of both heads and regression of
//! both critics on the demonstrations' discounted returns.
//!
//! - Macro head: cross-entropy against the allocator's choice at every
//!   decision step (RTA-SAMARL, whose allocation is not learned, skips it).
//! - Local head: mean squared error of the Gaussian mean against the
//!   planner's velocity (clipped to v_pref, in units of v_pref); the log-std
//!   keeps its initial value, so RL starts with the configured noise.
//! - Critics: the Monte-Carlo return G_t = Σ γ^k r_{t+k} of each robot
//!   (the time limit ends the return, as in the trainer; so does a crash for
//!   its bystanders under `collider_bootstrap`, which the trainer
//!   bootstraps: a Monte-Carlo return has no critic to bootstrap from) normalised by the
//!   trainer's value norms, which are first fitted to those returns. The
//!   macro critic is trained on the decision steps (its value of a decision
//!   state is the same G_t).
//!
//! Demonstration scenarios are training-split seeds of the run's seed at
//! indices from [`DEMO_SCENARIO_OFFSET`] on, so they never coincide with the
//! rollout scenarios, nor with validation or test ones.

use hsam_baselines::{BaselineConfig, Method};
use hsam_eval::{Split, scenario_seed};
use hsam_policy::ObsBatch;
use hsam_policy::model::categorical_log_prob_entropy;
use hsam_sim::obs::{ObsLayout, Observation};
use hsam_sim::{Action, Controller, Env, SimConfig};
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::adam::Adam;
use crate::controller::{ActionMode, LearnedController};
use crate::ppo::huber;
use crate::rollout::{critic_inputs, observations};
use crate::trainer::{TrainError, Trainer};

/// Huber threshold of the critic regression (normalised units): the few
/// collision returns (≈ −250 against ≈ +80) would otherwise dominate it.
const CRITIC_HUBER: f64 = 1.0;

/// Robot-steps whose clearance (surface distance to the nearest other robot
/// or pedestrian) is below this (m) count as "near" in the held-out report:
/// where avoidance happens.
pub const NEAR_CLEARANCE: f64 = 1.0;

/// Scenario indices of demonstrations start here (rollouts count from 0).
pub const DEMO_SCENARIO_OFFSET: u64 = 1 << 40;

/// One robot-step of a demonstration.
pub struct DemoStep {
    pub obs: Observation,
    pub critic: Vec<f32>,
    /// The demonstrator's velocity (m/s), clipped to v_pref.
    pub velocity: [f32; 2],
    /// The demonstrator's macro-action, at decision steps.
    pub target: Option<i64>,
    /// Discounted return from this step on.
    pub ret: f32,
    /// Surface distance to the nearest other robot or pedestrian (m; infinite when alone).
    pub clearance: f32,
}

/// Demonstrations, grouped by episode (for a held-out split).
pub struct Demos {
    pub method: Method,
    pub episodes: Vec<Vec<DemoStep>>,
}

/// Plays `episodes` episodes of `method` and records every robot-step.
pub fn collect(
    sim: &SimConfig,
    baselines: &BaselineConfig,
    method: Method,
    seed: u64,
    episodes: usize,
    gamma: f64,
) -> Result<Demos, TrainError> {
    record(sim, baselines, method, None, seed, 0..episodes as u64, gamma)
}

/// DAgger's data (Ross, Gordon and Bagnell, 2011): episodes driven by
/// `learner`, every robot-step labelled with what `method` would do in
/// that state (the classical methods act from the env's state alone), so
/// the clone is taught in the states its own mistakes lead to. `round` ≥ 1
/// picks scenarios no other round or the demonstrations use.
#[allow(clippy::too_many_arguments)]
pub fn collect_on_learner(
    sim: &SimConfig,
    baselines: &BaselineConfig,
    method: Method,
    learner: &mut dyn Controller,
    seed: u64,
    episodes: usize,
    round: usize,
    gamma: f64,
) -> Result<Demos, TrainError> {
    let first = (round * episodes) as u64;
    record(sim, baselines, method, Some(learner), seed, first..first + episodes as u64, gamma)
}

/// Records the robot-steps of the demonstration scenarios `indices`, labelled
/// by `method`, driven by `driver` (`None`: by `method` itself).
fn record(
    sim: &SimConfig,
    baselines: &BaselineConfig,
    method: Method,
    mut driver: Option<&mut dyn Controller>,
    seed: u64,
    indices: std::ops::Range<u64>,
    gamma: f64,
) -> Result<Demos, TrainError> {
    let layout = ObsLayout::new(sim);
    let n = sim.robots.count;
    let v_max = sim.robots.v_pref;
    let fail = |who: &str, e: &dyn std::fmt::Display| TrainError::Checkpoint(format!("{who} {}: {e}", method.name()));
    let mut out = Vec::with_capacity(indices.clone().count());
    for e in indices {
        let s = scenario_seed(Split::Train, seed, DEMO_SCENARIO_OFFSET + e);
        let mut env = Env::new(sim.clone(), s)?;
        let mut ctrl = method.build(baselines);
        ctrl.reset(&env, s).map_err(|e| fail("demonstrator", &e))?;
        if let Some(d) = driver.as_deref_mut() {
            d.reset(&env, s).map_err(|e| fail("learner imitating", &e))?;
        }
        let mut steps: Vec<Vec<DemoStep>> = (0..n).map(|_| Vec::new()).collect();
        // Step rewards, per robot; turned into discounted returns at the episode's end.
        let mut rewards: Vec<Vec<f64>> = (0..n).map(|_| Vec::new()).collect();
        let (mut action, mut driven) = (Action::zeros(n), Action::zeros(n));
        while !env.is_done() {
            action.clear(n);
            ctrl.act(&env, &mut action).map_err(|e| fail("demonstrator", &e))?;
            let views = observations(&env, &layout).into_iter().zip(critic_inputs(&env, &layout));
            for (i, (robot_steps, (mut o, c))) in steps.iter_mut().zip(views).enumerate() {
                let v = action.velocities[i].clamp_length_max(v_max);
                let target = if o.needs_decision { action.targets[i].map(|t| t as i64) } else { None };
                if target.is_some() {
                    // The other robots' targets after this step (exclusive targets): the
                    // demonstrator's choice is legal under this mask (the env checked it).
                    for (k, legal) in o.action_mask.iter_mut().enumerate() {
                        *legal = env.may_target(i, k, &action);
                    }
                }
                let clearance = clearance(&env, i) as f32;
                robot_steps.push(DemoStep { obs: o, critic: c, velocity: [v.x as f32, v.y as f32], target, ret: 0.0, clearance });
            }
            let outcome = match driver.as_deref_mut() {
                Some(d) => {
                    driven.clear(n);
                    d.act(&env, &mut driven).map_err(|e| fail("learner imitating", &e))?;
                    env.step(&driven)?
                }
                None => env.step(&action)?,
            };
            for (r, &x) in rewards.iter_mut().zip(&outcome.rewards) {
                r.push(x);
            }
        }
        let mut episode = Vec::new();
        for (mut robot_steps, r) in steps.into_iter().zip(rewards) {
            let mut g = 0.0;
            for (s, &r) in robot_steps.iter_mut().zip(&r).rev() {
                g = r + gamma * g;
                s.ret = g as f32;
            }
            episode.append(&mut robot_steps);
        }
        out.push(episode);
    }
    Ok(Demos { method, episodes: out })
}

/// Surface distance from robot `i` to the nearest other robot or pedestrian (m).
fn clearance(env: &Env, i: usize) -> f64 {
    let cfg = env.config();
    let me = env.robots()[i].position;
    let robots = env.robots().iter().enumerate().filter(|&(k, _)| k != i).map(|(_, r)| me.distance(r.position) - 2.0 * cfg.robots.radius);
    let humans = env.humans().iter().map(|h| me.distance(h.position) - cfg.robots.radius - cfg.humans.radius);
    robots.chain(humans).fold(f64::INFINITY, f64::min)
}

/// Behaviour-cloning settings (`[train.imitation]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImitationConfig {
    /// Demonstration episodes (CrowdNav: 3,000; `--demos` overrides).
    #[serde(default = "d_episodes")]
    pub episodes: usize,
    /// Passes over the demonstrations.
    #[serde(default = "d_epochs")]
    pub epochs: usize,
    /// Robot-steps per gradient step.
    #[serde(default = "d_batch")]
    pub batch_size: usize,
    /// Adam learning rate of behaviour cloning.
    #[serde(default = "d_lr")]
    pub learning_rate: f64,
    /// Share of demonstration episodes held out to measure agreement.
    #[serde(default = "d_held_out")]
    pub held_out: f64,
    /// DAgger rounds after the first cloning: each plays `episodes` more
    /// episodes with the clone driving and the demonstrator labelling, adds
    /// them to the data and clones again (0: plain behaviour cloning).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dagger_rounds: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn d_episodes() -> usize {
    200
}
fn d_epochs() -> usize {
    10
}
fn d_batch() -> usize {
    512
}
fn d_lr() -> f64 {
    1e-3
}
fn d_held_out() -> f64 {
    0.1
}

impl Default for ImitationConfig {
    fn default() -> Self {
        Self {
            episodes: d_episodes(),
            epochs: d_epochs(),
            batch_size: d_batch(),
            learning_rate: d_lr(),
            held_out: d_held_out(),
            dagger_rounds: 0,
        }
    }
}

/// What behaviour cloning reached, on the held-out demonstration episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImitationReport {
    /// The demonstrator (a classical method's name).
    pub demonstrator: String,
    pub episodes: usize,
    pub robot_steps: usize,
    pub epochs: usize,
    /// Share of held-out decisions where the greedy macro choice equals the
    /// demonstrator's (`None` without held-out decisions).
    pub macro_agreement: Option<f64>,
    /// Mean |v_policy − v_demo| (m/s) on held-out robot-steps (`None` without any).
    pub local_velocity_error: Option<f64>,
    /// The same on the held-out robot-steps within [`NEAR_CLEARANCE`] of
    /// another robot or a pedestrian (`None` without any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_velocity_error: Option<f64>,
    /// Share of held-out robot-steps that are near (`None` without held-out steps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near_share: Option<f64>,
    /// Explained variance of the local critic on held-out returns (`None` when undefined).
    pub local_explained_variance: Option<f64>,
    /// Wall-clock seconds of collection and cloning.
    pub seconds: f64,
}

/// Episodes held out of `episodes`: the `share`, at least one when there
/// are two or more (and the share is not 0), never all.
fn held_out(episodes: usize, share: f64) -> usize {
    let n = (episodes as f64 * share).round() as usize;
    if share > 0.0 { n.max(1) } else { 0 }.min(episodes.saturating_sub(1))
}

/// How closely the clone follows the demonstrator on held-out steps.
struct Agreement {
    macro_agreement: Option<f64>,
    velocity_error: Option<f64>,
    near_velocity_error: Option<f64>,
    near_share: Option<f64>,
    explained_variance: Option<f64>,
}

impl Trainer {
    /// The imitation warm start: `cfg.episodes` demonstrations of
    /// `demonstrator`, behaviour cloning, then `cfg.dagger_rounds` DAgger
    /// rounds (the clone, deterministic, drives `cfg.episodes` new episodes,
    /// the demonstrator labels them, all data so far is cloned again).
    /// `on_round(k, report)` hears of round k (0: the first cloning).
    pub fn warm_start(
        &mut self,
        baselines: &BaselineConfig,
        demonstrator: Method,
        cfg: &ImitationConfig,
        on_round: &mut dyn FnMut(usize, &ImitationReport),
    ) -> Result<ImitationReport, TrainError> {
        let start = std::time::Instant::now();
        let mut demos = collect(&self.sim, baselines, demonstrator, self.seed, cfg.episodes, self.train.gamma)?;
        // The same demonstration episodes stay held out in every round.
        let held = held_out(demos.episodes.len(), cfg.held_out);
        let mut report = self.clone_from(&demos, held, cfg)?;
        on_round(0, &report);
        for round in 1..=cfg.dagger_rounds {
            let mut learner = LearnedController::new(&self.net, ActionMode::Deterministic, self.device).with_local(self.train.local());
            let more =
                collect_on_learner(&self.sim, baselines, demonstrator, &mut learner, self.seed, cfg.episodes, round, self.train.gamma)?;
            demos.episodes.extend(more.episodes);
            report = self.clone_from(&demos, held, cfg)?;
            on_round(round, &report);
        }
        report.seconds = start.elapsed().as_secs_f64();
        Ok(report)
    }

    /// Behaviour-clones the demonstrations into the networks (see the module
    /// doc); the trainer's own Adam state is left untouched (BC has its own).
    pub fn imitate(&mut self, demos: &Demos, cfg: &ImitationConfig) -> Result<ImitationReport, TrainError> {
        self.clone_from(demos, held_out(demos.episodes.len(), cfg.held_out), cfg)
    }

    /// [`Trainer::imitate`] with the first `held` episodes held out.
    fn clone_from(&mut self, demos: &Demos, held: usize, cfg: &ImitationConfig) -> Result<ImitationReport, TrainError> {
        let start = std::time::Instant::now();
        let (test_eps, train_eps) = demos.episodes.split_at(held.min(demos.episodes.len()));
        let train: Vec<&DemoStep> = train_eps.iter().flatten().collect();
        let test: Vec<&DemoStep> = test_eps.iter().flatten().collect();
        let returns: Vec<f32> = train.iter().map(|s| s.ret).collect();
        self.local_norm.update(&returns);
        let decision_returns: Vec<f32> = train.iter().filter(|s| s.target.is_some()).map(|s| s.ret).collect();
        self.macro_norm.update(&decision_returns);

        let learn_macro = self.method.learns_allocation();
        let mut opt = Adam::new(&self.vs, cfg.learning_rate, self.train.adam_eps);
        let mut idx: Vec<usize> = (0..train.len()).collect();
        let mut didx: Vec<usize> = (0..train.len()).filter(|&i| train[i].target.is_some()).collect();
        let bs = cfg.batch_size.max(1);
        for _epoch in 0..cfg.epochs {
            idx.shuffle(&mut self.rng);
            didx.shuffle(&mut self.rng);
            let batches = idx.len().div_ceil(bs);
            for b in 0..batches {
                let li = &idx[b * bs..((b + 1) * bs).min(idx.len())];
                let mi = &didx[b * didx.len() / batches..(b + 1) * didx.len() / batches];
                let loss = self.imitation_loss(&train, li, mi, learn_macro);
                let value = loss.double_value(&[]);
                if !value.is_finite() {
                    return Err(TrainError::NonFinite { iteration: 0, what: format!("behaviour-cloning loss {value}") });
                }
                opt.zero_grad();
                loss.backward();
                opt.step(self.train.max_grad_norm)?;
            }
        }
        let a = self.imitation_agreement(&test)?;
        Ok(ImitationReport {
            demonstrator: demos.method.name().to_string(),
            episodes: demos.episodes.len(),
            robot_steps: train.len() + test.len(),
            epochs: cfg.epochs,
            macro_agreement: a.macro_agreement,
            local_velocity_error: a.velocity_error,
            near_velocity_error: a.near_velocity_error,
            near_share: a.near_share,
            local_explained_variance: a.explained_variance,
            seconds: start.elapsed().as_secs_f64(),
        })
    }

    fn demo_batch(&self, steps: &[&DemoStep], at: &[usize]) -> (ObsBatch, Tensor) {
        let batch = ObsBatch::new(&at.iter().map(|&i| &steps[i].obs).collect::<Vec<_>>(), self.layout(), self.device);
        (batch, self.critic_batch(at.iter().map(|&i| &steps[i].critic)))
    }

    fn imitation_loss(&self, steps: &[&DemoStep], li: &[usize], mi: &[usize], learn_macro: bool) -> Tensor {
        let dev = self.device;
        let speed = self.sim.robots.v_pref;
        let (batch, critic) = self.demo_batch(steps, li);
        let out = self.net.actor(&batch);
        let v = Tensor::from_slice(&li.iter().flat_map(|&i| steps[i].velocity).collect::<Vec<f32>>()).view([-1, 2]).to_device(dev);
        let local = ((&out.local_mean - v) / speed).square().sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float);
        let (_, v_local) = self.net.values(&critic);
        let target = Tensor::from_slice(&li.iter().map(|&i| self.local_norm.normalize(steps[i].ret)).collect::<Vec<f32>>()).to_device(dev);
        let mut loss = local + huber(&(v_local - target), CRITIC_HUBER).mean(Kind::Float);
        if !mi.is_empty() {
            let (batch, critic) = self.demo_batch(steps, mi);
            if learn_macro {
                let out = self.net.actor(&batch);
                let a = Tensor::from_slice(&mi.iter().map(|&i| steps[i].target.unwrap_or(0)).collect::<Vec<i64>>()).to_device(dev);
                let (lp, _) = categorical_log_prob_entropy(&out.macro_logits, &a);
                loss -= lp.mean(Kind::Float);
            }
            let (v_macro, _) = self.net.values(&critic);
            let target =
                Tensor::from_slice(&mi.iter().map(|&i| self.macro_norm.normalize(steps[i].ret)).collect::<Vec<f32>>()).to_device(dev);
            loss += huber(&(v_macro - target), CRITIC_HUBER).mean(Kind::Float);
        }
        loss
    }

    /// Macro agreement, mean velocity error (all and near steps), local critic explained variance on `steps`.
    fn imitation_agreement(&self, steps: &[&DemoStep]) -> Result<Agreement, TrainError> {
        let (mut agree, mut decisions, mut err) = (0usize, 0usize, 0.0f64);
        let (mut near, mut near_err) = (0usize, 0.0f64);
        let (mut values, mut rets) = (Vec::new(), Vec::new());
        for chunk in (0..steps.len()).collect::<Vec<_>>().chunks(1024) {
            let (batch, critic) = self.demo_batch(steps, chunk);
            let (out, (_, v)) = tch::no_grad(|| (self.net.actor(&batch), self.net.values(&critic)));
            let mean: Vec<f32> = out.local_mean.to_kind(Kind::Float).view([-1]).try_into()?;
            let best: Vec<i64> = out.macro_logits.argmax(-1, false).try_into()?;
            let v: Vec<f32> = v.to_kind(Kind::Float).try_into()?;
            for (k, &i) in chunk.iter().enumerate() {
                let s = steps[i];
                let e = f64::from(((mean[2 * k] - s.velocity[0]).powi(2) + (mean[2 * k + 1] - s.velocity[1]).powi(2)).sqrt());
                err += e;
                if f64::from(s.clearance) < NEAR_CLEARANCE {
                    near += 1;
                    near_err += e;
                }
                if let Some(t) = s.target {
                    decisions += 1;
                    agree += usize::from(best[k] == t);
                }
                values.push(self.local_norm.denormalize(v[k]));
                rets.push(s.ret);
            }
        }
        Ok(Agreement {
            macro_agreement: (decisions > 0).then(|| agree as f64 / decisions as f64),
            velocity_error: (!steps.is_empty()).then(|| err / steps.len() as f64),
            near_velocity_error: (near > 0).then(|| near_err / near as f64),
            near_share: (!steps.is_empty()).then(|| near as f64 / steps.len() as f64),
            explained_variance: Some(crate::ppo::explained_variance(&values, &rets)).filter(|x| x.is_finite()),
        })
    }
}
