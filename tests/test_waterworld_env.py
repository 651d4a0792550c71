"""Env contract (DESIGN section 4) and behaviour checks of the vectorised Waterworld env."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.envs.base import ClosedEnvError
from madrl_fast.envs.waterworld import WaterworldState
from tests.env_helpers import rollout, traces_equal, zeros

SMALL = dict(n_pursuers=4, n_evaders=3, n_poison=3)
K = 30  # n_sensors of the paper preset
FOOD, FOOD_SPEED, POISON, PURSUER = K, 2 * K, 3 * K, 5 * K  # first slot of each channel
TOUCH_FOOD, TOUCH_POISON, AGENT_ID = 7 * K, 7 * K + 1, 7 * K + 2
R = 0.015  # pursuer radius; food 2R, poison 0.75R


def f32(value: float) -> float:
    """A config value as the kernel sees it (the C config struct holds float32)."""
    return float(np.float32(value))


def states_equal(a: WaterworldState, b: WaterworldState) -> bool:
    return a.step == b.step and all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(WaterworldState)
        if f.name != "step"
    )


def world(obstacle, pursuers, food=(), poison=(), pursuer_vel=None, food_vel=None, step=0):
    """A state from (x, y) lists; unspecified velocities are zero."""

    def xy(values) -> np.ndarray:
        return np.array(values, np.float64).reshape(-1, 2)

    pursuers, food, poison = xy(pursuers), xy(food), xy(poison)
    return WaterworldState(
        obstacle=np.array(obstacle, np.float64),
        pursuer_pos=pursuers,
        pursuer_vel=np.zeros_like(pursuers) if pursuer_vel is None else xy(pursuer_vel),
        food_pos=food,
        food_vel=np.zeros_like(food) if food_vel is None else xy(food_vel),
        poison_pos=poison,
        poison_vel=np.zeros_like(poison),
        step=step,
    )


# ------------------------------------------------------------------------ the contract ---


@pytest.mark.parametrize(
    "options, obs_dim",
    [
        ({}, 7 * K + 3),
        (dict(speed_features=False), 4 * K + 3),
        (dict(speed_features=False, include_id=False), 4 * K + 2),
        (dict(include_id=False, n_sensors=12), 7 * 12 + 2),
    ],
)
def test_shapes_dtypes_and_spaces(options: dict, obs_dim: int) -> None:
    with mf.make("waterworld", num_envs=3, **SMALL, **options) as env:
        obs, info = env.reset(seed=1)
        assert env.num_envs == 3 and env.num_agents == 4
        assert env.single_observation_space.shape == (obs_dim,)
        assert env.single_observation_space.dtype == np.float32
        assert obs.shape == (3, 4, obs_dim) and obs.dtype == np.float32
        space = env.single_action_space
        assert space.shape == (2,) and space.dtype == np.float32
        assert (space.low == -1).all() and (space.high == 1).all()
        obs, rew, term, trunc, info = env.step(zeros(env))
        assert obs.shape == (3, 4, obs_dim) and obs.dtype == np.float32
        assert rew.shape == (3, 4) and rew.dtype == np.float32
        assert term.shape == trunc.shape == (3,) and term.dtype == trunc.dtype == bool
        assert info["final_obs"].shape == obs.shape
        assert info["food_caught"].shape == info["poison_caught"].shape == (3,)
        assert set(info["episode"]) == {
            "return",
            "local_return",
            "global_return",
            "length",
            "food_caught",
            "poison_caught",
        }
        for row in obs.reshape(-1, obs_dim):
            assert env.single_observation_space.contains(row)
        assert env.metadata["autoreset_mode"].value == "SameStep"


def test_default_paper_preset() -> None:
    with mf.make("waterworld") as env:
        cfg = env.config
        assert (cfg.n_pursuers, cfg.n_evaders, cfg.n_poison, cfg.n_coop) == (8, 10, 10, 4)
        assert (cfg.food_reward, cfg.poison_reward, cfg.encounter_reward) == (10.0, -1.0, 0.01)
        assert env.single_observation_space.shape == (213,)
        assert env.reset(seed=0)[0].shape == (1, 8, 213)


def test_observations_stay_in_space_with_many_pursuers() -> None:
    with mf.make("waterworld", n_pursuers=12, n_evaders=2, n_poison=2) as env:
        obs, _ = env.reset(seed=0)
        assert all(env.single_observation_space.contains(row) for row in obs[0])


def test_buffers_are_reused_views() -> None:
    with mf.make("waterworld", num_envs=2, **SMALL) as env:
        obs0, _ = env.reset(seed=0)
        obs1, rew1, term1, _, info1 = env.step(zeros(env))
        obs2, rew2, term2, _, info2 = env.step(np.ones((2, 4, 2), np.float32))
        assert np.shares_memory(obs0, obs1) and np.shares_memory(obs1, obs2)
        assert np.shares_memory(rew1, rew2) and np.shares_memory(term1, term2)
        assert np.shares_memory(info1["final_obs"], info2["final_obs"])
        assert np.shares_memory(info1["episode"]["return"], info2["episode"]["return"])


def test_determinism_seed_threads_and_batch_independence() -> None:
    def make(**kw):
        return mf.make("waterworld", **SMALL, **kw)

    with make(num_envs=4) as a, make(num_envs=4) as b, make(num_envs=4, num_threads=2) as c:
        ta, tb, tc = rollout(a, 150, seed=5), rollout(b, 150, seed=5), rollout(c, 150, seed=5)
        assert traces_equal(ta, tb) and traces_equal(ta, tc)
        assert not traces_equal(ta, rollout(b, 150, seed=6))
        assert not np.array_equal(ta[0][0], ta[0][1])  # envs of one handle differ
    # Env e's stream depends only on (seed, e), not on how many envs share the handle.
    with make(num_envs=3) as three, make(num_envs=5, num_threads=3) as five:
        three.reset(seed=9)
        five.reset(seed=9)
        rng = np.random.default_rng(0)
        for _ in range(120):
            acts = rng.uniform(-1, 1, (5, 4, 2)).astype(np.float32)
            o3, r3, *_ = three.step(acts[:3])
            o5, r5, *_ = five.step(acts)
            assert np.array_equal(o3[2], o5[2]) and np.array_equal(r3[2], r5[2])
        assert states_equal(three.get_state(2), five.get_state(2))


def test_construction_seed_and_reset_without_seed_continue_the_stream() -> None:
    with mf.make("waterworld", num_envs=2, seed=4, **SMALL) as a:
        with mf.make("waterworld", num_envs=2, seed=4, **SMALL) as b:
            with mf.make("waterworld", num_envs=2, seed=3, **SMALL) as c:
                assert states_equal(a.get_state(1), b.get_state(1))
                assert not states_equal(a.get_state(1), c.get_state(1))
                first = a.reset(seed=3)[0].copy()
                again = a.reset()[0].copy()
                assert not np.array_equal(first, again)
                b.reset(seed=3)
                assert np.array_equal(b.reset()[0], again)  # the stream is deterministic
                assert np.array_equal(a.reset(seed=3)[0], first)


def test_reset_advances_one_step() -> None:
    kw = dict(n_pursuers=3, n_evaders=5, n_poison=0, n_coop=4)
    with (
        mf.make("waterworld", reset_advances_one_step=True, **kw) as ahead,
        mf.make("waterworld", reset_advances_one_step=False, **kw) as placed,
    ):
        ahead.reset(seed=2)
        obs, _ = placed.reset(seed=2)
        a, p = ahead.get_state(0), placed.get_state(0)
        assert a.step == p.step == 0
        np.testing.assert_array_equal(a.pursuer_pos, p.pursuer_pos)
        np.testing.assert_array_equal(a.food_vel, p.food_vel)
        # The zero-action step moved the food by its velocity, nothing else.
        np.testing.assert_allclose(a.food_pos, p.food_pos + p.food_vel, rtol=0, atol=1e-15)
        assert not np.array_equal(a.food_pos, p.food_pos)
        assert (obs[0, :, TOUCH_FOOD] == 0).all() and (obs[0, :, TOUCH_POISON] == 0).all()


# --------------------------------------------------------------- autoreset and statistics ---


def test_same_step_autoreset_and_final_obs() -> None:
    kw = dict(num_envs=3, **SMALL)
    with (
        mf.make("waterworld", max_cycles=6, **kw) as env,
        mf.make("waterworld", max_cycles=50, **kw) as longer,
    ):
        env.reset(seed=2)
        longer.reset(seed=2)
        rng = np.random.default_rng(1)
        for episode in range(2):
            for t in range(6):
                acts = rng.uniform(-1, 1, (3, 4, 2))
                obs, rew, term, trunc, info = env.step(acts)
                obs_l, rew_l, *_ = longer.step(acts)
                assert not term.any()
                assert trunc.all() == (t == 5) and trunc.any() == (t == 5)
                assert (info["_episode"] == trunc).all() and (info["_final_obs"] == trunc).all()
                if episode == 0:
                    np.testing.assert_array_equal(rew, rew_l)
                    if t < 5:
                        np.testing.assert_array_equal(obs, obs_l)
            if episode == 0:
                # final_obs is the last observation of the ended episode; obs is the next one's.
                np.testing.assert_array_equal(info["final_obs"], obs_l)
                assert not np.array_equal(obs, obs_l)
                assert all(env.get_state(e).step == 0 for e in range(3))
            assert (info["episode"]["length"] == 6).all()


@pytest.mark.parametrize("local_ratio", [0.25, 1.0, 0.0])
def test_episode_statistics_and_reward_mixing(local_ratio: float) -> None:
    # Large pursuers and n_coop 1: food and poison events happen often in a short episode.
    kw = dict(n_pursuers=5, n_evaders=6, n_poison=6, n_coop=1, radius=0.04)
    with mf.make("waterworld", num_envs=3, max_cycles=40, local_ratio=local_ratio, **kw) as env:
        env.reset(seed=7)
        rng = np.random.default_rng(3)
        mixed, food, poison = np.zeros((3, 5)), np.zeros(3), np.zeros(3)
        for _ in range(40):
            obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, (3, 5, 2)))
            mixed += rew
            food += info["food_caught"]
            poison += info["poison_caught"]
            if local_ratio == 0:  # every pursuer gets the team reward
                assert (rew == rew[:, :1]).all()
        assert trunc.all() and not term.any()
        ep = info["episode"]
        assert (ep["length"] == 40).all()
        assert food.sum() > 0 and poison.sum() > 0
        np.testing.assert_array_equal(ep["food_caught"], food)
        np.testing.assert_array_equal(ep["poison_caught"], poison)
        np.testing.assert_allclose(ep["return"], mixed, rtol=1e-5, atol=1e-4)
        local, team = ep["local_return"].astype(np.float64), ep["global_return"][:, None]
        np.testing.assert_allclose(
            ep["return"], local_ratio * local + (1 - local_ratio) * team, rtol=1e-5, atol=1e-4
        )
        if local_ratio == 1:
            np.testing.assert_array_equal(ep["return"], ep["local_return"])
            assert not (ep["local_return"] == ep["local_return"][:, :1]).all()
        if local_ratio == 0:
            np.testing.assert_allclose(ep["global_return"], mixed[:, 0], rtol=1e-5, atol=1e-4)


def test_team_mean_global_return() -> None:
    kw = dict(n_pursuers=4, n_evaders=6, n_poison=6, n_coop=1, radius=0.04)
    with mf.make(
        "waterworld", num_envs=2, max_cycles=30, team_reward_sum=False, local_ratio=0.5, **kw
    ) as env:
        env.reset(seed=1)
        rng = np.random.default_rng(2)
        for _ in range(30):
            _, rew, _, trunc, info = env.step(rng.uniform(-1, 1, (2, 4, 2)))
        assert trunc.all()
        ep = info["episode"]
        np.testing.assert_allclose(
            ep["global_return"], ep["local_return"].mean(1), rtol=1e-5, atol=1e-5
        )
        assert not (ep["local_return"] == ep["local_return"][:, :1]).all()


# ---------------------------------------------------------------------------- physics ---

OBSTACLE_FAR = (0.12, 0.88)


def test_pursuer_motion_and_walls() -> None:
    with mf.make("waterworld", n_pursuers=4, n_evaders=0, n_poison=0) as env:
        env.reset(seed=0)
        pos = [(0.5, 0.3), (0.6, 0.4), (0.995, 0.5), (0.003, 0.004)]
        vel = [(0.0, 0.0), (0.002, -0.001), (0.004, 0.001), (-0.002, -0.001)]
        env.set_state(0, world(OBSTACLE_FAR, pos, pursuer_vel=vel))
        acts = np.array([[[0, 0], [0, 0], [1, 0], [-1, -1]]], np.float32)
        _, rew, *_ = env.step(acts)
        s = env.get_state(0)
        # At rest without thrust: stays put and pays nothing.
        assert tuple(s.pursuer_pos[0]) == (0.5, 0.3) and not s.pursuer_vel[0].any()
        assert rew[0, 0] == 0.0
        # Coasting: moves by its velocity.
        assert tuple(s.pursuer_pos[1]) == (0.6 + 0.002, 0.4 - 0.001)
        assert tuple(s.pursuer_vel[1]) == (0.002, -0.001)
        # Into the right wall: stops at x = 1 with no x velocity, y unaffected.
        assert tuple(s.pursuer_pos[2]) == (1.0, 0.5 + 0.001)
        assert tuple(s.pursuer_vel[2]) == (0.0, 0.001)
        # Into the corner: both coordinates clipped, both components zeroed.
        assert tuple(s.pursuer_pos[3]) == (0.0, 0.0) and not s.pursuer_vel[3].any()
        # Control penalty -0.5 * |0.01 a|^2.
        np.testing.assert_allclose(rew[0, 2:], [-0.5e-4, -1e-4], rtol=1e-5)


def test_cooperative_catch_and_respawn() -> None:
    obstacle, big = (0.5, 0.5), 0.35
    kw = dict(n_pursuers=7, n_evaders=2, n_poison=1, n_coop=4, evader_speed=0.0)
    with mf.make("waterworld", obstacle_radius=big, **kw) as env:
        env.reset(seed=0)
        food = [(0.1, 0.1), (0.9, 0.1)]
        ring = [(np.cos(a), np.sin(a)) for a in np.pi / 2 * np.arange(4)]
        near = 2.5 * R  # inside the pursuer-food contact distance 3R
        pursuers = [(food[0][0] + near * c, food[0][1] + near * s) for c, s in ring]
        pursuers += [(food[1][0] + near * c, food[1][1] + near * s) for c, s in ring[:3]]
        state = world(obstacle, pursuers, food, [(0.9, 0.9)])
        respawned = []
        for _ in range(20):
            obs = env.set_state(0, state)
            assert (obs[:, TOUCH_FOOD] == 0).all() and (obs[:, TOUCH_POISON] == 0).all()
            obs, rew, _, _, info = env.step(zeros(env))
            assert info["food_caught"][0] == 1 and info["poison_caught"][0] == 0
            # Four touching pursuers catch food 0: food + encounter; three on food 1: encounter.
            np.testing.assert_allclose(rew[0, :4], 10.0 + 0.01, rtol=1e-6)
            assert (rew[0, 4:] == np.float32(0.01)).all()
            assert (obs[0, :, TOUCH_FOOD] == 1).all() and (obs[0, :, TOUCH_POISON] == 0).all()
            np.testing.assert_array_equal(obs[0, :, AGENT_ID], np.arange(1, 8))
            s = env.get_state(0)
            assert tuple(s.food_pos[1]) == food[1]  # not caught: stays
            respawned.append(s.food_pos[0].copy())
        respawned = np.array(respawned)
        assert len(np.unique(respawned, axis=0)) == 20
        assert ((respawned >= 0) & (respawned <= 1)).all()
        assert (np.linalg.norm(respawned - obstacle, axis=1) > 4 * f32(R) + f32(big)).all()


def test_poison_touched_by_one_pursuer() -> None:
    kw = dict(n_pursuers=2, n_evaders=1, n_poison=2, poison_reward=-2.5, poison_speed=0.0)
    with mf.make("waterworld", **kw) as env:
        env.reset(seed=0)
        poison = [(0.3, 0.3 + 1.5 * R), (0.7, 0.2)]  # contact distance 1.75R
        state = world(OBSTACLE_FAR, [(0.3, 0.3), (0.7, 0.7)], [(0.95, 0.05)], poison)
        obs = env.set_state(0, state)
        assert obs[0, TOUCH_POISON] == 0
        obs, rew, _, _, info = env.step(zeros(env))
        assert info["poison_caught"][0] == 1 and info["food_caught"][0] == 0
        assert rew[0, 0] == np.float32(-2.5) and rew[0, 1] == 0.0
        assert obs[0, 0, TOUCH_POISON] == 1 and obs[0, 1, TOUCH_POISON] == 0
        assert (obs[0, :, TOUCH_FOOD] == 0).all()
        s = env.get_state(0)
        assert tuple(s.poison_pos[1]) == poison[1]
        assert np.linalg.norm(s.poison_pos[0] - OBSTACLE_FAR) > 1.5 * f32(R) + f32(0.2)
        assert not np.array_equal(s.poison_pos[0], poison[0])


@pytest.mark.parametrize("corner_bounce", [False, True])
def test_food_stays_in_the_arena_unless_ref_corner_bounce(corner_bounce: bool) -> None:
    kw = dict(n_pursuers=1, n_evaders=6, n_poison=6, n_coop=2, evader_speed=0.2)
    with mf.make(
        "waterworld", num_envs=3, ref_corner_bounce=corner_bounce, poison_speed=0.2, **kw
    ) as env:
        env.reset(seed=0)
        escaped = 0
        for _ in range(200):
            env.step(zeros(env))
            for e in range(3):
                s = env.get_state(e)
                xy = np.concatenate([s.food_pos, s.poison_pos])
                escaped += int(((xy < 0) | (xy > 1)).any())
        assert (escaped > 0) == corner_bounce


def steer_into_obstacle(env, steps: int) -> np.ndarray:
    """Pushes every pursuer towards the obstacle centre; returns the distances after each step."""
    dists = []
    for _ in range(steps):
        s = env.get_state(0)
        towards = s.obstacle - s.pursuer_pos
        acts = towards / np.linalg.norm(towards, axis=1, keepdims=True)
        env.step(acts[None].astype(np.float32))
        s = env.get_state(0)
        dists.append(np.linalg.norm(s.pursuer_pos - s.obstacle, axis=1))
    return np.array(dists)


@pytest.mark.parametrize("no_pushout", [False, True])
def test_obstacle_push_out(no_pushout: bool) -> None:
    kw = dict(n_pursuers=4, n_evaders=2, n_poison=2, ref_obstacle_no_pushout=no_pushout)
    with mf.make("waterworld", random_obstacle=False, **kw) as env:
        env.reset(seed=3)
        dists = steer_into_obstacle(env, 80)
        contact = f32(R) + f32(0.2)
        assert (dists <= contact + 1e-9).any()  # they do reach it
        if no_pushout:
            assert (dists < contact - 1e-3).any()
        else:
            assert (dists >= contact - 1e-12).all()


def test_push_out_keeps_pursuers_in_the_arena() -> None:
    with mf.make("waterworld", n_pursuers=1, n_evaders=0, n_poison=0) as env:
        env.reset(seed=0)
        env.set_state(0, world((0.1, 0.5), [(0.0, 0.5)]))
        env.step(zeros(env))
        pos = env.get_state(0).pursuer_pos
        assert ((pos >= 0) & (pos <= 1)).all(), pos


# ------------------------------------------------------------------------ observations ---


@pytest.mark.parametrize("ref_sensor_radius", [False, True])
def test_food_straight_ahead_on_ray_zero(ref_sensor_radius: bool) -> None:
    kw = dict(n_pursuers=2, n_evaders=1, n_poison=1, ref_sensor_radius=ref_sensor_radius)
    with mf.make("waterworld", **kw) as env:
        env.reset(seed=0)
        state = world(
            OBSTACLE_FAR,
            [(0.5, 0.3), (0.9, 0.9)],
            [(0.6, 0.3)],
            [(0.9, 0.1)],
            pursuer_vel=[(0.001, 0.0), (0.0, 0.0)],
            food_vel=[(0.004, -0.002)],
        )
        obs = env.set_state(0, state)
        food = obs[0, FOOD : FOOD + K]
        assert food[0] == np.float32(0.1)
        np.testing.assert_allclose(obs[0, FOOD_SPEED], 0.004 - 0.001, rtol=1e-6)
        if ref_sensor_radius:  # rays as wide as the pursuer: only ray 0 sees it
            assert not food[1:].any()
        else:  # rays as wide as the food (2R): rays 1 and K-1 see it too, at 0.1 cos(2pi/K)
            np.testing.assert_allclose(food[[1, K - 1]], 0.1 * np.cos(2 * np.pi / K), rtol=1e-6)
            assert not food[2 : K - 1].any()
        assert not obs[0, :K].any()  # obstacle out of range
        assert not obs[0, POISON : POISON + 2 * K].any() and not obs[0, PURSUER:TOUCH_FOOD].any()
        assert obs[0, TOUCH_FOOD] == obs[0, TOUCH_POISON] == 0
        np.testing.assert_array_equal(obs[:, AGENT_ID], [1, 2])
        assert not obs[1, :TOUCH_FOOD].any()  # pursuer 1 senses nothing


def test_render_frame() -> None:
    with mf.make("waterworld", n_pursuers=1, n_evaders=1, n_poison=1) as env:
        env.reset(seed=0)
        env.set_state(0, world((0.5, 0.5), [(0.25, 0.75)], [(0.75, 0.25)], [(0.75, 0.75)]))
        frame = env.render(0)
        assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
        blue, green, red = (40, 90, 240), (40, 170, 40), (220, 40, 40)
        # Pixel (row, col) = ((1 - y) * 400, x * 400): y grows upwards.
        assert tuple(frame[100, 100]) == blue
        assert tuple(frame[300, 300]) == green
        assert tuple(frame[100, 300]) == red
    with mf.make("waterworld", num_envs=2, n_pursuers=3, n_evaders=0, n_poison=0) as env:
        env.reset(seed=0)
        frame = env.render(1)
        assert (frame == blue).all(-1).any()
        assert not (frame == green).all(-1).any() and not (frame == red).all(-1).any()


# -------------------------------------------------------------------------- bad input ---


@pytest.mark.parametrize(
    "options, error, match",
    [
        (dict(n_pursuers=0), ValueError, "n_pursuers"),
        (dict(sensor_range=0.0), ValueError, "sensor_range"),
        (dict(sensor_range=-0.1), ValueError, "sensor_range"),
        (dict(local_ratio=2), ValueError, "local_ratio"),
        (dict(radius=-0.01), ValueError, "radius"),
        (dict(radius=float("nan")), ValueError, "radius"),
        (dict(n_coop=0), ValueError, "n_coop"),
        (dict(n_sensors=2.5), TypeError, "n_sensors"),
        (dict(speed_features="yes"), TypeError, "speed_features must be a bool"),
        (dict(food_reward=float("inf")), ValueError, "food_reward"),
        (dict(evader_speed=-1.0), ValueError, "evader_speed"),
        (dict(colour="red"), TypeError, "unknown waterworld option"),
        (dict(preset="pettingzoo"), ValueError, "preset"),
        (dict(num_envs=0), ValueError, "num_envs"),
        (dict(num_threads=0), ValueError, "num_threads"),
    ],
)
def test_invalid_config(options: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        mf.make("waterworld", **options)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_invalid_actions_and_use_after_close() -> None:
    env = mf.make("waterworld", num_envs=2, **SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 4), np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 3, 2), np.float32))
    with pytest.raises(TypeError, match="real"):
        env.step(np.zeros((2, 4, 2), np.complex64))
    with pytest.raises(TypeError, match="real"):
        env.step(np.full((2, 4, 2), "a"))
    for bad in (np.nan, np.inf, -np.inf, 1e300):  # 1e300 overflows float32
        acts = np.zeros((2, 4, 2))
        acts[1, 2, 0] = bad
        with pytest.raises(ValueError, match="finite"):
            env.step(acts)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    for call in (env.render, env.get_state):
        with pytest.raises(IndexError, match="index"):
            call(2)
    with pytest.raises(IndexError, match="index"):
        env.set_state(-1, env.get_state(0))
    env.step(np.zeros((2, 4, 2), np.int64))  # integers are real; still usable after rejections
    env.close()
    env.close()
    assert env.closed
    for call in (
        lambda: env.step(zeros(env)),
        env.reset,
        env.render,
        env.get_state,
        lambda: env.set_state(0, None),
    ):
        with pytest.raises(ClosedEnvError, match="closed"):
            call()


def test_invalid_state_is_rejected_and_leaves_env_intact() -> None:
    with (
        mf.make("waterworld", num_envs=2, **SMALL) as env,
        mf.make("waterworld", num_envs=2, **SMALL) as twin,
    ):
        env.reset(seed=0)
        twin.reset(seed=0)
        good = env.get_state(1)

        def bad(**changes) -> WaterworldState:
            return dataclasses.replace(good, **changes)

        nan_pos = good.pursuer_pos.copy()
        nan_pos[2, 1] = np.nan
        inf_vel = good.food_vel.copy()
        inf_vel[0, 0] = np.inf
        cases = [
            (bad(food_pos=good.food_pos[:2]), "food_pos must have shape"),
            (bad(pursuer_vel=good.pursuer_vel.ravel()), "pursuer_vel must have shape"),
            (bad(obstacle=np.zeros(3)), "obstacle must have shape"),
            (bad(pursuer_pos=nan_pos), "pursuer_pos must hold finite"),
            (bad(food_vel=inf_vel), "food_vel must hold finite"),
            (bad(obstacle=np.array([np.inf, 0.5])), "obstacle must hold finite"),
            (bad(poison_pos=good.poison_pos.astype(complex)), "poison_pos"),
            (bad(step=-1), "state.step"),
        ]
        for state, match in cases:
            with pytest.raises((ValueError, TypeError), match=match):
                env.set_state(1, state)
        assert states_equal(env.get_state(1), good)
        acts = np.random.default_rng(0).uniform(-1, 1, (2, 4, 2))
        for _ in range(5):
            obs, rew, *_ = env.step(acts)
            obs_t, rew_t, *_ = twin.step(acts)
            np.testing.assert_array_equal(obs, obs_t)
            np.testing.assert_array_equal(rew, rew_t)


def test_set_state_round_trip_and_step_counter() -> None:
    with mf.make("waterworld", num_envs=2, max_cycles=10, **SMALL) as env:
        env.reset(seed=0)
        s = env.get_state(0)
        s.step = 8
        env.set_state(1, s)
        assert states_equal(env.get_state(1), s)
        _, _, _, trunc, _ = env.step(zeros(env))
        assert not trunc[1]
        _, _, _, trunc, info = env.step(zeros(env))
        assert trunc[1] and not trunc[0]
        assert info["episode"]["length"][1] == 2  # statistics restart at set_state
