"""Transports: how a plant port is reached from an address, in one registry (:data:`TRANSPORTS`).

The port contract is :mod:`hil.loop.ports`; this module chooses the port by address: ``None`` or
``"inprocess"`` for the plant core, ``udp://HOST:PORT`` for a served plant
(:class:`hil.net.client.UdpTransport`), ``fmi://PATH.fmu`` for an FMU
(:class:`hil.fmi.port.FmiTransport`), and any scheme another package registers through the
entry-point group ``hil.transports``, without editing this project::

    # the other package's pyproject.toml
    [project.entry-points."hil.transports"]
    myrig = "myrig.transport:MyRigTransport"   # a Transport subclass (or a port factory)

A transport is a :class:`Transport`: :meth:`Transport.port` builds its port from an address
and options (what :func:`open_port` calls); :meth:`Transport.open` builds it for a
campaign's machine and scenario (what a campaign and ``hil trial`` call);
:meth:`Transport.check` runs before anything is written (``--plant`` on the command line).
An entry point may also name a plain port factory ``(address, **options) -> PlantPort``:
it becomes a transport whose :meth:`~Transport.open` checks the port's machine. The registry
is an :class:`sdff.registry.Registry`: the library's schemes and the plug-ins' are listed by
name and imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, ClassVar, Mapping

import numpy as np

from sdff.registry import Choice, Registry

from hil.loop.ports import PlantPort

if TYPE_CHECKING:  # pragma: no cover
    from hil.model.machine import Machine

__all__ = ["Transport", "TRANSPORTS", "register_transport", "open_port", "open_plant", "transport",
           "transport_scheme", "check_port_machine"]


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
