"""The dual-drive H-gantry: generator, description, modes and interaction against the FE model and closed forms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hil.linear.machine_model import frequency_response, modes, mujoco_decoupled_model
from hil.linear.mujoco_model import mass_matrix, undamped_modes
from hil.model.machine import load_machine
from hil.models.h_gantry.h_gantry_mjcf import GantryParameters, decoupling_matrices, generate_mjcf
from hil.models.h_gantry.h_gantry_linear import natural_frequencies, rigid_body_mass_matrix
from hil.plant.core import PlantCore
from support import ROOT

FOLDER = ROOT / "hil" / "models" / "h_gantry"
X_CS = (-0.075, -0.03, 0.0, 0.045, 0.075)


def _machine(x_c: float = 0.0):
    return load_machine("h_gantry", GantryParameters(x_c=x_c))


def test_committed_mjcf_is_current():
    assert (FOLDER / "h_gantry.xml").read_text() == generate_mjcf(GantryParameters())


def test_description_of_the_nominal_build_matches_the_builder():
    """machine.toml lists the nominal build's decoupling, force constants and limits (x_c = 0)."""
    base, p = load_machine("h_gantry"), GantryParameters()
    Tu, Ty = decoupling_matrices(p)
    np.testing.assert_array_equal(base.Tu, Tu)
    np.testing.assert_array_equal(base.Ty, Ty)
    assert base.force_constants == (p.force_constant,) * 2 and base.current_limit == p.current_limit
    np.testing.assert_allclose(base.feedback["rigid_body"], [p.moving_mass, p.inertia_about(0.0)], rtol=1e-9)
    assert abs(base.feedback["notch_hz"][0] / natural_frequencies(p)[2] - 1) < 0.01
    m = base.load_mujoco()
    assert m.opt.timestep == p.timestep and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert base.ticks_per_sample == 4 and round(base.tick / m.opt.timestep) == 1  # one RK4 step per tick


@pytest.mark.parametrize("x_c", [-0.075, 0.0, 0.075])
def test_machine_steps_without_warnings(x_c):
    """Smoke test: 0.1 s of 1 A and 1.02 A in the two motors through the plant core, no warning, no NaN."""
    core = PlantCore(machine=_machine(x_c))
    core.start(0, capacity=800)
    blk = core.hold([1.0, 1.02], 800)
    assert blk.fault is None and np.all(np.isfinite(blk.raw))
    assert [int(w.number) for w in core.data.warning] == [0] * len(core.data.warning)
    # F_y = 20 N/A x 2.02 A, T_z = 0.25 m x 20 N/A x 0.02 A for 0.1 s: (y, yaw) = M_r^-1 (F_y, T_z) t^2 / 2
    # (the rigid body; the flexible modes add < 1 %), read through T_y
    p = core.machine.params
    want = 0.5 * 0.1**2 * np.linalg.solve(rigid_body_mass_matrix(p), [40.4, 0.1])
    np.testing.assert_allclose(core.machine.Ty @ blk.raw[-1], want, rtol=0.01)


def test_parameters_are_checked():
    with pytest.raises(ValueError, match=r"x_c must lie within \+-0.075 m.*got x_c=0.1"):
        GantryParameters(x_c=0.1)
    with pytest.raises(ValueError, match="n_segments must be an odd integer"):
        GantryParameters(n_segments=6)
    with pytest.raises(ValueError, match="slider_mass must be positive"):
        GantryParameters(slider_mass=0.0)
    with pytest.raises(ValueError, match="hinge_armature must be >= 0; got hinge_armature=-1e-05"):
        GantryParameters(hinge_armature=-1e-5)
    with pytest.raises(TypeError, match="params must be a GantryParameters"):
        load_machine("h_gantry", [0.01])
    with pytest.raises(ValueError, match=r"plant.xc is not a parameter of machine 'h_gantry'; expected one of \['plant.x_c'"):
        load_machine("h_gantry", {"xc": 0.01})
    assert load_machine("h_gantry", {"x_c": 0.01}).params == GantryParameters(x_c=0.01)  # a scenario's [plant]
    assert load_machine("h_gantry", {}).params == GantryParameters()


@pytest.mark.parametrize("x_c", X_CS)
def test_rigid_body_mass_matrix_is_the_closed_form(x_c):
    """MuJoCo's mass matrix in (y, yaw) is [[m, m_c x_c], [m_c x_c, J_0]]: the carriage's offset is the interaction."""
    p = GantryParameters(x_c=x_c)
    M = mass_matrix(mujoco.MjModel.from_xml_string(generate_mjcf(p)))
    np.testing.assert_allclose(M[:2, :2], rigid_body_mass_matrix(p), rtol=1e-12, atol=1e-15)
    assert M[0, 1] == pytest.approx(p.carriage_mass * x_c, abs=1e-15)


