"""The benchmark's report: every line ``python -m madrl_fast.bench`` prints is formatted here.

Each function turns a result of :mod:`madrl_fast.bench.suite` (or a progress note before a
timing) into lines; :func:`show` prints them, flushed, so that long runs show progress as they
go.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any

import madrl_fast


def show(*blocks: Iterable[str] | str) -> None:
    """Prints each line of ``blocks`` (a string is one line)."""
    for block in blocks:
        for line in [block] if isinstance(block, str) else block:
            print(line, flush=True)


def fmt(x: float) -> str:
    """``x`` with a k/M/G suffix and two decimals (one below a thousand)."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.2f}{suffix}"
    return f"{x:.1f}"


def met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def note(results_note: str | None) -> str:
    """How to read a ratio against the counterpart, as a suffix (empty without a note)."""
    return f" [{results_note}]" if results_note else ""


def header(options: Any, n_agents: int, config: dict[str, Any]) -> list[str]:
    return [
        f"madrl_fast {madrl_fast.__version__} bench: {options.task} (preset={options.preset}, "
        f"{n_agents} agents, {os.cpu_count()} CPUs, >= {options.seconds:g} s per config)",
        f"config: {config}",
        "",
    ]


def sweep(rows: Sequence[dict[str, Any]]) -> list[str]:
    head = (
        f"{'num_envs':>9} {'threads':>7} {'env-steps/s':>12} {'agent-steps/s':>14} {'ms/step':>9}"
    )
    return [
        "throughput (agent-steps/s = env steps x num_envs x n_agents / s)",
        head,
        *(
            f"{r['num_envs']:>9} {r['num_threads']:>7} {fmt(r['env_steps_per_s']):>12} "
            f"{fmt(r['agent_steps_per_s']):>14} {r['ms_per_step']:>9.4f}"
            for r in rows
        ),
        "",
    ]


def large_started(options: Any, config: dict[str, Any], default_num_envs: int) -> str:
    return (
        f"large task {config}: {options.large_num_envs} envs, 1 thread, "
        f"{options.large_rounds} rounds alternating with the default config at "
        f"{default_num_envs} envs ..."
    )


def pettingzoo_started(options: Any, external: bool) -> str:
    where = " in a subprocess" if external else ""
    return f"PettingZoo on the same configuration{where}, >= {options.pz_seconds:g} s ..."


def _versions(pz: dict[str, Any]) -> str:
    found = pz.get("versions") or {}
    text = ", ".join(f"{k} {v}" for k, v in found.items())
    return f" ({text}, from {pz['path']})" if text and pz.get("path") else ""


def _ours_vs(label: str, run: dict[str, Any], ratio: float, suffix: str) -> str:
    return (
        f"  ours, {label}: {fmt(run['agent_steps_per_s'])} agent-steps/s -> {ratio:,.1f}x{suffix}"
    )


def pettingzoo(pz: dict[str, Any]) -> list[str]:
    """The comparison on the default config (``suite.compare_pettingzoo``)."""
    if "skipped" in pz:
        return [f"PettingZoo comparison skipped: {pz['skipped']}", ""]
    suffix, ratio, best = note(pz.get("note")), pz["ratio"], pz["ours_best"]
    lines = [
        f"  parallel_env({pz['kwargs']}){_versions(pz)}",
        f"  PettingZoo: {fmt(pz['agent_steps_per_s'])} agent-steps/s "
        f"({pz['env_steps_per_s']:.1f} env steps/s, {pz['steps']} steps, "
        f"{pz['resets']} resets)",
        _ours_vs("1 thread, num_envs=1", pz["ours_num_envs_1"], ratio["num_envs_1"], suffix),
        _ours_vs(f"1 thread, num_envs={best['num_envs']} (best)", best, ratio["best"], suffix),
    ]
    for key in sorted((k for k in ratio if k.startswith("threads_")), key=lambda k: int(k[8:])):
        top = pz[f"ours_{key}"]
        label = f"{top['num_threads']} threads, num_envs={top['num_envs']} (best)"
        lines.append(_ours_vs(label, top, ratio[key], suffix))
    return [*lines, ""]


def large(options: Any, result: dict[str, Any]) -> list[str]:
    """The large task's summary (``suite.large_summary``), before its PettingZoo timing (the
    caller ends the section with an empty line)."""
    if "skipped" in result:
        return [f"--large: {options.task} has no large configuration"]
    mine, per_agent, n = result["ours"], result["us_per_agent_step"], options.large_num_envs
    target = ""
    if "target" in per_agent:
        target = f" (target <= {per_agent['target']:g}x: {met(per_agent['target_met'])})"

    def spread(values: list[float]) -> str:
        return f"{min(values):.3f}-{max(values):.3f}"

    return [
        f"large task {result['config']}, {n} envs, 1 thread (timed above):",
        f"  ours: {mine['ms_per_env_step']:.4f} ms per env step "
        f"({mine['ms_per_step']:.3f} ms per {n}-env step, "
        f"{fmt(mine['agent_steps_per_s'])} agent-steps/s)",
        f"  µs per agent-step, 1 thread, best of {len(result['rounds'])} rounds: default "
        f"{per_agent['default_us']:.3f} (num_envs={per_agent['default_num_envs']}; rounds "
        f"{spread(per_agent['default_us_rounds'])}), large {per_agent['large_us']:.3f} "
        f"(num_envs={n}; rounds {spread(per_agent['large_us_rounds'])}) "
        f"-> large/default {per_agent['ratio']:.2f}x{target}",
    ]


