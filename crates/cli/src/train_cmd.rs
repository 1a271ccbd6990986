//! `hsam train`: MAPPO training with a progress bar, a CSV log, periodic
//! validation and atomic checkpoints.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use hsam_eval::{Split, Summary, evaluate_lockstep, scenario_seeds};
use hsam_policy::LearnedMethod;
use hsam_train::{ActionMode, CheckpointMeta, IterationStats, LearnedController, TrainError, Trainer};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tch::Device;

use crate::files::{Experiment, RunLock, checkpoint_paths, read_checkpoint, read_checkpoint_meta, write_atomic, write_checkpoint};
use crate::settings::settings;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    Cpu,
    Cuda,
}

/// The build links libtorch's CPU libraries only (scripts/with-libtorch), so
/// CUDA support has to be loaded at run time: `libtorch_cuda.so` from the
/// library path (on a GPU machine: its own PyTorch 2.11.0's `torch/lib`).
pub fn load_libtorch_cuda() -> Result<()> {
    let name = c"libtorch_cuda.so";
    // SAFETY: dlopen with a valid NUL-terminated name; the handle is kept
    // for the life of the process (never closed), as libtorch expects.
    let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if handle.is_null() {
        // SAFETY: dlerror returns a thread-local C string or null.
        let why = unsafe {
            let e = libc::dlerror();
            if e.is_null() { "unknown error".to_string() } else { std::ffi::CStr::from_ptr(e).to_string_lossy().into_owned() }
        };
        bail!("--device cuda: cannot load libtorch_cuda.so ({why}); put a PyTorch 2.11.0 torch/lib with CUDA on LD_LIBRARY_PATH");
    }
    Ok(())
}

impl DeviceArg {
    pub fn device(self) -> Result<Device> {
        match self {
            DeviceArg::Cpu => Ok(Device::Cpu),
            DeviceArg::Cuda => {
                load_libtorch_cuda()?;
                if tch::Cuda::is_available() {
                    Ok(Device::Cuda(0))
                } else {
                    bail!("--device cuda: libtorch_cuda.so loaded, but libtorch sees no CUDA device on this machine")
                }
            }
        }
    }
}

#[derive(Args)]
pub struct TrainArgs {
    /// Experiment file ([sim], optional [policy] and [train]); not with --resume.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// hyper-samarl, mlp-samarl or rta-samarl; not with --resume.
    #[arg(long, value_parser = |s: &str| s.parse::<LearnedMethod>(), required_unless_present = "resume")]
    method: Option<LearnedMethod>,
    /// Seed of the run: weights, training scenarios, actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Environment steps to train to (overrides [train] total_steps); 0 with
    /// --init imitate:METHOD keeps the cloned networks as they are (no MAPPO).
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
    /// Output directory: train_log.csv, checkpoint.{safetensors,json}.
    #[arg(long, value_name = "DIR", required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Continue the run saved in DIR (writes there too).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "method"])]
    resume: Option<PathBuf>,
    /// libtorch threads (overrides [train] threads).
    #[arg(long)]
    threads: Option<i32>,
    /// How the networks start: `scratch` (the paper's recipe) or
    /// `imitate:METHOD` (behaviour cloning of a classical method, e.g.
    /// imitate:greedy-orca, then MAPPO); not with --resume.
    #[arg(long, value_parser = parse_init, default_value = "scratch", conflicts_with = "resume")]
    init: Init,
    /// Demonstration episodes for --init imitate:METHOD (overrides [train.imitation] episodes).
    #[arg(long)]
    demos: Option<usize>,
    /// At every checkpoint, also keep the policy as it is then (weights and
    /// configs, what `hsam export` writes) in DIR/snapshots/<env steps, 10
    /// digits>/, to choose an iteration on validation scenarios
    /// (`hsam eval --checkpoint DIR/snapshots/… --split validation`).
    #[arg(long)]
    snapshots: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// How a fresh run's networks start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Init {
    Scratch,
    Imitate(hsam_baselines::Method),
}

/// The spelling `parse_init` reads.
impl std::fmt::Display for Init {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Init::Scratch => f.write_str("scratch"),
            Init::Imitate(m) => write!(f, "imitate:{}", m.name()),
        }
    }
}

pub fn parse_init(s: &str) -> Result<Init, String> {
    match s.split_once(':') {
        None if s == "scratch" => Ok(Init::Scratch),
        Some(("imitate", m)) => m.parse().map(Init::Imitate).map_err(|e| format!("{e}")),
        _ => Err(format!("expected `scratch` or `imitate:METHOD` (e.g. imitate:greedy-orca), got `{s}`")),
    }
}

