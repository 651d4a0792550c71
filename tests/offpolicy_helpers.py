"""Shared pieces of the replay, PS-DQN and PS-DDPG tests: a hand-made rollout and run configs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from madrl_fast import train
from madrl_fast.rollout import RolloutBuffer
from madrl_fast.runner import RunConfig
from madrl_fast.runner.metrics import read_metrics
from madrl_fast.sources.batch import Batch

# Columns that depend on the clock, not on the computation.
TIMING_COLUMNS = {
    "wall_time_s",
    "agent_steps_per_s",
    "sample_agent_steps_per_s",
    "env_steps_per_s",
    "gradient_steps_per_s",
}


def hand_rollout(action_shape: tuple[int, ...] = ()) -> RolloutBuffer:
    """T = 3 steps of E = 2 envs with A = 2 agents, one-number observations ``100 t + 10 e + a``
    (``last_obs``: t = 3).  Env 1 is truncated at t = 0 (``final_obs`` 901, 902 = 900 + 1 + a),
    env 0 terminates at t = 2 (``final_obs`` 800, 801); rewards ``t + e / 10 + a / 100``."""
    dtype = np.int64 if action_shape == () else np.float32
    buf = RolloutBuffer(3, 2, 2, (1,), action_shape, dtype)
    t, e, a = np.meshgrid(np.arange(3), np.arange(2), np.arange(2), indexing="ij")
    buf.obs[..., 0] = 100 * t + 10 * e + a
    buf.last_obs[..., 0] = 300 + 10 * np.arange(2)[:, None] + np.arange(2)
    buf.rewards[:] = t + e / 10 + a / 100
    buf.actions[:] = a if action_shape == () else np.full((*a.shape, *action_shape), 0.5)
    buf.truncated[0, 1] = True
    buf.terminated[2, 0] = True
    buf.final_mask[0, 1] = buf.final_mask[2, 0] = True
    buf.final_obs[0, 1, :, 0] = [901, 902]
    buf.final_obs[2, 0, :, 0] = [800, 801]
    return buf


# The true next observation of each (t, e, a) row of hand_rollout.
HAND_NEXT = np.array(
    [
        [[100, 101], [901, 902]],  # env 1 truncated: its final_obs, not obs[1, 1] = 110
        [[200, 201], [210, 211]],
        [[800, 801], [310, 311]],  # env 0 terminated: final_obs, not last_obs; env 1: last_obs
    ],
    np.float32,
)
HAND_TERMINATED = np.array([[[0, 0], [0, 0]], [[0, 0], [0, 0]], [[1, 1], [0, 0]]], bool)


def batch_of(buffer: RolloutBuffer) -> Batch:
    """A ``Batch`` around a hand-made rollout (no episode statistics)."""
    return Batch(buffer, np.zeros((buffer.T, buffer.num_envs), np.int64), None, {}, 0.1, [])


def params_of(net: torch.nn.Module) -> list[torch.Tensor]:
    """Copies of a network's parameters, to compare after an update."""
    return [p.detach().clone() for p in net.parameters()]


def resume_config(run_dir: Path, iterations: int = 4) -> tuple[RunConfig, None]:
    """The configs that resume the tiny run in ``run_dir`` up to ``iterations``."""
    return RunConfig(resume=str(run_dir), iterations=iterations, eval_episodes=3), None


def run_quiet(config: tuple[RunConfig, Any], capsys: pytest.CaptureFixture) -> dict[str, Any]:
    result = train.train(*config)
    capsys.readouterr()
    return result


def metric_rows(run_dir: Path) -> list[dict[str, Any]]:
    """metrics.csv without the clock columns, NaN as None (NaN is unequal to itself)."""
    rows = read_metrics(run_dir / "metrics.csv")
    return [
        {k: None if v != v else v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows
    ]
