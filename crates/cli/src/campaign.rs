//! `hsam campaign PLAN.toml`: a training campaign that survives restarts.
//! The plan lists runs (config × method × seed × budget); each start
//! resumes every unfinished run from its checkpoint (or starts it), at most
//! `jobs` side by side as `hsam train` child processes with one libtorch
//! thread each, their output appended to `<run>/train.out`.
//! `--validate` trains nothing: it plays the snapshots of the runs with
//! `validate = N` on N validation scenarios (`hsam eval` children, one at a
//! time) and lists them in `<run>/validation.csv`, the one to choose marked.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result, bail};
use clap::Args;
use hsam_eval::Stat;
use hsam_policy::LearnedMethod;
use serde::{Deserialize, Serialize};

use crate::files::{Experiment, checkpoint_paths, lock_holder, read_checkpoint_meta, write_atomic};
use crate::train_cmd::{Init, parse_init};

#[derive(Args)]
pub struct CampaignArgs {
    /// The plan (TOML): `out`, `jobs` and one `[[run]]` table per run.
    #[arg(value_name = "PLAN")]
    plan: PathBuf,
    /// Print each run's state and what a start would do; start nothing.
    #[arg(long)]
    dry_run: bool,
    /// Train nothing: play the snapshots of the runs with `validate` on the
    /// validation split, one `hsam eval` at a time, while any run of the
    /// plan trains (new snapshots come) and until none is left to play.
    #[arg(long, conflicts_with = "dry_run")]
    validate: bool,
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
    /// Validation scenarios on which `hsam campaign --validate` plays each snapshot.
    validate: Option<usize>,
    /// The first snapshot (env steps) that `--validate` plays; default: every one after the start.
    validate_from: Option<u64>,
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
    pub validate: Option<Validation>,
}

/// Which snapshots of a run `hsam campaign --validate` plays, and on how many scenarios.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Validation {
    /// Validation scenarios per snapshot.
    pub episodes: usize,
    /// Snapshots from this many env steps on.
    pub from: u64,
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
            let validate = match (r.validate, r.validate_from) {
                (Some(0), _) => bail!("{at}: validate: expected at least 1 validation scenario, got 0"),
                (Some(_), _) if !r.snapshots => bail!("{at}: validate: needs snapshots = true (the snapshots are what it plays)"),
                (Some(episodes), from) => Some(Validation { episodes, from: from.unwrap_or(1) }),
                (None, Some(_)) => bail!("{at}: validate_from: only with validate = EPISODES"),
                (None, None) => None,
            };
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
                validate,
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

/// `hsam ARGS` as a child process for `run`, its output appended to `run`'s file `log`.
fn spawn(run: &Run, args: &[String], log: &str) -> Result<Child> {
    std::fs::create_dir_all(&run.dir).with_context(|| format!("cannot create {}", run.dir.display()))?;
    let log_path = run.dir.join(log);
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
        .with_context(|| format!("cannot start hsam {} for run {:?}", args.first().map_or("", String::as_str), run.name))
}

/// Where `hsam campaign --validate` writes the evaluation of `run`'s snapshot at `steps`.
pub fn validation_dir(run: &Path, episodes: usize, steps: u64) -> PathBuf {
    run.join(format!("validation-{episodes}-{steps:07}"))
}

/// The env steps that a directory name of digits only (padded or not) stands for.
fn steps_of(name: &str) -> Option<u64> {
    name.bytes().all(|b| b.is_ascii_digit()).then(|| name.parse().ok()).flatten()
}

/// The entries of `dir` whose names, after `prefix`, are env steps
/// ([`steps_of`]), in env-step order; none when `dir` does not exist yet.
fn numbered(dir: &Path, prefix: &str) -> Result<Vec<(u64, PathBuf)>> {
    let entries = match std::fs::read_dir(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        other => other.with_context(|| format!("cannot list {}", dir.display()))?,
    };
    let mut found = Vec::new();
    for entry in entries {
        let path = entry.with_context(|| format!("cannot list {}", dir.display()))?.path();
        if let Some(steps) = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_prefix(prefix)).and_then(steps_of) {
            found.push((steps, path));
        }
    }
    found.sort();
    Ok(found)
}

