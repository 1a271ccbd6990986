import os
import subprocess
import sys
import textwrap

import numpy as np

import hsam
from helpers import CRASH, drive_0_and_1_together, same

KEYS = ("robots", "robot_mask", "humans", "human_mask", "pois", "poi_mask", "action_mask")


def test_vec_env_equals_single_envs_step_for_step():
    """Env n of VecEnv(seed) is parallel_env(seed=seed + n), across auto-resets."""
    cfg, n, seed = "tiny", 3, 11
    over = {"sim.time_limit": 6.0}  # 24 steps: every env ends several episodes
    vec = hsam.VecEnv(cfg, n, seed, **over)
    singles = [hsam.parallel_env(cfg, seed=seed + k, **over) for k in range(n)]
    vobs, vinfo = vec.reset()
    sobs = [s.reset()[0] for s in singles]
    agents = singles[0].possible_agents
    rng = np.random.default_rng(5)
    ended = conflicts = 0
    for _ in range(80):
        for k in range(n):
            for i, a in enumerate(agents):
                assert all(np.array_equal(vobs[key][k, i], sobs[k][a][key]) for key in KEYS)
        targets = np.array([[rng.choice(np.flatnonzero(vobs["action_mask"][k, i])) for i in range(len(agents))] for k in range(n)])
        vel = rng.uniform(-1.0, 1.0, (n, len(agents), 2))
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(targets, vel)
        assert ("final_obs" in vinfo) == bool(vinfo["_final_obs"].any())
        for k in range(n):
            o, r, te, tr, inf = singles[k].step({a: {"target": targets[k, i], "velocity": vel[k, i]} for i, a in enumerate(agents)})
            assert [np.float32(r[a]) for a in agents] == list(vrew[k])
            assert (te["robot_0"], tr["robot_0"]) == (bool(vterm[k]), bool(vtrunc[k]))
            assert [inf[a]["target_conflict"] for a in agents] == list(vinfo["target_conflict"][k])
            conflicts += int(vinfo["target_conflict"][k].sum())
            if te["robot_0"] or tr["robot_0"]:
                assert vinfo["_final_obs"][k]
                assert all(np.array_equal(vinfo["final_obs"][key][k, i], o[a][key]) for i, a in enumerate(agents) for key in KEYS)
                ep = inf["robot_0"]["episode"]
                assert vinfo["episode"]["allocation_score"][k] == ep["allocation_score"]
                assert vinfo["episode"]["scenario_seed"][k] == ep["seed"]
                sobs[k] = singles[k].reset()[0]
                ended += 1
            else:
                assert not vinfo["_final_obs"][k] and np.isnan(vinfo["episode"]["allocation_score"][k])
                sobs[k] = o
    assert ended >= 2 * n and conflicts > 0


SCRIPT = textwrap.dedent(
    """
    import hashlib, numpy as np, hsam
    vec = hsam.VecEnv("3r5h10p", 16, 3)
    obs, _ = vec.reset()
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(60):
        t = np.full((16, 3), vec.num_pois)
        v = rng.uniform(-1, 1, (16, 3, 2))
        obs, rew, term, trunc, info = vec.step(t, v)
        for x in (*obs.values(), rew, term, trunc, info["state"], *info.get("final_obs", {}).values()):
            h.update(np.ascontiguousarray(x).tobytes())
    print(h.hexdigest())
    """
)


def test_vec_env_results_do_not_depend_on_the_thread_count():
    digests = set()
    for threads in ("1", "2", "3"):
        out = subprocess.run([sys.executable, "-c", SCRIPT], env={**os.environ, "RAYON_NUM_THREADS": threads}, capture_output=True, text=True, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1


def test_vec_env_reset_seed_restarts_the_episodes():
    vec = hsam.VecEnv("tiny", 2, 0)
    a, _ = vec.reset()
    b, _ = vec.reset(seed=0)
    c, _ = vec.reset(seed=1)
    assert same(a, b) and not same(a, c)
    # Env 0 under seed 1 is env 1 under seed 0.
    assert all(np.array_equal(c[k][0], a[k][1]) for k in KEYS)


def test_vec_env_reports_a_crash_s_bystanders_like_parallel_env():
    """infos["episode"]["bystanders"] [E, R] is true exactly where
    parallel_env truncates a robot whose episode a teammate's crash ended
    (collider_bootstrap), and false along the rest of the episode."""
    vec = hsam.VecEnv("3r5h10p", 1, 0, **CRASH)
    single = hsam.parallel_env("3r5h10p", seed=0, **CRASH)
    agents = single.possible_agents
    vec.reset()
    obs, _ = single.reset()
    seen = []
    while single.agents:
        act = drive_0_and_1_together(obs)
        obs, _, term, trunc, _ = single.step(act)
        targets = np.array([[act[a]["target"] for a in agents]])
        vel = np.array([[act[a]["velocity"] for a in agents]])
        _, _, vterm, vtrunc, vinfo = vec.step(targets, vel)
        bys = vinfo["episode"]["bystanders"]
        assert bys.shape == (1, len(agents)) and bys.dtype == np.bool_
        assert list(bys[0]) == [bool(trunc[a]) and not vtrunc[0] for a in agents]
        seen.append(list(bys[0]))
    assert seen[-1] == [False, False, True] and bool(vterm[0])
    assert not any(any(b) for b in seen[:-1])
