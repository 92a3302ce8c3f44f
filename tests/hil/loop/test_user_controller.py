"""Your own feedback controller (hil.loop.controller.user_feedback): accepted, refused for instability, for shapes."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
from click.testing import CliRunner

from hil.campaign.scenario import ScenarioError, parse_scenario
from hil.cli.main import main
from hil.linear.control_design import machine_feedback
from hil.loop.controller import ControllerRefused, discretise_controller, load_controller, user_feedback
from hil.model.machine import load_machine

LIBRARY = ("flexible_beam", "h_gantry", "mass_damper_spring", "two_mass")


def lead(mass: float, crossover_hz: float = 5.0, ratio: float = 3.0) -> control.TransferFunction:
    """A lead filter loop-shaped on the rigid body 1 / (m s^2): |K G| = 1 at the crossover, its phase peak there."""
    s = control.tf("s")
    wc = 2 * np.pi * crossover_hz
    return mass * wc**2 / ratio * (s / (wc / ratio) + 1) / (s / (wc * ratio) + 1)


def test_loop_shaped_lead_is_accepted_with_its_crossover_and_margin():
    mach = load_machine("two_mass")
    fb = user_feedback(lead(4e-4), mach)
    assert fb.ok and fb.check.spectral_radius < 1.0
    assert fb.K.dt == mach.control_ts  # continuous -> ZOH at the control rate
    # the closed loop of the ZOH-discretised machine model, recomputed independently
    Gd = control.c2d(mach.linear(), mach.control_ts, "zoh")
    cl = control.feedback(Gd, control.c2d(control.ss(lead(4e-4)), mach.control_ts, "zoh"))
    assert np.max(np.abs(np.linalg.eigvals(cl.A))) == pytest.approx(fb.check.spectral_radius, rel=1e-9)
    # a lead of ratio 3 at the crossover of a double integrator keeps |S| below 6 dB
    assert fb.check.max_sensitivity_db[0] < 6.0
    json.dumps(fb.as_dict(), allow_nan=False)


def test_the_machines_own_feedback_passes_the_same_check():
    for name in LIBRARY:
        mach = load_machine(name)
        assert user_feedback(machine_feedback(mach).K, mach).ok, name


def test_positive_feedback_is_refused_naming_the_unstable_poles():
    mach = load_machine("two_mass")
    with pytest.raises(ControllerRefused) as exc:
        user_feedback(-lead(4e-4), mach)
    msg = str(exc.value)
    assert "does not stabilise machine 'two_mass'" in msg and "outside the unit circle" in msg
    assert "|z|=" in msg and "\n" not in msg
    # the poles it names are the loop's: the largest magnitude printed is the spectral radius
    Gd = control.c2d(mach.linear(), mach.control_ts, "zoh")
    Kd = control.c2d(control.ss(-lead(4e-4)), mach.control_ts, "zoh")
    rho = np.max(np.abs(np.linalg.eigvals(control.feedback(Gd, Kd).A)))
    assert f"spectral radius {rho:.6g}" in msg


@pytest.mark.parametrize("name", LIBRARY)
def test_a_controller_of_the_wrong_size_is_refused_naming_the_shapes(name):
    mach = load_machine(name)
    p = mach.n_axes + 1
    K = control.ss(np.zeros((1, 1)), np.zeros((1, p)), np.zeros((p, 1)), np.eye(p), mach.control_ts)
    with pytest.raises(ControllerRefused, match=rf"must have {mach.n_axes} output\(s\) x {mach.n_axes} input\(s\).*"
                                                rf"got {p} output\(s\) x {p} input\(s\)"):
        user_feedback(K, mach)


def test_a_discrete_controller_at_another_rate_or_without_a_rate_is_refused():
    mach = load_machine("mass_damper_spring")
    K = control.c2d(control.ss(lead(4e-4)), mach.control_ts / 2, "zoh")
    with pytest.raises(ControllerRefused, match="control rate"):
        discretise_controller(K, mach)
    with pytest.raises(ControllerRefused, match="unspecified"):
        discretise_controller(control.ss([], [], [], [[1.0]], True), mach)
    with pytest.raises(ControllerRefused, match="StateSpace or TransferFunction"):
        discretise_controller("K", mach)
    with pytest.raises(ControllerRefused, match="must be proper"):
        discretise_controller(1 + control.tf("s"), mach)  # a PD without its filter
    Kd = control.c2d(control.ss(lead(4e-4)), mach.control_ts, "zoh")
    assert np.allclose(discretise_controller(Kd, mach).A, Kd.A)


def _save(path, K, dt=None):
    K = control.ss(K)
    extra = {} if dt is None else {"dt": dt}
    np.savez(path, A=K.A, B=K.B, C=K.C, D=K.D, **extra)


def test_scenario_controller_file_is_checked_at_parse_time(tmp_path):
    _save(tmp_path / "good.npz", lead(4e-4), dt=0.0)
    _save(tmp_path / "bad.npz", -lead(4e-4), dt=0.0)
    sc = parse_scenario({"machine": "two_mass", "controller": str(tmp_path / "good.npz")})
    assert sc.to_dict()["controller"] == str((tmp_path / "good.npz").resolve())
    with pytest.raises(ScenarioError) as exc:
        parse_scenario({"machine": "two_mass", "controller": str(tmp_path / "bad.npz")})
    assert exc.value.key == "controller" and "does not stabilise" in str(exc.value)
    with pytest.raises(ScenarioError, match="must hold arrays A, B, C, D"):
        np.savez(tmp_path / "partial.npz", A=np.zeros((1, 1)))
        parse_scenario({"machine": "two_mass", "controller": str(tmp_path / "partial.npz")})
    # without a controller key the scenario is as before (its scenario.json has no controller)
    assert "controller" not in parse_scenario({}).to_dict()


def test_controller_hook_file(tmp_path):
    (tmp_path / "mine.py").write_text(
        "import control\n"
        "def K(machine):\n"
        "    return control.tf([machine.control_ts * 0 + 1e-2, 1e-3], [1e-3, 1])\n")
    K = load_controller("mine.py:K", "two_mass", base=tmp_path)
    assert K.ninputs == K.noutputs == 1
    with pytest.raises(ControllerRefused, match="no file"):
        load_controller("absent.py:K", "two_mass", base=tmp_path)
    with pytest.raises(ControllerRefused, match="failed: AttributeError"):
        load_controller("mine.py:nothing", "two_mass", base=tmp_path)


def test_cli_refuses_an_unstable_controller_in_one_line_before_writing(tmp_path):
    _save(tmp_path / "bad.npz", -lead(4e-4), dt=0.0)
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["campaign", "--machine", "two_mass", "--controller", str(tmp_path / "bad.npz"),
                                    "--trials", "1", "--out", str(out), "--no-figures"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "does not stabilise machine 'two_mass'" in lines[0], res.output
    assert not out.exists()


def test_cli_campaign_runs_with_an_accepted_controller(tmp_path):
    _save(tmp_path / "good.npz", lead(4e-4), dt=0.0)
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["campaign", "--machine", "two_mass", "--controller", str(tmp_path / "good.npz"),
                                    "--trials", "2", "--out", str(out), "--no-figures", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["feedback"]["design"] == "user"
    assert summary["feedback"]["source"] == str((tmp_path / "good.npz").resolve())


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(gain=st.floats(-3.0, 30.0).filter(lambda g: abs(g) > 1e-3), ratio=st.floats(1.5, 6.0), crossover=st.floats(0.5, 40.0))
def test_accepted_exactly_when_the_closed_loop_poles_are_inside_the_unit_circle(gain, ratio, crossover):
    mach = load_machine("two_mass")
    K = gain * lead(4e-4, crossover, ratio)
    Ts = mach.control_ts
    G = control.c2d(control.ss(mach.linear()), Ts, "zoh")
    Kd = control.c2d(control.ss(K), Ts, "zoh")
    Ad, Bd, Cd = (np.asarray(M) for M in (G.A, G.B, G.C))
    Ak, Bk, Ck, Dk = (np.asarray(M) for M in (Kd.A, Kd.B, Kd.C, Kd.D))
    assert not np.asarray(G.D).any()  # a strictly proper plant: u = K (r - C x) closes without an algebraic loop
    A_cl = np.block([[Ad - Bd @ Dk @ Cd, Bd @ Ck], [-Bk @ Cd, Ak]])
    rho = np.max(np.abs(np.linalg.eigvals(A_cl)))
    if abs(rho - 1.0) < 1e-9:
        return  # on the boundary: either answer is a rounding
    if rho < 1.0:
        assert user_feedback(K, mach).check.spectral_radius == pytest.approx(rho, rel=1e-9)
    else:
        with pytest.raises(ControllerRefused, match=f"spectral radius {rho:.6g}"):
            user_feedback(K, mach)


def test_a_controller_hook_from_a_run_folder_needs_trust(tmp_path, monkeypatch):
    from hil.campaign.learn import CampaignError, run_campaign

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.py").write_text(
        "import numpy as np, control\n"
        "def K(machine):\n"
        "    s = control.tf('s'); wc = 2 * np.pi * 5\n"
        "    return 4e-4 * wc**2 / 3 * (1 + s / (wc / 3)) / (1 + s / (wc * 3))\n")
    sc = parse_scenario({"machine": "two_mass", "trials": 1, "controller": "mine.py:K"})  # yours: it runs
    run_campaign(sc, tmp_path / "run", figures=False)
    with pytest.raises(CampaignError, match="controller hook .*mine.py:K.*--trust-machine-code"):
        run_campaign(None, tmp_path / "run", resume=True, trials=2, figures=False)
    out = run_campaign(None, tmp_path / "run", resume=True, trials=2, figures=False, trust_machine_code=True)
    assert out["feedback"]["design"] == "user" and len(out["trials"]) == 2
    # a .npz holds arrays only: resumed without the flag
    _save(tmp_path / "k.npz", lead(4e-4), dt=0.0)
    run_campaign(parse_scenario({"machine": "two_mass", "trials": 1, "controller": "k.npz"}), tmp_path / "npz",
                 figures=False)
    assert len(run_campaign(None, tmp_path / "npz", resume=True, trials=2, figures=False)["trials"]) == 2
