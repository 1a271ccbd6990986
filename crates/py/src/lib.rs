//! `hsam._core`: the Rust side of the Python package `hsam` (python/hsam
//! holds the PettingZoo and vector env classes around it). Wraps sim,
//! baselines, eval and render only: no libtorch.
//!
//! Bad input becomes `ValueError` / `TypeError` naming the argument or the
//! field; nothing here panics on input (every index is checked first).

mod act;
mod config;
mod obs;
mod overrides;
mod policy;
mod sim;
mod vec;

use pyo3::prelude::*;

/// The scenario seed of episode `episode` of an env with base seed `base`.
#[pyfunction]
fn episode_seed(base: u64, episode: u64) -> u64 {
    vec::episode_seed(base, episode)
}

/// Names of the shipped configs.
#[pyfunction]
fn shipped_configs() -> Vec<&'static str> {
    config::shipped_names()
}

/// The classical method names.
#[pyfunction]
fn baseline_names() -> Vec<&'static str> {
    hsam_baselines::Method::ALL.iter().map(|m| m.name()).collect()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<sim::Sim>()?;
    m.add_class::<vec::VecSim>()?;
    m.add_class::<policy::Baseline>()?;
    m.add_function(wrap_pyfunction!(policy::evaluate_method, m)?)?;
    m.add_function(wrap_pyfunction!(policy::evaluate_adapter, m)?)?;
    m.add_function(wrap_pyfunction!(policy::scenario_seeds_of, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(shipped_configs, m)?)?;
    m.add_function(wrap_pyfunction!(baseline_names, m)?)?;
    Ok(())
}
