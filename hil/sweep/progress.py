"""The sweep's progress bar on stderr: points done, running, failed, and an ETA.

On a terminal the bar is redrawn in place (at most 5 times a second); otherwise (a log
file, a test) one line is printed when the counts change, at most every 2 s, plus the
last. The ETA is the remaining points over the rate of points finished in this session.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["SweepProgress", "format_duration"]


def format_duration(s: float | None) -> str:
    """``1h02m``, ``3m07s`` or ``12s`` (``--`` when unknown)."""
    if s is None or s != s or s == float("inf"):
        return "--"
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class SweepProgress:
    """Progress of a sweep session.

    Parameters
    ----------
    total : int
        Points of the sweep.
    done_before : int
        Points finished by earlier sessions (a resumed sweep).
    stream : file, optional
        Default ``sys.stderr``.
    enabled : bool
        False: print nothing.
    """

    def __init__(self, total: int, done_before: int = 0, *, stream: TextIO | None = None,
                 enabled: bool = True) -> None:
        self.total, self.before = total, done_before
        self.done = self.failed = self.running = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last_draw = 0.0
        self._last_state: tuple | None = None

    def note(self, text: str) -> None:
        """Print one line of its own (e.g. what the sweep is doing before the first point)."""
        if self.enabled:
            self.stream.write(text + "\n")
            self.stream.flush()

    def start(self) -> None:
        """Start the clock (when the points are submitted: the cluster start does not count)."""
        self.t0 = time.monotonic()

    def update(self, *, done: int, failed: int, running: int, force: bool = False) -> None:
        """Set the counts of this session (done includes failed) and redraw if due."""
        self.done, self.failed, self.running = done, failed, running
        if not self.enabled:
            return
        now = time.monotonic()
        state = (done, failed, running)
        if self.tty:
            if force or now - self._last_draw >= 0.2:
                self.stream.write("\r" + self.line() + "\033[K")
                self.stream.flush()
                self._last_draw = now
        elif force or (state != self._last_state and now - self._last_draw >= 2.0):
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last_draw = now
        self._last_state = state

    def eta(self) -> float | None:
        """Seconds to go at this session's rate (None before the first point)."""
        if self.done == 0:
            return None
        left = self.total - self.before - self.done
        return left * (time.monotonic() - self.t0) / self.done

    def line(self, width: int = 24) -> str:
        """``sweep [#####.....] 37/120 done, 2 running, 1 failed, 1m12s elapsed, ETA 3m12s``."""
        n = self.before + self.done
        fill = int(width * n / self.total) if self.total else width
        return (f"sweep [{'#' * fill}{'.' * (width - fill)}] {n}/{self.total} done, {self.running} running, "
                f"{self.failed} failed, {format_duration(time.monotonic() - self.t0)} elapsed, "
                f"ETA {format_duration(self.eta())}")

    def close(self) -> None:
        """Draw the final state and end the line."""
        if not self.enabled:
            return
        self.update(done=self.done, failed=self.failed, running=self.running, force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
