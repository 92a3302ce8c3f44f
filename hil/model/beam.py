"""Physical parameters of the emulated flexible-beam setup and its MJCF model.

The setup of the paper's section 6.1 (Fig. 8): a steel beam of 500 x 20 x 2 mm, suspended
at its centre by a leaf spring that leaves two soft degrees of freedom (translation y and
rotation R_z), driven by three current-driven voice coils and measured by five contactless
displacement sensors. Numbers that the paper does not give are chosen here and documented
in :class:`BeamParameters` and ``models/flexible_beam/README.md``.

Coordinates: the beam axis is x (x = 0 at the geometric centre of the beam, ends at
x = +-L/2), the beam moves in y (the 2 mm thickness direction, the bending direction) and
rotates about z; gravity acts along -z, in which the beam cannot move, so it does not change
the suspension equilibrium. A point at x moves by ``y + x * R_z`` for a rigid motion.

MuJoCo discretisation (a Hencky bar chain): the beam is cut into ``n_segments`` equal rigid
box segments of length ``l = L / n_segments``; adjacent segments are connected by a hinge
about z at their common end with rotational stiffness ``EI / l`` (the bending stiffness of
the length ``l`` that the hinge represents: half a segment either side). The two end
segments are full length: at a free end the bending moment and the curvature vanish, so a
rigid end segment is the right approximation there (end half-segments, the other common
layout, give about the same accuracy per body). The segment containing the
suspension centre is the root body; it carries the suspension slide (y) and hinge (R_z)
joints, with the leaf-spring stiffness and damping, and the chain branches outwards from
it to both ends. Voice-coil moving masses are welded at the actuator positions: a coil geom
and site on the segment that carries it, with the coil's mass and rotary inertia merged
into that segment's ``<inertial>`` (a separate joint-less body would add a body to every
step for no change in the physics).

Run ``python -m hil.model.beam`` to print the parameter table, ``python -m hil.model.beam --write DIR``
to regenerate ``beam.xml`` and ``scene.xml`` (the committed files live in
``models/flexible_beam``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sdff._validation import (
    check_finite_array,
    check_int,
    check_integer_ratio,
    check_nonnegative,
    check_positive,
)

__all__ = [
    "IO_TICK",
    "INTEGRATORS",
    "BeamParameters",
    "decoupling_matrices",
    "suspension_frequencies",
    "generate_mjcf",
    "generate_scene_mjcf",
    "write_model_files",
    "default_model_path",
    "load_model",
    "sensor_y_indices",
    "parameter_table",
]

#: The I/O tick of the emulated real-time controller (1024 Hz); the physics timestep must
#: divide it exactly.
IO_TICK: float = 1.0 / 1024.0

#: MuJoCo integrators accepted by :class:`BeamParameters` (MJCF spelling); the linearisation
#: of :mod:`hil.linear.mujoco_model` takes each of them (RK4 through its closed-form step).
INTEGRATORS: tuple[str, ...] = ("Euler", "implicit", "implicitfast", "RK4")

_MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "flexible_beam"  # package data (models/ links here)


def _tuple_of(name: str, value: Any, length: int) -> tuple[float, ...]:
    arr = check_finite_array(name, value, ndim=1)
    if arr.size != length:
        raise ValueError(
            f"{name} must hold exactly {length} values; got {name}={tuple(value)!r} "
            f"({arr.size} values)"
        )
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class BeamParameters:
    """Physical parameters of the flexible-beam setup, SI units throughout.

    The defaults describe the emulated machine *as built*: nominal (drawing) positions plus
    small documented build offsets and unequal coil masses, which give the residual MIMO
    coupling a real machine has after geometric decoupling (:func:`decoupling_matrices`
    uses the nominal positions only). :meth:`symmetric` gives the ideal, perfectly
    symmetric variant.

    Parameters
    ----------
    length : float
        Beam length L along x, m. Default 0.5 (paper, Fig. 8).
    width : float
        Beam width b along z, m. Default 0.02 (paper).
    thickness : float
        Beam thickness h along y (the bending direction), m. Default 0.002 (paper).
    youngs_modulus : float
        Young's modulus E, Pa. Default 210e9 (structural steel).
    density : float
        Mass density rho, kg/m^3. Default 7850 (steel).
    n_segments : int
        Number of rigid segments of the MuJoCo bar chain (>= 4). Default 7: the first
        three bending modes (with the coil masses, suspended or free-free) are within
        0.6 % of the Euler-Bernoulli finite-element model, the static and low-frequency
        response within 1.5 %, and the stiffest chain mode stays at omega_max * dt ~ 1.78
        for dt = 1/2048 s, inside RK4's stability limit 2.83 (README). An odd count puts a rigid centre segment under the
        leaf-spring clamp.
    kelvin_voigt_time : float
        Structural (Kelvin-Voigt) damping time tau, s: the hinge damping is
        ``tau * EI / l``, i.e. stiffness-proportional damping with modal damping ratio
        ``zeta = tau * omega / 2``. Default 8e-5 s gives zeta ~ 1 % for the first bending
        mode (~ 40 Hz).
    suspension_x_offset : float
        As-built x position of the leaf-spring (suspension) centre relative to the beam's
        geometric centre (its nominal position), m. Default +4e-3 (clamp mounted 4 mm off
        centre).
    suspension_stiffness_y : float
        Leaf-spring translational stiffness k_y along y, N/m. Default 70: with the moving
        mass 0.195 kg the translation mode is ~ 3.0 Hz, and +-1 mm stroke needs only
        +-0.07 N.
    suspension_stiffness_rz : float
        Leaf-spring rotational stiffness k_rz about z, N m/rad. Default 4.0: with the
        inertia ~ 4.2e-3 kg m^2 the rotation mode is ~ 4.9 Hz.
    suspension_damping_y : float
        Leaf-spring translational damping c_y, N s/m. Default 0.15 (zeta ~ 2 %).
    suspension_damping_rz : float
        Leaf-spring rotational damping c_rz, N m s/rad. Default 5e-3 (zeta ~ 2 %).
    end_stop_y : float or None
        Hard end stop of the suspension translation, +-m (MuJoCo joint limit), or None for
        no stop. Default 1.5e-3 (usable stroke +-1 mm plus margin).
    end_stop_rz : float or None
        Hard end stop of the suspension rotation, +-rad, or None. Default 6e-3
        (1.5 mm at the beam ends).
    actuator_x_nominal : tuple of 3 float
        Nominal (drawing) x positions of the voice coils u1, u2, u3, m.
        Default (-0.1875, 0.1875, 0.0): u1, u2 at 3L/8 from the centre, u3 at the
        centre.
    actuator_x_offset : tuple of 3 float
        As-built minus nominal actuator positions, m. Default (-1.5e-3, 1.0e-3, 0.5e-3).
    coil_mass : tuple of 3 float
        Voice-coil moving (coil + mount) masses welded to the beam, kg (>= 0).
        Default (0.0115, 0.0140, 0.0120): u2's mount carries a heavier cable clamp.
    coil_radius : float
        Coil radius, m; the coil is a solid cylinder with its axis along y for its rotary
        inertia. Default 9.5e-3 (19 mm diameter coil).
    coil_height : float
        Coil length along its axis (y), m. Default 0.010.
    force_constant : float
        Voice-coil force constant k_f, N/A (force = k_f * current). Default 4.0, typical
        for a 19 mm voice coil.
    current_limit : float
        Current-driver limit, +-A. Default 1.5, so the force limit is +-6 N per actuator.
    sensor_x_nominal : tuple of 5 float
        Nominal x positions of the displacement sensors s1..s5, m.
        Default (-0.24, -0.125, 0.0, 0.125, 0.24).
    sensor_x_offset : tuple of 5 float
        As-built minus nominal sensor positions, m.
        Default (-1.0e-3, 0.5e-3, 0.0, -0.5e-3, 1.5e-3).
    mimo_actuators : tuple of 2 int
        Zero-based indices of the actuators used as MIMO inputs (u1, u2). Default (0, 1).
    mimo_sensors : tuple of 2 int
        Zero-based indices of the sensors used as MIMO outputs (y1, y2). Default (0, 4):
        the outermost sensors s1 and s5.
    timestep : float
        MuJoCo physics timestep, s; must divide the 1024 Hz I/O tick exactly.
        Default 1/2048 (2 substeps per tick): the cheapest setting of the accuracy study
        (``scripts/accuracy_study.py``; README, "Integrator and timestep") whose errors against a
        converged reference stay below 1 % of the ideal-profile residual.
    integrator : str
        MuJoCo integrator, one of :data:`INTEGRATORS`. Default ``"RK4"`` (the accuracy study:
        the semi-implicit Euler family errs first order in the step, by more than the residual
        a campaign reaches).
    gravity : float
        Gravitational acceleration along -z, m/s^2. Default 9.81 (has no effect on the
        in-plane dynamics).

    Raises
    ------
    ValueError, TypeError
        If any value is out of range; the message names the argument, the expectation and
        the value received.
    """

    length: float = 0.5
    width: float = 0.02
    thickness: float = 0.002
    youngs_modulus: float = 210e9
    density: float = 7850.0
    n_segments: int = 7
    kelvin_voigt_time: float = 8.0e-5
    suspension_x_offset: float = 4.0e-3
    suspension_stiffness_y: float = 70.0
    suspension_stiffness_rz: float = 4.0
    suspension_damping_y: float = 0.15
    suspension_damping_rz: float = 5.0e-3
    end_stop_y: float | None = 1.5e-3
    end_stop_rz: float | None = 6.0e-3
    actuator_x_nominal: tuple[float, float, float] = (-0.1875, 0.1875, 0.0)
    actuator_x_offset: tuple[float, float, float] = (-1.5e-3, 1.0e-3, 0.5e-3)
    coil_mass: tuple[float, float, float] = (0.0115, 0.0140, 0.0120)
    coil_radius: float = 9.5e-3
    coil_height: float = 0.010
    force_constant: float = 4.0
    current_limit: float = 1.5
    sensor_x_nominal: tuple[float, float, float, float, float] = (
        -0.24,
        -0.125,
        0.0,
        0.125,
        0.24,
    )
    sensor_x_offset: tuple[float, float, float, float, float] = (
        -1.0e-3,
        0.5e-3,
        0.0,
        -0.5e-3,
        1.5e-3,
    )
    mimo_actuators: tuple[int, int] = (0, 1)
    mimo_sensors: tuple[int, int] = (0, 4)
    timestep: float = 1.0 / 2048.0
    integrator: str = "RK4"
    gravity: float = 9.81

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("length", "width", "thickness", "youngs_modulus", "density",
                     "coil_radius", "coil_height", "force_constant", "current_limit",
                     "timestep"):
            set_(self, name, check_positive(name, getattr(self, name)))
        for name in ("kelvin_voigt_time", "suspension_stiffness_y", "suspension_stiffness_rz",
                     "suspension_damping_y", "suspension_damping_rz", "gravity"):
            set_(self, name, check_nonnegative(name, getattr(self, name)))
        for name in ("end_stop_y", "end_stop_rz"):
            if getattr(self, name) is not None:
                set_(self, name, check_positive(name, getattr(self, name)))
        n = check_int("n_segments", self.n_segments, minimum=4)
        set_(self, "n_segments", n)
        if self.thickness >= self.length or self.width >= self.length:
            raise ValueError(
                "thickness and width must be smaller than length for a beam; got "
                f"length={self.length!r}, width={self.width!r}, thickness={self.thickness!r}"
            )
        set_(self, "suspension_x_offset",
             float(check_finite_array("suspension_x_offset", self.suspension_x_offset, ndim=0)))
        for name, k in (("actuator_x_nominal", 3), ("actuator_x_offset", 3), ("coil_mass", 3),
                        ("sensor_x_nominal", 5), ("sensor_x_offset", 5)):
            set_(self, name, _tuple_of(name, getattr(self, name), k))
        for i, m in enumerate(self.coil_mass):
            check_nonnegative(f"coil_mass[{i}]", m)
        half = 0.5 * self.length
        checks = [("suspension_x", self.suspension_x)]
        checks += [(f"actuator_x[{i}]", x) for i, x in enumerate(self.actuator_x)]
        checks += [(f"sensor_x[{i}]", x) for i, x in enumerate(self.sensor_x)]
        for name, x in checks:
            if not -half <= x <= half:
                raise ValueError(
                    f"{name} (nominal + offset) must lie on the beam, within "
                    f"[-{half!r}, {half!r}] m; got {name}={x!r}"
                )
        if abs(self.suspension_x) >= half:
            raise ValueError(
                f"suspension_x must lie strictly inside the beam (|x| < {half!r}); "
                f"got suspension_x={self.suspension_x!r}"
            )
        for name, count in (("mimo_actuators", 3), ("mimo_sensors", 5)):
            idx = getattr(self, name)
            try:
                idx = tuple(idx)
            except TypeError:
                raise TypeError(
                    f"{name} must be two distinct integer indices in [0, {count - 1}]; "
                    f"got {name}={idx!r}"
                ) from None
            if (
                len(idx) != 2
                or any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) for i in idx)
                or any(not 0 <= int(i) < count for i in idx)
                or int(idx[0]) == int(idx[1])
            ):
                raise ValueError(
                    f"{name} must be two distinct integer indices in [0, {count - 1}]; "
                    f"got {name}={idx!r}"
                )
            set_(self, name, (int(idx[0]), int(idx[1])))
        check_integer_ratio("IO_TICK", IO_TICK, "timestep", self.timestep)
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {INTEGRATORS}; got integrator={self.integrator!r}"
            )

    # ------------------------------------------------------------------ variants
    @classmethod
    def symmetric(cls, **changes: Any) -> "BeamParameters":
        """Perfectly symmetric variant: no build offsets, equal coil masses.

        Parameters
        ----------
        **changes
            Further field overrides, applied after the symmetrisation.

        Returns
        -------
        BeamParameters
            Suspension centre at x = 0, all offsets zero, and every coil mass equal to
            the mean of the default coil masses (0.0125 kg).
        """
        default = cls()
        base = dict(
            suspension_x_offset=0.0,
            actuator_x_offset=(0.0, 0.0, 0.0),
            sensor_x_offset=(0.0,) * 5,
            coil_mass=(float(np.mean(default.coil_mass)),) * 3,
        )
        base.update(changes)
        return cls(**base)

    def replace(self, **changes: Any) -> "BeamParameters":
        """Return a copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            Field names and new values.

        Returns
        -------
        BeamParameters
        """
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ derived
    @property
    def cross_section_area(self) -> float:
        """Cross-section area A = b h, m^2."""
        return self.width * self.thickness

    @property
    def second_moment_of_area(self) -> float:
        """Second moment of area for bending in y, I = b h^3 / 12, m^4."""
        return self.width * self.thickness**3 / 12.0

    @property
    def bending_stiffness(self) -> float:
        """Bending stiffness EI, N m^2."""
        return self.youngs_modulus * self.second_moment_of_area

    @property
    def mass_per_length(self) -> float:
        """Mass per unit length mu = rho A, kg/m."""
        return self.density * self.cross_section_area

    @property
    def beam_mass(self) -> float:
        """Mass of the bare beam, kg."""
        return self.mass_per_length * self.length

    @property
    def segment_length(self) -> float:
        """Length l = L / n_segments of one rigid segment of the MuJoCo chain, m."""
        return self.length / self.n_segments

    @property
    def joint_stiffness(self) -> float:
        """Rotational stiffness EI / l of each bending hinge, N m/rad."""
        return self.bending_stiffness / self.segment_length

    @property
    def joint_damping(self) -> float:
        """Damping tau * EI / l of each bending hinge, N m s/rad."""
        return self.kelvin_voigt_time * self.joint_stiffness

    @property
    def segment_edges(self) -> np.ndarray:
        """x positions of the n_segments + 1 segment ends (beam ends included), m."""
        i = np.arange(self.n_segments + 1)
        return -0.5 * self.length + i * self.segment_length

    @property
    def suspension_x(self) -> float:
        """As-built x position of the suspension centre, m."""
        return 0.0 + self.suspension_x_offset

    @property
    def actuator_x(self) -> tuple[float, float, float]:
        """As-built x positions of the three actuators (nominal + offset), m."""
        return tuple(a + d for a, d in zip(self.actuator_x_nominal, self.actuator_x_offset))

    @property
    def sensor_x(self) -> tuple[float, ...]:
        """As-built x positions of the five sensors (nominal + offset), m."""
        return tuple(a + d for a, d in zip(self.sensor_x_nominal, self.sensor_x_offset))

    @property
    def coil_inertia(self) -> tuple[float, float, float]:
        """Rotary inertia of each coil about its own z axis, m (3 r^2 + h_c^2) / 12, kg m^2."""
        r, hc = self.coil_radius, self.coil_height
        return tuple(m * (3.0 * r * r + hc * hc) / 12.0 for m in self.coil_mass)

    @property
    def force_limit(self) -> float:
        """Actuator force limit k_f * I_max, N (the MuJoCo ctrlrange)."""
        return self.force_constant * self.current_limit

    @property
    def total_mass(self) -> float:
        """Moving mass: beam plus coil masses, kg."""
        return self.beam_mass + float(sum(self.coil_mass))

    @property
    def centre_of_mass_x(self) -> float:
        """x position of the centre of mass of beam plus coils, m."""
        mx = sum(m * x for m, x in zip(self.coil_mass, self.actuator_x))
        return mx / self.total_mass

    def inertia_about(self, x0: float) -> float:
        """Rotational inertia about the z axis through (x0, 0), kg m^2.

        Includes the beam (a box, with its small h^2 cross-section term), the coil point
        masses and the coils' own rotary inertia.

        Parameters
        ----------
        x0 : float
            x position of the axis, m.

        Returns
        -------
        float
        """
        x0 = float(check_finite_array("x0", x0, ndim=0))
        mb = self.beam_mass
        j = mb * (self.length**2 + self.thickness**2) / 12.0 + mb * x0**2
        for m, x, jc in zip(self.coil_mass, self.actuator_x, self.coil_inertia):
            j += m * (x - x0) ** 2 + jc
        return j

    @property
    def substeps_per_tick(self) -> int:
        """Number of physics steps per 1024 Hz I/O tick."""
        return check_integer_ratio("IO_TICK", IO_TICK, "timestep", self.timestep)


# ---------------------------------------------------------------------- geometry helpers
def decoupling_matrices(
    params: BeamParameters, *, reference_x: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    r"""Static geometric decoupling matrices from the nominal geometry.

    With the nominal MIMO actuator positions :math:`a_1, a_2` and sensor positions
    :math:`s_1, s_2` (relative to ``reference_x``), a rigid beam gives

    .. math::
        \begin{bmatrix} F_y \\ T_z \end{bmatrix}
        = \begin{bmatrix} 1 & 1 \\ a_1 & a_2 \end{bmatrix}
          \begin{bmatrix} u_1 \\ u_2 \end{bmatrix}, \qquad
        \begin{bmatrix} y_1 \\ y_2 \end{bmatrix}
        = \begin{bmatrix} 1 & s_1 \\ 1 & s_2 \end{bmatrix}
          \begin{bmatrix} y \\ R_z \end{bmatrix},

    so :math:`T_u` is the inverse of the first matrix and :math:`T_y` of the second; the
    decoupled plant is :math:`G = T_y G_{u \to y} T_u` from :math:`(F_y, T_z)` to
    :math:`(y, R_z)` (paper, Fig. 8(c)).

    Parameters
    ----------
    params : BeamParameters
        Only the *nominal* positions and the MIMO channel indices are used: the as-built
        offsets are unknown to the engineer, which leaves the residual coupling.
    reference_x : float, optional
        x position of the point about which T_z and R_z are defined, m. Default 0.0, the
        nominal suspension centre and centre of mass.

    Returns
    -------
    T_u : ndarray, shape (2, 2)
        Maps (F_y [N], T_z [N m]) to the MIMO actuator forces (u1, u2) [N].
    T_y : ndarray, shape (2, 2)
        Maps the MIMO sensor displacements (y1, y2) [m] to (y [m], R_z [rad]).
    """
    if not isinstance(params, BeamParameters):
        raise TypeError(f"params must be a BeamParameters; got params={params!r}")
    x0 = float(check_finite_array("reference_x", reference_x, ndim=0))
    a = np.array([params.actuator_x_nominal[i] for i in params.mimo_actuators]) - x0
    s = np.array([params.sensor_x_nominal[i] for i in params.mimo_sensors]) - x0
    if math.isclose(a[0], a[1], abs_tol=1e-9) or math.isclose(s[0], s[1], abs_tol=1e-9):
        raise ValueError(
            "the two MIMO actuators and the two MIMO sensors must be at distinct x "
            f"positions; got actuator x={tuple(a + x0)}, sensor x={tuple(s + x0)}"
        )
    T_u = np.linalg.inv(np.array([[1.0, 1.0], [a[0], a[1]]]))
    T_y = np.linalg.inv(np.array([[1.0, s[0]], [1.0, s[1]]]))
    return T_u, T_y


def machine_from_parameters(base: Any, params: BeamParameters | None = None) -> Any:
    """The beam's machine description for a build (the builder named in its ``machine.toml``).

    Starts from the description read from ``models/flexible_beam/machine.toml`` (channel
    names, rates, feedback and reference data) and derives from ``params`` what depends on
    the build: the MJCF (the committed ``beam.xml`` for ``None``, else
    :func:`generate_mjcf`), the decoupling of :func:`decoupling_matrices`, the MIMO
    channels, the force constant and the current limit.

    Parameters
    ----------
    base : hil.model.machine.Machine
    params : BeamParameters, optional
        ``None`` for the nominal build.
    """
    p = BeamParameters() if params is None else params
    if not isinstance(p, BeamParameters):
        raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
    T_u, T_y = decoupling_matrices(p)
    acts = tuple(replace(a, force_constant=p.force_constant) for a in base.actuators)
    return base.with_changes(
        T_u=tuple(map(tuple, T_u.tolist())), T_y=tuple(map(tuple, T_y.tolist())),
        mimo_actuators=tuple(int(i) for i in p.mimo_actuators), mimo_sensors=tuple(int(i) for i in p.mimo_sensors),
        actuators=acts, current_limit=p.current_limit, params=p,
        mjcf_text=None if params is None else generate_mjcf(p))


def suspension_frequencies(params: BeamParameters) -> np.ndarray:
    r"""Closed-form suspension (rigid-body) natural frequencies, rad/s.

    The beam is taken as rigid; the generalised coordinates are the translation of and
    the rotation about the suspension centre :math:`x_s`, so

    .. math::
        M = \begin{bmatrix} m & m d \\ m d & J_s \end{bmatrix}, \quad
        K = \begin{bmatrix} k_y & 0 \\ 0 & k_{rz} \end{bmatrix}, \quad
        d = x_{cm} - x_s,

    and :math:`\omega^2` are the eigenvalues of :math:`(K, M)`. For :math:`d = 0` they are
    :math:`\sqrt{k_y/m}` and :math:`\sqrt{k_{rz}/J_s}`.

    Parameters
    ----------
    params : BeamParameters

    Returns
    -------
    ndarray, shape (2,)
        Ascending angular frequencies, rad/s.
    """
    import scipy.linalg

    m = params.total_mass
    d = params.centre_of_mass_x - params.suspension_x
    js = params.inertia_about(params.suspension_x)
    M = np.array([[m, m * d], [m * d, js]])
    K = np.diag([params.suspension_stiffness_y, params.suspension_stiffness_rz])
    w2 = scipy.linalg.eigh(K, M, eigvals_only=True)
    return np.sqrt(np.clip(w2, 0.0, None))


# ---------------------------------------------------------------------- MJCF generation
def _f(x: float) -> str:
    """Deterministic, round-trip-safe number formatting for the MJCF."""
    x = float(x)
    if x == 0.0:
        return "0"
    return repr(x)


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def _segment_index(edges: np.ndarray, x: float) -> int:
    """Index k of the segment [edges[k], edges[k+1]) that holds x (last one closed)."""
    k = int(np.searchsorted(edges, x, side="right")) - 1
    return min(max(k, 0), len(edges) - 2)


def generate_mjcf(params: BeamParameters | None = None) -> str:
    """MJCF of the flexible beam (physics only; see :func:`generate_scene_mjcf`).

    Parameters
    ----------
    params : BeamParameters, optional
        Defaults to ``BeamParameters()``.

    Returns
    -------
    str
        The ``beam.xml`` text. Names: bodies ``seg0`` .. ``seg{n-1}`` (from the -x end),
        coil geoms ``coil_u1`` .. ``coil_u3`` (welded: their mass and inertia are merged
        into the inertial of the segment that carries them); joints ``suspension_y`` (slide),
        ``suspension_rz`` (hinge) and ``bend1`` .. ``bend{n-1}`` (hinge k at the end of
        segment k-1); beam sites ``act_u1..3`` and ``s1..s5``; world sites
        ``magnet_u1..3`` and ``head_s1..5``; actuators ``u1..u3`` (force in N along world
        y, via a site transmission with the world-fixed magnet site as ``refsite``);
        sensors ``s1..s5`` (``framepos`` of the beam site in the world-fixed head frame:
        component 1 is the y displacement, see :func:`sensor_y_indices`).
    """
    p = BeamParameters() if params is None else params
    if not isinstance(p, BeamParameters):
        raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
    edges = p.segment_edges
    n = p.n_segments
    mu, h, b = p.mass_per_length, p.thickness, p.width
    xs = p.suspension_x
    root = _segment_index(edges, xs)
    # origin (joint position) of each segment body in world x
    origin = np.empty(n)
    for k in range(n):
        origin[k] = xs if k == root else (edges[k] if k > root else edges[k + 1])
    parent = {k: (k - 1 if k > root else k + 1) for k in range(n) if k != root}
    children: dict[int, list[int]] = {k: [] for k in range(n)}
    for k, par in parent.items():
        children[par].append(k)
    coil_seg = [_segment_index(edges, x) for x in p.actuator_x]
    sensor_seg = [_segment_index(edges, x) for x in p.sensor_x]

    lines: list[str] = []
    w = lines.append
    w('<mujoco model="flexible_beam">')
    w("  <!-- Generated by hil.model.beam.generate_mjcf(BeamParameters(...)); do not edit by hand.")
    w("       Regenerate: python -m hil.model.beam --write models/flexible_beam")
    w(f"       L={_f(p.length)} m, b={_f(b)} m, h={_f(h)} m, E={_f(p.youngs_modulus)} Pa, "
      f"rho={_f(p.density)} kg/m^3,")
    w(f"       EI={_f(p.bending_stiffness)} N m^2, n_segments={n}, "
      f"hinge stiffness EI/l={_f(p.joint_stiffness)} N m/rad. -->")
    w('  <compiler angle="radian" autolimits="true"/>')
    w(f'  <option timestep="{_f(p.timestep)}" integrator="{p.integrator}" '
      f'gravity="{_v(0.0, 0.0, -p.gravity)}">')
    w('    <flag contact="disable"/>')
    w("  </option>")
    w("  <default>")
    w('    <geom contype="0" conaffinity="0" density="0"/>')
    w('    <site size="0.002" rgba="1 0.2 0.2 1"/>')
    w("  </default>")
    w("  <worldbody>")
    # world-fixed parts: magnets (actuator stators), sensor heads, leaf-spring clamp
    for j, x in enumerate(p.actuator_x):
        w(f'    <site name="magnet_u{j + 1}" pos="{_v(x, 0.0, 0.0)}" rgba="0.2 0.2 1 1"/>')
        w(f'    <geom name="magnet_u{j + 1}" type="cylinder" size="0.012 0.006" '
          f'pos="{_v(x, 0.0, -0.5 * b - 0.013)}" zaxis="0 1 0" rgba="0.25 0.25 0.3 1"/>')
    for i, x in enumerate(p.sensor_x):
        w(f'    <site name="head_s{i + 1}" pos="{_v(x, 0.0, 0.0)}" rgba="0.2 1 0.2 1"/>')
        w(f'    <geom name="head_s{i + 1}" type="cylinder" size="0.003 0.01" '
          f'pos="{_v(x, -0.5 * h - 0.012, 0.0)}" zaxis="0 1 0" rgba="0.9 0.8 0.1 1"/>')
    w(f'    <geom name="leaf_spring" type="box" size="0.004 0.0005 0.03" '
      f'pos="{_v(xs, 0.0, -0.5 * b - 0.03)}" rgba="0.6 0.6 0.65 1"/>')

    def body(k: int, indent: str) -> None:
        l_k = edges[k + 1] - edges[k]
        m_k = mu * l_k
        cx = 0.5 * (edges[k] + edges[k + 1]) - origin[k]
        pos = origin[k] - (origin[parent[k]] if k != root else 0.0)
        w(f'{indent}<body name="seg{k}" pos="{_v(pos, 0.0, 0.0)}">')
        ii = indent + "  "
        if k == root:
            y_rng = "" if p.end_stop_y is None else f' range="{_v(-p.end_stop_y, p.end_stop_y)}"'
            r_rng = "" if p.end_stop_rz is None else f' range="{_v(-p.end_stop_rz, p.end_stop_rz)}"'
            w(f'{ii}<joint name="suspension_y" type="slide" axis="0 1 0" '
              f'stiffness="{_f(p.suspension_stiffness_y)}" '
              f'damping="{_f(p.suspension_damping_y)}"{y_rng}/>')
            w(f'{ii}<joint name="suspension_rz" type="hinge" axis="0 0 1" '
              f'stiffness="{_f(p.suspension_stiffness_rz)}" '
              f'damping="{_f(p.suspension_damping_rz)}"{r_rng}/>')
        else:
            hinge = k if k > root else k + 1
            w(f'{ii}<joint name="bend{hinge}" type="hinge" axis="0 0 1" '
              f'stiffness="{_f(p.joint_stiffness)}" damping="{_f(p.joint_damping)}"/>')
        # segment box plus the welded coils on it, all centred on the local x axis:
        # one combined inertial (parallel-axis theorem), so a coil costs no extra body
        parts = [(m_k, cx, m_k * (h * h + b * b) / 12.0, m_k * (l_k * l_k + b * b) / 12.0,
                  m_k * (l_k * l_k + h * h) / 12.0)]
        coils_here = [j for j in range(3) if coil_seg[j] == k]
        for j in coils_here:
            m_c, j_c = p.coil_mass[j], p.coil_inertia[j]
            parts.append((m_c, p.actuator_x[j] - origin[k], j_c,
                          0.5 * m_c * p.coil_radius**2, j_c))
        m_tot = sum(q[0] for q in parts)
        xc = sum(q[0] * q[1] for q in parts) / m_tot
        ixx = sum(q[2] for q in parts)
        iyy = sum(q[3] + q[0] * (q[1] - xc) ** 2 for q in parts)
        izz = sum(q[4] + q[0] * (q[1] - xc) ** 2 for q in parts)
        note = "" if not coils_here else "  <!-- segment + coil " + ", ".join(
            f"u{j + 1}" for j in coils_here) + " -->"
        w(f'{ii}<inertial pos="{_v(xc, 0.0, 0.0)}" mass="{_f(m_tot)}" '
          f'diaginertia="{_v(ixx, iyy, izz)}"/>{note}')
        w(f'{ii}<geom name="seg{k}" type="box" size="{_v(0.5 * l_k, 0.5 * h, 0.5 * b)}" '
          f'pos="{_v(cx, 0.0, 0.0)}" rgba="0.7 0.72 0.75 1"/>')
        for j in coils_here:
            xj = p.actuator_x[j] - origin[k]
            w(f'{ii}<geom name="coil_u{j + 1}" type="cylinder" '
              f'size="{_v(p.coil_radius, 0.5 * p.coil_height)}" '
              f'pos="{_v(xj, 0.0, -0.5 * b - 0.013)}" zaxis="0 1 0" rgba="0.8 0.45 0.2 1"/>')
            w(f'{ii}<site name="act_u{j + 1}" pos="{_v(xj, 0.0, 0.0)}"/>')
        for i, x in enumerate(p.sensor_x):
            if sensor_seg[i] == k:
                w(f'{ii}<site name="s{i + 1}" pos="{_v(x - origin[k], 0.0, 0.0)}" '
                  f'rgba="0.2 1 0.2 1"/>')
        for c in sorted(children[k]):
            body(c, ii)
        w(f"{indent}</body>")

    body(root, "    ")
    w("  </worldbody>")
    w("  <actuator>")
    for j in range(3):
        w(f'    <motor name="u{j + 1}" site="act_u{j + 1}" refsite="magnet_u{j + 1}" '
          f'gear="0 1 0 0 0 0" ctrlrange="{_v(-p.force_limit, p.force_limit)}"/>')
    w("  </actuator>")
    w("  <sensor>")
    for i in range(5):
        w(f'    <framepos name="s{i + 1}" objtype="site" objname="s{i + 1}" '
          f'reftype="site" refname="head_s{i + 1}"/>')
    w("  </sensor>")
    w("</mujoco>")
    return "\n".join(lines) + "\n"


def generate_scene_mjcf(beam_file: str = "beam.xml") -> str:
    """MJCF of the viewing scene: includes the beam and adds floor, light and cameras.

    Parameters
    ----------
    beam_file : str, optional
        File name of the beam MJCF to ``<include>``, relative to the scene file.

    Returns
    -------
    str
        The ``scene.xml`` text.
    """
    if not isinstance(beam_file, str) or not beam_file:
        raise ValueError(f"beam_file must be a non-empty file name; got beam_file={beam_file!r}")
    return f"""<mujoco model="flexible_beam_scene">
  <!-- Generated by hil.model.beam.generate_scene_mjcf(); regenerate with
       python -m hil.model.beam --write models/flexible_beam -->
  <include file="{beam_file}"/>
  <statistic center="0 0 0" extent="0.4"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="-90" elevation="-35"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
             rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5"
              reflectance="0.2"/>
  </asset>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" pos="0 0 -0.08" material="groundplane"/>
    <camera name="top" pos="0 0 0.9" xyaxes="1 0 0 0 1 0"/>
    <camera name="oblique" pos="0 -0.7 0.45" xyaxes="1 0 0 0 0.54 0.84"/>
  </worldbody>
