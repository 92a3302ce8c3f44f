r"""Norm-optimal ILC with basis functions, eqs. (39)-(52).

Criterion (39), with :math:`u_{ff_j} = \Psi\theta_j` (43):

.. math:: \mathcal J(\theta_{j+1}) = \|e_{j+1}\|_{W_e} + \|u_{ff_{j+1}}\|_{W_{ff}}
          + \|u_{ff_{j+1}} - u_{ff_j}\|_{W_{\Delta ff}}

gives the update :math:`\theta_{j+1} = Q\theta_j + L e_j` (44) with

.. math::
    R &= \Psi^T((SG)^T W_e (SG) + W_{ff} + W_{\Delta ff})\Psi \\
    Q &= R^{-1}\Psi^T((SG)^T W_e (SG) + W_{\Delta ff})\Psi \qquad (45)\\
    L &= R^{-1}\Psi^T (SG)^T W_e \qquad (46)

and the monotonic-convergence conditions :math:`\bar\sigma(Q - L\,SG\,\Psi) < 1` (48),
:math:`\bar\sigma(Q' - \Psi L\,SG) < 1` (51) and :math:`R > 0` (52).

Lifted signals and sizes
------------------------
All lifted vectors are *sample-major* (``x.reshape(-1)`` of an ``(N, n)`` array, row
``k * n + i``), and the basis is ``Psi`` of shape ``(N, n_u, n_theta)``
(:mod:`sdff.structure`). The weights are per-sample (time-invariant): a scalar, a
per-axis vector (diagonal) or an ``(n, n)`` matrix, i.e. lifted :math:`I_N \otimes W`.

:math:`SG\Psi` is computed without any ``N x N`` matrix: the learning model (a discrete
LTI process sensitivity :math:`S G_d`, dt = Ts) is simulated once per basis column
(:func:`simulate_columns`), costing O(N n_theta) memory and time linear in N. Then
:math:`R` and :math:`Q` are ``n_theta x n_theta`` sums over samples, and
:math:`L e = R^{-1} (SG\Psi)^T W_e e` is a single contraction -- the adjoint
:math:`(SG)^T` is never formed. :func:`dense_learning_matrices` is the lifted-matrix
reference implementation for small N.

Parameters without effect
-------------------------
A basis column that is identically zero (e.g. every R_z-reference column of the full
structure (58) when :math:`r_{R_z} = 0`) makes :math:`R` singular, so (52) fails on the
full parameter vector. Such parameters cannot be learned from the data; they are
*frozen* at their current value (the paper keeps :math:`\theta_{12} = \theta_{22} = 0`),
reported in :attr:`ConvergenceReport.inactive`, and the conditions are evaluated on the
remaining (active) parameters. Any remaining rank deficiency is a (52) violation; if the
user lets it pass (``on_violation="warn"``) the least-norm (pseudo-inverse) update is used,
least-norm in the unit-free coordinates in which every column of R has unit diagonal
(raw theta mixes units, so its Euclidean norm has no meaning).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from sdff._validation import check_finite_array, check_int, check_positive, check_signal
from sdff.lti import lti_response
from sdff.learning import ILCResult, LearningProblem, NormDivergence, learn
from sdff.registry import LEARNERS
from sdff.runner import PlantRunner, TrialResult

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = [
    "ConvergenceError",
    "ConvergenceWarning",
    "ConvergenceReport",
    "NormOptimalILC",
    "ILCResult",
    "basis_learner",
    "run_ilc",
    "process_sensitivity",
    "simulate_columns",
    "lifted_matrix",
    "lifted_weight",
    "dense_learning_matrices",
    "dense_convergence",
]


class ConvergenceError(ValueError):
    """A monotonic-convergence condition (48), (51) or (52), or a weight requirement, fails."""


class ConvergenceWarning(UserWarning):
    """Issued instead of :class:`ConvergenceError` when ``on_violation="warn"``."""


# ---------------------------------------------------------------------------
# Discrete LTI helpers
# ---------------------------------------------------------------------------


def _discrete_ss(sys: Any, name: str) -> control.StateSpace:
    import control

    if isinstance(sys, control.TransferFunction):
        sys = control.tf2ss(sys)
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"{name} must be a python-control StateSpace or TransferFunction; got {type(sys).__name__}")
    dt = sys.dt
    if dt is None or dt is True or dt is False or not isinstance(dt, (int, float)) or dt <= 0:
        raise ValueError(f"{name} must be discrete-time with a numeric dt = Ts > 0; got dt={dt!r}")
    return sys


def process_sensitivity(G_d: Any, K: Any) -> control.StateSpace:
    """Discrete process sensitivity :math:`S G_d = (I + G_d K)^{-1} G_d` (n_y x n_u).

    Parameters
    ----------
    G_d : control.StateSpace or TransferFunction
        Discrete learning model (dt = Ts), n_u inputs, n_y outputs.
    K : control.StateSpace or TransferFunction, or None
        Discrete feedback (dt = Ts) from e to u_fb; None means open loop (S = I).

    Returns
    -------
    control.StateSpace
        Maps u_ff to minus the error it causes: ``e = S r - (S G_d) u_ff`` (40).
    """
    G = _discrete_ss(G_d, "G_d")
    if K is None:
        return G
    Kd = _discrete_ss(K, "K")
    if not math.isclose(float(G.dt), float(Kd.dt), rel_tol=1e-12):
        raise ValueError(f"K must have the same dt as G_d={G.dt}; got K.dt={Kd.dt}")
    if Kd.ninputs != G.noutputs or Kd.noutputs != G.ninputs:
        raise ValueError(
            f"K must map n_y={G.noutputs} errors to n_u={G.ninputs} inputs; got {Kd.ninputs} inputs "
            f"and {Kd.noutputs} outputs"
        )
    import control

    return control.feedback(G, Kd, sign=-1)


def simulate_columns(sys: Any, U: Any, *, method: str = "auto") -> np.ndarray:
    """Zero-initial-state response of a discrete LTI system to many inputs at once.

    Parameters
    ----------
    sys : control.StateSpace or TransferFunction
        Discrete system, n_u inputs, n_y outputs.
    U : ndarray, shape (N, n_u, n_c)
        ``n_c`` input signals (e.g. the columns of the basis Psi).
    method : {"auto", "block", "modal", "loop"}
        ``"block"`` (and ``"auto"``): block-lifted matrix products over tiles of samples
        (BLAS, O(N n_c) memory, exact regrouping of the recursion; see :mod:`sdff.lti`);
        ``"modal"``: real modal filters run by :mod:`scipy.signal` (the loop when the
        eigenvector matrix is badly conditioned); ``"loop"``: a Python loop over samples
        with all columns batched (reference).

    Returns
    -------
    ndarray, shape (N, n_y, n_c)
    """
    G = _discrete_ss(sys, "sys")
    X = np.asarray(U, dtype=float)  # finiteness is checked by lti_response
    if X.ndim != 3 or X.shape[1] != G.ninputs:
        raise ValueError(f"U must have shape (N, n_u={G.ninputs}, n_c); got shape {X.shape}")
    if method not in ("auto", "block", "modal", "loop"):
        raise ValueError(f"method must be 'auto', 'block', 'modal' or 'loop'; got {method!r}")
    return lti_response(G.A, G.B, G.C, G.D, X, method=method)


def lifted_matrix(sys: Any, N: int) -> np.ndarray:
    """Dense lifted (block lower-triangular Toeplitz) matrix of a discrete system.

    Sample-major: block ``(k, l)`` (rows ``k n_y ...``, columns ``l n_u ...``) is the
    Markov parameter ``h[k - l]`` (``h[0] = D``, ``h[i] = C A^{i-1} B``). For tests and
    small N only: memory O(N^2).
    """
    G = _discrete_ss(sys, "sys")
    N = check_int("N", N, minimum=1)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
    n_y, n_u = D.shape
    h = np.empty((N, n_y, n_u))
    h[0] = D
    x = B.copy()
    for i in range(1, N):
        h[i] = C @ x
        x = A @ x
    T = np.zeros((N, n_y, N, n_u))
    for k in range(N):
        T[k, :, : k + 1, :] = np.transpose(h[k::-1], (1, 0, 2))
    return T.reshape(N * n_y, N * n_u)


# ---------------------------------------------------------------------------
# Weights
# ---------------------------------------------------------------------------


def _weight(name: str, W: Any, n: int) -> np.ndarray:
    """Scalar, per-axis vector (n,) or matrix (n, n) -> symmetric (n, n) matrix."""
    A = check_finite_array(name, W)
    if A.ndim == 0:
        return float(A) * np.eye(n)
    if A.ndim == 1:
        if A.size != n:
            raise ValueError(f"{name} as a per-axis vector must have length {n}; got length {A.size}")
        return np.diag(A)
    if A.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, a length-{n} vector or an ({n}, {n}) matrix; got shape {A.shape}")
    if not np.allclose(A, A.T, rtol=1e-12, atol=1e-14 * max(1.0, float(np.max(np.abs(A))))):
        raise ValueError(f"{name} must be symmetric; got {name}={A.tolist()!r}")
    return 0.5 * (A + A.T)


def lifted_weight(W: Any, n: int, N: int) -> np.ndarray:
    """Dense lifted weight :math:`I_N \\otimes W` (sample-major), for the reference implementation."""
    return np.kron(np.eye(check_int("N", N, minimum=1)), _weight("W", W, n))


# ---------------------------------------------------------------------------
# Convergence report
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ConvergenceReport:
    """Monotonic-convergence numbers, evaluated before learning starts.

    Attributes
    ----------
    sigma_48 : float
        :math:`\\bar\\sigma(Q - L\\,SG\\,\\Psi)` on the active parameters, < 1 required
        (48), as the operator norm for :math:`\\|\\theta\\|_R = \\sqrt{\\theta^T R \\theta}`.
        theta mixes units (N/m, kg, kg s^2, ...), so its Euclidean norm depends on them; the
        R-norm does not, and in it (52) with admissible weights implies (48), as the paper
        states. Negative (indefinite) weights can violate it.
    sigma_48_theta : float
        The Euclidean :math:`\\bar\\sigma` in raw theta coordinates (unit-dependent; informative).
    rho_48 : float
        Spectral radius of the same matrix (coordinate-free; < 1 is necessary).
    sigma_51 : float
        :math:`\\bar\\sigma(Q' - \\Psi L\\,SG)` in lifted u_ff space, < 1 required (51), as the
        operator norm for the :math:`W_{\\Delta ff}`-norm of criterion (39) (for
        :math:`W_{\\Delta ff} = w I` this is the Euclidean norm of the paper); Euclidean when
        :math:`W_{\\Delta ff}` is not positive semi-definite.
    min_eig_52 : float
        Smallest eigenvalue of :math:`R = \\Psi^T(\\dots)\\Psi` after unit-free diagonal
        normalisation (:math:`D^{-1/2} R D^{-1/2}`, :math:`D = \\mathrm{diag}\\,R`) on the
        active parameters; > 0 required (52).
    min_eig_52_all : float
        The same over all parameters (0 when some basis columns are identically zero).
    cond_52 : float
        Condition number of the normalised R on the active parameters.
    rank : int
        Numerical rank of R on the active parameters.
    weights_ok : bool
        ``W_e > 0``, ``W_ff >= 0``, ``W_dff >= 0`` (criterion 39).
    inactive : tuple of str
        Parameters whose basis column is identically zero: frozen, not learned.
    n_theta, n_active : int
    messages : tuple of str
        Human-readable findings (violations, frozen parameters).
    """

    sigma_48: float
    sigma_48_theta: float
    rho_48: float
    sigma_51: float
    min_eig_52: float
    min_eig_52_all: float
    cond_52: float
    rank: int
    weights_ok: bool
    inactive: tuple[str, ...]
    n_theta: int
    n_active: int
    messages: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok_48(self) -> bool:
        """Condition (48) holds."""
        return bool(self.sigma_48 < 1.0)

    @property
    def ok_51(self) -> bool:
        """Condition (51) holds."""
        return bool(self.sigma_51 < 1.0)

    @property
    def ok_52(self) -> bool:
        """Condition (52) holds on the active parameters."""
        return bool(self.rank == self.n_active and self.min_eig_52 > 0.0)

    @property
    def ok(self) -> bool:
        """All conditions and the weight requirements hold."""
        return self.weights_ok and self.ok_48 and self.ok_51 and self.ok_52

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (non-finite numbers become None)."""
        num = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {
            "sigma_48": num(self.sigma_48),
            "sigma_48_theta": num(self.sigma_48_theta),
            "rho_48": num(self.rho_48),
            "sigma_51": num(self.sigma_51),
            "min_eig_52": num(self.min_eig_52),
            "min_eig_52_all": num(self.min_eig_52_all),
            "cond_52": num(self.cond_52),
            "rank": self.rank,
            "ok_48": self.ok_48,
            "ok_51": self.ok_51,
            "ok_52": self.ok_52,
            "weights_ok": self.weights_ok,
            "ok": self.ok,
            "inactive": list(self.inactive),
            "n_theta": self.n_theta,
            "n_active": self.n_active,
            "messages": list(self.messages),
        }

    def summary(self) -> str:
        """One line per condition."""
        f = lambda ok: "ok" if ok else "VIOLATED"  # noqa: E731
        lines = [
            f"(48) sigma_max(Q - L SG Psi)  = {self.sigma_48:.3e} < 1: {f(self.ok_48)} (spectral radius {self.rho_48:.3e})",
            f"(51) sigma_max(Q' - Psi L SG) = {self.sigma_51:.3e} < 1: {f(self.ok_51)}",
            f"(52) lambda_min(normalised R) = {self.min_eig_52:.3e} > 0: {f(self.ok_52)} "
            f"(rank {self.rank}/{self.n_active}, cond {self.cond_52:.3e})",
        ]
        if self.inactive:
            lines.append(f"frozen (zero basis column): {', '.join(self.inactive)}")
        lines.extend(self.messages)
        return "\n".join(lines)


