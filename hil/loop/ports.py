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
Ports are chosen by address through one registry, :data:`TRANSPORTS` (an
:class:`sdff.registry.Registry`): ``None`` or ``"inprocess"`` for the plant core,
``udp://HOST:PORT`` for a served plant (:class:`hil.net.client.UdpTransport`),
``fmi://PATH.fmu`` for an FMU (:class:`hil.fmi.port.FmiTransport`), and any scheme another
package registers through the entry-point group ``hil.transports``, without editing this
project::

    # the other package's pyproject.toml
    [project.entry-points."hil.transports"]
    myrig = "myrig.transport:MyRigTransport"   # a Transport subclass (or a port factory)

A transport is a :class:`Transport`: :meth:`Transport.port` builds its port from an address
and options (what :func:`open_port` calls); :meth:`Transport.open` builds it for a
campaign's machine and scenario (what a campaign and ``hil trial`` call);
:meth:`Transport.check` runs before anything is written (``--plant`` on the command line).
An entry point may also name a plain port factory ``(address, **options) -> PlantPort``:
it becomes a transport whose :meth:`~Transport.open` checks the port's machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Mapping, Protocol, runtime_checkable

import numpy as np

from sdff.registry import Choice, Registry

if TYPE_CHECKING:  # pragma: no cover
    from hil.model.machine import Machine
    from hil.plant.core import PlantCore
    from hil.plant.safety import Fault

__all__ = ["PlantPort", "PortRecord", "CorePort", "Transport", "TRANSPORTS", "register_transport", "open_port",
           "open_plant", "transport", "transport_scheme", "check_port_machine"]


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


class Transport:
    """A way to reach a plant at addresses ``SCHEME://...`` (module docstring, "Transports").

    Subclass it, set :attr:`scheme`, implement :meth:`port`, and register the class (the
    entry-point group ``hil.transports``, or :func:`register_transport`). Override
    :meth:`open` to give the port the scenario's plant settings (sensor model, realism
    profile) and :meth:`check` to check an address cheaply before a campaign writes anything.

    Errors: a :class:`ValueError` for a bad address or a plant that cannot serve the request
    (exit 2 on the command line), a :class:`ConnectionError` or :class:`TimeoutError` for a
    plant that does not answer (exit 5).
    """

    #: The address scheme (``"udp"`` for ``udp://...``).
    scheme: ClassVar[str] = ""
    #: Whether the transport takes the served plant's shared secret (``--secret-file``).
    takes_secret: ClassVar[bool] = False

    def check_address(self, address: str) -> None:
        """Check the form of ``address`` (ValueError naming it); default: nothing to check."""

    def port(self, address: str, **options: Any) -> PlantPort:
        """The port of ``address`` with the transport's own options (:func:`open_port`)."""
        raise NotImplementedError(f"transport {self.scheme!r} must implement port(address, **options)")

    def open(self, address: str, *, machine: Machine, scenario: Mapping[str, Any] | None = None,
             secret: bytes | None = None) -> PlantPort:
        """The port of ``address`` for ``machine`` and the plant settings of ``scenario``.

        The default opens :meth:`port` with ``machine=machine`` and checks that it serves that
        machine (:func:`check_port_machine`); the scenario's plant settings are the
        transport's to apply (override this method).
        """
        port = self.port(address, machine=machine)
        try:
            check_port_machine(port, machine, address)
        except BaseException:
            port.close()
            raise
        return port

    def check(self, address: str, *, machine: Machine, scenario: Mapping[str, Any] | None = None,
              secret: bytes | None = None) -> None:
        """Check that ``address`` can serve ``machine`` and ``scenario`` (opens and closes a port)."""
        self.check_address(address)
        self.open(address, machine=machine, scenario=scenario, secret=secret).close()


class _FactoryTransport(Transport):
    """A plain port factory ``(address, **options) -> PlantPort`` as a transport."""

    def __init__(self, scheme: str, factory: Callable[..., Any]) -> None:
        self.scheme = scheme  # type: ignore[misc]
        self.factory = factory

    def port(self, address: str, **options: Any) -> PlantPort:
        return self.factory(address, **options)


