"""Tests of hil.models.flexible_beam.beam_linear: the Euler-Bernoulli finite-element reference model."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from hil.models.flexible_beam import beam_linear as lm
from hil.models.flexible_beam.beam_mjcf import BeamParameters, decoupling_matrices, suspension_frequencies

FREE = dict(suspension_stiffness_y=0.0, suspension_stiffness_rz=0.0)


def test_free_free_beta_l_roots() -> None:
    np.testing.assert_allclose(lm.free_free_beta_l(4), [4.7300, 7.8532, 10.9956, 14.1372],
                               atol=5e-5)
    bl = lm.free_free_beta_l(3)
    np.testing.assert_allclose(np.cos(bl) * np.cosh(bl), 1.0, atol=1e-9)


def test_analytic_free_free_frequency_of_the_default_beam() -> None:
    # omega_1 = 4.7300^2 sqrt(EI / (mu L^4)) with EI = 2.8 N m^2, mu = 0.314 kg/m, L = 0.5 m
    w1 = lm.free_free_frequencies(BeamParameters(), 1)[0]
    assert w1 / (2 * math.pi) == pytest.approx(
        4.730040745**2 * math.sqrt(2.8 / (0.314 * 0.5**4)) / (2 * math.pi), rel=1e-9
    )


@pytest.mark.parametrize("n_elements", [8, 48])
def test_fe_bare_free_free_matches_euler_bernoulli(n_elements: int) -> None:
    p = BeamParameters(**FREE)
    w = lm.natural_frequencies(p, n_modes=5, n_elements=n_elements,
                               include_coils=False, include_suspension=False)
    np.testing.assert_allclose(w[:2], 0.0, atol=1e-3)  # two rigid-body modes
    np.testing.assert_allclose(w[2:5], lm.free_free_frequencies(p, 3), rtol=5e-3)


def test_fe_too_coarse_fails_the_euler_bernoulli_check() -> None:
    """The 0.5 % check can fail: two elements are far off for the third bending mode."""
    p = BeamParameters(**FREE)
    w = lm.natural_frequencies(p, n_modes=5, n_elements=2,
                               include_coils=False, include_suspension=False)
    assert abs(w[4] / lm.free_free_frequencies(p, 3)[2] - 1) > 5e-3


def test_fe_mass_matrix_holds_the_rigid_body_mass_and_inertia() -> None:
    p = BeamParameters()
    fe = lm.assemble(p)
    x = fe.nodes
    trans = np.zeros(fe.M.shape[0])
    trans[0::2] = 1.0
    rot = np.zeros(fe.M.shape[0])
    rot[0::2] = x - p.suspension_x
    rot[1::2] = 1.0
    assert trans @ fe.M @ trans == pytest.approx(p.total_mass, rel=1e-12)
    assert trans @ fe.M @ rot == pytest.approx(p.total_mass * (p.centre_of_mass_x - p.suspension_x),
                                               rel=1e-9)
    # the FE beam has no cross-section rotary inertia (h^2 term): 1e-5 relative
    assert rot @ fe.M @ rot == pytest.approx(p.inertia_about(p.suspension_x), rel=1e-4)
    free = lm.assemble(p, include_suspension=False)  # rigid motions store no strain energy
    scale = np.abs(free.K).max()
    assert np.abs(free.K @ trans).max() < 1e-12 * scale
    assert np.abs(free.K @ rot).max() < 1e-12 * scale
    assert np.allclose(fe.M, fe.M.T) and np.allclose(fe.K, fe.K.T)


def test_suspension_modes_of_a_stiff_beam_match_the_rigid_closed_form() -> None:
    stiff = BeamParameters(youngs_modulus=210e9 * 1e4)
    w = lm.natural_frequencies(stiff, n_modes=2)
    np.testing.assert_allclose(w, suspension_frequencies(stiff), rtol=1e-3)


def test_suspension_modes_of_the_real_beam_are_bounded_by_the_rigid_estimate() -> None:
    # rigid-body shapes are admissible Ritz vectors: the rigid estimate is an upper bound,
    # and beam flexibility lowers it by a few percent only
    p = BeamParameters()
    w = lm.natural_frequencies(p, n_modes=2)
    rigid = suspension_frequencies(p)
    assert np.all(w <= rigid * (1 + 1e-9))
    np.testing.assert_allclose(w, rigid, rtol=0.03)


def test_modal_damping_is_in_the_documented_range() -> None:
    res = lm.modal_analysis(lm.assemble(BeamParameters()))
    assert 0.015 < res.zetas[0] < 0.025 and 0.015 < res.zetas[1] < 0.025  # leaf spring
    assert 0.005 <= res.zetas[2] <= 0.02  # first bending mode
    assert res.zetas[3] > res.zetas[2]  # stiffness-proportional: grows with frequency


def test_linear_model_shape_labels_and_static_gain() -> None:
    p = BeamParameters()
    sys = lm.linear_model(p, n_modes=10)
    assert isinstance(sys, control.StateSpace)
    assert (sys.ninputs, sys.noutputs, sys.nstates) == (3, 5, 20)
    assert sys.input_labels == ["u1", "u2", "u3"]
    exact = lm.static_gain(p)
    # 10 retained modes: modal truncation leaves < 0.5 % of the static compliance
    np.testing.assert_allclose(sys.dcgain(), exact, rtol=5e-3, atol=1e-3 * np.abs(exact).max())


def test_linear_model_frf_matches_direct_solution_off_resonance() -> None:
    """Modal model vs the full (non-proportionally damped) FE solution at 10 Hz."""
    p = BeamParameters()
    fe = lm.assemble(p)
    sys = lm.linear_model(p, n_modes=30)
    w = 2 * math.pi * 10.0
    direct = fe.Cy @ np.linalg.solve(fe.K - w**2 * fe.M + 1j * w * fe.C, fe.B)
    np.testing.assert_allclose(sys(1j * w), direct, rtol=0.01)


def test_symmetric_mimo_model_is_statically_decoupled() -> None:
    p = BeamParameters.symmetric()
    g = lm.mimo_model(p, decoupled=True).dcgain()
    assert abs(g[0, 1]) < 1e-6 * abs(g[0, 0]) and abs(g[1, 0]) < 1e-6 * abs(g[1, 1])
    T_u, T_y = decoupling_matrices(p)
    exact = T_y @ lm.static_gain(p)[np.ix_([0, 4], [0, 1])] @ T_u
    assert abs(exact[0, 1]) < 1e-6 * math.sqrt(abs(exact[0, 0] * exact[1, 1]))
    assert abs(exact[1, 0]) < 1e-6 * math.sqrt(abs(exact[0, 0] * exact[1, 1]))


def test_default_mimo_model_keeps_residual_coupling() -> None:
    sys = lm.mimo_model(BeamParameters(), decoupled=True)
    assert sys.input_labels == ["F_y", "T_z"] and sys.output_labels == ["y", "R_z"]
    g = sys.dcgain()
    rel = abs(g[1, 0]) / math.sqrt(abs(g[0, 0] * g[1, 1]))
    assert 3e-3 < rel < 0.1


def test_bad_inputs_are_reported() -> None:
    with pytest.raises(ValueError, match=r"n_elements must be an integer >= 2; got n_elements=1"):
        lm.assemble(n_elements=1)
    with pytest.raises(ValueError, match=r"n_modes must be <= the \d+ finite-element modes"):
        lm.linear_model(n_modes=10_000, n_elements=4)
    with pytest.raises(ValueError, match=r"static_gain needs suspension_stiffness_y > 0"):
        lm.static_gain(BeamParameters(**FREE))
    with pytest.raises(TypeError, match="params must be a BeamParameters"):
        lm.assemble("steel")  # type: ignore[arg-type]
