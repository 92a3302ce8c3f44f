"""Tests of hil.linear.mujoco_model: MuJoCo's linearisation vs beam theory and closed forms."""

from __future__ import annotations

import math

import control
import mujoco
import numpy as np
import pytest

from hil.linear import euler_bernoulli as lm
from hil.linear import mujoco_model as ml
from hil.model.beam import BeamParameters, decoupling_matrices, load_model, suspension_frequencies

FREE = dict(suspension_stiffness_y=0.0, suspension_stiffness_rz=0.0)


@pytest.fixture(scope="module")
def params() -> BeamParameters:
    return BeamParameters()


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model()  # the committed scene


@pytest.fixture(scope="module")
def lin(model: mujoco.MjModel) -> ml.Linearization:
    return ml.linearize(model)


# ------------------------------------------------------------- modal analysis
def test_mass_and_stiffness_matrices(model: mujoco.MjModel, params: BeamParameters) -> None:
    M = ml.mass_matrix(model)
    K = ml.stiffness_matrix(model)
    assert np.allclose(M, M.T, rtol=0, atol=1e-15) and np.all(np.linalg.eigvalsh(M) > 0)
    expected = np.diag([params.suspension_stiffness_y, params.suspension_stiffness_rz]
                       + [params.joint_stiffness] * (params.n_segments - 1))
    np.testing.assert_allclose(K, expected, rtol=1e-6, atol=1e-6 * params.joint_stiffness)
    Dm = ml.damping_matrix(model)
    np.testing.assert_allclose(np.diag(Dm)[2:], params.joint_damping, rtol=1e-6)


def test_first_two_bending_modes_match_euler_bernoulli_with_the_same_masses(
    model: mujoco.MjModel, params: BeamParameters
) -> None:
    """Suspended model, like with like: FE with the same coils and leaf spring (2 %)."""
    w_mj = ml.undamped_modes(model)[0]
    w_fe = lm.natural_frequencies(params, n_modes=4)
    np.testing.assert_allclose(w_mj[2:4], w_fe[2:4], rtol=0.02)
    np.testing.assert_allclose(w_mj[:2], w_fe[:2], rtol=0.02)  # suspension modes too


def test_free_free_bending_modes_with_coils_match_euler_bernoulli() -> None:
    p = BeamParameters(**FREE)
    w_mj = ml.undamped_modes(load_model(p, scene=False))[0]
    w_fe = lm.natural_frequencies(p, n_modes=4)
    assert w_mj[1] < 1e-3 * w_mj[2]  # suspension removed: two rigid-body modes
    np.testing.assert_allclose(w_mj[2:4], w_fe[2:4], rtol=0.02)


def test_bare_chain_matches_analytic_free_free_beam() -> None:
    p = BeamParameters(**FREE, coil_mass=(0.0, 0.0, 0.0))
    w_mj = ml.undamped_modes(load_model(p, scene=False))[0]
    np.testing.assert_allclose(w_mj[2:4], lm.free_free_frequencies(p, 2), rtol=0.02)


def test_too_coarse_chain_fails_the_two_percent_check() -> None:
    """The 2 % criterion can fail: 4 segments miss the second bending mode."""
    p = BeamParameters(**FREE, coil_mass=(0.0, 0.0, 0.0), n_segments=4)
    w_mj = ml.undamped_modes(load_model(p, scene=False))[0]
    assert abs(w_mj[3] / lm.free_free_frequencies(p, 2)[1] - 1) > 0.02


def test_suspension_modes_vs_rigid_closed_form(model: mujoco.MjModel) -> None:
    stiff = BeamParameters(youngs_modulus=210e9 * 1e4)
    w_stiff = ml.undamped_modes(load_model(stiff, scene=False))[0][:2]
    np.testing.assert_allclose(w_stiff, suspension_frequencies(stiff), rtol=1e-3)
    p = BeamParameters()
    w = ml.undamped_modes(model)[0][:2]
    rigid = suspension_frequencies(p)
    assert np.all(w <= rigid * (1 + 1e-9))  # Rayleigh-Ritz upper bound
    np.testing.assert_allclose(w, rigid, rtol=0.03)


