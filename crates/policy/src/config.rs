//! Typed configuration of the learned methods (`[policy]` in an experiment file).

use serde::{Deserialize, Serialize};

/// Upper bounds of network sizes that can only be mistakes.
const MAX_WIDTH: i64 = 16_384;
const MAX_LAYERS: i64 = 64;
const MAX_NEIGHBOURS: i64 = 64;
const MAX_DIFFUSION_ITERATIONS: i64 = 1000;

/// The learned methods of the paper's ablation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearnedMethod {
    /// Spatial-temporal transformer + learned hypergraph diffusion, both levels.
    HyperSamarl,
    /// MLP encoders instead of transformer + hypergraph, both levels.
    MlpSamarl,
    /// Random balanced allocation + the Hyper-SAMARL local-action policy.
    RtaSamarl,
}

impl LearnedMethod {
    pub const ALL: [LearnedMethod; 3] = [LearnedMethod::HyperSamarl, LearnedMethod::MlpSamarl, LearnedMethod::RtaSamarl];

    pub fn name(self) -> &'static str {
        match self {
            LearnedMethod::HyperSamarl => "hyper-samarl",
            LearnedMethod::MlpSamarl => "mlp-samarl",
            LearnedMethod::RtaSamarl => "rta-samarl",
        }
    }

    /// The row label of the paper's Table I.
    pub fn label(self) -> &'static str {
        match self {
            LearnedMethod::HyperSamarl => "Hyper-SAMARL",
            LearnedMethod::MlpSamarl => "MLP-SAMARL",
            LearnedMethod::RtaSamarl => "RTA-SAMARL",
        }
    }

    /// Whether the macro-action (allocation) is learned.
    pub fn learns_allocation(self) -> bool {
        !matches!(self, LearnedMethod::RtaSamarl)
    }
}

impl std::str::FromStr for LearnedMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| format!("unknown learned method `{s}`; expected one of: hyper-samarl, mlp-samarl, rta-samarl"))
    }
}

/// Network sizes and the hypergraph / diffusion constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Width of every entity embedding (d in the paper's attention).
    #[serde(default = "d_model")]
    pub d_model: i64,
    /// Attention heads (h); must divide `d_model`.
    #[serde(default = "d_heads")]
    pub heads: i64,
    /// Hidden width of the transformer feed-forward layers.
    #[serde(default = "d_ffn")]
    pub ffn: i64,
    /// Spatial attention blocks (across entities, per frame).
    #[serde(default = "d_one")]
    pub spatial_layers: i64,
    /// Temporal attention blocks (across frames, per entity).
    #[serde(default = "d_one")]
    pub temporal_layers: i64,
    /// Hidden width of MLPs: heads, critics, the MLP-SAMARL encoder.
    #[serde(default = "d_hidden")]
    pub hidden: i64,
    /// Initial log standard deviation of the local-action Gaussian (−1: 0.37 m/s).
    #[serde(default = "d_log_std")]
    pub init_log_std: f64,
    /// Lower bound of the local log-std (−2.5: 0.08 m/s).
    #[serde(default = "d_log_std_min")]
    pub log_std_min: f64,
    /// Upper bound of the local log-std (−0.7: 0.50 m/s); noise beyond is clipped away by the env.
    #[serde(default = "d_log_std_max")]
    pub log_std_max: f64,
    /// How the local head's output becomes the Gaussian's mean velocity
    /// (default `square`, every checkpoint before this field; `disk` keeps
    /// its direction trainable, see [`LocalMean`]).
    #[serde(default)]
    pub local_mean: LocalMean,
    /// The local head's explicit features (default `nearest`, every
    /// checkpoint before this field; `threat` adds the most threatening
    /// teammate and pedestrian, see [`LocalFeatures`]).
    #[serde(default)]
    pub local_features: LocalFeatures,
    /// The axes of every position and velocity the actor reads and of the
    /// velocity it outputs (default `world`, every checkpoint before this
    /// field; `target` turns them to the robot's target, see [`Axes`]).
    #[serde(default)]
    pub axes: Axes,
    /// What the actor reads of each robot's index (default `one-hot`, every
    /// checkpoint before this field; `hidden` makes the robots
    /// interchangeable to the actor, see [`RobotIdentity`]).
    #[serde(default)]
    pub robot_identity: RobotIdentity,
    /// How POI tokens enter the encoder (default `history`, the paper as written; `static` is faster).
    #[serde(default)]
    pub poi_tokens: PoiTokens,
    /// Precision of the encoder's dense layers (default `fp32`).
    #[serde(default)]
    pub precision: Precision,
    /// Entity slots of a training minibatch (default `packed`: the same values as `padded`, faster).
    #[serde(default)]
    pub entity_slots: EntitySlots,
    #[serde(default)]
    pub hypergraph: HypergraphConfig,
    #[serde(default)]
    pub diffusion: DiffusionConfig,
}

