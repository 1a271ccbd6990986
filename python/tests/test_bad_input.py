"""Bad input raises ValueError / TypeError naming the argument or field; a
Rust panic (pyo3's PanicException, a BaseException) would fail these tests."""

import numpy as np
import pytest

import hsam


def keep_all(env):
    k = env.action_space("robot_0")["target"].n - 1
    return {a: {"target": k, "velocity": np.zeros(2)} for a in env.agents}


def test_unknown_config_name_or_file():
    with pytest.raises(ValueError, match="neither a shipped config"):
        hsam.parallel_env("no-such-config")


def test_unknown_field_in_an_override_is_named():
    with pytest.raises(ValueError, match="cout"):
        hsam.parallel_env("tiny", **{"sim.humans.cout": 3})


def test_invalid_value_names_the_field():
    with pytest.raises(ValueError, match="sim.humans"):
        hsam.parallel_env("tiny", **{"sim.humans.count": -1})
    with pytest.raises(ValueError, match="time_step"):
        hsam.parallel_env("tiny", **{"sim.time_step": 0.0})
    with pytest.raises(ValueError, match="history"):
        hsam.parallel_env("tiny", **{"sim.observation.history": 100_000_000})


def test_override_keys_and_types():
    with pytest.raises(ValueError, match="dotted field"):
        hsam.parallel_env("tiny", humans=3)
    with pytest.raises(ValueError, match="not a table"):
        hsam.parallel_env("tiny", **{"sim.name.x": 1})
    with pytest.raises(TypeError, match="sim.humans.count"):
        hsam.parallel_env("tiny", **{"sim.humans.count": object()})


def test_bad_config_file_names_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[sim]\nname = "x"\ntime_limit = 10.0\n[sim.robots]\ncount = 2\n[sim.humans]\ncount = 1\n[sim.pois]\ncount = 2\n[sim.reward]\nbogus = 1\n')
    with pytest.raises(ValueError, match="(?s)bad.toml.*bogus"):
        hsam.parallel_env(str(p))


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        hsam.parallel_env("tiny", render_mode="human")
    with pytest.raises(TypeError, match="seed"):
        hsam.parallel_env("tiny", seed=1.5)
    with pytest.raises(ValueError, match="seed"):
        hsam.parallel_env("tiny", seed=-1)
    with pytest.raises(ValueError, match="num_envs"):
        hsam.VecEnv("tiny", 0)
    with pytest.raises(ValueError, match="method"):
        hsam.baseline("greedy")
    with pytest.raises(ValueError, match="split"):
        hsam.evaluate("greedy-orca", "tiny", episodes=1, split="tests")
    with pytest.raises(ValueError, match="episodes"):
        hsam.evaluate("greedy-orca", "tiny", episodes=0)


def test_bad_actions_name_the_agent_and_key():
    env = hsam.parallel_env("tiny", seed=0)
    env.reset()
    keep = env.action_space("robot_0")["target"].n - 1
    ok = keep_all(env)
    cases = [
        ({"robot_0": ok["robot_0"]}, ValueError, "no action for robot_1"),
        ({**ok, "robot_9": ok["robot_0"]}, ValueError, "robot_9"),
        ({**ok, "robot_1": {"target": keep}}, ValueError, "robot_1"),
        ({**ok, "robot_1": {"target": keep + 1, "velocity": np.zeros(2)}}, ValueError, "robot_1.*target"),
        ({**ok, "robot_1": {"target": -1, "velocity": np.zeros(2)}}, ValueError, "robot_1.*target"),
        ({**ok, "robot_1": {"target": 0.0, "velocity": np.zeros(2)}}, TypeError, "robot_1.*target"),
        ({**ok, "robot_1": {"target": keep, "velocity": np.zeros(3)}}, ValueError, "robot_1.*velocity.*shape"),
        ({**ok, "robot_1": {"target": keep, "velocity": np.array(["a", "b"])}}, TypeError, "robot_1.*velocity"),
        ({**ok, "robot_1": {"target": keep, "velocity": np.array([np.nan, 0.0])}}, ValueError, "robot_1.*not finite"),
        ([1, 2], TypeError, "actions"),
    ]
    for actions, error, pattern in cases:
        with pytest.raises(error, match=pattern):
            env.step(actions)
    # None of them stepped the env.
    assert env.unwrapped._sim.time == 0.0


