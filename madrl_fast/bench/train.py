"""The whole training loop's throughput and one iteration's breakdown: ``python -m madrl_fast.bench
train`` (or ``python -m madrl_fast.bench.train``).

It runs the real loop, ``madrl_fast.train.train`` (the runner, its source, the learner, the
metrics, TensorBoard and a checkpoint every iteration as a default run writes them), for
``--warmup`` unmeasured and ``--iterations`` measured iterations in a temporary run directory,
with ``madrl_fast.timing`` switched on, and reports:

* the whole loop's agent-steps/s (the measured iterations' agent-steps over their
  ``wall_time_s``: collection, update and checkpoint) and the sampling alone's (the runner's
  ``sample_agent_steps_per_s``); the whole loop's agent-steps per CPU second of the process
  (``time.process_time`` at each iteration's end, all its threads; not for PS-A3C, whose
  workers are other processes), which a busy machine moves less than the wall-clock rate;
  the off-policy learners also env steps/s and gradient steps/s; ``--workers 1 2`` runs
  PS-A3C once per worker count, ``--num-envs 16 64 256`` once per env count;
* the breakdown: the mean milliseconds per iteration of every timed section (policy forward,
  action sampling, env step, buffer writes, episode hooks; advantages, the policy step's
  gradient, Fisher-vector products + conjugate gradient and line search, baseline fit; replay
  and gradient steps; logging, checkpoint), each under the part it belongs to, with the rest of
  each part as ``other``.

``--baseline-rev REV`` measures the code at git revision REV side by side: it checks REV out
into a temporary ``git worktree`` (its native library copied when ``csrc/`` is the same, else
built with ``make``) and runs this very file there as a script, importing that revision's
``madrl_fast``, in ``--rounds`` rounds alternating with the current code (also in a fresh
subprocess), then prints both and their ratio (the best round of each).  A revision without
``madrl_fast.timing`` gives the rates without the breakdown::

    python -m madrl_fast.bench train --algo trpo --env pursuit --baseline-rev ce7f0ae --rounds 3

``--variant KEY=VALUE ...`` (repeatable) also measures the current code with those learner
fields, or ``torch_threads=N``, in the same rounds, each in a fresh subprocess, and prints its
ratio to the current code and to ``--baseline-rev``'s::

    python -m madrl_fast.bench train --algo trpo --env pursuit --baseline-rev ce7f0ae \
        --rounds 2 --variant fvp=gauss_newton --variant fvp=gauss_newton torch_threads=2

``--blas-threads N`` runs every measurement in a fresh subprocess with numpy's BLAS limited to
N threads (the linear baseline's fit is BLAS work).

``--ceiling`` also measures, on the current code, what sampling and the PS-TRPO update would
cost with only their unavoidable arithmetic (:mod:`madrl_fast.bench.ceiling`); with
``--iterations 0`` it measures only that.

Learner flags go through ``--set KEY=VALUE`` (any field of the learner's config, e.g.
``--set cg_subsample=0.2``), run flags through their own names.  A busy machine (other jobs on
its cores) moves these numbers a lot: compare only within one run.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ALGOS = ("trpo", "a3c", "dqn", "ddpg")
OFF_POLICY = ("dqn", "ddpg")
# The breakdown's parts, in report order; a section "part/x" is shown under "part".
PARTS = ("sample", "update", "logging", "checkpoint")


def _key_value(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key.strip(), value


def _positive(kind: type) -> Any:
    def parse(text: str) -> Any:
        value = kind(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.bench train",
        description="Whole-loop throughput and per-iteration breakdown of a learner on a task.",
    )
    parser.add_argument("--algo", choices=ALGOS, default="trpo", help="learner (default trpo)")
    parser.add_argument("--env", default="pursuit", help="task id (default pursuit)")
    parser.add_argument("--preset", default=None, help="env preset (default: the task's)")
    parser.add_argument(
        "--num-envs",
        type=_positive(int),
        nargs="+",
        default=None,
        help="envs; several values: one measurement each (default: the run's, 16)",
    )
    parser.add_argument(
        "--num-threads", type=_positive(int), default=1, help="env kernel threads (default 1)"
    )
    parser.add_argument(
        "--torch-threads", type=int, default=1, help="torch threads (default 1, the run's)"
    )
    parser.add_argument(
        "--blas-threads",
        type=_positive(int),
        default=None,
        help="numpy's BLAS threads (OPENBLAS/OMP/MKL_NUM_THREADS) of every measurement, each "
        "then in a fresh subprocess (default: the environment's; the linear baseline's fit "
        "runs in BLAS, and a thread count other than a run's gives other bits)",
    )
    parser.add_argument(
        "--iterations",
        type=int,
        default=5,
        help="measured iterations (default 5; 0 with --ceiling: the ceiling only)",
    )
    parser.add_argument(
        "--warmup", type=int, default=1, help="unmeasured iterations first (default 1)"
    )
    parser.add_argument(
        "--workers",
        type=_positive(int),
        nargs="+",
        default=None,
        help="PS-A3C: one measurement per worker count (default 1 2)",
    )
    parser.add_argument(
        "--set",
        dest="learner_options",
        type=_key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a learner config field (repeatable), e.g. batch_size=2400 or cg_subsample=0.2",
    )
    parser.add_argument(
        "--env-option", type=_key_value, action="append", default=[], metavar="KEY=VALUE"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--baseline-rev",
        default=None,
        metavar="REV",
        help="also measure git revision REV (a temporary worktree) in alternating rounds",
    )
    parser.add_argument(
        "--rounds", type=_positive(int), default=1, help="alternating rounds (default 1)"
    )
    parser.add_argument(
        "--variant",
        dest="variants",
        type=_key_value,
        nargs="+",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="also measure the current code with these learner fields (or torch_threads=N) on "
        "top of --set, in the same rounds (repeatable: one variant each), e.g. --variant "
        "fvp=gauss_newton --variant fvp=gauss_newton torch_threads=2",
    )
    parser.add_argument(
        "--ceiling",
        action="store_true",
        help="also measure, on the current code, what sampling and the PS-TRPO update cost "
        "with only their unavoidable arithmetic (madrl_fast.bench.ceiling); --iterations 0 "
        "measures only that",
    )
    parser.add_argument(
        "--ceiling-seconds",
        type=float,
        default=1.0,
        metavar="S",
        help="least timed seconds of each --ceiling measurement (default 1)",
    )
    parser.add_argument("--json", default=None, metavar="PATH", help="write the results here")
    parser.add_argument(
        "--one", action="store_true", help=argparse.SUPPRESS
    )  # internal: one measurement, JSON on stdout's last line (the baseline subprocess)
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    if args.warmup < 0:
        build_parser().error(f"--warmup must be >= 0, got {args.warmup}")
    if args.iterations < (0 if args.ceiling else 1):
        build_parser().error(
            f"--iterations must be >= 1 (0 only with --ceiling), got {args.iterations}"
        )
    if not args.ceiling_seconds > 0:
        build_parser().error(f"--ceiling-seconds must be > 0, got {args.ceiling_seconds}")
    if args.ceiling and args.algo not in ("trpo", "a3c"):
        build_parser().error(f"--ceiling is for --algo trpo or a3c, got --algo {args.algo}")
    if args.torch_threads < 0:
        build_parser().error(f"--torch-threads must be >= 0, got {args.torch_threads}")
    if args.workers is None:
        args.workers = [1, 2] if args.algo == "a3c" else []
    elif args.algo != "a3c":
        build_parser().error("--workers is PS-A3C's (--algo a3c)")
    return args


# ------------------------------------------------------------------------------------------
# one measurement (this part imports only what every revision of the runner has)


def _timer() -> Any:
    """The revision's section timer, or None when it has none (an older revision)."""
    try:
        from madrl_fast import timing
    except ImportError:
        return None
    return timing.TIMER


