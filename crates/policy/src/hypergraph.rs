//! Hypergraph construction from positions (paper §III-A, §IV-B): Euclidean
//! nearest grouping. Every valid vertex v spans one hyperedge e_v = {v} ∪
//! its k nearest valid vertices (fewer when fewer exist); invalid vertices
//! span no hyperedge and belong to none.
//!
//! - incidence H(v, e) ∈ {0, 1};
//! - weights w(e) = exp(−mean distance from e's centre to its other members
//!   / distance_scale) (1 for a singleton), 0 for the empty edges of invalid vertices;
//! - vertex degrees δ_v = Σ_e w(e) H(v, e), hyperedge degrees ς_e = Σ_v H(v, e).

use tch::{Kind, Tensor};

/// # Shapes
/// `h`: `[B, N, E]` (E = N, edge j centred on vertex j), `w`, `de`: `[B, E]`, `dv`: `[B, N]`.
#[derive(Debug)]
pub struct Hypergraph {
    pub h: Tensor,
    pub w: Tensor,
    pub dv: Tensor,
    pub de: Tensor,
    /// `[B, N]` float 0/1: the vertex exists.
    pub valid: Tensor,
}

/// Builds the hypergraph of `positions` `[B, N, 2]` with validity `valid`
/// `[B, N]` (bool). No gradient flows through the construction.
pub fn build(positions: &Tensor, valid: &Tensor, k: i64, distance_scale: f64) -> Hypergraph {
    tch::no_grad(|| {
        let n = positions.size()[1];
        let diff = positions.unsqueeze(2) - positions.unsqueeze(1);
        let dist = diff.square().sum_dim_intlist(-1, false, Kind::Float).sqrt();
        let far = 1e9;
        // Invalid candidates are infinitely far; each vertex is its own nearest.
        let invalid_col = valid.logical_not().unsqueeze(1);
        let eye = Tensor::eye(n, (Kind::Bool, positions.device())).unsqueeze(0);
        let ranked = dist.masked_fill(&invalid_col, far).masked_fill(&eye, -1.0);
        let take = (k + 1).min(n);
        let (vals, idx) = ranked.topk(take, -1, false, true);
        let member = vals.lt(far / 2.0).to_kind(Kind::Float);
        // Row e of `ht` lists the members of hyperedge e (centred on vertex e).
        let ht = Tensor::zeros([positions.size()[0], n, n], (Kind::Float, positions.device())).scatter(2, &idx, &member);
        let vf = valid.to_kind(Kind::Float);
        let ht = ht * vf.unsqueeze(-1);
        let members = ht.sum_dim_intlist(-1, false, Kind::Float);
        // Mean distance from the centre to the others (self distance counts as 0).
        let sum_d = (dist * &ht).sum_dim_intlist(-1, false, Kind::Float);
        let others = (&members - 1.0).clamp_min(1.0);
        let w = (-(sum_d / others) / distance_scale).exp() * &vf;
        let h = ht.transpose(1, 2).contiguous();
        let dv = (&h * w.unsqueeze(1)).sum_dim_intlist(-1, false, Kind::Float);
        Hypergraph { h, w, dv, de: members, valid: vf }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32], shape: &[i64]) -> Tensor {
        Tensor::from_slice(v).view(shape)
    }

    #[test]
    fn hand_worked_example() {
        // Four vertices on a line at x = 0, 1, 3, 10 and one invalid one; k = 1.
        let pos = t(&[0., 0., 1., 0., 3., 0., 10., 0., 2., 0.], &[1, 5, 2]);
        let valid = Tensor::from_slice(&[true, true, true, true, false]).view([1, 5]);
        let g = build(&pos, &valid, 1, 1.0);
        // Edge centred on 0: {0, 1}; on 1: {1, 0}; on 2: {2, 1}; on 3: {3, 2}; on 4: {}.
        let expected_h = [
            [1., 1., 0., 0., 0.], // vertex 0 is in e0, e1
            [1., 1., 1., 0., 0.], // vertex 1 in e0, e1, e2
            [0., 0., 1., 1., 0.], // vertex 2 in e2, e3
            [0., 0., 0., 1., 0.], // vertex 3 in e3
            [0., 0., 0., 0., 0.], // invalid vertex 4 nowhere
        ];
        let h: Vec<f32> = g.h.view([-1]).try_into().unwrap();
        assert_eq!(h, expected_h.concat());
        let de: Vec<f32> = g.de.view([-1]).try_into().unwrap();
        assert_eq!(de, vec![2., 2., 2., 2., 0.]);
        // w(e) = exp(-distance to the one other member): 1, 1, 2, 7 m.
        let w: Vec<f32> = g.w.view([-1]).try_into().unwrap();
        let e = |x: f32| (-x).exp();
        for (a, b) in w.iter().zip([e(1.), e(1.), e(2.), e(7.), 0.]) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
        // δ_v = Σ_e w(e) H(v, e).
        let dv: Vec<f32> = g.dv.view([-1]).try_into().unwrap();
        for (a, b) in dv.iter().zip([e(1.) * 2., e(1.) * 2. + e(2.), e(2.) + e(7.), e(7.), 0.]) {
            assert!((a - b).abs() < 1e-6, "{dv:?}");
        }
    }

    #[test]
    fn k_larger_than_the_valid_set() {
        let pos = t(&[0., 0., 1., 1.], &[1, 2, 2]);
        let valid = Tensor::from_slice(&[true, true]).view([1, 2]);
        let g = build(&pos, &valid, 5, 1.0);
        let de: Vec<f32> = g.de.view([-1]).try_into().unwrap();
        assert_eq!(de, vec![2., 2.]);
    }
}
