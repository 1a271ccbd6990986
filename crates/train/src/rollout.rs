//! Stage 1 of Algorithm 1, the rollout: `num_envs` envs × `num_steps`
//! steps; every robot samples a local action each step and, at its decision
//! steps, a macro-action. Local transitions are per step; a macro
//! transition spans a robot's decision to its next one (reward Σ γ^k r,
//! discount γ^τ) and is stored when it completes; one still open at the end
//! of a rollout completes in a later one.

use hsam_baselines::Allocator;
use hsam_policy::{PACK_MIN_ROWS, critic_input_into, critic_input_len};
use hsam_sim::obs::{self, ObsLayout, Observation};
use hsam_sim::{Action, DVec2, Env, EnvState, StepOutcome};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::controller::{legal_logits, normal, sample_categorical};
use crate::gae::End;
use crate::trainer::{DiffusionIterations, TrainError, Trainer, bootstraps, episode_end};
use hsam_policy::model::MASKED_LOGIT;

/// One robot-step.
pub(crate) struct LocalSample {
    pub(crate) obs: Observation,
    pub(crate) critic: Vec<f32>,
    pub(crate) action: [f32; 2],
    pub(crate) logprob: f32,
    pub(crate) value: f32,
    pub(crate) reward: f32,
    pub(crate) end: End,
    /// `[train.guide]`'s demonstrated velocity (m/s, world axes) at this
    /// state; zeros without a guide.
    pub(crate) demo: [f32; 2],
}

/// One macro-action, from decision to the next decision (or episode end).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MacroSample {
    pub(crate) obs: Observation,
    pub(crate) critic: Vec<f32>,
    pub(crate) action: i64,
    pub(crate) logprob: f32,
    pub(crate) value: f32,
    pub(crate) reward: f32,
    pub(crate) discount: f32,
    pub(crate) end: End,
}

/// A robot's macro-action in progress.
pub(crate) struct Open {
    pub(crate) sample: MacroSample,
}

/// An env's episode in progress, as a checkpoint stores it: the env's
/// plain state, the RTA allocator's queues, every robot's open macro-action
/// and the return so far. (Local samples and completed macro-actions are
/// always consumed by the update before a checkpoint.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlotState {
    pub env: EnvState,
    pub rta: Option<Allocator>,
    pub open: Vec<Option<MacroSample>>,
    pub episode_return: f64,
}

pub(crate) struct Slot {
    pub(crate) env: Env,
    pub(crate) rta: Option<Allocator>,
    pub(crate) open: Vec<Option<Open>>,
    pub(crate) local: Vec<Vec<LocalSample>>,
    pub(crate) macros: Vec<Vec<MacroSample>>,
    pub(crate) episode_return: f64,
}

/// Every robot's observation of `env`, in robot order.
pub(crate) fn observations(env: &Env, layout: &ObsLayout) -> Vec<Observation> {
    (0..env.robots().len())
        .map(|i| {
            let mut o = Observation::new(layout);
            obs::observe_into(env, layout, i, &mut o);
            o
        })
        .collect()
}

/// Every robot's critic input of `env`, in robot order.
pub(crate) fn critic_inputs(env: &Env, layout: &ObsLayout) -> Vec<Vec<f32>> {
    let mut state = Vec::new();
    obs::global_state_into(env, layout, &mut state);
    (0..env.robots().len())
        .map(|i| {
            let mut c = Vec::with_capacity(critic_input_len(layout));
            critic_input_into(&state, i, layout, &mut c);
            c
        })
        .collect()
}

impl Slot {
    pub(crate) fn state(&self) -> SlotState {
        SlotState {
            env: self.env.state(),
            rta: self.rta.clone(),
            open: self.open.iter().map(|o| o.as_ref().map(|o| o.sample.clone())).collect(),
            episode_return: self.episode_return,
        }
    }

