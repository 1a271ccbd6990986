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
    /// returns the norm before clipping.
    pub fn step(&mut self, max_grad_norm: f64) -> f64 {
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self
                .params
                .iter()
                .map(|(_, p)| {
                    let g = p.grad();
                    if g.defined() { g } else { p.zeros_like() }
                })
                .collect();
            let norm = grads.iter().map(|g| g.square().sum(Kind::Double).double_value(&[])).sum::<f64>().sqrt();
            let scale = if norm > max_grad_norm { max_grad_norm / (norm + 1e-6) } else { 1.0 };
            self.steps += 1;
            let bc1 = 1.0 - self.beta1.powi(self.steps as i32);
            let bc2 = 1.0 - self.beta2.powi(self.steps as i32);
            for (i, g) in grads.into_iter().enumerate() {
                let g = g * scale;
                self.m[i] = &self.m[i] * self.beta1 + &g * (1.0 - self.beta1);
                self.v[i] = &self.v[i] * self.beta2 + g.square() * (1.0 - self.beta2);
                let update = (&self.m[i] / bc1) / ((&self.v[i] / bc2).sqrt() + self.eps) * self.lr;
                self.params[i].1 -= update;
            }
            norm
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
                *store = t.to_kind(p.kind()).to_device(p.device());
            }
        }
        self.steps = steps;
        Ok(())
    }
}
