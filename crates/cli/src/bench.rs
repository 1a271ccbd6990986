//! `hsam bench sim`: simulator throughput on one core.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use hsam_baselines::Method;
use hsam_eval::{Split, run_episode, scenario_seed};
use hsam_sim::obs::{self, ObsLayout, Observation};
use hsam_sim::{Action, Controller, ControllerError, Env};
use serde::Serialize;

use crate::files::Experiment;

#[derive(Args)]
pub struct SimBenchArgs {
    /// Experiment file (repeatable); default: the three shipped paper configs.
    #[arg(long = "config", value_name = "FILE")]
    configs: Vec<PathBuf>,
    /// Env steps to time per config and variant.
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// One JSON object per config and line instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct SimBench {
    config: String,
    env_steps_per_s: f64,
    env_steps_per_s_with_obs: f64,
    orca_agent_steps_per_s: f64,
}

/// Wraps a controller and builds every robot's observation and the global
/// state before each action, as a learned policy would.
struct WithObs<C> {
    inner: C,
    layout: ObsLayout,
    obs: Vec<Observation>,
    state: Vec<f32>,
    checksum: f64,
}

impl<C: Controller> Controller for WithObs<C> {
    fn reset(&mut self, env: &Env, seed: u64) -> Result<(), ControllerError> {
        self.inner.reset(env, seed)
    }
    fn act(&mut self, env: &Env, action: &mut Action) -> Result<(), ControllerError> {
        for (i, o) in self.obs.iter_mut().enumerate() {
            obs::observe_into(env, &self.layout, i, o);
            self.checksum += f64::from(o.robots[0]);
        }
        obs::global_state_into(env, &self.layout, &mut self.state);
        self.checksum += f64::from(self.state[1]);
        self.inner.act(env, action)
    }
}

/// Runs test episodes back to back until `steps` env steps; returns (steps, seconds).
fn time_steps(exp: &Experiment, ctrl: &mut dyn Controller, steps: u64) -> Result<(u64, f64)> {
    let mut done = 0;
    let mut index = 0;
    let start = Instant::now();
    while done < steps {
        let seed = scenario_seed(Split::Test, 0, index);
        let mut env = Env::new(exp.sim.clone(), seed)?;
        run_episode(&mut env, ctrl, seed, None)?;
        done += u64::from(env.step_count());
        index += 1;
    }
    Ok((done, start.elapsed().as_secs_f64()))
}

pub fn sim(a: SimBenchArgs) -> Result<()> {
    let exps = Experiment::load_all(&a.configs)?;
    if !a.json {
        println!("| config | env-steps/s | env-steps/s with obs | ORCA agent-steps/s |");
        println!("|---|---|---|---|");
    }
    for exp in &exps {
        let mut plain = Method::RtaOrca.build(&exp.baselines);
        let (n, t) = time_steps(exp, &mut plain, a.steps)?;
        let layout = ObsLayout::new(&exp.sim);
        let mut with_obs = WithObs {
            inner: Method::RtaOrca.build(&exp.baselines),
            layout,
            obs: vec![Observation::new(&layout); exp.sim.robots.count],
            state: Vec::new(),
            checksum: 0.0,
        };
        let (n_obs, t_obs) = time_steps(exp, &mut with_obs, a.steps)?;
        // Every step runs one ORCA query per pedestrian and per robot.
        let agents = (exp.sim.humans.count + exp.sim.robots.count) as f64;
        let r = SimBench {
            config: exp.sim.name.clone(),
            env_steps_per_s: n as f64 / t,
            env_steps_per_s_with_obs: n_obs as f64 / t_obs,
            orca_agent_steps_per_s: agents * n as f64 / t,
        };
        if a.json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!("| {} | {:.0} | {:.0} | {:.0} |", r.config, r.env_steps_per_s, r.env_steps_per_s_with_obs, r.orca_agent_steps_per_s);
        }
        if !with_obs.checksum.is_finite() {
            anyhow::bail!("observation checksum is not finite");
        }
    }
    Ok(())
}

#[derive(Args)]
pub struct WorkloadArgs {
    /// libtorch threads.
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// Timed training steps per batch size (10x as many inference calls).
    #[arg(long, default_value_t = 20)]
    iters: usize,
    /// Print JSON (always one object; kept for symmetry with the other benches).
    #[arg(long)]
    json: bool,
}

