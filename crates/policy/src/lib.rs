//! Hyper-SAMARL's networks (paper §IV) on tch / libtorch: the
//! spatial-temporal transformer ([`encoder`]), hypergraph construction
//! ([`hypergraph`]), the learned nonlinear diffusion ([`diffusion`]), and the
//! macro / local actor-critic heads of the three learned methods ([`model`]).
//!
//! Shapes are documented on every forward. The tch calls used here panic
//! only on shape mismatches, which the constructors rule out: inputs come
//! from [`ObsBatch`], whose shapes follow the `ObsLayout` the model was
//! built with.

pub mod batch;
pub mod config;
pub mod diffusion;
pub mod encoder;
pub mod features;
pub mod hypergraph;
pub mod init;
pub mod model;
pub mod profile;

pub use batch::{ObsBatch, Packed};
pub use config::{
    Axes, DiffusionConfig, DiffusionGradient, EntitySlots, HypergraphConfig, LearnedMethod, LocalFeatures, LocalMean, PoiTokens,
    PolicyConfig, PolicyConfigError, Precision, RobotIdentity,
};
pub use features::InputScales;
pub use model::{Ablation, ActorCritic, ActorOutput, Diagnostics, PACK_MIN_ROWS, TrainOutput, critic_input_into, critic_input_len};
pub use profile::Laps;
