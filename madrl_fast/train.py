"""``python -m madrl_fast.train [--algo trpo] [--env pursuit] [--scheme shared] ...``.

Trains a learner (``madrl_fast.algos``) on a task through the common runner
(``madrl_fast.runner``); ``--help`` lists the run's options and each learner's, grouped.  From
Python: ``train(RunConfig(...), TRPOConfig(...))``.

A mistake in the options, a missing or damaged run directory, or a run directory that already
holds a run ends the command with a one-line message (exit status 2) before anything is
written.
"""

from __future__ import annotations

import sys
from typing import Any

from madrl_fast.runner.cli import build_parser, parse_args
from madrl_fast.runner.config import RunConfig
from madrl_fast.runner.loop import load_run, prepare, train

__all__ = ["RunConfig", "build_parser", "load_run", "main", "parse_args", "train"]

USER_ERRORS = (ValueError, TypeError, FileNotFoundError, FileExistsError)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    run, learner_config = parse_args(argv)
    try:
        session = prepare(run, learner_config)
    except USER_ERRORS as e:
        print(f"{build_parser().prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    result = session.run()
    print(f"run directory: {result['run_dir']} (stopped: {result['stop_reason']})")
    return result


def cli() -> None:
    """Console-script entry point (``main`` returns its result; a script's exit status must
    not be that)."""
    main()


if __name__ == "__main__":
    main()