/// `hsam bench workload`: shared/bench/torch_reference.py's workload on tch.
pub fn workload(a: WorkloadArgs) -> Result<()> {
    if a.threads < 1 || a.iters < 1 {
        anyhow::bail!("--threads and --iters must be at least 1");
    }
    let r = hsam_train::workload::run(a.threads, a.iters)?;
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

#[derive(Args)]
pub struct TrainBenchArgs {
    /// Experiment file; default: the shipped 3r5h10p.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Training iterations timed per method, variant and device (after one warm-up iteration).
    #[arg(long, default_value_t = 2)]
    iterations: u64,
    /// libtorch threads.
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// Methods to time (repeatable); default: all three.
    #[arg(long = "method")]
    methods: Vec<hsam_policy::LearnedMethod>,
    /// Device to time on (repeatable); default: the CPU, and CUDA when libtorch sees a GPU.
    #[arg(long = "device", value_enum)]
    devices: Vec<crate::train_cmd::DeviceArg>,
    /// Also break every timed iteration into its stages (a table per method and variant).
    #[arg(long)]
    profile: bool,
    /// Time each change alone: paper-literal, + packed slots, + static POI tokens, + one-step gradient.
    #[arg(long)]
    ladder: bool,
    /// Start every timed run from this checkpoint's weights and episodes in progress (its
    /// method and configs; not with --config / --method): a trained policy's rollouts see
    /// the states training really sees, where robots spread out and see fewer others.
    #[arg(long, value_name = "DIR")]
    checkpoint: Option<PathBuf>,
    /// One JSON object per method, variant and device.
    #[arg(long)]
    json: bool,
}

/// Computations of the same networks that the bench puts side by side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Variant {
    /// POI tokens with history, gradients through every diffusion iteration, padded slots, fp32.
    PaperLiteral,
    /// Paper-literal with packed entity slots (the same values; `--ladder`).
    PackedSlots,
    /// + static POI tokens (a different model; `--ladder`).
    StaticPois,
    /// + the one-step diffusion gradient (a different gradient; `--ladder`).
    OneStepGradient,
    /// The config's `[policy]` as given.
    Default,
}

impl Variant {
    fn name(self) -> &'static str {
        match self {
            Variant::PaperLiteral => "paper-literal",
            Variant::PackedSlots => "+packed-slots",
            Variant::StaticPois => "+static-pois",
            Variant::OneStepGradient => "+one-step-gradient",
            Variant::Default => "default",
        }
    }

    fn policy(self, config: &hsam_policy::PolicyConfig) -> hsam_policy::PolicyConfig {
        use hsam_policy::{DiffusionConfig, DiffusionGradient, EntitySlots, PoiTokens, PolicyConfig};
        let literal = config.paper_literal();
        let packed = PolicyConfig { entity_slots: EntitySlots::Packed, ..literal.clone() };
        let static_pois = PolicyConfig { poi_tokens: PoiTokens::Static, ..packed.clone() };
        match self {
            Variant::PaperLiteral => literal,
            Variant::PackedSlots => packed,
            Variant::StaticPois => static_pois,
            Variant::OneStepGradient => PolicyConfig {
                diffusion: DiffusionConfig { gradient: DiffusionGradient::OneStep, ..static_pois.diffusion.clone() },
                ..static_pois
            },
            Variant::Default => config.clone(),
        }
    }
}

#[derive(Serialize)]
struct TrainBench {
    device: String,
    method: String,
    variant: &'static str,
    /// Whole loop: rollout + update + validation amortised over `validate_every`.
    env_steps_per_s: f64,
    rollout_ms: f64,
    update_ms: f64,
    /// One validation run (`validation_episodes` episodes) divided by `validate_every`.
    validation_ms: f64,
    infer_ms: f64,
    infer_batch: usize,
    /// Matrix-product GFLOP of one update (forward + backward; `hsam_policy::profile::flops`).
    update_gflop: f64,
    /// Their rate over the update's wall time.
    update_gflop_per_s: f64,
    /// A 1024 × 1024 fp32 matrix product's GFLOP/s on the same device and threads, measured
    /// just before this record: the roofline the update's rate compares with.
    gemm_gflop_per_s: f64,
    /// Stage → ms per iteration (with `--profile`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    profile: Vec<(&'static str, f64)>,
}

