"""Graceful stops: the first Ctrl-C (SIGINT) or SIGTERM asks the run to stop after the current
iteration; a second one interrupts whatever runs (abandoning the iteration, or skipping the final
evaluation) by raising ``KeyboardInterrupt``.

``with StopRequest() as stop: ... if stop.requested: ...``; the previous handlers come back on
exit.  Outside the main thread (where Python cannot install handlers) it stays passive.
"""

from __future__ import annotations

import signal
import sys
import threading
from types import FrameType
from typing import Any

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    def __init__(self) -> None:
        self.requested = False
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.requested:
            raise KeyboardInterrupt(f"second {name}")
        self.requested, self.signal_name = True, name
        print(
            f"\n{name}: stopping after this iteration, then checkpoint, evaluation and plot "
            "(press Ctrl-C again to stop at once and skip the evaluation)",
            file=sys.stderr,
            flush=True,
        )

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in _SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
