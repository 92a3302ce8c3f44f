"""A figure process started beside a campaign: matplotlib loaded and warmed while the trials run.

A campaign with figures spends a large share of its figure time before it draws anything:
importing matplotlib and its Agg backend, loading the fonts and building the first glyphs,
markers and tick locators. None of that depends on the trials, so :class:`FigureWorker`
forks a child at the start of the campaign that does it on another CPU while the
physics runs; at the end the campaign hands it the run folder and waits for
:func:`hil.campaign.figures.campaign_figures` to finish there (the figures are written before
the campaign returns, as before). The PNGs are the same bytes as those drawn in the campaign's
own process (the child runs the same code on the same files).

The child reads the run folder only after the campaign has written its summary, ignores
SIGINT (the campaign's own stop handling decides), and exits when its pipe closes (the
campaign ended or was killed). If the child cannot be started or fails, the figures are
drawn in the campaign's process, so a failure (a corrupt run folder) raises there, the
same exception as without the worker.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

__all__ = ["FigureWorker", "can_prefork"]


def can_prefork() -> bool:
    """A figure process may be forked here: ``fork`` exists, there is more than one usable CPU, and
    this process runs no other Python thread (a child of a threaded process may inherit a held lock)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return hasattr(os, "fork") and cpus > 1 and threading.active_count() == 1


def _warm() -> None:
    """Load what every campaign figure uses: pyplot on Agg (with the font list) and the figures module.
    (Drawing a throwaway figure as well was measured to save the real figures nothing once their axes
    are prepared, :func:`hil.campaign.figures.prepare_figures`.)"""
    from hil.campaign.figures import _plt

    _plt()
    import matplotlib.ticker  # noqa: F401 - the locators the figures set


def _serve(conn: Any, parent_end: Any) -> None:
    """The child: warm up, wait for a run folder (or the pipe closing), draw its figures, answer."""
    import signal

    parent_end.close()  # the campaign's end: only the campaign may hold it, or its end would never close
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _warm()
    except Exception:  # noqa: BLE001 - the real drawing below reports any real failure
        pass
    while True:
        try:
            run_dir = conn.recv()
        except (EOFError, OSError):
            return
        if run_dir is None:
            return
        if isinstance(run_dir, str):
            break
        try:  # ("prepare", n_axes, parameter_rows): the figures built before their data
            from hil.campaign.figures import prepare_figures

            prepare_figures(int(run_dir[1]), int(run_dir[2]))
        except Exception:  # noqa: BLE001 - an unprepared figure is built when drawn
            pass
    try:  # in forks of this warm process where a CPU is idle (hil.campaign.figures._can_fork)
        from hil.campaign.figures import campaign_figures

        conn.send(("ok", [str(p) for p in campaign_figures(run_dir)]))
    except BaseException as exc:  # noqa: BLE001 - the campaign draws again in its own process and raises
        conn.send(("error", f"{type(exc).__name__}: {exc}"))


class FigureWorker:
    """A forked figure process for one campaign (module docstring).

    Use ``w = FigureWorker.start()`` when the campaign starts (``None`` where :func:`can_prefork`
    says no), ``w.figures(run_dir)`` at its end, and ``w.close()`` in a ``finally``.
    """

    def __init__(self, process: Any, conn: Any) -> None:
        self._process, self._conn = process, conn
        self._answered = False

    @classmethod
    def start(cls) -> FigureWorker | None:
        """Fork the figure process, or ``None`` where it cannot be (:func:`can_prefork`) or the fork failed."""
        if not can_prefork():
            return None
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        parent, child = ctx.Pipe()
        try:
            proc = ctx.Process(target=_serve, args=(child, parent), name="hil-figures")  # not daemonic: it forks
            proc.start()
        except OSError:
            parent.close()
            child.close()
            return None
        child.close()
        return cls(proc, parent)

    def prepare(self, n_axes: int, parameter_rows: int) -> None:
        """Have the figure process build the figures' axes before the data exist
        (:func:`hil.campaign.figures.prepare_figures`); nothing if it is gone."""
        if self._conn is None:
            return
        try:
            self._conn.send(("prepare", int(n_axes), int(parameter_rows)))
        except OSError:
            pass

    def sink(self) -> PrepareSink:
        """A campaign sink that calls :meth:`prepare` once, at the first trial (its parameters known)."""
        return PrepareSink(self)

    def figures(self, run_dir: str | Path) -> list[Path]:
        """The run's figures drawn in the figure process (:func:`hil.campaign.figures.campaign_figures`);
        drawn in this process instead if the figure process failed or is gone."""
        answer: tuple[str, Any] | None = None
        try:
            self._conn.send(str(run_dir))
            answer = self._conn.recv()
            self._answered = True
        except (EOFError, OSError):
            answer = None
        finally:
            self.close()
        if answer is not None and answer[0] == "ok":
            return [Path(p) for p in answer[1]]
        from hil.campaign.figures import campaign_figures

        return campaign_figures(run_dir)

    def close(self) -> None:
        """End the figure process and reap it; safe to call twice. A process that has not answered (the
        campaign failed, or was interrupted while it waited for the figures) is killed at once (a figure
        it was writing is written atomically: there or not); one that answered exits when its pipe closes."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._process is not None:
            if not self._answered:
                self._process.kill()
            self._process.join(timeout=10)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
            self._process = None


class PrepareSink:
    """A campaign sink (:class:`hil.sinks.base.CampaignSink`) that asks the figure process, at the first trial
    it sees, for the figures of the machine's axes and of a parameter grid as large as the parameters
    non-zero in that trial's ``theta`` or ``theta_next`` (a guess: a grid of another size is built when drawn)."""

    def __init__(self, worker: FigureWorker) -> None:
        self._worker: FigureWorker | None = worker
        self._axes = 0

    def start(self, info: Any) -> None:
        self._axes = len(info.axes)

    def trial(self, record: Any) -> None:
        if self._worker is None or not self._axes:
            return
        import numpy as np

        a = record.arrays
        theta = np.asarray(a.get("theta", ()), dtype=float).ravel()
        nxt = np.asarray(a.get("theta_next", ()), dtype=float).ravel()
        k = int(np.count_nonzero((theta != 0) | (nxt != 0))) if theta.shape == nxt.shape else int(np.count_nonzero(theta))
        from hil.campaign.figures import _THETA_COLS

        self._worker.prepare(self._axes, max(1, -(-k // _THETA_COLS)))
        self._worker = None

    def close(self, status: str, reason: str | None) -> str | None:
        return None
