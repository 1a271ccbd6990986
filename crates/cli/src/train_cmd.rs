//! `hsam train`: MAPPO training with a progress bar, a CSV log, periodic
//! validation and atomic checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use hsam_eval::{Split, Summary, evaluate_serial, scenario_seeds};
use hsam_policy::LearnedMethod;
use hsam_train::{ActionMode, IterationStats, LearnedController, TrainError, Trainer};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tch::Device;

use crate::files::{Experiment, read_checkpoint, read_checkpoint_meta, write_atomic, write_checkpoint};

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
    /// Environment steps to train to (overrides [train] total_steps).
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
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// One row of train_log.csv.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct LogRow {
    pub iteration: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub mean_return: f64,
    pub val_allocation_score: Option<f64>,
    pub val_social_score: Option<f64>,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub explained_variance: f64,
    pub sps: f64,
    pub rollout_s: f64,
    pub update_s: f64,
}

fn csv_of(rows: &[LogRow]) -> Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("train log: {}", e.error()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

fn read_log(path: &std::path::Path, up_to: u64) -> Result<Vec<LogRow>> {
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

fn validate(t: &Trainer, episodes: usize) -> Result<Summary> {
    let seeds = scenario_seeds(Split::Validation, t.seed, episodes);
    let eps = evaluate_serial(&t.sim, || LearnedController::new(&t.net, ActionMode::Deterministic, t.device), &seeds, &|| {})?;
    Ok(Summary::of(t.method.name(), &t.sim.name, &eps))
}

pub fn train(a: TrainArgs) -> Result<()> {
    let device = a.device.device()?;
    let (mut t, out) = match &a.resume {
        Some(dir) => {
            let (meta, tensors) = read_checkpoint(dir)?;
            let t = Trainer::resume(&meta, &tensors, device).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            (t, dir.clone())
        }
        None => {
            let (Some(config), Some(method), Some(out)) = (&a.config, a.method, &a.out) else {
                bail!("--config, --method and --out are required without --resume");
            };
            let exp = Experiment::load(config)?;
            (Trainer::new(exp.sim, exp.policy, exp.train, method, a.seed, device)?, out.clone())
        }
    };
    if let Some(n) = a.threads {
        if n < 1 {
            bail!("--threads: expected at least 1, got {n}");
        }
        t.train.threads = n;
        tch::set_num_threads(n);
    }
    if let Some(steps) = a.steps {
        if steps == 0 {
            bail!("--steps: expected at least 1 environment step, got 0");
        }
        t.train.total_steps = steps;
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
        let mut row = LogRow {
            iteration: s.iteration,
            env_steps: s.env_steps,
            episodes: s.episodes,
            mean_return: s.mean_return,
            val_allocation_score: None,
            val_social_score: None,
            policy_loss: s.policy_loss,
            value_loss: s.value_loss,
            entropy: s.entropy,
            approx_kl: s.approx_kl,
            clipfrac: s.clipfrac,
            explained_variance: s.explained_variance,
            sps: s.sps,
            rollout_s: s.rollout_s,
            update_s: s.update_s,
        };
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
            write_checkpoint(&out, &t.checkpoint_meta(), &t.tensors())?;
            // Fresh episodes after every checkpoint: a resumed run continues identically.
            t.restart_episodes()?;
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
    Sps,
}

impl Metric {
    fn pick(self, r: &LogRow) -> Option<f64> {
        match self {
            Metric::MeanReturn => Some(r.mean_return),
            Metric::ValAllocationScore => r.val_allocation_score,
            Metric::ValSocialScore => r.val_social_score,
            Metric::Entropy => Some(r.entropy),
            Metric::ApproxKl => Some(r.approx_kl),
            Metric::ExplainedVariance => Some(r.explained_variance),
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
            Metric::ExplainedVariance => "explained variance",
            Metric::Sps => "env steps / s",
        }
    }
}

#[derive(Args)]
pub struct PlotArgs {
    /// Training run directories (train_log.csv, checkpoint.json); runs of one method form a band.
    #[arg(required = true, value_name = "DIR")]
    runs: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "mean-return")]
    metric: Metric,
    /// Output PNG; the SVG is written beside it.
    #[arg(long, default_value = "out/learning_curve.png")]
    out: PathBuf,
}

pub fn plot(a: PlotArgs) -> Result<()> {
    let mut curves: Vec<hsam_render::plot::Curve> = Vec::new();
    for dir in &a.runs {
        let rows = read_log(&dir.join("train_log.csv"), u64::MAX)?;
        if rows.is_empty() {
            bail!("{}: no training log rows", dir.join("train_log.csv").display());
        }
        let label = match read_checkpoint_meta(dir) {
            Ok(meta) => format!("{} on {}", meta.state.method.label(), meta.sim.name),
            Err(_) => dir.display().to_string(),
        };
        let run: Vec<(f64, f64)> = rows.iter().filter_map(|r| a.metric.pick(r).map(|v| (r.env_steps as f64, v))).collect();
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
