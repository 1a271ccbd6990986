//! Conformance of every shipped config under random actions (PettingZoo
//! style): no NaN anywhere, masks consistent, events consistent with rewards
//! and episode flags, entities where the config says they may be.

mod common;

use hsam_sim::obs::{self, HUMAN_FEATURES, ObsLayout, Observation, POI_FEATURES};
use hsam_sim::{Action, Crowd, Env, Event, SimConfig, StepOutcome};

fn check_placement(cfg: &SimConfig, env: &Env) {
    let half = cfg.world.size / 2.0;
    let inner = cfg.humans.circle_radius + cfg.pois.circle_margin;
    for p in env.pois() {
        assert!(p.position.x.abs() <= half && p.position.y.abs() <= half, "POI outside the world: {}", p.position);
        assert!(p.position.length() > inner, "POI inside the pedestrian circle: {}", p.position);
    }
    for (i, p) in env.pois().iter().enumerate() {
        for q in &env.pois()[..i] {
            assert!(p.position.distance(q.position) > cfg.pois.min_separation);
        }
    }
    let ring = cfg.robots.start_ring_radius;
    let slack = cfg.robots.start_noise * std::f64::consts::SQRT_2 + 1e-9;
    for r in env.robots() {
        assert!((r.position.length() - ring).abs() <= slack, "robot start off the ring: {}", r.position);
    }
    match cfg.humans.crowd {
        Crowd::Circle => {
            let on_circle = cfg.humans.circle_radius;
            let noise = cfg.humans.start_noise * std::f64::consts::SQRT_2 + 1e-9;
            for h in env.humans() {
                assert!((h.position.length() - on_circle).abs() <= noise, "pedestrian start off the circle: {}", h.position);
            }
        }
        Crowd::Roaming => {
            let gap = cfg.humans.radius + cfg.robots.radius + cfg.reward.discomfort_dist;
            for h in env.humans() {
                assert!(inside(cfg, h.position) && inside(cfg, h.goal), "pedestrian start or goal outside the world: {h:?}");
                assert!(env.robots().iter().all(|r| r.position.distance(h.position) > gap), "pedestrian starts next to a robot");
            }
        }
    }
}

/// Within the world, a pedestrian radius inside its border.
fn inside(cfg: &SimConfig, p: hsam_sim::DVec2) -> bool {
    let half = cfg.world.size / 2.0 - cfg.humans.radius;
    p.x.abs() <= half && p.y.abs() <= half
}

fn check_obs(env: &Env, layout: &ObsLayout, o: &Observation, me: usize) {
    let cfg = env.config();
    let rf = layout.robot_features();
    assert!(o.robots.iter().chain(&o.humans).chain(&o.pois).all(|x| x.is_finite()), "NaN in observation");
    for f in 0..layout.history {
        // Self is always visible, padding never.
        assert!(o.robot_mask[f * layout.robot_capacity]);
        for slot in env.robots().len()..layout.robot_capacity {
            assert!(!o.robot_mask[f * layout.robot_capacity + slot]);
        }
        for slot in 0..layout.robot_capacity {
            let row = &o.robots[(f * layout.robot_capacity + slot) * rf..(f * layout.robot_capacity + slot + 1) * rf];
            if !o.robot_mask[f * layout.robot_capacity + slot] {
                assert!(row.iter().all(|&x| x == 0.0), "masked robot row not zero");
            } else {
                let ids: f32 = row[hsam_sim::obs::ROBOT_BASE_FEATURES..].iter().sum();
                assert_eq!(ids, 1.0, "one-hot identity");
            }
        }
        for j in 0..layout.human_capacity {
            let m = o.human_mask[f * layout.human_capacity + j];
            let row = &o.humans[(f * layout.human_capacity + j) * HUMAN_FEATURES..][..HUMAN_FEATURES];
            if j >= env.humans().len() {
                assert!(!m);
            }
            if !m {
                assert!(row.iter().all(|&x| x == 0.0));
            }
        }
    }
    // Current frame: masks agree with the sensor range.
    let f = layout.history - 1;
    let me_pos = env.robots()[me].position;
    for (j, h) in env.humans().iter().enumerate() {
        let visible = h.position.distance(me_pos) <= cfg.robots.sensor_range;
        assert_eq!(o.human_mask[f * layout.human_capacity + j], visible, "pedestrian {j} mask vs range");
    }
    for (k, p) in env.pois().iter().enumerate() {
        assert!(o.poi_mask[k]);
        assert_eq!(o.action_mask[k], env.may_target(me, k, &Action::zeros(env.robots().len())));
        let others = env.robots().iter().enumerate().any(|(j, r)| j != me && r.target == Some(k));
        assert_eq!(o.action_mask[k], p.visited_by.is_none() && !(cfg.decisions.exclusive_targets && others));
        assert_eq!(o.pois[k * POI_FEATURES + 2], f32::from(p.visited_by.is_some()));
    }
    assert_eq!(o.needs_decision, env.robots()[me].needs_decision);
}

