"""A run folder or sweep folder from elsewhere is untrusted input: no link inside it leads a write outside it.

Issue 30 item 2: ``run.lock`` as a link had its target truncated to 0 bytes, ``trials/`` as a
link had the resume delete the other folder's ``.*.tmp`` files and write its trials there.
Each case below resumes (or compares, or locks) a folder holding such a link and checks
that the victim is untouched, the refusal is one line naming the entry, and nothing was
written.
"""

from __future__ import annotations

import os
import shutil

import pytest
from click.testing import CliRunner

from hil.campaign import safefs
from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, atomic_write_bytes
from hil.campaign.safefs import UnsafePathError
from hil.campaign.scenario import resolve_scenario
from hil.cli.main import main as hil_main


@pytest.fixture(scope="module")
def one_trial(tmp_path_factory):
    run = tmp_path_factory.mktemp("src") / "run"
    run_campaign(resolve_scenario(None, {"trials": 1}), run, figures=False)
    return run


@pytest.fixture
def run(one_trial, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(one_trial, dst, symlinks=True)
    return dst


@pytest.fixture
def victim(tmp_path):
    p = tmp_path / "precious.txt"
    p.write_bytes(b"the user's own notes\n")
    return p


def _snapshot(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_mtime_ns, p.stat().st_size)
                  for p in folder.rglob("*") if not p.is_symlink())


def _resume(run, *extra):
    return CliRunner().invoke(hil_main, ["campaign", "--resume", str(run), "--trials", "2", *extra])


def _one_line(res, name):
    err = res.stderr.strip()
    assert res.exit_code == 4, (res.exit_code, res.output)
    assert "Traceback" not in res.output and len(err.splitlines()) == 1, err
    assert name in err and "symbolic link" in err, err


def test_run_lock_as_a_link_is_refused_and_its_target_is_not_truncated(run, victim):
    (run / "run.lock").unlink(missing_ok=True)
    (run / "run.lock").symlink_to(victim)
    before = _snapshot(run)
    res = _resume(run)
    _one_line(res, "run.lock")
    assert victim.read_bytes() == b"the user's own notes\n"
    assert _snapshot(run) == before  # nothing written: no trial 1, no summary rewritten


def test_trials_as_a_link_to_another_folder_is_refused_and_that_folder_is_untouched(run, tmp_path):
    other = tmp_path / "elsewhere"
    shutil.move(run / "trials", other)
    (other / ".keep.1234.tmp").write_bytes(b"someone's temporary")
    (run / "trials").symlink_to(other)
    before, before_run = _snapshot(other), _snapshot(run)
    res = _resume(run)
    _one_line(res, "trials")
    assert (other / ".keep.1234.tmp").read_bytes() == b"someone's temporary"
    assert _snapshot(other) == before and _snapshot(run) == before_run
    assert not (other / "trial_001.npz").exists()


@pytest.mark.parametrize("name", ["trials.jsonl", "summary.json", "scenario.json", "run.json"])
def test_a_linked_file_of_the_folder_is_refused_before_anything_is_written(run, victim, name):
    (run / name).unlink()
    (run / name).symlink_to(victim)
    res = _resume(run)
    _one_line(res, name)
    assert victim.read_bytes() == b"the user's own notes\n"


def test_figures_as_a_link_is_refused(run, tmp_path):
    other = tmp_path / "figs"
    other.mkdir()
    (run / "figures").symlink_to(other)
    res = _resume(run)
    _one_line(res, "figures")
    assert list(other.iterdir()) == []


def test_a_trial_file_as_a_link_is_refused(run, tmp_path):
    real = tmp_path / "t0.npz"
    shutil.move(run / "trials" / "trial_000.npz", real)
    (run / "trials" / "trial_000.npz").symlink_to(real)
    _one_line(_resume(run), "trial_000.npz")


def test_the_library_lock_refuses_a_linked_lock_file(run, victim):
    (run / "run.lock").unlink(missing_ok=True)
    (run / "run.lock").symlink_to(victim)
    with pytest.raises(UnsafePathError, match=r"run\.lock.*must not be a symbolic link"):
        RunFolder(run).lock()
    assert victim.read_bytes() == b"the user's own notes\n"


def test_the_library_writes_refuse_a_linked_trials_folder_even_without_the_layout_check(run, tmp_path):
    """Each write checks its own path: a link swapped in after lock() is refused too."""
    other = tmp_path / "elsewhere"
    other.mkdir()
    with RunFolder(run).lock() as rf:
        shutil.rmtree(run / "trials")
        (run / "trials").symlink_to(other)
        with pytest.raises(UnsafePathError, match="trials"):
            rf.write_trial(5, {"a": [1.0]})
        with pytest.raises(UnsafePathError, match="trials"):
            rf.write_trial_group(5, {"a": [1.0]}, {"trial": 5}, background=False)
    assert list(other.iterdir()) == []


def test_a_lock_file_swapped_for_a_link_after_the_check_fails_the_open(run, victim, monkeypatch):
    """O_NOFOLLOW: the open itself refuses a link (ELOOP), even one the check did not see."""
    (run / "run.lock").unlink(missing_ok=True)
    (run / "run.lock").symlink_to(victim)
    monkeypatch.setattr(safefs, "check_path", lambda *a, **k: a[1])  # the link appears after the check
    with pytest.raises(UnsafePathError, match="symbolic link"):
        safefs.open_file(run, run / "run.lock", os.O_RDWR | os.O_CREAT)
    assert victim.read_bytes() == b"the user's own notes\n"


