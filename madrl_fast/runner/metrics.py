"""``metrics.csv`` and the TensorBoard scalars of a run.

A row has the runner's columns (:data:`RUN_METRIC_FIELDS`) followed by the learner's
(``Learner.metric_fields``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

RUN_METRIC_FIELDS = (
    "iteration",  # iterations completed
    "agent_steps",  # agent-steps sampled so far
    "wall_time_s",  # training seconds so far (summed over resumed sessions)
    "agent_steps_per_s",  # this iteration, whole loop (sampling, update, checkpoint)
    "sample_agent_steps_per_s",  # this iteration, sampling alone (policy + env)
    "episodes",  # episodes completed during this iteration
    "global_return",  # their mean team return (nan when none completed)
    "local_return",  # their mean per-agent local return
    "return",  # their mean per-agent return under the training reward
)


class MetricsLog:
    """Appends rows to ``metrics.csv``; on resume drops rows past the checkpoint's iteration."""

    def __init__(self, path: Path, fields: tuple[str, ...], keep_until: int | None = None):
        self.path, self.fields = path, fields
        rows: list[dict[str, str]] = []
        if keep_until is not None and path.exists():
            # A crash between a metrics row and its checkpoint leaves rows to drop.
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_until]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fields)
            writer.writeheader()
            writer.writerows(rows)

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.fields).writerow(row)


def _number(value: str) -> float | str:
    try:
        return float(value)
    except ValueError:
        return value  # a status column such as TRPO's line_search


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """metrics.csv as dicts, numbers parsed as floats (text columns stay strings)."""
    with Path(path).open(newline="") as f:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(f)]


def log_scalars(writer: Any, row: dict[str, Any]) -> None:
    """Every numeric metric of an iteration as ``train/<name>`` at step ``iteration``."""
    step = int(row["iteration"])
    for key, value in row.items():
        if key != "iteration" and isinstance(value, int | float) and math.isfinite(value):
            writer.add_scalar(f"train/{key}", value, step)
