"""The vectorised env contract (DESIGN section 4), once for every registered task.

Every test runs over ``madrl_fast.registry.TASKS`` and each entry of a task's ``test_configs``
(ids ``task-preset``); a task whose ``requires`` packages are missing is skipped with the reason.
What a task does (captures, sensors, falls, rewards, its presets' values) is tested in its own
``tests/test_<task>_env.py``; what every task owes its caller is tested here:

* spaces, shapes and dtypes of everything ``reset`` and ``step`` return, ``info``'s layout;
* the outputs are views of buffers the env reuses (zero-copy);
* seeding: same seed equal, other seed different, independent of ``num_threads`` and of how
  many envs share the handle; ``reset(seed)`` replays; ``reset()`` continues the stream;
* same-step autoreset at ``max_cycles`` with ``final_obs``/``_final_obs``, the step counter;
* ``info["episode"]``: lengths, returns, the local/global reward mix;
* ``get_state``/``set_state`` round trip (statistics and clock restart), render frames;
* errors that name the argument (config, actions, seeds, indices), use after ``close()``;
* the registry entry itself: ids, presets, config class, heuristic, PettingZoo kwargs, kernel.
"""

from __future__ import annotations

import dataclasses
import gc
import importlib
import inspect
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.envs.base import ClosedEnvError, VecEnv
from madrl_fast.heuristics import make_policy
from tests.env_helpers import (
    config_params,
    noop_actions,
    random_actions,
    rollout,
    states_equal,
    task_params,
    traces_equal,
)

CASES = config_params()
TASKS = task_params()
NATIVE_TASKS = task_params(lambda spec: spec.native_kernel is not None)
EPISODE_KEYS = {"return", "local_return", "global_return", "length"}


def build(task: str, config: dict, **overrides) -> VecEnv:
    return mf.make(task, **{**config, **overrides})


def discrete(env: VecEnv) -> bool:
    return isinstance(env.single_action_space, gym.spaces.Discrete)


def local_ratio(env: VecEnv) -> float:
    """The config's local/team reward mix (1, all local, for a task without one)."""
    return float(getattr(env.config, "local_ratio", 1.0))


# ------------------------------------------------------------------- spaces and shapes ---


@pytest.mark.parametrize("task, config", CASES)
def test_spaces_shapes_and_dtypes(task: str, config: dict) -> None:
    with build(task, config, num_envs=3) as env:
        n, a = env.num_envs, env.num_agents
        assert n == 3 and a >= 1
        obs_space, act_space = env.single_observation_space, env.single_action_space
        assert isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32
        assert obs_space.shape == tuple(env.obs_shape)
        if discrete(env):
            assert act_space.n >= 2
        else:
            assert isinstance(act_space, gym.spaces.Box) and act_space.dtype == np.float32
            assert len(act_space.shape) == 1
            assert np.isfinite(act_space.low).all() and np.isfinite(act_space.high).all()
            assert (act_space.low < act_space.high).all()
        assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        assert env.metadata["autoreset_mode"].value == "SameStep"
        assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] > 0

        obs_shape = (n, a, *obs_space.shape)
        obs, info = env.reset(seed=1)
        assert info == {}
        assert obs.shape == obs_shape and obs.dtype == np.float32 and obs.flags.c_contiguous
        rng = np.random.default_rng(0)
        for _ in range(3):
            obs, rew, term, trunc, info = env.step(random_actions(env, rng))
            assert obs.shape == obs_shape and obs.dtype == np.float32
            assert np.isfinite(obs).all()
            assert all(obs_space.contains(row) for row in obs.reshape(-1, *obs_space.shape))
            assert rew.shape == (n, a) and rew.dtype == np.float32 and np.isfinite(rew).all()
            assert term.shape == trunc.shape == (n,) and term.dtype == trunc.dtype == bool
            assert info["final_obs"].shape == obs_shape and info["final_obs"].dtype == np.float32
            for mask in ("_final_obs", "_episode"):
                assert info[mask].shape == (n,) and info[mask].dtype == bool
            ep = info["episode"]
            assert EPISODE_KEYS <= set(ep)
            assert ep["return"].shape == ep["local_return"].shape == (n, a)
            assert ep["return"].dtype == ep["local_return"].dtype == np.float32
            assert ep["global_return"].shape == (n,) and ep["global_return"].dtype == np.float32
            assert ep["length"].shape == (n,) and ep["length"].dtype.kind == "i"
            for key in set(ep) - EPISODE_KEYS:  # the task's own counters: one per env
                assert ep[key].shape == (n,), key
            for key in set(info) - {"final_obs", "_final_obs", "episode", "_episode"}:
                assert info[key].shape == (n,), key  # per-step counters, one per env


