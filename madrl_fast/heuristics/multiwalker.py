"""Multi-Walker heuristic (spec 3.10): the single-walker gait controller on every walker."""

from __future__ import annotations

from typing import Any

import numpy as np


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


def make_heuristic(env: Any, seed: int = 0, **options: Any) -> MultiwalkerHeuristic:
    """Deterministic: ``seed`` is accepted for the common signature and unused."""
    return MultiwalkerHeuristic(env.num_envs, env.num_agents, **options)
