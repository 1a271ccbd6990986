import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import hsam
from helpers import CRASH, drive_0_and_1_together, masked_random_actions, same


@pytest.mark.parametrize("config", hsam.shipped_configs())
def test_parallel_api(config):
    parallel_api_test(hsam.parallel_env(config, seed=3), num_cycles=1000)


def test_a_config_without_pedestrians_has_spaces_its_observations_lie_in():
    """sim.humans.count = 0 is a valid config: empty pedestrian arrays, whose
    mask space gymnasium's MultiBinary cannot describe."""
    env = hsam.parallel_env("tiny", seed=3, **{"sim.humans.count": 0})
    parallel_api_test(env, num_cycles=200)
    obs, _ = env.reset()
    assert obs["robot_0"]["human_mask"].shape[1] == 0
    assert all(env.observation_space(a).contains(obs[a]) for a in env.agents)


def test_observations_lie_in_their_spaces_along_whole_episodes():
    env = hsam.parallel_env("tiny", seed=1)
    rng = np.random.default_rng(0)
    steps = 0
    for _ in range(3):
        obs, infos = env.reset()
        while env.agents:
            for a in env.agents:
                assert env.observation_space(a).contains(obs[a]), a
                # Only "keep" is legal for a robot that needs no decision.
                mask = obs[a]["action_mask"]
                assert mask[-1] == 1
                if not infos[a]["needs_decision"]:
                    assert not mask[:-1].any()
            assert env.state().shape == env.state_space.shape and env.state().dtype == np.float32
            obs, rewards, term, trunc, infos = env.step(masked_random_actions(env, obs, rng))
            assert set(rewards) == set(term) == set(trunc) == set(infos)
            assert len(set(term.values())) == 1 and len(set(trunc.values())) == 1
            steps += 1
        ep = infos["robot_0"]["episode"]
        assert ep["outcome"] in ("success", "collision", "timeout")
    assert steps > 10


def test_exclusive_targets_hold_along_an_episode():
    """No unvisited POI is ever two robots' target, whatever the agents choose."""
    env = hsam.parallel_env("3r5h10p", seed=2)
    rng = np.random.default_rng(1)
    obs, _ = env.reset()
    conflicts = 0
    while env.agents:
        obs, _, _, _, infos = env.step(masked_random_actions(env, obs, rng))
        targets = [t for t in env.unwrapped._sim.targets if t is not None]
        assert len(targets) == len(set(targets))
        conflicts += sum(i["target_conflict"] for i in infos.values())
    assert conflicts > 0  # random choices do collide on the first step; they are dropped, not applied


def rollout(config, seed, action_seed, episodes=2, **overrides):
    env = hsam.parallel_env(config, seed=seed, **overrides)
    rng = np.random.default_rng(action_seed)
    trace = []
    for _ in range(episodes):
        obs, infos = env.reset()
        trace.append((obs, infos))
        while env.agents:
            out = env.step(masked_random_actions(env, obs, rng))
            obs = out[0]
            trace.append(out)
    return trace


def test_same_seed_same_episodes():
    a = rollout("tiny", 5, 9)
    b = rollout("tiny", 5, 9)
    assert len(a) > 20 and same(a, b)
    assert not same(a, rollout("tiny", 6, 9)[: len(a)])


def test_scenario_seed_option_plays_that_scenario():
    env = hsam.parallel_env("tiny")
    s = hsam.scenario_seeds("test", 0, 2)[1]
    o1, i1 = env.reset(options={"scenario_seed": s})
    env.reset()
    o2, i2 = env.reset(options={"scenario_seed": s})
    assert i1["robot_0"]["scenario_seed"] == s and same(o1, o2)


def test_overrides_change_the_scene():
    env = hsam.parallel_env("tiny", **{"sim.humans.count": 4, "sim.time_limit": 5.0})
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"]["humans"].shape[1] == 4
    assert env.config["time_limit"] == 5.0
    steps = 0
    while env.agents:
        obs, *_ = env.step({a: {"target": env.action_space(a)["target"].n - 1, "velocity": np.zeros(2)} for a in env.agents})
        steps += 1
    assert steps <= 20


def test_render_returns_an_rgb_image_of_the_current_frame():
    env = hsam.parallel_env("tiny", seed=0, render_mode="rgb_array")
    obs, _ = env.reset()
    first = env.render()
    assert first.shape == (480, 480, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 3
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs, *_ = env.step(masked_random_actions(env, obs, rng))
    assert not np.array_equal(first, env.render())


def test_plain_actions_fast_path_equals_the_checked_path_along_whole_episodes():
    """parallel_env.step lets the extension read actions of the plain form
    (dicts, int targets, float arrays) and sends any other form through
    actions_to_arrays: both give the same episodes, and the per-agent
    observations equal the rows of the stacked ``Sim.observe``."""
    from hsam import _core
    from hsam.env import actions_to_arrays, per_agent

    fast, checked, stacked = (_core.Sim("3r5h10p", [], False) for _ in range(3))
    agents = list(fast.agents)
    keep = fast.shapes[5]
    rng = np.random.default_rng(4)
    steps = 0
    for episode in range(2):
        for sim in (fast, checked, stacked):
            sim.reset(100 + episode)
        obs, infos, state = fast.observe_agents()
        assert same((obs, infos, state), checked.observe_agents())
        o, needs, s = stacked.observe()
        assert same(obs, per_agent(o, agents)) and same(state, s)
        assert [infos[a]["needs_decision"] for a in agents] == list(needs)
        while not fast.done:
            plain = {}
            for a in agents:
                legal = np.flatnonzero(obs[a]["action_mask"])
                plain[a] = {"target": int(rng.choice(legal)), "velocity": rng.uniform(-1.0, 1.0, 2)}
            # 0-d array targets and lists of numpy floats are not the plain form.
            other = {a: {"target": np.array(x["target"]), "velocity": list(x["velocity"])} for a, x in plain.items()}
            assert checked.step_agents(other) is None
            out = fast.step_agents(plain)
            assert out is not None
            assert same(out, checked.step_agents_arrays(*actions_to_arrays(other, agents, keep)))
            obs, rewards, term, trunc, infos, state = out
            r, terminated, truncated, _, conflicts = stacked.step(*actions_to_arrays(plain, agents, keep))
            o, needs, s = stacked.observe()
            assert same(obs, per_agent(o, agents)) and same(state, s)
            assert [rewards[a] for a in agents] == list(r) and set(term.values()) == {terminated} and set(trunc.values()) == {truncated}
            assert [infos[a]["target_conflict"] for a in agents] == list(conflicts)
            assert [infos[a]["needs_decision"] for a in agents] == list(needs)
            steps += 1
    assert steps > 100


def test_a_crash_cuts_the_bystanders_return_and_ends_the_colliders():
    """Under collider_bootstrap the robots that crashed are terminated and
    the teammate that did not is truncated (its return is bootstrapped);
    under the default team sharing every robot is terminated."""
    for sharing, bystander in (("collider_bootstrap", (False, True)), ("team", (True, False))):
        env = hsam.parallel_env("3r5h10p", seed=0, **{**CRASH, "sim.reward.collision_sharing": sharing})
        obs, _ = env.reset()
        steps = 0
        while env.agents:
            obs, _, term, trunc, infos = env.step(drive_0_and_1_together(obs))
            steps += 1
        assert infos["robot_0"]["episode"]["outcome"] == "collision" and steps < 20
        assert [(term[a], trunc[a]) for a in ("robot_0", "robot_1")] == [(True, False)] * 2
        assert (term["robot_2"], trunc["robot_2"]) == bystander, sharing
