//! Two envs with one seed, stepped in lockstep with the same actions, are
//! bit-identical for whole episodes; another seed gives another episode.

mod common;

use hsam_sim::{Action, Env, StepOutcome};

fn bits(env: &Env) -> Vec<u64> {
    let mut v = Vec::new();
    for r in env.robots() {
        v.extend([r.position.x, r.position.y, r.velocity.x, r.velocity.y, r.path_length].map(f64::to_bits));
        v.push(r.target.map_or(u64::MAX, |t| t as u64));
    }
    for h in env.humans() {
        v.extend([h.position.x, h.position.y, h.velocity.x, h.velocity.y, h.goal.x, h.goal.y, h.v_pref].map(f64::to_bits));
    }
    for p in env.pois() {
        v.extend([p.position.x.to_bits(), p.position.y.to_bits(), p.visited_by.map_or(u64::MAX, |r| r as u64)]);
    }
    v
}

fn outcome_bits(o: &StepOutcome) -> (String, Vec<u64>, bool, bool) {
    (format!("{:?}", o.events), o.rewards.iter().chain(&o.min_human_distance).map(|x| x.to_bits()).collect(), o.terminated, o.truncated)
}

#[test]
fn same_seed_lockstep_is_bit_identical() {
    for cfg in common::shipped() {
        for seed in [1u64, 77, 123_456_789] {
            let mut a = Env::new(cfg.clone(), seed).unwrap();
            let mut b = Env::new(cfg.clone(), seed).unwrap();
            let mut ca = common::RandomActions::new(seed);
            let mut cb = common::RandomActions::new(seed);
            let (mut xa, mut xb) = (Action::default(), Action::default());
            assert_eq!(bits(&a), bits(&b));
            while !a.is_done() {
                ca.act(&a, &mut xa);
                cb.act(&b, &mut xb);
                assert_eq!(xa, xb);
                let oa = a.step(&xa).unwrap();
                let ob = b.step(&xb).unwrap();
                assert_eq!(outcome_bits(&oa), outcome_bits(&ob), "{} seed {seed} step {}", cfg.name, a.step_count());
                assert_eq!(bits(&a), bits(&b), "{} seed {seed} step {}", cfg.name, a.step_count());
            }
            assert!(b.is_done());
        }
    }
}

#[test]
fn reset_reproduces_new_and_seeds_differ() {
    let cfg = common::shipped().remove(0);
    let fresh = Env::new(cfg.clone(), 5).unwrap();
    let mut reused = Env::new(cfg.clone(), 9).unwrap();
    assert_ne!(bits(&fresh), bits(&reused));
    let mut c = common::RandomActions::new(0);
    let mut x = Action::default();
    for _ in 0..50 {
        c.act(&reused, &mut x);
        if reused.step(&x).unwrap().terminated {
            break;
        }
    }
    reused.reset(5).unwrap();
    assert_eq!(bits(&fresh), bits(&reused));
}

/// An episode saved mid-way (through JSON, as a training checkpoint stores
/// it) and continued equals the uninterrupted episode, bit for bit, to its end.
#[test]
fn saved_state_continues_bit_for_bit() {
    for cfg in common::shipped() {
        let seed = 2024;
        let mut a = Env::new(cfg.clone(), seed).unwrap();
        let mut ca = common::RandomActions::new(seed);
        let mut xa = Action::default();
        for _ in 0..37 {
            ca.act(&a, &mut xa);
            a.step(&xa).unwrap();
        }
        let json = serde_json::to_string(&a.state()).unwrap();
        let mut b = Env::from_state(cfg.clone(), &serde_json::from_str(&json).unwrap()).unwrap();
        let mut cb = ca.clone();
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.state(), b.state());
        while !a.is_done() {
            ca.act(&a, &mut xa);
            let mut xb = Action::default();
            cb.act(&b, &mut xb);
            assert_eq!(xa, xb);
            assert_eq!(outcome_bits(&a.step(&xa).unwrap()), outcome_bits(&b.step(&xb).unwrap()));
            assert_eq!(bits(&a), bits(&b));
        }
        assert!(b.is_done());
        // A state of another config shape is refused, naming what differs.
        let mut other = cfg.clone();
        other.pois.count += 1;
        let e = Env::from_state(other, &a.state()).unwrap_err().to_string();
        assert!(e.contains("POIs"), "{e}");
    }
}
