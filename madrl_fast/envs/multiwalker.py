"""Multi-Walker: bipedal walkers carry a long package over rough terrain (spec section 3).

``make("multiwalker", num_envs=..., preset="paper" | "pettingzoo", **options)`` builds a
:class:`MultiwalkerEnv`; every option is a field of :class:`MultiwalkerConfig`.  Each env is
its own Box2D 2.4 world (Debian's ``libbox2d-dev``), 50 Hz, 180 velocity / 60 position
iterations per step.

Action (``Box(-1, 1, (4,))`` per walker): hip0, knee0, hip1, knee1.  Each joint's motor turns at
``sign(a)`` times 4 rad/s (hips) or 6 rad/s (knees) with a maximum torque of ``80 · min(|a|, 1)``;
values outside [-1, 1] act like the nearest bound.

Observation of walker ``i`` (31 values, then the id; the length does not depend on
``n_walkers``, so one policy serves every team size):

==========  ===================================================================
 index       content
==========  ===================================================================
 0           hull angle (rad)
 1           2 · hull angular velocity / 50
 2, 3        0.3 · v_x · 20 / 50,  0.3 · v_y · 13.33 / 50
 4 … 8       hip0 angle, hip0 speed / 4, knee0 angle + 1, knee0 speed / 6, lower leg 0 contact
             (joint angles count from the as-built pose, as REF's: hips 0, knees 0 at reset)
 9 … 13      the same for leg 1
 14 … 23     10 lidar fractions (1 = nothing within 5.33 m), ray 0 down, ray 9 at 1.35 rad
 24, 25      left neighbour's hull minus this hull, / package length, + N(0, position_noise)
             (0 for the leftmost walker and for a removed neighbour)
 26, 27      right neighbour likewise
 28, 29      package centre minus this hull, / package length, + N(0, position_noise)
 30          package angle + N(0, angle_noise)
 31          ``i / n`` (``include_id``), or 31 … 70 a one-hot of 40 (``one_hot``)
==========  ===================================================================

Rewards (local, walker ``i``): ``-5 (|θ_i(t)| - |θ_i(t-1)|) + forward_reward · (130/30) · ΔX``
(``X``: package x; the same progress term for every walker), ``fall_reward`` when its hull
touches anything but the package, ``drop_reward`` for every walker when the package touches
anything but a hull or leaves the course at x < 0.  The returned reward is
``local_ratio · local + (1 - local_ratio) · mean(local)``.  Termination: a drop, a fall (with
``terminate_on_fall``), or the package passing ``(terrain_length - 10) · 14/30`` m; truncation
after ``max_cycles`` steps.

Presets:

* ``paper`` -- REF semantics with the paper runner's settings (2 walkers): REF collision filtering
  (legs touch only the ground; hulls collide with each other, the package and the ground), the id
  ``i / n``, course of ``int(200 · n / 8)`` points, fall and drop -100, termination on a fall,
  reset after one zero-action step, independent pushes.  REF bugs fixed: the end and drop checks
  use the package, not the last walker (``ref_last_walker_checks``), the fall penalty is paid once
  (``repeat_fall_penalty``), the lidar keeps the nearest hit (``ref_lidar_first_hit``).
* ``pettingzoo`` -- multiwalker_v9 (3 walkers): per-walker collision groups (walkers collide with
  each other and with the package through their legs, and the lidar sees walker bodies, its own
  lower leg included), 31 values, course of 200 points, fall -10 plus the -100 failure penalty for
  everyone (``failure_penalty_on_fall``), ``remove_on_fall``, shared reward (``local_ratio`` 0),
  reset without a physics step, the same push for every walker and every episode
  (``identical_push``), fall penalties repeated while a removed walker stays fallen.

Spec section 7 quirks not reproduced: exact lockstep with PettingZoo (Box2D 2.3 vs 2.4 and another
RNG); REF's lidar computed twice per step (no effect on results); REF's reused world object
(every reset builds a new world); in the vec env, MNT's per-agent termination of a fallen walker
(with ``terminate_on_fall=False`` its rows stay, observing zeros once removed, until the episode
ends; the PettingZoo adapter does remove it, see below); MNT's mixing
formula that multiplies the local part by the ratio twice (equal to ours for ratios 0 and 1, the
only ones MNT offers); clouds (rendering only).  The MNT report of ``max_cycles`` as termination
is ``max_cycles_terminates`` (which the PettingZoo adapter sets for the ``pettingzoo`` preset).
The adapter removes a fallen walker from ``agents`` as multiwalker_v9 does
(:meth:`MultiwalkerEnv.done_agents`); the vec env keeps its rows until the episode ends.
multiwalker_v9's option names ``terminate_reward`` and ``shared_reward`` are accepted as aliases.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from madrl_fast import _native
from madrl_fast._native import ffi, lib
from madrl_fast.envs import render
from madrl_fast.envs.base import (
    apply_overrides,
    check_bools,
    check_float,
    check_int,
    config_struct,
    exclusive,
)
from madrl_fast.envs.native_env import NativeVecEnv

ACTION_DIM = 4
N_LIDAR = 10
BASE_OBS = 31  # shared values before the id
ONE_HOT = 40
MAX_NOISE = 10.0  # largest position_noise / angle_noise: noisy values stay far inside float32


@dataclass(frozen=True)
class MultiwalkerConfig:
    """Multi-Walker options; the defaults are the ``paper`` preset."""

    n_walkers: int = 2
    """Walkers (agents), 2 to 64."""
    terrain_length: int = 0
    """Terrain points 14/30 m apart; 0 = REF's ``int(200 · n_walkers / 8)``."""
    max_cycles: int = 500
    """Steps before truncation (the paper trainer's path length)."""
    position_noise: float = 1e-3
    """Std of the noise on neighbour and package positions, at most 10."""
    angle_noise: float = 1e-3
    """Std of the noise on the package angle, at most 10."""
    forward_reward: float = 1.0
    """Multiplier of the package-progress reward (130/30 per metre)."""
    fall_reward: float = -100.0
    """Added to a walker whose hull touches anything but the package."""
    drop_reward: float = -100.0
    """Added to every walker when the package is dropped (MNT's terminate_reward)."""
    local_ratio: float = 1.0
    """1 = local rewards, 0 = the team mean (MNT ``shared_reward=True``)."""
    terminate_on_fall: bool = True
    """A fallen walker ends the episode."""
    remove_on_fall: bool = False
    """MNT: a fallen walker's bodies are destroyed; it observes zeros."""
    include_id: bool = True
    """REF: append the agent index ``i / n`` (paper section 5.1)."""
    one_hot: bool = False
    """REF: the index as a one-hot of 40 values instead (needs include_id, n <= 40)."""
    per_walker_collision_groups: bool = False
    """MNT collision filtering (walkers collide with each other); else REF's categories."""
    failure_penalty_on_fall: bool = False
    """MNT: a fall that ends the episode also pays drop_reward to every walker (without
    terminate_on_fall, the faller alone pays it)."""
    repeat_fall_penalty: bool = False
    """REF/MNT quirk: the fall penalty is paid every step while the walker stays fallen."""
    reset_advances_one_step: bool = True
    """REF: reset returns the observation after one zero-action step."""
    identical_push: bool = False
    """MNT quirk: every walker gets the same initial push, the same at every reset."""
    ref_last_walker_checks: bool = False
    """REF bug: the end and x < 0 drop checks use the last walker's hull, not the package."""
    ref_lidar_first_hit: bool = False
    """REF bug: a lidar ray keeps the first fixture Box2D reports, not the nearest."""
    max_cycles_terminates: bool = False
    """MNT quirk: reaching max_cycles is reported as termination, not truncation."""
    profile: bool = False
    """Keep timers of the Box2D steps and ray casts (:meth:`MultiwalkerEnv.profile`)."""

    @property
    def obs_dim(self) -> int:
        if not self.include_id:
            return BASE_OBS
        return BASE_OBS + (ONE_HOT if self.one_hot else 1)

    @property
    def resolved_terrain_length(self) -> int:
        return self.terrain_length or 200 * self.n_walkers // 8


