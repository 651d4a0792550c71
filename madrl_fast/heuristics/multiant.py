"""Multi-Ant baseline: an open-loop travelling-wave gait."""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast.envs.multiant import MultiAntConfig


class MultiAntGait:
    """Multi-Ant baseline: an open-loop periodic gait, phase-shifted sinusoids per leg.

    Leg ``i`` (direction ``α_i = 2π i/n + π/n``) at its env's step ``t`` applies
    ``hip = hip_amplitude · sin(φ)`` and ``ankle = ankle_amplitude · sin(φ + ankle_lag)`` with
    ``φ = 2π · frequency_hz · t · dt + wave · α_i``: a travelling wave around the body.  It
    ignores observations; each row keeps its own step count, restarted by ``reset(mask)``.  The
    defaults are the best of a small grid (frequency, amplitudes, lag, wave) by return: under the
    paper's gear-1 motors, torques within the box barely move the ant, so the control cost
    dominates and small amplitudes win.
    """

    def __init__(
        self,
        cfg: MultiAntConfig,
        num_envs: int,
        frequency_hz: float = 0.5,
        hip_amplitude: float = 0.5,
        ankle_amplitude: float = 0.5,
        ankle_lag: float = np.pi / 2,
        wave: float = -1.0,
    ):
        n = cfg.n_legs
        alpha = 2 * np.pi * np.arange(n) / n + np.pi / n
        self.offset = wave * alpha  # (n_legs,)
        self.omega = 2 * np.pi * frequency_hz * cfg.dt  # phase advance per env step
        self.amplitude = np.array([hip_amplitude, ankle_amplitude])
        self.lag = np.array([0.0, ankle_lag])
        self.t = np.zeros(num_envs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        phase = self.omega * self.t[:, None, None] + self.offset[None, :, None] + self.lag
        self.t += 1
        return (self.amplitude * np.sin(phase)).astype(np.float32)  # (num_envs, n_legs, 2)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restarts the gait of the rows in ``mask`` (all when None)."""
        if mask is None:
            self.t[:] = 0
        else:
            self.t[np.asarray(mask, bool)] = 0


def make_heuristic(env: Any, seed: int = 0, **options: Any) -> MultiAntGait:
    """Deterministic: ``seed`` is accepted for the common signature and unused."""
    return MultiAntGait(env.config, env.num_envs, **options)
