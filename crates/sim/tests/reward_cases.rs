//! One test per reward case, on hand-made scenarios stepped through the env.

use hsam_sim::reward::team_collision_penalty;
use hsam_sim::{Action, CollisionSharing, DVec2, Env, Event, Scenario, SimConfig};

fn config(robots: usize, humans: usize, pois: usize, time_limit: f64) -> SimConfig {
    let text = format!(
        r#"
        name = "hand"
        time_limit = {time_limit}
        robots = {{ count = {robots} }}
        humans = {{ count = {humans}, goal_change_prob = 0.0, speed_min = 1.0, speed_max = 1.0 }}
        pois = {{ count = {pois} }}
        "#
    );
    toml::from_str(&text).unwrap()
}

type P = (f64, f64);

/// Robots, (pedestrian start, goal) pairs at 1 m/s, POIs.
fn scenario(robots: &[P], humans: &[(P, P)], pois: &[P]) -> Scenario {
    let v = |p: &P| DVec2::new(p.0, p.1);
    Scenario {
        robots: robots.iter().map(v).collect(),
        humans: humans.iter().map(|(p, g)| (v(p), v(g), 1.0)).collect(),
        pois: pois.iter().map(v).collect(),
    }
}

/// Steps with constant velocities; a deciding robot takes its POI from
/// `targets`, or the first unvisited one once that is visited.
fn run(env: &mut Env, velocities: &[DVec2], targets: &[usize]) -> Vec<hsam_sim::StepOutcome> {
    let mut outs = Vec::new();
    while !env.is_done() {
        let mut a = Action::zeros(velocities.len());
        for i in env.needs_decision().collect::<Vec<_>>() {
            a.targets[i] = Some(targets[i]).filter(|&t| env.pois()[t].visited_by.is_none()).or(env.unvisited().next());
        }
        a.velocities.copy_from_slice(velocities);
        outs.push(env.step(&a).unwrap());
    }
    outs
}

#[test]
fn progress_minus_time_penalty_then_poi_reached_then_all_visited() {
    let cfg = config(1, 0, 2, 100.0);
    let mut env = Env::from_scenario(cfg, &scenario(&[(0.0, -10.0)], &[], &[(0.0, -9.0), (0.0, 10.0)]), 0).unwrap();
    let outs = run(&mut env, &[DVec2::new(0.0, 1.0)], &[0]);
    // Step 1: 0.25 m of progress, t = 0.25 s.
    assert!((outs[0].rewards[0] - (0.5 * 0.25 - 0.001 * 0.25)).abs() < 1e-12);
    // At y = -9.25 the robot is within 0.3 m of the first POI: +25, then a new decision.
    assert_eq!(outs[2].rewards[0], 25.0);
    assert!(outs[2].events.contains(&Event::PoiVisited { robot: 0, poi: 0 }));
    assert!(!outs[2].terminated);
    // The run continues to the second POI (the robot keeps heading +y), +100 at the end.
    let last = outs.last().unwrap();
    assert_eq!(last.rewards[0], 100.0);
    assert!(last.terminated && !last.truncated);
    assert!(last.events.contains(&Event::AllVisited));
}

#[test]
fn collision_between_robots() {
    let cfg = config(2, 0, 2, 100.0);
    let mut env = Env::from_scenario(cfg, &scenario(&[(-1.0, 0.0), (1.0, 0.0)], &[], &[(10.0, 10.0), (-10.0, 10.0)]), 0).unwrap();
    let outs = run(&mut env, &[DVec2::new(1.0, 0.0), DVec2::new(-1.0, 0.0)], &[0, 1]);
    let last = outs.last().unwrap();
    // Team sharing (the default): collision + timeout + the time penalty of steps 4..=400.
    let rest: f64 = (4..=400).map(|s| 0.001 * 0.25 * f64::from(s)).sum();
    for r in &last.rewards {
        assert!((r - (-200.0 - rest)).abs() < 1e-9, "{r}");
    }
    assert!(last.terminated && !last.truncated);
    // Surfaces touch when centres are 0.6 m apart: after 0.7 m each, step 3.
    assert_eq!(outs.len(), 3);
}

