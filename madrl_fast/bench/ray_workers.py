"""Ray rollout workers against the local source: ``python -m madrl_fast.bench.ray_workers``.

One PS-TRPO learner (``--batch-size`` agent-steps per iteration, default the paper's 24000) is
trained in ``--rounds`` alternating rounds from each source in turn: the local source (one
vector env of ``--num-envs`` envs in this process) and ``RaySource`` with each ``--workers``
count and ``--sampling`` mode (``num_envs / workers`` envs per worker).  Each round runs
``--iterations`` iterations per source after one unmeasured warm-up iteration, and reports per
source the median over the measured iterations of:

``iteration_s``      collect + update wall time
``collect_s``        the collection's wall time (Ray: weights out, workers, rollouts back)
``sample_steps_s``   agent-steps per second of the collection
``overhead_s``       Ray only: collection wall time minus the slowest worker's own collection
                     (object store, transfers, merging, scheduling)
``overhead_pct``     ``overhead_s`` as a share of the Ray iteration
``bytes_out/in``     Ray only: bytes put in the object store (weights and generator state, one
                     object per iteration) and bytes of the rollouts returned

Ray runs as a local instance with one logical CPU per worker of every source (only one source
collects at a time: idle workers do not compete for the cores), or joins ``--ray-address``::

    python -m madrl_fast.bench.ray_workers --workers 1 2 --sampling exact independent

A busy machine (other jobs on its cores) moves these numbers a lot; compare within one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import torch

from madrl_fast.algos.base import EnvSpec
from madrl_fast.algos.trpo import TRPOConfig, TRPOLearner
from madrl_fast.runner.config import RunConfig
from madrl_fast.sources.local import LocalSource
from madrl_fast.sources.ray_workers import RaySource, connect


def _one_iteration(source: Any, learner: TRPOLearner, steps: int) -> dict[str, float]:
    start = time.perf_counter()
    batch = source.collect(steps)
    collected = time.perf_counter()
    learner.update(batch)
    end = time.perf_counter()
    row = {
        "iteration_s": end - start,
        "collect_s": collected - start,
        "sample_steps_s": batch.agent_steps / (collected - start),
    }
    metrics = batch.source_metrics
    if "ray_worker_sample_s" in metrics:
        row["overhead_s"] = row["collect_s"] - metrics["ray_worker_sample_s"]
        row["overhead_pct"] = 100.0 * row["overhead_s"] / row["iteration_s"]
        row["bytes_out"] = metrics["ray_bytes_out"]
        row["bytes_in"] = metrics["ray_bytes_in"]
    return row


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m madrl_fast.bench.ray_workers")
    parser.add_argument("--env", default="pursuit")
    parser.add_argument("--num-envs", type=int, default=16, help="envs of the whole run")
    parser.add_argument("--batch-size", type=int, default=TRPOConfig.batch_size)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument(
        "--sampling", nargs="+", choices=("exact", "independent"), default=["exact"]
    )
    parser.add_argument("--iterations", type=int, default=3, help="measured, per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--ray-address", default=None)
    parser.add_argument("--out", default=None, help="write the medians as JSON here")
    return parser


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    args = build_parser().parse_args(argv)
    run = RunConfig(env=args.env, num_envs=args.num_envs, backend="ray")
    torch.set_num_threads(1)
    connect(args.ray_address, num_cpus=sum(args.workers) * len(args.sampling))
    env = run.make_env(run.num_envs, run.seed)
    torch.manual_seed(run.seed)
    learner = TRPOLearner(TRPOConfig(batch_size=args.batch_size), EnvSpec.of(env), run.seed)
    steps = learner.steps_per_iteration(run.num_envs)
    sources: dict[str, Any] = {"local": LocalSource(env, run.seed, reset_every=10**6)}
    for workers in args.workers:
        for sampling in args.sampling:
            ray_env = run.make_env(run.num_envs, run.seed)
            source = RaySource(run, ray_env, 10**6, workers, args.ray_address, sampling)
            sources[f"ray {workers}w {sampling}"] = source
    rows: dict[str, list[dict[str, float]]] = {name: [] for name in sources}
    try:
        for source in sources.values():
            source.bind(learner.actor("stochastic"))
            _one_iteration(source, learner, steps)  # warm-up: workers started, buffers made
        for _ in range(args.rounds):
            for name, source in sources.items():
                for _ in range(args.iterations):
                    rows[name].append(_one_iteration(source, learner, steps))
    finally:
        for source in sources.values():
            source.close()
    agent_steps = steps * run.num_envs * env.num_agents
    print(f"{args.env}: {run.num_envs} envs, {agent_steps} agent-steps per iteration (T={steps})")
    medians = {
        name: {key: statistics.median(r[key] for r in rs) for key in rs[0]}
        for name, rs in rows.items()
    }
    for name, m in medians.items():
        extra = ""
        if "overhead_s" in m:
            extra = (
                f"  overhead {m['overhead_s']:.3f} s ({m['overhead_pct']:.1f} %)"
                f"  out {m['bytes_out'] / 1e3:.0f} kB  in {m['bytes_in'] / 1e6:.2f} MB"
            )
        print(
            f"{name:<24} iteration {m['iteration_s']:.3f} s  collect {m['collect_s']:.3f} s  "
            f"sampling {m['sample_steps_s']:,.0f} agent-steps/s{extra}"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(medians, f, indent=1)
    return medians


if __name__ == "__main__":
    main()
