"""Feedback for an emulated machine: diagonal PD + notch on its rigid-body model.

As in the paper (section 6.2 and Fig. 9), the feedback is designed on the discrete
*diagonal rigid-body* model G_d of the decoupled plant -- built from the ``[feedback]`` data
of the machine's ``machine.toml`` (the nominal values an engineer would know) -- with the
machine's bandwidth, an optional notch, and checked for its modulus margin. The helper itself
is sdff's :func:`sdff.feedback.design_pd_notch`. A machine may name its own design
(``feedback.design``, the beam's :mod:`hil.models.flexible_beam.beam_feedback`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

import numpy as np

from sdff._validation import check_positive
from sdff.feedback import FeedbackDesign, design_pd_notch
from sdff.plants import rigid_body_model as sdff_rigid_body_model

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = ["machine_feedback", "machine_design_model", "rigid_body_data"]

#: Names that moved to the beam's folder (:mod:`hil.models.flexible_beam.beam_feedback`), forwarded for older code.
_MOVED = ("nominal_mass_inertia", "nominal_rigid_body_model", "first_flexible_hz", "design_feedback", "beam_feedback")


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        return getattr(importlib.import_module("hil.models.flexible_beam.beam_feedback"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def rigid_body_data(machine: Any) -> tuple[list[float], list[float], list[float]]:
    """Per axis: the mass (or inertia), damping and stiffness of the machine's rigid-body design model.

    From the ``[feedback]`` table of ``machine.toml``: ``rigid_body`` (required), ``damping`` and
    ``stiffness`` (default zero), one entry per axis.
    """
    fb, n = machine.feedback, machine.n_axes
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

    Built from :func:`rigid_body_data` (the beam's builder writes its drawing's mass and
    inertia there, :func:`hil.models.flexible_beam.beam_feedback.rigid_body_design`).
    """
    Ts = machine.control_ts if Ts is None else check_positive("Ts", Ts)
    G = sdff_rigid_body_model(*rigid_body_data(machine), Ts=Ts)
    G.input_labels, G.output_labels = list(machine.input_names), list(machine.axis_names)
    return G
