//! The actor-critic networks of the three learned methods.
//!
//! - Macro-action actor: a masked categorical over POIs per robot (visited
//!   and padded POIs masked); robots carry one-hot identity features, so a
//!   shared policy can split the work.
//! - Local-action actor: a Gaussian velocity with state-independent log-std,
//!   bounded to `[log_std_min, log_std_max]` (the env clips samples to
//!   v_pref, so unbounded noise would make the entropy bonus free).
//! - Centralized critics (macro and local) on the global state, scaled to
//!   O(1) and LayerNorm'd (MAPPO's feature normalisation).
//!
//! Every input is rescaled first ([`crate::features`]); the local head reads
//! the encoder's ego feature and the explicit avoidance features. In
//! Hyper-SAMARL the heads read (X_ST + LN(G*)) / 2: the LayerNorm puts the diffused
//! context on the scale of X_ST (raw, φ-normalised G* has norm ≈ 0.25 per
//! vertex against ≈ 8 for X_ST).
//!
//! Orthogonal initialisation; actor output layers gain 0.01.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::batch::{ObsBatch, Packed};
use crate::config::{Axes, EntitySlots, LearnedMethod, LocalFeatures, LocalMean, PolicyConfig, RobotIdentity};
use crate::diffusion::Diffusion;
use crate::encoder::{SpatialTemporal, counted_linear, linear};
use crate::features::{self, HUMAN_WIDTH, InputScales, POI_WIDTH};
use crate::hypergraph;
use crate::profile::Laps;
use hsam_sim::obs::{ObsLayout, Observation};

const ACTOR_GAIN: f64 = 0.01;
/// Training batches smaller than this are not packed (measured: at the
/// rollout's 24 rows packing doubled the inference time; PPO minibatches
/// have ~800). Evaluation packs from fewer rows (`hsam_train`'s controller).
pub const PACK_MIN_ROWS: usize = 256;
/// The logit of an illegal macro-action (never sampled, probability 0).
pub const MASKED_LOGIT: f64 = -1e9;

/// Hidden → hidden → out MLP with tanh activations (on-policy MAPPO style).
/// The first layer has gain 1/√2 (its inputs have unit variance at most, so
/// pre-activations have std ≤ 0.71 and stay in tanh's linear range), the
/// second √2, the output `out_gain`.
#[derive(Debug)]
pub struct Mlp {
    l1: nn::Linear,
    l2: nn::Linear,
    out: nn::Linear,
}

impl Mlp {
    pub fn new(vs: &nn::Path, i: i64, hidden: i64, o: i64, out_gain: f64) -> Self {
        let g = 2f64.sqrt();
        Self {
            l1: linear(vs / "l1", i, hidden, std::f64::consts::FRAC_1_SQRT_2),
            l2: linear(vs / "l2", hidden, hidden, g),
            out: linear(vs / "out", hidden, o, out_gain),
        }
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let h = counted_linear(&self.l1, x).tanh();
        let h = counted_linear(&self.l2, &h).tanh();
        counted_linear(&self.out, &h)
    }

    /// Share of first-layer units in tanh's flat part (|pre-activation| > 2,
    /// |tanh| > 0.96) over a batch `x`.
    pub fn saturation(&self, x: &Tensor) -> f64 {
        self.l1.forward(x).abs().gt(SATURATED).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
    }
}

/// |pre-activation| above which a tanh unit counts as saturated.
const SATURATED: f64 = 2.0;

/// Input-health diagnostics of a network on a batch (see [`ActorCritic::diagnostics`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Diagnostics {
    /// Saturated first-layer units of the local actor, macro actor and critics.
    pub local_saturation: f64,
    pub macro_saturation: f64,
    pub critic_saturation: f64,
    /// Of the MLP-SAMARL encoder (0 for the transformer).
    pub encoder_saturation: f64,
    /// Mean entropy of the ego token's first spatial attention over the valid
    /// entities, divided by ln(valid count): 1 is uniform, 0 one-hot (NaN for MLP-SAMARL).
    pub ego_attention_entropy: f64,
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
    Hyper { st: Box<SpatialTemporal>, diffusion: Diffusion, g_norm: nn::LayerNorm, k: i64, scale: f64 },
    /// MLP over the flattened current frame.
    Mlp { mlp: Mlp, poi_proj: nn::Linear },
}

