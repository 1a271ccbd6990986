//! Reproducibility, resume and checkpoints of training runs.

use hsam_policy::{LearnedMethod, ObsBatch, PolicyConfig};
use hsam_sim::obs::{self, ObsLayout, Observation};
use hsam_sim::{Env, SimConfig};
use hsam_train::{IterationStats, LoadedPolicy, TrainConfig, TrainError, Trainer};
use tch::{Device, Kind, Tensor};

fn sim(pois: usize) -> SimConfig {
    toml::from_str(&format!(
        r#"
        name = "small"
        time_limit = 10.0
        world = {{ size = 10.0 }}
        robots = {{ count = 2, start_ring_radius = 3.0 }}
        humans = {{ count = 2, circle_radius = 1.5 }}
        pois = {{ count = {pois}, circle_margin = 0.5 }}
        observation = {{ history = 2 }}
        "#
    ))
    .unwrap()
}

fn small() -> (PolicyConfig, TrainConfig) {
    (
        PolicyConfig { d_model: 16, heads: 2, ffn: 32, hidden: 32, ..PolicyConfig::default() },
        TrainConfig { num_envs: 2, num_steps: 24, num_minibatches: 2, update_epochs: 2, threads: 1, ..TrainConfig::default() },
    )
}

fn trainer(method: LearnedMethod, seed: u64) -> Trainer {
    let (p, t) = small();
    Trainer::new(sim(3), p, t, method, seed, Device::Cpu).unwrap()
}

fn weights(t: &Trainer) -> Vec<(String, Vec<f32>)> {
    t.tensors().into_iter().map(|(n, x)| (n, x.to_kind(Kind::Float).view([-1]).try_into().unwrap())).collect()
}

/// The stats without wall-clock fields, as text (NaN equals NaN).
fn stats_without_timing(s: IterationStats) -> String {
    format!("{:?}", IterationStats { sps: 0.0, rollout_s: 0.0, update_s: 0.0, ..s })
}

#[test]
fn same_seed_gives_the_same_run() {
    for method in LearnedMethod::ALL {
        let (mut a, mut b) = (trainer(method, 3), trainer(method, 3));
        for _ in 0..2 {
            assert_eq!(stats_without_timing(a.iterate().unwrap()), stats_without_timing(b.iterate().unwrap()), "{method:?}");
        }
        assert_eq!(weights(&a), weights(&b));
        let mut c = trainer(method, 4);
        c.iterate().unwrap();
        assert_ne!(weights(&a), weights(&c));
    }
}

#[test]
fn the_local_critics_fit_of_the_macro_returns_is_measured_where_robots_decide() {
    // Learned allocation: decisions, so a finite explained variance (at most 1) in some iteration.
    let mut t = trainer(LearnedMethod::MlpSamarl, 7);
    let stats: Vec<IterationStats> = (0..3).map(|_| t.iterate().unwrap()).collect();
    assert!(stats.iter().any(|s| s.macro_samples >= 2 && s.macro_explained_variance_by_local.is_finite()), "{stats:?}");
    assert!(stats.iter().all(|s| s.macro_explained_variance_by_local.is_nan() || s.macro_explained_variance_by_local <= 1.0));
    // Random allocation (RTA-SAMARL): no learned decisions, nothing to measure.
    let mut t = trainer(LearnedMethod::RtaSamarl, 7);
    let s = t.iterate().unwrap();
    assert_eq!(s.macro_samples, 0);
    assert!(s.macro_explained_variance_by_local.is_nan());
}

#[test]
fn the_diffusions_iterations_are_counted_per_rollout_step() {
    let (_, t) = small();
    let k_max = PolicyConfig::default().diffusion.k_max as u64;
    for method in LearnedMethod::ALL {
        let d = trainer(method, 2).iterate().unwrap().diffusion_iterations;
        if method == LearnedMethod::MlpSamarl {
            assert_eq!((d.calls, d.mean()), (0, None), "MLP-SAMARL has no diffusion");
        } else {
            assert_eq!(d.calls, t.num_steps as u64, "{method:?}: one inference call per step");
            let mean = d.mean().unwrap();
            assert!(1.0 <= mean && mean <= d.max as f64 && d.max <= k_max, "{method:?}: {d:?}");
        }
    }
}

