"""``NativeVecEnv``: a ``VecEnv`` whose envs live in one handle of a C++ kernel.

Every kernel of ``csrc/madrl.h`` has the same life cycle — ``madrl_<kernel>_create(config, ...,
&handle)``, ``_reset(handle, reseed, seed, obs)``, ``_step(handle, actions, ..., out)``,
``_destroy(handle)`` — so the handle, the reset and the teardown are written once here; a task
module only names its kernel and builds its config struct and buffers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from madrl_fast import _native
from madrl_fast._native import ffi, lib
from madrl_fast.envs.base import VecEnv


class NativeVecEnv(VecEnv):
    """Base of the kernel-backed envs; subclasses set ``kernel`` (the ABI prefix)."""

    kernel: str  # "pursuit" -> madrl_pursuit_* and MadrlPursuit

    def __init__(self) -> None:
        super().__init__()
        self._closed = True  # until the handle exists: close() and __del__ have nothing to free

    def _create(
        self,
        cfg: Any,
        preset: str,
        n_agents: int,
        runtime: tuple[int, int, int],
        to_struct: Any,
        *create_args: Any,
    ) -> None:
        """Records the resolved config and sizes, then opens the handle: ``runtime`` is
        ``(num_envs, num_threads, seed)``, ``to_struct(cfg, *runtime)`` the module's config
        struct, ``create_args`` the create call's extras."""
        num_envs, num_threads, seed = runtime
        self.config, self.preset = cfg, preset
        self.num_envs, self.num_agents, self.num_threads = num_envs, n_agents, num_threads
        self._open(to_struct(cfg, num_envs, num_threads, seed), *create_args)

    def _open(self, struct: Any, *args: Any) -> None:
        """Creates the handle from the config ``struct`` (``args``: the create call's extras)."""
        prefix = f"madrl_{self.kernel}_"
        self._c_reset, self._c_step, self._c_destroy = (
            getattr(lib, prefix + name) for name in ("reset", "step", "destroy")
        )
        handle = ffi.new(f"Madrl{self.kernel.capitalize()} **")
        _native.check(getattr(lib, prefix + "create")(struct, *args, handle))
        self._handle = handle[0]
        self._closed = False

    def _reset(self, seed: int | None) -> tuple[np.ndarray, dict[str, Any]]:
        _native.check(self._c_reset(self._handle, int(seed is not None), seed or 0, self._obs_ptr))
        return self._obs, {}

    def _step_continuous(self, actions: Any) -> tuple:
        """A step of a task whose only input is a float action vector per agent."""
        self._continuous_actions(actions, self._actions)
        _native.check(self._c_step(self._handle, self._actions_ptr, self._out))
        return self._step_result()

    def _close(self) -> None:
        self._c_destroy(self._handle)
        self._handle = ffi.NULL
