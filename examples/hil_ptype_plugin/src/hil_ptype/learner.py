"""A P-type ILC on the free feedforward signal, with a time shift and a robustness filter.

Per axis i, in the lifted setting of the paper's section 3 (no basis, no weights)::

    f_{j+1} = Q (f_j + gamma_i e_j[k + d_i])

the classic law of Arimoto et al. (1984) with the two standard additions for a sampled
motion system: the shift d_i (phase lead) and the zero-phase low-pass Q (Norrlöf and
Gunnarsson, 2002). From the frequency response H_i of the learning model (S G_d)_ii:
gamma_i = beta / H_i(1) (its static gain), d_i in 0..D the shift that keeps
|1 - gamma_i z^d H_i(z)| < 1 up to the highest frequency f_c, and Q cuts at 0.8 f_c, so that
the iteration contracts in the band it learns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["PTypeILC", "ptype_learner", "BETA", "MAX_SHIFT"]

#: The learning rate beta in (0, 1].
BETA: float = 0.5
#: The largest shift d tried, samples.
MAX_SHIFT: int = 40


@dataclass(frozen=True)
class PTypeReport:
    """The learner's settings (JSON-friendly through ``as_dict``)."""

    beta: float
    gains: tuple[float, ...]
    shifts: tuple[int, ...]
    cutoffs: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"law": "P-type with shift and Q filter", "beta": self.beta, "gains": list(self.gains),
                "shifts": list(self.shifts), "q_cutoff_nyquist": list(self.cutoffs)}


def lowpass(x: np.ndarray, cutoff: float) -> np.ndarray:
    """Zero-phase ideal low-pass of the columns of x at ``cutoff`` (a fraction of Nyquist), mirrored ends."""
    N = x.shape[0]
    ext = np.concatenate([x, x[::-1]], axis=0)
    F = np.fft.rfft(ext, axis=0)
    F[np.fft.rfftfreq(2 * N) > 0.5 * cutoff] = 0.0
    return np.fft.irfft(F, 2 * N, axis=0)[:N]


@dataclass
class PTypeILC:
    """P-type ILC of the free signal f (N, n_u); implements :class:`sdff.learning.Learner`."""

    N: int
    n_y: int
    Ts: float | None
    gains: np.ndarray
    shifts: tuple[int, ...]
    cutoffs: tuple[float, ...]
    beta: float = BETA
    names: tuple[str, ...] | None = None
    reference_specific: bool = True
    inactive: tuple[str, ...] = ()
    report: PTypeReport = field(init=False)

    def __post_init__(self) -> None:
        self.report = PTypeReport(self.beta, tuple(float(g) for g in self.gains), self.shifts, self.cutoffs)

    def check_parameters(self, theta: Any) -> np.ndarray:
        f = np.array(theta, dtype=float)
        if f.shape != (self.N, self.n_y) or not np.isfinite(f).all():
            raise ValueError(f"f must be a finite ({self.N}, {self.n_y}) signal; got shape {f.shape}")
        return f

    def feedforward(self, theta: Any) -> np.ndarray:
        return self.check_parameters(theta)

    def update(self, theta: Any, e: Any) -> np.ndarray:
        f = self.check_parameters(theta)
        e = np.nan_to_num(np.asarray(e, dtype=float))
        out = f.copy()
        for i, d in enumerate(self.shifts):
            out[:self.N - d, i] += self.gains[i] * e[d:, i]
            out[:, i] = lowpass(out[:, [i]], self.cutoffs[i])[:, 0]
        return out


def _response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: np.ndarray, i: int) -> np.ndarray:
    eye = np.eye(A.shape[0])
    return np.array([(C[i] @ np.linalg.solve(zk * eye - A, B[:, i])) + D[i, i] for zk in z])


def ptype_learner(problem: Any) -> tuple[PTypeILC, np.ndarray]:
    """P-type ILC with a shift and a Q filter, tuned on the learning model S G_d; starts from Psi theta0."""
    if problem.SG is not None:
        A, B, C, D = (np.asarray(M, dtype=float) for M in problem.SG)
        Ts = float(getattr(problem.SG, "dt", 0.0)) or None
    else:
        from sdff.ilc import process_sensitivity

        SG = process_sensitivity(problem.G_d, problem.K)
        A, B, C, D = (np.asarray(M, dtype=float) for M in (SG.A, SG.B, SG.C, SG.D))
        Ts = float(SG.dt)
    N, n_u, n_theta = problem.Psi.shape
    w = np.linspace(1e-4, np.pi, 2000)
    z = np.exp(1j * w)
    gains, shifts, cutoffs = [], [], []
    for i in range(n_u):
        H = _response(A, B, C, D, z, i)
        g = BETA / H[0].real
        best = (0, 0.0)
        for d in range(MAX_SHIFT + 1):
            bad = np.abs(1.0 - g * z**d * H) >= 1.0
            fc = w[np.argmax(bad)] / np.pi if bad.any() else 1.0
            if fc > best[1]:
                best = (d, fc)
        gains.append(g)
        shifts.append(best[0])
        cutoffs.append(0.8 * best[1])
    theta0 = np.zeros(n_theta) if problem.theta0 is None else problem.theta0
    learner = PTypeILC(N=N, n_y=n_u, Ts=Ts, gains=np.array(gains), shifts=tuple(shifts), cutoffs=tuple(cutoffs))
    return learner, problem.Psi @ theta0