    pub(crate) fn from_state(sim: &hsam_sim::SimConfig, s: &SlotState) -> Result<Self, TrainError> {
        let env = Env::from_state(sim.clone(), &s.env)?;
        let n = env.robots().len();
        if s.open.len() != n {
            return Err(TrainError::Checkpoint(format!("a saved episode has {} open macro-actions for {n} robots", s.open.len())));
        }
        Ok(Self {
            env,
            rta: s.rta.clone(),
            open: s.open.iter().map(|o| o.clone().map(|sample| Open { sample })).collect(),
            local: (0..n).map(|_| Vec::new()).collect(),
            macros: (0..n).map(|_| Vec::new()).collect(),
            episode_return: s.episode_return,
        })
    }
}

/// From this many envs on, a rollout steps them in parallel (rayon).
const PARALLEL_ENVS: usize = 32;

impl Trainer {
    pub(crate) fn new_slot(&mut self) -> Result<Slot, TrainError> {
        let seed = self.next_seed();
        let env = Env::new(self.rollout_sim.clone(), seed)?;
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

    pub(crate) fn to_vec(t: &Tensor) -> Result<Vec<f32>, TrainError> {
        Ok(t.to_device(Device::Cpu).to_kind(Kind::Float).view([-1]).try_into()?)
    }

    /// Critic inputs stacked as `[N, critic_input_len]` on the trainer's device.
    pub(crate) fn critic_batch<'a>(&self, rows: impl IntoIterator<Item = &'a Vec<f32>>) -> Tensor {
        let flat: Vec<f32> = rows.into_iter().flatten().copied().collect();
        Tensor::from_slice(&flat).view([-1, critic_input_len(&self.layout) as i64]).to_device(self.device)
    }

