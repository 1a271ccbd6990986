//! ORCA equals RVO2 2.0.3 (through pyrvo) to 1e-4 m/s on hand-made cases,
//! random cases (with obstacles) and every step of RVO2 trajectories.
//! Fixture: `tools/gen_orca_fixture.py`.

use hsam_sim::DVec2;
use hsam_sim::orca::{self, Obstacles, OrcaAgent, OrcaNeighbor, OrcaParams, OrcaScratch};
use serde_json::Value;

fn v2(v: &Value) -> DVec2 {
    DVec2::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
}

#[test]
fn orca_matches_rvo2_fixture() {
    let text = include_str!("fixtures/orca_rvo2.json");
    let fixture: Value = serde_json::from_str(text).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() > 250, "fixture too small: {}", cases.len());
    let mut scratch = OrcaScratch::default();
    let mut worst: (f64, String) = (0.0, String::new());
    let mut with_obstacle_lines = 0;
    let mut checked = 0;
    let mut infeasible = 0;
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let dt = case["time_step"].as_f64().unwrap();
        let polys: Vec<Vec<DVec2>> =
            case["obstacles"].as_array().unwrap().iter().map(|p| p.as_array().unwrap().iter().map(v2).collect()).collect();
        let obstacles = Obstacles::new(&polys);
        let agents = case["agents"].as_array().unwrap();
        let pos: Vec<DVec2> = agents.iter().map(|a| v2(&a["position"])).collect();
        for (i, a) in agents.iter().enumerate() {
            let f = |k: &str| a[k].as_f64().unwrap();
            let me = OrcaAgent {
                position: pos[i],
                velocity: v2(&a["velocity"]),
                radius: f("radius"),
                max_speed: f("max_speed"),
                pref_velocity: v2(&a["pref_velocity"]),
            };
            let mut idx = Vec::new();
            let cands = pos.iter().copied().enumerate().filter(|&(j, _)| j != i);
            orca::select_neighbors(me.position, cands, f("neighbor_dist"), a["max_neighbors"].as_u64().unwrap() as usize, &mut idx);
            let neighbors: Vec<OrcaNeighbor> = idx
                .iter()
                .map(|&(_, j)| OrcaNeighbor {
                    position: pos[j],
                    velocity: v2(&agents[j]["velocity"]),
                    radius: agents[j]["radius"].as_f64().unwrap(),
                    responsibility: 0.5,
                })
                .collect();
            let mut oidx = Vec::new();
            obstacles.neighbors_into(me.position, f("time_horizon_obst") * me.max_speed + me.radius, &mut oidx);
            let oids: Vec<usize> = oidx.iter().map(|x| x.1).collect();
            let params = OrcaParams { time_step: dt, time_horizon: f("time_horizon"), time_horizon_obst: f("time_horizon_obst") };
            let v = orca::compute_new_velocity(&me, &neighbors, &obstacles, &oids, &params, &mut scratch);
            let expected = v2(&case["expected"][i]);
            let err = (v - expected).length();
            if err > worst.0 {
                worst = (err, format!("{name} agent {i}: got {v}, RVO2 {expected}"));
            }
            // Infeasible ORCA constraints: linear program 3 chose the velocity.
            if scratch.lines().iter().any(|l| l.direction.perp_dot(l.point - v) > 1e-9) {
                infeasible += 1;
            }
            if scratch.lines().len() > neighbors.len() {
                with_obstacle_lines += 1;
            }
            checked += 1;
        }
    }
    assert!(worst.0 <= 1e-4, "worst error {:.3e} m/s at {}", worst.0, worst.1);
    // The fixture really exercises the obstacle code.
    assert!(with_obstacle_lines > 50, "only {with_obstacle_lines} agents had obstacle lines");
    assert!(checked > 1000, "{checked}");
    assert!(infeasible >= 3, "linear program 3 ran for only {infeasible} agents");
}
