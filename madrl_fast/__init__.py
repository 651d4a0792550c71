"""madrl_fast: fast batched SISL cooperative multi-agent tasks and parameter-sharing learners.

``make(env_id, num_envs=..., seed=..., preset=..., **options)`` builds a vectorised env;
``pettingzoo_env(env_id, ...)`` wraps one env as a PettingZoo ``ParallelEnv``.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# env id -> "module:class" (imported on first use so unused kernels cost nothing).
REGISTRY: dict[str, str] = {
    "pursuit": "madrl_fast.envs.pursuit:PursuitEnv",
    "waterworld": "madrl_fast.envs.waterworld:WaterworldEnv",
    "multiwalker": "madrl_fast.envs.multiwalker:MultiwalkerEnv",
    "multiant": "madrl_fast.envs.multiant:MultiAntEnv",
}


def _env_class(env_id: str) -> type:
    if env_id not in REGISTRY:
        raise ValueError(f"unknown env_id {env_id!r}; available: {sorted(REGISTRY)}")
    module, name = REGISTRY[env_id].split(":")
    return getattr(importlib.import_module(module), name)


def make(env_id: str, num_envs: int = 1, seed: int = 0, **kwargs: Any):
    """Builds a vectorised env: ``make("pursuit", num_envs=64, preset="paper", n_pursuers=8)``."""
    return _env_class(env_id)(num_envs=num_envs, seed=seed, **kwargs)


def pettingzoo_env(env_id: str, render_mode: str | None = None, **kwargs: Any):
    """A PettingZoo ``ParallelEnv`` over one env of ``env_id``."""
    from madrl_fast.envs.pettingzoo import ParallelAdapter

    return ParallelAdapter(env_id, render_mode=render_mode, **kwargs)


__all__ = ["REGISTRY", "__version__", "make", "pettingzoo_env"]
