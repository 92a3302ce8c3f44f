"""The three sampled-data differentiators against closed forms (24), (25) and (10)."""

import warnings

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sdff.differentiators import (
    BackwardDifferentiator, MultirateZOHDifferentiator, SingleRatePoleWarning,
    SingleRateZOHDifferentiator, eulerian_polynomial, make_differentiator,
)
from sdff.sampling import zoh_integrator
from sdff.simulate import simulate_sampled_data
from sdff.trajectory import plan_point_to_point

TS = 0.005
BOUNDS = dict(v_max=0.05, a_max=1.0, j_max=50.0, s_max=2000.0)


def ref4(distance=1e-2, t_start=0.02):
    return plan_point_to_point(distance, 4, t_start=t_start, **BOUNDS)


def integrate_zoh(n, Ts, psi):
    """States of the ZOH-discretised n-th order integrator at every sample (exact, eq. 16)."""
    A, b, _ = zoh_integrator(n, Ts)
    x = np.zeros(n)
    X = np.empty((psi.size, n))
    for k, u in enumerate(psi):
        X[k] = x
        x = A @ x + b[:, 0] * u
    return X


def test_eq24_backward_acceleration_feedforward_gives_half_sample_delay():
    """y[k] = (1 + z^-1)/2 r[k] for u = m xi_bd^2 r on G = 1/(m s^2), eq. (24)."""
    m = 1.0
    for r in (ref4(), plan_point_to_point(1e-2, 1, v_max=0.05, t_start=0.012)):
        N = 160
        u = m * BackwardDifferentiator(TS).apply(r, 2, N)
        res = simulate_sampled_data(control.tf([1], [m, 0, 0]), TS, N, u_ff=u, reference=r)
        rk = r.derivative(np.arange(-1, N) * TS)
        expected = 0.5 * (rk[1:] + rk[:-1])
        # rounding level: the input peaks at V/Ts and the state is summed over N steps
        np.testing.assert_allclose(res.y[:, 0], expected, rtol=0, atol=1e-12 * abs(r.distance))
        assert np.max(np.abs(res.e)) > 1e-6  # the half-sample delay is a real error


def test_eq25_single_rate_second_order_closed_form():
    tf = SingleRateZOHDifferentiator(TS).transfer_function(2)
    num, den = np.asarray(tf.num[0][0]), np.asarray(tf.den[0][0])
    # 2 (z-1)^2 / (Ts^2 z (z+1))
    np.testing.assert_allclose(num / den[0], np.array([2, -4, 2]) / TS**2, rtol=1e-12)
    np.testing.assert_allclose(den / den[0], [1, 1, 0], rtol=1e-12)
    # and it is the inverse of the ZOH double integrator times z
    H = control.c2d(control.tf([1], [1, 0, 0]), TS, "zoh")
    z = np.exp(1j * 2 * np.pi * np.array([1.0, 7.0, 30.0]) * TS)
    prod = tf(z) * H(z) * z
    np.testing.assert_allclose(prod, 1.0, rtol=1e-9)
    assert np.any(np.isclose(SingleRateZOHDifferentiator(TS).poles(2), -1.0))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_eulerian_polynomial_is_zoh_numerator(n):
    Ad, bd, cd = zoh_integrator(n, TS)
    z = np.exp(1j * np.array([0.3, 1.1, 2.5]))
    H = np.array([(cd @ np.linalg.solve(zk * np.eye(n) - Ad, bd)).item() for zk in z])
    A = np.polyval(eulerian_polynomial(n)[::-1], z)
    from math import factorial
    np.testing.assert_allclose(H, TS**n * A / (factorial(n) * (z - 1) ** n), rtol=1e-9)


def test_single_rate_on_sample_compatible_and_warns():
    r = ref4()
    N = 100
    with pytest.warns(SingleRatePoleWarning, match="z=-1"):
        psi = SingleRateZOHDifferentiator(TS).apply(r, 2, N)
    X = integrate_zoh(2, TS, psi)
    np.testing.assert_allclose(X[:, 0], r.derivative(np.arange(N) * TS), rtol=0, atol=1e-13 * r.distance)
    # but the velocity state is not compatible: the oscillating pole
    dv = X[:, 1] - r.derivative(np.arange(N) * TS, 1)
    assert np.max(np.abs(dv)) > 1e-3 * r.peak(1)
    # order 1 is a plain backward difference, no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        psi1 = SingleRateZOHDifferentiator(TS).apply(r, 1, N)
    rk = r.derivative(np.arange(N + 1) * TS)
    np.testing.assert_allclose(psi1, np.diff(rk) / TS, rtol=1e-12, atol=1e-15)


