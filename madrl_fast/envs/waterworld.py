"""Waterworld: pursuers in the unit square catch food and avoid poison (spec section 2).

``make("waterworld", num_envs=..., preset="paper" | "pettingzoo", **options)`` builds a
:class:`WaterworldEnv`; every option is a field of :class:`WaterworldConfig`.  The ``paper``
preset is the original release with the paper runner's settings (8 pursuers, 10 food, 10
poison, ``n_coop`` 4, 30 sensors of range 0.2, food +10, poison -1, encounter 0.01, random
obstacle placement).  The ``pettingzoo`` preset is PettingZoo's waterworld_v4 (``dynamics="v4"``,
its physics-engine rewrite, removed from PettingZoo after 1.25): see "waterworld_v4" below.

Action (``Box(-1, 1, (2,))`` per pursuer): an acceleration; ``action_scale · a`` is added to the
velocity (REF does not clip; ``clip_actions=True`` does).  Observation of pursuer ``i`` with
``K = n_sensors`` rays at angles ``2πk/K`` (``speed_features=True``: 213 values for K = 30):

==================  ============================================================
 slice               content
==================  ============================================================
 0 … K−1             obstacle: projection ``s`` of its centre on the ray, 0 if none
 K … 2K−1            nearest food per ray: distance ``s``
 2K … 3K−1           its speed relative to the pursuer along the ray
 3K … 5K−1           poison: distance, relative speed
 5K … 7K−1           other pursuers: distance, relative speed
 7K, 7K+1            touching any food / any poison this step (0 or 1)
 7K+2                agent id ``i + 1`` (when ``include_id``)
==================  ============================================================

Without speed features the slices are obstacle, food, poison, pursuer distances (4K), then the
flags and the id.  Rewards (local): ``food_reward`` for touching a caught food item (caught when
``n_coop`` pursuers touch it), ``poison_reward`` for touching poison, ``encounter_reward`` for
touching any food, and ``control_penalty · ‖action_scale · a‖²``.  The team reward is the REF
team sum (``team_reward_sum``: caught-event counts times rewards plus all control penalties) or
the mean of the local rewards; the returned reward is ``local_ratio · local + (1 − local_ratio)
· team``.  Episodes never terminate; they truncate after ``max_cycles`` steps.

REF bugs, fixed by default and reproducible: ``ref_corner_bounce`` (food and poison bounce only
when both coordinates leave the arena, so they escape), ``ref_sensor_radius`` (the ray's
half-width is the pursuer's radius, so the obstacle is almost never seen),
``ref_obstacle_no_pushout`` (objects inside the obstacle are not pushed out).  REF semantics kept
by the preset: ``team_reward_sum`` and ``reset_advances_one_step`` (reset returns the observation
after one zero-action step).  Poison starts with the food speed at reset (REF; both 0.01).

waterworld_v4 (``preset="pettingzoo"``, spec section 2.7)
----------------------------------------------------------
Defaults as waterworld_v4: 2 pursuers, 5 food, 10 poison, ``n_coop`` 1, 30 sensors of range 0.2,
radius 0.015, obstacle radius 0.1 at (0.5, 0.5), thrust at most 0.5, pursuer speed 0.2, food
and poison speed 0.1, food 10, poison -1, encounter 0.01, thrust penalty -0.5, local ratio 1,
``max_cycles`` 500.  waterworld_v4's option names are accepted with this dynamics:
``n_poisons`` (``n_poison``), ``pursuer_max_accel`` (``action_scale``), ``thrust_penalty``
(``control_penalty``), ``obstacle_coord`` (``None`` for a random obstacle at every reset, or one
``(x, y)``: ``obstacle_x`` / ``obstacle_y``) and ``n_obstacles`` (must be 1).

The arena is 750 physics units square with one physics step of 1/15 s per cycle, no damping.
A pursuer's action (clipped to [-1, 1]) times ``action_scale``, rescaled to norm at most
``action_scale``, is added (x 750) to its velocity, which is then clipped per axis to
±``pursuer_speed`` (arena units per second).  Every circle bounces off the walls (restitution
0.999) and the obstacle (restitution 1) through contact impulses; pursuers, food and poison never
collide with each other but report contacts: a pursuer touching poison is poisoned (-1) and the
poison respawns; food follows v4's touch counter (below).  Food and poison start with velocities
uniform per axis in ±speed and respawn away from the obstacle.  Observation (``8K + 2`` = 242
values, bounds ±√2): per ray the obstacle distance, the barrier (the share of the ray inside the
arena), food distance and relative speed, poison distance and speed, other pursuers' distance
and speed, then touching-food and poisoned flags.  Distances are projections over the range,
clipped to [0, 1], 1 when nothing is sensed (the ray must pass within the object's radius);
speeds are the relative velocity along the ray over the sum of the two maximum speeds, 0 when
nothing is sensed; a lone pursuer's pursuer channels are 0.  Reward per cycle: ``thrust_penalty
· ‖thrust‖`` + food · captures + encounter · (food items touched) + poison · poisonings, mixed
with ``local_ratio`` against the mean.  ``info["episode"]`` adds ``wall_bounces`` and
``obstacle_bounces`` (contacts begun with a wall or the obstacle, all bodies).  The state
(``get_state``) is in arena units, velocities per second.

v4's quirks, each a flag on by default in this preset (off is the fixed behaviour):
``v4_touch_separation_capture`` (a food item's counter rises on every touch, paying the pursuer
whose touch reaches ``n_coop``; on a separation it falls while below ``n_coop``, else it resets
to 0, pays the separating pursuer and respawns the item, so ``n_coop`` 1 pays twice and later
separations drive the counter negative; off: every toucher is paid once when the count reaches
``n_coop`` and the item respawns at once), ``v4_double_last_thrust`` (the last pursuer's thrust
penalty is counted a second time in the cycle reward), ``v4_spawn_in_obstacle`` (the first
spawns of an episode ignore the obstacle, which then pushes them out), ``v4_fixed_obstacle_body``
(the obstacle's physical radius is 0.1 whatever ``obstacle_radius``, which only sensing and
respawns use).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from madrl_fast import _native
from madrl_fast._native import lib
from madrl_fast.envs import render
from madrl_fast.envs.base import (
    apply_overrides,
    check_bools,
    check_float,
    check_int,
    check_state_type,
    config_struct,
    exclusive,
)
from madrl_fast.envs.native_env import NativeVecEnv

ACTION_DIM = 2
MAX_SPEED = 1e6  # bound of the speed scales and of state velocities (arena units per step)
V4_MAX_SPEED = 1e3  # bound of the v4 speeds (arena units per second)
DYNAMICS = {"ref": 0, "v4": 1}  # the C config's `dynamics`


@dataclass(frozen=True)
class WaterworldConfig:
    """Waterworld options; the defaults are the ``paper`` preset."""

    n_pursuers: int = 8
    """Controlled agents."""
    n_evaders: int = 10
    """Food items."""
    n_poison: int = 10
    """Poison items."""
    n_coop: int = 4
    """Pursuers that must touch a food item at once to catch it; at most ``n_pursuers``."""
    n_sensors: int = 30
    """Rays per pursuer, evenly spaced from angle 0."""
    max_cycles: int = 500
    """Steps before truncation (the paper trainer's path length)."""
    sensor_range: float = 0.2
    """Ray length, in arena units."""
    radius: float = 0.015
    """Pursuer radius; food is 2x, poison 0.75x."""
    obstacle_radius: float = 0.2
    """Radius of the circular obstacle."""
    obstacle_x: float = 0.5
    """Obstacle centre when not random."""
    obstacle_y: float = 0.5
    """Obstacle centre when not random."""
    food_reward: float = 10.0
    """Reward for taking part in catching food."""
    poison_reward: float = -1.0
    """Reward for touching poison."""
    encounter_reward: float = 0.01
    """Shaping reward for touching any food."""
    control_penalty: float = -0.5
    """Times the squared scaled action (REF: -0.5 · ‖0.01 a‖²)."""
    action_scale: float = 0.01
    """Action to velocity change."""
    evader_speed: float = 0.01
    """Food speed scale, at most 1e6."""
    poison_speed: float = 0.01
    """Poison speed scale, at most 1e6."""
    local_ratio: float = 1.0
    """1 = local rewards, 0 = the team reward."""
    random_obstacle: bool = True
    """Place the obstacle uniformly at random at every reset."""
    speed_features: bool = True
    """Add relative-speed channels."""
    include_id: bool = True
    """Add the 1-based agent index (paper section 5.1)."""
    team_reward_sum: bool = True
    """REF team reward: a sum of team events (else the mean of local rewards)."""
    reset_advances_one_step: bool = True
    """REF: reset returns the observation after one zero-action step."""
    ref_corner_bounce: bool = False
    """REF bug: food/poison bounce only when both coordinates are out of the arena."""
    ref_sensor_radius: bool = False
    """REF bug: rays are as wide as the pursuer, not the sensed object."""
    ref_obstacle_no_pushout: bool = False
    """REF bug: objects overlapping the obstacle are not pushed out."""
    clip_actions: bool = False
    """Clip actions to [-1, 1] (REF does not)."""
    dynamics: str = "ref"
    """``"ref"``: the paper's release; ``"v4"``: PettingZoo waterworld_v4's physics (speeds per
    second, ``action_scale`` the maximum thrust, ``control_penalty`` times its norm)."""
    pursuer_speed: float = 0.2
    """v4: per-axis pursuer speed cap, arena units per second."""
    v4_touch_separation_capture: bool = False
    """v4 quirk: food is paid on touch and on separation, with a counter that can go negative."""
    v4_double_last_thrust: bool = False
    """v4 quirk: the last pursuer's thrust penalty is counted twice."""
    v4_spawn_in_obstacle: bool = False
    """v4 quirk: an episode's first spawns may overlap the obstacle."""
    v4_fixed_obstacle_body: bool = False
    """v4 quirk: the obstacle's physical radius is 0.1 whatever ``obstacle_radius``."""

    @property
    def obs_dim(self) -> int:
        if self.dynamics == "v4":
            per_ray = 8 if self.speed_features else 5
        else:
            per_ray = 7 if self.speed_features else 4
        return per_ray * self.n_sensors + 2 + int(self.include_id)


PRESETS: dict[str, WaterworldConfig] = {
    "paper": WaterworldConfig(),
    # waterworld_v4 of PettingZoo 1.25, its defaults.
    "pettingzoo": WaterworldConfig(
        n_pursuers=2,
        n_evaders=5,
        n_poison=10,
        n_coop=1,
        obstacle_radius=0.1,
        food_reward=10.0,
        poison_reward=-1.0,
        encounter_reward=0.01,
        control_penalty=-0.5,
        action_scale=0.5,
        evader_speed=0.1,
        poison_speed=0.1,
        random_obstacle=False,
        include_id=False,
        team_reward_sum=False,
        reset_advances_one_step=False,
        clip_actions=True,
        dynamics="v4",
        pursuer_speed=0.2,
        v4_touch_separation_capture=True,
        v4_double_last_thrust=True,
        v4_spawn_in_obstacle=True,
        v4_fixed_obstacle_body=True,
    ),
}

# waterworld_v4's option names where ours differ (accepted with the v4 dynamics).
V4_ALIASES = {
    "n_poisons": "n_poison",
    "pursuer_max_accel": "action_scale",
    "thrust_penalty": "control_penalty",
}
REF_ONLY_FLAGS = (
    "team_reward_sum",
    "reset_advances_one_step",
    "ref_corner_bounce",
    "ref_sensor_radius",
    "ref_obstacle_no_pushout",
)


def validate_config(cfg: WaterworldConfig) -> None:
    """Raises TypeError/ValueError naming the first invalid option."""
    check_int("n_pursuers", cfg.n_pursuers, 1, 100_000)
    check_int("n_evaders", cfg.n_evaders, 0, 100_000)
    check_int("n_poison", cfg.n_poison, 0, 100_000)
    check_int("n_coop", cfg.n_coop, 1)
    if cfg.n_coop > cfg.n_pursuers:
        raise ValueError(
            f"n_coop ({cfg.n_coop}) must be <= n_pursuers ({cfg.n_pursuers}), or no food can "
            "ever be caught"
        )
    check_int("n_sensors", cfg.n_sensors, 1, 4096)
    check_int("max_cycles", cfg.max_cycles, 1)
    check_float("sensor_range", cfg.sensor_range, 0.0, 2.0)
    if cfg.sensor_range == 0:
        raise ValueError("sensor_range must be > 0")
    check_float("radius", cfg.radius, 0.0, 0.099)
    if cfg.radius == 0:
        raise ValueError("radius must be > 0")
    check_float("obstacle_radius", cfg.obstacle_radius, 0.0, 0.399)
    for name in ("obstacle_x", "obstacle_y"):
        check_float(name, getattr(cfg, name), 0.0, 1.0)
    for name in ("food_reward", "poison_reward", "encounter_reward", "control_penalty"):
        check_float(name, getattr(cfg, name))
    check_float("action_scale", cfg.action_scale, 0.0)
    for name in ("evader_speed", "poison_speed"):
        check_float(name, getattr(cfg, name), 0.0, MAX_SPEED)
    check_float("local_ratio", cfg.local_ratio, 0.0, 1.0)
    check_bools(cfg, tuple(f.name for f in dataclasses.fields(cfg) if f.type == "bool"))
    if not isinstance(cfg.dynamics, str) or cfg.dynamics not in DYNAMICS:
        raise ValueError(f"dynamics must be one of {sorted(DYNAMICS)}, got {cfg.dynamics!r}")
    check_float("pursuer_speed", cfg.pursuer_speed, 0.0, V4_MAX_SPEED)
    if cfg.pursuer_speed == 0:
        raise ValueError("pursuer_speed must be > 0")
    if cfg.dynamics == "v4":
        for name in ("evader_speed", "poison_speed"):
            check_float(name, getattr(cfg, name), 0.0, V4_MAX_SPEED)
        for name in REF_ONLY_FLAGS:
            if getattr(cfg, name):
                raise ValueError(f"{name} is a REF option: it must be False with dynamics='v4'")


def _v4_options(options: dict[str, Any]) -> dict[str, Any]:
    """waterworld_v4's option names turned into ours (both names of one option: refused)."""
    options = dict(options)
    for alias, name in V4_ALIASES.items():
        if alias in options:
            if name in options:
                raise ValueError(f"give either {alias} or {name}, not both")
            options[name] = options.pop(alias)
    if "n_obstacles" in options:
        n = options.pop("n_obstacles")
        check_int("n_obstacles", n, 1, 1)  # one obstacle, as waterworld_v4's default
    if "obstacle_coord" in options:
        coord = options.pop("obstacle_coord")
        if any(k in options for k in ("obstacle_x", "obstacle_y", "random_obstacle")):
            raise ValueError(
                "give either obstacle_coord or obstacle_x / obstacle_y / random_obstacle"
            )
        if coord is None:
            options["random_obstacle"] = True
        else:
            if (
                isinstance(coord, (str, bytes))
                or not isinstance(coord, Sequence | np.ndarray)
                or len(coord) != 1
                or isinstance(coord[0], (str, bytes))
                or len(coord[0]) != 2
            ):
                raise ValueError(
                    f"obstacle_coord must be None or one (x, y) pair, e.g. [(0.5, 0.5)], got "
                    f"{coord!r}"
                )
            x, y = coord[0]
            options.update(random_obstacle=False, obstacle_x=x, obstacle_y=y)
    return options


def resolve_config(preset: str = "paper", **options: Any) -> WaterworldConfig:
    """Preset + options -> validated config; with the v4 dynamics waterworld_v4's option names
    (``n_poisons``, ``pursuer_max_accel``, ``thrust_penalty``, ``obstacle_coord``,
    ``n_obstacles``) are accepted too."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    if options.get("dynamics", PRESETS[preset].dynamics) == "v4":
        options = _v4_options(options)
    cfg = apply_overrides(PRESETS[preset], options, "waterworld")
    validate_config(cfg)
    return cfg


def to_struct(
    cfg: WaterworldConfig, num_envs: int, num_threads: int, seed: int, first_env: int = 0
):
    """The C config struct for a validated config."""
    return config_struct(
        "MadrlWaterworldConfig *",
        cfg,
        {"dynamics": DYNAMICS},
        num_envs=num_envs,
        num_threads=num_threads,
        seed=seed,
        first_env=first_env,
    )


@dataclass
class WaterworldState:
    """One env's state: obstacle centre (2,), positions and velocities as (n, 2) float64."""

    obstacle: np.ndarray
    pursuer_pos: np.ndarray
    pursuer_vel: np.ndarray
    food_pos: np.ndarray
    food_vel: np.ndarray
    poison_pos: np.ndarray
    poison_vel: np.ndarray
    step: int = 0


STATE_ARRAYS = (
    "obstacle",
    "pursuer_pos",
    "pursuer_vel",
    "food_pos",
    "food_vel",
    "poison_pos",
    "poison_vel",
)


class WaterworldEnv(NativeVecEnv):
    """``num_envs`` Waterworld envs stepped in one native call; see the module docstring."""

    env_id = "waterworld"
    kernel = "waterworld"
    agent_prefix = "pursuer"
    noop_action = np.zeros(ACTION_DIM, np.float32)
    metadata = {**NativeVecEnv.metadata, "render_fps": 15}

    _to_struct = staticmethod(to_struct)

    def _resolve(self, preset: str, options: dict[str, Any]) -> tuple[WaterworldConfig, tuple]:
        return resolve_config(preset, **options), ()

    @staticmethod
    def _n_agents(cfg: WaterworldConfig) -> int:
        return cfg.n_pursuers

    def _setup(self, cfg: WaterworldConfig) -> None:
        self.obs_shape = (cfg.obs_dim,)
        # REF declares +-10 and v4 +-sqrt(2) (values stay inside); the id column reaches n.
        bound = math.sqrt(2) if cfg.dynamics == "v4" else 10.0
        high = float(max(bound, cfg.n_pursuers)) if cfg.include_id else bound
        self.single_observation_space = gym.spaces.Box(
            np.float32(-bound), np.float32(high), self.obs_shape, np.float32
        )
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._allocate()

    def _allocate(self) -> None:
        self._allocate_step_buffers(
            "MadrlWaterworldStepOut *",
            {"food_caught": "food_caught", "poison_caught": "poison_caught"},
            {
                "episode_food": "food_caught",
                "episode_poison": "poison_caught",
                "episode_wall_bounces": "wall_bounces",
                "episode_obstacle_bounces": "obstacle_bounces",
            },
        )
        if self.config.dynamics != "v4":  # REF counts no bounces (the kernel writes 0)
            for key in ("wall_bounces", "obstacle_bounces"):
                del self._episode[key]
        self._actions = np.zeros((self.num_envs, self.num_agents, ACTION_DIM), np.float32)
        self._actions_ptr = _native.pointer(self._actions)

    def _step(self, actions: Any) -> tuple:
        """``actions``: floats ``(num_envs, n_pursuers, 2)``, finite."""
        return self._step_continuous(actions)

    def _render(self, index: int) -> np.ndarray:
        s = self.get_state(index)
        cfg = self.config
        if cfg.dynamics == "v4":
            return render.waterworld_v4_frame(
                s, cfg.radius, cfg.obstacle_radius, cfg.n_sensors, cfg.sensor_range
            )
        return render.waterworld_frame(
            s, cfg.radius, cfg.obstacle_radius, cfg.n_sensors, cfg.sensor_range
        )

    # -- state access --------------------------------------------------------------------------
    def _shapes(self) -> dict[str, tuple[int, ...]]:
        cfg = self.config
        return {
            "obstacle": (2,),
            "pursuer_pos": (cfg.n_pursuers, 2),
            "pursuer_vel": (cfg.n_pursuers, 2),
            "food_pos": (cfg.n_evaders, 2),
            "food_vel": (cfg.n_evaders, 2),
            "poison_pos": (cfg.n_poison, 2),
            "poison_vel": (cfg.n_poison, 2),
        }

    @exclusive
    def get_state(self, index: int = 0) -> WaterworldState:
        """A copy of env ``index``'s obstacle, positions, velocities and step counter."""
        self._check_open()
        self.check_index(index)
        s = WaterworldState(**{k: np.zeros(v, np.float64) for k, v in self._shapes().items()})
        c, keep = _native.pointer_struct(
            "MadrlWaterworldState *", {k: getattr(s, k) for k in STATE_ARRAYS}
        )
        _native.check(lib.madrl_waterworld_get_state(self._handle, int(index), c))
        s.step = int(c.step)
        del keep
        return s

    @exclusive
    def set_state(self, index: int, state: WaterworldState) -> np.ndarray:
        """Replaces env ``index``'s state (episode statistics restart); returns its new obs.

        Every value is checked before anything changes (a rejected state leaves the env as it
        was): finite numbers, velocities within ±1e6, the obstacle and the pursuers in the
        arena [0, 1]², no pursuer centre inside the obstacle (except on a wall, where a push-out
        leaves it, or with ``ref_obstacle_no_pushout``), food and poison in the arena unless
        ``ref_corner_bounce``, an obstacle that leaves room to respawn items, and ``step`` in
        ``[0, max_cycles)``.
        """
        self._check_open()
        self.check_index(index)
        check_state_type(state, WaterworldState)
        arrays = {}
        for name, shape in self._shapes().items():
            value = np.asarray(getattr(state, name))
            if value.shape != shape:
                raise ValueError(f"state.{name} must have shape {shape}, got {value.shape}")
            if value.dtype.kind not in "fiu" or not np.isfinite(value).all():
                raise ValueError(f"state.{name} must hold finite numbers")
            arrays[name] = np.ascontiguousarray(value, dtype=np.float64)
        check_int("state.step", state.step, 0, self.config.max_cycles - 1)
        c, keep = _native.pointer_struct("MadrlWaterworldState *", arrays)
        c.step = int(state.step)
        _native.check(lib.madrl_waterworld_set_state(self._handle, int(index), c, self._obs_ptr))
        del keep
        return self._obs[index]

    @exclusive
    def state(self, index: int = 0) -> np.ndarray:
        """Global state of env ``index`` (the PettingZoo adapter's ``state()``): the positions
        and velocities of every object as float32, in the order obstacle centre (2), pursuer
        positions and velocities (``n_pursuers`` x 2 each), food positions and velocities,
        poison positions and velocities, each block flattened row by row."""
        s = self.get_state(index)
        return np.concatenate([getattr(s, name).ravel() for name in STATE_ARRAYS]).astype(
            np.float32
        )

    def state_space(self) -> gym.spaces.Box:
        """Unbounded: with ``ref_corner_bounce`` items leave the arena."""
        size = sum(int(np.prod(shape)) for shape in self._shapes().values())
        return gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)


