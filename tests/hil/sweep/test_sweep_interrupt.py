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
