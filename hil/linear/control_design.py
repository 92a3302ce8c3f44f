"""Feedback for the emulated machine: diagonal PD + notch on the rigid-body model.

As in the paper (section 6.2 and Fig. 9), the feedback is designed on the discrete
*diagonal rigid-body* model G_d of the decoupled plant -- built here from the nominal
(drawing) parameters an engineer would know -- with a 5 Hz bandwidth, a notch at the
first flexible mode, and checked for a 6 dB modulus margin. The helper itself is sdff's
:func:`sdff.feedback.design_pd_notch`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from typing import Any

import numpy as np

from sdff._validation import check_positive
from sdff.defaults import CONTROL_TS
from sdff.feedback import FeedbackDesign, design_pd_notch
from sdff.plants import rigid_body_model as sdff_rigid_body_model

from hil.model.beam import BeamParameters

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = ["nominal_mass_inertia", "nominal_rigid_body_model", "first_flexible_hz", "design_feedback", "beam_feedback",
           "machine_feedback", "machine_design_model", "rigid_body_data"]


def nominal_mass_inertia(params: BeamParameters | None = None) -> tuple[float, float]:
    """Moving mass and inertia about the nominal decoupling point (x = 0) that an engineer
    would compute from the drawing: the symmetric layout with the coils' mean mass."""
    p = BeamParameters() if params is None else params
    sym = BeamParameters.symmetric(coil_mass=(float(np.mean(p.coil_mass)),) * 3)
    return sym.total_mass, sym.inertia_about(0.0)


def nominal_rigid_body_model(params: BeamParameters | None, Ts: float) -> control.StateSpace:
    r"""Discrete (ZOH, dt = Ts) diagonal rigid-body model G_d of the decoupled beam.

    .. math:: G_d = \mathrm{ZOH}\left[\mathrm{diag}\left(\frac{1}{m s^2 + c_y s + k_y},
              \frac{1}{J s^2 + c_{rz} s + k_{rz}}\right)\right]

    with the *nominal* mass and inertia about the nominal decoupling point (x = 0), i.e.
    those of :meth:`BeamParameters.symmetric` with the same coil masses in total.
    """
    Ts = check_positive("Ts", Ts)
    p = BeamParameters() if params is None else params
    m, J = nominal_mass_inertia(p)
    G = sdff_rigid_body_model([m, J], [p.suspension_damping_y, p.suspension_damping_rz],
                              [p.suspension_stiffness_y, p.suspension_stiffness_rz], Ts=Ts)
    G.input_labels, G.output_labels = ["F_y", "T_z"], ["y", "rz"]
    return G


def first_flexible_hz(params: BeamParameters | None = None) -> float:
    """First flexible (bending) natural frequency from the Euler-Bernoulli model, Hz."""
    from hil.linear.euler_bernoulli import natural_frequencies

    f = np.asarray(natural_frequencies(params, n_modes=4)) / (2 * np.pi)
    return float(f[2])  # two suspension modes first


def design_feedback(
    params: BeamParameters | None = None,
    Ts: float = CONTROL_TS,
    *,
    bandwidth_hz: float = 5.0,
    notch_hz: float | None | str = "first_flexible",
    plant: Any = None,
    **kwargs: Any,
) -> FeedbackDesign:
    """PD + notch for the emulator (5 Hz bandwidth, 6 dB modulus margin check).

    Parameters
    ----------
    params : BeamParameters, optional
    Ts : float
        Controller sampling time.
    bandwidth_hz : float
        Requested crossover per axis.
    notch_hz : float, None or "first_flexible"
        Notch frequency (both axes); default the first bending mode of the linear model.
    plant : control.LTI, optional
        Full plant for the stability / modulus-margin check (e.g. the MuJoCo
        linearization or the Euler-Bernoulli model, decoupled).
    """
    if notch_hz == "first_flexible":
        notch_hz = first_flexible_hz(params)
    if notch_hz is not None and notch_hz >= 0.5 / Ts:
        notch_hz = None  # above Nyquist: a discrete notch cannot sit there
    return design_pd_notch(nominal_rigid_body_model(params, Ts), bandwidth_hz=bandwidth_hz,
                           notch_hz=notch_hz, plant=plant, **kwargs)


