//! `hsam`: the command line of hyper-samarl. The only crate that reads files
//! and parses flags; everything else is library code.

mod bench;
mod campaign;
mod eval_cmd;
mod files;
mod learn_bench;
mod numerics;
mod reproduce;
mod settings;
mod train_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use hsam_baselines::Method;
use hsam_eval::{Split, scenario_seed};

use files::{Experiment, write_atomic};

#[derive(Parser)]
#[command(name = "hsam", version, about = "Multi-robot task allocation and social navigation: simulator, baselines, evaluation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// CPU kernels of libtorch and MKL: `portable` (default) runs their AVX2 kernels on every
    /// x86-64 CPU with AVX2 and FMA, so learned results are the same floats on each; `native`
    /// lets each library pick for this CPU (AVX-512 where it has it), and learned results then
    /// differ between CPU models in their last digits.
    #[arg(long, global = true, value_enum, env = numerics::MODE_VAR, value_name = "MODE")]
    numerics: Option<numerics::Numerics>,
}

#[derive(Subcommand)]
enum Command {
    /// The paper's Table I from the shipped checkpoints and the classical methods, beside the paper's values.
    Reproduce(reproduce::ReproduceArgs),
    /// Evaluate methods on test scenarios and print the paper's Table I.
    Eval(eval_cmd::EvalArgs),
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
    /// Start or resume every unfinished run of a campaign plan, side by side.
    Campaign(campaign::CampaignArgs),
    /// Write a trained policy to ship: its weights and configs, no optimizer state or episodes.
    Export(train_cmd::ExportArgs),
}

pub(crate) fn episode_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("expected an episode count of at least 1, got 0".to_string()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a positive whole number of episodes, got {s:?}")),
    }
}

pub(crate) fn thread_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("expected at least 1 thread, got 0".to_string()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a positive whole number of threads, got {s:?}")),
    }
}

