"""The project's benchmark: throughput of the batched envs, and how they compare to PettingZoo.

Speed targets are shown by this script, never asserted by timed tests.  Usage::

    python -m madrl_fast.bench pursuit                      # sweep --num-envs x --num-threads
    python -m madrl_fast.bench pursuit --vs-pettingzoo      # + PettingZoo's pursuit_v5, ratios
    python -m madrl_fast.bench pursuit --large --memory     # + paper's large task, RSS growth
    python -m madrl_fast.bench pursuit --quick --json out.json   # CI-sized run, results as JSON
    python -m madrl_fast.bench waterworld --vs-pettingzoo --pz-waterworld-path DIR
    python -m madrl_fast.bench multiant                     # + env vs bare mujoco.batch.Batch
                                                            #   and a per-env MjData loop
    python -m madrl_fast.bench multiwalker --vs-pettingzoo  # + multiwalker_v9, kernel profile

Measurements (all actions are pre-drawn before timing; warm-up steps are not timed):

* sweep: agent-steps/s = env steps x num_envs x n_agents / seconds, per (num_envs, num_threads);
* ``--vs-pettingzoo``: PettingZoo's ``parallel_env`` on the same configuration, and the ratio of
  ours (one thread; num_envs = 1 and the best single-thread num_envs) over it;
* ``--large``: the paper's large variant, ms per env step on one thread, and µs per agent-step
  of the large and the default config (at the sweep's best single-thread num_envs) with their
  ratio, from ``--large-rounds`` alternating timings of the two, best of each (and PettingZoo's
  ms per env step, for a handful of steps, with ``--vs-pettingzoo``);
* ``--memory``: resident set size before and after ~one million env steps.
* kernel profile (tasks with timers: Multi-Walker): shares of a step spent in Box2D's world
  step, the lidar ray casts, world rebuilds and the rest of the kernel, 1 thread.

Waterworld's counterpart, ``waterworld_v4``, left PettingZoo after 1.25.0 (and needs
``pymunk<7``), so it cannot share an interpreter with the installed PettingZoo: it runs in a
subprocess whose ``PYTHONPATH`` starts with a directory holding that release, given by
``--pz-waterworld-path DIR`` or ``$MADRL_PZ_WATERWORLD_PATH`` and made with::

    python -m pip install --no-deps --target DIR "pettingzoo==1.25.0" "pymunk>=6,<7"

(numpy, gymnasium, cffi, pygame and scipy come from this interpreter).  Its ratio is throughput
on equal agent and object counts only: v4 is a physics-engine rewrite with other semantics.

A new task is one entry in :data:`TASKS`: how to build it, its default and large configs, and
optionally how to build its PettingZoo counterpart (in this process, or through
:class:`ExternalPettingZoo`).  ``run(argv)`` returns every result as a dict.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import importlib
import importlib.metadata
import itertools
import json
import math
import os
import platform
import resource
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import madrl_fast

POOL_BYTES = 16 * 2**20  # the pre-drawn action batches stay below this...
POOL_BATCHES = 256  # ...and below this many; timing loops cycle through them


PZ_SUBPROCESS_TIMEOUT_S = 900.0  # an external PettingZoo run that takes longer is abandoned


@dataclass(frozen=True)
class ExternalPettingZoo:
    """A PettingZoo counterpart that only another PettingZoo release than the installed one has.

    It is timed in a subprocess (:func:`_pettingzoo_child`) whose ``PYTHONPATH`` starts with a
    directory holding that release, made by :meth:`install_command`; the directory comes from
    ``--pz-<task>-path`` or the environment variable :attr:`env_var`.
    """

    module: str
    """Imported in the subprocess; its ``parallel_env(**kwargs)`` is timed."""
    kwargs: Callable[[Any], dict[str, Any]]
    """Our resolved config -> the ``parallel_env`` kwargs."""
    requirements: tuple[str, ...]
    """Installed with ``pip install --no-deps --target DIR``."""
    shared: tuple[str, ...]
    """What the subprocess imports from this interpreter instead (not installed into DIR)."""
    env_var: str
    """Names the directory when ``--pz-<task>-path`` is not given."""
    note: str
    """How to read the ratio; printed with it."""
    versions: tuple[str, ...] = ("pettingzoo",)
    """Distributions whose versions the subprocess reports."""

    def install_command(self, target: str = "DIR") -> str:
        words = [sys.executable, "-m", "pip", "install", "--no-deps", "--target", target]
        return shlex.join([*words, *self.requirements])

    def how_to_create(self, task: str) -> str:
        return (
            f"create the directory with `{self.install_command()}` ({', '.join(self.shared)} "
            f"come from this interpreter), then pass --pz-{task}-path DIR or set "
            f"{self.env_var}=DIR"
        )


@dataclass(frozen=True)
class Task:
    """One benchmarked task.

    ``make(num_envs=, num_threads=, seed=, preset=, **config)`` builds our vectorised env;
    ``pettingzoo(env.config)`` returns ``(ParallelEnv, kwargs it was built with)`` for the same
    configuration, or raises ImportError when PettingZoo's extra for it is missing;
    ``pettingzoo_external`` instead times a counterpart from another PettingZoo release.
    ``large_target`` is the aim for the large config's µs per agent-step over the default's.
    """

    make: Callable[..., Any]
    default_config: dict[str, Any]
    presets: tuple[str, ...]
    large_config: dict[str, Any] | None = None
    pettingzoo: Callable[[Any], tuple[Any, dict[str, Any]]] | None = None
    pettingzoo_external: ExternalPettingZoo | None = None
    large_target: float | None = None
    kernel_profile: Callable[..., dict[str, Any]] | None = None
    """``(task, preset, config, num_envs, seconds, seed) -> dict``: the kernel's own timers."""
    physics_comparison: Callable[[argparse.Namespace], dict[str, Any]] | None = None
    """``(args) -> dict``: the env against its bare physics engine and a per-env loop (prints)."""


