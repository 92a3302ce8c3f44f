"""A sweep against an existing cluster: a real `dask scheduler` and two `dask worker` processes on loopback."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from support import ROOT, wait_for

from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.sweep import ResultsTable, load_spec
from hil.sweep.table import format_cell

BIN = Path(sys.executable).parent
CLI = [sys.executable, "-m", "hil.cli"]

SPEC = """[sweep]
name = "cluster"
seed = 11
samples = 2
[base]
trials = 3
reference.duration = 1.5
sensor.noise = 1e-7
[grid]
differentiator = ["multirate", "backward"]
[random]
plant.suspension_damping_y = { dist = "uniform", low = 0.1, high = 0.3 }
seed = { dist = "integers", low = 0, high = 100 }
"""


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _scheduler_address(sched_file):
    """The scheduler's address once its file is written and complete (it parses), else None."""
    try:
        return json.loads(sched_file.read_text())["address"]
    except (FileNotFoundError, ValueError, KeyError):
        return None


@pytest.fixture
def dask_cluster(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        address = wait_for(lambda: _scheduler_address(sched_file), "the dask scheduler's file", proc=procs[0],
                           poll=0.05)
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--name", f"w{i}", "--local-directory", str(tmp_path)],
                                          env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield address
    finally:
        _stop(procs[1:])
        _stop(procs[:1])


def test_sweep_runs_on_an_existing_cluster(dask_cluster, tmp_path):
    spec_file = tmp_path / "cluster.toml"
    spec_file.write_text(SPEC)
    out = tmp_path / "sw"
    res = subprocess.run(CLI + ["sweep", str(spec_file), "--scheduler", dask_cluster, "--out", str(out), "--json"],
                         capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         timeout=300)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["status"] == "completed" and s["rows"] == 4 and s["session"]["workers"] == 2 and s["failed"] == 0
    rows = ResultsTable.read(out / "results.csv")
    assert sorted(int(r["point"]) for r in rows) == [0, 1, 2, 3]
    assert all(r["worker"].split(":")[1] != str(os.getpid()) for r in rows)  # ran on the cluster's workers
    assert (out / "sweep.png").is_file()
    for p in load_spec(spec_file).points():  # the same numbers as one by one, here
        (r,) = [r for r in rows if int(r["point"]) == p.index]
        assert r["differentiator"] == p.scenario["differentiator"] and r["status"] == "completed"
        ref = run_campaign(p.scenario, tmp_path / f"ref{p.index}", figures=False)["trials"][-1]
        for m in ("rms_ek", "rms_et", "rms_et_true"):
            for a in ("y", "rz"):
                assert r[f"final_{m}_{a}"] == format_cell(ref[m][a])
    # a scheduler nobody listens on: one line naming it
    from hil.sweep import SweepError, run_sweep

    with pytest.raises(SweepError, match="scheduler tcp://127.0.0.1:9 must be reachable and have a worker within 2 s"):
        run_sweep(load_spec(spec_file), tmp_path / "sw2", scheduler="tcp://127.0.0.1:9", connect_timeout_s=2,
                  progress=False)


# --------------------------------------------------------------------------- no shared file system

# Run in a worker by Dask's --preload when mount namespaces are not available: every file
# operation of the worker's Python on the client's folder fails, as on another machine.
BLOCKER = """
import os, sys
HIDDEN = os.environ["HIL_TEST_HIDDEN"]
def _hook(event, args):
    if event in ("open", "os.listdir", "os.scandir", "os.mkdir", "os.rename", "os.remove") and args:
        p = args[0]
        if isinstance(p, (str, bytes, os.PathLike)) and os.fsdecode(os.path.abspath(p)).startswith(HIDDEN):
            raise FileNotFoundError(2, "not on this machine", os.fsdecode(p))
sys.addaudithook(_hook)
"""


def _can_unshare() -> bool:
    try:
        return subprocess.run(["unshare", "-m", "--propagation", "private", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.fixture
def isolated_cluster(tmp_path):
    """A scheduler and two workers with their own working folders that cannot see ``tmp_path/client``."""
    client_dir = tmp_path / "client"
    client_dir.mkdir()
    (client_dir / "marker").write_text("the client's folder")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HIL_TEST_HIDDEN": str(client_dir)}
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    unshare = _can_unshare()
    (tmp_path / "blocker.py").write_text(BLOCKER)
    try:
        address = wait_for(lambda: _scheduler_address(sched_file), "the dask scheduler's file", proc=procs[0],
                           poll=0.05)
        for i in range(2):
            wdir = tmp_path / "workers" / f"w{i}"
            wdir.mkdir(parents=True)
            worker = [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                      "--name", f"iso{i}", "--local-directory", str(wdir)]
            if unshare:  # a mount namespace with an empty tmpfs over the client's folder
                cmd = ["unshare", "-m", "--propagation", "private", "sh", "-c",
                       f'mount -t tmpfs none "{client_dir}" && exec "$@"', "sh", *worker]
            else:
                cmd = [*worker, "--preload", str(tmp_path / "blocker.py")]
            procs.append(subprocess.Popen(cmd, env=env, cwd=wdir, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
            seen = c.run(lambda: (os.getcwd(), os.path.exists(str(client_dir / "marker"))))
        assert len(seen) == 2 and all(not there and cwd != os.getcwd() for cwd, there in seen.values()), seen
        yield address, client_dir
    finally:
        _stop(procs[1:])
        _stop(procs[:1])


def test_a_sweep_without_a_shared_file_system_ships_points_back(isolated_cluster, tmp_path):
    address, client_dir = isolated_cluster
    spec_file = client_dir / "cluster.toml"
    spec_file.write_text(SPEC)
    out = client_dir / "sw"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = CLI + ["sweep", str(spec_file), "--scheduler", address, "--out", str(out), "--json", "--no-progress",
                 "--transfer", "dask"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=client_dir, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["status"] == "completed" and s["rows"] == 4 and s["failed"] == 0
    rows = {int(r["point"]): r for r in ResultsTable.read(out / "results.csv")}
    points = {p.index: p for p in load_spec(spec_file).points()}
    refs = {}
    for i, p in points.items():
        rf = RunFolder(out / rows[i]["run_dir"])
        assert rf.verify() == [0, 1, 2] and rf.read_summary()["status"] == "completed"
        assert len(rf.read_records()) == 3
        ref = RunFolder(tmp_path / f"ref{i}")
        run_campaign(p.scenario, ref.path, figures=False)
        refs[i] = ref
        for j in range(3):
            a, b = rf.read_trial(j), ref.read_trial(j)
            for k in ("theta_next", "e_fine", "y_fine"):
                np.testing.assert_array_equal(a[k], b[k])
    # resume: point 0 lost its row and its last two trials (a client killed while writing it)
    for j in (1, 2):
        (out / rows[0]["run_dir"] / "trials" / f"trial_{j:03d}.npz").unlink()
    (out / rows[0]["run_dir"] / "summary.json").unlink()
    table = ResultsTable(out / "results.csv")
    table.open()
    table.rewrite([r for i, r in rows.items() if i != 0])
    table.close()
    res = subprocess.run(CLI + ["sweep", str(spec_file), "--scheduler", address, "--out", str(out), "--resume",
                                "--json", "--no-progress", "--no-figure", "--transfer", "dask"],
                         capture_output=True, text=True, cwd=client_dir, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    (row0,) = [r for r in ResultsTable.read(out / "results.csv") if int(r["point"]) == 0]
    assert row0["status"] == "completed" and row0["resumed_from"] == "1"  # the worker resumed from the shipped trial
    rf = RunFolder(out / row0["run_dir"])
    assert rf.verify() == [0, 1, 2]
    for j in range(3):
        np.testing.assert_array_equal(rf.read_trial(j)["e_fine"], refs[0].read_trial(j)["e_fine"])