# ------------------------------------------------------------- time step / integrator
def test_timestep_is_well_inside_the_stability_region(model: mujoco.MjModel,
                                                      lin: ml.Linearization) -> None:
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    w_max = ml.highest_frequency(model)
    # RK4 on an undamped oscillator is stable for omega*dt < 2 sqrt(2) = 2.83; keep a margin
    assert w_max * model.opt.timestep < 2.0
    rho = np.abs(np.linalg.eigvals(lin.A)).max()
    assert rho < 1.0


def _step_fd(m: mujoco.MjModel, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Independent check: centred finite differences of one mj_step (the model's own integrator) at rest."""
    nv, nu = m.nv, m.nu
    d = mujoco.MjData(m)

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        mujoco.mj_resetData(m, d)
        d.qpos[:] = m.qpos0 + x[:nv]
        d.qvel[:] = x[nv:]
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        return np.concatenate([d.qpos - m.qpos0, d.qvel])

    x0, u0 = np.zeros(2 * nv), np.zeros(nu)
    A = np.column_stack([(step(x0 + e, u0) - step(x0 - e, u0)) / (2 * eps) for e in eps * np.eye(2 * nv)])
    B = np.column_stack([(step(x0, u0 + e) - step(x0, u0 - e)) / (2 * eps) for e in eps * np.eye(nu)])
    return A, B


def test_rk4_linearization_equals_differences_of_one_rk4_step(model: mujoco.MjModel,
                                                              lin: ml.Linearization) -> None:
    """RK4's closed form on the continuous linearisation = finite differences of one RK4 mj_step."""
    A, B = _step_fd(model)
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(lin.B, B, rtol=0, atol=1e-9 * np.abs(B).max())
    c = ml.continuous_linearization(model)
    np.testing.assert_allclose(lin.C, c.C, rtol=0, atol=1e-9)


def test_rk4_closed_form_is_exact_to_fourth_order_for_a_scalar_ode() -> None:
    a, b, h = -3.0, 2.0, 0.1
    A, B = ml.rk4_transition(np.array([[a]]), np.array([[b]]), h)
    z = a * h
    assert A[0, 0] == pytest.approx(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24, rel=1e-15)
    assert B[0, 0] == pytest.approx(b * h * (1 + z / 2 + z**2 / 6 + z**3 / 24), rel=1e-15)
    assert abs(A[0, 0] - math.exp(z)) < abs(z) ** 5 / 100  # the fifth-order remainder
    with pytest.raises(ValueError, match="h must be"):
        ml.rk4_transition(np.eye(1), np.eye(1), 0.0)


@pytest.mark.parametrize("integrator", ["Euler", "implicitfast", "implicit"])
def test_linearization_of_the_euler_family_equals_differences_of_one_step(integrator: str) -> None:
    m = load_model(BeamParameters(integrator=integrator, timestep=1 / 4096))
    own = ml.linearize(m)
    A, B = _step_fd(m)
    np.testing.assert_allclose(own.A, A, rtol=0, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(own.B, B, rtol=0, atol=1e-9 * np.abs(B).max())


def test_discrete_modes_agree_with_the_continuous_ones(model: mujoco.MjModel) -> None:
    w_d, z_d = ml.modal_frequencies(model)
    lam = np.linalg.eigvals(ml.continuous_linearization(model).A)
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))]
    # RK4's error on the modes that matter (< 150 Hz) grows like (omega dt)^4 (relative):
    # at dt = 1/2048 s the budget of 0.05 % / 0.3 % is far inside the 2 % Euler-Bernoulli one
    np.testing.assert_allclose(w_d[:3], np.abs(lam[:3]), rtol=5e-4)
    np.testing.assert_allclose(w_d[3], np.abs(lam[3]), rtol=3e-3)
    np.testing.assert_allclose(z_d[:4], -lam[:4].real / np.abs(lam[:4]), rtol=0.05, atol=2e-3)
    assert 0.005 <= z_d[2] <= 0.02  # first bending mode damping ratio


