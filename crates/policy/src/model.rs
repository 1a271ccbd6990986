//! The actor-critic networks of the three learned methods.
//!
//! - Macro-action actor: a masked categorical over POIs per robot (visited
//!   and padded POIs masked); robots carry one-hot identity features, so a
//!   shared policy can split the work.
//! - Local-action actor: a Gaussian velocity with state-independent log-std
//!   (the env clips samples to v_pref).
//! - Centralized critics (macro and local) on the global state.
//!
//! Orthogonal initialisation; actor output layers gain 0.01.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::batch::ObsBatch;
use crate::config::{LearnedMethod, PolicyConfig};
use crate::diffusion::Diffusion;
use crate::encoder::{SpatialTemporal, linear};
use crate::hypergraph;
use hsam_sim::obs::{HUMAN_FEATURES, ObsLayout, POI_FEATURES};

const ACTOR_GAIN: f64 = 0.01;
const MASKED_LOGIT: f64 = -1e9;

/// Hidden → hidden → out MLP with tanh activations (on-policy MAPPO style).
#[derive(Debug)]
pub struct Mlp {
    l1: nn::Linear,
    l2: nn::Linear,
    out: nn::Linear,
}

impl Mlp {
    pub fn new(vs: &nn::Path, i: i64, hidden: i64, o: i64, out_gain: f64) -> Self {
        let g = 2f64.sqrt();
        Self { l1: linear(vs / "l1", i, hidden, g), l2: linear(vs / "l2", hidden, hidden, g), out: linear(vs / "out", hidden, o, out_gain) }
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.out.forward(&self.l2.forward(&self.l1.forward(x).tanh()).tanh())
    }
}

/// Per-robot features both heads read.
#[derive(Debug)]
struct Features {
    /// `[B, d]`: the observing robot.
    ego: Tensor,
    /// `[B, P, d_poi]`: one row per POI slot.
    pois: Tensor,
    /// Diffusion iterations (0 for the MLP encoder).
    iterations: i64,
}

#[derive(Debug)]
enum Encoder {
    /// Transformer + hypergraph diffusion.
    Hyper { st: Box<SpatialTemporal>, diffusion: Diffusion, k: i64, scale: f64 },
    /// MLP over the flattened current frame.
    Mlp { mlp: Mlp, poi_proj: nn::Linear },
}

/// Output of the actor for a batch of robot observations.
///
/// # Shapes
/// `macro_logits`: `[B, P]` (masked entries −1e9), `local_mean`: `[B, 2]`,
/// `local_log_std`: `[2]`.
#[derive(Debug)]
pub struct ActorOutput {
    pub macro_logits: Tensor,
    pub local_mean: Tensor,
    pub local_log_std: Tensor,
    pub diffusion_iterations: i64,
}

/// The networks of one learned method.
#[derive(Debug)]
pub struct ActorCritic {
    pub method: LearnedMethod,
    layout: ObsLayout,
    v_pref: f64,
    encoder: Encoder,
    macro_head: Mlp,
    local_head: Mlp,
    log_std: Tensor,
    macro_critic: Mlp,
    local_critic: Mlp,
}

