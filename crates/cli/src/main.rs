//! `hsam`: the command line of hyper-samarl. The only crate that reads files
//! and parses flags; everything else is library code.

mod bench;
mod files;
mod learn_bench;
mod train_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use hsam_baselines::Method;
use hsam_eval::{Split, Summary, report, scenario_seed, scenario_seeds};
use indicatif::{ProgressBar, ProgressStyle};

use files::{Experiment, peak_rss_mib, write_atomic};

#[derive(Parser)]
#[command(name = "hsam", version, about = "Multi-robot task allocation and social navigation: simulator, baselines, evaluation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate methods on test scenarios and print the paper's Table I.
    Eval(EvalArgs),
    /// Animate one episode (GIF) and draw its whole trajectory (SVG).
    Render(RenderArgs),
    /// Benchmarks (see BENCHMARKS.md).
    Bench(BenchArgs),
    /// Parse and validate config files; print the resolved values.
    CheckConfig(CheckArgs),
    /// Train a learned method with MAPPO.
    Train(train_cmd::TrainArgs),
    /// Draw learning curves of training runs (PNG and SVG).
    Plot(train_cmd::PlotArgs),
    /// Write a trained policy to ship: its weights and configs, no optimizer state or episodes.
    Export(train_cmd::ExportArgs),
}

fn episode_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("expected an episode count of at least 1, got 0".to_string()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a positive whole number of episodes, got {s:?}")),
    }
}

fn thread_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("expected at least 1 thread, got 0".to_string()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a positive whole number of threads, got {s:?}")),
    }
}