/// One row of train_log.csv: the local level's PPO diagnostics under their
/// CleanRL names, the macro level's with a `macro_` prefix. Columns added
/// after the first logs (Option, empty when absent) keep old logs readable.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct LogRow {
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    #[serde(default)]
    pub episodes_ended: Option<u64>,
    pub mean_return: f64,
    pub val_allocation_score: Option<f64>,
    pub val_social_score: Option<f64>,
    #[serde(default)]
    pub local_std: Option<f64>,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub explained_variance: f64,
    #[serde(default)]
    pub macro_policy_loss: Option<f64>,
    #[serde(default)]
    pub macro_value_loss: Option<f64>,
    #[serde(default)]
    pub macro_entropy: Option<f64>,
    #[serde(default)]
    pub macro_approx_kl: Option<f64>,
    #[serde(default)]
    pub macro_clipfrac: Option<f64>,
    #[serde(default)]
    pub macro_explained_variance: Option<f64>,
    #[serde(default)]
    pub macro_samples: Option<usize>,
    /// The local critic's explained variance for the macro returns at the decision states.
    #[serde(default)]
    pub macro_explained_variance_by_local: Option<f64>,
    pub sps: f64,
    pub rollout_s: f64,
    pub update_s: f64,
    /// The diffusion's iterations per rollout step, mean and max (empty for MLP-SAMARL).
    #[serde(default)]
    pub diffusion_iterations: Option<f64>,
    #[serde(default)]
    pub diffusion_iterations_max: Option<u64>,
    /// `[train.guide]`'s weight and term (empty without a guide).
    #[serde(default)]
    pub guide_weight: Option<f64>,
    #[serde(default)]
    pub guide_loss: Option<f64>,
}

impl LogRow {
    pub fn of(s: &IterationStats) -> Self {
        let m = &s.macro_level;
        let has_macro = s.macro_samples > 0;
        let opt = |v: f64| has_macro.then_some(v);
        Self {
            iteration: s.iteration,
            env_steps: s.env_steps,
            episodes: s.episodes,
            episodes_ended: Some(s.episodes_ended),
            mean_return: s.mean_return,
            val_allocation_score: None,
            val_social_score: None,
            local_std: Some(s.local_std),
            policy_loss: s.local.policy_loss,
            value_loss: s.local.value_loss,
            entropy: s.local.entropy,
            approx_kl: s.local.approx_kl,
            clipfrac: s.local.clipfrac,
            explained_variance: s.local.explained_variance,
            macro_policy_loss: opt(m.policy_loss),
            macro_value_loss: opt(m.value_loss),
            macro_entropy: opt(m.entropy),
            macro_approx_kl: opt(m.approx_kl),
            macro_clipfrac: opt(m.clipfrac),
            macro_explained_variance: opt(m.explained_variance),
            macro_samples: Some(s.macro_samples),
            macro_explained_variance_by_local: opt(s.macro_explained_variance_by_local),
            sps: s.sps,
            rollout_s: s.rollout_s,
            update_s: s.update_s,
            diffusion_iterations: s.diffusion_iterations.mean(),
            diffusion_iterations_max: s.diffusion_iterations.mean().map(|_| s.diffusion_iterations.max),
            guide_weight: s.guide_weight,
            guide_loss: s.guide_loss,
        }
    }
}

fn csv_of(rows: &[LogRow]) -> Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("train log: {}", e.error()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

pub fn read_log(path: &std::path::Path, up_to: u64) -> Result<Vec<LogRow>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r = csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = Vec::new();
    for row in r.deserialize() {
        let row: LogRow = row.with_context(|| format!("{}: malformed row", path.display()))?;
        if row.iteration <= up_to {
            rows.push(row);
        }
    }
    Ok(rows)
}

pub fn validate(t: &Trainer, episodes: usize) -> Result<Summary> {
    let seeds = scenario_seeds(Split::Validation, t.seed, episodes);
    // All validation episodes in lockstep: one inference call per step for all of them.
    let mut ctrl = LearnedController::new(&t.net, ActionMode::Deterministic, t.device).with_local(t.train.local());
    let eps = evaluate_lockstep(&t.sim, &mut ctrl, &seeds, episodes, &|| {})?;
    Ok(Summary::of(t.method.name(), &t.sim.name, &eps))
}

