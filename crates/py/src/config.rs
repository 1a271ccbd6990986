//! Experiment files as the Python package reads them: a shipped config by
//! name or a TOML file by path, with keyword overrides by dotted field.

use std::path::Path;

use hsam_baselines::BaselineConfig;
use hsam_sim::{Env, SimConfig};
use serde::Deserialize;

/// The tables of an experiment file this package uses: `[sim]` and
/// `[baselines]`. The learned policy's `[policy]` and `[train]` tables are
/// accepted, so that every `hsam` file loads, and not read (no ML here).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvFile {
    pub sim: SimConfig,
    #[serde(default)]
    pub baselines: BaselineConfig,
    #[serde(default, rename = "policy")]
    _policy: Option<toml::Table>,
    #[serde(default, rename = "train")]
    _train: Option<toml::Table>,
}

/// Names of the shipped configs (`configs/<name>.toml`).
pub fn shipped_names() -> Vec<&'static str> {
    hsam_eval::SHIPPED_CONFIGS.iter().map(|(path, _)| stem(path)).collect()
}

fn stem(path: &str) -> &str {
    path.trim_start_matches("configs/").trim_end_matches(".toml")
}

/// Loads `spec` (a shipped name such as `"3r5h10p"`, or a path to a TOML
/// file), applies `overrides` (dotted field under `sim.` or `baselines.`,
/// value), parses and validates. Every error names the file and the field.
pub fn load(spec: &str, overrides: &[(String, toml::Value)]) -> Result<EnvFile, String> {
    let (origin, text) = match hsam_eval::SHIPPED_CONFIGS.iter().find(|(path, _)| stem(path) == spec) {
        Some((path, text)) => ((*path).to_string(), (*text).to_string()),
        None => {
            let path = Path::new(spec);
            if !path.is_file() {
                return Err(format!("config: {spec:?} is neither a shipped config ({}) nor a TOML file", shipped_names().join(", ")));
            }
            let text = std::fs::read_to_string(path).map_err(|e| format!("config: cannot read {spec}: {e}"))?;
            (spec.to_string(), text)
        }
    };
    let text = if overrides.is_empty() {
        text
    } else {
        let mut table: toml::Table = toml::from_str(&text).map_err(|e| format!("{origin}: {}", e.to_string().trim_end()))?;
        for (key, value) in overrides {
            set_dotted(&mut table, key, value.clone())?;
        }
        toml::to_string(&table).map_err(|e| format!("{origin}: cannot apply the overrides: {e}"))?
    };
    let shown = if overrides.is_empty() {
        origin
    } else {
        let keys: Vec<&str> = overrides.iter().map(|(k, _)| k.as_str()).collect();
        format!("{origin} with overrides {}", keys.join(", "))
    };
    let file: EnvFile = toml::from_str(&text).map_err(|e| format!("{shown}: {}", e.to_string().trim_end()))?;
    file.sim.validate().map_err(|e| format!("{shown}: sim.{e}"))?;
    Env::new(file.sim.clone(), 0).map_err(|e| format!("{shown}: {e}"))?;
    Ok(file)
}

/// Sets `key` (e.g. `sim.humans.count`) in `table`, creating missing tables.
fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || !matches!(parts[0], "sim" | "baselines") || parts.iter().any(|p| p.is_empty()) {
        return Err(format!("override {key:?}: expected a dotted field under sim. or baselines. (e.g. \"sim.humans.count\")"));
    }
    let (last, path) = parts.split_last().ok_or_else(|| format!("override {key:?}: empty key"))?;
    let mut t = table;
    for (depth, part) in path.iter().enumerate() {
        let entry = t.entry((*part).to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| format!("override {key:?}: {} is a value, not a table", parts[..=depth].join(".")))?;
    }
    t.insert((*last).to_string(), value);
    Ok(())
}
