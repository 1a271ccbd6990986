//! Learned nonlinear hypergraph diffusion, the paper's Eq. (Diffusion):
//!
//! G(k+1) = (α N(G(k)) + (1 − α) E) / φ(α N(G(k)) + (1 − α) E),
//! N(G) = η(H W σ(Hᵀ ϱ(D_V^{-1/2} G))),
//! ϱ(x) = x^p, σ(x) = MLP((D_E^{-1} x)^{1/p}), η(x) = MLP(D_V^{-1/2} x),
//! φ(G) = 2 · sqrt(Σ_e w(e) ‖μ_e‖²), E = X⁺ / φ(X⁺),
//!
//! In φ, μ is the hyperedge p-mean of HyperND (Prokopchik et al. 2022),
//! μ = (D_E^{-1} Hᵀ ϱ(D_V^{-1/2} G))^{1/p}, i.e. σ without its MLP: that keeps
//! φ homogeneous of degree 1 (φ(cG) = c φ(G)), so every iterate is exactly
//! φ-normalised (φ(G(k)) = 1). With the learned σ inside φ the output's
//! scale would drift with the MLP's weights (measured: φ(G*) ≈ 10 at
//! initialisation). The learned σ and η parameterise the diffusion map N.
//!
//! iterated from G(0) = E until ‖G(k+1) − G(k)‖ / ‖G(k+1)‖ ≤ ε, or K_max
//! iterations, with gradients through the unrolled loop (`gradient =
//! "unrolled"`, the default) or through the last iteration only (`"one-step"`:
//! Jacobian-free backprop of the fixed point).
//!
//! Convergence is per sample: a sample whose change is ≤ ε keeps that
//! iterate while the rest of the batch goes on, so its G* is the one it would
//! get alone, whichever other samples share its batch (an episode's actions do
//! not depend on the episodes evaluated beside it, nor on the packing group a
//! row lands in; tested).
//!
//! Positivity: x^p and x^{1/p} need non-negative inputs. X⁺ = softplus(X_ST),
//! and both MLPs end in a softplus, so every quantity raised to a power is
//! ≥ 0 by construction (and clamped at 0 against rounding). Invalid vertices
//! are zeroed after every step; degrees are clamped away from 0 before the
//! inverse square root.

use tch::nn;
use tch::{Kind, Tensor};

use crate::config::{DiffusionConfig, DiffusionGradient};
use crate::encoder::{counted_linear, linear};
use crate::hypergraph::Hypergraph;

const EPS: f64 = 1e-6;

/// Two-layer MLP ending in softplus (keeps the diffusion non-negative).
#[derive(Debug)]
struct PositiveMlp {
    l1: nn::Linear,
    l2: nn::Linear,
}

impl PositiveMlp {
    fn new(vs: &nn::Path, d: i64) -> Self {
        Self { l1: linear(vs / "l1", d, d, 2f64.sqrt()), l2: linear(vs / "l2", d, d, 1.0) }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        let h = counted_linear(&self.l1, x).relu();
        counted_linear(&self.l2, &h).softplus()
    }
}

/// The diffusion operator with its learned σ and η.
#[derive(Debug)]
pub struct Diffusion {
    sigma: PositiveMlp,
    eta: PositiveMlp,
    cfg: DiffusionConfig,
}

/// Result of a diffusion.
#[derive(Debug)]
pub struct Diffused {
    /// G* `[B, N, d]`.
    pub g: Tensor,
    /// Iterations run.
    pub iterations: i64,
    /// Relative change of the last iteration, max over the samples still iterating then
    /// (≤ ε exactly when every sample converged).
    pub last_change: f64,
}

impl Diffusion {
    pub fn new(vs: &nn::Path, d: i64, cfg: &DiffusionConfig) -> Self {
        Self { sigma: PositiveMlp::new(&(vs / "sigma"), d), eta: PositiveMlp::new(&(vs / "eta"), d), cfg: cfg.clone() }
    }

    /// The hyperedge p-mean (D_E^{-1} Hᵀ ϱ(D_V^{-1/2} G))^{1/p} `[B, E, d]`,
    /// zero on empty hyperedges. 1-homogeneous: p_mean(G / c) = p_mean(G) / c.
    fn p_mean(&self, ops: &Operators, g: &Tensor) -> Tensor {
        let p = self.cfg.p;
        let rho = (g * &ops.dv_inv_sqrt).clamp_min(0.0).pow_tensor_scalar(p);
        let x = ops.ht.matmul(&rho);
        crate::profile::flops::product(&x, ops.ht.size()[2]);
        let x = x * &ops.de_inv;
        // The derivative of x^{1/p} is infinite at 0: clamp below at 1e-12,
        // where the gradient is then 0 (the value error is at most 1e-12^{1/p}).
        x.clamp_min(1e-12).pow_tensor_scalar(1.0 / p) * &ops.live
    }

