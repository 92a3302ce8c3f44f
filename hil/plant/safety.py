"""Safety functions of the emulated machine: limits, faults and the one set of reason texts.

Every path that runs the machine (the in-process runner, the batched runner, the UDP
server) gets its faults from :class:`hil.plant.core.PlantCore`, so a trip happens at the
same tick and reads the same everywhere.

* ``stroke``: a *true* sensor displacement beyond :attr:`SafetyLimits.stroke` at a tick;
* ``non_finite``: a non-finite sensor reading (a numerical blow-up; MuJoCo's silent
  auto-reset is disabled so that it shows);
* ``overcurrent``: an actuator driven at the amplifier's current limit (clipped to it, or
  commanded exactly at it) for more than ``ActuatorModel.max_saturated_ticks`` consecutive
  I/O ticks (counted per tick);
* ``watchdog``: the served plant only (:mod:`hil.net.server`), no valid command in time.

A fault is latched: from its tick on the amplifier drives zero current until the plant is
restarted (or, on the served plant, the fault is cleared).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from sdff._validation import check_positive

__all__ = ["SafetyLimits", "Fault", "FAULT_KINDS", "stroke_reason", "non_finite_reason",
           "overcurrent_reason", "watchdog_reason", "heat_reason", "CoilHeat", "DEFAULT_STROKE"]

#: Default stroke limit, m: the +-1 mm stroke with a margin (the end stop is at 1.5 mm).
DEFAULT_STROKE: float = 1.2e-3

#: Fault kinds, in the order of their status bits on the served plant.
FAULT_KINDS: tuple[str, ...] = ("watchdog", "stroke", "non_finite", "overcurrent")


@dataclass(frozen=True)
class SafetyLimits:
    """Abort conditions of a trial.

    Parameters
    ----------
    stroke : float
        Largest allowed |displacement| at any of the five sensors, m (> 0). Default
        :data:`DEFAULT_STROKE`.
    """

    stroke: float = DEFAULT_STROKE

    def __post_init__(self) -> None:
        object.__setattr__(self, "stroke", check_positive("stroke", self.stroke))


@dataclass(frozen=True)
class Fault:
    """A latched trip of the machine.

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    tick : int
        The I/O tick of the trip: from this tick on the actuators are off. For ``stroke``
        and ``non_finite`` the reading of this tick is the offending one.
    reason : str
        One line for humans (the same text in every path).
    """

    kind: str
    tick: int
    reason: str

    def time(self, tick_s: float) -> float:
        """Time of the trip within the trial, s."""
        return self.tick * tick_s


def _at(tick: int, tick_s: float) -> str:
    return f"at t={tick * tick_s:.6f} s (tick {tick})"


def stroke_reason(row: Sequence[float], stroke: float, tick: int, tick_s: float,
                  names: Sequence[str] | None = None) -> str:
    """Reason text of a stroke trip; ``row`` holds the true displacements of the sensors ``names``, m."""
    r = np.asarray(row, dtype=float)
    s = int(np.argmax(np.abs(r)))
    name = f"s{s + 1}" if names is None else names[s]
    return (f"stroke exceeded: sensor {name} at {r[s] * 1e3:+.4f} mm, limit "
            f"+-{stroke * 1e3:.3f} mm, {_at(tick, tick_s)}")


def non_finite_reason(tick: int, tick_s: float) -> str:
    """Reason text of a non-finite reading."""
    return f"non-finite sensor reading {_at(tick, tick_s)}"


def overcurrent_reason(currents: Sequence[float], limit: float, max_ticks: int, tick: int,
                       tick_s: float) -> str:
    """Reason text of an overcurrent (I^2t-like) trip."""
    cur = [round(float(c), 4) for c in currents]
    return (f"actuator saturated for more than {max_ticks} ticks ({max_ticks * tick_s * 1e3:.1f} ms): "
            f"currents {cur} A at limit +-{limit} A, {_at(tick, tick_s)}")


def watchdog_reason(silence_s: float, limit_s: float, tick: int, tick_s: float) -> str:
    """Reason text of a watchdog trip of the served plant."""
    return (f"watchdog: no valid command for {silence_s * 1e3:.2f} ms (limit {limit_s * 1e3:.2f} ms); "
            f"actuators off {_at(tick, tick_s)}. The controller missed its real-time deadlines (a busy "
            f"machine or a slow client): serve with --mode lockstep to have the plant wait for each command")



def heat_reason(heat: float, limit: float, tick: int, tick_s: float) -> str:
    """Reason text of a trip of the amplifier's I^2t account (:class:`CoilHeat`)."""
    return (f"amplifier I2t: coil heat {heat:.0f} above its limit {limit:.0f} (a tick at the current limit "
            f"adds the cooling factor, any other removes 1; a realtime plant also cools with wall-clock time), "
            f"{_at(tick, tick_s)}")


