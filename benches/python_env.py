"""Python-side throughput of the hsam package (issue: Python package).

Measures, on one config (default 5r10h20p):
  parallel_env  one hsam.parallel_env stepped from Python with random legal
                actions (velocities from a pre-drawn block; a random legal
                target on decision steps, keep otherwise), whole episodes;
  parallel_env+sample  the same with gymnasium's space.sample(mask=...) per agent;
  VecEnv        hsam.VecEnv(num_envs=64) with the same kind of random actions, vectorised;
  VecEnv drive  the same envs, robots driving at 1 m/s straight to their (random) targets, so
                that they leave the crowd as hsam bench sim's ORCA robots do;
  VecEnv core   the extension's own step (`VecEnv._vec.step`) in a loop with fixed actions
                (every target "keep", one velocity block): the binding without the Python caller.
Prints one JSON line. Usage: python benches/python_env.py [--config C] [--seconds S]
"""

import argparse
import json
import time

import numpy as np

import hsam


def parallel_env_rate(config, seconds, sample):
    env = hsam.parallel_env(config, seed=0)
    rng = np.random.default_rng(0)
    space = env.action_space("robot_0")
    space.seed(0)
    block = rng.uniform(-1.0, 1.0, (4096, len(env.possible_agents), 2))
    steps, k = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        obs, infos = env.reset()
        while env.agents:
            if sample:
                actions = {a: space.sample(mask=obs[a]["action_mask"]) for a in env.agents}
            else:
                v = block[k % 4096]
                actions = {}
                for i, a in enumerate(env.agents):
                    m = obs[a]["action_mask"]
                    t = len(m) - 1
                    if infos[a]["needs_decision"]:
                        legal = np.flatnonzero(m)
                        t = int(legal[rng.integers(len(legal))])
                    actions[a] = {"target": t, "velocity": v[i]}
            obs, _, _, _, infos = env.step(actions)
            steps += 1
            k += 1
    return steps / (time.perf_counter() - t0)


def vec_env_rate(config, seconds, num_envs, drive=False):
    vec = hsam.VecEnv(config, num_envs, 0)
    obs, infos = vec.reset()
    rng = np.random.default_rng(0)
    block = rng.uniform(-1.0, 1.0, (64, num_envs, vec.num_robots, 2))
    keep = vec.num_pois
    steps, k = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        targets = np.full((num_envs, vec.num_robots), keep)
        rows = np.flatnonzero(infos["needs_decision"].reshape(-1))
        if len(rows):
            mask = obs["action_mask"].reshape(-1, keep + 1)[rows, :keep].astype(bool)
            pick = np.where(mask, rng.random(mask.shape), -1.0).argmax(-1)
            targets.reshape(-1)[rows] = np.where(mask.any(-1), pick, keep)
        if drive:
            # Head for the current target at 1 m/s (the ego robot's target offset, current frame).
            d = obs["robots"][:, :, -1, 0, 5:7].astype(np.float64)
            n = np.linalg.norm(d, axis=-1, keepdims=True)
            v = np.where(n > 1e-9, d / np.maximum(n, 1e-9), 0.0)
        else:
            v = block[k % 64]
        obs, _, _, _, infos = vec.step(targets, v)
        steps += num_envs
        k += 1
    return steps / (time.perf_counter() - t0)


def vec_core_rate(config, seconds, num_envs):
    vec = hsam.VecEnv(config, num_envs, 0)
    vec.reset()
    targets = np.full((num_envs, vec.num_robots), vec.num_pois, np.int64)
    v = np.random.default_rng(0).uniform(-1.0, 1.0, (num_envs, vec.num_robots, 2))
    calls = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        vec._vec.step(targets, v)
        calls += 1
    return calls * num_envs / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="5r10h20p")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--num-envs", type=int, default=64)
    a = ap.parse_args()
    out = {
        "config": a.config,
        "parallel_env_steps_per_s": parallel_env_rate(a.config, a.seconds, False),
        "parallel_env_sample_steps_per_s": parallel_env_rate(a.config, a.seconds, True),
        "vec_env_steps_per_s": vec_env_rate(a.config, a.seconds, a.num_envs),
        "vec_env_drive_steps_per_s": vec_env_rate(a.config, a.seconds, a.num_envs, drive=True),
        "vec_env_core_steps_per_s": vec_core_rate(a.config, a.seconds, a.num_envs),
        "num_envs": a.num_envs,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