/// The run's finished snapshots (their checkpoint.json, written last, in
/// place) with their env steps, in env-step order.
fn snapshots(run: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let mut found = numbered(&run.join("snapshots"), "")?;
    found.retain(|(_, path)| checkpoint_paths(path).1.exists());
    Ok(found)
}

/// The snapshots of `run` that `--validate` has still to play: from
/// `validate_from` on, without a finished evaluation (its episodes.csv,
/// written last), in env-step order.
fn pending(run: &Run) -> Result<Vec<(u64, PathBuf)>> {
    let Some(v) = run.validate else { return Ok(Vec::new()) };
    let done: Vec<u64> =
        validation_dirs(&run.dir, v.episodes)?.into_iter().filter(|(_, d)| d.join("episodes.csv").exists()).map(|(s, _)| s).collect();
    let mut left = snapshots(&run.dir)?;
    left.retain(|(steps, _)| *steps >= v.from && !done.contains(steps));
    Ok(left)
}

/// The directories `validation-EPISODES-STEPS` of `run` (STEPS all digits,
/// padded or not: earlier ones were named by hand) with their env steps.
fn validation_dirs(run: &Path, episodes: usize) -> Result<Vec<(u64, PathBuf)>> {
    let mut found = numbered(run, &format!("validation-{episodes}-"))?;
    found.retain(|(_, path)| path.is_dir());
    Ok(found)
}

/// The `hsam eval` arguments that play the snapshot `snapshot` (at `steps`) of `run`.
fn eval_args(run: &Run, v: Validation, steps: u64, snapshot: &Path) -> Vec<String> {
    let out = validation_dir(&run.dir, v.episodes, steps);
    let mut args: Vec<String> = vec!["eval".into(), "--checkpoint".into(), snapshot.display().to_string()];
    args.extend(["--split".into(), "validation".into(), "--episodes".into(), v.episodes.to_string()]);
    args.extend(["--threads".into(), "1".into(), "--quiet".into(), "--out".into(), out.display().to_string()]);
    args
}

/// The columns of a snapshot's row in results.json that choosing reads
/// (others, e.g. the pedestrian distance, can be null there).
#[derive(Clone, Debug, Deserialize)]
pub struct Scores {
    pub episodes: usize,
    pub allocation_score: Stat,
    pub social_score: Stat,
    pub collision_rate: Stat,
    pub collision_rate_human: Stat,
    pub collision_rate_robot: Stat,
    pub timeout_rate: Stat,
}

impl Scores {
    fn as_plus_ss(&self) -> f64 {
        self.allocation_score.mean + self.social_score.mean
    }
}

/// One played snapshot of a run: its env steps and its row on the validation split.
#[derive(Clone, Debug)]
pub struct Played {
    pub steps: u64,
    pub scores: Scores,
}

/// Every snapshot of `run` played on `episodes` validation scenarios
/// (`validation-EPISODES-STEPS/results.json`, whoever wrote it), in env-step order.
fn played(run: &Path, episodes: usize) -> Result<Vec<Played>> {
    let mut out = Vec::new();
    for (steps, dir) in validation_dirs(run, episodes)? {
        let file = dir.join("results.json");
        if !file.exists() {
            continue;
        }
        let text = std::fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?;
        let rows: Vec<Scores> =
            serde_json::from_str(&text).with_context(|| format!("{}: not a results.json of hsam eval", file.display()))?;
        let [scores] = <[Scores; 1]>::try_from(rows)
            .map_err(|rows| anyhow::anyhow!("{}: expected the one row of a snapshot's evaluation, found {}", file.display(), rows.len()))?;
        out.push(Played { steps, scores });
    }
    Ok(out)
}

/// The index of the highest of `values` (each a row's AS + SS mean, `None`
/// where a row is missing); the first of equal ones: the project's rule for
/// choosing a checkpoint on validation.
pub fn highest(values: impl IntoIterator<Item = Option<f64>>) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, v) in values.into_iter().enumerate() {
        if let Some(v) = v
            && best.is_none_or(|(_, b)| v > b)
        {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i)
}

