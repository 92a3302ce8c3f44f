"""Campaigns on the emulator: end to end, learning, resume after a kill, bad scenarios, Rerun."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
import rerun.chunk as rrc
from click.testing import CliRunner

from support import HANG, wait_for

from hil.campaign.learn import CampaignError, run_campaign
from hil.campaign.runfolder import RunFolder
from hil.cli.main import main as hil_main
from hil.campaign.scenario import (DEFAULT_SCENARIO, KEYS, Scenario, ScenarioError, merge_overrides, parse_scenario,
                                   resolve, resolve_scenario)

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


# ``hil campaign ARGS`` in a process that stops for good once trial PAUSE's group is written
# (writing the file MARKER): a test kills or interrupts it there, whatever the machine's speed.
PAUSING_CLI = """
import sys, threading
from pathlib import Path
import hil.campaign.runfolder as rfm
from hil.cli.main import main

pause, marker = int(sys.argv[1]), Path(sys.argv[2])
write = rfm.RunFolder.write_trial_group

def patched(self, j, *args, **kw):
    out = write(self, j, *args, **kw)
    if j == pause:
        marker.write_text(str(j))
        threading.Event().wait()  # until a signal ends the process (SIGINT raises here)
    return out

rfm.RunFolder.write_trial_group = patched
main(sys.argv[3:], prog_name="hil")
"""


def _pausing_campaign(pause, marker, args, **kw):
    return subprocess.Popen([sys.executable, "-c", PAUSING_CLI, str(pause), str(marker), "campaign", *args], **kw)


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    trials = 12
    killed = tmp_path / "killed"
    proc = _pausing_campaign(3, tmp_path / "paused", ["--trials", str(trials), "--out", str(killed)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for((tmp_path / "paused").exists, "trial 3 written", proc=proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert RunFolder(killed).completed_trials() == [0, 1, 2, 3]
    out = CliRunner().invoke(hil_main, ["campaign", "--resume", str(killed), "--json"])  # in process: no kill here
    assert out.exit_code == 0, out.stderr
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
    out = CliRunner().invoke(hil_main, ["campaign", "--scenario", str(f), "--out", str(run)])
    assert out.exit_code == 2 and isinstance(out.exception, SystemExit)
    assert key in out.stderr and out.stderr.count("\n") == 1, out.stderr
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
    out = CliRunner().invoke(hil_main, ["compare", str(run), str(other), "--out", str(fig), "--json"])
    assert out.exit_code == 0, out.stderr
    obj = json.loads(out.stdout)
    assert [r["structure"] for r in obj["runs"]] == ["full", "diagonal"]
    assert [r["trials"] for r in obj["runs"]] == [3, 2]
    assert obj["runs"][1]["final_rms_ek"]["rz"] > obj["runs"][0]["final_rms_ek"]["rz"]
    assert fig.stat().st_size > 5000
    bad = CliRunner().invoke(hil_main, ["compare", str(tmp_path)])
    assert bad.exit_code == 4 and "summary.json" in bad.stderr


def test_sigint_stops_cleanly_with_a_resumable_run_folder(tmp_path):
    run = tmp_path / "interrupted"
    proc = _pausing_campaign(1, tmp_path / "paused", ["--trials", "50", "--out", str(run)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for((tmp_path / "paused").exists, "trial 1 written", proc=proc)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    s = RunFolder(run).read_summary()
    assert s["status"] == "interrupted" and "--resume" in s["stop_reason"]
    assert len(s["trials"]) == len(RunFolder(run).completed_trials()) == 2
    assert "status: interrupted" in out


def test_an_aborted_trial_ends_the_campaign_and_is_not_learned_from(tmp_path, monkeypatch):
    import hil.loop.batch as batch

    class Kicking(batch.EmulatorRunner):
        """The real emulator, with trial 1's feedforward scaled so the beam leaves its stroke."""

        def run_trial(self, u_ff):
            return super().run_trial(u_ff * (2000.0 if self.trial_index == 1 else 1.0))

    monkeypatch.setattr(batch, "EmulatorRunner", Kicking)  # the in-process port of Setup.runner
    s = run_campaign(resolve_scenario(None, {"trials": 5}), tmp_path / "abort", figures=False)
    assert s["status"] == "aborted" and "stroke exceeded" in s["stop_reason"]
    assert [t["aborted"] for t in s["trials"]] == [False, True]
    rf = RunFolder(tmp_path / "abort")
    assert rf.completed_trials() == [0, 1]
    t1 = rf.read_trial(1)
    np.testing.assert_array_equal(t1["theta_next"], t1["theta"])  # nothing learned
    assert np.isnan(t1["e"][-1]).all() and np.isfinite(t1["e"][0]).all()
    assert s["trials"][1]["rms_ek"]["y"] is not None  # the samples before the abort count