pub fn train(a: TrainArgs) -> Result<()> {
    let device = a.device.device()?;
    // Flags are checked before any work (a warm start can take an hour).
    if a.threads.is_some_and(|n| n < 1) {
        bail!("--threads: expected at least 1, got {}", a.threads.unwrap_or(0));
    }
    if a.steps == Some(0) && !(matches!(a.init, Init::Imitate(_)) && a.resume.is_none()) {
        bail!("--steps: expected at least 1 environment step, got 0 (0 only with --init imitate:METHOD: the cloned networks, no MAPPO)");
    }
    if a.demos == Some(0) {
        bail!("--demos: expected at least 1 episode, got 0");
    }
    // One writer per run directory, from before the (possibly long) warm start on.
    let _lock = a.resume.as_ref().or(a.out.as_ref()).map(|dir| RunLock::acquire(dir)).transpose()?;
    let (mut t, out) = match &a.resume {
        Some(dir) => {
            let (mut meta, tensors) = read_checkpoint(dir)?;
            if !tensors.iter().any(|(n, _)| !n.starts_with(hsam_train::MODEL_PREFIX)) {
                bail!(
                    "{}: a policy exported for shipping (weights only, `hsam export`): it can be evaluated and rendered, not resumed",
                    dir.display()
                );
            }
            if let Some(n) = a.threads {
                meta.train.threads = n;
            }
            let t = Trainer::resume(&meta, &tensors, device).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            (t, dir.clone())
        }
        None => {
            let (Some(config), Some(method), Some(out)) = (&a.config, a.method, &a.out) else {
                bail!("--config, --method and --out are required without --resume");
            };
            let mut exp = Experiment::load(config)?;
            // --threads from the start (Trainer::new applies it): the warm start runs at it too.
            if let Some(n) = a.threads {
                exp.train.threads = n;
            }
            let baselines = exp.baselines.clone();
            let mut t = Trainer::new(exp.sim, exp.policy, exp.train, method, a.seed, device)?;
            if let Init::Imitate(demonstrator) = a.init {
                if let Some(n) = a.demos {
                    t.train.imitation.episodes = n;
                }
                let cfg = t.train.imitation.clone();
                if !a.quiet {
                    eprintln!("imitation: {} demonstration episodes of {} ...", cfg.episodes, demonstrator.name());
                }
                let show = |x: Option<f64>| x.map_or_else(|| "n/a".to_string(), |v| format!("{v:.3}"));
                let report = t.warm_start(&baselines, demonstrator, &cfg, &mut |round, r| {
                    let what = if round == 0 { format!("imitation of {}", r.demonstrator) } else { format!("DAgger round {round}") };
                    eprintln!(
                        "{what}: {} robot-steps, {} epochs, held-out macro agreement {}, velocity error {} m/s ({} m/s on the {} of steps within {} m of someone), critic EV {} ({:.0} s)",
                        r.robot_steps,
                        r.epochs,
                        show(r.macro_agreement),
                        show(r.local_velocity_error),
                        show(r.near_velocity_error),
                        show(r.near_share),
                        hsam_train::imitate::NEAR_CLEARANCE,
                        show(r.local_explained_variance),
                        r.seconds
                    );
                })?;
                t.imitation = Some(report);
            }
            (t, out.clone())
        }
    };
    if let Some(steps) = a.steps {
        t.train.total_steps = steps;
    }
    if t.iteration == 0 && t.imitation.is_some() && a.resume.is_none() {
        // The clone is saved at once (a kill during MAPPO's first iterations keeps the
        // warm start); with `--steps 0` it is the run's result.
        let (meta, tensors) = (t.checkpoint_meta(), t.tensors());
        write_checkpoint(&out, &meta, &tensors)?;
        if a.snapshots {
            let (meta, weights) = policy_only(meta, tensors);
            write_checkpoint(&snapshot_dir(&out, 0), &meta, &weights)?;
        }
    }
    let log_path = out.join("train_log.csv");
    let mut rows = read_log(&log_path, t.iteration)?;
    let total = t.train.total_steps;
    let bar = if a.quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} env steps, eta {eta} {msg}")
            .map_err(|e| anyhow::anyhow!("progress bar template: {e}"))?
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("{} {}", t.method.name(), t.sim.name));
    bar.set_position(t.env_steps.min(total));
    while t.env_steps < total {
        let s: IterationStats = match t.iterate() {
            Ok(s) => s,
            Err(e @ TrainError::NonFinite { .. }) => {
                bar.abandon();
                bail!("{e} ({})", out.join("checkpoint.json").display());
            }
            Err(e) => return Err(e.into()),
        };
        let mut row = LogRow::of(&s);
        let last = t.env_steps >= total;
        if s.iteration.is_multiple_of(t.train.validate_every) || last {
            let v = validate(&t, t.train.validation_episodes)?;
            row.val_allocation_score = Some(v.allocation_score.mean);
            row.val_social_score = Some(v.social_score.mean);
        }
        bar.set_position(t.env_steps.min(total));
        bar.set_message(format!(
            "{:.0} sps, return {:.1}{}",
            s.sps,
            s.mean_return,
            row.val_allocation_score.map_or(String::new(), |a| format!(", val AS {a:.0}"))
        ));
        rows.push(row);
        write_atomic(&log_path, csv_of(&rows)?.as_bytes())?;
        if s.iteration.is_multiple_of(t.train.checkpoint_every) || last {
            // The episodes in progress are saved too: they go on, here and after --resume.
            let (meta, tensors) = (t.checkpoint_meta(), t.tensors());
            write_checkpoint(&out, &meta, &tensors)?;
            if a.snapshots {
                let (meta, weights) = policy_only(meta, tensors);
                write_checkpoint(&snapshot_dir(&out, t.env_steps), &meta, &weights)?;
            }
        }
    }
    bar.finish_and_clear();
    eprintln!("{} on {}: {} env steps, {} iterations; wrote {}", t.method.name(), t.sim.name, t.env_steps, t.iteration, out.display());
    Ok(())
}

