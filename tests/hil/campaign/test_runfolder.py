"""Run folders: lock, manifest and verification, append-only records, file modes, temporaries, names."""

import json
import os
import signal
import stat
import subprocess
import sys
import threading

import numpy as np
import pytest

from hil.campaign.runfolder import (
    RunFolder,
    RunFolderCorrupt,
    RunFolderLocked,
    atomic_write_bytes,
    atomic_write_json,
    scenario_hash,
    unique_run_dir,
)

SCENARIO = {"trials": 4, "structure": "full", "differentiator": "multirate", "seed": 0,
            "weights": {"W_e": 1.0, "W_ff": 0.0, "W_dff": 0.0}, "sensor": {"quantization": 1e-6}}

# A child that locks the folder given as argv[1], says so, then waits for stdin to close.
HOLDER = """
import sys
from hil.campaign.runfolder import RunFolder, RunFolderLocked
try:
    rf = RunFolder(sys.argv[1]).lock()
except RunFolderLocked as exc:
    print("locked:", exc, flush=True)
    sys.exit(3)
print("holding", flush=True)
sys.stdin.read()
"""


def _holder(path):
    return subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def _trial(j, theta, theta_next):
    """Trial arrays of SCENARIO's shapes (the beam's 2 s trial: 256 controller samples, 2048 ticks, 2 axes)."""
    return {"trial": np.int64(j), "theta": np.asarray(theta, float), "theta_next": np.asarray(theta_next, float),
            "aborted": np.bool_(False), "abort_reason": np.str_(""), "e": np.zeros((256, 2)),
            "e_fine": np.zeros((2048, 2))}


def _campaign(path, n=3):
    """A locked folder created for SCENARIO with n trials whose theta chain holds."""
    rf = RunFolder(path).lock()
    rf.create(SCENARIO)
    theta = np.zeros(3)
    for j in range(n):
        nxt = theta + (j + 1) * 0.1
        rf.write_trial(j, _trial(j, theta, nxt))
        rf.append_record({"trial": j, "rms": 1.0 / (j + 1)})
        theta = nxt
    return rf


# ----------------------------------------------------------------------------- lock


def test_two_processes_cannot_both_hold_the_lock(tmp_path):
    run = tmp_path / "run"
    a, b = _holder(run), _holder(run)
    try:
        outs = []
        for p in (a, b):
            outs.append(p.stdout.readline())
        assert sorted(o.split()[0] for o in outs) == ["holding", "locked:"], outs
        holder, loser = (a, b) if outs[0].startswith("holding") else (b, a)
        assert loser.wait(timeout=30) == 3
        msg = outs[1 if holder is a else 0]
        assert f"pid {holder.pid}" in msg and str(run) in msg
        with pytest.raises(RunFolderLocked, match=f"pid {holder.pid}") as info:
            RunFolder(run).lock()
        assert info.value.holder["pid"] == holder.pid and info.value.path == run
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.stdin.close()
                p.wait(timeout=30)
    RunFolder(run).lock().unlock()  # both gone: free again


def test_a_lock_left_by_a_sigkilled_process_is_recovered(tmp_path):
    run = tmp_path / "run"
    p = _holder(run)
    try:
        assert p.stdout.readline().strip() == "holding"
        assert RunFolder(run).lock_holder()["pid"] == p.pid
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert RunFolder(run).lock_holder()["pid"] == p.pid  # the dead holder's record is left behind ...
    with RunFolder(run).lock() as rf:  # ... but the kernel dropped its lock
        assert rf.locked and rf.lock_holder()["pid"] == os.getpid()
        with pytest.raises(RunFolderLocked, match=f"pid {os.getpid()}"):
            RunFolder(run).lock()  # a second opener in this process is refused too
    assert not rf.locked and RunFolder(run).lock_holder() is None


def test_create_needs_the_lock_and_an_empty_folder(tmp_path):
    rf = RunFolder(tmp_path / "run")
    with pytest.raises(RuntimeError, match="lock"):
        rf.create(SCENARIO)
    _campaign(tmp_path / "run", n=1).unlock()
    with RunFolder(tmp_path / "run") as rf, pytest.raises(FileExistsError, match="--resume"):
        rf.create(SCENARIO)


# ----------------------------------------------------------------------------- verify


def test_a_created_folder_verifies_and_records_its_scenario_hash(tmp_path):
    rf = _campaign(tmp_path / "run")
    m = rf.read_manifest()
    assert m["format_version"] == 1 and m["scenario_sha256"] == scenario_hash(SCENARIO)
    assert set(m) >= {"created", "tool_version"}
    assert rf.verify() == [0, 1, 2] == rf.verify(SCENARIO)
    # reformatting scenario.json (key order, indentation) is not an edit
    rf.scenario_path.write_text(json.dumps(dict(reversed(list(SCENARIO.items()))), indent=8))
    assert rf.verify() == [0, 1, 2]
    with pytest.raises(RunFolderCorrupt, match="different"):
        rf.verify({**SCENARIO, "seed": 1})


