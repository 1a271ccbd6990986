"""hsam: the hyper-samarl multi-robot simulator for Python.

- ``hsam.parallel_env(config="3r5h10p" | path, seed=None, render_mode=None | "rgb_array", **overrides)``:
  a PettingZoo ``ParallelEnv``; agents ``robot_0 … robot_{n-1}``; keyword
  overrides by dotted field, e.g. ``**{"sim.humans.count": 20}``.
- ``hsam.VecEnv(config, num_envs, seed)``: N envs stepped in Rust, stacked arrays.
- ``hsam.baseline(name)(env)``: a classical method's actions; ``hsam.baselines()`` the names.
- ``hsam.evaluate(policy, config, episodes, seed)``: ``hsam eval``'s metrics and 95 % CIs.

Shipped configs: ``hsam.shipped_configs()``. Seeds: ``parallel_env(seed=s)``
plays the episodes ``hsam.episode_seed(s, 0), hsam.episode_seed(s, 1), …``
(training scenarios, never test ones); ``hsam.scenario_seeds("test", s, n)``
are the ones ``hsam eval --seed s`` plays.
"""

from . import _core
from .env import HsamParallelEnv, TargetVelocity
from .policies import BaselinePolicy, baseline, baselines, evaluate, scenario_seeds
from .vector import VecEnv

episode_seed = _core.episode_seed


def parallel_env(config="3r5h10p", seed=None, render_mode=None, **overrides):
    return HsamParallelEnv(config, seed=seed, render_mode=render_mode, **overrides)


def shipped_configs() -> list[str]:
    return list(_core.shipped_configs())


__all__ = [
    "BaselinePolicy",
    "HsamParallelEnv",
    "TargetVelocity",
    "VecEnv",
    "baseline",
    "baselines",
    "episode_seed",
    "evaluate",
    "parallel_env",
    "scenario_seeds",
    "shipped_configs",
]