    /// Critic values (normalised) of critic inputs, no gradient.
    pub(crate) fn critic_values(&self, inputs: &[Vec<f32>]) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        if inputs.is_empty() {
            return Ok((Vec::new(), Vec::new()));
        }
        let x = self.critic_batch(inputs);
        let (m, l) = tch::no_grad(|| self.net.values(&x));
        Ok((Self::to_vec(&m)?, Self::to_vec(&l)?))
    }

    /// Critic inputs of every robot of `env`.
    pub(crate) fn critic_inputs(&self, env: &Env) -> Vec<Vec<f32>> {
        critic_inputs(env, &self.layout)
    }

    /// Critic inputs of every robot of every env, in (env, robot) order.
    pub(crate) fn all_critic_inputs(&self) -> Vec<Vec<f32>> {
        self.slots.iter().flat_map(|slot| self.critic_inputs(&slot.env)).collect()
    }

    /// Observations and critic inputs of every robot of every env, in (env, robot) order.
    pub(crate) fn observe_all(&self) -> (Vec<Observation>, Vec<Vec<f32>>) {
        let observations = self.slots.iter().flat_map(|slot| observations(&slot.env, &self.layout)).collect();
        (observations, self.all_critic_inputs())
    }

    /// Steps every env `num_steps` times with the current policy, storing
    /// transitions in the slots; returns how many episodes ended and the
    /// diffusion's iterations per step.
    pub(crate) fn rollout(&mut self) -> Result<(u64, DiffusionIterations), TrainError> {
        let gamma = self.train.gamma as f32;
        let n = self.sim.robots.count;
        let p = self.layout.poi_capacity;
        let mut episodes_done = 0;
        let mut diffusion = DiffusionIterations::default();
        self.laps.start();
        for _step in 0..self.train.num_steps {
            let (observations, critics) = self.observe_all();
            let batch = self.net.pack(&observations.iter().collect::<Vec<_>>(), self.device, PACK_MIN_ROWS);
            self.laps.lap("rollout: observations");
            let out = tch::no_grad(|| self.net.actor_packed(&batch));
            diffusion.add(out.diffusion_iterations);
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
            self.laps.lap("rollout: inference");

            // Actions for every env, in env order from the trainer's stream.
            let mut observations = observations.into_iter();
            let mut critics = critics.into_iter();
            let mut actions: Vec<Action> = Vec::with_capacity(self.slots.len());
            let mut step_samples: Vec<Vec<LocalSample>> = Vec::with_capacity(self.slots.len());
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
                    // Robots decide in index order, each with the earlier ones' choices
                    // masked (exclusive targets); the sample keeps the mask it was drawn under.
                    let row = (slot.rta.is_none() && slot.env.robots()[i].needs_decision)
                        .then(|| legal_logits(&slot.env, i, &action, &logits[k * p..(k + 1) * p]))
                        .flatten();
                    if let Some(row) = row {
                        let a = sample_categorical(&row, &mut self.rng);
                        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let lse = max + row.iter().map(|&l| (l - max).exp()).sum::<f32>().ln();
                        let mut decided = o.clone();
                        for (legal, &l) in decided.action_mask.iter_mut().zip(&row) {
                            *legal = l > (MASKED_LOGIT / 2.0) as f32;
                        }
                        action.targets[i] = Some(a);
                        let sample = MacroSample {
                            obs: decided,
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
                        demo: [0.0; 2],
                    });
                }
                actions.push(action);
                step_samples.push(step_obs);
            }
            // The guide, if any: ORCA's velocity towards each robot's target
            // (the one just decided, else its current one), for the loss.
            if let Some(guide) = &mut self.guide {
                let mut demo = vec![DVec2::ZERO; n];
                for ((slot, action), samples) in self.slots.iter().zip(&actions).zip(&mut step_samples) {
                    guide.plan(&slot.env, &action.targets, &mut demo);
                    for (s, v) in samples.iter_mut().zip(&demo) {
                        s.demo = [v.x as f32, v.y as f32];
                    }
                }
            }
            // The shield, if any: the env moves each robot at ORCA's velocity
            // nearest to the sampled one (the samples keep the sampled one).
            if let Some(shield) = &mut self.shield {
                for (slot, action) in self.slots.iter().zip(&mut actions) {
                    shield.shield(&slot.env, &mut action.velocities);
                }
            }
            // Every env steps on its own state: in parallel when there are many
            // (the GPU path), with the same results as in sequence.
            let outcomes: Vec<StepOutcome> = if self.slots.len() >= PARALLEL_ENVS {
                self.slots.par_iter_mut().zip(&actions).map(|(slot, a)| slot.env.step(a)).collect::<Result<_, _>>()?
            } else {
                self.slots.iter_mut().zip(&actions).map(|(slot, a)| slot.env.step(a)).collect::<Result<_, _>>()?
            };
            self.laps.lap("rollout: env steps");
            for ((slot, outcome), step_obs) in self.slots.iter_mut().zip(&outcomes).zip(step_samples) {
                for (i, mut s) in step_obs.into_iter().enumerate() {
                    s.reward = outcome.rewards[i] as f32;
                    slot.local[i].push(s);
                    if let Some(open) = &mut slot.open[i] {
                        open.sample.reward += open.sample.discount * outcome.rewards[i] as f32;
                        open.sample.discount *= gamma;
                    }
                }
                slot.episode_return += outcome.rewards.iter().sum::<f64>() / n as f64;
            }
            self.env_steps += self.slots.len() as u64;

            // Episode ends: the time limit is a reward case (−100), so it ends
            // the return like a termination unless `bootstrap_time_limit`;
            // bootstrap from the final state only then, and for a teammate's
            // crash's bystanders (`collider_bootstrap`). Reset.
            for (e, outcome) in outcomes.iter().enumerate() {
                if !(outcome.terminated || outcome.truncated) {
                    continue;
                }
                episodes_done += 1;
                let bootstrap = (0..n).any(|i| bootstraps(outcome, &self.train, i));
                let finals = if bootstrap { Some(self.critic_values(&self.critic_inputs(&self.slots[e].env))?) } else { None };
                let (ln, mn) = (self.local_norm.clone(), self.macro_norm.clone());
                let slot = &mut self.slots[e];
                for i in 0..n {
                    let end_local = episode_end(outcome, &self.train, i, || finals.as_ref().map_or(0.0, |(_, vl)| ln.denormalize(vl[i])));
                    let end_macro = episode_end(outcome, &self.train, i, || finals.as_ref().map_or(0.0, |(vm, _)| mn.denormalize(vm[i])));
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
            self.laps.lap("rollout: transitions");
        }
        self.episodes += episodes_done;
        Ok((episodes_done, diffusion))
    }
}