/// Returns of both robots over an episode where robot 1 stands in a
/// pedestrian's way (`dodge = false`: collision at 3.5 s) or steps aside.
fn teammate_episode(sharing: CollisionSharing, dodge: bool) -> (Vec<f64>, bool) {
    let (returns, collided, _) = teammate_episode_ends(sharing, dodge);
    (returns, collided)
}

/// [`teammate_episode`] and the last step's bystanders.
fn teammate_episode_ends(sharing: CollisionSharing, dodge: bool) -> (Vec<f64>, bool, Vec<bool>) {
    let mut cfg = config(2, 1, 2, 10.0);
    cfg.reward.collision_sharing = sharing;
    let sc = scenario(&[(-10.0, 10.0), (0.0, 0.0)], &[((4.0, 0.0), (-100.0, 0.0))], &[(30.0, 10.0), (30.0, 0.0)]);
    let mut env = Env::from_scenario(cfg, &sc, 0).unwrap();
    let mut returns = vec![0.0; 2];
    let mut collided = false;
    let mut bystanders = Vec::new();
    while !env.is_done() {
        let mut a = Action::zeros(2);
        for i in env.needs_decision().collect::<Vec<_>>() {
            a.targets[i] = Some(i);
        }
        if dodge && env.step_count() < 6 {
            a.velocities[1] = DVec2::new(0.0, -1.0);
        }
        let out = env.step(&a).unwrap();
        collided |= out.events.iter().any(|e| matches!(e, Event::Collision { .. }));
        for (r, x) in returns.iter_mut().zip(&out.rewards) {
            *r += x;
        }
        bystanders = out.bystanders;
    }
    (returns, collided, bystanders)
}

#[test]
fn a_collision_never_pays_better_than_going_on() {
    let (crash, c1) = teammate_episode(CollisionSharing::Team, false);
    let (go_on, c2) = teammate_episode(CollisionSharing::Team, true);
    assert!(c1 && !c2);
    // Neither the idle teammate nor the collider gains from the collision,
    // although going on ends in the −100 time-limit case.
    assert!(crash[0] < go_on[0] && crash[1] < go_on[1], "crash {crash:?} vs going on {go_on:?}");
    assert!(go_on[0] < -100.0);
    // Read literally (collider only), the teammate's return rises by the
    // time-limit penalty it is spared: the loophole that team sharing closes.
    let (crash, _) = teammate_episode(CollisionSharing::Collider, false);
    let (go_on, _) = teammate_episode(CollisionSharing::Collider, true);
    assert!(crash[0] > go_on[0] + 90.0, "collider-only: {crash:?} vs {go_on:?}");
    assert!(
        (crash[1] - go_on[1]).abs() < 10.0,
        "the collider pays about what a timeout costs (plus the discomfort before the hit): {crash:?} vs {go_on:?}"
    );
    // Collider-bootstrap: the collider pays the team's cost, the teammate's
    // return is cut at the crash (a bystander, bootstrapped by learners), not
    // ended, so the crash spares it nothing it would have to pay going on.
    let (crash, c1, ends) = teammate_episode_ends(CollisionSharing::ColliderBootstrap, false);
    let (go_on, c2, go_on_ends) = teammate_episode_ends(CollisionSharing::ColliderBootstrap, true);
    assert!(c1 && !c2);
    assert_eq!(ends, vec![true, false]);
    assert_eq!(go_on_ends, vec![false, false]);
    assert!(crash[1] < go_on[1] - 90.0, "the collider pays more than going on: {crash:?} vs {go_on:?}");
    let (team_crash, _) = teammate_episode(CollisionSharing::Team, false);
    assert_eq!(crash[1], team_crash[1], "the collider pays what team sharing charges every robot");
    assert!(crash[0] > team_crash[0] + 150.0, "the bystander keeps its own rewards: {crash:?} vs {team_crash:?}");
}