def _sym_min_eig(W: np.ndarray) -> float:
    return float(np.min(np.linalg.eigvalsh(W))) if W.size else 0.0


# ---------------------------------------------------------------------------
# The learning law
# ---------------------------------------------------------------------------


def _weight_messages(W_e: np.ndarray, W_ff: np.ndarray, W_dff: np.ndarray) -> tuple[bool, list[str]]:
    """Whether the weights meet criterion (39) (W_e > 0, W_ff, W_dff >= 0), and why not."""
    weights_ok = True
    msgs: list[str] = []
    for nm, W, strict in (("W_e", W_e, True), ("W_ff", W_ff, False), ("W_dff", W_dff, False)):
        lm = _sym_min_eig(W)
        if (strict and lm <= 0) or (not strict and lm < -1e-14 * max(1.0, float(np.max(np.abs(W))))):
            weights_ok = False
            msgs.append(f"{nm} must be {'positive definite' if strict else 'positive semi-definite'} "
                        f"(criterion 39); got smallest eigenvalue {lm:.3e}")
    return weights_ok, msgs


def _normalised_min_eig(R: np.ndarray) -> float:
    """Smallest eigenvalue of R scaled to a unit diagonal ((52) on all parameters); 0 if a
    diagonal entry is not positive."""
    d = np.diag(R)
    if not np.all(d > 0):
        return 0.0
    s = np.sqrt(d)
    return _sym_min_eig(R / np.outer(s, s))


