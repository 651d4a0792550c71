"""Waterworld's ``pettingzoo`` preset against PettingZoo 1.25's waterworld_v4 (spec section 2.7).

waterworld_v4 needs PettingZoo 1.25 and pymunk < 7, which CI does not install: its behaviour
is recorded once in ``tests/data/waterworld_v4_*.json`` by
``tests/data/make_waterworld_v4_fixtures.py`` (the command is in its docstring), and these
tests compare against the recordings:

* scripted scenes (food off a wall, food off the obstacle, a pursuer thrusting into a wall, a
  two-pursuer capture with ``n_coop`` 2): trajectories to 1e-3 over 50 steps, rewards and
  observations;
* per-episode statistics under the zero, random and a fixed-direction policy (food captures,
  poisonings, team return, wall and obstacle contact begins): means within 4 standard errors;
* option names, defaults, spaces, agents and frame size;
* v4's quirks, each behind its flag (ours only).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

import madrl_fast as mf
from madrl_fast.envs.pettingzoo import aec_env
from madrl_fast.envs.waterworld import WaterworldState, waterworld_v4_kwargs

DATA = Path(__file__).resolve().parent / "data"
SCENES = json.loads((DATA / "waterworld_v4_scenes.json").read_text())
STATS = json.loads((DATA / "waterworld_v4_stats.json").read_text())
TRAJECTORY_TOL = 1e-3  # arena units (and arena units per second)
GROUPS = {
    "pursuers": ("pursuer_pos", "pursuer_vel"),
    "food": ("food_pos", "food_vel"),
    "poison": ("poison_pos", "poison_vel"),
}


def state_from(rows: dict) -> WaterworldState:
    arrays = {}
    for group, (pos, vel) in GROUPS.items():
        values = np.asarray(rows[group], np.float64)
        arrays[pos], arrays[vel] = values[:, :2], values[:, 2:]
    return WaterworldState(obstacle=np.asarray(rows["obstacle"], np.float64), **arrays)


def rows_of(state: WaterworldState, group: str) -> np.ndarray:
    pos, vel = GROUPS[group]
    return np.concatenate([getattr(state, pos), getattr(state, vel)], axis=1)


def play_scene(scene: dict, **flags):
    """Our env through a recorded scene: per step (state, rewards, obs, food captured)."""
    env = mf.make("waterworld", preset="pettingzoo", seed=0, **scene["options"], **flags)
    env.reset(seed=0)
    first = env.set_state(0, state_from(scene["initial"])).copy()
    trace = []
    for actions in scene["actions"]:
        obs, rewards, _, _, info = env.step(np.asarray(actions, np.float32)[None])
        trace.append((env.get_state(0), rewards[0].copy(), obs[0].copy(), info["food_caught"][0]))
    env.close()
    return first, trace


@pytest.mark.parametrize("name", sorted(SCENES["scenes"]))
def test_scene_matches_waterworld_v4(name: str) -> None:
    scene = SCENES["scenes"][name]
    first, trace = play_scene(scene)
    np.testing.assert_allclose(first, scene["initial_obs"], atol=1e-5)
    captured = False  # after a capture the food respawns at a random place (not compared)
    for t, (recorded, (state, rewards, obs, food_caught)) in enumerate(
        zip(scene["steps"], trace, strict=True)
    ):
        where = f"{name}, step {t}"
        captured = captured or food_caught > 0
        for group in GROUPS:
            if group == "food" and captured:
                continue
            ours, ref = rows_of(state, group), np.asarray(recorded["state"][group])
            assert np.abs(ours - ref).max() <= TRAJECTORY_TOL, f"{group} at {where}"
        np.testing.assert_allclose(rewards, recorded["rewards"], atol=1e-4, err_msg=where)
        if recorded["obs"] is not None and not captured:
            np.testing.assert_allclose(obs, recorded["obs"], atol=1e-4, err_msg=where)


def test_scenes_show_what_they_are_named_for() -> None:
    """The recordings do bounce and capture (so the comparisons above test those events)."""
    scenes = SCENES["scenes"]

    def velocities(name: str, group: str) -> np.ndarray:
        return np.array([s["state"][group][0][2:] for s in scenes[name]["steps"]])

    assert (np.diff(np.sign(velocities("food_off_wall", "food")[:, 0])) != 0).any()
    assert (np.diff(np.sign(velocities("food_off_obstacle", "food")[:, 0])) != 0).any()
    assert (np.diff(np.sign(velocities("pursuer_into_wall", "pursuers")[:, 0])) != 0).any()
    rewards = np.array([s["rewards"] for s in scenes["capture_n_coop_2"]["steps"]])
    assert (rewards >= 9).sum() >= 2  # the touch reaching n_coop and the separation pay
    _, trace = play_scene(scenes["capture_n_coop_2"])
    assert sum(int(step[3]) for step in trace) == 1


# ---------------------------------------------------------------------- statistics ---

STAT_NAMES = ("food", "poison", "return", "wall_bounces", "obstacle_bounces")


def our_statistics(policy: str, episodes: int) -> dict[str, np.ndarray]:
    env = mf.make("waterworld", preset="pettingzoo", num_envs=episodes, seed=7)
    env.reset(seed=11)
    rng = np.random.default_rng(5)
    shape = (episodes, env.num_agents, 2)
    actions = {
        "zero": lambda: np.zeros(shape, np.float32),
        "random": lambda: rng.uniform(-1.0, 1.0, shape).astype(np.float32),
        "fixed": lambda: np.broadcast_to(np.float32([0.6, 0.3]), shape).copy(),
    }[policy]
    while True:
        _, _, _, truncated, info = env.step(actions())
        if truncated.any():
            assert truncated.all()  # every env started together
            ep = info["episode"]
            stats = {
                "food": ep["food_caught"],
                "poison": ep["poison_caught"],
                "return": ep["return"].sum(axis=1),
                "wall_bounces": ep["wall_bounces"],
                "obstacle_bounces": ep["obstacle_bounces"],
            }
            env.close()
            return {k: np.asarray(v, np.float64).copy() for k, v in stats.items()}


@pytest.mark.parametrize("policy", ["zero", "random", "fixed"])
def test_episode_statistics_match_waterworld_v4(policy: str) -> None:
    episodes = STATS["episodes"]
    assert episodes >= 100
    ours = our_statistics(policy, episodes)
    for name in STAT_NAMES:
        ref = np.asarray(STATS["policies"][policy][name], np.float64)
        mine = ours[name]
        se = np.sqrt(ref.var(ddof=1) / ref.size + mine.var(ddof=1) / mine.size)
        gap = abs(mine.mean() - ref.mean())
        assert gap <= 4 * se + 1e-9, (
            f"{policy}/{name}: ours {mine.mean():.3f}, waterworld_v4 {ref.mean():.3f} "
            f"(difference {gap:.3f} > 4 standard errors = {4 * se:.3f})"
        )


# ------------------------------------------------------------- options and interface ---


def test_defaults_and_spaces_are_waterworld_v4s() -> None:
    ref = SCENES["env"]
    env = mf.pettingzoo_env("waterworld", render_mode="rgb_array")  # the adapter's preset
    assert env.vec_env.preset == "pettingzoo"
    kwargs = waterworld_v4_kwargs(env.vec_env.config)
    defaults = dict(ref["defaults"])
    defaults["obstacle_coord"] = [tuple(c) for c in defaults["obstacle_coord"]]
    assert {k: kwargs[k] for k in defaults} == pytest.approx(defaults)
    assert env.possible_agents == ref["agents"]
    for agent in env.possible_agents:
        for space, want in (
            (env.observation_space(agent), ref["observation_space"]),
            (env.action_space(agent), ref["action_space"]),
        ):
            assert list(space.shape) == want["shape"] and str(space.dtype) == want["dtype"]
            assert space.low.min() == np.float32(want["low"])
            assert space.high.max() == np.float32(want["high"])
    assert env.metadata["render_fps"] == ref["metadata"]["render_fps"]
    env.reset(seed=0)
    frame = env.render()
    assert list(frame.shape) == ref["frame_shape"]
    pursuer = np.all(frame == np.uint8([101, 104, 249]), axis=-1)
    obstacle = np.all(frame == np.uint8([120, 176, 178]), axis=-1)
    assert pursuer.sum() > 50 and obstacle.sum() > 10_000  # discs of radius 11 and 75 px
    env.close()


def test_waterworld_v4_option_names() -> None:
    env = mf.make(
        "waterworld",
        preset="pettingzoo",
        n_poisons=4,
        n_obstacles=1,
        obstacle_coord=None,
        pursuer_max_accel=0.25,
        thrust_penalty=-1.0,
    )
    cfg = env.config
    assert (cfg.n_poison, cfg.random_obstacle, cfg.action_scale, cfg.control_penalty) == (
        4,
        True,
        0.25,
        -1.0,
    )
    env.close()
    env = mf.make("waterworld", preset="pettingzoo", obstacle_coord=[(0.3, 0.7)])
    assert (env.config.obstacle_x, env.config.obstacle_y, env.config.random_obstacle) == (
        0.3,
        0.7,
        False,
    )
    env.close()
    bad = [
        (dict(n_obstacles=2), ValueError, "n_obstacles"),
        (dict(obstacle_coord=[(0.5, 0.5), (0.2, 0.2)]), ValueError, "obstacle_coord"),
        (dict(obstacle_coord=(0.5, 0.5)), ValueError, "obstacle_coord"),
        (dict(obstacle_coord=[(0.5, 0.5)], obstacle_x=0.2), ValueError, "obstacle_coord"),
        (dict(n_poisons=3, n_poison=3), ValueError, "n_poisons"),
        (dict(team_reward_sum=True), ValueError, "team_reward_sum"),
        (dict(reset_advances_one_step=True), ValueError, "reset_advances_one_step"),
        (dict(pursuer_speed=0.0), ValueError, "pursuer_speed"),
        (dict(dynamics="v5"), ValueError, "dynamics"),
    ]
    for options, error, name in bad:
        with pytest.raises(error, match=name):
            mf.make("waterworld", preset="pettingzoo", **options)
    with pytest.raises(TypeError, match="n_poisons"):  # a v4 name needs the v4 dynamics
        mf.make("waterworld", preset="paper", n_poisons=3)


def test_pettingzoo_api_on_the_defaults() -> None:
    env = mf.pettingzoo_env("waterworld", max_cycles=20)
    parallel_api_test(env, num_cycles=45)
    env.close()
    aec = aec_env("waterworld", max_cycles=20)
    api_test(aec, num_cycles=45)
    aec.close()


# --------------------------------------------------------------------------- quirks ---


def one_pursuer_scene(**flags) -> tuple[np.ndarray, np.ndarray]:
    """A lone pursuer drifting across a resting food item: its rewards and captures per step."""
    env = mf.make("waterworld", preset="pettingzoo", n_pursuers=1, n_evaders=1, n_poison=1, **flags)
    env.reset(seed=0)
    state = WaterworldState(
        obstacle=np.array([0.5, 0.5]),
        pursuer_pos=np.array([[0.2, 0.15]]),
        pursuer_vel=np.array([[0.1, 0.0]]),
        food_pos=np.array([[0.3, 0.15]]),
        food_vel=np.zeros((1, 2)),
        poison_pos=np.array([[0.95, 0.95]]),
        poison_vel=np.zeros((1, 2)),
    )
    env.set_state(0, state)
    rewards, caught = [], []
    for _ in range(40):
        _, r, _, _, info = env.step(np.zeros((1, 1, 2), np.float32))
        rewards.append(r[0, 0])
        caught.append(info["food_caught"][0])
    env.close()
    return np.array(rewards), np.array(caught)


def test_touch_separation_capture_pays_twice_at_n_coop_1_and_fixed_once() -> None:
    rewards, caught = one_pursuer_scene()
    assert (rewards >= 9).sum() == 2 and caught.sum() == 1  # on touch and on separation
    assert np.argmax(rewards >= 9) < np.flatnonzero(caught)[0]
    rewards, caught = one_pursuer_scene(v4_touch_separation_capture=False)
    assert (rewards >= 9).sum() == 1 and caught.sum() == 1  # once, at the touch
    assert np.flatnonzero(rewards >= 9)[0] == np.flatnonzero(caught)[0]


def test_last_pursuers_thrust_counts_twice() -> None:
    actions = np.zeros((1, 3, 2), np.float32)
    actions[0, 0] = actions[0, 2] = (1.0, 0.0)  # thrust 0.5 each: penalty -0.25
    for flag, last in ((True, -0.5), (False, -0.25)):
        env = mf.make(
            "waterworld", preset="pettingzoo", n_pursuers=3, v4_double_last_thrust=flag, seed=3
        )
        env.reset(seed=3)
        state = env.get_state(0)
        state.pursuer_pos[:] = [[0.2, 0.8], [0.5, 0.85], [0.8, 0.8]]  # alone, away from all
        state.food_pos[:], state.poison_pos[:] = [0.8, 0.2], [0.2, 0.2]
        env.set_state(0, state)
        _, rewards, *_ = env.step(actions)
        np.testing.assert_allclose(rewards[0], [-0.25, 0.0, last], atol=1e-6)
        env.close()


def spawn_clearances(flag: bool) -> np.ndarray:
    """Every object's distance to the obstacle centre minus its radius after 30 resets."""
    env = mf.make("waterworld", preset="pettingzoo", num_envs=30, v4_spawn_in_obstacle=flag)
    env.reset(seed=1)
    gaps = []
    for e in range(env.num_envs):
        s = env.get_state(e)
        for pos in (s.pursuer_pos, s.food_pos, s.poison_pos):
            gaps.append(np.linalg.norm(pos - s.obstacle, axis=1))
    env.close()
    return np.concatenate(gaps)


