"""hil: a MuJoCo hardware-in-the-loop emulator of motion machines described by machine folders.

Depends on sdff and mujoco; rerun is imported only by :mod:`hil.sinks.rerun` (streaming).

The stable surface is ``hil.__all__`` (:mod:`hil.api`; docs/tutorials/python.md): load a
machine, build a scenario, run one trial or a campaign, bring your own feedback controller,
open a port, read a run folder, write a sink. The names are re-exported lazily (PEP 562), so
that ``import hil`` and the ``hil`` command (e.g. ``hil serve``) start without importing every
module. Everything else is importable from its own module (``hil.model.beam.BeamParameters``,
``hil.loop.batch.BatchedRunner``, ...) and may change between versions; the Gymnasium
environment is :mod:`hil.gym`.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> the module (under hil) that defines it.
_EXPORTS = {
    # machines
    "load_machine": "model.machine", "Machine": "model.machine", "MachineError": "model.machine",
    # scenarios
    "scenario": "api", "Scenario": "campaign.scenario", "ScenarioError": "campaign.scenario",
    # one trial, a campaign
    "build": "api", "Setup": "campaign.setup", "run_trial": "api", "EmulatorTrial": "loop.trial",
    "run_campaign": "api", "CampaignError": "campaign.learn",
    # your own feedback controller
    "user_feedback": "loop.controller", "UserFeedback": "loop.controller", "ControllerRefused": "loop.controller",
    "save_controller": "api",
    # ports and run folders
    "open_port": "api", "PlantPort": "loop.ports", "check_port": "loop.conformance", "open_run": "api",
    "RunFolder": "campaign.runfolder", "read_run": "campaign.records", "RunRecord": "campaign.records",
    "RecordError": "campaign.records",
    # sinks (a campaign's observers; plug-ins register in hil.sinks.base.SINKS)
    "CampaignSink": "sinks.base", "CampaignInfo": "sinks.base", "TrialRecord": "sinks.base",
}

#: Names the top level exported before its stable surface: where they live now.
_MOVED = {
    "IO_TICK": "model.conditions", "BeamParameters": "models.flexible_beam.beam_mjcf",
    "decoupling_matrices": "models.flexible_beam.beam_mjcf", "default_model_path": "models.flexible_beam.beam_mjcf",
    "generate_mjcf": "models.flexible_beam.beam_mjcf", "load_model": "models.flexible_beam.beam_mjcf",
    "design_feedback": "models.flexible_beam.beam_feedback",
    "nominal_rigid_body_model": "models.flexible_beam.beam_feedback",
    "CONTROL_TS": "model.conditions", "BeamEmulator": "loop.emulator", "PlantCore": "plant.core",
    "Block": "plant.core", "ActuatorModel": "plant.io", "SensorModel": "plant.io", "Fault": "plant.safety",
    "SafetyLimits": "plant.safety", "CoilHeat": "plant.safety", "Effects": "plant.effects",
    "profile_effects": "plant.effects", "ControllerBlock": "loop.controller", "EmulatorRunner": "loop.batch",
    "BatchedRunner": "loop.batch", "TrialJob": "loop.batch", "RunFolderCorrupt": "campaign.runfolder",
    "RunFolderLocked": "campaign.runfolder", "resolve_scenario": "campaign.scenario",
    "resolve": "campaign.scenario", "TrialSetup": "campaign.setup", "run_default_trial": "campaign.setup",
    "learn": "campaign.learn", "SINKS": "sinks.base", "final_theta": "campaign.reuse",
    "run_with_theta": "campaign.reuse", "PlantClient": "net.client", "UdpPlantRunner": "net.client",
    "UdpPort": "net.client", "PlantServer": "net.server", "ServerConfig": "net.server",
    "RealtimeOptions": "net.realtime", "RealtimeRefused": "net.realtime", "MarginRefused": "net.realtime",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    if name in _MOVED:
        raise AttributeError(f"hil.{name} is not part of hil's stable surface; import it from its module: "
                             f"from hil.{_MOVED[name]} import {name}")
    raise AttributeError(f"module 'hil' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
