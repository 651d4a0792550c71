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
    """

    def __init__(self, cfg: WaterworldConfig, ref_batch_norm: bool = False):
        k = cfg.n_sensors
        angles = 2 * np.pi * np.arange(k) / k
        self.rays = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (K, 2)
        per_class = 2 if cfg.speed_features else 1  # food/poison/pursuer: distance (+ speed)
        self.obstacle = slice(0, k)
        self.food = slice(k, 2 * k)
        self.poison = slice((1 + per_class) * k, (2 + per_class) * k)
        self.pursuer = slice((1 + 2 * per_class) * k, (2 + 2 * per_class) * k)
        self.flags = (1 + 3 * per_class) * k
        self.ref_batch_norm = ref_batch_norm

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float64)
        touch_food = np.where(obs[..., self.flags] > 0, 1.5, 1.0)[..., None]
        touch_poison = np.where(obs[..., self.flags + 1] > 0, 1.5, 1.0)[..., None]
        a = -obs[..., self.obstacle] @ self.rays
        a += touch_food * (obs[..., self.food] @ self.rays)
        a -= touch_poison * (obs[..., self.poison] @ self.rays)
        a += 0.5 * (obs[..., self.pursuer] @ self.rays)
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