# ----------------------------------------------------------------------------- the typed scenario

_VALID = {  # a strategy of valid values per scalar key (the table's checks accept them)
    "trials": st.integers(1, 50), "structure": st.sampled_from(["diagonal", "full"]),
    "differentiator": st.sampled_from(["multirate", "backward"]), "initial": st.sampled_from(["zero", "model"]),
    "weights.W_e": st.one_of(st.floats(1e-3, 1e3), st.lists(st.floats(1e-3, 1e3), min_size=2, max_size=2)),
    "weights.W_ff": st.one_of(st.just(0.0), st.floats(1e-3, 1e3)),
    "reference.distance": st.one_of(st.floats(-1e-3, -1e-6), st.floats(1e-6, 1e-3)),
    "sensor.noise": st.floats(0.0, 1e-6), "sensor.delay_ticks": st.integers(0, 1024), "seed": st.integers(0, 2**32 - 1),
    "profile": st.sampled_from(["ideal", "experiment"]), "machine": st.just("flexible_beam"),
    "effects.floor": st.booleans(), "plant.youngs_modulus": st.floats(5e10, 4e11),
}


@settings(max_examples=40, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(_VALID)), st.none(), max_size=len(_VALID)).flatmap(
    lambda d: st.fixed_dictionaries({k: _VALID[k] for k in d})))
def test_a_scenario_is_parsed_once_and_its_json_form_reads_back_equal(overrides):
    sc = resolve(None, overrides)
    assert isinstance(sc, Scenario) and parse_scenario(sc.to_dict()) == sc and parse_scenario(sc) is sc
    d = sc.to_dict()
    assert list(d) == list(DEFAULT_SCENARIO) and json.loads(json.dumps(d)) == d
    for key, val in overrides.items():  # every dotted key lands where the file layout puts it
        table, _, sub = key.partition(".")
        got = d[table][sub] if sub else d[table]
        assert got == (list(map(float, val)) if isinstance(val, list) else val), key
    with pytest.raises(AttributeError):
        sc.trials = 3  # frozen


def test_the_defaults_table_is_the_paper_and_every_key_checks_its_default():
    from hil.model.machine import DEFAULT_MACHINE
    from sdff import defaults

    d = DEFAULT_SCENARIO
    assert d["machine"] == DEFAULT_MACHINE
    assert d["trials"] == defaults.N_TRIALS and d["sensor"]["quantization"] == defaults.SENSOR_RESOLUTION
    assert d["reference"]["duration"] == defaults.TRIAL_DURATION and d["machine"] == "flexible_beam"
    assert resolve().to_dict() == d
    for k in KEYS:
        assert k.check(k.key, k.default) == k.default, k.key
    with pytest.raises(ScenarioError, match=r"^weights must be a table; got weights=3$"):
        merge_overrides({"weights": 3}, {"weights.W_e": 1.0})


def test_a_run_folder_written_before_machine_existed_resumes(tmp_path):
    """The JSON layout is kept: an old scenario.json (no ``machine``) reads as the default machine."""
    run = tmp_path / "old"
    run_campaign(resolve_scenario(None, {"trials": 1}), run, figures=False)
    rf = RunFolder(run)
    old = {k: v for k, v in rf.read_scenario().items() if k != "machine"}
    rf.write_scenario(old)
    rf.write_manifest(old)  # as the folder was created then
    s = run_campaign(None, run, resume=True, trials=2, figures=False)
    assert s["status"] == "completed" and len(s["trials"]) == 2 and s["scenario"]["machine"] == "flexible_beam"


def test_build_gives_the_setup_of_the_scenario():
    from hil.campaign.setup import build
    from sdff.learning import Learner
    from sdff.lifted_ilc import LiftedILC

    setup = build(resolve(None, {"initial": "model", "machine": "flexible_beam"}))
    assert setup.machine.name == "flexible_beam" and isinstance(setup.learner, Learner) and setup.plant is None
    assert setup.machine is setup.trial.emulator.machine
    np.testing.assert_array_equal(setup.theta0, setup.learner.check_parameters(setup.theta0))
    assert setup.learner.N == setup.trial.n_samples and setup.controller is setup.trial.feedback.K
    lifted = build({"learner": "lifted", "weights": {"W_dff": 1e-6}, "initial": "model"})
    assert isinstance(lifted.learner, LiftedILC) and lifted.theta0.shape == (lifted.trial.n_samples, 2)
    np.testing.assert_array_equal(lifted.theta0, lifted.trial.Psi @ setup.theta0)
