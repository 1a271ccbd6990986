//! N envs stepped inside Rust with the GIL released (rayon), stacked arrays
//! in and out, auto-reset (`hsam.VecEnv` wraps it).

use hsam_eval::{MetricsFold, Outcome, Split, scenario_seed};
use hsam_sim::{Action, Env, StepOutcome};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::obs::{ObsBuf, Scratch, Sizes};
use crate::overrides;

/// The scenario seed of episode `episode` of an env with base seed `base`
/// (training scenarios: never a test or validation one).
pub fn episode_seed(base: u64, episode: u64) -> u64 {
    scenario_seed(Split::Train, base, episode)
}

struct Slot {
    env: Env,
    fold: MetricsFold,
    scratch: Scratch,
    action: Action,
    outcome: StepOutcome,
    conflicts: Vec<bool>,
    base: u64,
    episode: u64,
    /// The last observation of the episode that just ended (until `step` returns it).
    last: Option<ObsBuf>,
}

impl Slot {
    fn start(&mut self, episode: u64) -> Result<(), String> {
        self.episode = episode;
        self.env.reset(episode_seed(self.base, episode)).map_err(|e| e.to_string())?;
        self.fold = MetricsFold::new(&self.env);
        Ok(())
    }
}

/// Runs `f(index, item)` for every item, on the calling thread and on the
/// `helpers` pool's workers: the calling thread takes items from the front,
/// the workers from the back, until none is left. So the calling thread starts
/// at once, a worker that wakes late (waking a parked worker costs 20–120 µs
/// per call on a VM, against ≈ 6 µs per env-step) takes only what remains,
/// and an env stays on the same core from call to call (its ≈ 30 KB of state
/// in that core's cache: measured ≈ 10 % faster than taking items in turn).
/// Items are independent, so who runs which changes no result; of several
/// errors, the one of the lowest index is returned.
fn for_each_here_and_on_pool<T: Send>(
    helpers: Option<&rayon::ThreadPool>,
    items: Vec<T>,
    f: impl Fn(usize, T) -> Result<(), String> + Sync,
) -> Result<(), String> {
    use std::collections::VecDeque;
    use std::sync::{Mutex, PoisonError};
    let n = items.len();
    let left: Mutex<VecDeque<(usize, T)>> = Mutex::new(items.into_iter().enumerate().collect());
    let first_error: Mutex<Option<(usize, String)>> = Mutex::new(None);
    let work = |from_back: bool| {
        loop {
            let next = {
                let mut left = left.lock().unwrap_or_else(PoisonError::into_inner);
                if from_back { left.pop_back() } else { left.pop_front() }
            };
            let Some((i, item)) = next else { return };
            if let Err(e) = f(i, item) {
                let mut slot = first_error.lock().unwrap_or_else(PoisonError::into_inner);
                if slot.as_ref().is_none_or(|(j, _)| i < *j) {
                    *slot = Some((i, e));
                }
            }
        }
    };
    match helpers {
        Some(pool) if n > 1 => pool.in_place_scope(|scope| {
            for _ in 0..pool.current_num_threads().min(n - 1) {
                scope.spawn(|_| work(true));
            }
            work(false);
        }),
        _ => work(false),
    }
    match first_error.into_inner().unwrap_or_else(PoisonError::into_inner) {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}

/// The workers that step envs beside the calling thread: one fewer than
/// rayon's thread count (`RAYON_NUM_THREADS`, default: the cores), so that
/// the caller and its helpers never outnumber the cores; `None` for one thread.
fn helper_pool() -> PyResult<Option<rayon::ThreadPool>> {
    let helpers = rayon::current_num_threads().saturating_sub(1);
    if helpers == 0 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(helpers)
        .thread_name(|i| format!("hsam-vec-{i}"))
        .build()
        .map(Some)
        .map_err(|e| PyRuntimeError::new_err(format!("VecSim: cannot start its {helpers} worker threads: {e}")))
}

/// What one env reports from a step besides its observation.
#[derive(Clone, Copy, Default)]
struct Ended {
    done: bool,
    terminated: bool,
    truncated: bool,
    allocation_score: f64,
    social_score: f64,
    outcome: i8,
    seed: u64,
}

#[pyclass(module = "hsam._core")]
pub struct VecSim {
    slots: Vec<Slot>,
    sizes: Sizes,
    helpers: Option<rayon::ThreadPool>,
}

#[pymethods]
impl VecSim {
    /// `num_envs` envs of `config`; env `n` plays the episodes of base seed `seed + n`.
    #[new]
    fn new(config: &str, overrides: &Bound<'_, PyAny>, num_envs: usize, seed: u64) -> PyResult<Self> {
        if !(1..=65_536).contains(&num_envs) {
            return Err(PyValueError::new_err(format!("num_envs: expected 1..=65536, got {num_envs}")));
        }
        let file = crate::config::load(config, &overrides::extract(overrides)?).map_err(PyValueError::new_err)?;
        let mut slots = Vec::with_capacity(num_envs);
        for n in 0..num_envs as u64 {
            let env = Env::new(file.sim.clone(), 0).map_err(|e| PyValueError::new_err(e.to_string()))?;
            let r = env.robots().len();
            slots.push(Slot {
                fold: MetricsFold::new(&env),
                scratch: Scratch::default(),
                action: Action::zeros(r),
                outcome: StepOutcome::default(),
                conflicts: vec![false; r],
                base: seed.wrapping_add(n),
                episode: 0,
                last: None,
                env,
            });
        }
        let sizes = Sizes::new(&slots[0].env);
        Ok(Self { slots, sizes, helpers: helper_pool()? })
    }

    /// Restarts every env at its first episode (base seeds `seed + n` when
    /// `seed` is given). Returns `(obs, needs_decision, state)`, stacked.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let sizes = self.sizes;
        let mut buf = ObsBuf::new(sizes, self.slots.len());
        let (slots, helpers) = (&mut self.slots, self.helpers.as_ref());
        let work: Vec<_> = slots.iter_mut().zip(buf.chunks()).collect();
        py.detach(|| {
            for_each_here_and_on_pool(helpers, work, |n, (slot, chunk)| {
                if let Some(s) = seed {
                    slot.base = s.wrapping_add(n as u64);
                }
                slot.start(0).map_err(|e| format!("env {n}: {e}"))?;
                crate::obs::write(&slot.env, &sizes, &mut slot.scratch, chunk);
                Ok(())
            })
        })
        .map_err(PyRuntimeError::new_err)?;
        buf.into_py(py, &[self.slots.len(), sizes.robots])
    }

    /// Steps every env: `targets` `[envs, robots]` int64, `velocities`
    /// `[envs, robots, 2]` float64. An env whose episode ends is reset to its
    /// next episode; its last observation comes back in `final`.
    /// Returns `(obs, needs_decision, state, rewards, terminated, truncated,
    /// conflicts, final, ended)`; `final` = `(obs, needs_decision, state)` of
    /// the ended episodes (zeros elsewhere), `None` when none ended; `ended` a dict of `[envs]`
    /// arrays: `done`, `allocation_score`, `social_score`, `outcome`
    /// (0 success, 1 collision, 2 timeout, -1 running), `scenario_seed`, and
    /// `bystanders` `[envs, robots]`: robots whose episode a teammate's crash
    /// ended under `collision_sharing = "collider_bootstrap"` (their returns
    /// are cut, not ended: bootstrap them).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        targets: PyReadonlyArray2<'py, i64>,
        velocities: PyReadonlyArray3<'py, f64>,
    ) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        let (e, r) = (self.slots.len(), self.sizes.robots);
        let targets = crate::sim::flat(&targets, &[e, r], "targets")?;
        let velocities = crate::sim::flat(&velocities, &[e, r, 2], "velocities")?;
        let sizes = self.sizes;
        let mut buf = ObsBuf::new(sizes, e);
        let mut rewards = vec![0f32; e * r];
        let mut conflicts = vec![false; e * r];
        let mut bystanders = vec![false; e * r];
        let mut ended = vec![Ended::default(); e];
        let (slots, helpers) = (&mut self.slots, self.helpers.as_ref());
        // Check every env's action before stepping any, so an error leaves all envs as they were.
        for (n, slot) in slots.iter_mut().enumerate() {
            let (t, v) = (&targets[n * r..(n + 1) * r], &velocities[n * 2 * r..(n + 1) * 2 * r]);
            let c = &mut slot.conflicts;
            crate::act::fill(&slot.env, t, v, &mut slot.action, c).map_err(|msg| PyValueError::new_err(format!("env {n}: {msg}")))?;
        }
        let per_env = rewards.chunks_mut(r).zip(conflicts.chunks_mut(r)).zip(bystanders.chunks_mut(r).zip(ended.iter_mut()));
        let work: Vec<_> = slots.iter_mut().zip(buf.chunks()).zip(per_env).collect();
        py.detach(|| {
            for_each_here_and_on_pool(helpers, work, |n, ((slot, obs), ((rew, conf), (bys, end)))| {
                slot.env.step_into(&slot.action, &mut slot.outcome).map_err(|e| format!("env {n}: {e}"))?;
                slot.fold.observe(&slot.env, &slot.outcome);
                for (x, &y) in rew.iter_mut().zip(&slot.outcome.rewards) {
                    *x = y as f32;
                }
                conf.copy_from_slice(&slot.conflicts);
                bys.copy_from_slice(&slot.outcome.bystanders);
                end.terminated = slot.outcome.terminated;
                end.truncated = slot.outcome.truncated;
                end.outcome = -1;
                if slot.env.is_done() {
                    let m = slot.fold.finish(&slot.env, slot.env.seed());
                    *end = Ended {
                        done: true,
                        terminated: end.terminated,
                        truncated: end.truncated,
                        allocation_score: m.allocation_score,
                        social_score: m.social_score,
                        outcome: match m.outcome {
                            Outcome::Success => 0,
                            Outcome::Collision => 1,
                            Outcome::Timeout => 2,
                        },
                        seed: slot.env.seed(),
                    };
                    let mut last = ObsBuf::new(sizes, 1);
                    for chunk in last.chunks() {
                        crate::obs::write(&slot.env, &sizes, &mut slot.scratch, chunk);
                    }
                    slot.last = Some(last);
                    slot.start(slot.episode + 1).map_err(|e| format!("env {n}: {e}"))?;
                }
                crate::obs::write(&slot.env, &sizes, &mut slot.scratch, obs);
                Ok(())
            })
        })
        .map_err(PyRuntimeError::new_err)?;
        let lead = [e, r];
        let (obs, needs, state) = buf.into_py(py, &lead)?;
        // The ended episodes' last observations, stacked like `obs` (zeros elsewhere), only when some ended.
        let fin = if ended.iter().any(|x| x.done) {
            let mut fin = ObsBuf::new(sizes, e);
            for (slot, chunk) in self.slots.iter_mut().zip(fin.chunks()) {
                if let Some(last) = slot.last.take() {
                    last.copy_into(chunk);
                }
            }
            Some(fin.into_py(py, &lead)?)
        } else {
            None
        };
        let info = PyDict::new(py);
        info.set_item("done", PyArray1::from_vec(py, ended.iter().map(|x| x.done).collect()))?;
        info.set_item(
            "allocation_score",
            PyArray1::from_vec(py, ended.iter().map(|x| if x.done { x.allocation_score } else { f64::NAN }).collect()),
        )?;
        info.set_item(
            "social_score",
            PyArray1::from_vec(py, ended.iter().map(|x| if x.done { x.social_score } else { f64::NAN }).collect()),
        )?;
        info.set_item("outcome", PyArray1::from_vec(py, ended.iter().map(|x| x.outcome).collect()))?;
        info.set_item("scenario_seed", PyArray1::from_vec(py, ended.iter().map(|x| x.seed).collect()))?;
        info.set_item("bystanders", PyArray1::from_vec(py, bystanders).reshape(lead)?)?;
        let out = (
            obs,
            needs,
            state,
            PyArray1::from_vec(py, rewards).reshape(lead)?,
            PyArray1::from_vec(py, ended.iter().map(|x| x.terminated).collect()),
            PyArray1::from_vec(py, ended.iter().map(|x| x.truncated).collect()),
            PyArray1::from_vec(py, conflicts).reshape(lead)?,
            fin,
            info,
        );
        out.into_pyobject(py)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.slots.len()
    }
    /// Each env's current scenario seed.
    #[getter]
    fn scenario_seeds(&self) -> Vec<u64> {
        self.slots.iter().map(|s| s.env.seed()).collect()
    }
}