#[test]
fn resume_continues_exactly_like_an_uninterrupted_run() {
    let mut a = trainer(LearnedMethod::HyperSamarl, 5);
    a.iterate().unwrap();
    a.iterate().unwrap();
    let meta = a.checkpoint_meta();
    let saved: Vec<(String, Tensor)> = a.tensors().into_iter().map(|(n, t)| (n, t.copy())).collect();
    // The episodes in progress are part of the checkpoint: nothing restarts.
    assert_eq!(meta.state.open_episodes.len(), a.train.num_envs);
    assert!(meta.state.open_episodes.iter().any(|e| e.env.step > 0 && e.open.iter().any(Option::is_some)));
    let next_a: Vec<String> = (0..2).map(|_| stats_without_timing(a.iterate().unwrap())).collect();

    // Through JSON, as the CLI stores it.
    let meta: hsam_train::CheckpointMeta = serde_json::from_str(&serde_json::to_string(&meta).unwrap()).unwrap();
    let mut b = Trainer::resume(&meta, &saved, Device::Cpu).unwrap();
    let next_b: Vec<String> = (0..2).map(|_| stats_without_timing(b.iterate().unwrap())).collect();
    assert_eq!(next_a, next_b);
    assert_eq!(weights(&a), weights(&b));
}

fn observations(cfg: &SimConfig) -> Vec<Observation> {
    let env = Env::new(cfg.clone(), 11).unwrap();
    let layout = ObsLayout::new(cfg);
    (0..cfg.robots.count)
        .map(|i| {
            let mut o = Observation::new(&layout);
            obs::observe_into(&env, &layout, i, &mut o);
            o
        })
        .collect()
}

#[test]
fn checkpoint_round_trip_gives_identical_actions() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    for method in LearnedMethod::ALL {
        let mut t = trainer(method, 1);
        t.iterate().unwrap();
        Tensor::write_safetensors(&t.tensors(), &path).unwrap();
        let loaded = LoadedPolicy::new(t.checkpoint_meta(), &Tensor::read_safetensors(&path).unwrap(), Device::Cpu).unwrap();
        let cfg = sim(3);
        let obs = observations(&cfg);
        let layout = ObsLayout::new(&cfg);
        let batch = ObsBatch::new(&obs.iter().collect::<Vec<_>>(), &layout, Device::Cpu);
        let a = tch::no_grad(|| t.net.actor(&batch));
        let b = tch::no_grad(|| loaded.net.actor(&batch));
        assert_eq!(
            Vec::<f32>::try_from(a.macro_logits.view([-1])).unwrap(),
            Vec::<f32>::try_from(b.macro_logits.view([-1])).unwrap(),
            "{method:?}"
        );
        assert_eq!(Vec::<f32>::try_from(a.local_mean.view([-1])).unwrap(), Vec::<f32>::try_from(b.local_mean.view([-1])).unwrap());
    }
}

