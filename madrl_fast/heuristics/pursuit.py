"""Pursuit heuristic (spec 1.8): step towards the nearest visible evader."""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast.envs.pursuit import NUM_ACTIONS, PursuitConfig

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


def make_heuristic(env: Any, seed: int = 0, **options: Any) -> PursuitHeuristic:
    return PursuitHeuristic(env.config, seed=seed, **options)
