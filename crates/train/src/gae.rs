//! Generalized advantage estimation (Schulman et al. 2015), for step
//! transitions and for semi-MDP macro transitions.
//!
//! A transition is (reward, value, discount to the next transition, end):
//! - `discount` is γ for one env step, γ^τ for a macro-action that lasted τ
//!   steps (its reward already being the discounted sum over those steps);
//! - `end` says how the stream continues after it: `Continue`, `Terminated`
//!   (no bootstrap), or `Truncated(v)` (bootstrap from the value v of the
//!   state where the episode was cut).
//!
//! Transitions are in time order for one agent; episode boundaries are
//! marked by `Terminated` / `Truncated`; the stream may stop mid-episode at
//! the end of a rollout, bootstrapped with `last_value`.

/// How a transition's successor is valued.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum End {
    Continue,
    Terminated,
    Truncated(f32),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    pub reward: f32,
    pub value: f32,
    pub discount: f32,
    pub end: End,
}

/// Advantages and returns (advantage + value) of one agent's stream.
/// `last_value` values the state after the last transition when that one
/// `Continue`s (the rollout stopped mid-episode).
pub fn gae(stream: &[Transition], last_value: f32, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let n = stream.len();
    let mut adv = vec![0.0; n];
    let mut next_adv = 0.0;
    let mut next_value = last_value;
    for t in (0..n).rev() {
        let tr = stream[t];
        let (bootstrap, carry) = match tr.end {
            End::Continue => (next_value, true),
            End::Terminated => (0.0, false),
            End::Truncated(v) => (v, false),
        };
        let delta = tr.reward + tr.discount * bootstrap - tr.value;
        let a = delta + if carry { tr.discount * lambda * next_adv } else { 0.0 };
        adv[t] = a;
        next_adv = a;
        next_value = tr.value;
    }
    let ret = adv.iter().zip(stream).map(|(a, tr)| a + tr.value).collect();
    (adv, ret)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tr(reward: f32, value: f32, end: End) -> Transition {
        Transition { reward, value, discount: 0.9, end }
    }

    #[test]
    fn hand_computed_with_a_terminated_and_a_truncated_episode() {
        // Episode 1: two steps, terminated. Episode 2: one step, truncated
        // with bootstrap value 4. Episode 3: one step, rollout cut, last value 2.
        // γ = 0.9, λ = 0.5.
        let s =
            [tr(1.0, 0.5, End::Continue), tr(2.0, 1.0, End::Terminated), tr(0.0, 3.0, End::Truncated(4.0)), tr(1.0, 1.0, End::Continue)];
        let (adv, ret) = gae(&s, 2.0, 0.5);
        // t=3: δ = 1 + 0.9·2 − 1 = 1.8
        // t=2: δ = 0 + 0.9·4 − 3 = 0.6 (no carry across the boundary)
        // t=1: δ = 2 + 0 − 1 = 1.0
        // t=0: δ = 1 + 0.9·1 − 0.5 = 1.4; A = 1.4 + 0.9·0.5·1.0 = 1.85
        let expect = [1.85, 1.0, 0.6, 1.8];
        for (a, e) in adv.iter().zip(expect) {
            assert!((a - e).abs() < 1e-6, "{adv:?}");
        }
        for ((r, a), t) in ret.iter().zip(&adv).zip(&s) {
            assert!((r - (a + t.value)).abs() < 1e-6);
        }
    }

    #[test]
    fn semi_mdp_discount_per_macro_action() {
        // Two macro-actions lasting 3 and 2 steps: discounts γ³ and γ².
        let g: f32 = 0.9;
        let s = [
            Transition { reward: 5.0, value: 1.0, discount: g.powi(3), end: End::Continue },
            Transition { reward: 2.0, value: 2.0, discount: g.powi(2), end: End::Terminated },
        ];
        let (adv, _) = gae(&s, 0.0, 1.0);
        let d1 = 2.0 - 2.0;
        let d0 = 5.0 + g.powi(3) * 2.0 - 1.0;
        assert!((adv[1] - d1).abs() < 1e-6);
        assert!((adv[0] - (d0 + g.powi(3) * d1)).abs() < 1e-6);
    }
}