PRESETS: dict[str, MultiwalkerConfig] = {
    "paper": MultiwalkerConfig(),
    "pettingzoo": MultiwalkerConfig(
        n_walkers=3,
        terrain_length=200,
        fall_reward=-10.0,
        local_ratio=0.0,
        remove_on_fall=True,
        include_id=False,
        per_walker_collision_groups=True,
        failure_penalty_on_fall=True,
        repeat_fall_penalty=True,
        reset_advances_one_step=False,
        identical_push=True,
    ),
}


def validate_config(cfg: MultiwalkerConfig) -> None:
    """Raises TypeError/ValueError naming the first invalid option."""
    check_int("n_walkers", cfg.n_walkers, 2, 64)
    check_int("terrain_length", cfg.terrain_length, 0, 100_000)
    check_int("max_cycles", cfg.max_cycles, 1)
    check_float("position_noise", cfg.position_noise, 0.0, MAX_NOISE)
    check_float("angle_noise", cfg.angle_noise, 0.0, MAX_NOISE)
    for name in ("forward_reward", "fall_reward", "drop_reward"):
        check_float(name, getattr(cfg, name))
    check_float("local_ratio", cfg.local_ratio, 0.0, 1.0)
    check_bools(cfg, tuple(f.name for f in dataclasses.fields(cfg) if f.type == "bool"))
    if cfg.one_hot and not cfg.include_id:
        raise ValueError("one_hot=True needs include_id=True")
    if cfg.one_hot and cfg.n_walkers > ONE_HOT:
        raise ValueError(f"one_hot allows at most {ONE_HOT} walkers, got {cfg.n_walkers}")
    if cfg.resolved_terrain_length < 10 * cfg.n_walkers + 20:
        raise ValueError(
            f"terrain_length must give at least 10 * n_walkers + 20 = {10 * cfg.n_walkers + 20} "
            f"points so the walkers stand on the course, got {cfg.resolved_terrain_length}"
        )


