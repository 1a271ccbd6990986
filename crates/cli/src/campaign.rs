//! `hsam campaign PLAN.toml`: a training campaign that survives restarts.
//! The plan lists runs (config × method × seed × budget); each start
//! resumes every unfinished run from its checkpoint (or starts it), at most
//! `jobs` side by side as `hsam train` child processes with one libtorch
//! thread each, their output appended to `<run>/train.out`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result, bail};
use clap::Args;
use hsam_policy::LearnedMethod;
use serde::Deserialize;

use crate::files::{Experiment, checkpoint_paths, lock_holder, read_checkpoint_meta};
use crate::train_cmd::{Init, parse_init};

#[derive(Args)]
pub struct CampaignArgs {
    /// The plan (TOML): `out`, `jobs` and one `[[run]]` table per run.
    #[arg(value_name = "PLAN")]
    plan: PathBuf,
    /// Print each run's state and what a start would do; start nothing.
    #[arg(long)]
    dry_run: bool,
}

/// The plan file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanFile {
    /// Directory of the run directories (relative to the plan file).
    out: PathBuf,
    /// Runs side by side (each one libtorch thread).
    jobs: usize,
    #[serde(rename = "run")]
    runs: Vec<RunFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunFile {
    /// Run directory name under `out`.
    name: String,
    /// Experiment file (relative to the plan file).
    config: PathBuf,
    method: String,
    seed: u64,
    /// Environment steps to train to.
    steps: u64,
    /// `scratch` or `imitate:METHOD`.
    #[serde(default = "scratch")]
    init: String,
    /// Demonstration episodes for `imitate:METHOD`.
    demos: Option<usize>,
    /// Keep the policy of every checkpoint (`hsam train --snapshots`).
    #[serde(default)]
    snapshots: bool,
}

/// `a/./b/../c` as `a/c`: `.` dropped, `..` cancelling the component before it (lexically).
fn tidy(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out: Vec<Component> = Vec::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir if matches!(out.last(), Some(Component::Normal(_))) => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    if out.is_empty() { PathBuf::from(".") } else { out.iter().collect() }
}

fn scratch() -> String {
    "scratch".to_string()
}

/// One run of a checked plan.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    pub name: String,
    pub dir: PathBuf,
    pub config: PathBuf,
    pub method: LearnedMethod,
    pub seed: u64,
    pub steps: u64,
    pub init: Init,
    pub demos: Option<usize>,
    pub snapshots: bool,
}

/// A checked plan: every field valid, every config loadable, names unique.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    pub jobs: usize,
    pub runs: Vec<Run>,
}

impl Plan {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read campaign plan {}", path.display()))?;
        let origin = path.display();
        let file: PlanFile = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{origin}: {}", e.to_string().trim_end()))?;
        if file.jobs == 0 {
            bail!("{origin}: jobs: expected at least 1 run side by side, got 0");
        }
        if file.runs.is_empty() {
            bail!("{origin}: expected at least one [[run]]");
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let mut runs: Vec<Run> = Vec::new();
        for (i, r) in file.runs.into_iter().enumerate() {
            let at = format!("{origin}: run[{i}] ({:?})", r.name);
            if r.name.is_empty() || r.name.contains(['/', '\\']) || r.name.starts_with('.') {
                bail!("{at}: name: expected a directory name (no slashes, not starting with '.')");
            }
            if runs.iter().any(|q| q.name == r.name) {
                bail!("{at}: name: used by an earlier run (names are run directories)");
            }
            let method = r.method.parse::<LearnedMethod>().map_err(|e| anyhow::anyhow!("{at}: method: {e}"))?;
            let init = parse_init(&r.init).map_err(|e| anyhow::anyhow!("{at}: init: {e}"))?;
            if r.steps == 0 {
                bail!("{at}: steps: expected at least 1 environment step, got 0");
            }
            match (init, r.demos) {
                (_, Some(0)) => bail!("{at}: demos: expected at least 1 episode, got 0"),
                (Init::Scratch, Some(_)) => bail!("{at}: demos: only with init = \"imitate:METHOD\""),
                _ => {}
            }
            let config = tidy(&base.join(&r.config));
            Experiment::load(&config).with_context(|| format!("{at}: config"))?;
            runs.push(Run {
                dir: tidy(&base.join(&file.out).join(&r.name)),
                name: r.name,
                config,
                method,
                seed: r.seed,
                steps: r.steps,
                init,
                demos: r.demos,
                snapshots: r.snapshots,
            });
        }
        Ok(Self { jobs: file.jobs, runs })
    }
}

