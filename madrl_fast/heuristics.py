"""Hand-crafted baseline policies, vectorised over batches of observations.

``make_policy(env, seed=0)`` returns a callable mapping a batch of observations
``(num_envs, n_agents, *obs_shape)`` to a batch of actions.  Stateful policies keep per-row state
and offer ``reset(mask)``; stateless ones accept ``reset`` as a no-op so callers need not care.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast.envs.multiant import MultiAntConfig, MultiAntEnv
from madrl_fast.envs.multiwalker import MultiwalkerEnv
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


class MultiwalkerHeuristic:
    """Spec section 3.10: the single-walker gait controller applied to every walker.

    Per walker a phase machine over its 24 base observation values: *stay on one leg* (moving
    leg's hip to 1.1 and knee to -0.6, supporting knee bending towards 0.1), *put the other
    down* once the supporting hip is below 0.1 (moving hip and knee to 0.1), *push off* once
    the moving leg touches the ground (supporting knee to 1.0); the push-off ends, and the legs
    swap roles, when the supporting knee passes 0.88 or v_x exceeds 1.2 x 0.29 (the classic
    controller's transition).  PD terms ``0.9 (target - angle) - 0.25 speed`` (hips) and
    ``4 (target - angle) - 0.25 speed`` (knees) for non-zero targets, posture terms
    ``-(0.9 (0 - θ) - 1.5 ω)`` on both hips and ``-15 v_y`` on both knees (observation units),
    action ``clip(0.5 [hip0, knee0, hip1, knee1], -1, 1)``.

    The phase, moving leg and supporting-knee target persist between calls per row;
    ``reset(mask)`` restarts the rows of envs whose episode ended.  ``ref_stateless=True``
    reproduces REF: every call starts over in *stay on one leg* with leg 0 moving.

    In the ``paper`` preset the persistent controller does not walk: REF's zero-action reset
    step leaves each walker crouched on both feet, so the first call goes straight to *push off*
    without a swing, and the supporting knee's motor cannot straighten the loaded knee; the
    legs swap with the new supporting foot ahead of the hip, *stay on one leg* waits for that
    hip to drop below 0.1, and the walker tips backwards.  REF's engine (Box2D 2.3) lets that
    knee overshoot its upper limit in the first step, which throws its walkers forward; Box2D
    2.4 keeps the spec's limits.  ``ref_stateless=True`` carries the package forward there.
    """

    STAY, PUT_DOWN, PUSH_OFF = range(3)
    SPEED = 0.29
    SUPPORT_KNEE = 0.1

    def __init__(self, num_envs: int, n_agents: int, ref_stateless: bool = False):
        self.shape = (num_envs, n_agents)
        self.ref_stateless = ref_stateless
        self.phase = np.zeros(self.shape, np.int64)
        self.moving = np.zeros(self.shape, np.int64)
        self.knee = np.full(self.shape, self.SUPPORT_KNEE)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restarts the phase machine of every walker of the envs in ``mask`` (all if None)."""
        rows = slice(None) if mask is None else np.asarray(mask, bool)
        self.phase[rows] = self.STAY
        self.moving[rows] = 0
        self.knee[rows] = self.SUPPORT_KNEE

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        s = np.asarray(obs, np.float64)[..., :24]
        if s.shape[:-1] != self.shape:
            raise ValueError(f"obs must have leading shape {self.shape}, got {s.shape[:-1]}")
        if self.ref_stateless:
            self.reset()
        phase, moving, knee = self.phase, self.moving, self.knee
        support = 1 - moving

        def leg(base: int, which: np.ndarray) -> np.ndarray:  # obs of the given leg
            return np.take_along_axis(s, (4 + 5 * which + base)[..., None], -1)[..., 0]

        hip_t = np.zeros((*self.shape, 2))  # targets per leg; 0 = none (as REF's falsy check)
        knee_t = np.zeros((*self.shape, 2))
        vx = s[..., 2]
        # Stay on one leg.
        stay = phase == self.STAY
        knee[stay] = np.minimum(knee[stay] + 0.03 + 0.03 * (vx[stay] > self.SPEED), 0.1)
        self._set(hip_t, stay, moving, 1.1)
        self._set(knee_t, stay, moving, -0.6)
        self._set(knee_t, stay, support, knee)
        phase[stay & (leg(0, support) < 0.10)] = self.PUT_DOWN
        # Put the other leg down.
        down = phase == self.PUT_DOWN
        self._set(hip_t, down, moving, 0.1)
        self._set(knee_t, down, moving, self.SUPPORT_KNEE)
        self._set(knee_t, down, support, knee)
        touched = down & (leg(4, moving) > 0)
        knee[touched] = np.minimum(leg(2, moving)[touched], self.SUPPORT_KNEE)
        phase[touched] = self.PUSH_OFF
        # Push off.
        push = phase == self.PUSH_OFF
        self._set(knee_t, push, moving, knee)
        self._set(knee_t, push, support, 1.0)
        swap = push & ((leg(2, support) > 0.88) | (vx > 1.2 * self.SPEED))
        phase[swap] = self.STAY
        moving[swap] = 1 - moving[swap]

        hip_angle, hip_speed = s[..., [4, 9]], s[..., [5, 10]]
        knee_angle, knee_speed = s[..., [6, 11]], s[..., [7, 12]]
        hip = np.where(hip_t != 0, 0.9 * (hip_t - hip_angle) - 0.25 * hip_speed, 0.0)
        knee_a = np.where(knee_t != 0, 4.0 * (knee_t - knee_angle) - 0.25 * knee_speed, 0.0)
        hip -= (0.9 * (0.0 - s[..., 0]) - 1.5 * s[..., 1])[..., None]
        knee_a -= (15.0 * s[..., 3])[..., None]
        action = np.stack([hip[..., 0], knee_a[..., 0], hip[..., 1], knee_a[..., 1]], -1)
        return np.clip(0.5 * action, -1.0, 1.0).astype(np.float32)

    @staticmethod
    def _set(targets: np.ndarray, rows: np.ndarray, which: np.ndarray, value) -> None:
        """targets[r, which[r]] = value[r] (or the scalar) for the rows in ``rows``."""
        value = np.broadcast_to(value, rows.shape)
        idx = np.nonzero(rows)
        targets[(*idx, which[idx])] = value[idx]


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


def make_policy(env: Any, seed: int = 0, **options: Any):
    """The task's heuristic policy for ``env``; ``options`` go to the policy class."""
    if isinstance(env, PursuitEnv):
        return PursuitHeuristic(env.config, seed=seed, **options)
    if isinstance(env, WaterworldEnv):
        return WaterworldHeuristic(env.config, **options)
    if isinstance(env, MultiwalkerEnv):
        return MultiwalkerHeuristic(env.num_envs, env.num_agents, **options)
    if isinstance(env, MultiAntEnv):
        return MultiAntGait(env.config, env.num_envs, **options)
    raise TypeError(f"no heuristic for {type(env).__name__}")
