//! Reallocation: decision steps besides the start and a visited target, one
//! test per trigger of `[sim.decisions]`, and none without them.

use hsam_sim::{Action, DVec2, DecisionConfig, Env, Scenario, SimConfig};

fn config(decisions: DecisionConfig) -> SimConfig {
    let mut cfg: SimConfig = toml::from_str(
        r#"
        name = "realloc"
        time_limit = 20.0
        robots = { count = 1 }
        humans = { count = 1, goal_change_prob = 0.0, speed_min = 1.0, speed_max = 1.0 }
        pois = { count = 2 }
        "#,
    )
    .unwrap();
    cfg.decisions = decisions;
    cfg.validate().unwrap();
    cfg
}

/// The robot stands still with target POI 0 at (10, 0); a pedestrian walks
/// down x = 10 from y = 6 through the POI. Returns the steps (1-based, after
/// which) the robot needed a decision, and its target after each step.
fn decision_steps(decisions: DecisionConfig) -> (Vec<u32>, Vec<Option<usize>>) {
    let sc = Scenario {
        robots: vec![DVec2::ZERO],
        humans: vec![(DVec2::new(10.0, 6.0), DVec2::new(10.0, -100.0), 1.0)],
        pois: vec![DVec2::new(10.0, 0.0), DVec2::new(-10.0, 0.0)],
    };
    let mut env = Env::from_scenario(config(decisions), &sc, 0).unwrap();
    let (mut steps, mut targets) = (Vec::new(), Vec::new());
    let mut first = true;
    while !env.is_done() {
        let mut a = Action::zeros(1);
        if env.robots()[0].needs_decision && first {
            a.targets[0] = Some(0);
            first = false;
        }
        // Later decisions answer None: the robot keeps its target.
        env.step(&a).unwrap();
        if env.robots()[0].needs_decision {
            steps.push(env.step_count());
        }
        targets.push(env.robots()[0].target);
    }
    (steps, targets)
}

#[test]
fn without_triggers_a_robot_with_a_target_is_never_asked_again() {
    let (steps, targets) = decision_steps(DecisionConfig::default());
    assert!(steps.is_empty(), "{steps:?}");
    assert!(targets.iter().all(|&t| t == Some(0)));
}

#[test]
fn a_pedestrian_coming_near_the_target_triggers_one_decision() {
    let (steps, targets) =
        decision_steps(DecisionConfig { pedestrian_near_target: Some(2.0), interval: None, ..DecisionConfig::default() });
    // The pedestrian is 6 m away at 1 m/s: within 2 m after 4 s (step 16), and stays near
    // until it is 2 m past the POI (step 32); the trigger is the entering step only.
    assert_eq!(steps, vec![16], "{steps:?}");
    // Answering None keeps the target.
    assert!(targets.iter().all(|&t| t == Some(0)));
}

#[test]
fn an_interval_triggers_decisions_every_interval() {
    let (steps, _) = decision_steps(DecisionConfig { pedestrian_near_target: None, interval: Some(2.5), ..DecisionConfig::default() });
    let expect: Vec<u32> = (1..=7).map(|k| 10 * k).collect();
    assert_eq!(steps, expect);
}

#[test]
fn bad_trigger_values_are_refused_with_the_field_named() {
    for (d, field) in [
        (
            DecisionConfig { pedestrian_near_target: Some(-1.0), interval: None, ..DecisionConfig::default() },
            "decisions.pedestrian_near_target",
        ),
        (DecisionConfig { pedestrian_near_target: None, interval: Some(0.1), ..DecisionConfig::default() }, "decisions.interval"),
    ] {
        let mut cfg = config(DecisionConfig::default());
        cfg.decisions = d;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}

/// Two robots at the origin, POIs at (10, 0) and (-10, 0).
fn two_robots(exclusive: bool) -> Env {
    let mut cfg = config(DecisionConfig { exclusive_targets: exclusive, ..DecisionConfig::default() });
    cfg.robots.count = 2;
    cfg.humans.count = 0;
    let sc = Scenario {
        robots: vec![DVec2::new(0.0, 1.0), DVec2::new(0.0, -1.0)],
        humans: vec![],
        pois: vec![DVec2::new(10.0, 0.0), DVec2::new(-10.0, 0.0)],
    };
    Env::from_scenario(cfg, &sc, 0).unwrap()
}

#[test]
fn exclusive_targets_mask_and_refuse_another_robots_target() {
    let layout = hsam_sim::obs::ObsLayout::new(two_robots(true).config());
    let mut obs = hsam_sim::obs::Observation::new(&layout);
    // Deciding on the same step: the second robot may not take the first one's choice.
    let env = two_robots(true);
    let mut a = Action::zeros(2);
    a.targets[0] = Some(0);
    assert!(!env.may_target(1, 0, &a) && env.may_target(1, 1, &a));
    assert_eq!(env.legal_targets(1, &a).collect::<Vec<_>>(), vec![1]);
    a.targets[1] = Some(0);
    let err = two_robots(true).step(&a).unwrap_err().to_string();
    assert!(err.contains("robot 1") && err.contains("exclusive_targets"), "{err}");
    // A target taken earlier: masked in the other robot's observation, refused in its action.
    let mut env = two_robots(true);
    let mut a = Action::zeros(2);
    a.targets[0] = Some(0);
    env.step(&a).unwrap();
    assert!(env.robots()[1].needs_decision);
    hsam_sim::obs::observe_into(&env, &layout, 1, &mut obs);
    assert_eq!(obs.action_mask[..2], [false, true]);
    let mut b = Action::zeros(2);
    b.targets[1] = Some(0);
    assert!(env.step(&b).is_err());
    b.targets[1] = Some(1);
    env.step(&b).unwrap();
    assert_eq!(env.robots()[1].target, Some(1));
}

#[test]
fn without_exclusive_targets_robots_may_share_one() {
    let mut env = two_robots(false);
    let mut a = Action::zeros(2);
    a.targets = vec![Some(0), Some(0)];
    env.step(&a).unwrap();
    assert_eq!((env.robots()[0].target, env.robots()[1].target), (Some(0), Some(0)));
    let layout = hsam_sim::obs::ObsLayout::new(env.config());
    let mut obs = hsam_sim::obs::Observation::new(&layout);
    hsam_sim::obs::observe_into(&env, &layout, 1, &mut obs);
    assert_eq!(obs.action_mask[..2], [true, true]);
}
