//! Imitation warm start: behaviour cloning of Greedy-ORCA on 200 episodes of
//! configs/tiny.toml agrees with the demonstrator's macro choices on ≥ 90 %
//! of the held-out decisions (episodes the cloning never saw).

use hsam_baselines::{BaselineConfig, Method};
use hsam_policy::{LearnedMethod, PolicyConfig};
use hsam_sim::SimConfig;
use hsam_train::imitate::{self, ImitationConfig};
use hsam_train::{TrainConfig, Trainer};
use tch::Device;

fn tiny() -> SimConfig {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/tiny.toml")).unwrap();
    let table: toml::Table = toml::from_str(&text).unwrap();
    table["sim"].clone().try_into().unwrap()
}

#[test]
fn behaviour_cloning_agrees_with_greedy_on_held_out_decisions() {
    let sim = tiny();
    let train = TrainConfig { threads: 1, ..TrainConfig::default() };
    let mut t = Trainer::new(sim.clone(), PolicyConfig::default(), train, LearnedMethod::MlpSamarl, 3, Device::Cpu).unwrap();
    let demos = imitate::collect(&sim, &BaselineConfig::default(), Method::GreedyOrca, 3, 200, 0.99).unwrap();
    assert_eq!(demos.episodes.len(), 200);
    // Every decision of the demonstrator is recorded with a legal target.
    let steps: Vec<_> = demos.episodes.iter().flatten().collect();
    let decisions: Vec<_> = steps.iter().filter(|s| s.target.is_some()).collect();
    assert!(decisions.len() >= 200 * sim.pois.count / 2, "{} decisions", decisions.len());
    for s in &decisions {
        let t = s.target.unwrap() as usize;
        assert!(s.obs.needs_decision && s.obs.action_mask[t]);
    }
    let before = t.net.actor(&hsam_policy::ObsBatch::new(&[&steps[0].obs], t.layout(), Device::Cpu)).local_mean;
    let cfg = ImitationConfig { epochs: 5, ..ImitationConfig::default() };
    let report = t.imitate(&demos, &cfg).unwrap();
    eprintln!("{report:?}");
    let agreement = report.macro_agreement.unwrap();
    assert!(agreement >= 0.9, "held-out macro agreement {agreement}");
    let error = report.local_velocity_error.unwrap();
    assert!(error < 0.3, "held-out velocity error {error} m/s");
    let after = t.net.actor(&hsam_policy::ObsBatch::new(&[&steps[0].obs], t.layout(), Device::Cpu)).local_mean;
    assert!((before - after).abs().max().double_value(&[]) > 1e-3, "cloning changed the policy");
}

/// DAgger's data: driven by the demonstrator itself it is the plain
/// demonstrations, step for step; driven by another controller it follows
/// that controller's episode while the labels stay the demonstrator's.
#[test]
fn dagger_episodes_follow_the_driver_and_keep_the_demonstrators_labels() {
    let sim = tiny();
    let b = BaselineConfig::default();
    let plain = imitate::collect(&sim, &b, Method::GreedyOrca, 5, 3, 0.99).unwrap();
    let mut same = Method::GreedyOrca.build(&b);
    let driven = imitate::collect_on_learner(&sim, &b, Method::GreedyOrca, &mut same, 5, 3, 0, 0.99).unwrap();
    assert_eq!(plain.episodes.len(), driven.episodes.len());
    for (p, d) in plain.episodes.iter().zip(&driven.episodes) {
        assert_eq!(p.len(), d.len());
        for (x, y) in p.iter().zip(d) {
            assert!(x.obs == y.obs && x.velocity == y.velocity && x.target == y.target && x.ret == y.ret);
        }
    }

    // RTA-ORCA drives round 1, Greedy-ORCA labels: the episodes are RTA-ORCA's own.
    let mut rta = Method::RtaOrca.build(&b);
    let round = imitate::collect_on_learner(&sim, &b, Method::GreedyOrca, &mut rta, 5, 3, 1, 0.99).unwrap();
    let robots = sim.robots.count;
    let mut differs = false;
    for (e, steps) in round.episodes.iter().enumerate() {
        let seed = hsam_eval::scenario_seed(hsam_eval::Split::Train, 5, imitate::DEMO_SCENARIO_OFFSET + 3 + e as u64);
        let mut env = hsam_sim::Env::new(sim.clone(), seed).unwrap();
        let mut ctrl = Method::RtaOrca.build(&b);
        hsam_eval::run_episode(&mut env, &mut ctrl, seed, None).unwrap();
        assert_eq!(steps.len(), robots * env.step_count() as usize, "episode {e}: RTA-ORCA's length");
        let mut greedy = Method::GreedyOrca.build(&b);
        let mut own = hsam_sim::Env::new(sim.clone(), seed).unwrap();
        hsam_eval::run_episode(&mut own, &mut greedy, seed, None).unwrap();
        differs |= own.step_count() != env.step_count();
        for s in steps.iter().filter(|s| s.target.is_some()) {
            assert!(s.obs.needs_decision && s.obs.action_mask[s.target.unwrap() as usize]);
        }
    }
    assert!(differs, "RTA-ORCA's episodes are not Greedy-ORCA's, so the test can tell them apart");
}

