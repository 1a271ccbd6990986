//! `hsam reproduce`: the paper's Table I on its three configs — the
//! classical rows played here, the learned rows from the checkpoints shipped
//! under `checkpoints/<config>/<method>/`, our allocators beside them — next
//! to the paper's values, with the training budget of every learned row;
//! report files and a bar figure.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::Args;
use hsam_baselines::Method;
use hsam_eval::report::Score;
use hsam_eval::{Split, Summary, paper, report, scenario_seeds};
use hsam_policy::LearnedMethod;
use hsam_render::bars::{Bar, Panel};
use hsam_train::LoadedPolicy;

use crate::eval_cmd::{Player, Rows, Scenarios, pool, progress_bar, row_label, thousands};
use crate::files::{self, Experiment, peak_rss_mib, write_atomic};
use crate::settings::{differences, flat, settings};

#[derive(Args)]
pub struct ReproduceArgs {
    #[command(flatten)]
    scenarios: Scenarios,
    /// The shipped policies: DIR/<config>/<method>/ (e.g. checkpoints/3r5h10p/hyper-samarl).
    #[arg(long, value_name = "DIR", default_value = "checkpoints")]
    checkpoints: PathBuf,
    /// Where report.md, results.csv, results.json, episodes.csv, table1.png and table1.svg go.
    #[arg(long, value_name = "DIR", default_value = "results/table1")]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// The rows of the table, in order: the paper's five, then our allocators.
const ROWS: [&str; 8] =
    ["rta-astar", "rta-orca", "rta-samarl", "mlp-samarl", "hyper-samarl", "greedy-astar", "greedy-orca", "hungarian-orca"];

/// The paper's training budget (environment steps per run).
const PAPER_STEPS: f64 = 1e7;

/// A learned row's checkpoint on one config, when one is shipped.
struct Shipped {
    method: LearnedMethod,
    config: String,
    dir: PathBuf,
    policy: Option<LoadedPolicy>,
    /// Its policy and training settings where they differ from the config's.
    recipe: Vec<String>,
}

/// Loads `dir` as the `method` policy for `exp`: the checkpoint must hold
/// that method, trained on exactly `exp`'s scenarios (so that every row of a
/// column plays the same scenarios under the same rules).
fn load_shipped(dir: &Path, method: LearnedMethod, exp: &Experiment, origin: &str) -> Result<LoadedPolicy> {
    let p = files::load_policy(dir)?;
    if p.meta.state.method != method {
        bail!(
            "{}: holds a {} policy, expected {} (the directory names the method)",
            dir.display(),
            p.meta.state.method.name(),
            method.name()
        );
    }
    if p.meta.sim != exp.sim {
        let fields = differences(&flat("sim", &p.meta.sim)?, &flat("sim", &exp.sim)?, origin);
        bail!(
            "{}: trained on a scenario that differs from {origin}: {}; ship a policy trained on {origin}, \
             or evaluate this one on its own config with `hsam eval --checkpoint {}`",
            dir.display(),
            fields.join(", "),
            dir.display()
        );
    }
    Ok(p)
}

/// How a shipped policy was trained, in one line.
fn budget(p: &LoadedPolicy) -> String {
    let s = &p.meta.state;
    let init = match &s.imitation {
        Some(im) => format!("after behaviour cloning of {} ({} demonstration episodes)", im.demonstrator, im.episodes),
        None => "from scratch".to_string(),
    };
    format!(
        "{} env steps of MAPPO ({:.1} % of the paper's {}M) {init}, seed {}",
        thousands(s.env_steps),
        100.0 * s.env_steps as f64 / PAPER_STEPS,
        PAPER_STEPS / 1e6,
        s.seed
    )
}

/// Table I, ours beside the paper's: `ours (paper)` per cell.
fn table(summaries: &[Summary], shipped: &[Shipped], configs: &[&str]) -> String {
    let label = |key: &str| {
        let ours_only = paper::TABLE_I.iter().all(|r| r.method != key);
        format!("{}{}", row_label(key), if ours_only { " (ours, not in the paper)" } else { "" })
    };
    let cell = |key: &str, c: &str, score: Score| {
        let ours = summaries.iter().find(|s| s.method == key && s.config == c).map(|s| report::cell(&score.stat(s), 1));
        let missing = shipped.iter().any(|s| s.method.name() == key && s.config == c && s.policy.is_none());
        let ours = ours.unwrap_or_else(|| if missing { "no checkpoint".to_string() } else { "–".to_string() });
        match paper::value(key, c, score) {
            Some(v) => format!("{ours} ({v:.0})"),
            None => ours,
        }
    };
    let title = "Table I: average allocation score (AS) and social score (SS), ours (the paper's)";
    format!(
        "{}\nOurs: mean ± 95 % CI over the test scenarios ({}); the paper's values (in parentheses) are integers without CIs.\n",
        report::grid(title, &ROWS, configs, &label, &cell),
        report::episode_counts(summaries)
    )
}

/// Where each learned row came from.
fn provenance(shipped: &[Shipped]) -> String {
    let mut out = String::from(
        "\n## Learned rows: the checkpoints and their training\n\n| Row | config | checkpoint | training |\n|---|---|---|---|\n",
    );
    for s in shipped {
        let (dir, how) = match &s.policy {
            Some(p) => {
                let recipe = if s.recipe.is_empty() {
                    "the config's settings".to_string()
                } else {
                    format!("settings other than the config's: {}", s.recipe.join(", "))
                };
                (format!("`{}`", s.dir.display()), format!("{}; {recipe}", budget(p)))
            }
            None => ("none shipped".to_string(), "–".to_string()),
        };
        let _ = writeln!(out, "| {} | {} | {dir} | {how} |", s.method.label(), s.config);
    }
    out
}

/// The figure: AS and SS panels, one bar group per config.
fn panels(summaries: &[Summary], configs: &[&str]) -> Vec<Panel> {
    Score::ALL
        .iter()
        .map(|&score| Panel {
            title: score.title().to_string(),
            bars: configs
                .iter()
                .flat_map(|c| {
                    ROWS.iter().map(move |key| {
                        let ours = summaries.iter().find(|s| s.method == *key && s.config == *c).map(|s| {
                            let stat = score.stat(s);
                            (stat.mean, stat.ci95)
                        });
                        Bar { method: row_label(key), config: c.to_string(), ours, paper: paper::value(key, c, score) }
                    })
                })
                .collect(),
        })
        .collect()
}

pub fn reproduce(a: ReproduceArgs) -> Result<()> {
    let exps: Vec<Experiment> = files::SHIPPED.iter().map(|(name, text)| Experiment::parse(text, name)).collect::<Result<_>>()?;
    let mut shipped = Vec::new();
    for (exp, (origin, _)) in exps.iter().zip(files::SHIPPED) {
        for method in LearnedMethod::ALL {
            let dir = a.checkpoints.join(&exp.sim.name).join(method.name());
            let policy = if dir.exists() { Some(load_shipped(&dir, method, exp, origin)?) } else { None };
            let recipe = match &policy {
                Some(p) => differences(
                    &settings(&p.meta.sim, &p.meta.policy, &p.meta.train)?,
                    &settings(&exp.sim, &exp.policy, &exp.train)?,
                    origin,
                ),
                None => Vec::new(),
            };
            shipped.push(Shipped { method, config: exp.sim.name.clone(), dir, policy, recipe });
        }
    }
    let missing = shipped.iter().filter(|s| s.policy.is_none()).count();
    if missing > 0 {
        eprintln!(
            "{missing} of {} learned rows have no checkpoint under {} (listed in the report)",
            shipped.len(),
            a.checkpoints.display()
        );
    }
    let pool = pool(a.scenarios.threads)?;
    let seeds = scenario_seeds(Split::Test, a.scenarios.seed, a.scenarios.episodes);
    let learned_rows = shipped.iter().filter(|s| s.policy.is_some()).count();
    let total = (exps.len() * Method::ALL.len() + learned_rows) * a.scenarios.episodes;
    let bar = progress_bar(total as u64, a.quiet)?;
    let mut rows = Rows::default();
    for exp in &exps {
        for m in Method::ALL {
            rows.play(m.name(), exp, Player::Classical(m), &seeds, &pool, &bar)?;
        }
        for s in shipped.iter().filter(|s| s.config == exp.sim.name) {
            if let Some(p) = &s.policy {
                rows.play(s.method.name(), exp, Player::Learned(p), &seeds, &pool, &bar)?;
            }
        }
    }
    bar.finish_and_clear();
    let configs: Vec<&str> = exps.iter().map(|e| e.sim.name.as_str()).collect();
    let order = |s: &Summary| ROWS.iter().position(|k| *k == s.method).unwrap_or(ROWS.len());
    rows.summaries.sort_by_key(|s| (order(s), configs.iter().position(|c| *c == s.config)));
    let head = format!("{}{}", table(&rows.summaries, &shipped, &configs), provenance(&shipped));
    println!("{head}");
    let md = format!("{head}{}", report::details(&rows.summaries, &row_label));
    let mut names = rows.write(&a.out, "hsam reproduce", &md)?;
    let panels = panels(&rows.summaries, &configs);
    let size = (1400, 560);
    write_atomic(&a.out.join("table1.png"), &hsam_render::bars::png(&panels, size)?)?;
    write_atomic(&a.out.join("table1.svg"), hsam_render::bars::svg(&panels, size)?.as_bytes())?;
    names.extend(["table1.png", "table1.svg"]);
    eprintln!("wrote {}/{{{}}}", a.out.display(), names.join(", "));
    eprint!("{}", rows.where_the_time_went(&pool));
    if let Some(mib) = peak_rss_mib() {
        eprintln!("peak memory: {mib:.1} MiB");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thousands_separates_groups_of_three() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(1_003_520), "1,003,520");
    }

    #[test]
    fn every_paper_row_is_a_row() {
        for r in &paper::TABLE_I {
            assert!(ROWS.contains(&r.method), "{}", r.method);
        }
        for m in Method::ALL {
            assert!(ROWS.contains(&m.name()), "{}", m.name());
        }
        for m in LearnedMethod::ALL {
            assert!(ROWS.contains(&m.name()), "{}", m.name());
        }
    }
}