#[derive(Args)]
struct EvalArgs {
    /// Experiment file (repeatable); default: the three shipped paper configs.
    #[arg(long = "config", value_name = "FILE")]
    configs: Vec<PathBuf>,
    /// Method (repeatable): rta-orca, rta-astar, greedy-orca, greedy-astar, hungarian-orca; default: all.
    #[arg(long = "method", value_name = "METHOD")]
    methods: Vec<Method>,
    /// Test episodes per method and config (the paper uses 500).
    #[arg(long, default_value = "500", value_parser = episode_count)]
    episodes: usize,
    /// Base seed of the test scenarios (test seeds never overlap training seeds).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores); results do not depend on it.
    #[arg(long, value_parser = thread_count)]
    threads: Option<usize>,
    /// Write report.md, results.csv, results.json and episodes.csv here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// A trained run's directory (repeatable): adds its method's row. With
    /// checkpoints and no --method, only they are evaluated; without --config,
    /// on each checkpoint's own config.
    #[arg(long = "checkpoint", value_name = "DIR")]
    checkpoints: Vec<PathBuf>,
    /// Which scenarios: `test` (reported results) or `validation` (for
    /// choosing hyper-parameters; never choose them on test scenarios).
    #[arg(long, value_enum, default_value = "test")]
    split: SplitArg,
    /// Also evaluate each Hyper-SAMARL / RTA-SAMARL checkpoint with a part
    /// removed at inference (`hypergraph`: G* zeroed, the heads read X_ST
    /// alone) and print the drop in AS and SS.
    #[arg(long, value_enum)]
    ablate: Option<Ablation>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SplitArg {
    Test,
    Validation,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Ablation {
    Hypergraph,
}

/// Suffix of the row key of a checkpoint evaluated with `--ablate hypergraph`.
const NO_HYPERGRAPH: &str = " (no G*)";

#[derive(Args)]
struct RenderArgs {
    /// Experiment file; default: the shipped 3r5h10p.
    #[arg(long = "config", value_name = "FILE")]
    config: Option<PathBuf>,
    /// Method to play.
    #[arg(long, default_value = "greedy-orca")]
    method: Method,
    /// Base seed of the test scenarios (as in `hsam eval`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which test episode of that base seed (0 = the first one `eval` plays).
    #[arg(long, default_value_t = 0)]
    index: u64,
    /// Output GIF; the SVG is written beside it with the extension .svg.
    #[arg(long, default_value = "out/episode.gif")]
    out: PathBuf,
    /// Image side in pixels.
    #[arg(long, default_value_t = 640)]
    size: u32,
    /// Draw every N-th step.
    #[arg(long, default_value_t = 2)]
    stride: usize,
    /// Play a trained run's policy instead of --method (on its own config unless --config).
    #[arg(long, value_name = "DIR")]
    checkpoint: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Env-steps per second on one core (rta-orca), with and without observations.
    Sim(bench::SimBenchArgs),
    /// Training throughput of the learned methods (3r5h10p by default), each available device.
    Train(bench::TrainBenchArgs),
    /// shared/bench/torch_reference.py's fixed workload on our stack (tch).
    Workload(bench::WorkloadArgs),
    /// The learning benchmark: train seeds, evaluate the final checkpoints on test scenarios.
    Learn(learn_bench::LearnBenchArgs),
}

#[derive(Args)]
struct CheckArgs {
    /// Experiment files to check.
    #[arg(required = true, value_name = "FILE")]
    files: Vec<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => eval(a),
        Command::Render(a) => render(a),
        Command::Bench(a) => match a.what {
            BenchWhat::Sim(s) => bench::sim(s),
            BenchWhat::Train(s) => bench::train(s),
            BenchWhat::Learn(s) => learn_bench::learn(s),
            BenchWhat::Workload(s) => bench::workload(s),
        },
        Command::CheckConfig(a) => check_config(a),
        Command::Train(a) => train_cmd::train(a),
        Command::Plot(a) => train_cmd::plot(a),
        Command::Export(a) => train_cmd::export(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn eval(a: EvalArgs) -> Result<()> {
    let mut policies = a.checkpoints.iter().map(|dir| files::load_policy(dir)).collect::<Result<Vec<_>>>()?;
    let exps = if a.configs.is_empty() && !policies.is_empty() {
        let mut v: Vec<Experiment> = Vec::new();
        for p in &policies {
            if !v.iter().any(|e| e.sim.name == p.meta.sim.name) {
                v.push(Experiment::of_checkpoint(&p.meta));
            }
        }
        v
    } else {
        Experiment::load_all(&a.configs)?
    };
    let methods = if a.methods.is_empty() && policies.is_empty() { Method::ALL.to_vec() } else { dedup(a.methods) };
    // Row keys of the learned methods: the method name, or name@dir when repeated.
    let learned_keys: Vec<String> = policies
        .iter()
        .zip(&a.checkpoints)
        .map(|(p, dir)| {
            let name = p.meta.state.method.name();
            if policies.iter().filter(|q| q.meta.state.method == p.meta.state.method).count() > 1 {
                format!("{name}@{}", dir.display())
            } else {
                name.to_string()
            }
        })
        .collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads.unwrap_or(0)).build().context("cannot start worker threads")?;
    let split = match a.split {
        SplitArg::Test => Split::Test,
        SplitArg::Validation => Split::Validation,
    };
    let seeds = scenario_seeds(split, a.seed, a.episodes);
    let passes = |p: &hsam_train::LoadedPolicy| {
        if a.ablate == Some(Ablation::Hypergraph) && p.meta.state.method != hsam_policy::LearnedMethod::MlpSamarl { 2 } else { 1 }
    };
    let learned_passes: usize = policies.iter().map(passes).sum();
    let total = (exps.len() * (methods.len() + learned_passes) * a.episodes) as u64;
    let bar = if a.quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(
        ProgressStyle::with_template("{prefix:>22} [{bar:30}] {pos}/{len} episodes, {per_sec}, eta {eta}")
            .map_err(|e| anyhow::anyhow!("progress bar template: {e}"))?
            .progress_chars("=> "),
    );
    let mut summaries = Vec::new();
    let mut rows = Vec::new();
    for exp in &exps {
        for &m in &methods {
            bar.set_prefix(format!("{} {}", m.name(), exp.sim.name));
            let eps = pool.install(|| hsam_eval::evaluate(&exp.sim, || m.build(&exp.baselines), &seeds, &|| bar.inc(1)))?;
            summaries.push(Summary::of(m.name(), &exp.sim.name, &eps));
            rows.extend(eps.into_iter().map(|e| (m.name().to_string(), exp.sim.name.clone(), e)));
        }
        for (p, key) in policies.iter_mut().zip(&learned_keys) {
            for pass in 0..passes(p) {
                p.net.ablate_hypergraph = pass == 1;
                let key = if pass == 1 { format!("{key}{NO_HYPERGRAPH}") } else { key.clone() };
                bar.set_prefix(format!("{key} {}", exp.sim.name));
                let eps = hsam_train::evaluate_policy(&p.net, &exp.sim, &seeds, tch::Device::Cpu, &|| bar.inc(1))?;
                summaries.push(Summary::of(&key, &exp.sim.name, &eps));
                rows.extend(eps.into_iter().map(|e| (key.clone(), exp.sim.name.clone(), e)));
            }
            p.net.ablate_hypergraph = false;
        }
    }
    let ablation_lines: Vec<String> = summaries
        .iter()
        .filter_map(|ab| {
            let base = ab.method.strip_suffix(NO_HYPERGRAPH)?;
            let full = summaries.iter().find(|s| s.method == base && s.config == ab.config)?;
            Some(format!(
                "Ablation on {}: {base} without G* changes AS by {:+.1} ({:.1} → {:.1}) and SS by {:+.1} ({:.1} → {:.1}), same {} scenarios.",
                ab.config,
                ab.allocation_score.mean - full.allocation_score.mean,
                full.allocation_score.mean,
                ab.allocation_score.mean,
                ab.social_score.mean - full.social_score.mean,
                full.social_score.mean,
                ab.social_score.mean,
                ab.episodes
            ))
        })
        .collect();
    bar.finish_and_clear();
    let label = |key: &str| {
        let (name, ablated) = key.strip_suffix(NO_HYPERGRAPH).map_or((key, false), |n| (n, true));
        let base = name.split('@').next().unwrap_or(name);
        let label = match (name.parse::<Method>(), base.parse::<hsam_policy::LearnedMethod>()) {
            (Ok(m), _) => m.label().to_string(),
            (_, Ok(l)) => name.replacen(base, l.label(), 1),
            _ => name.to_string(),
        };
        if ablated { format!("{label} without G*") } else { label }
    };
    let mut md = report::markdown(&summaries, &label);
    if split == Split::Validation {
        md.push_str("\nScenarios: the validation split (for choosing hyper-parameters), not the test split.\n");
    }
    for line in &ablation_lines {
        md.push_str(&format!("\n{line}\n"));
    }
    println!("{md}");
    if let Some(dir) = &a.out {
        let header = format!("# hsam eval\n\nCommand: `hsam eval {}`\n\n", std::env::args().skip(2).collect::<Vec<_>>().join(" "));
        write_atomic(&dir.join("report.md"), format!("{header}{md}").as_bytes())?;
        write_atomic(&dir.join("results.csv"), report::summary_csv(&summaries)?.as_bytes())?;
        write_atomic(&dir.join("results.json"), report::summary_json(&summaries)?.as_bytes())?;
        write_atomic(&dir.join("episodes.csv"), report::episodes_csv(&rows)?.as_bytes())?;
        eprintln!("wrote {}/{{report.md, results.csv, results.json, episodes.csv}}", dir.display());
    }
    if let Some(mib) = peak_rss_mib() {
        eprintln!("peak memory: {mib:.1} MiB");
    }
    Ok(())
}

fn dedup(mut v: Vec<Method>) -> Vec<Method> {
    let mut seen = Vec::new();
    v.retain(|m| {
        let new = !seen.contains(m);
        seen.push(*m);
        new
    });
    v
}

fn render(a: RenderArgs) -> Result<()> {
    let policy = a.checkpoint.as_deref().map(files::load_policy).transpose()?;
    let exp = match (&a.config, &policy) {
        (Some(p), _) => Experiment::load(p)?,
        (None, Some(p)) => Experiment::of_checkpoint(&p.meta),
        (None, None) => Experiment::parse(files::SHIPPED[0].1, files::SHIPPED[0].0)?,
    };
    let seed = scenario_seed(Split::Test, a.seed, a.index);
    let (name, (m, traj)) = match &policy {
        Some(p) => {
            let mut ctrl = hsam_train::LearnedController::new(&p.net, hsam_train::ActionMode::Deterministic, tch::Device::Cpu);
            (p.meta.state.method.name().to_string(), hsam_eval::record_episode(&exp.sim, &mut ctrl, seed)?)
        }
        None => (a.method.name().to_string(), hsam_eval::record_episode(&exp.sim, &mut a.method.build(&exp.baselines), seed)?),
    };
    let opts = hsam_render::RenderOptions { size: a.size, stride: a.stride, ..Default::default() };
    let gif = hsam_render::gif(&traj, &opts).with_context(|| format!("rendering {}", a.out.display()))?;
    write_atomic(&a.out, &gif)?;
    let svg_path = a.out.with_extension("svg");
    write_atomic(&svg_path, hsam_render::svg(&traj).as_bytes())?;
    println!(
        "{} on {} (scenario seed {seed}): {:?}, AS {:.0}, SS {:.1}, {:.1} s; wrote {} and {}",
        name,
        exp.sim.name,
        m.outcome,
        m.allocation_score,
        m.social_score,
        m.time,
        a.out.display(),
        svg_path.display()
    );
    Ok(())
}

fn check_config(a: CheckArgs) -> Result<()> {
    for path in &a.files {
        let exp = Experiment::load(path)?;
        let text = toml::to_string(&exp).with_context(|| format!("{}: cannot print the resolved config", path.display()))?;
        println!("# {}: ok (resolved values)\n{text}", path.display());
    }
    Ok(())
}
