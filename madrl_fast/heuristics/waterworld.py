"""Waterworld heuristic (spec 2.8): ray directions weighted by the sensed distances."""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast.envs.waterworld import WaterworldConfig


class WaterworldHeuristic:
    """Spec section 2.8: a sum of ray directions weighted by the sensed distances.

    ``a = -Σ D_obs u_k + Σ D_food u_k (x1.5 when touching food) - Σ D_poison u_k (x1.5 when
    touching poison) + ½ Σ D_pursuer u_k``, normalised to unit length per agent (zero stays
    zero).  As in REF the raw distances are the weights, so farther objects pull harder.
    ``ref_batch_norm`` reproduces REF dividing by the norm of the whole (n_agents, 2) batch of
    one env instead of each agent's own norm.

    With the v4 dynamics (the ``pettingzoo`` preset) the same rule reads v4's layout: the
    barrier channel is skipped and a reading ``d`` (projection over range, 1 when nothing is
    sensed) weighs ``d`` where something is sensed and 0 elsewhere, REF's weights up to the
    common range factor that the normalisation removes.
    """

    def __init__(self, cfg: WaterworldConfig, ref_batch_norm: bool = False):
        k = cfg.n_sensors
        angles = 2 * np.pi * np.arange(k) / k
        self.rays = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (K, 2)
        per_class = 2 if cfg.speed_features else 1  # food/poison/pursuer: distance (+ speed)
        self.v4 = cfg.dynamics == "v4"
        first = 2 * k if self.v4 else k  # v4: obstacle, then the barrier channel
        self.obstacle = slice(0, k)
        self.food = slice(first, first + k)
        self.poison = slice(first + per_class * k, first + (1 + per_class) * k)
        self.pursuer = slice(first + 2 * per_class * k, first + (1 + 2 * per_class) * k)
        self.flags = first + 3 * per_class * k
        self.ref_batch_norm = ref_batch_norm

    def _weights(self, obs: np.ndarray, channel: slice) -> np.ndarray:
        d = obs[..., channel]
        return np.where(d < 1.0, d, 0.0) if self.v4 else d

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float64)
        touch_food = np.where(obs[..., self.flags] > 0, 1.5, 1.0)[..., None]
        touch_poison = np.where(obs[..., self.flags + 1] > 0, 1.5, 1.0)[..., None]
        a = -self._weights(obs, self.obstacle) @ self.rays
        a += touch_food * (self._weights(obs, self.food) @ self.rays)
        a -= touch_poison * (self._weights(obs, self.poison) @ self.rays)
        a += 0.5 * (self._weights(obs, self.pursuer) @ self.rays)
        if self.ref_batch_norm:
            norm = np.sqrt((a**2).sum(axis=(-2, -1), keepdims=True))
        else:
            norm = np.linalg.norm(a, axis=-1, keepdims=True)
        return np.divide(a, norm, out=np.zeros_like(a), where=norm > 0).astype(np.float32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""


def make_heuristic(env: Any, seed: int = 0, **options: Any) -> WaterworldHeuristic:
    """Deterministic: ``seed`` is accepted for the common signature and unused."""
    return WaterworldHeuristic(env.config, **options)
