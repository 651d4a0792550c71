"""Hardening (the README's "Guarantees"): one env used from two threads, errors that leave every
env as it was, finite outputs from finite input, exact casts and byte order, state validation,
messages that name the argument.  Property tests over configs, actions and states are in
``test_env_properties.py``; run-directory crash safety in ``test_run_files.py``."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.envs.base import ClosedEnvError, EnvBusyError
from tests.env_helpers import random_actions, states_equal, task_params

ROOT = Path(__file__).resolve().parent.parent
# Small configs of every task, sized so that a step spends most of its time in the kernel.
THREAD_CONFIGS = {
    "pursuit": dict(num_envs=64, num_threads=2),
    "waterworld": dict(num_envs=16, num_threads=2),
    "multiwalker": dict(num_envs=4, num_threads=2),
    "multiant": dict(num_envs=8, num_threads=2),
}
NATIVE = [spec.id for spec in registry.TASKS.values() if spec.native_kernel]


@pytest.fixture(scope="module", autouse=True)
def mujoco_log_elsewhere(tmp_path_factory):
    """MuJoCo logs unstable simulations (huge actions) to ./MUJOCO_LOG.TXT: not the checkout."""
    cwd = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(cwd)


def make(task: str, **options):
    return mf.make(task, **{**THREAD_CONFIGS[task], **options})


def actions_for(env, seed: int = 0) -> np.ndarray:
    return random_actions(env, np.random.default_rng(seed))


# ----------------------------------------------------------------------------- threads ---


class HeldStep:
    """Makes ``env.step`` stop inside the env's guard (in its action check) until released, so
    that another thread's calls meet an env that is certainly in use."""

    def __init__(self, env) -> None:
        self.inside, self.release = threading.Event(), threading.Event()
        name = "_discrete_actions" if hasattr(env, "_evader_actions") else "_continuous_actions"
        check = getattr(env, name)

        def held(*args, **kwargs):
            self.inside.set()
            self.release.wait(10)
            return check(*args, **kwargs)

        setattr(env, name, held)
        self.env, self.name, self.result = env, name, None

    def start(self, actions) -> threading.Thread:
        def run() -> None:
            self.result = [x.copy() for x in self.env.step(actions)[:2]]

        thread = threading.Thread(target=run)
        thread.start()
        assert self.inside.wait(10)
        return thread

    def restore(self) -> None:
        delattr(self.env, self.name)


@pytest.mark.parametrize("task", task_params())
def test_a_second_thread_gets_a_clear_error_and_changes_nothing(task: str) -> None:
    with make(task) as env, make(task) as twin:
        env.reset(seed=1)
        twin.reset(seed=1)
        acts = actions_for(env)
        held = HeldStep(env)
        thread = held.start(acts)
        calls = [
            lambda: env.step(acts),
            lambda: env.reset(seed=5),
            lambda: env.get_state(0),
        ]
        if hasattr(env, "set_state"):
            state = twin.get_state(0)
            calls.append(lambda: env.set_state(0, state))
        for call in calls:
            with pytest.raises(EnvBusyError, match="in use by another thread"):
                call()
        assert isinstance(EnvBusyError("x"), RuntimeError)
        held.release.set()
        thread.join()
        held.restore()
        # The first thread's step ran alone: the same result as the twin's.
        obs, rew = twin.step(acts)[:2]
        np.testing.assert_array_equal(held.result[0], obs)
        np.testing.assert_array_equal(held.result[1], rew)
        for e in range(env.num_envs):
            assert states_equal(env.get_state(e), twin.get_state(e))


@pytest.mark.parametrize("task", task_params())
def test_close_waits_for_a_call_in_progress(task: str) -> None:
    env = make(task)
    env.reset(seed=0)
    held = HeldStep(env)
    thread = held.start(actions_for(env))
    closer = threading.Thread(target=env.close)
    closer.start()
    time.sleep(0.05)
    assert closer.is_alive() and not env.closed  # waits for the step
    held.release.set()
    thread.join()
    closer.join(10)
    assert env.closed and held.result is not None
    with pytest.raises(ClosedEnvError):
        env.step(actions_for(env))


