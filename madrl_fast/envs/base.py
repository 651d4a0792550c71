"""The vectorised environment contract shared by every task (DESIGN section 4).

A ``VecEnv`` steps ``num_envs`` copies of one task, each with ``num_agents`` agents, in one native
call.  Arrays returned by ``reset`` and ``step`` (and those inside ``info``) are views of the env's
own buffers: they stay valid until the next call on the env, so learners copy what they keep.

Autoreset is same-step: when env ``e``'s episode ends, ``terminated[e]`` or ``truncated[e]`` is
set, ``info["final_obs"][e]`` holds the episode's last observation, ``info["episode"]`` holds its
statistics, and ``obs[e]`` is already the first observation of the next episode.  The boolean
masks ``info["_final_obs"]`` and ``info["_episode"]`` say which envs ended.

Copies: ``pickle``, ``cloudpickle`` and ``copy.deepcopy`` copy an env as its construction
arguments plus what is needed to continue (:meth:`VecEnv.__reduce__`): a copy of a freshly made
env, or of one just reset with a seed, is built from the same arguments (and reset with that
seed), so it plays the same episodes as the original from there on, independently of it.  A copy
of an env that has stepped since (or was reset without a seed) is rebuilt, reset with the latest
seed, and given each env's state through ``set_state`` where the task has it (Pursuit,
Waterworld, Multi-Ant): positions, velocities, map and step counter are the original's, while
the random stream restarts from that seed and the episode statistics restart (the kernels'
generators cannot be saved); a task without ``set_state`` (Multi-Walker) gives a copy at the
start of a fresh episode.  A closed env copies as a closed env.

Threads: separate envs may be used from separate threads at the same time.  One env serves one
call at a time: a call (``reset``, ``step``, ``render``, ``get_state``, ``set_state``, ...) made
while another thread's call on the same env is in progress raises :class:`EnvBusyError` at once
and changes nothing; ``close()`` waits for a call in progress, then closes.  Bad arguments raise
before any env advances, so a failed call leaves every env as it was.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode


class ClosedEnvError(RuntimeError):
    """Raised when an env is used after ``close()``."""


class EnvBusyError(RuntimeError):
    """Raised when an env is called while another thread's call on it is in progress."""


FLOAT32_MAX = float(np.finfo(np.float32).max)

_Method = TypeVar("_Method", bound=Callable[..., Any])


def exclusive(method: _Method) -> _Method:
    """Runs an env method only while no other thread is inside one (``VecEnv._busy``); the
    calling thread may nest them (``render`` reads ``get_state``)."""

    @functools.wraps(method)
    def guarded(self: VecEnv, *args: Any, **kwargs: Any) -> Any:
        if not self._busy.acquire(blocking=False):
            raise self._busy_error()
        try:
            return method(self, *args, **kwargs)
        finally:
            self._busy.release()

    return guarded  # type: ignore[return-value]


def apply_overrides(config: Any, overrides: dict[str, Any], what: str) -> Any:
    """Returns a copy of a config dataclass with ``overrides`` applied, naming unknown keys."""
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise TypeError(f"unknown {what} option(s) {unknown}; valid options: {sorted(names)}")
    return dataclasses.replace(config, **overrides)


def check_int(name: str, value: Any, low: int, high: int = 2**31 - 1) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")


def check_runtime(num_envs: Any, num_threads: Any, seed: Any, first_env: Any = 0) -> None:
    """Validates the constructor arguments every vectorised env takes (``first_env``: the global
    index of env 0, whose random stream is keyed by ``(seed, first_env + e)``)."""
    check_int("num_envs", num_envs, 1, 2**20)
    check_int("num_threads", num_threads, 1, 256)
    check_int("seed", seed, 0, 2**64 - 1)
    check_int("first_env", first_env, 0, 2**40)


def check_float(name: str, value: Any, low: float = -np.inf, high: float = np.inf) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    if not (np.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name} must be finite and in [{low}, {high}], got {value}")


# The unsigned dtype of each integer width, and the bare reduction (ndarray.max() adds a Python
# wrapper): both on every step's action check.
_UNSIGNED = {size: np.dtype(f"u{size}") for size in (1, 2, 4, 8)}
_max = np.maximum.reduce
_NATIVE_INT64 = np.dtype(np.int64)  # the canonical descriptor: `is` also rules out '>i8'


def _discrete_range_error(actions: np.ndarray, n: int, name: str) -> None:
    raise ValueError(
        f"{name} must be in [0, {n - 1}], got values in [{actions.min()}, {actions.max()}]"
    )


