"""Independent linear model of the flexible-beam setup from Euler-Bernoulli beam theory.

This model shares nothing with the MuJoCo chain but the physical parameters
(:class:`hil.models.flexible_beam.beam_mjcf.BeamParameters`): the beam is meshed with Hermite-cubic Euler-Bernoulli
finite elements (consistent mass), the coil masses (with their rotary inertia), the
leaf-spring stiffness and damping act at their as-built positions through the Hermite
shape functions, and the sensors read the interpolated displacement. The generalised
eigenproblem ``K phi = omega^2 M phi`` is solved with :func:`scipy.linalg.eigh`; damping
is modal (``zeta_k = phi_k^T C phi_k / (2 omega_k)`` with mass-normalised ``phi_k``) for
the damping matrix ``C = tau K_beam + suspension dampers``, the same Kelvin-Voigt +
leaf-spring damping the MuJoCo model has. The result is the modal model of eq. (32)
(:func:`sdff.plants.modal_model`) from the three actuator forces [N] to the five sensor
displacements [m].

Degrees of freedom per node: ``w`` (displacement along y) and ``theta = dw/dx`` (rotation
about z), ordered ``[w_0, theta_0, w_1, theta_1, ...]`` from x = -L/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.optimize

from sdff._validation import check_int
from sdff.plants import modal_model

from hil.models.flexible_beam.beam_mjcf import BeamParameters, decoupling_matrices

__all__ = [
    "BeamFE",
    "ModalResult",
    "assemble",
    "modal_analysis",
    "natural_frequencies",
    "linear_model",
    "mimo_model",
    "static_gain",
    "free_free_beta_l",
    "free_free_frequencies",
]


@dataclass(frozen=True)
class BeamFE:
    """Assembled finite-element matrices of the beam setup.

    Attributes
    ----------
    params : BeamParameters
        The parameters the model was built from.
    nodes : ndarray, shape (n_elements + 1,)
        Node x positions, m.
    M, K, C : ndarray, shape (n_dof, n_dof)
        Mass [kg, kg m, kg m^2], stiffness and damping matrices, n_dof = 2 (n_elements + 1).
    B : ndarray, shape (n_dof, 3)
        Generalised forces of unit actuator forces (force along y at each actuator).
    Cy : ndarray, shape (5, n_dof)
        Sensor displacements (y at each sensor) as a function of the DOFs.
    """

    params: BeamParameters
    nodes: np.ndarray
    M: np.ndarray
    K: np.ndarray
    C: np.ndarray
    B: np.ndarray
    Cy: np.ndarray


@dataclass(frozen=True)
class ModalResult:
    """Modes of a :class:`BeamFE`, ascending in frequency.

    Attributes
    ----------
    omegas : ndarray, shape (n_modes,)
        Undamped natural frequencies, rad/s.
    zetas : ndarray, shape (n_modes,)
        Modal damping ratios (0 for zero-frequency modes).
    modes : ndarray, shape (n_dof, n_modes)
        Mass-normalised mode shapes (``modes.T @ M @ modes = I``).
    """

    omegas: np.ndarray
    zetas: np.ndarray
    modes: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Natural frequencies in Hz."""
        return self.omegas / (2.0 * np.pi)


def _check_params(params: object) -> BeamParameters:
    if params is None:
        return BeamParameters()
    if not isinstance(params, BeamParameters):
        raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
    return params


def _element_matrices(le: float, ei: float, mu: float) -> tuple[np.ndarray, np.ndarray]:
    """Hermite-cubic Euler-Bernoulli element stiffness and consistent mass."""
    l2 = le * le
    k = ei / le**3 * np.array(
        [
            [12.0, 6 * le, -12.0, 6 * le],
            [6 * le, 4 * l2, -6 * le, 2 * l2],
            [-12.0, -6 * le, 12.0, -6 * le],
            [6 * le, 2 * l2, -6 * le, 4 * l2],
        ]
    )
    m = mu * le / 420.0 * np.array(
        [
            [156.0, 22 * le, 54.0, -13 * le],
            [22 * le, 4 * l2, 13 * le, -3 * l2],
            [54.0, 13 * le, 156.0, -22 * le],
            [-13 * le, -3 * l2, -22 * le, 4 * l2],
        ]
    )
    return k, m


