"""The classical controllers as policies, and evaluation with the metrics of
``hsam eval`` (one code path: the eval crate's step loop and metrics)."""

from __future__ import annotations

import json
from typing import Any, Callable

import numpy as np

from . import _core
from .env import HsamParallelEnv, actions_to_arrays, check_seed, per_agent


class BaselinePolicy:
    """``hsam.baseline(name)(env)`` -> the actions of a classical method
    (``hsam.baselines()`` lists the names) for ``env``'s current state; the
    controller resets itself at each new episode of the env it is called on."""

    def __init__(self, name: str):
        self._b = _core.Baseline(name)
        self.name = self._b.name
        self.label = self._b.label

    def __call__(self, env: HsamParallelEnv) -> dict:
        env = env.unwrapped
        if not isinstance(env, HsamParallelEnv):
            raise TypeError(f"env: expected an hsam.parallel_env, got {type(env).__name__}")
        targets, velocities = self._b.act(env._sim)
        return {a: {"target": int(targets[i]), "velocity": velocities[i]} for i, a in enumerate(env.agents)}


def baseline(name: str) -> BaselinePolicy:
    return BaselinePolicy(name)


def baselines() -> list[str]:
    return list(_core.baseline_names())


def scenario_seeds(split: str, seed: int, episodes: int) -> list[int]:
    """The scenario seeds ``hsam eval --seed SEED --episodes N`` plays (split "test")."""
    return list(_core.scenario_seeds_of(split, check_seed(seed), _episodes(episodes)))


def _episodes(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"episodes: expected an int, got {type(n).__name__}")
    if not 1 <= int(n) <= 1_000_000:
        raise ValueError(f"episodes: expected 1..=1000000, got {n}")
    return int(n)


def evaluate(
    policy: str | BaselinePolicy | Callable[[dict], dict],
    config: str = "3r5h10p",
    episodes: int = 500,
    seed: int = 0,
    split: str = "test",
    **overrides: Any,
) -> dict:
    """Plays ``episodes`` scenarios of ``split`` under base seed ``seed`` (the
    ones ``hsam eval --seed SEED`` plays) and returns the summary of ``hsam
    eval``'s results.json (every aggregate as ``{mean, ci95, n}``) with the
    per-episode metrics under ``"per_episode"``.

    ``policy``: a classical method name or ``hsam.baseline(name)`` (run in
    Rust, in parallel), or a callable ``policy(observations) -> actions``
    taking and returning ``parallel_env``'s per-agent dicts."""
    episodes = _episodes(episodes)
    seed = check_seed(seed)
    items = list(overrides.items())
    if isinstance(policy, str):
        policy = baseline(policy)
    if isinstance(policy, BaselinePolicy):
        summary, eps = _core.evaluate_method(str(config), items, policy.name, episodes, seed, split)
    elif callable(policy):
        probe = _core.Sim(str(config), items, False)
        agents = [f"robot_{i}" for i in range(probe.num_robots)]
        keep = probe.shapes[5]

        def adapter(obs, needs, state):
            return actions_to_arrays(policy(per_agent(obs, agents)), agents, keep)

        label = getattr(policy, "__name__", type(policy).__name__)
        summary, eps = _core.evaluate_adapter(str(config), items, adapter, label, episodes, seed, split)
    else:
        raise TypeError(f"policy: expected a method name, hsam.baseline(...) or a callable, got {type(policy).__name__}")
    out = json.loads(summary)
    out["per_episode"] = json.loads(eps)
    return out
