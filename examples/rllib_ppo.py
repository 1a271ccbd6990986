"""One PPO iteration of Ray RLlib on hsam, with 2 env-runner workers.

Install (a fresh venv; torch from PyPI brings its CUDA libraries, ~3 GB, and runs on the CPU):
    python3 -m venv .venv-rllib
    .venv-rllib/bin/pip install "ray[rllib]==2.61.0" torch==2.11.0 ./python
Run:
    .venv-rllib/bin/python examples/rllib_ppo.py [--config tiny] [--iterations 1]

RLlib's default PPO does not read the observation's action mask, so the
wrapper below turns a target the mask forbids into "keep" (the env itself
refuses illegal targets with a ValueError). Every robot shares one policy.
"""

import argparse

import numpy as np
from pettingzoo.utils import BaseParallelWrapper
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.connectors.env_to_module import FlattenObservations
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import hsam


class IllegalTargetToKeep(BaseParallelWrapper):
    """Replaces a target the latest action mask forbids by keep (the last slot)."""

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed=seed, options=options)
        self._masks = {a: o["action_mask"] for a, o in obs.items()}
        return obs, infos

    def step(self, actions):
        fixed = {}
        for a, act in actions.items():
            mask = self._masks[a]
            t = int(act["target"])
            fixed[a] = {"target": t if 0 <= t < len(mask) and mask[t] else len(mask) - 1, "velocity": np.asarray(act["velocity"], np.float64)}
        obs, rew, term, trunc, infos = super().step(fixed)
        self._masks = {a: o["action_mask"] for a, o in obs.items()}
        return obs, rew, term, trunc, infos


def make_env(cfg):
    return ParallelPettingZooEnv(IllegalTargetToKeep(hsam.parallel_env(cfg.get("config", "tiny"), seed=cfg.worker_index if hasattr(cfg, "worker_index") else 0)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--iterations", type=int, default=1)
    a = ap.parse_args()
    register_env("hsam", make_env)
    config = (
        PPOConfig()
        .environment("hsam", env_config={"config": a.config})
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kw: "shared")
        # Half a CPU per worker: two workers and the learner fit a 2-core machine.
        .env_runners(num_env_runners=2, num_cpus_per_env_runner=0.5, sample_timeout_s=900, env_to_module_connector=lambda env, spaces=None, device=None: FlattenObservations(multi_agent=True))
        .training(train_batch_size_per_learner=512, minibatch_size=128, num_epochs=1)
    )
    algo = config.build_algo()
    for i in range(a.iterations):
        result = algo.train()
        runners = result.get("env_runners", {})
        print(f"iteration {i + 1}: env steps sampled {runners.get('num_env_steps_sampled_lifetime')}, episode return mean {runners.get('episode_return_mean')}")
    algo.stop()


if __name__ == "__main__":
    main()
