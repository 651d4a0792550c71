"""Uniformly random actions, the floor every task's results are read against."""

from __future__ import annotations

from typing import Any

import numpy as np


class RandomPolicy:
    """Uniform random actions from the env's single action space, one per row."""

    def __init__(self, env: Any, seed: int = 0):
        self.space = env.single_action_space
        self.shape = (env.num_envs, env.num_agents)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if hasattr(self.space, "n"):
            return self.rng.integers(0, self.space.n, self.shape, dtype=np.int32)
        low, high = self.space.low, self.space.high
        return self.rng.uniform(low, high, (*self.shape, *self.space.shape)).astype(np.float32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""
