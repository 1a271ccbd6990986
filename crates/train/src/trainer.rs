//! MAPPO for the Dec-POSMDP (paper §IV-C, Algorithm 1). [`Trainer::iterate`]
//! reads top to bottom in the order of the algorithm:
//!
//! 1. rollout: `num_envs` envs × `num_steps` steps; every robot samples a
//!    local action each step and, at its decision steps, a macro-action;
//! 2. local transitions are per step; a macro transition spans a robot's
//!    decision to its next one: reward Σ γ^k r_{t+k}, discount γ^τ;
//! 3. GAE on both levels (bootstrap on truncation only), value
//!    normalisation, advantage normalisation over active agents;
//! 4. `update_epochs` PPO epochs over shuffled minibatches: clipped
//!    surrogate + entropy bonus + clipped Huber value loss, both levels, one
//!    Adam step per minibatch with global-norm clipping.
//!
//! A macro transition is stored when it completes; one still open at the
//! end of a rollout completes in a later one, so its log-probability may be
//! one update old (PPO's ratio then corrects towards the behaviour policy).
//!
//! Every random draw (scenario seeds, actions, minibatch order) comes from
//! the trainer's ChaCha8 stream: a run is reproducible for a seed, on one
//! device and thread count.

use std::collections::VecDeque;
use std::time::Instant;

use hsam_baselines::Allocator;
use hsam_eval::{Split, scenario_seed};
use hsam_policy::model::{categorical_log_prob_entropy, gaussian_log_prob_entropy};
use hsam_policy::{ActorCritic, InputScales, LearnedMethod, ObsBatch, PolicyConfig, critic_input_into, critic_input_len};
use hsam_sim::obs::{self, ObsLayout, Observation};
use hsam_sim::{Action, DVec2, Env, SimConfig, SimError, StepOutcome};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::config::TrainConfig;
use crate::controller::{normal, sample_categorical};
use crate::gae::{End, Transition, gae};
use crate::imitate::ImitationReport;
use crate::ppo::{explained_variance, policy_loss, value_loss};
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
}

/// One robot-step.
struct LocalSample {
    obs: Observation,
    critic: Vec<f32>,
    action: [f32; 2],
    logprob: f32,
    value: f32,
    reward: f32,
    end: End,
}

/// One macro-action, from decision to the next decision (or episode end).
struct MacroSample {
    obs: Observation,
    critic: Vec<f32>,
    action: i64,
    logprob: f32,
    value: f32,
    reward: f32,
    discount: f32,
    end: End,
}

/// A robot's macro-action in progress.
struct Open {
    sample: MacroSample,
}