/// What `hsam plot` draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Metric {
    MeanReturn,
    ValAllocationScore,
    ValSocialScore,
    Entropy,
    ApproxKl,
    ExplainedVariance,
    MacroExplainedVariance,
    LocalStd,
    /// `[train.guide]`'s term (runs without a guide have no points).
    GuideLoss,
    Sps,
}

/// The lowest explained variance a curve shows (any value below 0 is already worse than predicting the mean).
const EV_FLOOR: f64 = -1.0;

impl Metric {
    fn pick(self, r: &LogRow) -> Option<f64> {
        match self {
            Metric::MeanReturn => Some(r.mean_return),
            Metric::ValAllocationScore => r.val_allocation_score,
            Metric::ValSocialScore => r.val_social_score,
            Metric::Entropy => Some(r.entropy),
            Metric::ApproxKl => Some(r.approx_kl),
            // Explained variance is unbounded below (−60 in a critic's first
            // iterations would flatten everything else): drawn at −1 there, as
            // the axis label says.
            Metric::ExplainedVariance => Some(r.explained_variance.max(EV_FLOOR)),
            Metric::MacroExplainedVariance => r.macro_explained_variance.map(|v| v.max(EV_FLOOR)),
            Metric::LocalStd => r.local_std,
            Metric::GuideLoss => r.guide_loss,
            Metric::Sps => Some(r.sps),
        }
    }
    fn label(self) -> &'static str {
        match self {
            Metric::MeanReturn => "mean team return (last 100 episodes)",
            Metric::ValAllocationScore => "validation allocation score",
            Metric::ValSocialScore => "validation social score",
            Metric::Entropy => "policy entropy",
            Metric::ApproxKl => "approx. KL",
            Metric::ExplainedVariance => "explained variance (local critic; below −1 drawn at −1)",
            Metric::MacroExplainedVariance => "explained variance (macro critic; below −1 drawn at −1)",
            Metric::LocalStd => "local-action std (m/s)",
            Metric::GuideLoss => "guide term: |mean − ORCA velocity|² / v_pref²",
            Metric::Sps => "env steps / s",
        }
    }
}

