"""Hand-crafted baseline policies, vectorised over batches of observations.

``make_policy(env, seed=0)`` returns a callable mapping a batch of observations
``(num_envs, n_agents, *obs_shape)`` to a batch of actions.  Stateful policies keep per-row state
and offer ``reset(mask)``; stateless ones accept ``reset`` as a no-op so callers need not care.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast.envs.pursuit import NUM_ACTIONS, PursuitConfig, PursuitEnv
from madrl_fast.envs.waterworld import WaterworldConfig, WaterworldEnv

# Pursuit action indices.
LEFT, RIGHT, UP, DOWN, STAY = range(NUM_ACTIONS)


def pursuit_evader_channel(obs: np.ndarray, cfg: PursuitConfig) -> np.ndarray:
    """Evader channel of Pursuit observations as ``(..., R, R)`` indexed [x, y], any layout."""
    r = cfg.obs_range
    if cfg.obs_layout == "vector":
        return obs[..., : 3 * r * r].reshape(*obs.shape[:-1], 3, r, r)[..., 2, :, :]
    if cfg.obs_layout == "image_xy":
        return obs[..., 2]
    return np.swapaxes(obs[..., 2], -1, -2)  # image_yx is [y, x, c]


class PursuitHeuristic:
    """Spec section 1.8: step towards the nearest visible evader, else act at random.

    The nearest evader cell is the one closest (Euclidean) to the window centre, ties broken by
    the first cell in row-major (x, y) order.  On the centre cell: STAY.  Otherwise the angle
    ``atan2(dy, dx)`` picks RIGHT for [-pi/4, pi/4), UP for [pi/4, 3pi/4), DOWN for
    [-3pi/4, -pi/4), LEFT otherwise.  ``ref_centre_quirk`` reproduces REF's centre of R/2 (not
    R//2) under true division, with which STAY never fires.
    """

    def __init__(self, cfg: PursuitConfig, seed: int = 0, ref_centre_quirk: bool = False):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        r = cfg.obs_range
        centre = r / 2 if ref_centre_quirk else r // 2
        wx, wy = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
        self._dx = (wx - centre).ravel().astype(np.float64)
        self._dy = (wy - centre).ravel().astype(np.float64)
        self._dist2 = self._dx**2 + self._dy**2

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        evaders = pursuit_evader_channel(np.asarray(obs), self.cfg)
        batch = evaders.shape[:-2]
        seen = evaders.reshape(*batch, -1) > 0
        dist = np.where(seen, self._dist2, np.inf)
        nearest = np.argmin(dist, axis=-1)  # first minimum = row-major tie break
        dx, dy = self._dx[nearest], self._dy[nearest]
        theta = np.arctan2(dy, dx)
        quarter = np.pi / 4
        actions = np.full(batch, LEFT, np.int32)
        actions[(theta >= -quarter) & (theta < quarter)] = RIGHT
        actions[(theta >= quarter) & (theta < 3 * quarter)] = UP
        actions[(theta >= -3 * quarter) & (theta < -quarter)] = DOWN
        actions[(dx == 0) & (dy == 0)] = STAY
        blind = ~seen.any(axis=-1)
        actions[blind] = self.rng.integers(0, NUM_ACTIONS, int(blind.sum()))
        return actions

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Stateless: nothing to reset."""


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


def make_policy(env: Any, seed: int = 0, **options: Any):
    """The task's heuristic policy for ``env``; ``options`` go to the policy class."""
    if isinstance(env, PursuitEnv):
        return PursuitHeuristic(env.config, seed=seed, **options)
    if isinstance(env, WaterworldEnv):
        return WaterworldHeuristic(env.config, **options)
    raise TypeError(f"no heuristic for {type(env).__name__}")