#[test]
fn checkpoints_of_another_method_or_shape_are_refused() {
    let mut mlp = trainer(LearnedMethod::MlpSamarl, 1);
    mlp.iterate().unwrap();
    let hyper = trainer(LearnedMethod::HyperSamarl, 1);
    // Another method's weights.
    let err = LoadedPolicy::new(hyper.checkpoint_meta(), &mlp.tensors(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("missing") && err.contains("another method"), "{err}");
    let mut resumed = trainer(LearnedMethod::HyperSamarl, 1);
    let err = resumed.restore(&mlp.state(), &mlp.tensors()).err().unwrap().to_string();
    assert!(err.contains("mlp-samarl"), "{err}");
    // Same method, another config shape (4 POIs instead of 3).
    let (p, tc) = small();
    let other = Trainer::new(sim(4), p, tc, LearnedMethod::HyperSamarl, 1, Device::Cpu).unwrap();
    let err = LoadedPolicy::new(hyper.checkpoint_meta(), &other.tensors(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("shape"), "{err}");
}

#[test]
fn a_nan_stops_training_naming_the_iteration() {
    let mut t = trainer(LearnedMethod::MlpSamarl, 2);
    t.iterate().unwrap();
    let state = t.state();
    let poisoned: Vec<(String, Tensor)> = t.tensors().into_iter().map(|(n, x)| (n, x.copy().fill_(f64::NAN))).collect();
    t.restore(&state, &poisoned).unwrap();
    match t.iterate() {
        Err(TrainError::NonFinite { iteration, .. }) => assert_eq!(iteration, 2),
        other => panic!("expected a non-finite error, got {:?}", other.map(|s| s.iteration)),
    }
}

/// A format-2 checkpoint (before the POI-token / gradient / precision
/// choices) loads as the computation it was trained with, formats 2 and 3
/// with the shared targets they were trained with; the current format as
/// saved; unknown formats are refused with the format named.
#[test]
fn older_checkpoints_keep_the_computation_they_were_trained_with() {
    let t = trainer(LearnedMethod::HyperSamarl, 1);
    assert!(t.sim.decisions.exclusive_targets);
    let mut meta = t.checkpoint_meta();
    assert_eq!(LoadedPolicy::new(meta.clone(), &t.tensors(), Device::Cpu).unwrap().meta, meta);
    meta.format = 2;
    let loaded = LoadedPolicy::new(meta.clone(), &t.tensors(), Device::Cpu).unwrap();
    assert_eq!(loaded.meta.policy, t.policy.paper_literal());
    assert_eq!(loaded.meta.format, hsam_train::CHECKPOINT_FORMAT);
    assert!(!loaded.meta.sim.decisions.exclusive_targets);
    meta.format = 3;
    let loaded = LoadedPolicy::new(meta.clone(), &t.tensors(), Device::Cpu).unwrap();
    assert_eq!(loaded.meta.policy, t.policy);
    assert!(!loaded.meta.sim.decisions.exclusive_targets);
    meta.format = 1;
    let err = LoadedPolicy::new(meta, &t.tensors(), Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("format 1"), "{err}");
}

/// With many envs the rollout steps them in parallel: the run must not
/// depend on the number of threads.
#[test]
fn parallel_env_steps_do_not_change_the_run() {
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (p, t) = small();
            let t = TrainConfig { num_envs: 32, num_steps: 6, ..t };
            let mut tr = Trainer::new(sim(3), p, t, LearnedMethod::HyperSamarl, 5, Device::Cpu).unwrap();
            let s = stats_without_timing(tr.iterate().unwrap());
            (s, weights(&tr))
        })
    };
    assert_eq!(run(1), run(2));
}

/// Under exclusive targets the learned allocators never give two robots the
/// same unvisited POI, over whole episodes, sampled or greedy, with and
/// without reallocation (the env would refuse such an action); without
/// exclusive targets they play on the same scenarios.
#[test]
fn learned_allocation_keeps_targets_exclusive() {
    use hsam_train::{ActionMode, LearnedController};
    for (method, interval) in [(LearnedMethod::HyperSamarl, None), (LearnedMethod::MlpSamarl, None), (LearnedMethod::MlpSamarl, Some(0.5))]
    {
        // With a reallocation interval robots that switch free their old targets mid-step.
        let mut cfg = sim(6);
        cfg.robots.count = 3;
        cfg.decisions.interval = interval;
        let (p, t) = small();
        let mut tr = Trainer::new(cfg.clone(), p, t, method, 2, Device::Cpu).unwrap();
        // The rollout's sampled decisions too (an illegal one ends the iteration with an error).
        for _ in 0..3 {
            tr.iterate().unwrap();
        }
        for mode in [ActionMode::Deterministic, ActionMode::Stochastic] {
            for seed in 0..6 {
                let mut c = LearnedController::new(&tr.net, mode, Device::Cpu);
                let (_, traj) = hsam_eval::record_episode(&cfg, &mut c, seed).unwrap();
                for f in &traj.frames {
                    let live: Vec<usize> = f.targets.iter().flatten().copied().filter(|&t| !f.visited[t]).collect();
                    let mut unique = live.clone();
                    unique.sort_unstable();
                    unique.dedup();
                    assert_eq!(unique.len(), live.len(), "{method:?} {mode:?} seed {seed} at t = {}: {:?}", f.time, f.targets);
                }
                let mut shared = cfg.clone();
                shared.decisions.exclusive_targets = false;
                let mut c = LearnedController::new(&tr.net, mode, Device::Cpu);
                hsam_eval::record_episode(&shared, &mut c, seed).unwrap();
            }
        }
    }
}

