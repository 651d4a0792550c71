"""Hand-crafted baseline policies, vectorised over batches of observations.

``make_policy(env, seed=0)`` returns the task's heuristic for ``env`` (named by its registry
entry, ``madrl_fast.registry``): a callable mapping a batch of observations
``(num_envs, n_agents, *obs_shape)`` to a batch of actions.  Stateful policies keep per-row state
and offer ``reset(mask)``; stateless ones accept ``reset`` as a no-op so callers need not care.
Each task's heuristic lives in its own module here (``pursuit``, ``waterworld``,
``multiwalker``, ``multiant``), imported only when asked for.
"""

from __future__ import annotations

from typing import Any

from madrl_fast import registry
from madrl_fast.heuristics.random import RandomPolicy


class NoHeuristicError(LookupError):
    """The task has no heuristic registered."""


def make_policy(env: Any, seed: int = 0, **options: Any):
    """The heuristic of ``env``'s task; ``options`` go to the policy class.

    The task is ``env.env_id`` (every registered env class sets it)."""
    env_id = getattr(env, "env_id", None)
    if env_id is None:
        raise TypeError(f"{type(env).__name__} has no env_id: not a registered task's env")
    target = registry.task(env_id).heuristic
    if target is None:
        raise NoHeuristicError(f"task {env_id!r} has no heuristic")
    return registry.load(target)(env, seed=seed, **options)


__all__ = ["NoHeuristicError", "RandomPolicy", "make_policy"]