def test_first_spawns_may_overlap_the_obstacle_only_with_the_quirk() -> None:
    assert (spawn_clearances(True) < 0.1).any()
    assert (spawn_clearances(False) > 0.1).all()


@pytest.mark.parametrize("fixed, contact", [(True, 0.1 + 0.03), (False, 0.05 + 0.03)])
def test_obstacle_body_radius(fixed: bool, contact: float) -> None:
    """Food heading for the obstacle turns where it meets the physical body: radius 0.1 with
    the quirk whatever obstacle_radius, obstacle_radius without."""
    env = mf.make(
        "waterworld",
        preset="pettingzoo",
        n_pursuers=1,
        n_evaders=1,
        n_poison=1,
        obstacle_radius=0.05,
        v4_fixed_obstacle_body=fixed,
    )
    env.reset(seed=0)
    state = env.get_state(0)
    state.pursuer_pos[:], state.poison_pos[:] = [0.9, 0.9], [0.95, 0.05]
    state.pursuer_vel[:] = state.poison_vel[:] = 0.0
    state.food_pos[:], state.food_vel[:] = [0.25, 0.5], [0.1, 0.0]
    env.set_state(0, state)
    closest = 1.0
    for _ in range(50):
        env.step(np.zeros((1, 1, 2), np.float32))
        closest = min(closest, float(np.linalg.norm(env.get_state(0).food_pos[0] - 0.5)))
    env.close()
    assert contact - 0.01 < closest < contact  # one step of overlap at 0.1 / 15 per step


def test_heuristic_reads_the_v4_layout() -> None:
    """The spec 2.8 heuristic on v4 observations: towards food, away from poison."""
    from madrl_fast.heuristics import make_policy

    env = mf.make("waterworld", preset="pettingzoo", n_pursuers=1, n_evaders=1, n_poison=1)
    env.reset(seed=0)
    policy = make_policy(env)
    state = env.get_state(0)
    state.pursuer_pos[:], state.pursuer_vel[:] = [0.2, 0.8], 0.0
    state.food_vel[:] = state.poison_vel[:] = 0.0
    for food, poison, direction in (
        ([0.3, 0.8], [0.9, 0.1], [1, 0]),
        ([0.9, 0.1], [0.2, 0.9], [0, -1]),
    ):
        state.food_pos[:], state.poison_pos[:] = food, poison
        obs = env.set_state(0, state)
        np.testing.assert_allclose(policy(obs[None])[0, 0], direction, atol=1e-6)
    env.close()