# multiwalker_v9's option names where ours differ: v9 name -> (our field, value mapping).
PETTINGZOO_ALIASES = {
    "terminate_reward": "drop_reward",
    "shared_reward": "local_ratio",  # True -> 0 (the team mean), False -> 1 (local rewards)
}


def resolve_config(preset: str = "paper", **options: Any) -> MultiwalkerConfig:
    """Preset + options -> validated config.  multiwalker_v9's names are accepted too
    (``terminate_reward`` for ``drop_reward``, ``shared_reward`` for ``local_ratio`` 0 / 1),
    in every preset; giving both names of one option is refused."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    for alias, name in PETTINGZOO_ALIASES.items():
        if alias not in options:
            continue
        if name in options:
            raise ValueError(f"give either {alias} or {name}, not both")
        value = options.pop(alias)
        if alias == "shared_reward":
            if not isinstance(value, (bool, np.bool_)):
                raise TypeError(f"shared_reward must be a bool, got {value!r}")
            value = 0.0 if value else 1.0
        options[name] = value
    cfg = apply_overrides(PRESETS[preset], options, "multiwalker")
    validate_config(cfg)
    return cfg


def to_struct(
    cfg: MultiwalkerConfig, num_envs: int, num_threads: int, seed: int, first_env: int = 0
):
    """The C config struct for a validated config."""
    return config_struct(
        "MadrlMultiwalkerConfig *",
        cfg,
        {},
        num_envs=num_envs,
        num_threads=num_threads,
        seed=seed,
        first_env=first_env,
    )


def pettingzoo_kwargs(cfg: MultiwalkerConfig) -> dict[str, Any]:
    """Keyword arguments building PettingZoo's multiwalker_v9 with the same configuration."""
    if cfg.local_ratio not in (0.0, 1.0):
        raise ValueError(f"multiwalker_v9 has no local_ratio={cfg.local_ratio} (0 or 1)")
    return dict(
        n_walkers=cfg.n_walkers,
        position_noise=cfg.position_noise,
        angle_noise=cfg.angle_noise,
        forward_reward=cfg.forward_reward,
        terminate_reward=cfg.drop_reward,
        fall_reward=cfg.fall_reward,
        shared_reward=cfg.local_ratio == 0.0,
        terminate_on_fall=cfg.terminate_on_fall,
        remove_on_fall=cfg.remove_on_fall,
        terrain_length=cfg.resolved_terrain_length,
        max_cycles=cfg.max_cycles,
    )


@dataclass
class MultiwalkerState:
    """One env's bodies: terrain (L, 2) points; hulls (n, 3) and package (3,) as x, y, angle;
    legs (n, 4, 3) upper0, lower0, upper1, lower1; lidar (n, 10) fractions; per-walker flags."""

    terrain: np.ndarray
    hulls: np.ndarray
    legs: np.ndarray
    package: np.ndarray
    lidar: np.ndarray
    fallen: np.ndarray
    removed: np.ndarray
    contact: np.ndarray
    step: int = 0
    game_over: bool = False


@dataclass(frozen=True)
class MultiwalkerProfile:
    """Cumulative kernel timers (seconds); see :meth:`MultiwalkerEnv.profile`."""

    call_s: float
    """Wall time inside the native step calls."""
    env_s: float
    """Summed over envs: each env's whole share of the steps, autoresets included."""
    physics_s: float
    """Summed: b2World::Step."""
    lidar_s: float
    """Summed: the lidar ray casts."""
    build_s: float
    """Summed: world rebuilds at autoresets (Box2D body and joint creation)."""
    env_steps: int

    @property
    def overhead(self) -> float:
        """Share of the env time spent outside Box2D (stepping, ray casts, rebuilding)."""
        box2d = self.physics_s + self.lidar_s + self.build_s
        return (self.env_s - box2d) / self.env_s if self.env_s > 0 else 0.0