def hammer(call, seconds: float = 20.0) -> tuple[int, list[BaseException]]:
    """Two threads repeat ``call`` until one of them has met a busy env (or time is up);
    returns how many calls ran and the exceptions raised."""
    done, ran, errors = threading.Event(), [0], []
    deadline = time.monotonic() + seconds

    def loop() -> None:
        while not done.is_set() and time.monotonic() < deadline:
            try:
                call()
                ran[0] += 1
            except BaseException as exc:  # noqa: BLE001 - every kind is recorded
                errors.append(exc)
                if isinstance(exc, EnvBusyError):
                    done.set()

    threads = [threading.Thread(target=loop) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return ran[0], errors


@pytest.mark.parametrize("task", task_params())
def test_two_threads_stepping_one_env_never_hang_or_crash(task: str) -> None:
    with make(task) as env:
        env.reset(seed=0)
        acts = actions_for(env)
        ran, errors = hammer(lambda: env.step(acts))
        assert errors and all(isinstance(e, EnvBusyError) for e in errors), errors[:3]
        assert ran > 0
        env.step(acts)  # free again


@pytest.mark.parametrize("task", NATIVE)
def test_the_kernel_refuses_a_second_thread_itself(task: str) -> None:
    # The C entry points, called from two threads without the Python guard: the handle's own
    # busy flag answers MADRL_ERR_BUSY (EnvBusyError) and the calls that run are unharmed.
    from madrl_fast import _native
    from madrl_fast._native import ffi

    with make(task) as env:
        env.reset(seed=0)
        extra = (ffi.NULL,) if task == "pursuit" else ()  # Pursuit's evader_actions

        def raw_step() -> None:
            _native.check(env._c_step(env._handle, env._actions_ptr, *extra, env._out))

        ran, errors = hammer(raw_step)
        assert errors and all(isinstance(e, EnvBusyError) for e in errors), errors[:3]
        assert "madrl_" in str(errors[0]) and "in use by another thread" in str(errors[0])
        assert ran > 0
        raw_step()


def test_separate_envs_step_concurrently_and_deterministically() -> None:
    def trace(env) -> list[np.ndarray]:
        env.reset(seed=3)
        rng = np.random.default_rng(4)
        return [env.step(rng.integers(0, 5, (16, 8)))[1].copy() for _ in range(30)]

    with mf.make("pursuit", num_envs=16) as alone:
        expected = trace(alone)
    envs = [mf.make("pursuit", num_envs=16) for _ in range(3)]
    results: list = [None] * 3
    threads = [
        threading.Thread(target=lambda i=i: results.__setitem__(i, trace(envs[i])))
        for i in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for env, result in zip(envs, results, strict=True):
        env.close()
        assert all(np.array_equal(a, b) for a, b in zip(result, expected, strict=True))


# --------------------------------------------------------- failures inside a step or reset ---


def test_batch_failure_paths_native_driver(tmp_path: Path) -> None:
    """tests/native/batch_faults.cpp: the busy flag held and released on cue, an argument error
    that moves nothing, a failure part-way that breaks the handle until a reset, saturation."""
    if shutil.which("g++") is None:
        pytest.skip("needs g++")
    if "asan" in os.environ.get("LD_PRELOAD", ""):
        pytest.skip("make sanitize runs this driver itself")
    exe = tmp_path / "batch_faults"
    sources = [ROOT / "tests/native/batch_faults.cpp", ROOT / "csrc/common.cpp"]
    build = ["g++", "-std=c++17", "-O1", "-pthread", f"-I{ROOT / 'csrc'}", *map(str, sources)]
    subprocess.run([*build, "-o", str(exe)], check=True, capture_output=True, timeout=300)
    done = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "batch faults: ok" in done.stdout


@pytest.mark.parametrize("task", task_params())
def test_a_bad_action_in_the_last_env_leaves_every_env_as_it_was(task: str) -> None:
    with make(task, num_threads=1) as env, make(task, num_threads=1) as twin:
        env.reset(seed=2)
        twin.reset(seed=2)
        bad = actions_for(env)
        if bad.ndim == 2:  # Discrete: out of range
            bad[-1, -1] = 7
        else:  # Box: not finite
            bad = bad.astype(np.float64)
            bad[-1, -1, -1] = np.nan
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)
        acts = actions_for(env, 1)
        np.testing.assert_array_equal(env.step(acts)[1], twin.step(acts)[1])
        for e in (0, env.num_envs - 1):
            assert states_equal(env.get_state(e), twin.get_state(e))


def test_pursuit_random_map_near_capacity_never_fails() -> None:
    # 110 agents on 256 cells: the multi-scale rectangles usually cover more than 146 cells.
    with mf.make("pursuit", num_envs=4, map_kind="random", n_evaders=102, max_cycles=3) as env:
        env.reset(seed=0)
        for _ in range(40):  # an autoreset (a new map) every third step
            env.step(np.full((4, 8), 4))
            for e in range(4):
                s = env.get_state(e)
                free = s.obstacles == 0
                assert free.sum() >= 110
                assert free[s.pursuer_xy[:, 0], s.pursuer_xy[:, 1]].all()
                alive = s.evader_xy[s.evader_alive]
                assert free[alive[:, 0], alive[:, 1]].all()


def test_pursuit_random_maps_that_fit_are_the_plain_multi_scale_maps() -> None:
    # Left-out rectangles only where the map would not fit: a small team sees full maps, with
    # as many obstacles as a crowded team's or more.
    with (
        mf.make("pursuit", num_envs=8, map_kind="random", n_evaders=2, seed=5) as few,
        mf.make("pursuit", num_envs=8, map_kind="random", n_evaders=150, seed=5) as many,
    ):
        few.reset(seed=1)
        many.reset(seed=1)
        for e in range(8):
            a, b = few.get_state(e).obstacles, many.get_state(e).obstacles
            assert (b <= a).all() and (b == 0).sum() >= 158


def test_pursuit_random_map_needs_a_cell_per_agent() -> None:
    with pytest.raises(ValueError, match="n_pursuers \\+ n_evaders .* x_size \\* y_size"):
        mf.make("pursuit", map_kind="random", x_size=5, y_size=5, n_pursuers=10, n_evaders=16)
    mf.make("pursuit", map_kind="random", x_size=5, y_size=5, n_pursuers=10, n_evaders=15).close()


# --------------------------------------------------------------- finite outputs, bounds ---


@pytest.mark.parametrize(
    "task, options, value",
    [
        ("waterworld", {}, 3e38),
        ("waterworld", dict(action_scale=1e38), 1.0),
        ("multiwalker", {}, 3e38),
        pytest.param("multiant", {}, 1e20, id="multiant-1e20"),
        pytest.param("multiant", {}, 3e38, id="multiant-3e38"),
    ],
)
def test_huge_finite_actions_give_finite_rewards_and_observations(
    task: str, options: dict, value: float
) -> None:
    if task == "multiant":
        pytest.importorskip("mujoco")
    with mf.make(task, num_envs=2, **options) as env:
        env.reset(seed=0)
        acts = np.full((2, env.num_agents, *env.single_action_space.shape), value, np.float32)
        acts[1] *= -1
        for _ in range(3):
            obs, rew, _, _, info = env.step(acts)
            assert np.isfinite(obs).all() and np.isfinite(rew).all()
            assert np.isfinite(info["final_obs"]).all()
            for key in ("return", "local_return", "global_return"):
                assert np.isfinite(info["episode"][key]).all()
        if task == "waterworld":  # huge penalties saturate at float32's largest
            assert rew.min() == -np.finfo(np.float32).max


@pytest.mark.parametrize(
    "task, options, name",
    [
        ("pursuit", dict(layer_norm=1e300), "layer_norm"),
        ("pursuit", dict(tag_reward=1e39), "tag_reward"),
        ("pursuit", dict(layer_norm=1e-46), "layer_norm"),
        ("pursuit", dict(layer_norm=1e-40), "layer_norm"),  # counts / layer_norm overflow
        ("waterworld", dict(action_scale=1e39), "action_scale"),
        ("waterworld", dict(evader_speed=1e7), "evader_speed"),
        ("waterworld", dict(n_pursuers=3), "n_coop"),
        ("waterworld", dict(radius=0.09, obstacle_radius=0.39), "obstacle_radius"),
        ("multiwalker", dict(position_noise=1e38), "position_noise"),
        ("multiwalker", dict(angle_noise=11.0), "angle_noise"),
        ("multiwalker", dict(forward_reward=-1e39), "forward_reward"),
    ],
)
def test_configs_that_would_overflow_float32_are_refused(task, options, name) -> None:
    with pytest.raises(ValueError, match=name):
        mf.make(task, **options)


def test_a_waterworld_obstacle_leaves_room_to_place_objects() -> None:
    # At the centre this obstacle leaves no room; in a corner, plenty.
    corner = dict(random_obstacle=False, obstacle_x=0.0, obstacle_y=0.0)
    with mf.make("waterworld", radius=0.09, obstacle_radius=0.39, **corner) as env:
        env.reset(seed=0)
        s = env.get_state(0)
        s.obstacle[:] = 0.5
        with pytest.raises(ValueError, match="state.obstacle leaves too little"):
            env.set_state(0, s)


# ------------------------------------------------------------- casts, byte order, clocks ---


def test_big_endian_actions_are_read_by_value() -> None:
    with mf.make("pursuit", num_envs=2) as env, mf.make("pursuit", num_envs=2) as twin:
        env.reset(seed=0)
        twin.reset(seed=0)
        acts = np.random.default_rng(0).integers(0, 5, (2, 8))
        for dtype in (">i4", ">i8", ">u2", "<i8"):
            np.testing.assert_array_equal(
                env.step(acts.astype(dtype))[1], twin.step(acts.astype(np.int32))[1]
            )
        for bad in (np.full((2, 8), 2**56, ">i8"), np.full((2, 8), -1, ">i4")):
            with pytest.raises(ValueError, match="actions must be in \\[0, 4\\]"):
                env.step(bad)
        for dtype in (">f4", ">f8"):  # continuous: the value, in any byte order
            with mf.make("waterworld", num_envs=2) as ww, mf.make("waterworld", num_envs=2) as t:
                ww.reset(seed=0)
                t.reset(seed=0)
                a = np.random.default_rng(1).uniform(-1, 1, (2, 8, 2))
                np.testing.assert_array_equal(ww.step(a.astype(dtype))[1], t.step(a)[1])


def test_int64_actions_take_the_native_check_with_the_same_results() -> None:
    # Native contiguous int64 goes through madrl_discrete_actions_from_i64; a strided int64 view
    # goes through numpy: the same steps, and the same refusals.
    with mf.make("pursuit", num_envs=2) as env, mf.make("pursuit", num_envs=2) as twin:
        env.reset(seed=0)
        twin.reset(seed=0)
        rng = np.random.default_rng(1)
        for _ in range(20):
            acts = rng.integers(0, 5, (2, 16))
            fast, strided = np.ascontiguousarray(acts[:, ::2]), acts[:, ::2]
            assert fast.dtype == np.int64 and not strided.flags.c_contiguous
            np.testing.assert_array_equal(env.step(fast)[0], twin.step(strided)[0])
        for value in (5, -1, 2**32 + 1, 2**63 - 1):
            bad = np.zeros((2, 8), np.int64)
            bad[1, 3] = value
            before = env._actions.copy()
            with pytest.raises(ValueError, match=f"got values in \\[{min(value, 0)}, "):
                env.step(bad)
            np.testing.assert_array_equal(env._actions, before)  # refused before any copy


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda s: s.pursuer_xy.astype(np.int64) + 2**32, "pursuer_xy"),
        (lambda s: s.obstacles.astype(np.int64) * 256, "obstacles"),
        (lambda s: s.evader_alive.astype(np.int64) * 7, "evader_alive"),
        (lambda s: s.evader_alive.astype(np.float64), "evader_alive"),
    ],
    ids=["position-2**32", "obstacle-256", "alive-7", "alive-float"],
)
def test_pursuit_set_state_refuses_values_a_cast_would_change(change, match) -> None:
    with mf.make("pursuit", num_envs=2) as env:
        env.reset(seed=0)
        good = env.get_state(1)
        bad = dataclasses.replace(good, **{match: change(good)})
        with pytest.raises((ValueError, TypeError), match=f"state.{match}"):
            env.set_state(1, bad)
        assert states_equal(env.get_state(1), good)


