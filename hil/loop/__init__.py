"""The control loop: the controller block, one trial, and the runners built on the plant core."""

from __future__ import annotations

from hil.loop.controller import ControllerBlock, controller_matrices
from hil.loop.batch import BatchedRunner, EmulatorRunner, TrialJob
from hil.loop.trial import EmulatorTrial, assemble_trial, run_trial, to_trial_result
from hil.loop.conformance import PortConformanceError, check_port

__all__ = ["ControllerBlock", "controller_matrices", "BatchedRunner", "EmulatorRunner", "TrialJob",
           "EmulatorTrial", "assemble_trial", "run_trial", "to_trial_result", "check_port", "PortConformanceError"]
