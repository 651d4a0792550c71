"""Helpers shared by the per-task env tests: action batches, seeded rollouts, trace equality."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def zeros(env) -> np.ndarray:
    """A batch of all-zero continuous actions, shaped (num_envs, num_agents, action_dim)."""
    return np.zeros((env.num_envs, env.num_agents, *env.single_action_space.shape), np.float32)


def random_actions(env, rng: np.random.Generator) -> np.ndarray:
    """A batch of uniform actions from the env's per-agent action space."""
    space = env.single_action_space
    batch = (env.num_envs, env.num_agents)
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(0, space.n, batch)
    return rng.uniform(space.low, space.high, batch + space.shape).astype(np.float32)


def rollout(env, steps: int, seed: int = 0) -> list[np.ndarray]:
    """Copies of every output of a reset(seed) and ``steps`` random steps drawn from seed."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs.copy()]
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(random_actions(env, rng))
        trace += [obs.copy(), rew.copy(), term.copy(), trunc.copy()]
    return trace


def traces_equal(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