#[cfg(test)]
mod tests {
    use hsam_baselines::{OrcaPlanner, OrcaPlannerConfig};
    use hsam_policy::{LearnedMethod, PolicyConfig};
    use hsam_sim::SimConfig;

    use super::*;
    use crate::config::{GuideConfig, TrainConfig};

    /// Three robots starting 1.4 m apart among two pedestrians.
    fn crowded() -> SimConfig {
        toml::from_str(
            r#"
            name = "crowded"
            time_limit = 20.0
            world = { size = 10.0 }
            robots = { count = 3, start_ring_radius = 0.8, start_noise = 0.0 }
            humans = { count = 2, circle_radius = 1.5 }
            pois = { count = 4, circle_margin = 0.5 }
            observation = { history = 2 }
            "#,
        )
        .unwrap()
    }

    #[test]
    fn a_shield_moves_the_env_at_orca_velocities_near_the_sampled_ones() {
        let orca = OrcaPlannerConfig::default();
        let policy = PolicyConfig { d_model: 16, heads: 2, ffn: 32, hidden: 32, ..PolicyConfig::default() };
        let train = TrainConfig { num_envs: 4, num_steps: 1, threads: 1, shield: Some(orca.clone()), ..TrainConfig::default() };
        let mut t = Trainer::new(crowded(), policy, train, LearnedMethod::HyperSamarl, 5, Device::Cpu).unwrap();
        let mut planner = OrcaPlanner::new(orca);
        let positions = |env: &Env| env.robots().iter().map(|r| r.position).collect::<Vec<_>>();
        let (mut compared, mut changed) = (0, 0);
        for step in 0..40 {
            let before: Vec<Env> = t.slots.iter().map(|s| s.env.clone()).collect();
            t.rollout().unwrap();
            for (e, (slot, env)) in t.slots.iter().zip(&before).enumerate() {
                if slot.env.step_count() != env.step_count() + 1 {
                    continue; // the episode ended and the slot holds a fresh one
                }
                let n = env.robots().len();
                let mut action = Action::zeros(n);
                let mut sampled = Vec::with_capacity(n);
                for i in 0..n {
                    let a = slot.local[i].last().map_or([0.0; 2], |s| s.action);
                    sampled.push(DVec2::new(f64::from(a[0]), f64::from(a[1])));
                    if env.robots()[i].needs_decision {
                        action.targets[i] = slot.open[i].as_ref().map(|o| o.sample.action as usize);
                    }
                }
                let mut raw = env.clone();
                raw.step(&Action { targets: action.targets.clone(), velocities: sampled.clone() }).unwrap();
                planner.avoid(env, &sampled, &mut action.velocities);
                let mut shielded = env.clone();
                shielded.step(&action).unwrap();
                assert_eq!(positions(&slot.env), positions(&shielded), "step {step}, env {e}");
                compared += 1;
                changed += usize::from(positions(&raw) != positions(&shielded));
            }
        }
        assert!(compared > 100 && changed > 10, "{compared} env-steps compared, {changed} changed by the shield");
    }

    /// A Hyper-SAMARL trainer on `crowded()` with `guide` (learning rate 5e-3 so that a few
    /// iterations move the mean measurably).
    fn guided(guide: Option<GuideConfig>, num_steps: usize) -> Trainer {
        let policy = PolicyConfig { d_model: 16, heads: 2, ffn: 32, hidden: 32, ..PolicyConfig::default() };
        let train =
            TrainConfig { num_envs: 4, num_steps, threads: 1, learning_rate: 5e-3, num_minibatches: 2, guide, ..TrainConfig::default() };
        Trainer::new(crowded(), policy, train, LearnedMethod::HyperSamarl, 5, Device::Cpu).unwrap()
    }

