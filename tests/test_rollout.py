"""Rollout storage and advantage math: hand-worked numbers and a real Pursuit env."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.rollout import (
    RolloutBuffer,
    agent_steps,
    bootstrap_values,
    collect,
    discounted_returns,
    episode_time_index,
    flat,
    gae,
    next_time_offset,
    standardize,
)

NAN = np.nan


def col(x: list[float]) -> np.ndarray:
    """A (T,) list as (T, E=1, A=1)."""
    return np.asarray(x, np.float64)[:, None, None]


def flags(x: list[int]) -> np.ndarray:
    """A (T,) list as (T, E=1) bool."""
    return np.asarray(x, bool)[:, None]


# T = 4, one env, one agent: episode [0] terminates, episode [1, 2] is truncated at 2,
# episode [3, ...] runs past the buffer.  next_values: unused (NaN) at 0 and 1, V(final_obs)
# at the truncation, V(obs after the buffer) at 3.
REWARDS = col([1.0, 2.0, 3.0, 4.0])
VALUES = col([0.5, 1.0, 1.5, 2.0])
NEXT_VALUES = col([NAN, NAN, 5.0, 6.0])
TERM, TRUNC = flags([1, 0, 0, 0]), flags([0, 0, 1, 0])
GAMMA, LAM = 0.9, 0.8


def test_gae_hand_computed_with_truncation_bootstrap() -> None:
    adv, ret = gae(REWARDS, VALUES, NEXT_VALUES, TERM, TRUNC, GAMMA, LAM)
    # t=3: 4 + 0.9 * 6 - 2 = 7.4                 (end-of-buffer bootstrap)
    # t=2: 3 + 0.9 * 5 - 1.5 = 6.0               (truncation: V(final_obs), restart)
    # t=1: 2 + 0.9 * 1.5 - 1 = 2.35; + 0.72 * 6 = 6.67
    # t=0: 1 - 0.5 = 0.5                         (termination: no bootstrap, restart)
    np.testing.assert_allclose(adv, col([0.5, 6.67, 6.0, 7.4]), rtol=1e-12)
    np.testing.assert_allclose(ret, col([1.0, 7.67, 7.5, 9.4]), rtol=1e-12)


def test_gae_hand_computed_without_truncation_bootstrap() -> None:
    adv, ret = gae(
        REWARDS, VALUES, NEXT_VALUES, TERM, TRUNC, GAMMA, LAM, bootstrap_truncation=False
    )
    # t=2: 3 - 1.5 = 1.5; t=1: 2.35 + 0.72 * 1.5 = 3.43; t=0 and t=3 as above.
    np.testing.assert_allclose(adv, col([0.5, 3.43, 1.5, 7.4]), rtol=1e-12)
    np.testing.assert_allclose(ret, adv + VALUES)


def test_gae_terminal_wins_over_truncation_and_ignores_nan_next_values() -> None:
    both = flags([0, 0, 0, 1])
    adv, _ = gae(col([1, 1, 1, 1]), col([0, 0, 0, 0]), col([NAN] * 4), both, both, 1.0, 1.0)
    np.testing.assert_allclose(adv, col([4, 3, 2, 1]))


def random_episodes(rng: np.random.Generator, T: int, E: int, A: int) -> tuple:
    rewards = rng.normal(size=(T, E, A))
    values = rng.normal(size=(T, E, A))
    term = rng.random((T, E)) < 0.15
    trunc = rng.random((T, E)) < 0.15
    return rewards, values, term, trunc


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_gae_lambda_one_is_reward_to_go_minus_values(gamma: float) -> None:
    rng = np.random.default_rng(0)
    rewards, values, term, trunc = random_episodes(rng, 9, 3, 2)
    next_values = np.full_like(values, NAN)
    next_values[-1] = tail = rng.normal(size=(3, 2))
    adv, ret = gae(
        rewards, values, next_values, term, trunc, gamma, 1.0, bootstrap_truncation=False
    )
    g = discounted_returns(rewards, term, trunc, gamma, tail_values=tail)
    np.testing.assert_allclose(adv, g - values, atol=1e-12)
    np.testing.assert_allclose(ret, g, atol=1e-12)
    if gamma == 1.0:  # without the tail bootstrap, the plain reward-to-go
        next_values[-1] = 0.0
        adv, _ = gae(rewards, values, next_values, term, trunc, 1.0, 1.0, False)
        g = discounted_returns(rewards, term, trunc, 1.0)
        np.testing.assert_allclose(adv, g - values, atol=1e-12)


def test_gae_lambda_zero_is_one_step_td() -> None:
    rng = np.random.default_rng(1)
    rewards, values, term, trunc = random_episodes(rng, 6, 2, 3)
    next_values = rng.normal(size=values.shape)
    adv, _ = gae(rewards, values, next_values, term, trunc, 0.9, 0.0)
    v_next = np.concatenate([values[1:], next_values[-1:]])
    ended = (term | trunc)[..., None]
    v_next = np.where(ended, np.where(trunc[..., None] & ~term[..., None], next_values, 0), v_next)
    np.testing.assert_allclose(adv, rewards + 0.9 * v_next - values, atol=1e-12)


def test_gae_keeps_float32() -> None:
    x = np.zeros((3, 2, 2), np.float32)
    m = np.zeros((3, 2), bool)
    adv, ret = gae(x, x, x, m, m, 0.99, 0.95)
    assert adv.dtype == ret.dtype == np.float32 and adv.shape == (3, 2, 2)


def test_discounted_returns_by_hand() -> None:
    rewards = col([1.0, 2.0, 3.0, 4.0, 5.0])
    term, trunc = flags([0, 1, 0, 0, 0]), flags([0, 0, 0, 1, 0])
    # gamma 0.5: G4 = 5; G3 = 4 (truncated, no bootstrap); G2 = 3 + 2 = 5; G1 = 2; G0 = 1 + 1
    g = discounted_returns(rewards, term, trunc, 0.5)
    np.testing.assert_allclose(g, col([2.0, 2.0, 5.0, 4.0, 5.0]))
    g = discounted_returns(rewards, term, trunc, 0.5, tail_values=np.array([[10.0]]))
    np.testing.assert_allclose(g, col([2.0, 2.0, 5.0, 4.0, 10.0]))


def test_standardize() -> None:
    x = np.array([1.0, 2.0, 3.0, 6.0])
    z = standardize(x)
    np.testing.assert_allclose(z, (x - 3.0) / (np.sqrt(3.5) + 1e-8))
    np.testing.assert_allclose(standardize(np.full(5, 7.0)), np.zeros(5))


def test_episode_time_index_by_hand() -> None:
    #          t: 0  1  2  3  4  5
    term = np.array([[0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0]], bool).T  # (T=6, E=2)
    trunc = np.array([[0, 0, 0, 0, 1, 0], [1, 0, 0, 0, 0, 1]], bool).T
    idx = episode_time_index(term, trunc, start=np.array([0, 3]))
    want = np.array([[0, 1, 2, 0, 1, 0], [3, 0, 1, 2, 3, 4]]).T
    np.testing.assert_array_equal(idx, want)
    np.testing.assert_array_equal(next_time_offset(idx, term, trunc), [1, 0])
    np.testing.assert_array_equal(episode_time_index(term, trunc)[:, 1], [0, 0, 1, 2, 3, 4])


class Recorder:
    """Wraps an env and keeps copies of everything it returns, to check the buffer against."""

    def __init__(self, env) -> None:
        self.env, self.steps = env, []
        self.num_envs, self.num_agents = env.num_envs, env.num_agents

    def step(self, actions):
        out = self.env.step(actions)
        obs, rew, term, trunc, info = out
        self.steps.append(
            [a.copy() for a in (obs, rew, term, trunc, info["final_obs"], info["_final_obs"])]
        )
        return out


@pytest.fixture
def pursuit():
    env = mf.make("pursuit", num_envs=2, n_pursuers=3, n_evaders=4, max_cycles=5)
    yield env
    env.close()


def test_collect_fills_buffer_with_copies(pursuit) -> None:
    T = 12
    buf = RolloutBuffer.for_env(pursuit, T)
    assert buf.obs.shape == (T, 2, 3, *pursuit.single_observation_space.shape)
    assert buf.actions.shape == (T, 2, 3) and buf.actions.dtype == np.int64
    assert buf.terminated.shape == buf.truncated.shape == (T, 2)
    assert agent_steps(buf) == T * 2 * 3

    rng = np.random.default_rng(0)
    taken = []

    def policy(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert obs.shape == (2, 3, *buf.obs_shape)
        a = rng.integers(0, 5, size=(2, 3))
        taken.append(a)
        return a, np.full((2, 3), np.log(0.2), np.float32)

    obs, _ = pursuit.reset(seed=0)
    first = obs.copy()
    env = Recorder(pursuit)
    seen = []
    last = collect(env, policy, buf, obs, on_step=lambda t, info: seen.append(t))
    assert seen == list(range(T))
    obs_rec, rew, term, trunc, final, mask = (np.stack(x) for x in zip(*env.steps, strict=True))

    # The env reuses its buffers: a view-storing buffer would hold the last step everywhere.
    np.testing.assert_array_equal(buf.obs[0], first)
    np.testing.assert_array_equal(buf.obs[1:], obs_rec[:-1])
    np.testing.assert_array_equal(buf.last_obs, obs_rec[-1])
    np.testing.assert_array_equal(last, obs_rec[-1])
    assert not np.array_equal(buf.obs[0], buf.obs[1])
    assert not np.shares_memory(buf.obs, last) and not np.shares_memory(buf.last_obs, last)
    np.testing.assert_array_equal(buf.actions, np.stack(taken))
    np.testing.assert_allclose(buf.log_probs, np.log(0.2))
    np.testing.assert_array_equal(buf.rewards, rew)
    np.testing.assert_array_equal(buf.terminated, term)
    np.testing.assert_array_equal(buf.truncated, trunc)
    np.testing.assert_array_equal(buf.final_mask, mask)

    # max_cycles = 5: every env ends at least twice in 12 steps; final_obs only where it ended.
    ended = buf.dones
    assert (ended.sum(axis=0) >= 2).all()
    np.testing.assert_array_equal(buf.final_mask, ended)
    np.testing.assert_array_equal(buf.final_obs[ended], final[ended])
    assert not buf.final_obs[~ended].any()
    # Same-step autoreset: after an end the next row is the new episode's first observation.
    t, e = np.nonzero(ended[:-1])
    assert not np.array_equal(buf.final_obs[t, e], buf.obs[t + 1, e])

    # A second rollout continues from the returned obs and clears stale final_obs rows.
    collect(env, policy, buf, last)
    np.testing.assert_array_equal(buf.obs[0], obs_rec[-1])
    assert not buf.final_obs[~buf.dones].any()


def test_add_copies_and_checks_shapes() -> None:
    buf = RolloutBuffer(2, 2, 3, (4,), (2,), np.float32)
    obs = np.ones((2, 3, 4), np.float32)
    act = np.full((2, 3, 2), 0.5)
    z = np.zeros((2, 3))
    final = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    mask = np.array([False, True])
    buf.add(0, obs, act, z, z + 1, mask, ~mask, final, np.ones(2, bool))
    obs[:] = 7.0
    final[:] = -1.0
    assert (buf.obs[0] == 1).all() and (buf.actions[0] == 0.5).all()
    np.testing.assert_array_equal(buf.final_obs[0].ravel(), np.arange(24))
    assert buf.dones[0].all()
    with pytest.raises(ValueError, match="log_probs"):
        buf.add(1, obs, act, np.zeros(3), z, mask, mask, final, mask)
    with pytest.raises(ValueError, match="T must be"):
        RolloutBuffer(0, 1, 1, (1,))


def test_bootstrap_values_evaluates_final_and_last_obs() -> None:
    T, E, A = 4, 3, 2
    buf = RolloutBuffer(T, E, A, (1,))
    buf.truncated[1, 0] = True  # env 0: truncated at 1, runs on past the buffer
    buf.terminated[2, 1] = buf.truncated[3, 1] = True  # env 1: terminated, then cut at the end
    buf.terminated[3, 2] = True  # env 2: terminated on the last row
    buf.final_obs[..., 0] = np.arange(T * E * A).reshape(T, E, A)
    buf.last_obs[..., 0] = 100 + np.arange(E * A).reshape(E, A)
    t_idx = episode_time_index(buf.terminated, buf.truncated, np.array([7, 0, 0]))
    calls = []

    def predict(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        calls.append(len(obs))
        return obs[:, 0] + 1000.0 * t

    nv = bootstrap_values(buf, predict, t_idx)
    want = np.zeros((T, E, A))
    want[1, 0] = buf.final_obs[1, 0, :, 0] + 1000 * (8 + 1)  # t_idx[1, 0] = 8
    want[3, 1] = buf.final_obs[3, 1, :, 0] + 1000 * (0 + 1)  # t_idx[3, 1] = 0
    want[3, 0] = buf.last_obs[0, :, 0] + 1000 * (1 + 1)  # t_idx[3, 0] = 1
    np.testing.assert_allclose(nv, want)
    assert calls == [3 * A]  # one call, only the rows gae reads
    nv = bootstrap_values(buf, predict, t_idx, bootstrap_truncation=False)
    want[1, 0] = want[3, 1] = 0.0
    np.testing.assert_allclose(nv, want)


def test_flat_lines_up_per_env_arrays_with_agent_rows() -> None:
    x = np.arange(2 * 3 * 4 * 5).reshape(2, 3, 4, 5)
    assert flat(x).shape == (24, 5)
    t = np.arange(6).reshape(2, 3)
    np.testing.assert_array_equal(flat(t, 4), np.repeat(np.arange(6), 4))
