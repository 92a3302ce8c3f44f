"""Sensor and actuator models of the emulated machine's I/O.

* :class:`SensorModel`: contactless displacement sensors with quantisation (1 um
  resolution by default), optional Gaussian noise and an optional delay in I/O ticks.
* :class:`ActuatorModel`: current-driven voice coils, ``force = k_f * current``, with the
  amplifier's current saturation and an optional DAC quantisation of the current.

Each effect can be switched off for noise-free studies; a seed makes noisy runs
reproducible. Both are applied by :class:`hil.plant.core.PlantCore`, the one place that
runs the machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sdff._validation import check_int, check_nonnegative, check_positive
from sdff.defaults import SENSOR_RESOLUTION

__all__ = ["SensorModel", "ActuatorModel"]

_INF = float("inf")


@dataclass(frozen=True)
class SensorModel:
    """Displacement sensor model.

    Parameters
    ----------
    resolution : float
        Quantisation step in m (> 0), or 0 for none. Default 1e-6 (paper: ~1 um).
    noise_std : float
        Standard deviation of additive white Gaussian noise in m (>= 0). Default 0.
    delay_ticks : int
        Measurement delay in 1024 Hz I/O ticks (>= 0). Default 0.
    seed : int or None
        Seed of the noise generator (a trial's noise is drawn from
        ``default_rng([seed, trial_index])``).
    """

    resolution: float = SENSOR_RESOLUTION
    noise_std: float = 0.0
    delay_ticks: int = 0
    seed: int | None = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "resolution", check_nonnegative("resolution", self.resolution))
        object.__setattr__(self, "noise_std", check_nonnegative("noise_std", self.noise_std))
        object.__setattr__(self, "delay_ticks", check_int("delay_ticks", self.delay_ticks, minimum=0))
        if self.seed is not None:
            object.__setattr__(self, "seed", check_int("seed", self.seed, minimum=0))

    @classmethod
    def ideal(cls) -> "SensorModel":
        """No quantisation, no noise, no delay."""
        return cls(resolution=0.0, noise_std=0.0, delay_ticks=0)

    def noise_generator(self, trial_index: int = 0) -> np.random.Generator | None:
        """The noise generator of a trial, ``default_rng([seed, trial_index])`` (None: no noise).

        Rows of noise are drawn from it tick after tick, ``normal(0, noise_std, (n, n_sensors))``;
        drawing in blocks of any size gives the same stream as one big draw.
        """
        if self.noise_std == 0.0:
            return None
        return np.random.default_rng([0 if self.seed is None else self.seed, int(trial_index)])


@dataclass(frozen=True)
class ActuatorModel:
    """Current-driven voice-coil actuator model.

    Parameters
    ----------
    force_constant : float
        k_f in N/A (> 0).
    current_limit : float
        Amplifier current limit, +-A (> 0).
    current_resolution : float
        DAC quantisation of the current command in A (0 = none). Default 0.
    max_saturated_ticks : int
        A trial is aborted when any actuator stays saturated (driven at its current limit,
        clipped or exactly at it) for more than this many consecutive I/O ticks (like an
        amplifier's I^2t protection). Default 102 (0.1 s).
    """

    force_constant: float = 4.0
    current_limit: float = 1.5
    current_resolution: float = 0.0
    max_saturated_ticks: int = 102

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_constant", check_positive("force_constant", self.force_constant))
        object.__setattr__(self, "current_limit", check_positive("current_limit", self.current_limit))
        object.__setattr__(self, "current_resolution",
                           check_nonnegative("current_resolution", self.current_resolution))
        object.__setattr__(self, "max_saturated_ticks",
                           check_int("max_saturated_ticks", self.max_saturated_ticks, minimum=1))

    @property
    def force_limit(self) -> float:
        """Largest force an actuator can deliver, N."""
        return self.force_constant * self.current_limit

    def drive(self, currents: Sequence[float]) -> tuple[list[float], bool]:
        """The current amplifier: DAC quantisation, then clipping to the current limit.

        Parameters
        ----------
        currents : sequence of float
            Commanded currents, one per actuator, A.

        Returns
        -------
        applied : list of float
            The currents the amplifier drives, A.
        saturated : bool
            Whether any actuator drives its limit: a command at or beyond +-``current_limit``
            (after the DAC), clipped to it if beyond. The coil carries the limit current either
            way, so the saturation rules (the consecutive-tick trip, the I^2t account) count
            the tick at the limit too, not only a clipped one.
        """
        res, lim = self.current_resolution, self.current_limit
        out = []
        saturated = False
        for c in currents:
            c = float(c)
            if not -_INF < c < _INF:
                raise ValueError(f"currents must be finite; got currents={list(currents)!r}")
            if res:
                c = round(c / res) * res
            if c >= lim or c <= -lim:
                saturated = True
                c = lim if c > 0 else -lim
            out.append(c)
        return out, saturated
