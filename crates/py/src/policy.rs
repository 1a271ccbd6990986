//! The classical controllers as Python policies, and evaluation through the
//! eval crate's one step loop (`hsam.evaluate`).

use std::str::FromStr;

use hsam_baselines::{Classical, Method};
use hsam_eval::{EvalError, Split, Summary, scenario_seeds};
use hsam_sim::{Action, Controller, ControllerError, Env};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::obs::{ObsBuf, Scratch, Sizes};
use crate::sim::{Sim, flat};

fn method(name: &str) -> PyResult<Method> {
    Method::from_str(name).map_err(|e| PyValueError::new_err(format!("method: {e}")))
}

fn split(name: &str) -> PyResult<Split> {
    match name {
        "test" => Ok(Split::Test),
        "validation" => Ok(Split::Validation),
        "train" => Ok(Split::Train),
        other => Err(PyValueError::new_err(format!("split: expected \"test\", \"validation\" or \"train\", got {other:?}"))),
    }
}

/// A classical method driving a [`Sim`]: reset at each new episode of the
/// env it is called on (with the scenario seed, as `hsam eval` does).
#[pyclass(module = "hsam._core")]
pub struct Baseline {
    method: Method,
    ctrl: Option<Classical>,
    episode: Option<(u64, u64)>,
}

#[pymethods]
impl Baseline {
    #[new]
    fn new(name: &str) -> PyResult<Self> {
        Ok(Self { method: method(name)?, ctrl: None, episode: None })
    }

    /// `(targets [robots] int64, velocities [robots, 2] float64)` for `sim`'s
    /// current state (targets: a POI slot, or the slot count = keep).
    fn act<'py>(&mut self, py: Python<'py>, sim: &Sim) -> PyResult<(Bound<'py, PyArray1<i64>>, Bound<'py, PyAny>)> {
        if sim.env.is_done() {
            return Err(PyValueError::new_err("baseline: the episode is over; call reset()"));
        }
        let ctrl = match self.ctrl.as_mut() {
            Some(c) if self.episode == Some(sim.episode) => c,
            _ => {
                let mut c = self.method.build(&sim.baselines);
                c.reset(&sim.env, sim.env.seed()).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
                self.episode = Some(sim.episode);
                self.ctrl.insert(c)
            }
        };
        let n = sim.env.robots().len();
        let mut action = Action::zeros(n);
        ctrl.act(&sim.env, &mut action).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let keep = sim.env.config().capacities().2 as i64;
        let targets: Vec<i64> = action.targets.iter().map(|t| t.map_or(keep, |k| k as i64)).collect();
        let velocities: Vec<f64> = action.velocities.iter().flat_map(|v| [v.x, v.y]).collect();
        Ok((PyArray1::from_vec(py, targets), PyArray1::from_vec(py, velocities).reshape([n, 2])?.into_any()))
    }

    #[getter]
    fn name(&self) -> &'static str {
        self.method.name()
    }
    #[getter]
    fn label(&self) -> &'static str {
        self.method.label()
    }
}

/// Evaluates classical `method` on `episodes` scenarios of `split` under
/// base seed `seed`, in parallel with the GIL released, exactly as `hsam
/// eval` does. Returns `(summary JSON, episodes JSON)`.
#[pyfunction]
pub fn evaluate_method(
    py: Python<'_>,
    config: &str,
    overrides: &Bound<'_, PyAny>,
    method_name: &str,
    episodes: usize,
    seed: u64,
    split_name: &str,
) -> PyResult<(String, String)> {
    let m = method(method_name)?;
    let file = crate::config::load(config, &crate::overrides::extract(overrides)?).map_err(PyValueError::new_err)?;
    let seeds = scenario_seeds(split(split_name)?, seed, episodes);
    let eps = py
        .detach(|| hsam_eval::evaluate(&file.sim, || m.build(&file.baselines), &seeds, &|| {}))
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    report(m.name(), &file.sim.name, &eps)
}

