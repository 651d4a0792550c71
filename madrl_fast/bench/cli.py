"""``python -m madrl_fast.bench``: the options, the parser generated from them, and the run.

Every option is one field of :class:`BenchOptions`, declared once with its help text, its
``--help`` group, its default and ``--quick``'s default and its bounds; :func:`build_parser`
turns the fields into flags (plus one ``--pz-<task>-path`` per task whose PettingZoo
counterpart is an external release, from the registry).  :func:`run` parses ``argv`` and runs
:func:`benchmark`, which returns every result as a dict and prints the report as it goes.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import typing
from dataclasses import dataclass, field
from typing import Any

from madrl_fast import registry
from madrl_fast.bench import counterpart, report, suite

RUN = "task and run"
SWEEP = "throughput sweep (agent-steps/s per num_envs x num_threads)"
PETTINGZOO = "PettingZoo comparison (--vs-pettingzoo)"
LARGE = "the paper's large task (--large)"
MEMORY = "memory (--memory)"
OUTPUT = "output"


def _option(
    help: str,
    group: str,
    default: Any = None,
    quick: Any = None,
    minimum: float | None = None,
    above: float | None = None,
    metavar: str | None = None,
) -> Any:
    """A :class:`BenchOptions` field: unset (None) until ``__post_init__`` gives it ``default``,
    or ``quick`` under ``--quick``; values must be >= ``minimum`` / > ``above``."""
    meta = dict(help=help, group=group, default=default, quick=quick, metavar=metavar)
    return field(default=None, metadata={**meta, "minimum": minimum, "above": above})


def _flag(help: str, group: str) -> Any:
    return field(default=False, metadata=dict(help=help, group=group))


@dataclass
class BenchOptions:
    """What one benchmark run measures.  Options left None take their default (``--quick``'s
    where it has one and ``quick`` is set); ``preset`` defaults to the task's bench preset."""

    task: str = field(metadata=dict(help="task to benchmark", group=RUN))
    preset: str | None = _option("env preset", RUN)
    seed: int | None = _option("seeds the envs and the random actions", RUN, 0, minimum=0)
    quick: bool = _flag("CI-sized run: tiny durations and few configs (explicit options win)", RUN)
    num_envs: list[int] | None = _option(
        "sweep sizes", SWEEP, [1, 64, 1024], [1, 16], minimum=1, metavar="N"
    )
    num_threads: list[int] | None = _option(
        "sweep thread counts", SWEEP, [1, 2], [1], minimum=1, metavar="N"
    )
    seconds: float | None = _option(
        "minimum timed seconds per config", SWEEP, 1.0, 0.05, above=0, metavar="S"
    )
    warmup: int | None = _option(
        "untimed steps before each timing", SWEEP, 20, 3, minimum=0, metavar="STEPS"
    )
    vs_pettingzoo: bool = _flag(
        "also time the PettingZoo counterpart on the same configuration and report the ratios",
        PETTINGZOO,
    )
    pz_seconds: float | None = _option(
        "PettingZoo timing seconds", PETTINGZOO, 3.0, 0.3, above=0, metavar="S"
    )
    pz_path: dict[str, str] = field(
        default_factory=dict,
        metadata=dict(
            help="task id -> directory holding its external counterpart's release (one "
            "--pz-<task>-path per such task; default: the counterpart's environment variable)",
            group=PETTINGZOO,
            per_task=True,
        ),
    )
    large: bool = _flag("also time the paper's large task", LARGE)
    large_num_envs: int | None = _option(
        "envs of the large task's timing", LARGE, 4, minimum=1, metavar="N"
    )
    large_rounds: int | None = _option(
        "alternating timings of the default and the large config for their ratio (best of each)",
        LARGE,
        3,
        1,
        minimum=1,
        metavar="N",
    )
    pz_large_steps: int | None = _option(
        "PettingZoo steps on the large task (~1 s each)", LARGE, 5, 1, minimum=1, metavar="N"
    )
    memory: bool = _flag(
        "RSS growth over ~1M env steps (--memory-num-envs x --memory-steps)", MEMORY
    )
    memory_num_envs: int | None = _option(
        "envs of the memory run", MEMORY, 1024, 64, minimum=1, metavar="N"
    )
    memory_steps: int | None = _option(
        "steps of the memory run", MEMORY, 1000, 100, minimum=1, metavar="N"
    )
    json: str | None = _option("write every result to PATH as JSON", OUTPUT, metavar="PATH")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) is None:
                unset = f.metadata.get("quick") if self.quick else None
                if unset is None:
                    unset = f.metadata.get("default")
                setattr(self, f.name, copy.copy(unset))
        spec = registry.task(self.task)  # ValueError naming the known ids
        if self.preset is None:
            self.preset = _bench_preset(self.task)
        if self.preset not in spec.presets:
            raise ValueError(
                f"--preset must be one of {list(spec.presets)} for {self.task}, got {self.preset!r}"
            )
        for f in dataclasses.fields(self):
            low, above = f.metadata.get("minimum"), f.metadata.get("above")
            if low is None and above is None:
                continue
            value = getattr(self, f.name)
            values = value if isinstance(value, list) else [value]
            if not values:
                raise ValueError(f"{_flag_name(f.name)} needs at least one value")
            if low is not None and min(values) < low:
                raise ValueError(f"{_flag_name(f.name)} must be >= {low}, got {value!r}")
            if above is not None and min(values) <= above:
                raise ValueError(f"{_flag_name(f.name)} must be > {above}, got {value!r}")