/// MLP-SAMARL's encoder input: the current frame's scaled robot,
/// pedestrian and POI rows, each with its mask bit, flattened: `[B, flat]`.
fn mlp_input(batch: &ObsBatch, x: &features::Scaled) -> Tensor {
    let b = batch.len();
    let h = batch.robots.size()[1];
    let now = |t: &Tensor| t.select(1, h - 1);
    let with_mask = |t: Tensor, m: Tensor| Tensor::cat(&[t, m.to_kind(Kind::Float).unsqueeze(-1)], -1).view([b, -1]);
    Tensor::cat(
        &[
            with_mask(now(&x.robots), now(&batch.robot_mask)),
            with_mask(now(&x.humans), now(&batch.human_mask)),
            with_mask(x.pois.shallow_clone(), batch.poi_mask.shallow_clone()),
        ],
        1,
    )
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

/// Output of [`ActorCritic::actor_split`]: `local_mean` `[n_local, 2]`,
/// `local_log_std` `[2]`, `macro_logits` `[B − n_local, P]` (none without macro rows).
#[derive(Debug)]
pub struct TrainOutput {
    pub local_mean: Tensor,
    pub local_log_std: Tensor,
    pub macro_logits: Option<Tensor>,
}

/// What [`ActorCritic::packed_features`] gives, in the packed batch's
/// original row order: ego features `[B, d]`, POI features `[B, P, d]`,
/// explicit local features, the rows' axes (see
/// [`features::Scaled::turn`]), action masks `[B, P]`, and the most
/// diffusion iterations of any group.
struct PackedFeatures {
    ego: Tensor,
    pois: Tensor,
    local: Tensor,
    turn: Option<Tensor>,
    mask: Tensor,
    iterations: i64,
}

/// The networks of one learned method.
#[derive(Debug)]
pub struct ActorCritic {
    pub method: LearnedMethod,
    layout: ObsLayout,
    scales: InputScales,
    encoder: Encoder,
    macro_head: Mlp,
    local_head: Mlp,
    log_std: Tensor,
    log_std_bounds: (f64, f64),
    local_mean: LocalMean,
    local_features: LocalFeatures,
    axes: Axes,
    robot_identity: RobotIdentity,
    critic_scale: Tensor,
    critic_norm: nn::LayerNorm,
    macro_critic: Mlp,
    local_critic: Mlp,
    entity_slots: EntitySlots,
    /// A part removed at inference (`None`: the network as trained).
    pub ablation: Option<Ablation>,
}

/// What an inference-time ablation removes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ablation {
    /// G* zeroed: the heads read X_ST alone (Hyper-SAMARL, RTA-SAMARL).
    Hypergraph,
    /// Robot identities relabelled: every robot row's one-hot identity
    /// moved to the next robot's (robot i reads as robot i + 1, the last as
    /// robot 0). A policy whose robots are interchangeable is unchanged
    /// by it up to the batch's float rounding; one that learned a role per
    /// identity (e.g. one robot that dawdles) moves that role to another robot.
    Identity,
}

/// The local head's output `h` `[B, 2]` as a mean velocity `[B, 2]` (m/s), see [`LocalMean`].
fn mean_velocity(h: &Tensor, how: LocalMean, speed: f64) -> Tensor {
    match how {
        LocalMean::Square => h.tanh() * speed,
        LocalMean::Disk => {
            // tanh(n) / n → 1 as n → 0: the clamp (before the root, whose
            // gradient at 0 is infinite) keeps value and gradient finite there.
            let n = h.square().sum_dim_intlist(-1, true, Kind::Float).clamp_min(1e-12).sqrt();
            h * (n.tanh() / n) * speed
        }
    }
}

impl ActorCritic {
    pub fn new(vs: &nn::Path, method: LearnedMethod, cfg: &PolicyConfig, layout: &ObsLayout, scales: InputScales) -> Self {
        let d = cfg.d_model;
        let fr = features::robot_width(layout);
        let encoder = match method {
            LearnedMethod::HyperSamarl | LearnedMethod::RtaSamarl => Encoder::Hyper {
                st: Box::new(SpatialTemporal::new(&(vs / "st"), cfg, fr, layout.history as i64)),
                diffusion: Diffusion::new(&(vs / "diffusion"), d, &cfg.diffusion),
                g_norm: nn::layer_norm(vs / "g_norm", vec![d], Default::default()),
                k: cfg.hypergraph.k,
                scale: cfg.hypergraph.distance_scale,
            },
            LearnedMethod::MlpSamarl => {
                let flat = layout.robot_capacity as i64 * (fr + 1)
                    + layout.human_capacity as i64 * (HUMAN_WIDTH + 1)
                    + layout.poi_capacity as i64 * (POI_WIDTH + 1);
                Encoder::Mlp {
                    mlp: Mlp::new(&(vs / "mlp_encoder"), flat, cfg.hidden, d, 2f64.sqrt()),
                    poi_proj: linear(vs / "poi_proj", POI_WIDTH, d, 1.0),
                }
            }
        };
        // Macro head scores one POI from [ego ; poi] features; local head from [ego ; explicit local features].
        let macro_head = Mlp::new(&(vs / "macro_actor"), 2 * d, cfg.hidden, 1, ACTOR_GAIN);
        let local_head = Mlp::new(&(vs / "local_actor"), d + features::local_features(cfg.local_features), cfg.hidden, 2, ACTOR_GAIN);
        let log_std = vs.var("local_log_std", &[2], nn::Init::Const(cfg.init_log_std));
        let s = critic_input_len(layout) as i64;
        let critic_scale = Tensor::from_slice(&features::critic_scale(layout, &scales)).to_device(vs.device());
        let critic_norm = nn::layer_norm(vs / "critic_norm", vec![s], Default::default());
        let macro_critic = Mlp::new(&(vs / "macro_critic"), s, cfg.hidden, 1, 1.0);
        let local_critic = Mlp::new(&(vs / "local_critic"), s, cfg.hidden, 1, 1.0);
        Self {
            method,
            layout: *layout,
            scales,
            encoder,
            macro_head,
            local_head,
            log_std,
            log_std_bounds: (cfg.log_std_min, cfg.log_std_max),
            local_mean: cfg.local_mean,
            local_features: cfg.local_features,
            axes: cfg.axes,
            robot_identity: cfg.robot_identity,
            critic_scale,
            critic_norm,
            macro_critic,
            local_critic,
            entity_slots: cfg.entity_slots,
            ablation: None,
        }
    }

    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    fn features(&self, batch: &ObsBatch, x: &features::Scaled, laps: &mut Laps) -> Features {
        // Slot counts from the batch: a packed group has fewer than the layout's capacities.
        let r = batch.robots.size()[2];
        let m = batch.humans.size()[2];
        let p = batch.pois.size()[1];
        match &self.encoder {
            Encoder::Hyper { st, diffusion, g_norm, k, scale } => {
                let x_st = st.forward(batch, x);
                laps.lap("encoder");
                // G* carries the diffused context, LayerNorm'd onto X_ST's scale; X_ST keeps
                // each vertex's own features. Their mean keeps the heads' inputs at unit variance.
                // Ablated, the hypergraph is neither built nor diffused.
                let (both, iterations) = if self.ablation == Some(Ablation::Hypergraph) {
                    (x_st * 0.5, 0)
                } else {
                    let (pos, valid) = batch.current_positions();
                    let hg = hypergraph::build(&pos, &valid, *k, *scale);
                    let out = diffusion.forward(&hg, &x_st);
                    laps.lap("diffusion");
                    ((g_norm.forward(&out.g) * valid.unsqueeze(-1).to_kind(Kind::Float) + &x_st) * 0.5, out.iterations)
                };
                Features { ego: both.select(1, 0), pois: both.narrow(1, r + m, p), iterations }
            }
            Encoder::Mlp { mlp, poi_proj } => {
                let f = Features { ego: mlp.forward(&mlp_input(batch, x)).tanh(), pois: counted_linear(poi_proj, &x.pois), iterations: 0 };
                laps.lap("encoder");
                f
            }
        }
    }

