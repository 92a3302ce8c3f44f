"""sdff: fixed-structure sampled-data feedforward with iterative learning control.

Pure control mathematics (numpy, scipy, python-control); never imports MuJoCo or Rerun.
Equation numbers refer to Mae et al., "Fixed-structure sampled-data feedforward control
for multivariable motion systems", Mechatronics 106 (2025).

The public names below (``sdff.__all__``, the stable surface) are re-exported lazily (PEP 562):
``import sdff`` and the ``sdff`` command (e.g. ``sdff --help``) start without importing
python-control or scipy; a name's module is imported on first access (``sdff.g2``, ``from sdff
import learn``). The paper's section-6 conditions are in :mod:`sdff.defaults`.

Other packages add learners, structures and differentiators through the entry-point groups
``sdff.learners``, ``sdff.structures`` and ``sdff.differentiators`` (:mod:`sdff.registry`; a
learner factory takes a :class:`LearningProblem` and returns a :class:`Learner` with its initial
parameters; docs/guide/plugins.md).
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> submodule that defines it.
_EXPORTS: dict[str, str] = {
    "basis_matrix": "basis", "lpff": "basis",
    "BackwardDifferentiator": "differentiators", "Differentiator": "differentiators",
    "MultirateZOHDifferentiator": "differentiators", "SingleRatePoleWarning": "differentiators",
    "SingleRateZOHDifferentiator": "differentiators", "make_differentiator": "differentiators",
    "MultirateFeedforward": "inversion",
    "rms": "metrics", "rms_per_axis": "metrics",
    "FeedbackDesign": "feedback", "check_feedback": "feedback", "design_pd_notch": "feedback",
    "ConvergenceError": "ilc", "ConvergenceReport": "ilc", "ConvergenceWarning": "ilc",
    "ILCResult": "ilc", "NormOptimalILC": "ilc", "process_sensitivity": "ilc", "run_ilc": "ilc",
    "beam_model": "plants", "compliance": "plants", "g2": "plants", "g4": "plants",
    "ModalBeamParameters": "plants", "modal_model": "plants", "rigid_body_model": "plants",
    "DiscretePlantRunner": "runner", "LinearPlantRunner": "runner", "PlantRunner": "runner",
    "TrialResult": "runner",
    "FeedforwardStructure": "structure",
    "integrator_cc": "sampling", "lift": "sampling", "lifted_system": "sampling",
    "multirate_sample": "sampling", "sample": "sampling", "unlift": "sampling",
    "zoh_discretize": "sampling", "zoh_integrator": "sampling",
    "SampledDataResult": "simulate", "simulate_sampled_data": "simulate",
    "LiftedILC": "lifted_ilc", "LiftedReport": "lifted_ilc", "RationalBasisILC": "rational",
    "FlexibilityTable": "flexibility", "LearnerFactory": "flexibility", "task_flexibility": "flexibility",
    "lti_response": "lti",
    "LearningOutcome": "learning", "Learner": "learning", "LearningProblem": "learning", "NormDivergence": "learning", "RmsGrowth": "learning", "learn": "learning",
    "Choice": "registry", "Registry": "registry", "DIFFERENTIATORS": "registry", "INITIAL": "registry", "LEARNERS": "registry", "STRUCTURES": "registry",
    "PointToPoint": "trajectory", "Reference": "trajectory", "Trajectory": "trajectory",
    "ZeroTrajectory": "trajectory", "plan_point_to_point": "trajectory",
}

__all__ = sorted(_EXPORTS)


def _version() -> str:
    """Installed version of the ``sdff-hil`` distribution (``"0+unknown"`` if not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sdff-hil")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def __getattr__(name: str) -> Any:
    """Import the submodule of a public name on first access (PEP 562); ``__version__``
    is read from the installed package metadata on first access."""
    if name == "__version__":
        value = globals()["__version__"] = _version()
        return value
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sdff' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