/// `evaluate_policy` plays chunks of `EVAL_CHUNK` seeds on copies of the
/// network: its results equal those chunks played one after the other by one
/// controller, and do not depend on the number of worker threads.
#[test]
fn parallel_evaluation_equals_chunks_played_in_sequence() {
    use hsam_train::{ActionMode, EVAL_CHUNK, EVAL_WIDTH, LearnedController, evaluate_policy};
    let mut t = trainer(LearnedMethod::HyperSamarl, 5);
    t.iterate().unwrap();
    let policy = LoadedPolicy::new(t.checkpoint_meta(), &t.tensors(), Device::Cpu).unwrap();
    let cfg = sim(3);
    let seeds: Vec<u64> = (0..(EVAL_CHUNK + 7) as u64).map(|k| 1000 + 17 * k).collect();
    tch::set_num_threads(1);
    let mut ctrl = LearnedController::new(&policy.net, ActionMode::Deterministic, Device::Cpu);
    let sequential: Vec<_> =
        seeds.chunks(EVAL_CHUNK).flat_map(|c| hsam_eval::evaluate_lockstep(&cfg, &mut ctrl, c, EVAL_WIDTH, &|| {}).unwrap()).collect();
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let ticks = std::sync::atomic::AtomicUsize::new(0);
        let tick = || {
            ticks.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let parallel = evaluate_policy(&policy, &cfg, &seeds, &pool, &tick).unwrap();
        assert_eq!(format!("{parallel:?}"), format!("{sequential:?}"), "{threads} threads");
        assert_eq!(ticks.into_inner(), seeds.len());
    }
}

/// `anneal_lr`: the first iteration runs at the full rate (the same
/// weights as without annealing), the second at half of it (different
/// weights), and at the budget the rate is 0: the network stops moving.
#[test]
fn an_annealed_run_stops_moving_at_its_budget() {
    let (p, mut t) = small();
    t.anneal_lr = true;
    t.total_steps = 2 * (t.num_envs * t.num_steps) as u64;
    let network = |tr: &Trainer| weights(tr).into_iter().filter(|(n, _)| n.starts_with(hsam_train::MODEL_PREFIX)).collect::<Vec<_>>();
    let mut annealed = Trainer::new(sim(3), p.clone(), t.clone(), LearnedMethod::MlpSamarl, 2, Device::Cpu).unwrap();
    let mut constant = Trainer::new(sim(3), p, TrainConfig { anneal_lr: false, ..t }, LearnedMethod::MlpSamarl, 2, Device::Cpu).unwrap();
    annealed.iterate().unwrap();
    constant.iterate().unwrap();
    assert_eq!(network(&annealed), network(&constant));
    annealed.iterate().unwrap();
    constant.iterate().unwrap();
    assert_ne!(network(&annealed), network(&constant));
    let at_budget = network(&annealed);
    annealed.iterate().unwrap();
    assert_eq!(network(&annealed), at_budget);
}

/// `local_ent_coef` weighs the local level's entropy alone: equal to
/// `ent_coef` it is the run without it, bit for bit; zero changes the run.
#[test]
fn local_entropy_coefficient_applies_to_the_local_level() {
    let run = |local: Option<f64>| {
        let (p, mut t) = small();
        t.local_ent_coef = local;
        let mut tr = Trainer::new(sim(3), p, t, LearnedMethod::MlpSamarl, 2, Device::Cpu).unwrap();
        tr.iterate().unwrap();
        weights(&tr)
    };
    let paper = run(None);
    assert_eq!(run(Some(TrainConfig::default().ent_coef)), paper);
    assert_ne!(run(Some(0.0)), paper);
}