@pytest.mark.parametrize("task, config", CASES)
def test_outputs_are_views_of_reused_buffers(task: str, config: dict) -> None:
    with build(task, config, num_envs=2) as env:
        rng = np.random.default_rng(0)
        obs0, _ = env.reset(seed=0)
        obs1, rew1, term1, trunc1, info1 = env.step(random_actions(env, rng))
        obs2, rew2, term2, trunc2, info2 = env.step(random_actions(env, rng))
        assert obs1 is obs0 and obs2 is obs0  # the same buffer, written in place
        assert rew2 is rew1
        for x, y in ((term1, term2), (trunc1, trunc2)):
            assert np.shares_memory(x, y)
        for key in ("final_obs", "_final_obs", "_episode"):
            assert np.shares_memory(info1[key], info2[key]), key
        for key in info1["episode"]:
            assert np.shares_memory(info1["episode"][key], info2["episode"][key]), key


# ------------------------------------------------------------------------------ seeding ---


@pytest.mark.parametrize("task, config", CASES)
def test_seeding_threads_and_batch_independence(task: str, config: dict) -> None:
    steps = config["max_cycles"] + 3  # across an autoreset

    def make(**kw):
        return build(task, config, **kw)

    with make(num_envs=3) as a, make(num_envs=3) as b, make(num_envs=3, num_threads=2) as c:
        ta, tb, tc = rollout(a, steps, seed=5), rollout(b, steps, seed=5), rollout(c, steps, 5)
        assert traces_equal(ta, tb) and traces_equal(ta, tc)
        assert not traces_equal(ta, rollout(b, steps, seed=6))
        assert not np.array_equal(ta[0][0], ta[0][1])  # envs of one handle differ
        # A re-seeded reset replays the episode whatever came before.
        assert traces_equal(ta, rollout(a, steps, seed=5))
    # Env e's stream depends only on (seed, e), not on how many envs share the handle.
    with make(num_envs=2) as two, make(num_envs=4, num_threads=3) as four:
        two.reset(seed=9)
        four.reset(seed=9)
        rng = np.random.default_rng(0)
        for _ in range(steps):
            acts = random_actions(four, rng)
            out2, out4 = two.step(acts[:2]), four.step(acts)
            for x2, x4 in zip(out2[:4], out4[:4], strict=True):  # obs, rew, term, trunc
                assert np.array_equal(x2[1], x4[1])
        if hasattr(two, "get_state"):
            assert states_equal(two.get_state(1), four.get_state(1))


@pytest.mark.parametrize("task, config", CASES)
def test_construction_seed_and_reset_without_seed_continue_the_stream(
    task: str, config: dict
) -> None:
    with (
        build(task, config, num_envs=2, seed=4) as a,
        build(task, config, num_envs=2, seed=4) as b,
        build(task, config, num_envs=2, seed=3) as c,
    ):
        if hasattr(a, "get_state"):  # a new env is ready: its first episode is drawn
            assert states_equal(a.get_state(1), b.get_state(1))
            assert not states_equal(a.get_state(1), c.get_state(1))
        first = a.reset()[0].copy()
        np.testing.assert_array_equal(b.reset()[0], first)
        assert not np.array_equal(c.reset()[0], first)
        again = a.reset()[0].copy()
        assert not np.array_equal(again, first)  # reset() draws the next episode
        np.testing.assert_array_equal(b.reset()[0], again)  # ... deterministically
        seeded = a.reset(seed=3)[0].copy()
        assert not np.array_equal(seeded, again)
        a.reset()
        np.testing.assert_array_equal(a.reset(seed=3)[0], seeded)
        np.testing.assert_array_equal(a.reset(seed=3, options={})[0], seeded)


