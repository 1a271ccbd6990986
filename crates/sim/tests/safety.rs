//! Safety along whole trajectories: ORCA pedestrians never collide with each
//! other, in 200 random episodes of every shipped paper config and 40 of
//! each roaming one.

mod common;

use hsam_sim::geom::swept_distance;
use hsam_sim::{Action, Env};

#[test]
fn no_pedestrian_pedestrian_collision() {
    let episodes = common::shipped().into_iter().map(|c| (c, 200)).chain(common::roaming().into_iter().map(|c| (c, 40)));
    for (mut cfg, count) in episodes {
        // Roaming pedestrians walk into the standing robots (they do not see them):
        // those collisions must not end the episodes this test watches.
        cfg.on_collision = hsam_sim::CollisionRule::Continue;
        let n = cfg.robots.count;
        let r = cfg.humans.radius;
        let mut worst = f64::INFINITY;
        let mut steps = 0u64;
        for seed in 0..count {
            let mut env = Env::new(cfg.clone(), 10_000 + seed).unwrap();
            // Robots stand still without targets: only pedestrians move.
            let mut action = Action::zeros(n);
            let mut prev: Vec<_> = env.humans().iter().map(|h| h.position).collect();
            while !env.is_done() {
                env.step(&action).unwrap();
                action.clear(n);
                let now: Vec<_> = env.humans().iter().map(|h| h.position).collect();
                for i in 0..now.len() {
                    for j in i + 1..now.len() {
                        let d = swept_distance(prev[i], now[i], prev[j], now[j]) - 2.0 * r;
                        worst = worst.min(d);
                        assert!(
                            d >= 0.0,
                            "{}: seed {seed} step {}: pedestrians {i} and {j} collide (surface distance {d})",
                            cfg.name,
                            env.step_count()
                        );
                    }
                }
                prev = now;
                steps += 1;
            }
        }
        assert!(steps >= count * u64::from(cfg.max_steps()), "{}: episodes ended early", cfg.name);
        eprintln!("{}: closest pedestrian approach {worst:.3} m over {steps} steps", cfg.name);
    }
}
