"""Linear models of any machine description: MuJoCo's own, and the folder's, in decoupled coordinates.

A machine (:class:`hil.model.machine.Machine`) is linear about rest for small motions; two
independent views of its decoupled plant ``T_y G T_u`` (inputs the decoupled inputs, outputs
the axes):

* :func:`mujoco_decoupled_model`: MuJoCo's continuous linearisation
  (:func:`hil.linear.mujoco_model.continuous_linearization`: mass matrix, finite-difference
  stiffness and damping, independent of the integrator, so it serves RK4 models too) with
  the machine's sensors as outputs;
* ``Machine.linear()``: the model of the machine folder (closed form or finite elements).

:func:`modes` lists the flexible modes of either (natural frequency and damping ratio of every
complex pole pair), :func:`frequency_response` evaluates either on a grid.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from sdff._validation import check_finite_array

from hil.linear.mujoco_model import continuous_linearization
from hil.model.machine import Machine, load_machine

__all__ = ["mujoco_decoupled_model", "modes", "frequency_response"]


def mujoco_decoupled_model(machine: Machine | str, model: Any = None) -> control.StateSpace:
    """MuJoCo's continuous linearisation of a machine at rest, decoupled: inputs -> axes.

    Parameters
    ----------
    machine : Machine or str
    model : mujoco.MjModel, optional
        The compiled MJCF (default ``machine.load_mujoco()``).

    Returns
    -------
    control.StateSpace
        Continuous; inputs ``machine.input_names`` (forces through ``T_u``), outputs
        ``machine.axis_names`` (the sensors' readings through ``T_y``).
    """
    mach = load_machine(machine)
    m = mach.load_mujoco() if model is None else model
    lin = continuous_linearization(m, sensor_rows=mach.sensor_indices(m))
    iu, iy = list(mach.mimo_actuators), list(mach.mimo_sensors)
    G = control.ss(lin.A, lin.B[:, iu] @ mach.Tu, mach.Ty @ lin.C[iy, :], mach.Ty @ lin.D[np.ix_(iy, iu)] @ mach.Tu)
    G.input_labels, G.output_labels = list(mach.input_names), list(mach.axis_names)
    return G


def modes(sys: control.StateSpace, *, max_zeta: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Flexible modes of a continuous model: natural frequencies [Hz] and damping ratios, ascending.

    Every complex pole pair ``s = -zeta w +- j w sqrt(1 - zeta^2)`` with ``zeta < max_zeta`` is one
    mode (rigid-body poles at s = 0, real poles and the heavily damped artefacts of a
    discretised structure are left out).
    """
    p = np.linalg.eigvals(np.asarray(sys.A))
    p = p[p.imag > 1e-9 * np.max(np.abs(p), initial=1.0)]
    w = np.abs(p)
    z = -p.real / w
    keep = z < max_zeta
    order = np.argsort(w[keep])
    return w[keep][order] / (2 * np.pi), z[keep][order]


def frequency_response(sys: control.StateSpace, f_hz: Any) -> np.ndarray:
    """``G(j 2 pi f)`` (continuous) or ``G(exp(j 2 pi f dt))`` (discrete), shape (n_f, n_y, n_u)."""
    f = check_finite_array("f_hz", f_hz, ndim=1)
    s = np.exp(2j * np.pi * f * sys.dt) if sys.dt else 2j * np.pi * f
    A, B, C, D = (np.asarray(M) for M in (sys.A, sys.B, sys.C, sys.D))
    eye = np.eye(A.shape[0])
    return np.array([C @ np.linalg.solve(sk * eye - A, B) + D for sk in s])
