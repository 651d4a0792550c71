"""Lockstep parity: the C++ Pursuit kernel against the plain-Python reference in tests/reference.

Both sides get the same pursuer and evader actions from the same start state (read from the
kernel with get_state after each autoreset); observations, flags, captures and state must be
identical and rewards equal to float32 precision, for thousands of steps over presets, maps,
capture rules, layouts and quirk flags.
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest

import madrl_fast as mf
from tests.reference.pursuit import ReferencePursuit, complex_map, rectangle_map

NUM_ENVS = 2

CASES = {
    "paper-rect-surround": dict(
        preset="paper", x_size=8, y_size=8, n_pursuers=4, n_evaders=3, obs_range=5
    ),
    "paper-rect-stack": dict(
        preset="paper",
        x_size=7,
        y_size=9,
        n_pursuers=5,
        n_evaders=4,
        obs_range=3,
        surround=False,
        n_catch=2,
        local_ratio=0.3,
    ),
    "paper-complex-image": dict(
        preset="paper",
        map_kind="complex",
        x_size=10,
        y_size=10,
        n_pursuers=4,
        n_evaders=3,
        obs_range=5,
        obs_layout="image_xy",
    ),
    "paper-rect-image-xy": dict(
        preset="paper",
        x_size=9,
        y_size=6,
        n_pursuers=5,
        n_evaders=3,
        obs_range=5,
        obs_layout="image_xy",
        include_id=False,
    ),
    "paper-random-stale": dict(
        preset="paper",
        map_kind="random",
        x_size=16,
        y_size=16,
        n_pursuers=4,
        n_evaders=3,
        obs_range=7,
        stale_out_of_map_obs=True,
    ),
    "paper-user-quirk": dict(
        preset="paper",
        n_pursuers=3,
        n_evaders=3,
        obs_range=3,
        surround_border_quirk=True,
        urgency_reward=-0.05,
        obstacle_map="border",
    ),
    "mnt-rect-surround": dict(
        preset="pettingzoo", x_size=8, y_size=8, n_pursuers=4, n_evaders=3, obs_range=5
    ),
    "mnt-complex-stack": dict(
        preset="pettingzoo",
        map_kind="complex",
        x_size=6,
        y_size=7,
        n_pursuers=8,
        n_evaders=3,
        obs_range=3,
        surround=False,
        n_catch=2,
        shared_reward=False,
    ),
    "mnt-user-vector-id": dict(
        preset="pettingzoo",
        obs_layout="vector",
        include_id=True,
        n_pursuers=3,
        n_evaders=2,
        obs_range=5,
        local_ratio=0.5,
        obstacle_map="border",
        max_cycles=40,
    ),
}


def border_map() -> np.ndarray:
    """A 6x7 map with obstacles on the x = 0 and y = 0 borders (exercises the border quirk)."""
    m = np.zeros((6, 7), np.int8)
    m[0, 2:5] = 1
    m[3:5, 0] = 1
    m[3, 4] = 1
    return m


def surround_driver(state, rng: np.random.Generator) -> np.ndarray:
    """Pursuer actions that converge on the 4 sides of the first live evader (pursuer i takes
    side i % 4, or the cell itself in stack mode), so surround and stack captures happen."""
    alive = np.flatnonzero(state.evader_alive)
    n_p = len(state.pursuer_xy)
    if len(alive) == 0:
        return rng.integers(0, 5, n_p)
    sides = np.array([[-1, 0], [1, 0], [0, 1], [0, -1]])
    actions = np.empty(n_p, np.int64)
    for i, (px, py) in enumerate(state.pursuer_xy):
        tx, ty = state.evader_xy[alive[0]] + (sides[i % 4] if i < 4 else 0)
        dx, dy = tx - px, ty - py
        if dx == 0 and dy == 0:
            actions[i] = 4
        elif abs(dx) > abs(dy) or (abs(dx) == abs(dy) and rng.random() < 0.5):
            actions[i] = 1 if dx > 0 else 0
        else:
            actions[i] = 2 if dy > 0 else 3
    return actions


def reference_config(cfg) -> dict:
    return dataclasses.asdict(cfg)


def make_env(options: dict, seed: int):
    options = dict(options)
    if options.get("obstacle_map") == "border":
        options["obstacle_map"] = border_map()
    options.setdefault("max_cycles", 60)
    return mf.make("pursuit", num_envs=NUM_ENVS, seed=seed, external_evaders=True, **options)


def new_reference(env, index: int, prev_obs: np.ndarray) -> ReferencePursuit:
    s = env.get_state(index)
    return ReferencePursuit(
        reference_config(env.config),
        s.obstacles,
        s.pursuer_xy,
        s.evader_xy,
        s.evader_alive,
        s.step,
        prev_obs=prev_obs.reshape(env.num_agents, -1).copy(),
    )


def assert_same_state(env, index: int, ref: ReferencePursuit) -> None:
    s = env.get_state(index)
    np.testing.assert_array_equal(s.pursuer_xy, ref.pursuer_xy)
    np.testing.assert_array_equal(s.evader_alive, ref.evader_alive)
    np.testing.assert_array_equal(s.evader_xy[s.evader_alive], ref.evader_xy[ref.evader_alive])
    assert s.step == ref.step_count


@pytest.mark.parametrize("name", sorted(CASES))
def test_lockstep_parity(name: str) -> None:
    steps = 1500
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    env = make_env(CASES[name], seed=7)
    n_p, n_e = env.num_agents, env.config.n_evaders
    obs, _ = env.reset(seed=11)
    refs = [new_reference(env, e, np.zeros_like(obs[e])) for e in range(NUM_ENVS)]
    for e in range(NUM_ENVS):
        np.testing.assert_array_equal(obs[e].reshape(n_p, -1), refs[e].observe())
    totals = {"captures": 0, "episodes": 0, "terminated": 0}
    for _ in range(steps):
        # Pursuers mostly converge on an evader and evaders mostly stay, so that captures and
        # whole-team terminations happen often; random moves unstick them at obstacles.
        chase = np.stack([surround_driver(env.get_state(e), rng) for e in range(NUM_ENVS)])
        actions = np.where(
            rng.random((NUM_ENVS, n_p)) < 0.75, chase, rng.integers(0, 5, (NUM_ENVS, n_p))
        )
        evader_actions = np.where(
            rng.random((NUM_ENVS, n_e)) < 0.6, 4, rng.integers(0, 5, (NUM_ENVS, n_e))
        )
        obs, rew, term, trunc, info = env.step(actions, evader_actions)
        for e in range(NUM_ENVS):
            ref_obs, ref_rew, _, ref_term, ref_trunc, ref_caps = refs[e].step(
                actions[e], evader_actions[e]
            )
            assert bool(term[e]) == ref_term and bool(trunc[e]) == ref_trunc
            assert info["captures"][e] == ref_caps
            np.testing.assert_allclose(rew[e], ref_rew, rtol=1e-6, atol=1e-6)
            totals["captures"] += ref_caps
            if term[e] or trunc[e]:
                np.testing.assert_array_equal(info["final_obs"][e].reshape(n_p, -1), ref_obs)
                totals["episodes"] += 1
                totals["terminated"] += int(term[e])
                refs[e] = new_reference(env, e, info["final_obs"][e])
            else:
                np.testing.assert_array_equal(obs[e].reshape(n_p, -1), ref_obs)
                assert_same_state(env, e, refs[e])
            np.testing.assert_array_equal(obs[e].reshape(n_p, -1), refs[e].observe())
    # The scenario must really exercise captures, terminations and truncations.
    assert totals["captures"] > 10, totals
    assert totals["episodes"] > 2, totals
    # Random multi-scale maps are fragmented (evaders in closed pockets are never all caught).
    assert totals["terminated"] > 0 or CASES[name].get("map_kind") == "random", totals


@pytest.mark.parametrize("size", [(5, 5), (10, 10), (16, 16), (32, 32), (9, 13), (20, 7)])
def test_fixed_maps_match_reference_builders(size: tuple[int, int]) -> None:
    xs, ys = size
    for kind, builder in (("rectangle", rectangle_map), ("complex", complex_map)):
        want = builder(xs, ys)
        if (want == 0).sum() < 2:
            continue
        with mf.make(
            "pursuit", map_kind=kind, x_size=xs, y_size=ys, n_pursuers=1, n_evaders=1
        ) as env:
            np.testing.assert_array_equal(env.get_state(0).obstacles, want, err_msg=kind)


def test_rectangle_map_blocks_from_spec() -> None:
    # Spec 1.2: 16x16 -> x 5..11, y 4..12 (63 cells); 5x5 -> a 2x2 block at cells 2..3.
    m16 = rectangle_map(16, 16)
    assert m16.sum() == 63 and m16[5:12, 4:13].all()
    m5 = rectangle_map(5, 5)
    assert m5.sum() == 4 and m5[2:4, 2:4].all()