fn check_step(env: &Env, out: &StepOutcome) {
    let w = &env.config().reward;
    let all = out.events.iter().any(|e| matches!(e, Event::AllVisited));
    let timeout = out.events.iter().any(|e| matches!(e, Event::TimeLimit));
    assert!(!(all && timeout));
    assert_eq!(out.terminated || out.truncated, env.is_done());
    assert!(!(out.terminated && out.truncated));
    if all {
        assert!(out.terminated);
        assert!(env.pois().iter().all(|p| p.visited_by.is_some()));
    }
    if out.truncated {
        assert!(timeout && env.step_count() == env.config().max_steps());
    }
    let any_collision = out.events.iter().any(|e| matches!(e, Event::Collision { .. }));
    let crash_end = any_collision && env.config().on_collision == hsam_sim::CollisionRule::Terminate;
    let team_end = crash_end && w.collision_sharing == hsam_sim::CollisionSharing::Team;
    let colliders_pay = crash_end && !all && w.collision_sharing == hsam_sim::CollisionSharing::ColliderBootstrap;
    assert_eq!(out.bystanders.len(), out.rewards.len());
    for (i, &r) in out.rewards.iter().enumerate() {
        assert!(r.is_finite());
        let reached = out.events.iter().any(|e| matches!(e, Event::PoiVisited { robot, .. } if *robot == i));
        let collided = out.events.iter().any(|e| matches!(e, Event::Collision { robot, .. } if *robot == i));
        // Only the robots that did not collide, on a crash under collider_bootstrap, are cut.
        assert_eq!(out.bystanders[i], colliders_pay && !collided);
        if all {
            assert_eq!(r, w.all_visited);
        } else if team_end || (colliders_pay && collided) {
            // Every robot (team) or the colliders pay for the episode-ending collision:
            // collision + timeout + the time penalty left.
            assert!(out.terminated);
            let p = hsam_sim::reward::team_collision_penalty(w, env.step_count(), env.config().max_steps(), env.config().time_step);
            assert_eq!(r, p);
            assert!(r <= w.collision + w.timeout);
        } else if reached {
            assert_eq!(r, w.poi_reached);
        } else if collided {
            assert_eq!(r, w.collision);
            assert!(out.min_human_distance[i] < 0.0 || out.events.iter().any(|e| matches!(e, Event::Collision { robot, with: hsam_sim::Collider::Robot(_) | hsam_sim::Collider::Obstacle } if *robot == i)));
        } else if timeout {
            assert_eq!(r, w.timeout);
        } else if out.min_human_distance[i] <= w.discomfort_dist {
            assert!((w.discomfort_floor..0.0).contains(&r));
            assert!(out.events.iter().any(|e| matches!(e, Event::Discomfort { robot, .. } if *robot == i)));
        } else if w.robot_discomfort_dist > 0.0 && out.min_robot_distance[i] <= w.robot_discomfort_dist {
            assert!((w.discomfort_floor..0.0).contains(&r));
        } else {
            // Progress term: at most v_pref · dt · weight.
            let cap = env.config().robots.v_pref * env.config().time_step * w.progress_weight + 1e-9;
            assert!(r <= cap, "progress reward {r} above {cap}");
        }
    }
    // Visits are by the visiting robot's own target.
    for e in &out.events {
        if let Event::PoiVisited { robot, poi } = *e {
            assert_eq!(env.pois()[poi].visited_by, Some(robot));
            assert_eq!(env.robots()[robot].target.or(Some(poi)), Some(poi));
        }
    }
}

