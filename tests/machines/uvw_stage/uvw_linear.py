"""The three-axis stage's exact linear model: per axis 1 / (m s^2 + c s) (the MJCF's masses and damping)."""

import control
import numpy as np


def linear_model(machine):
    m, c = np.array([2.5, 6.5, 0.5]), np.array([20.0, 40.0, 5.0])
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    C = np.zeros((3, 6))
    for i in range(3):
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i + 1] = -c[i] / m[i]
        B[2 * i + 1, i] = 1.0 / m[i]
        C[i, 2 * i] = 1.0
    return control.ss(A, B, C, np.zeros((3, 3)), inputs=["F_u", "F_v", "F_w"], outputs=["u", "v", "w"])