#[derive(Args)]
struct RenderArgs {
    /// Experiment file; default: the shipped 3r5h10p.
    #[arg(long = "config", value_name = "FILE")]
    config: Option<PathBuf>,
    /// Method to play.
    #[arg(long, default_value = "greedy-orca")]
    method: Method,
    /// Base seed of the scenarios (as in `hsam eval`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which episode of that base seed and split (0 = the first one `eval` plays, its first row in episodes.csv).
    #[arg(long, default_value_t = 0)]
    index: u64,
    /// Which scenarios, as in `hsam eval --split`: `test` or `validation`.
    #[arg(long, value_enum, default_value = "test")]
    split: eval_cmd::SplitArg,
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
    /// Also write the recorded episode as JSON: the config, the POIs and every step's robot
    /// positions, targets, pedestrian positions, visited POIs and discomfort flags.
    #[arg(long, value_name = "FILE")]
    trajectory: Option<PathBuf>,
    /// Play the checkpoint with a part removed at inference, as `hsam eval --ablate` does.
    #[arg(long, value_enum, requires = "checkpoint")]
    ablate: Option<eval_cmd::Ablation>,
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

/// Makes glibc's malloc keep freed memory for reuse instead of handing it
/// back to the kernel. Its defaults return a freed block to the kernel as soon
/// as more than twice the largest recent block is free at the heap's top, or
/// unmap it when it was mmap'ed, so libtorch's per-operation tensors (MBs each
/// in a PPO update) are faulted in page by page again on every operation:
/// measured, 25 million page faults and 56 s of kernel time in a 7.4 min
/// `hsam bench train --method hyper-samarl --iterations 1 --threads 1`, 2.8
/// million and 9 s with these settings (BENCHMARKS.md). Memory stays at the
/// process's peak instead.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    // SAFETY: mallopt only sets the allocator's parameters; it is called first
    // thing in main, before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

/// Lets MKL (linked into libtorch_cpu) choose its kernels by the CPU's
/// instruction sets on every vendor. MKL asks this function whether the CPU
/// is Intel's and, when it is not, runs its generic code path: on an AMD
/// EPYC host `perf` showed `mkl_blas_def_sgemm_kernel_0_zen` plus its
/// packing copies at ≈ 48 % of a trainer's time. The executable exports this
/// definition (crates/cli/build.rs), so the dynamic linker binds MKL's call to
/// it ahead of MKL's own, as an `LD_PRELOAD` would; MKL then picks its AVX2
/// (or, under `--numerics native`, AVX-512) kernels from CPUID as it does on
/// Intel CPUs, where this changes nothing. Measured on that host (BENCHMARKS.md, "MKL on AMD
/// CPUs"): a PPO train step −17 to −20 %, a learned-policy evaluation −7 %;
/// results move in their last digits (another kernel's float rounding),
/// as between any two CPU models.
#[unsafe(no_mangle)]
pub extern "C" fn mkl_serv_intel_cpu_true() -> std::os::raw::c_int {
    1
}

fn main() -> ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
    let result = numerics::apply(cli.numerics).map_err(anyhow::Error::msg).and_then(|numerics| run(cli.command, numerics));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs one subcommand (after [`numerics::apply`]).
fn run(command: Command, numerics: numerics::Numerics) -> Result<()> {
    match command {
        Command::Reproduce(a) => reproduce::reproduce(a),
        Command::Eval(a) => eval_cmd::eval(a),
        Command::Render(a) => render(a),
        Command::Bench(a) => match a.what {
            BenchWhat::Sim(s) => bench::sim(s),
            BenchWhat::Train(s) => bench::train(s, numerics),
            BenchWhat::Learn(s) => learn_bench::learn(s),
            BenchWhat::Workload(s) => bench::workload(s),
        },
        Command::CheckConfig(a) => check_config(a),
        Command::Train(a) => train_cmd::train(a),
        Command::Plot(a) => train_cmd::plot(a),
        Command::Export(a) => train_cmd::export(a),
        Command::Campaign(a) => campaign::campaign(a),
    }
}

fn render(a: RenderArgs) -> Result<()> {
    let mut policy = a.checkpoint.as_deref().map(files::load_policy).transpose()?;
    if let (Some(p), Some(ablation)) = (&mut policy, a.ablate) {
        if !ablation.applies_to(p.meta.state.method) {
            bail!("--ablate hypergraph: the checkpoint's method, mlp-samarl, has no hypergraph (only hyper-samarl and rta-samarl)");
        }
        p.net.ablation = Some(ablation.into());
    }
    let exp = match (&a.config, &policy) {
        (Some(p), _) => Experiment::load(p)?,
        (None, Some(p)) => Experiment::of_checkpoint(&p.meta),
        (None, None) => Experiment::parse(files::SHIPPED[0].1, files::SHIPPED[0].0)?,
    };
    let seed = scenario_seed(Split::from(a.split), a.seed, a.index);
    let (name, (m, traj)) = match &policy {
        Some(p) => {
            let mut ctrl = hsam_train::LearnedController::new(&p.net, hsam_train::ActionMode::Deterministic, tch::Device::Cpu)
                .with_local(p.local.clone());
            (p.meta.state.method.name().to_string(), hsam_eval::record_episode(&exp.sim, &mut ctrl, seed)?)
        }
        None => (a.method.name().to_string(), hsam_eval::record_episode(&exp.sim, &mut a.method.build(&exp.baselines), seed)?),
    };
    let opts = hsam_render::RenderOptions { size: a.size, stride: a.stride, ..Default::default() };
    let gif = hsam_render::gif(&traj, &opts).with_context(|| format!("rendering {}", a.out.display()))?;
    write_atomic(&a.out, &gif)?;
    let svg_path = a.out.with_extension("svg");
    write_atomic(&svg_path, hsam_render::svg(&traj).as_bytes())?;
    if let Some(path) = &a.trajectory {
        let json = serde_json::to_vec(&traj).with_context(|| format!("{}: cannot serialise the trajectory", path.display()))?;
        write_atomic(path, &json)?;
    }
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
    if let Some(path) = &a.trajectory {
        println!("trajectory: {}", path.display());
    }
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