/// One line of a run's validation.csv.
#[derive(Serialize)]
struct ValidationRow {
    env_steps: u64,
    episodes: usize,
    allocation_score: f64,
    allocation_score_ci95: f64,
    social_score: f64,
    social_score_ci95: f64,
    as_plus_ss: f64,
    collision_rate: f64,
    collision_rate_human: f64,
    collision_rate_robot: f64,
    timeout_rate: f64,
    /// The highest AS + SS of the file: the snapshot to choose.
    best: bool,
}

/// Writes `run`'s validation.csv (every played snapshot, the best marked;
/// none before the first) and returns the best one.
fn write_validation_csv(run: &Path, episodes: usize) -> Result<Option<Played>> {
    let rows = played(run, episodes)?;
    if rows.is_empty() {
        return Ok(None);
    }
    let best = highest(rows.iter().map(|p| Some(p.scores.as_plus_ss())));
    let mut w = csv::Writer::from_writer(Vec::new());
    for (i, p) in rows.iter().enumerate() {
        let s = &p.scores;
        w.serialize(ValidationRow {
            env_steps: p.steps,
            episodes: s.episodes,
            allocation_score: s.allocation_score.mean,
            allocation_score_ci95: s.allocation_score.ci95,
            social_score: s.social_score.mean,
            social_score_ci95: s.social_score.ci95,
            as_plus_ss: s.as_plus_ss(),
            collision_rate: s.collision_rate.mean,
            collision_rate_human: s.collision_rate_human.mean,
            collision_rate_robot: s.collision_rate_robot.mean,
            timeout_rate: s.timeout_rate.mean,
            best: best == Some(i),
        })?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("cannot write validation.csv: {e}"))?;
    write_atomic(&run.join("validation.csv"), &bytes)?;
    Ok(best.map(|i| rows[i].clone()))
}

/// Where `hsam campaign --validate` keeps the policy of a run's best
/// validated snapshot. Unlike `snapshots/` (git-ignored, so lost with the
/// machine) it is meant to be committed with the run, so the choice survives
/// a fresh checkout.
pub fn best_dir(run: &Path) -> PathBuf {
    run.join("validation-best")
}

/// Copies `run`'s snapshot at `steps` into [`best_dir`] unless that holds it
/// already; a snapshot no longer on disk is reported and what is kept stays.
fn keep_best(run: &Path, steps: u64) -> Result<()> {
    let to = best_dir(run);
    if to.join("checkpoint.json").exists() && read_checkpoint_meta(&to)?.state.env_steps == steps {
        return Ok(());
    }
    let from = crate::train_cmd::snapshot_dir(run, steps);
    if !from.join("checkpoint.json").exists() {
        eprintln!("{}: its best validated snapshot ({steps} env steps) is not on disk; {} is left as it is", run.display(), to.display());
        return Ok(());
    }
    crate::train_cmd::export_policy(&from, &to)
}

/// "validation on N scenarios: K played, L to play; best: STEPS (AS a, SS s)".
fn describe_validation(run: &Run) -> Result<Option<String>> {
    let Some(v) = run.validate else { return Ok(None) };
    let rows = played(&run.dir, v.episodes)?;
    let best = highest(rows.iter().map(|p| Some(p.scores.as_plus_ss()))).map_or(String::new(), |i| {
        let s = &rows[i].scores;
        format!("; best {} (AS {:.1}, SS {:.1})", rows[i].steps, s.allocation_score.mean, s.social_score.mean)
    });
    Ok(Some(format!("validation on {} scenarios: {} played, {} to play{best}", v.episodes, rows.len(), pending(run)?.len())))
}

