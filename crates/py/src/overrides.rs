//! Keyword overrides from Python: `(dotted field, value)` pairs into TOML values.

use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt, PyList, PyString, PyTuple};

/// `overrides`: a sequence of `(str, value)`; values bool, int, float, str or lists of them.
pub fn extract(overrides: &Bound<'_, PyAny>) -> PyResult<Vec<(String, toml::Value)>> {
    let mut out = Vec::new();
    for item in overrides.try_iter()? {
        let (key, value): (String, Bound<'_, PyAny>) = item?.extract()?;
        let v = value_of(&value).map_err(|what| PyTypeError::new_err(format!("override {key:?}: {what}")))?;
        out.push((key, v));
    }
    Ok(out)
}

fn value_of(v: &Bound<'_, PyAny>) -> Result<toml::Value, String> {
    // bool before int: Python's bool is an int.
    if v.is_instance_of::<PyBool>() {
        return v.extract::<bool>().map(toml::Value::Boolean).map_err(|e| e.to_string());
    }
    if v.is_instance_of::<PyInt>() {
        return v.extract::<i64>().map(toml::Value::Integer).map_err(|_| "integer out of range".to_string());
    }
    if v.is_instance_of::<PyFloat>() {
        let x: f64 = v.extract().map_err(|e: PyErr| e.to_string())?;
        return Ok(toml::Value::Float(x));
    }
    if v.is_instance_of::<PyString>() {
        return v.extract::<String>().map(toml::Value::String).map_err(|e| e.to_string());
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v.try_iter().map_err(|e| e.to_string())?;
        return items
            .map(|x| x.map_err(|e| e.to_string()).and_then(|x| value_of(&x)))
            .collect::<Result<Vec<_>, _>>()
            .map(toml::Value::Array);
    }
    let ty = v.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_string());
    Err(format!("expected bool, int, float, str or a list of them, got {ty}"))
}
