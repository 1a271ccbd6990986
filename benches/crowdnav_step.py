"""A Python CrowdNav-style environment step, for comparison with `hsam bench sim`.

The scene is the paper's 5 robots / 10 pedestrians / 20 POIs, generated as
hsam does (circle crossing on a 4 m circle, robots on a 7 m ring, POIs in the
50 m square). Each step does what a CrowdNav-lineage simulator does:

- every pedestrian's ORCA policy (`crowd_sim/envs/policy/orca.py`) keeps its
  own RVO2 simulator of all agents, sets every agent's state, steps it and
  reads back its own velocity ("crowdnav" mode); "shared" mode uses one RVO2
  simulator for all pedestrians per step (the most favourable Python set-up);
- robots follow ORCA towards their randomly allocated POI (rta-orca);
- numpy swept point-to-segment collision and discomfort checks, POI visits,
  the paper's reward per robot.

    python3 -m venv .venv-bench && .venv-bench/bin/pip install numpy && \
        .venv-bench/bin/pip install --no-deps pyrvo==0.4.3
    .venv-bench/bin/python benches/crowdnav_step.py --steps 3000 --json
"""
import argparse
import json
import math
import random
import time

import numpy as np
import pyrvo

DT, RADIUS, V_PREF, DISC = 0.25, 0.3, 1.0, 0.45
N_ROBOTS, N_HUMANS, N_POIS = 5, 10, 20


def scene(rng):
    rot = rng.uniform(0, math.tau)
    robots = [(7 * math.cos(rot + math.tau * i / N_ROBOTS), 7 * math.sin(rot + math.tau * i / N_ROBOTS)) for i in range(N_ROBOTS)]
    humans, goals = [], []
    while len(humans) < N_HUMANS:
        a = rng.uniform(0, math.tau)
        p = (4 * math.cos(a) + rng.uniform(-0.5, 0.5), 4 * math.sin(a) + rng.uniform(-0.5, 0.5))
        g = (-4 * math.cos(a) + rng.uniform(-0.5, 0.5), -4 * math.sin(a) + rng.uniform(-0.5, 0.5))
        if all(math.dist(p, q) > 2 * RADIUS + DISC for q in humans) and all(math.dist(g, q) > 2 * RADIUS + DISC for q in goals):
            humans.append(p)
            goals.append(g)
    pois = []
    while len(pois) < N_POIS:
        q = (rng.uniform(-25, 25), rng.uniform(-25, 25))
        if math.hypot(*q) > 5 and all(math.dist(q, o) > 1.5 for o in pois):
            pois.append(q)
    return robots, humans, goals, pois


class Orca:
    """CrowdNav's ORCA policy: one RVO2 simulator per agent, states set every step."""

    def __init__(self):
        self.sim = None

    def predict(self, me, states, pref):
        if self.sim is None or self.sim.get_num_agents() != len(states):
            self.sim = pyrvo.RVOSimulator(DT, 10.0, 10, 5.0, 5.0, RADIUS + 0.15, V_PREF)
            for (p, v) in states:
                self.sim.add_agent(p, 10.0, 10, 5.0, 5.0, RADIUS + 0.15, V_PREF, v)
        for k, (p, v) in enumerate(states):
            self.sim.set_agent_position(k, p)
            self.sim.set_agent_velocity(k, v)
            self.sim.set_agent_pref_velocity(k, pref[k] if k == me else (0.0, 0.0))
        self.sim.do_step()
        return self.sim.get_agent_velocity(me).to_tuple()


def pref_toward(p, g, v=V_PREF):
    d = (g[0] - p[0], g[1] - p[1])
    n = math.hypot(*d)
    return (d[0] / n * v, d[1] / n * v) if n > v * DT else (d[0] / DT, d[1] / DT)


def point_segment(a, b, c):
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    return np.linalg.norm(a + t[:, None] * ab - c, axis=1)


