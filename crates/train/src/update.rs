//! Stages 2–4 of Algorithm 1: GAE on both levels (the time limit ends a
//! return unless `bootstrap_time_limit`), value normalisation, advantage
//! normalisation over active agents; then `update_epochs` PPO epochs over
//! shuffled minibatches: clipped surrogate + entropy bonus + clipped Huber
//! value loss, both levels (+ `[train.guide]`'s term on the local mean, when
//! configured), one Adam step per minibatch with global-norm clipping.

use hsam_policy::model::{categorical_log_prob_entropy, gaussian_log_prob_entropy};
use hsam_policy::{Laps, PACK_MIN_ROWS};
use rand::seq::SliceRandom;
use tch::{Kind, Tensor};

use crate::gae::{Transition, gae};
use crate::ppo::{explained_variance, policy_loss, value_loss};
use crate::rollout::{LocalSample, MacroSample};
use crate::trainer::{LevelStats, TrainError, Trainer};

/// One update's samples with their advantages and (normalised) value targets.
pub(crate) struct Batch {
    pub(crate) local: Vec<LocalSample>,
    pub(crate) local_adv: Vec<f32>,
    pub(crate) local_target: Vec<f32>,
    pub(crate) macros: Vec<MacroSample>,
    pub(crate) macro_adv: Vec<f32>,
    pub(crate) macro_target: Vec<f32>,
    /// Explained variance of the rollout's values for the returns, per level.
    pub(crate) ev_local: f64,
    pub(crate) ev_macro: f64,
    /// Explained variance of the *local* critic's values of the decision states for the macro
    /// returns (NaN without decisions): whether the macro critic or its target fits badly.
    pub(crate) ev_macro_by_local: f64,
}

impl Trainer {
    /// Advantages and returns of every stored transition (drains the slots).
    pub(crate) fn advantages(&mut self) -> Result<Batch, TrainError> {
        let gamma = self.train.gamma as f32;
        let n = self.sim.robots.count;
        let (_, v_local_now) = self.critic_values(&self.all_critic_inputs())?;
        let lambda = self.train.gae_lambda as f32;
        let macro_lambda = self.train.macro_gae_lambda.unwrap_or(self.train.gae_lambda) as f32;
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
                let (adv, ret) = gae(&stream, next, macro_lambda);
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
        let ev_macro_by_local = if macros.is_empty() {
            f64::NAN
        } else {
            let decision_states: Vec<Vec<f32>> = macros.iter().map(|s| s.critic.clone()).collect();
            let (_, v_local) = self.critic_values(&decision_states)?;
            explained_variance(&v_local.iter().map(|&v| ln.denormalize(v)).collect::<Vec<_>>(), &macro_ret)
        };
        Ok(Batch { local, local_adv, local_target, macros, macro_adv, macro_target, ev_local, ev_macro, ev_macro_by_local })
    }

