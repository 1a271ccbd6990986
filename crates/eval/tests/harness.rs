//! The harness: metrics on hand-built episodes, results independent of the
//! thread count, seeds split by purpose.

use hsam_baselines::{BaselineConfig, Method};
use hsam_eval::{Outcome, Split, evaluate, run_episode, scenario_seeds};
use hsam_sim::{Action, Controller, ControllerError, DVec2, Env, Scenario, SimConfig};

fn config(robots: usize, humans: usize, pois: usize, time_limit: f64) -> SimConfig {
    toml::from_str(&format!(
        r#"
        name = "hand"
        time_limit = {time_limit}
        robots = {{ count = {robots} }}
        humans = {{ count = {humans}, goal_change_prob = 0.0, speed_min = 1.0, speed_max = 1.0 }}
        pois = {{ count = {pois} }}
        "#
    ))
    .unwrap()
}

fn shipped(i: usize) -> SimConfig {
    #[derive(serde::Deserialize)]
    struct File {
        sim: SimConfig,
    }
    let t = [include_str!("../../../configs/3r5h10p.toml"), include_str!("../../../configs/5r10h20p.toml")][i];
    toml::from_str::<File>(t).unwrap().sim
}

/// Targets POIs in index order and drives with a fixed velocity.
struct Fixed(DVec2);

impl Controller for Fixed {
    fn reset(&mut self, _: &Env, _: u64) -> Result<(), ControllerError> {
        Ok(())
    }
    fn act(&mut self, env: &Env, a: &mut Action) -> Result<(), ControllerError> {
        for i in env.needs_decision().collect::<Vec<_>>() {
            a.targets[i] = env.unvisited().next();
        }
        a.velocities.fill(self.0);
        Ok(())
    }
}

#[test]
fn straight_run_without_pedestrians_scores_100() {
    let cfg = config(1, 0, 2, 100.0);
    let sc = Scenario { robots: vec![DVec2::new(0.0, -10.0)], humans: vec![], pois: vec![DVec2::new(0.0, -5.0), DVec2::new(0.0, 5.0)] };
    let mut env = Env::from_scenario(cfg, &sc, 0).unwrap();
    let m = run_episode(&mut env, &mut Fixed(DVec2::new(0.0, 1.0)), 0, None).unwrap();
    assert_eq!(m.outcome, Outcome::Success);
    assert_eq!(m.allocation_score, 100.0);
    assert_eq!(m.time_efficiency, 1.0);
    assert_eq!((m.discomfort_frequency, m.discomfort_severity, m.collisions), (0.0, 0.0, 0));
    assert_eq!(m.social_score, 100.0);
    assert_eq!(m.min_human_distance, None);
    // 14.7 m driven: the second POI counts at 0.3 m before its centre.
    assert!((m.path_length - 14.75).abs() < 1e-9, "{}", m.path_length);
}

#[test]
fn timeout_after_one_of_two_pois() {
    let cfg = config(1, 0, 2, 8.0);
    let sc = Scenario { robots: vec![DVec2::new(0.0, -10.0)], humans: vec![], pois: vec![DVec2::new(0.0, -5.0), DVec2::new(0.0, 5.0)] };
    let mut env = Env::from_scenario(cfg, &sc, 0).unwrap();
    // The first POI (5 m) is reached in time, the second (15 m) is not.
    let m = run_episode(&mut env, &mut Fixed(DVec2::new(0.0, 1.0)), 0, None).unwrap();
    assert_eq!(m.outcome, Outcome::Timeout);
    assert_eq!(m.allocation_score, 50.0);
    assert_eq!(m.time, 8.0);
    // Straight to the first POI: its visit came at 4.75 s for 5 m, capped at 1.
    assert_eq!(m.time_efficiency, 1.0);
    assert_eq!(m.social_score, 100.0);
}

#[test]
fn walking_beside_a_pedestrian_is_uncomfortable_all_the_way() {
    // Pedestrian and robot side by side, 0.35 m apart (surface), same speed.
    let cfg = config(1, 1, 1, 100.0);
    let sc = Scenario {
        robots: vec![DVec2::new(0.0, 0.95)],
        humans: vec![(DVec2::ZERO, DVec2::new(100.0, 0.0), 1.0)],
        pois: vec![DVec2::new(10.0, 0.95)],
    };
    let mut env = Env::from_scenario(cfg, &sc, 0).unwrap();
    let m = run_episode(&mut env, &mut Fixed(DVec2::new(1.0, 0.0)), 0, None).unwrap();
    assert_eq!(m.outcome, Outcome::Success);
    assert_eq!(m.discomfort_frequency, 1.0);
    assert!((m.discomfort_severity - 0.10 / 0.45).abs() < 1e-9);
    assert!((m.min_human_distance.unwrap() - 0.35).abs() < 1e-9);
    assert_eq!(m.social_score, 0.0);
}

