"""Progress of a campaign on stderr: one line that fits the terminal, with the time left.

On a terminal the line is redrawn in place after every trial; without one (a log file, CI, a
pipe) each trial gets a line of its own, flushed at once, so a log shows how far a campaign got.
Either way a line is at most :data:`WIDTH` columns: ``trial 5/19: e[k] y 1.23 µm, rz 45.6 nrad
| 1:05 left`` (RMS e[k] per axis in the machine's units with a prefix that fits, axes that do not
fit elided). The time left is the mean wall time of the trials computed so far times the trials
to go, measured with an injectable clock.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable, Mapping, Sequence, TextIO

__all__ = ["TrialProgress", "trial_line", "WIDTH"]

#: Columns a progress line takes at most.
WIDTH = 80


def _value(v: float | None, unit: str) -> str:
    from hil.campaign.records import scaled_unit

    if v is None:
        return "-"
    if v == 0:
        return f"0 {unit}".rstrip()
    scale, shown = scaled_unit(unit, abs(v))
    return f"{v * scale:.3g} {shown}".rstrip()


def _left(seconds: float | None) -> str:
    if seconds is None:
        return ""
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d} left"
    return f"{s // 60}:{s % 60:02d} left"


def trial_line(j: int, n: int, t: Mapping[str, Any], units: Mapping[str, str] | None = None,
               left_s: float | None = None, width: int = WIDTH) -> str:
    """``trial j/n-1: e[k] y 1.23 µm, rz 45.6 nrad | 1:05 left`` in at most ``width`` columns.

    Parameters
    ----------
    j, n : int
        The trial (0-based) and the campaign's trials.
    t : mapping
        The trial's record line (``rms_ek`` per axis, ``aborted``, ``abort_reason``).
    units : mapping, optional
        Axis -> unit, in the machine's axis order (default: the order of ``t["rms_ek"]``, no units).
    left_s : float, optional
        Seconds left (not shown if None).
    width : int
        Columns available.
    """
    axes: Sequence[str] = list(units) if units else list(t["rms_ek"])
    head = f"trial {j}/{n - 1}:"
    tail = f" | {_left(left_s)}" if left_s is not None else ""
    if t.get("aborted"):
        tail += "  ABORTED: " + str(t.get("abort_reason") or "")
    parts = [f"{a} {_value(t['rms_ek'].get(a), (units or {}).get(a, ''))}" for a in axes]
    body = " e[k] " + ", ".join(parts)
    k = len(parts)
    while k > 0 and len(head) + len(body) + len(tail) > width:
        k -= 1
        body = " e[k] " + ", ".join(parts[:k]) + ", …"
    line = head + body + tail
    return line if len(line) <= width else line[:width - 1] + "…"


class TrialProgress:
    """Callable ``progress(j, n, trial_summary)`` for :func:`hil.campaign.learn.run_campaign`.

    Parameters
    ----------
    file : text stream
        Where to write (stderr by default).
    tty : bool or None
        Redraw one line in place (True) or one line per trial (False); None asks ``file.isatty()``.
    clock : callable
        Seconds, monotonic (default :func:`time.monotonic`); the time left is measured with it.
    width : int
        Columns a line takes at most.
    """

    def __init__(self, file: TextIO | None = None, *, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic, width: int = WIDTH) -> None:
        self.file = file if file is not None else sys.stderr
        self.tty = bool(getattr(self.file, "isatty", lambda: False)()) if tty is None else tty
        self.clock, self.width = clock, width
        self.units: dict[str, str] | None = None
        self._t0: float | None = None
        self._first: int | None = None
        self._drawn = False

    def start(self, info: Any) -> None:
        """The campaign's axes and units (:class:`hil.sinks.base.CampaignInfo`); starts the clock."""
        self.units = dict(zip(info.axes, info.axis_units))
        self._t0, self._first = self.clock(), int(info.first_trial)

    def __call__(self, j: int, n: int, t: dict) -> None:
        now = self.clock()
        if self._t0 is None:
            self._t0, self._first = now, j
        done = j - (self._first or 0) + 1
        left = (now - self._t0) / done * (n - 1 - j) if done > 0 else None
        line = trial_line(j, n, t, self.units, left, self.width - 1 if self.tty else self.width)  # no wrap in place
        if not self.tty:
            print(line, file=self.file, flush=True)
            return
        self.file.write("\r" + line.ljust(self.width - 1))
        self.file.flush()
        self._drawn = True

    def close(self) -> None:
        """End the line (if one was drawn in place)."""
        if self._drawn:
            self.file.write("\n")
            self.file.flush()
            self._drawn = False