/// Where a run stands on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    /// No checkpoint yet: start it (again) from its plan entry.
    Fresh,
    /// A checkpoint at this many env steps, short of the budget: resume it.
    Partial(u64),
    /// A checkpoint at or beyond the budget.
    Done(u64),
}

/// The run's state, checking that its checkpoint is the run the plan describes.
pub fn state(run: &Run) -> Result<State> {
    let (_, json) = checkpoint_paths(&run.dir);
    if !json.exists() {
        return Ok(State::Fresh);
    }
    let meta = read_checkpoint_meta(&run.dir)?;
    if meta.state.method != run.method || meta.state.seed != run.seed {
        bail!(
            "{}: holds a {} run with seed {}, but the plan's run {:?} is {} with seed {}",
            run.dir.display(),
            meta.state.method.name(),
            meta.state.seed,
            run.name,
            run.method.name(),
            run.seed
        );
    }
    let steps = meta.state.env_steps;
    Ok(if steps >= run.steps { State::Done(steps) } else { State::Partial(steps) })
}

/// The `hsam train` arguments that take `run` from `state` towards its budget.
pub fn train_args(run: &Run, state: State) -> Option<Vec<String>> {
    let mut args: Vec<String> = vec!["train".into()];
    match state {
        State::Done(_) => return None,
        State::Partial(_) => args.extend(["--resume".into(), run.dir.display().to_string()]),
        State::Fresh => {
            args.extend(["--config".into(), run.config.display().to_string(), "--method".into(), run.method.name().into()]);
            args.extend(["--seed".into(), run.seed.to_string(), "--out".into(), run.dir.display().to_string()]);
            args.extend(["--init".into(), run.init.to_string()]);
            if let Some(n) = run.demos {
                args.extend(["--demos".into(), n.to_string()]);
            }
        }
    }
    if run.snapshots {
        args.push("--snapshots".into());
    }
    args.extend(["--steps".into(), run.steps.to_string(), "--threads".into(), "1".into(), "--quiet".into()]);
    Some(args)
}

/// Iterations of a run's log that its recent speed is taken over.
const RECENT_ITERATIONS: usize = 10;

/// Env steps per second of training over the last [`RECENT_ITERATIONS`]
/// rows of `dir`'s train_log.csv (their steps over the sum of their times;
/// validation and checkpoint writing are not in the logged times); `None`
/// without a log or with under two rows.
fn recent_speed(dir: &Path) -> Result<Option<f64>> {
    let rows = crate::train_cmd::read_log(&dir.join("train_log.csv"), u64::MAX)?;
    let recent = &rows[rows.len().saturating_sub(RECENT_ITERATIONS + 1)..];
    let (mut steps, mut seconds) = (0.0, 0.0);
    for w in recent.windows(2) {
        let n = w[1].env_steps.saturating_sub(w[0].env_steps) as f64;
        if w[1].sps > 0.0 {
            steps += n;
            seconds += n / w[1].sps;
        }
    }
    Ok((seconds > 0.0).then(|| steps / seconds))
}

/// Hours of training a partial run has left at `speed` (env steps/s).
fn hours_left(state: State, budget: u64, speed: Option<f64>) -> Option<f64> {
    match (state, speed) {
        (State::Partial(s), Some(v)) => Some(budget.saturating_sub(s) as f64 / v / 3600.0),
        _ => None,
    }
}

