"""Ctrl-C while a sweep's cluster starts (issue 33): the cluster, once up, is closed and the
interrupt raised; nothing is left for Dask's atexit hook (which failed with
``AssertionError: Status.init`` on the half-started cluster)."""

from __future__ import annotations

import os
import signal
from types import SimpleNamespace

import pytest


def test_an_interrupt_while_the_cluster_starts_closes_it_then_stops(monkeypatch):
    import distributed

    from hil.sweep import engine

    closed, notes = [], []

    class FakeCluster:
        def __init__(self, **kw):
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the workers start

        def close(self):
            closed.append("cluster")

    class FakeClient:
        def __init__(self, cluster):
            pass

        def close(self):
            closed.append("client")

    monkeypatch.setattr(distributed, "LocalCluster", FakeCluster)
    monkeypatch.setattr(distributed, "Client", FakeClient)
    before = signal.getsignal(signal.SIGINT)
    s = SimpleNamespace(progress=SimpleNamespace(note=notes.append))
    with pytest.raises(KeyboardInterrupt, match="SIGINT"):
        engine._cluster(s, 2, None, 1.0)
    assert closed == ["client", "cluster"]
    assert any("interrupted" in n for n in notes)
    assert signal.getsignal(signal.SIGINT) is before  # the handlers are put back


def test_a_cluster_that_starts_without_interrupt_is_returned(monkeypatch):
    import distributed

    from hil.sweep import engine

    monkeypatch.setattr(distributed, "LocalCluster", lambda **kw: "cluster")
    monkeypatch.setattr(distributed, "Client", lambda c: ("client", c))
    s = SimpleNamespace(progress=SimpleNamespace(note=lambda m: None))
    assert engine._cluster(s, 1, None, 1.0) == ("cluster", ("client", "cluster"))


def test_a_new_sweep_interrupted_before_its_first_point_keeps_nothing(monkeypatch, tmp_path):
    from hil.sweep import engine
    from hil.sweep.spec import parse_spec

    def interrupted(*a, **k):
        raise KeyboardInterrupt("SIGINT")

    monkeypatch.setattr(engine, "_cluster", interrupted)
    spec = parse_spec({"sweep": {"name": "x"}, "base": {"trials": 1}, "grid": {"seed": [0, 1]}})
    out = engine.run_sweep(spec, tmp_path / "sw", progress=False, figure=False)
    assert out["status"] == "interrupted" and out["forgotten"] == str(tmp_path / "sw")
    assert not (tmp_path / "sw").exists()
    d = tmp_path / "given"  # a folder the user made: it stays, empty
    d.mkdir()
    engine.run_sweep(spec, d, progress=False, figure=False)
    assert d.is_dir() and list(d.iterdir()) == []


def test_an_interrupted_resume_keeps_its_sweep(monkeypatch, tmp_path):
    from hil.sweep import engine
    from hil.sweep.folder import SweepFolder
    from hil.sweep.spec import parse_spec

    spec = parse_spec({"sweep": {"name": "x"}, "base": {"trials": 1}, "grid": {"seed": [0, 1]}})
    monkeypatch.setattr(engine, "_cluster", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt("SIGINT")))
    f = SweepFolder(tmp_path / "sw")
    f.lock()
    f.create(spec, ["point"], None)
    engine.ResultsTable(f.results_path).create(["point"])
    f.unlock()
    out = engine.run_sweep(spec, tmp_path / "sw", resume=True, progress=False, figure=False)
    assert out["status"] == "interrupted" and "forgotten" not in out
    assert (tmp_path / "sw" / "sweep.json").is_file() and (tmp_path / "sw" / "status.json").is_file()
