"""The dual-drive H-gantry: parameters, MJCF generator and the machine builder.

Coordinates: ``x`` along the crossbeam (x = 0 at its centre, the end blocks at ``+-span/2``),
``y`` the motion along the two guides (and the crossbeam's bending direction), ``z`` up. The
crossbeam is a Hencky chain of ``n_segments`` rigid segments with a hinge about z at every
junction (stiffness ``EI / l``, the bending of the length l around it; full-length end
segments, as the flexible beam of ``models/flexible_beam``). Its centre segment carries the
rigid-body joints: a slide along y (``y``) and a hinge about z (``yaw``), both free (no
suspension: a gantry's y and yaw are double integrators). At each end block a motor slider
(moving coil, guide carriage and plate) is joined to the crossbeam by a slide joint along y
whose stiffness and damping are the connection's compliance (flexure pivot, guide carriage,
bolted plate). The motors push the sliders along world y (site transmission against the
world-fixed magnet site); the encoders read the sliders' world y. The x-carriage is parked at
``x_c``: a joint-less body (rigidly attached) on the segment that spans ``x_c``.

``README.md`` of this folder derives every number; ``python -m hil.models.h_gantry.h_gantry_mjcf``
rewrites ``h_gantry.xml`` (the build with the defaults, checked current by the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["GantryParameters", "generate_mjcf", "decoupling_matrices", "machine_from_parameters",
           "parameters_from", "X_C_LIMIT_FRACTION", "HELD_YAW_INERTIA"]

#: The slider's z inertia in the MJCF, kg m^2: numerically zero. A slider whose yaw the rail holds,
#: joined by a moment-free pivot, takes no part in the crossbeam's rotation; a joint-less slider
#: without z inertia that turns with the crossbeam's end has the same equations of motion.
HELD_YAW_INERTIA: float = 1e-12

#: The carriage's parking range, as a fraction of the crossbeam's half-length (the issue: about +-0.3).
X_C_LIMIT_FRACTION: float = 0.3


@dataclass(frozen=True)
class GantryParameters:
    """Physical parameters of the H-gantry (SI); README.md gives the source of each.

    Attributes
    ----------
    x_c : float
        Carriage position along the crossbeam, m (parked during a trial), within
        ``+-X_C_LIMIT_FRACTION * span / 2``.
    span : float
        Guide spacing = crossbeam length between the end blocks, m.
    tube_y, tube_z, tube_wall : float
        Rectangular aluminium tube of the crossbeam: outer size along y (bending) and z, wall, m.
    youngs_modulus, density : float
        Of the crossbeam (aluminium 6063-T6), Pa and kg/m^3.
    n_segments : int
        Rigid segments of the chain (odd: the centre segment carries the rigid-body joints).
    hinge_armature : float
        Rotary inertia on each hinge's relative rotation (MuJoCo's joint ``armature``), kg m^2: a
        numerical device, not a part of the machine (selective mass scaling, Olovsson, Simonsson
        and Unosson, Int. J. Numer. Meth. Engng 63 (2005) 1436-1445). It adds nothing to the
        rigid-body mass matrix (the bending angles are zero in a rigid motion) and little to the
        first bending modes, whose hinges turn little against each other, while it lowers the
        chain's highest modes (neighbouring segments turning against each other, an artefact of
        the discretisation) below RK4's stability limit at the timestep (README, "Modes").
    bending_damping_time : float
        Kelvin-Voigt time tau of the hinges (c_j = tau k_j: stiffness-proportional damping), s.
    end_block_mass, end_block_inertia : float
        Each end block (the crossbeam's clamp and the flexure pivot), on the crossbeam, kg, and
        its inertia about its own z axis, kg m^2.
    slider_mass, slider_inertia : float
        Each motor slider (moving coil, guide carriage, plate, encoder read head), kg, and its
        inertia about its own z axis, kg m^2. The profile rail holds the slider's yaw and the end
        block's pivot lets the crossbeam's end turn against it, so the slider's rotary inertia
        adds nothing to the crossbeam (the MJCF gives it a numerically zero z inertia:
        :data:`HELD_YAW_INERTIA`).
    carriage_mass, carriage_inertia : float
        The parked x-carriage (with its head), kg, and its inertia about its own z axis, kg m^2.
    connection_stiffness, connection_damping : float
        Of each slider-crossbeam connection along y, N/m and N s/m.
    force_constant, current_limit : float
        Of each linear motor, N/A, and the amplifier's peak current, A.
    timestep : float
        Physics timestep, s (RK4; divides the 1/8000 s tick). Default 1/8000 s (one step per tick): the
        cheapest setting of ``scripts/accuracy_study.py`` below 1 % of the ideal-profile residual (README).
    """

    x_c: float = 0.0
    span: float = 0.5
    tube_y: float = 0.06
    tube_z: float = 0.03
    tube_wall: float = 0.002
    youngs_modulus: float = 68.9e9
    density: float = 2700.0
    n_segments: int = 9
    hinge_armature: float = 5.0e-4
    bending_damping_time: float = 2.0e-5
    end_block_mass: float = 0.15
    end_block_inertia: float = 1e-4
    slider_mass: float = 0.8
    slider_inertia: float = 1e-3
    carriage_mass: float = 2.0
    carriage_inertia: float = 3.3e-3
    connection_stiffness: float = 2.0e6
    connection_damping: float = 120.0
    force_constant: float = 20.0
    current_limit: float = 8.0
    timestep: float = 1.0 / 8000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "n_segments":
                if not (isinstance(v, int) and v >= 3 and v % 2 == 1):
                    raise ValueError(f"n_segments must be an odd integer >= 3; got n_segments={v!r}")
            elif not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number; got {f.name}={v!r}")
            elif f.name == "hinge_armature":
                if v < 0:
                    raise ValueError(f"hinge_armature must be >= 0; got hinge_armature={v!r}")
            elif f.name != "x_c" and v <= 0:
                raise ValueError(f"{f.name} must be positive; got {f.name}={v!r}")
        if 2 * self.tube_wall >= min(self.tube_y, self.tube_z):
            raise ValueError(f"tube_wall must be below half the tube's size; got tube_wall={self.tube_wall!r}")
        lim = self.x_c_limit
        if abs(self.x_c) > lim + 1e-15:
            raise ValueError(f"x_c must lie within +-{lim:g} m ({X_C_LIMIT_FRACTION:g} of the half-span); "
                             f"got x_c={self.x_c!r}")

    # ------------------------------------------------------------------ derived
    @property
    def x_c_limit(self) -> float:
        """The parking range +-limit of the carriage, m."""
        return X_C_LIMIT_FRACTION * self.span / 2.0

    @property
    def area(self) -> float:
        """Cross-section of the tube, m^2."""
        return self.tube_y * self.tube_z - (self.tube_y - 2 * self.tube_wall) * (self.tube_z - 2 * self.tube_wall)

    @property
    def second_moment(self) -> float:
        """Second moment of area for bending in y (about z), m^4."""
        hi, bi = self.tube_y - 2 * self.tube_wall, self.tube_z - 2 * self.tube_wall
        return (self.tube_z * self.tube_y**3 - bi * hi**3) / 12.0

    @property
    def bending_stiffness(self) -> float:
        """EI, N m^2."""
        return self.youngs_modulus * self.second_moment

    @property
    def mass_per_length(self) -> float:
        """mu = rho A, kg/m."""
        return self.density * self.area

    @property
    def segment_length(self) -> float:
        return self.span / self.n_segments

    @property
    def hinge_stiffness(self) -> float:
        """k_j = EI / l, N m/rad."""
        return self.bending_stiffness / self.segment_length

    @property
    def moving_mass(self) -> float:
        """Everything that moves in y: crossbeam, end blocks, sliders, carriage, kg."""
        return (self.mass_per_length * self.span + 2 * (self.end_block_mass + self.slider_mass)
                + self.carriage_mass)

    def inertia_about(self, x: float) -> float:
        """Yaw inertia of the moving parts about the vertical axis through ``x`` (rigid), kg m^2."""
        L = self.span
        beam = self.mass_per_length * L * ((L**2 + self.tube_y**2) / 12.0 + x**2)  # the segments' I_zz summed
        ends = (2 * (self.end_block_mass + self.slider_mass) * ((L / 2) ** 2 + x**2)
                + 2 * (self.end_block_inertia + HELD_YAW_INERTIA))  # the sliders' own yaw is held by the rails
        return beam + ends + self.carriage_inertia + self.carriage_mass * (self.x_c - x) ** 2

    @property
    def centre_of_mass(self) -> float:
        """x of the centre of mass of the moving parts, m (the carriage's offset moves it)."""
        return self.carriage_mass * self.x_c / self.moving_mass

    def with_x_c(self, x_c: float) -> "GantryParameters":
        """The same machine with the carriage parked at ``x_c``."""
        return replace(self, x_c=float(x_c))


def decoupling_matrices(p: GantryParameters) -> tuple[np.ndarray, np.ndarray]:
    r"""Static decoupling of the two motors / encoders at ``x = -+span/2`` about x = 0.

    .. math:: (F_1, F_2) = T_u (F_y, T_z),\quad T_u = \begin{bmatrix} 1/2 & -1/L \\ 1/2 & 1/L\end{bmatrix};
              \qquad (y, \psi) = T_y (y_1, y_2),\quad T_y = \begin{bmatrix} 1/2 & 1/2 \\ -1/L & 1/L\end{bmatrix}

    (small yaw angles; ``T_z = (L/2)(F_2 - F_1)``). They do not depend on ``x_c``: the
    controller decouples about the geometric centre, and the carriage's offset is the
    interaction that the full structure (58) compensates.
    """
    L = p.span
    return np.array([[0.5, -1.0 / L], [0.5, 1.0 / L]]), np.array([[0.5, 0.5], [-1.0 / L, 1.0 / L]])


def _f(x: float) -> str:
    return repr(float(x))


def _segment_body(p: GantryParameters, k: int, direction: int, depth: int) -> list[str]:
    """The chain outwards from the centre: segment ``k`` (direction -1 or +1) and its children."""
    n, l, mu = p.n_segments, p.segment_length, p.mass_per_length
    c = n // 2
    ind = "  " * (depth + 3)
    m = mu * l
    inner = (k - c) * l - direction * l / 2  # world x of the hinge at the segment's inner end (its frame)
    offset = direction * (l / 2 if depth == 0 else l)  # from the parent's frame (the centre, or its hinge)
    lines = [f'{ind}<body name="seg{k}" pos="{_f(offset)} 0 0">']
    lines.append(f'{ind}  <joint name="bend{k}" type="hinge" axis="0 0 1" stiffness="{_f(p.hinge_stiffness)}" '
                 f'damping="{_f(p.bending_damping_time * p.hinge_stiffness)}" armature="{_f(p.hinge_armature)}"/>')
    lines += _segment_contents(p, k, inner + direction * l / 2, ind + "  ", m, centre_local=direction * l / 2)
    nxt = k + direction
    if 0 <= nxt < n:
        lines += _segment_body(p, nxt, direction, depth + 1)
    lines.append(f"{ind}</body>")
    return lines


def _segment_contents(p: GantryParameters, k: int, x_mid: float, ind: str, m: float, centre_local: float) -> list[str]:
    """Inertial, geom, the end block with its slider (end segments) and the carriage (if parked here).

    ``x_mid`` is the world x of the segment's centre, ``centre_local`` its offset from the
    body's frame (the inner hinge; 0 for the centre segment, whose frame is its centre).
    """
    l, n = p.segment_length, p.n_segments
    I_zz = m * (l**2 + p.tube_y**2) / 12.0
    I_yy = m * (l**2 + p.tube_z**2) / 12.0
    I_xx = m * (p.tube_y**2 + p.tube_z**2) / 12.0
    out = [f'{ind}<inertial pos="{_f(centre_local)} 0 0" mass="{_f(m)}" diaginertia="{_f(I_xx)} {_f(I_yy)} {_f(I_zz)}"/>',
           f'{ind}<geom name="seg{k}" type="box" size="{_f(l / 2)} {_f(p.tube_y / 2)} {_f(p.tube_z / 2)}" '
           f'pos="{_f(centre_local)} 0 0" rgba="0.75 0.77 0.8 1"/>']
    lo, hi = x_mid - l / 2, x_mid + l / 2
    if lo - 1e-12 <= p.x_c < hi - 1e-12 or (k == n - 1 and abs(p.x_c - hi) < 1e-12):
        xc = centre_local + (p.x_c - x_mid)
        out += [f'{ind}<body name="carriage" pos="{_f(xc)} 0 0">',
                f'{ind}  <inertial pos="0 0 0" mass="{_f(p.carriage_mass)}" '
                f'diaginertia="{_f(p.carriage_inertia)} {_f(p.carriage_inertia)} {_f(p.carriage_inertia)}"/>',
                f'{ind}  <geom name="carriage" type="box" size="0.05 0.05 0.04" pos="0 0 0.055" rgba="0.85 0.5 0.2 1"/>',
                f'{ind}  <site name="carriage" pos="0 0 0"/>',
                f"{ind}</body>"]
    if k in (0, n - 1):
        side = 1 if k == 0 else 2
        tip = centre_local + (-l / 2 if k == 0 else l / 2)
        out += [f'{ind}<body name="end_block{side}" pos="{_f(tip)} 0 0">',
                f'{ind}  <inertial pos="0 0 0" mass="{_f(p.end_block_mass)}" diaginertia="{_f(p.end_block_inertia)} '
                f'{_f(p.end_block_inertia)} {_f(p.end_block_inertia)}"/>',
                f'{ind}  <geom name="end_block{side}" type="box" size="0.02 0.04 0.025" rgba="0.4 0.4 0.45 1"/>',
                f'{ind}  <body name="slider{side}" pos="0 0 -0.05">',
                f'{ind}    <joint name="connection{side}" type="slide" axis="0 1 0" '
                f'stiffness="{_f(p.connection_stiffness)}" damping="{_f(p.connection_damping)}"/>',
                f'{ind}    <inertial pos="0 0 0" mass="{_f(p.slider_mass)}" diaginertia="{_f(p.slider_inertia)} '
                f'{_f(p.slider_inertia)} {_f(HELD_YAW_INERTIA)}"/>',
                f'{ind}    <geom name="slider{side}" type="box" size="0.04 0.05 0.015" rgba="0.8 0.45 0.2 1"/>',
                f'{ind}    <site name="slider{side}" pos="0 0 0"/>',
                f"{ind}  </body>",
                f"{ind}</body>"]
    return out


def generate_mjcf(params: GantryParameters | None = None) -> str:
    """The MJCF of the H-gantry (module docstring); names: bodies ``seg0..seg{n-1}`` (from -x),
    ``carriage``, ``end_block1/2``, ``slider1/2``; joints ``y``, ``yaw``, ``bend*``,
    ``connection1/2``; actuators ``F1``, ``F2``; sensors ``y1``, ``y2`` (component 1 = y)."""
    p = GantryParameters() if params is None else params
    if not isinstance(p, GantryParameters):
        raise TypeError(f"params must be a GantryParameters or None; got params={params!r}")
    n, L = p.n_segments, p.span
    c = n // 2
    m = p.mass_per_length * p.segment_length
    head = [
        '<mujoco model="h_gantry">',
        "  <!-- Generated by hil.models.h_gantry.h_gantry_mjcf.generate_mjcf(GantryParameters(...)); do not edit.",
        "       Regenerate: python -m hil.models.h_gantry.h_gantry_mjcf --write",
        f"       x_c={p.x_c!r} m, span={L!r} m, EI={p.bending_stiffness!r} N m^2, n_segments={n},",
        f"       hinge stiffness EI/l={p.hinge_stiffness!r} N m/rad, hinge armature={p.hinge_armature!r} kg m^2;",
        "       README.md derives every number. -->",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(p.timestep)}" integrator="RK4" gravity="0 0 -9.81">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <default>",
        '    <geom contype="0" conaffinity="0" density="0"/>',
        '    <site size="0.004" rgba="0.2 1 0.2 1"/>',
        "  </default>",
        "  <worldbody>",
    ]
    for side, x in ((1, -L / 2), (2, L / 2)):
        head += [f'    <site name="magnet{side}" pos="{_f(x)} 0 -0.05" rgba="0.2 0.2 1 1"/>',
                 f'    <geom name="guide{side}" type="box" size="0.0075 0.3 0.0075" pos="{_f(x)} 0 -0.075" '
                 f'rgba="0.5 0.5 0.55 1"/>']
    body = ['    <body name="seg{0}" pos="0 0 0">'.format(c),
            '      <joint name="y" type="slide" axis="0 1 0"/>',
            '      <joint name="yaw" type="hinge" axis="0 0 1"/>']
    body += _segment_contents(p, c, 0.0, "      ", m, centre_local=0.0)
    body += _segment_body(p, c - 1, -1, 0) + _segment_body(p, c + 1, +1, 0)
    body.append("    </body>")
    tail = ["  </worldbody>", "  <actuator>"]
    lim = p.force_constant * p.current_limit
    for side in (1, 2):
        tail.append(f'    <motor name="F{side}" site="slider{side}" refsite="magnet{side}" gear="0 1 0 0 0 0" '
                    f'ctrlrange="{_f(-lim)} {_f(lim)}"/>')
    tail += ["  </actuator>", "  <sensor>"]
    for side in (1, 2):
        tail.append(f'    <framepos name="y{side}" objtype="site" objname="slider{side}" reftype="site" '
                    f'refname="magnet{side}"/>')
    tail += ["  </sensor>", "</mujoco>", ""]
    return "\n".join(head + body + tail)


def parameters_from(overrides: Mapping[str, Any]) -> GantryParameters:
    """The nominal parameters with some fields replaced (a scenario's ``[plant]`` table, e.g. ``{"x_c": 0.05}``).

    Raises
    ------
    ValueError
        An unknown field (the message lists the known ones) or a value the parameters refuse.
    """
    known = [f.name for f in fields(GantryParameters)]
    bad = sorted(str(k) for k in overrides if k not in known)
    if bad:
        raise ValueError(f"plant.{bad[0]} is not a parameter of machine 'h_gantry'; expected one of "
                         f"{['plant.' + k for k in known]}")
    return replace(GantryParameters(), **dict(overrides))


def machine_from_parameters(base: Any, params: GantryParameters | Mapping[str, Any] | None = None) -> Any:
    """The builder of ``machine.toml``: the description for a build (the committed ``h_gantry.xml``
    for ``None``), with the MJCF, decoupling, force constants and current limit of ``params``.

    Parameters
    ----------
    base : hil.model.machine.Machine
        Read from ``machine.toml``.
    params : GantryParameters or mapping, optional
        A mapping gives the fields that differ from the nominal build (:func:`parameters_from`).
    """
    if isinstance(params, Mapping):
        params = parameters_from(params) if params else None
    if params is None:
        return base.with_changes(params=GantryParameters())
    if not isinstance(params, GantryParameters):
        raise TypeError(f"params must be a GantryParameters, a mapping of its fields or None; got params={params!r}")
    T_u, T_y = decoupling_matrices(params)
    acts = tuple(replace(a, force_constant=params.force_constant) for a in base.actuators)
    return base.with_changes(T_u=tuple(map(tuple, T_u.tolist())), T_y=tuple(map(tuple, T_y.tolist())),
                             actuators=acts, current_limit=params.current_limit, params=params,
                             mjcf_text=generate_mjcf(params))


def _main(argv: list[str] | None = None) -> None:  # pragma: no cover - a maintenance command
    import sys

    args = sys.argv[1:] if argv is None else argv
    path = Path(__file__).with_name("h_gantry.xml")
    if "--write" in args:
        path.write_text(generate_mjcf())
        print(f"wrote {path}")
    else:
        print(generate_mjcf())


if __name__ == "__main__":  # pragma: no cover
    _main()
