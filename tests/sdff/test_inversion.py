"""Multirate feedforward: perfect state tracking every n samples, any realisation."""

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sdff.inversion import MultirateFeedforward
from sdff.simulate import simulate_sampled_data
from sdff.trajectory import plan_point_to_point

TS = 0.005


def ref():
    return plan_point_to_point(1e-2, 4, v_max=0.05, a_max=1.0, j_max=50.0, s_max=2000.0, t_start=0.02)


G2 = control.tf([1], [4e-4, 8e-2, 4])
G4 = control.tf([1], [2e-4 * 2e-4 / 20, 0, 4e-4, 0, 0])


@pytest.mark.parametrize("G, n", [(G2, 2), (G4, 4)])
def test_perfect_state_tracking_every_n_samples(G, n):
    r = ref()
    N = 240
    mr = MultirateFeedforward(G, TS)
    assert mr.n == n
    u = mr.feedforward(r, N)
    res = simulate_sampled_data(G, TS, N, u_ff=u, reference=r, fine=10)
    Xr = mr.reference_states(r, N // n)
    np.testing.assert_allclose(res.x[::n], Xr, rtol=0, atol=1e-9 * np.max(np.abs(Xr)))
    np.testing.assert_allclose(res.e[::n, 0], 0.0, atol=1e-12 * r.distance)
    assert np.max(np.abs(res.e_fine)) > 1e-9  # intersample error exists (4th-order ref)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_any_realisation(seed):
    """A random similarity transform of the plant gives the same input and tracking."""
    rng = np.random.default_rng(seed)
    sys = control.ss(G2)
    Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
    T = Q @ np.diag(rng.uniform(0.5, 2.0, size=2)) @ Q.T @ np.linalg.qr(rng.normal(size=(2, 2)))[0]
    # cond(T) <= 4: rounding in the transformed realisation stays at ~1e-13 relative
    sysT = control.ss(T @ sys.A @ np.linalg.inv(T), T @ sys.B, sys.C @ np.linalg.inv(T), sys.D)
    r = ref()
    u1 = MultirateFeedforward(sys, TS).feedforward(r, 120)
    u2 = MultirateFeedforward(sysT, TS).feedforward(r, 120)
    np.testing.assert_allclose(u2, u1, rtol=1e-7, atol=1e-9 * np.max(np.abs(u1)))
    res = simulate_sampled_data(sysT, TS, 120, u_ff=u2, reference=r)
    np.testing.assert_allclose(res.e[::2, 0], 0, atol=1e-10 * r.distance)


def test_rejects_plants_with_zeros_and_bad_input():
    with pytest.raises(ValueError, match="no finite zeros"):
        MultirateFeedforward(control.tf([1, 3], [1, 2, 5]), TS)
    with pytest.raises(ValueError, match="SISO"):
        MultirateFeedforward(control.ss(np.eye(2) * -1, np.eye(2), np.eye(2), 0), TS)
    with pytest.raises(ValueError, match="Ts must be a finite number > 0; got Ts=0.0"):
        MultirateFeedforward(G2, 0.0)
    with pytest.raises(ValueError, match="continuous-time"):
        MultirateFeedforward(control.tf([1], [1, -0.5], 0.1), TS)