@pytest.mark.parametrize("task", task_params(lambda spec: spec.id != "multiwalker"))
def test_set_state_bounds_the_step_counter_and_checks_its_type(task: str) -> None:
    with mf.make(task, num_envs=2, max_cycles=10) as env:
        env.reset(seed=0)
        good = env.get_state(0)
        for step in (10, 2**31 - 1, -1):
            with pytest.raises(ValueError, match=r"state.step must be in \[0, 9\]"):
                env.set_state(0, dataclasses.replace(good, step=step))
        with pytest.raises(TypeError, match="state must be a .*State, got NoneType"):
            env.set_state(0, None)
        with pytest.raises(TypeError, match="state must be a"):
            env.set_state(0, dataclasses.asdict(good))
        assert states_equal(env.get_state(0), good)
        env.set_state(0, dataclasses.replace(good, step=9))
        *_, trunc, _ = env.step(actions_for(env))
        assert trunc[0] and env.get_state(0).step == 0


def test_pursuit_step_counter_cannot_wrap() -> None:
    with mf.make("pursuit", num_envs=1, max_cycles=2**31 - 1) as env:
        env.reset(seed=0)
        s = env.get_state(0)
        env.set_state(0, dataclasses.replace(s, step=2**31 - 2))
        *_, trunc, _ = env.step(np.full((1, 8), 4))
        assert trunc[0]