/// `Local::Shield` moves every robot at ORCA's velocity for the policy's own
/// velocity, `Local::Orca` at ORCA's velocity to the policy's targets, and
/// neither changes the targets: checked at every step of whole episodes.
#[test]
fn orca_velocity_sources_wrap_the_policy() {
    use hsam_baselines::planner::{OrcaPlanner, OrcaPlannerConfig};
    use hsam_sim::{Action, Controller};
    use hsam_train::{ActionMode, LearnedController, Local};
    let mut t = trainer(LearnedMethod::HyperSamarl, 8);
    t.iterate().unwrap();
    let cfg = sim(3);
    let orca = OrcaPlannerConfig::default();
    for (seed, shielded) in [(3u64, true), (4, false)] {
        let mut env = Env::new(cfg.clone(), seed).unwrap();
        let mut policy = LearnedController::new(&t.net, ActionMode::Deterministic, Device::Cpu);
        let local = if shielded { Local::Shield(orca.clone()) } else { Local::Orca(orca.clone()) };
        let mut wrapped = LearnedController::new(&t.net, ActionMode::Deterministic, Device::Cpu).with_local(local);
        Controller::reset(&mut policy, &env, seed).unwrap();
        Controller::reset(&mut wrapped, &env, seed).unwrap();
        let mut planner = OrcaPlanner::new(orca.clone());
        let (mut steps, mut changed) = (0, 0);
        while !env.is_done() {
            let n = env.robots().len();
            let (mut a, mut b) = (Action::zeros(n), Action::zeros(n));
            policy.act(&env, &mut a).unwrap();
            wrapped.act(&env, &mut b).unwrap();
            assert_eq!(a.targets, b.targets, "seed {seed}, step {steps}");
            let mut expected = vec![hsam_sim::DVec2::ZERO; n];
            if shielded {
                planner.avoid(&env, &a.velocities, &mut expected);
            } else {
                planner.plan(&env, &a.targets, &mut expected);
            }
            assert_eq!(b.velocities, expected, "seed {seed}, step {steps}");
            changed += usize::from(a.velocities != b.velocities);
            env.step(&b).unwrap();
            steps += 1;
        }
        assert!(steps > 5 && changed > 0, "seed {seed}: {steps} steps, velocities changed on {changed}");
    }
}

/// `Local::StopIdle` keeps the policy's targets and the velocities of robots
/// with an unvisited target, and stands the others still: at every step of
/// whole episodes with more robots than POIs (exclusive targets leave one
/// robot without a target from the start).
#[test]
fn stop_idle_stands_only_robots_without_a_target_still() {
    use hsam_sim::{Action, Controller, DVec2};
    use hsam_train::{ActionMode, LearnedController, Local};
    let cfg = sim(1);
    let (p, tc) = small();
    let mut t = Trainer::new(cfg.clone(), p, tc, LearnedMethod::HyperSamarl, 8, Device::Cpu).unwrap();
    t.iterate().unwrap();
    let (mut idle_steps, mut moving_steps) = (0, 0);
    for seed in [3u64, 4] {
        let mut env = Env::new(cfg.clone(), seed).unwrap();
        let mut policy = LearnedController::new(&t.net, ActionMode::Deterministic, Device::Cpu);
        let mut wrapped = LearnedController::new(&t.net, ActionMode::Deterministic, Device::Cpu).with_local(Local::StopIdle);
        Controller::reset(&mut policy, &env, seed).unwrap();
        Controller::reset(&mut wrapped, &env, seed).unwrap();
        while !env.is_done() {
            let n = env.robots().len();
            let (mut a, mut b) = (Action::zeros(n), Action::zeros(n));
            policy.act(&env, &mut a).unwrap();
            wrapped.act(&env, &mut b).unwrap();
            assert_eq!(a.targets, b.targets);
            for i in 0..n {
                let target = a.targets[i].or(env.robots()[i].target).filter(|&t| env.pois()[t].visited_by.is_none());
                if target.is_some() {
                    assert_eq!(b.velocities[i], a.velocities[i], "seed {seed}, robot {i}");
                    moving_steps += 1;
                } else {
                    assert_eq!(b.velocities[i], DVec2::ZERO, "seed {seed}, robot {i}");
                    idle_steps += usize::from(a.velocities[i] != DVec2::ZERO);
                }
            }
            env.step(&b).unwrap();
        }
    }
    assert!(
        idle_steps > 5 && moving_steps > 5,
        "idle robot-steps the head would have moved {idle_steps}, robot-steps with a target {moving_steps}"
    );
}