/// What the actor reads of the robots' indices (ours: the paper's robot
/// features do not say). The critics read the index either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobotIdentity {
    /// Every robot row carries its robot's one-hot index, so one shared
    /// network can give each robot its own role.
    #[default]
    OneHot,
    /// The one-hot columns read as zeros: the actor tells robots apart only
    /// by what they observe, so it cannot learn a role per index — such as
    /// one robot that dawdles (checkpoints/5r10h20p/hyper-samarl's robot 0,
    /// README).
    Hidden,
}

/// How POI tokens enter the spatial-temporal encoder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoiTokens {
    /// POIs do not move: they are embedded once per sample, are keys and
    /// values of every frame's spatial attention (projected once), query it
    /// at the current frame only, and go through temporal and cross-modal
    /// attention as one-frame sequences. With a one-frame history this is
    /// the paper's encoder exactly; with H frames it runs 42 instead of 72
    /// tokens at 3r5h10p, and it is a different model: at equal env steps it
    /// learned about one AS / SS point worse over three seeds on the shipped
    /// 3r5h10p recipe (BENCHMARKS.md), so it is not the default.
    Static,
    /// The paper as written: POI tokens repeated over every history frame,
    /// through spatial, temporal and cross-modal attention like any entity.
    #[default]
    History,
}

/// How the local head's output h ∈ R² becomes the mean velocity of the
/// local-action Gaussian (ours: the paper gives the action, a velocity, not
/// its parametrisation). The env clips every velocity to |v| ≤ v_pref.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LocalMean {
    /// v_pref · tanh(h) per component: the mean lies in a square of
    /// half-side v_pref. A component at its bound has no gradient, so a mean
    /// pushed past the disk (which the clipped Gaussian rewards: the
    /// farther out the mean, the less the noise shortens the executed
    /// velocity) freezes its direction at the square's corners and edges
    /// (measured: results/squash/README.md).
    #[default]
    Square,
    /// v_pref · tanh(|h|) · h / |h|: the mean lies in the disk of radius
    /// v_pref that the env allows, and its direction keeps a gradient at
    /// every norm.
    Disk,
}

/// The explicit features the local head reads beside the encoder's ego
/// features (ours: the paper's heads read the encoder alone).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LocalFeatures {
    /// Own velocity, target direction and distance, and the nearest
    /// teammate and nearest pedestrian (relative position and velocity,
    /// proximity): 18 features.
    #[default]
    Nearest,
    /// `nearest`, plus for teammates and for pedestrians the one that comes
    /// closest within the next few seconds if everybody keeps their
    /// velocity (relative position and velocity, predicted proximity, time
    /// to the closest approach): 32 features. The nearest entity is often
    /// not the dangerous one: a pedestrian 3 m ahead walking at the robot
    /// closes the gap in about one second.
    Threat,
}

/// The axes of the actor's inputs and of its mean velocity (ours: the paper
/// does not say; observations are ego-relative either way, and the critics
/// always read world axes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Axes {
    /// The world's x and y axes.
    #[default]
    World,
    /// Turned so that the robot's target lies straight ahead on +x
    /// (CrowdNav's robot-centric rotation): a pedestrian crossing from the
    /// robot's left looks the same whichever way the robot drives. The mean
    /// velocity is turned back to world axes; the Gaussian's noise keeps
    /// world axes. A robot without a target keeps world axes.
    Target,
}

/// How the transformer's PPO minibatches hold robots and pedestrians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EntitySlots {
    /// Rows grouped by how many robots and pedestrians they see; within a
    /// group the present ones are moved to the front and unused slots cut
    /// (`ObsBatch::packed`). The same values for every present entity.
    #[default]
    Packed,
    /// Every row with every capacity slot, masked where absent.
    Padded,
}

