"""The XY stage's exact linear model from its MJCF's masses, stiffness and damping.

x: the x-carriage (m1 = 2 kg, guide damping 20 N s/m) with the tool (m2 = 0.2 kg) on a spring k and
damper c along x, force on m1, output the x-carriage's position; y: the whole moving mass (5.2 kg) with
the y guide's damping (30 N s/m). The two axes do not couple (the stacked guides are orthogonal).
"""

import control
import numpy as np


def linear_model(machine):
    """Continuous model (F_x, F_y) -> (x, y)."""
    m1, m2, cx, k, c = 2.0, 0.2, 20.0, 177652.88, 7.5398
    my, cy = 5.2, 30.0
    # states: x1, x2, v1, v2, y, vy
    A = np.zeros((6, 6))
    A[0, 2] = A[1, 3] = A[4, 5] = 1.0
    A[2, :4] = [-k / m1, k / m1, -(cx + c) / m1, c / m1]
    A[3, :4] = [k / m2, -k / m2, c / m2, -c / m2]
    A[5, 5] = -cy / my
    B = np.zeros((6, 2))
    B[2, 0] = 1.0 / m1
    B[5, 1] = 1.0 / my
    C = np.zeros((2, 6))
    C[0, 0] = C[1, 4] = 1.0
    return control.ss(A, B, C, np.zeros((2, 2)), inputs=["F_x", "F_y"], outputs=["x", "y"])
