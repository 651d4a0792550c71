"""Pursuit: pursuers on a grid cooperate to surround randomly moving evaders (spec section 1).

``make("pursuit", num_envs=..., preset="paper" | "pettingzoo", **options)`` builds a
:class:`PursuitEnv`.  Every option is a field of :class:`PursuitConfig`; a preset only changes
defaults.

Actions (``Discrete(5)`` per pursuer): 0 = left (-x), 1 = right (+x), 2 = up (+y), 3 = down (-y),
4 = stay.  A move off the map or into an obstacle leaves the agent in place; agents never block
each other.

Observation of pursuer ``i``: the ``obs_range``-wide square window centred on it, three channels:

=====  =======================================  ==========================  ==================
 ch    meaning                                   ``paper``                   ``pettingzoo``
=====  =======================================  ==========================  ==================
 0     obstacle, or cell outside the map         0.1 (``obstacle_value``)    1.0
 1     pursuers on the cell (incl. itself)       count / 10 (``layer_norm``)  count
 2     evaders on the cell                       count / 10                  count
 3     agent index ``i / n`` (image + id only)   at the centre cell          (off)
=====  =======================================  ==========================  ==================

Layouts (``obs_layout``): ``"vector"`` (paper) -- length ``3R² (+1)``, index ``c·R² + x·R + y``,
then ``i / n`` when ``include_id``; ``"image_xy"`` -- ``(R, R, C)`` indexed ``[x, y, c]``;
``"image_yx"`` (pettingzoo) -- ``(R, R, C)`` indexed ``[y, x, c]``.

Rewards per pursuer (local): ``tag_reward`` per evader on the 4 neighbour cells (clamped at the
border), ``catch_reward`` for taking part in a capture, ``urgency_reward`` every step; the
returned reward is ``local_ratio · local + (1 − local_ratio) · mean(local)``.  ``step_order="ref"``
computes the tag reward before moving and captures after the evaders move; ``"mnt"`` replays the
maintained version's sequential cycle (tag reward summed over the ``n`` sub-steps divided by
``n``, capture before the evaders move).  The episode terminates when every evader is caught and
truncates after ``max_cycles`` steps.

Quirks and how they are handled (spec section 7):

* surround rule skipping obstacles at x = 0 or y = 0: ``surround_border_quirk`` (pettingzoo preset
  on, paper preset off);
* REF stale out-of-map observation cells: ``stale_out_of_map_obs`` (off in both presets);
* MNT reporting only truncation when the last evader is caught in the last cycle:
  ``truncation_overrides_termination`` (pettingzoo preset on);
* REF tag-before-move and capture-after-evader-move timing: ``step_order="ref"``;
* MNT spawn rule: ``spawn_rule="non_adjacent"``; REF id feature: ``include_id``;
* REF heuristic window centre of R/2:
  ``heuristics.pursuit.PursuitHeuristic(ref_centre_quirk=True)``;
* not reproduced: REF's unseeded randomness (every draw here comes from the env's seeded RNG),
  REF's observation-space objects changing shape after reset, and the REF-only curriculum hooks
  and ``random_opponents``.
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
    check_state_type,
    config_struct,
    exact_int_array,
    exclusive,
)
from madrl_fast.envs.native_env import NativeVecEnv

NUM_ACTIONS = 5
MAP_KINDS = {
    "rectangle": lib.MADRL_PURSUIT_MAP_RECTANGLE,
    "complex": lib.MADRL_PURSUIT_MAP_COMPLEX,
    "random": lib.MADRL_PURSUIT_MAP_RANDOM,
    "user": lib.MADRL_PURSUIT_MAP_USER,
}
STEP_ORDERS = {"ref": lib.MADRL_PURSUIT_ORDER_REF, "mnt": lib.MADRL_PURSUIT_ORDER_MNT}
OBS_LAYOUTS = {
    "vector": lib.MADRL_PURSUIT_OBS_VECTOR,
    "image_xy": lib.MADRL_PURSUIT_OBS_IMAGE_XY,
    "image_yx": lib.MADRL_PURSUIT_OBS_IMAGE_YX,
}
SPAWN_RULES = {
    "independent": lib.MADRL_PURSUIT_SPAWN_INDEPENDENT,
    "non_adjacent": lib.MADRL_PURSUIT_SPAWN_NON_ADJACENT,
}
_ENUMS = {
    "map_kind": MAP_KINDS,
    "step_order": STEP_ORDERS,
    "obs_layout": OBS_LAYOUTS,
    "spawn_rule": SPAWN_RULES,
}


@dataclass(frozen=True)
class PursuitConfig:
    """Pursuit options; the defaults are the ``paper`` preset (the paper's experiment)."""

    x_size: int = 16
    """Map width in cells."""
    y_size: int = 16
    """Map height in cells."""
    n_pursuers: int = 8
    """Controlled agents."""
    n_evaders: int = 30
    """Evaders (random walkers unless frozen or external)."""
    obs_range: int = 7
    """Side of the square observation window; odd."""
    n_catch: int = 2
    """Pursuers needed on an evader's cell to catch it when ``surround`` is False."""
    max_cycles: int = 500
    """Steps before truncation."""
    map_kind: str = "rectangle"
    """"rectangle", "complex", "random" (multi-scale, redrawn every reset; a rectangle that would
    leave fewer free cells than agents is left out) or "user"."""
    step_order: str = "ref"
    """"ref" (simultaneous, paper) or "mnt" (PettingZoo's sequential cycle)."""
    obs_layout: str = "vector"
    """"vector", "image_xy" ([x, y, c]) or "image_yx" ([y, x, c], PettingZoo)."""
    spawn_rule: str = "independent"
    """"independent" (paper) or "non_adjacent" (PettingZoo: not on/next to the same group)."""
    tag_reward: float = 0.01
    """Reward per evader on a neighbour cell, every step."""
    catch_reward: float = 5.0
    """Reward to each pursuer taking part in a capture."""
    urgency_reward: float = 0.0
    """Added to every pursuer every step."""
    local_ratio: float = 1.0
    """1 = local rewards, 0 = every pursuer gets the team mean."""
    constraint_window: float = 1.0
    """Relative side of the random window agents spawn in, in (0, 1]."""
    obstacle_value: float = 0.1
    """Channel-0 value of obstacle and outside cells."""
    layer_norm: float = 10.0
    """Agent counts are divided by this in the observation."""
    surround: bool = True
    """Capture by surrounding (True) or by ``n_catch`` pursuers on the cell (False)."""
    include_id: bool = True
    """Add the agent index ``i / n`` to the observation (paper section 5.1)."""
    freeze_evaders: bool = False
    """Evaders always stay."""
    external_evaders: bool = False
    """Evader actions are passed to ``step(actions, evader_actions)``."""
    surround_border_quirk: bool = False
    """Quirk: the surround rule ignores obstacles at x = 0 or y = 0."""
    stale_out_of_map_obs: bool = False
    """REF quirk: out-of-map window cells keep stale pursuer/evader counts."""
    truncation_overrides_termination: bool = False
    """PettingZoo: catching the last evader in the last cycle reports truncation only."""

    @property
    def obs_shape(self) -> tuple[int, ...]:
        r = self.obs_range
        if self.obs_layout == "vector":
            return (3 * r * r + int(self.include_id),)
        return (r, r, 3 + int(self.include_id))


PRESETS: dict[str, PursuitConfig] = {
    "paper": PursuitConfig(),
    "pettingzoo": PursuitConfig(
        step_order="mnt",
        obs_layout="image_yx",
        spawn_rule="non_adjacent",
        include_id=False,
        obstacle_value=1.0,
        layer_norm=1.0,
        urgency_reward=-0.1,
        local_ratio=0.0,
        surround_border_quirk=True,
        truncation_overrides_termination=True,
    ),
}


def validate_config(cfg: PursuitConfig) -> None:
    """Raises TypeError/ValueError naming the first invalid option."""
    check_int("x_size", cfg.x_size, 1, 4096)
    check_int("y_size", cfg.y_size, 1, 4096)
    check_int("n_pursuers", cfg.n_pursuers, 1, 65535)
    check_int("n_evaders", cfg.n_evaders, 1, 65535)
    check_int("obs_range", cfg.obs_range, 1, 255)
    if cfg.obs_range % 2 == 0:
        raise ValueError(f"obs_range must be odd (the window is centred), got {cfg.obs_range}")
    check_int("n_catch", cfg.n_catch, 1)
    if not cfg.surround and cfg.n_catch > cfg.n_pursuers:
        raise ValueError(
            f"n_catch ({cfg.n_catch}) must be <= n_pursuers ({cfg.n_pursuers}) when surround "
            "is False, or no evader can ever be caught"
        )
    check_int("max_cycles", cfg.max_cycles, 1)
    for name, table in _ENUMS.items():
        value = getattr(cfg, name)
        if value not in table:
            raise ValueError(f"{name} must be one of {sorted(table)}, got {value!r}")
    for name in ("tag_reward", "catch_reward", "urgency_reward", "obstacle_value"):
        check_float(name, getattr(cfg, name))
    check_float("local_ratio", cfg.local_ratio, 0.0, 1.0)
    check_float("constraint_window", cfg.constraint_window, 0.0, 1.0)
    if cfg.constraint_window == 0:
        raise ValueError("constraint_window must be > 0")
    check_float("layer_norm", cfg.layer_norm, 0.0)
    if cfg.layer_norm == 0:
        raise ValueError("layer_norm must be > 0")
    if cfg.map_kind == "random" and cfg.n_pursuers + cfg.n_evaders > cfg.x_size * cfg.y_size:
        raise ValueError(
            f"n_pursuers + n_evaders ({cfg.n_pursuers + cfg.n_evaders}) must be <= x_size * "
            f"y_size ({cfg.x_size * cfg.y_size}): a random map keeps a free cell per agent"
        )
    check_bools(cfg, tuple(f.name for f in dataclasses.fields(cfg) if f.type == "bool"))
    if cfg.freeze_evaders and cfg.external_evaders:
        raise ValueError("freeze_evaders and external_evaders cannot both be set")


def resolve_config(
    preset: str = "paper", obstacle_map: Any = None, **options: Any
) -> tuple[PursuitConfig, np.ndarray | None]:
    """Preset + options -> validated config, plus the user map as int8 (x_size, y_size)."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    if "shared_reward" in options:  # PettingZoo's name for local_ratio in {0, 1}
        shared = options.pop("shared_reward")
        if not isinstance(shared, (bool, np.bool_)):
            raise TypeError(f"shared_reward must be a bool, got {shared!r}")
        if "local_ratio" in options:
            raise ValueError("give either shared_reward or local_ratio, not both")
        options["local_ratio"] = 0.0 if shared else 1.0
    user_map = None
    if obstacle_map is not None:
        user_map = np.asarray(obstacle_map)
        if user_map.ndim != 2:
            raise ValueError(f"obstacle_map must be 2-D (x_size, y_size), got {user_map.shape}")
        if user_map.dtype.kind not in "biu" or not np.isin(user_map, (0, 1)).all():
            raise ValueError("obstacle_map must hold only 0 (free) and 1 (obstacle)")
        if options.setdefault("map_kind", "user") != "user":
            raise ValueError("obstacle_map requires map_kind='user'")
        options.setdefault("x_size", user_map.shape[0])
        options.setdefault("y_size", user_map.shape[1])
        user_map = np.ascontiguousarray(user_map, dtype=np.int8)
    cfg = apply_overrides(PRESETS[preset], options, "pursuit")
    validate_config(cfg)
    if cfg.map_kind == "user":
        if user_map is None:
            raise ValueError("map_kind='user' requires obstacle_map")
        if user_map.shape != (cfg.x_size, cfg.y_size):
            raise ValueError(
                f"obstacle_map has shape {user_map.shape}, expected (x_size, y_size) = "
                f"{(cfg.x_size, cfg.y_size)}"
            )
    return cfg, user_map


# Options that PettingZoo's pursuit_v5 takes under the same names.
PETTINGZOO_OPTIONS = (
    "x_size",
    "y_size",
    "n_pursuers",
    "n_evaders",
    "obs_range",
    "n_catch",
    "max_cycles",
    "surround",
    "freeze_evaders",
    "tag_reward",
    "catch_reward",
    "urgency_reward",
    "constraint_window",
)


def pettingzoo_kwargs(cfg: PursuitConfig) -> dict[str, Any]:
    """Keyword arguments building PettingZoo's pursuit_v5 with the same configuration."""
    if cfg.map_kind != "rectangle":
        raise ValueError(f"PettingZoo's pursuit has no map_kind={cfg.map_kind!r}")
    if cfg.local_ratio not in (0.0, 1.0):
        raise ValueError(f"PettingZoo's pursuit has no local_ratio={cfg.local_ratio} (0 or 1)")
    kwargs = {name: getattr(cfg, name) for name in PETTINGZOO_OPTIONS}
    kwargs["shared_reward"] = cfg.local_ratio == 0.0
    return kwargs


def to_struct(cfg: PursuitConfig, num_envs: int, num_threads: int, seed: int, first_env: int = 0):
    """The C config struct for a validated config."""
    return config_struct(
        "MadrlPursuitConfig *",
        cfg,
        _ENUMS,
        num_envs=num_envs,
        num_threads=num_threads,
        seed=seed,
        first_env=first_env,
    )


@dataclass
class PursuitState:
    """One env's state: map (x_size, y_size) 1 = obstacle, positions (x, y), cycle counter."""

    obstacles: np.ndarray
    pursuer_xy: np.ndarray
    evader_xy: np.ndarray
    evader_alive: np.ndarray
    step: int = 0


class PursuitEnv(NativeVecEnv):
    """``num_envs`` Pursuit envs stepped in one native call; see the module docstring."""

    env_id = "pursuit"
    kernel = "pursuit"
    agent_prefix = "pursuer"  # PettingZoo agent names: pursuer_0, pursuer_1, ...
    noop_action = 4  # stay: what the PettingZoo adapter plays for agents given no action
    metadata = {**NativeVecEnv.metadata, "render_fps": 5}

    # Options: every PursuitConfig field, plus ``obstacle_map`` (a user map).
    _to_struct = staticmethod(to_struct)

    def _resolve(self, preset: str, options: dict[str, Any]) -> tuple[PursuitConfig, tuple]:
        obstacle_map = options.pop("obstacle_map", None)
        cfg, user_map = resolve_config(preset, obstacle_map, **options)
        return cfg, (_native.pointer(user_map) if user_map is not None else ffi.NULL,)

    @staticmethod
    def _n_agents(cfg: PursuitConfig) -> int:
        return cfg.n_pursuers

    def _setup(self, cfg: PursuitConfig) -> None:
        high = max(max(cfg.n_pursuers, cfg.n_evaders) / cfg.layer_norm, cfg.obstacle_value, 1.0)
        self.obs_shape = cfg.obs_shape
        self.single_observation_space = gym.spaces.Box(0.0, high, self.obs_shape, np.float32)
        self.single_action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self._allocate()

    def _allocate(self) -> None:
        self._allocate_step_buffers(
            "MadrlPursuitStepOut *", {"captures": "captures"}, {"episode_captures": "captures"}
        )
        n, a = self.num_envs, self.num_agents
        self._actions = np.zeros((n, a), np.int32)
        self._evader_actions = np.zeros((n, self.config.n_evaders), np.int32)
        # cdata cached once: stepping never re-wraps a buffer.
        self._actions_ptr = _native.pointer(self._actions)
        self._evader_ptr = _native.pointer(self._evader_actions)

    # -- VecEnv hooks ------------------------------------------------------------------------
    def step(self, actions: Any, evader_actions: Any = None) -> tuple:
        """Steps every env.

        ``actions``: integers ``(num_envs, n_pursuers)`` in [0, 4].  ``evader_actions``:
        integers ``(num_envs, n_evaders)`` in [0, 4], required iff ``external_evaders``.
        Returns ``(obs, rewards, terminated, truncated, info)`` as views (see ``VecEnv``).
        """
        if not self._busy.acquire(blocking=False):  # VecEnv.step's guard (see envs.base)
            raise self._busy_error()
        try:
            self._moved = True
            return self._step_checked(actions, evader_actions)
        finally:
            self._busy.release()

    def _step_checked(self, actions: Any, evader_actions: Any) -> tuple:
        self._check_open()
        self._discrete_actions(actions, self._actions, NUM_ACTIONS, out_ptr=self._actions_ptr)
        evader_ptr = ffi.NULL
        if self.config.external_evaders:
            if evader_actions is None:
                raise ValueError("evader_actions is required when external_evaders is set")
            self._discrete_actions(
                evader_actions,
                self._evader_actions,
                NUM_ACTIONS,
                "evader_actions",
                out_ptr=self._evader_ptr,
            )
            evader_ptr = self._evader_ptr
        elif evader_actions is not None:
            raise ValueError("evader_actions is only accepted when external_evaders is set")
        _native.check(self._c_step(self._handle, self._actions_ptr, evader_ptr, self._out))
        return self._step_result()

    # Pixels per map cell of render(): pursuit_v5's 30 for its preset (480 x 480 on 16 x 16).
    render_cell_px = {"paper": 16, "pettingzoo": 30}

    def _render(self, index: int) -> np.ndarray:
        s = self.get_state(index)
        return render.pursuit_frame(
            s.obstacles,
            s.pursuer_xy,
            s.evader_xy[s.evader_alive],
            self.config.obs_range,
            cell_px=self.render_cell_px.get(self.preset, 16),
        )

    # -- state access --------------------------------------------------------------------------
    @exclusive
    def get_state(self, index: int = 0) -> PursuitState:
        """A copy of env ``index``'s map, positions, evader flags and cycle counter."""
        self._check_open()
        self.check_index(index)
        cfg = self.config
        s = PursuitState(
            obstacles=np.zeros((cfg.x_size, cfg.y_size), np.int8),
            pursuer_xy=np.zeros((cfg.n_pursuers, 2), np.int32),
            evader_xy=np.zeros((cfg.n_evaders, 2), np.int32),
            evader_alive=np.zeros(cfg.n_evaders, np.uint8),
        )
        c, keep = self._state_struct(s)
        _native.check(lib.madrl_pursuit_get_state(self._handle, int(index), c))
        s.step = int(c.step)
        s.evader_alive = s.evader_alive.astype(bool)
        del keep
        return s

    @exclusive
    def set_state(self, index: int, state: PursuitState) -> np.ndarray:
        """Replaces env ``index``'s state (episode statistics restart); returns its new obs.

        Every value is checked before anything changes (a rejected state leaves the env as it
        was): obstacles and ``evader_alive`` hold 0/1 (or bools), positions lie on free cells of
        the map, and ``step`` is in ``[0, max_cycles)``.
        """
        self._check_open()
        self.check_index(index)
        check_state_type(state, PursuitState)
        cfg = self.config
        arrays = {}
        int32 = np.iinfo(np.int32)
        for name, shape, dtype, low, high in (
            ("obstacles", (cfg.x_size, cfg.y_size), np.int8, 0, 1),
            ("pursuer_xy", (cfg.n_pursuers, 2), np.int32, int32.min, int32.max),
            ("evader_xy", (cfg.n_evaders, 2), np.int32, int32.min, int32.max),
            ("evader_alive", (cfg.n_evaders,), np.uint8, 0, 1),
        ):
            value = np.asarray(getattr(state, name))
            if value.shape != shape:
                raise ValueError(f"state.{name} must have shape {shape}, got {value.shape}")
            arrays[name] = exact_int_array(f"state.{name}", value, dtype, low, high)
        check_int("state.step", state.step, 0, cfg.max_cycles - 1)
        s = PursuitState(step=int(state.step), **arrays)
        c, keep = self._state_struct(s)
        _native.check(lib.madrl_pursuit_set_state(self._handle, int(index), c, self._obs_ptr))
        del keep
        return self._obs[index]

    @staticmethod
    def _state_struct(s: PursuitState):
        names = ("obstacles", "pursuer_xy", "evader_xy", "evader_alive")
        c, keep = _native.pointer_struct(
            "MadrlPursuitState *", {name: getattr(s, name) for name in names}
        )
        c.step = s.step
        return c, keep

    @exclusive
    def state(self, index: int = 0) -> np.ndarray:
        """Whole-map image of env ``index`` with the observation's three channels.

        Indexed ``[y, x, c]`` for the ``image_yx`` layout (PettingZoo's ``state()``), else
        ``[x, y, c]``.
        """
        s = self.get_state(index)
        cfg = self.config
        img = np.zeros((cfg.x_size, cfg.y_size, 3), np.float32)
        img[..., 0] = s.obstacles * np.float32(cfg.obstacle_value)
        np.add.at(img[..., 1], (s.pursuer_xy[:, 0], s.pursuer_xy[:, 1]), 1.0)
        alive = s.evader_xy[s.evader_alive]
        np.add.at(img[..., 2], (alive[:, 0], alive[:, 1]), 1.0)
        img[..., 1:] = (img[..., 1:].astype(np.float64) / cfg.layer_norm).astype(np.float32)
        return img.transpose(1, 0, 2).copy() if cfg.obs_layout == "image_yx" else img

    def state_space(self) -> gym.spaces.Box:
        cfg = self.config
        shape = (
            (cfg.y_size, cfg.x_size, 3)
            if cfg.obs_layout == "image_yx"
            else (cfg.x_size, cfg.y_size, 3)
        )
        return gym.spaces.Box(0.0, self.single_observation_space.high.max(), shape, np.float32)
