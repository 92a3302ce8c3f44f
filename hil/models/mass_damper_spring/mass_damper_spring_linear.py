"""Linear model of the ``mass_damper_spring`` machine: G2 of eq. (26), in closed form.

Independent of the MJCF (the tests compare the two): the parameters below are the paper's
(section 4.2.1), also written in ``mass_damper_spring.xml``.
"""

from __future__ import annotations

import control
import numpy as np

__all__ = ["MASS", "DAMPING", "STIFFNESS", "linear_model", "natural_frequency_hz", "damping_ratio"]

#: m of eq. (26), kg.
MASS: float = 4e-4
#: b of eq. (26), N s/m.
DAMPING: float = 8e-2
#: k of eq. (26), N/m.
STIFFNESS: float = 4.0


def linear_model(machine: object = None) -> control.StateSpace:
    r"""Continuous G2(s) = 1 / (m s^2 + b s + k), eq. (26), from the force F [N] to x [m].

    Parameters
    ----------
    machine : Machine, optional
        The machine description (``Machine.linear()`` passes it; the model does not need it).

    Returns
    -------
    control.StateSpace
        State ``[x, dx/dt]``: :math:`\dot x = v`, :math:`m \dot v = F - b v - k x`.
    """
    A = np.array([[0.0, 1.0], [-STIFFNESS / MASS, -DAMPING / MASS]])
    B = np.array([[0.0], [1.0 / MASS]])
    C = np.array([[1.0, 0.0]])
    G = control.ss(A, B, C, np.zeros((1, 1)))
    G.input_labels, G.output_labels = ["F"], ["x"]
    return G


def natural_frequency_hz() -> float:
    """Undamped natural frequency sqrt(k / m) / (2 pi) of eq. (26), Hz."""
    return float(np.sqrt(STIFFNESS / MASS) / (2.0 * np.pi))


def damping_ratio() -> float:
    """Damping ratio b / (2 sqrt(k m)) of eq. (26)."""
    return float(DAMPING / (2.0 * np.sqrt(STIFFNESS * MASS)))
