"""Linear model of the ``two_mass`` machine: G4 of eq. (29), in closed form.

Independent of the MJCF (the tests compare the two): the parameters below are the paper's
(section 4.2.2), also written in ``two_mass.xml``.
"""

from __future__ import annotations

import control
import numpy as np

__all__ = ["M1", "M2", "STIFFNESS", "linear_model", "resonance_hz"]

#: m1 of eq. (29) (the driven mass), kg.
M1: float = 2e-4
#: m2 of eq. (29) (the measured mass), kg.
M2: float = 2e-4
#: k of eq. (29), N/m.
STIFFNESS: float = 20.0


def linear_model(machine: object = None) -> control.StateSpace:
    r"""Continuous G4(s) = 1 / ((m1 m2 / k) s^4 + (m1 + m2) s^2), eq. (29), from F [N] on m1 to x2 [m].

    Parameters
    ----------
    machine : Machine, optional
        The machine description (``Machine.linear()`` passes it; the model does not need it).

    Returns
    -------
    control.StateSpace
        State ``[x1, x2, dx1/dt, dx2/dt]``: :math:`m_1 \ddot x_1 = F - k (x_1 - x_2)`,
        :math:`m_2 \ddot x_2 = k (x_1 - x_2)`.
    """
    k = STIFFNESS
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, :2] = [-k / M1, k / M1]
    A[3, :2] = [k / M2, -k / M2]
    B = np.array([[0.0], [0.0], [1.0 / M1], [0.0]])
    C = np.array([[0.0, 1.0, 0.0, 0.0]])
    G = control.ss(A, B, C, np.zeros((1, 1)))
    G.input_labels, G.output_labels = ["F"], ["x"]
    return G


def resonance_hz() -> float:
    """The flexible mode sqrt(k (m1 + m2) / (m1 m2)) / (2 pi) of eq. (29), Hz (the poles of
    the quartic besides the rigid-body double integrator)."""
    return float(np.sqrt(STIFFNESS * (M1 + M2) / (M1 * M2)) / (2.0 * np.pi))