fn describe(state: State, budget: u64, speed: Option<f64>) -> String {
    match (state, speed, hours_left(state, budget, speed)) {
        (State::Fresh, ..) => "not started".to_string(),
        (State::Partial(s), Some(v), Some(hours)) => format!("{s} / {budget} env steps ({v:.0} env-steps/s lately: ≈ {hours:.1} h left)"),
        (State::Partial(s), ..) => format!("{s} / {budget} env steps"),
        (State::Done(s), ..) => format!("done ({s} env steps)"),
    }
}

fn spawn(run: &Run, args: &[String]) -> Result<Child> {
    std::fs::create_dir_all(&run.dir).with_context(|| format!("cannot create {}", run.dir.display()))?;
    let log_path = run.dir.join("train.out");
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    let err = log.try_clone().with_context(|| format!("cannot open {}", log_path.display()))?;
    let exe = std::env::current_exe().context("cannot find the hsam executable")?;
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .with_context(|| format!("cannot start hsam train for run {:?}", run.name))
}

/// How often a running campaign looks at the plan and the runs again even
/// when none of its own runs ended (a run trained elsewhere may have stopped).
const RELOAD_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

/// The runs of `plan` to start now, in plan order, with their `hsam train`
/// arguments: unfinished, not `busy` here (running or failed in this
/// process), not being trained by another process; as many as the slots
/// that neither this process's `running` runs nor other processes take.
fn to_start(plan: &Plan, busy: &[String], running: usize) -> Result<Vec<(Run, Vec<String>)>> {
    let mut ready = Vec::new();
    let mut elsewhere = 0;
    for run in &plan.runs {
        if busy.contains(&run.name) {
            continue;
        }
        if let Some(args) = train_args(run, state(run)?) {
            match lock_holder(&run.dir) {
                Some(_) => elsewhere += 1,
                None => ready.push((run.clone(), args)),
            }
        }
    }
    ready.truncate(plan.jobs.saturating_sub(elsewhere + running));
    Ok(ready)
}

