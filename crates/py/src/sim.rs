//! One env for Python (`hsam.parallel_env` wraps it): reset, observe, step,
//! render, episode metrics.

use std::sync::atomic::{AtomicU64, Ordering};

use hsam_baselines::BaselineConfig;
use hsam_eval::{MetricsFold, Trajectory};
use hsam_sim::{Action, Env, StepOutcome};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple, PyType};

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
    /// `robot_0 … robot_{n-1}`, the PettingZoo agent names.
    agents: Vec<Py<PyString>>,
    /// The current observation (`parallel_env`'s path: one env's buffer, reused).
    buf: ObsBuf,
}

/// What `parallel_env.step` returns, and the global state:
/// `(observations, rewards, terminations, truncations, infos, state)`.
type AgentStep<'py> =
    (Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyAny>);

#[pymethods]
impl Sim {
    /// `config`: a shipped name or a TOML path; `overrides`: (dotted field,
    /// value) pairs; `record`: keep the episode's frames for `render`.
    #[new]
    fn new(py: Python<'_>, config: &str, overrides: &Bound<'_, PyAny>, record: bool) -> PyResult<Self> {
        let file = crate::config::load(config, &overrides::extract(overrides)?).map_err(PyValueError::new_err)?;
        let env = Env::new(file.sim, 0).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let n = env.robots().len();
        let sizes = Sizes::new(&env);
        Ok(Self {
            sizes,
            agents: (0..n).map(|i| PyString::new(py, &format!("robot_{i}")).unbind()).collect(),
            buf: ObsBuf::new(sizes, 1),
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

    /// `parallel_env.reset`'s `(observations, infos, state)`: each agent's
    /// observation dict and `{"needs_decision", "scenario_seed"}`.
    fn observe_agents<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyAny>)> {
        self.observe_into_buf();
        let (obs, infos) = (PyDict::new(py), PyDict::new(py));
        for (i, name) in self.agents.iter().enumerate() {
            let name = name.bind(py);
            obs.set_item(name, self.buf.robot_dict(py, i)?)?;
            let info = PyDict::new(py);
            info.set_item(intern!(py, "needs_decision"), self.buf.needs_decision()[i])?;
            info.set_item(intern!(py, "scenario_seed"), self.env.seed())?;
            infos.set_item(name, info)?;
        }
        Ok((obs, infos, PyArray1::from_slice(py, self.buf.state()).into_any()))
    }

    /// `parallel_env.step` on `actions` when every entry has the plain form
    /// (`{agent: {"target": int, "velocity": float array or list of 2}}`,
    /// every agent, targets in range); `None` otherwise, and
    /// `hsam.env.actions_to_arrays` checks them (naming any mistake) for
    /// [`Sim::step_agents_arrays`]. Both paths give the same values.
    fn step_agents<'py>(&mut self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<Option<AgentStep<'py>>> {
        match self.plain_actions(py, actions)? {
            Some((targets, velocities)) => self.step_then_observe(py, &targets, &velocities).map(Some),
            None => Ok(None),
        }
    }

    /// `parallel_env.step` on checked `targets` (`[robots]` int64) and
    /// `velocities` (`[robots, 2]` float64).
    fn step_agents_arrays<'py>(
        &mut self,
        py: Python<'py>,
        targets: PyReadonlyArray1<'py, i64>,
        velocities: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<AgentStep<'py>> {
        let n = self.sizes.robots;
        let targets = flat(&targets, &[n], "targets")?;
        let velocities = flat(&velocities, &[n, 2], "velocities")?;
        self.step_then_observe(py, &targets, &velocities)
    }

    /// The agent names, `robot_0 … robot_{n-1}`.
    #[getter]
    fn agents(&self, py: Python<'_>) -> Vec<Py<PyString>> {
        self.agents.iter().map(|a| a.clone_ref(py)).collect()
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

impl Sim {
    fn observe_into_buf(&mut self) {
        if let Some(chunk) = self.buf.chunks().pop() {
            crate::obs::write(&self.env, &self.sizes, &mut self.scratch, chunk);
        }
    }

    /// One step on `targets` / `velocities` (flat, robot-major), then the
    /// new observation, as [`AgentStep`].
    fn step_then_observe<'py>(&mut self, py: Python<'py>, targets: &[i64], velocities: &[f64]) -> PyResult<AgentStep<'py>> {
        if self.env.is_done() {
            return Err(PyValueError::new_err("step: the episode is over; call reset()"));
        }
        act::fill(&self.env, targets, velocities, &mut self.action, &mut self.conflicts).map_err(PyValueError::new_err)?;
        self.env.step_into(&self.action, &mut self.outcome).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.fold.observe(&self.env, &self.outcome);
        if let Some(t) = &mut self.traj {
            t.push(&self.env, Some(&self.outcome));
        }
        self.observe_into_buf();
        let (obs, rewards, terminations, truncations, infos) =
            (PyDict::new(py), PyDict::new(py), PyDict::new(py), PyDict::new(py), PyDict::new(py));
        let mut events = Vec::with_capacity(self.agents.len());
        for (i, name) in self.agents.iter().enumerate() {
            let name = name.bind(py);
            obs.set_item(name, self.buf.robot_dict(py, i)?)?;
            rewards.set_item(name, self.outcome.rewards[i])?;
            // A teammate's crash's bystander (collider_bootstrap) is cut, not ended.
            let bystander = self.outcome.bystanders[i];
            terminations.set_item(name, self.outcome.terminated && !bystander)?;
            truncations.set_item(name, self.outcome.truncated || bystander)?;
            let info = PyDict::new(py);
            info.set_item(intern!(py, "needs_decision"), self.buf.needs_decision()[i])?;
            info.set_item(intern!(py, "target_conflict"), self.conflicts[i])?;
            let list = PyList::empty(py);
            info.set_item(intern!(py, "events"), &list)?;
            events.push(list);
            infos.set_item(name, info)?;
        }
        for (robot, kind, other, distance) in act::events(&self.outcome.events) {
            let event = PyDict::new(py);
            event.set_item(intern!(py, "type"), kind)?;
            event.set_item(intern!(py, "index"), other)?;
            if kind == "discomfort" {
                event.set_item(intern!(py, "distance"), distance)?;
            }
            for (i, list) in events.iter().enumerate() {
                if robot == -1 || robot == i as i64 {
                    list.append(&event)?;
                }
            }
        }
        Ok((obs, rewards, terminations, truncations, infos, PyArray1::from_slice(py, self.buf.state()).into_any()))
    }

    /// `actions` as flat targets and velocities if every agent's entry has
    /// the plain form (see [`Sim::step_agents`]), else `None`.
    fn plain_actions(&self, py: Python<'_>, actions: &Bound<'_, PyAny>) -> PyResult<Option<(Vec<i64>, Vec<f64>)>> {
        let Ok(actions) = actions.cast_exact::<PyDict>() else { return Ok(None) };
        let n = self.agents.len();
        if actions.len() != n {
            return Ok(None);
        }
        let keep = self.sizes.layout.poi_capacity as i64;
        let (mut targets, mut velocities) = (Vec::with_capacity(n), Vec::with_capacity(2 * n));
        for name in &self.agents {
            let Some(a) = actions.get_item(name.bind(py)).ok().flatten() else { return Ok(None) };
            let Ok(a) = a.cast_exact::<PyDict>() else { return Ok(None) };
            if a.len() != 2 {
                return Ok(None);
            }
            let (Some(t), Some(v)) = (a.get_item(intern!(py, "target"))?, a.get_item(intern!(py, "velocity"))?) else { return Ok(None) };
            let (Some(t), Some([vx, vy])) = (plain_target(py, &t)?, plain_velocity(&v)) else { return Ok(None) };
            if !(0..=keep).contains(&t) {
                return Ok(None);
            }
            targets.push(t);
            velocities.extend([vx, vy]);
        }
        Ok(Some((targets, velocities)))
    }
}

/// A target given as a Python int or a numpy integer scalar (not a bool), in i64.
fn plain_target(py: Python<'_>, t: &Bound<'_, PyAny>) -> PyResult<Option<i64>> {
    static NP_INTEGER: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    if t.is_exact_instance_of::<PyInt>() || (!t.is_instance_of::<PyBool>() && t.is_instance(NP_INTEGER.import(py, "numpy", "integer")?)?) {
        return Ok(t.extract::<i64>().ok());
    }
    Ok(None)
}

/// A velocity given as a one-dimensional float64 or float32 array of two,
/// or a list or tuple of two Python floats.
fn plain_velocity(v: &Bound<'_, PyAny>) -> Option<[f64; 2]> {
    let from_list = || {
        if !(v.is_exact_instance_of::<PyList>() || v.is_exact_instance_of::<PyTuple>()) || v.len().ok()? != 2 {
            return None;
        }
        let float = |i: usize| v.get_item(i).ok()?.cast_exact::<PyFloat>().ok().map(|x| x.value());
        Some([float(0)?, float(1)?])
    };
    array_pair::<f64>(v).or_else(|| array_pair::<f32>(v)).or_else(from_list)
}

/// `v` as a one-dimensional `T` array of two, widened to f64.
fn array_pair<T: numpy::Element + Copy + Into<f64>>(v: &Bound<'_, PyAny>) -> Option<[f64; 2]> {
    let a = v.cast::<PyArray1<T>>().ok()?.try_readonly().ok()?;
    match *a.as_slice().ok()? {
        [x, y] => Some([x.into(), y.into()]),
        _ => None,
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