#[test]
fn a_policy_trained_with_a_shield_is_evaluated_with_it() {
    use hsam_baselines::planner::OrcaPlannerConfig;
    use hsam_train::Local;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let shield = OrcaPlannerConfig { safety_space: 0.1, ..OrcaPlannerConfig::default() };
    let (p, t) = small();
    for (train, local) in [(TrainConfig { shield: Some(shield.clone()), ..t.clone() }, Local::Shield(shield.clone())), (t, Local::Policy)] {
        let mut tr = Trainer::new(sim(3), p.clone(), train, LearnedMethod::HyperSamarl, 2, Device::Cpu).unwrap();
        tr.iterate().unwrap();
        Tensor::write_safetensors(&tr.tensors(), &path).unwrap();
        let json = serde_json::to_string(&tr.checkpoint_meta()).unwrap();
        assert_eq!(json.contains("\"shield\""), local != Local::Policy, "{json}");
        let loaded =
            LoadedPolicy::new(serde_json::from_str(&json).unwrap(), &Tensor::read_safetensors(&path).unwrap(), Device::Cpu).unwrap();
        assert_eq!(loaded.local, local);
        assert_eq!(loaded.try_clone().unwrap().local, local);
    }
    let bad = TrainConfig { shield: Some(OrcaPlannerConfig { human_responsibility: 1.5, ..shield }), ..TrainConfig::default() };
    let err = bad.validate().unwrap_err();
    assert_eq!(err.field, "shield.human_responsibility", "{err}");
}

#[test]
fn a_macro_lambda_changes_the_macro_returns_and_is_validated() {
    let (p, t) = small();
    // A decision every second: several macro transitions per robot and rollout, which λ mixes.
    let mut every_second = sim(3);
    every_second.decisions.interval = Some(1.0);
    let run = |macro_gae_lambda| {
        let train = TrainConfig { macro_gae_lambda, ..t.clone() };
        let mut tr = Trainer::new(every_second.clone(), p.clone(), train, LearnedMethod::MlpSamarl, 7, Device::Cpu).unwrap();
        (0..3).map(|_| stats_without_timing(tr.iterate().unwrap())).collect::<Vec<_>>()
    };
    let (absent, explicit, zero) = (run(None), run(Some(t.gae_lambda)), run(Some(0.0)));
    // Absent means `gae_lambda`.
    assert_eq!(absent, explicit);
    // λ = 0 bootstraps every decision from the next one's value: other returns, another fit.
    assert_ne!(absent[0], zero[0]);
    let bad = TrainConfig { macro_gae_lambda: Some(1.5), ..TrainConfig::default() };
    assert_eq!(bad.validate().unwrap_err().field, "macro_gae_lambda");
}

