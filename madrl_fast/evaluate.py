"""Evaluation of trained policies by mean GLOBAL episode return (spec 5.8).

``evaluate_policy(env, policy_fn, episodes)`` plays complete episodes and reports the team return
``info["episode"]["global_return"]``, which every env reports whatever reward mix it trains on,
so the paper's "train on local rewards, report global" needs no second env configuration.

``python -m madrl_fast.evaluate RUN_DIR [--episodes N] [--json PATH]`` loads a training run's
checkpoint and config, evaluates the trained policy, the task's heuristic and a uniformly random
policy on the same seeded episodes, prints a table and writes JSON::

    {"mean_return", "stderr", "episodes", "returns",          # the checkpoint's policy
     "normalised_return",                                    # minus the random policy's (Fig. 2)
     "policy": {...}, "heuristic": {...}, "random": {...},   # each: the four keys above
     "iteration", "agent_steps", "deterministic", "seed"}
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from madrl_fast.heuristics import NoHeuristicError, RandomPolicy
from madrl_fast.heuristics import make_policy as make_heuristic

# A batch policy: obs (num_envs, n_agents, *obs_shape) -> actions in the env's dtype.  It may
# have ``reset(mask)`` for per-env state (heuristics do); it is called at episode ends.
BatchPolicy = Callable[[np.ndarray], np.ndarray]

EVAL_SEED_KEY = 2  # seed_for(seed, EVAL_SEED_KEY): evaluation episodes never reuse training seeds
MAX_EVAL_ENVS = 64


class TorchPolicy:
    """Numpy batch interface to a torch policy: env-dtype actions, optionally their log-probs.

    ``policy`` is a scheme policy (``madrl_fast.schemes``): ``obs[E, A, ...]`` -> a distribution
    with batch shape ``(E, A)``.  A recurrent one keeps its hidden state and previous action per
    agent here; ``reset(mask)`` (all envs for ``None``) makes the next step start an episode
    (zero state, zero previous action), as the env's same-step autoreset requires.

    Discrete actions come back as int32 (the env's dtype), Box actions as float32, unclipped (the
    env clips, or, as REF, does not).
    """

    def __init__(self, policy: nn.Module, action_space: gym.Space, deterministic: bool = False):
        self.policy = policy
        self.deterministic = deterministic
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.dtype = np.int32 if self.discrete else np.float32
        self.action_shape = tuple(action_space.shape)
        self.recurrent = bool(getattr(policy, "recurrent", False))
        # Recurrent carry (set on the first call): state [E, A, H], previous actions, and the
        # envs whose next step starts an episode.
        self.state: torch.Tensor | None = None
        self.prev_action: np.ndarray | None = None
        self.pending_reset: np.ndarray | None = None

    def reset_carry(self, num_envs: int, n_agents: int) -> None:
        """A fresh recurrent carry for num_envs envs: zero state, every env starting."""
        self.state = self.policy.initial_state(num_envs)
        dtype = np.int64 if self.discrete else np.float32
        self.prev_action = np.zeros((num_envs, n_agents, *self.action_shape), dtype)
        self.pending_reset = np.ones(num_envs, bool)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(actions[E, A, ...], log_probs[E, A] float32) for obs[E, A, *obs_shape]."""
        with torch.no_grad():
            if self.recurrent:
                if self.state is None:
                    self.reset_carry(obs.shape[0], obs.shape[1])
                dist, self.state = self.policy.step(
                    torch.as_tensor(obs),
                    torch.from_numpy(self.prev_action),
                    self.state,
                    torch.from_numpy(self.pending_reset),
                )
            else:
                dist = self.policy(torch.as_tensor(obs))
            actions = dist.mode if self.deterministic else dist.sample()
            log_probs = dist.log_prob(actions)
        if self.recurrent:
            self.prev_action[:] = actions.numpy()
            self.pending_reset[:] = False
        return actions.numpy().astype(self.dtype), log_probs.numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)[0]

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Recurrent: the envs under ``mask`` (every env for ``None``) start an episode next."""
        if self.pending_reset is None:
            return  # not started yet: the first step starts every episode anyway
        if mask is None:
            self.pending_reset[:] = True
        else:
            self.pending_reset |= np.asarray(mask, bool)

    def carry_state(self) -> dict[str, torch.Tensor] | None:
        """The recurrent carry as tensors (for checkpoints), or None."""
        if self.state is None:
            return None
        return {
            "state": self.state.clone(),
            "prev_action": torch.from_numpy(self.prev_action.copy()),
            "pending_reset": torch.from_numpy(self.pending_reset.copy()),
        }

    def load_carry_state(self, carry: dict[str, torch.Tensor] | None) -> None:
        if carry is None:
            self.state = self.prev_action = self.pending_reset = None
            return
        self.state = carry["state"].clone()
        self.prev_action = carry["prev_action"].numpy().copy()
        self.pending_reset = carry["pending_reset"].numpy().copy()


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


def evaluate_all(
    env: Any,
    policy: nn.Module,
    episodes: int,
    seed: int,
    deterministic: bool = False,
) -> dict[str, Any]:
    """The trained ``policy``, the heuristic and a random policy on the same seeded episodes."""
    results: dict[str, Any] = {}
    # The policy samples from torch's global generator: fork it so that evaluating neither
    # depends on nor disturbs the training stream.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed % 2**63)
        trained = TorchPolicy(policy, env.single_action_space, deterministic)
        results["policy"] = evaluate_policy(env, trained, episodes, seed)
    try:
        results["heuristic"] = evaluate_policy(env, make_heuristic(env, seed=seed), episodes, seed)
    except NoHeuristicError:
        results["heuristic"] = None
    results["random"] = evaluate_policy(env, RandomPolicy(env, seed=seed), episodes, seed)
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


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point; returns the result written to the JSON file."""
    from madrl_fast.train import load_run  # train imports this module: import late

    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.evaluate",
        description="Evaluate a training run's checkpoint against the heuristic and random.",
    )
    parser.add_argument("run_dir", help="run directory holding config.json and checkpoint.pt")
    parser.add_argument("--episodes", type=int, default=None, help="default: the run's")
    parser.add_argument("--seed", type=int, default=None, help="default: derived from the run's")
    parser.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None)
    parser.add_argument("--json", default=None, help="default: RUN_DIR/eval_cli.json")
    args = parser.parse_args(argv)

    run = load_run(args.run_dir)
    config, policy, checkpoint = run["config"], run["policy"], run["checkpoint"]
    episodes = config.eval_episodes if args.episodes is None else args.episodes
    if episodes < 1:
        parser.error("--episodes must be >= 1")
    deterministic = config.eval_deterministic if args.deterministic is None else args.deterministic
    from madrl_fast.train import make_env, seed_for

    seed = seed_for(config.seed, EVAL_SEED_KEY) if args.seed is None else args.seed
    with make_env(config, min(episodes, MAX_EVAL_ENVS)) as env:
        result = evaluate_all(env, policy, episodes, seed, deterministic)
    result["iteration"] = checkpoint["iteration"]
    result["agent_steps"] = checkpoint["agent_steps"]
    print(f"{args.run_dir}: iteration {result['iteration']}, {result['agent_steps']} agent-steps")
    print(format_table(result))
    path = Path(args.json) if args.json else Path(args.run_dir) / "eval_cli.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