#[test]
fn shipped_configs_conform_under_random_actions() {
    let mut seen = [0usize; 5]; // visits, collisions, discomfort, truncations, crash bystanders
    let variants = common::shipped().into_iter().chain(common::roaming()).flat_map(|c| {
        let mut cont = c.clone();
        cont.on_collision = hsam_sim::CollisionRule::Continue;
        cont.reward.robot_discomfort_dist = 0.45;
        let mut blame = c.clone();
        blame.reward.collision_sharing = hsam_sim::CollisionSharing::ColliderBootstrap;
        [c, cont, blame]
    });
    for cfg in variants {
        let layout = ObsLayout::new(&cfg);
        let mut obs = Observation::new(&layout);
        let mut state = Vec::new();
        let mut visits = 0;
        let mut farthest = 0.0f64;
        for seed in 0..20 {
            let mut env = Env::new(cfg.clone(), seed).unwrap();
            check_placement(&cfg, &env);
            let mut ctrl = common::RandomActions::new(seed);
            let mut action = Action::default();
            loop {
                for i in 0..env.robots().len() {
                    obs::observe_into(&env, &layout, i, &mut obs);
                    check_obs(&env, &layout, &obs, i);
                }
                obs::global_state_into(&env, &layout, &mut state);
                assert_eq!(state.len(), layout.state_len());
                assert!(state.iter().all(|x| x.is_finite()));
                ctrl.act(&env, &mut action);
                let out = env.step(&action).unwrap();
                for r in env.robots() {
                    assert!(r.velocity.length() <= cfg.robots.v_pref + 1e-12, "velocity not clipped");
                    assert!(r.position.is_finite());
                }
                for h in env.humans() {
                    assert!(h.position.is_finite() && h.velocity.length() <= cfg.humans.speed_max + 1e-9);
                    match cfg.humans.crowd {
                        Crowd::Circle => assert!(h.goal.length() <= cfg.humans.circle_radius + cfg.humans.start_noise * 1.5),
                        Crowd::Roaming => {
                            assert!(inside(&cfg, h.goal), "roaming goal outside the world: {}", h.goal);
                            farthest = farthest.max(h.position.length());
                        }
                    }
                }
                visits += out.events.iter().filter(|e| matches!(e, Event::PoiVisited { .. })).count();
                seen[0] += out.events.iter().filter(|e| matches!(e, Event::PoiVisited { .. })).count();
                seen[1] += out.events.iter().filter(|e| matches!(e, Event::Collision { .. })).count();
                seen[2] += out.events.iter().filter(|e| matches!(e, Event::Discomfort { .. })).count();
                seen[3] += usize::from(out.truncated);
                seen[4] += out.bystanders.iter().filter(|&&b| b).count();
                check_step(&env, &out);
                if out.terminated || out.truncated {
                    assert!(env.step(&action).is_err(), "stepping a finished episode must fail");
                    break;
                }
            }
        }
        assert!(visits > 0, "{}: random actions never visited a POI; the test exercises too little", cfg.name);
        if cfg.humans.crowd == Crowd::Roaming {
            // Roaming pedestrians reach the far parts of the world, not only the middle.
            assert!(farthest > 0.8 * cfg.world.size / 2.0, "{}: pedestrians stayed within {farthest} m of the centre", cfg.name);
        }
    }
    assert!(seen.iter().all(|&k| k > 0), "every kind of event must occur: {seen:?}");
}

#[test]
fn invalid_actions_are_rejected() {
    let cfg = common::shipped().remove(0);
    let mut env = Env::new(cfg.clone(), 3).unwrap();
    let n = cfg.robots.count;
    let mut a = Action::zeros(n);
    a.targets[0] = Some(cfg.pois.count);
    assert!(matches!(env.step(&a), Err(hsam_sim::SimError::InvalidAction { robot: 0, .. })));
    let mut a = Action::zeros(n);
    a.velocities[1] = hsam_sim::DVec2::new(f64::NAN, 0.0);
    assert!(matches!(env.step(&a), Err(hsam_sim::SimError::InvalidAction { robot: 1, .. })));
    assert!(env.step(&Action::zeros(n + 1)).is_err());
    // A decision is valid only when asked for.
    let mut a = Action::zeros(n);
    a.targets[0] = Some(0);
    env.step(&a).unwrap();
    assert!(matches!(env.step(&a), Err(hsam_sim::SimError::InvalidAction { robot: 0, .. })));
}
