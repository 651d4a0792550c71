"""The PettingZoo adapter: PettingZoo's own API/seed/max-cycles tests, plus adapter semantics."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test
from pettingzoo.test.seed_test import seed_test

import madrl_fast as mf
from madrl_fast.envs.pettingzoo import ParallelAdapter, aec_env, pettingzoo_module

PRESETS = ["paper", "pettingzoo"]
# PettingZoo's test utilities report API problems as UserWarnings: make them failures.
STRICT = pytest.mark.filterwarnings("error::UserWarning")
SMALL = dict(x_size=16, y_size=16, n_pursuers=3, n_evaders=5, max_cycles=40)
STAY = 4


def small(preset: str, **kw):
    return mf.pettingzoo_env("pursuit", preset=preset, **{**SMALL, **kw})


def window_cxy(adapter: ParallelAdapter, obs: np.ndarray) -> np.ndarray:
    """One agent's observation as (channel, dx, dy) whatever the preset's layout."""
    r = adapter.vec_env.config.obs_range
    if adapter.vec_env.config.obs_layout == "vector":
        return obs[: 3 * r * r].reshape(3, r, r)
    return obs.transpose(2, 1, 0)[:3]  # image_yx: [y, x, c]


def surround_one_evader(adapter: ParallelAdapter) -> None:
    """Puts 4 pursuers around the only (frozen) evader, on free cells of the rectangle map."""
    s = adapter.vec_env.get_state(0)
    s.evader_xy[:] = [[2, 2]]
    s.pursuer_xy[:] = [[1, 2], [3, 2], [2, 1], [2, 3]]
    assert not s.obstacles[tuple(np.concatenate([s.evader_xy, s.pursuer_xy]).T)].any()
    adapter.vec_env.set_state(0, s)


# -- PettingZoo's own test utilities ----------------------------------------------------------


@STRICT
@pytest.mark.parametrize("preset", PRESETS)
def test_parallel_api(preset):
    env = small(preset)
    parallel_api_test(env, num_cycles=100)  # > max_cycles: episode ends are exercised
    env.close()


@STRICT
@pytest.mark.parametrize("preset", PRESETS)
def test_parallel_seed(preset):
    parallel_seed_test(lambda: small(preset), num_cycles=50)


@STRICT
@pytest.mark.parametrize("preset", PRESETS)
def test_aec_seed(preset):
    seed_test(lambda: aec_env("pursuit", preset=preset, **SMALL), num_cycles=50)


@STRICT
@pytest.mark.parametrize("preset", PRESETS)
def test_max_cycles(preset):
    kw = {k: v for k, v in SMALL.items() if k != "max_cycles"}
    max_cycles_test(pettingzoo_module("pursuit", preset=preset, **kw))


@STRICT
@pytest.mark.parametrize("preset", PRESETS)
def test_aec_api(preset):
    env = aec_env("pursuit", preset=preset, render_mode="rgb_array", **SMALL)
    api_test(env, num_cycles=60)
    env.close()


# -- adapter semantics ------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # pettingzoo's old creation API
def test_default_preset_is_pettingzoo_and_matches_pettingzoo_spaces():
    env = mf.pettingzoo_env("pursuit", n_pursuers=3, n_evaders=5)
    assert env.vec_env.preset == "pettingzoo"
    assert env.possible_agents == ["pursuer_0", "pursuer_1", "pursuer_2"]
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["is_parallelizable"] is True
    assert env.metadata["render_fps"] == 5
    assert env.observation_space("pursuer_1") is env.vec_env.single_observation_space
    assert env.action_space("pursuer_2") is env.vec_env.single_action_space
    pursuit_v5 = pytest.importorskip("pettingzoo.sisl.pursuit_v5")
    ref = pursuit_v5.parallel_env(n_pursuers=3, n_evaders=5)
    assert env.possible_agents == ref.possible_agents
    assert env.observation_space("pursuer_0") == ref.observation_space("pursuer_0")
    assert env.action_space("pursuer_0") == ref.action_space("pursuer_0")
    assert env.state_space == ref.state_space
    assert env.metadata["render_fps"] == ref.metadata["render_fps"]
    ref.close()
    env.close()


def test_paper_preset_layout():
    env = small("paper")
    obs, infos = env.reset(seed=0)
    assert obs["pursuer_0"].shape == (3 * 7 * 7 + 1,)
    assert infos == {a: {} for a in env.possible_agents}
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_observations_are_copies(preset):
    env = small(preset)
    obs, _ = env.reset(seed=1)
    kept = {a: o.copy() for a, o in obs.items()}
    for o in obs.values():
        assert not np.shares_memory(o, env.vec_env._obs)
    step_obs = env.step({a: 0 for a in env.agents})[0]  # everyone moves: the buffer changes
    assert any(not np.array_equal(kept[a], step_obs[a]) for a in kept)
    for a in kept:
        np.testing.assert_array_equal(obs[a], kept[a])  # reset's obs survived the step
        assert not np.shares_memory(step_obs[a], env.vec_env._obs)
    step_obs["pursuer_0"][...] = -1.0  # writing into one agent's obs touches no other
    assert (step_obs["pursuer_1"] >= 0).all()
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_truncation_returns_final_obs_then_reset(preset):
    env = small(preset, max_cycles=3, freeze_evaders=True)
    obs, _ = env.reset(seed=2)
    stay = dict.fromkeys(env.agents, STAY)
    for _ in range(2):
        obs, rew, term, trunc, infos = env.step(stay)
        assert env.agents == env.possible_agents and not any(term.values())
        assert not any(trunc.values())
    last_obs = obs
    obs, rew, term, trunc, infos = env.step(stay)
    assert env.agents == []
    assert term == dict.fromkeys(env.possible_agents, False)
    assert trunc == dict.fromkeys(env.possible_agents, True)
    assert set(rew) == set(infos) == set(obs) == set(env.possible_agents)
    assert all(type(r) is float for r in rew.values())
    # Nothing moved, so the final obs equal the previous ones; the vec env has autoreset.
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs[a], last_obs[a])
    assert not np.array_equal(np.stack(list(obs.values())), env.vec_env._obs[0])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(stay)
    obs, infos = env.reset()
    assert env.agents == env.possible_agents and set(obs) == set(env.agents)
    env.step(stay)  # a fresh episode steps again
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_termination_returns_final_obs(preset):
    env = small(preset, n_pursuers=4, n_evaders=1, freeze_evaders=True)
    env.reset(seed=3)
    surround_one_evader(env)
    obs, rew, term, trunc, _ = env.step({})
    assert env.agents == []
    assert term == dict.fromkeys(env.possible_agents, True)
    assert trunc == dict.fromkeys(env.possible_agents, False)
    assert all(r > 4 for r in rew.values())  # every pursuer shared the capture
    # pursuer_0 at (1, 2) sees the others at dx, dy = (2, 0), (1, -1), (1, 1) and no evader.
    w = window_cxy(env, obs["pursuer_0"])
    c = env.vec_env.config.obs_range // 2
    unit = 1.0 / env.vec_env.config.layer_norm
    expected = np.zeros_like(w[1])
    for dx, dy in [(0, 0), (2, 0), (1, -1), (1, 1)]:
        expected[c + dx, c + dy] = unit
    np.testing.assert_allclose(w[1], expected, rtol=1e-6)
    assert not w[2].any()
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_rewards_are_python_floats_from_the_vec_env(preset):
    env = small(preset)
    env.reset(seed=4)
    _, rew, *_ = env.step({a: i % 5 for i, a in enumerate(env.agents)})
    vec_rew = env.vec_env._rewards[0]
    assert list(rew) == env.possible_agents
    for i, a in enumerate(env.possible_agents):
        assert type(rew[a]) is float and rew[a] == float(vec_rew[i])
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_missing_agents_and_none_take_the_noop(preset):
    a, b = small(preset), small(preset)
    a.reset(seed=5)
    b.reset(seed=5)
    for t in range(10):
        moves = {"pursuer_0": t % 5}
        obs_a = a.step(moves)[0]
        obs_b = b.step({**moves, "pursuer_1": STAY, "pursuer_2": None if t % 2 else STAY})[0]
        for agent in a.possible_agents:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    a.close()
    b.close()


def test_bad_actions_are_rejected():
    env = small("pettingzoo")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"evader_0": 1})
    with pytest.raises(ValueError, match=r"\[0, 4\]"):
        env.step({"pursuer_0": 5})
    with pytest.raises(TypeError, match="integer"):
        env.step({"pursuer_0": 1.5})
    with pytest.raises(ValueError, match="shape"):
        env.step({"pursuer_0": [1, 2]})
    with pytest.raises(TypeError, match="dict"):
        env.step([1, 2, 3])
    env.step({"pursuer_0": np.int32(1)})  # numpy integers are fine
    env.close()


def test_step_before_reset_raises():
    env = small("pettingzoo")
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_reset_seed_reproduces_episodes(preset):
    def rollout(env, seed):
        obs, _ = env.reset(seed=seed)
        trace = [np.stack(list(obs.values()))]
        rng = np.random.default_rng(0)
        while env.agents:
            obs, rew, *_ = env.step({a: int(rng.integers(5)) for a in env.agents})
            trace += [np.stack(list(obs.values())), np.array(list(rew.values()))]
        return trace

    env = small(preset, max_cycles=25)
    first, again, other = rollout(env, 7), rollout(env, 7), rollout(env, 8)
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(first, other, strict=True))
    env.close()


def test_construction_seed():
    def first_obs(seed):
        env = small("pettingzoo", seed=seed)
        obs = np.stack(list(env.reset()[0].values()))
        env.close()
        return obs

    np.testing.assert_array_equal(first_obs(11), first_obs(11))
    assert not np.array_equal(first_obs(11), first_obs(12))


@pytest.mark.parametrize("preset", PRESETS)
def test_render_and_state(preset):
    env = small(preset, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    state = env.state()
    assert state.shape == env.state_space.shape and env.state_space.contains(state)
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = small("pettingzoo")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    env.close()


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        mf.pettingzoo_env("pursuit", render_mode="human")
    with pytest.raises(TypeError, match="num_envs"):
        mf.pettingzoo_env("pursuit", num_envs=2)
    with pytest.raises(ValueError, match="env_id"):
        mf.pettingzoo_env("no_such_task")


def test_close_is_idempotent_and_final():
    env = small("pettingzoo")
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


def test_module_factories_merge_defaults():
    mod = pettingzoo_module("pursuit", preset="paper", n_pursuers=2, n_evaders=3)
    par = mod.parallel_env(n_pursuers=4)
    assert par.vec_env.preset == "paper" and par.possible_agents[-1] == "pursuer_3"
    par.close()
    aec = mod.env()
    aec.reset(seed=0)
    assert aec.agents == ["pursuer_0", "pursuer_1"] and aec.unwrapped.vec_env.preset == "paper"
    aec.close()
