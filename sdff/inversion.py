r"""Multirate feedforward (MRFF): exact inversion with perfect state tracking.

Fujimoto, Hori and Kawamura (2001), the paper's ref. [19]. The continuous plant
(n states) is discretised by ZOH at ``Ts`` and lifted over ``n`` samples (eq. 15);
the lifted input matrix :math:`\underline B = [A_d^{n-1}B_d, \dots, B_d]` is square and
invertible for a controllable SISO plant, so

.. math:: \underline u[i] = \underline B^{-1}(x_r[i+1] - A_d^n x_r[i])

drives the plant state exactly onto the reference state :math:`x_r` at every n-th
sample. The reference state is expressed in the plant's own coordinates: for a plant
without finite zeros, :math:`y^{(j)} = C A^j x` for ``j < n``, so
:math:`x_r = \mathcal O^{-1}[r, \dot r, \dots, r^{(n-1)}]^T` with the observability
matrix :math:`\mathcal O` of the given realisation (any realisation works).
"""

from __future__ import annotations

import control
import numpy as np

from sdff._validation import as_state_space, check_int, check_positive
from sdff.sampling import multirate_sample, zoh_discretize

__all__ = ["MultirateFeedforward"]


class MultirateFeedforward:
    """Multirate feedforward controller for a SISO continuous LTI plant without zeros.

    Parameters
    ----------
    plant : control.StateSpace or control.TransferFunction
        Continuous SISO plant of order n with relative degree n (no finite zeros),
        e.g. G2 (26) or G4 (29).
    Ts : float
        Sampling time.
    """

    def __init__(self, plant, Ts: float):
        self.Ts = check_positive("Ts", Ts)
        plant = as_state_space("plant", plant)
        if plant.ninputs != 1 or plant.noutputs != 1:
            raise ValueError(
                f"plant must be SISO; got {plant.ninputs} inputs and {plant.noutputs} outputs"
            )
        if not control.isctime(plant, strict=True):
            raise ValueError(f"plant must be continuous-time; got dt={plant.dt!r}")
        A, B, C = (np.asarray(M, dtype=float) for M in (plant.A, plant.B, plant.C))
        n = A.shape[0]
        O = np.vstack([C @ np.linalg.matrix_power(A, j) for j in range(n)])
        markov = [float((C @ np.linalg.matrix_power(A, j) @ B).item()) for j in range(n - 1)]
        scale = float(abs((C @ np.linalg.matrix_power(A, n - 1) @ B).item()))
        if np.any(np.abs(markov) > 1e-9 * max(scale, 1e-300)) or np.linalg.cond(O) > 1e12:
            raise ValueError(
                "plant must have relative degree equal to its order (no finite zeros) and be "
                "observable, so that the reference state follows from r and its derivatives; "
                f"got Markov parameters C A^j B (j<n-1) = {markov}"
            )
        self.plant = plant
        self.n = n
        self._Oinv = np.linalg.inv(O)
        Ad, Bd = zoh_discretize(A, B, self.Ts)
        self.Ad, self.Bd = Ad, Bd
        powers = [np.eye(n)]
        for _ in range(n):
            powers.append(Ad @ powers[-1])
        self.A_lift = powers[n]
        self.B_lift = np.hstack([powers[n - 1 - j] @ Bd for j in range(n)])
        if np.linalg.cond(self.B_lift) > 1e14:
            raise ValueError("lifted input matrix is singular: plant not controllable at this Ts")

    def reference_states(self, trajectory, n_blocks: int) -> np.ndarray:
        """Reference state ``x_r`` in plant coordinates at ``t = i n Ts``, shape (n_blocks, n)."""
        R = multirate_sample(trajectory, self.Ts, self.n, n_blocks)
        return R @ self._Oinv.T

    def feedforward(self, trajectory, n_samples: int) -> np.ndarray:
        """MRFF input ``u[k]`` for ``k = 0..n_samples-1`` (shape (n_samples,)).

        A length that is not a multiple of n is handled like the multirate ZOH
        differentiator: the last block uses the reference beyond ``n_samples Ts``.
        """
        N = check_int("n_samples", n_samples, minimum=1)
        n_blocks = -(-N // self.n)
        X = self.reference_states(trajectory, n_blocks + 1)
        rhs = X[1:] - X[:-1] @ self.A_lift.T
        U = np.linalg.solve(self.B_lift, rhs.T).T
        return U.reshape(-1)[:N]