def run_config(args: argparse.Namespace, run_dir: Path, num_envs: int | None, **fields: Any) -> Any:
    """The ``RunConfig`` of ``args`` (task, preset, env options, threads, seed) in ``run_dir``,
    with ``num_envs`` envs (None: the run's default) and any other run ``fields``."""
    from madrl_fast.runner import RunConfig

    return RunConfig(
        algo=args.algo,
        env=args.env,
        preset=args.preset,
        env_options=dict(args.env_option),
        num_threads=args.num_threads,
        torch_threads=args.torch_threads,
        seed=args.seed,
        progress="off",
        run_dir=str(run_dir),
        **({} if num_envs is None else {"num_envs": num_envs}),
        **fields,
    )


def measure(
    args: argparse.Namespace, workers: int | None = None, num_envs: int | None = None
) -> dict[str, Any]:
    """One training run of ``args`` (with PS-A3C's ``workers`` and ``num_envs`` envs); its
    rates over the measured iterations and breakdown."""
    from madrl_fast import train
    from madrl_fast.runner.loop import default_learner_config
    from madrl_fast.runner.metrics import read_metrics

    options = dict(args.learner_options)
    if workers is not None:
        options["workers"] = workers
    defaults = default_learner_config(args.algo)
    unknown = sorted(set(options) - {f.name for f in dataclasses.fields(defaults)})
    if unknown:
        raise ValueError(f"--set: {args.algo} has no config field(s) {unknown}")
    learner = dataclasses.replace(defaults, **options)
    total = args.warmup + args.iterations
    timer = _timer()
    cpu_marks: list[float] = []  # this process's CPU seconds at each iteration's end
    if timer is not None:
        closing = timer.iteration_done

        def iteration_done() -> None:
            closing()
            cpu_marks.append(time.process_time())

        timer.iteration_done = iteration_done  # an instance attribute: any revision's timer
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        run = run_config(args, Path(tmp) / "run", num_envs, iterations=total, eval_episodes=1)
        if timer is not None:
            timer.enable()
        try:
            train.train(run, learner)
        finally:
            if timer is not None:
                timer.disable()
                del timer.iteration_done
        rows = read_metrics(Path(tmp) / "run" / "metrics.csv")
    result = _rates(rows, args.warmup, args.algo)
    # CPU time moves less than wall time on a busy machine; PS-A3C's workers are other
    # processes, and without warm-up there is no mark before the first measured iteration.
    if args.algo != "a3c" and args.warmup > 0 and len(cpu_marks) == total:
        steps = result["agent_steps_per_iteration"] * args.iterations
        cpu_s = cpu_marks[-1] - cpu_marks[args.warmup - 1]
        result["agent_steps_per_cpu_s"] = steps / cpu_s if cpu_s > 0 else math.nan
    result.update(algo=args.algo, env=args.env, workers=workers, num_envs=run.num_envs)
    result["learner"] = dataclasses.asdict(learner)
    result["breakdown"] = None if timer is None else _breakdown(timer.iterations[args.warmup :])
    return result