def test_an_edited_scenario_is_refused(tmp_path):
    rf = _campaign(tmp_path / "run")
    rf.scenario_path.write_text(json.dumps({**SCENARIO, "trials": 40}, indent=2))
    with pytest.raises(RunFolderCorrupt, match=r"scenario\.json .*edited.*Restore the original") as info:
        rf.verify()
    assert info.value.path == rf.scenario_path and "\n" not in str(info.value)


def test_swapped_trial_files_are_refused_naming_the_file(tmp_path):
    rf = _campaign(tmp_path / "run")
    a, b = rf.trial_path(1), rf.trial_path(2)
    tmp = a.with_name("x.npz")
    a.rename(tmp), b.rename(a), tmp.rename(b)
    with pytest.raises(RunFolderCorrupt, match=r"trial_001\.npz must hold trial 1 .* is 2: .*swapped") as info:
        rf.verify()
    assert info.value.path == a


def test_a_broken_theta_chain_is_refused_naming_the_file(tmp_path):
    rf = _campaign(tmp_path / "run")
    d = rf.read_trial(2)
    d["theta"] = d["theta"] + 1e-15
    rf.write_trial(2, d)
    with pytest.raises(RunFolderCorrupt, match=r"trial_002\.npz: theta must equal theta_next of trial_001\.npz"
                                               r".*delete trial_002\.npz"):
        rf.verify()


