"""SIGINT/SIGTERM for a run: answered between two advance calls, so that the state is consistent."""
from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["SignalGuard", "signal_number"]


class SignalGuard:
    """SIGINT/SIGTERM handlers for the time of a ``with`` block. Outside the loop (preparing)
    a signal stops at once (KeyboardInterrupt(signum)); while signals are deferred (``in_loop``:
    inside :func:`~warpdem.runner.loop.run_loop`, or within :meth:`defer`, e.g. while a run
    writes its last files) the first one is only noted in ``pending`` -- the loop then stops
    after the current advance call -- and a second one stops at once. The old handlers are put
    back at the end of the block."""

    def __init__(self) -> None:
        self.pending: int | None = None
        self.in_loop = False
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, _frame: Any) -> None:
        if self.in_loop and self.pending is None:
            self.pending = signum
            return
        raise KeyboardInterrupt(signum)

    @contextmanager
    def defer(self) -> Iterator[SignalGuard]:
        """Within the block the first signal is only noted in ``pending`` (as inside the loop)."""
        was, self.in_loop = self.in_loop, True
        try:
            yield self
        finally:
            self.in_loop = was

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def signal_number(exc: KeyboardInterrupt) -> int:
    """The signal a KeyboardInterrupt stands for (SIGINT when it names none, as Ctrl-C's own)."""
    return int(exc.args[0]) if exc.args and isinstance(exc.args[0], int) else int(signal.SIGINT)
