"""``preset="pettingzoo"`` against the real PettingZoo ``pursuit_v5.parallel_env``, step for step.

How it works: PettingZoo's env is reset with a seed; its map and agent positions (kept by the
inner ``Pursuit`` object as ``map_matrix`` and the ``DiscreteAgent`` lists of ``pursuer_layer``
and ``evader_layer``) are copied into our env with ``set_state`` (``external_evaders=True``).
Each step both envs get the same pursuer actions; PettingZoo draws its evaders' moves itself, and
we read them back as the displacement of every surviving evader (a blocked move shows as a stay,
which is equivalent) and feed them to our env as ``evader_actions``.  PettingZoo pops caught
evaders from its list, so its list position is mapped back to the original evader index through
its ``evaders_gone`` flags, which is also the slot order we gave ``set_state``.

Compared every step: every pursuer's observation (exactly), rewards (summed over the sequential
cycle by the parallel adapter), termination and truncation flags, the whole-map ``state()``, and
the positions and alive flags of all agents.  Since PettingZoo checks captures before its evaders
move, any difference in capture timing shows up as a different alive set or catch reward.
"""

from __future__ import annotations

import numpy as np
import pytest

pursuit_v5 = pytest.importorskip("pettingzoo.sisl.pursuit_v5")

from pettingzoo.sisl.pursuit.utils.controllers import SingleActionPolicy  # noqa: E402

from madrl_fast.envs.pursuit import PETTINGZOO_OPTIONS, PursuitEnv, PursuitState  # noqa: E402

# (dx, dy) -> our action index (0 = -x, 1 = +x, 2 = +y, 3 = -y, 4 = stay).
MOVE_TO_ACTION = {(-1, 0): 0, (1, 0): 1, (0, 1): 2, (0, -1): 3, (0, 0): 4}
DELTAS = np.array([(-1, 0), (1, 0), (0, 1), (0, -1), (0, 0)])

# Options understood by both PettingZoo's Pursuit and our PursuitConfig (same names).
SHARED_KEYS = (*PETTINGZOO_OPTIONS, "shared_reward")


def border_map(x_size: int, y_size: int) -> np.ndarray:
    """Our obstacle map (1 = obstacle) with obstacles on the x = 0 and y = 0 borders."""
    m = np.zeros((x_size, y_size), np.int8)
    m[0, 2:4] = 1
    m[3:5, 0] = 1
    m[x_size - 1, y_size - 3] = 1
    m[3:5, 3:5] = 1
    return m


CASES = {
    "pz-defaults-16x16": dict(max_cycles=60),
    "small-8x8-surround": dict(
        x_size=8, y_size=8, n_pursuers=6, n_evaders=6, obs_range=5, max_cycles=80
    ),
    "local-10x7-surround": dict(
        x_size=10,
        y_size=7,
        n_pursuers=5,
        n_evaders=8,
        obs_range=7,
        shared_reward=False,
        max_cycles=80,
    ),
    "stack-9x12-n2": dict(
        x_size=9,
        y_size=12,
        n_pursuers=6,
        n_evaders=10,
        obs_range=5,
        surround=False,
        n_catch=2,
        max_cycles=80,
    ),
    "stack-local-n3-rewards": dict(
        x_size=8,
        y_size=6,
        n_pursuers=7,
        n_evaders=5,
        obs_range=3,
        surround=False,
        n_catch=3,
        shared_reward=False,
        tag_reward=0.3,
        catch_reward=2.5,
        urgency_reward=-0.05,
        max_cycles=80,
    ),
    "tiny-window-larger-than-map": dict(
        x_size=4, y_size=5, n_pursuers=3, n_evaders=2, obs_range=7, max_cycles=50
    ),
    "user-map-border-quirk": dict(
        x_size=8,
        y_size=7,
        n_pursuers=5,
        n_evaders=6,
        obs_range=5,
        obstacle_map="border",
        shared_reward=False,
        max_cycles=80,
    ),
}
SEEDS = (0, 1, 2, 3, 4)


# -- PettingZoo side ---------------------------------------------------------------------------


