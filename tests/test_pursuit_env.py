"""Env contract (DESIGN section 4) and behaviour checks of the vectorised Pursuit env."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.envs.pursuit import PursuitState
from tests.env_helpers import rollout, traces_equal

SMALL = dict(n_pursuers=4, n_evaders=6)


@pytest.mark.parametrize("preset", ["paper", "pettingzoo"])
def test_shapes_dtypes_and_spaces(preset: str) -> None:
    with mf.make("pursuit", num_envs=3, preset=preset, **SMALL) as env:
        obs, info = env.reset(seed=1)
        expected = (7, 7, 3) if preset == "pettingzoo" else (148,)
        assert env.single_observation_space.shape == expected
        assert obs.shape == (3, 4, *expected) and obs.dtype == np.float32
        assert env.single_action_space.n == 5
        obs, rew, term, trunc, info = env.step(np.zeros((3, 4), np.int64))
        assert rew.shape == (3, 4) and rew.dtype == np.float32
        assert term.shape == trunc.shape == (3,) and term.dtype == trunc.dtype == bool
        assert info["final_obs"].shape == obs.shape
        assert set(info["episode"]) == {
            "return",
            "local_return",
            "global_return",
            "length",
            "captures",
        }
        for row in obs.reshape(-1, *expected):
            assert env.single_observation_space.contains(row)
        assert env.metadata["autoreset_mode"].value == "SameStep"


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


def test_buffers_are_reused_views() -> None:
    with mf.make("pursuit", num_envs=2, **SMALL) as env:
        obs0, _ = env.reset(seed=0)
        obs1, rew1, *_ = env.step(np.zeros((2, 4), np.int32))
        obs2, rew2, *_ = env.step(np.ones((2, 4), np.int32))
        assert np.shares_memory(obs0, obs1) and np.shares_memory(obs1, obs2)
        assert np.shares_memory(rew1, rew2)


def test_determinism_seed_threads_and_batch_independence() -> None:
    def make(**kw):
        return mf.make("pursuit", **SMALL, **kw)

    with make(num_envs=4) as a, make(num_envs=4) as b, make(num_envs=4, num_threads=2) as c:
        ta, tb, tc = rollout(a, 200, seed=5), rollout(b, 200, seed=5), rollout(c, 200, seed=5)
        assert traces_equal(ta, tb) and traces_equal(ta, tc)
        assert not traces_equal(ta, rollout(b, 200, seed=6))
    # Env e's stream depends only on (seed, e), not on how many envs share the handle.
    with make(num_envs=1) as one, make(num_envs=5) as five:
        one.reset(seed=9)
        five.reset(seed=9)
        rng = np.random.default_rng(0)
        for _ in range(150):
            acts = rng.integers(0, 5, (5, 4))
            o1, r1, *_ = one.step(acts[:1])
            o5, r5, *_ = five.step(acts)
            assert np.array_equal(o1[0], o5[0]) and np.array_equal(r1[0], r5[0])


def test_reset_without_seed_continues_the_stream() -> None:
    with mf.make("pursuit", num_envs=2, **SMALL) as env:
        first = env.reset(seed=3)[0].copy()
        again = env.reset()[0].copy()
        assert not np.array_equal(first, again)
        assert np.array_equal(env.reset(seed=3)[0], first)


def test_same_step_autoreset_and_episode_statistics() -> None:
    with mf.make("pursuit", num_envs=3, max_cycles=7, local_ratio=0.25, **SMALL) as env:
        obs, _ = env.reset(seed=2)
        rng = np.random.default_rng(1)
        mixed_sum = np.zeros((3, 4))
        for _ in range(7):
            prev_state = [env.get_state(e) for e in range(3)]
            obs, rew, term, trunc, info = env.step(rng.integers(0, 5, (3, 4)))
            mixed_sum += rew
        assert trunc.all() and not term.any() and info["_episode"].all()
        ep = info["episode"]
        assert (ep["length"] == 7).all()
        np.testing.assert_allclose(ep["return"], mixed_sum, rtol=1e-5, atol=1e-5)
        # return = 0.25 local + 0.75 team mean, per step and so per episode.
        local_sum = ep["local_return"]
        np.testing.assert_allclose(
            ep["return"], 0.25 * local_sum + 0.75 * local_sum.mean(1, keepdims=True), atol=1e-5
        )
        np.testing.assert_allclose(ep["global_return"], local_sum.mean(1), atol=1e-5)
        # obs already belongs to the next episode; final_obs is the last one of the old.
        assert all(env.get_state(e).step == 0 for e in range(3))
        assert not np.array_equal(info["final_obs"], obs)
        assert prev_state[0].step == 6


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
    with mf.make(
        "pursuit",
        num_envs=2,
        x_size=128,
        y_size=128,
        n_pursuers=200,
        n_evaders=200,
        obs_range=21,
        surround=False,
        n_catch=16,
    ) as env:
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
        (dict(colour="red"), TypeError, "unknown pursuit option"),
        (dict(map_kind="maze"), ValueError, "map_kind"),
        (dict(local_ratio=1.5), ValueError, "local_ratio"),
        (dict(surround=False, n_catch=9), ValueError, "n_catch"),
        (dict(x_size=2.5), TypeError, "x_size"),
        (dict(surround="yes"), TypeError, "surround must be a bool"),
        (dict(freeze_evaders=True, external_evaders=True), ValueError, "freeze_evaders"),
        (dict(preset="gym"), ValueError, "preset"),
        (dict(num_envs=0), ValueError, "num_envs"),
        (dict(map_kind="user"), ValueError, "obstacle_map"),
        (dict(obstacle_map=np.full((4, 4), 2)), ValueError, "obstacle_map"),
        (dict(obstacle_map=np.zeros((4, 4)), x_size=5), ValueError, "obstacle_map"),
    ],
)
def test_invalid_config(options: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        mf.make("pursuit", **options)


def test_invalid_actions_and_use_after_close() -> None:
    env = mf.make("pursuit", num_envs=2, **SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 3), np.int32))
    with pytest.raises(TypeError, match="integer"):
        env.step(np.zeros((2, 4), np.float64))
    with pytest.raises(ValueError, match=r"\[0, 4\]"):
        env.step(np.full((2, 4), 5))
    with pytest.raises(ValueError, match=r"\[0, 4\]"):
        env.step(np.full((2, 4), -1))
    with pytest.raises(ValueError, match="evader_actions"):
        env.step(np.zeros((2, 4), np.int32), np.zeros((2, 6), np.int32))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(IndexError, match="index"):
        env.render(2)
    env.step(np.zeros((2, 4), np.int32))  # still usable after rejected calls
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((2, 4), np.int32))
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()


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