def _rates(rows: list[dict[str, Any]], warmup: int, algo: str) -> dict[str, Any]:
    """Whole-loop and sampling rates of the rows after the first ``warmup``."""
    before = rows[warmup - 1] if warmup > 0 else {"agent_steps": 0, "wall_time_s": 0.0}
    measured = rows[warmup:]
    steps = measured[-1]["agent_steps"] - before["agent_steps"]
    seconds = measured[-1]["wall_time_s"] - before["wall_time_s"]
    per_iteration = [
        r["agent_steps"] - p["agent_steps"]
        for p, r in zip([before, *measured[:-1]], measured, strict=True)
    ]
    sample_s = sum(
        n / r["sample_agent_steps_per_s"] for n, r in zip(per_iteration, measured, strict=True)
    )
    out = {
        "iterations": len(measured),
        "agent_steps_per_iteration": per_iteration[-1],
        "seconds_per_iteration": seconds / len(measured),
        "agent_steps_per_s": steps / seconds,
        "sample_agent_steps_per_s": steps / sample_s,
    }
    if algo in OFF_POLICY:
        zero = {"env_steps": 0, "gradient_steps": 0}
        first = rows[warmup - 1] if warmup > 0 else zero
        out["env_steps_per_s"] = (measured[-1]["env_steps"] - first["env_steps"]) / seconds
        grads = measured[-1]["gradient_steps"] - first["gradient_steps"]
        out["gradient_steps_per_s"] = grads / seconds
    return out


