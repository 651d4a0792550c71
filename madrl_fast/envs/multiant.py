"""Multi-Ant: the legs of a MuJoCo ant are the agents and walk it forwards (spec section 4).

``make("multiant", num_envs=..., n_legs=4, num_threads=1, **options)`` builds a
:class:`MultiAntEnv`; every option is a field of :class:`MultiAntConfig` (the ``paper`` preset is
REF's defaults).  The model is generated for any ``n_legs`` in [3, 64] (see
:mod:`madrl_fast.envs.multiant_model`); the ``num_envs`` simulations are stepped together by
``mujoco.batch.Batch`` on ``num_threads`` threads, and observations and rewards are computed with
numpy over the whole batch.

Action (``Box(-1, 1, (2,))`` per leg): hip and ankle torques.  REF does not clip, so any finite
value is accepted and MuJoCo clamps the torque at ±150 (``clip_actions=True`` clips to the box).
Each env step applies the joint action for ``frame_skip`` = 5 substeps of 0.02 s (dt = 0.1 s)
and then runs MuJoCo's forward pass, so positions, centre of mass and contact wrenches all
describe the new state (REF does the same).

Observation of leg ``i`` (41 values, with ``L = i − 1``, ``R = i + 1`` modulo ``n_legs``),
each value plus Gaussian noise of the listed std from the env's own stream:

=======  ==========================================================  ===============
 slice    content                                                     noise std
=======  ==========================================================  ===============
 0–4      torso height and orientation quaternion ``qpos[2:7]``       ``pos_noise``
 5–10     torso linear and angular velocity ``qvel[0:6]``             ``vel_noise``
 11–12    own hip and ankle angles                                    ``pos_noise``
 13–14    own hip and ankle angular velocities                        ``vel_noise``
 15–16    L's hip and ankle angles                                    ``pos_noise``
 17–18    L's hip and ankle velocities                                ``vel_noise``
 19–20    R's hip and ankle angles                                    ``pos_noise``
 21–22    R's hip and ankle velocities                                ``vel_noise``
 23–40    external contact wrenches ``cfrc_ext`` (6 each: torque,     ``force_noise``
          force) of the bodies leg_i, hip_i, ankle_i, clipped to
          [−1, 1]
=======  ==========================================================  ===============

No agent index is included (spec 5.1): the observation length does not depend on ``n_legs``.
The observation space is ``Box(±1e10)``: MuJoCo restarts a simulation whose state passes 1e10,
and observations are clipped to it (a non-finite value, which only the final observation of a
simulation that blew up can hold, reads 0), so they are always finite.

Reward, the same for every leg (REF has no local rewards; ``local_return`` and
``global_return`` are therefore equal): ``(x(t) − x(t−1))/dt − ctrl_cost · Σ a² −
contact_cost · Σ clip(cfrc_ext, −1, 1)² + survive_reward``, where ``x`` is the torso's centre of
mass (MuJoCo's ``subtree_com`` of the torso: the whole ant's), ``Σ a²`` runs over the env's
joint action (as applied, i.e. after ``clip_actions``) and the contact sum over every body.
Rewards and returns are computed in float64 and stored saturated to ±3.4e38 (float32's largest),
so huge actions give huge but finite penalties; a step whose ``x`` is not finite (the simulation
blew up and terminates) has no progress term.

An env terminates when its state (qpos, qvel) is non-finite, when MuJoCo had to reset it for
numerical instability during the step (MuJoCo then warns and restarts it from the default
pose), or when the torso height leaves ``[healthy_z_min, healthy_z_max]`` = [0.26, 1.0]; it
truncates after ``max_cycles`` steps.  Reset: ``qpos = qpos0 + U(−0.1, 0.1)`` per coordinate
(quaternion included, as REF), ``qvel = 0.1 · N(0, 1)``.

REF's ``ts``, ``integrator`` and ``reward_mech`` arguments, which it ignored (spec 4.1, 7.6), are
not offered: the model fixes 0.02 s and RK4, and every leg always gets the team reward.

Randomness (reset and observation noise) comes from :class:`~madrl_fast.envs.counter_rng.
CounterRng`, one stream per env keyed by ``(seed, env)``: results do not depend on
``num_threads`` (MuJoCo's batch is bit-identical at any thread count) nor on the other envs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from madrl_fast.envs.base import (
    FLOAT32_MAX,
    VecEnv,
    apply_overrides,
    check_bools,
    check_float,
    check_int,
    check_runtime,
    check_state_type,
    exclusive,
)
from madrl_fast.envs.counter_rng import CounterRng
from madrl_fast.envs.mujoco_gl import Batch, mujoco
from madrl_fast.envs.multiant_model import (
    MAX_LEGS,
    MIN_LEGS,
    ROOT_NQ,
    TIMESTEP_S,
    LegTables,
    compile_ant,
)

ACTION_DIM = 2
OBS_DIM = 41
OBS_BOUND = 1e10  # MuJoCo's mjMAXVAL: a state value beyond it makes MuJoCo restart the simulation
NOISE_STD_MAX = 10.0
FORWARD_STAGE = mujoco.mjtStage.mjSTAGE_ACC  # positions, COM and contact wrenches all current
# MuJoCo's warnings for a state it had to reset (Batch.warning[..., 1] counts them).
UNSTABLE = np.array(
    [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL)]
    + [int(mujoco.mjtWarning.mjWARN_BADQACC)]
)


@dataclass(frozen=True)
class MultiAntConfig:
    """Multi-Ant options; the defaults are the ``paper`` preset (REF's)."""

    n_legs: int = 4
    """Legs (agents); the curriculum uses 3 … 10."""
    leg_length: float = 0.282
    """Radius of the hip circle."""
    frame_skip: int = 5
    """Simulator substeps of 0.02 s per env step."""
    max_cycles: int = 500
    """Steps before truncation (the paper trainer's path length)."""
    pos_noise: float = 1e-3
    """Std of the noise on observed positions and angles."""
    vel_noise: float = 1e-3
    """Std of the noise on observed velocities."""
    force_noise: float = 1e-3
    """Std of the noise on observed contact wrenches."""
    reset_qpos_noise: float = 0.1
    """Reset: qpos0 plus U(-x, x) per coordinate."""
    reset_qvel_noise: float = 0.1
    """Reset: qvel is x times N(0, 1) per coordinate."""
    ctrl_cost: float = 0.5
    """Weight of the squared joint action."""
    contact_cost: float = 0.5e-3
    """Weight of the squared clipped contact wrenches."""
    survive_reward: float = 1.0
    """Bonus per step alive."""
    healthy_z_min: float = 0.26
    """Terminate below this torso height."""
    healthy_z_max: float = 1.0
    """Terminate above this torso height."""
    clip_actions: bool = False
    """Clip actions to [-1, 1] (REF does not)."""

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return self.frame_skip * TIMESTEP_S


PRESETS: dict[str, MultiAntConfig] = {"paper": MultiAntConfig()}


def validate_config(cfg: MultiAntConfig) -> None:
    """Raises TypeError/ValueError naming the first invalid option."""
    check_int("n_legs", cfg.n_legs, MIN_LEGS, MAX_LEGS)
    check_float("leg_length", cfg.leg_length, 0.01, 2.0)
    check_int("frame_skip", cfg.frame_skip, 1, 1000)
    check_int("max_cycles", cfg.max_cycles, 1)
    for name in ("pos_noise", "vel_noise", "force_noise", "reset_qpos_noise", "reset_qvel_noise"):
        check_float(name, getattr(cfg, name), 0.0, NOISE_STD_MAX)
    for name in ("ctrl_cost", "contact_cost", "survive_reward"):
        check_float(name, getattr(cfg, name))
    check_float("healthy_z_min", cfg.healthy_z_min)
    check_float("healthy_z_max", cfg.healthy_z_max, cfg.healthy_z_min)
    check_bools(cfg, ("clip_actions",))


def resolve_config(preset: str = "paper", **options: Any) -> MultiAntConfig:
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    cfg = apply_overrides(PRESETS[preset], options, "multiant")
    validate_config(cfg)
    return cfg


def observation_tables(
    tables: LegTables, nq: int, nv: int, cfg: MultiAntConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Where each leg's 41 values come from, and their noise std.

    The env gathers observations from one float64 row per env, ``[qpos | qvel | clipped
    cfrc_ext (nbody x 6)]``; returns the ``(n_legs, 41)`` column indices into that row and the
    ``(41,)`` noise stds (the module docstring's table).
    """
    qvel0, wrench0 = nq, nq + nv
    rows = []
    for i in range(tables.n_legs):
        left, right = tables.neighbours[i]
        cols = [*range(2, ROOT_NQ), *(qvel0 + np.arange(6))]
        for leg in (i, left, right):
            cols += [*tables.qpos[leg], *(qvel0 + tables.qvel[leg])]
        for body in tables.bodies[i]:
            cols += [*(wrench0 + 6 * body + np.arange(6))]
        rows.append(cols)
    index = np.array(rows, np.int64)
    joint_noise = [cfg.pos_noise] * 2 + [cfg.vel_noise] * 2
    std = np.array(
        [cfg.pos_noise] * 5 + [cfg.vel_noise] * 6 + joint_noise * 3 + [cfg.force_noise] * 18
    )
    assert index.shape == (tables.n_legs, OBS_DIM) and std.shape == (OBS_DIM,)
    return index, std


@dataclass
class MultiAntState:
    """One env's physical state: ``qpos`` (7 + 2 n_legs,), ``qvel`` (6 + 2 n_legs,), step."""

    qpos: np.ndarray
    qvel: np.ndarray
    step: int = 0


class MultiAntEnv(VecEnv):
    """``num_envs`` Multi-Ant simulations stepped as one ``mujoco`` batch; see the module doc."""

    env_id = "multiant"
    agent_prefix = "leg"
    noop_action = np.zeros(ACTION_DIM, np.float32)
    metadata = {**VecEnv.metadata, "render_fps": 10}

    def __init__(
        self,
        num_envs: int = 1,
        seed: int = 0,
        num_threads: int = 1,
        preset: str = "paper",
        first_env: int = 0,
        **options: Any,
    ) -> None:
        super().__init__()
        self._closed = True  # until everything exists
        check_runtime(num_envs, num_threads, seed, first_env)
        self.first_env = first_env
        self.config = cfg = resolve_config(preset, **options)
        self.preset = preset
        self.num_envs, self.num_agents, self.num_threads = num_envs, cfg.n_legs, num_threads
        self.model, self.tables = compile_ant(cfg.n_legs, cfg.leg_length)
        self.batch = Batch(self.model, num_envs, num_threads)
        self.obs_shape = (OBS_DIM,)
        self.single_observation_space = gym.spaces.Box(
            -OBS_BOUND, OBS_BOUND, self.obs_shape, np.float32
        )
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self._bind()
        self._allocate()
        self._renderer = None  # an AntRenderer, made by the first render()
        self._rng = CounterRng(num_envs, seed, first_env)
        self._closed = False
        self._reset_rows(np.arange(num_envs))
        self._ctor = dict(
            num_envs=num_envs, seed=seed, num_threads=num_threads, preset=preset, **options
        )
        if first_env:  # envs first_env... of a larger run (a Ray worker's share)
            self._ctor["first_env"] = first_env

    # -- setup ---------------------------------------------------------------------------------
    def _bind(self) -> None:
        b, m = self.batch, self.model
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._cfrc = b.bind("cfrc_ext")  # (n, nbody, 6), outputs refreshed by every call
        self._com = b.bind("subtree_com")  # (n, nbody, 3)
        self._qpos0 = m.qpos0.copy()
        self._index, self._noise_std = observation_tables(self.tables, m.nq, m.nv, self.config)

    def _allocate(self) -> None:
        n, a, m = self.num_envs, self.num_agents, self.model
        self._obs = np.zeros((n, a, OBS_DIM), np.float32)
        self._final_obs = np.zeros_like(self._obs)
        self._rewards = np.zeros((n, a), np.float32)
        self._terminated = np.zeros(n, bool)
        self._truncated = np.zeros(n, bool)
        self._done = np.zeros(n, bool)
        self._actions = np.zeros((n, a, ACTION_DIM), np.float32)
        self._source = np.zeros((n, m.nq + m.nv + 6 * m.nbody))  # the rows obs are gathered from
        self._wrenches = self._source[:, m.nq + m.nv :].reshape(n, m.nbody, 6)
        self._x = np.zeros(n)  # torso centre-of-mass x after the last step or reset
        self._steps = np.zeros(n, np.int32)  # the episode clock (set_state may set it)
        self._length = np.zeros(n, np.int32)  # steps since the reset or set_state
        self._return = np.zeros(n)  # running, in float64; published as float32
        self._episode = {
            "return": np.zeros((n, a), np.float32),
            "local_return": np.zeros((n, a), np.float32),
            "global_return": np.zeros(n, np.float32),
            "length": np.zeros(n, np.int32),
        }

    # -- physics -> observations ---------------------------------------------------------------
    def _observe(self, rows: np.ndarray | slice) -> None:
        """Writes ``obs[rows]`` (and ``_x[rows]``) from the batch's current state and outputs,
        clipped to the observation space (non-finite values read 0)."""
        m = self.model
        whole = isinstance(rows, slice)
        src = self._source if whole else np.empty((len(rows), self._source.shape[1]))
        src[:, : m.nq] = self._qpos[rows]
        src[:, m.nq : m.nq + m.nv] = self._qvel[rows]
        wrenches = src[:, m.nq + m.nv :]
        np.clip(self._cfrc[rows].reshape(len(src), -1), -1.0, 1.0, out=wrenches)
        if not whole:
            self._source[rows] = src
        obs = src[:, self._index]  # (rows, n_legs, 41)
        noise = self._rng.normal(rows, self.num_agents * OBS_DIM)
        obs += noise.reshape(obs.shape) * self._noise_std
        np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_BOUND, neginf=-OBS_BOUND)
        np.clip(obs, -OBS_BOUND, OBS_BOUND, out=obs)
        self._obs[rows] = obs
        self._x[rows] = self._com[rows, self.tables.torso_body, 0]

    def _reset_rows(self, rows: np.ndarray) -> None:
        """Resets the envs ``rows`` (sorted) with REF's reset noise and observes them."""
        if len(rows) == 0:
            return
        b, cfg, m = self.batch, self.config, self.model
        ids = None if len(rows) == self.num_envs else rows
        b.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        noise = cfg.reset_qpos_noise
        self._qpos[rows] = self._qpos0 + self._rng.uniform(rows, m.nq, -noise, noise)
        self._qvel[rows] = cfg.reset_qvel_noise * self._rng.normal(rows, m.nv)
        b.forward(ids, stage=FORWARD_STAGE)
        self._steps[rows] = 0
        self._length[rows] = 0
        self._return[rows] = 0.0
        self._observe(rows)

    # -- VecEnv hooks --------------------------------------------------------------------------
    def _reset(self, seed: int | None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._rng.seed(seed)
        self._reset_rows(np.arange(self.num_envs))
        return self._obs, {}

    def _step(self, actions: Any) -> tuple:
        """``actions``: floats ``(num_envs, n_legs, 2)``, finite."""
        cfg = self.config
        acts = self._continuous_actions(actions, self._actions)
        if cfg.clip_actions:
            np.clip(acts, -1.0, 1.0, out=acts)
        # Leg-major actuators (LegTables.actuator is 2i, 2i + 1): one reshape is the scatter.
        self._ctrl[:] = acts.reshape(self.num_envs, -1)
        x_before = self._x.copy()
        self.batch.step(nstep=cfg.frame_skip, stage=FORWARD_STAGE)
        self._observe(slice(None))

        wrenches = self._wrenches
        reward = (self._x - x_before) / cfg.dt
        reward[~np.isfinite(reward)] = 0.0  # a blown-up simulation: it terminates below
        reward -= cfg.ctrl_cost * np.einsum("eaj,eaj->e", acts, acts, dtype=np.float64)
        reward -= cfg.contact_cost * np.einsum("ebk,ebk->e", wrenches, wrenches)
        reward += cfg.survive_reward
        np.clip(reward, -FLOAT32_MAX, FLOAT32_MAX, out=reward)
        self._rewards[:] = reward[:, None]
        self._return += reward
        self._steps += 1
        self._length += 1

        height = self._qpos[:, 2]
        finite = np.isfinite(self._qpos).all(1) & np.isfinite(self._qvel).all(1)
        # MuJoCo resets a simulation whose state blew up and counts a warning; the count stays
        # until the reset that this termination triggers clears it.
        blew_up = self.batch.warning[:, UNSTABLE, 1].any(1)
        healthy = (height >= cfg.healthy_z_min) & (height <= cfg.healthy_z_max)
        np.logical_not(finite & healthy & ~blew_up, out=self._terminated)
        np.logical_and(self._steps >= cfg.max_cycles, ~self._terminated, out=self._truncated)
        np.logical_or(self._terminated, self._truncated, out=self._done)
        if self._done.any():
            self._end_episodes(np.flatnonzero(self._done))
        info = {
            "final_obs": self._final_obs,
            "_final_obs": self._done,
            "episode": self._episode,
            "_episode": self._done,
        }
        return self._obs, self._rewards, self._terminated, self._truncated, info

    def _end_episodes(self, rows: np.ndarray) -> None:
        """Publishes the statistics and final observations of ``rows``, then autoresets them."""
        ep = self._episode
        returns = np.clip(self._return[rows], -FLOAT32_MAX, FLOAT32_MAX)
        ep["return"][rows] = returns[:, None]
        ep["local_return"][rows] = returns[:, None]
        ep["global_return"][rows] = returns
        ep["length"][rows] = self._length[rows]
        self._final_obs[rows] = self._obs[rows]
        self._reset_rows(rows)

    def _render(self, index: int) -> np.ndarray:
        """MuJoCo's offscreen frame of env ``index``; a RuntimeError naming what to install
        where no OpenGL backend is available (see :mod:`madrl_fast.envs.mujoco_gl`)."""
        if self._renderer is None:
            from madrl_fast.envs.multiant_render import AntRenderer

            self._renderer = AntRenderer(self.model, self.tables.torso_body)
        return self._renderer.frame(self.batch.get_data(index))

    def _close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.batch = None
        self._qpos = self._qvel = self._ctrl = self._cfrc = self._com = None

    # -- state access --------------------------------------------------------------------------
    @exclusive
    def get_state(self, index: int = 0) -> MultiAntState:
        """A copy of env ``index``'s qpos, qvel and step counter."""
        self._check_open()
        self.check_index(index)
        return MultiAntState(
            self._qpos[index].copy(), self._qvel[index].copy(), int(self._steps[index])
        )

    @exclusive
    def set_state(self, index: int, state: MultiAntState) -> np.ndarray:
        """Replaces env ``index``'s state (clock, controls and episode statistics restart);
        returns its new observation.  ``qpos`` and ``qvel`` must hold finite numbers (MuJoCo
        restarts a simulation beyond its 1e10 limit at the next step, which then terminates;
        observations are clipped to ±1e10) and ``step`` be in ``[0, max_cycles)``; a rejected
        state leaves the env as it was."""
        self._check_open()
        self.check_index(index)
        check_state_type(state, MultiAntState)
        m = self.model
        for name, size in (("qpos", m.nq), ("qvel", m.nv)):
            value = np.asarray(getattr(state, name))
            if value.shape != (size,):
                raise ValueError(f"state.{name} must have shape ({size},), got {value.shape}")
            if value.dtype.kind not in "fiu" or not np.isfinite(value).all():
                raise ValueError(f"state.{name} must hold finite numbers")
        check_int("state.step", state.step, 0, self.config.max_cycles - 1)
        rows = np.array([index])
        self.batch.reset(rows, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[index] = state.qpos
        self._qvel[index] = state.qvel
        self.batch.forward(rows, stage=FORWARD_STAGE)
        self._steps[index] = state.step
        self._length[index] = 0  # the return and length restart, as in the native kernels
        self._return[index] = 0.0
        self._observe(rows)
        return self._obs[index]

    @exclusive
    def state(self, index: int = 0) -> np.ndarray:
        """Global state of env ``index`` (the PettingZoo adapter's ``state()``): the MuJoCo
        state ``qpos`` (7 + 2 n_legs) then ``qvel`` (6 + 2 n_legs), as float32."""
        self._check_open()
        self.check_index(index)
        return np.concatenate([self._qpos[index], self._qvel[index]]).astype(np.float32)

    def state_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-np.inf, np.inf, (self.model.nq + self.model.nv,), np.float32)
