"""The XY stage's mass placement (its ``[realism] mass_placement`` hook): point masses on the x-carriage."""

import mujoco
import numpy as np


def place_masses(xml, masses):
    """Compile ``xml`` with each (mass kg, x m) merged into the x-carriage's inertial at (x, 0, 0)."""
    spec = mujoco.MjSpec.from_string(xml)
    base = mujoco.MjModel.from_xml_string(xml)
    bid = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "x_carriage")
    body = spec.body("x_carriage")
    m0, c0, i0 = float(base.body_mass[bid]), np.array(base.body_ipos[bid]), np.array(base.body_inertia[bid])
    for m, x in masses:
        p = np.array([x, 0.0, 0.0])
        m1 = m0 + m
        c1 = (m0 * c0 + m * p) / m1
        d0, d1 = c0 - c1, p - c1
        extra = m0 * (d0 @ d0 - np.outer(d0, d0).diagonal()) + m * (d1 @ d1 - np.outer(d1, d1).diagonal())
        m0, c0, i0 = m1, c1, i0 + extra
    body.explicitinertial = True
    body.mass, body.ipos, body.inertia = m0, c0, i0
    return spec.compile()
