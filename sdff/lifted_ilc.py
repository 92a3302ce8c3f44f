r"""Classic lifted norm-optimal ILC on a free feedforward signal f[k] -- O(N), no N x N matrix.

This is the learner the paper's basis-function ILC (eqs. 39-46) is compared against: the
criterion (39) with the weights :math:`W_e, W_{ff}, W_{\Delta ff}`, but over the free
signal :math:`f_{j+1}` (N n_u numbers) instead of :math:`\Psi\theta_{j+1}`:

.. math::
    f_{j+1} = \arg\min_f \|e_{j+1}\|_{W_e}^2 + \|f\|_{W_{ff}}^2 + \|f - f_j\|_{W_{\Delta ff}}^2,
    \qquad e_{j+1} = e_j - J (f - f_j),

with :math:`J` the lifted process sensitivity :math:`S G_d` of the discrete learning model
(eq. 41 with :math:`\Psi = I`). The minimiser is
:math:`(J^T W_e J + W_{ff} + W_{\Delta ff})\,\Delta = J^T W_e e_j - W_{ff} f_j`,
:math:`f_{j+1} = f_j + \Delta`.

**Its result applies only to the reference it was learned on** (:attr:`LiftedILC.reference_specific`
is True and every report carries it): f compensates one particular error signal; the
basis-function learner's theta is a property of the plant and carries over to other
references (Section 5.2, "task flexibility").

Solution without dense matrices
-------------------------------
The quadratic problem is a finite-horizon LQ tracking problem for the model
:math:`x_{k+1} = A x_k + B\Delta_k`, solved by the two-sweep Riccati method of Amann,
Owens and Rogers ("Iterative learning control for discrete-time systems with exponential
rate of convergence", IEE Proc. Control Theory Appl. 143(2), 1996):

* trial-invariant (once): the Riccati recursion backward from :math:`P_M = 0`,
  :math:`H_k = R + B^T P_{k+1} B`, :math:`K_k = H_k^{-1}(S^T + B^T P_{k+1} A)`,
  :math:`P_k = Q_x + A^T P_{k+1} A - (S + A^T P_{k+1} B) K_k` with
  :math:`Q_x = C^T W_e C`, :math:`S = C^T W_e D`, :math:`R = D^T W_e D + W_{ff} + W_{\Delta ff}`;
* per trial: the anti-causal costate sweep :math:`p_k = (A - BK_k)^T p_{k+1} + q_k - K_k^T r_k`
  (:math:`q_k = C^T W_e \epsilon_k`, :math:`r_k = D^T W_e \epsilon_k - W_{ff} f_{j,k}`), then
  the causal sweep :math:`\Delta_k = -K_k x_k + H_k^{-1}(r_k + B^T p_{k+1})`.

:math:`P_k` depends only on the distance to the end of the trial and converges to the
stabilising solution of the discrete algebraic Riccati equation
(:func:`scipy.linalg.solve_discrete_are`). Where it has converged (to ``riccati_tol``) the
gains are constant and both sweeps are LTI systems simulated by :mod:`sdff.lti`'s
block-lifted path (BLAS products over blocks of samples; the anti-causal one in reversed
time, with :math:`r_k` and :math:`H^{-1}` folded into its matrices, see
:meth:`LiftedILC.update`); only the last samples, where :math:`P_k` still moves, are a
Python loop. Without a stabilising DARE solution (e.g. ``W_ff = W_dff = 0``
with a zero of the model on the unit circle, such as the ZOH sampling zero at z = -1)
every sample is time varying (exact, slower).

Relative degree
---------------
A strictly proper model (D = 0) cannot affect e[k] through f[k]. The learner uses the
model's delay d (first nonzero Markov parameter, or ``delay=``): f[k] acts on e[k + d]
through :math:`(A, B, CA^d, CA^{d-1}B)`, the first d error samples are not influenced by f
and the last d samples of f do not influence e. Those are set by their own terms of the
criterion: :math:`\Delta = -(W_{ff} + W_{\Delta ff})^{+} W_{ff} f_j` (no change when both are
zero: the least-norm minimiser, as in :func:`dense_lifted_update`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdff._validation import check_int, check_positive, check_signal
from sdff.ilc import _discrete_ss, _weight, lifted_weight
from sdff.learning import LearningProblem
from sdff.lti import lti_response
from sdff.registry import LEARNERS

__all__ = ["LiftedILC", "LiftedReport", "dense_lifted_update", "lifted_learner"]


@dataclass(frozen=True)
class LiftedReport:
    """Properties of a :class:`LiftedILC`, evaluated before learning starts.

    Attributes
    ----------
    reference_specific : bool
        Always True: the learned f applies only to the reference it was learned on.
    delay : int
        Relative degree d used (f[k] acts on e[k + d]).
    n_time_varying : int
        Samples at the end of the trial where the Riccati gains still vary (Python loop).
    stationary : bool
        A stabilising DARE solution exists and is used for the other samples.
    min_eig_H : float
        Smallest eigenvalue of :math:`H_k = R + B^T P_{k+1} B` over the trial (> 0: the
        update is unique).
    weights_ok : bool
        ``W_e > 0``, ``W_ff >= 0``, ``W_dff >= 0``.
    messages : tuple of str
    """

    reference_specific: bool
    delay: int
    n_time_varying: int
    stationary: bool
    min_eig_H: float
    weights_ok: bool
    messages: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """Admissible weights and a unique update (H_k > 0 at every sample)."""
        return bool(self.weights_ok and self.min_eig_H > 0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {
            "reference_specific": self.reference_specific,
            "delay": self.delay,
            "n_time_varying": self.n_time_varying,
            "stationary": self.stationary,
            "min_eig_H": float(self.min_eig_H),
            "weights_ok": self.weights_ok,
            "ok": self.ok,
            "messages": list(self.messages),
        }

    def summary(self) -> str:
        """One line per property."""
        return "\n".join([
            "lifted ILC: the learned f applies only to the reference it was learned on",
            f"delay d = {self.delay}; time-varying Riccati gains on the last {self.n_time_varying} samples"
            f" ({'stationary DARE gains elsewhere' if self.stationary else 'no stationary solution: all samples'})",
            f"min eig H_k = {self.min_eig_H:.3e} > 0: {'ok' if self.min_eig_H > 0 else 'VIOLATED'}",
            *self.messages,
        ])


def _markov_delay(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> int:
    """Index of the first nonzero Markov parameter (h[0] = D, h[i] = C A^{i-1} B)."""
    hs = [D]
    x = B.copy()
    for _ in range(A.shape[0] + 1):
        hs.append(C @ x)
        x = A @ x
    scale = max(float(np.max(np.abs(h))) if h.size else 0.0 for h in hs)
    if not scale > 0:
        raise ValueError("model must have a nonzero impulse response; got all Markov parameters zero")
    for i, h in enumerate(hs):
        if np.max(np.abs(h)) > 1e-12 * scale:
            return i
    raise AssertionError("unreachable")  # pragma: no cover


class LiftedILC:
    """Lifted norm-optimal ILC on the free signal f (see module docstring), O(N).

    Parameters
    ----------
    model : control.StateSpace or TransferFunction
        Discrete learning model of the process sensitivity :math:`S G_d` (dt = Ts),
        e.g. :func:`sdff.ilc.process_sensitivity`.
    N : int
        Samples per trial.
    W_e : float, (n_y,) or (n_y, n_y), default 1
    W_ff, W_dff : float, (n_u,) or (n_u, n_u), default 0
        The weights of criterion (39), per sample.
    delay : int, optional
        Relative degree d (default: from the model's Markov parameters).
    riccati_tol : float, default 1e-13
        Relative distance of :math:`P_k` to the DARE solution below which the stationary
        gains are used.
    on_violation : {"raise", "warn", "ignore"}, default "raise"
        What to do with inadmissible weights or a singular update.

    Attributes
    ----------
    reference_specific : bool
        True: the learned f is meaningful only for the reference it was learned on.
    report : LiftedReport
    names : None
        (No named parameters: f has N n_u entries.)
    """

    reference_specific = True
    names = None

    def __init__(self, model: Any, N: int, *, W_e: Any = 1.0, W_ff: Any = 0.0, W_dff: Any = 0.0,
                 delay: int | None = None, riccati_tol: float = 1e-13, on_violation: str = "raise"):
        import warnings

        from sdff.ilc import ConvergenceError, ConvergenceWarning

        G = _discrete_ss(model, "model")
        self.N = check_int("N", N, minimum=1)
        self.Ts = float(G.dt)
        A, B, C, D = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
        self.n_u, self.n_y = B.shape[1], C.shape[0]
        if on_violation not in ("raise", "warn", "ignore"):
            raise ValueError(f"on_violation must be 'raise', 'warn' or 'ignore'; got {on_violation!r}")
        d = _markov_delay(A, B, C, D) if delay is None else check_int("delay", delay, minimum=0)
        if d >= self.N:
            raise ValueError(f"delay must be smaller than N={self.N}; got delay={d}")
        self.delay = d
        self.M = self.N - d
        if d == 0:
            Cs, Ds = C, D
        else:
            Cs, Ds = C @ np.linalg.matrix_power(A, d), C @ np.linalg.matrix_power(A, d - 1) @ B
        self.A, self.B, self.C, self.D = A, B, Cs, Ds
        self.model = G
        self.W_e = _weight("W_e", W_e, self.n_y)
        self.W_ff = _weight("W_ff", W_ff, self.n_u)
        self.W_dff = _weight("W_dff", W_dff, self.n_u)
        self.riccati_tol = check_positive("riccati_tol", riccati_tol)
        msgs: list[str] = []
        weights_ok = True
        for nm, W, strict in (("W_e", self.W_e, True), ("W_ff", self.W_ff, False), ("W_dff", self.W_dff, False)):
            lm = float(np.min(np.linalg.eigvalsh(W)))
            if (strict and lm <= 0) or (not strict and lm < -1e-14 * max(1.0, float(np.max(np.abs(W))))):
                weights_ok = False
                msgs.append(f"{nm} must be {'positive definite' if strict else 'positive semi-definite'}; "
                            f"got smallest eigenvalue {lm:.3e}")
        self._riccati()
        self._sweep_ss = self._sweep_matrices()
        min_eig = self._min_eig_H
        if not min_eig > 0:
            msgs.append(f"H_k = R + B^T P B is singular (smallest eigenvalue {min_eig:.3e}): raise W_ff or "
                        f"W_dff, or check delay={d} (the model's relative degree)")
        self.report = LiftedReport(reference_specific=True, delay=d, n_time_varying=self.M - self._ks,
                                   stationary=self._stationary is not None, min_eig_H=min_eig,
                                   weights_ok=weights_ok, messages=tuple(msgs))
        if not self.report.ok and on_violation != "ignore":
            text = "lifted ILC update not admissible:\n" + self.report.summary()
            if on_violation == "raise":
                raise ConvergenceError(text)
            warnings.warn(text, ConvergenceWarning, stacklevel=2)
        # tail of f beyond the controllable horizon: Delta = -(W_ff + W_dff)^+ W_ff f_j
        self._tail_gain = -np.linalg.pinv(self.W_ff + self.W_dff, hermitian=True) @ self.W_ff

    # -- Riccati (trial invariant) -----------------------------------------
    def _riccati(self) -> None:
        A, B, C, D = self.A, self.B, self.C, self.D
        We = self.W_e
        Qx = C.T @ We @ C
        S = C.T @ We @ D
        R = D.T @ We @ D + self.W_ff + self.W_dff
        self._Qx, self._S, self._R = Qx, S, R
        stat = None
        from scipy.linalg import solve_discrete_are  # here: listing the learners needs no scipy

        try:
            with np.errstate(all="ignore"):
                P_inf = solve_discrete_are(A, B, Qx, R, s=S)
            H_inf = R + B.T @ P_inf @ B
            K_inf = np.linalg.solve(H_inf, S.T + B.T @ P_inf @ A)
            if np.all(np.isfinite(P_inf)) and np.max(np.abs(np.linalg.eigvals(A - B @ K_inf))) < 1.0:
                stat = (P_inf, H_inf, K_inf)
        except (np.linalg.LinAlgError, ValueError):
            stat = None
        Ks, Hinv = [], []  # for k = M-1 down to ks (stored in that order)
        P = np.zeros_like(A)
        min_eig = math.inf
        ks = 0
        K_prev = None
        still = 0
        bulk = None
        for k in range(self.M - 1, -1, -1):
            H = R + B.T @ P @ B
            H = 0.5 * (H + H.T)
            min_eig = min(min_eig, float(np.min(np.linalg.eigvalsh(H))))
            # a singular H_k (reported, raises by default) gets the least-norm gains
            Hi = np.linalg.inv(H) if min_eig > 0 else np.linalg.pinv(H, hermitian=True)
            K = Hi @ (S.T + B.T @ P @ A)
            Ks.append(K)
            Hinv.append(Hi)
            P = Qx + A.T @ P @ A - (S + A.T @ P @ B) @ K
            P = 0.5 * (P + P.T)
            # converged: the gain has reached the DARE one, or has stopped changing (to
            # rounding; P itself may keep moving in its last digits in badly scaled states)
            nK = max(float(np.linalg.norm(K)), np.finfo(float).tiny)
            still = still + 1 if K_prev is not None and np.linalg.norm(K - K_prev) <= 4 * np.finfo(float).eps * nK else 0
            K_prev = K
            near = stat is not None and np.linalg.norm(K - stat[2]) <= self.riccati_tol * max(
                float(np.linalg.norm(stat[2])), np.finfo(float).tiny)
            if (near or still >= 3) and stat is not None and k > 0 and min_eig > 0:
                # samples 0..k-1 use P_{k'+1} = P (this P_k): constant gains
                H_b = 0.5 * (R + B.T @ P @ B + (R + B.T @ P @ B).T)
                K_b = np.linalg.solve(H_b, S.T + B.T @ P @ A)
                if np.max(np.abs(np.linalg.eigvals(A - B @ K_b))) < 1.0:
                    bulk = (P, H_b, K_b)
                    ks = k
                    break
        stat = bulk
        if ks > 0:
            H_inf = stat[1]
            min_eig = min(min_eig, float(np.min(np.linalg.eigvalsh(0.5 * (H_inf + H_inf.T)))))
        self._stationary = stat if ks > 0 else None
        self._ks = ks
        self._K_tail = Ks[::-1]  # index i <-> sample ks + i
        self._Hinv_tail = Hinv[::-1]
        self._min_eig_H = min_eig

    # -- learning interface (the sdff.learning.Learner protocol) ---------
    #: a signal has no frozen parameters
    inactive: tuple[str, ...] = ()

    def check_parameters(self, f: Any) -> np.ndarray:
        """Validate a feedforward ``f`` of shape (N, n_u) ((N,) accepted for n_u = 1)."""
        return check_signal("f", f, self.N, self.n_u, dims=("N", "n_u"))

    def _check_e(self, e: Any) -> np.ndarray:
        return check_signal("e", e, self.N, self.n_y)

    def feedforward(self, f: Any) -> np.ndarray:
        """The feedforward is the learned signal itself: ``u_ff = f``, shape (N, n_u)."""
        return self.check_parameters(f)

    def update(self, f: Any, e: Any) -> np.ndarray:
        """:math:`f_{j+1}` minimising criterion (39) over the free signal, O(N).

        Where the gains are stationary (samples 0..ks-1) both sweeps are LTI systems run
        by :func:`sdff.lti.lti_response`, with :math:`r_k` and :math:`H^{-1}` folded into
        their matrices, so no N-sized product is formed here: the anti-causal sweep in
        reversed time maps :math:`(\\epsilon_k, f_{j,k})` to
        :math:`g_k = H^{-1}(r_k + B^T p_{k+1})` through
        :math:`(\\bar A^T,\\ [C^T W_e - K^T D^T W_e,\\ K^T W_{ff}],\\ H^{-1}B^T,\\
        H^{-1}[D^T W_e,\\ -W_{ff}])`, :math:`\\bar A = A - BK`; the causal sweep maps g to
        :math:`\\Delta_k = -K x_k + g_k` through :math:`(\\bar A, B, -K, I)`.
        """
        F = self.check_parameters(f)
        E = self._check_e(e)
        d, M, ks = self.delay, self.M, self._ks
        n_u, n_y = self.n_u, self.n_y
        A, B, C, D = self.A, self.B, self.C, self.D
        We, Wf = self.W_e, self.W_ff
        out = F.copy()
        # time-varying tail k = ks .. M-1 (a few samples): r_k, q_k explicitly
        eps_t = E[d + ks:d + M]
        F_t = F[ks:M]
        r_t = eps_t @ (We @ D) - F_t @ Wf  # rows r_k^T = (D^T We eps_k - Wf f_k)^T
        q_t = eps_t @ (We @ C)  # rows q_k^T
        p = np.zeros(A.shape[0])
        g_tail = np.empty((M - ks, n_u))
        for i in range(M - ks - 1, -1, -1):
            K, Hi = self._K_tail[i], self._Hinv_tail[i]
            g_tail[i] = Hi @ (r_t[i] + B.T @ p)
            p = (A - B @ K).T @ p + q_t[i] - K.T @ r_t[i]
        x = np.zeros(A.shape[0])
        if ks > 0:
            sw = self._sweep_ss
            # anti-causal sweep in reversed time: s_n = p_{ks-n}, input w_n = (eps, f)_{ks-1-n}
            U = np.empty((ks, n_y + n_u, 1))
            U[:, :n_y, 0] = E[d:d + ks][::-1]
            U[:, n_y:, 0] = F[ks - 1::-1]
            g = lti_response(*sw["backward"], U, x0=p)[::-1]  # (ks, n_u, 1), g_0 .. g_{ks-1}
            del U
            # causal sweep: Delta_k = -K x_k + g_k, x_{k+1} = Acl x_k + B g_k
            dl, xN = lti_response(*sw["forward"], g, final_state=True)
            out[:ks] += dl[:, :, 0]
            x = xN[:, 0]
        for i in range(M - ks):
            K = self._K_tail[i]
            dk = -K @ x + g_tail[i]
            out[ks + i] += dk
            x = A @ x + B @ dk
        if d:
            out[M:] += F[M:] @ self._tail_gain.T
        return out

    def _sweep_matrices(self) -> dict[str, tuple[np.ndarray, ...]] | None:
        """(A, B, C, D) of the stationary backward and forward sweeps (see :meth:`update`)."""
        if self._stationary is None:
            return None
        _, H_inf, K_inf = self._stationary
        A, B, D = self.A, self.B, self.D
        We, Wf = self.W_e, self.W_ff
        Acl = A - B @ K_inf
        Hi = np.linalg.inv(H_inf)
        Bw = np.hstack([self.C.T @ We - K_inf.T @ D.T @ We, K_inf.T @ Wf])
        return {
            "backward": (Acl.T, Bw, Hi @ B.T, Hi @ np.hstack([D.T @ We, -Wf])),
            "forward": (Acl, B, -K_inf, np.eye(self.n_u)),
        }

    def predicted_error(self, e: Any, f_next: Any, f: Any) -> np.ndarray:
        """Model prediction (41) with :math:`\\Psi = I`: ``e_j - J (f_{j+1} - f_j)``."""
        E = self._check_e(e)
        dF = self.check_parameters(f_next) - self.check_parameters(f)
        G = self.model
        return E - lti_response(G.A, G.B, G.C, G.D, dF[:, :, None])[:, :, 0]


def dense_lifted_update(T: Any, f: Any, e: Any, W_e: Any, W_ff: Any, W_dff: Any) -> np.ndarray:
    """Reference implementation (small N): the least-norm minimiser with dense matrices.

    Parameters
    ----------
    T : ndarray (N n_y, N n_u)
        Lifted :math:`S G_d` (:func:`sdff.ilc.lifted_matrix`).
    f : ndarray (N, n_u)
    e : ndarray (N, n_y)
    W_e, W_ff, W_dff : float, vector or matrix
        Per-sample weights (lifted here with :func:`sdff.ilc.lifted_weight`).

    Returns
    -------
    ndarray (N, n_u)
        :math:`f + (T^T W_e T + W_{ff} + W_{\\Delta ff})^{+}(T^T W_e e - W_{ff} f)`.
    """
    F = np.asarray(f, dtype=float)
    E = np.asarray(e, dtype=float)
    N, n_u = F.shape
    n_y = E.shape[1]
    Te = np.asarray(T, dtype=float)
    We, Wf, Wd = lifted_weight(W_e, n_y, N), lifted_weight(W_ff, n_u, N), lifted_weight(W_dff, n_u, N)
    H = Te.T @ We @ Te + Wf + Wd
    rhs = Te.T @ We @ E.reshape(-1) - Wf @ F.reshape(-1)
    return F + (np.linalg.pinv(H, hermitian=True, rcond=1e-12) @ rhs).reshape(N, n_u)


@LEARNERS.add("lifted", "Classic lifted norm-optimal ILC of the free signal f[k] (applies to its training "
              "reference only; needs W_ff or W_dff > 0).", equation="eq. (39) without Psi")
def lifted_learner(problem: LearningProblem) -> tuple[LiftedILC, np.ndarray]:
    """:class:`LiftedILC` on the free signal f (N, n_u) with the model ``S G_d`` of ``problem``;
    it starts from the feedforward ``Psi theta0`` of the initial parameters (zero without them)."""
    from sdff.ilc import process_sensitivity

    N, n_u, n_theta = problem.Psi.shape
    SG = problem.SG.to_control() if problem.SG is not None else process_sensitivity(problem.G_d, problem.K)
    ilc = LiftedILC(SG, N, W_e=problem.W_e, W_ff=problem.W_ff,
                    W_dff=problem.W_dff, on_violation=problem.on_violation)
    theta0 = np.zeros(n_theta) if problem.theta0 is None else problem.theta0
    return ilc, problem.Psi @ theta0
