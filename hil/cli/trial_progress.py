"""Progress of a campaign on stderr: a bar on a terminal, one line per trial otherwise.

Without a terminal (a log file, CI, a pipe) a progress bar prints only its label; each trial
gets a line of its own there instead, flushed at once, so a log shows how far a campaign got.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

import click

__all__ = ["TrialProgress", "trial_line"]


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.3e}"


def trial_line(j: int, n: int, t: dict) -> str:
    """``trial j/n-1: RMS e[k] y ... m, rz ... rad | e(t) ...`` (trials numbered from 0)."""
    ab = "  ABORTED: " + str(t.get("abort_reason") or "") if t.get("aborted") else ""
    if tuple(t["rms_ek"]) != ("y", "rz"):  # another machine's axes (units in its description)
        ek = ", ".join(f"{a} {_fmt(v)}" for a, v in t["rms_ek"].items())
        et = ", ".join(f"{a} {_fmt(v)}" for a, v in t["rms_et"].items())
        return f"trial {j}/{n - 1}: RMS e[k] {ek} | e(t) {et}{ab}"
    return (f"trial {j}/{n - 1}: RMS e[k] y {_fmt(t['rms_ek']['y'])} m, rz {_fmt(t['rms_ek']['rz'])} rad | "
            f"e(t) y {_fmt(t['rms_et']['y'])} m, rz {_fmt(t['rms_et']['rz'])} rad{ab}")


class TrialProgress:
    """Callable ``progress(j, n, trial_summary)`` for :func:`hil.campaign.learn.run_campaign`.

    Parameters
    ----------
    file : text stream
        Where to write (stderr by default).
    tty : bool or None
        Draw a bar (True) or one line per trial (False); None asks ``file.isatty()``.
    """

    def __init__(self, file: TextIO | None = None, *, tty: bool | None = None) -> None:
        self.file = file if file is not None else sys.stderr
        self.tty = bool(getattr(self.file, "isatty", lambda: False)()) if tty is None else tty
        self._bar: Any = None

    def __call__(self, j: int, n: int, t: dict) -> None:
        line = trial_line(j, n, t)
        if not self.tty:
            print(line, file=self.file, flush=True)
            return
        if self._bar is None:
            self._bar = click.progressbar(length=n, label="ILC trials", file=self.file, show_pos=True,
                                          item_show_func=lambda s: s)
            self._bar.__enter__()
            self._bar.update(j)
        self._bar.update(1, line)

    def close(self) -> None:
        """End the bar (if one was drawn)."""
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
            self._bar = None