# ----------------------------------------------------------------- Waterworld states ---


def waterworld_state(env, **positions):
    s = env.get_state(0)
    for name, value in positions.items():
        getattr(s, name)[...] = value
    return s


@pytest.mark.parametrize(
    "positions, match",
    [
        (dict(pursuer_pos=[1.2, 0.5]), "state.pursuer_pos must lie in the arena"),
        (dict(pursuer_pos=[0.5, -0.1]), "state.pursuer_pos must lie in the arena"),
        (dict(obstacle=[1.5, 0.5]), "state.obstacle must lie in the arena"),
        (dict(food_pos=[0.5, 1.01]), "state.food_pos must lie in the arena"),
        (dict(poison_pos=[-0.2, 0.5]), "state.poison_pos must lie in the arena"),
        (dict(obstacle=[0.5, 0.5], pursuer_pos=[0.55, 0.5]), "pursuer inside the obstacle"),
        (dict(pursuer_vel=[1e300, 0.0]), "state velocities"),
        (dict(food_vel=[0.0, -2e6]), "state velocities"),
    ],
)
def test_waterworld_set_state_refuses_impossible_states(positions: dict, match: str) -> None:
    with mf.make("waterworld", n_pursuers=4, n_coop=2) as env:
        env.reset(seed=0)
        good = env.get_state(0)
        with pytest.raises(ValueError, match=match):
            env.set_state(0, waterworld_state(env, **positions))
        assert states_equal(env.get_state(0), good)