#[derive(Args)]
pub struct ExportArgs {
    /// A training run's directory (checkpoint.{safetensors,json}).
    #[arg(long, value_name = "DIR")]
    checkpoint: PathBuf,
    /// Where the policy goes: checkpoint.{safetensors,json} with the weights only.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Where `train --snapshots` keeps the policy of `env_steps`.
pub fn snapshot_dir(run: &Path, env_steps: u64) -> PathBuf {
    run.join("snapshots").join(format!("{env_steps:010}"))
}

/// A checkpoint reduced to the policy: the network's weights and the
/// configs, without Adam's moments or the episodes in progress.
fn policy_only(mut meta: CheckpointMeta, tensors: Vec<(String, tch::Tensor)>) -> (CheckpointMeta, Vec<(String, tch::Tensor)>) {
    meta.state.open_episodes.clear();
    meta.state.recent_returns.clear();
    meta.state.adam_steps = 0;
    (meta, tensors.into_iter().filter(|(n, _)| n.starts_with(hsam_train::MODEL_PREFIX)).collect())
}

/// A trained policy to ship: [`policy_only`] (a third of the tensors, a
/// few kB of JSON). `eval`, `render` and `reproduce` load it like a run;
/// `train --resume` refuses it.
pub fn export(a: ExportArgs) -> Result<()> {
    export_policy(&a.checkpoint, &a.out)
}

/// [`policy_only`] of the checkpoint in `from`, written to `to` (checked to
/// load as a policy first).
pub fn export_policy(from: &Path, to: &Path) -> Result<()> {
    let (meta, tensors) = read_checkpoint(from)?;
    hsam_train::LoadedPolicy::new(meta.clone(), &tensors, tch::Device::Cpu).map_err(|e| anyhow::anyhow!("{}: {e}", from.display()))?;
    let (meta, weights) = policy_only(meta, tensors);
    write_checkpoint(to, &meta, &weights)?;
    eprintln!("{}: {} weight tensors and the configs of {} -> {}", meta.state.method.name(), weights.len(), from.display(), to.display());
    Ok(())
}

#[derive(Args)]
pub struct PlotArgs {
    /// Training run directories (train_log.csv, checkpoint.json; the log up to the checkpoint's iteration); runs that differ only in their seed form a band (the legend names the settings in which the others differ).
    #[arg(required = true, value_name = "DIR")]
    runs: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "mean-return")]
    metric: Metric,
    /// Output PNG; the SVG is written beside it.
    #[arg(long, default_value = "out/learning_curve.png")]
    out: PathBuf,
}

pub fn plot(a: PlotArgs) -> Result<()> {
    let (mut keys, mut runs) = (Vec::new(), Vec::new());
    for dir in &a.runs {
        // Rows past the checkpoint are iterations a resume would train again (it drops them), so
        // the curve ends at the checkpoint: the same figure from a running run's directory as from
        // its commit. A directory without checkpoint.json is plotted whole; an unreadable one is an error.
        let meta = if checkpoint_paths(dir).1.exists() { Some(read_checkpoint_meta(dir)?) } else { None };
        let up_to = meta.as_ref().map_or(u64::MAX, |m| m.state.iteration);
        let rows = read_log(&dir.join("train_log.csv"), up_to)?;
        if rows.is_empty() {
            bail!("{}: no training log rows", dir.join("train_log.csv").display());
        }
        let key = match meta {
            Some(meta) => {
                let meta = meta.upgraded().map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
                let init = meta.state.imitation.as_ref().map_or(String::new(), |r| format!(", warm start: {}", r.demonstrator));
                let group = format!("{} on {}", meta.state.method.label(), meta.sim.name);
                RunKey { base: format!("{group}{init}"), group, settings: settings(&meta.sim, &meta.policy, &meta.train)? }
            }
            None => RunKey { base: dir.display().to_string(), group: dir.display().to_string(), settings: BTreeMap::new() },
        };
        let run: Vec<(f64, f64)> = rows.iter().filter_map(|r| a.metric.pick(r).map(|v| (r.env_steps as f64, v))).collect();
        keys.push(key);
        runs.push(run);
    }
    let mut curves: Vec<hsam_render::plot::Curve> = Vec::new();
    for (label, run) in curve_labels(&keys).into_iter().zip(runs) {
        match curves.iter_mut().find(|c| c.label == label) {
            Some(c) => c.runs.push(run),
            None => curves.push(hsam_render::plot::Curve { label, runs: vec![run] }),
        }
    }
    let title = format!("Learning curves: {}", a.metric.label());
    let png = hsam_render::plot::png(&curves, &title, a.metric.label(), (900, 560))?;
    write_atomic(&a.out, &png)?;
    let svg_path = a.out.with_extension("svg");
    write_atomic(&svg_path, hsam_render::plot::svg(&curves, &title, a.metric.label(), (900, 560))?.as_bytes())?;
    eprintln!("wrote {} and {}", a.out.display(), svg_path.display());
    Ok(())
}

/// What a run's legend label is made of: `base` = method, config and warm
/// start; `group` = method and config; the run's settings.
struct RunKey {
    base: String,
    group: String,
    settings: BTreeMap<String, String>,
}

/// The settings of a warm start (`[train.imitation]`): they mean something
/// only beside runs with the same warm start.
const WARM_START_SETTINGS: &str = "train.imitation.";