def _make(env_id: str) -> Callable[..., Any]:
    def make(**kwargs: Any) -> Any:
        return madrl_fast.make(env_id, **kwargs)

    return make


def _pursuit_pettingzoo(cfg: Any) -> tuple[Any, dict[str, Any]]:
    try:
        from pettingzoo.sisl import pursuit_v5
    except (ImportError, gym.error.Error) as exc:  # sisl raises DependencyNotInstalled
        raise ImportError(f"pettingzoo.sisl.pursuit_v5 is not importable ({exc})") from exc
    from madrl_fast.envs.pursuit import pettingzoo_kwargs

    kwargs = pettingzoo_kwargs(cfg)
    return pursuit_v5.parallel_env(render_mode=None, **kwargs), kwargs


def _waterworld_v4_kwargs(cfg: Any) -> dict[str, Any]:
    """``waterworld_v4.parallel_env`` options (pettingzoo 1.25.0) that mean what ours do: the
    counts (v4 says ``n_poisons``), episode length, geometry and rewards.  Speeds, thrust penalty
    and obstacle placement stay v4's own: its physics engine gives them other units."""
    return dict(
        n_pursuers=cfg.n_pursuers,
        n_evaders=cfg.n_evaders,
        n_poisons=cfg.n_poison,
        n_coop=cfg.n_coop,
        n_sensors=cfg.n_sensors,
        max_cycles=cfg.max_cycles,
        sensor_range=cfg.sensor_range,
        radius=cfg.radius,
        obstacle_radius=cfg.obstacle_radius,
        food_reward=cfg.food_reward,
        poison_reward=cfg.poison_reward,
        encounter_reward=cfg.encounter_reward,
        local_ratio=cfg.local_ratio,
        speed_features=cfg.speed_features,
    )


def _multiwalker_pettingzoo(cfg: Any) -> tuple[Any, dict[str, Any]]:
    try:
        from pettingzoo.sisl import multiwalker_v9
    except (ImportError, gym.error.Error) as exc:  # sisl raises DependencyNotInstalled
        raise ImportError(f"pettingzoo.sisl.multiwalker_v9 is not importable ({exc})") from exc
    from madrl_fast.envs.multiwalker import pettingzoo_kwargs

    kwargs = pettingzoo_kwargs(cfg)
    return multiwalker_v9.parallel_env(render_mode=None, **kwargs), kwargs


def _multiwalker_profile(
    task: Task, preset: str, config: dict[str, Any], num_envs: int, seconds: float, seed: int
) -> dict[str, Any]:
    """Random actions on one thread with the kernel's timers on: where a step's time goes
    (Box2D stepping, lidar ray casts, world rebuilds at autoresets, the rest of the kernel,
    and the Python side of ``env.step``)."""
    with task.make(
        num_envs=num_envs, num_threads=1, seed=seed, preset=preset, profile=True, **config
    ) as env:
        actions = itertools.cycle(_action_pool(env, np.random.default_rng(seed)))
        env.reset(seed=seed)
        for _ in range(20):
            env.step(next(actions))
        env.profile(clear=True)
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(10):
                env.step(next(actions))
            steps += 10
        wall = time.perf_counter() - t0
        p = env.profile()
    box2d = p.physics_s + p.lidar_s + p.build_s
    return {
        "num_envs": num_envs,
        "steps": steps,
        "env_steps": p.env_steps,
        "wall_s": wall,
        "call_s": p.call_s,
        "env_s": p.env_s,
        "physics_s": p.physics_s,
        "lidar_s": p.lidar_s,
        "build_s": p.build_s,
        "box2d_s": box2d,
        "kernel_overhead": (p.env_s - box2d) / p.env_s,
        "call_overhead": (p.call_s - box2d) / p.call_s,
        "python_overhead": (wall - p.call_s) / wall,
        "us_per_env_step": wall / p.env_steps * 1e6,
    }