class _RegressorInverse:
    r"""R^{-1} of (46) with condition (52), computed in unit-free (unit diagonal) coordinates.

    Parameters
    ----------
    R : ndarray, shape (n_a, n_a)
        :math:`\Psi^T((SG)^T W_e SG + W_{ff} + W_{\Delta ff})\Psi` on the active parameters.

    Attributes
    ----------
    n_a : int
    scale : ndarray (n_a,)
        Square roots of R's diagonal (1 where not positive).
    Rn : ndarray (n_a, n_a)
        R scaled to a unit diagonal.
    rank : int
    min_eig : float
        Normalised smallest eigenvalue of (52) (<= 0 when rank deficient).
    cond : float
    pd : bool
        R positive definite.
    R_inv : ndarray (n_a, n_a)
        The inverse, the pseudo-inverse when singular (least-norm update).
    Rh, Rhi : ndarray (n_a, n_a) or None
        :math:`R_n^{1/2}` and :math:`R_n^{-1/2}`, only when ``pd``.
    messages : list of str
        The (52) violation, if any.
    """

    def __init__(self, R: np.ndarray):
        n_a = R.shape[0]
        d = np.diag(R).copy()
        pos = d > 0
        scale = np.where(pos, np.sqrt(np.where(pos, d, 1.0)), 1.0)
        Rn = R / np.outer(scale, scale)
        ev = np.linalg.eigvalsh(Rn) if n_a else np.zeros(0)
        ev_max = max(1.0, float(np.max(np.abs(ev))) if ev.size else 1.0)
        tol = n_a * np.finfo(float).eps * ev_max * 10
        rank = int(np.sum(ev > tol))
        min_eig = float(np.min(ev)) if ev.size else 0.0
        self.cond = float(np.max(ev) / min_eig) if ev.size and min_eig > 0 else float("inf")
        self.messages: list[str] = []
        if rank < n_a or min_eig <= 0:
            min_eig = min(min_eig, 0.0) if rank < n_a else min_eig
            self.messages.append(
                f"(52) Psi^T((SG)^T W_e SG + W_ff + W_dff) Psi is not positive definite on the active "
                f"parameters (normalised smallest eigenvalue {min_eig:.3e}, rank {rank}/{n_a}); the "
                "least-norm (pseudo-inverse) update is used"
            )
        if rank == n_a and min_eig > 0:
            Rn_inv = np.linalg.inv(Rn)
        else:
            Rn_inv = np.linalg.pinv(Rn, rcond=tol / ev_max, hermitian=True)
        self.n_a, self.scale, self.Rn, self.rank, self.min_eig = n_a, scale, Rn, rank, min_eig
        self.R_inv = Rn_inv / np.outer(scale, scale)
        self.pd = bool(n_a and rank == n_a and min_eig > 0)
        self.Rh: np.ndarray | None = None
        self.Rhi: np.ndarray | None = None
        if self.pd:
            lam_r, U_r = np.linalg.eigh(Rn)
            self.Rh = (U_r * np.sqrt(lam_r)) @ U_r.T
            self.Rhi = (U_r / np.sqrt(lam_r)) @ U_r.T


