"""Point-to-point trajectories: bounds, rest states, exact derivatives, bad input."""

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from sdff.trajectory import PointToPoint, Reference, ZeroTrajectory, plan_point_to_point

BOUNDS = dict(v_max=0.05, a_max=1.0, j_max=50.0, s_max=2000.0)
NAMES = ["v_max", "a_max", "j_max", "s_max"]


def _plan(order, distance=1e-2, scale=1.0, t_start=0.0):
    kw = {k: BOUNDS[k] * scale for k in NAMES[:order]}
    return plan_point_to_point(distance, order, t_start=t_start, **kw)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_rest_to_rest_and_bounds(order):
    p = _plan(order)
    t = np.linspace(p.t_start - 0.1, p.t_end + 0.1, 40001)
    assert p.derivative(p.t_end + 1.0) == pytest.approx(1e-2, abs=1e-17)
    assert p.derivative(p.t_start - 1.0) == 0.0
    for m in range(1, order + 1):
        peak = np.max(np.abs(p.derivative(t, m)))
        assert peak <= BOUNDS[NAMES[m - 1]] * (1 + 1e-9)
    # the highest-order bound is always used: the n-th derivative is bang-zero-bang
    nth = p.derivative(t, order)
    levels = np.unique(np.round(np.abs(nth) / BOUNDS[NAMES[order - 1]], 9))
    assert set(levels) <= {0.0, 1.0}
    # one bound is active among the lower orders (time-optimal greedy plan)
    ratios = [np.max(np.abs(p.derivative(t, m))) / BOUNDS[NAMES[m - 1]] for m in range(1, order + 1)]
    assert max(ratios) == pytest.approx(1.0, rel=1e-6)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_derivatives_are_exact_integrals(order):
    """On every polynomial piece, Gauss-Legendre (exact for the degree) of the (m+1)-th
    derivative equals the increment of the continuous m-th derivative."""
    p = _plan(order, t_start=0.01)
    knots = np.linspace(p.t_start - 0.05, p.t_end + 0.05, 7)
    knots = np.unique(np.concatenate([knots, p._pp.x]))
    xg, wg = np.polynomial.legendre.leggauss(order + 2)
    for m in range(order):
        for a, b in zip(knots[:-1], knots[1:]):
            mid, half = 0.5 * (a + b), 0.5 * (b - a)
            integral = float(np.sum(wg * p.derivative(mid + half * xg, m + 1)) * half)
            inc = float(p.derivative(b, m) - p.derivative(a, m))
            scale = p.peak(m) if m else abs(p.distance)
            assert integral == pytest.approx(inc, abs=1e-12 * scale)


@settings(max_examples=40, deadline=None)
@given(
    order=st.integers(1, 4),
    distance=st.floats(1e-6, 1.0) | st.floats(-1.0, -1e-6),
    scale=st.floats(0.01, 100.0),
)
@example(order=4, distance=1.0, scale=0.046875)  # a 427 s profile: double event times left 1e-9 at the midpoint
def test_property_end_state_and_symmetry(order, distance, scale):
    p = _plan(order, distance=distance, scale=scale)
    assert isinstance(p, PointToPoint)
    mid = 0.5 * (p.t_start + p.t_end)
    # symmetric profile: velocity symmetric about the midpoint, position point-symmetric
    s = np.linspace(0, p.duration / 2, 50)[1:-1]
    v1 = p.derivative(mid - s, 1)
    v2 = p.derivative(mid + s, 1)
    assert np.allclose(v1, v2, rtol=1e-7, atol=1e-9 * abs(distance) / p.duration)
    assert float(p.derivative(np.array([mid]), 0)[0]) == pytest.approx(distance / 2, rel=1e-9)
    assert float(p.derivative(np.array([p.t_end]), 0)[0]) == distance


def test_zero_and_multi_axis():
    z = plan_point_to_point(0.0, 4, **BOUNDS)
    assert isinstance(z, ZeroTrajectory)
    ref = Reference([_plan(4), ZeroTrajectory()])
    t = np.linspace(0, 1, 11)
    out = ref.derivative(t, 2)
    assert out.shape == (11, 2) and np.all(out[:, 1] == 0)
    assert ref.names == ("y", "rz")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(order=4, v_max=1.0, a_max=1.0, j_max=1.0), "s_max is required"),
        (dict(order=2, v_max=-1.0, a_max=1.0), "v_max must be a finite number > 0"),
        (dict(order=2, v_max=1.0, a_max=float("nan")), "a_max must be a finite number > 0"),
        (dict(order=1, v_max=1.0, a_max=1.0), "a_max does not apply to an order-1"),
        (dict(order=5, v_max=1.0), "order must be 1, 2, 3 or 4"),
        (dict(order=0, v_max=1.0), "order must be an integer >= 1"),
    ],
)
def test_bad_bounds(kwargs, match):
    with pytest.raises(ValueError, match=match):
        plan_point_to_point(1.0, **kwargs)


def test_bad_distance():
    with pytest.raises(ValueError, match="distance must be finite"):
        plan_point_to_point(float("inf"), 1, v_max=1.0)


@settings(max_examples=20, deadline=None)
@given(order=st.integers(1, 4), distance=st.floats(1e-3, 1.0), t_start=st.floats(0.0, 1.0))
def test_memoised_profile_equals_a_fresh_computation(order, distance, t_start):
    """The memoised planning (widths, exact coefficients) gives bit for bit what a fresh computation gives."""
    from sdff import trajectory as tr

    bounds = dict(zip(("v_max", "a_max", "j_max", "s_max"), (0.4, 4.0, 80.0, 2000.0)[:order]))
    first = plan_point_to_point(distance, order, t_start=t_start, **bounds)
    again = plan_point_to_point(distance, order, t_start=t_start, **bounds)  # from the caches
    widths = tr._greedy_widths(distance, list(bounds.values()))
    fresh = tr._exact_profile.__wrapped__(order, distance, tuple(widths), first.peak_nth)
    cached = tr._exact_profile(order, distance, tuple(widths), first.peak_nth)
    assert list(first.widths) == widths
    np.testing.assert_array_equal(cached[0], fresh[0])
    np.testing.assert_array_equal(cached[1], fresh[1])
    assert cached[2] == fresh[2]
    t = np.linspace(t_start - 0.1, first.t_end + 0.1, 257)
    for m in range(order + 1):
        np.testing.assert_array_equal(first.derivative(t, m), again.derivative(t, m))
    with pytest.raises(ValueError):  # the shared arrays are read-only: no trajectory can change another's
        cached[0][0, 0] = 1.0
