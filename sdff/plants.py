"""Plant models used throughout the paper.

The modal (multi-modal motion system) model of eq. (32), plus the SISO examples
G2 (26) and G4 (29) of section 4.2, the compliance of eq. (36), and a 2x2
flexible-beam example resembling the setup of section 6 (Fig. 8-9).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from sdff._validation import check_finite_array, check_nonnegative, check_positive
from sdff.defaults import CONTROL_TS

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = [
    "modal_model",
    "g2",
    "g4",
    "compliance",
    "rigid_body_model",
    "ModalBeamParameters",
    "BeamModel",
    "beam_model",
]


def modal_model(
    omegas: Sequence[float],
    zetas: Sequence[float],
    b: np.ndarray,
    c: np.ndarray,
) -> control.StateSpace:
    r"""Continuous-time multi-modal motion system, eq. (32).

    .. math:: G_c(s) = \sum_k \frac{c_k b_k}{s^2 + 2\zeta_k\omega_k s + \omega_k^2}

    Parameters
    ----------
    omegas : sequence of float, length n_modes
        Natural angular frequencies in rad/s (>= 0; 0 gives a pure rigid-body mode).
    zetas : sequence of float, length n_modes
        Damping ratios (>= 0).
    b : ndarray, shape (n_modes, n_u)
        Input mode-shape rows b_k (row k maps the inputs onto modal coordinate k).
    c : ndarray, shape (n_y, n_modes)
        Output mode-shape columns c_k.

    Returns
    -------
    control.StateSpace
        Realisation with state ``[q_1, dq_1, q_2, dq_2, ...]`` (modal displacement and
        velocity per mode), ``D = 0``.
    """
    import control

    om = check_finite_array("omegas", omegas, ndim=1)
    ze = check_finite_array("zetas", zetas, ndim=1)
    n = om.size
    if n == 0:
        raise ValueError("omegas must hold at least one mode; got an empty sequence")
    if ze.shape != om.shape:
        raise ValueError(
            f"zetas must have the same length as omegas ({n}); got length {ze.size}"
        )
    for i, (w, z) in enumerate(zip(om, ze)):
        check_nonnegative(f"omegas[{i}]", w)
        check_nonnegative(f"zetas[{i}]", z)
    B_in = check_finite_array("b", b)
    C_out = check_finite_array("c", c)
    if B_in.ndim != 2 or B_in.shape[0] != n:
        raise ValueError(f"b must have shape (n_modes={n}, n_u); got shape {B_in.shape}")
    if C_out.ndim != 2 or C_out.shape[1] != n:
        raise ValueError(f"c must have shape (n_y, n_modes={n}); got shape {C_out.shape}")
    n_u = B_in.shape[1]
    n_y = C_out.shape[0]
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, n_u))
    C = np.zeros((n_y, 2 * n))
    for k in range(n):
        A[2 * k, 2 * k + 1] = 1.0
        A[2 * k + 1, 2 * k] = -om[k] ** 2
        A[2 * k + 1, 2 * k + 1] = -2.0 * ze[k] * om[k]
        B[2 * k + 1, :] = B_in[k]
        C[:, 2 * k] = C_out[:, k]
    return control.ss(A, B, C, np.zeros((n_y, n_u)))


# ---------------------------------------------------------------------------
# SISO examples of section 4.2
# ---------------------------------------------------------------------------


def g2(m: float = 4e-4, b: float = 8e-2, k: float = 4.0) -> control.TransferFunction:
    r"""Mass-damper-spring model of eq. (26), :math:`G_2(s) = 1 / (m s^2 + b s + k)`.

    Parameters
    ----------
    m : float, default 4e-4
        Mass (> 0).
    b : float, default 8e-2
        Viscous damping (>= 0).
    k : float, default 4
        Stiffness (>= 0).

    Returns
    -------
    control.TransferFunction
        Continuous-time SISO transfer function. Its ideal feedforward parameters for the
        basis ``[1, xi, xi^2]`` of eq. (27) are ``theta = [k, b, m]`` (eq. 28).
    """
    import control

    m = check_positive("m", m)
    b = check_nonnegative("b", b)
    k = check_nonnegative("k", k)
    return control.tf([1.0], [m, b, k])


def g4(m1: float = 2e-4, m2: float = 2e-4, k: float = 20.0) -> control.TransferFunction:
    r"""Mass-spring-mass model of eq. (29).

    .. math:: G_4(s) = \frac{1}{\frac{m_1 m_2}{k} s^4 + (m_1 + m_2) s^2}

    Parameters
    ----------
    m1, m2 : float, default 2e-4
        The two masses (> 0); the input acts on one and the output is the other's
        position (non-collocated).
    k : float, default 20
        Stiffness of the spring between them (> 0).

    Returns
    -------
    control.TransferFunction
        Continuous-time SISO transfer function. Its ideal feedforward parameters for the
        basis ``[xi^2, xi^4]`` of eq. (30) are ``theta = [m1 + m2, m1 m2 / k]`` (eq. 31).
    """
    import control

    m1 = check_positive("m1", m1)
    m2 = check_positive("m2", m2)
    k = check_positive("k", k)
    return control.tf([1.0], [m1 * m2 / k, 0.0, m1 + m2, 0.0, 0.0])


# ---------------------------------------------------------------------------
# Compliance of the flexible modes, eq. (36)
# ---------------------------------------------------------------------------


def compliance(
    omegas: Sequence[float],
    b: np.ndarray,
    c: np.ndarray,
    rigid: Sequence[int],
) -> np.ndarray:
    r"""Low-frequency compliance of the flexible modes, eq. (36).

    .. math::

        D = -\Big(\sum_{k_r} c_{k_r} b_{k_r}\Big)^{-1}
             \Big(\sum_{k_f} \frac{c_{k_f} b_{k_f}}{\omega_{k_f}^2}\Big)
             \Big(\sum_{k_r} c_{k_r} b_{k_r}\Big)^{-1}

    This is :math:`\lim_{s\to 0} D^*(s)` of eq. (35) under the paper's assumption that
    the rigid-body resonances are negligible (:math:`\omega_{k_r} \simeq 0`); the
    rigid-body frequencies in ``omegas`` are therefore not used. ``D`` is the ideal
    snap-feedforward matrix :math:`\Theta_s` of eq. (37)-(38).

    Parameters
    ----------
    omegas : sequence of float, length n_modes
        Natural angular frequencies (rad/s) of all modes, as for :func:`modal_model`;
        those of the flexible modes must be > 0.
    b : ndarray, shape (n_modes, n_u)
        Input mode-shape rows.
    c : ndarray, shape (n_y, n_modes)
        Output mode-shape columns. The system must be square (n_u = n_y).
    rigid : sequence of int
        Indices of the rigid-body modes; all other modes are flexible. The rigid-body
        gain :math:`\sum c_{k_r} b_{k_r}` (the inverse mass matrix) must be invertible.

    Returns
    -------
    ndarray, shape (n_y, n_u)
        The compliance matrix D (units of input / (output / s^4), e.g. kg s^2).
    """
    om = check_finite_array("omegas", omegas, ndim=1)
    B_in = check_finite_array("b", b)
    C_out = check_finite_array("c", c)
    n = om.size
    if B_in.ndim != 2 or B_in.shape[0] != n:
        raise ValueError(f"b must have shape (n_modes={n}, n_u); got shape {B_in.shape}")
    if C_out.ndim != 2 or C_out.shape[1] != n:
        raise ValueError(f"c must have shape (n_y, n_modes={n}); got shape {C_out.shape}")
    if B_in.shape[1] != C_out.shape[0]:
        raise ValueError(
            "compliance needs a square system (n_u = n_y); "
            f"got n_u={B_in.shape[1]} (from b) and n_y={C_out.shape[0]} (from c)"
        )
    idx = [int(i) for i in rigid]
    for i in idx:
        if not 0 <= i < n:
            raise ValueError(f"rigid must hold mode indices in [0, {n}); got rigid={list(rigid)!r}")
    if len(set(idx)) != len(idx) or not idx:
        raise ValueError(
            f"rigid must list at least one distinct rigid-body mode index; got rigid={list(rigid)!r}"
        )
    flex = [k for k in range(n) if k not in idx]
    for k in flex:
        check_positive(f"omegas[{k}] (flexible mode)", om[k])
    n_y = C_out.shape[0]
    R = np.zeros((n_y, n_y))
    for k in idx:
        R += np.outer(C_out[:, k], B_in[k])
    F = np.zeros((n_y, n_y))
    for k in flex:
        F += np.outer(C_out[:, k], B_in[k]) / om[k] ** 2
    cond = np.linalg.cond(R)
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(
            "the rigid-body gain sum_r c_r b_r must be invertible (n_rigid >= n_u with "
            f"independent mode shapes); got condition number {cond:.3g} for rigid={idx}"
        )
    Rinv = np.linalg.inv(R)
    return -Rinv @ F @ Rinv


# ---------------------------------------------------------------------------
# 2x2 flexible-beam example of section 6
# ---------------------------------------------------------------------------

_BETA_L_FREE_FREE = (4.730040744862704, 7.853204624095838)


def _free_free_shape(n: int, xi: np.ndarray) -> np.ndarray:
    """Free-free Euler-Bernoulli mode n (0-based) at xi = x / L in [0, 1], mean square 1."""
    bl = _BETA_L_FREE_FREE[n]
    sig = (np.cosh(bl) - np.cos(bl)) / (np.sinh(bl) - np.sin(bl))
    z = bl * np.asarray(xi, dtype=float)
    return np.cosh(z) + np.cos(z) - sig * (np.sinh(z) + np.sin(z))


@dataclass(frozen=True)
class ModalBeamParameters:
    r"""Physical parameters of the 2x2 beam example (SI units).

    The numbers not in the paper (section 6.1 gives only the beam dimensions, the
    sensors and actuators, and a stroke of about 1 mm) are ours; each is chosen to
    resemble the setup:

    * ``mass = 0.2`` kg: the steel beam (0.5 x 0.02 x 0.002 m, 7850 kg/m^3 -> 0.157 kg)
      plus coil holders and sensor targets.
    * ``inertia = 4.2e-3`` kg m^2 about the centre of mass: :math:`m L^2 / 12` of a
      0.5 m beam of 0.2 kg.
    * ``com_offset = 8e-3`` m: the beam (and its centre of mass) sits 8 mm off the
      point about which the static decoupling of inputs and outputs is made. This
      couples translation and rotation in the rigid-body mass matrix (off-diagonal
      ``m d``) and makes every flexible mode shape excite both outputs.
    * Suspension: ``k_y = 70`` N/m, ``k_rz = 2.5`` N m/rad, small cross stiffness
      ``k_yrz = 0.05`` N (leaf-spring asymmetry): rigid-body modes near 3 and 4 Hz,
      damping ratio ``zeta_rigid = 0.03``.
    * Flexible modes: the first two free-free bending modes, ``flex_hz = (35, 100)``
      (the bare beam has 41.5 and 114 Hz; the added masses lower them), damping
      ``zeta_flex = 0.01``. Mode shapes are the Euler-Bernoulli free-free shapes,
      mass-normalised with the total moving mass, evaluated at the actuators
      (``x = +-actuator_arm``) and sensors (``x = +-sensor_arm``).
    """

    mass: float = 0.2
    inertia: float = 4.2e-3
    length: float = 0.5
    com_offset: float = 8e-3
    k_y: float = 70.0
    k_rz: float = 2.5
    k_yrz: float = 0.05
    zeta_rigid: float = 0.03
    flex_hz: tuple[float, ...] = (35.0, 100.0)
    zeta_flex: float = 0.01
    actuator_arm: float = 0.2
    sensor_arm: float = 0.225


@dataclass(frozen=True)
class BeamModel:
    """The 2x2 (F_y, T_z) -> (y, R_z) beam model and its derived data.

    Attributes
    ----------
    params : ModalBeamParameters
    Ts : float
        Controller sampling time used for ``G_d``.
    M, C, K : ndarray, shape (2, 2)
        Rigid-body mass, damping and stiffness matrices at the decoupling point
        (generalised coordinates ``(y, R_z)``); :math:`G_r^{-1}(s) = M s^2 + C s + K`.
    omegas, zetas : ndarray, shape (n_modes,)
        Modal data of eq. (32), rigid-body modes first.
    b : ndarray, shape (n_modes, 2)
    c : ndarray, shape (2, n_modes)
    rigid : tuple of int
        Indices of the rigid-body modes in the modal data.
    D : ndarray, shape (2, 2)
        Compliance of the flexible modes, eq. (36).
    G_c : control.StateSpace
        Continuous full model (rigid-body plus flexible modes), used to produce data.
    G_r : control.StateSpace
        Continuous rigid-body part (with coupling).
    G_d : control.StateSpace
        Discrete (dt = Ts, ZOH) *diagonal* rigid-body model ``diag(1 / (M_ii s^2))``
        (mass lines only: no suspension, no coupling, no flexible modes): the model used
        for feedback design and for learning, as in the paper (Fig. 9). Its mismatch with
        ``G_c`` (suspension, coupling, flexibility) is what learning has to cope with.
    """

    params: ModalBeamParameters
    Ts: float
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    omegas: np.ndarray
    zetas: np.ndarray
    b: np.ndarray
    c: np.ndarray
    rigid: tuple[int, ...]
    D: np.ndarray
    G_c: control.StateSpace
    G_r: control.StateSpace
    G_d: control.StateSpace
    input_names: tuple[str, ...] = ("F_y", "T_z")
    output_names: tuple[str, ...] = ("y", "rz")
    input_units: tuple[str, ...] = ("N", "N m")
    output_units: tuple[str, ...] = ("m", "rad")

    @property
    def flexible_hz(self) -> np.ndarray:
        """Natural frequencies of the flexible modes in Hz."""
        flex = [k for k in range(self.omegas.size) if k not in self.rigid]
        return self.omegas[flex] / (2.0 * np.pi)

    @property
    def rigid_hz(self) -> np.ndarray:
        """Natural frequencies of the rigid-body (suspension) modes in Hz."""
        return self.omegas[list(self.rigid)] / (2.0 * np.pi)

    def physical_parameters(self) -> dict[int, np.ndarray]:
        """Physical feedforward matrices by derivative order, eq. (37):
        ``{0: K, 1: C, 2: M, 4: D}`` (Theta_p, Theta_v, Theta_a, Theta_s)."""
        return {0: self.K.copy(), 1: self.C.copy(), 2: self.M.copy(), 4: self.D.copy()}


def rigid_body_model(
    masses: Sequence[float],
    dampings: Sequence[float] | None = None,
    stiffnesses: Sequence[float] | None = None,
    Ts: float | None = None,
) -> control.StateSpace:
    """Diagonal rigid-body model ``diag(1 / (m_i s^2 + c_i s + k_i))``.

    Parameters
    ----------
    masses : sequence of float
        Mass (or inertia) per axis, > 0.
    dampings, stiffnesses : sequence of float, optional
        Per-axis damping and stiffness (>= 0); default 0 (pure double integrators).
    Ts : float, optional
        If given, the model is discretised with a zero-order hold at ``Ts`` (dt = Ts).

    Returns
    -------
    control.StateSpace
        State ``[q_1, dq_1, q_2, dq_2, ...]``, continuous or discrete (ZOH).
    """
    import control

    ms = check_finite_array("masses", masses, ndim=1)
    n = ms.size
    if n == 0:
        raise ValueError("masses must hold at least one axis; got an empty sequence")
    cs = np.zeros(n) if dampings is None else check_finite_array("dampings", dampings, ndim=1)
    ks = np.zeros(n) if stiffnesses is None else check_finite_array("stiffnesses", stiffnesses, ndim=1)
    for name, arr in (("dampings", cs), ("stiffnesses", ks)):
        if arr.shape != ms.shape:
            raise ValueError(f"{name} must have the same length as masses ({n}); got length {arr.size}")
    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, n))
    C = np.zeros((n, 2 * n))
    for i in range(n):
        m = check_positive(f"masses[{i}]", ms[i])
        c = check_nonnegative(f"dampings[{i}]", cs[i])
        k = check_nonnegative(f"stiffnesses[{i}]", ks[i])
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -k / m
        A[2 * i + 1, 2 * i + 1] = -c / m
        B[2 * i + 1, i] = 1.0 / m
        C[i, 2 * i] = 1.0
    sys = control.ss(A, B, C, np.zeros((n, n)))
    if Ts is None:
        return sys
    Ts = check_positive("Ts", Ts)
    return control.c2d(sys, Ts, method="zoh")


def beam_model(Ts: float = CONTROL_TS, params: ModalBeamParameters | None = None) -> BeamModel:
    r"""2x2 flexible-beam model resembling the paper's setup (section 6.1, Fig. 8-9).

    Inputs ``(F_y [N], T_z [N m])`` and outputs ``(y [m], R_z [rad])`` after static
    decoupling about a point that is ``com_offset`` away from the centre of mass.

    Rigid body: with generalised coordinates ``q = (y, R_z)`` at the decoupling point the
    mass matrix is ``M = [[m, m d], [m d, J + m d^2]]``, the suspension stiffness ``K``
    (with a small cross term), and modal damping ``zeta_rigid``. The generalised
    eigenvectors of ``(K, M)`` (mass-normalised) give the rigid-body mode shapes
    ``c_k = phi_k``, ``b_k = phi_k^T`` of eq. (32), so that
    :math:`G_r(s) = (M s^2 + C s + K)^{-1}` exactly, with coupling from ``m d``.

    Flexible: the first two free-free bending modes at ``flex_hz``, shapes evaluated at
    the actuators and sensors (not exactly collocated) and transformed by the static
    decoupling ``F_y = f_1 + f_2``, ``T_z = a (f_2 - f_1)``, ``y = (y_1 + y_2) / 2``,
    ``R_z = (y_2 - y_1) / (2 s)``; both modes couple both axes because of the offset.

    Parameters
    ----------
    Ts : float, default 1/128
        Sampling time of the discrete diagonal rigid-body model ``G_d``.
    params : ModalBeamParameters, optional
        Physical parameters; defaults as documented in :class:`ModalBeamParameters`.

    Returns
    -------
    BeamModel
    """
    Ts = check_positive("Ts", Ts)
    p = ModalBeamParameters() if params is None else params
    v = _checked_beam_parameters(p)
    m, d, L, zr = v["mass"], v["com_offset"], v["length"], v["zeta_rigid"]
    flex_hz = v["flex_hz"]
    M = np.array([[m, m * d], [m * d, v["inertia"] + m * d * d]])
    K = np.array([[v["k_y"], v["k_yrz"]], [v["k_yrz"], v["k_rz"]]])
    if np.min(np.linalg.eigvalsh(K)) < 0:
        raise ValueError(
            "the suspension stiffness matrix [[k_y, k_yrz], [k_yrz, k_rz]] must be positive "
            f"semi-definite; got k_y={v['k_y']}, k_rz={v['k_rz']}, k_yrz={v['k_yrz']}"
        )
    import scipy.linalg  # imported where used (start-up time)

    lam, phi = scipy.linalg.eigh(K, M)  # phi^T M phi = I
    w_r = np.sqrt(np.clip(lam, 0.0, None))
    C = M @ phi @ np.diag(2.0 * zr * w_r) @ phi.T @ M
    b_f, c_f = _flexible_mode_gains(flex_hz.size, m, d, L, v["actuator_arm"], v["sensor_arm"])
    omegas = np.concatenate([w_r, 2.0 * np.pi * flex_hz])
    zetas = np.concatenate([np.full(2, zr), np.full(flex_hz.size, v["zeta_flex"])])
    b = np.vstack([phi.T, b_f])
    c = np.hstack([phi, c_f.T])
    rigid = (0, 1)
    G_c = modal_model(omegas, zetas, b, c)
    G_r = modal_model(w_r, np.full(2, zr), phi.T, phi)
    D = compliance(omegas, b, c, rigid)
    G_d = rigid_body_model(np.diag(M), Ts=Ts)
    return BeamModel(
        params=p, Ts=Ts, M=M, C=C, K=K, omegas=omegas, zetas=zetas, b=b, c=c,
        rigid=rigid, D=D, G_c=G_c, G_r=G_r, G_d=G_d,
    )


def _checked_beam_parameters(p: ModalBeamParameters) -> dict[str, Any]:
    """The fields of ``p`` as floats (``flex_hz`` an array), each checked; the arms and the
    centre-of-mass offset must keep actuators and sensors on the beam."""
    m = check_positive("params.mass", p.mass)
    J = check_positive("params.inertia", p.inertia)
    L = check_positive("params.length", p.length)
    d = float(p.com_offset)
    if not np.isfinite(d) or abs(d) >= L / 2:
        raise ValueError(f"params.com_offset must be finite with |d| < length/2 = {L / 2}; got {d!r}")
    out: dict[str, Any] = {
        "mass": m, "inertia": J, "length": L, "com_offset": d,
        "k_y": check_nonnegative("params.k_y", p.k_y), "k_rz": check_nonnegative("params.k_rz", p.k_rz),
        "k_yrz": float(p.k_yrz),
        "zeta_rigid": check_nonnegative("params.zeta_rigid", p.zeta_rigid),
        "zeta_flex": check_nonnegative("params.zeta_flex", p.zeta_flex),
        "actuator_arm": check_positive("params.actuator_arm", p.actuator_arm),
        "sensor_arm": check_positive("params.sensor_arm", p.sensor_arm),
    }
    flex_hz = check_finite_array("params.flex_hz", p.flex_hz, ndim=1)
    if flex_hz.size > len(_BETA_L_FREE_FREE):
        raise ValueError(
            f"params.flex_hz may hold at most {len(_BETA_L_FREE_FREE)} modes; got {flex_hz.size}"
        )
    for i, f in enumerate(flex_hz):
        check_positive(f"params.flex_hz[{i}]", f)
    out["flex_hz"] = flex_hz
    for name in ("actuator_arm", "sensor_arm"):
        arm = out[name]
        if arm + abs(d) > L / 2:
            raise ValueError(
                f"params.{name} must lie on the beam (arm + |com_offset| <= length/2 = {L / 2}); "
                f"got {name}={arm!r}, com_offset={d!r}"
            )
    return out


def _flexible_mode_gains(n_modes: int, m: float, d: float, L: float, a: float,
                         s_arm: float) -> tuple[np.ndarray, np.ndarray]:
    """Input rows b_k and output columns c_k (eq. 32) of the free-free bending modes.

    The shapes (mass-normalised with the moving mass m, beam centre at +d in the
    decoupling frame) are evaluated at the actuators (x = +-a) and sensors (x = +-s_arm)
    and transformed by the static decoupling ``F_y = f_1 + f_2``, ``T_z = a (f_2 - f_1)``,
    ``y = (y_1 + y_2) / 2``, ``R_z = (y_2 - y_1) / (2 s)``. Returns two (n_modes, 2) arrays.
    """

    def shape(n: int, x: float) -> float:
        return float(_free_free_shape(n, (x - d + L / 2) / L)) / np.sqrt(m)

    b_f, c_f = [], []
    for n in range(n_modes):
        b_f.append([(shape(n, -a) + shape(n, a)) / 2.0, (shape(n, a) - shape(n, -a)) / (2.0 * a)])
        c_f.append([(shape(n, -s_arm) + shape(n, s_arm)) / 2.0,
                    (shape(n, s_arm) - shape(n, -s_arm)) / (2.0 * s_arm)])
    return np.array(b_f).reshape(-1, 2), np.array(c_f).reshape(-1, 2)
