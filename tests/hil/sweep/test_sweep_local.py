"""Sweeps on a Dask LocalCluster: the table equals campaigns run one by one (bit for bit), a failing
point, Ctrl-C and --resume, a worker killed mid-campaign."""

import json
import math
import os
import signal
import subprocess
import sys
import threading

import psutil
import pytest

from support import HANG, ROOT, wait_for

from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.sweep import ResultsTable, parse_spec, run_sweep
from hil.sweep.table import format_cell

CLI = [sys.executable, "-m", "hil.cli"]

#: 2 structures x 2 sensor delays (0.29 s of delay destabilises the loop: those points abort on
#: the stroke) x 2 draws
SPEC = {
    "sweep": {"name": "small", "seed": 3, "samples": 2},
    "base": {"trials": 3, "reference": {"duration": 1.5}, "sensor": {"noise": 1e-7}},
    "grid": {"structure": ["diagonal", "full"], "sensor": {"delay_ticks": [0, 300]}},
    "random": {"plant": {"suspension_stiffness_y": {"dist": "normal", "mean": 70.0, "std": 10.0, "low": 40.0,
                                                    "high": 100.0},
                         "coil_mass": {"dist": "uniform", "low": 0.010, "high": 0.016}},
               "seed": {"dist": "integers", "low": 0, "high": 1000}},
}

#: 8 points of 6 trials: long enough to be interrupted twice
SPEC_LONG = {"sweep": {"name": "long"}, "base": {"trials": 6, "reference": {"duration": 1.5},
                                                 "sensor": {"noise": 1e-7}},
             "grid": {"seed": {"range": [0, 8]}}}

TOML_LONG = """[sweep]
name = "long"
[base]
trials = 6
reference.duration = 1.5
sensor.noise = 1e-7
[grid]
seed = { range = [0, 8] }
"""


@pytest.fixture(scope="module")
def cluster():
    """One warm LocalCluster for the tests that do not test starting one (its address)."""
    from distributed import LocalCluster

    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(ROOT)  # the workers import this tree
    try:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
            yield c.scheduler_address
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def expected_cells(summary, run_dir):
    """The table cells of a campaign run in this process, computed here independently."""
    good = [t for t in summary["trials"] if not t["aborted"]]
    out = {"status": summary["status"], "trials_run": str(len(summary["trials"]))}
    for m in ("rms_ek", "rms_et", "rms_et_true"):
        for a in ("y", "rz"):
            out[f"final_{m}_{a}"] = format_cell(good[-1][m][a])
            out[f"best_{m}_{a}"] = format_cell(min(t[m][a] for t in good))
    theta = RunFolder(run_dir).read_trial(good[-1]["trial"])["theta_next"]
    for name, v in zip(good[-1]["theta"], theta):
        out[f"theta_{name}"] = format_cell(float(v))
    return out


_REFERENCE = {}


def reference(spec_raw, tmp_path_factory):
    """Each point of a SPEC run one by one in this process: point -> expected cells."""
    key = json.dumps(spec_raw, sort_keys=True)
    if key not in _REFERENCE:
        d = tmp_path_factory.mktemp("one_by_one")
        out = {}
        for p in parse_spec(spec_raw).points():
            try:
                s = run_campaign(p.scenario, d / f"p{p.index}", figures=False)
            except ValueError as exc:
                out[p.index] = {"status": "failed", "reason": str(exc)}
                continue
            out[p.index] = expected_cells(s, d / f"p{p.index}")
        _REFERENCE[key] = out
    return _REFERENCE[key]


def check_rows(rows, ref):
    assert sorted(int(r["point"]) for r in rows) == sorted(ref)  # every point exactly once
    for r in rows:
        exp = ref[int(r["point"])]
        if exp["status"] == "failed":
            assert r["status"] == "failed" and exp["reason"] in r["reason"]
            continue
        for k, v in exp.items():
            assert r[k] == v, (r["point"], k, r[k], v)  # bit-identical (repr of the doubles)


