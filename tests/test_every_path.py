"""Every machine through every user path (issue 29, "Checked"): each machine of the library and each test machine
(one, two, three and six axes) goes through ``hil validate --out``, ``hil campaign`` with figures and a Rerun
recording, ``hil compare`` of two runs, ``hil sweep`` (two points), the served plant in lockstep, ``hil fmu export``
and a campaign on that FMU; the same trial gives the same arrays bit for bit in process, batched, served and as an
FMU, and each port passes ``check_port``. Each path ends in exit 0, or in one line where the machine cannot take
the request.

The expensive artefacts (the campaign's run, the sweep, the served process, the FMU) are made once per machine
(module-scoped fixtures, grouped by machine) and shared by the tests that read them; trials are the machines' own
default moves, two per campaign.
"""

from __future__ import annotations

import csv
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hil.cli.main import main as hil_main
from hil.model.machine import MODELS_DIR, load_machine
from hil.plant.io import SensorModel
from support import ROOT, TRIAL_KEYS, served

pytest.importorskip("fmpy")

LIBRARY = sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())
TEST_MACHINES = [str(ROOT / "tests" / "machines" / n)
                 for n in ("one_axis_stage", "xy_stage", "xyz_stage", "uvw_stage", "six_axis_stage")]
MACHINES = LIBRARY + TEST_MACHINES

#: The sensor of every port's trial: quantisation, noise and its seed (the served process and the FMU get the same).
QUANT, NOISE, SEED = 1e-6, 5e-8, 3
SENSOR = SensorModel(resolution=QUANT, noise_std=NOISE, seed=SEED)
N = 48  # samples of the port trial after the move starts: the feedback is acting

def _id(m: str) -> str:
    return Path(m).name


def _cli(*args: str):
    return CliRunner().invoke(hil_main, [str(a) for a in args])


def _ok(res) -> None:
    assert res.exit_code == 0, (res.exit_code, res.output, res.exception)


def _one_line_refusal(res, needle: str) -> None:
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and needle in res.stderr, (res.exit_code, res.output)


@pytest.fixture(autouse=True)
def trusted_machine_code(monkeypatch):
    """The test machines' folders name Python (their linear models); an FMU, a sweep SPEC or a run folder naming
    them runs it only when trusted (hil.model.trust): these tests wrote them."""
    import hil.model.trust as trust

    monkeypatch.setattr(trust, "_TRUST", {**trust._TRUST, "all": True})


@pytest.fixture(scope="module", params=MACHINES, ids=_id)
def machine(request):
    return request.param


@pytest.fixture(scope="module")
def work(machine, tmp_path_factory):
    return tmp_path_factory.mktemp(_id(machine))


@pytest.fixture(scope="module")
def cluster():
    """One Dask cluster of one worker process for every machine's sweep (``hil sweep --scheduler``)."""
    from distributed import LocalCluster

    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(ROOT)  # the worker imports this tree
    try:
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as c:
            yield c.scheduler_address
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


@pytest.fixture(scope="module")
def campaign(machine, work):
    """``hil campaign`` of two trials with its figures and a Rerun recording (the file sink)."""
    import warnings

    run, rrd = work / "run_a", work / "run_a.rrd"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = _cli("campaign", "--machine", machine, "--trials", 2, "--out", run, "--rerun", f"save={rrd}", "--json")
    dropped = [str(w.message) for w in caught if "Converting data" in str(w.message)]
    assert not dropped, dropped  # rerun dropped a value it could not convert (a property's type changed)
    return res, run, rrd


@pytest.fixture(scope="module")
def sweep(machine, work, cluster):
    """``hil sweep`` of two points (two noise seeds) of the machine's default campaign, with its figure."""
    spec = work / "sweep.toml"
    spec.write_text(f'[sweep]\nname = "every"\n[base]\nmachine = {json.dumps(machine)}\ntrials = 2\n'
                    f"sensor.noise = {NOISE}\n[grid]\nseed = [0, 1]\n")
    out = work / "sweep"
    res = _cli("sweep", spec, "--scheduler", cluster, "--out", out, "--no-progress", "--json", "--trust-machine-code")
    return res, out


@pytest.fixture(scope="module")
def fmu(machine, work):
    """``hil fmu export`` of the machine, once: its inputs are the actuators, its outputs the sensors and the axes
    (an axis named like a sensor, as the mass-damper-spring's ``x``, is the output ``x_axis``)."""
    from fmpy import read_model_description

    from hil.fmi.variables import AXIS_SUFFIX

    path = work / f"{_id(machine)}.fmu"
    _ok(_cli("fmu", "export", "--machine", machine, "--out", path))
    m, md = load_machine(machine), read_model_description(str(path))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert inputs == list(m.actuator_names) and outputs >= set(m.sensor_names)
    assert all((a + AXIS_SUFFIX if a in m.sensor_names else a) in outputs for a in m.axis_names), sorted(outputs)
    return path


