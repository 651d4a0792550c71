"""The PettingZoo adapter over Multi-Walker (PettingZoo's own tests), and a statistical
comparison of the ``pettingzoo`` preset with PettingZoo's multiwalker_v9."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

import madrl_fast as mf
from madrl_fast.envs.pettingzoo import aec_env, pettingzoo_module

# PettingZoo's test utilities report API problems as UserWarnings: make them failures.
STRICT = pytest.mark.filterwarnings("error::UserWarning")
SMALL = dict(max_cycles=40)
AGENTS = ["walker_0", "walker_1", "walker_2"]


def small(**kw):
    return mf.pettingzoo_env("multiwalker", **{**SMALL, **kw})


def random_actions(env, rng) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}


# -- PettingZoo's own test utilities ----------------------------------------------------------


@STRICT
def test_parallel_api():
    env = small()
    assert env.vec_env.preset == "pettingzoo"
    parallel_api_test(env, num_cycles=200)  # falls and max_cycles end episodes on the way
    env.close()


@STRICT
def test_parallel_seed():
    parallel_seed_test(small, num_cycles=60)


@STRICT
def test_max_cycles():
    max_cycles_test(pettingzoo_module("multiwalker"))


# Like multiwalker_v9 (which PettingZoo's api_test allow-lists for it), the observation is
# unbounded (angles, speeds and positions have no finite range), so that warning is expected.
@pytest.mark.filterwarnings("ignore:Agent's m.* observation space value is -?infinity")
@STRICT
def test_aec_api():
    env = aec_env("multiwalker", render_mode="rgb_array", **SMALL)
    api_test(env, num_cycles=100)
    env.close()


# -- adapter semantics ------------------------------------------------------------------------


def test_agents_spaces_and_episode_end():
    env = small()
    assert env.possible_agents == AGENTS
    assert env.observation_space("walker_1").shape == (31,)
    assert env.action_space("walker_2").shape == (4,)
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(AGENTS) and all(o.dtype == np.float32 for o in obs.values())
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, rew, term, trunc, _ = env.step(random_actions(env, rng))
        assert all(type(r) is float for r in rew.values())
        if not env.agents:
            break
    assert env.agents == [] and (all(term.values()) or all(trunc.values()))
    vec = env.vec_env
    np.testing.assert_array_equal(np.stack([obs[a] for a in AGENTS]), vec._final_obs[0])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(random_actions(env, rng))
    env.close()


def test_state_is_base_observations_and_package_pose():
    env = small()
    assert env.state_space.shape == (3 * 24 + 3,)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, *_ = env.step(random_actions(env, rng))
    state = env.state()
    assert state.shape == (75,) and state.dtype == np.float32
    np.testing.assert_array_equal(state[:72], np.concatenate([obs[a][:24] for a in AGENTS]))
    np.testing.assert_allclose(state[72:], env.vec_env.get_state(0).package, rtol=1e-6)
    env.close()


def test_missing_agents_take_the_zero_action():
    a, b = small(), small()
    a.reset(seed=5)
    b.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(10):
        moves = {"walker_0": rng.uniform(-1, 1, 4)}
        obs_a, rew_a, *_ = a.step(moves)
        obs_b, rew_b, *_ = b.step({**moves, "walker_1": np.zeros(4), "walker_2": None})
        assert rew_a == rew_b
        for agent in AGENTS:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    a.close()
    b.close()


def test_render_and_bad_arguments():
    env = small(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="shape"):
        env.step({"walker_0": np.zeros(3)})
    with pytest.raises(ValueError, match="finite"):
        env.step({"walker_0": np.array([np.nan, 0, 0, 0])})
    env.close()
    with pytest.raises(TypeError, match="unknown multiwalker option"):
        mf.pettingzoo_env("multiwalker", colour="red")


# -- initial pose against multiwalker_v9 ------------------------------------------------------
#
# Before any motor acts, the two engines agree to float precision: the reset observation (MNT)
# and the observation after one zero-action step (REF's reset) match multiwalker_v9's with the
# noise off, up to the initial push (a U(-5, 5) N force for one step: below 0.01 in every value).
# The walker body values 0-13 are compared; the lidar is left out (the terrain past the flat
# start is random and the streams differ).


def v9_observation(n_walkers: int, zero_steps: int) -> np.ndarray:
    multiwalker_v9 = pytest.importorskip("pettingzoo.sisl.multiwalker_v9")
    env = multiwalker_v9.parallel_env(n_walkers=n_walkers, position_noise=0.0, angle_noise=0.0)
    obs, _ = env.reset(seed=0)
    for _ in range(zero_steps):
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
    out = np.stack([obs[a] for a in env.possible_agents])
    env.close()
    return out


@pytest.mark.parametrize("preset, n, zero_steps", [("pettingzoo", 3, 0), ("paper", 2, 1)])
def test_initial_pose_matches_multiwalker_v9(preset: str, n: int, zero_steps: int) -> None:
    theirs = v9_observation(n, zero_steps)
    with mf.make("multiwalker", preset=preset, position_noise=0.0, angle_noise=0.0) as env:
        ours, _ = env.reset(seed=0)
    np.testing.assert_allclose(ours[0, :, :14], theirs[:, :14], rtol=0, atol=0.01)
    np.testing.assert_allclose(ours[0, :, 24:31], theirs[:, 24:31], rtol=0, atol=0.01)


# -- statistical comparison with multiwalker_v9 -----------------------------------------------
#
# Exact lockstep is impossible (Box2D 2.3 against 2.4, other random streams), so the
# distributions of episode length and team return are compared under a zero-action policy (the
# walkers collapse; nearly deterministic) and a uniform random policy.  Tolerances: zero action,
# means within 10 steps and 2.0 return (about 4 standard errors of the difference at these
# sample sizes); random, medians within 15 steps and 3.0 return, and both truncate rarely.
# Measured on 150 (PettingZoo) and 600 (ours) episodes with max_cycles 200: zero action,
# length 111.4 vs 111.7, return -97.3 vs -97.2; random, median length 67 vs 66, median return
# -104.2 vs -104.6.

MAX_CYCLES = 200


def pettingzoo_episodes(policy: str, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    multiwalker_v9 = pytest.importorskip("pettingzoo.sisl.multiwalker_v9")
    env = multiwalker_v9.parallel_env(n_walkers=3, max_cycles=MAX_CYCLES)
    rng = np.random.default_rng(1)
    lengths, returns = [], []
    for episode in range(episodes):
        env.reset(seed=100 + episode)
        length, total = 0, 0.0
        while env.agents:
            actions = {
                a: np.zeros(4, np.float32)
                if policy == "zero"
                else rng.uniform(-1, 1, 4).astype(np.float32)
                for a in env.agents
            }
            _, rew, *_ = env.step(actions)
            length += 1
            total += float(np.mean(list(rew.values())))  # shared reward: all equal
        lengths.append(length)
        returns.append(total)
    env.close()
    return np.array(lengths), np.array(returns)


def our_episodes(policy: str, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    lengths: list[int] = []
    returns: list[float] = []
    with mf.make("multiwalker", num_envs=8, preset="pettingzoo", max_cycles=MAX_CYCLES) as env:
        env.reset(seed=3)
        rng = np.random.default_rng(2)
        while len(lengths) < episodes:
            acts = np.zeros((8, 3, 4)) if policy == "zero" else rng.uniform(-1, 1, (8, 3, 4))
            _, _, _, _, info = env.step(acts)
            done = info["_episode"]
            lengths += info["episode"]["length"][done].tolist()
            returns += info["episode"]["global_return"][done].tolist()
    return np.array(lengths[:episodes]), np.array(returns[:episodes])


def test_zero_action_episodes_match_multiwalker_v9():
    pz_len, pz_ret = pettingzoo_episodes("zero", 12)
    our_len, our_ret = our_episodes("zero", 48)
    assert abs(pz_len.mean() - our_len.mean()) < 10, (pz_len.mean(), our_len.mean())
    assert abs(pz_ret.mean() - our_ret.mean()) < 2.0, (pz_ret.mean(), our_ret.mean())
    assert (our_len < MAX_CYCLES).all() and (pz_len < MAX_CYCLES).all()  # every episode falls


def test_random_policy_episodes_match_multiwalker_v9():
    pz_len, pz_ret = pettingzoo_episodes("random", 24)
    our_len, our_ret = our_episodes("random", 120)
    assert abs(np.median(pz_len) - np.median(our_len)) < 15, (np.median(pz_len), np.median(our_len))
    assert abs(np.median(pz_ret) - np.median(our_ret)) < 3.0, (
        np.median(pz_ret),
        np.median(our_ret),
    )
    assert (pz_len == MAX_CYCLES).mean() < 0.2 and (our_len == MAX_CYCLES).mean() < 0.2