def test_single_rate_order3_refuses_or_uses_stable_inversion():
    r = ref4(t_start=0.2)  # long rest before the move: room for pre-actuation
    with pytest.raises(ValueError, match="unstable poles .* refusing"):
        SingleRateZOHDifferentiator(TS).apply(r, 3, 100)
    with pytest.warns(SingleRatePoleWarning, match="stable \\(anti-causal\\) inversion"):
        psi = SingleRateZOHDifferentiator(TS, stable_inversion=True).apply(r, 3, 160)
    assert np.max(np.abs(psi)) < 1e3
    X = integrate_zoh(3, TS, psi)
    np.testing.assert_allclose(X[:, 0], r.derivative(np.arange(160) * TS), rtol=0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 4),  # Assumption 1: the 4th-order profile is C^3
    Ts=st.floats(1e-4, 2e-2),
    distance=st.floats(-1.0, 1.0).filter(lambda d: abs(d) > 1e-9),
    scale=st.floats(0.05, 20.0),
    t_start=st.floats(0.0, 0.05),
    n_samples=st.integers(1, 240),
)
def test_property_multirate_state_compatibility_eq10(n, Ts, distance, scale, t_start, n_samples):
    """S_n d^m/dt^m r = S_n H_(n-m)c H Psi_n for m = 0..n-1, to rounding, eq. (10)."""
    kw = {k: v * scale for k, v in BOUNDS.items()}
    r = plan_point_to_point(distance, 4, t_start=t_start, **kw)
    psi = MultirateZOHDifferentiator(Ts).apply(r, n, n_samples)
    assert psi.shape == (n_samples,)
    X = integrate_zoh(n, Ts, psi)
    k = np.arange(0, n_samples, n)
    for m in range(n):
        ref = r.derivative(k * Ts, m)
        scale_m = r.peak(m) if m else abs(distance)
        err = np.max(np.abs(X[k, m] - ref))
        assert err <= 1e-9 * scale_m, (m, err, scale_m)


def test_multirate_lifted_matrices_and_length_padding():
    D = MultirateZOHDifferentiator(TS)
    A, B = D.lifted_matrices(2)
    np.testing.assert_allclose(A, [[1, 2 * TS], [0, 1]], rtol=1e-15)
    np.testing.assert_allclose(B, [[1.5 * TS**2, 0.5 * TS**2], [TS, TS]], rtol=1e-14)
    r = ref4()
    full = D.apply(r, 4, 120)
    part = D.apply(r, 4, 118)  # not a multiple of 4: the last block is truncated
    np.testing.assert_array_equal(part, full[:118])


def test_multirate_first_order_is_forward_difference():
    r = ref4()
    psi = MultirateZOHDifferentiator(TS).apply(r, 1, 50)
    rk = r.derivative(np.arange(51) * TS)
    np.testing.assert_allclose(psi, np.diff(rk) / TS, rtol=1e-12, atol=1e-16)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_backward_closed_form_on_polynomials(n):
    """(6) is exact at the phase-compensated point for a polynomial of degree n."""

    class Poly:
        t_start, t_end = 0.0, 1.0

        def derivative(self, t, m=0):
            c = np.polynomial.Polynomial([0] * n + [1.0]).deriv(m)
            return c(np.asarray(t, dtype=float))

    psi = BackwardDifferentiator(TS).apply(Poly(), n, 20)
    from math import factorial
    np.testing.assert_allclose(psi, factorial(n), rtol=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError, match="Ts must be a finite number > 0; got Ts=0"):
        MultirateZOHDifferentiator(0)
    with pytest.raises(ValueError, match="Ts must be a finite number > 0; got Ts=-0.005"):
        BackwardDifferentiator(-0.005)
    with pytest.raises(ValueError, match="order must be an integer >= 0; got order=-1"):
        MultirateZOHDifferentiator(TS).apply(ref4(), -1, 10)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        MultirateZOHDifferentiator(TS).apply(ref4(), 2, 0)
    with pytest.raises(TypeError, match="derivative"):
        MultirateZOHDifferentiator(TS).apply(np.zeros(4), 2, 4)
    with pytest.raises(ValueError, match="name must be one of"):
        make_differentiator("euler", TS)
    assert make_differentiator("mr", TS).name == "multirate"
