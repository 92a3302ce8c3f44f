"""sdff.trajectory.PiecewisePolynomial gives the bits scipy.interpolate.PPoly gives (values and derivatives)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from sdff.trajectory import PiecewisePolynomial, plan_point_to_point


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 6), n=st.integers(1, 9))
def test_equals_ppoly_bit_for_bit(seed, K, n):
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(0.01, 1.0, n + 1)) - rng.uniform(0, 2)
    c = rng.normal(size=(K, n)) * 10.0 ** rng.integers(-6, 6, size=(K, 1))
    t = np.concatenate([rng.uniform(x[0] - 1, x[-1] + 1, 200), x, [x[0] - 3, x[-1] + 3]])
    ours, ref = PiecewisePolynomial(c, x), PPoly(c, x, extrapolate=True)
    for nu in range(K + 1):
        a, b = ours.derivative(nu), ref.derivative(nu)
        assert np.array_equal(a.c, b.c)
        assert np.array_equal(a(t), b(t))  # exact: same arithmetic in the same order


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_profile_derivatives_equal_ppoly(order):
    bounds = dict(list({"v_max": 0.05, "a_max": 2.0, "j_max": 200.0, "s_max": 4e4}.items())[:order])
    p = plan_point_to_point(1e-3, order, t_start=0.1, **bounds)
    ref = PPoly(p._pp.c, p._pp.x, extrapolate=True)
    t = np.clip(np.linspace(0.0, 1.0, 1025), p.t_start, p.t_end)
    for m in range(order + 1):
        assert np.array_equal(p._pp_derivs[m](t), ref.derivative(m)(t))


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="c must have shape"):
        PiecewisePolynomial(np.zeros((2, 3)), np.arange(3.0))