def test_target_without_a_decision_is_refused():
    env = hsam.parallel_env("tiny", seed=0)
    obs, _ = env.reset()
    first = {a: {"target": int(np.flatnonzero(obs[a]["action_mask"])[0]), "velocity": np.zeros(2)} for a in env.agents}
    obs, *_ = env.step(first)
    assert not obs["robot_0"]["action_mask"][:-1].any()
    with pytest.raises(ValueError, match="robot_0.*needs no decision"):
        env.step({**keep_all(env), "robot_0": {"target": 0, "velocity": np.zeros(2)}})


def test_step_after_the_end_and_before_reset():
    env = hsam.parallel_env("tiny", seed=0, **{"sim.time_limit": 0.5})
    with pytest.raises(ValueError, match="reset"):
        env.step({})
    env.reset()
    while env.agents:
        env.step(keep_all(env))
    with pytest.raises(ValueError, match="episode is over"):
        env.step(keep_all(env))
    with pytest.raises(ValueError, match="render_mode"):
        env.render()


def test_vec_env_bad_arrays():
    vec = hsam.VecEnv("tiny", 2, 0)
    with pytest.raises(ValueError, match="reset"):
        vec.step(np.zeros((2, 2), np.int64), np.zeros((2, 2, 2)))
    vec.reset()
    keep = vec.num_pois
    t = np.full((2, 2), keep)
    v = np.zeros((2, 2, 2))
    with pytest.raises(ValueError, match="targets.*shape"):
        vec.step(t[:1], v)
    with pytest.raises(ValueError, match="velocities.*shape"):
        vec.step(t, v[:, :, :1])
    with pytest.raises(TypeError, match="targets"):
        vec.step(t.astype(float), v)
    with pytest.raises(TypeError, match="velocities"):
        vec.step(t, v.astype(str))
    bad = t.copy()
    bad[1, 0] = keep + 5
    with pytest.raises(ValueError, match="env 1: robot_0: target"):
        vec.step(bad, v)
    nan = v.copy()
    nan[0, 1, 0] = np.inf
    with pytest.raises(ValueError, match="env 0: robot_1.*not finite"):
        vec.step(t, nan)


def test_raw_extension_calls_raise_instead_of_panicking():
    """The extension itself (hsam._core), below the Python checks."""
    from hsam import _core

    sim = _core.Sim("tiny", [], True)
    sim.reset(0)
    errors = (ValueError, TypeError, OverflowError)
    for targets, velocities in [
        (np.zeros(2), np.zeros((2, 2))),
        (np.zeros(3, np.int64), np.zeros((2, 2))),
        (np.zeros(2, np.int64), np.zeros((2, 3))),
        (np.zeros(2, np.int64), np.zeros(4)),
        (np.full(2, 2**40, np.int64), np.zeros((2, 2))),
        (np.full(2, -(2**40), np.int64), np.zeros((2, 2))),
        ("x", None),
    ]:
        with pytest.raises(errors):
            sim.step(targets, velocities)
    for size in (10, 5000, -1, 2**40):
        with pytest.raises(errors):
            sim.render(size)
    with pytest.raises(errors):
        sim.reset(-1)
    with pytest.raises(ValueError, match="still running"):
        sim.episode_metrics_json()
    vec = _core.VecSim("tiny", [], 2, 0)
    vec.reset()
    with pytest.raises(errors):
        vec.step(np.zeros((2, 2), np.int32), np.zeros((2, 2, 2)))
    with pytest.raises(errors):
        vec.step(np.zeros((2, 2), np.int64), np.zeros((2, 2, 2), np.float32))
    with pytest.raises(errors):
        _core.Sim("tiny", [("sim.humans.count", [1, object()])], False)
    with pytest.raises(errors):
        _core.Sim("tiny", [("sim.humans.count",)], False)
