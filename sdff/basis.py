r"""SISO basis functions and linearly parameterised feedforward (LPFF), eq. (43).

:math:`\Psi[k] = [\xi^{m_1} r, \xi^{m_2} r, \dots]` for any list of derivative orders
``m_i`` (e.g. ``[0, 1, 2]`` for G2 in eq. (27), ``[2, 4]`` for G4 in eq. (30)) with a
chosen sampled-data differentiator; the feedforward is :math:`u = \Psi\theta`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sdff._validation import check_finite_array, check_int
from sdff.differentiators import Differentiator

__all__ = ["basis_matrix", "lpff"]


def basis_matrix(
    trajectory, orders: Sequence[int], differentiator: Differentiator, n_samples: int
) -> np.ndarray:
    """Basis matrix Psi of a SISO reference, one column per derivative order.

    Parameters
    ----------
    trajectory : Trajectory
        SISO reference ``r(t)``.
    orders : sequence of int
        Derivative orders, each >= 0, no repeats (order 0 is the sampled reference).
    differentiator : Differentiator
        The sampled-data differentiator xi (backward, single-rate or multirate ZOH).
    n_samples : int
        Number of samples N.

    Returns
    -------
    ndarray, shape (n_samples, len(orders))
    """
    orders = [check_int(f"orders[{i}]", m, minimum=0) for i, m in enumerate(orders)]
    if not orders:
        raise ValueError("orders must hold at least one derivative order; got []")
    if len(set(orders)) != len(orders):
        raise ValueError(f"orders must not repeat; got orders={orders}")
    if not isinstance(differentiator, Differentiator):
        raise TypeError(
            f"differentiator must be a Differentiator; got {type(differentiator).__name__}"
        )
    return np.column_stack([differentiator.apply(trajectory, m, n_samples) for m in orders])


def lpff(psi: np.ndarray, theta: Sequence[float]) -> np.ndarray:
    r"""Linearly parameterised feedforward :math:`u = \Psi\theta`, eq. (43).

    ``psi`` has shape (N, n_theta) (SISO) or (N, n_u, n_theta) (MIMO); ``theta`` has
    length n_theta. Returns shape (N,) or (N, n_u).
    """
    P = check_finite_array("psi", psi)
    th = check_finite_array("theta", theta, ndim=1)
    if P.ndim not in (2, 3) or P.shape[-1] != th.size:
        raise ValueError(
            f"psi must have shape (N, n_theta) or (N, n_u, n_theta) with n_theta=len(theta)="
            f"{th.size}; got psi with shape {P.shape}"
        )
    return P @ th
