"""The plant: the emulated machine's physics, I/O models and safety, stepped in one place."""

from __future__ import annotations

from hil.plant.core import POINT_GROUPS, Block, PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import DEFAULT_STROKE, FAULT_KINDS, Fault, SafetyLimits

__all__ = ["PlantCore", "Block", "POINT_GROUPS", "ActuatorModel", "SensorModel",
           "SafetyLimits", "Fault", "FAULT_KINDS", "DEFAULT_STROKE"]
