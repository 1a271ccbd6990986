"""``hsam.VecEnv``: N envs stepped inside Rust (rayon, GIL released)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from . import _core
from .env import TargetVelocity, check_seed, observation_space


def _array(x: Any, kind: str, dtype, name: str, shape: tuple) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in kind:
        raise TypeError(f"{name}: expected dtype kind {kind!r} ({'integers' if kind == 'iu' else 'numbers'}), got {a.dtype}")
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


class VecEnv:
    """``num_envs`` envs of one config, all robots of all envs in stacked
    arrays. Env ``n`` plays the episodes of ``hsam.parallel_env(config,
    seed=seed + n)``, one after the other: when an episode ends, the env is
    reset to its next episode inside ``step`` and the ended episode's last
    observation is in ``infos["final_obs"]`` (rows where
    ``infos["_final_obs"]``), as Gymnasium's same-step autoreset does.

    Observations: a dict of arrays ``[num_envs, num_robots, ...]`` with the
    keys and per-robot shapes of ``parallel_env``'s observation space.
    Actions: ``targets [num_envs, num_robots]`` integers (``num_pois`` =
    keep) and ``velocities [num_envs, num_robots, 2]`` (m/s)."""

    def __init__(self, config: str = "3r5h10p", num_envs: int = 64, seed: int = 0, **overrides: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs: expected an int, got {type(num_envs).__name__}")
        self._vec = _core.VecSim(str(config), list(overrides.items()), int(num_envs), check_seed(seed))
        probe = _core.Sim(str(config), list(overrides.items()), False)
        self.num_envs = int(num_envs)
        self.num_robots = probe.num_robots
        self.num_pois = probe.shapes[5]
        self.single_observation_space = observation_space(probe)
        self.single_action_space = TargetVelocity(self.num_pois, probe.v_pref)
        self.state_space = spaces.Box(-np.inf, np.inf, (probe.shapes[7],), np.float32)
        self._ready = False

    def reset(self, seed: int | None = None):
        """Every env to its first episode (base seeds ``seed + n`` if given).
        Returns ``(obs, infos)``; infos: ``needs_decision [E, R]``,
        ``state [E, S]``, ``scenario_seed [E]``."""
        obs, needs, state = self._vec.reset(None if seed is None else check_seed(seed))
        self._ready = True
        return obs, {"needs_decision": needs, "state": state, "scenario_seed": np.array(self._vec.scenario_seeds, np.uint64)}

    def step(self, targets: Any, velocities: Any):
        """Returns ``(obs, rewards [E, R], terminated [E], truncated [E],
        infos)``; infos: ``needs_decision``, ``state``, ``target_conflict``
        ``[E, R]`` (a choice dropped because a lower-index robot took that POI
        on the same step), ``_final_obs [E]`` (the episode ended), and, on
        steps where one ended, ``final_obs`` / ``final_state`` (stacked like
        ``obs``, zeros in the other rows); ``episode``: ``[E]`` arrays ``done``, ``allocation_score``,
        ``social_score``, ``outcome`` (0 success, 1 collision, 2 timeout, -1
        running), ``scenario_seed`` of the ended episodes, and ``bystanders``
        ``[E, R]``: the robots whose episode a teammate's crash ended under
        ``collision_sharing = "collider_bootstrap"`` (cut, not ended: bootstrap
        their returns, as ``parallel_env`` says with truncation)."""
        if not self._ready:
            raise ValueError("step: call reset() first")
        e, r = self.num_envs, self.num_robots
        t = _array(targets, "iu", np.int64, "targets", (e, r))
        v = _array(velocities, "fiu", np.float64, "velocities", (e, r, 2))
        obs, needs, state, rewards, terminated, truncated, conflicts, final, ended = self._vec.step(t, v)
        infos = {"needs_decision": needs, "state": state, "target_conflict": conflicts, "_final_obs": ended["done"], "episode": ended}
        if final is not None:
            infos["final_obs"], _, infos["final_state"] = final
        return obs, rewards, terminated, truncated, infos

    def close(self):
        pass
