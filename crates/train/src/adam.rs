//! Adam (Kingma & Ba) with global-norm gradient clipping, written out so its
//! moment estimates can be checkpointed and restored exactly (tch's
//! optimiser does not expose its state).

use tch::nn::VarStore;
use tch::{Kind, Tensor};

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub eps: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub steps: i64,
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    /// Optimises every trainable variable of `vs` (in name order).
    pub fn new(vs: &VarStore, lr: f64, eps: f64) -> Self {
        let mut params: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { lr, eps, beta1: 0.9, beta2: 0.999, steps: 0, params, m, v }
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// Clips gradients to a global norm of `max_grad_norm`, takes one step;
    /// returns the norm before clipping (an error only if libtorch cannot
    /// hand the squared sums back).
    ///
    /// One host sync per step (the per-tensor squared sums come back together
    /// and are added in parameter order, as before); the moments are updated
    /// in place.
    pub fn step(&mut self, max_grad_norm: f64) -> Result<f64, tch::TchError> {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self
                .params
                .iter()
                .map(|(_, p)| {
                    let g = p.grad();
                    if g.defined() { g } else { p.zeros_like() }
                })
                .collect();
            let squares: Vec<Tensor> = grads.iter().map(|g| g.square().sum(Kind::Double)).collect();
            let squares = Vec::<f64>::try_from(Tensor::stack(&squares, 0))?;
            let norm = squares.iter().sum::<f64>().sqrt();
            let scale = if norm > max_grad_norm { max_grad_norm / (norm + 1e-6) } else { 1.0 };
            self.steps += 1;
            let bc1 = 1.0 - self.beta1.powi(self.steps as i32);
            let bc2 = 1.0 - self.beta2.powi(self.steps as i32);
            for (i, g) in grads.into_iter().enumerate() {
                let g = g * scale;
                self.m[i] *= self.beta1;
                self.m[i] += &g * (1.0 - self.beta1);
                self.v[i] *= self.beta2;
                self.v[i] += g.square() * (1.0 - self.beta2);
                let update = (&self.m[i] / bc1) / ((&self.v[i] / bc2).sqrt() + self.eps) * self.lr;
                self.params[i].1 -= update;
            }
            Ok(norm)
        })
    }

    /// Moment estimates as named tensors (for checkpoints).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("adam.m.{name}"), self.m[i].shallow_clone()));
            out.push((format!("adam.v.{name}"), self.v[i].shallow_clone()));
        }
        out
    }

    /// Restores moment estimates saved by [`Adam::state`]; names every
    /// missing or mis-shaped tensor.
    pub fn load_state(&mut self, named: &[(String, Tensor)], steps: i64) -> Result<(), String> {
        let find = |key: &str| named.iter().find(|(n, _)| n == key).map(|(_, t)| t);
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (slot, store) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("adam.{slot}.{name}");
                let t = find(&key).ok_or_else(|| format!("optimiser state `{key}` is missing"))?;
                if t.size() != p.size() {
                    return Err(format!("optimiser state `{key}` has shape {:?}, the parameter {:?}", t.size(), p.size()));
                }
                // Into the optimiser's own storage: the moments are updated in place.
                store.copy_(t);
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{Init, OptimizerConfig, VarStore};
    use tch::{Device, nn};

    /// Two parameters and a quadratic loss whose gradient changes every step.
    fn problem() -> (VarStore, Tensor, Tensor) {
        let vs = VarStore::new(Device::Cpu);
        let a = vs.root().var("a", &[3, 2], Init::Const(0.5));
        let b = vs.root().var("b", &[4], Init::Const(-1.0));
        (vs, a, b)
    }

    fn loss(a: &Tensor, b: &Tensor, step: i64) -> Tensor {
        let k = 1.0 + step as f64;
        (a * k - 2.0).square().sum(Kind::Float) + (b * b * 0.5 - k).square().sum(Kind::Float)
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::try_from(t.view([-1])).unwrap()
    }

    #[test]
    fn without_clipping_it_follows_libtorchs_adam() {
        let (vs, a, b) = problem();
        let (vs_ref, a_ref, b_ref) = problem();
        let mut ours = Adam::new(&vs, 0.01, 1e-8);
        let mut reference = nn::Adam::default().build(&vs_ref, 0.01).unwrap();
        for step in 0..50 {
            ours.zero_grad();
            loss(&a, &b, step).backward();
            ours.step(f64::INFINITY).unwrap();
            reference.zero_grad();
            loss(&a_ref, &b_ref, step).backward();
            reference.step();
        }
        for (x, y) in [(&a, &a_ref), (&b, &b_ref)] {
            let (x, y) = (values(x), values(y));
            assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-5), "{x:?} vs {y:?}");
        }
        assert!(values(&a).iter().all(|&v| (v - 0.5).abs() > 0.1), "the parameters moved");
    }

    #[test]
    fn clipping_rescales_the_gradient_to_the_global_norm() {
        // A gradient of norm n clipped to c steps like the same gradient scaled by c / n.
        let (vs, a, b) = problem();
        let (vs_ref, a_ref, b_ref) = problem();
        let mut clipped = Adam::new(&vs, 0.01, 1e-8);
        let mut scaled = Adam::new(&vs_ref, 0.01, 1e-8);
        for step in 0..5 {
            clipped.zero_grad();
            loss(&a, &b, step).backward();
            let grads = [&a, &b].map(|p| p.grad().square().sum(Kind::Double).double_value(&[]));
            let n = grads.iter().sum::<f64>().sqrt();
            assert!(n > 1.0, "the test needs a gradient above the clip norm ({n})");
            let returned = clipped.step(1.0).unwrap();
            assert!((returned - n).abs() <= 1e-9 * n, "step returns the norm before clipping: {returned} vs {n}");
            scaled.zero_grad();
            (loss(&a_ref, &b_ref, step) * (1.0 / (n + 1e-6))).backward();
            scaled.step(f64::INFINITY).unwrap();
        }
        for (x, y) in [(&a, &a_ref), (&b, &b_ref)] {
            let (x, y) = (values(x), values(y));
            assert!(x.iter().zip(&y).all(|(p, q)| (p - q).abs() < 1e-6), "{x:?} vs {y:?}");
        }
    }

    #[test]
    fn restored_moments_continue_the_same_trajectory() {
        let (vs, a, b) = problem();
        let mut first = Adam::new(&vs, 0.01, 1e-8);
        for step in 0..3 {
            first.zero_grad();
            loss(&a, &b, step).backward();
            first.step(1.0).unwrap();
        }
        let (vs2, a2, b2) = problem();
        tch::no_grad(|| {
            a2.shallow_clone().copy_(&a);
            b2.shallow_clone().copy_(&b);
        });
        let saved: Vec<(String, Tensor)> = first.state().into_iter().map(|(n, t)| (n, t.copy())).collect();
        let mut second = Adam::new(&vs2, 0.01, 1e-8);
        second.load_state(&saved, first.steps).unwrap();
        for step in 3..6 {
            first.zero_grad();
            loss(&a, &b, step).backward();
            first.step(1.0).unwrap();
            second.zero_grad();
            loss(&a2, &b2, step).backward();
            second.step(1.0).unwrap();
        }
        assert_eq!(values(&a), values(&a2));
        assert_eq!(values(&b), values(&b2));
        // The loaded tensors were copied, not adopted: the optimiser's in-place updates left them alone.
        let m_a = saved.iter().find(|(n, _)| n == "adam.m.a").map(|(_, t)| values(t)).unwrap();
        assert_ne!(m_a, values(&second.state()[0].1));
        let err = second.load_state(&saved[1..], 3).unwrap_err();
        assert!(err.contains("adam.m.a") && err.contains("missing"), "{err}");
    }
}