/// A [`TrainBench`] as `--json` prints it: with the CPU kernels it ran on.
#[derive(Serialize)]
struct TrainRecord<'a> {
    /// `--numerics`.
    numerics: &'static str,
    #[serde(flatten)]
    bench: &'a TrainBench,
}

/// `hsam bench train`: whole training iterations (validation included, as
/// `hsam train` runs it), the update alone, and policy inference at the
/// rollout batch size, for the paper-literal and the default computation.
pub fn train(a: TrainBenchArgs, numerics: crate::numerics::Numerics) -> Result<()> {
    if a.iterations < 1 || a.threads < 1 {
        anyhow::bail!("--iterations and --threads must be at least 1");
    }
    let start = match &a.checkpoint {
        Some(dir) => {
            if a.config.is_some() || !a.methods.is_empty() {
                anyhow::bail!("--checkpoint takes the method and configs from the checkpoint: drop --config and --method");
            }
            let (meta, tensors) = crate::files::read_checkpoint(dir)?;
            let meta = meta.upgraded().map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            Some((meta, tensors))
        }
        None => None,
    };
    let mut exp = match (&start, &a.config) {
        (Some((meta, _)), _) => {
            Experiment { sim: meta.sim.clone(), baselines: Default::default(), policy: meta.policy.clone(), train: meta.train.clone() }
        }
        (None, Some(p)) => Experiment::load(p)?,
        (None, None) => Experiment::parse(crate::files::SHIPPED[0].1, crate::files::SHIPPED[0].0)?,
    };
    exp.train.threads = a.threads;
    let devices = if a.devices.is_empty() {
        let mut d = vec![tch::Device::Cpu];
        if crate::train_cmd::load_libtorch_cuda().is_ok() && tch::Cuda::is_available() {
            d.push(tch::Device::Cuda(0));
        }
        d
    } else {
        a.devices.iter().map(|d| d.device()).collect::<Result<Vec<_>>>()?
    };
    let methods = match (&start, a.methods.is_empty()) {
        (Some((meta, _)), _) => vec![meta.state.method],
        (None, true) => hsam_policy::LearnedMethod::ALL.to_vec(),
        (None, false) => a.methods.clone(),
    };
    if !a.json {
        println!("CPU kernels: --numerics {}\n", numerics.name());
        println!(
            "| device | method | variant | env-steps/s (whole loop) | rollout ms | update ms | validation ms | inference ms (batch) | update GFLOP/s (GFLOP) | 1024² GEMM GFLOP/s | update / GEMM |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
    }
    let mut profiles = Vec::new();
    for &device in &devices {
        for &method in &methods {
            let variants: &[Variant] = if a.ladder {
                &[Variant::PaperLiteral, Variant::PackedSlots, Variant::StaticPois, Variant::OneStepGradient]
            } else {
                &[Variant::PaperLiteral, Variant::Default]
            };
            for &variant in variants {
                let policy = variant.policy(&exp.policy);
                let r = time_training(&exp, start.as_ref(), policy, method, variant, device, &a)?;
                if a.json {
                    println!("{}", serde_json::to_string(&TrainRecord { numerics: numerics.name(), bench: &r })?);
                } else {
                    println!(
                        "| {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.2} ({}) | {:.1} ({:.0}) | {:.1} | {:.0} % |",
                        r.device,
                        r.method,
                        r.variant,
                        r.env_steps_per_s,
                        r.rollout_ms,
                        r.update_ms,
                        r.validation_ms,
                        r.infer_ms,
                        r.infer_batch,
                        r.update_gflop_per_s,
                        r.update_gflop,
                        r.gemm_gflop_per_s,
                        100.0 * r.update_gflop_per_s / r.gemm_gflop_per_s
                    );
                }
                profiles.push(r);
            }
        }
    }
    if a.profile && !a.json {
        for r in &profiles {
            let total: f64 = r.profile.iter().map(|(_, ms)| ms).sum();
            println!("\n{} {} ({}), ms per iteration:\n\n| stage | ms | % |\n|---|---|---|", r.method, r.variant, r.device);
            for (stage, ms) in &r.profile {
                println!("| {stage} | {ms:.0} | {:.1} |", 100.0 * ms / total);
            }
            println!("| total | {total:.0} | 100 |");
        }
    }
    Ok(())
}

fn time_training(
    exp: &Experiment,
    start: Option<&(hsam_train::CheckpointMeta, Vec<(String, tch::Tensor)>)>,
    policy: hsam_policy::PolicyConfig,
    method: hsam_policy::LearnedMethod,
    variant: Variant,
    device: tch::Device,
    a: &TrainBenchArgs,
) -> Result<TrainBench> {
    let mut t = match start {
        Some((meta, tensors)) => {
            let meta = hsam_train::CheckpointMeta { policy, train: exp.train.clone(), ..meta.clone() };
            hsam_train::Trainer::resume(&meta, tensors, device)?
        }
        None => hsam_train::Trainer::new(exp.sim.clone(), policy, exp.train.clone(), method, 0, device)?,
    };
    t.iterate()?;
    if a.profile {
        t.laps = hsam_policy::Laps::enabled(device);
    }
    hsam_policy::profile::flops::enable();
    let gemm_gflop_per_s = gemm_rate(device);
    let (mut steps, mut roll, mut upd, mut other, mut flop) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for _ in 0..a.iterations {
        let start = Instant::now();
        let s = t.iterate()?;
        let whole = start.elapsed().as_secs_f64();
        steps += (exp.train.num_envs * exp.train.num_steps) as f64;
        roll += s.rollout_s;
        upd += s.update_s;
        flop += s.update_flop as f64;
        other += whole - s.rollout_s - s.update_s;
    }
    // Validation as `hsam train` runs it: every `validate_every` iterations.
    let start = Instant::now();
    let v = crate::train_cmd::validate(&t, exp.train.validation_episodes)?;
    let validation = start.elapsed().as_secs_f64() / exp.train.validate_every.max(1) as f64;
    if v.episodes == 0 && exp.train.validation_episodes > 0 {
        anyhow::bail!("validation ran no episode");
    }
    let n = a.iterations as f64;
    let mut profile = Vec::new();
    if a.profile {
        let mut laps = std::mem::take(&mut t.laps);
        laps.add("advantages (GAE, value norm)", other);
        laps.add("validation (amortised)", validation * n);
        profile = laps.totals.iter().map(|&(stage, s)| (stage, 1e3 * s / n)).collect();
    }
    // Inference at the rollout batch: every robot of every env.
    let layout = ObsLayout::new(&exp.sim);
    let batch_n = exp.train.num_envs * exp.sim.robots.count;
    let env = Env::new(exp.sim.clone(), 1)?;
    let obs: Vec<Observation> = (0..batch_n)
        .map(|k| {
            let mut o = Observation::new(&layout);
            obs::observe_into(&env, &layout, k % exp.sim.robots.count, &mut o);
            o
        })
        .collect();
    let calls = 30;
    let start = Instant::now();
    for _ in 0..calls {
        let b = hsam_policy::ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, device);
        let out = tch::no_grad(|| t.net.actor(&b));
        let _: Vec<f32> = out.local_mean.to_device(tch::Device::Cpu).view([-1]).try_into()?;
    }
    Ok(TrainBench {
        device: format!("{device:?}").to_lowercase(),
        method: method.name().to_string(),
        variant: variant.name(),
        env_steps_per_s: steps / (roll + upd + other + validation * n),
        rollout_ms: 1e3 * roll / n,
        update_ms: 1e3 * upd / n,
        validation_ms: 1e3 * validation,
        infer_ms: 1e3 * start.elapsed().as_secs_f64() / f64::from(calls),
        infer_batch: batch_n,
        update_gflop: 1e-9 * flop / n,
        update_gflop_per_s: 1e-9 * flop / upd,
        gemm_gflop_per_s,
        profile,
    })
}

/// GFLOP/s of a 1024 × 1024 fp32 matrix product on `device` at libtorch's
/// current thread count: the best of 20 timed products after 3 warm-up ones.
pub(crate) fn gemm_rate(device: tch::Device) -> f64 {
    let n = 1024;
    let opts = (tch::Kind::Float, device);
    let (a, b) = (tch::Tensor::ones([n, n], opts), tch::Tensor::ones([n, n], opts));
    let sync = || {
        if let tch::Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    let mut best = f64::INFINITY;
    for k in 0..23 {
        sync();
        let start = Instant::now();
        let _c = a.matmul(&b);
        sync();
        if k >= 3 {
            best = best.min(start.elapsed().as_secs_f64());
        }
    }
    2.0 * (n as f64).powi(3) / best * 1e-9
}
