"""``python -m madrl_fast.demo``: step a task with its heuristic and a random policy.

Prints the mean global return (± standard error) over complete episodes and the throughput in
agent-steps per second, policy time included.  A quick way to see that the build works.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import madrl_fast as mf
from madrl_fast.heuristics import RandomPolicy, make_policy


def evaluate(env, policy, episodes: int) -> tuple[float, float, float]:
    """(mean global return, standard error, agent-steps/s) over ``episodes`` episodes."""
    obs, _ = env.reset(seed=0)
    policy.reset(None)
    returns: list[float] = []
    steps = 0
    start = time.perf_counter()
    while len(returns) < episodes:
        obs, _, _, _, info = env.step(policy(obs))
        steps += 1
        done = info["_episode"]
        if done.any():
            returns += info["episode"]["global_return"][done].tolist()
            policy.reset(done)
    elapsed = time.perf_counter() - start
    r = np.asarray(returns[:episodes])
    se = r.std(ddof=1) / np.sqrt(len(r)) if len(r) > 1 else float("nan")
    return float(r.mean()), float(se), steps * env.num_envs * env.num_agents / elapsed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", nargs="?", default="pursuit", choices=mf.tasks())
    parser.add_argument("--preset", default="paper", choices=["paper", "pettingzoo"])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.episodes < 2:
        parser.error("--episodes must be >= 2 (the standard error needs two)")
    with mf.make(args.task, num_envs=args.num_envs, seed=args.seed, preset=args.preset) as env:
        print(
            f"{args.task} ({args.preset} preset): {env.num_envs} envs x {env.num_agents} "
            f"agents, {args.episodes} episodes per policy"
        )
        for name, policy in (
            ("heuristic", make_policy(env, seed=args.seed)),
            ("random", RandomPolicy(env, seed=args.seed)),
        ):
            mean, se, rate = evaluate(env, policy, args.episodes)
            print(
                f"  {name:9s}  global return {mean:8.3f} ± {se:.3f}   "
                f"{rate / 1e6:6.2f} M agent-steps/s (policy included)"
            )


if __name__ == "__main__":
    main()