pub fn campaign(a: CampaignArgs) -> Result<()> {
    let mut plan = Plan::load(&a.plan)?;
    let (mut hours, mut unknown) = (0.0, 0);
    for run in &plan.runs {
        let st = state(run)?;
        let speed = match st {
            State::Partial(_) => recent_speed(&run.dir)?,
            State::Fresh | State::Done(_) => None,
        };
        match (st, hours_left(st, run.steps, speed)) {
            (_, Some(h)) => hours += h,
            (State::Done(_), None) => {}
            _ => unknown += 1,
        }
        let action = match (train_args(run, st), lock_holder(&run.dir)) {
            (None, _) => "nothing".to_string(),
            (Some(_), Some(pid)) => format!("none: being trained by another process (pid {pid})"),
            (Some(args), None) => format!("hsam {}", args.join(" ")),
        };
        println!("{:<44} {:<28} {action}", run.name, describe(st, run.steps, speed));
    }
    println!(
        "left: ≈ {hours:.1} h of training in the started runs at their recent speeds (≈ {:.1} h with {} side by side){}",
        hours / plan.jobs as f64,
        plan.jobs,
        if unknown > 0 { format!(", and {unknown} run(s) without a speed yet") } else { String::new() }
    );
    if a.dry_run {
        return Ok(());
    }
    // The plan is read again whenever one of this process's runs ends (and every
    // RELOAD_EVERY): edits to it (order, budgets, new runs) take effect at the next free slot.
    let mut live: Vec<(Run, Child)> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let mut reload = true;
    let mut last_reload = std::time::Instant::now();
    loop {
        if reload {
            let busy: Vec<String> = live.iter().map(|(r, _)| r.name.clone()).chain(failed.iter().cloned()).collect();
            for (run, args) in to_start(&plan, &busy, live.len())? {
                eprintln!("start {} (output: {})", run.name, run.dir.join("train.out").display());
                let child = spawn(&run, &args)?;
                live.push((run, child));
            }
            if live.is_empty() {
                eprintln!("nothing to start: every run of the plan is done, failed here, or trained by another process");
                break;
            }
            (reload, last_reload) = (false, std::time::Instant::now());
        }
        std::thread::sleep(std::time::Duration::from_secs(1));
        let mut k = 0;
        while k < live.len() {
            let status = live[k].1.try_wait().with_context(|| format!("cannot wait for run {:?}", live[k].0.name))?;
            match status {
                None => k += 1,
                Some(status) => {
                    let (run, _) = live.swap_remove(k);
                    if status.success() {
                        eprintln!("finished {}", run.name);
                    } else {
                        eprintln!("failed {} ({status}); see {}", run.name, run.dir.join("train.out").display());
                        failed.push(run.name.clone());
                    }
                    reload = true;
                }
            }
        }
        reload |= last_reload.elapsed() >= RELOAD_EVERY;
        if reload {
            match Plan::load(&a.plan) {
                Ok(p) => plan = p,
                Err(e) => eprintln!("{e:#}; going on with the plan as it was"),
            }
        }
    }
    if !failed.is_empty() {
        bail!("{} run(s) failed: {}", failed.len(), failed.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn plans_are_checked_field_by_field() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "c.toml", hsam_eval::SHIPPED_CONFIGS[3].1);
        let run = "[[run]]\nname = \"a\"\nconfig = \"c.toml\"\nmethod = \"mlp-samarl\"\nseed = 1\nsteps = 100\n";
        let plan = Plan::load(&write(dir.path(), "p.toml", &format!("out = \"runs\"\njobs = 2\n{run}"))).unwrap();
        assert_eq!(plan.jobs, 2);
        assert_eq!(plan.runs[0].dir, dir.path().join("runs/a"));
        assert_eq!(plan.runs[0].init, Init::Scratch);
        for (body, needle) in [
            (format!("out = \"r\"\njobs = 0\n{run}"), "jobs: expected at least 1"),
            ("out = \"r\"\njobs = 1\n".to_string(), "missing field `run`"),
            (format!("out = \"r\"\njobs = 1\n{run}{run}"), "name: used by an earlier run"),
            (format!("out = \"r\"\njobs = 1\n{}", run.replace("mlp-samarl", "mlp")), "run[0] (\"a\"): method"),
            (format!("out = \"r\"\njobs = 1\n{}", run.replace("steps = 100", "steps = 0")), "steps: expected at least 1"),
            (format!("out = \"r\"\njobs = 1\n{run}init = \"imitate:nobody\"\n"), "init:"),
            (format!("out = \"r\"\njobs = 1\n{run}demos = 3\n"), "demos: only with init"),
            (format!("out = \"r\"\njobs = 1\n{}", run.replace("c.toml", "missing.toml")), "cannot read config file"),
            (format!("out = \"r\"\njobs = 1\n{run}typo = 1\n"), "unknown field `typo`"),
            (format!("out = \"r\"\njobs = 1\n{}", run.replace("\"a\"", "\"../a\"")), "name: expected a directory name"),
        ] {
            let p = write(dir.path(), "bad.toml", &body);
            let err = format!("{:#}", Plan::load(&p).unwrap_err());
            assert!(err.contains("bad.toml") && err.contains(needle), "{needle}: {err}");
        }
    }

    #[test]
    fn paths_are_tidied_lexically() {
        assert_eq!(tidy(Path::new("results/campaign/./a")), PathBuf::from("results/campaign/a"));
        assert_eq!(tidy(Path::new("results/campaign/../../configs/x.toml")), PathBuf::from("configs/x.toml"));
        assert_eq!(tidy(Path::new("../x/./y")), PathBuf::from("../x/y"));
        assert_eq!(tidy(Path::new("/a/../b")), PathBuf::from("/b"));
        assert_eq!(tidy(Path::new("a/..")), PathBuf::from("."));
    }

    #[test]
    fn fresh_runs_start_partial_ones_resume_done_ones_rest() {
        let run = Run {
            name: "a".into(),
            dir: PathBuf::from("/x/runs/a"),
            config: PathBuf::from("/x/c.toml"),
            method: LearnedMethod::HyperSamarl,
            seed: 3,
            steps: 1000,
            init: Init::Imitate(hsam_baselines::Method::GreedyOrca),
            demos: Some(30),
            snapshots: false,
        };
        let fresh = train_args(&run, State::Fresh).unwrap().join(" ");
        assert_eq!(
            fresh,
            "train --config /x/c.toml --method hyper-samarl --seed 3 --out /x/runs/a --init imitate:greedy-orca --demos 30 --steps 1000 --threads 1 --quiet"
        );
        let partial = train_args(&run, State::Partial(500)).unwrap().join(" ");
        assert_eq!(partial, "train --resume /x/runs/a --steps 1000 --threads 1 --quiet");
        assert_eq!(train_args(&run, State::Done(1000)), None);
        let kept = train_args(&Run { snapshots: true, ..run.clone() }, State::Partial(500)).unwrap().join(" ");
        assert_eq!(kept, "train --resume /x/runs/a --snapshots --steps 1000 --threads 1 --quiet");
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(state(&Run { dir: dir.path().join("none"), ..run }).unwrap(), State::Fresh);
    }

    #[test]
    fn the_time_left_comes_from_the_last_iterations_speed() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(recent_speed(dir.path()).unwrap(), None);
        let log = dir.path().join("train_log.csv");
        let mut w = csv::Writer::from_path(&log).unwrap();
        // 30 iterations of 1,000 steps: the first 20 at 10 env-steps/s, the last 10 alternating 20 and 40.
        for i in 1..=30u64 {
            let mut row = crate::train_cmd::LogRow::of(&hsam_train::IterationStats::default());
            (row.iteration, row.env_steps) = (i, 1000 * i);
            row.sps = if i <= 20 {
                10.0
            } else if i % 2 == 0 {
                20.0
            } else {
                40.0
            };
            w.serialize(row).unwrap();
        }
        w.flush().unwrap();
        // 10,000 steps in 5 × 50 s + 5 × 25 s = 375 s.
        let v = recent_speed(dir.path()).unwrap().unwrap();
        assert!((v - 10_000.0 / 375.0).abs() < 1e-9, "{v}");
        assert_eq!(describe(State::Partial(30_000), 126_000, Some(v)), "30000 / 126000 env steps (27 env-steps/s lately: ≈ 1.0 h left)");
        assert_eq!(describe(State::Partial(30_000), 126_000, None), "30000 / 126000 env steps");
        assert_eq!(describe(State::Done(126_000), 126_000, Some(v)), "done (126000 env steps)");
    }

    #[test]
    fn free_slots_go_to_the_first_unfinished_runs_not_busy_here_nor_elsewhere() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "c.toml", hsam_eval::SHIPPED_CONFIGS[3].1);
        let runs: String = ["a", "b", "c", "d"]
            .iter()
            .map(|n| format!("[[run]]\nname = \"{n}\"\nconfig = \"c.toml\"\nmethod = \"mlp-samarl\"\nseed = 1\nsteps = 100\n"))
            .collect();
        let plan = Plan::load(&write(dir.path(), "p.toml", &format!("out = \"runs\"\njobs = 2\n{runs}"))).unwrap();
        let names = |v: Vec<(Run, Vec<String>)>| v.into_iter().map(|(r, _)| r.name).collect::<Vec<_>>();
        assert_eq!(names(to_start(&plan, &[], 0).unwrap()), ["a", "b"]);
        // "a" runs here: one slot left, for the next run.
        assert_eq!(names(to_start(&plan, &["a".into()], 1).unwrap()), ["b"]);
        // "b" is trained by another (live) process: it takes a slot and is skipped.
        std::fs::create_dir_all(dir.path().join("runs/b")).unwrap();
        std::fs::write(dir.path().join("runs/b/train.lock"), std::process::id().to_string()).unwrap();
        assert_eq!(names(to_start(&plan, &["a".into()], 1).unwrap()), Vec::<String>::new());
        assert_eq!(names(to_start(&plan, &["a".into()], 0).unwrap()), ["c"]);
        // "a" failed here (busy, not running): three slots, one taken elsewhere, go to "c" and "d".
        let three = Plan { jobs: 3, ..plan };
        assert_eq!(names(to_start(&three, &["a".into()], 0).unwrap()), ["c", "d"]);
    }
}
