"""The Multi-Ant gait baseline: its formula, per-row reset, and a return above random's."""

from __future__ import annotations

import numpy as np

import madrl_fast as mf
from madrl_fast.heuristics import RandomPolicy, make_policy
from madrl_fast.heuristics.multiant import MultiAntGait


def mean_global_return(env, policy, episodes: int) -> tuple[float, float]:
    obs, _ = env.reset(seed=0)
    policy.reset()
    returns: list[float] = []
    while len(returns) < episodes:
        obs, _, _, _, info = env.step(policy(obs))
        done = info["_episode"]
        returns += info["episode"]["global_return"][done].tolist()
        policy.reset(done)
    r = np.asarray(returns[:episodes])
    return r.mean(), r.std(ddof=1) / np.sqrt(len(r))


def test_gait_formula_and_reset() -> None:
    with mf.make("multiant", num_envs=2, n_legs=3) as env:
        gait = make_policy(env, frequency_hz=1.0, hip_amplitude=0.8, ankle_amplitude=0.4)
        assert isinstance(gait, MultiAntGait)
        obs = np.zeros((2, 3, 41), np.float32)
        alpha = 2 * np.pi * np.arange(3) / 3 + np.pi / 3
        first = gait(obs)
        assert first.shape == (2, 3, 2) and first.dtype == np.float32
        np.testing.assert_allclose(first[0, :, 0], 0.8 * np.sin(-alpha), atol=1e-6)
        np.testing.assert_allclose(first[1, :, 1], 0.4 * np.sin(-alpha + np.pi / 2), atol=1e-6)
        second = gait(obs)
        phase = 2 * np.pi * 1.0 * 0.1 - alpha  # one step of dt = 0.1 s later
        np.testing.assert_allclose(second[0, :, 0], 0.8 * np.sin(phase), atol=1e-6)
        gait.reset(np.array([False, True]))  # row 1 restarts, row 0 goes on
        third = gait(obs)
        np.testing.assert_allclose(third[1], first[1], atol=1e-6)
        assert not np.allclose(third[0], first[0])


def test_gait_beats_random() -> None:
    with mf.make("multiant", num_envs=16, max_cycles=100) as env:
        gait = mean_global_return(env, make_policy(env), 32)
        rand = mean_global_return(env, RandomPolicy(env, seed=1), 32)
    assert gait[0] - 3 * gait[1] > rand[0] + 3 * rand[1], (gait, rand)
