"""``python -m madrl_fast.experiments NAME ...``: run (or resume) an experiment grid, then report.

Every call first reports the cells that are finished, then runs the rest ``--jobs`` at a time
(each a ``madrl_fast.train`` process with one thread), then writes ``OUT/NAME.json``,
``OUT/NAME.md`` and, for a figure, ``OUT/NAME.png``.  Killed, it resumes where it was on the
next call with the same arguments; ``--time-limit`` starts only the cells that can finish
within it.  ``--report-only`` writes the files from what has finished;
``--refresh-baselines`` replays the heuristic and random columns of finished cells
(:mod:`madrl_fast.experiments.baselines`) and reports, training nothing; ``--supersede`` sets
the selected cells' results aside (:mod:`madrl_fast.experiments.supersede`) so that the next
call trains them again.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from madrl_fast.experiments import baselines, grid, report, supersede
from madrl_fast.experiments.definitions import EXPERIMENTS, Experiment
from madrl_fast.runner.cli import parse_args as parse_train_args


def parse_train_option(text: str) -> tuple[str, str | bool]:
    """``"batch_size=2400"`` -> ``("batch_size", "2400")``; ``true``/``false`` become the
    switch ``--flag`` / ``--no-flag``."""
    key, sep, value = text.partition("=")
    key = key.strip().lstrip("-").replace("-", "_")
    if not sep or not key.isidentifier() or not value:
        raise argparse.ArgumentTypeError(f"expected FLAG=VALUE, got {text!r}")
    if value.lower() in ("true", "false"):
        return key, value.lower() == "true"
    return key, value


def comma_list(text: str) -> list[str]:
    """``"a, b,"`` -> ``["a", "b"]`` (``--tasks``, ``--algos``, ``--cells``)."""
    return [t.strip() for t in text.split(",") if t.strip()]


def check_cells(exp: Experiment, extra: tuple[tuple[str, str], ...]) -> None:
    """Parses every cell's training command with ``madrl_fast.train``'s own parser, so a bad
    ``--train-option`` stops the grid before any cell starts (argparse exits with the message)."""
    seen = set()
    for cell in exp.cells:
        if (cell.algo, cell.options) not in seen:  # the seeds and budgets parse alike
            seen.add((cell.algo, cell.options))
            parse_train_args(cell.train_argv("unused", extra))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.experiments",
        description="Reproduce a table or figure of the paper as a resumable grid of runs.",
    )
    parser.add_argument("name", choices=sorted(EXPERIMENTS), help="the table or figure")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per cell, 0..K-1 (default: 2)")
    parser.add_argument(
        "--budget-minutes",
        type=float,
        default=None,
        help="training budget of every cell (default: 20 min for Pursuit, 30 for the others)",
    )
    parser.add_argument(
        "--jobs", type=int, default=2, help="cells run at once, one core each (default: 2)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results"), help="output directory (default: results)"
    )
    parser.add_argument(
        "--train-option",
        action="append",
        type=parse_train_option,
        default=[],
        metavar="FLAG=VALUE",
        help="an extra madrl_fast.train flag for every cell, e.g. batch_size=2400 (repeatable;"
        " one OUT holds one set of them)",
    )
    parser.add_argument(
        "--tasks",
        type=comma_list,
        default=None,
        metavar="T1,T2",
        help="run only the cells of these tasks (default: all); the report covers every cell",
    )
    parser.add_argument(
        "--algos",
        type=comma_list,
        default=None,
        metavar="A1,A2",
        help="run only the cells of these learners (default: all)",
    )
    parser.add_argument(
        "--cells",
        type=comma_list,
        default=None,
        metavar="S1,S2",
        help="run only the cells whose key (the run directory under OUT/runs, as --dry-run "
        "lists them) contains one of these strings, those matching S1 first (default: all)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="MINUTES",
        help="start only the cells expected to finish within MINUTES of wall time (their "
        "budget at one core each, plus the evaluation); the rest wait for a later call "
        "(default: no limit)",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="list the cells and the CPU time they need"
    )
    parser.add_argument(
        "--report-only", action="store_true", help="write the report from finished cells only"
    )
    parser.add_argument(
        "--refresh-baselines",
        action="store_true",
        help="replay the current heuristic and random policy on every finished cell's "
        "evaluation episodes (after a heuristic changed), then report; trains nothing",
    )
    parser.add_argument(
        "--supersede",
        action="store_true",
        help="move the selected cells' run directories, logs and records (--cells, --tasks or "
        "--algos) to OUT/superseded/<time>/ and report without them, training nothing: the "
        "next call trains them again (after a change to the code they run)",
    )
    return parser


def main(argv: list[str] | None = None) -> dict | None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds: expected a positive integer, got {args.seeds}")
    if args.jobs < 1:
        parser.error(f"--jobs: expected a positive integer, got {args.jobs}")
    if args.budget_minutes is not None and not args.budget_minutes > 0:
        parser.error(f"--budget-minutes: expected a positive number, got {args.budget_minutes}")
    if args.time_limit is not None and not args.time_limit > 0:
        parser.error(f"--time-limit: expected a positive number of minutes, got {args.time_limit}")
    if args.supersede and (args.dry_run or args.report_only or args.refresh_baselines):
        parser.error("--supersede: trains and reports nothing else; use it alone")
    if args.supersede and args.tasks is None and args.algos is None and args.cells is None:
        parser.error("--supersede: name the cells to set aside with --cells, --tasks or --algos")
    exp = EXPERIMENTS[args.name](args.seeds, args.budget_minutes)
    if args.tasks is not None:
        known = sorted({c.env for c in exp.cells})
        unknown = sorted(set(args.tasks) - set(known))
        if unknown:
            parser.error(f"--tasks: {unknown} not in {args.name} (its tasks: {known})")
    if args.algos is not None:
        known = sorted({c.algo for c in exp.cells})
        unknown = sorted(set(args.algos) - set(known))
        if unknown:
            parser.error(f"--algos: {unknown} not in {args.name} (its learners: {known})")
    todo = [
        c
        for c in exp.cells
        if (args.tasks is None or c.env in args.tasks)
        and (args.algos is None or c.algo in args.algos)
    ]
    if args.cells is not None:
        unmatched = [p for p in args.cells if not any(p in c.key for c in todo)]
        if unmatched:
            parser.error(f"--cells: no cell of {args.name} to run matches {unmatched}")
        todo = [c for p in args.cells for c in todo if p in c.key]
        todo = list(dict.fromkeys(todo))  # a cell two strings match runs once, at the first
    extra = tuple(args.train_option)
    exp.command = " ".join(
        ["python -m madrl_fast.experiments", args.name, "--seeds", str(args.seeds)]
        + ([] if args.budget_minutes is None else ["--budget-minutes", f"{args.budget_minutes:g}"])
        + [f"--train-option {k}={v}" for k, v in extra]
    )
    check_cells(exp, extra)
    try:
        statuses = [grid.status(args.out, cell) for cell in todo]
        if not args.dry_run and not args.report_only:
            grid.check_train_options(args.out, extra)
    except ValueError as e:
        parser.error(str(e))
    for line in exp.missing:
        print(f"skipped: {line}")
    if args.dry_run:
        print("\n".join(grid.dry_run_lines(statuses, args.jobs)))
        return None
    if args.refresh_baselines:
        for s in statuses:
            if s.state == "done" and not grid.has_run(s.run_dir):
                print(f"kept   {s.cell.key}: recorded without its run directory here (the "
                      "record keeps the baselines it was evaluated with)")  # fmt: skip
            elif s.state == "done":
                new = baselines.refresh(s.run_dir)
                was = new["baselines_refreshed"]["previous_heuristic_mean"]
                now = new["heuristic"]["mean_return"] if new["heuristic"] else None
                print(f"refreshed {s.cell.key}: heuristic {was} -> {now}")
    elif not args.report_only and not args.supersede:
        outcome = grid.run(statuses, args.out, args.jobs, extra, time_limit_min=args.time_limit)
        for key, code, log in outcome["failed"]:
            print(f"failed: {key} (exit {code}), log {log}", file=sys.stderr)
        if outcome["deferred"]:
            print(f"{len(outcome['deferred'])} cell(s) not started within --time-limit: run the "
                  "same command again to go on")  # fmt: skip
    # The report covers every seed finished under OUT, also those of calls with more --seeds.
    shown = max(args.seeds, grid.seeds_on_disk(args.out))
    if shown != args.seeds:
        exp_all = EXPERIMENTS[args.name](shown, args.budget_minutes)
        exp_all.command = exp.command.replace(f"--seeds {args.seeds}", f"--seeds {shown}")
        exp = exp_all
    try:
        if args.supersede:
            dest, moved, data = supersede.supersede(args.out, exp, todo)
            for cell in moved:
                print(f"superseded {cell.key}")
            print(f"moved to {dest}; the same command without --supersede trains them again")
        else:
            data = report.write(args.out, exp)
    except ValueError as e:  # it would drop results that the report on disk has
        parser.error(str(e))
    print(f"wrote {args.out / (args.name + '.json')} and {args.out / (args.name + '.md')}")
    return data


def cli() -> None:
    """Console-script entry point (returns None)."""
    main()