def _bench_preset(env_id: str) -> str:
    """The preset a task is benchmarked with by default (ValueError without a bench entry)."""
    return suite.bench_spec(env_id).preset or registry.task(env_id).presets[0]


def _flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def _shown(value: Any) -> str:
    return " ".join(map(str, value)) if isinstance(value, list) else str(value)


def _benchable() -> list[str]:
    return sorted(t for t, spec in registry.TASKS.items() if spec.bench is not None)


def _help(f: dataclasses.Field) -> str:
    """A field's help with its defaults (the bench presets, for ``preset``)."""
    text, default, quick = f.metadata["help"], f.metadata.get("default"), f.metadata.get("quick")
    if f.name == "preset":
        presets = ", ".join(f"{t} {_bench_preset(t)}" for t in _benchable())
        return f"{text} (default: the task's bench preset: {presets})"
    if default is None:
        return text
    return f"{text} (default: {_shown(default)}" + (
        f"; --quick: {_shown(quick)})" if quick is not None else ")"
    )


def _per_task_paths(group: argparse._ArgumentGroup) -> None:
    """One ``--pz-<task>-path DIR`` per task whose counterpart is an external release."""
    for env_id in sorted(registry.TASKS):
        cp = registry.TASKS[env_id].pettingzoo
        if cp is not None and cp.external:
            group.add_argument(
                counterpart.path_flag(env_id),
                dest=f"pz_path.{env_id}",
                metavar="DIR",
                help=f"directory holding {' and '.join(cp.release)} for {cp.module} (default: "
                f"${cp.env_var}); make it with: {counterpart.install_command(cp)}",
            )


def build_parser() -> argparse.ArgumentParser:
    """One flag per :class:`BenchOptions` field, in ``--help`` groups (unset flags are absent)."""
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.bench",
        description="Benchmark madrl_fast's batched envs (and compare with PettingZoo). "
        "The training loop's benchmark: python -m madrl_fast.bench train --help.",
        argument_default=argparse.SUPPRESS,  # absent flags stay unset (None in BenchOptions)
    )
    groups: dict[str, argparse._ArgumentGroup] = {}
    hints = typing.get_type_hints(BenchOptions)
    for f in dataclasses.fields(BenchOptions):
        title = f.metadata["group"]
        if title not in groups:
            groups[title] = parser.add_argument_group(title)
        group = groups[title]
        kind = hints[f.name]
        if type(None) in typing.get_args(kind):  # X | None -> X (None only until __post_init__)
            (kind,) = (a for a in typing.get_args(kind) if a is not type(None))
        if f.name == "task":
            tasks = _benchable()
            help_text = f"{f.metadata['help']}: {', '.join(tasks)}"
            group.add_argument("task", choices=tasks, metavar="TASK", help=help_text)
        elif f.metadata.get("per_task"):
            _per_task_paths(group)
        elif kind is bool:
            group.add_argument(_flag_name(f.name), action="store_true", help=_help(f))
        elif typing.get_origin(kind) is list:
            (item,) = typing.get_args(kind)
            group.add_argument(
                _flag_name(f.name),
                type=item,
                nargs="+",
                metavar=f.metadata["metavar"],
                help=_help(f),
            )
        else:
            group.add_argument(
                _flag_name(f.name), type=kind, metavar=f.metadata.get("metavar"), help=_help(f)
            )
    return parser