# --------------------------------------------------------------- autoreset and statistics ---


@pytest.mark.parametrize("task, config", CASES)
def test_same_step_autoreset_at_max_cycles(task: str, config: dict) -> None:
    cycles = config["max_cycles"]
    with (
        build(task, config, num_envs=3) as env,
        build(task, config, num_envs=3, max_cycles=cycles + 50) as longer,
    ):
        env.reset(seed=2)
        longer.reset(seed=2)
        stateful = hasattr(env, "get_state")
        rng = np.random.default_rng(1)
        length = np.zeros(3, int)  # steps into each env's current episode
        truncated = 0
        for t in range(2 * cycles + 1):
            acts = random_actions(env, rng)
            obs, rew, term, trunc, info = env.step(acts)
            length += 1
            # Episodes end at max_cycles at the latest, truncated only there, never both.
            done = term | trunc
            assert (length[trunc] == cycles).all() and done[length == cycles].all()
            assert not (term & trunc).any()
            np.testing.assert_array_equal(info["_final_obs"], done)
            np.testing.assert_array_equal(info["_episode"], done)
            np.testing.assert_array_equal(info["episode"]["length"][done], length[done])
            if t < cycles:
                # Until the cut both handles run the same episodes (an env that terminated
                # autoresets identically in both); the cut env's final obs is where the longer
                # one goes on, while its obs already belongs to the next episode.
                obs_l, rew_l, term_l, trunc_l, _ = longer.step(acts)
                np.testing.assert_array_equal(rew, rew_l)
                np.testing.assert_array_equal(term[~trunc], term_l[~trunc])
                assert not trunc_l.any()
                np.testing.assert_array_equal(obs[~trunc], obs_l[~trunc])
                np.testing.assert_array_equal(info["final_obs"][trunc], obs_l[trunc])
                for e in np.flatnonzero(trunc):
                    assert not np.array_equal(obs[e], obs_l[e])
            truncated += int(trunc.sum())
            length[done] = 0
            if stateful and hasattr(env.get_state(0), "step"):
                assert [env.get_state(e).step for e in range(3)] == length.tolist()
        assert truncated >= 3  # the test saw envs cut (every one that did not terminate)


@pytest.mark.parametrize("task, config", CASES)
def test_episode_statistics_and_reward_mixing(task: str, config: dict) -> None:
    mixes = [{}]
    fields = {f.name for f in dataclasses.fields(registry.load(registry.task(task).config))}
    if "local_ratio" in fields:
        mixes.append({"local_ratio": 0.25})  # neither all local nor all team
    cycles = config["max_cycles"]
    for mix in mixes:
        with build(task, config, num_envs=3, **mix) as env:
            ratio = local_ratio(env)
            env.reset(seed=7)
            rng = np.random.default_rng(3)
            running = np.zeros((3, env.num_agents))
            ended = np.zeros(3, bool)
            for _ in range(2 * cycles):
                _, rew, _, _, info = env.step(random_actions(env, rng))
                if ratio == 0:  # every agent gets the team reward
                    assert (rew == rew[:, :1]).all()
                running += rew
                done = info["_episode"]
                ep = info["episode"]
                for e in np.flatnonzero(done):
                    np.testing.assert_allclose(ep["return"][e], running[e], rtol=1e-5, atol=1e-4)
                    local = ep["local_return"][e].astype(np.float64)
                    team = float(ep["global_return"][e])
                    mixed = ratio * local + (1 - ratio) * team
                    np.testing.assert_allclose(ep["return"][e], mixed, rtol=1e-5, atol=1e-4)
                    if ratio == 1:
                        np.testing.assert_array_equal(ep["return"][e], ep["local_return"][e])
                running[done] = 0.0
                ended |= done
            assert ended.all()


# ------------------------------------------------------------------------- state access ---


