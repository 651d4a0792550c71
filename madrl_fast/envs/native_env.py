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
from madrl_fast.envs.base import VecEnv, check_runtime


class NativeVecEnv(VecEnv):
    """Base of the kernel-backed envs; subclasses set ``kernel`` (the ABI prefix)."""

    kernel: str  # "pursuit" -> madrl_pursuit_* and MadrlPursuit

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
        self._closed = True  # until the handle exists: close() and __del__ have nothing to free
        check_runtime(num_envs, num_threads, seed, first_env)
        ctor = dict(num_envs=num_envs, seed=seed, num_threads=num_threads, preset=preset)
        if first_env:  # envs first_env... of a larger run (a Ray worker's share)
            ctor["first_env"] = first_env
        ctor.update(options)  # before _resolve, which may take options out
        cfg, create_args = self._resolve(preset, options)
        self.config, self.preset = cfg, preset
        self.num_envs, self.num_agents = num_envs, self._n_agents(cfg)
        self.num_threads, self.first_env = num_threads, first_env
        self._open(self._to_struct(cfg, num_envs, num_threads, seed, first_env), *create_args)
        self._setup(cfg)
        self._ctor = ctor

    # -- what a task module supplies ----------------------------------------------------------
    def _resolve(self, preset: str, options: dict[str, Any]) -> tuple[Any, tuple]:
        """``(config, extra create arguments)`` from the preset and the options."""
        raise NotImplementedError

    @staticmethod
    def _n_agents(cfg: Any) -> int:
        raise NotImplementedError

    @staticmethod
    def _to_struct(cfg: Any, num_envs: int, num_threads: int, seed: int, first_env: int) -> Any:
        """The kernel's config struct."""
        raise NotImplementedError

    def _setup(self, cfg: Any) -> None:
        """Spaces and buffers, once the handle is open."""
        raise NotImplementedError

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
        # Nothing of the module is read here: at interpreter exit __del__ may run after the
        # module's globals are gone.
        self._c_destroy(self._handle)
        self._handle = None
