//! One env for Python (`hsam.parallel_env` wraps it): reset, observe, step,
//! render, episode metrics.

use std::sync::atomic::{AtomicU64, Ordering};

use hsam_baselines::BaselineConfig;
use hsam_eval::{MetricsFold, Trajectory};
use hsam_sim::{Action, Env, StepOutcome};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::act::{self, PyEvent};
use crate::obs::{ObsBuf, Scratch, Sizes};
use crate::overrides;

/// Distinguishes envs, so a baseline controller knows when to reset.
static NEXT_ID: AtomicU64 = AtomicU64::new(0);

#[pyclass(module = "hsam._core")]
pub struct Sim {
    pub(crate) env: Env,
    pub(crate) baselines: BaselineConfig,
    sizes: Sizes,
    scratch: Scratch,
    action: Action,
    outcome: StepOutcome,
    conflicts: Vec<bool>,
    fold: MetricsFold,
    traj: Option<Trajectory>,
    /// (env id, episode number): changes at every reset.
    pub(crate) episode: (u64, u64),
}

#[pymethods]
impl Sim {
    /// `config`: a shipped name or a TOML path; `overrides`: (dotted field,
    /// value) pairs; `record`: keep the episode's frames for `render`.
    #[new]
    fn new(config: &str, overrides: &Bound<'_, PyAny>, record: bool) -> PyResult<Self> {
        let file = crate::config::load(config, &overrides::extract(overrides)?).map_err(PyValueError::new_err)?;
        let env = Env::new(file.sim, 0).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let n = env.robots().len();
        Ok(Self {
            sizes: Sizes::new(&env),
            scratch: Scratch::default(),
            action: Action::zeros(n),
            outcome: StepOutcome::default(),
            conflicts: vec![false; n],
            fold: MetricsFold::new(&env),
            traj: record.then(|| Trajectory::new(&env)),
            episode: (NEXT_ID.fetch_add(1, Ordering::Relaxed), 0),
            baselines: file.baselines,
            env,
        })
    }

    /// Starts the episode of scenario seed `seed`.
    fn reset(&mut self, seed: u64) -> PyResult<()> {
        self.env.reset(seed).map_err(|e| PyValueError::new_err(e.to_string()))?;
        self.fold = MetricsFold::new(&self.env);
        if let Some(t) = &mut self.traj {
            *t = Trajectory::new(&self.env);
            t.push(&self.env, None);
        }
        self.episode.1 += 1;
        Ok(())
    }

    /// `(obs, needs_decision, state)`: a dict of arrays `[robots, ...]`,
    /// `[robots]` bools and the global state `[state_len]`.
    fn observe<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let mut buf = ObsBuf::new(self.sizes, 1);
        for chunk in buf.chunks() {
            crate::obs::write(&self.env, &self.sizes, &mut self.scratch, chunk);
        }
        buf.into_py(py, &[self.sizes.robots])
    }

    /// Steps with `targets` (`[robots]` int64) and `velocities`
    /// (`[robots, 2]` float64). Returns `(rewards, terminated, truncated,
    /// events, conflicts)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        targets: PyReadonlyArray1<'py, i64>,
        velocities: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, bool, bool, Vec<PyEvent>, Bound<'py, PyArray1<bool>>)> {
        if self.env.is_done() {
            return Err(PyValueError::new_err("step: the episode is over; call reset()"));
        }
        let n = self.sizes.robots;
        let targets = flat(&targets, &[n], "targets")?;
        let velocities = flat(&velocities, &[n, 2], "velocities")?;
        act::fill(&self.env, &targets, &velocities, &mut self.action, &mut self.conflicts).map_err(PyValueError::new_err)?;
        self.env.step_into(&self.action, &mut self.outcome).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.fold.observe(&self.env, &self.outcome);
        if let Some(t) = &mut self.traj {
            t.push(&self.env, Some(&self.outcome));
        }
        Ok((
            PyArray1::from_slice(py, &self.outcome.rewards),
            self.outcome.terminated,
            self.outcome.truncated,
            act::events(&self.outcome.events),
            PyArray1::from_slice(py, &self.conflicts),
        ))
    }

    /// The current frame as an `[size, size, 3]` uint8 image.
    fn render<'py>(&self, py: Python<'py>, size: u32) -> PyResult<Bound<'py, PyAny>> {
        let traj = self.traj.as_ref().ok_or_else(|| PyValueError::new_err("render: the env was made without render_mode=\"rgb_array\""))?;
        if traj.frames.is_empty() {
            return Err(PyValueError::new_err("render: call reset() first"));
        }
        let rgb = hsam_render::frame_rgb(traj, traj.frames.len() - 1, size).map_err(|e| PyValueError::new_err(format!("render: {e}")))?;
        let s = size as usize;
        Ok(PyArray1::from_vec(py, rgb).reshape([s, s, 3])?.into_any())
    }

    /// The finished episode's metrics (`hsam_eval::EpisodeMetrics`) as JSON.
    fn episode_metrics_json(&self) -> PyResult<String> {
        if !self.env.is_done() {
            return Err(PyValueError::new_err("episode_metrics: the episode is still running"));
        }
        serde_json::to_string(&self.fold.finish(&self.env, self.env.seed())).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The simulator config (`[sim]`) as JSON.
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(self.env.config()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    #[getter]
    fn num_robots(&self) -> usize {
        self.sizes.robots
    }
    /// `(history, robot_capacity, robot_features, human_capacity,
    /// human_features, poi_capacity, poi_features, state_len)`.
    #[getter]
    fn shapes(&self) -> (usize, usize, usize, usize, usize, usize, usize, usize) {
        let l = self.sizes.layout;
        (
            l.history,
            l.robot_capacity,
            l.robot_features(),
            l.human_capacity,
            hsam_sim::obs::HUMAN_FEATURES,
            l.poi_capacity,
            hsam_sim::obs::POI_FEATURES,
            l.state_len(),
        )
    }
    #[getter]
    fn v_pref(&self) -> f64 {
        self.env.config().robots.v_pref
    }
    #[getter]
    fn name(&self) -> String {
        self.env.config().name.clone()
    }
    #[getter]
    fn scenario_seed(&self) -> u64 {
        self.env.seed()
    }
    #[getter]
    fn time(&self) -> f64 {
        self.env.time()
    }
    #[getter]
    fn done(&self) -> bool {
        self.env.is_done()
    }
    /// Each robot's current target (POI slot) or None.
    #[getter]
    fn targets(&self) -> Vec<Option<usize>> {
        self.env.robots().iter().map(|r| r.target).collect()
    }
}

/// A contiguous copy of an array of the expected shape (`name` in the error).
pub(crate) fn flat<T: numpy::Element + Copy, D: numpy::ndarray::Dimension>(
    a: &PyReadonlyArray<'_, T, D>,
    shape: &[usize],
    name: &str,
) -> PyResult<Vec<T>> {
    if a.shape() != shape {
        return Err(PyValueError::new_err(format!("{name}: expected shape {shape:?}, got {:?}", a.shape())));
    }
    Ok(a.as_array().iter().copied().collect())
}
