"""Plants: G2 (26), G4 (29), modal model (32), compliance (36), the 2x2 beam example."""

import control
import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from sdff.plants import (
    ModalBeamParameters,
    beam_model,
    compliance,
    g2,
    g4,
    modal_model,
    rigid_body_model,
)


def _evalfr(sys, s):
    return np.asarray(sys(s), dtype=complex).reshape(sys.noutputs, sys.ninputs)


def test_g2_g4_coefficients():
    G2 = g2()
    num, den = np.ravel(G2.num[0][0]), np.ravel(G2.den[0][0])
    np.testing.assert_allclose(den / num[-1], [4e-4, 8e-2, 4.0], rtol=1e-14)
    assert abs(complex(G2(0)) - 0.25) < 1e-14
    G4 = g4()
    den4 = np.ravel(G4.den[0][0]) / np.ravel(G4.num[0][0])[-1]
    np.testing.assert_allclose(den4, [2e-4 * 2e-4 / 20, 0, 4e-4, 0, 0], rtol=1e-14, atol=0)
    # the ideal parameters: G4^{-1}(s) = (m1+m2) s^2 + m1 m2/k s^4
    s = 3.0j
    assert complex(1 / G4(s)) == pytest.approx(4e-4 * s**2 + 2e-9 * s**4, rel=1e-12)


@pytest.mark.parametrize("bad", [dict(m=0.0), dict(b=-1.0), dict(k=float("nan"))])
def test_g2_bad_input(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        g2(**bad)


def test_g4_bad_input():
    with pytest.raises(ValueError, match="k must be"):
        g4(k=0.0)


def test_modal_model_sum_of_modes():
    om, ze = [0.0, 50.0], [0.0, 0.02]
    b = np.array([[1.0, 0.5], [0.3, -0.2]])
    c = np.array([[2.0, 0.1], [0.4, 1.0]])
    G = modal_model(om, ze, b, c)
    s = 7.0j
    expected = sum(np.outer(c[:, k], b[k]) / (s**2 + 2 * ze[k] * om[k] * s + om[k] ** 2) for k in range(2))
    np.testing.assert_allclose(_evalfr(G, s), expected, rtol=1e-12)


def _direct_D(omegas, zetas, b, c, rigid, w):
    """D*(s) of eq. (35) evaluated numerically at s = j w."""
    flex = [k for k in range(len(omegas)) if k not in rigid]
    Gc = modal_model(omegas, zetas, b, c)
    Gr = modal_model([omegas[k] for k in rigid], [zetas[k] for k in rigid], b[rigid], c[:, rigid])
    assert flex
    s = 1j * w
    return (np.linalg.inv(_evalfr(Gc, s)) - np.linalg.inv(_evalfr(Gr, s))) / s**4


def test_compliance_matches_eq35_at_low_frequency():
    omegas = [0.0, 0.0, 220.0, 630.0]
    zetas = [0.0, 0.0, 0.01, 0.02]
    b = np.array([[2.2, 1.1], [0.3, -15.0], [2.4, -1.6], [0.5, -5.1]])
    c = np.array([[2.2, 0.3, 3.4, 0.6], [1.1, -15.0, -1.5, -12.0]])
    D = compliance(omegas, b, c, rigid=[0, 1])
    Dstar = _direct_D(omegas, zetas, b, c, [0, 1], w=0.5)
    # truncation O(w / omega_f) from the damping term plus O(w^2 / omega_f^2)
    np.testing.assert_allclose(Dstar.real, D, rtol=1e-3, atol=1e-3 * np.max(np.abs(D)))
    assert np.max(np.abs(Dstar.imag)) < 1e-2 * np.max(np.abs(D))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    wf=st.floats(100.0, 1000.0),
)
def test_compliance_property_vs_eq35(seed, wf):
    rng = np.random.default_rng(seed)
    n = 2
    b_r = rng.normal(size=(n, n)) + 3 * np.eye(n)
    # the direct evaluation at w = 1e-3 wf truncates the series (35); the truncation error
    # grows with the conditioning of the rigid-body input matrix, so keep it well conditioned
    # (seed 167566 draws cond(b_r) = 74 and misses 1e-4 by 5x for that reason, not because
    # D is wrong)
    assume(np.linalg.cond(b_r) < 10)
    c_r = b_r.T.copy()  # collocated rigid body: sum c_r b_r = b_r^T b_r > 0
    b_f = rng.normal(size=(2, n))
    c_f = rng.normal(size=(n, 2))
    omegas = [0.0, 0.0, wf, 2.7 * wf]
    zetas = [0.0, 0.0, 0.0, 0.0]
    b = np.vstack([b_r, b_f])
    c = np.hstack([c_r, c_f])
    D = compliance(omegas, b, c, rigid=[0, 1])
    Dstar = _direct_D(omegas, zetas, b, c, [0, 1], w=wf * 1e-3)
    np.testing.assert_allclose(Dstar.real, D, rtol=1e-4, atol=1e-4 * np.max(np.abs(D)))
    # scaling: doubling every flexible frequency divides D by 4
    D2 = compliance([0.0, 0.0, 2 * wf, 5.4 * wf], b, c, rigid=[0, 1])
    np.testing.assert_allclose(D2, D / 4, rtol=1e-12, atol=1e-15 * np.max(np.abs(D)))