    /// `batch` rescaled ([`features::scale`]), its identities zeroed under
    /// [`RobotIdentity::Hidden`] and relabelled under [`Ablation::Identity`].
    fn scale(&self, batch: &ObsBatch) -> features::Scaled {
        let mut x = features::scale(batch, &self.scales, self.local_features, self.axes);
        let capacity = self.layout.robot_capacity as i64;
        if self.robot_identity == RobotIdentity::Hidden {
            x.robots = features::hide_identities(&x.robots, capacity);
        }
        if self.ablation == Some(Ablation::Identity) {
            x.robots = features::relabel_robots(&x.robots, capacity);
        }
        x
    }

    /// The inputs of the two actor heads, `[B, P, 2d]` and `[B, d +
    /// local features]`, and the scaled batch they came from (diagnostics).
    fn head_inputs(&self, batch: &ObsBatch) -> (Tensor, Tensor, features::Scaled) {
        let x = self.scale(batch);
        let f = self.features(batch, &x, &mut Laps::default());
        (Self::macro_input(&f.ego, &f.pois), Self::local_input(&f.ego, &x.local), x)
    }

    /// The macro head's input `[B, P, 2d]`: (ego ; POI) per POI slot.
    fn macro_input(ego: &Tensor, pois: &Tensor) -> Tensor {
        let ego_rep = ego.unsqueeze(1).expand([-1, pois.size()[1], -1], false);
        Tensor::cat(&[ego_rep, pois.shallow_clone()], -1)
    }

    /// The local head's input `[B, d + local features]`: (ego ; explicit local features).
    fn local_input(ego: &Tensor, local: &Tensor) -> Tensor {
        Tensor::cat(&[ego, local], -1)
    }

    /// Both heads on every row: ego `[B, d]`, POI features `[B, P, d]`,
    /// local features and action masks `[B, P]`.
    fn outputs(
        &self,
        ego: &Tensor,
        pois: &Tensor,
        local: &Tensor,
        turn: Option<&Tensor>,
        action_mask: &Tensor,
        iterations: i64,
    ) -> ActorOutput {
        ActorOutput {
            macro_logits: self.macro_logits(&Self::macro_input(ego, pois), action_mask),
            local_mean: self.local_mean(&Self::local_input(ego, local), turn),
            local_log_std: self.actor_log_std(),
            diffusion_iterations: iterations,
        }
    }

    /// The critics' shared input: the critic input scaled, then LayerNorm'd.
    fn critic_features(&self, state: &Tensor) -> Tensor {
        self.critic_norm.forward(&(state * &self.critic_scale))
    }

    fn macro_logits(&self, macro_in: &Tensor, action_mask: &Tensor) -> Tensor {
        self.macro_head.forward(macro_in).squeeze_dim(-1).masked_fill(&action_mask.logical_not(), MASKED_LOGIT)
    }

    /// The mean velocity `[B, 2]` in world axes; `turn`: the rows' axes under [`Axes::Target`].
    fn local_mean(&self, local_in: &Tensor, turn: Option<&Tensor>) -> Tensor {
        let mean = mean_velocity(&self.local_head.forward(local_in), self.local_mean, self.scales.speed);
        match turn {
            Some(t) => features::out_of_axes(&mean, t),
            None => mean,
        }
    }

    /// The actor for a batch of robot observations.
    pub fn actor(&self, batch: &ObsBatch) -> ActorOutput {
        let x = self.scale(batch);
        let f = self.features(batch, &x, &mut Laps::default());
        self.outputs(&f.ego, &f.pois, &x.local, x.turn.as_ref(), &batch.action_mask, f.iterations)
    }

    /// `obs` as the encoder takes them: packed into groups under
    /// `entity_slots = "packed"` (the transformer encoders) from `min_rows`
    /// rows on ([`PACK_MIN_ROWS`] in training), one padded group otherwise
    /// (MLP-SAMARL's input has a fixed width; a small batch loses more to one
    /// call per group than it saves). The values are the same either way.
    pub fn pack(&self, obs: &[&Observation], device: Device, min_rows: usize) -> Packed {
        match (&self.encoder, self.entity_slots) {
            (Encoder::Hyper { .. }, EntitySlots::Packed) if obs.len() >= min_rows => ObsBatch::packed(obs, &self.layout, device),
            _ => Packed::whole(ObsBatch::new(obs, &self.layout, device)),
        }
    }