/// `train.start_ring_radius` moves the robots' starts in the rollout's
/// episodes only: the checkpoint's sim config, which validation and
/// evaluation play, keeps its ring; a ring the robots cannot start on is
/// refused with the field named.
#[test]
fn a_training_start_ring_moves_the_rollout_episodes_only() {
    let (p, t) = small();
    let make = |start_ring_radius| {
        Trainer::new(sim(3), p.clone(), TrainConfig { start_ring_radius, ..t.clone() }, LearnedMethod::MlpSamarl, 1, Device::Cpu)
    };
    // Distances of the open episodes' robot starts from the centre (±0.5 m noise per axis).
    let radii = |tr: &Trainer| -> Vec<f64> {
        tr.checkpoint_meta().state.open_episodes.iter().flat_map(|e| e.env.robot_starts.iter().map(|s| s.length())).collect()
    };
    let (base, mut moved) = (make(None).unwrap(), make(Some(2.0)).unwrap());
    assert!(radii(&base).iter().all(|r| (r - 3.0).abs() <= 0.75), "{:?}", radii(&base));
    assert!(radii(&moved).iter().all(|r| (r - 2.0).abs() <= 0.75), "{:?}", radii(&moved));
    moved.iterate().unwrap();
    assert!(radii(&moved).iter().all(|r| (r - 2.0).abs() <= 0.75), "episodes begun after a reset start on the training ring");
    assert_eq!(moved.checkpoint_meta().sim, sim(3));
    let Err(e) = make(Some(100.0)) else { panic!("a 100 m ring in a 10 m world was accepted") };
    assert!(e.to_string().contains("train.start_ring_radius"), "{e}");
}

/// `[train.guide]` from an experiment file: its weight falls by `decay` per iteration, a run
/// with it resumes exactly (the weight follows from the iteration, the planner keeps no state),
/// its checkpoint names it (and one without a guide does not), and bad values name the field.
#[test]
fn a_guided_run_decays_its_weight_resumes_exactly_and_is_validated() {
    let guide: hsam_train::GuideConfig = toml::from_str("weight = 2.0\ndecay = 0.5").unwrap();
    assert_eq!((guide.weight_at(1), guide.weight_at(3)), (2.0, 0.5));
    assert_eq!(guide.orca, hsam_baselines::planner::OrcaPlannerConfig::default());
    let (p, t) = small();
    let train = TrainConfig { guide: Some(guide.clone()), ..t.clone() };
    let mut a = Trainer::new(sim(3), p.clone(), train, LearnedMethod::HyperSamarl, 5, Device::Cpu).unwrap();
    let first = a.iterate().unwrap();
    let after_first = weights(&a);
    assert_eq!(first.guide_weight, Some(2.0));
    assert!(first.guide_loss.is_some_and(|l| l.is_finite() && l > 0.0), "{:?}", first.guide_loss);
    let json = serde_json::to_string(&a.checkpoint_meta()).unwrap();
    assert!(json.contains("\"guide\""), "{json}");
    let saved: Vec<(String, Tensor)> = a.tensors().into_iter().map(|(n, t)| (n, t.copy())).collect();
    let next_a: Vec<String> = (0..2).map(|_| stats_without_timing(a.iterate().unwrap())).collect();
    assert!(next_a[1].contains("guide_weight: Some(0.5)"), "{}", next_a[1]);
    let mut b = Trainer::resume(&serde_json::from_str(&json).unwrap(), &saved, Device::Cpu).unwrap();
    let next_b: Vec<String> = (0..2).map(|_| stats_without_timing(b.iterate().unwrap())).collect();
    assert_eq!(next_a, next_b);
    assert_eq!(weights(&a), weights(&b));
    // Without a guide: the same seed's first update moves the network elsewhere, and the checkpoint has no guide.
    let mut plain = Trainer::new(sim(3), p, t, LearnedMethod::HyperSamarl, 5, Device::Cpu).unwrap();
    let s = plain.iterate().unwrap();
    assert_eq!((s.guide_weight, s.guide_loss), (None, None));
    assert_ne!(weights(&plain), after_first);
    assert!(!serde_json::to_string(&plain.checkpoint_meta()).unwrap().contains("\"guide\""));
    for (bad, field) in [
        (hsam_train::GuideConfig { weight: 0.0, ..guide.clone() }, "guide.weight"),
        (hsam_train::GuideConfig { decay: 1.5, ..guide.clone() }, "guide.decay"),
        (hsam_train::GuideConfig { weight: f64::NAN, ..guide.clone() }, "guide.weight"),
    ] {
        let err = TrainConfig { guide: Some(bad), ..TrainConfig::default() }.validate().unwrap_err();
        assert_eq!(err.field, field, "{err}");
    }
    assert!(toml::from_str::<hsam_train::GuideConfig>("decay = 0.5").is_err(), "the weight has no default");
}
