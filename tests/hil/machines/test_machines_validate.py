"""Validation of the section-4 machines from their description: modes and the measured FRF vs closed forms."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.linear.validate_machine import _flank_intersection, resonance_peaks, validate_machine


@pytest.fixture(scope="module")
def two_mass():
    return validate_machine("two_mass")


def test_two_mass_resonance_against_the_closed_form(two_mass):
    """G4's mode sqrt(k (m1 + m2) / (m1 m2)): MuJoCo's linearisation and eq. (29) to 1e-9, the emulator's measured
    FRF within 0.1 % (bins every 0.5 Hz, the flanks of 1/|G| intersected)."""
    closed = np.sqrt(20.0 * 4e-4 / (2e-4 * 2e-4)) / (2 * np.pi)
    assert two_mass["modes"]["mujoco"]["hz"] == pytest.approx([closed], rel=1e-9)
    assert two_mass["modes"]["linear_model"]["hz"] == pytest.approx([closed], rel=1e-12)
    (res,) = two_mass["resonances"]
    assert res["measured_hz"] == pytest.approx(closed, rel=1e-3)
    assert abs(res["measured_hz"] - closed) < 0.25  # better than half a bin
    frf = two_mass["frf"]
    assert frf["max_rel_error_below_0.8_first_mode"]["frf_vs_linear_model"] < 5e-3
    assert frf["max_rel_error_below_0.8_first_mode"]["mujoco_linearization_vs_linear_model"] < 1e-9
    assert two_mass["feedback"]["full_plant"]["stable"]
    json.dumps(two_mass, allow_nan=False)


def test_g2_frf_equals_eq_26():
    res = validate_machine("mass_damper_spring", periods=2)
    assert res["modes"]["linear_model"]["hz"] == [] and res["resonances"] == []  # critically damped
    # RK4 at one step per 0.5 ms tick (scripts/accuracy_study.py's choice for G2) errs by 4.6e-6 here;
    # the error is fourth order in the step (it was below 1e-6 at 1/8000 s), Euler's would be ~1e-2
    assert res["frf"]["max_rel_error"]["frf_vs_linear_model"] < 1e-5
    json.dumps(res, allow_nan=False)


def test_flank_intersection_is_exact_for_an_undamped_mode():
    """1/|G| of an undamped mode is |f^2 - f_r^2| times a smooth factor: the intersection of the two flanks
    lands on f_r to second order in the bin spacing."""
    f = np.arange(60.0, 80.0, 0.5)
    fr = 71.176
    inv = np.abs(f**2 - fr**2) / fr**2
    k = int(np.argmin(inv))
    assert _flank_intersection(f, inv, k) == pytest.approx(fr, abs=5e-3)
    G = (1.0 / inv)[:, None, None] / f[:, None, None] ** 2
    (peak,) = resonance_peaks(f, G.astype(complex), [fr])
    assert peak["measured_hz"] == pytest.approx(fr, abs=0.05)
    assert resonance_peaks(f, G.astype(complex), [100.0]) == []  # no bins around it


def test_validate_out_writes_the_bode_figure_and_the_frf_of_any_machine(tmp_path):
    """Before: --machine with --out refused for every machine but the beam. Now the FRF file round-trips
    with the machine's names, and the figure's frequency axis reaches the tick's Nyquist frequency."""
    from click.testing import CliRunner

    import hil.cli.main
    from hil.linear.validate import load_frf
    from hil.model.machine import load_machine

    res = CliRunner().invoke(hil.cli.main.main, ["validate", "--machine", "mass_damper_spring", "--periods", "2",
                                                 "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.stderr
    obj = json.loads(res.stdout)
    assert obj["figure"] == str(tmp_path / "validate_bode.png") and (tmp_path / "validate_bode.png").stat().st_size
    frf = load_frf(obj["frf_file"])
    mach = load_machine("mass_damper_spring")
    assert list(frf.output_labels) == list(mach.axis_names) and list(frf.input_labels) == list(mach.input_names)
    assert frf.frdata.shape[:2] == (1, 1) and frf.dt == pytest.approx(mach.control_ts)


def test_the_bode_figure_draws_the_models_up_to_the_ticks_nyquist(tmp_path, monkeypatch):
    import matplotlib.axes

    top = []
    orig = matplotlib.axes.Axes.loglog
    monkeypatch.setattr(matplotlib.axes.Axes, "loglog", lambda self, f, *a, **k: top.append(float(np.max(f)))
                        or orig(self, f, *a, **k))
    res = validate_machine("mass_damper_spring", periods=2, out_dir=tmp_path)
    from hil.model.machine import load_machine

    mach = load_machine("mass_damper_spring")
    assert max(top) == pytest.approx(0.5 / mach.tick) and res["frf"]["f_range_hz"][1] < 0.5 / mach.control_ts


def test_the_bode_figure_says_a_coupling_neither_model_has_in_words(tmp_path, monkeypatch):
    """A decoupled machine's off-diagonal pairs: both models exactly 0, the data 0 or round-off. Before, those
    panels were drawn on log axes (an empty panel and matplotlib's 'cannot be log-scaled' warning, or round-off
    scatter at 1e-20 that reads as a coupling); now each says so in words and only the diagonal is drawn."""
    import warnings

    import control
    import matplotlib.axes

    from hil.linear.machine_model import frequency_response
    from hil.linear.validate_machine import ROUND_OFF, bode_figure
    from hil.model.machine import load_machine
    from support import ROOT

    mach = load_machine(ROOT / "tests" / "machines" / "xy_stage")
    G_lm = mach.linear()
    f = np.linspace(5.0, 450.0, 90)
    H = frequency_response(control.c2d(G_lm, mach.control_ts, method="zoh"), f)
    data = H.copy()
    data[:, 1, 0] = 0.0  # exactly 0
    data[:, 0, 1] = 1e-3 * ROUND_OFF * np.abs(H[:, 1, 1]).max()  # round-off
    texts = []
    monkeypatch.setattr(matplotlib.axes.Axes, "text", lambda self, x, y, s, *a, **k: texts.append(s))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bode_figure(tmp_path / "b.png", mach, f, data, H, H, G_lm, G_lm, Ts=mach.control_ts, tick=mach.tick)
    assert sorted(texts) == sorted(["no coupling in either model\nFRF data exactly 0",
                                    f"no coupling in either model\nFRF data at round-off: max "
                                    f"{np.abs(data[:, 0, 1]).max():.1e},\nbelow {ROUND_OFF:g} x the largest "
                                    "response to F_y"])
    assert (tmp_path / "b.png").stat().st_size > 0
    data[:, 0, 1] = 1e3 * ROUND_OFF * np.abs(H[:, 1, 1]).max()  # above round-off: a coupling the data show, drawn
    texts.clear()
    bode_figure(tmp_path / "c.png", mach, f, data, H, H, G_lm, G_lm, Ts=mach.control_ts, tick=mach.tick)
    assert texts == ["no coupling in either model\nFRF data exactly 0"]


def test_the_frf_error_of_a_semi_implicit_machine_is_its_integrators_time_step(tmp_path):
    """tests/machines/xyz_stage (implicitfast, 4 physics steps a tick, 32 a control period): the data equal
    MuJoCo's own step lifted to Ts; what separates them from the exact linear model is the integrator's first-order
    error (a lead of about half a physics step, largest near the controller's Nyquist frequency); with RK4 it is
    gone. Not a wrong model, not a validation bug."""
    import shutil

    from hil.linear.validate_machine import validate_machine
    from support import ROOT

    res = validate_machine(ROOT / "tests" / "machines" / "xyz_stage", periods=2)["frf"]["max_rel_error"]
    assert res["mujoco_linearization_vs_linear_model"] < 1e-9  # the linear model is MuJoCo's continuous one
    assert res["frf_vs_integrator_step"] < 1e-6
    assert res["frf_vs_linear_model"] > 0.1  # the time step's error near Nyquist, seen in the data ...
    assert res["integrator_step_vs_linear_model"] == pytest.approx(res["frf_vs_linear_model"], rel=1e-3)  # ... is it
    rk4 = tmp_path / "xyz_rk4"
    shutil.copytree(ROOT / "tests" / "machines" / "xyz_stage", rk4)
    xml = rk4 / "stage.xml"
    xml.write_text(xml.read_text().replace('integrator="implicitfast"', 'integrator="RK4"'))
    res = validate_machine(rk4, periods=2)["frf"]["max_rel_error"]
    assert res["frf_vs_linear_model"] < 1e-4 and res["frf_vs_integrator_step"] < 1e-6