@pytest.mark.parametrize(
    "options, positions",
    [
        # A pursuer pushed out of the obstacle through a wall stops on it, inside the disc.
        ({}, dict(obstacle=[0.95, 0.5], pursuer_pos=[1.0, 0.5])),
        (dict(ref_obstacle_no_pushout=True), dict(obstacle=[0.5, 0.5], pursuer_pos=[0.55, 0.5])),
        (dict(ref_corner_bounce=True), dict(food_pos=[1.7, -3.0])),
    ],
)
def test_waterworld_set_state_accepts_what_the_dynamics_reach(options, positions) -> None:
    with mf.make("waterworld", n_pursuers=4, n_coop=2, **options) as env:
        env.reset(seed=0)
        obs = env.set_state(0, waterworld_state(env, **positions))
        assert np.isfinite(obs).all()


# --------------------------------------------------------------------- adapter actions ---


def test_adapter_refuses_bools_and_names_the_agent() -> None:
    env = mf.pettingzoo_env("pursuit", n_pursuers=2, n_evaders=1, x_size=6, y_size=6)
    env.reset(seed=0)
    for action, error, match in [
        (True, TypeError, "pursuer_1.*must be an integer"),
        (np.True_, TypeError, "pursuer_1.*must be an integer"),
        (2.7, TypeError, "pursuer_1.*must be an integer"),
        (5, ValueError, "pursuer_1.*must be in \\[0, 4\\]"),
        (-1, ValueError, "pursuer_1.*must be in \\[0, 4\\]"),
    ]:
        with pytest.raises(error, match=match):
            env.step({"pursuer_0": 1, "pursuer_1": action})
    env.step({"pursuer_0": np.int64(1), "pursuer_1": np.uint8(3)})
    env.close()
    ww = mf.pettingzoo_env("waterworld", n_pursuers=2, n_coop=1)
    ww.reset(seed=0)
    for action, error, match in [
        (np.array([True, False]), TypeError, "pursuer_0.*real numbers"),
        (np.array([np.nan, 0.0]), ValueError, "pursuer_0.*finite"),
    ]:
        with pytest.raises(error, match=match):
            ww.step({"pursuer_0": action})
    ww.close()
