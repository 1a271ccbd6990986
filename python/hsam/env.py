"""The simulator as a PettingZoo ``ParallelEnv`` (one env, agents ``robot_i``)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import _core

OBS_KEYS = ("robots", "robot_mask", "humans", "human_mask", "pois", "poi_mask", "action_mask")


class TargetVelocity(spaces.Dict):
    """A robot's action: ``target`` (a POI slot, or ``pois`` = keep the
    current target / no decision) and ``velocity`` (m/s, world frame; the env
    clips its length to ``v_pref``). ``sample(mask=action_mask)`` takes the
    observation's ``action_mask`` for the target."""

    def __init__(self, pois: int, v_pref: float):
        super().__init__(
            {
                "target": spaces.Discrete(pois + 1),
                "velocity": spaces.Box(-v_pref, v_pref, (2,), np.float32),
            }
        )

    def sample(self, mask=None, probability=None):
        if isinstance(mask, np.ndarray):
            mask = {"target": mask, "velocity": None}
        return super().sample(mask=mask, probability=probability)


def observation_space(sim: _core.Sim) -> spaces.Dict:
    """One robot's observation (``hsam_sim::obs``'s layout: metres, m/s,
    positions relative to the robot, oldest history frame first)."""
    h, rc, rf, hc, hf, pc, pf, _ = sim.shapes
    box = lambda *shape: spaces.Box(-np.inf, np.inf, shape, np.float32)  # noqa: E731
    return spaces.Dict(
        {
            "robots": box(h, rc, rf),
            "robot_mask": binary(h, rc),
            "humans": box(h, hc, hf),
            "human_mask": binary(h, hc),
            "pois": box(pc, pf),
            "poi_mask": binary(pc),
            "action_mask": binary(pc + 1),
        }
    )


def binary(*shape: int) -> spaces.Space:
    """0/1 entries of ``shape``: ``MultiBinary``, or an empty int8 ``Box``
    where a count is 0 (a config without pedestrians), which gymnasium's
    ``MultiBinary`` refuses."""
    if all(n > 0 for n in shape):
        return spaces.MultiBinary(shape if len(shape) > 1 else shape[0])
    return spaces.Box(0, 1, shape, np.int8)


def check_seed(seed: Any, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{name}: expected an int, got {type(seed).__name__}")
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"{name}: expected 0 <= {name} < 2**64, got {seed}")
    return int(seed)


def actions_to_arrays(actions: Any, agents: list[str], keep: int) -> tuple[np.ndarray, np.ndarray]:
    """``{agent: {"target": int, "velocity": (2,)}}`` into ``targets [n]``
    int64 and ``velocities [n, 2]`` float64, naming the agent and key of any
    bad entry."""
    if not isinstance(actions, dict):
        raise TypeError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
    if len(actions) != len(agents):
        extra = sorted(map(str, set(actions) - set(agents)))
        if extra:
            raise ValueError(f"actions: {extra} are not live agents (live: {agents})")
    n = len(agents)
    targets = np.empty(n, np.int64)
    velocities = np.empty((n, 2), np.float64)
    for i, agent in enumerate(agents):
        try:
            a = actions[agent]
        except KeyError:
            raise ValueError(f"actions: no action for {agent}") from None
        if type(a) is not dict or len(a) != 2 or "target" not in a or "velocity" not in a:
            raise ValueError(f"actions[{agent!r}]: expected a dict with keys 'target' and 'velocity', got {a!r}")
        t = a["target"]
        if type(t) is not int:
            if isinstance(t, np.ndarray) and t.shape == ():
                t = t[()]
            if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, np.integer)):
                raise TypeError(f"actions[{agent!r}]['target']: expected an int, got {type(t).__name__}")
            t = int(t)
        if not 0 <= t <= keep:
            raise ValueError(f"actions[{agent!r}]['target']: expected 0..={keep} (0..{keep} a POI slot, {keep} = keep), got {t}")
        targets[i] = t
        v = a["velocity"]
        if type(v) is not np.ndarray:
            v = np.asarray(v)
        if v.dtype.kind not in "fiu":
            raise TypeError(f"actions[{agent!r}]['velocity']: expected numbers, got dtype {v.dtype}")
        if v.shape != (2,):
            raise ValueError(f"actions[{agent!r}]['velocity']: expected shape (2,), got {v.shape}")
        velocities[i] = v
    return targets, velocities


def per_agent(obs: dict, agents: list[str]) -> dict:
    """Stacked arrays ``[robots, ...]`` into ``{agent: {key: view}}``."""
    rows = [list(obs[k]) for k in OBS_KEYS]
    return {a: dict(zip(OBS_KEYS, views)) for a, views in zip(agents, zip(*rows))}


class HsamParallelEnv(ParallelEnv):
    """``hsam.parallel_env(...)``: see the package docstring."""

    metadata = {"name": "hsam_v0", "render_modes": ["rgb_array"], "is_parallelizable": True, "render_fps": 4}

    def __init__(self, config: str = "3r5h10p", seed: int | None = None, render_mode: str | None = None, render_size: int = 480, **overrides: Any):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        if not isinstance(config, str):
            config = str(config)
        self._sim = _core.Sim(config, list(overrides.items()), render_mode == "rgb_array")
        self._base = 0 if seed is None else check_seed(seed)
        self._episode = 0
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.possible_agents = list(self._sim.agents)
        self.agents: list[str] = []
        self._keep = self._sim.shapes[5]
        self._observation_space = observation_space(self._sim)
        self._action_space = TargetVelocity(self._keep, self._sim.v_pref)
        self.state_space = spaces.Box(-np.inf, np.inf, (self._sim.shapes[7],), np.float32)
        self._state = np.zeros(self._sim.shapes[7], np.float32)
        self.config = json.loads(self._sim.config_json())

    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_space

    def action_space(self, agent: str) -> TargetVelocity:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts the next episode of the base seed (``seed`` sets a new base
        seed and starts its first episode); ``options={"scenario_seed": s}``
        plays scenario ``s`` exactly (e.g. one of ``hsam.scenario_seeds``)."""
        if seed is not None:
            self._base = check_seed(seed)
            self._episode = 0
        scenario = (options or {}).get("scenario_seed")
        if scenario is None:
            scenario = _core.episode_seed(self._base, self._episode)
            self._episode += 1
        self._sim.reset(check_seed(scenario, "options['scenario_seed']"))
        self.agents = list(self.possible_agents)
        obs, infos, self._state = self._sim.observe_agents()
        return obs, infos

    def step(self, actions: dict):
        if not self.agents:
            raise ValueError("step: the episode is over; call reset()")
        # The extension reads actions of the plain form itself; any other form
        # (and every mistake, named) goes through actions_to_arrays.
        out = self._sim.step_agents(actions)
        if out is None:
            out = self._sim.step_agents_arrays(*actions_to_arrays(actions, self.agents, self._keep))
        obs, rewards, terminations, truncations, infos, self._state = out
        if self._sim.done:
            episode = json.loads(self._sim.episode_metrics_json())
            for a in self.agents:
                infos[a]["episode"] = episode
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state (the centralised critic's input): ``[time / t_max]``,
        then per robot, pedestrian and POI slot its world-frame features."""
        return self._state

    def render(self):
        return self._sim.render(self.render_size)

    def close(self):
        pass