def _point_rows(nodes: np.ndarray, x: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows mapping the global DOFs to w(x) and dw/dx(x) (Hermite interpolation)."""
    n_dof = 2 * nodes.size
    e = int(np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, nodes.size - 2))
    le = nodes[e + 1] - nodes[e]
    s = (x - nodes[e]) / le
    n = np.array(
        [1 - 3 * s**2 + 2 * s**3, le * (s - 2 * s**2 + s**3), 3 * s**2 - 2 * s**3,
         le * (-(s**2) + s**3)]
    )
    dn = np.array([-6 * s + 6 * s**2, le * (1 - 4 * s + 3 * s**2), 6 * s - 6 * s**2,
                   le * (-2 * s + 3 * s**2)]) / le
    w_row = np.zeros(n_dof)
    t_row = np.zeros(n_dof)
    w_row[2 * e: 2 * e + 4] = n
    t_row[2 * e: 2 * e + 4] = dn
    return w_row, t_row


def assemble(
    params: BeamParameters | None = None,
    *,
    n_elements: int = 48,
    include_coils: bool = True,
    include_suspension: bool = True,
) -> BeamFE:
    """Assemble the Euler-Bernoulli finite-element model of the setup.

    Parameters
    ----------
    params : BeamParameters, optional
        Defaults to ``BeamParameters()``.
    n_elements : int, optional
        Number of equal Hermite beam elements (>= 2). Default 48.
    include_coils : bool, optional
        Add the coil point masses and rotary inertias at the actuator positions.
    include_suspension : bool, optional
        Add the leaf-spring stiffness and damping at the suspension centre. Without it
        the beam is free-free (two zero-frequency rigid-body modes).

    Returns
    -------
    BeamFE
    """
    p = _check_params(params)
    ne = check_int("n_elements", n_elements, minimum=2)
    nodes = np.linspace(-0.5 * p.length, 0.5 * p.length, ne + 1)
    n_dof = 2 * nodes.size
    M = np.zeros((n_dof, n_dof))
    Kb = np.zeros((n_dof, n_dof))
    ke, me = _element_matrices(p.length / ne, p.bending_stiffness, p.mass_per_length)
    for e in range(ne):
        sl = slice(2 * e, 2 * e + 4)
        Kb[sl, sl] += ke
        M[sl, sl] += me
    K = Kb.copy()
    C = p.kelvin_voigt_time * Kb
    B = np.zeros((n_dof, 3))
    for j, x in enumerate(p.actuator_x):
        w_row, t_row = _point_rows(nodes, x)
        B[:, j] = w_row
        if include_coils:
            M += p.coil_mass[j] * np.outer(w_row, w_row)
            M += p.coil_inertia[j] * np.outer(t_row, t_row)
    if include_suspension:
        w_row, t_row = _point_rows(nodes, p.suspension_x)
        K += p.suspension_stiffness_y * np.outer(w_row, w_row)
        K += p.suspension_stiffness_rz * np.outer(t_row, t_row)
        C += p.suspension_damping_y * np.outer(w_row, w_row)
        C += p.suspension_damping_rz * np.outer(t_row, t_row)
    Cy = np.vstack([_point_rows(nodes, x)[0] for x in p.sensor_x])
    return BeamFE(params=p, nodes=nodes, M=M, K=K, C=C, B=B, Cy=Cy)


def modal_analysis(fe: BeamFE) -> ModalResult:
    """Undamped modes and modal damping of an assembled model.

    Parameters
    ----------
    fe : BeamFE

    Returns
    -------
    ModalResult
        All ``n_dof`` modes, ascending. Rigid-body modes (free-free) get omega = 0 and
        zeta = 0.
    """
    if not isinstance(fe, BeamFE):
        raise TypeError(f"fe must be a BeamFE; got fe={fe!r}")
    w2, phi = scipy.linalg.eigh(fe.K, fe.M)
    # eigenvalues below the round-off level of the largest one are rigid-body modes
    tol = 10.0 * np.finfo(float).eps * max(float(np.max(np.abs(w2))), 1.0)
    w2 = np.where(np.abs(w2) < tol, 0.0, w2)
    omegas = np.sqrt(np.clip(w2, 0.0, None))
    cmod = np.einsum("ik,ij,jk->k", phi, fe.C, phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        zetas = np.where(omegas > 0.0, cmod / (2.0 * np.where(omegas > 0, omegas, 1.0)), 0.0)
    return ModalResult(omegas=omegas, zetas=zetas, modes=phi)


def natural_frequencies(
    params: BeamParameters | None = None,
    *,
    n_modes: int = 6,
    n_elements: int = 48,
    include_coils: bool = True,
    include_suspension: bool = True,
) -> np.ndarray:
    """Lowest natural frequencies of the finite-element model, rad/s.

    Parameters
    ----------
    params : BeamParameters, optional
    n_modes : int, optional
        How many (>= 1). Default 6.
    n_elements, include_coils, include_suspension
        See :func:`assemble`.

    Returns
    -------
    ndarray, shape (n_modes,)
    """
    n = check_int("n_modes", n_modes, minimum=1)
    fe = assemble(params, n_elements=n_elements, include_coils=include_coils,
                  include_suspension=include_suspension)
    return modal_analysis(fe).omegas[:n]


def linear_model(
    params: BeamParameters | None = None,
    *,
    n_modes: int = 10,
    n_elements: int = 48,
) -> control.StateSpace:
    """Continuous-time modal model (eq. 32) from the 3 actuator forces to the 5 sensors.

    Parameters
    ----------
    params : BeamParameters, optional
    n_modes : int, optional
        Number of retained modes (>= 1; the 2 suspension modes come first). Default 10.
    n_elements : int, optional
        See :func:`assemble`.

    Returns
    -------
    control.StateSpace
        Inputs u1..u3 (force, N), outputs s1..s5 (y displacement, m); state
        ``[q_1, dq_1, q_2, dq_2, ...]`` in mass-normalised modal coordinates.
    """
    fe = assemble(params, n_elements=n_elements)
    res = modal_analysis(fe)
    n = check_int("n_modes", n_modes, minimum=1)
    if n > res.omegas.size:
        raise ValueError(
            f"n_modes must be <= the {res.omegas.size} finite-element modes; got n_modes={n}"
        )
    phi = res.modes[:, :n]
    sys = modal_model(res.omegas[:n], res.zetas[:n], phi.T @ fe.B, fe.Cy @ phi)
    sys.input_labels = ["u1", "u2", "u3"]
    sys.output_labels = [f"s{i + 1}" for i in range(5)]
    return sys


def mimo_model(
    params: BeamParameters | None = None,
    *,
    decoupled: bool = False,
    n_modes: int = 10,
    n_elements: int = 48,
) -> control.StateSpace:
    """The 2x2 MIMO channels of :func:`linear_model`.

    Parameters
    ----------
    params : BeamParameters, optional
    decoupled : bool, optional
        False: (u1, u2) -> (y1, y2) [N -> m]. True: (F_y, T_z) -> (y, R_z) through the
        geometric decoupling ``T_y G T_u`` of :func:`hil.models.flexible_beam.beam_mjcf.decoupling_matrices`.
    n_modes, n_elements
        See :func:`linear_model`.

    Returns
    -------
    control.StateSpace
    """
    p = _check_params(params)
    full = linear_model(p, n_modes=n_modes, n_elements=n_elements)
    iu, iy = list(p.mimo_actuators), list(p.mimo_sensors)
    A, B, C, D = full.A, full.B[:, iu], full.C[iy, :], full.D[np.ix_(iy, iu)]
    if decoupled:
        T_u, T_y = decoupling_matrices(p)
        B, C, D = B @ T_u, T_y @ C, T_y @ D @ T_u
        labels_in, labels_out = ["F_y", "T_z"], ["y", "R_z"]
    else:
        labels_in, labels_out = ["u1", "u2"], ["y1", "y2"]
    return control.ss(A, B, C, D, inputs=labels_in, outputs=labels_out)


def static_gain(params: BeamParameters | None = None, *, n_elements: int = 48) -> np.ndarray:
    """Exact static compliance from the 3 actuator forces to the 5 sensors, m/N.

    Parameters
    ----------
    params : BeamParameters, optional
        Must have nonzero suspension stiffnesses (else the beam has no static response).
    n_elements : int, optional

    Returns
    -------
    ndarray, shape (5, 3)
        ``Cy K^{-1} B`` (no modal truncation).
    """
    p = _check_params(params)
    if p.suspension_stiffness_y <= 0.0 or p.suspension_stiffness_rz <= 0.0:
        raise ValueError(
            "static_gain needs suspension_stiffness_y > 0 and suspension_stiffness_rz > 0; "
            f"got {p.suspension_stiffness_y!r} and {p.suspension_stiffness_rz!r}"
        )
    fe = assemble(p, n_elements=n_elements)
    return fe.Cy @ np.linalg.solve(fe.K, fe.B)


def free_free_beta_l(n_modes: int = 3) -> np.ndarray:
    r"""Roots :math:`\beta_n L` of :math:`\cos\beta L \cosh\beta L = 1` (free-free beam).

    Parameters
    ----------
    n_modes : int, optional
        Number of flexible modes (>= 1). Default 3.

    Returns
    -------
    ndarray, shape (n_modes,)
        4.7300, 7.8532, 10.9956, ... (root n lies in [n pi, (n + 1) pi]).
    """
    n = check_int("n_modes", n_modes, minimum=1)

    def g(x: float) -> float:  # cos x - 1/cosh x: same roots, no overflow
        return math.cos(x) - 1.0 / math.cosh(x)

    return np.array(
        [scipy.optimize.brentq(g, k * math.pi, (k + 1) * math.pi, xtol=1e-14)
         for k in range(1, n + 1)]
    )


def free_free_frequencies(params: BeamParameters | None = None, n_modes: int = 3) -> np.ndarray:
    r"""Analytic free-free bending frequencies of the bare beam, rad/s.

    .. math:: \omega_n = (\beta_n L)^2 \sqrt{\frac{EI}{\mu L^4}}

    No coil masses, no suspension.

    Parameters
    ----------
    params : BeamParameters, optional
    n_modes : int, optional

    Returns
    -------
    ndarray, shape (n_modes,)
    """
    p = _check_params(params)
    bl = free_free_beta_l(n_modes)
    return bl**2 * math.sqrt(p.bending_stiffness / (p.mass_per_length * p.length**4))


def machine_linear_model(machine: Any) -> control.StateSpace:
    """The machine hook of the beam's ``machine.toml``: the decoupled 2x2 model (F_y, T_z) -> (y, R_z).

    :func:`mimo_model` with ``decoupled=True`` on the machine's parameters (its builder's
    :class:`~hil.models.flexible_beam.beam_mjcf.BeamParameters`).
    """
    return mimo_model(getattr(machine, "params", None), decoupled=True)
