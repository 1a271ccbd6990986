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