TASKS: dict[str, Task] = {
    "pursuit": Task(
        make=_make("pursuit"),
        default_config=dict(x_size=16, y_size=16, n_pursuers=8, n_evaders=30, obs_range=7),
        presets=("paper", "pettingzoo"),
        large_config=dict(
            x_size=128,
            y_size=128,
            n_pursuers=200,
            n_evaders=200,
            obs_range=21,
            surround=False,
            n_catch=16,
        ),
        pettingzoo=_pursuit_pettingzoo,
    ),
    "waterworld": Task(
        make=_make("waterworld"),
        # The paper preset, spelled out.
        default_config=dict(n_pursuers=8, n_evaders=10, n_poison=10, n_coop=4, n_sensors=30),
        presets=("paper",),
        large_config=dict(n_pursuers=100, n_evaders=200, n_poison=200),
        pettingzoo_external=ExternalPettingZoo(
            module="pettingzoo.sisl.waterworld_v4",
            kwargs=_waterworld_v4_kwargs,
            requirements=("pettingzoo==1.25.0", "pymunk>=6,<7"),
            shared=("numpy", "gymnasium", "cffi", "pygame", "scipy"),
            env_var="MADRL_PZ_WATERWORLD_PATH",
            note="throughput on equal counts (semantics differ: v4 is a physics-engine rewrite)",
            versions=("pettingzoo", "pymunk"),
        ),
        large_target=3.0,
    ),
    "multiwalker": Task(
        make=_make("multiwalker"),
        default_config=dict(n_walkers=3),
        presets=("pettingzoo", "paper"),
        large_config=dict(n_walkers=10),
        pettingzoo=_multiwalker_pettingzoo,
        kernel_profile=_multiwalker_profile,
    ),
    "multiant": Task(
        make=_make("multiant"),
        default_config=dict(n_legs=4),
        presets=("paper",),
        large_config=dict(n_legs=10),
        physics_comparison=lambda args: _multiant_vs_mujoco(args),
    ),
}


# -- helpers ---------------------------------------------------------------------------------
def draw_actions(space: gym.Space, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Uniform random actions of ``space`` with leading ``shape`` (Discrete as int32)."""
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(space.start, space.start + space.n, shape, dtype=np.int32)
    if isinstance(space, gym.spaces.Box):
        # Unbounded dimensions are drawn from [-1, 1]: any finite action exercises the kernel.
        low = np.where(np.isfinite(space.low), space.low, -1.0)
        high = np.where(np.isfinite(space.high), space.high, 1.0)
        return rng.uniform(low, high, shape + space.shape).astype(space.dtype)
    raise TypeError(f"cannot draw random actions from {space}")


def _pool_size(batch_bytes: int) -> int:
    return max(1, min(POOL_BATCHES, POOL_BYTES // max(1, batch_bytes)))


def _action_pool(env: Any, rng: np.random.Generator) -> list[np.ndarray]:
    """A bounded pool of (num_envs, n_agents, ...) batches, drawn once."""
    one = draw_actions(env.single_action_space, (env.num_envs, env.num_agents), rng)
    pool = draw_actions(
        env.single_action_space, (_pool_size(one.nbytes), env.num_envs, env.num_agents), rng
    )
    return list(pool)  # views made once: indexing inside the timed loop would cost a little


def rss_bytes() -> tuple[int, str]:
    """Current resident set size (Linux /proc), else the peak from getrusage."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE"), "statm"
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "ru_maxrss"


def _config_dict(env: Any) -> dict[str, Any]:
    cfg = getattr(env, "config", None)
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else {}


def _fmt(x: float) -> str:
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.2f}{suffix}"
    return f"{x:.1f}"


def _print(*lines: str) -> None:
    for line in lines:
        print(line, flush=True)  # long runs show progress as they go


# -- measurements ----------------------------------------------------------------------------
def measure(
    task: Task,
    preset: str,
    config: dict[str, Any],
    num_envs: int,
    num_threads: int,
    seconds: float,
    warmup: int,
    seed: int,
) -> dict[str, Any]:
    """Steps our env for at least ``seconds`` (after ``warmup`` untimed steps)."""
    with task.make(
        num_envs=num_envs, num_threads=num_threads, seed=seed, preset=preset, **config
    ) as env:
        pool = _action_pool(env, np.random.default_rng(seed))
        actions = itertools.cycle(pool)
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for _ in range(max(1, warmup)):
            env.step(next(actions))
        per_step = (time.perf_counter() - t0) / max(1, warmup)
        # Read the clock about 50 times per run: rare enough to be free even at 1 env.
        chunk = int(min(10_000, max(1, seconds / 50 / max(per_step, 1e-9))))
        steps = 0
        t0 = time.perf_counter()
        while True:
            for a in itertools.islice(actions, chunk):
                env.step(a)
            steps += chunk
            elapsed = time.perf_counter() - t0
            if elapsed >= seconds:
                break
        n_agents = env.num_agents
    env_steps = steps * num_envs
    return {
        "num_envs": num_envs,
        "num_threads": num_threads,
        "n_agents": n_agents,
        "steps": steps,
        "seconds": elapsed,
        "env_steps_per_s": env_steps / elapsed,
        "agent_steps_per_s": env_steps * n_agents / elapsed,
        "ms_per_step": elapsed / steps * 1e3,
        "ms_per_env_step": elapsed / env_steps * 1e3,
    }


