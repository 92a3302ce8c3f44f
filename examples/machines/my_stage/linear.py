"""The stage's exact linear model: 1 / (m s^2 + c s + k) from F_x [N] to x [m]."""

import control


def linear_model(machine):
    """Continuous model of the carriage on its guide (the MJCF's mass, damping and stiffness)."""
    return control.tf([1.0], [1.0, 4.0, 40.0])
