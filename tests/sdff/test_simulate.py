"""Exact sampled-data simulation: ZOH of integrators, closed loop, errors, bad input."""

import control
import numpy as np
import pytest

from sdff.simulate import simulate_sampled_data
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point


def test_zoh_integrator_intersample_is_exact_polynomial():
    """A held step into 1/s^2 gives y(t) = u t^2 / 2 between samples, to rounding."""
    Ts, F = 0.01, 10
    u = np.array([2.0, -1.0, 0.5, 0.0])
    res = simulate_sampled_data(control.tf([1], [1, 0, 0]), Ts, 4, u_ff=u, fine=F)
    t = res.t_fine
    # closed form: piecewise quadratic from the held input
    y = np.zeros_like(t)
    v = 0.0
    p = 0.0
    for k in range(4):
        tau = t[k * F:(k + 1) * F] - k * Ts
        y[k * F:(k + 1) * F] = p + v * tau + 0.5 * u[k] * tau**2
        p, v = p + v * Ts + 0.5 * u[k] * Ts**2, v + u[k] * Ts
    np.testing.assert_allclose(res.y_fine[:, 0], y, rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(res.y[:, 0], res.y_fine[::F, 0])


def test_not_forced_response_linear_interpolation():
    """python-control's forced_response interpolates linearly: it differs from the ZOH."""
    Ts = 0.01
    G = control.tf([1], [1, 0])
    u = np.array([1.0, 0.0, 0.0])
    res = simulate_sampled_data(G, Ts, 3, u_ff=u, fine=1)
    assert res.y[1, 0] == pytest.approx(Ts, rel=1e-14)  # ZOH: integral of a held 1 over Ts
    fr = control.forced_response(G, T=np.arange(3) * Ts, U=u)
    assert abs(fr.outputs[1] - Ts) > 0.4 * Ts  # the linear interpolation gives Ts/2


def test_closed_loop_matches_python_control_discrete_loop():
    Ts = 1 / 128
    G = control.tf([1], [0.2, 0.5, 10.0])
    K = control.c2d(control.tf([40.0, 200.0], [0.002, 1]), Ts, "tustin")
    r = plan_point_to_point(1e-3, 2, v_max=0.01, a_max=0.2, t_start=0.05)
    N = 200
    res = simulate_sampled_data(G, Ts, N, reference=r, controller=K, fine=8)
    Gd = control.c2d(G, Ts, "zoh")
    T = control.feedback(Gd * K, 1)
    rk = r.derivative(np.arange(N) * Ts)
    yk = control.forced_response(T, T=np.arange(N) * Ts, U=rk).outputs
    np.testing.assert_allclose(res.y[:, 0], yk, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(res.e, res.r - res.y)
    np.testing.assert_allclose(res.u, res.u_ff + res.u_fb)


def test_bad_inputs():
    G = control.tf([1], [1, 0, 0])
    with pytest.raises(ValueError, match=r"u_ff must have shape \(n_samples, n_u\)=\(10, 1\); got shape \(9, 1\)"):
        simulate_sampled_data(G, 0.01, 10, u_ff=np.zeros((9, 1)))
    with pytest.raises(ValueError, match="Ts must be a finite number > 0; got Ts=-0.01"):
        simulate_sampled_data(G, -0.01, 10)
    with pytest.raises(ValueError, match="fine must be an integer >= 1; got fine=0"):
        simulate_sampled_data(G, 0.01, 10, fine=0)
    with pytest.raises(TypeError, match="fine must be an integer; got fine=2.5"):
        simulate_sampled_data(G, 0.01, 10, fine=2.5)
    with pytest.raises(ValueError, match="u_ff must be finite"):
        simulate_sampled_data(G, 0.01, 2, u_ff=np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="one axis per plant output"):
        simulate_sampled_data(G, 0.01, 2, reference=Reference([ZeroTrajectory(), ZeroTrajectory()]))
    with pytest.raises(ValueError, match="controller must be discrete with dt=Ts"):
        simulate_sampled_data(G, 0.01, 2, controller=control.tf([1], [1, 1]))