impl ActorCritic {
    pub fn new(vs: &nn::Path, method: LearnedMethod, cfg: &PolicyConfig, layout: &ObsLayout, v_pref: f64) -> Self {
        let d = cfg.d_model;
        let fr = layout.robot_features() as i64;
        let encoder = match method {
            LearnedMethod::HyperSamarl | LearnedMethod::RtaSamarl => Encoder::Hyper {
                st: Box::new(SpatialTemporal::new(&(vs / "st"), cfg, fr, layout.history as i64)),
                diffusion: Diffusion::new(&(vs / "diffusion"), d, &cfg.diffusion),
                k: cfg.hypergraph.k,
                scale: cfg.hypergraph.distance_scale,
            },
            LearnedMethod::MlpSamarl => {
                let flat = layout.robot_capacity as i64 * (fr + 1)
                    + layout.human_capacity as i64 * (HUMAN_FEATURES as i64 + 1)
                    + layout.poi_capacity as i64 * (POI_FEATURES as i64 + 1);
                Encoder::Mlp {
                    mlp: Mlp::new(&(vs / "mlp_encoder"), flat, cfg.hidden, d, 2f64.sqrt()),
                    poi_proj: linear(vs / "poi_proj", POI_FEATURES as i64, d, 1.0),
                }
            }
        };
        // Macro head scores one POI from [ego ; poi] features; local head from [ego ; ego-raw].
        let macro_head = Mlp::new(&(vs / "macro_actor"), 2 * d, cfg.hidden, 1, ACTOR_GAIN);
        let local_head = Mlp::new(&(vs / "local_actor"), d + fr, cfg.hidden, 2, ACTOR_GAIN);
        let log_std = vs.var("local_log_std", &[2], nn::Init::Const(cfg.init_log_std));
        let s = critic_input_len(layout) as i64;
        let macro_critic = Mlp::new(&(vs / "macro_critic"), s, cfg.hidden, 1, 1.0);
        let local_critic = Mlp::new(&(vs / "local_critic"), s, cfg.hidden, 1, 1.0);
        Self { method, layout: *layout, v_pref, encoder, macro_head, local_head, log_std, macro_critic, local_critic }
    }

    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    fn features(&self, batch: &ObsBatch) -> Features {
        let r = self.layout.robot_capacity as i64;
        let m = self.layout.human_capacity as i64;
        let p = self.layout.poi_capacity as i64;
        match &self.encoder {
            Encoder::Hyper { st, diffusion, k, scale } => {
                let x_st = st.forward(batch);
                let (pos, valid) = batch.current_positions();
                let hg = hypergraph::build(&pos, &valid, *k, *scale);
                let out = diffusion.forward(&hg, &x_st);
                // G* carries the diffused context; X_ST keeps each vertex's own features.
                let both = out.g + &x_st;
                Features { ego: both.select(1, 0), pois: both.narrow(1, r + m, p), iterations: out.iterations }
            }
            Encoder::Mlp { mlp, poi_proj } => {
                let b = batch.len();
                let h = batch.robots.size()[1];
                let now = |x: &Tensor| x.select(1, h - 1);
                let with_mask = |x: Tensor, mask: Tensor| Tensor::cat(&[x, mask.to_kind(Kind::Float).unsqueeze(-1)], -1).view([b, -1]);
                let flat = Tensor::cat(
                    &[
                        with_mask(now(&batch.robots), now(&batch.robot_mask)),
                        with_mask(now(&batch.humans), now(&batch.human_mask)),
                        with_mask(batch.pois.shallow_clone(), batch.poi_mask.shallow_clone()),
                    ],
                    1,
                );
                Features { ego: mlp.forward(&flat).tanh(), pois: poi_proj.forward(&batch.pois), iterations: 0 }
            }
        }
    }

    /// The actor for a batch of robot observations.
    pub fn actor(&self, batch: &ObsBatch) -> ActorOutput {
        let f = self.features(batch);
        let p = self.layout.poi_capacity as i64;
        let ego_rep = f.ego.unsqueeze(1).expand([-1, p, -1], false);
        let logits = self.macro_head.forward(&Tensor::cat(&[ego_rep, f.pois], -1)).squeeze_dim(-1);
        let macro_logits = logits.masked_fill(&batch.action_mask.logical_not(), MASKED_LOGIT);
        let h = batch.robots.size()[1];
        let ego_raw = batch.robots.select(1, h - 1).select(1, 0);
        let local_mean = self.local_head.forward(&Tensor::cat(&[f.ego, ego_raw], -1)).tanh() * self.v_pref;
        ActorOutput { macro_logits, local_mean, local_log_std: self.log_std.shallow_clone(), diffusion_iterations: f.iterations }
    }

    /// Centralized values `(macro, local)`, each `[B]`, of critic inputs
    /// `[B, S + R]` (see [`critic_input_into`]).
    pub fn values(&self, state: &Tensor) -> (Tensor, Tensor) {
        (self.macro_critic.forward(state).squeeze_dim(-1), self.local_critic.forward(state).squeeze_dim(-1))
    }
}

