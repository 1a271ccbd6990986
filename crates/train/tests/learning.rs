//! Hyper-SAMARL learns the tiny task: one robot, no pedestrians, three POIs
//! in a small world; after a fixed-seed budget of 60 iterations (30,720 env
//! steps) its allocation score on 20 held-out test scenarios is at least 90.
//!
//! The timeout penalty is 0 here: with the paper's −100 at the time limit,
//! a random initial policy sees that penalty in every episode and the
//! advantage of progressing towards a POI drowns in it (measured: the same
//! budget then ends at AS 7). `HSAM_LEARN_ITERS` and `HSAM_LEARN_METHOD`
//! change the budget and method for experiments.

use hsam_eval::{Split, evaluate_serial, scenario_seeds};
use hsam_policy::{LearnedMethod, PolicyConfig};
use hsam_sim::SimConfig;
use hsam_train::{ActionMode, LearnedController, TrainConfig, Trainer};
use tch::Device;

pub fn tiny() -> SimConfig {
    toml::from_str(
        r#"
        name = "learn"
        time_limit = 30.0
        world = { size = 10.0 }
        robots = { count = 1, start_ring_radius = 2.5 }
        humans = { count = 0, circle_radius = 1.5 }
        pois = { count = 3, circle_margin = 0.5 }
        observation = { history = 2 }
        reward = { timeout = 0.0 }
        "#,
    )
    .unwrap()
}

#[test]
fn hyper_samarl_learns_the_tiny_task() {
    let sim = tiny();
    let train = TrainConfig { num_envs: 8, num_steps: 64, num_minibatches: 2, ..TrainConfig::default() };
    let policy = PolicyConfig { d_model: 32, heads: 2, ffn: 64, hidden: 64, ..PolicyConfig::default() };
    let method = std::env::var("HSAM_LEARN_METHOD").ok().and_then(|s| s.parse().ok()).unwrap_or(LearnedMethod::HyperSamarl);
    let mut t = Trainer::new(sim.clone(), policy, train, method, 1, Device::Cpu).unwrap();
    let iterations = std::env::var("HSAM_LEARN_ITERS").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    for _ in 0..iterations {
        let s = t.iterate().unwrap();
        eprintln!(
            "it {} steps {} return {:.1} ent {:.3} kl {:.4} ev {:.2} sps {:.0}",
            s.iteration, s.env_steps, s.mean_return, s.local.entropy, s.local.approx_kl, s.local.explained_variance, s.sps
        );
    }
    let seeds = scenario_seeds(Split::Test, 0, 20);
    let eps = evaluate_serial(&sim, || LearnedController::new(&t.net, ActionMode::Deterministic, Device::Cpu), &seeds, &|| {}).unwrap();
    let a_s = eps.iter().map(|e| e.allocation_score).sum::<f64>() / eps.len() as f64;
    eprintln!("held-out allocation score {a_s:.1}");
    assert!(a_s >= 90.0, "allocation score {a_s}");
}