# ------------------------------------------------------------- state space and FRF
def test_linearization_shapes_and_output_map(model: mujoco.MjModel, lin: ml.Linearization) -> None:
    nx = 2 * model.nv
    assert lin.A.shape == (nx, nx) and lin.B.shape == (nx, 3)
    assert lin.C.shape == (5, nx) and lin.D.shape == (5, 3) and lin.dt == model.opt.timestep
    np.testing.assert_allclose(lin.C[:, 0], 1.0, rtol=1e-6)  # suspension_y moves every sensor
    np.testing.assert_allclose(lin.D, 0.0, atol=1e-12)
    sys_d = ml.state_space(model)
    sys_c = ml.state_space(model, kind="continuous")
    assert isinstance(sys_d, control.StateSpace) and sys_d.dt == model.opt.timestep
    assert sys_c.dt == 0 and (sys_c.ninputs, sys_c.noutputs) == (3, 5)


def test_static_gain_discrete_equals_continuous(model: mujoco.MjModel) -> None:
    g_d = ml.static_gain(model)
    c = ml.continuous_linearization(model)
    g_c = -c.C @ np.linalg.solve(c.A, c.B)
    np.testing.assert_allclose(g_d, g_c, rtol=1e-5, atol=1e-9 * np.abs(g_c).max())


def test_frf_matches_the_euler_bernoulli_model(model: mujoco.MjModel,
                                               params: BeamParameters) -> None:
    f = np.array([1.0, 10.0, 20.0])
    g_mj = ml.mujoco_frf(model, f)
    assert g_mj.shape == (3, 5, 3) and np.iscomplexobj(g_mj)
    g_ct = ml.mujoco_frf(model, f, kind="continuous")
    # a control held over each physics step (ZOH) lags by half a step: exp(-j w dt / 2)
    half_step = np.exp(-1j * np.pi * f * model.opt.timestep)[:, None, None]
    np.testing.assert_allclose(g_mj, g_ct * half_step, rtol=1e-3)
    sys_fe = lm.linear_model(params, n_modes=20)
    g_fe = np.stack([sys_fe(2j * np.pi * fk) for fk in f])
    iy, iu = list(params.mimo_sensors), list(params.mimo_actuators)
    np.testing.assert_allclose(g_ct[:, iy][:, :, iu], g_fe[:, iy][:, :, iu], rtol=0.02)


def test_symmetric_variant_is_statically_decoupled() -> None:
    p = BeamParameters.symmetric()
    T_u, T_y = decoupling_matrices(p)
    g = ml.static_gain(load_model(p, scene=False))
    gd = T_y @ g[np.ix_(list(p.mimo_sensors), list(p.mimo_actuators))] @ T_u
    scale = math.sqrt(abs(gd[0, 0] * gd[1, 1]))
    assert abs(gd[0, 1]) < 1e-6 * scale and abs(gd[1, 0]) < 1e-6 * scale
    # ... and its diagonal is the suspension compliance plus a little beam bending
    assert 1.0 / p.suspension_stiffness_y < gd[0, 0] < 1.1 / p.suspension_stiffness_y
    assert 1.0 / p.suspension_stiffness_rz < gd[1, 1] < 1.1 / p.suspension_stiffness_rz


def test_default_model_keeps_residual_coupling(model: mujoco.MjModel,
                                               params: BeamParameters) -> None:
    T_u, T_y = decoupling_matrices(params)
    iy, iu = list(params.mimo_sensors), list(params.mimo_actuators)
    for g in (ml.static_gain(model), ml.mujoco_frf(model, [15.0])[0]):
        gd = T_y @ g[np.ix_(iy, iu)] @ T_u
        scale = math.sqrt(abs(gd[0, 0] * gd[1, 1]))
        assert 3e-3 < abs(gd[0, 1]) / scale < 0.1
        assert 3e-3 < abs(gd[1, 0]) / scale < 0.1


def test_bad_inputs_are_reported(model: mujoco.MjModel) -> None:
    with pytest.raises(ValueError, match=r"kind must be one of .*got kind='fast'"):
        ml.state_space(model, kind="fast")
    with pytest.raises(ValueError, match=r"freqs_hz must be below the physics Nyquist"):
        ml.mujoco_frf(model, [5000.0])
    with pytest.raises(ValueError, match=r"freqs_hz must be >= 0"):
        ml.mujoco_frf(model, [-1.0])
    with pytest.raises(ValueError, match=r"eps must be a finite number > 0; got eps=0"):
        ml.linearize(model, eps=0)
    with pytest.raises(TypeError, match=r"model must be a mujoco.MjModel"):
        ml.linearize("beam.xml")  # type: ignore[arg-type]