/// `warm_start` with DAgger rounds: each round adds the clone's own episodes
/// to the data and clones again.
#[test]
fn warm_start_runs_every_dagger_round_on_growing_data() {
    let sim = tiny();
    let train = TrainConfig { threads: 1, ..TrainConfig::default() };
    let mut t = Trainer::new(sim, PolicyConfig::default(), train, LearnedMethod::MlpSamarl, 3, Device::Cpu).unwrap();
    let cfg = ImitationConfig { episodes: 6, epochs: 1, dagger_rounds: 2, ..ImitationConfig::default() };
    let mut rounds = Vec::new();
    let report = t.warm_start(&BaselineConfig::default(), Method::GreedyOrca, &cfg, &mut |k, r| rounds.push((k, r.robot_steps))).unwrap();
    assert_eq!(rounds.iter().map(|&(k, _)| k).collect::<Vec<_>>(), [0, 1, 2]);
    assert!(rounds.windows(2).all(|w| w[1].1 > w[0].1), "{rounds:?}");
    assert_eq!(report.robot_steps, rounds[2].1);
}

/// Each demonstration step's clearance is the surface distance to the
/// nearest robot or pedestrian of the current frame, as the observation
/// shows it (positions relative to the robot, radius in column 4).
#[test]
fn clearance_is_the_nearest_surface_distance_in_the_current_frame() {
    let sim = tiny();
    let layout = hsam_sim::obs::ObsLayout::new(&sim);
    let demos = imitate::collect(&sim, &BaselineConfig::default(), Method::GreedyOrca, 7, 5, 0.99).unwrap();
    let (rw, hw) = (layout.robot_features(), hsam_sim::obs::HUMAN_FEATURES);
    let current = layout.history - 1;
    let (mut checked, mut near) = (0, 0);
    for s in demos.episodes.iter().flatten() {
        let o = &s.obs;
        let row = |v: &[f32], w: usize, k: usize| v[k * w..k * w + 5].to_vec();
        let me = row(&o.robots, rw, current * layout.robot_capacity);
        let surface = |x: &[f32]| f64::from(x[0].hypot(x[1]) - x[4] - me[4]);
        let robots = (1..layout.robot_capacity)
            .filter(|&k| o.robot_mask[current * layout.robot_capacity + k])
            .map(|k| surface(&row(&o.robots, rw, current * layout.robot_capacity + k)));
        let humans = (0..layout.human_capacity)
            .filter(|&k| o.human_mask[current * layout.human_capacity + k])
            .map(|k| surface(&row(&o.humans, hw, current * layout.human_capacity + k)));
        let seen = robots.chain(humans).fold(f64::INFINITY, f64::min);
        if seen.is_finite() {
            assert!((seen - f64::from(s.clearance)).abs() < 1e-3, "observed {seen} m, recorded {} m", s.clearance);
            checked += 1;
        } else {
            assert!(f64::from(s.clearance) > sim.robots.sensor_range - 2.0 * sim.robots.radius.max(sim.humans.radius));
        }
        near += usize::from(f64::from(s.clearance) < imitate::NEAR_CLEARANCE);
    }
    assert!(checked > 100 && near > 0, "{checked} steps checked, {near} near");
}
