//! MR-TASN simulator (paper §III-B, §V-A): holonomic robots, ORCA pedestrians
//! with RVO2 2.0 semantics, static POIs, swept-check events, the paper's
//! reward, and observations for learned policies. No ML, no file I/O.
//!
//! Entry points: [`SimConfig`] (typed config), [`Env`] (reset / step),
//! [`Controller`] (the interface every method implements), [`obs`]
//! (observation and global-state builders).

pub mod config;
pub mod controller;
pub mod env;
pub mod event;
pub mod geom;
pub mod obs;
pub mod orca;
pub mod reward;

pub use config::{CollisionRule, CollisionSharing, ConfigError, Crowd, DecisionConfig, SimConfig};
pub use controller::{Action, Controller, ControllerError};
pub use env::{Env, EnvState, Frame, Human, Poi, Robot, Scenario, SimError, StepOutcome};
pub use event::{Collider, Event};
pub use glam::DVec2;
