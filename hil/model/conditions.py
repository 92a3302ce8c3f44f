"""Defaults of the emulated machine and its trials, in one place.

The paper's conditions (section 6.2) come from :mod:`sdff.defaults`; the machine's own numbers
(I/O tick, stroke) from :mod:`hil.model.beam` and :mod:`hil.plant.safety`. Everything else in
``hil`` (scenario defaults, CLI defaults, the trial set-up) reads them from here.
"""

from __future__ import annotations

from sdff import defaults as _paper

from hil.model.beam import IO_TICK
from hil.plant.safety import DEFAULT_STROKE

__all__ = ["CONTROL_TS", "IO_TICK", "DEFAULT_STROKE", "REFERENCE_BOUNDS", "MOTION_START",
           "TRIAL_DURATION", "TRIALS", "AXES", "AXIS_UNITS", "INPUTS", "INPUT_UNITS",
           "MAX_TRIAL_DURATION", "SENSOR_RESOLUTION"]

#: The paper's controller sampling time, 1/128 s (section 6.2).
CONTROL_TS: float = _paper.CONTROL_TS
#: The displacement sensors' resolution, m (section 6.1): the default quantisation step.
SENSOR_RESOLUTION: float = _paper.SENSOR_RESOLUTION
#: Bounds of the paper-like 4th-order y profile (SI units): distance, v, a, j, s.
REFERENCE_BOUNDS: dict[str, float] = dict(_paper.REFERENCE_BOUNDS)
#: Start of the motion within a trial, s.
MOTION_START: float = _paper.MOTION_START
#: Length of a trial, s.
TRIAL_DURATION: float = _paper.TRIAL_DURATION
#: Longest trial accepted, s (bounds the memory a trial asks for: about 1 MB per second).
MAX_TRIAL_DURATION: float = 600.0
#: ILC trials of a campaign (the paper's 20).
TRIALS: int = _paper.N_TRIALS
#: Decoupled output axes and their units.
AXES: tuple[str, str] = ("y", "rz")
AXIS_UNITS: tuple[str, str] = ("m", "rad")
#: Decoupled inputs and their units.
INPUTS: tuple[str, str] = ("F_y", "T_z")
INPUT_UNITS: tuple[str, str] = ("N", "N m")
