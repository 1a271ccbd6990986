"""Generate the ORCA oracle fixture from RVO2 2.0.3 (PyPI `pyrvo`).

    pip install --no-deps pyrvo==0.4.3
    python3 tools/gen_orca_fixture.py > crates/sim/tests/fixtures/orca_rvo2.json

Each case is one RVO2 `doStep`: agents with their own parameters, optional
obstacles, and the new velocity RVO2 computed for every agent. Inputs are read
back from RVO2 (float32) so the Rust side starts from identical numbers.
Trajectory cases record every step of a longer RVO2 run, so states along a
whole trajectory are covered, not just hand-made starts.

Obstacles are convex polygons placed so that no edge's supporting line crosses
another polygon (RVO2's k-d tree would split such edges; see orca.rs).
Random agents do not overlap one another, and the hand-made crowd is not
exactly symmetric: in deep overlaps, exact symmetry or exactly collinear
relative motion (det(p, w) = 0 picks the leg), linear program 3 has
tied optima that float32 and float64 rounding break differently (seen: up to
0.8 m/s apart on an exactly symmetric hexagon), which says nothing about ORCA.
The hand-made `overlap` case keeps one ordinary collision.
"""
import json
import math
import random

import pyrvo


def vec(v):
    return [float(v.x), float(v.y)]


def build(case):
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(case["time_step"])
    ids = []
    for a in case["agents"]:
        i = sim.add_agent(tuple(a["position"]), a["neighbor_dist"], a["max_neighbors"], a["time_horizon"],
                          a["time_horizon_obst"], a["radius"], a["max_speed"], tuple(a["velocity"]))
        sim.set_agent_pref_velocity(i, tuple(a["pref_velocity"]))
        ids.append(i)
    for poly in case["obstacles"]:
        sim.add_obstacle([tuple(p) for p in poly])
    sim.process_obstacles()
    return sim, ids


def snapshot(sim, ids, case):
    """Read inputs back from RVO2 (float32-rounded)."""
    agents = []
    for i, a in zip(ids, case["agents"]):
        b = dict(a)
        b["position"] = vec(sim.get_agent_position(i))
        b["velocity"] = vec(sim.get_agent_velocity(i))
        b["pref_velocity"] = vec(sim.get_agent_pref_velocity(i))
        b["radius"] = float(sim.get_agent_radius(i))
        b["max_speed"] = float(sim.get_agent_max_speed(i))
        b["neighbor_dist"] = float(sim.get_agent_neighbor_dist(i))
        b["time_horizon"] = float(sim.get_agent_time_horizon(i))
        b["time_horizon_obst"] = float(sim.get_agent_time_horizon_obst(i))
        agents.append(b)
    obstacles = []
    n = sim.get_num_obstacle_vertices()
    return agents, obstacles, n


def one_step(name, case):
    sim, ids = build(case)
    agents, _, _ = snapshot(sim, ids, case)
    sim.do_step()
    out = [vec(sim.get_agent_velocity(i)) for i in ids]
    return {"name": name, "time_step": case["time_step"], "agents": agents,
            "obstacles": case["obstacles"], "expected": out}


def agent(p, v, pref, radius=0.3, max_speed=1.0, nd=10.0, mn=10, th=5.0, tho=5.0):
    return {"position": list(p), "velocity": list(v), "pref_velocity": list(pref), "radius": radius,
            "max_speed": max_speed, "neighbor_dist": nd, "max_neighbors": mn, "time_horizon": th,
            "time_horizon_obst": tho}


def square(cx, cy, h):
    return [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]