#[test]
fn standing_in_a_pedestrians_way_is_a_collision() {
    let cfg = config(1, 1, 1, 100.0);
    let sc = Scenario {
        robots: vec![DVec2::ZERO],
        humans: vec![(DVec2::new(4.0, 0.0), DVec2::new(-100.0, 0.0), 1.0)],
        pois: vec![DVec2::new(0.0, 20.0)],
    };
    let mut env = Env::from_scenario(cfg, &sc, 0).unwrap();
    let m = run_episode(&mut env, &mut Fixed(DVec2::ZERO), 0, None).unwrap();
    assert_eq!(m.outcome, Outcome::Collision);
    assert_eq!(m.collisions, 1);
    assert_eq!(m.collisions_by_kind, hsam_eval::CollisionKinds { human: 1, robot: 0, obstacle: 0 });
    assert_eq!((m.allocation_score, m.social_score), (0.0, 0.0));
    // 3.4 m to close at 1 m/s: 14 steps, the last one the collision.
    assert_eq!(m.time, 3.5);
    assert!(m.discomfort_frequency > 0.0 && m.discomfort_frequency < 1.0);
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let seeds = scenario_seeds(Split::Test, 0, 24);
    for cfg in [shipped(0), shipped(1)] {
        for m in [Method::RtaOrca, Method::GreedyAstar] {
            let run = |threads| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| evaluate(&cfg, || m.build(&BaselineConfig::default()), &seeds, &|| {})).unwrap()
            };
            let one = run(1);
            let two = run(2);
            assert_eq!(one, two, "{m} on {}", cfg.name);
            let serial = hsam_eval::evaluate_serial(&cfg, || m.build(&BaselineConfig::default()), &seeds, &|| {}).unwrap();
            assert_eq!(one, serial, "{m} on {}", cfg.name);
            assert_eq!(one.iter().map(|e| e.seed).collect::<Vec<_>>(), seeds);
        }
    }
}

/// One classical controller per slot: lockstep play must equal playing the
/// episodes one by one, at every width (episodes of different lengths
/// finish at different steps and their slots take the next seeds).
struct PerSlot {
    method: Method,
    slots: Vec<Box<dyn Controller>>,
}

impl hsam_eval::BatchController for PerSlot {
    fn reset(&mut self, slot: usize, env: &Env, seed: u64) -> Result<(), ControllerError> {
        while self.slots.len() <= slot {
            self.slots.push(Box::new(self.method.build(&BaselineConfig::default())));
        }
        self.slots[slot].reset(env, seed)
    }
    fn act(&mut self, live: &[(usize, &Env)], actions: &mut [Action]) -> Result<(), ControllerError> {
        for (&(slot, env), a) in live.iter().zip(actions) {
            self.slots[slot].act(env, a)?;
        }
        Ok(())
    }
}

#[test]
fn lockstep_play_equals_one_by_one() {
    let seeds = scenario_seeds(Split::Validation, 3, 13);
    let cfg = shipped(0);
    for m in [Method::GreedyOrca, Method::RtaOrca] {
        let serial = hsam_eval::evaluate_serial(&cfg, || m.build(&BaselineConfig::default()), &seeds, &|| {}).unwrap();
        for width in [1, 4, 13, 20] {
            let ticks = std::cell::Cell::new(0);
            let mut ctrl = PerSlot { method: m, slots: Vec::new() };
            let lock = hsam_eval::evaluate_lockstep(&cfg, &mut ctrl, &seeds, width, &|| ticks.set(ticks.get() + 1)).unwrap();
            assert_eq!(lock, serial, "{m}, width {width}");
            assert_eq!(ticks.get(), seeds.len());
        }
    }
}

#[test]
fn seed_splits_do_not_overlap() {
    let a = scenario_seeds(Split::Train, 0, 1000);
    let b = scenario_seeds(Split::Test, 0, 1000);
    let c = scenario_seeds(Split::Validation, 0, 1000);
    let d = scenario_seeds(Split::Test, 1, 1000);
    for s in &b {
        assert!(!a.contains(s) && !c.contains(s) && !d.contains(s));
    }
}