/// `hsam campaign --validate`: plays every pending snapshot, in plan order
/// and env-step order, one `hsam eval` child at a time (output appended to
/// the run's validation.out), rewriting the run's validation.csv at the
/// start and after each; waits for new snapshots while a run of the plan trains.
fn validate(path: &Path, mut plan: Plan) -> Result<()> {
    // Evaluations played before (by hand, or by an earlier start) are listed at once.
    for run in &plan.runs {
        if let Some(v) = run.validate
            && let Some(best) = write_validation_csv(&run.dir, v.episodes)?
        {
            keep_best(&run.dir, best.steps)?;
        }
    }
    let mut failed: Vec<PathBuf> = Vec::new();
    loop {
        let next = plan.runs.iter().find_map(|run| {
            let v = run.validate?;
            match pending(run) {
                Ok(left) => {
                    left.into_iter().find(|(_, snap)| !failed.contains(snap)).map(|(steps, snap)| Ok((run.clone(), v, steps, snap)))
                }
                Err(e) => Some(Err(e)),
            }
        });
        match next.transpose()? {
            Some((run, v, steps, snap)) => {
                eprintln!(
                    "play {} on {} validation scenarios (output: {})",
                    snap.display(),
                    v.episodes,
                    run.dir.join("validation.out").display()
                );
                let status = spawn(&run, &eval_args(&run, v, steps, &snap), "validation.out")?
                    .wait()
                    .with_context(|| format!("cannot wait for the evaluation of {}", snap.display()))?;
                if !status.success() {
                    eprintln!("failed to play {} ({status}); see {}", snap.display(), run.dir.join("validation.out").display());
                    failed.push(snap);
                    continue;
                }
                if let Some(best) = write_validation_csv(&run.dir, v.episodes)? {
                    keep_best(&run.dir, best.steps)?;
                    let s = &best.scores;
                    eprintln!(
                        "{}: best so far {} (AS {:.1}, SS {:.1}); all in {}",
                        run.name,
                        best.steps,
                        s.allocation_score.mean,
                        s.social_score.mean,
                        run.dir.join("validation.csv").display()
                    );
                }
            }
            None if plan.runs.iter().any(|r| r.validate.is_some() && lock_holder(&r.dir).is_some()) => {
                std::thread::sleep(RELOAD_EVERY);
            }
            None => break,
        }
        match Plan::load(path) {
            Ok(p) => plan = p,
            Err(e) => eprintln!("{e:#}; going on with the plan as it was"),
        }
    }
    if !failed.is_empty() {
        let names: Vec<String> = failed.iter().map(|p| p.display().to_string()).collect();
        bail!("{} evaluation(s) failed: {}", failed.len(), names.join(", "));
    }
    eprintln!("nothing left to play: every snapshot to validate is played, and no run of the plan is training");
    Ok(())
}

/// How often a running campaign looks at the plan and the runs again even
/// when none of its own runs ended (a run trained elsewhere may have stopped).
const RELOAD_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

