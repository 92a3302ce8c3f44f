"""Rational basis functions (sdff.rational): recovery of a known rational feedforward
B(theta_b)/A(theta_a) on a plant whose exact inverse it is, against the polynomial basis."""

import control
import numpy as np
import pytest

from sdff.differentiators import make_differentiator
from sdff.ilc import NormOptimalILC
from sdff.rational import RationalBasisILC, denominator_coefficients
from sdff.runner import DiscretePlantRunner
from sdff.structure import FeedforwardStructure
from sdff.trajectory import plan_point_to_point
from sdff.learning import NormDivergence, learn

TS = 1 / 128
B0, B1 = 2.0, 0.5  # numerator: stiffness (N/m) and damping (N s/m) on xi^0 r, xi^1 r
A1, A2 = 0.02, 1e-4  # denominator 1 + A1 delta + A2 delta^2 (s, s^2): omega_n = 100 rad/s, zeta = 1



def run(runner, ilc, theta0, trials, **kw):
    """The learning loop as the tests drive it: stop at 10x divergence, without learning from that trial."""
    kw.setdefault("keep_trials", "first_last")
    return learn(runner, ilc, theta0, trials, stop=NormDivergence(), learn_on_stop=False, **kw).record


def _plant(a=(A1, A2)):
    """P = G_B * A(delta): G_B inverts B0 + B1 xi_mr^1 exactly (xi_mr^1 is the forward
    difference), so u = A^{-1}(B0 + B1 xi) r gives y = r at every sample."""
    c = denominator_coefficients(list(a), TS)  # in q^-1
    L = c.size - 1
    num = TS * c  # c_0 z^L + ... + c_L
    den = np.polymul([B1, B0 * TS - B1], np.eye(1, L + 1, 0)[0])  # (B1 z + B0 Ts - B1) z^L
    return control.ss(control.tf(num, den, TS))


@pytest.fixture(scope="module")
def setup():
    ref = plan_point_to_point(1e-3, 4, v_max=1.5e-3, a_max=1e-2, j_max=0.1, s_max=2.0, t_start=0.25)
    N = 256
    d = make_differentiator("multirate", TS)
    G = _plant()
    runner = DiscretePlantRunner(G, ref.derivative(np.arange(N) * TS, 0)[:, None])
    return ref, N, d, G, runner


def test_recovers_a_second_order_denominator(setup):
    """From a denominator guess with half the time constant and no second-order term, and
    a 15 % model gain error. (From theta_a = 0 and u_0 = 0 the first update cannot see
    theta_a, and on this problem the iteration then drifts to a2 < 0, against the stability
    boundary of 1/A: start from a stable nonzero denominator guess.)"""
    ref, N, d, G, runner = setup
    st = FeedforwardStructure.diagonal(orders=(0, 1), n_axes=1)
    ilc = RationalBasisILC(st.basis(ref, d, N), 1.15 * G, den_order=2, names=st.names)
    res = run(runner, ilc, np.array([0.0, 0.0, A1 / 2, 0.0]), 12)
    np.testing.assert_allclose(res.theta_next, [B0, B1, A1, A2], rtol=1e-6)
    assert res.rms_ek[-1, 0] < 1e-9 * res.rms_ek[0, 0]
    assert res.as_dict()["reference_specific"] is False
    assert ilc.names[-2:] == ("a1[u0]", "a2[u0]")


def test_recovers_a_first_order_denominator_from_zero(setup):
    ref, N, d, _, _ = setup
    G = _plant((A1,))
    runner = DiscretePlantRunner(G, ref.derivative(np.arange(N) * TS, 0)[:, None])
    st = FeedforwardStructure.diagonal(orders=(0, 1), n_axes=1)
    ilc = RationalBasisILC(st.basis(ref, d, N), 1.15 * G, den_order=1)
    res = run(runner, ilc, np.zeros(3), 12)
    np.testing.assert_allclose(res.theta_next, [B0, B1, A1], rtol=1e-6)
    assert res.rms_ek[-1, 0] < 1e-9 * res.rms_ek[0, 0]


def test_polynomial_basis_cannot_represent_it(setup):
    """The same plant with the paper's polynomial basis (orders 0..4): the best it can do
    leaves an error orders of magnitude above the rational basis' (which is ~0)."""
    ref, N, d, G, runner = setup
    st = FeedforwardStructure.diagonal(orders=(0, 1, 2, 3, 4), n_axes=1)
    ilc = NormOptimalILC(st.basis(ref, d, N), G)
    res = run(runner, ilc, np.zeros(st.n_theta), 3)
    # measured: 1.2e-4 of the initial RMS error, converged (rational: ~1e-15, test < 1e-9)
    assert res.rms_ek[-1, 0] > 1e-5 * res.rms_ek[0, 0]
    assert res.rms_ek[-1, 0] == pytest.approx(res.rms_ek[-2, 0], rel=1e-6)


def test_unstable_denominator_is_rejected(setup):
    _, N, _, G, _ = setup
    ilc = RationalBasisILC(np.ones((N, 1, 1)), G, den_order=1)
    with pytest.raises(ValueError, match="stable denominators"):
        ilc.feedforward([1.0, -0.5])  # 1 - 0.5 delta = (1 - 64) + 64 q^-1: pole at z = 64/63
    with pytest.raises(ValueError, match="Psi_b must have shape"):
        RationalBasisILC(np.ones((N, 1)), G)