# Known deviations from the contract, each an expected failure until fixed (strict: a fix shows).
@pytest.mark.parametrize("task, config", CASES)
def test_set_state_round_trip_sets_the_clock(task: str, config: dict) -> None:
    with build(task, config, num_envs=2) as env:
        if not hasattr(env, "set_state"):
            pytest.skip(f"{task} has no set_state")
        buffer, _ = env.reset(seed=0)
        for _ in range(2):
            env.step(noop_actions(env))
        state = env.get_state(0)
        state.step = config["max_cycles"] - 2
        obs = env.set_state(1, state)
        assert states_equal(env.get_state(1), state)
        assert obs.shape == buffer.shape[1:]
        np.testing.assert_array_equal(obs, buffer[1])  # the env's new observation
        _, rew, term, trunc, _ = env.step(noop_actions(env))
        assert not (term | trunc).any()
        first = rew[1].astype(np.float64)  # (rew is overwritten by the next step)
        _, rew, term, trunc, info = env.step(noop_actions(env))
        assert trunc.tolist() == [False, True] and not term.any()
        # The return restarts at set_state.
        np.testing.assert_allclose(info["episode"]["return"][1], first + rew[1], rtol=1e-5)


@pytest.mark.parametrize("task, config", CASES)
def test_set_state_restarts_the_episode_length(task: str, config: dict) -> None:
    with build(task, config, num_envs=2) as env:
        if not hasattr(env, "set_state"):
            pytest.skip(f"{task} has no set_state")
        env.reset(seed=0)
        state = env.get_state(0)
        state.step = config["max_cycles"] - 2
        env.set_state(1, state)
        env.step(noop_actions(env))
        _, _, _, trunc, info = env.step(noop_actions(env))
        assert trunc[1] and info["episode"]["length"][1] == 2


@pytest.mark.parametrize("task, config", CASES)
def test_bad_indices_and_seeds_name_the_argument(task: str, config: dict) -> None:
    with build(task, config, num_envs=2) as env, build(task, config, num_envs=2) as twin:
        env.reset(seed=0)
        twin.reset(seed=0)
        indexed = [env.render]
        if hasattr(env, "get_state"):
            indexed.append(env.get_state)
            state = env.get_state(0)
            if hasattr(env, "set_state"):
                indexed.append(lambda i: env.set_state(i, state))
        for call in indexed:
            for index in (2, -1):
                with pytest.raises(IndexError, match="index"):
                    call(index)
            for index in (0.0, True, "0"):
                with pytest.raises(TypeError, match="index"):
                    call(index)
        for seed in (-1, 2**64, 1.5, True, "0"):
            with pytest.raises(ValueError, match="seed"):
                env.reset(seed=seed)
        with pytest.raises(ValueError, match="options"):
            env.reset(options={"anything": 1})
        # The rejected calls changed nothing.
        acts = random_actions(env, np.random.default_rng(0))
        for x, y in zip(env.step(acts)[:4], twin.step(acts)[:4], strict=True):
            np.testing.assert_array_equal(x, y)


# ------------------------------------------------------------------------------ render ---


@pytest.mark.parametrize("task", TASKS)  # drawing does not depend on the sizes: one config
def test_render_frames(task: str) -> None:
    with build(task, registry.task(task).test_configs[0], num_envs=2) as env:
        env.reset(seed=0)
        env.step(random_actions(env, np.random.default_rng(0)))
        assert inspect.signature(env.render).parameters["index"].default == 0
        frames = [env.render(), env.render(1)]
        for frame in frames:
            assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
            assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape == frames[0].shape
            assert (frame != frame[0, 0]).any()  # a picture, not a fill
        assert not np.array_equal(frames[0], frames[1])  # each env its own picture


