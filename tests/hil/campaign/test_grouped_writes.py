"""A trial is written as one group and synced once; kill -9 during the group loses at most that trial."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import hil.campaign.runfolder as runfolder
from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.campaign.scenario import resolve_scenario

TRIALS, PAUSE_AT = 6, 3

# A campaign of TRIALS trials that stops for good (sleeps) at a chosen point of trial PAUSE_AT's group.
CHILD = f"""
import os, sys, time
from pathlib import Path
import hil.campaign.runfolder as rfm
from hil.campaign.learn import run_campaign
from hil.campaign.scenario import resolve_scenario

stage, out, marker = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
name = "trial_{PAUSE_AT:03d}.npz"

def pause():
    marker.write_text(stage)
    time.sleep(600)

if stage == "before_rename":
    replace = os.replace
    def patched(a, b, *args, **kw):
        if Path(b).name == name:
            pause()
        return replace(a, b, *args, **kw)
    os.replace = patched
elif stage == "before_record":
    append = rfm.RunFolder._append_line
    def patched(self, line):
        if line.startswith(b'{{"trial":{PAUSE_AT},'):
            pause()
        return append(self, line)
    rfm.RunFolder._append_line = patched
else:  # during_sync: the background fsync of the group never ends
    sync = rfm.RunFolder._sync_group
    def patched(self, fds):
        if any(os.readlink(f"/proc/self/fd/{{fd}}").endswith(name) for fd in fds):
            pause()
        return sync(self, fds)
    rfm.RunFolder._sync_group = patched
run_campaign(resolve_scenario(None, {{"trials": {TRIALS}}}), out, figures=False)
"""


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("straight") / "run"
    run_campaign(resolve_scenario(None, {"trials": TRIALS}), out, figures=False)
    return RunFolder(out)


def test_one_fsync_per_written_file_and_folder_per_trial(tmp_path, monkeypatch):
    synced: Counter[str] = Counter()
    real = os.fsync

    def counting(fd):
        synced[os.readlink(f"/proc/self/fd/{fd}")] += 1
        return real(fd)

    monkeypatch.setattr(runfolder.os, "fsync", counting)
    n = 4
    out = (tmp_path / "run").resolve()
    run_campaign(resolve_scenario(None, {"trials": n}), out, figures=False)
    for j in range(n):
        assert synced[str(out / "trials" / f"trial_{j:03d}.npz")] == 1
    assert synced[str(out / "trials")] == n
    assert synced[str(out / "trials.jsonl")] == n
    per_campaign = {k: v for k, v in synced.items() if "trial" not in Path(k).name}
    assert sum(per_campaign.values()) <= 12, per_campaign  # scenario, manifest, summaries and their folder


@pytest.mark.parametrize("stage", ["before_rename", "before_record", "during_sync"])
def test_kill_during_the_grouped_write_loses_at_most_that_trial(tmp_path, straight, stage):
    out, marker = tmp_path / "killed", tmp_path / "paused"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, stage, str(out), str(marker)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    done = RunFolder(out).completed_trials()
    # before the rename the trial is lost; after it the trial file is complete (in the kernel)
    assert done == list(range(PAUSE_AT if stage == "before_rename" else PAUSE_AT + 1))
    with RunFolder(out).lock() as rf:  # the temporaries of the killed write go, a torn line is cut
        assert rf.verify() == done
        assert not list(rf.trials_dir.glob(".*.tmp"))
    summary = run_campaign(None, out, resume=True, figures=False)
    assert summary["status"] == "completed" and len(summary["trials"]) == TRIALS
    assert [r["trial"] for r in RunFolder(out).read_records()] == list(range(TRIALS))
    for j in range(TRIALS):
        a, b = RunFolder(out).read_trial(j), straight.read_trial(j)
        for key in ("theta", "theta_next", "e_fine", "y_fine", "u"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"trial {j} {key}")


def test_an_interrupt_while_the_sync_thread_starts_leaves_nothing_to_wait_for(tmp_path, monkeypatch):
    """Ctrl-C inside ``Thread.start`` (a race seen under load): the group is synced in place and the
    campaign's last ``sync_pending`` does not try to join a thread that never started."""
    import threading

    rf = RunFolder(tmp_path / "run")
    with rf.lock():
        rf.create(resolve_scenario(overrides={"trials": 2}))

        def interrupted(self):
            raise KeyboardInterrupt

        monkeypatch.setattr(threading.Thread, "start", interrupted)
        with pytest.raises(KeyboardInterrupt):
            rf.write_trial_group(0, {"e": np.zeros((256, 2))}, {"trial": 0})  # the scenario's 256 samples, 2 axes
        monkeypatch.undo()
        rf.sync_pending()  # nothing pending, no RuntimeError
        assert np.array_equal(rf.read_trial(0)["e"], np.zeros((256, 2)))