/// Length of a critic input: the global state, then a one-hot of the robot
/// whose value it is (robots get different rewards, so one global state
/// must map to per-robot values).
pub fn critic_input_len(layout: &ObsLayout) -> usize {
    layout.state_len() + layout.robot_capacity
}

/// Writes robot `robot`'s critic input from the global `state`.
pub fn critic_input_into(state: &[f32], robot: usize, layout: &ObsLayout, out: &mut Vec<f32>) {
    out.clear();
    out.extend_from_slice(state);
    out.resize(critic_input_len(layout), 0.0);
    out[layout.state_len() + robot] = 1.0;
}

/// Log-probability and entropy of a masked categorical.
///
/// # Shapes
/// `logits`: `[B, P]`, `actions`: `[B]` (int64) → (`[B]`, `[B]`).
pub fn categorical_log_prob_entropy(logits: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
    let logp = logits.log_softmax(-1, Kind::Float);
    let lp = logp.gather(-1, &actions.unsqueeze(-1), false).squeeze_dim(-1);
    let probs = logp.exp();
    // Masked entries have probability 0: exclude their (−1e9 · 0) terms.
    let ent = -(probs * logp.clamp_min(-1e4)).sum_dim_intlist(-1, false, Kind::Float);
    (lp, ent)
}