def parse_args(argv: list[str] | None = None) -> Any:
    """Command-line arguments -> :class:`BenchOptions` (argparse exits with a message on
    errors, status 2); ``train ...`` -> the namespace of :mod:`madrl_fast.bench.train`."""
    if argv and argv[0] == "train":
        from madrl_fast.bench import train

        return train.parse_args(argv[1:])
    parser = build_parser()
    given = vars(parser.parse_args(argv))
    paths = {k.partition(".")[2]: given.pop(k) for k in list(given) if k.startswith("pz_path.")}
    try:
        return BenchOptions(**given, pz_path=paths)
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable: parser.error exits


def benchmark(options: BenchOptions) -> dict[str, Any]:
    """Runs every section ``options`` asks for, printing the report as it goes; returns every
    result."""
    spec = suite.bench_spec(options.task)
    cp = registry.task(options.task).pettingzoo
    resolved, config, n_agents = suite.resolve(options, suite.default_config(options))
    results: dict[str, Any] = {
        "task": options.task,
        "preset": options.preset,
        "quick": options.quick,
        "seed": options.seed,
        "system": suite.system(),
        "config": config,
    }
    report.show(report.header(options, n_agents, suite.default_config(options)))

    # 1. Throughput sweep, and the one-thread numbers that the ratios use.
    rows = results["sweep"] = suite.sweep(options)
    report.show(report.sweep(rows))
    single = suite.one_thread(options, rows) if options.vs_pettingzoo or options.large else {}

    # The large task's rounds before any PettingZoo subprocess (see suite.large_rounds).
    rounds: list[tuple[dict[str, Any], dict[str, Any]]] = []
    if options.large and spec.large_config is not None:
        best_n = suite.fastest(single.values())["num_envs"]
        report.show(report.large_started(options, spec.large_config, best_n))
        rounds = suite.large_rounds(options, best_n)

    # 2. PettingZoo on the same configuration.
    if options.vs_pettingzoo:
        report.show(report.pettingzoo_started(options, cp is not None and cp.external))
        results["pettingzoo"] = suite.compare_pettingzoo(options, resolved, single, rows)
        report.show(report.pettingzoo(results["pettingzoo"]))

    # 3. The paper's large task (and PettingZoo on it).
    if options.large:
        large = results["large"] = suite.large_summary(options, rounds)
        report.show(report.large(options, large))
        if options.vs_pettingzoo and "skipped" not in large:
            suite.large_vs_pettingzoo(options, large)
            report.show(report.large_pettingzoo(large, cp.note if cp is not None else None))
        report.show("")

    # 4. The task's hooks: its kernel's own timers, its env against the bare physics engine.
    if spec.kernel_profile is not None:
        num_envs = suite.kernel_profile_num_envs(options)
        report.show(report.kernel_profile_started(num_envs, options.seconds))
        results["kernel_profile"] = suite.kernel_profile(options)
        report.show(report.kernel_profile(results["kernel_profile"]))
    if spec.physics_comparison is not None:
        report.show(report.physics_comparison_started(spec.physics_comparison))
        results["physics_comparison"] = suite.physics_comparison(options)
        report.show(report.physics_comparison(results["physics_comparison"]))

    # 5. Memory stays flat.
    if options.memory:
        report.show(report.memory_started(options))
        results["memory"] = suite.memory(options)
        report.show(report.memory(results["memory"]))

    if options.json:
        with open(options.json, "w") as f:
            json.dump(results, f, indent=2)
        report.show(report.written(options.json))
    return results


def run(argv: list[str] | None = None) -> dict[str, Any]:
    """Runs the benchmark for ``argv`` (default ``sys.argv[1:]``) and returns every result;
    ``train ...`` runs the training-loop benchmark (:mod:`madrl_fast.bench.train`)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "train":
        from madrl_fast.bench import train

        return train.main(argv[1:])
    return benchmark(parse_args(argv))


def main() -> None:
    run(sys.argv[1:])
