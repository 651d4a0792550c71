"""What the curriculum adds to a PS-TRPO iteration: ``python -m madrl_fast.bench.curriculum``.

A ``--curriculum`` run over ``--lessons`` (default three and four walkers) against plain PS-TRPO
runs on each of those lessons, same seed and defaults.  Each run is a runner ``Session`` driven
iteration by iteration (collect, then update) for ``--iterations`` measured iterations after
``--warmup`` unmeasured ones, in ``--rounds`` alternating rounds::

    python -m madrl_fast.bench.curriculum --env multiwalker --lessons n_walkers=3,4 --rounds 2

Two measurements:

* **Within the curriculum run** (the fair one: one process, the same iterations): each
  iteration's time split into the plain PS-TRPO work it contains (the lesson source's
  ``collect`` and the learner's ``update``, exactly what a plain run of that lesson does), the
  trial evaluations, and the rest, the curriculum's bookkeeping (lesson sampling, the schedule,
  the metrics row).  The overhead per iteration is bookkeeping plus one trial evaluation per
  ``iterations_per_trial`` iterations, over the plain work.  Each trial's evaluation is also
  played on one env as wide as all its groups (the layout before the groups,
  ``sources.curriculum``), on the same policy and seed, outside the timed iterations and
  alternately before and after it; the two scores must be equal, and both times and env steps
  are shown.  A lesson's evaluation envs are built once, on its first trial, timed apart.
* **Against plain runs** of the lessons the curriculum trained on (the best round of each):
  what a user sees, but runs that differ in their policies' episodes and in the machine's load
  differ by several percent on their own.

The evaluation's time grows with the episodes' length, that is with the policy's skill: an
untrained walker falls within a few dozen steps, one that does not fall walks the full 500.  A
busy machine (other jobs on its cores) moves these numbers a lot; compare within one run.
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
from madrl_fast.seeding import CURRICULUM_EVAL_KEY, seed_for
from madrl_fast.sources.curriculum import MAX_EVAL_ENVS, evaluate_score


class _Timers:
    """Instruments a curriculum source: the time of its lessons' plain work (their sources'
    ``collect``), of its trial evaluations, and of each evaluation replayed on one wide env."""

    def __init__(self, source: Any) -> None:
        self.source = source
        self.plain = 0.0
        self.trials: list[float] = []
        self.wide: list[float] = []
        self.same_scores = True
        self._wide_envs: dict[int, Any] = {}
        finish, lesson_source = source._finish_trial, source._source

        def timed_source(lesson: int) -> Any:
            inner = lesson_source(lesson)
            if not getattr(inner, "_bench_timed", False):
                collect = inner.collect

                def timed_collect(steps: int) -> Any:
                    start = time.perf_counter()
                    batch = collect(steps)
                    self.plain += time.perf_counter() - start
                    return batch

                inner.collect, inner._bench_timed = timed_collect, True
            return inner

        def timed_finish() -> None:
            lesson, trial = source.lesson, source.trials
            paused = time.perf_counter()
            if lesson not in source.eval_envs:  # built once a lesson, timed apart
                source.eval_envs[lesson] = self._counted(source._eval_envs(lesson))
            self.builds += time.perf_counter() - paused
            wide_first = trial % 2 == 1  # alternate which layout plays first
            if wide_first:
                self._replay_wide(lesson, trial)
            self.replays += time.perf_counter() - paused
            start = time.perf_counter()
            finish()
            self.trials.append(time.perf_counter() - start)
            paused = time.perf_counter()
            if not wide_first:
                self._replay_wide(lesson, trial)
            self.replays += time.perf_counter() - paused
            self.same_scores &= self.wide_scores[-1] == source.last_score

        # seconds of the wide replays and the env builds, taken out of the iterations' time
        self.replays = self.builds = 0.0
        self.wide_scores: list[float] = []
        self.env_steps = {"groups": 0, "one_env": 0}  # env steps the evaluations stepped
        source._source, source._finish_trial = timed_source, timed_finish

    def _counted(self, envs: list[Any], key: str = "groups") -> list[Any]:
        """``envs`` whose ``step`` adds their env count to ``env_steps[key]``."""
        for env in envs:
            step = env.step

            def counted(actions: Any, step: Any = step, n: int = env.num_envs) -> Any:
                self.env_steps[key] += n
                return step(actions)

            env.step = counted
        return envs

    def _replay_wide(self, lesson: int, trial: int) -> None:
        src = self.source
        if lesson not in self._wide_envs:
            n = min(src.eval_episodes, MAX_EVAL_ENVS)
            env = src.make_env(src.lessons[lesson], n, src._env_seed(lesson))
            self._wide_envs[lesson] = self._counted([env], "one_env")[0]
        seed = seed_for(src.seed, CURRICULUM_EVAL_KEY, trial)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed % 2**63)
            env, actor = self._wide_envs[lesson], src.make_actor()
            start = time.perf_counter()
            self.wide_scores.append(evaluate_score(env, actor, src.eval_episodes, seed))
            self.wide.append(time.perf_counter() - start)

    def clear(self) -> None:
        self.plain, self.replays, self.builds, self.trials, self.wide = 0.0, 0.0, 0.0, [], []
        self.env_steps = dict.fromkeys(self.env_steps, 0)

    def close(self) -> None:
        for env in self._wide_envs.values():
            env.close()


def measure(run: RunConfig, config: TRPOConfig, warmup: int, iterations: int) -> dict[str, Any]:
    """The seconds of each measured iteration of ``run`` and the lesson it trained on (None for
    a plain run); for a curriculum, its plain work and trial evaluations (module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        session = prepare(dataclasses.replace(run, run_dir=f"{tmp}/run"), config)
        source, learner, steps = session.source, session.learner, session.steps
        timers = _Timers(source) if run.curriculum is not None else None
        seconds, lessons, updates = [], [], 0.0
        try:
            for _ in range(warmup):
                learner.update(source.collect(steps))
            if timers is not None:
                timers.clear()
            for _ in range(iterations):
                replays = timers.replays if timers is not None else 0.0
                start = time.perf_counter()
                batch = source.collect(steps)
                middle = time.perf_counter()
                learner.update(batch)
                end = time.perf_counter()
                updates += end - middle
                replayed = timers.replays - replays if timers is not None else 0.0
                seconds.append(end - start - replayed)
                lessons.append(getattr(source, "lesson", None))
        finally:
            if timers is not None:
                timers.close()
            source.close()
    row: dict[str, Any] = {"seconds": seconds, "lessons": lessons}
    if timers is not None:
        row.update(
            plain_s=timers.plain + updates,
            eval_s=timers.trials,
            wide_eval_s=timers.wide,
            same_scores=timers.same_scores,
            env_steps=timers.env_steps,
            build_s=timers.builds,
            iterations_per_trial=source.iterations_per_trial,
        )
    return row


def attribution(row: dict[str, Any]) -> dict[str, float]:
    """The curriculum run's overhead per iteration over its own plain work, in parts."""
    n, plain = len(row["seconds"]), row["plain_s"]
    evals = row["eval_s"]
    bookkeeping = sum(row["seconds"]) - plain - sum(evals)
    per_iteration = plain / n
    trial_work = row["iterations_per_trial"] * per_iteration  # the plain work of one trial
    out = {
        "plain_s_per_iteration": per_iteration,
        "bookkeeping": bookkeeping / plain,
        "trials_measured": float(len(evals)),
        "evaluation": float(np.mean(evals)) / trial_work if evals else float("nan"),
        "evaluation_one_env": (
            float(np.mean(row["wide_eval_s"])) / trial_work if evals else float("nan")
        ),
    }
    out["overhead"] = out["bookkeeping"] + out["evaluation"]
    return out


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
    parser.add_argument(
        "--curriculum-eval-episodes", type=int, default=None, help="None: the paper's 20"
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
    runs["curriculum"] = RunConfig(
        **common,
        curriculum=args.lessons,
        curriculum_eval_episodes=args.curriculum_eval_episodes,
        **never,
    )
    print(
        f"{args.env} {args.lessons}: PS-TRPO, batch {args.batch_size}, {args.iterations} "
        f"iterations a run after {args.warmup} warm-up, {args.rounds} rounds",
        flush=True,
    )
    best: dict[str, dict[str, Any]] = {}
    parts: list[dict[str, float]] = []
    for round_number in range(args.rounds):
        for name, run in runs.items():
            row = measure(run, config, args.warmup, args.iterations)
            line = f"round {round_number + 1}: {name:14s} {np.mean(row['seconds']):.3f} s/iteration"
            if name == "curriculum":
                if not row["same_scores"]:
                    raise RuntimeError("the grouped and the one-env evaluations scored differently")
                part = attribution(row)
                parts.append(part)
                line += (
                    f" (plain work {part['plain_s_per_iteration']:.3f} s/iteration; bookkeeping "
                    f"{100 * part['bookkeeping']:+.2f} %; {len(row['eval_s'])} trial evaluations "
                    f"{', '.join(f'{s:.2f}' for s in row['eval_s'])} s, on one env "
                    f"{', '.join(f'{s:.2f}' for s in row['wide_eval_s'])} s, same scores; "
                    f"env steps {row['env_steps']['groups']} in groups, "
                    f"{row['env_steps']['one_env']} on one env; eval envs built in "
                    f"{row['build_s']:.2f} s, apart)"
                )
            print(line, flush=True)
            if name not in best or sum(row["seconds"]) < sum(best[name]["seconds"]):
                best[name] = row
    curriculum = best.pop("curriculum")
    plain = {name: float(np.mean(row["seconds"])) for name, row in best.items()}
    names = [lesson_name(lessons[i]) for i in curriculum["lessons"]]
    spent = sum(curriculum["seconds"])
    expected = sum(plain[name] for name in names)

    without_evaluations = spent - sum(curriculum["eval_s"])

    def mean(key: str) -> float:
        return float(np.nanmean([p[key] for p in parts]))

    result = {
        "bookkeeping": mean("bookkeeping"),
        "evaluation": mean("evaluation"),
        "evaluation_one_env": mean("evaluation_one_env"),
        "overhead": mean("overhead"),
        "overhead_vs_plain_runs": spent / expected - 1,
        "overhead_vs_plain_runs_without_evaluations": without_evaluations / expected - 1,
    }
    per_trial = curriculum["iterations_per_trial"]
    print(
        f"within the curriculum run (mean of {args.rounds} rounds): overhead per iteration "
        f"{100 * result['overhead']:+.2f} % of its plain PS-TRPO work = bookkeeping "
        f"{100 * result['bookkeeping']:+.2f} % + trial evaluations "
        f"{100 * result['evaluation']:.2f} % (one every {per_trial} iterations; "
        f"{100 * result['evaluation_one_env']:.2f} % played on one env)",
        flush=True,
    )
    counts = ", ".join(f"{n} x{names.count(n)}" for n in plain)
    print(
        f"against plain runs (best rounds): the curriculum's {args.iterations} iterations "
        f"({counts}) took {100 * result['overhead_vs_plain_runs']:+.1f} % over plain runs of "
        "the same lessons; "
        f"{100 * result['overhead_vs_plain_runs_without_evaluations']:+.1f} % without its "
        "trial evaluations (runs differ by several percent on their own)",
        flush=True,
    )
    return result


if __name__ == "__main__":
    main()
