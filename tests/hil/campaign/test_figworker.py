"""The figure process beside a campaign (issue 34): the same PNGs, a fallback when it fails, no process left."""

from __future__ import annotations

import hashlib
import os
import signal

import pytest

from hil.campaign.figures import campaign_figures
from hil.campaign.figworker import FigureWorker, can_prefork
from hil.campaign.learn import run_campaign

pytestmark = pytest.mark.skipif(not can_prefork(), reason="the figure process needs fork, 2 CPUs and one thread")


def _digests(run):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (run / "figures").glob("*.png")}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("fw") / "run"
    run_campaign({"trials": 2}, run, figures=False)
    return run


def test_the_figure_process_draws_the_same_bytes_as_this_process(finished_run, monkeypatch):
    import hil.campaign.figures as figures

    serial = [p.name for p in campaign_figures(finished_run, parallel=False)]
    here = _digests(finished_run)
    w = FigureWorker.start()
    assert w is not None
    pid = w._process.pid

    def not_here(*a, **k):
        raise AssertionError("drawn in the campaign's process: the figure process failed")

    monkeypatch.setattr(figures, "campaign_figures", not_here)  # after the fork: the child keeps the real one
    paths = w.figures(finished_run)
    assert [p.name for p in paths] == serial == ["errors.png", "rms.png", "parameters.png"]
    assert _digests(finished_run) == here
    with pytest.raises(ProcessLookupError):  # reaped: nothing left running
        os.kill(pid, 0)


def test_a_figure_process_that_died_leaves_the_figures_to_this_process(finished_run):
    for p in (finished_run / "figures").glob("*.png"):
        p.unlink()
    w = FigureWorker.start()
    os.kill(w._process.pid, signal.SIGKILL)
    w._process.join()
    assert [p.name for p in w.figures(finished_run)] == ["errors.png", "rms.png", "parameters.png"]
    assert all((finished_run / "figures" / n).stat().st_size > 0 for n in ("errors.png", "rms.png", "parameters.png"))


def test_a_failure_in_the_figure_process_raises_here_as_without_it(tmp_path):
    from hil.campaign.runfolder import RunFolderCorrupt

    run_campaign({"trials": 1}, tmp_path / "run", figures=False)
    (tmp_path / "run" / "summary.json").write_text("{not json")
    w = FigureWorker.start()
    with pytest.raises(RunFolderCorrupt):
        w.figures(tmp_path / "run")
    assert w._process is None


def test_a_campaign_that_is_refused_ends_its_figure_process(tmp_path, monkeypatch):
    import hil.campaign.figworker as fw

    started = []
    orig = fw.FigureWorker.start.__func__

    def spy(cls):
        w = orig(cls)
        started.append(w)
        return w

    monkeypatch.setattr(fw.FigureWorker, "start", classmethod(spy))
    with pytest.raises(Exception):
        run_campaign({"trials": 0}, tmp_path / "run", figures=True)
    assert started and started[0]._process is None and started[0]._conn is None


def test_a_campaign_with_figures_draws_them_in_the_figure_process_with_its_figures_prepared(tmp_path, monkeypatch):
    import hil.campaign.figworker as fw

    asked, prepared = [], []
    orig, orig_prepare = fw.FigureWorker.figures, fw.FigureWorker.prepare

    def spy(self, run_dir):
        asked.append(self._process.pid)
        return orig(self, run_dir)

    def spy_prepare(self, n_axes, rows):
        prepared.append((n_axes, rows))
        return orig_prepare(self, n_axes, rows)

    import hil.campaign.figures as figures

    real = figures.campaign_figures
    drawers = tmp_path / "drawn_by"

    def recording(*a, **k):  # inherited by the figure process: each drawer's pid, in a file
        with open(drawers, "a") as f:
            f.write(f"{os.getpid()}\n")
        return real(*a, **k)

    monkeypatch.setattr(fw.FigureWorker, "figures", spy)
    monkeypatch.setattr(fw.FigureWorker, "prepare", spy_prepare)
    monkeypatch.setattr(figures, "campaign_figures", recording)
    s = run_campaign({"trials": 2}, tmp_path / "run", figures=True)
    assert asked and [os.path.basename(p) for p in s["figures"]] == ["errors.png", "rms.png", "parameters.png"]
    assert drawers.read_text().split() == [str(asked[0])]  # drawn in the figure process only
    assert prepared == [(2, 2)]  # the beam: y and R_z; eight learned parameters in rows of four
    drawn = _digests(tmp_path / "run")
    real(tmp_path / "run", parallel=False)  # again here, nothing prepared
    assert _digests(tmp_path / "run") == drawn


def test_prepared_figures_draw_the_same_bytes(finished_run):
    from hil.campaign import figures

    campaign_figures(finished_run, parallel=False)
    plain = _digests(finished_run)
    figures.prepare_figures(2, 2)
    try:
        assert sum(len(v) for v in figures._PREPARED.values()) == 3
        campaign_figures(finished_run, parallel=False)
        assert not any(figures._PREPARED.values())  # every prepared figure was used
    finally:
        figures._PREPARED.clear()
    assert _digests(finished_run) == plain