class MultiwalkerEnv(NativeVecEnv):
    """``num_envs`` Multi-Walker envs stepped in one native call; see the module docstring."""

    env_id = "multiwalker"
    kernel = "multiwalker"
    agent_prefix = "walker"
    noop_action = np.zeros(ACTION_DIM, np.float32)
    metadata = {**NativeVecEnv.metadata, "render_fps": 50}

    # Options the PettingZoo adapter adds per preset unless told otherwise (its
    # ``gymnasium_truncation=True`` drops them): multiwalker_v9 reports max_cycles as termination.
    adapter_defaults = {"pettingzoo": {"max_cycles_terminates": True}}

    _to_struct = staticmethod(to_struct)

    def _resolve(self, preset: str, options: dict[str, Any]) -> tuple[MultiwalkerConfig, tuple]:
        return resolve_config(preset, **options), ()

    def done_agents(self, index: int, info: dict[str, Any]) -> np.ndarray | None:
        """Walkers of env ``index`` that are done on their own after a step whose ``info`` is
        given, while the episode goes on (multiwalker_v9's per-agent termination): with
        ``terminate_on_fall=False``, every walker that has fallen; None when no walker fell in
        that step (or a fall ends the episode), so the kernel's state is read only on the steps
        where a walker falls."""
        if self.config.terminate_on_fall or not info["falls"][index]:
            return None
        return self.get_state(index).fallen

    @staticmethod
    def _n_agents(cfg: MultiwalkerConfig) -> int:
        return cfg.n_walkers

    def _setup(self, cfg: MultiwalkerConfig) -> None:
        self.obs_shape = (cfg.obs_dim,)
        self.terrain_length = cfg.resolved_terrain_length
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, self.obs_shape, np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._allocate()
        self._frame = 0

    def _allocate(self) -> None:
        self._allocate_step_buffers(
            "MadrlMultiwalkerStepOut *",
            {"falls": "falls"},
            {
                "episode_falls": "falls",
                "episode_dropped": "dropped",
                "episode_finished": "finished",
            },
        )
        self._actions = np.zeros((self.num_envs, self.num_agents, ACTION_DIM), np.float32)
        self._actions_ptr = _native.pointer(self._actions)

    def _step(self, actions: Any) -> tuple:
        """``actions``: floats ``(num_envs, n_walkers, 4)``, finite."""
        return self._step_continuous(actions)

    def _render(self, index: int) -> np.ndarray:
        self._frame += 1
        return render.multiwalker_frame(self.get_state(index), ray=self._frame % N_LIDAR)

    # -- state and profiling -------------------------------------------------------------------
    @exclusive
    def get_state(self, index: int = 0) -> MultiwalkerState:
        """A copy of env ``index``'s terrain, body poses, lidar and flags."""
        self._check_open()
        self.check_index(index)
        n = self.num_agents
        s = MultiwalkerState(
            terrain=np.zeros((self.terrain_length, 2)),
            hulls=np.zeros((n, 3)),
            legs=np.zeros((n, 4, 3)),
            package=np.zeros(3),
            lidar=np.zeros((n, N_LIDAR)),
            fallen=np.zeros(n, np.uint8),
            removed=np.zeros(n, np.uint8),
            contact=np.zeros((n, 2), np.uint8),
        )
        names = ("terrain", "hulls", "legs", "package", "lidar", "fallen", "removed", "contact")
        c, keep = _native.pointer_struct(
            "MadrlMultiwalkerState *", {k: getattr(s, k) for k in names}
        )
        _native.check(lib.madrl_multiwalker_get_state(self._handle, int(index), c))
        s.step, s.game_over = int(c.step), bool(c.game_over)
        del keep
        for name in ("fallen", "removed", "contact"):
            setattr(s, name, getattr(s, name).astype(bool))
        return s

    @exclusive
    def state(self, index: int = 0) -> np.ndarray:
        """Global state of env ``index`` as multiwalker_v9's ``state()``: each walker's 24 base
        observation values, then the package's x, y and angle.  The walker part is that of the
        latest observation (after an autoreset, the new episode's first), so call it between
        steps rather than on an ended episode's final observation."""
        s = self.get_state(index)
        walkers = self._obs[index, :, :24].ravel()
        return np.concatenate([walkers, s.package.astype(np.float32)]).astype(np.float32)

    def state_space(self) -> gym.spaces.Box:
        shape = (24 * self.num_agents + 3,)
        return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)

    @exclusive
    def profile(self, clear: bool = False) -> MultiwalkerProfile:
        """The kernel's cumulative timers (needs ``profile=True``); ``clear`` zeroes them."""
        self._check_open()
        if not self.config.profile:
            raise RuntimeError("profile() needs an env made with profile=True")
        out = ffi.new("MadrlMultiwalkerProfile *")
        _native.check(lib.madrl_multiwalker_profile(self._handle, int(bool(clear)), out))
        return MultiwalkerProfile(
            out.call_s, out.env_s, out.physics_s, out.lidar_s, out.build_s, int(out.env_steps)
        )