def pz_make(options: dict):
    """PettingZoo parallel env and its inner ``Pursuit`` object; a user map replaces its map."""
    kwargs = {k: options[k] for k in SHARED_KEYS if k in options}
    par = pursuit_v5.parallel_env(render_mode=None, **kwargs)
    base = par.unwrapped.env
    if "obstacle_map" in options:
        # Pursuit reads map_matrix (-1 = obstacle) in reset, in its agents and every step.
        base.map_matrix = -np.asarray(options["obstacle_map"], dtype=np.int32)
    return par, base


def pz_positions(layer) -> np.ndarray:
    return np.array([a.current_position().copy() for a in layer.allies], np.int32).reshape(-1, 2)


def pz_state(base) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(obstacles, pursuer_xy, evader_xy over all original slots, alive) of PettingZoo's env.

    Caught evaders keep their last position (irrelevant: they are dead)."""
    alive = ~np.asarray(base.evaders_gone, bool)
    evader_xy = np.zeros((base.n_evaders, 2), np.int32)
    evader_xy[alive] = pz_positions(base.evader_layer)
    obstacles = (base.map_matrix == -1).astype(np.int8)
    return obstacles, pz_positions(base.pursuer_layer), evader_xy, alive


def pz_place(base, pursuer_xy, evader_xy) -> None:
    """Moves PettingZoo's agents to given cells (all evaders alive), as its reset leaves them."""
    for agent, xy in zip(base.pursuer_layer.allies, pursuer_xy, strict=True):
        agent.set_position(*xy)
    for agent, xy in zip(base.evader_layer.allies, evader_xy, strict=True):
        agent.set_position(*xy)
    base.model_state[1] = base.pursuer_layer.get_state_matrix()
    base.model_state[2] = base.evader_layer.get_state_matrix()


# -- our side ----------------------------------------------------------------------------------


def ours_make(options: dict) -> PursuitEnv:
    kwargs = {k: options[k] for k in SHARED_KEYS if k in options}
    if "obstacle_map" in options:
        kwargs["obstacle_map"] = options["obstacle_map"]
    return PursuitEnv(num_envs=1, seed=0, preset="pettingzoo", external_evaders=True, **kwargs)


def resolve(options: dict) -> dict:
    options = dict(options)
    if isinstance(options.get("obstacle_map"), str):  # "border"
        options["obstacle_map"] = border_map(options["x_size"], options["y_size"])
    return options


# -- policies ----------------------------------------------------------------------------------


def chase_actions(rng, pursuer_xy, evader_xy, obstacles, surround: bool, eps: float = 0.25):
    """Mostly greedy chasing (so that captures happen), partly random.

    Surround rule: head for the nearest free neighbour cell of an evader and wait there; stack
    rule: head for the nearest evader's cell and wait on it."""
    actions = rng.integers(0, 5, len(pursuer_xy))
    if len(evader_xy) == 0:
        return actions
    xs, ys = obstacles.shape
    if surround:
        cells = (evader_xy[:, None, :] + DELTAS[None, :4]).reshape(-1, 2)
        inside = (cells >= 0).all(axis=1) & (cells[:, 0] < xs) & (cells[:, 1] < ys)
        cells = cells[inside]
        cells = np.unique(cells[obstacles[cells[:, 0], cells[:, 1]] == 0], axis=0)
    else:
        cells = evader_xy
    for i, p in enumerate(pursuer_xy):
        if rng.random() < eps:
            continue
        others = np.delete(pursuer_xy, i, axis=0)
        taken = (cells[:, None, :] == others[None]).all(axis=-1).any(axis=1)
        free = cells[~taken] if surround and (~taken).any() else cells
        d = np.abs(free - p).sum(axis=1)
        target = free[rng.choice(np.flatnonzero(d == d.min()))]
        after = np.abs(p + DELTAS - target).sum(axis=1)
        actions[i] = rng.choice(np.flatnonzero(after == after.min()))
    return actions