struct Slot {
    env: Env,
    rta: Option<Allocator>,
    open: Vec<Option<Open>>,
    local: Vec<Vec<LocalSample>>,
    macros: Vec<Vec<MacroSample>>,
    episode_return: f64,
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
    fn add(&mut self, o: &LevelStats) {
        self.policy_loss += o.policy_loss;
        self.value_loss += o.value_loss;
        self.entropy += o.entropy;
        self.approx_kl += o.approx_kl;
        self.clipfrac += o.clipfrac;
    }
    fn scaled(mut self, k: f64) -> Self {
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
    pub sps: f64,
    pub rollout_s: f64,
    pub update_s: f64,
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
}

pub struct Trainer {
    pub sim: SimConfig,
    pub policy: PolicyConfig,
    pub train: TrainConfig,
    pub method: LearnedMethod,
    pub seed: u64,
    pub device: Device,
    pub vs: VarStore,
    pub net: ActorCritic,
    layout: ObsLayout,
    opt: Adam,
    pub(crate) rng: ChaCha8Rng,
    slots: Vec<Slot>,
    pub(crate) local_norm: ValueNorm,
    pub(crate) macro_norm: ValueNorm,
    /// The imitation warm start this run began with, if any.
    pub imitation: Option<ImitationReport>,
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    next_scenario: u64,
    recent_returns: VecDeque<f64>,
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
        tch::manual_seed(seed as i64);
        let layout = ObsLayout::new(&sim);
        let vs = VarStore::new(device);
        let net = ActorCritic::new(&vs.root(), method, &policy, &layout, InputScales::new(&sim));
        let opt = Adam::new(&vs, train.learning_rate, train.adam_eps);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(7);
        let mut t = Self {
            sim,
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

    fn next_seed(&mut self) -> u64 {
        let s = scenario_seed(Split::Train, self.seed, self.next_scenario);
        self.next_scenario += 1;
        s
    }

    fn new_slot(&mut self) -> Result<Slot, TrainError> {
        let seed = self.next_seed();
        let env = Env::new(self.sim.clone(), seed)?;
        let n = env.robots().len();
        let mut rta = (!self.method.learns_allocation()).then(Allocator::rta);
        if let Some(a) = &mut rta {
            a.reset(&env, seed);
        }
        Ok(Slot {
            env,
            rta,
            open: (0..n).map(|_| None).collect(),
            local: (0..n).map(|_| Vec::new()).collect(),
            macros: (0..n).map(|_| Vec::new()).collect(),
            episode_return: 0.0,
        })
    }

    fn to_vec(t: &Tensor) -> Result<Vec<f32>, TrainError> {
        Ok(t.to_device(Device::Cpu).to_kind(Kind::Float).view([-1]).try_into()?)
    }

    /// Critic values (normalised) of critic inputs, no gradient.
    fn critic_values(&self, inputs: &[Vec<f32>]) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        if inputs.is_empty() {
            return Ok((Vec::new(), Vec::new()));
        }
        let flat: Vec<f32> = inputs.iter().flatten().copied().collect();
        let x = Tensor::from_slice(&flat).view([inputs.len() as i64, -1]).to_device(self.device);
        let (m, l) = tch::no_grad(|| self.net.values(&x));
        Ok((Self::to_vec(&m)?, Self::to_vec(&l)?))
    }

    /// Critic inputs of every robot of `env`.
    fn critic_inputs(&self, env: &Env) -> Vec<Vec<f32>> {
        let mut state = Vec::new();
        obs::global_state_into(env, &self.layout, &mut state);
        (0..env.robots().len())
            .map(|i| {
                let mut c = Vec::with_capacity(critic_input_len(&self.layout));
                critic_input_into(&state, i, &self.layout, &mut c);
                c
            })
            .collect()
    }

    /// Critic inputs of every robot of every env, in (env, robot) order.
    fn all_critic_inputs(&self) -> Vec<Vec<f32>> {
        self.slots.iter().flat_map(|slot| self.critic_inputs(&slot.env)).collect()
    }

    /// Observations and critic inputs of every robot of every env, in (env, robot) order.
    fn observe_all(&self) -> (Vec<Observation>, Vec<Vec<f32>>) {
        let mut observations = Vec::new();
        for slot in &self.slots {
            for i in 0..slot.env.robots().len() {
                let mut o = Observation::new(&self.layout);
                obs::observe_into(&slot.env, &self.layout, i, &mut o);
                observations.push(o);
            }
        }
        (observations, self.all_critic_inputs())
    }

