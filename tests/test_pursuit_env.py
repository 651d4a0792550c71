"""Behaviour of the Pursuit env: observations, captures, maps, state access, Pursuit-only
options and errors, and the PettingZoo adapter on a capture.  The contract every task shares
(spaces, views, seeding, autoreset, statistics, generic errors, close) is in
``test_env_contract.py`` and ``test_pettingzoo_contract.py``."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.envs.pettingzoo import ParallelAdapter
from madrl_fast.envs.pursuit import PursuitState

SMALL = dict(n_pursuers=4, n_evaders=6)


@pytest.mark.parametrize("preset", ["paper", "pettingzoo"])
def test_observation_layout_per_preset_and_capture_counters(preset: str) -> None:
    with mf.make("pursuit", num_envs=3, preset=preset, **SMALL) as env:
        obs, info = env.reset(seed=1)
        expected = (7, 7, 3) if preset == "pettingzoo" else (148,)
        assert env.single_observation_space.shape == expected
        assert obs.shape == (3, 4, *expected)
        assert env.single_action_space.n == 5
        obs, rew, term, trunc, info = env.step(np.zeros((3, 4), np.int64))
        assert info["captures"].shape == (3,)
        assert set(info["episode"]) == {
            "return",
            "local_return",
            "global_return",
            "length",
            "captures",
        }


def test_observation_content_default_paper() -> None:
    with mf.make("pursuit", num_envs=1, n_pursuers=2, n_evaders=1) as env:
        env.reset(seed=0)
        m = env.get_state(0).obstacles
        state = PursuitState(m, np.array([[0, 0], [1, 0]]), np.array([[0, 1]]), np.array([1]))
        obs = env.set_state(0, state)[:, :147].reshape(2, 3, 7, 7)
        # Pursuer 0 at the corner: window cell (3, 3) is itself; left/below are outside (0.1).
        assert obs[0, 0, 3, 3] == 0.0 and obs[0, 0, 2, 3] == np.float32(0.1)
        assert obs[0, 0, 3, 2] == np.float32(0.1)
        assert obs[0, 1, 3, 3] == np.float32(0.1) and obs[0, 1, 4, 3] == np.float32(0.1)
        assert obs[0, 2, 3, 4] == np.float32(0.1)  # the evader one cell up
        flat = env.set_state(0, state)
        assert flat[0, -1] == 0.0 and flat[1, -1] == np.float32(0.5)  # id = i / n


def test_team_return_is_the_mean_of_the_local_returns() -> None:
    with mf.make("pursuit", num_envs=3, max_cycles=7, local_ratio=0.25, **SMALL) as env:
        env.reset(seed=2)
        rng = np.random.default_rng(1)
        for _ in range(7):
            obs, rew, term, trunc, info = env.step(rng.integers(0, 5, (3, 4)))
        assert trunc.all() and not term.any()
        ep = info["episode"]
        # return = 0.25 local + 0.75 team mean, per step and so per episode.
        local_sum = ep["local_return"]
        np.testing.assert_allclose(
            ep["return"], 0.25 * local_sum + 0.75 * local_sum.mean(1, keepdims=True), atol=1e-5
        )
        np.testing.assert_allclose(ep["global_return"], local_sum.mean(1), atol=1e-5)


def test_capture_terminates_with_catch_reward() -> None:
    with mf.make(
        "pursuit",
        num_envs=1,
        x_size=5,
        y_size=5,
        n_pursuers=4,
        n_evaders=1,
        map_kind="user",
        obstacle_map=np.zeros((5, 5), np.int8),
        freeze_evaders=True,
    ) as env:
        env.reset(seed=0)
        # Evader at (2, 2); pursuers left, right, above and one step below (2, 0).
        state = PursuitState(
            np.zeros((5, 5), np.int8),
            np.array([[1, 2], [3, 2], [2, 3], [2, 0]]),
            np.array([[2, 2]]),
            np.array([1]),
        )
        env.set_state(0, state)
        obs, rew, term, trunc, info = env.step(np.array([[4, 4, 4, 2]]))
        assert term[0] and not trunc[0] and info["captures"][0] == 1
        # Pursuer 3 stepped to (2, 1): all four capture, each gets 5 + the tag rewards.
        assert (rew[0] >= 5.0).all()
        assert info["episode"]["captures"][0] == 1 and info["episode"]["length"][0] == 1


def test_stack_capture_needs_n_catch_pursuers() -> None:
    kw = dict(
        num_envs=1,
        x_size=6,
        y_size=6,
        n_pursuers=3,
        n_evaders=2,
        surround=False,
        n_catch=2,
        freeze_evaders=True,
        obstacle_map=np.zeros((6, 6), np.int8),
    )
    with mf.make("pursuit", **kw) as env:
        env.reset(seed=0)
        state = PursuitState(
            np.zeros((6, 6), np.int8),
            np.array([[3, 3], [3, 3], [0, 0]]),
            np.array([[3, 3], [5, 5]]),
            np.array([1, 1]),
        )
        env.set_state(0, state)
        _, rew, term, _, info = env.step(np.full((1, 3), 4))
        assert info["captures"][0] == 1 and not term[0]
        assert rew[0, 0] == rew[0, 1] and rew[0, 0] >= 5.0 and rew[0, 2] < 5.0
        assert list(env.get_state(0).evader_alive) == [False, True]


def test_freeze_and_constraint_window() -> None:
    with mf.make(
        "pursuit",
        num_envs=4,
        freeze_evaders=True,
        constraint_window=0.25,
        x_size=32,
        y_size=32,
        **SMALL,
    ) as env:
        env.reset(seed=4)
        for e in range(4):
            s = env.get_state(e)
            xy = np.concatenate([s.pursuer_xy, s.evader_xy])
            assert np.ptp(xy[:, 0]) < 8 and np.ptp(xy[:, 1]) < 8  # a window of 8 cells
        before = env.get_state(0).evader_xy.copy()
        for _ in range(20):
            env.step(np.random.default_rng(0).integers(0, 5, (4, 4)))
        after = env.get_state(0)
        assert np.array_equal(before[after.evader_alive], after.evader_xy[after.evader_alive])


def test_random_maps_redrawn_per_env_and_reset() -> None:
    with mf.make("pursuit", num_envs=3, map_kind="random", x_size=32, y_size=32, **SMALL) as env:
        env.reset(seed=0)
        maps = [env.get_state(e).obstacles.copy() for e in range(3)]
        assert not np.array_equal(maps[0], maps[1])
        env.reset()
        assert not np.array_equal(maps[0], env.get_state(0).obstacles)
        for m in maps:
            assert 0.05 < m.mean() < 0.95
        s = env.get_state(0)
        assert not s.obstacles[s.pursuer_xy[:, 0], s.pursuer_xy[:, 1]].any()


def test_large_paper_task_runs() -> None:
    # The paper's large configuration, as the benchmark runs it.
    with mf.make("pursuit", num_envs=2, **registry.task("pursuit").bench.large_config) as env:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (2, 200, 3 * 21 * 21 + 1)
        for _ in range(5):
            obs, rew, *_ = env.step(np.random.default_rng(0).integers(0, 5, (2, 200)))
        assert np.isfinite(rew).all()


def test_render_frame() -> None:
    with mf.make("pursuit", num_envs=2, **SMALL) as env:
        env.reset(seed=0)
        frame = env.render(1)
        assert frame.shape == (16 * 16, 16 * 16, 3) and frame.dtype == np.uint8
        red = (frame[..., 0] > 200) & (frame[..., 1] < 80)
        blue = (frame[..., 2] > 200) & (frame[..., 0] < 80)
        white = (frame == 255).all(-1)
        assert red.any() and blue.any() and white.sum() > 0


def test_state_image_matches_get_state() -> None:
    with mf.make("pursuit", preset="pettingzoo", **SMALL) as env:
        env.reset(seed=0)
        img, s = env.state(0), env.get_state(0)
        assert img.shape == env.state_space().shape == (16, 16, 3)
        assert img[..., 1].sum() == 4 and img[..., 2].sum() == 6
        assert np.array_equal(img[..., 0].T, s.obstacles.astype(np.float32))


# ------------------------------------------------------------------------------ bad input ---


@pytest.mark.parametrize(
    "options, error, match",
    [
        (dict(obs_range=4), ValueError, "obs_range must be odd"),
        (dict(x_size=-3), ValueError, "x_size"),
        (dict(n_pursuers=0), ValueError, "n_pursuers"),
        (dict(x_size=4, y_size=4, n_evaders=30), ValueError, "free cells"),
        (dict(map_kind="maze"), ValueError, "map_kind"),
        (dict(local_ratio=1.5), ValueError, "local_ratio"),
        (dict(surround=False, n_catch=9), ValueError, "n_catch"),
        (dict(freeze_evaders=True, external_evaders=True), ValueError, "freeze_evaders"),
        (dict(map_kind="user"), ValueError, "obstacle_map"),
        (dict(obstacle_map=np.full((4, 4), 2)), ValueError, "obstacle_map"),
        (dict(obstacle_map=np.zeros((4, 4)), x_size=5), ValueError, "obstacle_map"),
    ],
)
def test_invalid_config(options: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        mf.make("pursuit", **options)


def test_evader_actions_only_with_external_evaders() -> None:
    with mf.make("pursuit", num_envs=2, **SMALL) as env:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="evader_actions"):
            env.step(np.zeros((2, 4), np.int32), np.zeros((2, 6), np.int32))
        env.step(np.zeros((2, 4), np.int32))  # still usable after the rejected call


def test_external_evaders_validation() -> None:
    with mf.make("pursuit", num_envs=1, external_evaders=True, **SMALL) as env:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="evader_actions is required"):
            env.step(np.zeros((1, 4), np.int32))
        with pytest.raises(ValueError, match="evader_actions must have shape"):
            env.step(np.zeros((1, 4), np.int32), np.zeros((1, 5), np.int32))
        with pytest.raises(ValueError, match="evader_actions must be in"):
            env.step(np.zeros((1, 4), np.int32), np.full((1, 6), 7))


def test_invalid_state_is_rejected_and_leaves_env_intact() -> None:
    with mf.make("pursuit", num_envs=1, **SMALL) as env:
        env.reset(seed=0)
        good = env.get_state(0)
        bad = PursuitState(
            good.obstacles, good.pursuer_xy.copy(), good.evader_xy, good.evader_alive, 0
        )
        bad.pursuer_xy[0] = (16, 0)
        with pytest.raises(ValueError, match="outside the map"):
            env.set_state(0, bad)
        bad.pursuer_xy[0] = (5, 5)  # inside the rectangle map's obstacle block
        with pytest.raises(ValueError, match="obstacle"):
            env.set_state(0, bad)
        with pytest.raises(ValueError, match="shape"):
            env.set_state(
                0,
                PursuitState(
                    good.obstacles, good.pursuer_xy[:2], good.evader_xy, good.evader_alive
                ),
            )
        after = env.get_state(0)
        assert np.array_equal(after.pursuer_xy, good.pursuer_xy)


# ------------------------------------------------------------------ PettingZoo adapter ---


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


@pytest.mark.parametrize("preset", ["paper", "pettingzoo"])
def test_adapter_capture_terminates_every_pursuer_with_the_final_obs(preset: str) -> None:
    env = mf.pettingzoo_env(
        "pursuit", preset=preset, n_pursuers=4, n_evaders=1, freeze_evaders=True, max_cycles=40
    )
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
    np.testing.assert_array_equal(np.stack(list(obs.values())), env.vec_env._final_obs[0])
    env.close()