#[test]
fn greedy_beats_random_allocation() {
    // Not a property of the code alone, but a regression guard on the
    // baselines: on 30 scenarios greedy-orca visits more POIs than rta-orca.
    let seeds = scenario_seeds(Split::Test, 0, 30);
    let cfg = shipped(0);
    let score = |m: Method| {
        let eps = evaluate(&cfg, || m.build(&BaselineConfig::default()), &seeds, &|| {}).unwrap();
        eps.iter().map(|e| e.allocation_score).sum::<f64>() / eps.len() as f64
    };
    let (g, r) = (score(Method::GreedyOrca), score(Method::RtaOrca));
    assert!(g > r + 10.0, "greedy {g} vs rta {r}");
}

/// Summed distance of the robots that get a target to it.
fn assigned_distance(env: &Env, targets: &[Option<usize>]) -> f64 {
    targets.iter().enumerate().filter_map(|(i, t)| t.map(|p| env.robots()[i].position.distance(env.pois()[p].position))).sum()
}

#[test]
fn hungarian_assignment_is_least_total_distance_and_greedy_for_one_robot() {
    use hsam_baselines::Allocator;
    // A crossing: greedy in index order sends robot 0 to the POI next to it
    // and robot 1 across the world (1 + 15 m); the assignment does 5 + 9 m.
    let sc = Scenario {
        robots: vec![DVec2::new(0.0, 0.0), DVec2::new(10.0, 0.0)],
        humans: vec![],
        pois: vec![DVec2::new(1.0, 0.0), DVec2::new(-5.0, 0.0)],
    };
    let env = Env::from_scenario(config(2, 0, 2, 60.0), &sc, 0).unwrap();
    let (mut g, mut h) = (vec![None; 2], vec![None; 2]);
    Allocator::Greedy.assign(&env, &mut g);
    Allocator::Hungarian.assign(&env, &mut h);
    assert_eq!((g, h.clone()), (vec![Some(0), Some(1)], vec![Some(1), Some(0)]));
    assert!((assigned_distance(&env, &h) - 14.0).abs() < 1e-9);

    // Along whole Hungarian-ORCA episodes: at every decision step the
    // choice is a least-distance matching (checked by brute force over every
    // way to give the deciding robots distinct free POIs), and Greedy's
    // when one robot decides.
    let cfg = shipped(1);
    for seed in scenario_seeds(Split::Test, 0, 3) {
        let mut env = Env::new(cfg.clone(), seed).unwrap();
        let mut ctrl = Method::HungarianOrca.build(&BaselineConfig::default());
        ctrl.reset(&env, seed).unwrap();
        let mut action = Action::zeros(cfg.robots.count);
        while !env.is_done() {
            action.clear(cfg.robots.count);
            ctrl.act(&env, &mut action).unwrap();
            let deciding: Vec<usize> = env.needs_decision().collect();
            if !deciding.is_empty() {
                let free: Vec<usize> = env
                    .unvisited()
                    .filter(|&p| !env.robots().iter().enumerate().any(|(j, r)| !deciding.contains(&j) && r.target == Some(p)))
                    .collect();
                let best = best_matching(&env, &deciding, &free);
                assert!((assigned_distance(&env, &action.targets) - best).abs() < 0.01 * deciding.len() as f64, "seed {seed}");
                if deciding.len() == 1 {
                    let mut g = vec![None; cfg.robots.count];
                    Allocator::Greedy.assign(&env, &mut g);
                    let d = |t: Option<usize>| t.map(|p| env.robots()[deciding[0]].position.distance(env.pois()[p].position));
                    assert_eq!(d(g[deciding[0]]).map(|x| (x * 1e3).round()), d(action.targets[deciding[0]]).map(|x| (x * 1e3).round()));
                }
            }
            env.step(&action).unwrap();
        }
    }
}

/// The least summed distance of matching `robots` to distinct `pois`
/// (as many as possible), by brute force.
fn best_matching(env: &Env, robots: &[usize], pois: &[usize]) -> f64 {
    fn go(env: &Env, robots: &[usize], pois: &[usize], used: &mut Vec<bool>, left: usize) -> f64 {
        let Some((&i, rest)) = robots.split_first() else { return 0.0 };
        let mut best = f64::INFINITY;
        for (k, &p) in pois.iter().enumerate() {
            if !used[k] {
                used[k] = true;
                best = best.min(env.robots()[i].position.distance(env.pois()[p].position) + go(env, rest, pois, used, left - 1));
                used[k] = false;
            }
        }
        // With fewer POIs than robots some idle: skipping this robot is allowed then.
        if robots.len() > left || best.is_infinite() {
            best = best.min(go(env, rest, pois, used, left));
        }
        best
    }
    go(env, robots, pois, &mut vec![false; pois.len()], pois.len())
}