def native_order(array: np.ndarray) -> np.ndarray:
    """``array`` in the machine's byte order (a big-endian ``'>i4'`` array is converted), so that
    views and comparisons read its values."""
    return array if array.dtype.isnative else array.astype(array.dtype.newbyteorder("="))


def exact_int_array(name: str, value: Any, dtype: Any, low: int, high: int) -> np.ndarray:
    """``value`` as a C-contiguous array of the integer ``dtype``, refusing (naming ``name``)
    anything but integers and bools in ``[low, high]``, so the cast can never change a value
    (2**32 + 3 stored as 3, 256 as 0, 7 as True)."""
    value = np.asarray(value)
    if value.dtype.kind not in "biu":
        raise TypeError(f"{name} must be integer or bool, got dtype {value.dtype}")
    if value.size:
        lo, hi = int(value.min()), int(value.max())
        if lo < low or hi > high:
            raise ValueError(
                f"{name} must hold values in [{low}, {high}], got values in [{lo}, {hi}]"
            )
    return np.ascontiguousarray(value, dtype=dtype)


def check_state_type(state: Any, cls: type) -> None:
    if not isinstance(state, cls):
        raise TypeError(f"state must be a {cls.__name__}, got {type(state).__name__}")


def check_bools(cfg: Any, names: tuple[str, ...]) -> None:
    for name in names:
        if not isinstance(getattr(cfg, name), (bool, np.bool_)):
            raise TypeError(f"{name} must be a bool, got {getattr(cfg, name)!r}")


def config_struct(ctype: str, cfg: Any, enums: dict[str, dict[str, int]], **runtime: Any):
    """The C config struct of a validated config dataclass: field for field, string options
    mapped through ``enums``, plus the runtime fields (num_envs, num_threads, seed).

    The struct's fields and the dataclass fields plus ``runtime`` must correspond one to one: a
    C field left out would silently stay 0, so any mismatch raises ``TypeError`` naming it.
    """
    from madrl_fast._native import ffi

    check_mirrors(ctype, cfg, runtime, enums)
    c = ffi.new(ctype)
    c_types = dict(ffi.typeof(c).item.fields)
    for name, value in runtime.items():
        setattr(c, name, value)
    for field in dataclasses.fields(cfg):
        value = getattr(cfg, field.name)
        if c_types[field.name].type.cname == "float":
            check_float32(field.name, value)
        setattr(c, field.name, enums[field.name][value] if field.name in enums else value)
    return c


def check_float32(name: str, value: float) -> None:
    """Refuses a value that a float32 config field would store as inf or as 0."""
    stored = np.float32(value) if abs(value) <= FLOAT32_MAX else np.float32(np.inf)
    if np.isfinite(value) and not np.isfinite(stored):
        raise ValueError(f"{name} must fit in float32 (|value| <= {FLOAT32_MAX:.7g}), got {value}")
    if value != 0 and stored == 0:
        raise ValueError(f"{name} is too small for float32 (it would be stored as 0), got {value}")


def check_mirrors(ctype: str, cfg: Any, runtime: Iterable[str], enums: Iterable[str] = ()) -> None:
    """Raises ``TypeError`` unless the C struct ``ctype`` has exactly the fields of the config
    dataclass ``cfg`` plus the ``runtime`` names, naming every field either side lacks."""
    from madrl_fast._native import ffi

    struct = ffi.typeof(ctype)
    if struct.kind == "pointer":
        struct = struct.item
    c_names = {name for name, _ in struct.fields}
    config_names = {f.name for f in dataclasses.fields(cfg)}
    runtime = set(runtime)
    problems = []
    if missing := sorted(c_names - config_names - runtime):
        problems.append(f"C fields without a Python twin: {missing}")
    if extra := sorted((config_names | runtime) - c_names):
        problems.append(f"Python fields without a C twin: {extra}")
    if twice := sorted(config_names & runtime):
        problems.append(f"fields given both by the config and at runtime: {twice}")
    if stray := sorted(set(enums) - config_names):
        problems.append(f"enum mappings for fields the config lacks: {stray}")
    if problems:
        raise TypeError(
            f"{struct.cname} and {type(cfg).__name__} must correspond field for field; "
            + "; ".join(problems)
        )


def check_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**64:
        raise ValueError(f"seed must be None or an integer in [0, 2**64), got {seed!r}")
    return int(seed)