def test_a_gap_in_the_trial_files_is_refused(tmp_path):
    rf = _campaign(tmp_path / "run")
    rf.trial_path(1).unlink()
    with pytest.raises(RunFolderCorrupt, match=r"trial_002\.npz must follow trial_001\.npz, which is missing"):
        rf.verify()
    assert rf.completed_trials() == [0]


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage"])
def test_an_unreadable_trial_file_is_refused_with_the_recovery(tmp_path, damage):
    rf = _campaign(tmp_path / "run")
    p = rf.trial_path(1)
    raw = p.read_bytes()
    p.write_bytes({"truncated": raw[: len(raw) // 2], "empty": b"", "garbage": b"PK\x03\x04" + b"x" * 200}[damage])
    with pytest.raises(RunFolderCorrupt, match=r"trial_001\.npz must be a complete numpy \.npz file.*"
                                               r"delete trial_001\.npz and the trial files after it, then resume"):
        rf.verify()
    with pytest.raises(RunFolderCorrupt, match="trial_001.npz"):
        rf.read_trial(1)


def test_a_trial_file_missing_a_key_is_refused(tmp_path):
    rf = _campaign(tmp_path / "run")
    d = rf.read_trial(2)
    del d["theta_next"]
    rf.write_trial(2, d)
    with pytest.raises(RunFolderCorrupt, match=r"trial_002\.npz must hold .* lacks theta_next"):
        rf.verify()


@pytest.mark.parametrize("text, found", [("{\"status\": \"runn", "does not parse"), ("[1, 2]", "got a list"),
                                         ("{\"status\": \"completed\"}", "trials of type NoneType")])
def test_a_corrupt_summary_is_refused(tmp_path, text, found):
    rf = _campaign(tmp_path / "run")
    rf.write_summary({"status": "running", "trials": []})
    assert rf.verify() == [0, 1, 2]
    rf.summary_path.write_text(text)
    with pytest.raises(RunFolderCorrupt, match=rf"summary\.json must .*{found}.*delete it"):
        rf.verify()


def test_a_folder_without_manifest_still_verifies(tmp_path):
    """Folders made before format 1 (the original API only) resume; the hash check is skipped."""
    rf = RunFolder(tmp_path / "old")
    rf.write_scenario(SCENARIO)
    rf.write_trial(0, _trial(0, [0.0], [1.0]))
    rf.write_summary({"status": "interrupted", "trials": [{"trial": 0}]})
    assert rf.exists() and rf.read_manifest() is None and rf.verify() == [0]
    assert rf.read_summary()["status"] == "interrupted" and rf.read_scenario() == SCENARIO
    with pytest.raises(FileNotFoundError, match="scenario.json"):
        RunFolder(tmp_path / "none").verify()


# ----------------------------------------------------------------------------- records


def test_a_torn_last_record_is_ignored_then_cut_off_on_the_next_lock(tmp_path):
    rf = _campaign(tmp_path / "run")
    rf.unlock()
    good = rf.records_path.read_bytes()
    with open(rf.records_path, "ab") as fh:
        fh.write(b'{"trial": 3, "rm')  # the crash hit mid-append
    assert [r["trial"] for r in rf.read_records()] == [0, 1, 2]
    assert rf.verify() == [0, 1, 2]
    with RunFolder(rf.path) as again:
        assert again.records_path.read_bytes() == good
        again.append_record({"trial": 3})
    assert [r["trial"] for r in rf.read_records()] == [0, 1, 2, 3]


def test_an_append_after_a_torn_line_never_merges_with_it(tmp_path):
    rf = RunFolder(tmp_path / "run")
    rf.append_record({"trial": 0})
    with open(rf.records_path, "ab") as fh:
        fh.write(b"\0\0\0\0")  # a tail of zeros, as a crash can leave on some filesystems
    rf.append_record({"trial": 1})
    assert rf.records_path.read_bytes() == b'{"trial":0}\n{"trial":1}\n'
    rf.reset_records([{"trial": 5}])
    assert rf.read_records() == [{"trial": 5}]


def test_a_corrupt_complete_record_line_is_refused_naming_the_line(tmp_path):
    rf = _campaign(tmp_path / "run")
    lines = rf.records_path.read_bytes().split(b"\n")
    lines[1] = b'{"trial": 1, oops}'
    rf.records_path.write_bytes(b"\n".join(lines))
    with pytest.raises(RunFolderCorrupt, match=r"trials\.jsonl line 2 must be a JSON object.*delete trials\.jsonl"):
        rf.verify()


def test_appending_records_costs_one_line_each(tmp_path):
    rf = RunFolder(tmp_path / "run")
    sizes = []
    for j in range(50):
        rf.append_record({"trial": j, "theta": [0.1] * 10})
        sizes.append(rf.records_path.stat().st_size)
    steps = np.diff(sizes)
    assert steps.max() - steps.min() <= 2  # each append adds one line (digits of j), nothing is rewritten
    assert [r["trial"] for r in rf.read_records()] == list(range(50))


# ----------------------------------------------------------------------------- modes, temporaries, names


@pytest.fixture
def umask():
    old = os.umask(0o022)
    try:
        yield os.umask
    finally:
        os.umask(old)


def _mode(p):
    return stat.S_IMODE(p.stat().st_mode)


def test_files_are_0644_and_folders_0755_under_umask_022(tmp_path, umask):
    rf = _campaign(tmp_path / "run")
    rf.write_summary({"status": "completed", "trials": []})
    atomic_write_bytes(rf.figures_dir / "rms.png", b"png")
    files = [p for p in rf.path.rglob("*") if p.is_file()]
    assert {p.name for p in files} >= {"run.json", "run.lock", "scenario.json", "trials.jsonl", "summary.json",
                                       "trial_000.npz", "rms.png"}
    assert {p.name: _mode(p) for p in files} == {p.name: 0o644 for p in files}
    for d in (rf.path, rf.trials_dir, rf.figures_dir):
        assert _mode(d) == 0o755, d
    umask(0o077)  # the umask is honoured like open() does, not overridden
    atomic_write_json(rf.path / "private.json", {})
    assert _mode(rf.path / "private.json") == 0o600


def test_leftover_temporaries_are_removed_on_the_next_lock(tmp_path):
    rf = _campaign(tmp_path / "run")
    rf.unlock()
    left = [rf.path / ".summary.json.k2j3h4l5.tmp", rf.trials_dir / ".trial_003.npz.abcdef12.tmp",
            rf.figures_dir / ".rms.png.0a1b2c3d.tmp"]
    keep = [rf.path / "notes.tmp", rf.path / ".hidden", rf.trials_dir / "trial_000.npz"]
    rf.figures_dir.mkdir()
    for p in left + keep[:2]:
        p.write_bytes(b"half")
    with RunFolder(rf.path) as again:
        assert sorted(again.clean_temporaries()) == []  # already done by lock()
    assert not any(p.exists() for p in left)
    assert all(p.exists() for p in keep)
    with pytest.raises(RuntimeError, match="lock"):
        RunFolder(rf.path).clean_temporaries()  # never while another process may be writing


def test_unique_run_dirs_under_a_burst(tmp_path, umask):
    made = [unique_run_dir(tmp_path, "full_multirate") for _ in range(200)]
    threads_made: list = []
    lock = threading.Lock()

    def burst():
        mine = [unique_run_dir(tmp_path) for _ in range(50)]
        with lock:
            threads_made.extend(mine)

    ts = [threading.Thread(target=burst) for _ in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    every = made + threads_made
    assert len(set(every)) == len(every) == 400
    assert all(p.is_dir() and not any(p.iterdir()) and _mode(p) == 0o755 for p in every)
    assert made[0].name.endswith("_full_multirate") and made[0].name[:8].isdigit()
    assert [p.name[:23] for p in made] == sorted(p.name[:23] for p in made)  # time-ordered
    with pytest.raises(ValueError, match="label"):
        unique_run_dir(tmp_path, "a/b")
