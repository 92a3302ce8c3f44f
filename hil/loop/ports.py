"""The plant port: the contract every plant offers the trial loop, in one place.

A *port* is a machine the loop can drive, whatever carries the signals: the in-process plant
core (:class:`CorePort`), a served plant over UDP (:class:`hil.net.client.UdpPort`), an FMU
(:mod:`hil.fmi`). The one trial loop, :func:`hil.loop.trial.run_trial`, talks to nothing
else; a transport is an adapter of this contract, never a loop of its own.

Sampling semantics (the plant core's, which every port reproduces):

* :meth:`PlantPort.start` starts a trial from rest at tick 0 and returns the measured
  reading of tick 0 (the sensors, in the machine's order and units);
* :meth:`PlantPort.hold` drives the actuator currents on ticks ``i .. i + n - 1`` (a
  zero-order hold) and returns the measured reading of tick ``i + n``, the last of the ``n``
  readings of the hold, and the fault the hold raised (the first one) or ``None``; the ``n``
  readings themselves are kept by the port and returned, for the whole trial, by
  :meth:`PlantPort.record`;
* :meth:`PlantPort.describe` gives the port's configuration as a JSON-friendly dict (the
  loop copies its ``substeps``, ``sensor`` and ``actuator`` into the trial's ``info``; an
  empty dict is a valid answer);
* :meth:`PlantPort.points` gives the world coordinates of the machine's points at the
  current tick, an ``(P, 3)`` array, for a 3-D view (the loop calls it only when asked to
  record them); a port that cannot observe them raises :class:`NotImplementedError`;
* :meth:`PlantPort.close` releases what the port holds (sockets, an FMU instance).

That is everything :func:`hil.loop.trial.run_trial` calls. :func:`hil.loop.conformance.check_port`
checks a port against these rules (a transport's author runs it on their port).

The reading is returned as a plain list: the loop's controller reads a few channels of it
at every controller sample, which a list serves fastest.

Transports
----------
Ports are chosen by address through one registry, :data:`hil.loop.transports.TRANSPORTS`
(``udp://``, ``fmi://`` and other packages' schemes from the entry-point group
``hil.transports``); its names are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from hil.model.machine import Machine
    from hil.plant.core import PlantCore
    from hil.plant.safety import Fault

__all__ = ["PlantPort", "PortRecord", "CorePort"]

#: Names of :mod:`hil.loop.transports`, re-exported here on first use (a port's user, e.g. an FMU's
#: slave importing :class:`CorePort`, does not load the registry).
_TRANSPORT_NAMES = ("Transport", "TRANSPORTS", "register_transport", "open_port", "open_plant", "transport",
                    "transport_scheme", "check_port_machine")


def __getattr__(name: str) -> Any:
    if name in _TRANSPORT_NAMES:
        from hil.loop import transports

        return getattr(transports, name)
    raise AttributeError(f"module 'hil.loop.ports' has no attribute {name!r}")


@dataclass
class PortRecord:
    """What a port recorded of the current trial: one row per tick ``0 .. capacity``.

    Rows of ticks the trial has not reached (after a fault) are NaN.

    Attributes
    ----------
    measured : ndarray, shape (capacity + 1, n_sensors)
        The measured readings (what the sensors reported), in the machine's units.
    raw : ndarray or None, shape (capacity + 1, n_sensors)
        The true readings (no noise, quantisation or delay); ``None`` when the port cannot
        observe them (a served plant: only what crosses the wire is known).
    applied : ndarray, shape (capacity + 1, n_actuators)
        The currents the amplifier drove on each tick, A (NaN where no command was applied
        yet, e.g. the current tick).
    """

    measured: np.ndarray
    raw: np.ndarray | None
    applied: np.ndarray


@runtime_checkable
class PlantPort(Protocol):
    """The contract of a plant the trial loop can drive (module docstring).

    Attributes
    ----------
    machine : hil.model.machine.Machine
        What the port serves: channel names, units and counts, the I/O tick, the decoupling.
    """

    machine: Machine

    def start(self, trial_index: int, *, capacity: int) -> tuple[list[float], Fault | None]:
        """Start trial ``trial_index`` from rest; the reading of tick 0 and a fault at tick 0, if any.

        ``trial_index`` selects the trial's noise stream (with the seed the plant was
        configured with); ``capacity`` is the number of ticks the trial will hold.
        """
        ...  # pragma: no cover

    def hold(self, currents: list[float], n: int) -> tuple[list[float], Fault | None]:
        """Hold ``currents`` (A, one per actuator) for ``n`` ticks; the last reading and the fault."""
        ...  # pragma: no cover

    def record(self) -> PortRecord:
        """The current trial's readings and currents so far (:class:`PortRecord`)."""
        ...  # pragma: no cover

    def describe(self) -> dict[str, Any]:
        """The port's configuration, JSON-friendly (``substeps``, ``sensor``, ``actuator`` when known)."""
        ...  # pragma: no cover

    def points(self) -> np.ndarray:
        """World coordinates ``(P, 3)`` of the machine's points now; NotImplementedError if not observable."""
        ...  # pragma: no cover

    def close(self) -> None:
        """Release the port's resources; the port cannot be used afterwards."""
        ...  # pragma: no cover


class CorePort:
    """The in-process plant core as a port (:class:`hil.plant.core.PlantCore`).

    :meth:`hold` is the core's fast path (:meth:`PlantCore.advance` with
    :meth:`PlantCore.measured_now`): the tape's measured and applied rows are filled in one
    vectorised pass when :meth:`record` reads them.

    Parameters
    ----------
    core : PlantCore
    """

    def __init__(self, core: PlantCore) -> None:
        self.core = core
        self.machine = core.machine
        self.hold = self._hold  # an attribute: one call less per controller sample

    def start(self, trial_index: int, *, capacity: int) -> tuple[list[float], Fault | None]:
        blk = self.core.start(trial_index, capacity=capacity)
        return self.core.measured_now(), blk.fault

    def _hold(self, currents: list[float], n: int) -> tuple[list[float], Fault | None]:
        core = self.core
        fault = core.advance(currents, n)
        return core.measured_now(), fault

    def record(self) -> PortRecord:
        tape = self.core.tape
        if tape is None:
            raise RuntimeError("record needs a trial; call start() first")
        return PortRecord(tape.meas, tape.raw, tape.applied)

    def points(self) -> np.ndarray:
        """World coordinates of the machine's points for the current state (the 3D view)."""
        return self.core.beam_points()

    def describe(self) -> dict[str, Any]:
        """The machine's configuration as a JSON-friendly dict."""
        return self.core.describe()

    def close(self) -> None:
        """Nothing to release (the core stays usable)."""