/// Precision of the spatial-temporal encoder's dense layers (embeddings,
/// attention projections, feed-forward, fusion).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    #[default]
    Fp32,
    /// Each dense layer's input and weights cast to bfloat16 for the product
    /// (fp32 accumulation, AMX where the CPU has it), the output back to
    /// fp32; weights, attention, LayerNorms, diffusion, heads, critics,
    /// losses and Adam stay fp32.
    Bf16,
}

/// How the gradient reaches through the diffusion's fixed-point iteration.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DiffusionGradient {
    /// Iterate without recording a graph, then recompute the last iteration
    /// from the detached previous iterate with the graph (Jacobian-free
    /// backprop, Fung et al. 2022): the forward value is the unrolled one,
    /// the backward costs one iteration instead of k (a different gradient:
    /// with static POI tokens it learned worse at equal steps, see BENCHMARKS.md).
    OneStep,
    /// The paper as written: back-propagate through every unrolled iteration.
    #[default]
    Unrolled,
}

/// Hypergraph construction from positions (paper §IV-B).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HypergraphConfig {
    /// Each vertex spans one hyperedge with its k nearest valid vertices.
    #[serde(default = "d_k")]
    pub k: i64,
    /// Hyperedge weight w(e) = exp(−mean distance from its centre / scale) (m).
    #[serde(default = "d_scale")]
    pub distance_scale: f64,
}

/// The learned nonlinear diffusion, the paper's Eq. (Diffusion).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Exponent p of ϱ(x) = x^p and σ's (·)^{1/p}.
    #[serde(default = "d_p")]
    pub p: f64,
    /// Restart weight α ∈ [0, 1]: G ← (α N(G) + (1 − α) E) / φ(·).
    #[serde(default = "d_alpha")]
    pub alpha: f64,
    /// Stop when ‖G(k+1) − G(k)‖ / ‖G(k+1)‖ ≤ epsilon (every sample of the batch).
    #[serde(default = "d_eps")]
    pub epsilon: f64,
    /// At most this many iterations.
    #[serde(default = "d_kmax")]
    pub k_max: i64,
    /// Gradient through the iterations (default `unrolled`, the paper as written; `one-step` is faster).
    #[serde(default)]
    pub gradient: DiffusionGradient,
}

fn d_model() -> i64 {
    64
}
fn d_heads() -> i64 {
    4
}
fn d_ffn() -> i64 {
    128
}
fn d_one() -> i64 {
    1
}
fn d_hidden() -> i64 {
    128
}
fn d_log_std() -> f64 {
    -1.0
}
fn d_log_std_min() -> f64 {
    -2.5
}
fn d_log_std_max() -> f64 {
    -0.7
}
fn d_k() -> i64 {
    3
}
fn d_scale() -> f64 {
    5.0
}
fn d_p() -> f64 {
    2.0
}
fn d_alpha() -> f64 {
    0.5
}
fn d_eps() -> f64 {
    1e-3
}
fn d_kmax() -> i64 {
    10
}

impl Default for HypergraphConfig {
    fn default() -> Self {
        Self { k: d_k(), distance_scale: d_scale() }
    }
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self { p: d_p(), alpha: d_alpha(), epsilon: d_eps(), k_max: d_kmax(), gradient: DiffusionGradient::default() }
    }
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            d_model: d_model(),
            heads: d_heads(),
            ffn: d_ffn(),
            spatial_layers: d_one(),
            temporal_layers: d_one(),
            hidden: d_hidden(),
            init_log_std: d_log_std(),
            log_std_min: d_log_std_min(),
            log_std_max: d_log_std_max(),
            local_mean: LocalMean::default(),
            local_features: LocalFeatures::default(),
            axes: Axes::default(),
            robot_identity: RobotIdentity::default(),
            poi_tokens: PoiTokens::default(),
            precision: Precision::default(),
            entity_slots: EntitySlots::default(),
            hypergraph: HypergraphConfig::default(),
            diffusion: DiffusionConfig::default(),
        }
    }
}

/// A policy value out of range; names the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: expected {expected}, got {got}")]
pub struct PolicyConfigError {
    pub field: &'static str,
    pub expected: &'static str,
    pub got: String,
}

impl PolicyConfig {
    /// The same networks computed exactly as the paper writes them: POI
    /// tokens with history, gradients through every diffusion iteration,
    /// fp32, padded entity slots.
    pub fn paper_literal(&self) -> Self {
        Self {
            poi_tokens: PoiTokens::History,
            precision: Precision::Fp32,
            entity_slots: EntitySlots::Padded,
            diffusion: DiffusionConfig { gradient: DiffusionGradient::Unrolled, ..self.diffusion.clone() },
            ..self.clone()
        }
    }

