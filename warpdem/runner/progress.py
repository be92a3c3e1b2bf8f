"""A progress bar of simulated time and steps per second (tqdm, imported when shown)."""
from __future__ import annotations

import sys
import time as _time
from collections.abc import Callable

from .loop import LoopRun, Observer

__all__ = ["Progress"]


class Progress(Observer):
    """tqdm bar over the simulated time ``duration`` (s) of a run of which ``done`` (s) is done,
    with the steps per second of wall time since the loop started (:meth:`start`), so that its
    first rate is measured too. Without tqdm (or ``enabled`` False) it shows nothing."""

    def __init__(self, enabled: bool, duration: float, done: float, start_time: float,
                 log: Callable[[str], None]) -> None:
        self.bar = None
        self._log = log
        self._start_time = start_time  # state time (s) of the run's step 0
        self._t0 = 0.0  # wall time (s) of the loop's start, set by start()
        self._steps0: int | None = None
        self._steps = 0
        self._last = 0.0
        self._n = 0.0
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=round(duration, 6), initial=round(done, 6), unit="s", file=sys.stderr,
                            dynamic_ncols=True, mininterval=0.5, desc="simulated",
                            bar_format="{desc} {n:.4f}/{total:.4f} s |{bar}| {percentage:3.0f}% "
                                       "[{elapsed}<{remaining}{postfix}]")
            self._n = round(done, 6)

    def start(self, run: LoopRun) -> None:
        """Start the rate's clock at the loop's first step."""
        self._steps0, self._t0 = run.step, _time.perf_counter()

    def observe(self, run: LoopRun) -> None:
        """Show the simulated time done (s) and the steps so far."""
        self.update(run.state.time - self._start_time, run.step)

    def end(self, run: LoopRun, error: BaseException | None, consistent: bool) -> None:
        """Close the bar, brought up to date when the loop ended without an error."""
        self.close(run.state.time - self._start_time if error is None else None)

    def update(self, sim_done: float, steps: int, force: bool = False) -> None:
        """Move the bar to ``sim_done`` (s) of simulated time after ``steps`` steps, at most every
        0.25 s of wall time unless ``force``."""
        if self.bar is None:
            return
        now = _time.perf_counter()
        if self._steps0 is None:  # updated without start(): the rate counts from here
            self._steps0, self._t0 = steps, now
        self._steps = steps
        if now - self._last < 0.25 and not force:
            return
        self._last = now
        if steps > self._steps0 and now > self._t0:
            rate = (steps - self._steps0) / (now - self._t0)
            self.bar.set_postfix_str(f"{rate:.0f} steps/s", refresh=False)
        n = min(round(sim_done, 6), self.bar.total)
        self.bar.update(n - self._n)
        self._n = n

    def close(self, sim_done: float | None = None) -> None:
        """Close the bar, first moved to ``sim_done`` (s) when given; closing again does nothing."""
        if self.bar is not None:
            if sim_done is not None and self._steps0 is not None:
                self.update(sim_done, self._steps, force=True)
            self.bar.close()
            self.bar = None
