"""MuJoCo's own linearisation of the beam model at rest.

Two views of the same MuJoCo model, both about the rest state (``qpos0``, zero velocity,
zero control):

* :func:`linearize` -- the *discrete-time* transition of one physics step, the model's
  integrator included as the emulator runs it: :func:`mujoco.mjd_transitionFD` for the Euler
  family, RK4's closed-form step of the continuous linearisation for RK4 (which
  ``mjd_transitionFD`` refuses):
  ``x[k+1] = A x[k] + B u[k]``, ``s[k] = C x[k] + D u[k]`` with the state
  ``x = (dqpos, qvel)`` and ``s = sensordata``.
* :func:`continuous_linearization` -- the continuous-time ODE from the joint-space mass
  matrix (:func:`mujoco.mj_fullM`) and finite-difference stiffness and damping matrices,
  independent of the integrator; :func:`undamped_modes` solves its undamped eigenproblem.

The outputs are the y displacements of the five sensor sites (m), the inputs the three
actuator forces (N). :func:`mujoco_frf` evaluates the frequency response.

Run ``python -m hil.linear.mujoco_model`` to print the frequency comparison table of the README
(MuJoCo vs the Euler-Bernoulli finite-element model of :mod:`hil.models.flexible_beam.beam_linear`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import control
import mujoco
import numpy as np
import scipy.linalg

from sdff._validation import check_finite_array, check_positive

from hil.models.flexible_beam.beam_mjcf import sensor_y_indices

__all__ = [
    "Linearization",
    "rest_data",
    "mass_matrix",
    "stiffness_matrix",
    "damping_matrix",
    "undamped_modes",
    "highest_frequency",
    "linearize",
    "rk4_transition",
    "continuous_linearization",
    "state_space",
    "modal_frequencies",
    "static_gain",
    "mujoco_frf",
]

_KINDS = ("discrete", "continuous")


@dataclass(frozen=True)
class Linearization:
    """A linear state-space model extracted from MuJoCo.

    Attributes
    ----------
    A, B, C, D : ndarray
        State-space matrices; state ``(dqpos, qvel)`` (2 nv), inputs the actuator forces
        (nu), outputs the y displacements of the sensors s1..s5.
    dt : float or None
        Sampling time (the physics timestep) for a discrete model, None if continuous.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None

    def to_ss(self) -> control.StateSpace:
        """The model as a python-control ``StateSpace`` (``dt=0`` when continuous)."""
        sys_ = control.ss(self.A, self.B, self.C, self.D, 0 if self.dt is None else self.dt)
        sys_.input_labels = [f"u{j + 1}" for j in range(self.B.shape[1])]
        sys_.output_labels = [f"s{i + 1}" for i in range(self.C.shape[0])]
        return sys_


def _check_model(model: Any) -> mujoco.MjModel:
    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"model must be a mujoco.MjModel; got model={model!r}")
    if model.nq != model.nv:
        raise ValueError(
            "model must have only hinge/slide joints (nq == nv); "
            f"got nq={model.nq}, nv={model.nv}"
        )
    return model


def _check_eps(eps: Any) -> float:
    return check_positive("eps", eps)


def rest_data(model: mujoco.MjModel) -> mujoco.MjData:
    """A fresh ``MjData`` at the rest state (``qpos0``, zero velocity and control), forward-evaluated.

    Parameters
    ----------
    model : mujoco.MjModel

    Returns
    -------
    mujoco.MjData
    """
    m = _check_model(model)
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    return d


def mass_matrix(model: mujoco.MjModel) -> np.ndarray:
    """Dense joint-space mass matrix at rest (:func:`mujoco.mj_fullM`).

    Parameters
    ----------
    model : mujoco.MjModel

    Returns
    -------
    ndarray, shape (nv, nv)
    """
    d = rest_data(model)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, d, M)
    return M


