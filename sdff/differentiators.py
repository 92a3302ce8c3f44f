r"""Sampled-data differentiators (Definition 4): continuous reference -> discrete basis.

Three differentiators, each a first-class object with the paper's name:

* :class:`BackwardDifferentiator` -- backward differences with phase compensation, eq. (6);
* :class:`SingleRateZOHDifferentiator` -- inverse of the ZOH-discretised n-th order
  integrator with a one-sample shift, eq. (8) (closed form eq. (25) for n = 2);
* :class:`MultirateZOHDifferentiator` -- inverse of the n-sample lifted state equation of
  the ZOH-discretised integrator, eq. (23); it satisfies state compatibility (10) exactly
  at every n-th sample.

All three expose ``apply(trajectory, order, n_samples)`` returning
:math:`\Psi_{order}[k]` for ``k = 0..n_samples-1`` (order 0 returns the samples
``r[k]``). The reference may be any object with ``derivative(t, m)``; it is read at the
times it needs, including beyond ``n_samples * Ts`` (the non-causal preview that a
feedforward can use since the reference is known in advance) and before ``t = 0``
(where a trajectory rests at its initial value).
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from math import comb, factorial

from typing import TYPE_CHECKING

import numpy as np

from sdff._validation import check_int, check_positive
from sdff.registry import DIFFERENTIATORS
from sdff.sampling import multirate_sample, zoh_integrator

if TYPE_CHECKING:  # python-control and scipy.signal are imported where used (start-up time)
    import control

__all__ = [
    "Differentiator",
    "BackwardDifferentiator",
    "SingleRateZOHDifferentiator",
    "MultirateZOHDifferentiator",
    "SingleRatePoleWarning",
    "make_differentiator",
    "eulerian_polynomial",
]


class SingleRatePoleWarning(UserWarning):
    """The single-rate ZOH differentiator has an oscillating pole at z = -1 (eq. 25)."""


class Differentiator(ABC):
    """A sampled-data differentiator xi with sampling time ``Ts`` (Definition 4)."""

    name: str = ""

    def __init__(self, Ts: float):
        self.Ts = check_positive("Ts", Ts)

    @abstractmethod
    def _apply(self, trajectory, order: int, n_samples: int) -> np.ndarray: ...

    def apply(self, trajectory, order: int, n_samples: int) -> np.ndarray:
        r"""Discrete basis signal :math:`\Psi_{order}[k] = \xi^{order} r(t)`, eq. (5).

        Parameters
        ----------
        trajectory : Trajectory
            SISO reference with ``derivative(t, m)``.
        order : int
            Derivative order (>= 0; 0 returns ``r[k] = r(k Ts)``).
        n_samples : int
            Number of samples ``N`` (>= 1).

        Returns
        -------
        ndarray, shape (n_samples,)
        """
        order = check_int("order", order, minimum=0)
        n_samples = check_int("n_samples", n_samples, minimum=1)
        if not hasattr(trajectory, "derivative"):
            raise TypeError(
                f"trajectory must have a derivative(t, m) method; got {type(trajectory).__name__}"
            )
        if order == 0:
            return np.asarray(trajectory.derivative(np.arange(n_samples) * self.Ts, 0), float)
        out = self._apply(trajectory, order, n_samples)
        if not np.all(np.isfinite(out)):
            raise FloatingPointError(
                f"{self.name} differentiator of order {order} produced non-finite values"
            )
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(Ts={self.Ts!r})"


class BackwardDifferentiator(Differentiator):
    r"""Backward differentiator with phase compensation, eq. (6).

    .. math::
        \xi_{bd}^n = \left(\frac{1-z^{-1}}{T_s}\right)^n z^{n/2} S \quad (n\ \text{even}),\qquad
        \left(\frac{1-z^{-1}}{T_s}\right)^n \frac{1+z^{-1}}{2} z^{(n+1)/2} S \quad (n\ \text{odd}).
    """

    name = "backward"

    @staticmethod
    def coefficients(order: int, Ts: float) -> tuple[np.ndarray, int]:
        """Return ``(p, s)``: coefficients ``p_j`` of ``z^{-j}`` and the forward shift ``s``."""
        order = check_int("order", order, minimum=1)
        Ts = check_positive("Ts", Ts)
        p = np.array([(-1.0) ** j * comb(order, j) for j in range(order + 1)]) / Ts**order
        if order % 2:
            p = np.convolve(p, [0.5, 0.5])
            return p, (order + 1) // 2
        return p, order // 2

    def transfer_function(self, order: int) -> control.TransferFunction:
        """The causal part of (6) as a discrete transfer function (the shift is ``coefficients()[1]``)."""
        p, _ = self.coefficients(order, self.Ts)
        den = np.zeros(len(p))
        den[0] = 1.0
        import control

        return control.tf(p, den, self.Ts)

    def _apply(self, trajectory, order: int, n_samples: int) -> np.ndarray:
        p, s = self.coefficients(order, self.Ts)
        idx = np.arange(n_samples)[:, None] + s - np.arange(len(p))[None, :]
        r = np.asarray(trajectory.derivative(idx * self.Ts, 0), dtype=float)
        return r @ p


def eulerian_polynomial(n: int) -> np.ndarray:
    r"""Coefficients (ascending powers of z) of the Eulerian polynomial :math:`A_n(z)`.

    The ZOH discretisation of :math:`1/s^n` is :math:`T_s^n A_n(z) / (n!(z-1)^n)`
    (Åström, Hagander, Sternby 1984, the paper's ref. [25]); e.g. ``A_2 = 1 + z``.
    """
    n = check_int("n", n, minimum=1)
    return np.array(
        [sum((-1) ** j * comb(n + 1, j) * (k + 1 - j) ** n for j in range(k + 1)) for k in range(n)],
        dtype=float,
    )


class SingleRateZOHDifferentiator(Differentiator):
    r"""Single-rate ZOH differentiator, eq. (8): :math:`\xi_{sr}^n = \{(S H_{nc} \mathcal{H}) z\}^{-1}`.

    In closed form :math:`\xi_{sr}^n(z) = n!(z-1)^n / (T_s^n\, z\, A_n(z))` with the Eulerian
    polynomial :math:`A_n`; for n = 2 this is eq. (25), with a pole at z = -1.

    ``apply`` feeds the one-sample-ahead reference ``z S r`` so that the ZOH-discretised
    integrator driven by :math:`\Psi_n` reproduces ``r[k]`` on-sample.

    Parameters
    ----------
    Ts : float
        Sampling time.
    stable_inversion : bool
        Orders >= 3 have unstable poles (roots of :math:`A_n` outside the unit circle).
        By default applying them raises ``ValueError``; with ``stable_inversion=True``
        the unstable part is applied anti-causally (van Zundert and Oomen 2018, ref. [18]).
        The oscillating pole at z = -1 (even orders) cannot be removed either way.
    """

    name = "single_rate"

    def __init__(self, Ts: float, *, stable_inversion: bool = False):
        super().__init__(Ts)
        self.stable_inversion = bool(stable_inversion)

    def transfer_function(self, order: int) -> control.TransferFunction:
        """:math:`\\xi_{sr}^n(z)` as a python-control discrete transfer function."""
        order = check_int("order", order, minimum=1)
        num = np.poly1d([1.0, -1.0]) ** order * factorial(order)
        den = np.poly1d(eulerian_polynomial(order)[::-1]) * np.poly1d([1.0, 0.0]) * self.Ts**order
        import control

        return control.tf(num.coeffs, den.coeffs, self.Ts)

    def poles(self, order: int) -> np.ndarray:
        """Poles of :math:`\\xi_{sr}^n`: z = 0 and the roots of :math:`A_n`."""
        order = check_int("order", order, minimum=1)
        roots = np.roots(eulerian_polynomial(order)[::-1]) if order > 1 else np.array([])
        return np.concatenate([[0.0], np.sort(np.real_if_close(roots))])

    def _apply(self, trajectory, order: int, n_samples: int) -> np.ndarray:
        from scipy.signal import lfilter

        n = order
        roots = self.poles(n)[1:]
        unstable = roots[np.abs(roots) > 1 + 1e-9]
        stable = roots[np.abs(roots) <= 1 + 1e-9]
        on_circle = stable[np.abs(np.abs(stable) - 1) < 1e-9]
        if unstable.size and not self.stable_inversion:
            raise ValueError(
                f"order={n} single-rate ZOH differentiator has unstable poles at "
                f"z={np.round(unstable, 4).tolist()} and would diverge; refusing. "
                "Pass stable_inversion=True to apply them anti-causally, or use the "
                "multirate ZOH differentiator."
            )
        if n >= 2:
            msg = (
                f"single-rate ZOH differentiator of order {n}: poles of A_{n} at "
                f"z={np.round(roots, 4).tolist()}"
            )
            if on_circle.size:
                msg += "; the pole at z=-1 makes the basis oscillate at the Nyquist frequency"
            if unstable.size:
                msg += "; unstable poles applied by stable (anti-causal) inversion"
            warnings.warn(msg, SingleRatePoleWarning, stacklevel=3)
        Ts = self.Ts
        # support: samples up to where the reference is at rest again, plus margins
        t_end = float(getattr(trajectory, "t_end", 0.0))
        k_end = max(n_samples, int(np.ceil(t_end / Ts)) + 1) + n + 2
        if unstable.size:
            # anti-causal transient decays like |1/p|^k: add enough samples after the end
            decay = float(np.min(np.abs(unstable)))
            k_end += int(np.ceil(40.0 / np.log(decay)))
        k = np.arange(k_end + n + 1)
        r0 = float(trajectory.derivative(np.array([0.0]), 0)[0])
        d = np.asarray(trajectory.derivative((k + 1) * Ts, 0), dtype=float) - r0  # z S r
        # v = (z - 1)^n d  (forward differences)
        coef = np.array([(-1.0) ** (n - j) * comb(n, j) for j in range(n + 1)])  # z^j weights
        L = k_end
        v = sum(coef[j] * d[j:j + L] for j in range(n + 1))
        # w = v / A_u(z), anti-causal (backward recursion, zero terminal state)
        if unstable.size:
            au = np.real(np.poly(unstable))[::-1]  # ascending powers, monic
            # sum_j au[j] w[k+j] = v[k] is a causal filter in reversed time, with poles 1/p
            w = lfilter([1.0], au, v[::-1])[::-1]
        else:
            w = v
        # Psi = n!/Ts^n * 1/(z A_s(z)) w  (causal); A_s monic
        a_s = np.real(np.poly(stable)) if stable.size else np.array([1.0])  # descending powers
        lead = float(eulerian_polynomial(n)[-1])  # leading coefficient of A_n
        b = np.zeros(len(a_s) + 1)
        b[-1] = factorial(n) / (Ts**n * lead)
        a = np.concatenate([a_s, [0.0]])
        psi = lfilter(b, a, w)
        return psi[:n_samples]


class MultirateZOHDifferentiator(Differentiator):
    r"""Multirate ZOH differentiator with state compatibility, eq. (23).

    .. math::
        \xi_{mr}^n = \mathcal{L}_n^{-1} \underline{B}_{nd}^{-1}(z^n I_n - \underline{A}_{nd})
        S_n [1, \tfrac{d}{dt}, \dots, \tfrac{d^{n-1}}{dt^{n-1}}]^T

    Over each block of n samples starting at ``t = i n Ts`` the n inputs are chosen so
    that the ZOH-discretised n-th order integrator moves exactly from the reference state
    :math:`\bar r_n[i]` (position and its first n-1 derivatives, eq. 22) to
    :math:`\bar r_n[i+1]`. State compatibility (10) therefore holds to rounding at every
    n-th sample.

    Notes
    -----
    Lengths that are not a multiple of ``n``: the last, partial block is computed as a full
    block from the reference's continuation beyond ``n_samples * Ts`` (which is the rest
    state once the motion has ended) and then truncated to ``n_samples``. State
    compatibility then holds at every n-th sample up to ``n_samples``.

    The computation uses time normalised by ``Ts`` (state ``x_j Ts^j``) so that the lifted
    input matrix is a fixed, well-conditioned integer-factorial matrix for every ``Ts``.
    """

    name = "multirate"

    def lifted_matrices(self, order: int) -> tuple[np.ndarray, np.ndarray]:
        """Lifted ``(A_nd^n, B_lifted)`` of eqs. (17)-(18) for the n-th order integrator."""
        A, b, _ = zoh_integrator(order, self.Ts)
        powers = [np.eye(order)]
        for _ in range(order):
            powers.append(A @ powers[-1])
        B_l = np.hstack([powers[order - 1 - j] @ b for j in range(order)])
        return powers[order], B_l

    def _apply(self, trajectory, order: int, n_samples: int) -> np.ndarray:
        n = order
        A, b, _ = zoh_integrator(n, 1.0)  # normalised time
        powers = [np.eye(n)]
        for _ in range(n):
            powers.append(A @ powers[-1])
        B_l = np.hstack([powers[n - 1 - j] @ b for j in range(n)])
        n_blocks = -(-n_samples // n)
        R = multirate_sample(trajectory, self.Ts, n, n_blocks + 1)  # (n_blocks+1, n)
        R = R * (self.Ts ** np.arange(n))[None, :]
        rhs = R[1:] - R[:-1] @ powers[n].T
        U = np.linalg.solve(B_l, rhs.T).T / self.Ts**n  # (n_blocks, n)
        return U.reshape(-1)[:n_samples]


# -- registration (sdff.registry): the CLI's order, the one place naming each differentiator
DIFFERENTIATORS.add("multirate", "Multirate ZOH differentiator: exact state at every n-th sample.",
                    equation="eq. (23)")(MultirateZOHDifferentiator)
DIFFERENTIATORS.add("backward", "Backward-difference differentiator with phase compensation.",
                    equation="eq. (6)")(BackwardDifferentiator)
DIFFERENTIATORS.add("single_rate", "Single-rate ZOH differentiator (poles at z = -1; SISO studies only).",
                    equation="eq. (8)", campaign=False)(SingleRateZOHDifferentiator)
_ALIASES = {"bd": "backward", "sr": "single_rate", "single-rate": "single_rate", "mr": "multirate"}


def make_differentiator(name: str, Ts: float, **kwargs) -> Differentiator:
    """Build a registered differentiator by name (:data:`sdff.registry.DIFFERENTIATORS`):
    ``"backward"`` (6), ``"single_rate"`` (8) or ``"multirate"`` (23), or a short alias."""
    key = _ALIASES.get(str(name).lower(), str(name).lower())
    if key not in DIFFERENTIATORS:
        raise ValueError(f"name must be one of {sorted(DIFFERENTIATORS)}; got name={name!r}")
    return DIFFERENTIATORS.create(key, Ts, **kwargs)
