"""``python -m madrl_fast.evaluate RUN_DIR``: a run's checkpoint against heuristic and random."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from madrl_fast.evaluate import format_table
from madrl_fast.runner.cli import add_env_option
from madrl_fast.runner.config import RunConfig
from madrl_fast.runner.files import check_writable_file, write_json
from madrl_fast.runner.loop import evaluate_learner, load_run
from madrl_fast.seeding import EVAL_SEED_KEY, seed_for


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.evaluate",
        description="Evaluate a training run's checkpoint against the heuristic and random.",
    )
    parser.add_argument("run_dir", help="run directory holding config.json and checkpoint.pt")
    parser.add_argument("--episodes", type=int, default=None, help="default: the run's")
    parser.add_argument("--seed", type=int, default=None, help="default: derived from the run's")
    parser.add_argument("--deterministic", action=argparse.BooleanOptionalAction, default=None)
    parser.add_argument(
        "--json", default=None, help="default: RUN_DIR/eval_cli.json (its directory must exist)"
    )
    add_env_option(
        parser,
        "evaluate on the run's task with this env option changed (repeatable), e.g. "
        "n_walkers=10 for a shared policy trained at another count or by a curriculum",
        default=[],
    )
    return parser


def with_env_options(run: RunConfig, learner: Any, options: dict[str, Any]) -> RunConfig:
    """The run's config with ``options`` changed (and no curriculum: one fixed task), after
    checking that the policy can play the resulting agent count; ``ValueError``/``TypeError``
    for options the task refuses."""
    changed = dataclasses.replace(run, env_options={**run.env_options, **options}, curriculum=None)
    with changed.make_env(1) as env:
        n_agents = env.num_agents
    if n_agents != learner.spec.n_agents and not getattr(learner.policy, "any_agent_count", False):
        raise ValueError(
            f"--env-option: the task has {n_agents} agents with these options; this run's "
            f"policy has parameters for {learner.spec.n_agents} (only a shared-parameter "
            "policy plays another count)"
        )
    return changed


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point; returns the result written to the JSON file."""
    parser = build_parser()
    args = parser.parse_args(argv)

    path = Path(args.json) if args.json else Path(args.run_dir) / "eval_cli.json"
    try:
        loaded = load_run(args.run_dir)
        check_writable_file(path, "--json")  # before the evaluation, not after it
    except (FileNotFoundError, PermissionError, ValueError) as e:
        parser.error(str(e))
    run, learner, checkpoint = loaded["run"], loaded["learner"], loaded["checkpoint"]
    if args.env_options:
        try:
            run = with_env_options(run, learner, dict(args.env_options))
        except (ValueError, TypeError) as e:
            parser.error(str(e))
    episodes = run.eval_episodes if args.episodes is None else args.episodes
    if episodes < 1:
        parser.error("--episodes must be >= 1")
    deterministic = run.eval_deterministic if args.deterministic is None else args.deterministic
    seed = seed_for(run.seed, EVAL_SEED_KEY) if args.seed is None else args.seed
    result = evaluate_learner(run, learner, episodes, seed, deterministic)
    result["iteration"] = checkpoint["runner"]["iteration"]
    result["agent_steps"] = checkpoint["runner"]["agent_steps"]
    result["env_options"] = dict(args.env_options)
    print(f"{args.run_dir}: iteration {result['iteration']}, {result['agent_steps']} agent-steps")
    print(format_table(result))
    write_json(path, result)  # atomic: a kill leaves the old file or none
    print(f"wrote {path}")
    return result


def cli() -> None:
    """Console-script entry point (``main`` returns its result; a script's exit status must
    not be that)."""
    main()
