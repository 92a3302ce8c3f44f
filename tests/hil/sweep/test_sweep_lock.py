"""sweep.lock: exclusive while a sweep runs, gone when it ends; the cluster start is announced."""

from __future__ import annotations

import io

import pytest

from hil.sweep.folder import SweepFolder, SweepFolderError
from hil.sweep.progress import SweepProgress


def test_the_lock_file_is_removed_when_the_sweep_lets_go(tmp_path):
    a, b = SweepFolder(tmp_path / "s"), SweepFolder(tmp_path / "s")
    a.lock()
    assert (tmp_path / "s" / "sweep.lock").is_file()
    with pytest.raises(SweepFolderError, match="one sweep at a time"):
        b.lock()
    a.unlock()
    assert not (tmp_path / "s" / "sweep.lock").exists()
    a.unlock()  # idempotent
    b.lock()  # the next sweep takes it again
    assert (tmp_path / "s" / "sweep.lock").is_file()
    b.unlock()


def test_a_sweep_holding_a_removed_lock_file_does_not_share_the_folder(tmp_path, monkeypatch):
    """A sweep that opened sweep.lock just before the holder removed it must not lock the stale file."""
    import os

    import hil.sweep.folder as folder_mod

    a, b = SweepFolder(tmp_path / "s"), SweepFolder(tmp_path / "s")
    a.lock()
    real_flock = folder_mod.fcntl.flock
    calls = {"n": 0}

    def flock(fd, op):
        calls["n"] += 1
        if calls["n"] == 1:  # b opened the file; a finishes now, before b's flock
            a.unlock()
        return real_flock(fd, op)

    monkeypatch.setattr(folder_mod.fcntl, "flock", flock)
    b.lock()
    st = os.stat(tmp_path / "s" / "sweep.lock")
    assert st.st_ino == os.fstat(b._lock_fd).st_ino and calls["n"] == 2
    b.unlock()


def test_notes_are_lines_of_their_own_and_silent_when_disabled():
    buf = io.StringIO()
    SweepProgress(4, stream=buf).note("sweep: starting a local Dask cluster")
    SweepProgress(4, stream=buf, enabled=False).note("hidden")
    assert buf.getvalue() == "sweep: starting a local Dask cluster\n"
