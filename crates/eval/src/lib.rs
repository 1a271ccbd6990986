//! Evaluation harness: the one step loop ([`run_episode`]) that plays any
//! [`Controller`], parallel evaluation over fixed test seeds, metrics, and
//! report tables (Markdown, CSV, JSON as strings; the CLI writes files).

pub mod metrics;
pub mod paper;
pub mod report;

use hsam_sim::{Action, Controller, ControllerError, DVec2, Env, SimConfig, SimError, StepOutcome};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use metrics::{CollisionKinds, EpisodeMetrics, MetricsFold, Outcome, Stat, Summary};

/// The configurations shipped under `configs/`, embedded so that they work
/// from any directory: (path, TOML text). The first [`PAPER_CONFIGS`] are the
/// paper's; `tiny` is for smoke tests and quick experiments; the last two
/// have roaming crowds (`crowd = "roaming"`, beyond the paper).
pub const SHIPPED_CONFIGS: [(&str, &str); 6] = [
    ("configs/3r5h10p.toml", include_str!("../../../configs/3r5h10p.toml")),
    ("configs/5r5h10p.toml", include_str!("../../../configs/5r5h10p.toml")),
    ("configs/5r10h20p.toml", include_str!("../../../configs/5r10h20p.toml")),
    ("configs/tiny.toml", include_str!("../../../configs/tiny.toml")),
    ("configs/3r20h10p-roaming.toml", include_str!("../../../configs/3r20h10p-roaming.toml")),
    ("configs/5r40h20p-roaming.toml", include_str!("../../../configs/5r40h20p-roaming.toml")),
];
/// How many of [`SHIPPED_CONFIGS`] (the first ones) are the paper's.
pub const PAPER_CONFIGS: usize = 3;

/// Which family of scenario seeds: the three never overlap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    Train,
    Validation,
    Test,
}

impl Split {
    fn domain(self) -> u64 {
        match self {
            Split::Train => 0x7472_6169_6e00_0000,
            Split::Validation => 0x7661_6c69_6400_0000,
            Split::Test => 0x7465_7374_0000_0000,
        }
    }
}

/// The scenario seed of episode `index` of `split` under base seed `base`
/// (SplitMix64 of a domain-separated counter).
pub fn scenario_seed(split: Split, base: u64, index: u64) -> u64 {
    let mut z = split.domain() ^ base.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seeds of `n` episodes.
pub fn scenario_seeds(split: Split, base: u64, n: usize) -> Vec<u64> {
    (0..n as u64).map(|i| scenario_seed(split, base, i)).collect()
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("episode with seed {seed}: {source}")]
    Sim { seed: u64, source: SimError },
    #[error("episode with seed {seed}: controller failed: {source}")]
    Controller { seed: u64, source: ControllerError },
}

/// One frame of a recorded episode (for rendering).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryFrame {
    pub time: f64,
    pub robots: Vec<DVec2>,
    pub targets: Vec<Option<usize>>,
    pub humans: Vec<DVec2>,
    pub visited: Vec<bool>,
    /// Per robot: in discomfort (or collision) during the step leading here.
    pub discomfort: Vec<bool>,
}

/// A recorded episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub config: SimConfig,
    pub seed: u64,
    pub pois: Vec<DVec2>,
    pub frames: Vec<TrajectoryFrame>,
}

impl Trajectory {
    /// An empty recording of `env`'s episode (push its frames with [`Trajectory::push`]).
    pub fn new(env: &Env) -> Self {
        Self { config: env.config().clone(), seed: env.seed(), pois: env.pois().iter().map(|p| p.position).collect(), frames: Vec::new() }
    }

    /// Appends `env`'s current state; `step` is the outcome that led to it
    /// (`None` for the first frame of an episode).
    pub fn push(&mut self, env: &Env, step: Option<&StepOutcome>) {
        let dd = env.config().reward.discomfort_dist;
        self.frames.push(TrajectoryFrame {
            time: env.time(),
            robots: env.robots().iter().map(|r| r.position).collect(),
            targets: env.robots().iter().map(|r| r.target).collect(),
            humans: env.humans().iter().map(|h| h.position).collect(),
            visited: env.pois().iter().map(|p| p.visited_by.is_some()).collect(),
            discomfort: step.map_or_else(|| vec![false; env.robots().len()], |s| s.min_human_distance.iter().map(|&d| d <= dd).collect()),
        });
    }
}

/// Plays one episode of `env` (already reset to `seed`) with `ctrl` until it
/// terminates or is truncated. The only step loop of the project.
pub fn run_episode(
    env: &mut Env,
    ctrl: &mut dyn Controller,
    seed: u64,
    mut record: Option<&mut Trajectory>,
) -> Result<EpisodeMetrics, EvalError> {
    ctrl.reset(env, seed).map_err(|source| EvalError::Controller { seed, source })?;
    let n = env.robots().len();
    let mut fold = MetricsFold::new(env);
    let mut action = Action::zeros(n);
    let mut step = StepOutcome::default();
    if let Some(t) = record.as_deref_mut() {
        t.push(env, None);
    }
    while !env.is_done() {
        action.clear(n);
        ctrl.act(env, &mut action).map_err(|source| EvalError::Controller { seed, source })?;
        advance(env, &action, &mut step, &mut fold, seed)?;
        if let Some(t) = record.as_deref_mut() {
            t.push(env, Some(&step));
        }
    }
    Ok(fold.finish(env, seed))
}