def measure_pettingzoo(
    env: Any, seconds: float, warmup: int, seed: int, max_steps: int | None = None
) -> dict[str, Any]:
    """Steps a PettingZoo ``ParallelEnv`` for ``seconds`` (or ``max_steps``), resetting when
    every agent is done; resets are timed, as our autoreset is."""
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    per_agent = {a: draw_actions(env.action_space(a), (1,), rng) for a in agents}
    k = _pool_size(sum(x.nbytes for x in per_agent.values()))
    per_agent = {a: draw_actions(env.action_space(a), (k,), rng) for a in agents}
    actions = itertools.cycle([{a: per_agent[a][i] for a in agents} for i in range(k)])
    env.reset(seed=seed)
    for _ in range(warmup):
        if not env.agents:
            env.reset()
        env.step(next(actions))
    steps = agent_steps = resets = 0
    t0 = time.perf_counter()
    while True:
        if not env.agents:
            env.reset()
            resets += 1
        agent_steps += len(env.agents)
        env.step(next(actions))
        steps += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds or (max_steps is not None and steps >= max_steps):
            break
    env.close()
    return {
        "steps": steps,
        "agent_steps": agent_steps,
        "resets": resets,
        "seconds": elapsed,
        "env_steps_per_s": steps / elapsed,
        "agent_steps_per_s": agent_steps / elapsed,
        "ms_per_env_step": elapsed / steps * 1e3,
    }


def _pettingzoo_child(spec_json: str) -> None:
    """The subprocess side of :class:`ExternalPettingZoo` (run through ``python -c``): times
    ``parallel_env(**kwargs)`` of ``spec["module"]`` with :func:`measure_pettingzoo` and prints
    the result as one JSON line; ``{"error": ...}`` when the module does not import."""
    spec = json.loads(spec_json)
    try:
        module = importlib.import_module(spec["module"])
    except Exception as exc:  # whatever stops the import is reported, with its type
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
        return
    versions: dict[str, str | None] = {}
    for name in spec["versions"]:
        mod = sys.modules.get(name)
        found = getattr(mod, "__version__", None) or getattr(mod, "version", None)
        if not isinstance(found, str):
            try:
                found = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                found = None
        versions[name] = found
    top = sys.modules[spec["module"].partition(".")[0]]
    seconds = math.inf if spec["seconds"] is None else spec["seconds"]
    env = module.parallel_env(**spec["kwargs"])
    result = measure_pettingzoo(env, seconds, spec["warmup"], spec["seed"], spec["max_steps"])
    result.update(versions=versions, module_file=getattr(top, "__file__", None))
    print(json.dumps(result), flush=True)


def measure_external_pettingzoo(
    ext: ExternalPettingZoo,
    path: str,
    config: Any,
    seconds: float,
    warmup: int,
    seed: int,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """:func:`measure_pettingzoo` of ``ext`` on our resolved ``config``, in a subprocess whose
    ``PYTHONPATH`` starts with ``path``.  Raises ImportError when ``ext.module`` does not
    import there, RuntimeError when the subprocess fails otherwise."""
    kwargs = ext.kwargs(config)
    spec = {
        "module": ext.module,
        "kwargs": kwargs,
        "seconds": None if math.isinf(seconds) else seconds,
        "warmup": warmup,
        "seed": seed,
        "max_steps": max_steps,
        "versions": list(ext.versions),
    }
    # The target directory first (it shadows the installed PettingZoo), then this checkout.
    root = os.path.dirname(os.path.dirname(os.path.abspath(madrl_fast.__file__)))
    paths = [os.path.abspath(path), root, os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))
    code = (
        "import sys\nfrom madrl_fast.bench import _pettingzoo_child\n_pettingzoo_child(sys.argv[1])"
    )
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code, json.dumps(spec)],
            env=env,
            capture_output=True,
            text=True,
            timeout=PZ_SUBPROCESS_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"no result within {PZ_SUBPROCESS_TIMEOUT_S:g} s") from exc
    try:
        out = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        out = None
    if proc.returncode != 0 or not isinstance(out, dict):
        why = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the subprocess failed (exit status {proc.returncode}: {why})")
    if "error" in out:
        raise ImportError(out["error"])
    return {"kwargs": kwargs, "path": os.path.abspath(path), **out}