@pytest.fixture(scope="module")
def server(machine, work):
    """``hil serve --machine M --mode lockstep`` (a subprocess), with the port trials' sensor."""
    with served(work, "--mode", "lockstep", "--machine", machine, "--quantization", str(QUANT), "--noise",
                str(NOISE), "--seed", str(SEED)) as srv:
        yield srv


def test_validate_writes_the_bode_figure_and_the_frf_file(machine, work):
    from hil.linear.validate import load_frf

    out = work / "validate"
    short = ["--period", "1", "--periods", "2"] if machine == "flexible_beam" else ["--periods", "2"]
    res = _cli("validate", "--machine", machine, "--out", out, *short, "--json")
    _ok(res)
    assert (out / "validate_bode.png").stat().st_size > 0
    frd = load_frf(out / "validate_frf.npz")
    m = load_machine(machine)
    assert frd.frdata.shape[:2] == (m.n_axes, m.n_axes) and np.isfinite(frd.frdata).all()
    assert list(frd.output_labels) == list(m.axis_names)
    if machine in TEST_MACHINES:  # an exact linear model (each folder's README): MuJoCo's modes are its modes
        out = json.loads(res.stdout)
        modes = out["modes"]
        np.testing.assert_allclose(modes["mujoco"]["hz"], modes["linear_model"]["hz"], rtol=1e-9)
        np.testing.assert_allclose(modes["mujoco"]["zeta"], modes["linear_model"]["zeta"], rtol=1e-9)
        # each mode with bins around it is found in the data, on its own axis: a damped mode's peak of
        # f^2 |G| on a grid of bins lies within 2 % of its natural frequency (zeta <= 0.1 here)
        for peak in out["resonances"]:
            assert peak["measured_hz"] is not None and abs(peak["rel_diff"]) < 0.02, out["resonances"]


def test_campaign_with_figures_and_a_rerun_recording_of_every_axis(machine, campaign):
    import rerun.chunk as rrc

    res, run, rrd = campaign
    _ok(res)
    m = load_machine(machine)
    summary = json.loads(res.stdout)
    assert len(summary["trials"]) == 2
    for fig in ("errors.png", "rms.png", "parameters.png"):
        assert (run / "figures" / fig).stat().st_size > 0, fig
    names: dict[str, list] = {}  # entity path -> the series names of its static style
    for ch in rrc.RrdReader(rrd).store().stream():
        rb = ch.to_record_batch()
        names.setdefault(ch.entity_path, [])
        if "SeriesLines:names" in rb.schema.names or "SeriesPoints:names" in rb.schema.names:
            col = "SeriesLines:names" if "SeriesLines:names" in rb.schema.names else "SeriesPoints:names"
            names[ch.entity_path] += [str(v) for v in rb.column(col).to_pylist()]
    tick_hz, ctrl_hz = f"{1 / m.tick:.6g} Hz", f"{1 / m.control_ts:.6g} Hz"
    for axis in m.axis_names:  # every axis's errors, labelled with the machine's own rates
        assert f"/errors/{axis}/e_k" in names and f"/errors/{axis}/e_t" in names, (axis, sorted(names)[:20])
        assert any(tick_hz in n for n in names[f"/errors/{axis}/e_t"]), names[f"/errors/{axis}/e_t"]
        assert any(ctrl_hz in n for n in names[f"/errors/{axis}/e_k"]), names[f"/errors/{axis}/e_k"]


def test_sweep_of_two_points_with_its_figure(machine, sweep):
    res, out = sweep
    _ok(res)
    assert (out / "sweep.png").stat().st_size > 0
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["status"] for r in rows] == ["completed", "completed"], rows
    assert all(f"final_rms_ek_{a}" in rows[0] for a in load_machine(machine).axis_names), list(rows[0])


def test_compare_of_two_runs(machine, campaign, sweep, work):
    _ok(campaign[0])
    _ok(sweep[0])
    point = sorted(p for p in (sweep[1] / "points").iterdir() if (p / "summary.json").is_file())[0]
    out = work / "compare.png"
    res = _cli("compare", campaign[1], point, "--out", out, "--json")
    _ok(res)
    assert out.stat().st_size > 0
    assert out.with_name("compare_errors.png").stat().st_size > 0