# ----------------------------------------------------------------------------- bad input ---


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
@pytest.mark.parametrize("task, config", CASES)
def test_bad_actions_are_rejected_and_leave_no_trace(task: str, config: dict) -> None:
    with build(task, config, num_envs=2) as env, build(task, config, num_envs=2) as twin:
        env.reset(seed=0)
        twin.reset(seed=0)
        good = random_actions(env, np.random.default_rng(0))
        shape = re.escape(f"actions must have shape {good.shape}")
        bad: list[tuple[object, type, str]] = [
            (good[:1], ValueError, shape),
            (good[:, :-1], ValueError, shape),
            (good[..., None], ValueError, shape),
            (good.ravel(), ValueError, shape),
        ]
        if discrete(env):
            n = env.single_action_space.n
            bad += [
                (good.astype(np.float64), TypeError, "integer"),
                (np.full_like(good, n), ValueError, rf"\[0, {n - 1}\]"),
                (np.full_like(good, -1), ValueError, rf"\[0, {n - 1}\]"),
            ]
            accepted = [good.astype(np.int32), good.astype(np.uint8)]
        else:
            bad += [
                (good.astype(np.complex64), TypeError, "real"),
                (np.full(good.shape, "a"), TypeError, "real"),
            ]
            for value in (np.nan, np.inf, -np.inf, 1e300):  # 1e300 overflows float32
                acts = good.astype(np.float64)
                acts[1, -1, 0] = value
                bad.append((acts, ValueError, "finite"))
            accepted = [good.astype(np.float64), np.zeros(good.shape, np.int64)]
        for acts, error, match in bad:
            with pytest.raises(error, match=match):
                env.step(acts)
        # Still usable, and as if the rejected calls never happened; other dtypes and
        # non-contiguous arrays holding the same values are accepted.
        for acts in (good, np.asfortranarray(good), *accepted):
            for x, y in zip(env.step(acts)[:4], twin.step(acts.copy())[:4], strict=True):
                np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("task", TASKS)
def test_bad_constructor_arguments_name_the_argument(task: str) -> None:
    config = registry.task(task).test_configs[0]
    cases = [
        (dict(num_envs=0), ValueError, "num_envs"),
        (dict(num_envs=2.5), TypeError, "num_envs"),
        (dict(num_threads=0), ValueError, "num_threads"),
        (dict(num_threads=True), TypeError, "num_threads"),
        (dict(seed=-1), ValueError, "seed"),
        (dict(seed=2**64), ValueError, "seed"),
        (dict(colour="red"), TypeError, f"unknown {task} option"),
        (dict(preset="no_such_preset"), ValueError, "preset"),
        (dict(max_cycles=0), ValueError, "max_cycles"),
    ]
    for kwargs, error, match in cases:
        with pytest.raises(error, match=match):
            build(task, config, **kwargs)
    # Every config field refuses a value of the wrong kind, naming itself.
    integer, finite, boolean = "must be an integer", "must be finite", "must be a bool"
    wrong = {
        "int": [(2.5, TypeError, integer), (2.0, TypeError, integer), (True, TypeError, integer)],
        "float": [
            (float("nan"), ValueError, finite),
            (float("inf"), ValueError, finite),
            ("1", TypeError, "must be a number"),
        ],
        "bool": [(1, TypeError, boolean), ("yes", TypeError, boolean)],
        "str": [(3, (TypeError, ValueError), "")],
    }
    for field in dataclasses.fields(registry.load(registry.task(task).config)):
        for value, error, message in wrong[field.type]:
            with pytest.raises(error, match=f"{field.name}.*{message}"):
                build(task, config, **{field.name: value})


@pytest.mark.parametrize("task", TASKS)
def test_close_is_idempotent_and_final(task: str) -> None:
    env = build(task, registry.task(task).test_configs[0], num_envs=2)
    env.reset(seed=0)
    acts = random_actions(env, np.random.default_rng(0))
    calls = [lambda: env.step(acts), env.reset, lambda: env.reset(seed=0), env.render]
    if hasattr(env, "get_state"):
        state = env.get_state(0)
        calls.append(env.get_state)
        if hasattr(env, "set_state"):
            calls.append(lambda: env.set_state(0, state))
    if hasattr(env, "state"):
        calls.append(env.state)
    assert not env.closed
    env.close()
    env.close()
    assert env.closed
    for call in calls:
        with pytest.raises(ClosedEnvError, match="closed"):
            call()
    assert issubclass(ClosedEnvError, RuntimeError)
    # Collecting an env that was never closed frees it quietly.
    build(task, registry.task(task).test_configs[0]).reset(seed=0)
    gc.collect()


