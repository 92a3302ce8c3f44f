"""Task flexibility (Section 5.2) on the section-6 linear beam: the case for
:func:`sdff.flexibility.task_flexibility`.

The plant is the exact sampled-data simulation of :func:`sdff.plants.beam_model`, the
feedback, learning model and basis those of :func:`sdff.paper.ilc_demo.demo_setup`. The
references are the demo's 1 mm move and five others (distance, duration, direction, order,
an added R_z move).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from sdff.defaults import CONTROL_TS, REFERENCE_BOUNDS
from sdff.differentiators import make_differentiator
from sdff.feedback import design_beam_feedback
from sdff.flexibility import LearnerFactory, basis_and_lifted_learners
from sdff.ilc import process_sensitivity
from sdff.plants import beam_model
from sdff.rational import RationalBasisILC
from sdff.runner import LinearPlantRunner
from sdff.structure import FeedforwardStructure
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

__all__ = ["linear_beam_case"]


def linear_beam_case(*, Ts: float = CONTROL_TS, fine: int = 8, settle: float = 0.75,
                     lifted_W_dff: float = 1e-6, rational_tau0: float = 1e-3) -> dict[str, Any]:
    """References, runner factory and learner factories for the section-6 linear model.

    Plant, feedback, learning model and basis as :func:`sdff.paper.ilc_demo.demo_setup` (2x2
    beam, PD + notch, ``S G_d`` with the diagonal rigid-body ``G_d``, full structure (58)
    with the multirate ZOH differentiator). Trials last ``max(2 s, t_end + settle)``.

    Returns
    -------
    dict
        ``{"references", "make_runner", "learners", "learn_on", "axis_names", "beam",
        "feedback", "model", "structure", "differentiator"}``; ``learners`` holds
        ``"basis"`` (:class:`~sdff.ilc.NormOptimalILC`), ``"lifted"``
        (:class:`~sdff.lifted_ilc.LiftedILC`, ``W_dff = lifted_W_dff`` > 0: the
        inverse of the model's ZOH zero at z = -1 is ill-posed, and too small a W_dff lets
        the lifted learner diverge) and ``"rational"``
        (:class:`~sdff.rational.RationalBasisILC`, first-order denominators starting at
        the time constant ``rational_tau0``).
    """
    bm = beam_model(Ts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fb = design_beam_feedback(bm)
    model = process_sensitivity(bm.G_d, fb.K)
    st = FeedforwardStructure.full()
    diff = make_differentiator("multirate", Ts)
    b = REFERENCE_BOUNDS
    y4 = dict(v_max=b["v_max"], a_max=b["a_max"], j_max=b["j_max"], s_max=b["s_max"], t_start=0.25)
    rz4 = dict(v_max=5e-3, a_max=4e-2, j_max=0.8, s_max=20.0, t_start=0.25)
    Z = ZeroTrajectory()
    references = {
        "A: y 1 mm": Reference([plan_point_to_point(b["distance"], 4, **y4), Z]),
        "y 2 mm": Reference([plan_point_to_point(2 * b["distance"], 4, **y4), Z]),
        "y 1 mm slow": Reference([plan_point_to_point(b["distance"], 4, **{**y4, "v_max": b["v_max"] / 2,
                                                                          "a_max": b["a_max"] / 4}), Z]),
        "y -1 mm": Reference([plan_point_to_point(-b["distance"], 4, **y4), Z]),
        "y 1 mm 3rd order": Reference([plan_point_to_point(b["distance"], 3, v_max=b["v_max"], a_max=b["a_max"],
                                                           j_max=b["j_max"], t_start=0.25), Z]),
        "y 1 mm + Rz 2 mrad": Reference([plan_point_to_point(b["distance"], 4, **y4),
                                         plan_point_to_point(2e-3, 4, **rz4)]),
    }

    def n_samples(ref: Any) -> int:
        return int(np.ceil(max(2.0, ref.t_end + settle) / Ts))

    def make_runner(ref: Any) -> LinearPlantRunner:
        return LinearPlantRunner(bm.G_c, Ts, n_samples(ref), reference=ref, controller=fb.K, fine=fine)

    def rational(ref: Any, N: int) -> RationalBasisILC:
        return RationalBasisILC(st.basis(ref, diff, N), model, den_order=1, names=st.names)

    learners = basis_and_lifted_learners(st, diff, model, lifted_W_dff=lifted_W_dff)
    learners["rational"] = LearnerFactory(rational, lambda lr: np.concatenate([np.zeros(lr.n_b),
                                                                               np.full(lr.n_u, rational_tau0)]))
    return {"references": references, "make_runner": make_runner, "learners": learners,
            "learn_on": "A: y 1 mm", "axis_names": ("y", "rz"), "beam": bm, "feedback": fb, "model": model,
            "structure": st, "differentiator": diff, "n_samples": n_samples}
