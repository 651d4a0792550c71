"""Helpers shared by the env tests: the registry's test cases, action batches, seeded rollouts,
trace and state equality."""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from madrl_fast import registry


def missing_requirements(spec: registry.TaskSpec) -> list[str]:
    """The packages of ``spec.requires`` that this interpreter cannot import."""
    return [name for name in spec.requires if importlib.util.find_spec(name) is None]


def requirement_marks(spec: registry.TaskSpec) -> list[Any]:
    """A skip mark, with the reason, for a task whose optional packages are missing."""
    missing = missing_requirements(spec)
    if not missing:
        return []
    return [pytest.mark.skip(reason=f"task {spec.id!r} needs {', '.join(missing)}")]


def task_params(predicate=lambda spec: True) -> list[Any]:
    """One ``pytest.param(task_id)`` per registered task that ``predicate`` accepts."""
    return [
        pytest.param(spec.id, id=spec.id, marks=requirement_marks(spec))
        for spec in registry.TASKS.values()
        if predicate(spec)
    ]


def config_params() -> list[Any]:
    """One ``pytest.param(task_id, config)`` per registered task and entry of its
    ``test_configs``; ids read ``task-preset`` (``task-preset-i`` where a preset repeats)."""
    params = []
    for spec in registry.TASKS.values():
        presets = [config.get("preset", "default") for config in spec.test_configs]
        for i, (preset, config) in enumerate(zip(presets, spec.test_configs, strict=True)):
            name = f"{spec.id}-{preset}" + (f"-{i}" if presets.count(preset) > 1 else "")
            params.append(
                pytest.param(spec.id, dict(config), id=name, marks=requirement_marks(spec))
            )
    return params


def zeros(env) -> np.ndarray:
    """A batch of all-zero continuous actions, shaped (num_envs, num_agents, action_dim)."""
    return np.zeros((env.num_envs, env.num_agents, *env.single_action_space.shape), np.float32)


def noop_actions(env) -> np.ndarray:
    """A batch of the task's no-op action (``env.noop_action``) for every agent of every env."""
    space = env.single_action_space
    dtype = np.int64 if isinstance(space, gym.spaces.Discrete) else np.float32
    noop = np.asarray(env.noop_action, dtype)
    return np.broadcast_to(noop, (env.num_envs, env.num_agents, *noop.shape)).copy()


def random_actions(env, rng: np.random.Generator) -> np.ndarray:
    """A batch of uniform actions from the env's per-agent action space."""
    space = env.single_action_space
    batch = (env.num_envs, env.num_agents)
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(0, space.n, batch)
    return rng.uniform(space.low, space.high, batch + space.shape).astype(np.float32)


def rollout(env, steps: int, seed: int = 0) -> list[np.ndarray]:
    """Copies of every output of a reset(seed) and ``steps`` random steps drawn from seed: the
    observations, rewards and flags, and where an episode ended its final observations and
    returns."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs.copy()]
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(random_actions(env, rng))
        done = info["_final_obs"]
        trace += [obs.copy(), rew.copy(), term.copy(), trunc.copy()]
        trace += [info["final_obs"][done], info["episode"]["return"][done]]  # (copies)
    return trace


def traces_equal(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def states_equal(a: Any, b: Any) -> bool:
    """Whether two state dataclasses (``env.get_state(i)``) hold equal values in every field."""
    assert type(a) is type(b) and dataclasses.is_dataclass(a)
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
    )