@pytest.mark.parametrize("x_c", X_CS)
def test_modes_against_the_finite_element_model(x_c):
    """Two rigid-body modes, then the first three flexible modes of the 9-segment chain (with its hinge
    armature) against 12 Euler-Bernoulli elements (no armature): bending 1 with the carriage and the racking
    of the connections within 1 %, bending 2 within 4.5 % (4.34 % at worst over 61 carriage positions, at
    x_c = +-0.03 m, where the carriage sits next to a hinge: the chain's discretisation; README, "Modes")."""
    p = GantryParameters(x_c=x_c)
    w = undamped_modes(mujoco.MjModel.from_xml_string(generate_mjcf(p)))[0] / (2 * np.pi)
    fe = natural_frequencies(p)
    assert w[1] < 1e-3 and fe[1] < 1e-3 * fe[2]
    np.testing.assert_allclose(w[2:4], fe[2:4], rtol=0.01)
    np.testing.assert_allclose(w[4], fe[4], rtol=0.045)
    assert 200 < fe[2] < 260 and 450 < fe[3] < 520  # README's mode table


@pytest.mark.parametrize("x_c", [-0.075, -0.03, 0.0, 0.075])
def test_one_rk4_step_per_tick_is_stable(x_c):
    """The chain's highest modes (lowered by the hinge armature) lie inside RK4's stability region at one
    step per 8 kHz tick, with margin: every eigenvalue lambda of the continuous linearisation has
    |lambda dt| <= 2.6 (the region reaches 2.83 on the imaginary axis, 2.79 on the real one) and every
    non-rigid mode an RK4 amplification |R(lambda dt)| < 1. Without the armature the same chain is unstable
    there (|R| > 1): the armature is what lets the step grow."""
    from hil.linear.mujoco_model import continuous_linearization

    def amplification(p):
        m = mujoco.MjModel.from_xml_string(generate_mjcf(p))
        z = np.linalg.eigvals(np.asarray(continuous_linearization(m, sensor_rows=[1, 4]).A)) * m.opt.timestep
        return z, np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)

    p = GantryParameters(x_c=x_c)
    assert p.timestep == 1 / 8000
    z, R = amplification(p)
    rigid = np.abs(z) < 1e-6  # y and yaw: double integrators, R = 1
    assert rigid.sum() == 4 and np.abs(z).max() <= 2.6 and R[~rigid].max() < 1.0
    _, R0 = amplification(GantryParameters(x_c=x_c, hinge_armature=0.0))
    assert R0.max() > 1.0


def test_finite_elements_converge():
    """The FE model's first flexible modes move by < 0.01 % from 12 (the default) to 48 elements."""
    p = GantryParameters(x_c=0.03)
    np.testing.assert_allclose(natural_frequencies(p)[2:5], natural_frequencies(p, n_elements=48)[2:5], rtol=1e-4)


@pytest.mark.parametrize("x_c", [-0.075, 0.0, 0.06])
def test_decoupled_response_mujoco_vs_linear_model(x_c):
    """MuJoCo's linearisation and the FE model agree below the first flexible mode (3 % in every entry),
    and at 2 Hz both are the rigid body (M_r s^2)^-1 within 0.1 %."""
    m = _machine(x_c)
    G_mj, G_fe = mujoco_decoupled_model(m), m.linear()
    f = np.array([2.0, 10.0, 50.0, 120.0, 180.0])
    H_mj, H_fe = frequency_response(G_mj, f), frequency_response(G_fe, f)
    np.testing.assert_allclose(H_mj, H_fe, rtol=0.03, atol=0.03 * np.abs(H_fe).max(axis=(1, 2), keepdims=True).min())
    rigid = -np.linalg.inv(rigid_body_mass_matrix(m.params)) / (2 * np.pi * 2.0) ** 2
    for H in (H_mj[0], H_fe[0]):
        np.testing.assert_allclose(H.real, rigid, rtol=1e-3, atol=1e-3 * np.abs(rigid).max())
    f_mj, z_mj = modes(G_mj)
    f_fe, z_fe = modes(G_fe)
    np.testing.assert_allclose(f_mj[:3], f_fe[:3], rtol=0.02)
    np.testing.assert_allclose(z_mj[:3], z_fe[:3], rtol=0.1)


def test_interaction_grows_with_the_carriage_offset():
    """The static interaction |G_12 G_21 / (G_11 G_22)| of the decoupled rigid body is 0 at x_c = 0 and grows as
    (m_c x_c)^2 / (m J_0) with the offset."""
    out = []
    for x_c in (0.0, 0.025, 0.05, 0.075):
        p = GantryParameters(x_c=x_c)
        Mi = np.linalg.inv(rigid_body_mass_matrix(p))
        out.append(abs(Mi[0, 1] * Mi[1, 0] / (Mi[0, 0] * Mi[1, 1])))
        closed = (p.carriage_mass * x_c) ** 2 / (p.moving_mass * p.inertia_about(0.0))
        assert out[-1] == pytest.approx(closed, rel=1e-12, abs=1e-15)
    assert out[0] == 0 and np.all(np.diff(out) > 0)
