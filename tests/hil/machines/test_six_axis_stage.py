"""The six-axis test stage (tests/machines/six_axis_stage): its linear model is exact at rest, its modes are the
closed forms sqrt(k / m) of its MJCF, and every axis moves in its default trial."""

from __future__ import annotations

import numpy as np
import pytest

from hil.linear.machine_model import modes, mujoco_decoupled_model
from hil.model.machine import load_machine
from support import ROOT

STAGE = ROOT / "tests" / "machines" / "six_axis_stage"
#: (moved mass or inertia, damping, stiffness) per joint, read off stage6.xml by hand (README's table).
JOINTS = ((10.0, 100.0, 25000.0), (6.0, 60.0, 24000.0), (3.0, 30.0, 27000.0),
          (3.5e-3, 0.07, 56.0), (1.5e-3, 0.03, 54.0), (5e-4, 0.02, 32.0))


def test_the_modes_of_mujoco_and_of_the_linear_model_are_the_closed_forms():
    m = load_machine(STAGE)
    assert (m.n_axes, m.axis_names, m.tick, m.control_ts) == (6, ("x", "y", "z", "a", "b", "c"), 1 / 3000, 1 / 500)
    closed = sorted((np.sqrt(k / mm) / (2 * np.pi), c / (2 * np.sqrt(k * mm))) for mm, c, k in JOINTS)
    hz, zeta = np.array([f for f, _ in closed]), np.array([z for _, z in closed])
    for G in (mujoco_decoupled_model(m), m.linear()):
        f, z = modes(G)
        np.testing.assert_allclose(f, hz, rtol=1e-9)
        np.testing.assert_allclose(z, zeta, rtol=1e-9)


def test_the_mass_matrix_at_rest_is_diagonal_with_the_moved_masses():
    import mujoco

    model = load_machine(STAGE).load_mujoco()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    M = np.zeros((6, 6))
    mujoco.mj_fullM(model, data, M)
    np.testing.assert_allclose(M, np.diag([j[0] for j in JOINTS]), rtol=1e-12, atol=1e-15)


def test_the_default_trial_moves_every_axis():
    from hil.campaign.scenario import resolve

    sc = resolve(None, {"machine": str(STAGE)})
    assert len(sc.reference.distance) == 6 and all(d != 0 for d in sc.reference.distance)
    assert pytest.approx(sc.reference.distance) == [2e-3, -1.5e-3, 1e-3, 2e-3, -1.5e-3, 1e-3]


def test_each_resonance_is_read_on_its_own_axis():
    """Modes 30.2 Hz (b) and 40.3 Hz (c) lie close: in the +-10 % band of c's mode, b's flank rises as high over
    its median as c's own peak. The axis of a mode is the one where it peaks inside the band (before: the
    highest peak over the median, b's flank: the resonance was read on the wrong axis and not found)."""
    import control

    from hil.linear.machine_model import frequency_response
    from hil.linear.validate_machine import resonance_peaks

    m = load_machine(STAGE)
    f = np.arange(1, 189) * 1.25  # the bins of hil validate's default experiment (400 Ts)
    H = frequency_response(control.c2d(m.linear(), m.control_ts, method="zoh"), f)
    hz = [np.sqrt(k / mm) / (2 * np.pi) for mm, _, k in JOINTS]
    peaks = resonance_peaks(f, H, hz)
    assert [p["axis"] for p in peaks] == [4, 5]  # the two modes with five bins in their band: b's and c's
    for p in peaks:
        assert p["measured_hz"] == pytest.approx(hz[p["axis"]], rel=0.02)