#[test]
fn collision_with_pedestrian_found_by_the_swept_check() {
    // A pedestrian and the robot cross through each other within one step:
    // at the end of the step they are apart, the swept check still sees it.
    let mut cfg = config(1, 1, 1, 100.0);
    cfg.time_step = 1.0;
    let mut env = Env::from_scenario(cfg, &scenario(&[(-0.5, 0.0)], &[((0.7, 0.0), (-100.0, 0.0))], &[(20.0, 20.0)]), 0).unwrap();
    let outs = run(&mut env, &[DVec2::new(1.0, 0.0)], &[0]);
    assert_eq!(outs.len(), 1);
    assert!(matches!(outs[0].events[0], Event::Collision { robot: 0, with: hsam_sim::Collider::Human(0) }));
    assert!(env.robots()[0].position.distance(env.humans()[0].position) > 0.6, "end states alone show no collision");
    assert_eq!(outs[0].rewards[0], team_collision_penalty(&env.config().reward, 1, 100, 1.0));
    let mut cfg = config(1, 1, 1, 100.0);
    cfg.time_step = 1.0;
    cfg.reward.collision_sharing = CollisionSharing::Collider;
    let mut env = Env::from_scenario(cfg, &scenario(&[(-0.5, 0.0)], &[((0.7, 0.0), (-100.0, 0.0))], &[(20.0, 20.0)]), 0).unwrap();
    assert_eq!(run(&mut env, &[DVec2::new(1.0, 0.0)], &[0])[0].rewards[0], -100.0);
}

#[test]
fn timeout_with_pois_left() {
    let cfg = config(2, 0, 2, 1.0);
    let mut env = Env::from_scenario(cfg, &scenario(&[(-1.0, 0.0), (1.0, 0.0)], &[], &[(10.0, 10.0), (-10.0, 10.0)]), 0).unwrap();
    let outs = run(&mut env, &[DVec2::ZERO, DVec2::ZERO], &[0, 1]);
    assert_eq!(outs.len(), 4);
    let last = outs.last().unwrap();
    assert_eq!(last.rewards, vec![-100.0, -100.0]);
    assert!(last.truncated && !last.terminated);
    // Before the limit: no progress, only the time penalty.
    assert!((outs[0].rewards[0] + 0.001 * 0.25).abs() < 1e-12);
}

#[test]
fn discomfort_inverse_distance_and_floor() {
    // A pedestrian walks +x at 1 m/s; the robot drives beside it at the same
    // speed, 0.95 m (surface 0.35 m) or 0.65 m (surface 0.05 m) away.
    for (offset, expected) in [(0.95, -1.0 / 0.35), (0.65, -5.0)] {
        let cfg = config(1, 1, 1, 2.0);
        let mut env = Env::from_scenario(cfg, &scenario(&[(0.0, offset)], &[((0.0, 0.0), (100.0, 0.0))], &[(30.0, 30.0)]), 0).unwrap();
        let outs = run(&mut env, &[DVec2::new(1.0, 0.0)], &[0]);
        for o in &outs[..outs.len() - 1] {
            assert!((o.min_human_distance[0] - (offset - 0.6)).abs() < 1e-9);
            assert!((o.rewards[0] - expected).abs() < 1e-9, "offset {offset}: {}", o.rewards[0]);
            assert!(matches!(o.events[0], Event::Discomfort { robot: 0, human: 0, .. }));
        }
    }
}

#[test]
fn robot_proximity_inverse_distance_only_when_configured() {
    // Two robots drive +x side by side at 1 m/s, 0.95 m apart (surface 0.35 m).
    let make = |robot_dist: f64| {
        let mut cfg = config(2, 0, 2, 2.0);
        cfg.reward.robot_discomfort_dist = robot_dist;
        let mut env = Env::from_scenario(cfg, &scenario(&[(0.0, 0.0), (0.0, 0.95)], &[], &[(30.0, 30.0), (30.0, -30.0)]), 0).unwrap();
        run(&mut env, &[DVec2::new(1.0, 0.0), DVec2::new(1.0, 0.0)], &[0, 1])
    };
    let (paper, shaped) = (make(0.0), make(0.45));
    assert_eq!(paper.len(), shaped.len());
    for (p, s) in paper[..paper.len() - 1].iter().zip(&shaped) {
        for i in 0..2 {
            assert!((p.min_robot_distance[i] - 0.35).abs() < 1e-9, "{}", p.min_robot_distance[i]);
            assert!(p.rewards[i] > -0.01, "the paper's reward has no robot proximity case: {}", p.rewards[i]);
            assert!((s.rewards[i] + 1.0 / 0.35).abs() < 1e-9, "{}", s.rewards[i]);
        }
        assert!(s.events.iter().all(|e| !matches!(e, Event::Discomfort { .. })), "discomfort events stay about pedestrians");
    }
}