def _sigma_48(M48: np.ndarray, inv: _RegressorInverse) -> tuple[float, float, float]:
    """(48) for M = Q - L SG Psi (= R^{-1} Psi^T W_dff Psi): (sigma_max(M), spectral radius,
    sigma_max in the R-norm ||theta||_R = sqrt(theta^T R theta)).

    The R-norm is coordinate (unit) free, and the norm in which R > 0 with admissible
    weights implies (48); it is computed in normalised coordinates (Euclidean there when R
    is singular).
    """
    n_a = inv.n_a
    sigma_48_theta = float(np.linalg.norm(M48, 2)) if n_a else 0.0
    rho_48 = float(np.max(np.abs(np.linalg.eigvals(M48)))) if n_a else 0.0
    M48n = M48 * np.outer(inv.scale, 1.0 / inv.scale)
    if inv.pd:
        sigma_48 = float(np.linalg.norm(inv.Rh @ M48n @ inv.Rhi, 2))
    else:
        sigma_48 = float(np.linalg.norm(M48n, 2)) if n_a else 0.0
    return sigma_48_theta, rho_48, sigma_48


class NormOptimalILC:
    """Norm-optimal ILC with basis functions, eqs. (44)-(52), O(N) implementation.

    Parameters
    ----------
    Psi : ndarray, shape (N, n_u, n_theta)
        MIMO basis (e.g. :meth:`sdff.structure.FeedforwardStructure.basis`).
    model : control.StateSpace or TransferFunction
        Discrete learning model of the *process sensitivity* :math:`S G` (dt = Ts,
        n_y x n_u), e.g. ``process_sensitivity(G_d, K)`` with a diagonal rigid-body
        ``G_d``. It is separate from the plant that produces the data.
    W_e : float, (n_y,) or (n_y, n_y), default 1
        Error weight (> 0).
    W_ff, W_dff : float, (n_u,) or (n_u, n_u), default 0
        Weights on u_ff and on its change between trials (>= 0).
    names : sequence of str, optional
        Parameter names for reports (default ``theta[0]``, ...).
    on_violation : {"raise", "warn", "ignore"}, default "raise"
        What to do when a condition (48), (51), (52) or a weight requirement fails:
        raise :class:`ConvergenceError`, warn (:class:`ConvergenceWarning`), or nothing.
    zero_tol : float, default 1e-12
        A basis column is "identically zero" when its norm is <= zero_tol times the
        largest column norm.
    method : str, default "auto"
        Simulation method of :func:`simulate_columns`.
    response : ndarray, shape (N, n_y, n_theta), optional
        Precomputed :math:`SG\\Psi` (then ``model`` may be None).

    Attributes
    ----------
    Q : ndarray (n_theta, n_theta)
        Eq. (45) (identity rows for frozen parameters).
    report : ConvergenceReport
    response : ndarray (N, n_y, n_theta)
        :math:`SG\\Psi`.
    """

    def __init__(
        self,
        Psi: Any,
        model: Any,
        *,
        W_e: Any = 1.0,
        W_ff: Any = 0.0,
        W_dff: Any = 0.0,
        names: Sequence[str] | None = None,
        on_violation: str = "raise",
        zero_tol: float = 1e-12,
        method: str = "auto",
        response: Any = None,
    ):
        P = check_finite_array("Psi", Psi)
        if P.ndim != 3:
            raise ValueError(f"Psi must have shape (N, n_u, n_theta); got shape {P.shape}")
        N, n_u, n_th = P.shape
        if N < 1 or n_th < 1:
            raise ValueError(f"Psi must have N >= 1 samples and n_theta >= 1 columns; got shape {P.shape}")
        if on_violation not in ("raise", "warn", "ignore"):
            raise ValueError(f"on_violation must be 'raise', 'warn' or 'ignore'; got {on_violation!r}")
        self.zero_tol = check_positive("zero_tol", zero_tol)
        if response is None:
            if model is None:
                raise ValueError("model must be a discrete LTI process sensitivity S G (or pass response=); got None")
            G = _discrete_ss(model, "model")
            if G.ninputs != n_u:
                raise ValueError(f"model must have n_u={n_u} inputs (from Psi); got {G.ninputs}")
            J = simulate_columns(G, P, method=method)
            self.Ts: float | None = float(G.dt)
        else:
            J = check_finite_array("response", response)
            if J.ndim != 3 or J.shape[0] != N or J.shape[2] != n_th:
                raise ValueError(f"response must have shape (N={N}, n_y, n_theta={n_th}); got {J.shape}")
            self.Ts = None if model is None else float(_discrete_ss(model, "model").dt)
        n_y = J.shape[1]
        self.Psi = P
        self.response = J
        self.N, self.n_u, self.n_y, self.n_theta = N, n_u, n_y, n_th
        self.names = tuple(names) if names is not None else tuple(f"theta[{i}]" for i in range(n_th))
        if len(self.names) != n_th:
            raise ValueError(f"names must have n_theta={n_th} entries; got {len(self.names)}")
        self.W_e = _weight("W_e", W_e, n_y)
        self.W_ff = _weight("W_ff", W_ff, n_u)
        self.W_dff = _weight("W_dff", W_dff, n_u)
        self.on_violation = on_violation
        self._setup()

    # -- construction helpers -----------------------------------------------
    @classmethod
    def from_loop(cls, Psi: Any, G_d: Any, K: Any, **kwargs: Any) -> "NormOptimalILC":
        """Build with the model :math:`S G_d` of a discrete model ``G_d`` and feedback ``K``."""
        return cls(Psi, process_sensitivity(G_d, K), **kwargs)

    @staticmethod
    def _gram(A: np.ndarray, W: np.ndarray, B: np.ndarray) -> np.ndarray:
        """sum_k A[k]^T W B[k] for (N, n, p) and (N, n, r) arrays, as one matrix product."""
        N, n, p = A.shape
        if not np.any(W):
            return np.zeros((p, B.shape[2]))
        WB = B if np.array_equal(W, np.eye(n)) else np.einsum("ij,kjr->kir", W, B)
        return A.reshape(N * n, p).T @ WB.reshape(N * n, -1)

    def _setup(self) -> None:
        """Q (45), R^{-1} of (46) on the active parameters, and the checks (48), (51), (52)."""
        P, J = self.Psi, self.response
        col = np.sqrt(np.einsum("kuq,kuq->q", P, P))
        active = col > self.zero_tol * max(float(np.max(col)), np.finfo(float).tiny)
        self.active = active
        A_idx = np.nonzero(active)[0]
        self._A = A_idx
        ix = np.ix_(A_idx, A_idx)
        JWJ_all = self._gram(J, self.W_e, J)
        PWffP_all = self._gram(P, self.W_ff, P)
        PWdP_all = self._gram(P, self.W_dff, P)
        R_all = JWJ_all + PWffP_all + PWdP_all
        R_all = 0.5 * (R_all + R_all.T)
        JWJ, PWdP = JWJ_all[ix], PWdP_all[ix]
        R = R_all[ix]
        weights_ok, msgs = _weight_messages(self.W_e, self.W_ff, self.W_dff)
        min_all = _normalised_min_eig(R_all)
        inactive = tuple(self.names[i] for i in np.nonzero(~active)[0])
        if inactive:
            msgs.append(
                f"{len(inactive)} basis column(s) are identically zero ({', '.join(inactive)}): "
                "(52) fails on the full parameter vector; these parameters have no effect on u_ff, "
                "are frozen at their current value and the conditions are evaluated on the others"
            )
        n_a = A_idx.size
        if n_a == 0:
            msgs.append("every basis column is zero (zero reference?): there is nothing to learn")
        inv = _RegressorInverse(R)
        msgs.extend(inv.messages)
        self._R_inv = R_inv = inv.R_inv
        Qa = R_inv @ (JWJ + PWdP)
        sigma_48_theta, rho_48, sigma_48 = _sigma_48(Qa - R_inv @ JWJ, inv)
        sigma_51 = self._sigma_51(PWdP, inv) if n_a and np.any(self.W_dff) else 0.0
        if sigma_48 >= 1.0:
            msgs.append(f"(48) violated: sigma_max(Q - L SG Psi) = {sigma_48:.4g} >= 1"
                        + (f" (spectral radius {rho_48:.4g})" if rho_48 < 1 else ""))
        if sigma_51 >= 1.0:
            msgs.append(f"(51) violated: sigma_max(Q' - Psi L SG) = {sigma_51:.4g} >= 1")

        Q = np.eye(self.n_theta)
        Q[np.ix_(A_idx, A_idx)] = Qa
        self.Q = Q
        self.R = R
        self.report = ConvergenceReport(
            sigma_48=sigma_48, sigma_48_theta=sigma_48_theta, rho_48=rho_48, sigma_51=sigma_51,
            min_eig_52=inv.min_eig,
            min_eig_52_all=float(min_all), cond_52=inv.cond, rank=inv.rank, weights_ok=weights_ok,
            inactive=inactive, n_theta=self.n_theta, n_active=int(n_a), messages=tuple(msgs),
        )
        if not self.report.ok and self.on_violation != "ignore":
            text = "monotonic convergence not guaranteed:\n" + self.report.summary()
            if self.on_violation == "raise":
                raise ConvergenceError(text)
            warnings.warn(text, ConvergenceWarning, stacklevel=3)

    def _sigma_51(self, PWdP: np.ndarray, inv: "_RegressorInverse") -> float:
        """(51): sigma_max of Q' - Psi L SG = Psi R^{-1} Psi^T W_dff (lifted, N n_u square).

        Measured in the W_dff-norm of criterion (39) (for W_dff = w I: the Euclidean norm of
        the paper); Euclidean (thin QR, no N x N matrix) when W_dff is not positive
        semi-definite or R is singular.
        """
        wdff_psd = _sym_min_eig(self.W_dff) >= -1e-14 * max(1.0, float(np.max(np.abs(self.W_dff))))
        if wdff_psd and inv.pd:
            Bn = PWdP / np.outer(inv.scale, inv.scale)
            return float(np.max(np.abs(np.linalg.eigvalsh(inv.Rhi @ Bn @ inv.Rhi))))
        Pa = self.Psi[:, :, self._A]
        n_a = self._A.size
        R1 = np.linalg.qr(Pa.reshape(self.N * self.n_u, n_a), mode="r")
        WP = np.einsum("ij,kjq->kiq", self.W_dff, Pa).reshape(self.N * self.n_u, n_a)
        R2 = np.linalg.qr(WP, mode="r")
        del Pa, WP
        return float(np.linalg.norm(R1 @ inv.R_inv @ R2.T, 2))

    # -- learning -------------------------------------------------------------
    def _check_e(self, e: Any) -> np.ndarray:
        return check_signal("e", e, self.N, self.n_y)

    def _check_theta(self, theta: Any) -> np.ndarray:
        th = check_finite_array("theta", theta, ndim=1)
        if th.size != self.n_theta:
            raise ValueError(f"theta must have length n_theta={self.n_theta}; got length {th.size}")
        return th

    def check_parameters(self, theta: Any) -> np.ndarray:
        """Validate a parameter vector (length n_theta)."""
        return self._check_theta(theta)

    #: theta is a property of the plant, not of the reference (task flexibility, Sec. 5.2)
    reference_specific = False

    @property
    def inactive(self) -> tuple[str, ...]:
        """Parameters whose basis column is identically zero (frozen: the update cannot move them)."""
        return tuple(self.report.inactive)

    def learning_gain(self, e: Any) -> np.ndarray:
        """:math:`L e` of eq. (46), length n_theta (zero for frozen parameters), O(N n_theta)."""
        E = self._check_e(e)
        # W_e e[k] per sample (W_e symmetric), as (W E^T)^T: the wide (n, n) @ (n, N)
        # product rather than numpy's slower tall (N, n) @ (n, n) one
        WE = E if np.array_equal(self.W_e, np.eye(self.n_y)) else np.ascontiguousarray((self.W_e @ E.T).T)
        g = WE.reshape(-1) @ self.response.reshape(self.N * self.n_y, self.n_theta)
        out = np.zeros(self.n_theta)
        out[self._A] = self._R_inv @ g[self._A]
        return out

    def update(self, theta: Any, e: Any) -> np.ndarray:
        """Parameter update (44): :math:`\\theta_{j+1} = Q\\theta_j + L e_j`."""
        th = self._check_theta(theta)
        return self.Q @ th + self.learning_gain(e)

    def feedforward(self, theta: Any) -> np.ndarray:
        """``u_ff = Psi theta`` (43), shape (N, n_u)."""
        return self.Psi @ self._check_theta(theta)

    def predicted_error(self, e: Any, theta_next: Any, theta: Any) -> np.ndarray:
        """Model prediction of the next error (41): ``e_j - SG Psi (theta_{j+1} - theta_j)``."""
        E = self._check_e(e)
        dth = self._check_theta(theta_next) - self._check_theta(theta)
        return E - self.response @ dth

    def L_dense(self) -> np.ndarray:
        """The learning matrix L of (46) as an (n_theta, N n_y) array (O(N n_theta) memory)."""
        Jw = np.einsum("kyq,yz->kzq", self.response[:, :, self._A], self.W_e).reshape(self.N * self.n_y, -1)
        out = np.zeros((self.n_theta, self.N * self.n_y))
        out[self._A] = self._R_inv @ Jw.T
        return out