</mujoco>
"""


def write_model_files(params: BeamParameters | None, directory: str | Path) -> tuple[Path, Path]:
    """Write ``beam.xml`` and ``scene.xml`` for ``params`` into ``directory``.

    Parameters
    ----------
    params : BeamParameters or None
        None means ``BeamParameters()`` (the committed model).
    directory : str or Path
        Target folder (created if missing). The README is written by hand.

    Returns
    -------
    (Path, Path)
        Paths of ``beam.xml`` and ``scene.xml``.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    beam = d / "beam.xml"
    scene = d / "scene.xml"
    beam.write_text(generate_mjcf(params))
    scene.write_text(generate_scene_mjcf("beam.xml"))
    return beam, scene


def default_model_path() -> Path:
    """Path of the committed ``models/flexible_beam/scene.xml``.

    Returns
    -------
    Path

    Raises
    ------
    FileNotFoundError
        If the committed model is missing (e.g. an installed package without models/).
    """
    path = _MODEL_DIR / "scene.xml"
    if not path.is_file():
        raise FileNotFoundError(
            f"the committed scene must exist at {path}; got no such file "
            "(regenerate with python -m hil.model.beam --write models/flexible_beam)"
        )
    return path


def load_model(params: BeamParameters | None = None, *, scene: bool = True) -> "Any":
    """Compile the beam model.

    Parameters
    ----------
    params : BeamParameters, optional
        None loads the committed files (``default_model_path()``); otherwise the MJCF is
        generated from ``params``.
    scene : bool, optional
        Include the viewing scene (floor, light, cameras); it adds no dynamics.

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    if params is None:
        path = default_model_path() if scene else _MODEL_DIR / "beam.xml"
        return mujoco.MjModel.from_xml_path(str(path))
    if not isinstance(params, BeamParameters):
        raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
    beam = generate_mjcf(params)
    if not scene:
        return mujoco.MjModel.from_xml_string(beam)
    with tempfile.TemporaryDirectory() as tmp:
        _, scene_path = write_model_files(params, tmp)
        return mujoco.MjModel.from_xml_path(str(scene_path))


def sensor_y_indices(model: Any) -> np.ndarray:
    """Indices into ``data.sensordata`` of the y displacement of sensors s1..s5.

    Parameters
    ----------
    model : mujoco.MjModel
        A model generated by :func:`generate_mjcf`.

    Returns
    -------
    ndarray of int, shape (5,)
    """
    import mujoco

    idx = []
    for i in range(5):
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"s{i + 1}")
        if sid < 0:
            raise ValueError(f"model must have a sensor named 's{i + 1}'; got none")
        idx.append(int(model.sensor_adr[sid]) + 1)
    return np.array(idx, dtype=int)


def parameter_table(params: BeamParameters | None = None) -> str:
    """Markdown table of the parameters and derived quantities (for the README).

    Parameters
    ----------
    params : BeamParameters, optional

    Returns
    -------
    str
    """
    p = BeamParameters() if params is None else params
    rows = [(f.name, getattr(p, f.name)) for f in dataclasses.fields(p)]
    derived = ["cross_section_area", "second_moment_of_area", "bending_stiffness",
               "mass_per_length", "beam_mass", "segment_length", "joint_stiffness",
               "joint_damping", "suspension_x", "actuator_x", "sensor_x", "coil_inertia",
               "force_limit", "total_mass", "centre_of_mass_x", "substeps_per_tick"]
    rows += [(name, getattr(p, name)) for name in derived]
    rows.append(("inertia_about(suspension_x)", p.inertia_about(p.suspension_x)))
    rows.append(("suspension_frequencies [Hz]", tuple(suspension_frequencies(p) / (2 * np.pi))))

    def fmt(v: Any) -> str:
        if isinstance(v, tuple):
            return "(" + ", ".join(fmt(x) for x in v) + ")"
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)

    out = ["| quantity | value |", "|---|---|"]
    out += [f"| `{k}` | {fmt(v)} |" for k, v in rows]
    return "\n".join(out)


def _main(argv: Sequence[str]) -> int:
    if len(argv) >= 1 and argv[0] == "--write":
        target = argv[1] if len(argv) > 1 else str(_MODEL_DIR)
        for path in write_model_files(BeamParameters(), target):
            print(f"wrote {path}")
        return 0
    if argv:
        print("usage: python -m hil.model.beam [--write [DIR]]", file=sys.stderr)
        return 2
    print(parameter_table())
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main(sys.argv[1:]))
