"""hil: a MuJoCo hardware-in-the-loop emulator of the paper's flexible-beam setup.

Depends on sdff and mujoco; rerun is imported only by :mod:`hil.sinks.rerun` (streaming).
The public names below are re-exported lazily (PEP 562), so that ``import hil`` and the
``hil`` command (e.g. ``hil serve``) start without importing every module.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "IO_TICK": "model.conditions", "BeamParameters": "models.flexible_beam.beam_mjcf",
    "decoupling_matrices": "models.flexible_beam.beam_mjcf", "default_model_path": "models.flexible_beam.beam_mjcf",
    "generate_mjcf": "models.flexible_beam.beam_mjcf", "load_model": "models.flexible_beam.beam_mjcf",
    "CampaignError": "campaign.learn", "run_campaign": "campaign.learn",
    "design_feedback": "models.flexible_beam.beam_feedback",
    "nominal_rigid_body_model": "models.flexible_beam.beam_feedback",
    "CONTROL_TS": "model.conditions",
    "BeamEmulator": "loop.emulator",
    "PlantCore": "plant.core", "Block": "plant.core",
    "ActuatorModel": "plant.io", "SensorModel": "plant.io",
    "Fault": "plant.safety", "SafetyLimits": "plant.safety", "CoilHeat": "plant.safety",
    "Effects": "plant.effects", "profile_effects": "plant.effects",
    "ControllerBlock": "loop.controller", "EmulatorTrial": "loop.trial", "run_trial": "loop.trial",
    "EmulatorRunner": "loop.batch", "BatchedRunner": "loop.batch", "TrialJob": "loop.batch",
    "CampaignInfo": "sinks.base", "CampaignSink": "sinks.base", "TrialRecord": "sinks.base",
    "RunFolder": "campaign.runfolder", "RunFolderCorrupt": "campaign.runfolder", "RunFolderLocked": "campaign.runfolder",
    "ScenarioError": "campaign.scenario", "resolve_scenario": "campaign.scenario", "Scenario": "campaign.scenario",
    "resolve": "campaign.scenario",
    "TrialSetup": "campaign.setup", "run_default_trial": "campaign.setup", "Setup": "campaign.setup",
    "build": "campaign.setup", "learn": "campaign.learn", "SINKS": "sinks.base",
    "final_theta": "campaign.reuse", "run_with_theta": "campaign.reuse",
    "PlantClient": "net.client", "UdpPlantRunner": "net.client", "UdpPort": "net.client",
    "PlantServer": "net.server", "ServerConfig": "net.server",
    "RealtimeOptions": "net.realtime", "RealtimeRefused": "net.realtime", "MarginRefused": "net.realtime",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hil' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