    /// One rollout and one PPO update.
    pub fn iterate(&mut self) -> Result<IterationStats, TrainError> {
        self.iteration += 1;
        let start = Instant::now();
        let gamma = self.train.gamma as f32;
        let n = self.sim.robots.count;
        let p = self.layout.poi_capacity;
        let mut episodes_done = 0;

        // ---- 1. Rollout ----------------------------------------------------
        for _step in 0..self.train.num_steps {
            let (observations, critics) = self.observe_all();
            let batch = ObsBatch::new(&observations.iter().collect::<Vec<_>>(), &self.layout, self.device);
            let out = tch::no_grad(|| self.net.actor(&batch));
            let logits = Self::to_vec(&out.macro_logits)?;
            let mean = Self::to_vec(&out.local_mean)?;
            let log_std = Self::to_vec(&out.local_log_std)?;
            let (v_macro, v_local) = self.critic_values(&critics)?;
            if mean.iter().chain(&log_std).chain(&v_local).any(|x| !x.is_finite()) || logits.iter().any(|x| x.is_nan()) {
                return Err(TrainError::NonFinite {
                    iteration: self.iteration,
                    what: "policy or value output during the rollout".to_string(),
                });
            }
            let std = [log_std[0].exp(), log_std[1].exp()];

            let mut observations = observations.into_iter();
            let mut critics = critics.into_iter();
            let mut outcomes: Vec<StepOutcome> = Vec::with_capacity(self.slots.len());
            for (e, slot) in self.slots.iter_mut().enumerate() {
                let mut action = Action::zeros(n);
                if let Some(a) = &mut slot.rta {
                    a.assign(&slot.env, &mut action.targets);
                }
                let mut step_obs = Vec::with_capacity(n);
                for i in 0..n {
                    let k = e * n + i;
                    let (o, c) = (observations.next().unwrap_or_default(), critics.next().unwrap_or_default());
                    // Macro-action at a decision step.
                    if slot.rta.is_none() && slot.env.robots()[i].needs_decision {
                        let row = &logits[k * p..(k + 1) * p];
                        let a = sample_categorical(row, &mut self.rng);
                        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let lse = max + row.iter().map(|&l| (l - max).exp()).sum::<f32>().ln();
                        action.targets[i] = Some(a);
                        let sample = MacroSample {
                            obs: o.clone(),
                            critic: c.clone(),
                            action: a as i64,
                            logprob: row[a] - lse,
                            value: v_macro[k],
                            reward: 0.0,
                            discount: 1.0,
                            end: End::Continue,
                        };
                        if let Some(prev) = slot.open[i].replace(Open { sample }) {
                            slot.macros[i].push(prev.sample);
                        }
                    }
                    // Local action: Gaussian around the mean.
                    let eps = [normal(&mut self.rng), normal(&mut self.rng)];
                    let a = [mean[2 * k] + std[0] * eps[0], mean[2 * k + 1] + std[1] * eps[1]];
                    let logprob = -0.5 * (eps[0] * eps[0] + eps[1] * eps[1]) - log_std[0] - log_std[1] - (2.0 * std::f32::consts::PI).ln();
                    action.velocities[i] = DVec2::new(f64::from(a[0]), f64::from(a[1]));
                    step_obs.push(LocalSample {
                        obs: o,
                        critic: c,
                        action: a,
                        logprob,
                        value: v_local[k],
                        reward: 0.0,
                        end: End::Continue,
                    });
                }
                let outcome = slot.env.step(&action)?;
                for (i, mut s) in step_obs.into_iter().enumerate() {
                    s.reward = outcome.rewards[i] as f32;
                    slot.local[i].push(s);
                    if let Some(open) = &mut slot.open[i] {
                        open.sample.reward += open.sample.discount * outcome.rewards[i] as f32;
                        open.sample.discount *= gamma;
                    }
                }
                slot.episode_return += outcome.rewards.iter().sum::<f64>() / n as f64;
                outcomes.push(outcome);
            }
            self.env_steps += self.slots.len() as u64;

            // Episode ends: the time limit is a reward case (−100), so it ends
            // the return like a termination unless `bootstrap_time_limit`;
            // bootstrap truncations from the final state only then. Reset.
            for (e, outcome) in outcomes.iter().enumerate() {
                if !(outcome.terminated || outcome.truncated) {
                    continue;
                }
                episodes_done += 1;
                let bootstrap = outcome.truncated && self.train.bootstrap_time_limit;
                let finals = if bootstrap { Some(self.critic_values(&self.critic_inputs(&self.slots[e].env))?) } else { None };
                let (ln, mn) = (self.local_norm.clone(), self.macro_norm.clone());
                let slot = &mut self.slots[e];
                for i in 0..n {
                    let end_local = episode_end(outcome, &self.train, || finals.as_ref().map_or(0.0, |(_, vl)| ln.denormalize(vl[i])));
                    let end_macro = episode_end(outcome, &self.train, || finals.as_ref().map_or(0.0, |(vm, _)| mn.denormalize(vm[i])));
                    if let Some(last) = slot.local[i].last_mut() {
                        last.end = end_local;
                    }
                    if let Some(open) = slot.open[i].take() {
                        let mut s = open.sample;
                        s.end = end_macro;
                        slot.macros[i].push(s);
                    }
                }
                self.recent_returns.push_back(slot.episode_return);
                if self.recent_returns.len() > 100 {
                    self.recent_returns.pop_front();
                }
                let fresh = self.new_slot()?;
                let slot = &mut self.slots[e];
                slot.env = fresh.env;
                slot.rta = fresh.rta;
                slot.episode_return = 0.0;
            }
        }
        self.episodes += episodes_done;
        let rollout_s = start.elapsed().as_secs_f64();

        // ---- 2.–3. Advantages and returns -----------------------------------
        let (_, v_local_now) = self.critic_values(&self.all_critic_inputs())?;
        let lambda = self.train.gae_lambda as f32;
        let mut local: Vec<LocalSample> = Vec::new();
        let mut local_adv = Vec::new();
        let mut local_ret = Vec::new();
        let mut macros: Vec<MacroSample> = Vec::new();
        let mut macro_adv = Vec::new();
        let mut macro_ret = Vec::new();
        let (ln, mn) = (self.local_norm.clone(), self.macro_norm.clone());
        for (e, slot) in self.slots.iter_mut().enumerate() {
            for i in 0..n {
                let stream: Vec<Transition> = slot.local[i]
                    .iter()
                    .map(|s| Transition { reward: s.reward, value: ln.denormalize(s.value), discount: gamma, end: s.end })
                    .collect();
                let (adv, ret) = gae(&stream, ln.denormalize(v_local_now[e * n + i]), lambda);
                local_adv.extend(adv);
                local_ret.extend(ret);
                local.append(&mut slot.local[i]);

                // Completed macro-actions; the open one (if any) values their successor.
                let stream: Vec<Transition> = slot.macros[i]
                    .iter()
                    .map(|s| Transition { reward: s.reward, value: mn.denormalize(s.value), discount: s.discount, end: s.end })
                    .collect();
                let next = slot.open[i].as_ref().map_or(0.0, |o| mn.denormalize(o.sample.value));
                let (adv, ret) = gae(&stream, next, lambda);
                macro_adv.extend(adv);
                macro_ret.extend(ret);
                macros.append(&mut slot.macros[i]);
            }
        }
        self.local_norm.update(&local_ret);
        self.macro_norm.update(&macro_ret);
        let norm_adv = |a: &mut Vec<f32>| {
            if a.len() > 1 {
                let m = a.iter().sum::<f32>() / a.len() as f32;
                let s = (a.iter().map(|x| (x - m).powi(2)).sum::<f32>() / a.len() as f32).sqrt();
                a.iter_mut().for_each(|x| *x = (*x - m) / (s + 1e-8));
            }
        };
        norm_adv(&mut local_adv);
        norm_adv(&mut macro_adv);
        let local_target: Vec<f32> = local_ret.iter().map(|&r| self.local_norm.normalize(r)).collect();
        let macro_target: Vec<f32> = macro_ret.iter().map(|&r| self.macro_norm.normalize(r)).collect();
        let ev_local = explained_variance(&local.iter().map(|s| ln.denormalize(s.value)).collect::<Vec<_>>(), &local_ret);
        let ev_macro = explained_variance(&macros.iter().map(|s| mn.denormalize(s.value)).collect::<Vec<_>>(), &macro_ret);

        // ---- 4. PPO update -------------------------------------------------
        let update_start = Instant::now();
        let mb = self.train.num_minibatches;
        let (mut local_stats, mut macro_stats, mut updates, mut macro_updates) =
            (LevelStats::default(), LevelStats::default(), 0usize, 0usize);
        let mut local_idx: Vec<usize> = (0..local.len()).collect();
        let mut macro_idx: Vec<usize> = (0..macros.len()).collect();
        for _epoch in 0..self.train.update_epochs {
            local_idx.shuffle(&mut self.rng);
            macro_idx.shuffle(&mut self.rng);
            for k in 0..mb {
                let li = chunk(&local_idx, k, mb);
                let mi = chunk(&macro_idx, k, mb);
                if li.is_empty() {
                    continue;
                }
                let (loss, ls, ms) = self.minibatch_loss(&local, li, &local_adv, &local_target, &macros, mi, &macro_adv, &macro_target)?;
                let value = loss.double_value(&[]);
                if !value.is_finite() {
                    return Err(TrainError::NonFinite { iteration: self.iteration, what: format!("total loss {value}") });
                }
                self.opt.zero_grad();
                loss.backward();
                self.opt.step(self.train.max_grad_norm);
                local_stats.add(&ls);
                updates += 1;
                if let Some(ms) = ms {
                    macro_stats.add(&ms);
                    macro_updates += 1;
                }
            }
        }
        let local_std = tch::no_grad(|| self.net.actor_log_std().exp().mean(Kind::Float).double_value(&[]));
        let update_s = update_start.elapsed().as_secs_f64();
        let steps = (self.train.num_envs * self.train.num_steps) as f64;
        Ok(IterationStats {
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes: self.episodes,
            episodes_ended: episodes_done,
            mean_return: if self.recent_returns.is_empty() {
                f64::NAN
            } else {
                self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64
            },
            local: LevelStats { explained_variance: ev_local, ..local_stats.scaled(1.0 / updates.max(1) as f64) },
            macro_level: LevelStats { explained_variance: ev_macro, ..macro_stats.scaled(1.0 / macro_updates.max(1) as f64) },
            local_std,
            macro_samples: macros.len(),
            sps: steps / start.elapsed().as_secs_f64(),
            rollout_s,
            update_s,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn minibatch_loss(
        &self,
        local: &[LocalSample],
        li: &[usize],
        local_adv: &[f32],
        local_target: &[f32],
        macros: &[MacroSample],
        mi: &[usize],
        macro_adv: &[f32],
        macro_target: &[f32],
    ) -> Result<(Tensor, LevelStats, Option<LevelStats>), TrainError> {
        let t = &self.train;
        let dev = self.device;
        let floats = |v: Vec<f32>| Tensor::from_slice(&v).to_device(dev);
        let critic_tensor = |rows: Vec<&Vec<f32>>| {
            let w = rows.first().map_or(0, |r| r.len()) as i64;
            let flat: Vec<f32> = rows.into_iter().flatten().copied().collect();
            Tensor::from_slice(&flat).view([-1, w]).to_device(dev)
        };

        // Local level.
        let batch = ObsBatch::new(&li.iter().map(|&i| &local[i].obs).collect::<Vec<_>>(), &self.layout, dev);
        let out = self.net.actor(&batch);
        let actions = Tensor::from_slice(&li.iter().flat_map(|&i| local[i].action).collect::<Vec<f32>>()).view([-1, 2]).to_device(dev);
        let (new_lp, entropy) = gaussian_log_prob_entropy(&out.local_mean, &out.local_log_std, &actions);
        let old_lp = floats(li.iter().map(|&i| local[i].logprob).collect());
        let adv = floats(li.iter().map(|&i| local_adv[i]).collect());
        let (pg_local, kl, cf) = policy_loss(&new_lp, &old_lp, &adv, t.clip_coef);
        let (_, v_local) = self.net.values(&critic_tensor(li.iter().map(|&i| &local[i].critic).collect()));
        let old_v = floats(li.iter().map(|&i| local[i].value).collect());
        let target = floats(li.iter().map(|&i| local_target[i]).collect());
        let vl_local = value_loss(&v_local, &old_v, &target, t.value_clip, t.huber_delta);
        let ent_local = entropy.mean(Kind::Float);
        let mut loss = &pg_local - &ent_local * t.ent_coef + &vl_local * t.vf_coef;
        let local_stats = LevelStats {
            policy_loss: pg_local.double_value(&[]),
            value_loss: vl_local.double_value(&[]),
            entropy: ent_local.double_value(&[]),
            approx_kl: kl,
            clipfrac: cf,
            explained_variance: f64::NAN,
        };
        let mut macro_stats = None;

        // Macro level (semi-MDP transitions), when allocation is learned.
        if !mi.is_empty() {
            let batch = ObsBatch::new(&mi.iter().map(|&i| &macros[i].obs).collect::<Vec<_>>(), &self.layout, dev);
            let out = self.net.actor(&batch);
            let actions = Tensor::from_slice(&mi.iter().map(|&i| macros[i].action).collect::<Vec<i64>>()).to_device(dev);
            let (new_lp, entropy) = categorical_log_prob_entropy(&out.macro_logits, &actions);
            let old_lp = floats(mi.iter().map(|&i| macros[i].logprob).collect());
            let adv = floats(mi.iter().map(|&i| macro_adv[i]).collect());
            let (pg_macro, kl, cf) = policy_loss(&new_lp, &old_lp, &adv, t.clip_coef);
            let (v_macro, _) = self.net.values(&critic_tensor(mi.iter().map(|&i| &macros[i].critic).collect()));
            let old_v = floats(mi.iter().map(|&i| macros[i].value).collect());
            let target = floats(mi.iter().map(|&i| macro_target[i]).collect());
            let vl_macro = value_loss(&v_macro, &old_v, &target, t.value_clip, t.huber_delta);
            let ent_macro = entropy.mean(Kind::Float);
            loss = loss + &pg_macro - &ent_macro * t.ent_coef + &vl_macro * t.vf_coef;
            macro_stats = Some(LevelStats {
                policy_loss: pg_macro.double_value(&[]),
                value_loss: vl_macro.double_value(&[]),
                entropy: ent_macro.double_value(&[]),
                approx_kl: kl,
                clipfrac: cf,
                explained_variance: f64::NAN,
            });
        }
        Ok((loss, local_stats, macro_stats))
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
        }
    }

    /// Weights and optimiser moments as named tensors (for checkpoints).
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().map(|(k, t)| (format!("model.{k}"), t)).collect();
        v.extend(self.opt.state());
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Restores a run from [`Trainer::state`] and [`Trainer::tensors`]. The
    /// environments restart from fresh scenarios at the saved scenario
    /// counter, so a resumed run continues exactly as an uninterrupted run
    /// that checkpointed at the same iteration would after its next reset.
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
        Ok(())
    }

    /// Drops the current episodes and starts fresh ones (used at
    /// checkpoints, so that a resumed run and an uninterrupted one agree).
    pub fn restart_episodes(&mut self) -> Result<(), TrainError> {
        self.reset_envs()
    }
}

/// Copies the checkpoint's `model.*` tensors into `vs`, naming every
/// missing, extra or mis-shaped weight.
fn load_weights(vs: &VarStore, tensors: &[(String, Tensor)]) -> Result<(), TrainError> {
    let vars = vs.variables();
    for (name, var) in &vars {
        let key = format!("model.{name}");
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
    if let Some((n, _)) = tensors.iter().find(|(n, _)| n.strip_prefix("model.").is_some_and(|k| !vars.contains_key(k))) {
        return Err(TrainError::Checkpoint(format!(
            "the checkpoint has weight `{n}` that this model lacks (another method or config shape?)"
        )));
    }
    Ok(())
}

/// How the last transition of a finished episode is valued: a termination
/// ends the return; the time limit ends it too (the paper's −100 case)
/// unless `bootstrap_time_limit`, when it is a truncation bootstrapped from
/// `final_value()`, the critic's value of the state where the episode was cut.
pub fn episode_end(outcome: &StepOutcome, train: &TrainConfig, final_value: impl FnOnce() -> f32) -> End {
    if outcome.truncated && train.bootstrap_time_limit { End::Truncated(final_value()) } else { End::Terminated }
}

fn chunk(idx: &[usize], k: usize, parts: usize) -> &[usize] {
    let n = idx.len();
    &idx[k * n / parts..(k + 1) * n / parts]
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
}

/// Current checkpoint format.
pub const CHECKPOINT_FORMAT: u32 = 2;

impl Trainer {
    pub fn checkpoint_meta(&self) -> CheckpointMeta {
        CheckpointMeta {
            format: CHECKPOINT_FORMAT,
            sim: self.sim.clone(),
            policy: self.policy.clone(),
            train: self.train.clone(),
            state: self.state(),
        }
    }

    /// A trainer that continues the run saved in (`meta`, `tensors`).
    pub fn resume(meta: &CheckpointMeta, tensors: &[(String, Tensor)], device: Device) -> Result<Self, TrainError> {
        if meta.format != CHECKPOINT_FORMAT {
            return Err(TrainError::Checkpoint(format!("format {} is not the supported format {CHECKPOINT_FORMAT}", meta.format)));
        }
        let mut t = Self::new(meta.sim.clone(), meta.policy.clone(), meta.train.clone(), meta.state.method, meta.state.seed, device)?;
        t.restore(&meta.state, tensors)?;
        t.restart_episodes()?;
        Ok(t)
    }
}

/// A trained policy loaded for inference.
pub struct LoadedPolicy {
    pub vs: VarStore,
    pub net: ActorCritic,
    pub meta: CheckpointMeta,
}

impl LoadedPolicy {
    /// Builds the network the checkpoint describes and loads its weights;
    /// every mismatch is named.
    pub fn new(meta: CheckpointMeta, tensors: &[(String, Tensor)], device: Device) -> Result<Self, TrainError> {
        if meta.format != CHECKPOINT_FORMAT {
            return Err(TrainError::Checkpoint(format!("format {} is not the supported format {CHECKPOINT_FORMAT}", meta.format)));
        }
        meta.sim.validate().map_err(|e| TrainError::Checkpoint(format!("its sim config: {e}")))?;
        meta.policy.validate().map_err(|e| TrainError::Checkpoint(format!("its policy config: {e}")))?;
        let layout = ObsLayout::new(&meta.sim);
        let vs = VarStore::new(device);
        let net = ActorCritic::new(&vs.root(), meta.state.method, &meta.policy, &layout, InputScales::new(&meta.sim));
        load_weights(&vs, tensors)?;
        Ok(Self { vs, net, meta })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_limit_ends_the_return_unless_bootstrapping_is_asked_for() {
        let timeout = StepOutcome { truncated: true, rewards: vec![-100.0], ..StepOutcome::default() };
        let collision = StepOutcome { terminated: true, rewards: vec![-100.0], ..StepOutcome::default() };
        let paper = TrainConfig::default();
        assert!(!paper.bootstrap_time_limit);
        let boot = TrainConfig { bootstrap_time_limit: true, ..TrainConfig::default() };
        assert_eq!(episode_end(&timeout, &paper, || 7.0), End::Terminated);
        assert_eq!(episode_end(&timeout, &boot, || 7.0), End::Truncated(7.0));
        assert_eq!(episode_end(&collision, &boot, || 7.0), End::Terminated);
        // GAE on the last two steps of an episode cut by the time limit
        // (γ = 0.9, λ = 1): the −100 is the whole story, V(s_T) = 50 is not added.
        let stream = |end| {
            [
                Transition { reward: 1.0, value: 0.0, discount: 0.9, end: End::Continue },
                Transition { reward: -100.0, value: -20.0, discount: 0.9, end },
            ]
        };
        let (adv, ret) = gae(&stream(episode_end(&timeout, &paper, || 50.0)), 0.0, 1.0);
        assert!((adv[1] - (-80.0)).abs() < 1e-4 && (ret[0] - (1.0 - 90.0)).abs() < 1e-4, "{adv:?} {ret:?}");
        let (adv, _) = gae(&stream(episode_end(&timeout, &boot, || 50.0)), 0.0, 1.0);
        assert!((adv[1] - (-80.0 + 45.0)).abs() < 1e-4, "{adv:?}");
    }
}
