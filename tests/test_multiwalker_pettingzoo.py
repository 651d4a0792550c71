"""Multi-Walker against PettingZoo's multiwalker_v9: the adapter's ``state()``, the initial pose,
and a statistical comparison of the ``pettingzoo`` preset's episodes.  The adapter contract
(PettingZoo's own API, seed and max-cycles tests included) is in
``test_pettingzoo_contract.py``."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf

SMALL = dict(max_cycles=40)
AGENTS = ["walker_0", "walker_1", "walker_2"]


def small(**kw):
    return mf.pettingzoo_env("multiwalker", **{**SMALL, **kw})


def random_actions(env, rng) -> dict[str, np.ndarray]:
    return {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}


# -- the adapter's state -----------------------------------------------------------------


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
