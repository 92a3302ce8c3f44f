"""Task flexibility on the emulator: the references and factories for :func:`sdff.flexibility.task_flexibility`.

The same learners as a campaign (the fixed-structure basis ILC of eq. 44 with the full
structure (58) and the multirate ZOH differentiator, and the classic lifted ILC on the
free signal f[k]), learning model ``S G_d`` of the nominal diagonal rigid-body model with
the emulator's PD + notch feedback; the plant is the MuJoCo emulator. The references stay
within the +-1.2 mm stroke at all five sensors: the training reference A is the
campaign's (y 1 mm, 4th order, R_z = 0), and the others change the distance, the duration,
the direction, the order, and add an R_z move.
"""

from __future__ import annotations

from math import comb
from typing import Any

import numpy as np

from sdff._validation import check_int, check_positive
from sdff.flexibility import LearnerFactory, basis_and_lifted_learners
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

from hil.model.conditions import AXES, MOTION_START, REFERENCE_BOUNDS, TRIAL_DURATION

__all__ = ["emulator_case", "emulator_references"]


def emulator_references() -> dict[str, Reference]:
    """The training reference ``"A: y 1 mm"`` and five others, all within the stroke."""
    b = dict(REFERENCE_BOUNDS)
    d = b.pop("distance")
    y4 = dict(b, t_start=MOTION_START)
    slow = dict(y4, v_max=b["v_max"] / 2, a_max=b["a_max"] / 4)
    Z = ZeroTrajectory()
    rz = 4e-4  # rad: 0.1 mm at the beam's ends on top of the 1 mm move
    s = rz / d  # the R_z move's bounds scale with its distance: the same timing as y
    rz4 = {k: v * s for k, v in b.items()}
    return {
        "A: y 1 mm": Reference([plan_point_to_point(d, 4, **y4), Z], names=AXES),
        "y 0.5 mm": Reference([plan_point_to_point(0.5 * d, 4, **y4), Z], names=AXES),
        "y 1 mm slow": Reference([plan_point_to_point(d, 4, **slow), Z], names=AXES),
        "y -1 mm": Reference([plan_point_to_point(-d, 4, **y4), Z], names=AXES),
        "y 1 mm 3rd order": Reference([plan_point_to_point(d, 3, v_max=b["v_max"], a_max=b["a_max"],
                                                           j_max=b["j_max"], t_start=MOTION_START), Z], names=AXES),
        "y 1 mm + Rz 0.4 mrad": Reference([plan_point_to_point(d, 4, **y4),
                                           plan_point_to_point(rz, 4, t_start=MOTION_START, **rz4)], names=AXES),
    }


def emulator_case(*, sensor: Any = None, profile: str = "ideal", lifted_W_dff: float = 1e-6,
                  settle: float = 0.75, rational: bool = False, rational_den_order: int = 1,
                  rational_tau0: float = 1e-3) -> dict[str, Any]:
    """References, an emulator runner factory and learner factories (see the module docstring).

    Parameters
    ----------
    sensor : SensorModel, optional
        The emulator's sensor model (default: 1 um quantisation).
    profile : {"ideal", "experiment"}
        The plant's realism profile (:mod:`hil.plant.effects`).
    lifted_W_dff : float
        W_dff of the lifted learner (> 0: with W_ff = W_dff = 0 it is singular at the ZOH
        zero z = -1).
    settle : float
        Time after the end of a move that a trial still covers, s (trials last at least
        the campaign's 2 s).
    rational : bool
        Also a ``"rational"`` learner (:class:`sdff.rational.RationalBasisILC`: the same
        numerator basis over a learned denominator of order ``rational_den_order`` per
        input in the backward difference, every time constant starting at
        ``rational_tau0`` s), as in :func:`sdff.paper.beam_flexibility.linear_beam_case`.

    Returns
    -------
    dict
        ``{"references", "make_runner", "learners", "learn_on", "axis_names",
        "n_samples", "model", "structure", "differentiator", "setup"}``.
    """
    from sdff.differentiators import make_differentiator
    from sdff.ilc import process_sensitivity

    from hil.models.flexible_beam.beam_feedback import nominal_rigid_body_model
    from hil.loop.emulator import BeamEmulator
    from hil.loop.batch import EmulatorRunner
    from hil.campaign.setup import TrialSetup, make_structure

    setup = TrialSetup.build(sensor=sensor, profile=profile)
    emu, K = setup.emulator, setup.feedback.K
    model = process_sensitivity(nominal_rigid_body_model(emu.params, emu.Ts), K)
    st = make_structure("full")
    diff = make_differentiator("multirate", emu.Ts)

    def n_samples(ref: Any) -> int:
        return int(np.ceil(max(TRIAL_DURATION, ref.t_end + settle) / emu.Ts))

    def make_runner(ref: Any) -> EmulatorRunner:
        r = EmulatorRunner(emu, ref, n_samples(ref), controller=K)
        r.n_u = int(model.ninputs)
        return r

    learners = basis_and_lifted_learners(st, diff, model, lifted_W_dff=lifted_W_dff)
    if rational:
        tau0 = check_positive("rational_tau0", rational_tau0)
        order = check_int("rational_den_order", rational_den_order, minimum=1)
        learners["rational"] = _rational_learner(st, diff, model, order, tau0)
    assert isinstance(emu, BeamEmulator)
    return {"references": emulator_references(), "make_runner": make_runner, "learners": learners,
            "learn_on": "A: y 1 mm", "axis_names": AXES, "n_samples": n_samples, "model": model,
            "structure": st, "differentiator": diff, "setup": setup}


def _rational_learner(st: Any, diff: Any, model: Any, order: int, tau0: float) -> LearnerFactory:
    """:class:`sdff.rational.RationalBasisILC` on the structure's basis, a denominator of
    ``order`` per input, every time constant starting at ``tau0`` s."""
    from sdff.rational import RationalBasisILC

    def rational_learner(ref: Any, N: int) -> RationalBasisILC:
        return RationalBasisILC(st.basis(ref, diff, N), model, den_order=order, names=st.names)

    def rational_initial(lr: RationalBasisILC) -> np.ndarray:
        # every input's denominator (1 + tau0 delta)^order: stable, nonzero (see sdff.rational)
        a = [comb(order, l) * tau0**l for l in range(1, order + 1)]
        return np.concatenate([np.zeros(lr.n_b), np.tile(a, lr.n_u)])

    return LearnerFactory(rational_learner, rational_initial)