def measure_memory(
    task: Task,
    preset: str,
    config: dict[str, Any],
    num_envs: int,
    num_threads: int,
    steps: int,
    seed: int,
    samples: int = 10,
) -> dict[str, Any]:
    """RSS before and after ``steps`` batched steps (sampled along the way)."""
    with task.make(
        num_envs=num_envs, num_threads=num_threads, seed=seed, preset=preset, **config
    ) as env:
        pool = _action_pool(env, np.random.default_rng(seed))
        actions = itertools.cycle(pool)
        env.reset(seed=seed)
        for _ in range(10):  # buffers and lazy allocations are in place before "before"
            env.step(next(actions))
        gc.collect()
        before, source = rss_bytes()
        every = max(1, steps // samples)
        trace = []
        t0 = time.perf_counter()
        for i in range(1, steps + 1):
            env.step(next(actions))
            if i % every == 0:
                trace.append(rss_bytes()[0])
        elapsed = time.perf_counter() - t0
        gc.collect()
        after = rss_bytes()[0]
    mib = 2.0**20
    return {
        "num_envs": num_envs,
        "num_threads": num_threads,
        "steps": steps,
        "env_steps": steps * num_envs,
        "seconds": elapsed,
        "rss_source": source,
        "rss_before_mib": before / mib,
        "rss_after_mib": after / mib,
        "growth_mib": (after - before) / mib,
        "max_growth_mib": (max([after, *trace]) - before) / mib,
        "rss_trace_mib": [x / mib for x in trace],
    }


# -- command line ----------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m madrl_fast.bench",
        description="Benchmark madrl_fast's batched envs (and compare with PettingZoo).",
    )
    p.add_argument("task", choices=sorted(TASKS), help="task to benchmark")
    p.add_argument("--num-envs", type=int, nargs="+", help="sweep sizes (default 1 64 1024)")
    p.add_argument("--num-threads", type=int, nargs="+", help="sweep threads (default 1 2)")
    p.add_argument("--preset", default=None, help="env preset (default: the task's first)")
    p.add_argument("--seconds", type=float, help="minimum timed seconds per config (default 1)")
    p.add_argument("--warmup", type=int, help="untimed steps before each timing (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--vs-pettingzoo",
        action="store_true",
        help="also time the PettingZoo counterpart and report the ratio",
    )
    p.add_argument("--pz-seconds", type=float, help="PettingZoo timing seconds (default 3)")
    for name, task in sorted(TASKS.items()):
        if task.pettingzoo_external is not None:
            ext = task.pettingzoo_external
            p.add_argument(
                f"--pz-{name}-path",
                metavar="DIR",
                help=f"directory holding {' and '.join(ext.requirements)} for {ext.module} "
                f"(default: ${ext.env_var}); make it with: {ext.install_command()}",
            )
    p.add_argument("--large", action="store_true", help="also time the paper's large task")
    p.add_argument("--large-num-envs", type=int, default=4)
    p.add_argument(
        "--large-rounds",
        type=int,
        help="alternating timings of the default and the large config for their ratio (best of "
        "each; default 3, 1 with --quick)",
    )
    p.add_argument(
        "--pz-large-steps",
        type=int,
        help="PettingZoo steps on the large task (default 5; ~1 s each)",
    )
    p.add_argument(
        "--memory",
        action="store_true",
        help="RSS growth over ~1M env steps (--memory-num-envs x --memory-steps)",
    )
    p.add_argument("--memory-num-envs", type=int)
    p.add_argument("--memory-steps", type=int)
    p.add_argument("--json", metavar="PATH", help="write every result to PATH as JSON")
    p.add_argument(
        "--quick",
        action="store_true",
        help="CI-sized run: tiny durations and few configs (explicit options win)",
    )
    return p


def _defaults(args: argparse.Namespace, task: Task) -> None:
    """Fills options left unset, with smaller values under --quick."""
    quick = args.quick
    for name, normal, small in (
        ("num_envs", [1, 64, 1024], [1, 16]),
        ("num_threads", [1, 2], [1]),
        ("seconds", 1.0, 0.05),
        ("warmup", 20, 3),
        ("pz_seconds", 3.0, 0.3),
        ("pz_large_steps", 5, 1),
        ("large_rounds", 3, 1),
        ("memory_num_envs", 1024, 64),
        ("memory_steps", 1000, 100),
    ):
        if getattr(args, name) is None:
            setattr(args, name, small if quick else normal)
    if args.preset is None:
        args.preset = task.presets[0]


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace, task: Task) -> None:
    if args.preset not in task.presets:
        parser.error(
            f"--preset must be one of {list(task.presets)} for {args.task}, got {args.preset!r}"
        )
    for name in ("num_envs", "num_threads"):
        if min(getattr(args, name)) < 1:
            parser.error(f"--{name.replace('_', '-')} values must be >= 1")
    for name in (
        "large_num_envs",
        "large_rounds",
        "pz_large_steps",
        "memory_num_envs",
        "memory_steps",
    ):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.seconds <= 0 or args.pz_seconds <= 0 or args.warmup < 0:
        parser.error("--seconds and --pz-seconds must be > 0, --warmup >= 0")


def _system() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "madrl_fast": madrl_fast.__version__,
    }


def _sweep_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    head = (
        f"{'num_envs':>9} {'threads':>7} {'env-steps/s':>12} {'agent-steps/s':>14} {'ms/step':>9}"
    )
    return [head] + [
        f"{r['num_envs']:>9} {r['num_threads']:>7} {_fmt(r['env_steps_per_s']):>12} "
        f"{_fmt(r['agent_steps_per_s']):>14} {r['ms_per_step']:>9.4f}"
        for r in rows
    ]


