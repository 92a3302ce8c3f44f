"""The stage's exact linear model: three decoupled 1 / (m s^2 + c s + k), m = 3, 2, 1 kg."""

import control
import numpy as np


def linear_model(machine):
    """Continuous model from (F_x, F_y, F_z) [N] to (x, y, z) [m] (the MJCF's masses, damping and stiffness)."""
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    C = np.zeros((3, 6))
    for i, m in enumerate((3.0, 2.0, 1.0)):
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -40.0 / m
        A[2 * i + 1, 2 * i + 1] = -4.0 / m
        B[2 * i + 1, i] = 1.0 / m
        C[i, 2 * i] = 1.0
    return control.ss(A, B, C, np.zeros((3, 3)))