def check_port_machine(port: Any, machine: Machine, address: str) -> None:
    """``port`` must serve ``machine``: the same actuator, sensor and axis names and I/O tick.

    Raises
    ------
    ValueError
        Naming the address, the first field that differs and both values.
    """
    got = port.machine
    for field, a, b in (("actuators", got.actuator_names, machine.actuator_names),
                        ("sensors", got.sensor_names, machine.sensor_names),
                        ("axes", got.axis_names, machine.axis_names)):
        if tuple(a) != tuple(b):
            raise ValueError(f"plant {address} must serve the machine {machine.name!r}: its {field} are {list(a)}, "
                             f"the machine's {list(b)}")
    if not np.isclose(got.tick, machine.tick, rtol=1e-12, atol=0):
        raise ValueError(f"plant {address} must run at the machine's I/O tick {machine.tick!r} s; it runs at "
                         f"{got.tick!r} s")


#: Transport scheme -> :class:`Transport` (``udp`` and ``fmi`` here, imported on first use;
#: other packages' through the entry-point group ``hil.transports``).
TRANSPORTS = Registry("transport", lazy={"udp": "hil.net.client", "fmi": "hil.fmi.port"},
                      entry_points="hil.transports")


def register_transport(scheme: str, summary: str = "") -> Callable[[Any], Any]:
    """Decorator: register a :class:`Transport` subclass, or a port factory
    ``(address, **options) -> PlantPort``, for addresses ``SCHEME://...``."""
    if not isinstance(scheme, str) or not scheme.isidentifier():
        raise ValueError(f"scheme must be an identifier (letters, digits, _); got scheme={scheme!r}")

    def deco(obj: Any) -> Any:
        doc = (summary or (getattr(obj, "__doc__", None) or "").strip().splitlines()[:1] or [""])[0]
        if isinstance(obj, type) and issubclass(obj, Transport):
            obj.scheme = scheme
        TRANSPORTS.register(Choice(scheme, doc or f"transport {scheme}", factory=obj))
        return obj

    return deco


def transport_scheme(address: str | None) -> str:
    """The scheme of a plant address (``"inprocess"`` for ``None``); unknown schemes are refused."""
    if address is None or address == "inprocess":
        return "inprocess"
    known = sorted(TRANSPORTS.names())
    forms = ", ".join(f"{k}://..." for k in known)
    if not isinstance(address, str) or "://" not in address:
        raise ValueError(f"plant must be an address SCHEME://... ({forms}); got plant={address!r}")
    scheme = address.split("://", 1)[0]
    if scheme not in known:
        raise ValueError(f"plant address scheme must be one of {known} ({forms}); got {scheme!r} in "
                         f"plant={address!r}")
    return scheme


def transport(address_or_scheme: str) -> Transport:
    """The :class:`Transport` of an address (``udp://...``) or a scheme (``"udp"``).

    Raises
    ------
    ValueError
        An unknown scheme (naming the known ones), or the in-process plant (no transport).
    LookupError
        A registered plug-in that cannot be loaded (naming its entry point).
    """
    s = address_or_scheme
    scheme = transport_scheme(s) if "://" in s else s
    if scheme == "inprocess":
        raise ValueError("the in-process plant has no transport: it is CorePort(PlantCore(...))")
    f = TRANSPORTS.get(scheme, key="plant address scheme").factory
    if isinstance(f, Transport):
        t = f
    elif isinstance(f, type) and issubclass(f, Transport):
        t = f()
    elif callable(f):
        t = _FactoryTransport(scheme, f)
    else:
        raise LookupError(f"transport {scheme!r} must be registered with a Transport or a port factory; got {f!r}")
    if not t.scheme:
        t.scheme = scheme  # type: ignore[misc]
    return t


def open_port(address: str, **options: Any) -> Any:
    """The port of ``address`` with its transport's own options (:meth:`Transport.port`)."""
    if transport_scheme(address) == "inprocess":
        raise ValueError("open_port needs a transport address (udp://..., fmi://...); the in-process plant is "
                         "CorePort(PlantCore(...))")
    return transport(address).port(address, **options)


def open_plant(address: str, *, machine: Machine, scenario: Mapping[str, Any] | None = None,
               secret: bytes | None = None) -> Any:
    """The port of ``address`` for ``machine`` and ``scenario`` (:meth:`Transport.open`)."""
    return transport(address).open(address, machine=machine, scenario=scenario, secret=secret)
