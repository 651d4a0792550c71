"""The benchmark's timings: each function measures one thing and returns it as a dict.

Nothing here prints.  All actions are drawn before a timing starts (a bounded pool that the
timed loop cycles through) and warm-up steps are not timed.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import os
import resource
import time
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np

import madrl_fast

POOL_BYTES = 16 * 2**20  # the pre-drawn action batches stay below this...
POOL_BATCHES = 256  # ...and below this many; timing loops cycle through them
MIB = 2.0**20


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


def pool_size(batch_bytes: int) -> int:
    """How many action batches of ``batch_bytes`` the pre-drawn pool holds."""
    return max(1, min(POOL_BATCHES, POOL_BYTES // max(1, batch_bytes)))


def action_pool(env: Any, rng: np.random.Generator) -> list[np.ndarray]:
    """A bounded pool of (num_envs, n_agents, ...) batches for a vectorised env, drawn once."""
    one = draw_actions(env.single_action_space, (env.num_envs, env.num_agents), rng)
    pool = draw_actions(
        env.single_action_space, (pool_size(one.nbytes), env.num_envs, env.num_agents), rng
    )
    return list(pool)  # views made once: indexing inside the timed loop would cost a little


@contextlib.contextmanager
def stepping(
    env_id: str,
    preset: str,
    config: dict[str, Any],
    num_envs: int,
    num_threads: int,
    seed: int,
    **options: Any,
) -> Iterator[tuple[Any, Iterator[np.ndarray]]]:
    """Our env of ``env_id`` (reset, closed on exit) and an endless cycle of random actions."""
    with madrl_fast.make(
        env_id,
        num_envs=num_envs,
        num_threads=num_threads,
        seed=seed,
        preset=preset,
        **config,
        **options,
    ) as env:
        actions = itertools.cycle(action_pool(env, np.random.default_rng(seed)))
        env.reset(seed=seed)
        yield env, actions


def timed_calls(
    call: Callable[[], Any], seconds: float, warmup: int, min_calls: int = 1
) -> tuple[int, float]:
    """Calls ``call()`` ``warmup`` times untimed, then until at least ``min_calls`` calls and
    ``seconds`` have passed: (calls, elapsed seconds)."""
    for _ in range(warmup):
        call()
    calls, t0 = 0, time.perf_counter()
    while True:
        call()
        calls += 1
        elapsed = time.perf_counter() - t0
        if calls >= min_calls and elapsed >= seconds:
            return calls, elapsed


def step_for(
    env: Any, actions: Iterator[np.ndarray], seconds: float, chunk: int
) -> tuple[int, float]:
    """Steps ``env`` in chunks of ``chunk`` steps until ``seconds`` have passed: (steps, s)."""
    steps, t0 = 0, time.perf_counter()
    while True:
        for a in itertools.islice(actions, chunk):
            env.step(a)
        steps += chunk
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return steps, elapsed


def measure(
    env_id: str,
    preset: str,
    config: dict[str, Any],
    num_envs: int,
    num_threads: int,
    seconds: float,
    warmup: int,
    seed: int,
) -> dict[str, Any]:
    """Steps our env for at least ``seconds`` (after ``warmup`` untimed steps)."""
    with stepping(env_id, preset, config, num_envs, num_threads, seed) as (env, actions):
        t0 = time.perf_counter()
        for _ in range(max(1, warmup)):
            env.step(next(actions))
        per_step = (time.perf_counter() - t0) / max(1, warmup)
        # Read the clock about 50 times per run: rare enough to be free even at 1 env.
        chunk = int(min(10_000, max(1, seconds / 50 / max(per_step, 1e-9))))
        steps, elapsed = step_for(env, actions, seconds, chunk)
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


def measure_parallel_env(
    env: Any, seconds: float, warmup: int, seed: int, max_steps: int | None = None
) -> dict[str, Any]:
    """Steps a PettingZoo ``ParallelEnv`` for ``seconds`` (or ``max_steps``), resetting when
    every agent is done, then closes it; resets are timed, as our autoreset is."""
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    per_agent = {a: draw_actions(env.action_space(a), (1,), rng) for a in agents}
    k = pool_size(sum(x.nbytes for x in per_agent.values()))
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


def rss_bytes() -> tuple[int, str]:
    """Current resident set size (Linux /proc), else the peak from getrusage."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE"), "statm"
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "ru_maxrss"


def measure_memory(
    env_id: str,
    preset: str,
    config: dict[str, Any],
    num_envs: int,
    num_threads: int,
    steps: int,
    seed: int,
    samples: int = 10,
) -> dict[str, Any]:
    """RSS before and after ``steps`` batched steps (sampled along the way)."""
    with stepping(env_id, preset, config, num_envs, num_threads, seed) as (env, actions):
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
    return {
        "num_envs": num_envs,
        "num_threads": num_threads,
        "steps": steps,
        "env_steps": steps * num_envs,
        "seconds": elapsed,
        "rss_source": source,
        "rss_before_mib": before / MIB,
        "rss_after_mib": after / MIB,
        "growth_mib": (after - before) / MIB,
        "max_growth_mib": (max([after, *trace]) - before) / MIB,
        "rss_trace_mib": [x / MIB for x in trace],
    }
