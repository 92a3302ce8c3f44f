"""Linear model of the H-gantry, independent of MuJoCo: Euler-Bernoulli finite elements.

The crossbeam is a free-free Euler-Bernoulli beam of ``n_elements`` Hermite (cubic) elements
with the consistent mass matrix (a node at the carriage: two uniform meshes either side of
``x_c``); the end blocks and the parked carriage are point masses with rotary inertia on
their nodes; each motor slider is a mass joined to the beam's end by a spring and a damper
along y. Damping: stiffness-proportional in the beam (Kelvin-Voigt, ``C = tau K``, as the
MJCF's hinges) plus the connections' dampers. Inputs the motor forces F1, F2 on the sliders,
outputs the encoder readings y1, y2 (the sliders); :func:`linear_model` decouples them with
``T_u``, ``T_y`` of the machine (inputs F_y [N], T_z [N m]; axes y [m], yaw [rad]).

The MJCF (``h_gantry_mjcf.py``) is a Hencky chain of rigid segments (9 by default); the tests compare the
two (modes, frequency responses).
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np
import scipy.linalg

from hil.models.h_gantry.h_gantry_mjcf import GantryParameters, decoupling_matrices

__all__ = ["fe_matrices", "physical_model", "linear_model", "natural_frequencies", "rigid_body_mass_matrix"]


def _nodes(p: GantryParameters, n_el: int) -> np.ndarray:
    """Node positions from -span/2 to +span/2 with a node at the carriage (``x_c``): two uniform meshes."""
    L = p.span
    left = (p.x_c + L / 2) / L
    n1 = int(np.clip(round(n_el * left), 1 if p.x_c > -L / 2 else 0, n_el - (1 if p.x_c < L / 2 else 0)))
    a = np.linspace(-L / 2, p.x_c, n1 + 1)
    b = np.linspace(p.x_c, L / 2, n_el - n1 + 1)
    return np.concatenate([a, b[1:]]) if n1 else b


def _element(le: float, EI: float, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """Consistent mass and stiffness of a Hermite beam element of length ``le``."""
    k = EI / le**3 * np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                               [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
    m = mu * le / 420 * np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                                  [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
    return m, k


def fe_matrices(p: GantryParameters | None = None, *, n_elements: int = 12) -> dict[str, np.ndarray]:
    """M, C, K of the gantry and the force / output maps of the motors and encoders.

    DOFs: the beam's ``(w_i, theta_i)`` at the ``n_elements + 1`` nodes (from ``x = -span/2``,
    one of them at ``x_c``), then the sliders' ``u1``, ``u2``. Returns ``{"M", "C", "K", "B",
    "S", "nodes"}`` with ``B`` (ndof, 2) mapping (F1, F2) and ``S`` (2, ndof) giving (y1, y2).
    """
    p = GantryParameters() if p is None else p
    x = _nodes(p, n_elements)
    nb = 2 * x.size
    n = nb + 2
    M, K = np.zeros((n, n)), np.zeros((n, n))
    for e in range(x.size - 1):
        m_e, k_e = _element(x[e + 1] - x[e], p.bending_stiffness, p.mass_per_length)
        sl = slice(2 * e, 2 * e + 4)
        M[sl, sl] += m_e
        K[sl, sl] += k_e
    C = p.bending_damping_time * K
    ic = int(np.argmin(np.abs(x - p.x_c)))
    M[2 * ic, 2 * ic] += p.carriage_mass
    M[2 * ic + 1, 2 * ic + 1] += p.carriage_inertia
    B, S = np.zeros((n, 2)), np.zeros((2, n))
    for j, (node, u) in enumerate(((0, nb), (x.size - 1, nb + 1))):
        w, th = 2 * node, 2 * node + 1
        M[w, w] += p.end_block_mass
        M[th, th] += p.end_block_inertia  # the slider's yaw is held by its rail (a moment-free pivot)
        M[u, u] += p.slider_mass
        for (a, b), sign in (((w, w), 1), ((u, u), 1), ((w, u), -1), ((u, w), -1)):
            K[a, b] += sign * p.connection_stiffness
            C[a, b] += sign * p.connection_damping
        B[u, j] = 1.0
        S[j, u] = 1.0
    return {"M": M, "C": C, "K": K, "B": B, "S": S, "nodes": x}


def physical_model(p: GantryParameters | None = None, *, n_elements: int = 12) -> control.StateSpace:
    """Continuous model from the motor forces (F1, F2) [N] to the encoders (y1, y2) [m]."""
    fe = fe_matrices(p, n_elements=n_elements)
    M, C, K, B, S = fe["M"], fe["C"], fe["K"], fe["B"], fe["S"]
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    G = control.ss(A, np.vstack([np.zeros((n, 2)), Minv @ B]), np.hstack([S, np.zeros((2, n))]), np.zeros((2, 2)))
    G.input_labels, G.output_labels = ["F1", "F2"], ["y1", "y2"]
    return G


def linear_model(machine: Any = None, params: GantryParameters | None = None, *,
                 n_elements: int = 12) -> control.StateSpace:
    """The decoupled linear model ``T_y G T_u`` from (F_y [N], T_z [N m]) to (y [m], yaw [rad]).

    Parameters
    ----------
    machine : Machine, optional
        The machine description (``Machine.linear()`` passes it): its ``params`` (a
        :class:`GantryParameters`) and its ``T_u``, ``T_y`` are used.
    params : GantryParameters, optional
        Used when no machine is given (default parameters otherwise).
    """
    p = params if machine is None else (getattr(machine, "params", None) or params)
    p = GantryParameters() if p is None else p
    Tu, Ty = decoupling_matrices(p) if machine is None else (machine.Tu, machine.Ty)
    G = physical_model(p, n_elements=n_elements)
    A, B, C = np.asarray(G.A), np.asarray(G.B) @ Tu, Ty @ np.asarray(G.C)
    D = control.ss(A, B, C, np.zeros((2, 2)))
    D.input_labels, D.output_labels = ["F_y", "T_z"], ["y", "yaw"]
    return D


def natural_frequencies(p: GantryParameters | None = None, *, n_elements: int = 12) -> np.ndarray:
    """Undamped natural frequencies (ascending, Hz; two rigid-body zeros first) of ``K phi = w^2 M phi``."""
    fe = fe_matrices(p, n_elements=n_elements)
    w2 = scipy.linalg.eigh(fe["K"], fe["M"], eigvals_only=True)
    return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)


def rigid_body_mass_matrix(p: GantryParameters | None = None) -> np.ndarray:
    r"""Mass matrix of the rigid gantry in (y, yaw) about x = 0.

    .. math:: M_r = \begin{bmatrix} m & m_c x_c \\ m_c x_c & J_0 \end{bmatrix}

    with m the moving mass, :math:`J_0` the yaw inertia about x = 0; the off-diagonal
    :math:`m_c x_c` is the interaction the carriage's offset creates (``F_y`` turns the
    gantry, ``T_z`` moves it): the decoupled rigid-body plant is :math:`(M_r s^2)^{-1}`.
    """
    p = GantryParameters() if p is None else p
    s = p.carriage_mass * p.x_c
    return np.array([[p.moving_mass, s], [s, p.inertia_about(0.0)]])
