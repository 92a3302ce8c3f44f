"""The figure-process checks of ``test_figworker.py``, each run in a fresh interpreter.

The figure process is forked only from a process with no other thread
(:func:`hil.campaign.figworker.can_prefork`); a test session that imported Dask has one, so the
checks run here, in a process of their own: ``python figworker_checks.py NAME TMP_DIR``.
"""

from __future__ import annotations

import hashlib
import os
import signal
import sys
from pathlib import Path

import hil.campaign.figures as figures
from hil.campaign.figworker import FigureWorker, can_prefork
from hil.campaign.learn import run_campaign

figures._can_fork = lambda: False  # the figures drawn one after the other, whatever the load (inherited)
NAMES = ["errors.png", "rms.png", "parameters.png"]


def _digests(run: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (run / "figures").glob("*.png")}


def _finished(tmp: Path, trials: int = 2) -> Path:
    run = tmp / "run"
    run_campaign({"trials": trials}, run, figures=False)
    return run


def same_bytes(tmp: Path) -> None:
    run = _finished(tmp)
    real = figures.campaign_figures
    serial = [p.name for p in real(run, parallel=False)]
    here = _digests(run)
    w = FigureWorker.start()
    assert w is not None
    pid = w._process.pid

    def not_here(*a, **k):
        raise AssertionError("drawn in the campaign's process: the figure process failed")

    figures.campaign_figures = not_here  # after the fork: the child keeps the real one
    paths = w.figures(run)
    assert [p.name for p in paths] == serial == NAMES
    assert _digests(run) == here
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        pass  # reaped: nothing left running
    else:
        raise AssertionError(f"the figure process {pid} is still there")


def died(tmp: Path) -> None:
    run = _finished(tmp)
    w = FigureWorker.start()
    os.kill(w._process.pid, signal.SIGKILL)
    w._process.join()
    assert [p.name for p in w.figures(run)] == NAMES
    assert all((run / "figures" / n).stat().st_size > 0 for n in NAMES)


def failure_raises_here(tmp: Path) -> None:
    from hil.campaign.runfolder import RunFolderCorrupt

    run = _finished(tmp, 1)
    (run / "summary.json").write_text("{not json")
    w = FigureWorker.start()
    try:
        w.figures(run)
    except RunFolderCorrupt:
        pass
    else:
        raise AssertionError("a corrupt summary must raise RunFolderCorrupt")
    assert w._process is None


def refused_campaign(tmp: Path) -> None:
    import hil.campaign.figworker as fw

    started = []
    orig = fw.FigureWorker.start.__func__

    def spy(cls):
        w = orig(cls)
        started.append(w)
        return w

    fw.FigureWorker.start = classmethod(spy)
    try:
        run_campaign({"trials": 0}, tmp / "run", figures=True)
    except Exception:  # noqa: BLE001 - refused, as it must be
        pass
    else:
        raise AssertionError("trials=0 must be refused")
    assert started and started[0] is not None and started[0]._process is None and started[0]._conn is None


def campaign_draws_there_prepared(tmp: Path) -> None:
    import hil.campaign.figworker as fw

    asked, prepared = [], []
    orig, orig_prepare = fw.FigureWorker.figures, fw.FigureWorker.prepare

    def spy(self, run_dir):
        asked.append(self._process.pid)
        return orig(self, run_dir)

    def spy_prepare(self, n_axes, rows):
        prepared.append((n_axes, rows))
        return orig_prepare(self, n_axes, rows)

    real = figures.campaign_figures
    drawers = tmp / "drawn_by"

    def recording(*a, **k):  # inherited by the figure process: each drawer's pid, in a file
        with open(drawers, "a") as f:
            f.write(f"{os.getpid()}\n")
        return real(*a, **k)

    fw.FigureWorker.figures, fw.FigureWorker.prepare = spy, spy_prepare
    figures.campaign_figures = recording
    s = run_campaign({"trials": 2}, tmp / "run", figures=True)
    assert asked and [os.path.basename(p) for p in s["figures"]] == NAMES
    assert drawers.read_text().split() == [str(asked[0])]  # drawn in the figure process only
    assert prepared == [(2, 2)]  # the beam: y and R_z; eight learned parameters in rows of four
    drawn = _digests(tmp / "run")
    real(tmp / "run", parallel=False)  # again here, nothing prepared
    assert _digests(tmp / "run") == drawn


CHECKS = {f.__name__: f for f in (same_bytes, died, failure_raises_here, refused_campaign,
                                  campaign_draws_there_prepared)}

if __name__ == "__main__":
    assert can_prefork(), "the checks need fork, 2 CPUs and a process with one thread"
    CHECKS[sys.argv[1]](Path(sys.argv[2]))
