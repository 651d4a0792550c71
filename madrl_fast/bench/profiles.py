"""Kernel profiles: where a step's time goes, read from a kernel's own timers.

A task names its profile as ``BenchSpec.kernel_profile`` in :mod:`madrl_fast.registry`; the
benchmark calls it as ``(env_id, preset, config, num_envs, seconds, seed) -> dict``.
"""

from __future__ import annotations

from typing import Any

from madrl_fast.bench.measure import step_for, stepping


def multiwalker_kernel_profile(
    env_id: str, preset: str, config: dict[str, Any], num_envs: int, seconds: float, seed: int
) -> dict[str, Any]:
    """Random actions on one thread with the kernel's timers on: where a step's time goes
    (Box2D stepping, lidar ray casts, world rebuilds at autoresets, the rest of the kernel,
    and the Python side of ``env.step``)."""
    with stepping(env_id, preset, config, num_envs, 1, seed, profile=True) as (env, actions):
        for _ in range(20):
            env.step(next(actions))
        env.profile(clear=True)
        steps, wall = step_for(env, actions, seconds, 10)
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
