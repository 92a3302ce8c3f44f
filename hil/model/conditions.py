"""Defaults of the emulated machine and its trials, in one place.

The paper's conditions (section 6.2) come from :mod:`sdff.defaults`. The machine's own
numbers (I/O tick, control period, axes, inputs) are not written here: they are read, on
first use, from the ``machine.toml`` of the default machine (:data:`hil.model.machine.DEFAULT_MACHINE`),
so that ``hil`` names no axis and no rate of any machine. Code that knows its machine reads them
from its :class:`hil.model.machine.Machine` instead.
"""

from __future__ import annotations

from typing import Any

from sdff import defaults as _paper

from hil.plant.safety import DEFAULT_STROKE  # noqa: F401 - re-exported


_EAGER = ["DEFAULT_STROKE", "REFERENCE_BOUNDS", "MOTION_START", "TRIAL_DURATION", "TRIALS", "MAX_TRIAL_DURATION",
          "SENSOR_RESOLUTION"]

#: The displacement sensors' resolution, m (section 6.1): the default quantisation step.
SENSOR_RESOLUTION: float = _paper.SENSOR_RESOLUTION
#: Bounds of the paper-like 4th-order profile of the first axis (SI units): distance, v, a, j, s.
REFERENCE_BOUNDS: dict[str, float] = dict(_paper.REFERENCE_BOUNDS)
#: Start of the motion within a trial, s.
MOTION_START: float = _paper.MOTION_START
#: Length of a trial, s.
TRIAL_DURATION: float = _paper.TRIAL_DURATION
#: Longest trial accepted, s (bounds the memory a trial asks for: about 1 MB per second).
MAX_TRIAL_DURATION: float = 600.0
#: ILC trials of a campaign (the paper's 20).
TRIALS: int = _paper.N_TRIALS

#: Names read from the default machine's description (module docstring): name -> attribute of Machine.
_FROM_MACHINE = {"CONTROL_TS": "control_ts", "IO_TICK": "tick", "AXES": "axis_names", "AXIS_UNITS": "axis_units",
                 "INPUTS": "input_names", "INPUT_UNITS": "input_units"}


__all__ = _EAGER + list(_FROM_MACHINE)  # noqa: PLE0605 - the names of _FROM_MACHINE are module attributes (PEP 562)


def __getattr__(name: str) -> Any:
    if name in _FROM_MACHINE:
        from hil.model.machine import default_description

        value = getattr(default_description(), _FROM_MACHINE[name])
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
