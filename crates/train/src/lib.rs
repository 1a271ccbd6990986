//! MAPPO training of the learned methods (paper §IV-C): rollouts over
//! parallel envs, semi-MDP macro transitions, GAE, PPO updates with value
//! normalisation, checkpointable optimiser state, and the trained policy as
//! a `Controller` for evaluation.

pub mod adam;
pub mod config;
pub mod controller;
pub mod gae;
pub mod imitate;
pub mod ppo;
pub mod rollout;
pub mod trainer;
mod update;
pub mod value_norm;
pub mod workload;

pub use config::{GuideConfig, TrainConfig, TrainConfigError};
pub use controller::{ActionMode, EVAL_CHUNK, EVAL_WIDTH, LearnedController, Local, evaluate_policy};
pub use imitate::{Demos, ImitationConfig, ImitationReport};
pub use trainer::{
    CHECKPOINT_FORMAT, CheckpointMeta, DiffusionIterations, IterationStats, LevelStats, LoadedPolicy, MODEL_PREFIX, TrainError, TrainState,
    Trainer,
};
