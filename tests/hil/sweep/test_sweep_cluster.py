"""A sweep against an existing cluster: a real `dask scheduler` and two `dask worker` processes on loopback."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import ROOT

from hil.campaign.learn import run_campaign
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


@pytest.fixture
def dask_cluster(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        t0 = time.monotonic()
        while not sched_file.exists():
            assert procs[0].poll() is None and time.monotonic() - t0 < 60, "dask scheduler did not start"
            time.sleep(0.05)
        time.sleep(0.1)  # the file is complete once it parses
        address = json.loads(sched_file.read_text())["address"]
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