def evader_actions(before_ids, before_xy, base) -> np.ndarray:
    """Our evader actions (per original slot) from PettingZoo's evader moves of one step."""
    actions = np.full(base.n_evaders, 4, np.int32)
    after_ids = np.flatnonzero(~np.asarray(base.evaders_gone, bool))
    after_xy = pz_positions(base.evader_layer)
    start = dict(zip(before_ids.tolist(), before_xy.tolist(), strict=True))
    for j, xy in zip(after_ids.tolist(), after_xy.tolist(), strict=True):
        move = (xy[0] - start[j][0], xy[1] - start[j][1])
        assert move in MOVE_TO_ACTION, f"evader {j} jumped by {move}"
        actions[j] = MOVE_TO_ACTION[move]
    return actions


# -- the comparison --------------------------------------------------------------------------


def assert_obs_equal(ours_obs, pz_obs, agents, where: str) -> None:
    for i, agent in enumerate(agents):
        np.testing.assert_array_equal(ours_obs[i], pz_obs[agent], err_msg=f"{where}: obs {agent}")


def run_episode(options: dict, seed: int, stats: dict) -> None:
    options = resolve(options)
    par, base = pz_make(options)
    env = ours_make(options)
    rng = np.random.default_rng(1000 + seed)
    pz_obs, _ = par.reset(seed=seed)
    agents = list(par.possible_agents)
    obstacles, pxy, exy, alive = pz_state(base)
    if "obstacle_map" in options:
        np.testing.assert_array_equal(obstacles, options["obstacle_map"])
    obs0 = env.set_state(0, PursuitState(obstacles, pxy, exy, alive, 0))
    assert_obs_equal(obs0, pz_obs, agents, "reset")
    np.testing.assert_array_equal(env.state(0), par.state())
    max_cycles = options.get("max_cycles", 500)
    for t in range(1, max_cycles + 1):
        where = f"seed {seed} step {t}"
        before_ids = np.flatnonzero(~np.asarray(base.evaders_gone, bool))
        before_xy = pz_positions(base.evader_layer)
        actions = chase_actions(
            rng,
            pz_positions(base.pursuer_layer),
            before_xy,
            obstacles,
            options.get("surround", True),
        )
        pz_obs, pz_rew, pz_term, pz_trunc, _ = par.step(
            {a: int(actions[i]) for i, a in enumerate(agents)}
        )
        ev = evader_actions(before_ids, before_xy, base)
        obs, rew, term, trunc, info = env.step(actions[None], ev[None])
        done = bool(term[0] or trunc[0])
        stats["steps"] += 1
        stats["captures"] += int(info["captures"][0])
        assert int(info["captures"][0]) == len(before_ids) - int((~base.evaders_gone).sum()), where
        shown = info["final_obs"][0] if done else obs[0]
        assert_obs_equal(shown, pz_obs, agents, where)
        np.testing.assert_allclose(
            rew[0], [pz_rew[a] for a in agents], rtol=0, atol=1e-5, err_msg=f"{where}: rewards"
        )
        pz_flags = {(bool(pz_term[a]), bool(pz_trunc[a])) for a in agents}
        assert len(pz_flags) == 1, where
        if t == max_cycles and base.is_terminal:
            stats["last_cycle_capture"] += 1  # see test_last_capture_on_last_cycle
        assert pz_flags == {(bool(term[0]), bool(trunc[0]))}, where
        if done:
            stats["terminated"] += int(term[0])
            assert not par.agents, where
            return
        s = env.get_state(0)
        _, pxy, exy, alive = pz_state(base)
        np.testing.assert_array_equal(s.pursuer_xy, pxy, err_msg=where)
        np.testing.assert_array_equal(s.evader_alive, alive, err_msg=where)
        np.testing.assert_array_equal(s.evader_xy[alive], exy[alive], err_msg=where)
        assert s.step == base.frames == t
        np.testing.assert_array_equal(env.state(0), par.state(), err_msg=where)
    raise AssertionError("episode did not end at max_cycles")


@pytest.mark.parametrize("case", sorted(CASES))
def test_matches_pettingzoo_step_for_step(case):
    stats = dict(steps=0, captures=0, terminated=0, last_cycle_capture=0)
    for seed in SEEDS:
        run_episode(CASES[case], seed, stats)
    # The chasing policy must actually exercise captures (the catch reward and capture timing).
    assert stats["captures"] > 0, stats