    /// Ego features `[B, d]`, POI features `[B, P, d]`, explicit local
    /// features and action masks of a packed batch, in its original row order.
    fn packed_features(&self, packed: &Packed, laps: &mut Laps) -> PackedFeatures {
        let (mut ego, mut pois, mut local, mut turn, mut mask, mut iterations) = (vec![], vec![], vec![], vec![], vec![], 0);
        for batch in &packed.groups {
            let x = self.scale(batch);
            laps.lap("batch building");
            let f = self.features(batch, &x, laps);
            ego.push(f.ego);
            pois.push(f.pois);
            local.push(x.local);
            turn.extend(x.turn);
            mask.push(batch.action_mask.shallow_clone());
            iterations = iterations.max(f.iterations);
        }
        let rows = |parts: &[Tensor]| {
            let all = Tensor::cat(parts, 0);
            packed.inverse.as_ref().map_or_else(|| all.shallow_clone(), |inv| all.index_select(0, inv))
        };
        let turn = (!turn.is_empty()).then(|| rows(&turn));
        PackedFeatures { ego: rows(&ego), pois: rows(&pois), local: rows(&local), turn, mask: rows(&mask), iterations }
    }

    /// [`ActorCritic::actor`] of a packed batch (see [`ActorCritic::pack`]).
    pub fn actor_packed(&self, packed: &Packed) -> ActorOutput {
        let f = self.packed_features(packed, &mut Laps::default());
        self.outputs(&f.ego, &f.pois, &f.local, f.turn.as_ref(), &f.mask, f.iterations)
    }

    /// The actor for a PPO minibatch: rows `[0, n_local)` are local-action
    /// samples, the rest macro-action samples. One encoder pass per group
    /// over all rows; each head runs on its own rows only.
    pub fn actor_split(&self, packed: &Packed, n_local: i64, laps: &mut Laps) -> TrainOutput {
        let f = self.packed_features(packed, laps);
        let n_macro = f.ego.size()[0] - n_local;
        let turn = f.turn.map(|t| t.narrow(0, 0, n_local));
        let local_mean = self.local_mean(&Self::local_input(&f.ego.narrow(0, 0, n_local), &f.local.narrow(0, 0, n_local)), turn.as_ref());
        let macro_logits = (n_macro > 0).then(|| {
            let macro_in = Self::macro_input(&f.ego.narrow(0, n_local, n_macro), &f.pois.narrow(0, n_local, n_macro));
            self.macro_logits(&macro_in, &f.mask.narrow(0, n_local, n_macro))
        });
        laps.lap("heads");
        TrainOutput { local_mean, local_log_std: self.actor_log_std(), macro_logits }
    }

    /// Saturation and attention entropy on `batch` and its critic inputs
    /// `state` (`[B, S + R]`); no gradient.
    pub fn diagnostics(&self, batch: &ObsBatch, state: &Tensor) -> Diagnostics {
        tch::no_grad(|| {
            let (macro_in, local_in, x) = self.head_inputs(batch);
            let critic_in = self.critic_features(state);
            let (encoder_saturation, ego_attention_entropy) = match &self.encoder {
                Encoder::Mlp { mlp, .. } => (mlp.saturation(&mlp_input(batch, &x)), f64::NAN),
                Encoder::Hyper { st, .. } => {
                    let entropy = st.first_spatial_attention(batch, &x).map_or(f64::NAN, |(w, valid)| {
                        // Ego query (vertex 0), every head: −Σ w ln w over valid keys / ln(valid count).
                        let w = w.select(2, 0);
                        let vf = valid.to_kind(Kind::Float).unsqueeze(1);
                        let h = -(&w * w.clamp_min(1e-12).log() * &vf).sum_dim_intlist(-1, false, Kind::Float);
                        let n = vf.sum_dim_intlist(-1, false, Kind::Float).clamp_min(2.0).log();
                        (h / n).mean(Kind::Float).double_value(&[])
                    });
                    (0.0, entropy)
                }
            };
            Diagnostics {
                local_saturation: self.local_head.saturation(&local_in),
                macro_saturation: self.macro_head.saturation(&macro_in),
                critic_saturation: self.local_critic.saturation(&critic_in).max(self.macro_critic.saturation(&critic_in)),
                encoder_saturation,
                ego_attention_entropy,
            }
        })
    }

    /// The bounded local log-std `[2]`.
    pub fn actor_log_std(&self) -> Tensor {
        self.log_std.clamp(self.log_std_bounds.0, self.log_std_bounds.1)
    }

    /// Centralized values `(macro, local)`, each `[B]`, of critic inputs
    /// `[B, S + R]` (see [`critic_input_into`]), in metres and m/s: scaled
    /// and LayerNorm'd here.
    pub fn values(&self, state: &Tensor) -> (Tensor, Tensor) {
        let x = self.critic_features(state);
        (self.macro_critic.forward(&x).squeeze_dim(-1), self.local_critic.forward(&x).squeeze_dim(-1))
    }

    /// The macro critic alone (see [`ActorCritic::values`]).
    pub fn macro_value(&self, state: &Tensor) -> Tensor {
        self.macro_critic.forward(&self.critic_features(state)).squeeze_dim(-1)
    }

    /// The local critic alone (see [`ActorCritic::values`]).
    pub fn local_value(&self, state: &Tensor) -> Tensor {
        self.local_critic.forward(&self.critic_features(state)).squeeze_dim(-1)
    }
}

/// Length of a critic input: the global state, a one-hot of the robot whose
/// value it is (robots get different rewards, so one global state must map
/// to per-robot values), then that robot's view of the state (MAPPO's
/// agent-specific global state): its target's offset and distance, and
/// every other robot's, pedestrian's and POI's offset and distance (zeros
/// for absent slots). Offsets and distances are in metres like the state;
/// [`ActorCritic::values`] scales them.
pub fn critic_input_len(layout: &ObsLayout) -> usize {
    layout.state_len() + layout.robot_capacity + 3 * (1 + layout.robot_capacity + layout.human_capacity + layout.poi_capacity)
}