def test_sweep_table_equals_campaigns_run_one_by_one(cluster, tmp_path, tmp_path_factory):
    spec = parse_spec(SPEC)
    s = run_sweep(spec, tmp_path / "sw", scheduler=cluster, progress=False)
    assert s["status"] == "completed" and s["rows"] == s["points"] == 8 and s["session"]["workers"] == 2
    assert s["by_status"] == {"completed": 4, "aborted": 4} and s["failed"] == 0
    rows = ResultsTable.read(tmp_path / "sw" / "results.csv")
    check_rows(rows, reference(SPEC, tmp_path_factory))
    for r in rows:
        assert r["run_dir"] == f"points/p{int(r['point']):05d}"
        p = spec.points()[int(r["point"])]
        assert float(r["plant.suspension_stiffness_y"]) == p.params["plant.suspension_stiffness_y"]
        assert float(r["plant.coil_mass[2]"]) == p.params["plant.coil_mass"][2] and r["structure"] == p.params["structure"]
        if r["status"] == "aborted":  # the delayed points: the reason names the trip
            assert r["sensor.delay_ticks"] == "300" and "stroke exceeded" in r["reason"]
            assert int(r["trials_run"]) >= 1
        else:
            assert RunFolder(tmp_path / "sw" / r["run_dir"]).completed_trials() == [0, 1, 2]
            assert r["resumed_from"] == "0" and float(r["physics_s"]) > 0
        if r["structure"] == "diagonal":
            assert r["theta_a12"] == ""  # the full structure's extra parameters
    assert not list((tmp_path / "sw").rglob("*.tmp"))
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 20_000
    status = json.loads((tmp_path / "sw" / "status.json").read_text())
    assert status["status"] == "completed" and status["rows"] == 8
    # a finished sweep resumed runs nothing; a new sweep into the same folder is refused
    again = run_sweep(spec, tmp_path / "sw", workers=1, resume=True, progress=False, figure=False)
    assert again["session"] == {"points": 0, "workers": 0, "cluster_start_s": None, "points_wall_s": None}
    assert again["rows"] == 8
    from hil.sweep import SweepError

    with pytest.raises(SweepError, match="must not hold a sweep"):
        run_sweep(spec, tmp_path / "sw", workers=1, progress=False)
    with pytest.raises(SweepError, match="SPEC must be the one the sweep"):
        run_sweep(parse_spec({**SPEC, "sweep": {**SPEC["sweep"], "seed": 4}}), tmp_path / "sw", workers=1,
                  resume=True, progress=False)
    # --retry-failed runs only failed points (exceptions) again: an aborted campaign is a result
    retry = run_sweep(spec, tmp_path / "sw", scheduler=cluster, resume=True, retry_failed=True, progress=False,
                      figure=False)
    assert retry["session"]["points"] == 0 and retry["rows"] == 8 and retry["failed"] == 0


def _wait_rows(table, n, proc):
    wait_for(lambda: table.exists() and len(ResultsTable.read(table)) >= n, f"{n} rows in {table}", proc=proc,
             poll=0.05)


# A Dask worker preload (``distributed.worker.preload``): the campaign of every point numbered
# HOLD_FROM or above stops for good (an event that never comes) before its first trial is
# written, so that a sweep is interrupted or killed with exactly the points below done,
# whatever the machine's speed.
HOLD_PRELOAD = """
import os, threading
import hil.campaign.runfolder as rfm

HOLD_FROM = int(os.environ["SDFF_TEST_HOLD_FROM"])
if not hasattr(rfm.RunFolder, "_unheld_write"):  # (a preload may run twice in one process)
    rfm.RunFolder._unheld_write = rfm.RunFolder.write_trial_group

def held(self, j, *args, **kw):
    name = self.path.name
    if name.startswith("p") and name[1:].isdigit() and int(name[1:]) >= HOLD_FROM:
        threading.Event().wait()
    return rfm.RunFolder._unheld_write(self, j, *args, **kw)

rfm.RunFolder.write_trial_group = held
"""