# -- directed scenarios ------------------------------------------------------------------------


def directed_step(
    options: dict, pursuer_xy, evader_xy, pursuer_actions, evader_action: int, **ours_extra
):
    """One step of both envs from a hand-placed state, PettingZoo's evaders all taking
    ``evader_action`` (its ``evader_controller`` option).  Returns both results."""
    options = resolve(options)
    kwargs = {k: options[k] for k in SHARED_KEYS if k in options}
    par = pursuit_v5.parallel_env(
        render_mode=None, evader_controller=SingleActionPolicy(evader_action), **kwargs
    )
    base = par.unwrapped.env
    if "obstacle_map" in options:
        base.map_matrix = -np.asarray(options["obstacle_map"], dtype=np.int32)
    par.reset(seed=0)
    pz_place(base, pursuer_xy, evader_xy)
    pz_obs = {a: par.unwrapped.observe(a) for a in par.possible_agents}
    env = PursuitEnv(
        num_envs=1,
        seed=0,
        preset="pettingzoo",
        external_evaders=True,
        **{**kwargs, **ours_extra},
        **({"obstacle_map": options["obstacle_map"]} if "obstacle_map" in options else {}),
    )
    obstacles = (base.map_matrix == -1).astype(np.int8)
    n_e = len(evader_xy)
    obs0 = env.set_state(
        0,
        PursuitState(
            obstacles,
            np.asarray(pursuer_xy, np.int32),
            np.asarray(evader_xy, np.int32),
            np.ones(n_e, bool),
        ),
    )
    assert_obs_equal(obs0, pz_obs, par.possible_agents, "placed")
    actions = np.asarray(pursuer_actions)
    pz = par.step({a: int(actions[i]) for i, a in enumerate(par.possible_agents)})
    ours = env.step(actions[None], np.full((1, n_e), evader_action, np.int32))
    return par, base, pz, env, ours


def test_capture_is_checked_before_evaders_move():
    """An interior evader boxed in by 4 pursuers that steps away is still caught (MNT timing)."""
    opts = dict(x_size=8, y_size=8, n_pursuers=4, n_evaders=2, obs_range=5, max_cycles=10)
    pursuers = [(0, 3), (2, 3), (1, 4), (1, 2)]
    evaders = [(1, 3), (6, 6)]
    par, base, pz, env, ours = directed_step(opts, pursuers, evaders, [4, 4, 4, 4], 0)
    assert list(base.evaders_gone) == [True, False]
    assert ours[4]["captures"][0] == 1
    assert list(env.get_state(0).evader_alive) == [False, True]
    pz_rew = [pz[1][a] for a in par.possible_agents]
    np.testing.assert_allclose(ours[1][0], pz_rew, atol=1e-5)
    assert_obs_equal(ours[0][0], pz[0], par.possible_agents, "after capture")
    # The same step under the paper's timing (capture after the evader moved) lets it escape,
    # so this scenario does discriminate the two orders.
    *_, ours_ref = directed_step(opts, pursuers, evaders, [4, 4, 4, 4], 0, step_order="ref")
    assert ours_ref[4]["captures"][0] == 0


@pytest.mark.parametrize("quirk", [True, False])
def test_surround_border_quirk(quirk):
    """Evader at (0, 1) with an obstacle at (0, 2): truly surrounded by pursuers on (1, 1) and
    (0, 0), but PettingZoo's obstacle discount skips cells with x == 0, so it is not caught."""
    m = np.zeros((6, 6), np.int8)
    m[0, 2] = 1
    opts = dict(
        x_size=6, y_size=6, n_pursuers=2, n_evaders=1, obs_range=3, obstacle_map=m, max_cycles=10
    )
    _, base, _, _, ours = directed_step(
        opts, [(1, 1), (0, 0)], [(0, 1)], [4, 4], 4, surround_border_quirk=quirk
    )
    assert not base.evaders_gone[0]
    assert ours[4]["captures"][0] == (0 if quirk else 1)


