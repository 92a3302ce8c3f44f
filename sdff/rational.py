r"""ILC with rational basis functions: a feedforward with a learned denominator.

The paper's outlook ("ILC with rational sampled-data basis functions", Section 7) in the
form of Bolder and Oomen, "Rational basis functions in iterative learning control -- with
experimental verification on a motion system", IEEE Trans. Control Syst. Technol. 23(2),
2015, and van Zundert, Bolder and Oomen, "Optimality and flexibility in iterative learning
control for varying tasks", Automatica 67, 2016:

.. math::
    u_{ff} = F(\theta) r = A(\theta_a)^{-1} B(\theta_b) r, \qquad
    B(\theta_b) r = \Psi_b \theta_b, \qquad
    A_i(\theta_a) = 1 + \sum_{l=1}^{n_a} \theta_{a,il}\,\delta^l,

per input i, with the numerator basis :math:`\Psi_b` built from the sampled-data
derivatives of the reference exactly as in (38)/(43) (e.g. the multirate ZOH
differentiator, eq. 23, through :meth:`sdff.structure.FeedforwardStructure.basis`) and
the denominator a polynomial in the backward difference :math:`\delta = (1 - q^{-1})/T_s`
(so :math:`\theta_{a,i1}` is a time constant in s, :math:`\theta_{a,i2}` in s^2, like the
continuous-time :math:`1 + \tau s + \dots`). :math:`A^{-1}` is a causal filter; it must be
stable.

Learning (criterion 39, non-quadratic in :math:`\theta_a`)
-----------------------------------------------------------
Each trial linearises the feedforward around :math:`\theta_j` with the previous
denominator as prefilter -- the Steiglitz-McBride-type step of the references:

.. math::
    u(\theta) \approx u_j + \Phi_j(\theta - \theta_j), \qquad
    \Phi_j = A(\theta_{a,j})^{-1}\left[\Psi_b \;\middle|\; -\delta^l u_{j,i}\right],

whose :math:`\theta_a` columns :math:`-A_j^{-1}\delta^l u_j` are the exact derivatives
:math:`\partial u / \partial\theta_a` (the instrumental-variable/Gauss-Newton correction
that makes the fixed point a stationary point of (39), unlike plain Steiglitz-McBride,
whose fixed point is in general not the optimum). Then, with :math:`e_{j+1} = e_j - SG\Phi_j
(\theta - \theta_j)` (41),

.. math::
    \theta_{j+1} = \theta_j + \arg\min_\Delta \|e_j - SG\Phi_j\Delta\|_{W_e}^2
    + \|u_j + \Phi_j\Delta\|_{W_{ff}}^2 + \|\Phi_j\Delta\|_{W_{\Delta ff}}^2,

the update (44)-(46) of the basis learner with :math:`\Psi = \Phi_j`, recomputed every trial
(:math:`SG\Phi_j` by :func:`sdff.ilc.simulate_columns`). A step that would make a
denominator unstable is halved until it is not (reported in :attr:`RationalBasisILC.history`).
Start from a stable, nonzero denominator guess (e.g. a time constant from a model): with
:math:`\theta_a = 0` and :math:`u_0 = 0` the first update cannot see :math:`\theta_a`
(its columns :math:`-A^{-1}\delta^l u_0` vanish), and the iteration may then drift towards
the stability boundary of :math:`1/A`.
Like the polynomial basis, theta is a property of the plant and carries over to other
references (``reference_specific = False``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb
from typing import Any, Sequence

import numpy as np

from sdff._validation import check_signal
from sdff._validation import check_finite_array, check_int
from sdff.ilc import _discrete_ss, _weight, process_sensitivity, simulate_columns
from sdff.learning import LearningProblem
from sdff.registry import LEARNERS

__all__ = ["RationalBasisILC", "RationalReport", "denominator_coefficients", "rational_learner"]


def _lfilter(b: Any, a: Any, x: np.ndarray, axis: int = -1) -> np.ndarray:
    """:func:`scipy.signal.lfilter` (imported here: a campaign that only registers learners needs no scipy.signal)."""
    from scipy.signal import lfilter

    return lfilter(b, a, x, axis=axis)


def denominator_coefficients(theta_a: Any, Ts: float) -> np.ndarray:
    """Coefficients in :math:`q^{-1}` of :math:`1 + \\sum_l \\theta_{a,l}\\delta^l`,
    :math:`\\delta = (1 - q^{-1})/T_s` (lowest power first; ``lfilter``'s ``a``)."""
    th = np.atleast_1d(np.asarray(theta_a, dtype=float))
    c = np.zeros(th.size + 1)
    c[0] = 1.0
    for l, a in enumerate(th, start=1):
        c[: l + 1] += a * _delta_power(l, Ts)
    return c


def _delta_power(l: int, Ts: float) -> np.ndarray:
    r"""FIR coefficients of :math:`\delta^l = ((1 - q^{-1})/T_s)^l`."""
    return np.array([comb(l, m) * (-1.0) ** m for m in range(l + 1)]) / Ts**l


def _stable(c: np.ndarray) -> bool:
    """1/A stable: every root of c_0 z^L + ... + c_L strictly inside the unit circle."""
    if c[0] == 0.0:
        return False
    if c.size == 1:
        return True
    return bool(np.max(np.abs(np.roots(c))) < 1.0 - 1e-12)


@dataclass(frozen=True)
class RationalReport:
    """Settings and status of a :class:`RationalBasisILC` (``as_dict`` for the learning record)."""

    n_b: int
    den_order: int
    reference_specific: bool = False
    messages: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """No problem found at construction."""
        return not self.messages

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {"n_b": self.n_b, "den_order": self.den_order, "reference_specific": self.reference_specific,
                "ok": self.ok, "messages": list(self.messages)}

    def summary(self) -> str:
        """One line."""
        return f"rational basis: {self.n_b} numerator parameters, denominator order {self.den_order} per input"


class RationalBasisILC:
    """Norm-optimal ILC with rational basis functions (see module docstring).

    Parameters
    ----------
    Psi_b : ndarray, shape (N, n_u, n_b)
        Numerator basis (e.g. :meth:`sdff.structure.FeedforwardStructure.basis` with the
        multirate ZOH differentiator).
    model : control.StateSpace or TransferFunction
        Discrete process sensitivity :math:`SG` (dt = Ts), as for
        :class:`sdff.ilc.NormOptimalILC`.
    den_order : int, default 1
        Order n_a of every input's denominator in :math:`\\delta`.
    W_e, W_ff, W_dff
        Weights of criterion (39) (per sample, as in :class:`sdff.ilc.NormOptimalILC`).
    names : sequence of str, optional
        Numerator parameter names; the denominator ones are ``a{l}[u{i}]``.
    max_halvings : int, default 30
        Step halvings allowed to keep the denominators stable.

    Attributes
    ----------
    n_theta : int
        ``n_b + n_u * den_order``; ``theta = [theta_b, theta_a]`` with theta_a input-major.
    history : list of dict
        Per update: the number of halvings and the step norm.
    """

    reference_specific = False
    #: every parameter can move (the denominators' are kept stable by step halving)
    inactive: tuple[str, ...] = ()

    def __init__(self, Psi_b: Any, model: Any, *, den_order: int = 1, W_e: Any = 1.0, W_ff: Any = 0.0,
                 W_dff: Any = 0.0, names: Sequence[str] | None = None, max_halvings: int = 30):
        P = check_finite_array("Psi_b", Psi_b)
        if P.ndim != 3 or P.shape[0] < 2 or P.shape[2] < 1:
            raise ValueError(f"Psi_b must have shape (N >= 2, n_u, n_b >= 1); got shape {P.shape}")
        self.G = _discrete_ss(model, "model")
        N, n_u, n_b = P.shape
        if self.G.ninputs != n_u:
            raise ValueError(f"model must have n_u={n_u} inputs (from Psi_b); got {self.G.ninputs}")
        self.Psi_b = P
        self.N, self.n_u, self.n_b = N, n_u, n_b
        self.n_y = int(self.G.noutputs)
        self.Ts = float(self.G.dt)
        self.den_order = check_int("den_order", den_order, minimum=1)
        self.n_theta = n_b + n_u * self.den_order
        self.max_halvings = check_int("max_halvings", max_halvings, minimum=0)
        nb_names = tuple(names) if names is not None else tuple(f"b[{i}]" for i in range(n_b))
        if len(nb_names) != n_b:
            raise ValueError(f"names must have n_b={n_b} entries; got {len(nb_names)}")
        self.names = nb_names + tuple(f"a{l}[u{i}]" for i in range(n_u) for l in range(1, self.den_order + 1))
        self.W_e = _weight("W_e", W_e, self.n_y)
        self.W_ff = _weight("W_ff", W_ff, n_u)
        self.W_dff = _weight("W_dff", W_dff, n_u)
        msgs = []
        if float(np.min(np.linalg.eigvalsh(self.W_e))) <= 0:
            msgs.append("W_e must be positive definite")
        self.report = RationalReport(n_b=n_b, den_order=self.den_order, messages=tuple(msgs))
        if msgs:
            raise ValueError(f"W_e must be positive definite; got W_e={self.W_e.tolist()!r}")
        self.history: list[dict[str, Any]] = []

    # -- parameters --------------------------------------------------------
    def check_parameters(self, theta: Any) -> np.ndarray:
        """Validate theta (length n_theta) and the stability of its denominators."""
        th = check_finite_array("theta", theta, ndim=1)
        if th.size != self.n_theta:
            raise ValueError(f"theta must have length n_theta={self.n_theta}; got length {th.size}")
        for i in range(self.n_u):
            c = denominator_coefficients(self._theta_a(th)[i], self.Ts)
            if not _stable(c):
                raise ValueError(f"theta must give stable denominators 1/A_i; got an unstable A_{i} "
                                 f"with theta_a={self._theta_a(th)[i].tolist()!r}")
        return th

    def _theta_a(self, th: np.ndarray) -> np.ndarray:
        return th[self.n_b:].reshape(self.n_u, self.den_order)

    def _denominators(self, th: np.ndarray) -> list[np.ndarray]:
        return [denominator_coefficients(a, self.Ts) for a in self._theta_a(th)]

    def _filter(self, dens: list[np.ndarray], X: np.ndarray) -> np.ndarray:
        """Apply 1/A_i to input channel i of X (N, n_u, ...)."""
        out = np.empty_like(X)
        for i, c in enumerate(dens):
            out[:, i] = _lfilter([1.0 / c[0]], c / c[0], X[:, i], axis=0)
        return out

    def feedforward(self, theta: Any) -> np.ndarray:
        """``u_ff = A(theta_a)^{-1} Psi_b theta_b``, shape (N, n_u)."""
        th = self.check_parameters(theta)
        return self._filter(self._denominators(th), self.Psi_b @ th[: self.n_b])

    def regressor(self, theta: Any) -> np.ndarray:
        """:math:`\\Phi_j = \\partial u_{ff}/\\partial\\theta` at theta, shape (N, n_u, n_theta)."""
        th = self.check_parameters(theta)
        dens = self._denominators(th)
        u = self._filter(dens, self.Psi_b @ th[: self.n_b])
        Phi = np.zeros((self.N, self.n_u, self.n_theta))
        Phi[:, :, : self.n_b] = self._filter(dens, self.Psi_b)
        for i, c in enumerate(dens):
            for l in range(1, self.den_order + 1):
                dl = _lfilter(_delta_power(l, self.Ts), [1.0], u[:, i])  # delta^l u_i
                Phi[:, i, self.n_b + i * self.den_order + l - 1] = -_lfilter([1.0 / c[0]], c / c[0], dl)
        return Phi

    # -- learning ----------------------------------------------------------
    def update(self, theta: Any, e: Any) -> np.ndarray:
        """One rational-basis ILC update (see module docstring)."""
        th = self.check_parameters(theta)
        E = check_signal("e", e, self.N, self.n_y)
        Phi = self.regressor(th)
        u = self.feedforward(th)
        J = simulate_columns(self.G, Phi)  # SG Phi, (N, n_y, n_theta)
        Jm = J.reshape(-1, self.n_theta)
        Pm = Phi.reshape(-1, self.n_theta)
        WeJ = np.einsum("ij,kjq->kiq", self.W_e, J).reshape(-1, self.n_theta)
        Wfd = self.W_ff + self.W_dff
        WP = np.einsum("ij,kjq->kiq", Wfd, Phi).reshape(-1, self.n_theta)
        R = Jm.T @ WeJ + Pm.T @ WP
        g = WeJ.T @ E.reshape(-1) - Pm.T @ (u @ self.W_ff).reshape(-1)
        d = np.sqrt(np.clip(np.diag(R), 0.0, None))
        d[d == 0] = 1.0
        step = np.linalg.lstsq(R / np.outer(d, d), g / d, rcond=1e-13)[0] / d
        halvings = 0
        new = th + step
        while not all(_stable(c) for c in self._denominators(new)):
            if halvings >= self.max_halvings:
                new = th.copy()
                break
            step = 0.5 * step
            new = th + step
            halvings += 1
        self.history.append({"halvings": halvings, "step_norm": float(np.linalg.norm(step / np.where(th != 0, np.abs(th), 1.0)))})
        return new


@LEARNERS.add("rational", "Rational basis functions B(theta)/A(theta) with a learned denominator "
              "(sdff.rational; linear studies).", equation="section 7 outlook", campaign=False)
def rational_learner(problem: LearningProblem, *, den_order: int = 1) -> tuple[RationalBasisILC, np.ndarray]:
    """:class:`RationalBasisILC` with numerator basis ``Psi`` and the model ``S G_d`` of ``problem``;
    it starts from ``[theta0, 0]`` (the denominators A_i = 1)."""
    ilc = RationalBasisILC(problem.Psi, process_sensitivity(problem.G_d, problem.K), den_order=den_order,
                           W_e=problem.W_e, W_ff=problem.W_ff, W_dff=problem.W_dff, names=problem.names or None)
    theta0 = np.zeros(ilc.n_b) if problem.theta0 is None else np.asarray(problem.theta0, dtype=float)
    return ilc, np.concatenate([theta0, np.zeros(ilc.n_theta - ilc.n_b)])