/// Log-probability and entropy of a diagonal Gaussian.
///
/// # Shapes
/// `mean`: `[B, 2]`, `log_std`: `[2]`, `actions`: `[B, 2]` → (`[B]`, `[B]`).
pub fn gaussian_log_prob_entropy(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
    let var = (log_std * 2.0).exp();
    let lp = -((actions - mean).square() / (var * 2.0)) - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let lp = lp.sum_dim_intlist(-1, false, Kind::Float);
    let ent = (log_std + 0.5 * (1.0 + (2.0 * std::f64::consts::PI).ln())).sum(Kind::Float).expand([mean.size()[0]], false);
    (lp, ent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hsam_sim::obs::{self, Observation};
    use hsam_sim::{Action, Env, SimConfig};
    use tch::{Device, nn::VarStore};

    fn config(robots: usize, humans: usize, pois: usize, capacity: usize) -> SimConfig {
        let text = format!(
            r#"
            name = "t"
            time_limit = 30.0
            robots = {{ count = {robots} }}
            humans = {{ count = {humans} }}
            pois = {{ count = {pois} }}
            observation = {{ history = 3, robot_capacity = {capacity}, human_capacity = {capacity}, poi_capacity = {capacity} }}
            "#
        );
        toml::from_str(&text).unwrap()
    }

    /// Observations of every robot after a few steps of an episode.
    fn observations(cfg: &SimConfig, seed: u64) -> Vec<Observation> {
        let mut env = Env::new(cfg.clone(), seed).unwrap();
        let layout = ObsLayout::new(cfg);
        for _ in 0..3 {
            let mut a = Action::zeros(cfg.robots.count);
            for i in env.needs_decision().collect::<Vec<_>>() {
                a.targets[i] = env.unvisited().next();
            }
            a.velocities.fill(hsam_sim::DVec2::new(0.3, 0.2));
            env.step(&a).unwrap();
        }
        (0..cfg.robots.count)
            .map(|i| {
                let mut o = Observation::new(&layout);
                obs::observe_into(&env, &layout, i, &mut o);
                o
            })
            .collect()
    }

    fn net(method: LearnedMethod, layout: &ObsLayout) -> (VarStore, ActorCritic) {
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let m = ActorCritic::new(&vs.root(), method, &PolicyConfig::default(), layout, 1.0);
        (vs, m)
    }

    #[test]
    fn shapes_and_masks_for_every_method() {
        let cfg = config(3, 4, 5, 6);
        let layout = ObsLayout::new(&cfg);
        let obs = observations(&cfg, 1);
        let batch = ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu);
        for method in LearnedMethod::ALL {
            let (_vs, m) = net(method, &layout);
            let out = m.actor(&batch);
            assert_eq!(out.macro_logits.size(), vec![3, 6]);
            assert_eq!(out.local_mean.size(), vec![3, 2]);
            // The padded POI slot (index 5) is never a legal macro-action.
            let probs = out.macro_logits.softmax(-1, Kind::Float);
            assert_eq!(probs.select(1, 5).abs().sum(Kind::Float).double_value(&[]), 0.0);
            assert!(out.local_mean.abs().max().double_value(&[]) <= 1.0);
            let state = Tensor::zeros([3, critic_input_len(&layout) as i64], (Kind::Float, Device::Cpu));
            let (vm, vl) = m.values(&state);
            assert_eq!((vm.size(), vl.size()), (vec![3], vec![3]));
        }
    }

    #[test]
    fn padded_entities_change_nothing() {
        let cfg = config(2, 3, 4, 6);
        let layout = ObsLayout::new(&cfg);
        let obs = observations(&cfg, 2);
        let mut noisy = obs.clone();
        // Write garbage into every padded (masked) slot.
        let fr = layout.robot_features();
        for o in &mut noisy {
            for (k, &m) in o.robot_mask.clone().iter().enumerate() {
                if !m {
                    o.robots[k * fr..(k + 1) * fr].fill(7.5);
                }
            }
            for (k, &m) in o.human_mask.clone().iter().enumerate() {
                if !m {
                    o.humans[k * HUMAN_FEATURES..(k + 1) * HUMAN_FEATURES].fill(-3.0);
                }
            }
            for (k, &m) in o.poi_mask.clone().iter().enumerate() {
                if !m {
                    o.pois[k * POI_FEATURES..(k + 1) * POI_FEATURES].fill(9.0);
                }
            }
        }
        for method in [LearnedMethod::HyperSamarl, LearnedMethod::RtaSamarl] {
            let (_vs, m) = net(method, &layout);
            let a = m.actor(&ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu));
            let b = m.actor(&ObsBatch::new(&noisy.iter().collect::<Vec<_>>(), &layout, Device::Cpu));
            let dl = (&a.local_mean - &b.local_mean).abs().max().double_value(&[]);
            let legal = obs[0].action_mask.iter().map(|&x| i64::from(x)).collect::<Vec<_>>();
            let idx = Tensor::from_slice(&legal).nonzero().squeeze_dim(-1);
            let dm = (a.macro_logits.index_select(1, &idx) - b.macro_logits.index_select(1, &idx)).abs().max().double_value(&[]);
            assert!(dl < 1e-5 && dm < 1e-5, "{method:?}: {dl} {dm}");
        }
    }

    #[test]
    fn distributions_match_hand_computed_values() {
        let logits = Tensor::from_slice(&[0.0f32, (2.0f32).ln(), -1e9]).view([1, 3]);
        let (lp, ent) = categorical_log_prob_entropy(&logits, &Tensor::from_slice(&[1i64]));
        assert!((lp.double_value(&[0]) - (2.0f64 / 3.0).ln()).abs() < 1e-6);
        let h = -(1.0f64 / 3.0 * (1.0f64 / 3.0).ln() + 2.0 / 3.0 * (2.0f64 / 3.0).ln());
        assert!((ent.double_value(&[0]) - h).abs() < 1e-6);
        let mean = Tensor::from_slice(&[0.0f32, 1.0]).view([1, 2]);
        let log_std = Tensor::from_slice(&[0.0f32, (0.5f32).ln()]);
        let a = Tensor::from_slice(&[1.0f32, 1.0]).view([1, 2]);
        let (lp, ent) = gaussian_log_prob_entropy(&mean, &log_std, &a);
        let c = 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((lp.double_value(&[0]) - (-0.5 - c + (2.0f64).ln() - c)).abs() < 1e-5);
        assert!((ent.double_value(&[0]) - (2.0 * (0.5 + c) + (0.5f64).ln())).abs() < 1e-5);
    }
}