    /// φ `[B, 1, 1]` of the G whose p-mean is `mu`.
    fn phi_of_mean(ops: &Operators, mu: &Tensor) -> Tensor {
        let s = (mu.square().sum_dim_intlist(-1, false, Kind::Float) * &ops.w).sum_dim_intlist(-1, false, Kind::Float);
        (s.clamp_min(EPS).sqrt() * 2.0).view([-1, 1, 1])
    }

    /// N(G) `[B, N, d]` from G's p-mean `mu`: σ (the learned MLP) on the
    /// p-mean gives the per-hyperedge features, summed back to the vertices.
    fn map_of_mean(&self, ops: &Operators, mu: &Tensor) -> Tensor {
        let edges = self.sigma.forward(mu) * &ops.live;
        let to_vertices = ops.hw.matmul(&edges);
        crate::profile::flops::product(&to_vertices, ops.hw.size()[2]);
        self.eta.forward(&(to_vertices * &ops.dv_inv_sqrt)) * &ops.valid
    }

    /// φ(G) `[B, 1, 1]`.
    pub fn phi(&self, hg: &Hypergraph, g: &Tensor) -> Tensor {
        let ops = Operators::new(hg);
        Self::phi_of_mean(&ops, &self.p_mean(&ops, g))
    }

    /// N(G) `[B, N, d]`.
    pub fn diffusion_map(&self, hg: &Hypergraph, g: &Tensor) -> Tensor {
        let ops = Operators::new(hg);
        self.map_of_mean(&ops, &self.p_mean(&ops, g))
    }

    /// One iteration from G (with p-mean `mu`): F = α N(G) + (1 − α) E,
    /// G' = F / φ(F), returned with its p-mean (that of F over φ(F)).
    fn iterate(&self, ops: &Operators, mu: &Tensor, e: &Tensor) -> (Tensor, Tensor) {
        let a = self.cfg.alpha;
        let f = self.map_of_mean(ops, mu) * a + e * (1.0 - a);
        let mu_f = self.p_mean(ops, &f);
        let phi = Self::phi_of_mean(ops, &mu_f);
        (&f / &phi, mu_f / phi)
    }

    /// Diffuses vertex features `x_st` `[B, N, d]` on `hg`.
    ///
    /// With [`DiffusionGradient::OneStep`] and a graph to record (`x_st`
    /// requires grad), the iterations run without a graph and the last one
    /// is recomputed from the detached previous iterate with it: the same
    /// values, gradients of one iteration (plus E's direct path).
    pub fn forward(&self, hg: &Hypergraph, x_st: &Tensor) -> Diffused {
        let ops = Operators::new(hg);
        let x_pos = x_st.softplus() * &ops.valid;
        let mu_x = self.p_mean(&ops, &x_pos);
        let phi = Self::phi_of_mean(&ops, &mu_x);
        let e = &x_pos / &phi;
        let one_step = self.cfg.gradient == DiffusionGradient::OneStep && x_st.requires_grad();
        let step = |mu: &Tensor| if one_step { tch::no_grad(|| self.iterate(&ops, mu, &e)) } else { self.iterate(&ops, mu, &e) };
        let (mut g, mut mu) = (e.shallow_clone(), mu_x / phi);
        let mut prev_mu = mu.shallow_clone();
        let mut done = Tensor::zeros([x_st.size()[0]], (Kind::Bool, x_st.device()));
        let mut iterations = 0;
        let mut last_change = f64::INFINITY;
        while iterations < self.cfg.k_max {
            let (next, next_mu) = step(&mu);
            iterations += 1;
            let (change, newly_done) = tch::no_grad(|| {
                let num = (&next - &g).square().sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float).sqrt();
                let den = next.square().sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float).sqrt().clamp_min(EPS);
                let change = (num / den).masked_fill(&done, 0.0);
                let newly_done = change.le(self.cfg.epsilon).logical_or(&done);
                (change, newly_done)
            });
            let keep = done.view([-1, 1, 1]);
            prev_mu = prev_mu.where_self(&keep, &mu);
            g = g.where_self(&keep, &next);
            mu = mu.where_self(&keep, &next_mu);
            done = newly_done;
            last_change = change.max().double_value(&[]);
            if last_change <= self.cfg.epsilon {
                break;
            }
        }
        if one_step {
            g = self.iterate(&ops, &prev_mu.detach(), &e).0;
        }
        Diffused { g, iterations, last_change }
    }
}