def beam_feedback(machine: Any, Ts: float | None = None, **kwargs: Any) -> FeedbackDesign:
    """The beam's feedback design hook (its ``machine.toml``): :func:`design_feedback` on its parameters."""
    fb = machine.feedback
    kwargs.setdefault("bandwidth_hz", float(fb.get("bandwidth_hz", 5.0)))
    return design_feedback(machine.params, machine.control_ts if Ts is None else Ts, **kwargs)


def rigid_body_data(machine: Any) -> tuple[list[float], list[float], list[float]]:
    """Per axis: the mass (or inertia), damping and stiffness of the machine's rigid-body design model.

    From the ``[feedback]`` table of ``machine.toml``: ``rigid_body`` (required), ``damping`` and
    ``stiffness`` (default zero), one entry per axis.
    """
    fb, n = machine.feedback, machine.n_axes
    if machine.params is not None and "rigid_body" not in fb:
        p = machine.params
        m, J = nominal_mass_inertia(p)
        return [m, J], [p.suspension_damping_y, p.suspension_damping_rz], [p.suspension_stiffness_y,
                                                                          p.suspension_stiffness_rz]
    out = []
    for key, default in (("rigid_body", None), ("damping", 0.0), ("stiffness", 0.0)):
        val = fb.get(key, None if default is None else [default] * n)
        if val is None or len(val) != n or not all(np.isfinite(float(v)) for v in val):
            raise ValueError(f"machine {machine.name!r}: feedback.{key} must hold {n} finite numbers (one per axis); "
                             f"got {val!r}")
        out.append([float(v) for v in val])
    if any(v <= 0 for v in out[0]):
        raise ValueError(f"machine {machine.name!r}: feedback.rigid_body must be positive; got {out[0]}")
    return out[0], out[1], out[2]


def machine_feedback(machine: Any, Ts: float | None = None, **kwargs: Any) -> FeedbackDesign:
    """Diagonal PD (+ notch) feedback of any machine, from its description (section 6.2's design).

    A machine that names a ``feedback.design`` hook (the beam) is designed by it; any other
    machine with :func:`sdff.feedback.design_pd_notch` on the diagonal rigid-body model of
    :func:`rigid_body_data` (ZOH, dt = Ts), the ``bandwidth_hz``, optional ``notch_hz`` (one per
    axis or one for all) and ``modulus_margin_db`` of its ``[feedback]`` table.

    Parameters
    ----------
    machine : hil.model.machine.Machine
    Ts : float, optional
        Controller sampling time (default the machine's).
    """
    from hil.model.machine import _load_callable

    fb = machine.feedback
    if fb.get("design"):
        return _load_callable(machine, str(fb["design"]))(machine, Ts, **kwargs)
    Ts = machine.control_ts if Ts is None else check_positive("Ts", Ts)
    mass, damping, stiffness = rigid_body_data(machine)
    G = sdff_rigid_body_model(mass, damping, stiffness, Ts=Ts)
    G.input_labels, G.output_labels = list(machine.input_names), list(machine.axis_names)
    kwargs.setdefault("bandwidth_hz", float(fb.get("bandwidth_hz", 5.0)))
    kwargs.setdefault("notch_hz", fb.get("notch_hz"))
    kwargs.setdefault("max_sensitivity_db", float(fb.get("modulus_margin_db", 6.0)))
    return design_pd_notch(G, **kwargs)


def machine_design_model(machine: Any, Ts: float | None = None) -> control.StateSpace:
    """The discrete diagonal rigid-body model G_d a campaign learns with (ZOH, dt = Ts).

    The beam's is :func:`nominal_rigid_body_model` (its drawing's mass and inertia); any
    other machine's is built from :func:`rigid_body_data`.
    """
    Ts = machine.control_ts if Ts is None else check_positive("Ts", Ts)
    if machine.params is not None and "rigid_body" not in machine.feedback:
        return nominal_rigid_body_model(machine.params, Ts)
    G = sdff_rigid_body_model(*rigid_body_data(machine), Ts=Ts)
    G.input_labels, G.output_labels = list(machine.input_names), list(machine.axis_names)
    return G
