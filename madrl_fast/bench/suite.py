"""The benchmark's sections, each run from the options and returned as results (no printing):
the sweep, the one-thread numbers the ratios use, the large task's alternating rounds and
their summary, the PettingZoo comparisons, the task's hooks and the memory check.

``options`` is a :class:`madrl_fast.bench.cli.BenchOptions`; the per-task data (configs, large
target, hooks, PettingZoo counterpart) comes from :mod:`madrl_fast.registry`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import platform
from typing import Any

import numpy as np

import madrl_fast
from madrl_fast import registry
from madrl_fast.bench import counterpart
from madrl_fast.bench.measure import measure, measure_memory

Run = dict[str, Any]


def bench_spec(env_id: str) -> registry.BenchSpec:
    """The task's bench entry (ValueError when it has none)."""
    spec = registry.task(env_id).bench
    if spec is None:
        raise ValueError(f"task {env_id!r} has no benchmark entry (TaskSpec.bench)")
    return spec


def default_config(options: Any) -> dict[str, Any]:
    """The sweep's configuration of the options' task and preset."""
    spec = bench_spec(options.task)
    return (spec.preset_configs or {}).get(options.preset, spec.default_config)


def system() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "madrl_fast": madrl_fast.__version__,
    }


def resolve(options: Any, config: dict[str, Any]) -> tuple[Any, dict[str, Any], int]:
    """Our env's resolved config for ``config`` (the object and as a dict) and agent count."""
    with madrl_fast.make(
        options.task, num_envs=1, seed=options.seed, preset=options.preset, **config
    ) as probe:
        cfg = probe.config
        as_dict = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else {}
        return cfg, as_dict, probe.num_agents


def ours(options: Any, config: dict[str, Any], num_envs: int, num_threads: int) -> Run:
    """One timing of our env (the options' preset, seconds, warm-up and seed)."""
    return measure(
        options.task,
        options.preset,
        config,
        num_envs,
        num_threads,
        options.seconds,
        options.warmup,
        options.seed,
    )


def sweep(options: Any) -> list[Run]:
    """The default config at every (num_threads, num_envs) of the options."""
    config = default_config(options)
    return [
        ours(options, config, n, t)
        for t, n in itertools.product(options.num_threads, options.num_envs)
    ]


def one_thread(options: Any, rows: list[Run]) -> dict[int, Run]:
    """One-thread timings by num_envs: the sweep's, plus num_envs=1 and the sizes the sweep
    ran only on more threads, measured now."""
    single = {r["num_envs"]: r for r in rows if r["num_threads"] == 1}
    config = default_config(options)
    for n in sorted({1, *options.num_envs} - set(single)):
        single[n] = ours(options, config, n, 1)
    return single


def fastest(rows: Any) -> Run:
    return max(rows, key=lambda r: r["agent_steps_per_s"])


def large_rounds(options: Any, default_num_envs: int) -> list[tuple[Run, Run]]:
    """``large_rounds`` alternating timings of the default config (at ``default_num_envs``)
    and the large one (at ``large_num_envs``), one thread.  A shared (virtual) machine has slow
    spells of seconds (and one follows another process's busy spell), so each config's best
    round is compared, not one timing of each."""
    spec = bench_spec(options.task)
    return [
        (
            ours(options, default_config(options), default_num_envs, 1),
            ours(options, spec.large_config, options.large_num_envs, 1),
        )
        for _ in range(options.large_rounds)
    ]


def compare_pettingzoo(
    options: Any, config: Any, single: dict[int, Run], rows: list[Run]
) -> dict[str, Any]:
    """PettingZoo on the default config against ours: one thread at num_envs=1 and at the
    best num_envs, and the best sweep point of each larger thread count."""
    pz = counterpart.time_counterpart(options, config, options.pz_seconds, min(options.warmup, 5))
    if isinstance(pz, str):
        return {"skipped": pz}
    best = fastest(single.values())
    ratio = {
        "best": best["agent_steps_per_s"] / pz["agent_steps_per_s"],
        "num_envs_1": single[1]["agent_steps_per_s"] / pz["agent_steps_per_s"],
    }
    out = {**pz, "ours_num_envs_1": single[1], "ours_best": best, "ratio": ratio}
    for threads in sorted({r["num_threads"] for r in rows} - {1}):
        top = fastest(r for r in rows if r["num_threads"] == threads)
        ratio[f"threads_{threads}"] = top["agent_steps_per_s"] / pz["agent_steps_per_s"]
        out[f"ours_threads_{threads}"] = top
    note = registry.task(options.task).pettingzoo.note
    if note:
        out["note"] = note
    return out


def _us(run: Run) -> float:
    return 1e6 / run["agent_steps_per_s"]


def large_summary(options: Any, rounds: list[tuple[Run, Run]]) -> dict[str, Any]:
    """Each config's best round, their µs per agent-step and its ratio against the task's
    ``large_target`` (``{"skipped": ...}`` without a large config or rounds)."""
    spec = bench_spec(options.task)
    if spec.large_config is None or not rounds:
        return {"skipped": "no large configuration"}
    default_runs = [d for d, _ in rounds]
    large_runs = [big for _, big in rounds]
    best, mine = fastest(default_runs), fastest(large_runs)
    per_agent: dict[str, Any] = {
        "default_us": _us(best),
        "default_num_envs": best["num_envs"],
        "large_us": _us(mine),
        "large_num_envs": options.large_num_envs,
        "default_us_rounds": [_us(r) for r in default_runs],
        "large_us_rounds": [_us(r) for r in large_runs],
    }
    per_agent["ratio"] = per_agent["large_us"] / per_agent["default_us"]
    if spec.large_target is not None:
        per_agent["target"] = spec.large_target
        per_agent["target_met"] = per_agent["ratio"] <= spec.large_target
    return {
        "config": spec.large_config,
        "ours": mine,
        "rounds": rounds,
        "us_per_agent_step": per_agent,
    }


def large_vs_pettingzoo(options: Any, large: dict[str, Any]) -> dict[str, Any]:
    """Adds PettingZoo's timing of the large task (a handful of steps, ~1 s each; one untimed
    warm-up unless --quick) and our speed-up over it to ``large``; returns ``large``."""
    config, _, _ = resolve(options, large["config"])
    warmup = 0 if options.quick else 1
    pz = counterpart.time_counterpart(options, config, math.inf, warmup, options.pz_large_steps)
    if isinstance(pz, str):
        large["pettingzoo"] = {"skipped": pz}
    else:
        large["pettingzoo"] = pz
        large["ratio"] = pz["ms_per_env_step"] / large["ours"]["ms_per_env_step"]
    return large


def kernel_profile_num_envs(options: Any) -> int:
    return min(64, max(options.num_envs))


def kernel_profile(options: Any) -> dict[str, Any]:
    """The task's kernel profile hook on the default config, 1 thread, the sweep's largest
    num_envs up to 64."""
    spec = bench_spec(options.task)
    return registry.load(spec.kernel_profile)(
        options.task,
        options.preset,
        default_config(options),
        kernel_profile_num_envs(options),
        options.seconds,
        options.seed,
    )


def physics_comparison(options: Any) -> dict[str, Any]:
    """The task's physics comparison hook."""
    return registry.load(bench_spec(options.task).physics_comparison)(options)


def memory(options: Any) -> dict[str, Any]:
    """RSS growth of the default config on the largest thread count."""
    return measure_memory(
        options.task,
        options.preset,
        default_config(options),
        options.memory_num_envs,
        max(options.num_threads),
        options.memory_steps,
        options.seed,
    )