def restore_env(cls: type, ctor: dict[str, Any], snapshot: dict[str, Any]) -> VecEnv:
    """Rebuilds a copied env: ``cls(**ctor)``, reset with the latest seed, each env's state set
    (``VecEnv.__reduce__`` made the arguments)."""
    env = cls(**ctor)
    if snapshot["closed"]:
        env.close()
        return env
    if snapshot["reset_seed"] is not None:
        env.reset(seed=snapshot["reset_seed"])
    for index, state in enumerate(snapshot["states"] or ()):
        env.set_state(index, state)
    env._moved = snapshot["states"] is not None
    return env


class VecEnv:
    """Base class: buffer ownership, the closed-state guard, and the Gymnasium-style API."""

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": ["rgb_array"],
    }
    env_id: str = ""  # the task's id in madrl_fast.registry (set by every registered env class)
    num_envs: int
    num_agents: int
    agent_prefix: str = "agent"
    noop_action: Any = None  # an action that does nothing, where the task has one
    single_observation_space: gym.Space
    single_action_space: gym.Space

    def __init__(self) -> None:
        self._closed = False
        self._busy = threading.RLock()  # held by the thread whose call is in progress
        # What a copy needs (see the module docstring): the constructor's keyword arguments
        # (set by the subclass constructor), the seed of the latest seeded reset, and whether
        # the env has moved since construction or that reset.
        self._ctor: dict[str, Any] | None = None
        self._reset_seed: int | None = None
        self._moved = False

    def _busy_error(self) -> EnvBusyError:
        return EnvBusyError(
            f"{type(self).__name__} is in use by another thread's call: an env serves one call "
            "at a time (give each thread its own env)"
        )

    # -- subclass hooks ------------------------------------------------------------------------
    def _reset(self, seed: int | None) -> tuple[np.ndarray, dict[str, Any]]:
        raise NotImplementedError

    def _step(self, actions: np.ndarray) -> tuple:
        raise NotImplementedError

    def _render(self, index: int) -> np.ndarray:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    # -- public API ----------------------------------------------------------------------------
    @exclusive
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every env; with ``seed``, env ``e`` is re-seeded from ``(seed, e)``."""
        self._check_open()
        if options:
            raise ValueError(f"options are not supported, got {options!r}")
        seed = check_seed(seed)
        result = self._reset(seed)
        if seed is not None:
            self._reset_seed = seed
        self._moved = seed is None  # an unseeded reset draws from the running stream
        return result

    def step(self, actions: np.ndarray) -> tuple:
        """Steps every env: returns ``(obs, rewards, terminated, truncated, info)``."""
        # The guard of @exclusive written out: this is the hot path.
        if not self._busy.acquire(blocking=False):
            raise self._busy_error()
        try:
            self._check_open()
            self._moved = True
            return self._step(actions)
        finally:
            self._busy.release()

    @exclusive
    def render(self, index: int = 0) -> np.ndarray:
        """RGB frame (H, W, 3) uint8 of env ``index``."""
        self._check_open()
        self.check_index(index)
        return self._render(int(index))

    def close(self) -> None:
        """Frees the native handle; idempotent.  Waits for a call in progress on another thread
        to return first."""
        with self._busy:
            if not self._closed:
                self._closed = True
                self._close()

    def __enter__(self) -> VecEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- copies --------------------------------------------------------------------------------
    def __reduce__(self) -> tuple:
        """Pickles (and deep-copies) the env as ``(class, constructor arguments, snapshot)``;
        :func:`restore_env` rebuilds it (see the module docstring for what a copy holds)."""
        if self._ctor is None:
            raise TypeError(
                f"{type(self).__name__} cannot be copied: its constructor did not record its "
                "arguments (self._ctor)"
            )
        return restore_env, (type(self), dict(self._ctor), self._snapshot())

    @exclusive
    def _snapshot(self) -> dict[str, Any]:
        """What :func:`restore_env` applies to a freshly built env."""
        states = None
        if not self._closed and self._moved and hasattr(self, "set_state"):
            states = [self.get_state(i) for i in range(self.num_envs)]
        return {"closed": self._closed, "reset_seed": self._reset_seed, "states": states}

    # -- helpers for subclasses ----------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ClosedEnvError(f"{type(self).__name__} is closed")

    def check_index(self, index: Any) -> None:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index must be an integer, got {type(index).__name__}")
        if not 0 <= index < self.num_envs:
            raise IndexError(f"index must be in [0, {self.num_envs}), got {index}")

    def _allocate_step_buffers(
        self, ctype: str, step_counters: dict[str, str], episode_counters: dict[str, str]
    ) -> None:
        """Allocates, once, every buffer the kernel's step writes and the struct pointing at them.

        ``step_counters`` / ``episode_counters`` name the task's extra per-env int32 outputs:
        struct field -> key in ``info`` / in ``info["episode"]``.
        """
        from madrl_fast import _native

        n, a = self.num_envs, self.num_agents
        self._obs = np.zeros((n, a, *self.obs_shape), np.float32)
        self._obs_ptr = _native.pointer(self._obs)
        self._done = np.zeros(n, bool)
        per_row = {
            "final_obs": self._obs.shape,
            "rewards": (n, a),
            "episode_return": (n, a),
            "episode_local_return": (n, a),
            "episode_global_return": (n,),
        }
        fields: dict[str, np.ndarray] = {"obs": self._obs}
        fields.update({name: np.zeros(shape, np.float32) for name, shape in per_row.items()})
        fields.update({name: np.zeros(n, np.uint8) for name in ("terminated", "truncated")})
        for name in ("episode_length", *step_counters, *episode_counters):
            fields[name] = np.zeros(n, np.int32)
        self._out, self._out_buffers = _native.pointer_struct(ctype, fields)
        self._final_obs, self._rewards = fields["final_obs"], fields["rewards"]
        self._terminated, self._truncated = fields["terminated"], fields["truncated"]
        # The bool views step() returns, made once (the hot path): the kernel writes 0/1 bytes.
        self._terminated_bool = self._terminated.view(bool)
        self._truncated_bool = self._truncated.view(bool)
        self._episode = {
            "return": fields["episode_return"],
            "local_return": fields["episode_local_return"],
            "global_return": fields["episode_global_return"],
            "length": fields["episode_length"],
            **{key: fields[name] for name, key in episode_counters.items()},
        }
        # step()'s info, copied (one call) at every step: each caller gets its own dict.
        self._info = {
            "final_obs": self._final_obs,
            "_final_obs": self._done,
            "episode": self._episode,
            "_episode": self._done,
            **{key: fields[name] for name, key in step_counters.items()},
        }

    def _step_result(self) -> tuple:
        """``(obs, rewards, terminated, truncated, info)``: views of what the kernel just wrote."""
        term, trunc = self._terminated_bool, self._truncated_bool
        np.logical_or(term, trunc, out=self._done)
        return self._obs, self._rewards, term, trunc, self._info.copy()

    @staticmethod
    def _continuous_actions(actions: Any, out: np.ndarray, name: str = "actions") -> np.ndarray:
        """Validates a finite real batch shaped like ``out``; copies it in as float32."""
        actions = np.asarray(actions)
        if actions.shape != out.shape:
            raise ValueError(f"{name} must have shape {out.shape}, got {actions.shape}")
        if actions.dtype.kind not in "fiu":
            raise TypeError(f"{name} must be a real array, got dtype {actions.dtype}")
        with np.errstate(over="ignore"):  # overflow to inf is reported just below
            np.copyto(out, actions, casting="unsafe")
        if not np.isfinite(out).all():  # also catches float64 values that overflow float32
            raise ValueError(f"{name} must be finite (no NaN or inf)")
        return out

    @staticmethod
    def _discrete_actions(
        actions: Any, out: np.ndarray, n: int, name: str = "actions", out_ptr: Any = None
    ) -> np.ndarray:
        """Validates an integer batch shaped like ``out`` with values in [0, n); copies it in.

        ``out_ptr`` (the cdata of the int32 ``out``) enables the fast path: a C-contiguous native
        int64 batch (what numpy and torch produce) is checked and narrowed in one native call,
        since on a cache-cold step each numpy call costs microseconds."""
        actions = np.asarray(actions)
        if actions.shape != out.shape:
            raise ValueError(f"{name} must have shape {out.shape}, got {actions.shape}")
        if out_ptr is not None and actions.dtype is _NATIVE_INT64 and actions.flags.c_contiguous:
            from madrl_fast._native import check, ffi, lib

            status = lib.madrl_discrete_actions_from_i64(
                ffi.from_buffer("int64_t[]", actions), actions.size, n, out_ptr
            )
            if status == lib.MADRL_OK:
                return out
            if status == lib.MADRL_ERR_ARG:  # the only argument it can refuse here: a value
                _discrete_range_error(actions, n, name)
            check(status)
        if actions.dtype.kind not in "iu":
            raise TypeError(f"{name} must be an integer array, got dtype {actions.dtype}")
        actions = native_order(actions)  # the unsigned view below reads native bytes
        # One pass: viewed as unsigned, negative values become huge and fail the same test.
        if actions.size and _max(actions.view(_UNSIGNED[actions.dtype.itemsize]), None) >= n:
            _discrete_range_error(actions, n, name)
        np.copyto(out, actions, casting="unsafe")
        return out
