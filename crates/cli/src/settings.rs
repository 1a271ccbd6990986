//! Configs as flat `section.key = value` maps, and where two of them differ:
//! one rule for the plot legend (`hsam plot`), the existing-run check of
//! `hsam bench learn` and the shipped-checkpoint check of `hsam reproduce`.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::Serialize;

/// `value` as `path.key = value` pairs, one per leaf (`null` reads "unset",
/// strings without quotes, arrays as JSON).
pub fn flat(path: &str, value: &impl Serialize) -> Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    flatten(path, &serde_json::to_value(value)?, &mut out);
    Ok(out)
}

fn flatten(path: &str, value: &serde_json::Value, out: &mut BTreeMap<String, String>) {
    match value {
        serde_json::Value::Object(fields) => {
            for (k, v) in fields {
                flatten(&format!("{path}.{k}"), v, out);
            }
        }
        serde_json::Value::String(s) => {
            out.insert(path.to_string(), s.clone());
        }
        serde_json::Value::Null => {
            out.insert(path.to_string(), "unset".to_string());
        }
        v => {
            out.insert(path.to_string(), v.to_string());
        }
    }
}

/// A run's settings as `section.key = value` pairs, in the experiment file's
/// names (`policy.axes`, `train.anneal_lr`, `sim.reward.…`), without the two
/// that do not change its curve: where it stops (`train.total_steps`) and
/// how many threads computed it (`train.threads`).
pub fn settings(
    sim: &hsam_sim::SimConfig,
    policy: &hsam_policy::PolicyConfig,
    train: &hsam_train::TrainConfig,
) -> Result<BTreeMap<String, String>> {
    let mut out = flat("sim", sim)?;
    out.append(&mut flat("policy", policy)?);
    out.append(&mut flat("train", train)?);
    out.remove("train.total_steps");
    out.remove("train.threads");
    Ok(out)
}

/// Every field where `have` and `want` differ, in field order, as
/// `field = have (what: want)`; a field one side lacks reads "absent".
pub fn differences(have: &BTreeMap<String, String>, want: &BTreeMap<String, String>, what: &str) -> Vec<String> {
    let fields: std::collections::BTreeSet<&String> = have.keys().chain(want.keys()).collect();
    fields
        .into_iter()
        .filter(|k| have.get(*k) != want.get(*k))
        .map(|k| {
            let side = |m: &BTreeMap<String, String>| m.get(k).map_or("absent", String::as_str).to_string();
            format!("{k} = {} ({what}: {})", side(have), side(want))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_name_every_field_with_both_values() {
        let a = serde_json::json!({"humans": {"count": 5, "radius": 0.3}, "name": "x", "goal": null});
        let b = serde_json::json!({"humans": {"count": 8, "radius": 0.3}, "name": "y", "extra": [1, 2], "goal": null});
        let (fa, fb) = (flat("sim", &a).unwrap(), flat("sim", &b).unwrap());
        assert_eq!(fa["sim.goal"], "unset");
        assert_eq!(fa["sim.name"], "x");
        assert_eq!(
            differences(&fa, &fb, "c.toml"),
            ["sim.extra = absent (c.toml: [1,2])", "sim.humans.count = 5 (c.toml: 8)", "sim.name = x (c.toml: y)"]
        );
        assert!(differences(&fa, &fa, "c.toml").is_empty());
    }
}