def large_pettingzoo(result: dict[str, Any], results_note: str | None) -> list[str]:
    """PettingZoo's timing of the large task (``suite.large_vs_pettingzoo``)."""
    pz = result["pettingzoo"]
    if "skipped" in pz:
        return [f"  PettingZoo skipped: {pz['skipped']}"]
    return [
        f"  PettingZoo: {pz['ms_per_env_step']:.1f} ms per env step "
        f"({pz['steps']} steps, {fmt(pz['agent_steps_per_s'])} agent-steps/s) "
        f"-> ours is {result['ratio']:,.0f}x faster{note(results_note)}"
    ]


def kernel_profile_started(num_envs: int, seconds: float) -> str:
    return f"kernel profile: {num_envs} envs, 1 thread, >= {seconds:g} s ..."


def kernel_profile(prof: dict[str, Any]) -> list[str]:
    """Shares of a step from a Box2D kernel's timers (``profiles.multiwalker_kernel_profile``)."""
    env_s = prof["env_s"]
    return [
        f"  {prof['us_per_env_step']:.1f} µs per env step (wall, env.step included); of the "
        f"kernel's per-env time: Box2D step {prof['physics_s'] / env_s:.1%}, lidar ray casts "
        f"{prof['lidar_s'] / env_s:.1%}, world rebuilds {prof['build_s'] / env_s:.1%}, "
        f"the rest of the kernel {prof['kernel_overhead']:.1%}",
        f"  whole native call beyond Box2D: {prof['call_overhead']:.1%}; Python side of "
        f"env.step: {prof['python_overhead']:.1%} of wall time",
        "",
    ]


def physics_comparison_started(hook: str) -> str:
    return f"physics comparison ({hook}) ..."


def physics_comparison(result: dict[str, Any]) -> list[str]:
    """The env / bare batch / per-env loop table (``multiant.compare_with_mujoco``)."""
    head = (
        f"{'num_envs':>9} {'threads':>7} {'env ms':>9} {'bare ms':>9} {'loop ms':>9} "
        f"{'overhead':>9} {'in-call':>8} {'env/loop':>9}"
    )
    lines = [
        "Multi-Ant vs bare mujoco.batch.Batch and a per-env MjData loop, "
        f"{result['num_envs']} envs:",
        head,
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['num_envs']:>9} {r['num_threads']:>7} {r['env_ms_per_step']:>9.3f} "
            f"{r['bare_ms_per_step']:>9.3f} {r['loop_ms_per_step']:>9.3f} "
            f"{100 * r['overhead']:>8.1f}% {100 * r['overhead_in_call']:>7.1f}% "
            f"{r['vs_loop']:>8.2f}x"
        )
    overhead, loop = result["overhead_target"], result["vs_loop_target"]
    lines.append(
        f"env overhead over bare physics (worst): {100 * result['worst_overhead']:.1f}% "
        f"(target < {100 * overhead:.0f}%: {met(result['overhead_target_met'])}); "
        f"timed inside env.step: {100 * result['worst_overhead_in_call']:.1f}% "
        f"({met(result['overhead_in_call_target_met'])})"
    )
    if result["vs_loop_1_thread"] is not None:
        lines.append(
            f"env / per-env loop at 1 thread (worst): {result['vs_loop_1_thread']:.2f}x "
            f"(target >= {loop:g}x: {met(result['vs_loop_target_met_1_thread'])})"
        )
    lines.append(
        f"env on threads / per-env loop (best): {result['vs_loop_best']:.2f}x "
        f"(target >= {loop:g}x: {met(result['vs_loop_target_met_best'])})"
    )
    return [*("  " + line for line in lines), ""]


def memory_started(options: Any) -> str:
    return (
        f"memory: {options.memory_num_envs} envs x {options.memory_steps} steps, "
        f"{max(options.num_threads)} thread(s) ..."
    )


def memory(mem: dict[str, Any]) -> list[str]:
    return [
        f"  {fmt(mem['env_steps'])} env steps in {mem['seconds']:.2f} s: RSS "
        f"{mem['rss_before_mib']:.1f} -> {mem['rss_after_mib']:.1f} MiB "
        f"(growth {mem['growth_mib']:+.2f} MiB, max {mem['max_growth_mib']:+.2f} MiB, "
        f"{mem['rss_source']})",
        "",
    ]


def written(path: str) -> str:
    return f"results written to {path}"
