"""The paper's section-6 conditions, in one place for :mod:`sdff` and :mod:`hil`.

Mae et al., "Fixed-structure sampled-data feedforward control for multivariable motion
systems", Mechatronics 106 (2025), section 6.2 (conditions) and 6.3-6.5 (learning).
Where the paper gives no number (the reference's bounds, the motion start, the trial
length) the value is our documented choice, resembling Fig. 10.

This module imports nothing beyond the standard library, so that reading a default
never pulls in numpy, scipy or python-control.

Attributes
----------
CONTROL_TS : float
    Controller sampling time ``Ts = 1 / F_s`` with ``F_s = 128 Hz`` (section 6.2).
FINE : int
    Fine-grid factor for the continuous-time error e(t): 1024 Hz / 128 Hz = 8
    (section 6.2, "measured in 8 times higher sampling frequency").
REFERENCE_BOUNDS : Mapping[str, float]
    The y reference (SI units): a 4th-order point-to-point move (eq. 22's r(t), Fig. 10)
    of ``distance`` = 1 mm with the velocity, acceleration, jerk and snap bounds
    ``v_max``, ``a_max``, ``j_max``, ``s_max`` (about 0.97 s of motion). R_z = 0.
    Read-only; copy it (``dict(REFERENCE_BOUNDS)``) to change a bound.
MOTION_START : float
    Time (s) at which the y move starts in every trial (rest before it).
TRIAL_DURATION : float
    Length of one trial (s); it covers the move and its settling.
ILC_WEIGHTS : Mapping[str, float]
    Norm-optimal ILC weights of eq. (44)-(46) as used in section 6.3: ``W_e = I``,
    ``W_ff = W_dff = O`` (given as the scalars multiplying I).
N_TRIALS : int
    Number of learning trials (iterations) of sections 6.4-6.5.
SENSOR_RESOLUTION : float
    Resolution of the fiber-optic displacement sensors, m (section 6.1: "about 1 um"); the
    emulator quantises its measurements to it by default.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

__all__ = [
    "CONTROL_TS",
    "FINE",
    "ILC_WEIGHTS",
    "MOTION_START",
    "N_TRIALS",
    "REFERENCE_BOUNDS",
    "SENSOR_RESOLUTION",
    "TRIAL_DURATION",
]

CONTROL_TS: float = 1.0 / 128.0
FINE: int = 8
REFERENCE_BOUNDS: Mapping[str, float] = MappingProxyType(
    {"distance": 1e-3, "v_max": 1.5e-3, "a_max": 1e-2, "j_max": 0.1, "s_max": 2.0}
)
MOTION_START: float = 0.25
TRIAL_DURATION: float = 2.0
ILC_WEIGHTS: Mapping[str, float] = MappingProxyType({"W_e": 1.0, "W_ff": 0.0, "W_dff": 0.0})
N_TRIALS: int = 20
SENSOR_RESOLUTION: float = 1e-6