/// When the plan's file was last saved (`None` where the file system cannot
/// say: then only the other reasons reload it).
fn modified(path: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

/// For a run this process trains, `launched` with its budget then: the env
/// steps of its checkpoint if the plan has since lowered its budget and that
/// checkpoint (with its snapshot, for runs that keep them) has reached the new
/// one — the point to stop it at, losing nothing the plan asks for.
fn pause_point(plan: &Plan, launched: &Run) -> Result<Option<u64>> {
    let Some(run) = plan.runs.iter().find(|r| r.name == launched.name && r.steps < launched.steps) else {
        return Ok(None);
    };
    Ok(match state(run)? {
        State::Done(s) if !run.snapshots || crate::train_cmd::snapshot_dir(&run.dir, s).join("checkpoint.json").exists() => Some(s),
        _ => None,
    })
}

/// The runs of `plan`, other than this process's `live` ones, whose lock a
/// live process holds.
fn trained_elsewhere(plan: &Plan, live: &[(Run, Child)]) -> Vec<String> {
    plan.runs
        .iter()
        .filter(|r| !live.iter().any(|(l, _)| l.name == r.name) && lock_holder(&r.dir).is_some())
        .map(|r| r.name.clone())
        .collect()
}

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
        if let Some(line) = describe_validation(run)? {
            println!("{:<44} {line}", "");
        }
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
    if a.validate {
        return validate(&a.plan, plan);
    }
    // The plan is read again whenever it is saved, one of this process's runs ends, a
    // run trained elsewhere starts or ends, and every RELOAD_EVERY: edits to it (order,
    // budgets, new runs) take effect at the next free slot, and a running run whose
    // budget was lowered stops at its first checkpoint at or past the new one.
    let mut live: Vec<(Run, Child)> = Vec::new();
    let mut failed: Vec<String> = Vec::new();
    let mut reload = true;
    let mut last_reload = std::time::Instant::now();
    // Runs of the plan that another process trains (e.g. those of an earlier
    // start whose `hsam campaign` was stopped): while any is, this process
    // waits for them and takes over their slots instead of exiting.
    let (mut elsewhere, mut waiting): (Vec<String>, bool) = (Vec::new(), false);
    let mut plan_time = modified(&a.plan);
    loop {
        if reload {
            let busy: Vec<String> = live.iter().map(|(r, _)| r.name.clone()).chain(failed.iter().cloned()).collect();
            for (run, args) in to_start(&plan, &busy, live.len())? {
                eprintln!("start {} (output: {})", run.name, run.dir.join("train.out").display());
                let child = spawn(&run, &args, "train.out")?;
                live.push((run, child));
            }
            let held = trained_elsewhere(&plan, &live);
            if live.is_empty() {
                if held.is_empty() {
                    eprintln!("nothing to start: every run of the plan is done or failed here");
                    break;
                }
                if !waiting || held != elsewhere {
                    eprintln!("waiting: another process trains {}; this one goes on when they end", held.join(", "));
                }
            }
            waiting = live.is_empty();
            elsewhere = held;
            (reload, last_reload) = (false, std::time::Instant::now());
        }
        std::thread::sleep(std::time::Duration::from_secs(1));
        reload |= trained_elsewhere(&plan, &live) != elsewhere;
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
        reload |= last_reload.elapsed() >= RELOAD_EVERY || modified(&a.plan) != plan_time;
        if reload {
            plan_time = modified(&a.plan);
            match Plan::load(&a.plan) {
                Ok(p) => plan = p,
                Err(e) => eprintln!("{e:#}; going on with the plan as it was"),
            }
        }
        let mut k = 0;
        while k < live.len() {
            let Some(steps) = pause_point(&plan, &live[k].0)? else {
                k += 1;
                continue;
            };
            let (run, mut child) = live.swap_remove(k);
            child.kill().with_context(|| format!("cannot stop run {:?}", run.name))?;
            child.wait().with_context(|| format!("cannot wait for run {:?}", run.name))?;
            eprintln!("paused {} at its checkpoint of {steps} env steps: the plan lowered its budget from {}", run.name, run.steps);
            reload = true;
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
        assert_eq!(plan.runs[0].validate, None);
        let kept = Plan::load(&write(dir.path(), "p.toml", &format!("out = \"runs\"\njobs = 2\n{run}snapshots = true\nvalidate = 200\n")))
            .unwrap();
        assert_eq!(kept.runs[0].validate, Some(Validation { episodes: 200, from: 1 }));
        let from = Plan::load(&write(
            dir.path(),
            "p.toml",
            &format!("out = \"runs\"\njobs = 2\n{run}snapshots = true\nvalidate = 8\nvalidate_from = 0\n"),
        ))
        .unwrap();
        assert_eq!(from.runs[0].validate, Some(Validation { episodes: 8, from: 0 }));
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
            (format!("out = \"r\"\njobs = 1\n{run}validate = 200\n"), "validate: needs snapshots = true"),
            (format!("out = \"r\"\njobs = 1\n{run}snapshots = true\nvalidate = 0\n"), "validate: expected at least 1"),
            (format!("out = \"r\"\njobs = 1\n{run}validate_from = 4096\n"), "validate_from: only with validate"),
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
            validate: None,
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

    /// An evaluation's results.json with one row whose AS and SS are `a` and `s`.
    fn results_json(a: f64, s: f64) -> String {
        let e = hsam_eval::EpisodeMetrics {
            seed: 0,
            outcome: hsam_eval::Outcome::Success,
            allocation_score: a,
            social_score: s,
            time_efficiency: 1.0,
            discomfort_frequency: 0.0,
            discomfort_severity: 0.0,
            collisions: 0,
            collisions_by_kind: Default::default(),
            time: 1.0,
            path_length: 1.0,
            min_human_distance: None,
            team_return: 0.0,
        };
        hsam_eval::report::summary_json(&[hsam_eval::Summary::of("hyper-samarl", "tiny", &[e])]).unwrap()
    }

    #[test]
    fn validation_plays_finished_snapshots_from_its_first_step_once_and_marks_the_best() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "c.toml", hsam_eval::SHIPPED_CONFIGS[3].1);
        let body = "out = \"runs\"\njobs = 1\n[[run]]\nname = \"a\"\nconfig = \"c.toml\"\nmethod = \"hyper-samarl\"\nseed = 1\nsteps = 100\nsnapshots = true\nvalidate = 8\nvalidate_from = 20\n";
        let plan = Plan::load(&write(dir.path(), "p.toml", body)).unwrap();
        let run = &plan.runs[0];
        assert_eq!(pending(run).unwrap(), Vec::new(), "no run directory yet");
        // Snapshots at 0, 20, 40 and 60 env steps; 60's is still being written (no checkpoint.json yet).
        for steps in [0, 20, 40, 60] {
            let snap = crate::train_cmd::snapshot_dir(&run.dir, steps);
            std::fs::create_dir_all(&snap).unwrap();
            std::fs::write(snap.join("checkpoint.safetensors"), b"w").unwrap();
            if steps < 60 {
                std::fs::write(snap.join("checkpoint.json"), b"{}").unwrap();
            }
        }
        std::fs::create_dir_all(run.dir.join("snapshots/notes")).unwrap();
        assert!(write_validation_csv(&run.dir, 8).unwrap().is_none());
        assert!(!run.dir.join("validation.csv").exists(), "nothing played: no file");
        let steps = |v: Vec<(u64, PathBuf)>| v.into_iter().map(|(s, _)| s).collect::<Vec<_>>();
        assert_eq!(steps(pending(run).unwrap()), [20, 40]);
        let v = run.validate.unwrap();
        let (s20, snap20) = pending(run).unwrap().remove(0);
        assert_eq!(
            eval_args(run, v, s20, &snap20).join(" "),
            format!(
                "eval --checkpoint {} --split validation --episodes 8 --threads 1 --quiet --out {}",
                snap20.display(),
                run.dir.join("validation-8-0000020").display()
            )
        );
        // 20 played (results.json first, episodes.csv last, as hsam eval writes them); 40 only begun.
        let out20 = validation_dir(&run.dir, 8, 20);
        std::fs::create_dir_all(&out20).unwrap();
        std::fs::write(out20.join("results.json"), results_json(80.0, 60.0)).unwrap();
        assert_eq!(steps(pending(run).unwrap()), [20, 40], "no episodes.csv: not finished");
        std::fs::write(out20.join("episodes.csv"), b"").unwrap();
        assert_eq!(steps(pending(run).unwrap()), [40]);
        // An evaluation on another scenario count, and one played by hand before validate_from, count as played at theirs.
        let by_hand = run.dir.join("validation-8-0");
        std::fs::create_dir_all(&by_hand).unwrap();
        std::fs::write(by_hand.join("results.json"), results_json(90.0, 55.0)).unwrap();
        let other = validation_dir(&run.dir, 200, 40);
        std::fs::create_dir_all(&other).unwrap();
        std::fs::write(other.join("results.json"), results_json(99.0, 99.0)).unwrap();
        let best = write_validation_csv(&run.dir, 8).unwrap().unwrap();
        assert_eq!(best.steps, 0, "90 + 55 beats 80 + 60");
        let csv = std::fs::read_to_string(run.dir.join("validation.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3, "{csv}");
        assert!(lines[0].starts_with("env_steps,episodes,allocation_score,") && lines[0].ends_with(",best"), "{csv}");
        assert!(lines[1].starts_with("0,1,90.0,") && lines[1].ends_with(",true"), "{csv}");
        assert!(lines[2].starts_with("20,1,80.0,") && lines[2].ends_with(",false"), "{csv}");
        assert_eq!(describe_validation(run).unwrap().unwrap(), "validation on 8 scenarios: 2 played, 1 to play; best 0 (AS 90.0, SS 55.0)");
        // A finished evaluation named by hand (unpadded) counts as played.
        std::fs::create_dir_all(run.dir.join("validation-8-40")).unwrap();
        std::fs::write(run.dir.join("validation-8-40/episodes.csv"), b"").unwrap();
        assert_eq!(pending(run).unwrap(), Vec::new());
        // A file that is not one evaluation's row is named.
        std::fs::write(out20.join("results.json"), "[]").unwrap();
        let err = format!("{:#}", played(&run.dir, 8).unwrap_err());
        assert!(err.contains("validation-8-0000020/results.json") && err.contains("found 0"), "{err}");
    }
}