/// The body of every step loop: step `env` with `action`, fold the outcome.
fn advance(env: &mut Env, action: &Action, step: &mut StepOutcome, fold: &mut MetricsFold, seed: u64) -> Result<(), EvalError> {
    env.step_into(action, step).map_err(|source| EvalError::Sim { seed, source })?;
    fold.observe(env, step);
    Ok(())
}

/// A controller that acts for several episodes at once, e.g. a learned
/// policy making one batched inference call per step for all of them.
/// Slots are numbered `0..width`; each holds one episode at a time.
pub trait BatchController {
    /// A new episode of `env` (scenario `seed`) starts in `slot`.
    fn reset(&mut self, slot: usize, env: &Env, seed: u64) -> Result<(), ControllerError>;
    /// Fills `actions[k]` (cleared) for the episode `live[k] = (slot, env)`.
    fn act(&mut self, live: &[(usize, &Env)], actions: &mut [Action]) -> Result<(), ControllerError>;
}

/// One episode in progress in a lockstep evaluation.
struct Running {
    index: usize,
    seed: u64,
    env: Env,
    fold: MetricsFold,
}

/// Plays the episodes of `seeds` with up to `width` of them stepped in
/// lockstep, one [`BatchController::act`] call per step for all live ones;
/// a finished episode's slot takes the next seed. Results come in seed
/// order and depend only on (config, seeds, width, controller); a batched
/// policy's floating point may differ from [`evaluate_serial`]'s at other
/// batch sizes, so compare results at equal width.
pub fn evaluate_lockstep(
    cfg: &SimConfig,
    ctrl: &mut dyn BatchController,
    seeds: &[u64],
    width: usize,
    tick: &dyn Fn(),
) -> Result<Vec<EpisodeMetrics>, EvalError> {
    let mut results: Vec<Option<EpisodeMetrics>> = vec![None; seeds.len()];
    let mut slots: Vec<Option<Running>> = (0..width.max(1)).map(|_| None).collect();
    let mut next = 0;
    let mut step = StepOutcome::default();
    let mut actions: Vec<Action> = Vec::new();
    loop {
        for (slot, running) in slots.iter_mut().enumerate() {
            if running.is_none() && next < seeds.len() {
                let seed = seeds[next];
                let env = Env::new(cfg.clone(), seed).map_err(|source| EvalError::Sim { seed, source })?;
                ctrl.reset(slot, &env, seed).map_err(|source| EvalError::Controller { seed, source })?;
                *running = Some(Running { index: next, seed, fold: MetricsFold::new(&env), env });
                next += 1;
            }
        }
        let live: Vec<(usize, &Env)> = slots.iter().enumerate().filter_map(|(k, r)| r.as_ref().map(|r| (k, &r.env))).collect();
        if live.is_empty() {
            break;
        }
        let first_seed = slots.iter().flatten().map(|r| r.seed).next().unwrap_or_default();
        actions.resize_with(live.len(), || Action::zeros(cfg.robots.count));
        for a in &mut actions {
            a.clear(cfg.robots.count);
        }
        ctrl.act(&live, &mut actions[..live.len()]).map_err(|source| EvalError::Controller { seed: first_seed, source })?;
        for (running, action) in slots.iter_mut().filter(|r| r.is_some()).zip(&actions) {
            let Some(r) = running else { continue };
            advance(&mut r.env, action, &mut step, &mut r.fold, r.seed)?;
            if r.env.is_done()
                && let Some(r) = running.take()
            {
                results[r.index] = Some(r.fold.finish(&r.env, r.seed));
                tick();
            }
        }
    }
    Ok(results.into_iter().flatten().collect())
}

/// Plays and records one episode.
pub fn record_episode(cfg: &SimConfig, ctrl: &mut dyn Controller, seed: u64) -> Result<(EpisodeMetrics, Trajectory), EvalError> {
    let mut env = Env::new(cfg.clone(), seed).map_err(|source| EvalError::Sim { seed, source })?;
    let mut traj = Trajectory::new(&env);
    let m = run_episode(&mut env, ctrl, seed, Some(&mut traj))?;
    Ok((m, traj))
}

fn play(cfg: &SimConfig, ctrl: &mut dyn Controller, seed: u64) -> Result<EpisodeMetrics, EvalError> {
    let mut env = Env::new(cfg.clone(), seed).map_err(|source| EvalError::Sim { seed, source })?;
    run_episode(&mut env, ctrl, seed, None)
}

/// Evaluates a controller family on `seeds`, in parallel over the current
/// rayon pool. Each episode gets a fresh controller from `make` and a fresh
/// env, so results are independent of the thread count and of the order in
/// which episodes run; they are returned in seed order. `tick` is called
/// once per finished episode (progress bars).
pub fn evaluate<C, M>(cfg: &SimConfig, make: M, seeds: &[u64], tick: &(dyn Fn() + Sync)) -> Result<Vec<EpisodeMetrics>, EvalError>
where
    C: Controller,
    M: Fn() -> C + Sync,
{
    seeds
        .par_iter()
        .map(|&seed| {
            let m = play(cfg, &mut make(), seed);
            tick();
            m
        })
        .collect()
}

/// [`evaluate`] on the calling thread, for controllers that cannot be
/// shared across threads (a libtorch model parallelises inside each call).
/// Gives the same results as [`evaluate`].
pub fn evaluate_serial<C, M>(cfg: &SimConfig, make: M, seeds: &[u64], tick: &dyn Fn()) -> Result<Vec<EpisodeMetrics>, EvalError>
where
    C: Controller,
    M: Fn() -> C,
{
    seeds
        .iter()
        .map(|&seed| {
            let m = play(cfg, &mut make(), seed);
            tick();
            m
        })
        .collect()
}