fn report(label: &str, config: &str, eps: &[hsam_eval::EpisodeMetrics]) -> PyResult<(String, String)> {
    let summary = serde_json::to_string(&Summary::of(label, config, eps)).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let episodes = serde_json::to_string(eps).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok((summary, episodes))
}

/// A Python policy as a [`Controller`]: each step it calls `adapter(obs,
/// needs_decision, state)` (the arrays of [`Sim::observe`]) and reads back
/// `(targets, velocities)`, with the rules of `Sim::step`.
struct PyController {
    adapter: Py<PyAny>,
    sizes: Sizes,
    scratch: Scratch,
    conflicts: Vec<bool>,
    /// The Python exception that stopped the episode, re-raised as itself.
    error: Option<PyErr>,
}

impl Controller for PyController {
    fn reset(&mut self, _env: &Env, _seed: u64) -> Result<(), ControllerError> {
        Ok(())
    }

    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError> {
        let n = self.sizes.robots;
        let result = Python::attach(|py| -> PyResult<(Vec<i64>, Vec<f64>)> {
            let mut buf = ObsBuf::new(self.sizes, 1);
            for chunk in buf.chunks() {
                crate::obs::write(env, &self.sizes, &mut self.scratch, chunk);
            }
            let (obs, needs, state) = buf.into_py(py, &[n])?;
            let out = self.adapter.call1(py, (obs, needs, state))?;
            let (t, v): (PyReadonlyArray1<'_, i64>, PyReadonlyArray2<'_, f64>) = out.extract(py)?;
            Ok((flat(&t, &[n], "targets")?, flat(&v, &[n, 2], "velocities")?))
        });
        let (targets, velocities) = result.map_err(|e| {
            let msg = e.to_string();
            self.error = Some(e);
            msg
        })?;
        crate::act::fill(env, &targets, &velocities, action, &mut self.conflicts).map_err(|msg| {
            self.error = Some(PyValueError::new_err(msg.clone()));
            msg.into()
        })
    }
}

/// Evaluates a Python policy (through `adapter`, see [`PyController`]) on
/// the same scenarios as [`evaluate_method`], serially (it holds the GIL).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn evaluate_adapter(
    config: &str,
    overrides: &Bound<'_, PyAny>,
    adapter: Py<PyAny>,
    label: &str,
    episodes: usize,
    seed: u64,
    split_name: &str,
) -> PyResult<(String, String)> {
    let file = crate::config::load(config, &crate::overrides::extract(overrides)?).map_err(PyValueError::new_err)?;
    let seeds = scenario_seeds(split(split_name)?, seed, episodes);
    let env = Env::new(file.sim.clone(), 0).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let mut ctrl = PyController {
        adapter,
        sizes: Sizes::new(&env),
        scratch: Scratch::default(),
        conflicts: vec![false; env.robots().len()],
        error: None,
    };
    let mut eps = Vec::with_capacity(seeds.len());
    for &s in &seeds {
        let mut env = Env::new(file.sim.clone(), s).map_err(|e| PyValueError::new_err(e.to_string()))?;
        match hsam_eval::run_episode(&mut env, &mut ctrl, s, None) {
            Ok(m) => eps.push(m),
            Err(EvalError::Controller { .. }) if ctrl.error.is_some() => {
                return Err(ctrl.error.take().unwrap_or_else(|| PyRuntimeError::new_err("policy failed")));
            }
            Err(e) => return Err(PyRuntimeError::new_err(e.to_string())),
        }
    }
    report(label, &file.sim.name, &eps)
}

/// The scenario seeds `hsam eval` plays: `episodes` of `split` under base `seed`.
#[pyfunction]
pub fn scenario_seeds_of(split_name: &str, seed: u64, episodes: usize) -> PyResult<Vec<u64>> {
    Ok(scenario_seeds(split(split_name)?, seed, episodes))
}