# Options of pettingzoo 1.25.0's waterworld_v4 that mean what ours of the same name do.
WATERWORLD_V4_OPTIONS = (
    "n_pursuers",
    "n_evaders",
    "n_coop",
    "n_sensors",
    "max_cycles",
    "sensor_range",
    "radius",
    "obstacle_radius",
    "food_reward",
    "poison_reward",
    "encounter_reward",
    "local_ratio",
    "speed_features",
)


def waterworld_v4_kwargs(cfg: WaterworldConfig) -> dict[str, Any]:
    """``waterworld_v4.parallel_env`` options (pettingzoo 1.25.0) that mean what ours do.

    With the v4 dynamics that is every option (the same env).  With REF's: the counts (v4 says
    ``n_poisons``), episode length, geometry and rewards; speeds, thrust penalty and obstacle
    placement stay v4's own, as its physics engine gives them other units."""
    kwargs = {name: getattr(cfg, name) for name in WATERWORLD_V4_OPTIONS}
    kwargs["n_poisons"] = cfg.n_poison
    if cfg.dynamics == "v4":
        kwargs.update(
            n_obstacles=1,
            obstacle_coord=None
            if cfg.random_obstacle
            else [(float(cfg.obstacle_x), float(cfg.obstacle_y))],
            pursuer_max_accel=cfg.action_scale,
            pursuer_speed=cfg.pursuer_speed,
            evader_speed=cfg.evader_speed,
            poison_speed=cfg.poison_speed,
            thrust_penalty=cfg.control_penalty,
        )
    return kwargs
