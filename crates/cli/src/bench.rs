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