def _pettingzoo_env(task: Task, config: Any) -> tuple[Any, dict[str, Any]] | str:
    """The counterpart env and its kwargs, or why there is none."""
    if task.pettingzoo is None:
        return "this task has no PettingZoo counterpart"
    try:
        return task.pettingzoo(config)
    except (ImportError, ValueError) as exc:
        return str(exc)


def _time_pettingzoo(
    args: argparse.Namespace,
    task: Task,
    config: Any,
    seconds: float,
    warmup: int,
    max_steps: int | None = None,
) -> dict[str, Any] | str:
    """Times the task's PettingZoo counterpart on our resolved ``config`` (in this process, or
    in a subprocess for an external release): the measurement with its kwargs, or why not."""
    ext = task.pettingzoo_external
    if ext is None:
        made = _pettingzoo_env(task, config)
        if isinstance(made, str):
            return made
        env, kwargs = made
        return {"kwargs": kwargs, **measure_pettingzoo(env, seconds, warmup, args.seed, max_steps)}
    path = getattr(args, f"pz_{args.task}_path", None) or os.environ.get(ext.env_var)
    wanted = f"{ext.module} needs {' and '.join(ext.requirements)} in a directory of its own"
    if not path:
        return f"{wanted}, and none was given; {ext.how_to_create(args.task)}"
    if not os.path.isdir(path):
        return f"{wanted}, and {path!r} is not a directory; {ext.how_to_create(args.task)}"
    try:
        return measure_external_pettingzoo(ext, path, config, seconds, warmup, args.seed, max_steps)
    except ImportError as exc:
        return (
            f"{ext.module} is not importable from {path!r} ({exc}); {ext.how_to_create(args.task)}"
        )
    except RuntimeError as exc:
        return f"{ext.module} from {path!r}: {exc}"


def run(argv: list[str] | None = None) -> dict[str, Any]:
    """Runs the benchmark for ``argv`` (default ``sys.argv[1:]``) and returns every result."""
    parser = _parser()
    args = parser.parse_args(argv)
    task = TASKS[args.task]
    _defaults(args, task)
    _check(parser, args, task)
    preset, seed = args.preset, args.seed

    def ours(config: dict[str, Any], num_envs: int, num_threads: int) -> dict[str, Any]:
        return measure(task, preset, config, num_envs, num_threads, args.seconds, args.warmup, seed)

    with task.make(num_envs=1, seed=seed, preset=preset, **task.default_config) as probe:
        resolved, config_dict, n_agents = probe.config, _config_dict(probe), probe.num_agents
    results: dict[str, Any] = {
        "task": args.task,
        "preset": preset,
        "quick": args.quick,
        "seed": seed,
        "system": _system(),
        "config": config_dict,
    }
    _print(
        f"madrl_fast {madrl_fast.__version__} bench: {args.task} (preset={preset}, "
        f"{n_agents} agents, {os.cpu_count()} CPUs, >= {args.seconds:g} s per config)",
        f"config: {task.default_config}",
        "",
    )

    # 1. Throughput sweep.
    sweep = [
        ours(task.default_config, n, t)
        for t, n in itertools.product(args.num_threads, args.num_envs)
    ]
    results["sweep"] = sweep
    _print(
        "throughput (agent-steps/s = env steps x num_envs x n_agents / s)", *_sweep_table(sweep), ""
    )
    single: dict[int, dict[str, Any]] = {}
    if args.vs_pettingzoo or args.large:
        # One-thread numbers by num_envs, from the sweep; num_envs=1 and sizes it ran only on
        # more threads are measured now.
        single = {r["num_envs"]: r for r in sweep if r["num_threads"] == 1}
        for n in sorted({1, *args.num_envs} - set(single)):
            single[n] = ours(task.default_config, n, 1)
    # The large task against the default config: alternating rounds, before any PettingZoo
    # subprocess.  A shared (virtual) machine has slow spells of seconds (and one follows another
    # process's busy spell), so each config's best round is compared, not one timing of each.
    large_rounds: list[tuple[dict[str, Any], dict[str, Any]]] = []
    if args.large and task.large_config is not None:
        best_n = max(single.values(), key=lambda r: r["agent_steps_per_s"])["num_envs"]
        _print(
            f"large task {task.large_config}: {args.large_num_envs} envs, 1 thread, "
            f"{args.large_rounds} rounds alternating with the default config at {best_n} envs ..."
        )
        for _ in range(args.large_rounds):
            default_run = ours(task.default_config, best_n, 1)
            large_rounds.append((default_run, ours(task.large_config, args.large_num_envs, 1)))

    # 2. PettingZoo on the same configuration.
    if args.vs_pettingzoo:
        results["pettingzoo"] = _vs_pettingzoo(args, task, resolved, single, sweep)

    # 3. The paper's large task.
    if args.large:
        results["large"] = _large(args, task, large_rounds)

    # 3b. The kernel's own timers.
    if task.kernel_profile is not None:
        results["kernel_profile"] = _kernel_profile(args, task)

    # 3c. The env against bare batched physics and a per-env loop of the same model.
    if task.physics_comparison is not None:
        results["physics_comparison"] = task.physics_comparison(args)

    # 4. Memory stays flat.
    if args.memory:
        threads = max(args.num_threads)
        _print(
            f"memory: {args.memory_num_envs} envs x {args.memory_steps} steps, "
            f"{threads} thread(s) ..."
        )
        mem = measure_memory(
            task,
            preset,
            task.default_config,
            args.memory_num_envs,
            threads,
            args.memory_steps,
            seed,
        )
        results["memory"] = mem
        _print(
            f"  {_fmt(mem['env_steps'])} env steps in {mem['seconds']:.2f} s: RSS "
            f"{mem['rss_before_mib']:.1f} -> {mem['rss_after_mib']:.1f} MiB "
            f"(growth {mem['growth_mib']:+.2f} MiB, max {mem['max_growth_mib']:+.2f} MiB, "
            f"{mem['rss_source']})",
            "",
        )

    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
        _print(f"results written to {args.json}")
    return results