    /// Checks every range, with upper bounds on sizes that can only be
    /// mistakes; the error names the field.
    pub fn validate(&self) -> Result<(), PolicyConfigError> {
        let e = |field, expected, got: &dyn std::fmt::Display| Err(PolicyConfigError { field, expected, got: got.to_string() });
        for (f, v) in [("d_model", self.d_model), ("heads", self.heads), ("ffn", self.ffn), ("hidden", self.hidden)] {
            if !(1..=MAX_WIDTH).contains(&v) {
                return e(f, "a width from 1 to 16384", &v);
            }
        }
        if self.spatial_layers > MAX_LAYERS || self.temporal_layers > MAX_LAYERS {
            return e("spatial_layers", "at most 64 layers each (spatial, temporal)", &self.spatial_layers.max(self.temporal_layers));
        }
        if self.hypergraph.k > MAX_NEIGHBOURS {
            return e("hypergraph.k", "at most 64 neighbours", &self.hypergraph.k);
        }
        if self.diffusion.k_max > MAX_DIFFUSION_ITERATIONS {
            return e("diffusion.k_max", "at most 1000 iterations", &self.diffusion.k_max);
        }
        if self.d_model % self.heads != 0 {
            return e("heads", "a divisor of d_model", &self.heads);
        }
        if self.spatial_layers < 0 || self.temporal_layers < 0 {
            return e("spatial_layers", "0 or more layers", &self.spatial_layers.min(self.temporal_layers));
        }
        if !self.init_log_std.is_finite() {
            return e("init_log_std", "a finite number", &self.init_log_std);
        }
        if !(self.log_std_min.is_finite() && self.log_std_max.is_finite() && self.log_std_min <= self.log_std_max) {
            return e(
                "log_std_max",
                "finite bounds with log_std_min <= log_std_max",
                &format!("[{}, {}]", self.log_std_min, self.log_std_max),
            );
        }
        if !(self.log_std_min..=self.log_std_max).contains(&self.init_log_std) {
            return e("init_log_std", "a value within [log_std_min, log_std_max]", &self.init_log_std);
        }
        if self.hypergraph.k < 1 {
            return e("hypergraph.k", "at least 1 neighbour", &self.hypergraph.k);
        }
        if !(self.hypergraph.distance_scale.is_finite() && self.hypergraph.distance_scale > 0.0) {
            return e("hypergraph.distance_scale", "a number > 0", &self.hypergraph.distance_scale);
        }
        let d = &self.diffusion;
        if !(d.p >= 1.0 && d.p.is_finite()) {
            return e("diffusion.p", "a finite number >= 1", &d.p);
        }
        if !(0.0..=1.0).contains(&d.alpha) {
            return e("diffusion.alpha", "a number in [0, 1]", &d.alpha);
        }
        if !(d.epsilon.is_finite() && d.epsilon > 0.0) {
            return e("diffusion.epsilon", "a number > 0", &d.epsilon);
        }
        if d.k_max < 1 {
            return e("diffusion.k_max", "at least 1 iteration", &d.k_max);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Checkpoints written before `local_mean`, `local_features` and `axes` existed
    /// load with the values they were trained with; a wrong value is refused
    /// with the options named.
    #[test]
    fn local_head_options_default_to_what_older_checkpoints_used() {
        let old: PolicyConfig = toml::from_str("d_model = 64").unwrap();
        assert_eq!((old.local_mean, old.local_features, old.axes), (LocalMean::Square, LocalFeatures::Nearest, Axes::World));
        let new: PolicyConfig = toml::from_str("local_features = \"threat\"\nlocal_mean = \"disk\"\naxes = \"target\"").unwrap();
        assert_eq!((new.local_mean, new.local_features, new.axes), (LocalMean::Disk, LocalFeatures::Threat, Axes::Target));
        let err = toml::from_str::<PolicyConfig>("axes = \"robot\"").unwrap_err().to_string();
        assert!(err.contains("world") && err.contains("target"), "{err}");
        let err = toml::from_str::<PolicyConfig>("local_features = \"nearby\"").unwrap_err().to_string();
        assert!(err.contains("local_features") || (err.contains("nearest") && err.contains("threat")), "{err}");
    }
}