/// Writes robot `robot`'s critic input from the global `state`.
pub fn critic_input_into(state: &[f32], robot: usize, layout: &ObsLayout, out: &mut Vec<f32>) {
    use hsam_sim::obs::{STATE_HUMAN, STATE_POI, STATE_ROBOT};
    out.clear();
    out.extend_from_slice(state);
    out.resize(layout.state_len() + layout.robot_capacity, 0.0);
    out[layout.state_len() + robot] = 1.0;
    let at = |slot: &[f32]| (slot[0], slot[1]);
    let rel = |out: &mut Vec<f32>, p: (f32, f32), from: (f32, f32), present: bool| {
        let (dx, dy) = (p.0 - from.0, p.1 - from.1);
        if present {
            out.extend_from_slice(&[dx, dy, (dx * dx + dy * dy).sqrt()]);
        } else {
            out.extend_from_slice(&[0.0, 0.0, 0.0]);
        }
    };
    let robots = &state[1..1 + layout.robot_capacity * STATE_ROBOT];
    let me = &robots[robot * STATE_ROBOT..(robot + 1) * STATE_ROBOT];
    let origin = at(me);
    rel(out, (me[4], me[5]), origin, me[6] > 0.5);
    for j in 0..layout.robot_capacity {
        let r = &robots[j * STATE_ROBOT..(j + 1) * STATE_ROBOT];
        rel(out, at(r), origin, j != robot && r[7] > 0.5);
    }
    let humans = &state[1 + layout.robot_capacity * STATE_ROBOT..];
    for j in 0..layout.human_capacity {
        let h = &humans[j * STATE_HUMAN..(j + 1) * STATE_HUMAN];
        rel(out, at(h), origin, h[4] > 0.5);
    }
    let pois = &humans[layout.human_capacity * STATE_HUMAN..];
    for j in 0..layout.poi_capacity {
        let p = &pois[j * STATE_POI..(j + 1) * STATE_POI];
        rel(out, at(p), origin, p[3] > 0.5);
    }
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
    use crate::config::PoiTokens;
    use hsam_sim::obs::{self, HUMAN_FEATURES, Observation, POI_FEATURES};
    use hsam_sim::{Action, Env, SimConfig};
    use tch::{Device, nn::VarStore};

    /// `disk` keeps the mean in the disk of radius v_pref, along h, and its
    /// direction trainable far out, where `square` has lost every gradient
    /// and drives along the square's diagonal whatever h's direction.
    #[test]
    fn a_disk_mean_keeps_its_direction_where_a_square_one_saturates() {
        let h = Tensor::from_slice(&[0.0f32, 0.0, 0.3, -0.4, 6.0, 4.0, 0.0, -8.0]).view([4, 2]);
        let v = |how| Vec::<f32>::try_from(mean_velocity(&h, how, 1.5).view([-1])).unwrap();
        let disk = v(LocalMean::Disk);
        for (row, hv) in disk.chunks(2).zip(Vec::<f32>::try_from(h.view([-1])).unwrap().chunks(2)) {
            let (norm, hn) = (row[0].hypot(row[1]), hv[0].hypot(hv[1]));
            assert!(norm <= 1.5 + 1e-6, "{row:?} outside the disk");
            assert!((norm - 1.5 * hn.tanh()).abs() < 1e-5, "{row:?}: norm {norm}, want 1.5 tanh({hn})");
            assert!((row[0] * hv[1] - row[1] * hv[0]).abs() < 1e-5, "{row:?} not along {hv:?}");
        }
        let square = v(LocalMean::Square);
        assert!((square[4] - 1.5).abs() < 1e-3 && (square[5] - 1.5 * 4f32.tanh()).abs() < 1e-5, "{square:?}");
        // The gradient of the mean's component along h's normal at h = (6, 4).
        let grad = |how| {
            let x = Tensor::from_slice(&[6.0f32, 4.0]).view([1, 2]).set_requires_grad(true);
            let m = mean_velocity(&x, how, 1.0);
            let normal = Tensor::from_slice(&[-4.0f32, 6.0]).view([1, 2]) / 52f64.sqrt();
            (m * normal).sum(Kind::Float).backward();
            x.grad().square().sum(Kind::Float).sqrt().double_value(&[])
        };
        let (g_disk, g_square) = (grad(LocalMean::Disk), grad(LocalMean::Square));
        assert!(g_disk > 0.1, "disk: {g_disk}");
        assert!(g_square < 0.01, "square: {g_square}");
        // At h = 0 exactly the disk's gradient is finite (v_pref · I there).
        let x = Tensor::zeros([1, 2], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        mean_velocity(&x, LocalMean::Disk, 1.0).sum(Kind::Float).backward();
        assert_eq!(Vec::<f32>::try_from(x.grad().view([-1])).unwrap(), vec![1.0, 1.0]);
    }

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
                let t = env.legal_targets(i, &a).next();
                a.targets[i] = t;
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
        net_with(method, &PolicyConfig::default(), layout)
    }

    /// A fresh `method` network of `policy`, from libtorch's generator seeded with 0.
    fn net_with(method: LearnedMethod, policy: &PolicyConfig, layout: &ObsLayout) -> (VarStore, ActorCritic) {
        crate::init::seeded(0, || {
            let vs = VarStore::new(Device::Cpu);
            let m = ActorCritic::new(&vs.root(), method, policy, layout, InputScales { near: 10.0, far: 25.0, speed: 1.0 });
            (vs, m)
        })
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
        for (method, poi_tokens) in [
            (LearnedMethod::HyperSamarl, PoiTokens::Static),
            (LearnedMethod::HyperSamarl, PoiTokens::History),
            (LearnedMethod::RtaSamarl, PoiTokens::Static),
        ] {
            let (_vs, m) = net_with(method, &PolicyConfig { poi_tokens, ..PolicyConfig::default() }, &layout);
            let a = m.actor(&ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu));
            let b = m.actor(&ObsBatch::new(&noisy.iter().collect::<Vec<_>>(), &layout, Device::Cpu));
            let dl = (&a.local_mean - &b.local_mean).abs().max().double_value(&[]);
            let legal = obs[0].action_mask.iter().map(|&x| i64::from(x)).collect::<Vec<_>>();
            let idx = Tensor::from_slice(&legal).nonzero().squeeze_dim(-1);
            let dm = (a.macro_logits.index_select(1, &idx) - b.macro_logits.index_select(1, &idx)).abs().max().double_value(&[]);
            assert!(dl < 1e-5 && dm < 1e-5, "{method:?} {poi_tokens:?}: {dl} {dm}");
        }
    }

    /// Relabelling the robots moves a fresh network's outputs (it reads the
    /// one-hot index) and leaves one with hidden identities exactly as it was.
    #[test]
    fn hidden_identities_make_the_robots_interchangeable() {
        let cfg = config(3, 3, 3, 3);
        let layout = ObsLayout::new(&cfg);
        let obs = observations(&cfg, 4);
        let batch = ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu);
        for method in LearnedMethod::ALL {
            for robot_identity in [RobotIdentity::OneHot, RobotIdentity::Hidden] {
                let (_vs, mut m) = net_with(method, &PolicyConfig { robot_identity, ..PolicyConfig::default() }, &layout);
                let a = m.actor(&batch);
                m.ablation = Some(Ablation::Identity);
                let b = m.actor(&batch);
                let illegal = a.macro_logits.le(MASKED_LOGIT / 2.0);
                let moved = (&a.local_mean - &b.local_mean).abs().max().double_value(&[])
                    + (&a.macro_logits - &b.macro_logits).abs().masked_fill(&illegal, 0.0).max().double_value(&[]);
                match robot_identity {
                    RobotIdentity::OneHot => assert!(moved > 1e-6, "{method:?}: relabelling changed nothing ({moved})"),
                    RobotIdentity::Hidden => assert_eq!(moved, 0.0, "{method:?}: hidden identities still read"),
                }
            }
        }
    }

    /// Fast equals plain: with a one-frame history, static POI tokens are
    /// the paper's encoder exactly; with more frames they differ, and both
    /// ignore padded slots (see `padded_entities_change_nothing`).
    #[test]
    fn static_poi_tokens_equal_the_paper_encoder_on_one_frame() {
        // Both computations with the same weights (copied: tests share libtorch's global generator).
        let outputs = |history: usize| {
            let mut cfg = config(3, 4, 5, 6);
            cfg.observation.history = history;
            let layout = ObsLayout::new(&cfg);
            let obs = observations(&cfg, 3);
            let batch = ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu);
            let build = |poi_tokens| {
                let policy = PolicyConfig { poi_tokens, ..PolicyConfig::default() };
                crate::init::unseeded(|| {
                    let vs = VarStore::new(Device::Cpu);
                    let m = ActorCritic::new(
                        &vs.root(),
                        LearnedMethod::HyperSamarl,
                        &policy,
                        &layout,
                        InputScales { near: 10.0, far: 25.0, speed: 1.0 },
                    );
                    (vs, m)
                })
            };
            let (vs_static, fast) = build(PoiTokens::Static);
            let (mut vs_history, plain) = build(PoiTokens::History);
            vs_history.copy(&vs_static).unwrap();
            let legal = batch.action_mask.to_kind(Kind::Float);
            let (a, b) = (fast.actor(&batch), plain.actor(&batch));
            let diff = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]);
            (diff(&a.local_mean, &b.local_mean), diff(&(a.macro_logits * &legal), &(b.macro_logits * &legal)))
        };
        let (dl, dm) = outputs(1);
        assert!(dl < 1e-6 && dm < 1e-5, "{dl} {dm}");
        let (dl, dm) = outputs(3);
        assert!(dl + dm > 1e-7, "with history the two computations should differ");
    }

    /// configs/3r5h10p.toml's sim config.
    fn paper_config() -> SimConfig {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/3r5h10p.toml")).unwrap();
        let table: toml::Table = toml::from_str(&text).unwrap();
        table["sim"].clone().try_into().unwrap()
    }

    /// Observations and critic inputs of every robot over `episodes`
    /// episodes of scripted driving for `steps` steps: after every step
    /// (`each_step`) or after the last.
    fn driven(cfg: &SimConfig, episodes: u64, steps: usize, each_step: bool) -> (Vec<Observation>, Vec<f32>) {
        let layout = ObsLayout::new(cfg);
        let (mut all, mut states) = (Vec::new(), Vec::new());
        for seed in 0..episodes {
            let mut env = Env::new(cfg.clone(), seed).unwrap();
            for step in 0..steps {
                let mut a = Action::zeros(cfg.robots.count);
                for i in env.needs_decision().collect::<Vec<_>>() {
                    a.targets[i] = env.unvisited().nth(i);
                }
                for (i, v) in a.velocities.iter_mut().enumerate() {
                    *v = hsam_sim::DVec2::new(((step + i) as f64 * 0.3).cos(), ((step * 2 + i) as f64 * 0.2).sin());
                }
                env.step(&a).unwrap();
                if !each_step && step + 1 < steps {
                    continue;
                }
                let mut state = Vec::new();
                obs::global_state_into(&env, &layout, &mut state);
                for i in 0..cfg.robots.count {
                    let mut o = Observation::new(&layout);
                    obs::observe_into(&env, &layout, i, &mut o);
                    all.push(o);
                    let mut c = Vec::new();
                    critic_input_into(&state, i, &layout, &mut c);
                    states.extend(c);
                }
            }
        }
        (all, states)
    }

    /// Observations (and critic inputs) of every robot of 8 episodes of
    /// configs/3r5h10p.toml after 40 steps of scripted driving.
    fn paper_observations() -> (SimConfig, ObsLayout, Vec<Observation>, Vec<f32>) {
        let cfg = paper_config();
        let (all, states) = driven(&cfg, 8, 40, false);
        (cfg.clone(), ObsLayout::new(&cfg), all, states)
    }

    /// Fast equals plain: packed entity slots give the padded batch's
    /// outputs, row for row, on observations that see different numbers of
    /// robots and pedestrians (a 5 m sensor range makes them vary).
    #[test]
    fn packed_entity_slots_equal_padded_ones() {
        let mut cfg = paper_config();
        cfg.robots.sensor_range = 5.0;
        let layout = ObsLayout::new(&cfg);
        let (all, _) = driven(&cfg, 6, 30, true);
        let rows: Vec<&Observation> = all.iter().collect();
        // Default ε: each sample stops its diffusion where it would alone, so a group's stop does not matter.
        let policy = PolicyConfig::default();
        let (_vs, m) = crate::init::seeded(0, || {
            let vs = VarStore::new(Device::Cpu);
            let m = ActorCritic::new(&vs.root(), LearnedMethod::HyperSamarl, &policy, &layout, InputScales::new(&cfg));
            (vs, m)
        });
        let packed = m.pack(&rows, Device::Cpu, PACK_MIN_ROWS);
        assert!(packed.groups.len() >= 3, "the case should need several groups, got {}", packed.groups.len());
        let slots: i64 = packed.groups.iter().map(|g| g.len() * (g.robots.size()[2] + g.humans.size()[2])).sum();
        let padded_slots = rows.len() as i64 * (layout.robot_capacity + layout.human_capacity) as i64;
        assert!(slots < padded_slots, "packing should cut slots: {slots} of {padded_slots}");
        let n_local = rows.len() as i64 - 20;
        let a = m.actor_split(&packed, n_local, &mut Laps::default());
        let b = m.actor_split(&Packed::whole(ObsBatch::new(&rows, &layout, Device::Cpu)), n_local, &mut Laps::default());
        let diff = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]);
        assert!(diff(&a.local_mean, &b.local_mean) < 1e-5, "{}", diff(&a.local_mean, &b.local_mean));
        let legal = ObsBatch::new(&rows[n_local as usize..], &layout, Device::Cpu).action_mask.to_kind(Kind::Float);
        let (am, bm) = (a.macro_logits.unwrap() * &legal, b.macro_logits.unwrap() * &legal);
        assert!(diff(&am, &bm) < 1e-4, "{}", diff(&am, &bm));
    }

    /// `o` with the whole scene turned by `angle` about the ego robot: every
    /// position, velocity and target offset rotated.
    fn turned(o: &Observation, layout: &ObsLayout, angle: f64) -> Observation {
        let (c, s) = (angle.cos() as f32, angle.sin() as f32);
        let rot = |row: &mut [f32], col: usize| {
            let (x, y) = (row[col], row[col + 1]);
            row[col] = c * x - s * y;
            row[col + 1] = s * x + c * y;
        };
        let mut t = o.clone();
        for row in t.robots.chunks_mut(layout.robot_features()) {
            [0, 2, 5].into_iter().for_each(|col| rot(row, col));
        }
        for row in t.humans.chunks_mut(HUMAN_FEATURES) {
            [0, 2].into_iter().for_each(|col| rot(row, col));
        }
        for row in t.pois.chunks_mut(POI_FEATURES) {
            rot(row, 0);
        }
        t
    }

    /// Under `axes = "target"` the actor is equivariant to turning the
    /// scene: the mean velocity turns with it and the macro logits stay, for
    /// every method, padded and packed; under world axes the velocity does
    /// not turn with the scene (so the check can fail).
    #[test]
    fn target_axes_turn_the_velocity_with_the_scene() {
        let (_, layout, all, _) = paper_observations();
        let angle = 2.0f64;
        let spun: Vec<Observation> = all.iter().map(|o| turned(o, &layout, angle)).collect();
        let (rows, spun_rows): (Vec<&Observation>, Vec<&Observation>) = (all.iter().collect(), spun.iter().collect());
        let (batch, spun_batch) = (ObsBatch::new(&rows, &layout, Device::Cpu), ObsBatch::new(&spun_rows, &layout, Device::Cpu));
        let by_angle = Tensor::from_slice(&[angle.cos() as f32, angle.sin() as f32]).view([1, 2]).expand([rows.len() as i64, 2], false);
        let legal = batch.action_mask.to_kind(Kind::Float);
        let diff = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]);
        for method in LearnedMethod::ALL {
            for axes in [Axes::Target, Axes::World] {
                let policy = PolicyConfig { axes, ..PolicyConfig::default() };
                let (_vs, m) = crate::init::seeded(0, || {
                    let vs = VarStore::new(Device::Cpu);
                    let m = ActorCritic::new(&vs.root(), method, &policy, &layout, InputScales { near: 10.0, far: 25.0, speed: 1.0 });
                    (vs, m)
                });
                let (a, b) = (m.actor(&batch), m.actor(&spun_batch));
                let expected = features::out_of_axes(&a.local_mean, &by_angle);
                let size = a.local_mean.abs().max().double_value(&[]);
                let turn_error = diff(&expected, &b.local_mean) / size;
                if axes == Axes::World {
                    assert!(turn_error > 0.05, "{method:?}: world axes should not be equivariant ({turn_error})");
                    continue;
                }
                assert!(turn_error < 1e-3, "{method:?}: {turn_error}");
                let logit_error = diff(&(a.macro_logits * &legal), &(b.macro_logits * &legal));
                assert!(logit_error < 1e-3, "{method:?}: {logit_error}");
                let packed = m.actor_split(&m.pack(&spun_rows, Device::Cpu, 0), rows.len() as i64, &mut Laps::default());
                assert!(diff(&packed.local_mean, &b.local_mean) / size < 1e-4, "{method:?}: packed differs from padded");
            }
        }
    }

    /// bf16 activations in the encoder stay close to fp32 with the same
    /// weights (bfloat16 keeps 8 mantissa bits: ~1 % relative error per op).
    #[test]
    fn bf16_encoder_stays_close_to_fp32() {
        let (cfg, layout, all, _) = paper_observations();
        let rows: Vec<&Observation> = all.iter().collect();
        let batch = ObsBatch::new(&rows, &layout, Device::Cpu);
        let build = |precision| {
            let policy = PolicyConfig { precision, ..PolicyConfig::default() };
            crate::init::unseeded(|| {
                let vs = VarStore::new(Device::Cpu);
                let m = ActorCritic::new(&vs.root(), LearnedMethod::HyperSamarl, &policy, &layout, InputScales::new(&cfg));
                (vs, m)
            })
        };
        let (vs32, m32) = build(crate::config::Precision::Fp32);
        let (mut vs16, m16) = build(crate::config::Precision::Bf16);
        vs16.copy(&vs32).unwrap();
        let (a, b) = (m32.actor(&batch), m16.actor(&batch));
        let legal = batch.action_mask.to_kind(Kind::Float);
        let rel = |x: &Tensor, y: &Tensor| ((x - y).abs().max() / x.abs().max().clamp_min(1e-9)).double_value(&[]);
        let (dl, dm) = (rel(&a.local_mean, &b.local_mean), rel(&(&a.macro_logits * &legal), &(&b.macro_logits * &legal)));
        assert!(b.local_mean.kind() == Kind::Float && dl < 0.1 && dm < 0.1, "relative differences {dl} {dm}");
        // Gradients reach the fp32 weights through the casts.
        m16.actor(&batch).local_mean.sum(Kind::Float).backward();
        let g = vs16.variables()["st.embed_robot.weight"].grad();
        assert!(g.defined() && g.kind() == Kind::Float && g.abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }

    /// At initialisation, on real observations of a paper config (3 robots,
    /// 5 pedestrians, 10 POIs in 50 m × 50 m): no first tanh layer is
    /// saturated (< 5 % of units) and the ego token's attention is spread
    /// over the valid entities (normalised entropy ≥ 0.5; raw 30–50 m POI
    /// offsets made it one-hot).
    #[test]
    fn inputs_at_init_neither_saturate_nor_make_attention_one_hot() {
        let (cfg, layout, all, states) = paper_observations();
        let batch = ObsBatch::new(&all.iter().collect::<Vec<_>>(), &layout, Device::Cpu);
        let state = Tensor::from_slice(&states).view([all.len() as i64, -1]);
        for method in LearnedMethod::ALL {
            let (_vs, m) = crate::init::seeded(0, || {
                let vs = VarStore::new(Device::Cpu);
                let m = ActorCritic::new(&vs.root(), method, &PolicyConfig::default(), &layout, InputScales::new(&cfg));
                (vs, m)
            });
            let d = m.diagnostics(&batch, &state);
            eprintln!("{method:?}: {d:?}");
            for (what, v) in [
                ("local", d.local_saturation),
                ("macro", d.macro_saturation),
                ("critic", d.critic_saturation),
                ("encoder", d.encoder_saturation),
            ] {
                assert!(v < 0.05, "{method:?}: {what} head has {:.1} % saturated units", 100.0 * v);
            }
            if method != LearnedMethod::MlpSamarl {
                assert!(d.ego_attention_entropy >= 0.5, "{method:?}: ego attention entropy {}", d.ego_attention_entropy);
            }
        }
    }

    #[test]
    fn critic_input_carries_the_robots_own_view() {
        let layout = ObsLayout { history: 1, robot_capacity: 2, human_capacity: 2, poi_capacity: 1 };
        // time; robot 0 at (1, 1) aiming at (4, 5); robot 1 at (1, 3), no target;
        // pedestrian 0 at (1, -2), pedestrian slot 1 padding; POI at (4, 5).
        let mut state = vec![0.5];
        state.extend([1.0, 1.0, 0.0, 0.0, 4.0, 5.0, 1.0, 1.0, 1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        state.extend([1.0, -2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        state.extend([4.0, 5.0, 0.0, 1.0]);
        assert_eq!(state.len(), layout.state_len());
        let mut c = Vec::new();
        critic_input_into(&state, 0, &layout, &mut c);
        assert_eq!(c.len(), critic_input_len(&layout));
        let view = &c[layout.state_len()..];
        #[rustfmt::skip]
        let expect = [1.0, 0.0, /* target */ 3.0, 4.0, 5.0, /* me */ 0.0, 0.0, 0.0, /* robot 1 */ 0.0, 2.0, 2.0,
            /* pedestrians */ 0.0, -3.0, 3.0, 0.0, 0.0, 0.0, /* POI */ 3.0, 4.0, 5.0];
        assert_eq!(view, expect);
        assert_eq!(features::critic_scale(&layout, &InputScales { near: 10.0, far: 25.0, speed: 1.0 }).len(), c.len());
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
