"""``python -m madrl_fast.demo``: step a task with its heuristic and a random policy.

Prints the mean global return (± standard error) over complete episodes, taken as
``evaluate.evaluate_policy`` takes them (round by round over the envs, so short episodes are not
over-represented), and the throughput in agent-steps per second, policy time included.  A quick
way to see that the build works.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.evaluate import evaluate_policy
from madrl_fast.heuristics import RandomPolicy, make_policy


class _Counted:
    """A batch policy that counts its calls (one per env step)."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.calls = policy, 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.policy(obs)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.policy.reset(mask)


def run_policy(env: Any, policy: Any, episodes: int, seed: int) -> tuple[float, float, float]:
    """(mean global return, standard error, agent-steps/s) over ``episodes`` episodes."""
    counted = _Counted(policy)
    start = time.perf_counter()
    result = evaluate_policy(env, counted, episodes, seed)
    elapsed = time.perf_counter() - start
    rate = counted.calls * env.num_envs * env.num_agents / elapsed
    return result["mean_return"], result["stderr"], rate


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.demo", description=__doc__.splitlines()[0]
    )
    parser.add_argument("task", nargs="?", default="pursuit", choices=mf.tasks())
    parser.add_argument("--preset", default=None, help="default: the task's first preset")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.episodes < 2:
        parser.error("--episodes must be >= 2 (the standard error needs two)")
    presets = registry.task(args.task).presets
    preset = args.preset or presets[0]
    if preset not in presets:
        parser.error(f"--preset: {args.task} has presets {list(presets)}, got {preset!r}")
    with mf.make(args.task, num_envs=args.num_envs, seed=args.seed, preset=preset) as env:
        print(
            f"{args.task} ({preset} preset): {env.num_envs} envs x {env.num_agents} "
            f"agents, {args.episodes} episodes per policy"
        )
        for name, policy in (
            ("heuristic", make_policy(env, seed=args.seed)),
            ("random", RandomPolicy(env, seed=args.seed)),
        ):
            mean, se, rate = run_policy(env, policy, args.episodes, args.seed)
            print(
                f"  {name:9s}  global return {mean:8.3f} ± {se:.3f}   "
                f"{rate / 1e6:6.2f} M agent-steps/s (policy included)"
            )


if __name__ == "__main__":
    main()
