"""What a sample source hands a learner: a filled rollout buffer and what goes with it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from madrl_fast.rollout import RolloutBuffer


class EpisodeStats:
    """Statistics of the episodes that complete during one rollout (``collect``'s ``on_step``).

    ``row()`` gives the runner's episode columns: the count, and the means over those episodes
    of the team return (``global_return``), the per-agent local return and the per-agent return
    under the training reward (NaN when no episode completed)."""

    def __init__(self) -> None:
        self.global_returns: list[float] = []
        self.local_returns: list[float] = []
        self.returns: list[float] = []
        self.ends: list[tuple[int, int]] = []
        """(step, env) of each episode, in the lists' order (sources that merge several)."""

    def __call__(self, t: int, info: dict[str, Any]) -> None:
        done = info["_episode"]  # (E,) bool; info arrays are views valid only now
        if done.any():
            self.ends += [(t, int(e)) for e in np.flatnonzero(done)]
            episode = info["episode"]
            self.global_returns += episode["global_return"][done].tolist()
            self.local_returns += episode["local_return"][done].mean(axis=1).tolist()
            self.returns += episode["return"][done].mean(axis=1).tolist()

    @staticmethod
    def _mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    def row(self) -> dict[str, Any]:
        return {
            "episodes": len(self.global_returns),
            "global_return": self._mean(self.global_returns),
            "local_return": self._mean(self.local_returns),
            "return": self._mean(self.returns),
        }


@dataclass
class Batch:
    """``T`` steps of every env, as collected by the bound actor.

    ``buffer`` belongs to the source and is overwritten by its next ``collect``.
    """

    buffer: RolloutBuffer
    time_index: np.ndarray
    """(T, E) int64: each row's time step within its episode (episodes span batches)."""
    carry: dict[str, torch.Tensor] | None
    """The recurrent actor's carry at row 0 (None for a feed-forward actor)."""
    episodes: dict[str, Any]
    """``EpisodeStats.row()`` of the episodes that ended in the batch."""
    sample_seconds: float
    """Wall time of the collection (policy inference and env steps)."""
    global_returns: list[float]
    """The team return of each episode that ended in the batch, in the order they ended."""
    source_metrics: dict[str, Any] = field(default_factory=dict)
    """Columns the source adds to the iteration's metrics row (its ``metric_fields``)."""
    episode_stats: EpisodeStats | None = None
    """The per-episode values behind ``episodes`` (a source merging workers' batches)."""

    @property
    def agent_steps(self) -> int:
        b = self.buffer
        return b.T * b.num_envs * b.n_agents
