"""Multi-Walker heuristic: the single-walker gait controller on every walker.

Two sets of gait constants (:class:`GaitParams`):

* ``"classic"`` -- spec section 3.10's (the classic BipedalWalker controller's) constants;
  with ``ref_stateless=True`` the controller is exactly REF's.
* ``"box2d24"`` (the default) -- the same phase machine with constants tuned for the Box2D 2.4
  engine this package links, plus two rules: the moving leg must have swung forward before it is
  put down, and the hull's target pitch follows the speed.

Why the classic constants fail here (``paper`` preset): REF's zero-action reset step leaves each
walker crouched on both feet, knees bent to -0.14 rad (just below the -0.1 limit), so the
controller's first call runs *stay* -> *put down* -> *push off* at once: the moving knee is bent
with the full torque while the supporting knee is to straighten the loaded leg.  Box2D 2.4 holds
that knee at its limit and both knees fold (to about -0.88 rad); the legs swap with the new
supporting foot ahead of the hip, *stay on one leg* waits for that hip to drop below 0.1, and the
walker tips backwards.  Box2D 2.3 (REF's engine, PettingZoo's wheel) lets the same knee overshoot
its limit by 0.3-0.8 rad, which throws REF's walkers forward into their first step.  The
controller cannot get that step from this engine, so ``"box2d24"`` walks differently: straighter
supporting knees (target 0.8 in the observation's "+1" knee coordinates rather than 0.1, so the
loaded knee never has to come out of a deep bend), a shorter swing (hip 0.7) that must pass hip
0.2 before the leg is put down, a slower target speed, stiffer hips and hull posture, and a hull
pitch target ``lean_per_speed · (v_x - lean_speed)`` that keeps the pace from running away.
The constants came from a random and then a local search on the ``paper`` preset's return
(seed 0's episodes), rounded; ``python -m madrl_fast.demo multiwalker --preset paper`` gives
11.3 +- 4.3 against random play's -49.2 +- 2.6 (classic constants -68.2 +- 2.4), and the
``pettingzoo`` preset -84.4 +- 1.0 (classic -90.3 +- 2.8, random -100.3 +- 2.7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class GaitParams:
    """Constants of the gait's phase machine, PD terms and posture terms (observation units:
    knee angles are the observation's "+1 shifted" ones, speeds the observation's scaled ones).

    A target of exactly 0 means "no target" (REF's falsy check), as in spec section 3.10.
    """

    speed: float = 0.29
    """Target v_x (obs 2): above it the supporting knee's target rises twice as fast."""
    support_knee: float = 0.1
    """Highest supporting-knee target (the classic SUPPORT_KNEE_ANGLE)."""
    knee_rate: float = 0.03
    """Rise of the supporting-knee target per call in *stay on one leg*."""
    swing_hip: float = 1.1
    """Moving hip's target in *stay on one leg*."""
    swing_knee: float = -0.6
    """Moving knee's target in *stay on one leg*."""
    behind: float = 0.1
    """*Stay on one leg* ends once the supporting hip is below this..."""
    swung: float = -np.inf
    """... and the moving hip above this (the classic controller: no condition)."""
    down_hip: float = 0.1
    """Moving hip's target in *put the other down*."""
    down_knee: float = 0.1
    """Moving knee's target in *put the other down*."""
    push_knee: float = 1.0
    """Supporting knee's target in *push off*."""
    swap_knee: float = 0.88
    """*Push off* ends once the supporting knee is above this, or v_x above ..."""
    swap_speed: float = 1.2
    """... this times ``speed``."""
    hip_gain: float = 0.9
    knee_gain: float = 4.0
    joint_damping: float = 0.25
    """PD term ``gain · (target - angle) - joint_damping · speed`` per joint with a target."""
    pitch_gain: float = 0.9
    pitch_damping: float = 1.5
    """Both hips get ``-(pitch_gain · (pitch target - θ) - pitch_damping · ω)``."""
    lean_per_speed: float = 0.0
    lean_speed: float = 0.0
    """Pitch target ``lean_per_speed · (v_x - lean_speed)`` (the classic controller: 0)."""
    lift_damping: float = 15.0
    """Both knees get ``-lift_damping · v_y``."""
    action_scale: float = 0.5
    """Action ``clip(action_scale · [hip0, knee0, hip1, knee1], -1, 1)``."""


GAITS: dict[str, GaitParams] = {
    "classic": GaitParams(),
    "box2d24": GaitParams(
        speed=0.18,
        support_knee=0.8,
        swing_hip=0.7,
        swung=0.2,
        down_hip=0.12,
        down_knee=0.2,
        hip_gain=1.6,
        pitch_gain=2.0,
        pitch_damping=2.0,
        lean_per_speed=-0.25,
        lean_speed=0.2,
    ),
}


class MultiwalkerHeuristic:
    """The single-walker gait controller applied to every walker (spec section 3.10).

    Per walker a phase machine over its 24 base observation values: *stay on one leg* (moving
    leg's hip to ``swing_hip`` and knee to ``swing_knee``, supporting knee's target rising by
    ``knee_rate`` per call up to ``support_knee``), *put the other down* once the supporting hip
    is below ``behind`` and the moving hip above ``swung`` (moving hip to ``down_hip``, knee to
    ``down_knee``), *push off* once the moving leg touches the ground (moving knee held at
    ``min(its angle, support_knee)``, supporting knee to ``push_knee``); the push-off ends, and
    the legs swap roles, when the supporting knee passes ``swap_knee`` or v_x exceeds
    ``swap_speed · speed``.  PD and posture terms as :class:`GaitParams` describes.

    Args:
        num_envs, n_agents: the batch's leading shape.
        gait: a name in :data:`GAITS` or a :class:`GaitParams`; default ``"box2d24"``, or
            ``"classic"`` with ``ref_stateless``.
        ref_stateless: REF's controller (spec 3.10): every call starts over in *stay on one leg*
            with leg 0 moving.  Otherwise the phase, moving leg and supporting-knee target
            persist between calls per row, and ``reset(mask)`` restarts the rows of envs whose
            episode ended.
    """

    STAY, PUT_DOWN, PUSH_OFF = range(3)

    def __init__(
        self,
        num_envs: int,
        n_agents: int,
        gait: str | GaitParams | None = None,
        ref_stateless: bool = False,
    ):
        if gait is None:
            gait = "classic" if ref_stateless else "box2d24"
        if isinstance(gait, str):
            if gait not in GAITS:
                raise ValueError(f"gait must be one of {sorted(GAITS)}, got {gait!r}")
            gait = GAITS[gait]
        if not isinstance(gait, GaitParams):
            raise TypeError(f"gait must be a str or a GaitParams, got {type(gait).__name__}")
        self.gait = gait
        self.shape = (num_envs, n_agents)
        self.ref_stateless = ref_stateless
        self.phase = np.zeros(self.shape, np.int64)
        self.moving = np.zeros(self.shape, np.int64)
        self.knee = np.full(self.shape, gait.support_knee)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restarts the phase machine of every walker of the envs in ``mask`` (all if None)."""
        rows = slice(None) if mask is None else np.asarray(mask, bool)
        self.phase[rows] = self.STAY
        self.moving[rows] = 0
        self.knee[rows] = self.gait.support_knee

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        s = np.asarray(obs, np.float64)[..., :24]
        if s.shape[:-1] != self.shape:
            raise ValueError(f"obs must have leading shape {self.shape}, got {s.shape[:-1]}")
        if self.ref_stateless:
            self.reset()
        g = self.gait
        phase, moving, knee = self.phase, self.moving, self.knee
        support = 1 - moving

        def leg(base: int, which: np.ndarray) -> np.ndarray:  # obs of the given leg
            return np.take_along_axis(s, (4 + 5 * which + base)[..., None], -1)[..., 0]

        hip_t = np.zeros((*self.shape, 2))  # targets per leg; 0 = none (as REF's falsy check)
        knee_t = np.zeros((*self.shape, 2))
        vx = s[..., 2]
        # Stay on one leg.
        stay = phase == self.STAY
        rise = g.knee_rate * (1 + (vx[stay] > g.speed))
        knee[stay] = np.minimum(knee[stay] + rise, g.support_knee)
        self._set(hip_t, stay, moving, g.swing_hip)
        self._set(knee_t, stay, moving, g.swing_knee)
        self._set(knee_t, stay, support, knee)
        phase[stay & (leg(0, support) < g.behind) & (leg(0, moving) > g.swung)] = self.PUT_DOWN
        # Put the other leg down.
        down = phase == self.PUT_DOWN
        self._set(hip_t, down, moving, g.down_hip)
        self._set(knee_t, down, moving, g.down_knee)
        self._set(knee_t, down, support, knee)
        touched = down & (leg(4, moving) > 0)
        knee[touched] = np.minimum(leg(2, moving)[touched], g.support_knee)
        phase[touched] = self.PUSH_OFF
        # Push off.
        push = phase == self.PUSH_OFF
        self._set(knee_t, push, moving, knee)
        self._set(knee_t, push, support, g.push_knee)
        swap = push & ((leg(2, support) > g.swap_knee) | (vx > g.swap_speed * g.speed))
        phase[swap] = self.STAY
        moving[swap] = 1 - moving[swap]

        hip_angle, hip_speed = s[..., [4, 9]], s[..., [5, 10]]
        knee_angle, knee_speed = s[..., [6, 11]], s[..., [7, 12]]
        damping = g.joint_damping
        hip = np.where(hip_t != 0, g.hip_gain * (hip_t - hip_angle) - damping * hip_speed, 0.0)
        knee_a = np.where(
            knee_t != 0, g.knee_gain * (knee_t - knee_angle) - damping * knee_speed, 0.0
        )
        pitch_t = g.lean_per_speed * (vx - g.lean_speed)
        hip -= (g.pitch_gain * (pitch_t - s[..., 0]) - g.pitch_damping * s[..., 1])[..., None]
        knee_a -= (g.lift_damping * s[..., 3])[..., None]
        action = np.stack([hip[..., 0], knee_a[..., 0], hip[..., 1], knee_a[..., 1]], -1)
        return np.clip(g.action_scale * action, -1.0, 1.0).astype(np.float32)

    @staticmethod
    def _set(targets: np.ndarray, rows: np.ndarray, which: np.ndarray, value) -> None:
        """targets[r, which[r]] = value[r] (or the scalar) for the rows in ``rows``."""
        value = np.broadcast_to(value, rows.shape)
        idx = np.nonzero(rows)
        targets[(*idx, which[idx])] = value[idx]


def make_heuristic(env: Any, seed: int = 0, **options: Any) -> MultiwalkerHeuristic:
    """Deterministic: ``seed`` is accepted for the common signature and unused; ``options``
    (``gait``, ``ref_stateless``) go to :class:`MultiwalkerHeuristic`."""
    return MultiwalkerHeuristic(env.num_envs, env.num_agents, **options)