# ---------------------------------------------------------------------------
# Dense reference implementation (small N, tests)
# ---------------------------------------------------------------------------


def dense_learning_matrices(T: Any, Psi_stacked: Any, W_e: Any, W_ff: Any, W_dff: Any) -> tuple[np.ndarray, np.ndarray]:
    """Q (45) and L (46) from dense lifted matrices (reference implementation).

    Parameters
    ----------
    T : ndarray (N n_y, N n_u)
        Lifted :math:`SG` (:func:`lifted_matrix`).
    Psi_stacked : ndarray (N n_u, n_theta)
    W_e, W_ff, W_dff : ndarray
        Lifted weights (:func:`lifted_weight`).

    Returns
    -------
    Q : ndarray (n_theta, n_theta)
    L : ndarray (n_theta, N n_y)
    """
    T, P, We, Wf, Wd = (np.asarray(x, dtype=float) for x in (T, Psi_stacked, W_e, W_ff, W_dff))
    R = P.T @ (T.T @ We @ T + Wf + Wd) @ P
    Q = np.linalg.solve(R, P.T @ (T.T @ We @ T + Wd) @ P)
    L = np.linalg.solve(R, P.T @ T.T @ We)
    return Q, L


def dense_convergence(T: Any, Psi_stacked: Any, W_e: Any, W_ff: Any, W_dff: Any) -> dict[str, float]:
    """(48), (51), (52) from dense lifted matrices, with the norms of :class:`ConvergenceReport`.

    Returns ``{"sigma_48", "sigma_48_theta", "sigma_51", "min_eig_52"}``: ``sigma_48`` in the
    R-norm, ``sigma_48_theta`` Euclidean in theta, ``sigma_51`` in the W_dff-norm (W_dff
    positive semi-definite), ``min_eig_52`` of the diagonally normalised R.
    """
    T, P, We, Wf, Wd = (np.asarray(x, dtype=float) for x in (T, Psi_stacked, W_e, W_ff, W_dff))
    R = P.T @ (T.T @ We @ T + Wf + Wd) @ P
    Q, L = dense_learning_matrices(T, P, We, Wf, Wd)
    Qp = P @ np.linalg.solve(R, P.T @ (T.T @ We @ T + Wd))
    M48 = Q - L @ T @ P
    lam, U = np.linalg.eigh(R)
    Rh, Rhi = (U * np.sqrt(lam)) @ U.T, (U / np.sqrt(lam)) @ U.T
    lw, Uw = np.linalg.eigh(Wd)
    lw = np.clip(lw, 0.0, None)
    Wh = (Uw * np.sqrt(lw)) @ Uw.T
    X51 = Qp - P @ L @ T
    d = np.sqrt(np.diag(R))
    return {
        "sigma_48": float(np.linalg.norm(Rh @ M48 @ Rhi, 2)),
        "sigma_48_theta": float(np.linalg.norm(M48, 2)),
        "sigma_51": float(np.linalg.norm(Wh @ X51 @ np.linalg.pinv(Wh), 2)) if np.any(Wd) else 0.0,
        "min_eig_52": float(np.min(np.linalg.eigvalsh(R / np.outer(d, d)))),
    }