def _generalized_force(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """Smooth joint-space force that drives the acceleration: passive - bias."""
    mujoco.mj_forward(m, d)
    return d.qfrc_passive - d.qfrc_bias


def stiffness_matrix(model: mujoco.MjModel, *, eps: float = 1e-6) -> np.ndarray:
    """Joint-space stiffness ``K = -d(qfrc_passive - qfrc_bias)/dqpos`` at rest.

    Centred finite differences; the joint springs are linear, so this is exact up to the
    (small) geometric nonlinearity of the chain.

    Parameters
    ----------
    model : mujoco.MjModel
    eps : float, optional
        Position perturbation (rad or m), > 0.

    Returns
    -------
    ndarray, shape (nv, nv)
    """
    eps = _check_eps(eps)
    d = rest_data(model)
    q0 = d.qpos.copy()
    K = np.zeros((model.nv, model.nv))
    for j in range(model.nv):
        d.qpos[:] = q0
        d.qpos[j] += eps
        fp = _generalized_force(model, d)
        d.qpos[:] = q0
        d.qpos[j] -= eps
        fm = _generalized_force(model, d)
        K[:, j] = -(fp - fm) / (2.0 * eps)
    return 0.5 * (K + K.T)


def damping_matrix(model: mujoco.MjModel, *, eps: float = 1e-6) -> np.ndarray:
    """Joint-space damping ``-d(qfrc_passive - qfrc_bias)/dqvel`` at rest.

    Parameters
    ----------
    model : mujoco.MjModel
    eps : float, optional
        Velocity perturbation, > 0.

    Returns
    -------
    ndarray, shape (nv, nv)
    """
    eps = _check_eps(eps)
    d = rest_data(model)
    Dm = np.zeros((model.nv, model.nv))
    for j in range(model.nv):
        d.qvel[:] = 0.0
        d.qvel[j] = eps
        fp = _generalized_force(model, d)
        d.qvel[j] = -eps
        fm = _generalized_force(model, d)
        Dm[:, j] = -(fp - fm) / (2.0 * eps)
    return Dm


def undamped_modes(model: mujoco.MjModel, *, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies and modes from ``K phi = omega^2 M phi``.

    Parameters
    ----------
    model : mujoco.MjModel
    eps : float, optional
        Finite-difference step of :func:`stiffness_matrix`.

    Returns
    -------
    omegas : ndarray, shape (nv,)
        Ascending, rad/s (rigid-body modes of a free model give ~0).
    modes : ndarray, shape (nv, nv)
        Mass-normalised joint-space mode shapes (columns).
    """
    M = mass_matrix(model)
    K = stiffness_matrix(model, eps=eps)
    w2, phi = scipy.linalg.eigh(K, M)
    return np.sqrt(np.clip(w2, 0.0, None)), phi


def highest_frequency(model: mujoco.MjModel) -> float:
    """Highest undamped natural frequency of the model, rad/s.

    ``highest_frequency(model) * model.opt.timestep`` must stay well below 2 (the
    stability limit of the semi-implicit Euler update of the springs) for the emulator to
    be stable and accurate.

    Parameters
    ----------
    model : mujoco.MjModel

    Returns
    -------
    float
    """
    return float(undamped_modes(model)[0][-1])


def _sensor_rows(model: mujoco.MjModel) -> np.ndarray:
    return sensor_y_indices(model)


def linearize(
    model: mujoco.MjModel, *, eps: float = 1e-6, centered: bool = True, sensor_rows: Sequence[int] | None = None
) -> Linearization:
    r"""Discrete-time linearisation of one physics step at rest, for any integrator (RK4 included).

    For ``Euler``, ``implicit`` and ``implicitfast``: :func:`mujoco.mjd_transitionFD` (finite
    differences of one physics step, the integrator included). For RK4, which that function
    refuses: RK4's one-step transition of the continuous linearisation
    (:func:`continuous_linearization`: mass matrix, finite-difference stiffness and damping), in
    closed form (:func:`rk4_transition`). RK4 applied to the beam's equations is RK4 applied to
    their linearisation up to the (second-order) geometric nonlinearity, so the two agree with
    finite differences of one RK4 physics step (the tests compare them to 1e-9). The state is
    ``(qpos - qpos0, qvel)`` in both cases.

    Parameters
    ----------
    model : mujoco.MjModel
        A beam model (:func:`hil.models.flexible_beam.beam_mjcf.load_model`) or any model with hinge/slide
        joints only.
    eps : float, optional
        Finite-difference step, > 0.
    centered : bool, optional
        Centred differences (``flg_centered`` of mjd_transitionFD; the RK4 route is always centred).
    sensor_rows : sequence of int, optional
        Rows of ``sensordata`` the outputs are (a machine's ``Machine.sensor_indices(model)``);
        default the beam's y displacements of s1..s5.

    Returns
    -------
    Linearization
        ``dt = model.opt.timestep``; C, D restricted to the y displacements of s1..s5.
    """
    m = _check_model(model)
    eps = _check_eps(eps)
    dt = float(m.opt.timestep)
    if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        if m.na:
            raise ValueError(f"model must have no actuator activations for the RK4 route; got na={m.na}")
        c = continuous_linearization(m, eps=eps, sensor_rows=sensor_rows)
        A, B = rk4_transition(c.A, c.B, dt)
        return Linearization(A=A, B=B, C=c.C, D=c.D, dt=dt)
    d = rest_data(m)
    nx = 2 * m.nv + m.na
    A = np.zeros((nx, nx))
    B = np.zeros((nx, m.nu))
    C = np.zeros((m.nsensordata, nx))
    D = np.zeros((m.nsensordata, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, bool(centered), A, B, C, D)
    rows = _sensor_rows(m) if sensor_rows is None else np.asarray(sensor_rows, dtype=int)
    return Linearization(A=A, B=B, C=C[rows], D=D[rows], dt=dt)


def rk4_transition(A_c: np.ndarray, B_c: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    r"""RK4's one-step transition of the linear ODE :math:`\dot x = A_c x + B_c u` with u held over the step.

    .. math::
        A = \sum_{k=0}^{4} \frac{(h A_c)^k}{k!}, \qquad
        B = h \sum_{k=0}^{3} \frac{(h A_c)^k}{(k + 1)!} B_c

    (the Taylor polynomial of the exact ZOH transition to fourth order): the closed form of
    which :func:`linearize` builds an RK4 model's transition.

    Parameters
    ----------
    A_c, B_c : ndarray
        Continuous-time matrices (:func:`continuous_linearization`).
    h : float
        The step, s (> 0).

    Returns
    -------
    A, B : ndarray
    """
    h = check_positive("h", h)
    A_c = check_finite_array("A_c", A_c, ndim=2)
    B_c = check_finite_array("B_c", B_c, ndim=2)
    n = A_c.shape[0]
    if A_c.shape != (n, n) or B_c.shape[0] != n:
        raise ValueError(f"A_c must be square and B_c have as many rows; got A_c {A_c.shape}, B_c {B_c.shape}")
    hA = h * A_c
    P = np.eye(n)
    A = np.eye(n)
    Bsum = np.eye(n)
    fact = 1.0
    for k in range(1, 5):
        P = P @ hA
        fact *= k
        A = A + P / fact
        if k <= 3:
            Bsum = Bsum + P / (fact * (k + 1))
    return A, h * Bsum @ B_c


def continuous_linearization(model: mujoco.MjModel, *, eps: float = 1e-6,
                             sensor_rows: Sequence[int] | None = None) -> Linearization:
    r"""Continuous-time linearisation at rest, independent of the integrator.

    .. math::
        \dot x = \begin{bmatrix} 0 & I \\ -M^{-1}K & -M^{-1}D_m \end{bmatrix} x
                 + \begin{bmatrix} 0 \\ M^{-1} B_q \end{bmatrix} u, \qquad
        y = \begin{bmatrix} S_q & 0 \end{bmatrix} x,

    with M from :func:`mass_matrix`, K and D_m from :func:`stiffness_matrix` and
    :func:`damping_matrix`, :math:`B_q` the generalised actuator forces of unit controls
    and :math:`S_q` the finite-difference derivative of the sensor y readings.

    Parameters
    ----------
    model : mujoco.MjModel
    eps : float, optional
    sensor_rows : sequence of int, optional
        The ``sensordata`` indices of the outputs (a machine's ``Machine.sensor_indices``);
        default the beam's y displacements of s1..s5.

    Returns
    -------
    Linearization
        ``dt = None``.
    """
    m = _check_model(model)
    eps = _check_eps(eps)
    nv = m.nv
    M = mass_matrix(m)
    K = stiffness_matrix(m, eps=eps)
    Dm = damping_matrix(m, eps=eps)
    d = rest_data(m)
    Bq = np.zeros((nv, m.nu))
    for j in range(m.nu):
        d.ctrl[:] = 0.0
        d.ctrl[j] = 1.0
        mujoco.mj_forward(m, d)
        Bq[:, j] = d.qfrc_actuator
    d.ctrl[:] = 0.0
    rows = _sensor_rows(m) if sensor_rows is None else np.asarray(sensor_rows, dtype=int)
    Sq = np.zeros((rows.size, nv))
    for j in range(nv):
        d.qpos[:] = m.qpos0
        d.qpos[j] += eps
        mujoco.mj_forward(m, d)
        sp = d.sensordata[rows].copy()
        d.qpos[j] -= 2 * eps
        mujoco.mj_forward(m, d)
        Sq[:, j] = (sp - d.sensordata[rows]) / (2.0 * eps)
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((nv, nv)), np.eye(nv)], [-Minv @ K, -Minv @ Dm]])
    B = np.vstack([np.zeros((nv, m.nu)), Minv @ Bq])
    C = np.hstack([Sq, np.zeros((rows.size, nv))])
    return Linearization(A=A, B=B, C=C, D=np.zeros((rows.size, m.nu)), dt=None)


def _check_kind(kind: str) -> str:
    if kind not in _KINDS:
        raise ValueError(f"kind must be one of {_KINDS}; got kind={kind!r}")
    return kind


def _lin(model: mujoco.MjModel, kind: str) -> Linearization:
    return linearize(model) if _check_kind(kind) == "discrete" else continuous_linearization(model)


def state_space(model: mujoco.MjModel, *, kind: str = "discrete") -> control.StateSpace:
    """MuJoCo linearisation as a python-control model (3 forces [N] -> 5 sensors [m]).

    Parameters
    ----------
    model : mujoco.MjModel
    kind : {"discrete", "continuous"}, optional
        ``"discrete"``: one physics step of the integrator, ``dt = model.opt.timestep``
        (:func:`linearize`). ``"continuous"``: the ODE (:func:`continuous_linearization`).

    Returns
    -------
    control.StateSpace
    """
    return _lin(model, kind).to_ss()


def modal_frequencies(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    r"""Damped modal frequencies and damping ratios from the discrete linearisation.

    Each eigenvalue :math:`\lambda` of the one-step matrix A maps to
    :math:`s = \ln(\lambda)/\Delta t`; each complex pair gives one mode with
    :math:`\omega = |s|` and :math:`\zeta = -\mathrm{Re}\,s / |s|`. Real (overdamped)
    eigenvalues are listed individually with :math:`\zeta = 1`.

    Parameters
    ----------
    model : mujoco.MjModel

    Returns
    -------
    omegas : ndarray
        Ascending, rad/s.
    zetas : ndarray
    """
    lin = linearize(model)
    lam = np.linalg.eigvals(lin.A)
    s = np.log(lam.astype(complex)) / lin.dt
    s = s[s.imag >= -1e-9]
    omegas = np.abs(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        zetas = np.where(omegas > 0, -s.real / np.where(omegas > 0, omegas, 1.0), 1.0)
    zetas = np.where(np.abs(s.imag) <= 1e-9, 1.0, zetas)
    order = np.argsort(omegas)
    return omegas[order], zetas[order]


def static_gain(model: mujoco.MjModel) -> np.ndarray:
    """Static response (5 sensors x 3 actuators, m/N) of the discrete linearisation.

    ``C (I - A)^{-1} B + D``; equals ``S_q K^{-1} B_q`` of the continuous model.

    Parameters
    ----------
    model : mujoco.MjModel

    Returns
    -------
    ndarray, shape (5, nu)
    """
    lin = linearize(model)
    n = lin.A.shape[0]
    return lin.C @ np.linalg.solve(np.eye(n) - lin.A, lin.B) + lin.D


def mujoco_frf(
    model: mujoco.MjModel, freqs_hz: Sequence[float] | np.ndarray, *, kind: str = "discrete"
) -> np.ndarray:
    """Frequency response of the MuJoCo linearisation.

    Parameters
    ----------
    model : mujoco.MjModel
    freqs_hz : array_like, shape (n_f,)
        Frequencies, Hz (>= 0; below the Nyquist frequency of the physics step when
        ``kind="discrete"``).
    kind : {"discrete", "continuous"}, optional
        ``"discrete"`` evaluates ``G(exp(j 2 pi f dt))`` of :func:`linearize` (what the
        emulator produces with a control held over each physics step); ``"continuous"``
        evaluates ``G(j 2 pi f)`` of :func:`continuous_linearization`.

    Returns
    -------
    ndarray, complex, shape (n_f, 5, nu)
        Sensor displacement per actuator force, m/N.
    """
    f = check_finite_array("freqs_hz", freqs_hz, ndim=1)
    if np.any(f < 0):
        raise ValueError(f"freqs_hz must be >= 0; got min(freqs_hz)={float(f.min())!r}")
    lin = _lin(model, kind)
    if lin.dt is not None:
        nyq = 0.5 / lin.dt
        if np.any(f >= nyq):
            raise ValueError(
                f"freqs_hz must be below the physics Nyquist frequency {nyq!r} Hz; "
                f"got max(freqs_hz)={float(f.max())!r}"
            )
        z = np.exp(2j * np.pi * f * lin.dt)
    else:
        z = 2j * np.pi * f
    n = lin.A.shape[0]
    out = np.empty((f.size, lin.C.shape[0], lin.B.shape[1]), dtype=complex)
    eye = np.eye(n)
    for k, zk in enumerate(z):
        out[k] = lin.C @ np.linalg.solve(zk * eye - lin.A, lin.B) + lin.D
    return out