def _breakdown(records: list[dict[str, float]]) -> dict[str, float]:
    """Mean seconds per iteration of every section, plus ``NAME/other`` for each section with
    timed children (``update/policy_step/gradient`` is a child of ``update/policy_step``)."""
    if not records:
        return {}
    names = sorted({name for record in records for name in record})
    mean = {name: sum(r.get(name, 0.0) for r in records) / len(records) for name in names}
    for parent in names:
        kids = _children(parent, names)
        if kids:
            mean[f"{parent}/other"] = max(mean[parent] - sum(mean[k] for k in kids), 0.0)
    return mean


def _children(parent: str, names: list[str]) -> list[str]:
    return [n for n in names if n.rpartition("/")[0] == parent and not n.endswith("/other")]


# ------------------------------------------------------------------------------------------
# the baseline revision


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def prepare_worktree(rev: str, where: Path, native: bool = True) -> Path:
    """``git worktree add`` of ``rev`` under ``where``, with its native library in place
    (``native=False``: without it, the checkout only)."""
    root = _repo_root()
    path = where / f"rev-{rev}"
    subprocess.run(
        ["git", "-C", str(root), "worktree", "add", "--detach", str(path), rev],
        check=True,
        capture_output=True,
        text=True,
    )
    if not native:
        return path
    library = root / "madrl_fast" / "_madrl.abi3.so"
    same_native = (
        subprocess.run(
            ["git", "-C", str(root), "diff", "--quiet", rev, "--", "csrc", "Makefile", "setup.py"],
            check=False,
        ).returncode
        == 0
    )
    if same_native and library.exists():
        shutil.copy2(library, path / "madrl_fast" / library.name)
    else:
        subprocess.run(["make"], cwd=path, check=True, capture_output=True, text=True)
    return path


def remove_worktree(path: Path) -> None:
    """Removes the checkout and git's record of it (``prune`` drops only the records whose
    directory is gone, as this one's is after an interrupted removal)."""
    root = str(_repo_root())
    git = ["git", "-C", root, "worktree"]
    subprocess.run([*git, "remove", "--force", str(path)], check=False, capture_output=True)
    if path.exists():
        shutil.rmtree(path, ignore_errors=True)
    subprocess.run([*git, "prune"], check=False, capture_output=True)