/// Legend labels: each run's base label (method, config, warm start) plus
/// every setting that is not the same for all runs of that method and config
/// (the warm start's own settings: for all runs of that base label), so that
/// runs form one band exactly when they differ in nothing but the seed (e.g.
/// world- and target-axes runs of one method and config are two curves), and
/// a run is told apart from its method's other runs by what differs even
/// where its warm start already separates it.
fn curve_labels(runs: &[RunKey]) -> Vec<String> {
    runs.iter()
        .map(|run| {
            let beside = |other: &&RunKey, k: &str| {
                if k.starts_with(WARM_START_SETTINGS) { other.base == run.base } else { other.group == run.group }
            };
            let differing: Vec<String> = run
                .settings
                .iter()
                .filter(|(k, v)| runs.iter().filter(|other| beside(other, k)).any(|other| other.settings.get(*k) != Some(*v)))
                .map(|(k, v)| format!("{k} = {v}"))
                .collect();
            if differing.is_empty() { run.base.clone() } else { format!("{} ({})", run.base, differing.join(", ")) }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(base: &str, pairs: &[(&str, &str)]) -> RunKey {
        let group = base.split(", warm start").next().unwrap_or(base).to_string();
        RunKey { base: base.to_string(), group, settings: pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect() }
    }

    #[test]
    fn runs_form_one_band_exactly_when_their_settings_agree() {
        let runs = [
            run("Hyper-SAMARL on 3r5h10p", &[("policy.axes", "world"), ("train.anneal_lr", "false")]),
            run("Hyper-SAMARL on 3r5h10p", &[("policy.axes", "target"), ("train.anneal_lr", "false")]),
            run("Hyper-SAMARL on 3r5h10p", &[("policy.axes", "world"), ("train.anneal_lr", "false")]),
            run("MLP-SAMARL on 3r5h10p", &[("policy.axes", "target"), ("train.anneal_lr", "true")]),
            run("MLP-SAMARL on 3r5h10p", &[("policy.axes", "target"), ("train.anneal_lr", "true")]),
        ];
        let labels = curve_labels(&runs);
        assert_eq!(labels[0], "Hyper-SAMARL on 3r5h10p (policy.axes = world)");
        assert_eq!(labels[1], "Hyper-SAMARL on 3r5h10p (policy.axes = target)");
        assert_eq!(labels[2], labels[0]);
        assert_eq!(labels[3], "MLP-SAMARL on 3r5h10p", "settings shared by every run of a base label are not repeated");
        assert_eq!(labels[4], labels[3]);
    }

    #[test]
    fn a_setting_only_one_run_has_still_tells_it_apart() {
        let runs = [run("m on c", &[("a", "1")]), run("m on c", &[("a", "1"), ("b", "2")])];
        let labels = curve_labels(&runs);
        assert_ne!(labels[0], labels[1]);
        assert_eq!(labels[1], "m on c (b = 2)");
    }

    #[test]
    fn a_warm_started_run_and_a_scratch_run_both_name_what_else_differs() {
        let runs = [
            run("RTA-SAMARL on 3r5h10p, warm start: rta-orca", &[("policy.axes", "world"), ("train.imitation.episodes", "30")]),
            run("RTA-SAMARL on 3r5h10p", &[("policy.axes", "target"), ("train.imitation.episodes", "200")]),
            run("MLP-SAMARL on 3r5h10p", &[("policy.axes", "world")]),
            run("MLP-SAMARL on 3r5h10p, warm start: greedy-orca", &[("policy.axes", "world"), ("train.imitation.episodes", "30")]),
            run("MLP-SAMARL on 3r5h10p, warm start: greedy-orca", &[("policy.axes", "world"), ("train.imitation.episodes", "60")]),
        ];
        let labels = curve_labels(&runs);
        assert_eq!(labels[0], "RTA-SAMARL on 3r5h10p, warm start: rta-orca (policy.axes = world)");
        assert_eq!(
            labels[1], "RTA-SAMARL on 3r5h10p (policy.axes = target)",
            "the scratch run names its axes though its base label is its own"
        );
        assert_eq!(labels[2], "MLP-SAMARL on 3r5h10p", "another method's settings do not count");
        assert_eq!(
            labels[3], "MLP-SAMARL on 3r5h10p, warm start: greedy-orca (train.imitation.episodes = 30)",
            "beside the same warm start"
        );
        assert_eq!(labels[4], "MLP-SAMARL on 3r5h10p, warm start: greedy-orca (train.imitation.episodes = 60)");
    }
}
