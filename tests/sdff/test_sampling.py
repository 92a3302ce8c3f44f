"""Sampler, lifting, lifted systems (15) and the exact ZOH of integrators (7), (16)."""

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.linalg import expm

from sdff.sampling import (
    integrator_cc, lift, lifted_system, unlift, zoh_discretize, zoh_integrator,
)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 6), Ts=st.floats(1e-4, 0.1))
def test_zoh_integrator_closed_form_matches_matrix_exponential(n, Ts):
    A, b, c = zoh_integrator(n, Ts)
    sys = integrator_cc(n)
    Ad, Bd = zoh_discretize(sys.A, sys.B, Ts)
    assert np.allclose(A, expm(np.asarray(sys.A) * Ts), rtol=1e-12, atol=0)
    assert np.allclose(b, Bd, rtol=1e-10, atol=1e-300)
    # and python-control's own ZOH agrees
    sysd = control.c2d(sys, Ts, method="zoh")
    assert np.allclose(sysd.B, b, rtol=1e-9)


def test_double_integrator_zoh_is_textbook():
    Ts = 0.005
    A, b, _ = zoh_integrator(2, Ts)
    assert np.array_equal(A, [[1, Ts], [0, 1]])
    assert np.allclose(b[:, 0], [Ts**2 / 2, Ts], rtol=1e-15)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 5), blocks=st.integers(1, 6), p=st.integers(1, 3), seed=st.integers(0, 2**31))
def test_lift_roundtrip_and_lifted_system(n, blocks, p, seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n * blocks, p))
    U = lift(u, n)
    assert U.shape == (blocks, n * p)
    assert np.array_equal(unlift(U, n, p), u)
    # lifted system simulation equals the original at rate Ts
    A = rng.normal(size=(3, 3))
    A *= 0.9 / max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
    sys = control.ss(A, rng.normal(size=(3, p)), rng.normal(size=(2, 3)), rng.normal(size=(2, p)), 0.01)
    lsys = lifted_system(sys, n)
    x = np.zeros(3)
    y_ref = []
    for k in range(n * blocks):
        y_ref.append(np.asarray(sys.C) @ x + np.asarray(sys.D) @ u[k])
        x = np.asarray(sys.A) @ x + np.asarray(sys.B) @ u[k]
    xl = np.zeros(3)
    y_l = []
    for i in range(blocks):
        y_l.append(np.asarray(lsys.C) @ xl + np.asarray(lsys.D) @ U[i])
        xl = np.asarray(lsys.A) @ xl + np.asarray(lsys.B) @ U[i]
    assert np.allclose(unlift(np.array(y_l), n, 2), np.array(y_ref), rtol=1e-10, atol=1e-12)
    assert np.allclose(xl, x, rtol=1e-10, atol=1e-12)
    assert lsys.dt == pytest.approx(n * 0.01)


def test_bad_inputs():
    with pytest.raises(ValueError, match="multiple of n=3"):
        lift(np.zeros(7), 3)
    with pytest.raises(ValueError, match="Ts must be a finite number > 0; got Ts=-0.1"):
        zoh_integrator(2, -0.1)
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        zoh_integrator(0, 0.1)
    with pytest.raises(ValueError, match="discrete-time"):
        lifted_system(control.ss(-1, 1, 1, 0), 2)
