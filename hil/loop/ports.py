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
* :meth:`PlantPort.close` releases what the port holds (sockets, an FMU instance).

The reading is returned as a plain list: the loop's controller reads a few channels of it
at every controller sample, which a list serves fastest.

Ports are chosen by address through the transport registry (:data:`TRANSPORTS`): ``None``
or ``"inprocess"`` for the plant core, ``udp://HOST:PORT`` for a served plant,
``fmi://PATH.fmu`` for an FMU. Each transport registers itself next to its implementation
with :func:`register_transport`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from hil.model.machine import Machine
    from hil.plant.core import PlantCore
    from hil.plant.safety import Fault

__all__ = ["PlantPort", "PortRecord", "CorePort", "TRANSPORTS", "register_transport", "open_port",
           "transport_scheme"]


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


#: Transport scheme -> factory ``(address, **options) -> PlantPort``.
TRANSPORTS: dict[str, Callable[..., Any]] = {}
_LAZY_TRANSPORTS = {"udp": "hil.net.client", "fmi": "hil.fmi.port"}


def register_transport(scheme: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: register a port factory for addresses ``SCHEME://...``."""

    def deco(factory: Callable[..., Any]) -> Callable[..., Any]:
        TRANSPORTS[scheme] = factory
        return factory

    return deco


def transport_scheme(address: str | None) -> str:
    """The scheme of a plant address (``"inprocess"`` for ``None``); unknown schemes are refused."""
    if address is None or address == "inprocess":
        return "inprocess"
    if not isinstance(address, str) or "://" not in address:
        raise ValueError(f"plant must be an address SCHEME://... with SCHEME one of "
                         f"{sorted(set(TRANSPORTS) | set(_LAZY_TRANSPORTS))}; got plant={address!r}")
    scheme = address.split("://", 1)[0]
    if scheme not in TRANSPORTS and scheme not in _LAZY_TRANSPORTS:
        raise ValueError(f"plant address scheme must be one of {sorted(set(TRANSPORTS) | set(_LAZY_TRANSPORTS))}; "
                         f"got {scheme!r} in plant={address!r}")
    return scheme


def open_port(address: str, **options: Any) -> Any:
    """Open the port of ``address`` with the factory its scheme registered (imported on demand)."""
    scheme = transport_scheme(address)
    if scheme == "inprocess":
        raise ValueError("open_port needs a transport address (udp://..., fmi://...); the in-process plant is "
                         "CorePort(PlantCore(...))")
    if scheme not in TRANSPORTS:
        import importlib

        importlib.import_module(_LAZY_TRANSPORTS[scheme])
    return TRANSPORTS[scheme](address, **options)
