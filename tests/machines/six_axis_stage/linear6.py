"""The six-axis stage's exact linear model at rest: per joint 1 / (m s^2 + c s + k), the MJCF's values.

At rest the stage's mass matrix is diagonal (every pivot and every rotating body's centre of mass sit at the
tool, the rotating bodies' inertias are isotropic; README.md), so the six joints decouple: the slides see the
masses they carry, the pivots the inertias.
"""

import control
import numpy as np

#: (moved mass or inertia, damping, stiffness) per joint x, y, z, a, b, c (stage6.xml).
JOINTS = ((10.0, 100.0, 25000.0), (6.0, 60.0, 24000.0), (3.0, 30.0, 27000.0),
          (3.5e-3, 0.07, 56.0), (1.5e-3, 0.03, 54.0), (5e-4, 0.02, 32.0))


def linear_model(machine):
    """Continuous model from (F_x, F_y, F_z, T_a, T_b, T_c) [N, N m] to (x, y, z, a, b, c) [m, rad]."""
    n = len(JOINTS)
    A, B, C = np.zeros((2 * n, 2 * n)), np.zeros((2 * n, n)), np.zeros((n, 2 * n))
    for i, (m, c, k) in enumerate(JOINTS):
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -k / m
        A[2 * i + 1, 2 * i + 1] = -c / m
        B[2 * i + 1, i] = 1.0 / m
        C[i, 2 * i] = 1.0
    return control.ss(A, B, C, np.zeros((n, n)), inputs=["F_x", "F_y", "F_z", "T_a", "T_b", "T_c"],
                      outputs=["x", "y", "z", "a", "b", "c"])
