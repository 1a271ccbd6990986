import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import hsam
from helpers import toward_first_poi

ROOT = Path(__file__).resolve().parents[2]


def test_evaluate_equals_hsam_eval(tmp_path):
    binary = os.environ.get("HSAM_BIN")
    if not binary:
        pytest.skip("HSAM_BIN (the hsam binary) is not set; scripts/test sets it")
    subprocess.run(
        [binary, "eval", "--config", str(ROOT / "configs/tiny.toml"), "--method", "greedy-orca", "--episodes", "20", "--seed", "4", "--out", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    ref = json.loads((tmp_path / "results.json").read_text())[0]
    ours = hsam.evaluate("greedy-orca", "tiny", episodes=20, seed=4)
    ours.pop("per_episode")
    assert ours == ref


def play(policy, seeds, config="tiny"):
    """Per-episode metrics of `policy(env, obs)` played through parallel_env."""
    env = hsam.parallel_env(config)
    out = []
    for s in seeds:
        obs, _ = env.reset(options={"scenario_seed": s})
        while env.agents:
            obs, _, _, _, infos = env.step(policy(env, obs))
        out.append(infos["robot_0"]["episode"])
    return out


def test_baseline_through_parallel_env_equals_evaluate():
    seeds = hsam.scenario_seeds("test", 1, 6)
    pol = hsam.baseline("greedy-orca")
    ours = play(lambda env, obs: pol(env), seeds)
    assert ours == hsam.evaluate("greedy-orca", "tiny", episodes=6, seed=1)["per_episode"]


def test_python_policy_evaluate_plays_the_parallel_env_episodes():
    seeds = hsam.scenario_seeds("test", 2, 5)
    ours = play(lambda env, obs: toward_first_poi(obs), seeds)
    result = hsam.evaluate(toward_first_poi, "tiny", episodes=5, seed=2)
    assert result["per_episode"] == ours
    assert result["allocation_score"]["n"] == 5
    assert np.mean([e["allocation_score"] for e in ours]) == pytest.approx(result["allocation_score"]["mean"])


def test_policy_errors_reach_python_as_themselves():
    def broken(observations):
        raise KeyError("from the policy")

    with pytest.raises(KeyError, match="from the policy"):
        hsam.evaluate(broken, "tiny", episodes=1)

    def bad_target(observations):
        return {a: {"target": 99, "velocity": np.zeros(2)} for a in observations}

    with pytest.raises(ValueError, match="target"):
        hsam.evaluate(bad_target, "tiny", episodes=1)
