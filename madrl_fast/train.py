"""``python -m madrl_fast.train [--algo trpo] [--env pursuit] [--scheme shared] ...``.

Trains a learner (``madrl_fast.algos``) on a task through the common runner
(``madrl_fast.runner``); ``--help`` lists the run's options and each learner's, grouped.  From
Python: ``train(RunConfig(...), TRPOConfig(...))``.
"""

from __future__ import annotations

from typing import Any

from madrl_fast.runner.cli import build_parser, parse_args
from madrl_fast.runner.config import RunConfig
from madrl_fast.runner.loop import load_run, train

__all__ = ["RunConfig", "build_parser", "load_run", "main", "parse_args", "train"]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    run, learner_config = parse_args(argv)
    result = train(run, learner_config)
    print(f"run directory: {result['run_dir']} (stopped: {result['stop_reason']})")
    return result


if __name__ == "__main__":
    main()