class CoilHeat:
    """The amplifier's I^2t account: heat that belongs to the coil, not to a trial or a session.

    A tick on which the amplifier drives an actuator at its current limit (saturated:
    clipped to it or commanded exactly at it, :meth:`hil.plant.io.ActuatorModel.drive`; the
    coil carries the limit current either way) adds ``cooling``; any other tick removes 1
    (floored at 0). With a wall clock (a realtime plant), wall-clock time that passes beyond
    the plant time of the ticks (an idle machine between trials) removes 1 per tick length,
    so the coil cools as a real one would; without one (``clock=None``: a lockstep plant,
    whose time is the simulated time of its ticks) only the ticks count, so a run gives the
    same trips however fast its client is. A saturated tick that finds the heat above
    ``cooling * max_saturated_ticks`` trips OVERCURRENT. From a cold coil this rule trips one
    tick later than the plant core's consecutive-saturation rule, so the core's trip comes
    first; the account persists across RESET, reconnect and takeover, so the duty cycle of
    repeated saturating trials is limited to about ``1 / (cooling + 1)``.

    Parameters
    ----------
    cooling : int
        Heating per saturated tick in units of the per-tick cooling (>= 1).
    max_saturated_ticks : int
        The actuator's consecutive-saturation limit (the heat limit is ``cooling`` times it).
    tick_ns : int
        The I/O tick, ns.
    clock : callable or None
        ``() -> int`` wall-clock nanoseconds (``time.perf_counter_ns``; a test's clock), or
        None: the plant's simulated time only (the ticks accounted by :meth:`add`).
    """

    def __init__(self, cooling: int, max_saturated_ticks: int, tick_ns: int, clock: Any) -> None:
        self.cooling = int(cooling)
        self.limit = float(self.cooling * int(max_saturated_ticks))
        self.tick_ns = int(tick_ns)
        self.clock = clock
        self.value = 0.0
        self.trips = 0
        self._last = clock() if clock is not None else 0

    def cool_wall(self, n_ticks: int) -> None:
        """Before ``n_ticks`` ticks run: cool for the wall-clock time beyond their plant time
        since the last call (nothing without a wall clock)."""
        if self.clock is None:
            return
        now = self.clock()
        excess = now - self._last - n_ticks * self.tick_ns
        self._last = now
        if excess > 0 and self.value:
            self.value = max(0.0, self.value - excess / self.tick_ns)

    def trips_now(self, saturated: bool) -> bool:
        """Whether a tick that would drive saturated current trips (heat above the limit)."""
        return saturated and self.value > self.limit

    def add(self, n_saturated: int, n_other: int) -> None:
        """Account ticks: ``n_saturated`` driven at the current limit, ``n_other`` not (in this order)."""
        self.value = max(0.0, self.value + n_saturated * self.cooling - n_other)

    def safe_for(self, n: int) -> bool:
        """Whether ``n`` ticks cannot trip whatever they drive (a hold may skip the per-tick rule)."""
        return self.value + self.cooling * (n - 1) <= self.limit
