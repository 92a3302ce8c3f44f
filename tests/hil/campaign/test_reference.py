"""Every axis can move: per-axis moves, the old rz_distance, a user's sampled reference, the stroke and
current check before anything runs (issue 29)."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.campaign.reference import (BadReference, SampledTrajectory, check_feasible, point_to_point_reference,
                                    read_reference_file, sampled_reference)
from hil.campaign.scenario import ScenarioError, parse_scenario, resolve
from hil.campaign.setup import default_reference
from hil.cli.main import main as hil_main
from hil.model.machine import load_machine
from support import ROOT

XY = str(ROOT / "tests" / "machines" / "xy_stage")
XYZ = str(ROOT / "tests" / "machines" / "uvw_stage")


def test_one_value_or_one_per_axis_or_a_table_per_axis_name():
    sc = resolve(None, {"machine": XY, "reference.distance": 0.02})
    assert sc.reference.distance == (0.02, 0.0) and sc.reference.v_max == (0.25, 0.25)  # one number: the first axis
    sc = resolve(None, {"machine": XY, "reference.distance": [0.02, -0.01], "reference.a_max": [5.0, 2.0]})
    assert sc.reference.distance == (0.02, -0.01) and sc.reference.a_max == (5.0, 2.0)
    sc = parse_scenario({"machine": XY, "reference": {"distance": [0.02, 0.02], "y": {"distance": 0.01, "v_max": 0.1}}})
    assert sc.reference.distance == (0.02, 0.01) and sc.reference.v_max == (0.25, 0.1)
    assert parse_scenario(sc.to_dict()) == sc  # the JSON form reads back equal
    with pytest.raises(ScenarioError, match=r"reference.distance must be one number or 2 \(one per axis \['x', 'y'\]\)"):
        resolve(None, {"machine": XY, "reference.distance": [0.01, 0.01, 0.01]})
    with pytest.raises(ScenarioError, match=r"unknown scenario key 'reference.z'.*reference.x"):
        parse_scenario({"machine": XY, "reference": {"z": {"distance": 0.01}}})
    with pytest.raises(ScenarioError, match=r"unknown scenario key 'reference.y.speed'"):
        parse_scenario({"machine": XY, "reference": {"y": {"speed": 0.01}}})


def test_a_diagonal_move_is_one_profile_on_both_axes():
    m = load_machine(XY)
    sc = resolve(None, {"machine": XY})  # its machine.toml's default: 50 mm on x and y, same bounds
    ref = sc.reference.build(m)
    t = np.linspace(0, sc.reference.duration, 501)
    r = ref(t)
    np.testing.assert_array_equal(r[:, 0], r[:, 1])
    assert r[-1, 0] == 0.05


def test_the_old_rz_distance_reads_as_the_second_axis_with_the_first_axiss_timing():
    sc = resolve(None, {"reference.rz_distance": 5e-4})
    d, s = sc.reference.distance, 5e-4 / 1e-3
    assert d == (1e-3, 5e-4) and sc.reference.v_max == (1.5e-3, 1.5e-3 * s) and sc.reference.s_max == (2.0, 2.0 * s)
    t = np.linspace(0, 2, 2049)
    old = default_reference(None, rz_distance=5e-4, axes=("y", "rz"))
    np.testing.assert_array_equal(sc.reference.build(load_machine(None))(t), old(t))
    assert "rz_distance" not in sc.to_dict()["reference"]
    with pytest.raises(ScenarioError, match=r"rz_distance \(old spelling\) moves the second axis; machine "
                                            r"'one_axis_stage' has only \['x'\]"):
        resolve(None, {"machine": str(ROOT / "tests/machines/one_axis_stage"), "reference.rz_distance": 1e-4})


def test_the_duration_check_uses_the_machines_own_control_period():
    m = load_machine(XY)
    t_end = resolve(None, {"machine": XY}).reference.build(m).t_end
    ok = t_end + 0.6e-3  # within one of the beam's 7.8 ms periods, but a whole 1 ms period beyond the move
    assert resolve(None, {"machine": XY, "reference.duration": ok}).reference.duration == ok
    with pytest.raises(ScenarioError, match=r"^reference.duration must cover the motion, which ends at"):
        resolve(None, {"machine": XY, "reference.duration": t_end - 2e-3})


def test_a_move_beyond_the_stroke_is_refused_naming_the_sensor():
    with pytest.raises(ScenarioError, match=r"reference.distance must keep every sensor within the machine's stroke "
                                            r"0.1 m; the move takes sensor 'enc_x' to 0.2 m") as e:
        resolve(None, {"machine": XY, "reference.distance": [0.2, 0.0]})
    assert e.value.key == "reference.distance"
    beam = load_machine(None)  # a rotation of the beam: the sensor at the tip reads y + x R_z
    rz = 4e-3
    ref = point_to_point_reference(beam.axis_names, [{"distance": 0.0}, {"distance": rz, "v_max": 1e-2, "a_max": 0.1,
                                                                          "j_max": 1.0, "s_max": 20.0}], t_start=0.1)
    out = check_feasible(beam, ref, 2.0)
    assert out["peak_sensor"] == pytest.approx(float(np.max(np.abs(np.linalg.pinv(beam.Ty) @ [0.0, rz]))), rel=1e-12)


def test_the_current_a_move_needs_is_the_rigid_body_model_s(tmp_path):
    folder = tmp_path / "xy"
    shutil.copytree(XY, folder)
    toml = folder / "machine.toml"
    toml.write_text(toml.read_text().replace("damping = [20.0, 30.0]", "damping = [0.0, 0.0]"))
    m = load_machine(folder)
    a_max = 8.0  # order 2 over 50 mm: the acceleration reaches its bound, u = m a exactly
    ref = point_to_point_reference(m.axis_names, [{"distance": 0.05, "v_max": 0.3, "a_max": a_max}] * 2, t_start=0.02,
                                   order=2)
    out = check_feasible(m, ref, 0.5)
    assert out["peak_current"] == pytest.approx(5.2 * a_max / 20.0, rel=1e-12)  # the y motor moves 5.2 kg
    with pytest.raises(ScenarioError, match=r"current limit 10 A through its rigid-body model; the move needs "
                                            r"10.4 A on actuator 'Fy' at t = 0.02 s"):
        resolve(None, {"machine": str(folder), "reference.a_max": 40.0, "reference.order": 2})


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1e-3, 1e-3), min_size=8, max_size=40))
def test_a_sampled_reference_passes_through_its_samples(values):
    x = np.array([0.0, *values])
    tr = SampledTrajectory(x, 1000.0)
    t = np.arange(x.size) / 1000.0
    np.testing.assert_allclose(tr(t), x, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))
    assert tr(t[-1] + 1.0) == x[-1] and tr.derivative(t[-1] + 1.0, 1) == 0.0


def _smooth_move(n: int, dist: tuple[float, ...]) -> np.ndarray:
    s = np.clip(np.linspace(-0.2, 1.2, n), 0, 1)
    return np.stack([d * (10 * s**3 - 15 * s**4 + 6 * s**5) for d in dist], axis=1)


def test_a_users_reference_from_a_file_or_from_arrays(tmp_path):
    m = load_machine(XY)
    x = _smooth_move(401, (0.02, 0.01))  # 0.4 s at 1 kHz
    np.save(tmp_path / "r.npy", x)
    (tmp_path / "r.csv").write_text("# y first, then x\ny,x\n" + "\n".join(f"{float(b)!r},{float(a)!r}" for a, b in x))
    for f in ("r.npy", "r.csv"):
        np.testing.assert_array_equal(read_reference_file(tmp_path / f, m.axis_names), x)
    sc = resolve(None, {"machine": XY, "reference.file": str(tmp_path / "r.npy")})
    ref = sc.reference.build(m)
    np.testing.assert_allclose(ref(np.arange(401) / 1000.0), x, atol=1e-15)
    fine = sampled_reference(_smooth_move(1601, (0.02, 0.01)), 4000.0, m.axis_names, control_ts=m.control_ts)
    assert fine.t_end == pytest.approx(0.4)


@pytest.mark.parametrize("samples, rate, match", [
    (np.zeros((100, 3)), 1000.0, r"one column per axis \('x', 'y'\); got an array of shape \(100, 3\)"),
    (np.zeros((100, 2)), 1500.0, r"the control rate 1000 Hz or a whole multiple of it; got 1500.0 Hz"),
    (np.zeros((100, 2)), 500.0, r"the control rate 1000 Hz or a whole multiple"),
    (np.full((100, 2), 1e-3), 1000.0, r"must start at rest at 0.*axis 'x' at t = 0"),
    (np.array([[0.0, 0.0]] * 50 + [[np.nan, 0.0]] * 50), 1000.0, r"must be finite; got nan at sample 50 of axis 'x'"),
])
def test_a_users_reference_is_refused_in_one_line(samples, rate, match):
    with pytest.raises(BadReference, match=match):
        sampled_reference(samples, rate, ("x", "y"), control_ts=1e-3)


def test_a_reference_file_beyond_the_stroke_is_refused_before_anything_runs(tmp_path):
    np.save(tmp_path / "far.npy", _smooth_move(401, (0.3, 0.0)))
    with pytest.raises(ScenarioError, match=r"^reference.file must keep every sensor within the machine's stroke"):
        resolve(None, {"machine": XY, "reference.file": str(tmp_path / "far.npy")})
    (tmp_path / "bad.csv").write_text("a,b\n0,0\n")
    with pytest.raises(ScenarioError, match=r"header \['a', 'b'\] must name every axis \['x', 'y'\]"):
        resolve(None, {"machine": XY, "reference.file": str(tmp_path / "bad.csv")})
    with pytest.raises(ScenarioError, match=r"reference.file must be a .csv or .npy file; got .*nope.npy.*no such"):
        resolve(None, {"machine": XY, "reference.file": str(tmp_path / "nope.npy")})


def test_a_campaign_on_a_users_reference_learns_and_a_bad_one_writes_nothing(tmp_path):
    np.save(tmp_path / "r.npy", _smooth_move(401, (0.02, -0.01)))
    run = tmp_path / "run"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", XY, "--reference-file", str(tmp_path / "r.npy"),
                                        "--trials", "3", "--duration", "0.45", "--no-figures", "--out", str(run)])
    assert res.exit_code == 0, res.output
    import json

    trials = json.loads((run / "summary.json").read_text())["trials"]
    for a in ("x", "y"):
        assert trials[-1]["rms_ek"][a] < trials[0]["rms_ek"][a] / 30
    np.save(tmp_path / "far.npy", _smooth_move(401, (0.3, 0.0)))
    bad = tmp_path / "bad"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", XY, "--reference-file", str(tmp_path / "far.npy"),
                                        "--trials", "2", "--no-figures", "--out", str(bad)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "stroke" in res.stderr and not bad.exists()


def test_a_python_caller_gives_arrays(tmp_path):
    from hil.campaign.learn import run_campaign
    from hil.campaign.setup import build

    m = load_machine(XYZ)
    ref = sampled_reference(_smooth_move(301, (0.01, 0.005, -0.002)), 500.0, m.axis_names, control_ts=m.control_ts)
    assert build({"machine": XYZ, "trials": 2}, reference=ref).reference is ref
    out = run_campaign({"machine": XYZ, "trials": 3}, tmp_path / "run", figures=False, reference=ref)
    rms = [t["rms_ek"]["w"] for t in out["trials"]]
    assert len(rms) == 3 and all(math.isfinite(x) for x in rms) and rms[-1] < rms[0] / 30
    far = sampled_reference(_smooth_move(301, (0.2, 0.0, 0.0)), 500.0, m.axis_names, control_ts=m.control_ts)
    with pytest.raises(ScenarioError, match=r"^reference must keep every sensor within the machine's stroke"):
        run_campaign({"machine": XYZ}, tmp_path / "far", figures=False, reference=far)
    assert not (tmp_path / "far").exists()
    with pytest.raises(ScenarioError, match="reference must have the machine's axes"):
        build({"machine": XYZ}, reference=default_reference(axes=("a", "b")))


def test_a_resumed_campaign_whose_reference_file_changed_is_refused(tmp_path):
    """The scenario records the file's content hash: --resume on a changed file is one line, nothing run."""
    ref = tmp_path / "r.npy"
    np.save(ref, _smooth_move(401, (0.02, -0.01)))
    run = tmp_path / "run"
    args = ["campaign", "--machine", XY, "--reference-file", str(ref), "--duration", "0.45", "--no-figures"]
    res = CliRunner().invoke(hil_main, [*args, "--trials", "2", "--out", str(run)])
    assert res.exit_code == 0, res.output
    import hashlib
    import json

    stored = json.loads((run / "scenario.json").read_text())["reference"]
    assert stored["file_sha256"] == "sha256:" + hashlib.sha256(ref.read_bytes()).hexdigest()
    before = sorted(p.name for p in (run / "trials").iterdir())
    np.save(ref, _smooth_move(401, (0.02, -0.011)))  # another move under the same name
    res = CliRunner().invoke(hil_main, ["campaign", "--resume", str(run), "--trials", "3", "--no-figures",
                                        "--trust-machine-code"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.output
    assert "changed since the scenario was recorded" in res.stderr and str(ref) in res.stderr
    assert sorted(p.name for p in (run / "trials").iterdir()) == before
    np.save(ref, _smooth_move(401, (0.02, -0.01)))  # the file restored: the campaign resumes
    res = CliRunner().invoke(hil_main, ["campaign", "--resume", str(run), "--trials", "3", "--no-figures",
                                        "--trust-machine-code"])
    assert res.exit_code == 0, res.output


def test_the_bytes_read_must_be_the_ones_recorded(tmp_path):
    m = load_machine(XY)
    np.save(tmp_path / "r.npy", _smooth_move(401, (0.02, -0.01)))
    with pytest.raises(BadReference, match=r"changed since the scenario was recorded"):
        read_reference_file(tmp_path / "r.npy", m.axis_names, sha256="sha256:" + "0" * 64)
    with pytest.raises(ScenarioError, match=r"reference.file_sha256 must be \"sha256:\" and 64"):
        resolve(None, {"machine": XY, "reference.file": str(tmp_path / "r.npy"), "reference.file_sha256": "abc"})
    with pytest.raises(ScenarioError, match=r"reference.file_sha256 goes with a reference.file"):
        resolve(None, {"machine": XY, "reference.file_sha256": "sha256:" + "0" * 64})
    sc = resolve(None, {"machine": XY})
    assert "file_sha256" not in sc.to_dict()["reference"]  # runs without a file: scenario.json unchanged