def _note(task: Task) -> str:
    ext = task.pettingzoo_external
    return f" [{ext.note}]" if ext is not None else ""


def _versions(pz: dict[str, Any]) -> str:
    found = pz.get("versions") or {}
    text = ", ".join(f"{k} {v}" for k, v in found.items())
    return f" ({text}, from {pz['path']})" if text and pz.get("path") else ""


def _vs_pettingzoo(
    args: argparse.Namespace,
    task: Task,
    resolved: Any,
    single: dict[int, dict[str, Any]],
    sweep: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    where = " in a subprocess" if task.pettingzoo_external is not None else ""
    _print(f"PettingZoo on the same configuration{where}, >= {args.pz_seconds:g} s ...")
    pz = _time_pettingzoo(args, task, resolved, args.pz_seconds, min(args.warmup, 5))
    if isinstance(pz, str):
        _print(f"PettingZoo comparison skipped: {pz}", "")
        return {"skipped": pz}
    best = max(single.values(), key=lambda r: r["agent_steps_per_s"])
    ratio = {
        "best": best["agent_steps_per_s"] / pz["agent_steps_per_s"],
        "num_envs_1": single[1]["agent_steps_per_s"] / pz["agent_steps_per_s"],
    }
    note = _note(task)
    _print(
        f"  parallel_env({pz['kwargs']}){_versions(pz)}",
        f"  PettingZoo: {_fmt(pz['agent_steps_per_s'])} agent-steps/s "
        f"({pz['env_steps_per_s']:.1f} env steps/s, {pz['steps']} steps, "
        f"{pz['resets']} resets)",
        f"  ours, 1 thread, num_envs=1: {_fmt(single[1]['agent_steps_per_s'])} agent-steps/s"
        f" -> {ratio['num_envs_1']:,.1f}x{note}",
        f"  ours, 1 thread, num_envs={best['num_envs']} (best): "
        f"{_fmt(best['agent_steps_per_s'])} agent-steps/s -> {ratio['best']:,.1f}x{note}",
    )
    out = {**pz, "ours_num_envs_1": single[1], "ours_best": best, "ratio": ratio}
    # The best sweep point on each larger thread count, against the same PettingZoo figure.
    for threads in sorted({r["num_threads"] for r in sweep} - {1}):
        top = max(
            (r for r in sweep if r["num_threads"] == threads),
            key=lambda r: r["agent_steps_per_s"],
        )
        ratio[f"threads_{threads}"] = top["agent_steps_per_s"] / pz["agent_steps_per_s"]
        out[f"ours_threads_{threads}"] = top
        _print(
            f"  ours, {threads} threads, num_envs={top['num_envs']} (best): "
            f"{_fmt(top['agent_steps_per_s'])} agent-steps/s -> "
            f"{ratio[f'threads_{threads}']:,.1f}x{note}"
        )
    _print("")
    if task.pettingzoo_external is not None:
        out["note"] = task.pettingzoo_external.note
    return out


def _multiant_vs_mujoco(args: argparse.Namespace) -> dict[str, Any]:
    """Multi-Ant against bare ``mujoco.batch.Batch`` stepping and a per-env ``MjData`` loop
    (see :mod:`madrl_fast.bench_multiant`), for the sweep's num_envs >= 64 (64 if none)."""
    from madrl_fast import bench_multiant

    sizes = [n for n in args.num_envs if n >= 64] or [64]
    _print(f"Multi-Ant vs bare mujoco.batch.Batch and a per-env MjData loop, {sizes} envs ...")
    rows = bench_multiant.measure(
        TASKS["multiant"].default_config,
        sizes,
        args.num_threads,
        args.seconds,
        min(args.warmup, 5),
        args.seed,
    )
    _print(*("  " + line for line in bench_multiant.table(rows)), "")
    return {"rows": rows, **bench_multiant.summary(rows)}


def _kernel_profile(args: argparse.Namespace, task: Task) -> dict[str, Any]:
    """Times the default config with the kernel's timers (1 thread, the sweep's largest
    num_envs up to 64) and prints the shares of a step."""
    num_envs = min(64, max(args.num_envs))
    _print(f"kernel profile: {num_envs} envs, 1 thread, >= {args.seconds:g} s ...")
    prof = task.kernel_profile(
        task, args.preset, task.default_config, num_envs, args.seconds, args.seed
    )
    env_s = prof["env_s"]
    _print(
        f"  {prof['us_per_env_step']:.1f} µs per env step (wall, env.step included); of the "
        f"kernel's per-env time: Box2D step {prof['physics_s'] / env_s:.1%}, lidar ray casts "
        f"{prof['lidar_s'] / env_s:.1%}, world rebuilds {prof['build_s'] / env_s:.1%}, "
        f"the rest of the kernel {prof['kernel_overhead']:.1%}",
        f"  whole native call beyond Box2D: {prof['call_overhead']:.1%}; Python side of "
        f"env.step: {prof['python_overhead']:.1%} of wall time",
        "",
    )
    return prof


def _large(
    args: argparse.Namespace,
    task: Task,
    rounds: list[tuple[dict[str, Any], dict[str, Any]]],
) -> dict[str, Any]:
    """Reports the (default, large) timing ``rounds`` (empty: the task has no large config):
    each config's best round, their µs per agent-step and ratio; then times PettingZoo on the
    large task."""
    if task.large_config is None or not rounds:
        _print(f"--large: {args.task} has no large configuration", "")
        return {"skipped": "no large configuration"}
    default_runs = [d for d, _ in rounds]
    large_runs = [big for _, big in rounds]
    best = max(default_runs, key=lambda r: r["agent_steps_per_s"])
    mine = max(large_runs, key=lambda r: r["agent_steps_per_s"])
    out: dict[str, Any] = {"config": task.large_config, "ours": mine, "rounds": rounds}
    _print(
        f"large task {task.large_config}, {args.large_num_envs} envs, 1 thread (timed above):",
        f"  ours: {mine['ms_per_env_step']:.4f} ms per env step "
        f"({mine['ms_per_step']:.3f} ms per {args.large_num_envs}-env step, "
        f"{_fmt(mine['agent_steps_per_s'])} agent-steps/s)",
    )

    def us(run: dict[str, Any]) -> float:
        return 1e6 / run["agent_steps_per_s"]

    per_agent = {
        "default_us": us(best),
        "default_num_envs": best["num_envs"],
        "large_us": us(mine),
        "large_num_envs": args.large_num_envs,
        "default_us_rounds": [us(r) for r in default_runs],
        "large_us_rounds": [us(r) for r in large_runs],
    }
    per_agent["ratio"] = per_agent["large_us"] / per_agent["default_us"]
    target = ""
    if task.large_target is not None:
        per_agent["target"] = task.large_target
        per_agent["target_met"] = per_agent["ratio"] <= task.large_target
        met = "met" if per_agent["target_met"] else "NOT met"
        target = f" (target <= {task.large_target:g}x: {met})"
    out["us_per_agent_step"] = per_agent

    def spread(values: list[float]) -> str:
        return f"{min(values):.3f}-{max(values):.3f}"

    _print(
        f"  µs per agent-step, 1 thread, best of {len(rounds)} rounds: default "
        f"{per_agent['default_us']:.3f} (num_envs={best['num_envs']}; rounds "
        f"{spread(per_agent['default_us_rounds'])}), large {per_agent['large_us']:.3f} "
        f"(num_envs={args.large_num_envs}; rounds {spread(per_agent['large_us_rounds'])}) "
        f"-> large/default {per_agent['ratio']:.2f}x{target}"
    )
    if args.vs_pettingzoo:
        with task.make(
            num_envs=1, seed=args.seed, preset=args.preset, **task.large_config
        ) as probe:
            large_config = probe.config
        # ~1 s per step: a handful of steps, one untimed warm-up unless --quick.
        pz = _time_pettingzoo(
            args,
            task,
            large_config,
            math.inf,
            0 if args.quick else 1,
            max_steps=args.pz_large_steps,
        )
        if isinstance(pz, str):
            _print(f"  PettingZoo skipped: {pz}")
            out["pettingzoo"] = {"skipped": pz}
        else:
            out["pettingzoo"] = pz
            out["ratio"] = pz["ms_per_env_step"] / mine["ms_per_env_step"]
            _print(
                f"  PettingZoo: {pz['ms_per_env_step']:.1f} ms per env step "
                f"({pz['steps']} steps, {_fmt(pz['agent_steps_per_s'])} agent-steps/s) "
                f"-> ours is {out['ratio']:,.0f}x faster{_note(task)}"
            )
    _print("")
    return out


def main() -> None:
    run(sys.argv[1:])


if __name__ == "__main__":
    main()
