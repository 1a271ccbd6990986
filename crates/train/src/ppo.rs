//! PPO losses (CleanRL names): the clipped surrogate, the clipped Huber
//! value loss of MAPPO, and the diagnostics approx_kl and clipfrac.

use tch::{Kind, Tensor};

/// Clipped surrogate policy loss (to minimise) and its diagnostics.
///
/// # Shapes
/// `new_logprob`, `old_logprob`, `advantages`: `[B]` → scalar loss.
pub fn policy_loss(new_logprob: &Tensor, old_logprob: &Tensor, advantages: &Tensor, clip_coef: f64) -> (Tensor, f64, f64) {
    let logratio = new_logprob - old_logprob;
    let ratio = logratio.exp();
    let pg1 = -advantages * &ratio;
    let pg2 = -advantages * ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef);
    let loss = pg1.maximum(&pg2).mean(Kind::Float);
    let (approx_kl, clipfrac) = tch::no_grad(|| {
        // k3 estimator of KL(old || new) (Schulman 2020), as in CleanRL.
        let kl = ((&ratio - 1.0) - &logratio).mean(Kind::Float).double_value(&[]);
        let cf = (&ratio - 1.0).abs().gt(clip_coef).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
        (kl, cf)
    });
    (loss, approx_kl, clipfrac)
}

/// Huber loss with threshold `delta`, elementwise.
pub fn huber(error: &Tensor, delta: f64) -> Tensor {
    let a = error.abs();
    let quadratic = a.clamp_max(delta);
    let linear = &a - &quadratic;
    quadratic.square() * 0.5 + linear * delta
}

/// MAPPO's clipped value loss: max(Huber(V − R), Huber(V_clip − R)) with
/// V_clip = V_old + clip(V − V_old, ±clip).
///
/// # Shapes
/// `values`, `old_values`, `returns`: `[B]` (all normalised) → scalar.
pub fn value_loss(values: &Tensor, old_values: &Tensor, returns: &Tensor, clip: f64, delta: f64) -> Tensor {
    let clipped = old_values + (values - old_values).clamp(-clip, clip);
    let a = huber(&(values - returns), delta);
    let b = huber(&(clipped - returns), delta);
    a.maximum(&b).mean(Kind::Float)
}

/// Explained variance of `values` for `returns` (1 is perfect, ≤ 0 useless).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len() as f64;
    if returns.len() < 2 {
        return f64::NAN;
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
    let r: Vec<f64> = returns.iter().map(|&x| f64::from(x)).collect();
    let d: Vec<f64> = returns.iter().zip(values).map(|(&a, &b)| f64::from(a) - f64::from(b)).collect();
    let var = |v: &[f64]| {
        let m = mean(v);
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&r);
    if vr == 0.0 { f64::NAN } else { 1.0 - var(&d) / vr }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    #[test]
    fn clipped_surrogate_on_a_tiny_batch() {
        // ratios e^{0.5}≈1.6487, 1, e^{-0.5}≈0.6065; advantages 1, -2, 3; clip 0.2.
        let new = t(&[0.5, 0.0, -0.5]);
        let old = t(&[0.0, 0.0, 0.0]);
        let adv = t(&[1.0, -2.0, 3.0]);
        let (loss, kl, cf) = policy_loss(&new, &old, &adv, 0.2);
        // per sample: max(-A r, -A clip(r)):
        //   A=1,  r=1.6487: max(-1.6487, -1.2) = -1.2
        //   A=-2, r=1:      max(2, 2) = 2
        //   A=3,  r=0.6065: max(-1.8196, -2.4) = -1.8196
        let r0 = 0.5f64.exp();
        let r2 = (-0.5f64).exp();
        let expected = (-1.2 + 2.0 - 3.0 * r2) / 3.0;
        assert!((loss.double_value(&[]) - expected).abs() < 1e-6);
        let expected_kl = ((r0 - 1.0 - 0.5) + 0.0 + (r2 - 1.0 + 0.5)) / 3.0;
        assert!((kl - expected_kl).abs() < 1e-6);
        assert!((cf - 2.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn clipped_huber_value_loss_on_a_tiny_batch() {
        // δ = 1, clip 0.2. Sample 1: V=2, V_old=1, R=0 → V_clip=1.2;
        // Huber(2)=1.5, Huber(1.2)=0.7 → 1.5. Sample 2: V=0.5, V_old=0.4, R=0.6
        // → V_clip=0.5; Huber(-0.1)=0.005 both → 0.005. Sample 3: V=0, V_old=1,
        // R=0 → V_clip=0.8: Huber(0)=0, Huber(0.8)=0.32 → 0.32.
        let l = value_loss(&t(&[2.0, 0.5, 0.0]), &t(&[1.0, 0.4, 1.0]), &t(&[0.0, 0.6, 0.0]), 0.2, 1.0);
        assert!((l.double_value(&[]) - (1.5 + 0.005 + 0.32) / 3.0).abs() < 1e-6);
    }

    #[test]
    fn explained_variance_extremes() {
        assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[2.0, 2.0, 2.0], &[1.0, 2.0, 3.0]).abs() < 1e-12);
    }
}

#[cfg(test)]
mod sign_tests {
    use super::*;
    use crate::adam::Adam;
    use hsam_policy::model::gaussian_log_prob_entropy;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;
    use tch::Device;
    use tch::nn::{Init, VarStore};

    /// Actions with positive advantage become more likely: a Gaussian whose
    /// advantage is its first coordinate moves its mean up.
    #[test]
    fn ppo_step_moves_the_mean_towards_advantageous_actions() {
        // Draws from an own stream: libtorch's global generator is shared with
        // the tests running beside this one in the same process.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let vs = VarStore::new(Device::Cpu);
        let mean = vs.root().var("mean", &[1, 2], Init::Const(0.0));
        let log_std = vs.root().var("log_std", &[2], Init::Const(0.0));
        let mut opt = Adam::new(&vs, 0.05, 1e-5);
        for _ in 0..20 {
            let draws: Vec<f32> = (0..512).map(|_| rng.sample(StandardNormal)).collect();
            let eps = Tensor::from_slice(&draws).view([256, 2]);
            let actions = tch::no_grad(|| mean.expand([256, 2], false) + &eps);
            let (old_lp, _) = tch::no_grad(|| gaussian_log_prob_entropy(&mean.expand([256, 2], false), &log_std, &actions));
            let adv = actions.select(1, 0);
            let (new_lp, _) = gaussian_log_prob_entropy(&mean.expand([256, 2], false), &log_std, &actions);
            let (loss, _, _) = policy_loss(&new_lp, &old_lp, &adv, 0.2);
            opt.zero_grad();
            loss.backward();
            opt.step(10.0).unwrap();
        }
        let m: Vec<f32> = mean.view([-1]).try_into().unwrap();
        assert!(m[0] > 0.5 && m[1].abs() < 0.3, "{m:?}");
    }
}