def test_compliance_bad_input():
    b = np.ones((2, 1))
    c = np.ones((1, 2))
    with pytest.raises(ValueError, match="rigid"):
        compliance([0.0, 10.0], b, c, rigid=[5])
    with pytest.raises(ValueError, match="flexible"):
        compliance([0.0, 0.0], b, c, rigid=[0])
    with pytest.raises(ValueError, match="square"):
        compliance([0.0, 10.0], np.ones((2, 2)), c, rigid=[0])
    with pytest.raises(ValueError, match="invertible"):
        compliance([0.0, 0.0, 10.0], np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
                   np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), rigid=[0, 1])


def test_beam_model_resembles_the_setup():
    bm = beam_model()
    assert bm.M[0, 0] == pytest.approx(0.2)
    assert 0.004 <= bm.M[1, 1] <= 0.005
    assert np.all((bm.rigid_hz > 1.0) & (bm.rigid_hz < 6.0))
    np.testing.assert_allclose(bm.flexible_hz, [35.0, 100.0])
    # residual coupling: off-diagonal mass m d, flexible modes that excite both axes
    assert bm.M[0, 1] == pytest.approx(0.2 * 8e-3)
    for k in range(2, 4):
        assert np.all(np.abs(bm.b[k]) > 0.05) and np.all(np.abs(bm.c[:, k]) > 0.05)
    # G_r^{-1}(s) = M s^2 + C s + K exactly (rigid body, with coupling)
    s = 2j * np.pi * 2.0
    np.testing.assert_allclose(np.linalg.inv(_evalfr(bm.G_r, s)), bm.M * s**2 + bm.C * s + bm.K, rtol=1e-10)
    # compliance of eq. (36) = -M G_f(0) M for the mass-normalised rigid-body modes
    Gf0 = sum(np.outer(bm.c[:, k], bm.b[k]) / bm.omegas[k] ** 2 for k in (2, 3))
    np.testing.assert_allclose(bm.D, -bm.M @ Gf0 @ bm.M, rtol=1e-10)
    # G_d: diagonal, discrete at Ts, ZOH of the mass lines
    assert bm.G_d.dt == pytest.approx(1 / 128)
    Gd = _evalfr(bm.G_d, np.exp(1j * 0.3))
    assert abs(Gd[0, 1]) == 0 and abs(Gd[1, 0]) == 0
    ref = control.c2d(control.tf([1.0], [bm.M[0, 0], 0, 0]), 1 / 128, "zoh")
    assert complex(ref(np.exp(1j * 0.3))) == pytest.approx(Gd[0, 0], rel=1e-10)
    # the full plant is stable-ish (lightly damped suspension), strictly proper
    assert np.all(np.real(np.linalg.eigvals(bm.G_c.A)) < 0)
    assert np.all(bm.G_c.D == 0)


def test_beam_model_bad_params():
    with pytest.raises(ValueError, match="com_offset"):
        beam_model(params=ModalBeamParameters(com_offset=0.3))
    with pytest.raises(ValueError, match="mass"):
        beam_model(params=ModalBeamParameters(mass=-1.0))
    with pytest.raises(ValueError, match="Ts"):
        beam_model(Ts=0.0)
    with pytest.raises(ValueError, match="positive semi-definite"):
        beam_model(params=ModalBeamParameters(k_yrz=100.0))


def test_rigid_body_model():
    G = rigid_body_model([2.0, 3.0], [0.1, 0.0], [5.0, 0.0])
    s = 1.5j
    np.testing.assert_allclose(np.diag(_evalfr(G, s)), [1 / (2 * s**2 + 0.1 * s + 5), 1 / (3 * s**2)], rtol=1e-12)
    with pytest.raises(ValueError, match=r"masses\[1\]"):
        rigid_body_model([1.0, 0.0])
    with pytest.raises(ValueError, match="dampings"):
        rigid_body_model([1.0, 1.0], dampings=[0.1])
