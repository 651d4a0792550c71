"""A process-wide section timer for the training loop's breakdown (``python -m madrl_fast.bench
train``), free when off.

The loop's parts are wrapped in ``with timing.section("sample/env_step"):``; while the timer is
off (the default) ``section`` returns one shared no-op context manager, so the wrapped code pays
an attribute read and a call, nothing it would notice.  ``enable()`` switches it on: every
section then adds its wall time to a running total of its name, and the runner's
``iteration_done()`` closes one iteration's record (the totals since the previous call), so a
benchmark can drop warm-up iterations.

Sections may nest (the names say where: ``update/fvp_cg`` runs inside ``update``); each total
counts its own wall time including what nests inside it.  Nothing here changes what the timed
code computes.
"""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any


class _Off:
    """The no-op section handed out while the timer is off."""

    __slots__ = ()

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: Any) -> bool:
        return False


_OFF = _Off()


class _Section:
    __slots__ = ("_name", "_start", "_timer")

    def __init__(self, timer: SectionTimer, name: str) -> None:
        self._timer, self._name = timer, name

    def __enter__(self) -> None:
        self._start = time.perf_counter()

    def __exit__(self, *exc: Any) -> bool:
        self._timer.add(self._name, time.perf_counter() - self._start)
        return False


class SectionTimer:
    """Totals of wall seconds per section name, closed into one record per iteration."""

    def __init__(self) -> None:
        self.enabled = False
        self._current: defaultdict[str, float] = defaultdict(float)
        self._calls: defaultdict[str, int] = defaultdict(int)
        self.iterations: list[dict[str, float]] = []
        """One ``{section: seconds}`` per ``iteration_done`` call, in order."""
        self.calls: list[dict[str, int]] = []
        """How often each section ran in each of those iterations."""

    def section(self, name: str) -> _Section | _Off:
        return _Section(self, name) if self.enabled else _OFF

    def add(self, name: str, seconds: float) -> None:
        self._current[name] += seconds
        self._calls[name] += 1

    def iteration_done(self) -> None:
        """Closes the current iteration's record (a no-op while off)."""
        if not self.enabled:
            return
        self.iterations.append(dict(self._current))
        self.calls.append(dict(self._calls))
        self._current.clear()
        self._calls.clear()

    def enable(self) -> None:
        """Starts timing from empty records."""
        self.reset()
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def reset(self) -> None:
        self._current.clear()
        self._calls.clear()
        self.iterations, self.calls = [], []


TIMER = SectionTimer()
"""The process's timer: what ``section`` and ``iteration_done`` below use."""


def section(name: str) -> _Section | _Off:
    """``with section(name):`` times the block into ``name`` while the timer is on."""
    return TIMER.section(name)


def iteration_done() -> None:
    TIMER.iteration_done()
