"""Heuristic baselines: interface and a return clearly above a random policy's."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.heuristics import RandomPolicy, make_policy
from madrl_fast.heuristics.pursuit import PursuitHeuristic


def mean_global_return(env, policy, episodes: int) -> tuple[float, float]:
    obs, _ = env.reset(seed=0)
    returns: list[float] = []
    while len(returns) < episodes:
        obs, _, _, _, info = env.step(policy(obs))
        done = info["_episode"]
        returns += info["episode"]["global_return"][done].tolist()
        policy.reset(done)
    r = np.asarray(returns[:episodes])
    return r.mean(), r.std(ddof=1) / np.sqrt(len(r))


@pytest.mark.parametrize("preset", ["paper", "pettingzoo"])
def test_heuristic_beats_random(preset: str) -> None:
    # The heuristic's demo setting of spec 1.8: stack capture with n_catch = 4.
    kw = dict(num_envs=32, preset=preset, surround=False, n_catch=4, max_cycles=200)
    with mf.make("pursuit", **kw) as env:
        heur = mean_global_return(env, make_policy(env, seed=1), 64)
        rand = mean_global_return(env, RandomPolicy(env, seed=1), 64)
    assert heur[0] - 3 * heur[1] > rand[0] + 3 * rand[1], (heur, rand)


def test_heuristic_moves_towards_nearest_evader() -> None:
    with mf.make("pursuit", obs_layout="image_xy", include_id=False) as env:
        policy = PursuitHeuristic(env.config)
        obs = np.zeros((1, 1, 7, 7, 3), np.float32)
        for (x, y), want in {
            (5, 3): 1,
            (1, 3): 0,
            (3, 6): 2,
            (3, 0): 3,
            (3, 3): 4,
            (5, 4): 1,
            (4, 5): 2,
        }.items():
            obs[...] = 0
            obs[0, 0, x, y, 2] = 1
            assert policy(obs)[0, 0] == want, (x, y)
        obs[...] = 0
        obs[0, 0, 6, 3, 2] = obs[0, 0, 3, 4, 2] = 1  # the nearer one (up) wins
        assert policy(obs)[0, 0] == 2


def test_ref_centre_quirk_never_stays() -> None:
    with mf.make("pursuit", obs_layout="image_yx", include_id=False) as env:
        quirky = PursuitHeuristic(env.config, ref_centre_quirk=True)
        obs = np.zeros((1, 1, 7, 7, 3), np.float32)
        obs[0, 0, 3, 3, 2] = 1
        assert quirky(obs)[0, 0] != 4
        assert PursuitHeuristic(env.config)(obs)[0, 0] == 4


def test_layouts_agree() -> None:
    acts = []
    for layout in ("vector", "image_xy", "image_yx"):
        with mf.make("pursuit", num_envs=4, obs_layout=layout) as env:
            obs, _ = env.reset(seed=3)
            acts.append(PursuitHeuristic(env.config, seed=0)(obs))
    assert np.array_equal(acts[0], acts[1]) and np.array_equal(acts[0], acts[2])


def test_waterworld_heuristic_beats_random() -> None:
    with mf.make("waterworld", num_envs=32, max_cycles=200) as env:
        heur = mean_global_return(env, make_policy(env), 64)
        rand = mean_global_return(env, RandomPolicy(env, seed=1), 64)
    assert heur[0] - 3 * heur[1] > rand[0] + 3 * rand[1], (heur, rand)


def test_waterworld_heuristic_directions() -> None:
    with mf.make("waterworld", n_sensors=4) as env:  # rays along +x, +y, -x, -y
        policy = make_policy(env)
        obs = np.zeros((1, 2, env.config.obs_dim), np.float32)
        obs[0, 0, 4 + 0] = 0.1  # food on ray 0 (+x): go there
        obs[0, 1, 4 * 3 + 1] = 0.1  # poison on ray 1 (+y): flee
        np.testing.assert_allclose(policy(obs)[0], [[1, 0], [0, -1]], atol=1e-6)
        quirky = make_policy(env, ref_batch_norm=True)  # one norm for the whole env batch
        np.testing.assert_allclose(
            quirky(obs)[0], np.array([[1, 0], [0, -1]]) / np.sqrt(2), atol=1e-6
        )