    /// The PPO epochs; returns the mean diagnostics of the local and macro
    /// level, and of `[train.guide]`'s term if there is one.
    pub(crate) fn update(&mut self, batch: &Batch) -> Result<(LevelStats, LevelStats, Option<f64>), TrainError> {
        let Batch { local, local_adv, local_target, macros, macro_adv, macro_target, ev_local, ev_macro, .. } = batch;
        let mb = self.train.num_minibatches;
        let (mut local_stats, mut macro_stats, mut updates, mut macro_updates) =
            (LevelStats::default(), LevelStats::default(), 0usize, 0usize);
        let mut guide_sum: Option<f64> = None;
        let mut local_idx: Vec<usize> = (0..local.len()).collect();
        let mut macro_idx: Vec<usize> = (0..macros.len()).collect();
        let mut laps = std::mem::take(&mut self.laps);
        for _epoch in 0..self.train.update_epochs {
            local_idx.shuffle(&mut self.rng);
            macro_idx.shuffle(&mut self.rng);
            for k in 0..mb {
                let li = chunk(&local_idx, k, mb);
                let mi = chunk(&macro_idx, k, mb);
                if li.is_empty() {
                    continue;
                }
                laps.start();
                let (loss, ls, ms, guide) =
                    self.minibatch_loss(local, li, local_adv, local_target, macros, mi, macro_adv, macro_target, &mut laps)?;
                let value = loss.double_value(&[]);
                if !value.is_finite() {
                    return Err(TrainError::NonFinite { iteration: self.iteration, what: format!("total loss {value}") });
                }
                self.opt.zero_grad();
                loss.backward();
                laps.lap("backward");
                self.opt.step(self.train.max_grad_norm)?;
                laps.lap("optimizer");
                local_stats.add(&ls);
                updates += 1;
                if let Some(g) = guide {
                    *guide_sum.get_or_insert(0.0) += g;
                }
                if let Some(ms) = ms {
                    macro_stats.add(&ms);
                    macro_updates += 1;
                }
            }
        }
        self.laps = laps;
        Ok((
            LevelStats { explained_variance: *ev_local, ..local_stats.scaled(1.0 / updates.max(1) as f64) },
            LevelStats { explained_variance: *ev_macro, ..macro_stats.scaled(1.0 / macro_updates.max(1) as f64) },
            guide_sum.map(|g| g / updates.max(1) as f64),
        ))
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
        laps: &mut Laps,
    ) -> Result<(Tensor, LevelStats, Option<LevelStats>, Option<f64>), TrainError> {
        let t = &self.train;
        let dev = self.device;
        let floats = |v: Vec<f32>| Tensor::from_slice(&v).to_device(dev);

        // One encoder pass: the local samples, then the macro samples.
        let obs: Vec<_> = li.iter().map(|&i| &local[i].obs).chain(mi.iter().map(|&i| &macros[i].obs)).collect();
        let out = self.net.actor_split(&self.net.pack(&obs, dev, PACK_MIN_ROWS), li.len() as i64, laps);

        // Local level.
        let actions = Tensor::from_slice(&li.iter().flat_map(|&i| local[i].action).collect::<Vec<f32>>()).view([-1, 2]).to_device(dev);
        let (new_lp, entropy) = gaussian_log_prob_entropy(&out.local_mean, &out.local_log_std, &actions);
        let old_lp = floats(li.iter().map(|&i| local[i].logprob).collect());
        let adv = floats(li.iter().map(|&i| local_adv[i]).collect());
        let (pg_local, kl, cf) = policy_loss(&new_lp, &old_lp, &adv, t.clip_coef);
        let v_local = self.net.local_value(&self.critic_batch(li.iter().map(|&i| &local[i].critic)));
        let old_v = floats(li.iter().map(|&i| local[i].value).collect());
        let target = floats(li.iter().map(|&i| local_target[i]).collect());
        let vl_local = value_loss(&v_local, &old_v, &target, t.value_clip, t.huber_delta);
        let ent_local = entropy.mean(Kind::Float);
        let mut loss = &pg_local - &ent_local * t.local_ent_coef.unwrap_or(t.ent_coef) + &vl_local * t.vf_coef;
        let local_stats = LevelStats::of_losses(&pg_local, &vl_local, &ent_local, kl, cf);
        // `[train.guide]`: the local mean's squared distance to the demonstrated velocity (v_pref² units).
        let guide_loss = match self.guide_weight() {
            Some(w) => {
                let demo = Tensor::from_slice(&li.iter().flat_map(|&i| local[i].demo).collect::<Vec<f32>>()).view([-1, 2]).to_device(dev);
                let v_pref = self.sim.robots.v_pref;
                let term = (&out.local_mean - demo).square().sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float) / (v_pref * v_pref);
                loss += &term * w;
                Some(term.double_value(&[]))
            }
            None => None,
        };
        let mut macro_stats = None;

        // Macro level (semi-MDP transitions), when allocation is learned.
        if let Some(logits) = &out.macro_logits {
            let actions = Tensor::from_slice(&mi.iter().map(|&i| macros[i].action).collect::<Vec<i64>>()).to_device(dev);
            let (new_lp, entropy) = categorical_log_prob_entropy(logits, &actions);
            let old_lp = floats(mi.iter().map(|&i| macros[i].logprob).collect());
            let adv = floats(mi.iter().map(|&i| macro_adv[i]).collect());
            let (pg_macro, kl, cf) = policy_loss(&new_lp, &old_lp, &adv, t.clip_coef);
            let v_macro = self.net.macro_value(&self.critic_batch(mi.iter().map(|&i| &macros[i].critic)));
            let old_v = floats(mi.iter().map(|&i| macros[i].value).collect());
            let target = floats(mi.iter().map(|&i| macro_target[i]).collect());
            let vl_macro = value_loss(&v_macro, &old_v, &target, t.value_clip, t.huber_delta);
            let ent_macro = entropy.mean(Kind::Float);
            loss = loss + &pg_macro - &ent_macro * t.ent_coef + &vl_macro * t.vf_coef;
            macro_stats = Some(LevelStats::of_losses(&pg_macro, &vl_macro, &ent_macro, kl, cf));
        }
        laps.lap("critics and losses");
        Ok((loss, local_stats, macro_stats, guide_loss))
    }
}

fn chunk(idx: &[usize], k: usize, parts: usize) -> &[usize] {
    let n = idx.len();
    &idx[k * n / parts..(k + 1) * n / parts]
}
