"""Campaigns on the emulator: end to end, learning, resume after a kill, bad scenarios, Rerun."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rerun.chunk as rrc

from hil.campaign.learn import CampaignError, run_campaign
from hil.campaign.runfolder import RunFolder
from hil.campaign.scenario import ScenarioError, resolve_scenario

CLI = [sys.executable, "-m", "hil.cli"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "short"
    rrd = run / "campaign.rrd"
    out = subprocess.run(CLI + ["campaign", "--trials", "3", "--out", str(run), "--rerun", f"save={rrd}", "--json"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return run, rrd, json.loads(out.stdout)


def test_cli_campaign_end_to_end(short_run):
    run, rrd, obj = short_run
    assert obj["run_dir"] == str(run) and len(obj["trials"]) == 3
    for t in obj["trials"]:
        assert set(t) >= {"rms_ek", "rms_et", "theta", "aborted"} and t["aborted"] is False
        assert set(t["rms_ek"]) == {"y", "rz"} and "a21" in t["theta"]
    rf = RunFolder(run)
    assert rf.completed_trials() == [0, 1, 2]
    data = rf.read_trial(2)
    for key in ("r", "r_fine", "y", "y_fine", "e", "e_fine", "u_ff", "u_fb", "theta", "theta_next"):
        assert key in data
    assert data["e"].shape == (256, 2) and data["e_fine"].shape == (2048, 2)
    sc = rf.read_scenario()
    assert sc["structure"] == "full" and sc["differentiator"] == "multirate" and sc["sensor"]["quantization"] == 1e-6
    for fig in ("errors.png", "rms.png", "parameters.png"):
        assert (run / "figures" / fig).stat().st_size > 5000
    assert not list(run.rglob("*.tmp"))  # atomic writes leave no temporaries
    # the learned error falls by orders of magnitude from the zero-feedforward trial
    assert obj["trials"][2]["rms_ek"]["y"] < 1e-2 * obj["trials"][0]["rms_ek"]["y"]


def test_rrd_holds_both_rates_and_matches_the_run_folder(short_run):
    """The campaign's recording: trials end to end on campaign_time, values equal the run folder's."""
    run, rrd, _ = short_run
    store = rrc.RrdReader(rrd).store()
    chunks = {}
    for ch in store.stream():
        chunks.setdefault(ch.entity_path, []).append(ch)
    for path in ("/errors/y/e_t", "/errors/y/e_t_true", "/errors/y/e_k", "/errors/rz/e_t", "/errors/rz/e_k",
                 "/signals/y/reference", "/inputs/F_y/u_ff", "/inputs/T_z/u_fb", "/rms/y/e_k", "/theta/a21"):
        assert path in chunks, (path, sorted(chunks))
    assert any(p.startswith("/beam") for p in chunks), sorted(chunks)  # the 3D beam from recorded points
    rf = RunFolder(run)
    T = rf.read_scenario()["reference"]["duration"]

    def column(path):
        rows, times = [], []
        for ch in chunks[path]:
            rb = ch.to_record_batch()
            if "Scalars:scalars" not in rb.schema.names:
                continue  # the static series style
            rows += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
            times += rb.column("campaign_time").cast("int64").to_pylist()  # nanoseconds
        order = np.argsort(times, kind="stable")
        return np.array(rows)[order], np.array(times)[order] * 1e-9

    vals, times = column("/errors/y/e_t")
    assert vals.size == 3 * 2048  # 1024 Hz
    ks, ktimes = column("/errors/rz/e_k")
    assert ks.size == 3 * 256  # 128 Hz
    for j in range(3):
        data = rf.read_trial(j)
        in_j = (times >= j * T - 1e-9) & (times < (j + 1) * T - 1e-9)
        np.testing.assert_allclose(times[in_j], j * T + data["t_fine"], atol=1e-9)
        np.testing.assert_array_equal(vals[in_j], 1e6 * data["e_fine"][:, 0])  # the error views show um, urad
        kin = (ktimes >= j * T - 1e-9) & (ktimes < (j + 1) * T - 1e-9)
        np.testing.assert_array_equal(ks[kin], 1e6 * data["e"][:, 1])
    a21, _ = column("/theta/a21")
    s = rf.read_summary()
    np.testing.assert_allclose(a21, [t["theta"]["a21"] for t in s["trials"]], rtol=0, atol=0)


def test_noise_free_learning_decreases_monotonically(tmp_path):
    sc = resolve_scenario(None, {"trials": 5, "sensor.quantization": 0.0})
    s = run_campaign(sc, tmp_path / "nf", figures=False)
    y = [t["rms_ek"]["y"] for t in s["trials"]]
    both = [np.hypot(t["rms_ek"]["y"], t["rms_ek"]["rz"]) for t in s["trials"]]
    assert all(b < a for a, b in zip(y, y[1:])), y
    assert all(b < a for a, b in zip(both, both[1:])), both  # the W_e = I norm of e[k]
    assert y[-1] < 1e-4 * y[0]
    assert s["convergence"]["ok_48"] and s["convergence"]["ok_52"]


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    trials = 12
    killed = tmp_path / "killed"
    proc = subprocess.Popen(CLI + ["campaign", "--trials", str(trials), "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (killed / "trials" / "trial_003.npz").exists():
            assert proc.poll() is None, "campaign ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    n_before = len(RunFolder(killed).completed_trials())
    assert 4 <= n_before < trials
    out = subprocess.run(CLI + ["campaign", "--resume", str(killed), "--json"], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    resumed = json.loads(out.stdout)
    assert len(resumed["trials"]) == trials
    run_campaign(resolve_scenario(None, {"trials": trials}), tmp_path / "straight", figures=False)
    for j in range(trials):
        a, b = RunFolder(killed).read_trial(j), RunFolder(tmp_path / "straight").read_trial(j)
        np.testing.assert_array_equal(a["theta_next"], b["theta_next"])
        np.testing.assert_array_equal(a["e_fine"], b["e_fine"])


@pytest.mark.parametrize("text, key", [
    ("trials = 3\ncolour = 'red'\n", "colour"),
    ("[sensor]\nquantisation = 1e-6\n", "sensor.quantisation"),
    ("trials = 0\n", "trials"),
    ("[weights]\nW_e = -1.0\n", "weights.W_e"),
    ("[reference]\ndistance = 0.5\n", "reference.distance"),
    ("structure = 'upper'\n", "structure"),
    ("trials = [\n", "not valid TOML"),
])
def test_bad_scenario_files_are_rejected_and_nothing_is_written(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    run = tmp_path / "run"
    out = subprocess.run(CLI + ["campaign", "--scenario", str(f), "--out", str(run)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode != 0
    assert key in out.stderr, out.stderr
    assert not run.exists()
    with pytest.raises(ScenarioError, match=key.split(".")[-1] if key != "not valid TOML" else key):
        resolve_scenario(f)


def test_scenario_file_and_flag_precedence(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("trials = 7\nstructure = 'diagonal'\n[sensor]\nnoise = 1e-7\n")
    sc = resolve_scenario(f, {"trials": 2})
    assert sc["trials"] == 2 and sc["structure"] == "diagonal" and sc["sensor"]["noise"] == 1e-7
    assert sc["sensor"]["quantization"] == 1e-6  # default kept


def test_existing_run_folder_needs_resume(short_run):
    run, _, _ = short_run
    with pytest.raises(CampaignError, match="--resume"):
        run_campaign(resolve_scenario(None, {"trials": 1}), run)


def test_compare_cli_tables_runs_side_by_side(short_run, tmp_path):
    run, _, _ = short_run
    other = tmp_path / "diag"
    run_campaign(resolve_scenario(None, {"trials": 2, "structure": "diagonal"}), other, figures=False)
    fig = tmp_path / "cmp.png"
    out = subprocess.run(CLI + ["compare", str(run), str(other), "--out", str(fig), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert [r["structure"] for r in obj["runs"]] == ["full", "diagonal"]
    assert [r["trials"] for r in obj["runs"]] == [3, 2]
    assert obj["runs"][1]["final_rms_ek"]["rz"] > obj["runs"][0]["final_rms_ek"]["rz"]
    assert fig.stat().st_size > 5000
    bad = subprocess.run(CLI + ["compare", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "summary.json" in bad.stderr


def test_sigint_stops_cleanly_with_a_resumable_run_folder(tmp_path):
    run = tmp_path / "interrupted"
    proc = subprocess.Popen(CLI + ["campaign", "--trials", "50", "--out", str(run)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (run / "trials" / "trial_001.npz").exists():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    s = RunFolder(run).read_summary()
    assert s["status"] == "interrupted" and "--resume" in s["stop_reason"]
    assert len(s["trials"]) == len(RunFolder(run).completed_trials()) >= 2
    assert "status: interrupted" in out


def test_an_aborted_trial_ends_the_campaign_and_is_not_learned_from(tmp_path, monkeypatch):
    import hil.campaign.learn as hc

    class Kicking(hc.EmulatorRunner):
        """The real emulator, with trial 1's feedforward scaled so the beam leaves its stroke."""

        def run_trial(self, u_ff):
            return super().run_trial(u_ff * (2000.0 if self.trial_index == 1 else 1.0))

    monkeypatch.setattr(hc, "EmulatorRunner", Kicking)
    s = run_campaign(resolve_scenario(None, {"trials": 5}), tmp_path / "abort", figures=False)
    assert s["status"] == "aborted" and "stroke exceeded" in s["stop_reason"]
    assert [t["aborted"] for t in s["trials"]] == [False, True]
    rf = RunFolder(tmp_path / "abort")
    assert rf.completed_trials() == [0, 1]
    t1 = rf.read_trial(1)
    np.testing.assert_array_equal(t1["theta_next"], t1["theta"])  # nothing learned
    assert np.isnan(t1["e"][-1]).all() and np.isfinite(t1["e"][0]).all()
    assert s["trials"][1]["rms_ek"]["y"] is not None  # the samples before the abort count