def _start(args, env, hold_from, tmp_path):
    hook = tmp_path / "hold_preload.py"
    hook.write_text(HOLD_PRELOAD)
    env = {**env, "SDFF_TEST_HOLD_FROM": str(hold_from), "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(hook)])}
    return subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def test_ctrl_c_stops_cleanly_a_kill_too_and_resume_runs_only_the_rest(cluster, tmp_path, tmp_path_factory):
    spec_file = tmp_path / "long.toml"
    spec_file.write_text(TOML_LONG)
    out = tmp_path / "sw"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = ["sweep", str(spec_file), "--workers", "2", "--out", str(out), "--json", "--no-figure"]
    # session 1: Ctrl-C after the first row (the other points held) -> a clean stop, exit 130, no process left
    proc = _start(args, env, 1, tmp_path)
    try:
        _wait_rows(out / "results.csv", 1, proc)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= 2  # the LocalCluster's worker processes
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    summary = json.loads(stdout)
    assert summary["status"] == "interrupted" and "--resume --out" in stderr
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"cluster processes left running: {alive}"
    first = ResultsTable.read(out / "results.csv")
    assert len(first) == 1 and all(r["status"] == "completed" for r in first), [r["reason"] for r in first]
    assert json.loads((out / "status.json").read_text())["status"] == "interrupted"
    # session 2: --resume, then SIGKILL (no clean-up at all) after one more row (the others held)
    proc = _start(args + ["--resume"], env, 2, tmp_path)
    try:
        _wait_rows(out / "results.csv", len(first) + 1, proc)
        children = psutil.Process(proc.pid).children(recursive=True)
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, f"worker processes outlived a killed sweep: {alive}"
    second = ResultsTable.read(out / "results.csv")
    assert len(second) == 2 and second[: len(first)] == first
    # session 3: --resume completes only the rest; killed campaigns resume from their run folders
    from hil.sweep import load_spec

    again = run_sweep(load_spec(spec_file), out, scheduler=cluster, resume=True, progress=False, figure=False)
    assert again["status"] == "completed" and again["session"]["points"] == 8 - len(second)
    rows = ResultsTable.read(out / "results.csv")
    assert rows[: len(second)] == second  # the rows of the earlier sessions are kept as they were
    check_rows(rows, reference(SPEC_LONG, tmp_path_factory))
    assert all(RunFolder(out / r["run_dir"]).completed_trials() == list(range(6)) for r in rows)


# Run in each worker of the shared cluster (``Client.run``): the first campaign of point 0 to
# write trial 2 writes its pid into MARKER and stops for good (an event that never comes).
PAUSE_HOOK = """
import os, threading
import hil.campaign.runfolder as rfm
if not hasattr(rfm.RunFolder, "_unpaused_write"):
    rfm.RunFolder._unpaused_write = rfm.RunFolder.write_trial_group

def paused(self, j, *args, **kw):
    out = rfm.RunFolder._unpaused_write(self, j, *args, **kw)
    if j == 2 and self.path.name == "p00000":
        try:
            fd = os.open({marker!r} + ".claim", os.O_WRONLY | os.O_CREAT | os.O_EXCL)
        except FileExistsError:  # the resumed campaign: not again
            return out
        os.close(fd)
        tmp = {marker!r} + ".tmp"
        with open(tmp, "w") as f:
            f.write(str(os.getpid()))
        os.replace(tmp, {marker!r})
        threading.Event().wait()
    return out

rfm.RunFolder.write_trial_group = paused
"""
UNPAUSE_HOOK = """
import hil.campaign.runfolder as rfm
if hasattr(rfm.RunFolder, "_unpaused_write"):
    rfm.RunFolder.write_trial_group = rfm.RunFolder._unpaused_write
    del rfm.RunFolder._unpaused_write
"""


def test_a_worker_killed_mid_campaign_costs_only_the_trial_in_progress(cluster, tmp_path, tmp_path_factory):
    raw = {**SPEC_LONG, "base": {**SPEC_LONG["base"], "trials": 12}, "grid": {"seed": [7]}}
    spec = parse_spec(raw)
    out = tmp_path / "sw"
    result = {}
    t = threading.Thread(target=lambda: result.update(run_sweep(spec, out, scheduler=cluster, progress=False,
                                                                figure=False)))
    from distributed import Client

    marker = tmp_path / "paused"
    with Client(cluster) as client:
        client.run(exec, PAUSE_HOOK.format(marker=str(marker)), {})  # in every worker process
        t.start()
        try:
            rf = RunFolder(out / "points" / "p00000")
            pid = int(wait_for(lambda: marker.exists() and marker.read_text().strip(), "trial 2 written",
                               poll=0.01))  # the worker process running the campaign, paused after trial 2
            done_before_kill = len(rf.completed_trials())
            assert pid != os.getpid() and pid == rf.lock_holder()["pid"] and done_before_kill == 3
            os.kill(pid, signal.SIGKILL)
        finally:
            t.join(timeout=HANG)
            client.run(exec, UNPAUSE_HOOK, {})
    assert not t.is_alive() and result["status"] == "completed", result
    (row,) = ResultsTable.read(out / "results.csv")
    assert row["status"] == "completed" and row["trials_run"] == "12"
    assert int(row["resumed_from"]) >= done_before_kill  # resumed, not started again
    assert row["worker"].split(":")[1] != str(pid)
    ref = {}
    d = tmp_path_factory.mktemp("ref_kill")
    s = run_campaign(spec.points()[0].scenario, d / "p0", figures=False)
    ref[0] = expected_cells(s, d / "p0")
    check_rows([row], ref)
    assert not math.isnan(float(row["final_rms_et_true_y"]))