def test_compare_refuses_a_linked_summary_in_one_line(run, tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # reading it would block forever
    (run / "summary.json").unlink()
    (run / "summary.json").symlink_to(fifo)
    res = CliRunner().invoke(hil_main, ["compare", str(run), str(run), "--out", str(tmp_path / "c.png")])
    _one_line(res, "summary.json")
    assert not (tmp_path / "c.png").exists()


def test_compare_refuses_a_linked_trial_file(run, tmp_path):
    real = tmp_path / "t0.npz"
    shutil.move(run / "trials" / "trial_000.npz", real)
    (run / "trials" / "trial_000.npz").symlink_to(real)
    res = CliRunner().invoke(hil_main, ["compare", str(run), str(run), "--out", str(tmp_path / "c.png")])
    _one_line(res, "trial_000.npz")
    assert not (tmp_path / "c.png").exists()


def test_the_folder_named_by_the_user_may_itself_be_a_link(run, tmp_path):
    """The root is the user's choice: a link to a run folder resumes (nothing below it is a link)."""
    alias = tmp_path / "latest"
    alias.symlink_to(run)
    with RunFolder(alias).lock() as rf:
        assert rf.verify() == [0]


def test_atomic_writes_with_a_root_refuse_a_path_leaving_it(tmp_path):
    with pytest.raises(UnsafePathError, match="must lie inside"):
        atomic_write_bytes(tmp_path / "a" / ".." / ".." / "x", b"", root=tmp_path / "a")


def test_read_bytes_refuses_a_file_above_its_limit_before_reading(tmp_path):
    p = tmp_path / "big.json"
    p.write_bytes(b"0" * 100)
    with pytest.raises(UnsafePathError, match=r"at most 99 bytes; it has 100"):
        safefs.read_bytes(p, limit=99)
    assert safefs.read_bytes(p, limit=100) == b"0" * 100


def test_a_corrupt_summary_through_the_library_names_the_file(run, victim):
    (run / "summary.json").unlink()
    (run / "summary.json").symlink_to(victim)
    with pytest.raises(RunFolderCorrupt, match=r"summary\.json.*symbolic link"):
        RunFolder(run).read_summary()


# ----------------------------------------------------------------------- sweep folders


def test_sweep_lock_as_a_link_is_refused_and_its_target_kept(tmp_path, victim):
    from hil.sweep.folder import SweepFolder, SweepFolderError

    d = tmp_path / "sweep"
    d.mkdir()
    (d / "sweep.lock").symlink_to(victim)
    with pytest.raises(SweepFolderError, match=r"sweep\.lock.*symbolic link"):
        SweepFolder(d).lock()
    assert victim.read_bytes() == b"the user's own notes\n"


@pytest.mark.parametrize("what", ["points", "point", "results.csv"])
def test_a_sweep_folder_with_linked_points_or_table_is_refused(tmp_path, what):
    from hil.sweep.folder import SweepFolder, SweepFolderError

    d, other = tmp_path / "sweep", tmp_path / "other"
    d.mkdir()
    other.mkdir()
    if what == "points":
        (d / "points").symlink_to(other)
    elif what == "point":
        (d / "points").mkdir()
        (d / "points" / "p00000").symlink_to(other)
    else:
        (other / "results.csv").write_text("point\n")
        (d / "results.csv").symlink_to(other / "results.csv")
    with pytest.raises(SweepFolderError, match="symbolic link"):
        SweepFolder(d).lock()
    assert not (d / "sweep.lock").exists()


def test_the_sweep_cli_resume_refuses_a_linked_lock_in_one_line(tmp_path, victim):
    d = tmp_path / "sweep"
    d.mkdir()
    (d / "sweep.lock").symlink_to(victim)
    (d / "sweep.json").write_text("{}")  # a sweep folder (its lock is taken before its SPEC is compared)
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nname = "x"\n[base]\ntrials = 1\n[grid]\nseed = [0]\n')
    res = CliRunner().invoke(hil_main, ["sweep", str(spec), "--out", str(d), "--resume", "--workers", "1"])
    assert res.exit_code != 0 and "Traceback" not in res.output, res.output
    err = [ln for ln in res.stderr.strip().splitlines() if not ln.startswith("sweep x: ")]  # the plan line
    assert len(err) == 1 and "sweep.lock" in err[0] and "symbolic link" in err[0], res.stderr
    assert victim.read_bytes() == b"the user's own notes\n"


@pytest.mark.parametrize("path, value", [(("trials", 0, "rms_ek", "y"), "5"), (("trials", 0, "theta", "x"), "big"),
                                          (("scenario", "sensor", "quantization"), "1e-6")])
def test_compare_refuses_a_summary_with_a_string_for_a_number(run, tmp_path, path, value):
    """A summary from elsewhere with "5" for an RMS passed float() and crashed the table's format (a traceback)."""
    import json

    s = json.loads((run / "summary.json").read_text())
    node = s
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    (run / "summary.json").write_text(json.dumps(s))
    res = CliRunner().invoke(hil_main, ["compare", str(run), str(run), "--out", str(tmp_path / "c.png")])
    assert res.exit_code == 4 and "Traceback" not in res.output, res.output
    assert len(res.stderr.strip().splitlines()) == 1 and "summary.json" in res.stderr and "not a number" in res.stderr
    assert not (tmp_path / "c.png").exists()
