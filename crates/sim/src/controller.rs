//! The one interface every method implements, classical or learned.

use glam::DVec2;

use crate::env::Env;

/// One step's joint action.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Action {
    /// Macro-action per robot: `Some(poi)` (an unvisited POI) only for robots
    /// that need a decision (see [`Env::needs_decision`]); `None` keeps the
    /// current target, or leaves a robot without one idle.
    pub targets: Vec<Option<usize>>,
    /// Local action per robot: a velocity (m/s), clipped to `v_pref` by the env.
    pub velocities: Vec<DVec2>,
}

impl Action {
    /// An all-`None`, all-zero action for `n` robots.
    pub fn zeros(n: usize) -> Self {
        Self { targets: vec![None; n], velocities: vec![DVec2::ZERO; n] }
    }

    /// Resets to all-`None`, all-zero for `n` robots, keeping allocations.
    pub fn clear(&mut self, n: usize) {
        self.targets.clear();
        self.targets.resize(n, None);
        self.velocities.clear();
        self.velocities.resize(n, DVec2::ZERO);
    }
}

/// Error type of controllers (a learned policy may fail for its own reasons).
pub type ControllerError = Box<dyn std::error::Error + Send + Sync>;

/// A method that drives every robot of an [`Env`]: macro-actions (task
/// allocation) and local actions (navigation). The same step loop
/// (`hsam_eval::run_episode`) drives every implementation.
pub trait Controller {
    /// Called after each `Env::reset`; `seed` seeds the controller's own
    /// randomness (derive a ChaCha stream from it, never a global RNG).
    fn reset(&mut self, env: &Env, seed: u64) -> Result<(), ControllerError>;

    /// Fills `action` (already cleared to `n` robots) for the current state.
    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError>;
}