def hand_made():
    cases = []
    c = lambda agents, obstacles=(): {"time_step": 0.25, "agents": agents, "obstacles": list(obstacles)}
    cases.append(("free", c([agent((0, 0), (0, 0), (0.6, 0.2))])))
    cases.append(("head_on", c([agent((0, 0), (1, 0), (1, 0)), agent((3, 0.05), (-1, 0), (-1, 0))])))
    cases.append(("crossing", c([agent((0, 0), (1, 0), (1, 0)), agent((2, -2), (0, 1), (0, 1))])))
    cases.append(("overlap", c([agent((0, 0), (0.5, 0), (1, 0)), agent((0.4, 0.1), (-0.5, 0), (-1, 0))])))
    cases.append(("cutoff_circle", c([agent((0, 0), (0.1, 0), (1, 0)), agent((5, 0), (0, 0), (0, 0))], )))
    cases.append(("crowd_lp3", c([agent((0, 0), (0, 0), (1, 0))] + [
        agent((0.75 * math.cos(a), 0.75 * math.sin(a)), (-0.8 * math.cos(a + 0.1), -0.8 * math.sin(a + 0.1)),
              (-math.cos(a - 0.2), -math.sin(a - 0.2)))
        for a in [k * math.tau / 6 + 0.02 * k for k in range(6)]])))
    cases.append(("max_neighbors_2", c([agent((0, 0), (1, 0), (1, 0), mn=2), agent((1, 0.1), (0, 0), (0, 0)),
                                         agent((1.5, -0.2), (0, 0), (0, 0)), agent((0.8, -0.5), (0, 0), (0, 0))])))
    cases.append(("neighbor_dist_1", c([agent((0, 0), (1, 0), (1, 0), nd=1.0), agent((1.5, 0), (-1, 0), (-1, 0))])))
    cases.append(("obstacle_ahead", c([agent((0, -2), (0, 1), (0, 1))], [square(0, 0, 0.5)])))
    cases.append(("obstacle_oblique_vertex", c([agent((-1.2, -1.0), (0.7, 0.7), (0.7, 0.7))], [square(0, 0, 0.5)])))
    cases.append(("obstacle_touching_edge", c([agent((0, -0.75), (0, 1), (0, 1))], [square(0, 0, 0.5)])))
    cases.append(("obstacle_touching_vertex", c([agent((-0.7, -0.7), (0.5, 0.5), (1, 1))], [square(0, 0, 0.5)])))
    cases.append(("segment_obstacle", c([agent((0, -1.5), (0, 1), (0, 1))], [[[-1, 0], [1, 0]]])))
    cases.append(("triangle_and_agents", c([agent((-2, -0.2), (1, 0), (1, 0)), agent((2, 0.2), (-1, 0), (-1, 0))],
                                           [[[-0.3, -1.5], [0.3, -1.5], [0, -1.0]]])))
    cases.append(("two_obstacles_corridor", c([agent((0, -3), (0, 0.9), (0, 1))], [square(-1.0, 0.0, 0.5), square(1.2, 3.0, 0.5)])))
    return [one_step(n, k) for n, k in cases]


def random_cases(rng, count):
    out = []
    for k in range(count):
        n = rng.randint(2, 9)
        agents = []
        while len(agents) < n:
            p = (rng.uniform(-3, 3), rng.uniform(-3, 3))
            r = rng.uniform(0.2, 0.5)
            if any(math.dist(p, b["position"]) <= r + b["radius"] for b in agents):
                continue
            sp = rng.uniform(0, 1.2)
            a = rng.uniform(0, math.tau)
            pa = rng.uniform(0, math.tau)
            agents.append(agent(p, (sp * math.cos(a), sp * math.sin(a)), (1.5 * math.cos(pa), 1.5 * math.sin(pa)),
                                radius=r, max_speed=rng.uniform(0.5, 1.5),
                                nd=rng.choice([3.0, 10.0]), mn=rng.choice([2, 5, 10]),
                                th=rng.choice([2.0, 5.0]), tho=rng.choice([1.0, 5.0])))
        obstacles = []
        if k % 3 == 0:
            cx, cy, h = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.3, 0.8)
            obstacles = [square(cx, cy, h)]
            agents = [a for a in agents if max(abs(a["position"][0] - cx), abs(a["position"][1] - cy)) > h + a["radius"] * 0.5]
            if not agents:
                continue
        out.append(one_step(f"random_{k}", {"time_step": 0.25, "agents": agents, "obstacles": obstacles}))
    return out


def trajectory_cases(rng, count, steps):
    """Every step of RVO2 runs: circle crossing, with and without an obstacle."""
    out = []
    for k in range(count):
        n = 6 + k
        agents = []
        for i in range(n):
            a = math.tau * i / n + rng.uniform(-0.1, 0.1)
            agents.append(agent((4 * math.cos(a), 4 * math.sin(a)), (0, 0), (0, 0), radius=0.45,
                                max_speed=rng.uniform(0.8, 1.2), mn=rng.choice([3, 10])))
        goals = [(-x["position"][0], -x["position"][1]) for x in agents]
        obstacles = [square(0.3, -0.2, 0.6)] if k % 2 == 0 else []
        case = {"time_step": 0.25, "agents": agents, "obstacles": obstacles}
        sim, ids = build(case)
        for s in range(steps):
            for i, g in zip(ids, goals):
                p = sim.get_agent_position(i)
                d = (g[0] - p.x, g[1] - p.y)
                L = math.hypot(*d)
                v = sim.get_agent_max_speed(i)
                pref = (d[0] / L * v, d[1] / L * v) if L > v else d
                sim.set_agent_pref_velocity(i, pref)
            snap, _, _ = snapshot(sim, ids, case)
            sim.do_step()
            out.append({"name": f"trajectory_{k}_step_{s}", "time_step": 0.25, "agents": snap,
                        "obstacles": obstacles, "expected": [vec(sim.get_agent_velocity(i)) for i in ids]})
    return out


def main():
    rng = random.Random(20261213)
    cases = hand_made() + random_cases(rng, 120) + trajectory_cases(rng, 4, 40)
    print(json.dumps({"generator": "tools/gen_orca_fixture.py", "rvo2": "2.0.3 (pyrvo 0.4.3)", "cases": cases}))


if __name__ == "__main__":
    main()