@pytest.mark.parametrize("task", TASKS)
def test_context_manager_closes_even_on_error(task: str) -> None:
    config = registry.task(task).test_configs[0]
    with build(task, config) as env:
        assert isinstance(env, registry.env_class(task))
        env.reset(seed=0)
    assert env.closed
    with pytest.raises(KeyError), build(task, config) as failing:
        raise KeyError("inside the with block")
    assert failing.closed


# ----------------------------------------------------------------------------- registry ---


@pytest.mark.parametrize("task", TASKS)
def test_registry_entry_is_consistent(task: str) -> None:
    spec = registry.task(task)
    cls = registry.env_class(task)
    assert issubclass(cls, VecEnv) and cls.env_id == task
    module = importlib.import_module(cls.__module__)
    assert spec.presets and tuple(module.PRESETS) == spec.presets
    assert inspect.signature(cls).parameters["preset"].default == spec.presets[0]
    config_cls = registry.load(spec.config)
    assert dataclasses.is_dataclass(config_cls)
    assert all(type(preset) is config_cls for preset in module.PRESETS.values())
    assert spec.adapter_preset is None or spec.adapter_preset in spec.presets
    assert spec.test_configs and all(c.get("preset") in spec.presets for c in spec.test_configs)
    assert all("max_cycles" in c for c in spec.test_configs)  # the contract cuts episodes
    for name in spec.requires:
        importlib.import_module(name)
    with mf.make(task) as env:  # the first preset is the default
        assert env.preset == spec.presets[0] and env.config == module.PRESETS[spec.presets[0]]
    for preset in spec.presets:
        with mf.make(task, preset=preset) as env:
            assert type(env.config) is config_cls and env.config == module.PRESETS[preset]
            assert env.env_id == task and env.preset == preset
    if spec.pettingzoo is not None:
        kwargs = registry.load(spec.pettingzoo.kwargs)
        preset = spec.adapter_preset or spec.presets[0]
        theirs = kwargs(module.PRESETS[preset])
        assert isinstance(theirs, dict) and all(isinstance(k, str) for k in theirs)
        assert spec.pettingzoo.external == bool(spec.pettingzoo.release)


@pytest.mark.parametrize("task", NATIVE_TASKS)
def test_native_kernel_and_config_struct(task: str) -> None:
    from madrl_fast._native import ffi, lib
    from madrl_fast.envs.native_env import NativeVecEnv

    spec = registry.task(task)
    cls = registry.env_class(task)
    assert issubclass(cls, NativeVecEnv) and cls.kernel == spec.native_kernel
    for verb in ("create", "dims", "reset", "step", "get_state", "destroy"):
        assert hasattr(lib, f"madrl_{spec.native_kernel}_{verb}"), verb
    # The Python config mirrors the C struct field for field, after the runtime fields.
    struct = f"Madrl{spec.native_kernel.capitalize()}Config"
    c_fields = [name for name, _ in ffi.typeof(struct).fields]
    assert c_fields[:4] == ["num_envs", "num_threads", "seed", "first_env"]  # runtime fields
    assert c_fields[4:] == [f.name for f in dataclasses.fields(registry.load(spec.config))]


@pytest.mark.parametrize("task, config", CASES)
def test_heuristic_returns_actions_in_the_action_space(task: str, config: dict) -> None:
    spec = registry.task(task)
    if spec.heuristic is None:
        pytest.skip(f"{task} has no heuristic")
    with build(task, config, num_envs=3) as env:
        policy = registry.load(spec.heuristic)(env, seed=0)
        assert type(make_policy(env, seed=0)) is type(policy)
        obs, _ = env.reset(seed=0)
        space = env.single_action_space
        for _ in range(3):
            acts = np.asarray(policy(obs))
            assert acts.shape == (env.num_envs, env.num_agents, *space.shape)
            rows = acts.reshape(-1, *space.shape)
            assert all(space.contains(row.astype(space.dtype)) for row in rows)
            if discrete(env):
                assert acts.dtype.kind in "iu"
            obs, *_ = env.step(acts)