def test_last_capture_on_last_cycle():
    """Last evader caught in cycle max_cycles: PettingZoo reports truncation only, and so does
    the pettingzoo preset (truncation_overrides_termination)."""
    opts = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=1, obs_range=3, max_cycles=1)
    par, _, pz, _, ours = directed_step(opts, [(1, 0), (0, 1)], [(0, 0)], [4, 4], 4)
    _, rew, term, trunc, info = ours
    assert info["captures"][0] == 1
    np.testing.assert_allclose(rew[0], [pz[1][a] for a in par.possible_agents], atol=1e-5)
    assert all(pz[3].values()) and bool(trunc[0])  # both truncate
    assert [bool(v) for v in pz[2].values()] == [bool(term[0])] * 2 == [False, False]


# -- spawn rule --------------------------------------------------------------------------------


def near_pairs(xy: np.ndarray) -> int:
    """Pairs of agents on the same or 4-adjacent cells."""
    d = np.abs(xy[:, None, :] - xy[None, :, :]).sum(axis=-1)
    return int((np.triu(d <= 1, k=1)).sum())


def spawn_stats(pursuer_xy, evader_xy) -> tuple[float, int]:
    d = np.abs(evader_xy[:, None, :] - evader_xy[None, :, :]).sum(axis=-1)
    np.fill_diagonal(d, 10**6)
    coincide = int((pursuer_xy[:, None, :] == evader_xy[None, :, :]).all(axis=-1).sum())
    return float(d.min(axis=1).mean()), coincide


def test_spawn_rule_non_adjacent_like_pettingzoo():
    """No two agents of a group on the same or 4-adjacent cells; the groups may overlap; the
    evaders' mean nearest-neighbour distance and the pursuer-evader coincidences match
    PettingZoo's spawns statistically (the default 16x16 map, 8 pursuers, 30 evaders)."""
    env = PursuitEnv(num_envs=64, seed=3, preset="pettingzoo")
    ours_nn, ours_co = [], []
    for seed in range(8):
        env.reset(seed=seed)
        for e in range(env.num_envs):
            s = env.get_state(e)
            assert s.evader_alive.all() and s.step == 0
            assert not s.obstacles[s.pursuer_xy[:, 0], s.pursuer_xy[:, 1]].any()
            assert not s.obstacles[s.evader_xy[:, 0], s.evader_xy[:, 1]].any()
            assert near_pairs(s.pursuer_xy) == 0
            assert near_pairs(s.evader_xy) == 0
            nn, co = spawn_stats(s.pursuer_xy, s.evader_xy)
            ours_nn.append(nn)
            ours_co.append(co)
    par, base = pz_make({})
    pz_nn, pz_co = [], []
    for seed in range(300):
        par.reset(seed=seed)
        _, pxy, exy, _ = pz_state(base)
        nn, co = spawn_stats(pxy, exy)
        pz_nn.append(nn)
        pz_co.append(co)
    assert sum(ours_co) > 0  # the two groups are placed independently of each other
    for a, b in ((ours_nn, pz_nn), (ours_co, pz_co)):
        se = np.hypot(np.std(a) / np.sqrt(len(a)), np.std(b) / np.sqrt(len(b)))
        assert abs(np.mean(a) - np.mean(b)) < 5 * se, (np.mean(a), np.mean(b), se)


def test_spawn_window():
    """constraint_window = 0.5: every agent inside one window of at most 8 cells per axis, still
    non-adjacent within each group.  3 per group always fit: the tightest window leaves one free
    column of 8 cells next to the central block, which takes at least 3 non-adjacent agents
    (with more, PettingZoo's rejection sampling would loop forever; ours relaxes the rule)."""
    env = PursuitEnv(
        num_envs=128, seed=5, preset="pettingzoo", n_pursuers=3, n_evaders=3, constraint_window=0.5
    )
    env.reset(seed=11)
    for e in range(env.num_envs):
        s = env.get_state(e)
        xy = np.concatenate([s.pursuer_xy, s.evader_xy])
        assert (xy.max(axis=0) - xy.min(axis=0) <= 7).all()
        assert near_pairs(s.pursuer_xy) == 0 and near_pairs(s.evader_xy) == 0
