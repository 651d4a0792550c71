"""Multi-Ant's physics comparison, run by ``python -m madrl_fast.bench multiant``
(:func:`compare_with_mujoco`, named as ``BenchSpec.physics_comparison`` in the registry).

Importing this module imports MuJoCo; the benchmark imports it only for this comparison.
Nothing here prints (``madrl_fast.bench.report`` formats the result).

For each ``num_envs >= 64`` of the sweep (64 if none) and each thread count, three timings of
the same model, the same random actions and the same ``frame_skip`` substeps plus forward pass
(each the best of three rounds, interleaved, so that a shared machine's load hits all alike):

* ``env``: :class:`~madrl_fast.envs.multiant.MultiAntEnv` (validation, physics, observations,
  noise, reward, termination, autoreset);
* ``bare``: ``mujoco.batch.Batch`` alone: write ``ctrl``, ``step`` — the physics floor; the env's
  overhead is ``1 − t_bare / t_env`` of its step time (target < 20 %), and, immune to load
  changes between the timings, ``1 −`` the share of ``env.step`` spent in its ``batch.step``
  ("in-call");
* ``loop``: what a Gymnasium-style wrapper does, one ``MjData`` per env stepped in a Python loop
  with ``mj_step`` + ``mj_forward`` and per-env numpy for observation, reward and reset (a
  generous version: one gather per env rather than a concatenation per leg).  It runs on one
  thread whatever the thread count; the target is env >= 5x its agent-steps/s.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

import madrl_fast
from madrl_fast import registry
from madrl_fast.bench.measure import timed_calls
from madrl_fast.envs.mujoco_gl import Batch, mujoco
from madrl_fast.envs.multiant import FORWARD_STAGE, OBS_DIM, observation_tables

OVERHEAD_TARGET = 0.20
LOOP_RATIO_TARGET = 5.0


def _action_pool(num_envs: int, n_legs: int, seed: int, k: int = 16) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, (num_envs, n_legs, 2)).astype(np.float32) for _ in range(k)]


def _make_env_step(config: dict, num_envs: int, threads: int, seed: int):
    """The env, a step function, and ``[seconds in env.step, seconds in its batch.step]``:
    the second share is timed inside the same calls, so no load change between runs skews it."""
    env = madrl_fast.make("multiant", num_envs=num_envs, num_threads=threads, seed=seed, **config)
    actions = itertools.cycle(_action_pool(num_envs, env.num_agents, seed))
    clock = [0.0, 0.0]
    physics = env.batch.step

    def timed_physics(*args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter()
        physics(*args, **kwargs)
        clock[1] += time.perf_counter() - t0

    env.batch.step = timed_physics  # an instance attribute: shadows the method for this env

    def step() -> None:
        t0 = time.perf_counter()
        env.step(next(actions))
        clock[0] += time.perf_counter() - t0

    return env, step, clock


def _make_bare_step(model, cfg, num_envs: int, threads: int, seed: int):
    batch = Batch(model, num_envs, threads)
    batch.reset()
    ctrl = batch.bind("ctrl")
    actions = itertools.cycle(_action_pool(num_envs, cfg.n_legs, seed))

    def step() -> None:
        ctrl[:] = next(actions).reshape(num_envs, -1)
        batch.step(nstep=cfg.frame_skip, stage=FORWARD_STAGE)

    return batch, step


class LoopMultiAnt:
    """The per-env ``MjData`` loop: the same task, one simulation at a time."""

    def __init__(self, model, tables, cfg, num_envs: int, seed: int) -> None:
        self.model, self.cfg, self.torso = model, cfg, tables.torso_body
        self.data = [mujoco.MjData(model) for _ in range(num_envs)]
        self.rng = np.random.default_rng(seed)
        self.index, self.std = observation_tables(tables, model.nq, model.nv, cfg)
        self.obs = np.zeros((num_envs, cfg.n_legs, OBS_DIM), np.float32)
        self.rewards = np.zeros((num_envs, cfg.n_legs), np.float32)
        self.steps = np.zeros(num_envs, int)
        for e in range(num_envs):
            self._reset(e)

    def _observe(self, e: int) -> None:
        d = self.data[e]
        src = np.concatenate([d.qpos, d.qvel, np.clip(d.cfrc_ext, -1, 1).ravel()])
        self.obs[e] = src[self.index] + self.std * self.rng.standard_normal(self.index.shape)

    def _reset(self, e: int) -> None:
        m, d, cfg = self.model, self.data[e], self.cfg
        mujoco.mj_resetData(m, d)
        d.qpos[:] = m.qpos0 + self.rng.uniform(-cfg.reset_qpos_noise, cfg.reset_qpos_noise, m.nq)
        d.qvel[:] = cfg.reset_qvel_noise * self.rng.standard_normal(m.nv)
        mujoco.mj_forward(m, d)
        self.steps[e] = 0
        self._observe(e)

    def step(self, actions: np.ndarray) -> None:
        m, cfg = self.model, self.cfg
        for e, d in enumerate(self.data):
            a = actions[e]
            x_before = d.subtree_com[self.torso, 0]
            d.ctrl[:] = a.ravel()
            mujoco.mj_step(m, d, nstep=cfg.frame_skip)
            mujoco.mj_forward(m, d)
            wrenches = np.clip(d.cfrc_ext, -1, 1)
            self.rewards[e] = (
                (d.subtree_com[self.torso, 0] - x_before) / cfg.dt
                - cfg.ctrl_cost * float(np.square(a).sum())
                - cfg.contact_cost * float(np.square(wrenches).sum())
                + cfg.survive_reward
            )
            self.steps[e] += 1
            z = d.qpos[2]
            healthy = np.isfinite(d.qpos).all() and cfg.healthy_z_min <= z <= cfg.healthy_z_max
            if not healthy or self.steps[e] >= cfg.max_cycles:
                self._reset(e)
            else:
                self._observe(e)


def _best_ms(steppers: dict, seconds: float, warmup: int, rounds: int) -> dict[str, float]:
    """ms per call of each stepper: the best of ``rounds`` interleaved timings.  On a shared
    machine the load changes from second to second; interleaving exposes every stepper to the
    same load, and the best round is the one least disturbed by it."""
    best = dict.fromkeys(steppers, float("inf"))
    for k in range(rounds):
        for name, step in steppers.items():
            steps, elapsed = timed_calls(step, seconds / rounds, warmup if k == 0 else 1)
            best[name] = min(best[name], elapsed / steps * 1e3)
    return best


def measure(
    config: dict[str, Any],
    num_envs_list: list[int],
    threads_list: list[int],
    seconds: float,
    warmup: int,
    seed: int,
    rounds: int = 3,
) -> list[dict[str, Any]]:
    """The env / bare batch / per-env loop table, one row per (num_envs, num_threads)."""
    with madrl_fast.make("multiant", seed=seed, **config) as probe:
        model, tables, cfg = probe.model, probe.tables, probe.config
    rows = []
    for n in num_envs_list:
        loop = LoopMultiAnt(model, tables, cfg, n, seed)
        loop_actions = itertools.cycle(_action_pool(n, cfg.n_legs, seed))
        per_agent_step = 1e3 / (n * cfg.n_legs)  # ms per step -> agent-steps/s
        for t in threads_list:
            env, env_step, clock = _make_env_step(config, n, t, seed)
            _, bare_step = _make_bare_step(model, cfg, n, t, seed)
            steppers = {"env": env_step, "bare": bare_step}
            if t == threads_list[0]:  # the loop is one thread whatever t is: timed once
                steppers["loop"] = lambda loop=loop, acts=loop_actions: loop.step(next(acts))
            ms = _best_ms(steppers, seconds, warmup, rounds)
            env.close()
            loop_ms = ms.get("loop", rows[-1]["loop_ms_per_step"] if rows else None)
            rows.append(
                {
                    "num_envs": n,
                    "num_threads": t,
                    "env_ms_per_step": ms["env"],
                    "bare_ms_per_step": ms["bare"],
                    "loop_ms_per_step": loop_ms,
                    "env_agent_steps_per_s": per_agent_step / ms["env"] * 1e3,
                    "bare_agent_steps_per_s": per_agent_step / ms["bare"] * 1e3,
                    "loop_agent_steps_per_s": per_agent_step / loop_ms * 1e3,
                    "overhead": 1.0 - ms["bare"] / ms["env"],
                    "overhead_in_call": 1.0 - clock[1] / clock[0],
                    "vs_loop": loop_ms / ms["env"],
                }
            )
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Targets: worst overhead at num_envs >= 64; env/loop at one thread (the loop's own thread
    count) and at the best thread count."""
    one = [r["vs_loop"] for r in rows if r["num_threads"] == 1]
    out = {
        "overhead_target": OVERHEAD_TARGET,
        "vs_loop_target": LOOP_RATIO_TARGET,
        "worst_overhead": max(r["overhead"] for r in rows),
        "worst_overhead_in_call": max(r["overhead_in_call"] for r in rows),
        "vs_loop_1_thread": min(one) if one else None,
        "vs_loop_best": max(r["vs_loop"] for r in rows),
    }
    out["overhead_target_met"] = out["worst_overhead"] < OVERHEAD_TARGET
    out["overhead_in_call_target_met"] = out["worst_overhead_in_call"] < OVERHEAD_TARGET
    out["vs_loop_target_met_1_thread"] = one != [] and min(one) >= LOOP_RATIO_TARGET
    out["vs_loop_target_met_best"] = out["vs_loop_best"] >= LOOP_RATIO_TARGET
    return out


def compare_with_mujoco(options: Any) -> dict[str, Any]:
    """Multi-Ant's default bench config against bare ``mujoco.batch.Batch`` stepping and a
    per-env ``MjData`` loop, for the benchmark's ``num_envs`` >= 64 (64 if none) and each of
    its ``num_threads`` (``options``: a :class:`madrl_fast.bench.cli.BenchOptions`)."""
    sizes = [n for n in options.num_envs if n >= 64] or [64]
    rows = measure(
        registry.task("multiant").bench.default_config,
        sizes,
        options.num_threads,
        options.seconds,
        min(options.warmup, 5),
        options.seed,
    )
    return {"num_envs": sizes, "rows": rows, **summary(rows)}
