"""Point-to-point reference trajectories with exact derivatives.

An n-th order point-to-point profile (n = 1..4) has a piecewise-constant n-th
derivative, as in Lambrechts, Boerlage and Steinbuch (2005), the paper's ref. [16].
The profile used for the references of section 4.2 and 6.2 is the 4th-order one
(piecewise-constant snap), called "4th order polynomial trajectory" in the paper.

Construction
------------
The velocity of a symmetric n-th order profile is the convolution of one box of width
``w1`` and height ``V`` with ``n - 1`` unit-area boxes of widths ``w2 >= ... >= wn``
(the convolution form of Lambrechts' timings: for n = 4, ``w4 = t_s``,
``w3 = t_s + t_j``, ``w2 = 2 t_s + t_j + t_a`` and ``w1 = 4 t_s + 2 t_j + t_a + t_v``).
Provided ``w_i >= w_{i+1} + ... + w_n`` (no overlapping pulses), the peak of the
k-th derivative is ``U * w_n * ... * w_{k+1}`` with ``U`` the peak n-th derivative,
and the distance is ``U * w_n * ... * w_1``. The widths are planned greedily from
the highest order down, each as long as the bounds allow, which is Lambrechts'
algorithm written for any order.

The resulting piecewise polynomial is held in local coordinates (the representation and
the arithmetic of :class:`scipy.interpolate.PPoly`, in numpy: :class:`PiecewisePolynomial`),
so every derivative is exact (no numerical differentiation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from fractions import Fraction
from itertools import combinations
from math import factorial, prod
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from sdff._validation import check_finite_array, check_int, check_positive

__all__ = [
    "as_reference",
    "Trajectory",
    "PointToPoint",
    "PiecewisePolynomial",
    "ZeroTrajectory",
    "Reference",
    "plan_point_to_point",
]

_BOUND_NAMES = ("v_max", "a_max", "j_max", "s_max")


@runtime_checkable
class Trajectory(Protocol):
    """A SISO reference r(t) with exact derivatives of any order."""

    t_start: float
    t_end: float

    def derivative(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """Return the m-th time derivative of r at the times ``t``."""
        ...


def _as_times(t: np.ndarray | float) -> np.ndarray:
    arr = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError("t must hold finite times; got non-finite entries")
    return arr


@dataclass(frozen=True)
class ZeroTrajectory:
    """The all-zero reference (e.g. R_z = 0 in section 6.2); every derivative is 0."""

    t_start: float = 0.0
    t_end: float = 0.0

    def derivative(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """Return zeros shaped like ``t`` for any derivative order ``m >= 0``."""
        check_int("m", m, minimum=0)
        return np.zeros_like(_as_times(t))

    @property
    def duration(self) -> float:
        """Duration of the motion (0)."""
        return 0.0


class PiecewisePolynomial:
    r"""A piecewise polynomial in the local power basis, evaluated as :class:`scipy.interpolate.PPoly` does.

    :math:`p(t) = \sum_{m=0}^{K-1} c_{m,i}\,(t - x_i)^{K-1-m}` on :math:`[x_i, x_{i+1})` (the
    last interval closed, extrapolated beyond the ends with the end polynomials), summed in
    ascending powers as PPoly's compiled ``evaluate`` sums them, so both give the same bits;
    numpy only (importing scipy.interpolate costs more than a campaign's set-up).

    Parameters
    ----------
    c : ndarray, shape (K, n_intervals)
        Coefficients, highest power first.
    x : ndarray, shape (n_intervals + 1,)
        Strictly increasing breakpoints.
    """

    def __init__(self, c: np.ndarray, x: np.ndarray) -> None:
        self.c = np.ascontiguousarray(c, dtype=float)
        self.x = np.ascontiguousarray(x, dtype=float)
        if self.c.ndim != 2 or self.x.shape != (self.c.shape[1] + 1,):
            raise ValueError(f"c must have shape (K, n) and x shape (n + 1,); got {self.c.shape} and {self.x.shape}")

    def derivative(self, nu: int = 1) -> "PiecewisePolynomial":
        """The ``nu``-th derivative (coefficients times rising factorials, as PPoly.derivative)."""
        nu = check_int("nu", nu, minimum=0)
        c2 = self.c[:-nu].copy() if nu else self.c.copy()
        if c2.shape[0] == 0:
            c2 = np.zeros((1, self.c.shape[1]))
        factor = np.array([float(prod(range(a, a + nu))) for a in range(c2.shape[0], 0, -1)])
        c2 *= factor[:, None]
        return PiecewisePolynomial(c2, self.x)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Values at ``t`` (any shape)."""
        tt = np.asarray(t, dtype=float)
        flat = tt.ravel()
        i = np.clip(np.searchsorted(self.x, flat, side="right") - 1, 0, self.x.size - 2)
        s = flat - self.x[i]
        K = self.c.shape[0]
        res = np.zeros_like(s)
        z = np.ones_like(s)
        for kp in range(K):
            res = res + self.c[K - kp - 1, i] * z
            if kp < K - 1:
                z = z * s
        return res.reshape(tt.shape)


class PointToPoint:
    """An n-th order point-to-point profile with piecewise-constant n-th derivative.

    Use :func:`plan_point_to_point` to create one from a distance and bounds.

    Parameters
    ----------
    order : int
        Order n (1..4) of the profile: the n-th derivative is piecewise constant.
    distance : float
        Signed displacement (the profile starts at rest at 0 and ends at rest here).
    widths : sequence of float
        Convolution widths ``(w1, ..., wn)`` in seconds (see module docstring).
    t_start : float
        Time at which the motion starts; the profile is at rest before it.

    Notes
    -----
    Derivatives of order ``m <= n`` are exact piecewise polynomials (right-continuous
    at breakpoints). For ``m > n`` the derivative is zero except for Dirac impulses
    at the breakpoints, which are not represented: 0 is returned.
    """

    def __init__(self, order: int, distance: float, widths: Sequence[float], t_start: float = 0.0):
        self.order = check_int("order", order, minimum=1)
        self.distance = float(distance)
        self.widths = tuple(float(w) for w in widths)
        if len(self.widths) != self.order:
            raise ValueError(
                f"widths must have length order={self.order}; got {len(self.widths)} widths"
            )
        for i, w in enumerate(self.widths):
            check_positive(f"widths[{i}]", w)
        self.t_start = float(t_start)
        n = self.order
        w = self.widths
        scale = float(np.prod(w[1:])) if n > 1 else 1.0
        self.peak_nth = self.distance / (w[0] * scale)  # U, signed
        coeffs, knots, duration = _exact_profile(n, self.distance, self.widths, self.peak_nth)
        self._pp = PiecewisePolynomial(coeffs, knots + self.t_start)
        self._pp_derivs = [self._pp] + [self._pp.derivative(m) for m in range(1, n + 1)]
        self.t_end = self.t_start + duration

    @property
    def duration(self) -> float:
        """Duration of the motion in seconds."""
        return self.t_end - self.t_start

    def peak(self, m: int) -> float:
        """Peak absolute value of the m-th derivative (1 <= m <= order)."""
        m = check_int("m", m, minimum=1)
        if m > self.order:
            raise ValueError(f"m must be <= order={self.order}; got m={m}")
        return abs(self.peak_nth) * float(np.prod(self.widths[m:]))

    def derivative(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """Exact m-th derivative of the profile at times ``t``.

        Parameters
        ----------
        t : array_like
            Times in seconds (any shape).
        m : int
            Derivative order, ``m >= 0``.

        Returns
        -------
        ndarray
            Same shape as ``t``. Before ``t_start`` the profile rests at 0, after
            ``t_end`` at ``distance``.
        """
        m = check_int("m", m, minimum=0)
        tt = _as_times(t)
        if m > self.order:
            return np.zeros_like(tt)
        tc = np.clip(tt, self.t_start, self.t_end)
        out = np.asarray(self._pp_derivs[m](tc), dtype=float)
        if m == 0:
            out = np.where(tt >= self.t_end, self.distance, out)
            out = np.where(tt <= self.t_start, 0.0, out)
        else:
            out = np.where((tt < self.t_start) | (tt >= self.t_end), 0.0, out)
        return out.reshape(tt.shape)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Position r(t)."""
        return self.derivative(t, 0)

    def __repr__(self) -> str:
        return (
            f"PointToPoint(order={self.order}, distance={self.distance!r}, "
            f"widths={self.widths!r}, t_start={self.t_start!r})"
        )


@lru_cache(maxsize=256)
def _exact_profile(n: int, distance: float, w: tuple[float, ...], peak_nth: float
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """The local Taylor coefficients, knots and duration of a profile (:class:`PointToPoint`), read-only.

    A pure function of the order, distance and widths, memoised: the exact rational
    arithmetic is the costliest part of a campaign's set-up, and a sweep or a resumed
    campaign plans the same profiles again and again.
    """
    # the n-th derivative: sum over subsets S of {w1..w_{n-1}} of (-1)^|S| U box(w_n) at sum(S).
    # The event times and the Taylor coefficients below are computed in exact rational
    # arithmetic from the (float) widths: the truncated powers cancel (for a long profile
    # they are ~1e10 times the result), so event times rounded to doubles alone moved
    # the end position by 1e-8 relative; each coefficient is rounded once at the end.
    wq = [Fraction(x) for x in w]
    prod_w = Fraction(1)
    for x in wq:
        prod_w *= x
    U = Fraction(distance) / prod_w  # exact: the profile ends exactly at the distance
    events: list[tuple[Fraction, int]] = []
    for k in range(n):
        for subset in combinations(range(n - 1), k):
            start = sum((wq[i] for i in subset), Fraction(0))
            sign = (-1) ** k
            events.append((start, sign))
            events.append((start + wq[n - 1], -sign))
    duration = float(sum(wq, Fraction(0)))
    times = sorted({float(t) for t, _ in events})
    tol = 1e-12 * duration
    knots = [times[0]]
    for tk in times[1:]:
        if tk - knots[-1] > tol:
            knots.append(tk)
    knots = np.array(knots)
    knots[-1] = duration
    mids = 0.5 * (knots[:-1] + knots[1:])
    levels = [peak_nth * sum(sg for t, sg in events if t <= Fraction(float(mid))) for mid in mids]
    # local Taylor coefficients at each knot: x^(i)(t) = sum_e c_e (t - tau_e)_+^(n-i) / (n-i)!
    coeffs = np.zeros((n + 1, len(mids)))
    for j, lev in enumerate(levels):
        kj = Fraction(float(knots[j]))
        on = [(U * sg, kj - t) for t, sg in events if kj >= t]
        for i in range(n):
            p_ = n - i
            xi = sum((c_ * dt**p_ for c_, dt in on), Fraction(0))
            coeffs[n - i, j] = float(xi / (factorial(p_) * factorial(i)))
        coeffs[0, j] = lev / factorial(n)
    coeffs.flags.writeable = False
    knots.flags.writeable = False
    return coeffs, knots, duration


def _greedy_widths(distance: float, bounds: Sequence[float]) -> list[float]:
    """Plan widths (w1..wn) with the n-th derivative at its bound, greedily from wn down."""
    n = len(bounds)
    U = bounds[-1]  # peak n-th derivative
    X = abs(distance)
    if n == 1:
        return [X / bounds[0]]
    widths: dict[int, float] = {}  # index i (1-based) -> w_i

    def profile(i: int, tau: float) -> dict[int, float]:
        """Widths with w_i = tau, higher ones fixed, lower ones minimal."""
        w = dict(widths)
        w[i] = tau
        for k in range(i - 1, 0, -1):
            w[k] = sum(w[j] for j in range(k + 1, n + 1))
        return w

    def peaks(w: dict[int, float]) -> list[float]:
        # peak of derivative order k (k = 0 distance, 1 velocity, ... n-1)
        out = []
        for k in range(n):
            out.append(U * float(np.prod([w[j] for j in range(k + 1, n + 1)])))
        return out

    limits = [X] + list(bounds[:-1])  # limits for derivative orders 0..n-1
    for i in range(n, 1, -1):
        lower = sum(widths[j] for j in range(i + 1, n + 1)) if i < n else 0.0
        # upper bound from the bound on derivative order i-1 (peak = U w_n...w_i)
        hi = limits[i - 1] / (U * float(np.prod([widths[j] for j in range(i + 1, n + 1)])))
        if hi < lower:
            hi = lower
        w_try = profile(i, hi)
        # only the bounds on derivative orders 0..i-1 depend on w_i
        if all(p <= lim * (1 + 1e-12) for p, lim in zip(peaks(w_try)[:i], limits[:i])):
            widths[i] = hi
            continue
        # shrink tau until every lower-order bound (and the distance) is met
        def worst(tau: float) -> float:
            pk = peaks(profile(i, tau))[:i]
            return max(p / lim for p, lim in zip(pk, limits[:i])) - 1.0

        a = max(lower, 1e-300)
        if worst(a) > 0:
            # even the minimum width violates: only possible through the ordering
            widths[i] = lower
            continue
        from scipy.optimize import brentq

        widths[i] = brentq(worst, a, hi, xtol=1e-15 * hi, rtol=4 * np.finfo(float).eps)
    # w1 from the distance
    prod = float(np.prod([widths[j] for j in range(2, n + 1)]))
    widths[1] = X / (U * prod)
    return [widths[k] for k in range(1, n + 1)]


@lru_cache(maxsize=256)
def _planned_widths(distance: float, bounds: tuple[float, ...]) -> tuple[float, ...]:
    """:func:`_greedy_widths`, memoised (a pure function of its arguments)."""
    return tuple(_greedy_widths(distance, bounds))


def plan_point_to_point(
    distance: float,
    order: int,
    *,
    v_max: float,
    a_max: float | None = None,
    j_max: float | None = None,
    s_max: float | None = None,
    t_start: float = 0.0,
) -> PointToPoint | ZeroTrajectory:
    """Plan an n-th order point-to-point profile from a displacement and bounds.

    Parameters
    ----------
    distance : float
        Signed displacement in the trajectory's unit (e.g. m). ``0`` returns a
        :class:`ZeroTrajectory`.
    order : int
        Profile order n = 1..4; the n-th derivative is piecewise constant.
    v_max, a_max, j_max, s_max : float
        Bounds on velocity, acceleration, jerk and snap (> 0). Exactly the first
        ``order`` bounds must be given: order 1 uses ``v_max``, order 4 all four.
    t_start : float
        Start of the motion; the profile rests before it.

    Returns
    -------
    PointToPoint
        The profile; its n-th derivative is at ``±bound`` whenever it is non-zero.

    Raises
    ------
    ValueError
        If a bound is missing, non-positive or non-finite, if a bound beyond the order
        is given (inconsistent request), or if ``distance`` or ``t_start`` is not finite.
    """
    order = check_int("order", order, minimum=1)
    if order > 4:
        raise ValueError(f"order must be 1, 2, 3 or 4; got order={order}")
    given = {"v_max": v_max, "a_max": a_max, "j_max": j_max, "s_max": s_max}
    bounds = []
    for k, name in enumerate(_BOUND_NAMES):
        val = given[name]
        if k < order:
            if val is None:
                raise ValueError(
                    f"{name} is required for an order-{order} profile; got {name}=None"
                )
            bounds.append(check_positive(name, val))
        elif val is not None:
            raise ValueError(
                f"{name} does not apply to an order-{order} profile (its "
                f"{_BOUND_NAMES[order - 1][0]}-derivative is the highest bounded one); "
                f"got {name}={val!r}. Raise order or drop {name}."
            )
    d = float(check_finite_array("distance", distance))
    t0 = float(check_finite_array("t_start", t_start))
    if d == 0.0:
        return ZeroTrajectory(t_start=t0, t_end=t0)
    widths = list(_planned_widths(d, tuple(bounds)))
    return PointToPoint(order, d, widths, t_start=t0)


class Reference:
    """A multi-axis reference built from SISO trajectories, one per output axis.

    Parameters
    ----------
    axes : sequence of Trajectory
        One SISO trajectory per axis (e.g. y and R_z).
    names : sequence of str, optional
        Axis names; default ``("y", "rz")`` for two axes, else ``("r0", "r1", ...)``.
    """

    def __init__(self, axes: Sequence[Trajectory], names: Sequence[str] | None = None):
        axes = list(axes)
        if not axes:
            raise ValueError("axes must hold at least one trajectory; got none")
        for i, a in enumerate(axes):
            if not hasattr(a, "derivative"):
                raise TypeError(
                    f"axes[{i}] must be a trajectory with a derivative(t, m) method; got {a!r}"
                )
        if names is None:
            names = ("y", "rz") if len(axes) == 2 else tuple(f"r{i}" for i in range(len(axes)))
        names = tuple(str(n) for n in names)
        if len(names) != len(axes):
            raise ValueError(
                f"names must have one entry per axis ({len(axes)}); got {len(names)} names"
            )
        self._axes = axes
        self.names = names

    @property
    def n_axes(self) -> int:
        """Number of axes."""
        return len(self._axes)

    @property
    def t_start(self) -> float:
        """Earliest start of any axis."""
        return min(a.t_start for a in self._axes)

    @property
    def t_end(self) -> float:
        """Latest end of any axis."""
        return max(a.t_end for a in self._axes)

    @property
    def duration(self) -> float:
        """Span from the earliest start to the latest end."""
        return self.t_end - self.t_start

    def axis(self, i: int) -> Trajectory:
        """The SISO trajectory of axis ``i``."""
        return self._axes[i]

    def derivative(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """m-th derivative of every axis at times ``t``; shape ``(len(t), n_axes)``."""
        tt = np.atleast_1d(_as_times(t))
        return np.stack([a.derivative(tt, m) for a in self._axes], axis=-1)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Positions of every axis, shape ``(len(t), n_axes)``."""
        return self.derivative(t, 0)


def as_reference(reference: object, n_y: int) -> "Reference | None":
    """Wrap a SISO trajectory into a :class:`Reference`; check the axis count."""
    if reference is None:
        return None
    if not isinstance(reference, Reference):
        reference = Reference([reference], names=("r0",) if n_y == 1 else None)
    if reference.n_axes != n_y:
        raise ValueError(
            f"reference must have one axis per plant output (n_y={n_y}); "
            f"got a reference with {reference.n_axes} axes"
        )
    return reference