# ---------------------------------------------------------------------------
# Registration (sdff.registry.LEARNERS) and the deprecated loop alias
# ---------------------------------------------------------------------------


@LEARNERS.add("basis", "Norm-optimal ILC of the fixed-structure parameters theta (task-flexible).",
              equation="eq. (44)")
def basis_learner(problem: LearningProblem) -> tuple[NormOptimalILC, np.ndarray]:
    """:class:`NormOptimalILC` on theta (eq. 44) with the model ``S G_d`` of ``problem``, from ``theta0``.

    With ``problem.SG`` (the matrices of S G_d, computed beforehand) the basis response is
    :func:`sdff.lti.lti_response` of them; otherwise S G_d is formed from ``G_d`` and ``K``.
    """
    if problem.SG is not None:
        from sdff.lti import lti_response

        ilc = NormOptimalILC(problem.Psi, None, response=lti_response(*problem.SG, problem.Psi, method="auto"),
                             W_e=problem.W_e, W_ff=problem.W_ff, W_dff=problem.W_dff, names=problem.names,
                             on_violation=problem.on_violation)
    else:
        ilc = NormOptimalILC.from_loop(problem.Psi, problem.G_d, problem.K, W_e=problem.W_e, W_ff=problem.W_ff,
                                       W_dff=problem.W_dff, names=problem.names, on_violation=problem.on_violation)
    theta0 = np.zeros(ilc.n_theta) if problem.theta0 is None else problem.theta0
    return ilc, theta0


def run_ilc(runner: PlantRunner, ilc: Any, theta0: Any, trials: int, *, axis_names: Sequence[str] | None = None,
            divergence_factor: float = 10.0, keep_trials: str = "first_last",
            callback: Callable[[int, np.ndarray, TrialResult], None] | None = None) -> ILCResult:
    """Deprecated: ``learn(runner, ilc, theta0, trials, stop=NormDivergence(divergence_factor),
    learn_on_stop=False, keep_trials="first_last", ...).record`` (:func:`sdff.learning.learn`)."""
    warnings.warn("sdff.ilc.run_ilc is deprecated: use sdff.learning.learn(...).record", DeprecationWarning,
                  stacklevel=2)
    divergence_factor = check_positive("divergence_factor", divergence_factor)
    out = learn(runner, ilc, theta0, trials, stop=NormDivergence(divergence_factor), learn_on_stop=False,
                axis_names=axis_names, keep_trials=keep_trials, callback=callback)
    return out.record
