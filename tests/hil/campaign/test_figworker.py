"""The figure process beside a campaign (issue 34): the same PNGs, a fallback when it fails, no process left.

A figure process is forked only from a process with no other thread; this test session may run one
(Dask's), so each check runs in a fresh interpreter (``figworker_checks.py``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hil.campaign.figures import campaign_figures
from hil.campaign.learn import run_campaign

CHECKS = Path(__file__).with_name("figworker_checks.py")
ROOT = Path(__file__).resolve().parents[3]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "OMP_NUM_THREADS": "1"}
CPUS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@pytest.mark.skipif(not hasattr(os, "fork") or CPUS < 2, reason="the figure process needs fork and 2 CPUs")
@pytest.mark.parametrize("name", ["same_bytes", "died", "failure_raises_here", "refused_campaign",
                                  "campaign_draws_there_prepared"])
def test_the_figure_process(name, tmp_path):
    r = subprocess.run([sys.executable, str(CHECKS), name, str(tmp_path)], cwd=ROOT, env=ENV, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr


def test_prepared_figures_draw_the_same_bytes(tmp_path):
    import hashlib

    from hil.campaign import figures

    run = tmp_path / "run"
    run_campaign({"trials": 2}, run, figures=False)

    def digests():
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (run / "figures").glob("*.png")}

    campaign_figures(run, parallel=False)
    plain = digests()
    figures.prepare_figures(2, 2)
    try:
        assert sum(len(v) for v in figures._PREPARED.values()) == 3
        campaign_figures(run, parallel=False)
        assert not any(figures._PREPARED.values())  # every prepared figure was used
    finally:
        figures._PREPARED.clear()
    assert digests() == plain
