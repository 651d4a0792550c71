"""Cell records: what a finished cell's report needs, small enough to commit.

A cell's run directory (``OUT/runs/<key>``: checkpoints, logs, TensorBoard events) stays on
the machine that trained it; ``OUT/cells/<key>.json`` keeps, from it, the evaluation (every
episode's return of the trained policy, the heuristic and the random policy), the counters the
report shows, the training curve the figures draw (iteration, wall time, mean global return of
the iteration's finished training episodes; ``None`` where none finished) and any later
evaluation of the policy (Fig. 6 plays a curriculum policy at every walker count).  A grid on a
fresh clone counts a recorded cell as done and reports from its record, so an experiment spans
machines as well as sittings: only the run directories of unfinished cells are lost with a
machine.  Where a run directory is present it is the truth and its record is rewritten from it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from madrl_fast.runner.files import write_json
from madrl_fast.runner.metrics import read_metrics

RECORDS_DIR = "cells"
CURVE_FIELDS = ("iteration", "wall_time_s", "global_return")


def record_path(out: Path, key: str) -> Path:
    return Path(out) / RECORDS_DIR / f"{key}.json"


def write(out: Path, key: str, record: dict[str, Any]) -> None:
    """Writes the cell's record atomically (its directories made as needed)."""
    path = record_path(out, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, record)


def load(out: Path, key: str) -> dict[str, Any] | None:
    """The cell's record, None when it has none."""
    try:
        return json.loads(record_path(out, key).read_text())
    except FileNotFoundError:
        return None


def _result(entry: dict[str, Any] | None) -> dict[str, Any] | None:
    if entry is None:
        return None
    return {k: entry[k] for k in ("mean_return", "stderr", "returns")}


def _finite(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _curve(directory: Path) -> dict[str, list[Any]] | None:
    rows = read_metrics(directory / "metrics.csv") if (directory / "metrics.csv").exists() else []
    if not rows:
        return None
    return {f: [_finite(row.get(f)) for row in rows] for f in CURVE_FIELDS}


def evaluation_name(n_walkers: int) -> str:
    return f"n_walkers={n_walkers}"


def save_from_run(out: Path, key: str, directory: Path, extra: dict[str, Any]) -> dict[str, Any]:
    """Writes (atomically) and returns the record of the finished run in ``directory``:
    its ``eval.json``, its curve, its ``eval_n_walkers<n>.json`` files and ``extra`` (the
    grid's counters: ``cpu_share``, ``budget_clock``).  Evaluations recorded before and not
    in the directory are kept."""
    ev = json.loads((directory / "eval.json").read_text())
    previous = load(out, key) or {}
    evaluations = dict(previous.get("evaluations", {}))
    for path in sorted(directory.glob("eval_n_walkers*.json")):
        n = path.stem.removeprefix("eval_n_walkers")
        if n.isdigit():
            evaluations[evaluation_name(int(n))] = _result(json.loads(path.read_text())["policy"])
    record = {
        "key": key,
        "source": "run directory",
        "iteration": ev.get("iteration"),
        "agent_steps": ev.get("agent_steps"),
        "stop_reason": ev.get("stop_reason"),
        **extra,
        "policy": _result(ev.get("policy")),
        "heuristic": _result(ev.get("heuristic")),
        "random": _result(ev.get("random")),
        "curve": _curve(directory),
        "evaluations": evaluations,
    }
    write(out, key, record)
    return record


def add_evaluation(out: Path, key: str, name: str, result: dict[str, Any]) -> None:
    """Adds a later evaluation of the cell's policy (``result``: ``evaluate_learner``'s
    ``policy`` entry) to its record."""
    record = load(out, key)
    if record is None:
        raise FileNotFoundError(f"{record_path(out, key)}: the cell has no record")
    record.setdefault("evaluations", {})[name] = _result(result)
    write(out, key, record)


def recorded_seeds(out: Path) -> list[int]:
    """The seeds of every record under ``OUT/cells``."""
    names = (p.stem for p in (Path(out) / RECORDS_DIR).glob("**/seed*.json"))
    return [int(n[4:]) for n in names if n[4:].isdigit()]