def test_a_campaign_on_the_served_plant_in_lockstep(machine, server, work):
    res = _cli("campaign", "--machine", machine, "--plant", server.address, "--trials", 2, "--no-figures",
               "--quantization", QUANT, "--noise", NOISE, "--seed", SEED, "--out", work / "run_served")
    _ok(res)


def test_a_campaign_on_the_machine_s_fmu(machine, fmu, work):
    res = _cli("campaign", "--machine", machine, "--plant", f"fmi://{fmu}", "--trials", 2, "--no-figures",
               "--out", work / "run_fmu", "--trust-machine-code")
    _ok(res)


@pytest.fixture(scope="module")
def batch():
    from hil.loop import BatchedRunner

    with BatchedRunner(1, backend="process") as b:
        yield b


def _port_trial_inputs(machine: str):
    from hil.campaign.setup import TrialSetup, nominal_theta
    from hil.loop import ControllerBlock

    mach = load_machine(machine)
    ref = {k: float(v) for k, v in mach.reference.items() if k in ("duration", "t_start")}
    s = TrialSetup.build(machine=mach, **ref)
    cb = ControllerBlock(s.feedback.K, mach)
    r_all = cb.reference_samples(s.reference, s.n_samples)[0]
    n = min(int(np.flatnonzero(np.abs(r_all).max(axis=1) > 0)[0]) + N, s.n_samples)  # N samples into the move
    r, rf = cb.reference_samples(s.reference, n)
    u = s.structure.feedforward(s.Psi, nominal_theta(s.structure, mach))[:n]
    return mach, s, cb, r, rf, u


def test_the_same_trial_gives_the_same_arrays_through_every_port(machine, batch, server, fmu):
    """In process, batched, served (the ``hil serve`` process) and the FMU: the same arrays bit for bit, and
    every port passes the port contract's conformance check."""
    from hil.fmi.port import FmiPort
    from hil.loop import ControllerBlock, TrialJob, run_trial
    from hil.loop.conformance import check_port
    from hil.loop.ports import CorePort, PlantPort
    from hil.loop.transports import open_port
    from hil.plant import PlantCore

    mach, s, cb, r, rf, u = _port_trial_inputs(machine)
    trials = {"in-process": run_trial(PlantCore(machine=mach, sensor=SENSOR), cb, r, rf, u, trial_index=5)}
    check_port(CorePort(PlantCore(machine=mach, sensor=SENSOR)))
    trials["batched"] = batch.run([TrialJob(PlantCore(machine=mach, sensor=SENSOR),
                                            ControllerBlock(s.feedback.K, mach), r, rf, u, trial_index=5)])[0]
    port = open_port(server.address, timeout=5.0, machine=mach, sensor=SENSOR)
    try:
        assert isinstance(port, PlantPort)
        trials["served"] = run_trial(port, cb, r, rf, u, trial_index=5)
        check_port(port)
    finally:
        port.close()
    with FmiPort(fmu, parameters={"quantization": QUANT, "noise": NOISE, "seed": SEED}) as port:
        assert isinstance(port, PlantPort)
        trials["fmu"] = run_trial(port, cb, r, rf, u, trial_index=5)
        check_port(port)
    ref = trials["in-process"]
    assert np.isfinite(ref.e_fine).all() and not ref.aborted
    assert np.abs(ref.y_fine).max() > 0  # the machine moved: the comparison is not of zeros
    for name, tr in trials.items():
        for key in TRIAL_KEYS:
            np.testing.assert_array_equal(getattr(tr, key), getattr(ref, key), err_msg=f"{mach.name} {name}: {key}")


def test_the_machine_list_is_every_machine():
    """The matrix covers the library and one test machine of each size the project promises (1, 2, 3, 6 axes)."""
    assert {load_machine(m).n_axes for m in TEST_MACHINES} == {1, 2, 3, 6}
    assert set(LIBRARY) >= {"flexible_beam", "mass_damper_spring", "two_mass", "h_gantry"}
    assert all(re.fullmatch(r"[a-z0-9_]+", _id(m)) for m in MACHINES)


def test_findings_of_the_sweep_run_or_are_refused_in_one_line(machine, sweep):
    """The findings (6.4, 6.5) are the paper's: of the beam's axes, over a sweep of the structures and
    differentiators. A sweep of noise seeds has none, which ``hil findings`` says in one line (exit 2): for the beam
    the variants it lacks, for another machine that the findings are the beam's; nothing on stdout."""
    _ok(sweep[0])
    res = _cli("findings", sweep[1], "--last", 1, "--json")
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, (res.exit_code, res.output)
    assert not res.stdout
