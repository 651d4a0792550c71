"""What a run's time budget counts: wall seconds, or the CPU seconds of the run's processes.

A run that shares its cores with other jobs gets less done in a wall-clock budget than the
budget says; with ``budget_clock="cpu"`` it trains until it has used the budget's CPU time, as
it would have in the same wall time on cores of its own.  The CPU time is this process's (all
its threads) plus that of its ``multiprocessing`` children, live ones read from
``/proc/<pid>/stat`` and ended ones from the kernel's reaped-children account, so PS-A3C's
worker processes count; Ray's workers are not children and are not counted (the runner
refuses that combination).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable

_TICKS = os.sysconf("SC_CLK_TCK")


def _live_child_cpu(pid: int) -> float:
    """utime + stime of a live child (0 once it is gone: then the reaped account has it)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _TICKS  # fields 14, 15 of stat(5)


def cpu_seconds() -> float:
    """CPU seconds used so far by this process and its multiprocessing children."""
    t = os.times()
    live = sum(_live_child_cpu(p.pid) for p in multiprocessing.active_children() if p.pid)
    return t.user + t.system + t.children_user + t.children_system + live


def budget_clock(kind: str) -> Callable[[], float]:
    """The clock ``RunConfig.budget_clock`` names: ``time.perf_counter`` or ``cpu_seconds``."""
    if kind == "wall":
        return time.perf_counter
    if kind == "cpu":
        return cpu_seconds
    raise ValueError(f"budget_clock: expected 'wall' or 'cpu', got {kind!r}")