    #[test]
    fn a_guide_labels_every_sample_with_orcas_velocity_towards_the_robots_target() {
        let orca = OrcaPlannerConfig::default();
        let mut t = guided(Some(GuideConfig { weight: 1.0, decay: 1.0, orca: orca.clone() }), 1);
        let mut planner = OrcaPlanner::new(orca);
        let (mut compared, mut moving) = (0, 0);
        for step in 0..40 {
            let before: Vec<Env> = t.slots.iter().map(|s| s.env.clone()).collect();
            t.rollout().unwrap();
            for (e, (slot, env)) in t.slots.iter().zip(&before).enumerate() {
                let n = env.robots().len();
                // Where the episode ended, the slot holds a fresh one and the step's decisions
                // are the last completed macro-actions; otherwise the open ones.
                let ended = slot.env.step_count() != env.step_count() + 1;
                let mut targets = vec![None; n];
                for (i, target) in targets.iter_mut().enumerate() {
                    if env.robots()[i].needs_decision {
                        let decided = if ended { slot.macros[i].last() } else { slot.open[i].as_ref().map(|o| &o.sample) };
                        *target = decided.map(|m| m.action as usize);
                    }
                }
                let mut demo = vec![DVec2::ZERO; n];
                planner.plan(env, &targets, &mut demo);
                for (i, d) in demo.iter().enumerate() {
                    let s = slot.local[i].last().unwrap();
                    assert_eq!(s.demo, [d.x as f32, d.y as f32], "step {step}, env {e}, robot {i}");
                    compared += 1;
                    moving += usize::from(d.length() > 0.5);
                }
            }
        }
        assert!(compared > 300 && moving > 200, "{compared} samples compared, {moving} with a demonstrated speed over 0.5 m/s");
    }

    /// Mean squared distance (v_pref² units) between the deterministic local mean and ORCA's
    /// velocity towards each robot's current target, over the trainer's envs as they stand.
    fn distance_to_orca(t: &Trainer) -> f64 {
        let mut planner = OrcaPlanner::new(OrcaPlannerConfig::default());
        let (mut sum, mut count) = (0.0, 0);
        for slot in &t.slots {
            let obs = observations(&slot.env, &t.layout);
            let out = tch::no_grad(|| t.net.actor(&hsam_policy::ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &t.layout, Device::Cpu)));
            let mean = Trainer::to_vec(&out.local_mean).unwrap();
            let n = slot.env.robots().len();
            let mut demo = vec![DVec2::ZERO; n];
            planner.plan(&slot.env, &vec![None; n], &mut demo);
            for (i, d) in demo.iter().enumerate() {
                sum += (DVec2::new(f64::from(mean[2 * i]), f64::from(mean[2 * i + 1])) - *d).length_squared();
                count += 1;
            }
        }
        sum / count as f64
    }

    #[test]
    fn the_guide_term_pulls_the_local_mean_to_the_demonstrated_velocity() {
        let guide = GuideConfig { weight: 10.0, decay: 1.0, orca: OrcaPlannerConfig::default() };
        let (mut with, mut without) = (guided(Some(guide), 32), guided(None, 32));
        // (At the start no robot has a target yet: ORCA's velocity and the fresh network's mean are both ≈ 0.)
        let start = distance_to_orca(&with);
        assert_eq!(start, distance_to_orca(&without), "the same seed starts from the same network");
        let mut terms = Vec::new();
        for _ in 0..4 {
            let s = with.iterate().unwrap();
            assert_eq!(s.guide_weight, Some(10.0));
            terms.push(s.guide_loss.unwrap());
            assert_eq!(without.iterate().unwrap().guide_loss, None);
        }
        let (a, b) = (distance_to_orca(&with), distance_to_orca(&without));
        assert!(terms[3] < 0.7 * terms[0], "the term over iterations: {terms:?}");
        assert!(a < 0.5 * b, "distance to ORCA after 4 iterations: guided {a:.3}, unguided {b:.3} (both from {start:.3})");
    }
}