def _subprocess_measure(
    argv: list[str],
    package_root: Path,
    workers: int | None,
    num_envs: int | None = None,
    blas_threads: int | None = None,
    flags: list[str] | None = None,
) -> dict[str, Any] | str:
    """This file run as a script with ``package_root``'s ``madrl_fast`` (and ``flags`` after
    ``argv``: a variant's); its result, or the error text."""
    extra = list(flags or [])
    extra += [] if workers is None else ["--workers", str(workers)]
    extra += [] if num_envs is None else ["--num-envs", str(num_envs)]
    # runpy, not "python FILE": the file's directory must not shadow top-level module names.
    code = (
        "import runpy, sys; sys.argv = sys.argv[1:]; "
        "runpy.run_path(sys.argv[0], run_name='__main__')"
    )
    script = str(Path(__file__).resolve())
    env = dict(os.environ, PYTHONPATH=str(package_root))
    if blas_threads is not None:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[name] = str(blas_threads)
    with tempfile.TemporaryDirectory(prefix="bench-train-cwd-") as cwd:
        done = subprocess.run(
            [sys.executable, "-c", code, script, *argv, *extra, "--one"],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
    if done.returncode != 0:
        lines = (done.stderr or done.stdout).strip().splitlines()
        return lines[-1] if lines else f"exit status {done.returncode}"
    return json.loads(done.stdout.strip().splitlines()[-1])


def variant_flags(variant: list[tuple[str, Any]]) -> tuple[str, list[str]]:
    """A ``--variant``'s label and the flags that make a measurement's argv measure it."""
    flags: list[str] = []
    for key, value in variant:
        if key == "torch_threads":
            flags += ["--torch-threads", str(value)]
        else:
            flags += ["--set", f"{key}={value!r}" if isinstance(value, str) else f"{key}={value}"]
    return " ".join(f"{k}={v}" for k, v in variant), flags


def _strip(argv: list[str]) -> list[str]:
    """``argv`` without the flags only the driver reads (``--workers`` and ``--num-envs`` are
    passed per measurement, a ``--variant``'s flags to its own measurements)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        word = argv[i]
        i += 1
        if word in ("--baseline-rev", "--rounds", "--json", "--blas-threads", "--ceiling-seconds"):
            i += 1  # and its value
        elif word == "--ceiling":  # measured once, by the driver
            pass
        elif word in ("--workers", "--num-envs", "--variant"):
            while i < len(argv) and not argv[i].startswith("--"):
                i += 1  # and all its values
        else:
            out.append(word)
    return out


# ------------------------------------------------------------------------------------------
# the report


def _rate(value: float) -> str:
    return f"{value / 1e3:9.1f} k"


def format_result(label: str, r: dict[str, Any]) -> list[str]:
    lines = [
        f"{label}: whole loop {_rate(r['agent_steps_per_s'])} agent-steps/s, sampling "
        f"{_rate(r['sample_agent_steps_per_s'])} agent-steps/s, "
        f"{r['seconds_per_iteration']:.3f} s per iteration of {r['agent_steps_per_iteration']} "
        "agent-steps"
    ]
    if "env_steps_per_s" in r:
        lines.append(
            f"    env steps/s {r['env_steps_per_s']:.0f}, gradient steps/s "
            f"{r['gradient_steps_per_s']:.1f}"
        )
    if r.get("agent_steps_per_cpu_s"):
        lines.append(
            f"    whole loop per CPU second of this process {_rate(r['agent_steps_per_cpu_s'])} "
            "agent-steps"
        )
    if r.get("breakdown"):
        lines += format_breakdown(r["breakdown"])
    return lines


def format_breakdown(mean: dict[str, float]) -> list[str]:
    """The breakdown as indented lines: ms per iteration and share of the iteration."""
    total = sum(mean.get(part, 0.0) for part in PARTS)
    lines = ["    section                           ms/iter    share"]
    names = sorted(mean)

    def show(name: str, depth: int) -> None:
        share = 100 * mean[name] / total if total > 0 else math.nan
        label = "  " * depth + name.rpartition("/")[2]
        lines.append(f"    {label:32s} {1e3 * mean[name]:8.2f} {share:7.1f} %")
        for kid in _children(name, names):
            show(kid, depth + 1)
        if f"{name}/other" in mean:
            show_other(f"{name}/other", depth + 1)

    def show_other(name: str, depth: int) -> None:
        share = 100 * mean[name] / total if total > 0 else math.nan
        lines.append(f"    {'  ' * depth + 'other':32s} {1e3 * mean[name]:8.2f} {share:7.1f} %")

    for part in PARTS:
        if part in mean:
            show(part, 0)
    return lines


def _best(results: list[dict[str, Any]]) -> dict[str, Any]:
    return max(results, key=lambda r: r["agent_steps_per_s"])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    variants = [
        (workers, num_envs)
        for num_envs in (args.num_envs or [None])
        for workers in (args.workers or [None])
    ]
    if args.one:  # inside a comparison's subprocess: one measurement, JSON last
        print(json.dumps(measure(args, *variants[0])))
        return {}

    results: dict[str, Any] = {"args": {k: v for k, v in vars(args).items() if k != "one"}}
    print(
        f"bench train: {args.algo} on {args.env}, {args.iterations} measured iterations after "
        f"{args.warmup}, torch threads {args.torch_threads}, env threads {args.num_threads}"
        + ("" if args.blas_threads is None else f", BLAS threads {args.blas_threads}")
    )
    runs: dict[str, dict[str, list[Any]]] = {}
    worktree = None
    tmp = Path(tempfile.mkdtemp(prefix="bench-train-rev-"))
    fresh = args.baseline_rev is not None or args.blas_threads is not None or args.variants
    codes = ["current"]  # the current code, its variants, the revision
    roots: dict[str, tuple[Path, list[str]]] = {}
    if args.iterations == 0:  # --ceiling alone: no loop measurements
        variants = []
    try:
        if variants and args.baseline_rev is not None:
            worktree = prepare_worktree(args.baseline_rev, tmp)
        inner = _strip(argv)
        if variants:
            roots["current"] = (_repo_root(), [])
            for variant in args.variants:
                label, flags = variant_flags(variant)
                roots[f"current {label}"] = (_repo_root(), flags)
                codes.append(f"current {label}")
        if worktree is not None:
            roots[args.baseline_rev] = (worktree, [])
        for round_number in range(args.rounds):
            for workers, num_envs in variants:
                for name, (root, flags) in roots.items():
                    key = name + _label(workers, num_envs)
                    if fresh:
                        result = _subprocess_measure(
                            inner, root, workers, num_envs, args.blas_threads, flags
                        )
                    else:
                        result = measure(args, workers, num_envs)
                    runs.setdefault(key, {"results": [], "errors": []})
                    _record(runs[key], result, f"round {round_number + 1} {key}")
    finally:
        if worktree is not None:
            remove_worktree(worktree)
        shutil.rmtree(tmp, ignore_errors=True)

    print("\nbest round of each:")
    summary: dict[str, Any] = {}
    for key, record in runs.items():
        if record["results"]:
            summary[key] = _best(record["results"])
            print("\n".join(format_result(key, summary[key])))
    pairs = [(code, args.baseline_rev) for code in codes] if worktree is not None else []
    pairs += [(code, "current") for code in codes[1:]]
    for workers, num_envs in variants:
        label = _label(workers, num_envs)
        for code, reference in pairs:
            now, then = summary.get(f"{code}{label}"), summary.get(f"{reference}{label}")
            if now and then:
                ratios = {k: now[k] / then[k] for k in RATIO_KEYS if then.get(k)}
                # the current code against the revision keeps the key it had before variants
                name = "ratio" if code == "current" else f"ratio {code} / {reference}"
                summary[f"{name}{label}"] = ratios
                per_cpu = ratios.get("agent_steps_per_cpu_s")
                print(
                    f"{code} / {reference}{label}: whole loop "
                    f"{ratios['agent_steps_per_s']:.2f}x, sampling "
                    f"{ratios['sample_agent_steps_per_s']:.2f}x"
                    + ("" if per_cpu is None else f", whole loop per CPU second {per_cpu:.2f}x")
                )
    results.update(runs=runs, best=summary)
    if args.ceiling:
        from madrl_fast.bench.ceiling import format_ceiling, measure_ceiling

        print()
        results["ceiling"] = {}
        for num_envs in args.num_envs or [None]:
            label = _label(None, num_envs)
            results["ceiling"][label.strip() or "default"] = found = measure_ceiling(
                args, num_envs, args.ceiling_seconds
            )
            print("\n".join(format_ceiling(label, found)), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
        print(f"written {args.json}")
    return results


RATIO_KEYS = ("agent_steps_per_s", "sample_agent_steps_per_s", "agent_steps_per_cpu_s")


def _label(workers: int | None, num_envs: int | None) -> str:
    return ("" if num_envs is None else f" {num_envs} envs") + (
        "" if workers is None else f" x{workers} workers"
    )


def _record(record: dict[str, list[Any]], result: dict[str, Any] | str, label: str) -> None:
    if isinstance(result, str):
        record["errors"].append(result)
        print(f"{label}: failed: {result}", flush=True)
        return
    record["results"].append(result)
    per_cpu = result.get("agent_steps_per_cpu_s")
    print(
        f"{label}: whole loop {_rate(result['agent_steps_per_s'])} agent-steps/s, sampling "
        f"{_rate(result['sample_agent_steps_per_s'])}"
        + ("" if per_cpu is None else f", per CPU second {_rate(per_cpu)}"),
        flush=True,
    )


if __name__ == "__main__":
    main()
