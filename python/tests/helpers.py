"""Shared pieces of the tests."""

import numpy as np


def same(a, b) -> bool:
    """Deep equality of nested dicts / lists / tuples / arrays / floats (NaN equals NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (a != a and b != b)
    return a == b


def masked_random_actions(env, obs, rng):
    """A legal random action per live agent: a target drawn from its action
    mask, a velocity uniform in the square [-1, 1]^2 m/s."""
    out = {}
    for a in env.agents:
        legal = np.flatnonzero(obs[a]["action_mask"])
        out[a] = {"target": int(rng.choice(legal)), "velocity": rng.uniform(-1.0, 1.0, 2)}
    return out


def toward_first_poi(observations):
    """A deterministic Python policy: when deciding, the lowest legal POI
    slot; drive at 1 m/s towards the current target (or stand still)."""
    actions = {}
    for a, o in observations.items():
        mask = o["action_mask"]
        keep = len(mask) - 1
        legal = np.flatnonzero(mask[:-1])
        target = int(legal[0]) if len(legal) else keep
        me = o["robots"][-1, 0]
        d = me[5:7].astype(np.float64)
        if target != keep:
            d = o["pois"][target, :2].astype(np.float64)
        n = float(np.hypot(*d))
        v = d / n if n > 1e-9 and (target != keep or me[7] > 0) else np.zeros(2)
        actions[a] = {"target": target, "velocity": v}
    return actions


# Three robots on a 2 m ring, no pedestrians, crash costs for the colliders
# only: drive_0_and_1_together crashes robots 0 and 1 within a few steps.
CRASH = {
    "sim.reward.collision_sharing": "collider_bootstrap",
    "sim.robots.start_ring_radius": 2.0,
    "sim.humans.count": 0,
}


def drive_0_and_1_together(obs):
    """Robots 0 and 1 drive at each other (row 1 of each one's view is the
    other), robot 2 stands still; a legal target for whoever must decide."""
    actions = {}
    for i, (a, o) in enumerate(sorted(obs.items())):
        legal = np.flatnonzero(o["action_mask"])
        v = o["robots"][-1, 1, :2].astype(np.float64) if i < 2 else np.zeros(2)
        actions[a] = {"target": int(legal[0]), "velocity": v / max(np.linalg.norm(v), 1e-9)}
    return actions
