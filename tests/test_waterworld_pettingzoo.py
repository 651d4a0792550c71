"""The PettingZoo adapter over Waterworld: PettingZoo's own tests, plus adapter semantics."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test
from pettingzoo.test.seed_test import seed_test

import madrl_fast as mf
from madrl_fast.envs.pettingzoo import aec_env, pettingzoo_module

# PettingZoo's test utilities report API problems as UserWarnings: make them failures.
STRICT = pytest.mark.filterwarnings("error::UserWarning")
COUNTS = dict(n_pursuers=3, n_evaders=4, n_poison=4)
SMALL = dict(**COUNTS, max_cycles=30)
AGENTS = ["pursuer_0", "pursuer_1", "pursuer_2"]
K = 30


def small(**kw):
    return mf.pettingzoo_env("waterworld", **{**SMALL, **kw})


def random_actions(env, rng) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


# -- PettingZoo's own test utilities ----------------------------------------------------------


@STRICT
def test_parallel_api():
    env = small()
    assert env.vec_env.preset == "paper"  # WaterworldEnv.adapter_preset
    parallel_api_test(env, num_cycles=70)  # > max_cycles: episode ends are exercised
    env.close()


@STRICT
def test_parallel_seed():
    parallel_seed_test(small, num_cycles=40)


@STRICT
def test_aec_seed():
    seed_test(lambda: aec_env("waterworld", **SMALL), num_cycles=40)


@STRICT
def test_max_cycles():
    max_cycles_test(pettingzoo_module("waterworld", **COUNTS))


@STRICT
def test_aec_api():
    env = aec_env("waterworld", render_mode="rgb_array", **SMALL)
    api_test(env, num_cycles=70)
    env.close()


# -- adapter semantics ------------------------------------------------------------------------


def test_agents_spaces_and_metadata():
    env = small()
    assert env.possible_agents == AGENTS
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["render_fps"] == 15
    assert env.observation_space("pursuer_1") is env.vec_env.single_observation_space
    assert env.action_space("pursuer_2") is env.vec_env.single_action_space
    assert env.observation_space("pursuer_0").shape == (7 * K + 3,)
    assert env.action_space("pursuer_0").shape == (2,)
    obs, infos = env.reset(seed=0)
    assert env.agents == AGENTS and set(obs) == set(infos) == set(AGENTS)
    for i, a in enumerate(AGENTS):
        assert obs[a].dtype == np.float32 and obs[a][-1] == i + 1  # the id column
    env.close()


def test_rewards_are_python_floats_from_the_vec_env():
    env = small()
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        _, rew, *_ = env.step(random_actions(env, rng))
        vec_rew = env.vec_env._rewards[0]
        assert list(rew) == AGENTS
        for i, a in enumerate(AGENTS):
            assert type(rew[a]) is float and rew[a] == float(vec_rew[i])
    assert any(r != 0 for r in rew.values())  # the control penalty at least
    env.close()


def test_observations_are_copies():
    env = small()
    obs, _ = env.reset(seed=1)
    kept = {a: o.copy() for a, o in obs.items()}
    for o in obs.values():
        assert not np.shares_memory(o, env.vec_env._obs)
    step_obs = env.step({a: np.ones(2, np.float32) for a in env.agents})[0]
    assert any(not np.array_equal(kept[a], step_obs[a]) for a in kept)
    for a in kept:
        np.testing.assert_array_equal(obs[a], kept[a])  # reset's obs survived the step
        assert not np.shares_memory(step_obs[a], env.vec_env._obs)
    step_obs["pursuer_0"][...] = -5.0  # writing into one agent's obs touches no other
    assert (step_obs["pursuer_1"] != -5.0).any()
    env.close()


def test_truncation_empties_agents_and_returns_final_obs():
    env = small(max_cycles=4)
    env.reset(seed=2)
    rng = np.random.default_rng(3)
    for _ in range(3):
        obs, rew, term, trunc, infos = env.step(random_actions(env, rng))
        assert env.agents == AGENTS
        assert not any(term.values()) and not any(trunc.values())
    actions = random_actions(env, rng)
    obs, rew, term, trunc, infos = env.step(actions)
    assert env.agents == []
    assert term == dict.fromkeys(AGENTS, False)
    assert trunc == dict.fromkeys(AGENTS, True)
    assert set(obs) == set(rew) == set(infos) == set(AGENTS)
    assert all(type(r) is float for r in rew.values())
    vec = env.vec_env
    np.testing.assert_array_equal(np.stack([obs[a] for a in AGENTS]), vec._final_obs[0])
    assert not np.array_equal(np.stack([obs[a] for a in AGENTS]), vec._obs[0])  # autoreset
    with pytest.raises(RuntimeError, match="reset"):
        env.step(actions)
    obs, _ = env.reset()
    assert env.agents == AGENTS and set(obs) == set(AGENTS)
    env.step(random_actions(env, rng))
    env.close()


def test_missing_agents_and_none_take_the_zero_action():
    a, b = small(), small()
    a.reset(seed=5)
    b.reset(seed=5)
    rng = np.random.default_rng(0)
    for t in range(10):
        moves = {"pursuer_0": rng.uniform(-1, 1, 2)}
        zero = np.zeros(2, np.float32)
        obs_a, rew_a, *_ = a.step(moves)
        obs_b, rew_b, *_ = b.step(
            {**moves, "pursuer_1": zero, "pursuer_2": None if t % 2 else zero}
        )
        assert rew_a == rew_b
        for agent in AGENTS:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    a.close()
    b.close()


def test_bad_actions_are_rejected():
    env = small()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"evader_0": np.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        env.step({"pursuer_0": np.zeros(3)})
    with pytest.raises(ValueError, match="finite"):
        env.step({"pursuer_0": np.array([np.nan, 0.0])})
    with pytest.raises(TypeError, match="dict"):
        env.step([np.zeros(2)] * 3)
    env.step({"pursuer_0": [0.5, -0.5]})  # lists of floats are fine
    env.close()


def test_reset_seed_reproduces_episodes():
    def episode(env, seed):
        obs, _ = env.reset(seed=seed)
        trace = [np.stack(list(obs.values()))]
        rng = np.random.default_rng(0)
        while env.agents:
            obs, rew, *_ = env.step(random_actions(env, rng))
            trace += [np.stack(list(obs.values())), np.array(list(rew.values()))]
        return trace

    env = small(max_cycles=20)
    first, again, other = episode(env, 7), episode(env, 7), episode(env, 8)
    assert len(first) == 1 + 2 * 20
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(first, other, strict=True))
    env.close()


def test_render_rgb_array():
    env = small(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert (frame == (40, 90, 240)).all(-1).any()  # pursuers are blue
    env.close()
    quiet = small()
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None
    quiet.close()


def test_bad_constructor_arguments_and_close():
    with pytest.raises(ValueError, match="render_mode"):
        mf.pettingzoo_env("waterworld", render_mode="human")
    with pytest.raises(TypeError, match="num_envs"):
        mf.pettingzoo_env("waterworld", num_envs=2)
    with pytest.raises(ValueError, match="preset"):
        mf.pettingzoo_env("waterworld", preset="pettingzoo")
    with pytest.raises(TypeError, match="unknown waterworld option"):
        mf.pettingzoo_env("waterworld", colour="red")
    env = small()
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()