/// The hypergraph's operators, computed once per diffusion.
struct Operators {
    /// D_V^{-1/2} `[B, N, 1]` (0 on invalid vertices).
    dv_inv_sqrt: Tensor,
    /// Hᵀ `[B, E, N]`.
    ht: Tensor,
    /// D_E^{-1} `[B, E, 1]` (0 on empty hyperedges).
    de_inv: Tensor,
    /// 1 on non-empty hyperedges `[B, E, 1]`.
    live: Tensor,
    /// H W `[B, N, E]`.
    hw: Tensor,
    /// w(e) `[B, E]`.
    w: Tensor,
    /// 1 on valid vertices `[B, N, 1]`.
    valid: Tensor,
}

impl Operators {
    fn new(hg: &Hypergraph) -> Self {
        let valid = hg.valid.unsqueeze(-1);
        let live = hg.de.gt(0.0).to_kind(Kind::Float).unsqueeze(-1);
        Self {
            dv_inv_sqrt: hg.dv.clamp_min(EPS).pow_tensor_scalar(-0.5).unsqueeze(-1) * &valid,
            ht: hg.h.transpose(1, 2).contiguous(),
            de_inv: hg.de.clamp_min(1.0).reciprocal().unsqueeze(-1) * &live,
            live,
            hw: &hg.h * hg.w.unsqueeze(1),
            w: hg.w.shallow_clone(),
            valid,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hypergraph;
    use tch::{Device, nn::VarStore};

    fn random_case(seed: i64, b: i64, n: i64, d: i64) -> (Tensor, Tensor, Tensor) {
        crate::init::seeded(seed, || {
            let pos = Tensor::randn([b, n, 2], (Kind::Float, Device::Cpu)) * 5.0;
            let valid = Tensor::rand([b, n], (Kind::Float, Device::Cpu)).gt(0.2);
            let x = Tensor::randn([b, n, d], (Kind::Float, Device::Cpu));
            (pos, valid, x)
        })
    }

    fn model(seed: i64) -> (VarStore, Diffusion) {
        crate::init::seeded(seed, || {
            let vs = VarStore::new(Device::Cpu);
            let m = Diffusion::new(&vs.root(), 16, &DiffusionConfig { k_max: 30, ..DiffusionConfig::default() });
            (vs, m)
        })
    }

    #[test]
    fn converges_on_random_inputs_within_k_max() {
        for seed in 0..5 {
            let (_vs, m) = model(seed);
            let (pos, valid, x) = random_case(100 + seed, 4, 12, 16);
            let hg = hypergraph::build(&pos, &valid, 3, 5.0);
            let out = m.forward(&hg, &x);
            assert!(out.last_change <= 1e-3, "seed {seed}: change {} after {} iterations", out.last_change, out.iterations);
            assert!(out.iterations < 30);
        }
    }

    #[test]
    fn output_is_phi_normalised_and_non_negative() {
        let (_vs, m) = model(1);
        let (pos, valid, x) = random_case(7, 3, 10, 16);
        let hg = hypergraph::build(&pos, &valid, 2, 5.0);
        let out = m.forward(&hg, &x);
        let phi: Vec<f32> = m.phi(&hg, &out.g).view([-1]).try_into().unwrap();
        // φ is 1-homogeneous, so G* = F / φ(F) has φ(G*) = 1.
        for v in phi {
            assert!((v - 1.0).abs() < 1e-3, "φ(G*) = {v}");
        }
        assert!(out.g.min().double_value(&[]) >= 0.0);
        // Invalid vertices stay zero.
        let inv = valid.logical_not().unsqueeze(-1).to_kind(Kind::Float);
        assert_eq!((&out.g * inv).abs().sum(Kind::Float).double_value(&[]), 0.0);
    }

    /// Convergence is per sample: in a batch whose samples need different
    /// numbers of iterations, each sample's G* is the one it gets alone. (A
    /// sample iterated on to the batch's count moves by more than the
    /// tolerance, so this would fail under a batch-wide stopping rule.)
    #[test]
    fn each_sample_converges_as_it_would_alone() {
        let (_vs, mut m) = model(3);
        // Between these samples' third changes (1.9e-4 … 2.8e-4): two stop at 3 iterations, four at 4.
        m.cfg.epsilon = 2.2e-4;
        let (pos, valid, x) = random_case(23, 6, 12, 16);
        let hg = hypergraph::build(&pos, &valid, 3, 5.0);
        let batch = m.forward(&hg, &x);
        let sample = |t: &Tensor, i: i64| t.narrow(0, i, 1);
        let graph = |i: i64| Hypergraph {
            h: sample(&hg.h, i),
            w: sample(&hg.w, i),
            dv: sample(&hg.dv, i),
            de: sample(&hg.de, i),
            valid: sample(&hg.valid, i),
        };
        let alone: Vec<Diffused> = (0..6).map(|i| m.forward(&graph(i), &sample(&x, i))).collect();
        let counts: Vec<i64> = alone.iter().map(|d| d.iterations).collect();
        assert_eq!(Some(batch.iterations), counts.iter().copied().max());
        let fastest = (0..6).min_by_key(|&i| counts[i as usize]).unwrap_or(0);
        assert!(counts[fastest as usize] < batch.iterations, "the case needs samples that converge at different iterations: {counts:?}");
        let diff = |a: &Tensor, b: &Tensor| ((a - b).norm() / b.norm()).double_value(&[]);
        for (i, one) in alone.iter().enumerate() {
            let d = diff(&sample(&batch.g, i as i64), &one.g);
            assert!(d < 1e-7, "sample {i}: |batch - alone| / |alone| = {d}");
        }
        m.cfg.epsilon = 1e-30;
        m.cfg.k_max = batch.iterations;
        let d = diff(&m.forward(&graph(fastest), &sample(&x, fastest)).g, &alone[fastest as usize].g);
        assert!(d > 1e-6, "iterating on should move the fastest sample: {d}");
    }

    #[test]
    fn equivariant_to_vertex_order() {
        let (_vs, m) = model(2);
        let (pos, valid, x) = random_case(11, 2, 9, 16);
        let perm = Tensor::from_slice(&[4i64, 0, 8, 2, 7, 1, 3, 6, 5]);
        let hg = hypergraph::build(&pos, &valid, 3, 5.0);
        let out = m.forward(&hg, &x).g;
        let hp = hypergraph::build(&pos.index_select(1, &perm), &valid.index_select(1, &perm), 3, 5.0);
        let outp = m.forward(&hp, &x.index_select(1, &perm)).g;
        let diff = (out.index_select(1, &perm) - outp).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{diff}");
    }

    #[test]
    fn gradients_are_finite_through_the_unrolled_iterations() {
        let (vs, m) = model(3);
        let (pos, valid, x) = random_case(13, 2, 8, 16);
        let x = x.set_requires_grad(true);
        let hg = hypergraph::build(&pos, &valid, 3, 5.0);
        let out = m.forward(&hg, &x);
        assert!(out.iterations >= 2);
        out.g.square().sum(Kind::Float).backward();
        let gx = x.grad();
        assert!(gx.isfinite().all().int64_value(&[]) == 1);
        assert!(gx.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined() && g.isfinite().all().int64_value(&[]) == 1, "{name}");
        }
    }

    /// The one-step gradient changes the backward only: the forward equals
    /// the unrolled one, and every parameter still gets a finite, non-zero gradient.
    #[test]
    fn one_step_gradient_keeps_the_unrolled_forward() {
        let (pos, valid, x) = random_case(17, 3, 10, 16);
        let hg = hypergraph::build(&pos, &valid, 3, 5.0);
        // The same weights for both rules (copied: tests share libtorch's global generator).
        let (reference, _) = model(4);
        let run = |gradient| {
            let (mut vs, m) = crate::init::unseeded(|| {
                let vs = VarStore::new(Device::Cpu);
                let m = Diffusion::new(&vs.root(), 16, &DiffusionConfig { gradient, ..DiffusionConfig::default() });
                (vs, m)
            });
            vs.copy(&reference).unwrap();
            let x = x.copy().set_requires_grad(true);
            let out = m.forward(&hg, &x);
            out.g.sum(Kind::Float).backward();
            for (name, v) in vs.variables() {
                let g = v.grad();
                assert!(g.defined() && g.isfinite().all().int64_value(&[]) == 1, "{gradient:?}: {name}");
                assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{gradient:?}: {name} has a zero gradient");
            }
            (out.g.detach(), out.iterations, x.grad())
        };
        let (g1, k1, dx1) = run(DiffusionGradient::OneStep);
        let (gu, ku, dxu) = run(DiffusionGradient::Unrolled);
        assert_eq!(k1, ku);
        assert!(k1 >= 2, "the case must iterate more than once to tell the rules apart");
        assert!((&g1 - &gu).abs().max().double_value(&[]) < 1e-6);
        assert!((&dx1 - &dxu).abs().max().double_value(&[]) > 0.0, "the one-step rule should change the input gradient");
    }
}