def run(steps, mode, seed):
    rng = random.Random(seed)
    done_steps = 0
    start = time.perf_counter()
    while done_steps < steps:
        robots, humans, goals, pois = scene(rng)
        rv = [(0.0, 0.0)] * N_ROBOTS
        hv = [(0.0, 0.0)] * N_HUMANS
        order = list(range(N_POIS))
        rng.shuffle(order)
        queues = [order[i::N_ROBOTS] for i in range(N_ROBOTS)]
        visited = [False] * N_POIS
        policies = [Orca() for _ in range(N_HUMANS + N_ROBOTS)]
        shared = None
        for t in range(600):
            targets = [next((q for q in queues[i] if not visited[q]), None) for i in range(N_ROBOTS)]
            states = [(p, v) for p, v in zip(humans, hv)] + [(p, v) for p, v in zip(robots, rv)]
            h_pref = [pref_toward(p, g, 1.0) for p, g in zip(humans, goals)]
            r_pref = [pref_toward(p, pois[g]) if g is not None else (0.0, 0.0) for p, g in zip(robots, targets)]
            if mode == "crowdnav":
                # Pedestrians see only pedestrians (robots invisible); robots see everyone.
                new_h = [policies[i].predict(i, states[:N_HUMANS], h_pref) for i in range(N_HUMANS)]
                new_r = [policies[N_HUMANS + i].predict(N_HUMANS + i, states, h_pref + r_pref) for i in range(N_ROBOTS)]
            else:
                if shared is None:
                    shared = pyrvo.RVOSimulator(DT, 10.0, 10, 5.0, 5.0, RADIUS + 0.15, V_PREF)
                    for p, v in states[:N_HUMANS]:
                        shared.add_agent(p, 10.0, 10, 5.0, 5.0, RADIUS + 0.15, V_PREF, v)
                for k, (p, v) in enumerate(states[:N_HUMANS]):
                    shared.set_agent_position(k, p)
                    shared.set_agent_velocity(k, v)
                    shared.set_agent_pref_velocity(k, h_pref[k])
                shared.do_step()
                new_h = [shared.get_agent_velocity(k).to_tuple() for k in range(N_HUMANS)]
                new_r = [policies[N_HUMANS + i].predict(N_HUMANS + i, states, h_pref + r_pref) for i in range(N_ROBOTS)]
            r0 = np.array(robots)
            h0 = np.array(humans)
            robots = [(p[0] + v[0] * DT, p[1] + v[1] * DT) for p, v in zip(robots, new_r)]
            humans = [(p[0] + v[0] * DT, p[1] + v[1] * DT) for p, v in zip(humans, new_h)]
            rv, hv = new_r, new_h
            r1 = np.array(robots)
            h1 = np.array(humans)
            rewards = []
            collided = False
            for i in range(N_ROBOTS):
                # CrowdNav: relative motion, point-to-segment from the origin.
                d = point_segment(h0 - r0[i], h1 - r1[i], np.zeros((N_HUMANS, 2))) - 2 * RADIUS
                dmin = float(d.min())
                g = targets[i]
                reached = g is not None and point_segment(r0[i:i + 1], r1[i:i + 1], np.array([pois[g]]))[0] < RADIUS
                if reached:
                    visited[g] = True
                if dmin < 0:
                    collided = True
                    rewards.append(-100.0)
                elif reached:
                    rewards.append(25.0)
                elif dmin <= DISC:
                    rewards.append(max(-1 / dmin, -5.0))
                else:
                    prog = (np.linalg.norm(r0[i] - pois[g]) - np.linalg.norm(r1[i] - pois[g])) if g is not None else 0.0
                    rewards.append(0.5 * prog - 0.001 * (t + 1) * DT)
            for k in range(N_HUMANS):
                if math.dist(humans[k], goals[k]) < 0.3:
                    a, r = rng.uniform(0, math.tau), 4 * math.sqrt(rng.random())
                    goals[k] = (r * math.cos(a), r * math.sin(a))
            done_steps += 1
            if collided or all(visited) or done_steps >= steps:
                break
    return done_steps / (time.perf_counter() - start)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res = {"config": "5r10h20p", "crowdnav_steps_per_s": run(a.steps, "crowdnav", 0), "shared_sim_steps_per_s": run(a.steps, "shared", 0)}
    print(json.dumps(res) if a.json else res)


if __name__ == "__main__":
    main()
