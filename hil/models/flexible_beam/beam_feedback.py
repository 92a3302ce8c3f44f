"""The flexible beam's feedback design: diagonal PD + notch on the drawing's rigid-body model.

As in the paper (section 6.2 and Fig. 9), the feedback is designed on the discrete
*diagonal rigid-body* model G_d of the decoupled beam -- built from the nominal (drawing)
parameters an engineer would know -- with a 5 Hz bandwidth and a notch at the first
flexible mode of the Euler-Bernoulli model (:mod:`hil.models.flexible_beam.beam_linear`).
The beam's ``machine.toml`` names :func:`beam_feedback` as its ``feedback.design`` hook; the
builder (:func:`hil.models.flexible_beam.beam_mjcf.machine_from_parameters`) writes
:func:`rigid_body_design` into the description's ``[feedback]`` data, so that the generic
code (:func:`hil.linear.control_design.rigid_body_data`) reads the beam like any machine.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from sdff._validation import check_positive
from sdff.defaults import CONTROL_TS
from sdff.feedback import FeedbackDesign, design_pd_notch
from sdff.plants import rigid_body_model as sdff_rigid_body_model

from hil.models.flexible_beam.beam_mjcf import BeamParameters

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = ["nominal_mass_inertia", "rigid_body_design", "nominal_rigid_body_model", "first_flexible_hz",
           "design_feedback", "beam_feedback"]


def nominal_mass_inertia(params: BeamParameters | None = None) -> tuple[float, float]:
    """Moving mass and inertia about the nominal decoupling point (x = 0) that an engineer
    would compute from the drawing: the symmetric layout with the coils' mean mass."""
    p = BeamParameters() if params is None else params
    sym = BeamParameters.symmetric(coil_mass=(float(np.mean(p.coil_mass)),) * 3)
    return sym.total_mass, sym.inertia_about(0.0)


def rigid_body_design(params: BeamParameters | None = None) -> dict[str, list[float]]:
    """The ``[feedback]`` rigid-body data of a build: per axis (y, R_z) the drawing's mass and
    inertia (:func:`nominal_mass_inertia`), the suspension damping and stiffness."""
    p = BeamParameters() if params is None else params
    m, J = nominal_mass_inertia(p)
    return {"rigid_body": [m, J], "damping": [p.suspension_damping_y, p.suspension_damping_rz],
            "stiffness": [p.suspension_stiffness_y, p.suspension_stiffness_rz]}


def nominal_rigid_body_model(params: BeamParameters | None, Ts: float) -> control.StateSpace:
    r"""Discrete (ZOH, dt = Ts) diagonal rigid-body model G_d of the decoupled beam.

    .. math:: G_d = \mathrm{ZOH}\left[\mathrm{diag}\left(\frac{1}{m s^2 + c_y s + k_y},
              \frac{1}{J s^2 + c_{rz} s + k_{rz}}\right)\right]

    with the *nominal* mass and inertia about the nominal decoupling point (x = 0), i.e.
    those of :meth:`BeamParameters.symmetric` with the same coil masses in total.
    """
    Ts = check_positive("Ts", Ts)
    d = rigid_body_design(params)
    G = sdff_rigid_body_model(d["rigid_body"], d["damping"], d["stiffness"], Ts=Ts)
    G.input_labels, G.output_labels = ["F_y", "T_z"], ["y", "rz"]
    return G


def first_flexible_hz(params: BeamParameters | None = None) -> float:
    """First flexible (bending) natural frequency from the Euler-Bernoulli model, Hz."""
    from hil.models.flexible_beam.beam_linear import natural_frequencies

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
    """PD + notch for the beam (5 Hz bandwidth, 6 dB modulus margin check).

    Parameters
    ----------
    params : BeamParameters, optional
    Ts : float
        Controller sampling time (default the paper's 1/128 s, the beam's control rate).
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
