"""The PettingZoo adapter over Multi-Ant: PettingZoo's own tests, plus adapter semantics."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test
from pettingzoo.test.seed_test import seed_test

import madrl_fast as mf
from madrl_fast.envs.pettingzoo import aec_env, pettingzoo_module

# PettingZoo's test utilities report API problems as UserWarnings: make them failures.
STRICT = pytest.mark.filterwarnings("error::UserWarning")
SMALL = dict(n_legs=3, max_cycles=30)
AGENTS = ["leg_0", "leg_1", "leg_2"]


def small(**kw):
    return mf.pettingzoo_env("multiant", **{**SMALL, **kw})


@STRICT
def test_parallel_api():
    env = small()
    assert env.vec_env.preset == "paper"
    parallel_api_test(env, num_cycles=70)  # > max_cycles: episode ends are exercised
    env.close()


@STRICT
def test_parallel_seed():
    parallel_seed_test(small, num_cycles=40)


@STRICT
def test_aec_seed():
    seed_test(lambda: aec_env("multiant", **SMALL), num_cycles=40)


@STRICT
def test_max_cycles():
    max_cycles_test(pettingzoo_module("multiant", n_legs=5))


@STRICT
def test_aec_api():
    env = aec_env("multiant", **SMALL)
    api_test(env, num_cycles=70)
    env.close()


def test_agents_rewards_and_truncation():
    env = small(max_cycles=3)
    assert env.possible_agents == AGENTS
    assert env.observation_space("leg_1").shape == (41,)
    assert env.action_space("leg_2").shape == (2,)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(AGENTS)
    for _ in range(3):
        obs, rew, term, trunc, infos = env.step({a: np.full(2, 0.5) for a in AGENTS})
        assert all(type(r) is float for r in rew.values())
        assert len(set(rew.values())) == 1  # one team reward
    assert trunc == dict.fromkeys(AGENTS, True) and term == dict.fromkeys(AGENTS, False)
    assert env.agents == []
    np.testing.assert_array_equal(np.stack([obs[a] for a in AGENTS]), env.vec_env._final_obs[0])
    env.close()


def test_missing_agents_take_zero_torque():
    a, b = small(), small()
    a.reset(seed=5)
    b.reset(seed=5)
    for _ in range(5):
        obs_a, rew_a, *_ = a.step({"leg_0": np.ones(2)})
        obs_b, rew_b, *_ = b.step({"leg_0": np.ones(2), "leg_1": np.zeros(2), "leg_2": None})
        assert rew_a == rew_b
        for agent in AGENTS:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    a.close()
    b.close()


def test_render_rgb_array():
    env = small(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8 and frame.std() > 10
    env.close()
