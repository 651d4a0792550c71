"""What the curriculum adds to a PS-TRPO iteration: ``python -m madrl_fast.bench.curriculum``.

A ``--curriculum`` run over ``--lessons`` (default three and four walkers) against plain PS-TRPO
runs on each of those lessons, same seed and defaults.  Each run is a runner ``Session`` driven
iteration by iteration (collect, then update) for ``--iterations`` measured iterations after
``--warmup`` unmeasured ones, in ``--rounds`` alternating rounds.  The curriculum's iterations
are timed one by one and compared with the plain run of the lesson each one trained on (the
best round of each), so the difference is what the curriculum adds: its per-lesson sources and
actors, the schedule, and the trial evaluation of ``curriculum_eval_episodes`` episodes every
``iterations_per_trial`` iterations, whose time is reported apart::

    python -m madrl_fast.bench.curriculum --env multiwalker --lessons n_walkers=3,4 --rounds 2

The evaluation's share grows with the episodes' length, that is with the policy's skill: an
untrained walker falls within a few dozen steps, a trained one walks the full 500.  A busy
machine (other jobs on its cores) moves these numbers a lot; compare within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from typing import Any

import numpy as np
import torch

from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.curriculum import PAPER_FAMILIES, lesson_name, parse_lessons
from madrl_fast.runner.config import RunConfig
from madrl_fast.runner.loop import prepare


def _timed_trials(source: Any) -> list[float]:
    """Wraps a curriculum source's trial evaluation; returns the list its times go to."""
    seconds: list[float] = []
    finish = source._finish_trial

    def timed() -> None:
        start = time.perf_counter()
        finish()
        seconds.append(time.perf_counter() - start)

    source._finish_trial = timed
    return seconds


def measure(run: RunConfig, config: TRPOConfig, warmup: int, iterations: int) -> dict[str, Any]:
    """The seconds of each measured iteration of ``run`` and the lesson it trained on (None for
    a plain run), and the seconds spent in trial evaluations."""
    with tempfile.TemporaryDirectory() as tmp:
        session = prepare(dataclasses.replace(run, run_dir=f"{tmp}/run"), config)
        source, learner, steps = session.source, session.learner, session.steps
        trials = _timed_trials(source) if run.curriculum is not None else []
        seconds, lessons = [], []
        try:
            for _ in range(warmup):
                learner.update(source.collect(steps))
            trials.clear()
            for _ in range(iterations):
                start = time.perf_counter()
                learner.update(source.collect(steps))
                seconds.append(time.perf_counter() - start)
                lessons.append(getattr(source, "lesson", None))
        finally:
            source.close()
    return {"seconds": seconds, "lessons": lessons, "eval_s": sum(trials)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m madrl_fast.bench.curriculum")
    parser.add_argument("--env", default="multiwalker")
    parser.add_argument(
        "--lessons", default="n_walkers=3,4", help="the curriculum (--curriculum syntax)"
    )
    parser.add_argument("--iterations", type=int, default=20, help="measured iterations a run")
    parser.add_argument("--warmup", type=int, default=1, help="unmeasured iterations a run")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--batch-size", type=int, default=TRPOConfig.batch_size, help="agent-steps an iteration"
    )
    return parser


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = build_parser().parse_args(argv)
    if args.iterations < 1 or args.warmup < 0 or args.rounds < 1:
        raise ValueError(
            "--iterations >= 1, --warmup >= 0 and --rounds >= 1 expected, got "
            f"{args.iterations}, {args.warmup}, {args.rounds}"
        )
    lessons = parse_lessons(args.lessons)
    config = TRPOConfig(batch_size=args.batch_size)  # ValueError names a bad batch size
    torch.set_num_threads(1)
    common = dict(env=args.env, seed=args.seed, progress="off")
    runs = {lesson_name(x): RunConfig(**common, env_options=x) for x in lessons}
    # A task without the paper's thresholds gets ones it never reaches: the cost is the same.
    never = {} if args.env in PAPER_FAMILIES else dict(lesson_threshold=1e9, stop_threshold=1e9)
    runs["curriculum"] = RunConfig(**common, curriculum=args.lessons, **never)
    print(
        f"{args.env} {args.lessons}: PS-TRPO, batch {args.batch_size}, {args.iterations} "
        f"iterations a run after {args.warmup} warm-up, {args.rounds} rounds",
        flush=True,
    )
    best: dict[str, dict[str, Any]] = {}
    for round_number in range(args.rounds):
        for name, run in runs.items():
            row = measure(run, config, args.warmup, args.iterations)
            mean = float(np.mean(row["seconds"]))
            print(
                f"round {round_number + 1}: {name:14s} {mean:.3f} s/iteration"
                + (f" (trial evaluations {row['eval_s']:.2f} s)" if name == "curriculum" else ""),
                flush=True,
            )
            if name not in best or sum(row["seconds"]) < sum(best[name]["seconds"]):
                best[name] = row
    curriculum = best.pop("curriculum")
    plain = {name: float(np.mean(row["seconds"])) for name, row in best.items()}
    names = [lesson_name(lessons[i]) for i in curriculum["lessons"]]
    spent = sum(curriculum["seconds"])
    expected = sum(plain[name] for name in names)
    result = {
        "overhead": spent / expected - 1,
        "overhead_without_evaluations": (spent - curriculum["eval_s"]) / expected - 1,
        "evaluation_share": curriculum["eval_s"] / spent,
    }
    counts = ", ".join(f"{n} x{names.count(n)}" for n in plain)
    print(
        f"best rounds: the curriculum's {args.iterations} iterations ({counts}) took "
        f"{100 * result['overhead']:+.1f} % over plain runs of the same lessons; "
        f"{100 * result['overhead_without_evaluations']:+.1f} % without its trial evaluations "
        f"({100 * result['evaluation_share']:.1f} % of its time)",
        flush=True,
    )
    return result


if __name__ == "__main__":
    main()
