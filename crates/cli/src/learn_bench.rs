//! `hsam bench learn`: the learning benchmark. Trains `--seeds` runs of a
//! method (side by side, one libtorch thread each, as `hsam train`
//! subprocesses; a run already in OUT resumes, a finished one is kept),
//! evaluates every final checkpoint (or each run's last `--checkpoints K`)
//! and the classical baselines on the same test scenarios, and writes
//! per-seed and pooled results.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::Args;
use hsam_baselines::Method;
use hsam_eval::{Split, Stat, Summary, scenario_seeds};
use hsam_policy::LearnedMethod;
use hsam_train::CheckpointMeta;
use serde::Serialize;

use crate::files::{Experiment, load_policy, read_checkpoint_meta, write_atomic};
use crate::settings::{differences, settings};
use crate::train_cmd::{Init, LogRow, parse_init, read_log};

#[derive(Args)]
pub struct LearnBenchArgs {
    /// Experiment file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// hyper-samarl, mlp-samarl or rta-samarl.
    #[arg(long, value_parser = |s: &str| s.parse::<LearnedMethod>())]
    method: LearnedMethod,
    /// Environment steps per run.
    #[arg(long, default_value_t = 1_000_000)]
    steps: u64,
    /// Runs with seeds 0..N.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// `scratch` (the paper's recipe) or `imitate:METHOD`.
    #[arg(long, value_parser = parse_init, default_value = "scratch")]
    init: Init,
    /// Demonstration episodes for --init imitate:METHOD.
    #[arg(long)]
    demos: Option<usize>,
    /// Test episodes per checkpoint and baseline.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    /// Base seed of the test scenarios.
    #[arg(long, default_value_t = 0)]
    eval_seed: u64,
    /// Classical methods evaluated on the same scenarios (repeatable).
    #[arg(long = "baseline", default_values_t = [Method::GreedyOrca, Method::RtaOrca])]
    baselines: Vec<Method>,
    /// Checkpoints evaluated per seed: its last K (the final one and the
    /// K − 1 snapshots before it, one per `[train] checkpoint_every`
    /// iterations; the runs are trained with `--snapshots`). A seed's row
    /// and the pooled row pool their episodes: a policy's collision rate
    /// moves by ±0.03–0.05 from one checkpoint to the next
    /// (results/proximity/README.md), so one final checkpoint per seed is
    /// one draw of it.
    #[arg(long, default_value_t = 1)]
    checkpoints: usize,
    /// Training runs at once.
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// Run directories seed-<s>/ and learn.{json,md} go here.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// One training run's end state.
#[derive(Clone, Debug, Serialize)]
pub struct RunRow {
    pub seed: u64,
    pub env_steps: u64,
    /// Seconds in training iterations (rollout + update), from the log.
    pub train_seconds: f64,
    /// Mean over the last 5 logged iterations.
    pub local_explained_variance: f64,
    pub macro_explained_variance: f64,
    /// The seed's evaluated checkpoints, their episodes pooled in `result`.
    pub checkpoints: Vec<CheckpointRow>,
    pub result: Summary,
}

/// One evaluated checkpoint of a run.
#[derive(Clone, Debug, Serialize)]
pub struct CheckpointRow {
    pub env_steps: u64,
    pub result: Summary,
}

#[derive(Debug, Serialize)]
pub struct LearnReport {
    pub config: String,
    pub method: String,
    pub init: String,
    pub steps: u64,
    /// Checkpoints per seed (`--checkpoints`).
    pub checkpoints_per_seed: usize,
    pub test_episodes: usize,
    pub eval_seed: u64,
    pub runs: Vec<RunRow>,
    pub pooled: Summary,
    pub baselines: Vec<Summary>,
}

/// A run already in OUT must be the one this benchmark would train: the same
/// method, seed, warm start and settings (except where it stops and its
/// threads); otherwise its results would be reported under the wrong name.
fn check_run_matches(a: &LearnBenchArgs, exp: &Experiment, seed: u64, dir: &Path, meta: &CheckpointMeta) -> Result<()> {
    let meta = meta.upgraded().map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let init = match &meta.state.imitation {
        Some(r) => format!("imitate:{}", r.demonstrator),
        None => "scratch".to_string(),
    };
    for (what, run, asked) in [
        ("method", meta.state.method.name().to_string(), a.method.name().to_string()),
        ("seed", meta.state.seed.to_string(), seed.to_string()),
        ("init", init, a.init.to_string()),
    ] {
        if run != asked {
            bail!(
                "{}: a run with {what} {run}, not the {asked} that this benchmark trains; move it away or choose another --out",
                dir.display()
            );
        }
    }
    let mut train = exp.train.clone();
    if let Some(n) = a.demos {
        train.imitation.episodes = n;
    }
    let want = settings(&exp.sim, &exp.policy, &train)?;
    let have = settings(&meta.sim, &meta.policy, &meta.train)?;
    let differing = differences(&have, &want, &format!("--config {}", a.config.display()));
    if !differing.is_empty() {
        bail!(
            "{}: a run trained with other settings than --config's: {}; move it away or choose another --out",
            dir.display(),
            differing.join(", ")
        );
    }
    Ok(())
}

fn train_run(a: &LearnBenchArgs, exp: &Experiment, seed: u64, dir: &Path) -> Result<()> {
    if let Ok(meta) = read_checkpoint_meta(dir) {
        check_run_matches(a, exp, seed, dir, &meta)?;
        if meta.state.env_steps >= a.steps {
            eprintln!("seed {seed}: {} already trained to {} env steps", dir.display(), meta.state.env_steps);
            return Ok(());
        }
    }
    let exe = std::env::current_exe().context("cannot find the hsam executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("train").args(["--steps", &a.steps.to_string(), "--threads", "1", "--quiet"]);
    if a.checkpoints > 1 {
        cmd.arg("--snapshots");
    }
    if dir.join("checkpoint.json").exists() {
        cmd.arg("--resume").arg(dir);
    } else {
        cmd.arg("--config").arg(&a.config).args(["--method", a.method.name(), "--seed", &seed.to_string(), "--init", &a.init.to_string()]);
        if let Some(n) = a.demos {
            cmd.args(["--demos", &n.to_string()]);
        }
        cmd.arg("--out").arg(dir);
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let log = std::fs::File::create(dir.join("train.out")).with_context(|| format!("cannot write {}", dir.join("train.out").display()))?;
    let status = cmd.stderr(log).status().context("cannot start hsam train")?;
    if !status.success() {
        bail!("seed {seed}: hsam train failed ({status}); see {}", dir.join("train.out").display());
    }
    Ok(())
}

/// The checkpoint directories to evaluate for a run: the run itself, or its
/// last `k` snapshots (`hsam train --snapshots`) up to the one that reached
/// `steps` (its final checkpoint when the run was trained for `steps`; a
/// run trained further before keeps its later snapshots out).
fn checkpoint_dirs(run: &Path, k: usize, steps: u64) -> Result<Vec<PathBuf>> {
    if k == 1 {
        return Ok(vec![run.to_path_buf()]);
    }
    let snapshots = run.join("snapshots");
    let mut found: Vec<(u64, PathBuf)> = Vec::new();
    match std::fs::read_dir(&snapshots) {
        // No snapshots: the count check below says so.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => bail!("cannot read {}: {e}", snapshots.display()),
        Ok(entries) => {
            for entry in entries {
                let path = entry.with_context(|| format!("cannot read {}", snapshots.display()))?.path();
                found.push((read_checkpoint_meta(&path)?.state.env_steps, path));
            }
        }
    }
    found.sort();
    if let Some(end) = found.iter().position(|(s, _)| *s >= steps) {
        found.truncate(end + 1);
    }
    if found.len() < k {
        bail!(
            "--checkpoints {k}: {} has {} snapshots up to {steps} env steps, {k} needed; a run trained without --snapshots has none (train it again into an empty directory)",
            snapshots.display(),
            found.len()
        );
    }
    Ok(found.split_off(found.len() - k).into_iter().map(|(_, p)| p).collect())
}

fn tail_mean(rows: &[LogRow], pick: impl Fn(&LogRow) -> Option<f64>) -> f64 {
    let v: Vec<f64> = rows.iter().rev().take(5).filter_map(pick).filter(|x| x.is_finite()).collect();
    if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
}

fn cell(s: &Stat, digits: usize) -> String {
    format!("{:.d$} ± {:.d$}", s.mean, s.ci95, d = digits)
}

fn markdown(r: &LearnReport) -> String {
    let per_seed = if r.checkpoints_per_seed > 1 {
        format!(", each seed's last {} checkpoints pooled", r.checkpoints_per_seed)
    } else {
        String::new()
    };
    let mut out = format!(
        "# Learning benchmark: {} ({}) on {}, {} env steps, {} test episodes (base seed {}){per_seed}\n\n",
        r.method, r.init, r.config, r.steps, r.test_episodes, r.eval_seed
    );
    out.push_str("| run | AS | SS | success | collision | coll. ped. | coll. robot | timeout | EV local | EV macro | train s |\n");
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    let line = |name: &str, x: &Summary, ev: Option<(f64, f64, f64)>| {
        let (el, em, sec) = ev.map_or(("".to_string(), "".to_string(), "".to_string()), |(a, b, c)| {
            (format!("{a:.2}"), format!("{b:.2}"), format!("{c:.0}"))
        });
        format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {el} | {em} | {sec} |\n",
            cell(&x.allocation_score, 1),
            cell(&x.social_score, 1),
            cell(&x.success_rate, 3),
            cell(&x.collision_rate, 3),
            cell(&x.collision_rate_human, 3),
            cell(&x.collision_rate_robot, 3),
            cell(&x.timeout_rate, 3)
        )
    };
    for run in &r.runs {
        out.push_str(&line(
            &format!("seed {}", run.seed),
            &run.result,
            Some((run.local_explained_variance, run.macro_explained_variance, run.train_seconds)),
        ));
    }
    out.push_str(&line("**pooled**", &r.pooled, None));
    for b in &r.baselines {
        let label = b.method.parse::<Method>().map_or(b.method.as_str(), |m| m.label());
        out.push_str(&line(label, b, None));
    }
    if r.checkpoints_per_seed > 1 {
        out.push_str("\nPer checkpoint (env steps: AS / SS / collision rate):\n\n");
        for run in &r.runs {
            let cells: Vec<String> = run
                .checkpoints
                .iter()
                .map(|c| {
                    format!(
                        "{}: {:.1} / {:.1} / {:.3}",
                        c.env_steps, c.result.allocation_score.mean, c.result.social_score.mean, c.result.collision_rate.mean
                    )
                })
                .collect();
            out.push_str(&format!("- seed {}: {}\n", run.seed, cells.join("; ")));
        }
        out.push_str("\nA seed's CI treats its checkpoints' episodes as independent; they replay the same scenarios, so it is narrower than the spread over scenarios alone.\n");
    }
    out
}

pub fn learn(a: LearnBenchArgs) -> Result<()> {
    if a.seeds == 0 || a.jobs == 0 || a.episodes == 0 || a.steps == 0 || a.checkpoints == 0 {
        bail!("--seeds, --jobs, --episodes, --steps and --checkpoints: expected at least 1");
    }
    let exp = Experiment::load(&a.config)?;
    let dirs: Vec<(u64, PathBuf)> = (0..a.seeds).map(|s| (s, a.out.join(format!("seed-{s}")))).collect();
    // Train, `jobs` runs at a time.
    for group in dirs.chunks(a.jobs) {
        std::thread::scope(|scope| {
            let handles: Vec<_> = group.iter().map(|(s, d)| scope.spawn(|| train_run(&a, &exp, *s, d))).collect();
            handles.into_iter().try_for_each(|h| h.join().map_err(|_| anyhow::anyhow!("a training thread panicked"))?)
        })?;
    }
    // Evaluate every run's checkpoints (on all cores) and the baselines on the same test scenarios.
    let seeds = scenario_seeds(Split::Test, a.eval_seed, a.episodes);
    let pool = crate::eval_cmd::pool(None)?;
    let mut runs = Vec::new();
    let mut pooled = Vec::new();
    for (seed, dir) in &dirs {
        let mut checkpoints = Vec::new();
        let mut eps = Vec::new();
        for d in checkpoint_dirs(dir, a.checkpoints, a.steps)? {
            let policy = load_policy(&d)?;
            let played = hsam_train::evaluate_policy(&policy, &exp.sim, &seeds, &pool, &|| {})?;
            checkpoints.push(CheckpointRow {
                env_steps: policy.meta.state.env_steps,
                result: Summary::of(a.method.name(), &exp.sim.name, &played),
            });
            eps.extend(played);
        }
        let rows = read_log(&dir.join("train_log.csv"), u64::MAX)?;
        let mut prev = 0u64;
        let mut train_seconds = 0.0;
        for r in &rows {
            train_seconds += (r.env_steps - prev) as f64 / r.sps;
            prev = r.env_steps;
        }
        runs.push(RunRow {
            seed: *seed,
            env_steps: rows.last().map_or(0, |r| r.env_steps),
            train_seconds,
            local_explained_variance: tail_mean(&rows, |r| Some(r.explained_variance)),
            macro_explained_variance: tail_mean(&rows, |r| r.macro_explained_variance),
            checkpoints,
            result: Summary::of(a.method.name(), &exp.sim.name, &eps),
        });
        pooled.extend(eps);
    }
    let pooled = Summary::of(a.method.name(), &exp.sim.name, &pooled);
    let mut baselines = Vec::new();
    for m in &a.baselines {
        let eps = hsam_eval::evaluate(&exp.sim, || m.build(&exp.baselines), &seeds, &|| {})?;
        baselines.push(Summary::of(m.name(), &exp.sim.name, &eps));
    }
    let report = LearnReport {
        config: exp.sim.name.clone(),
        method: a.method.name().to_string(),
        init: a.init.to_string(),
        steps: a.steps,
        checkpoints_per_seed: a.checkpoints,
        test_episodes: a.episodes,
        eval_seed: a.eval_seed,
        runs,
        pooled,
        baselines,
    };
    let md = markdown(&report);
    println!("{md}");
    write_atomic(&a.out.join("learn.md"), md.as_bytes())?;
    write_atomic(&a.out.join("learn.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    eprintln!("wrote {}/learn.{{md,json}}", a.out.display());
    Ok(())
}
