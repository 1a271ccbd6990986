//! Classical MR-TASN methods (the paper's Table I baselines and a stronger
//! greedy one): an [`Allocator`] composed with a local planner, driving the
//! env through the same [`Controller`] trait as the learned methods.

pub mod alloc;
pub mod planner;

use std::fmt;
use std::str::FromStr;

use hsam_sim::{Action, Controller, ControllerError, Env};
use serde::{Deserialize, Serialize};

pub use alloc::Allocator;
pub use planner::{AstarConfig, AstarPlanner, OrcaPlanner, OrcaPlannerConfig};

/// Parameters of the classical local planners (`[baselines]` in a config file).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineConfig {
    #[serde(default)]
    pub orca: OrcaPlannerConfig,
    #[serde(default)]
    pub astar: AstarConfig,
}

/// Named compositions of allocator and planner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Method {
    RtaOrca,
    RtaAstar,
    GreedyOrca,
    GreedyAstar,
    HungarianOrca,
}

impl Method {
    pub const ALL: [Method; 5] = [Method::RtaAstar, Method::RtaOrca, Method::GreedyAstar, Method::GreedyOrca, Method::HungarianOrca];

    pub fn name(self) -> &'static str {
        match self {
            Method::RtaOrca => "rta-orca",
            Method::RtaAstar => "rta-astar",
            Method::GreedyOrca => "greedy-orca",
            Method::GreedyAstar => "greedy-astar",
            Method::HungarianOrca => "hungarian-orca",
        }
    }

    /// The row label of the paper's Table I.
    pub fn label(self) -> &'static str {
        match self {
            Method::RtaOrca => "RTA-ORCA",
            Method::RtaAstar => "RTA-A*",
            Method::GreedyOrca => "Greedy-ORCA",
            Method::GreedyAstar => "Greedy-A*",
            Method::HungarianOrca => "Hungarian-ORCA",
        }
    }

    pub fn build(self, cfg: &BaselineConfig) -> Classical {
        let allocator = match self {
            Method::RtaOrca | Method::RtaAstar => Allocator::rta(),
            Method::GreedyOrca | Method::GreedyAstar => Allocator::Greedy,
            Method::HungarianOrca => Allocator::Hungarian,
        };
        let planner = match self {
            Method::RtaOrca | Method::GreedyOrca | Method::HungarianOrca => Planner::Orca(OrcaPlanner::new(cfg.orca.clone())),
            Method::RtaAstar | Method::GreedyAstar => Planner::Astar(AstarPlanner::new(cfg.astar.clone())),
        };
        Classical { allocator, planner }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown method name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown method `{0}`; expected one of: rta-orca, rta-astar, greedy-orca, greedy-astar, hungarian-orca")]
pub struct UnknownMethod(pub String);

impl FromStr for Method {
    type Err = UnknownMethod;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

#[derive(Clone, Debug)]
pub enum Planner {
    Orca(OrcaPlanner),
    Astar(AstarPlanner),
}

/// A classical controller: allocation, then local planning.
#[derive(Clone, Debug)]
pub struct Classical {
    pub allocator: Allocator,
    pub planner: Planner,
}

impl Controller for Classical {
    fn reset(&mut self, env: &Env, seed: u64) -> Result<(), ControllerError> {
        self.allocator.reset(env, seed);
        if let Planner::Astar(p) = &mut self.planner {
            p.reset(env);
        }
        Ok(())
    }

    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError> {
        self.allocator.assign(env, &mut action.targets);
        match &mut self.planner {
            Planner::Orca(p) => p.plan(env, &action.targets, &mut action.velocities),
            Planner::Astar(p) => p.plan(env, &action.targets, &mut action.velocities),
        }
        Ok(())
    }
}
