"""Evaluation of trained policies by mean GLOBAL episode return (spec 5.8).

``evaluate_policy(env, policy_fn, episodes)`` plays complete episodes and reports the team return
``info["episode"]["global_return"]``, which every env reports whatever reward mix it trains on,
so the paper's "train on local rewards, report global" needs no second env configuration.

``evaluate_all(env, make_actor, episodes, seed)`` plays the trained policy (an actor made by
``make_actor()``, e.g. ``learner.actor("deterministic")``), the task's heuristic and a uniformly
random policy on the same seeded episodes.  ``python -m madrl_fast.evaluate RUN_DIR [--episodes
N] [--json PATH]`` (``madrl_fast.runner.evaluate_cli``) does so for a training run's checkpoint,
prints a table and writes JSON::

    {"mean_return", "stderr", "episodes", "returns",          # the checkpoint's policy
     "normalised_return",                                    # minus the random policy's (Fig. 2)
     "policy": {...}, "heuristic": {...}, "random": {...},   # each: the four keys above
     "iteration", "agent_steps", "deterministic", "seed"}
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from madrl_fast.heuristics import NoHeuristicError, RandomPolicy
from madrl_fast.heuristics import make_policy as make_heuristic

# A batch policy: obs (num_envs, n_agents, *obs_shape) -> actions in the env's dtype.  It may
# have ``reset(mask)`` for per-env state (heuristics do); it is called at episode ends.
BatchPolicy = Callable[[np.ndarray], np.ndarray]

MAX_EVAL_ENVS = 64  # evaluation plays min(episodes, this) envs at once


def summarize(returns: np.ndarray | list[float]) -> dict[str, Any]:
    """{mean_return, stderr, episodes, returns}; stderr uses ddof=1 (None for one episode)."""
    r = np.asarray(returns, np.float64)
    stderr = float(r.std(ddof=1) / math.sqrt(len(r))) if len(r) > 1 else None
    return {
        "mean_return": float(r.mean()),
        "stderr": stderr,
        "episodes": len(r),
        "returns": r.tolist(),
    }


def evaluate_policy(
    env: Any, policy_fn: BatchPolicy, episodes: int, seed: int | None = 0
) -> dict[str, Any]:
    """Mean global return over ``episodes`` complete episodes of ``policy_fn`` on ``env``.

    The env is reset (with ``seed``) and each of its ``E`` envs plays its first
    ``ceil(episodes / E)`` episodes; the episodes kept are taken round by round in env order.
    Taking the first ``episodes`` episodes to *finish* instead would favour short episodes
    (in Pursuit: the ones where every evader was caught early).

    Returns:
        ``{"mean_return", "stderr", "episodes", "returns"}`` (``returns`` in the order kept).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    rounds = math.ceil(episodes / env.num_envs)
    returns = np.zeros((rounds, env.num_envs), np.float64)  # [round, env]
    counts = np.zeros(env.num_envs, np.int64)
    reset = getattr(policy_fn, "reset", None)
    obs, _ = env.reset(seed=seed)
    if reset is not None:
        reset(None)
    while counts.min() < rounds:
        obs, _, _, _, info = env.step(policy_fn(obs))
        done = info["_episode"]
        if not done.any():
            continue
        global_return = info["episode"]["global_return"]
        for e in np.flatnonzero(done & (counts < rounds)):
            returns[counts[e], e] = global_return[e]
            counts[e] += 1
        if reset is not None:
            reset(done)
    return summarize(returns.reshape(-1)[:episodes])


def evaluate_baselines(env: Any, episodes: int, seed: int) -> dict[str, Any]:
    """``{"heuristic", "random"}``: the task's heuristic (None where it has none) and a uniformly
    random policy on ``episodes`` seeded episodes, as ``evaluate_all`` plays them."""
    try:
        heuristic = evaluate_policy(env, make_heuristic(env, seed=seed), episodes, seed)
    except NoHeuristicError:
        heuristic = None
    return {
        "heuristic": heuristic,
        "random": evaluate_policy(env, RandomPolicy(env, seed=seed), episodes, seed),
    }


def evaluate_all(
    env: Any,
    make_actor: Callable[[], BatchPolicy],
    episodes: int,
    seed: int,
    deterministic: bool = False,
) -> dict[str, Any]:
    """The trained policy (the actor ``make_actor()`` returns), the heuristic and a random
    policy on the same seeded episodes; ``deterministic`` is recorded in the result."""
    import torch  # only the trained policy needs it

    results: dict[str, Any] = {}
    # The actor samples from torch's global generator: fork it so that evaluating neither
    # depends on nor disturbs the training stream.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed % 2**63)
        results["policy"] = evaluate_policy(env, make_actor(), episodes, seed)
    results.update(evaluate_baselines(env, episodes, seed))
    out = {k: results["policy"][k] for k in ("mean_return", "stderr", "episodes", "returns")}
    out["normalised_return"] = results["policy"]["mean_return"] - results["random"]["mean_return"]
    out.update(results)
    out["deterministic"] = deterministic
    out["seed"] = seed
    return out


def format_table(result: dict[str, Any]) -> str:
    """A small text table of ``evaluate_all``'s result."""
    lines = [f"{'policy':10s} {'mean global return':>19s} {'stderr':>8s} {'episodes':>9s}"]
    for name in ("policy", "heuristic", "random"):
        r = result.get(name)
        if r is None:
            continue
        stderr = "n/a" if r["stderr"] is None else f"{r['stderr']:.3f}"
        label = "trained" if name == "policy" else name
        lines.append(f"{label:10s} {r['mean_return']:19.3f} {stderr:>8s} {r['episodes']:9d}")
    return "\n".join(lines)


if __name__ == "__main__":  # the CLI lives with the runner, which imports this module
    from madrl_fast.runner.evaluate_cli import main

    main()
