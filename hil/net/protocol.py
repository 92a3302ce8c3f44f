"""The binary UDP protocol of the served plant (``hil serve``), version 3.

Every packet starts with the four ASCII bytes ``b"HILB"`` (the magic), the protocol
version byte (3) and a packet type byte. All multi-byte fields are **little-endian**;
sensor values, times and currents are IEEE-754 float64 so that a lockstep trial through the
server equals the in-process plant bit for bit. This module is the single implementation
used by the server (:mod:`hil.net.server`) and the client (:mod:`hil.net.client`); the
page ``docs/guide/udp-protocol.md`` tabulates the same layouts for client authors (a client
written from that page alone is run by the test suite).

The row layout is the session's
-------------------------------
A reading carries the machine's ``n_s`` sensors and ``n_a`` currents: the packets that hold
readings or currents (SENSOR, COMMAND, HOLD, SENSOR_BLOCK) are sized by the server's
:class:`Layout`, which a client reads from the configuration in the STATS_REPLY (``config``:
``n_sensors``, ``n_actuators``, ``sensor_names``, ``actuator_names``, ``tick_s``,
``control_ts``, ``max_hold_ticks``). No other field depends on the machine.

Plain and sealed packets
------------------------
A server without a secret (loopback only, unless started ``--insecure``) accepts plain
packets. A server with a secret accepts only *sealed* packets of an authenticated session
(:mod:`hil.net.session`): after the HELLO / CHALLENGE handshake every packet has its plain
layout with bit 7 of the type byte set (:data:`SEALED`), followed by a 44-byte trailer:
session id (u32), counter (u64, strictly increasing per direction, checked by a sliding
anti-replay window) and ``HMAC-SHA256(K_dir, every byte before the tag)`` with the session's
key of that direction.

=====  ================  =========  ======================================================
type   name              direction  size, bytes (sealed: + 44)
=====  ================  =========  ======================================================
1      SENSOR            S -> C     32 + 8 (n_s + n_a): status, epoch, nonce, tick, time,
                                    the n_s sensors, the n_a applied currents
2      COMMAND           C -> S     24 + 8 n_a: epoch, tick, the n_a currents
3      RESET             C -> S     16: options, trial index, nonce
4      STATS_REQUEST     C -> S     16: nonce; or padded with zeros to 1200
5      STATS_REPLY       S -> C     16 + UTF-8 JSON: the full statistics to the owner, an
                                    authenticated session or a padded request (at most 3x
                                    its size: no amplification); else a small one
6      HOLD              C -> S     24 + 8 n_a: n, epoch, tick, currents held n ticks
                                    (lockstep: one packet per controller period)
7      SENSOR_BLOCK      S -> C     32 + n (16 + 8 (n_s + n_a)): the n readings of a HOLD
8      RELEASE           C -> S     16: epoch, nonce (ends the session)
9      HELLO             C -> S     140, never sealed: client nonce (padded to the size
                                    of the CHALLENGE: no amplification)
10     CHALLENGE         S -> C     140, never sealed: client nonce, server nonce, session
                                    id, the client's address, handshake tag
11     BUSY              S -> C     32: nonce, owner for (s), lease ends in (s)
12     REFUSED           S -> C     8 + text: the versions the server speaks and why a
                                    packet of another version was refused (this layout
                                    is the same in every version)
=====  ================  =========  ======================================================

Versions 1 and 2 (5 sensors and 3 currents on every reading, an authenticated version
byte 2) are no longer served: a server answers their HELLO, RESET and STATS_REQUEST with a
REFUSED packet (at most 3x the size of the request, rate-limited) and counts the drop
``bad_version``.

:func:`decode` turns bytes into one of the packet classes or raises :class:`ProtocolError`
whose ``cause`` is the drop counter the server increments (``"malformed"``,
``"bad_version"``, ``"unauthenticated"``, ``"unknown_session"``, ``"bad_auth"``,
``"replay"``, ``"unknown_type"``). The decoders are pure functions of their bytes (and of
the layout and session they are given).
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import math
import socket
import struct
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "MAGIC",
    "VERSION",
    "OLD_VERSIONS",
    "SEALED",
    "TAG_SIZE",
    "MAX_HOLD",
    "MAX_CHANNELS",
    "MAX_DATAGRAM",
    "STATS_PADDED",
    "MIN_SECRET",
    "SENSOR",
    "COMMAND",
    "RESET",
    "STATS_REQUEST",
    "STATS_REPLY",
    "HOLD",
    "SENSOR_BLOCK",
    "RELEASE",
    "HELLO",
    "CHALLENGE",
    "BUSY",
    "REFUSED",
    "TRAILER_SIZE",
    "HANDSHAKE_SIZE",
    "Layout",
    "Status",
    "TRIP_MASK",
    "RESET_CLEAR_FAULTS_ONLY",
    "SensorPacket",
    "CommandPacket",
    "HoldPacket",
    "ResetPacket",
    "ReleasePacket",
    "StatsRequest",
    "StatsReply",
    "SensorBlock",
    "BusyPacket",
    "RefusedPacket",
    "Challenge",
    "ProtocolError",
    "decode",
    "decode_refused",
    "pack_sensor",
    "pack_sensor_block",
    "pack_command",
    "pack_hold",
    "pack_reset",
    "pack_release",
    "pack_stats_request",
    "pack_stats_reply",
    "pack_refused",
    "seal",
    "sealed_sid",
    "pack_hello",
    "decode_hello",
    "pack_challenge",
    "decode_challenge",
    "pack_busy",
    "check_secret",
    "request_sizes",
    "parse_address",
    "resolve_host",
    "is_loopback",
    "format_address",
    "status_names",
]

#: The first four bytes of every packet.
MAGIC: bytes = b"HILB"
#: Protocol version (byte 4 of every packet).
VERSION: int = 3
#: Versions of earlier releases, refused with a REFUSED packet (their readings were 5 sensors
#: and 3 currents whatever the machine; version 2 was the authenticated one).
OLD_VERSIONS: tuple[int, ...] = (1, 2)
#: Bit 7 of the type byte: the packet is sealed (the 44-byte session trailer follows).
SEALED: int = 0x80
#: Size of the HMAC-SHA256 tag that ends a sealed packet, bytes.
TAG_SIZE: int = 32
#: Size of the trailer of a sealed packet: session id (u32), counter (u64), tag.
TRAILER_SIZE: int = 12 + TAG_SIZE
#: Largest datagram the server sends with readings (an Ethernet MTU's UDP payload over IPv4):
#: a SENSOR_BLOCK holds as many rows as fit (:attr:`Layout.max_hold`).
MAX_DATAGRAM: int = 1472
#: Most ticks one HOLD may hold, whatever the layout.
MAX_HOLD: int = 64
#: Most sensors (and, separately, most actuators) a layout may carry.
MAX_CHANNELS: int = 64
#: Size of a padded STATS_REQUEST, bytes: answered with at most 3x as many.
STATS_PADDED: int = 1200
#: Shortest secret accepted, bytes.
MIN_SECRET: int = 16

SENSOR, COMMAND, RESET, STATS_REQUEST, STATS_REPLY, HOLD, SENSOR_BLOCK, RELEASE = 1, 2, 3, 4, 5, 6, 7, 8
HELLO, CHALLENGE, BUSY, REFUSED = 9, 10, 11, 12
_TYPE_NAMES = {SENSOR: "SENSOR", COMMAND: "COMMAND", RESET: "RESET", STATS_REQUEST: "STATS_REQUEST",
               STATS_REPLY: "STATS_REPLY", HOLD: "HOLD", SENSOR_BLOCK: "SENSOR_BLOCK", RELEASE: "RELEASE",
               HELLO: "HELLO", CHALLENGE: "CHALLENGE", BUSY: "BUSY", REFUSED: "REFUSED"}

_PREFIX = struct.Struct("<4sBB")                # magic, version, type
_SENSOR_HEAD = struct.Struct("<4sBBHIIQd")       # 32 bytes + n_s + n_a float64
_COMMAND_HEAD = struct.Struct("<4sBBHIIQ")       # 24 bytes + n_a float64 (HOLD: the u16 at offset 6 is n)
_RESET = struct.Struct("<4sBBHII")               # 16 bytes
_STATS_REQUEST = struct.Struct("<4sBBHII")       # 16 bytes
_STATS_HEAD = struct.Struct("<4sBBHII")          # 16 bytes + JSON
_RELEASE = struct.Struct("<4sBBHII")             # 16 bytes: reserved, epoch, nonce
_BLOCK_HEAD = struct.Struct("<4sBBHIIQH6x")      # 32 bytes: status, epoch, nonce, first tick, n
_ROW_HEAD = struct.Struct("<H6xd")               # 16 bytes + n_s + n_a float64: status, time
_BUSY = struct.Struct("<4sBBHIdd4x")             # 32 bytes: reserved, nonce, owner for s, lease ends in s
_REFUSED = struct.Struct("<4sBBBBH")             # 10 bytes + text: lowest, highest version, text length
_CHALLENGE = struct.Struct("<4sBB2xI16s16sB63s")  # 108 bytes + tag: sid, cn, sn, peer address (len, text)
_HELLO = struct.Struct("<4sBB2x16s")              # 24 bytes, padded to the CHALLENGE's size
_TRAILER = struct.Struct("<IQ")                  # session id, counter
HANDSHAKE_SIZE = _CHALLENGE.size + TAG_SIZE      # 140 bytes
assert (_SENSOR_HEAD.size, _COMMAND_HEAD.size, _RESET.size, _BLOCK_HEAD.size, _ROW_HEAD.size) == (32, 24, 16, 32, 16)

#: Largest JSON payload of a STATS_REPLY (fits one UDP datagram, with a trailer).
MAX_JSON = 65507 - _STATS_HEAD.size - TRAILER_SIZE

#: RESET option bit 0: clear latched faults only, keep the state and the tick counter.
RESET_CLEAR_FAULTS_ONLY: int = 0x0001


@dataclass(frozen=True)
class Layout:
    """The row layout of a session: how many sensors and currents a reading carries.

    Parameters
    ----------
    n_sensors, n_currents : int
        The machine's sensors and actuators (each 1..:data:`MAX_CHANNELS`), in the order of
        the server's ``config.sensor_names`` and ``config.actuator_names``.

    Attributes
    ----------
    sensor_size, command_size, row_size : int
        Bytes of a plain SENSOR, COMMAND / HOLD and SENSOR_BLOCK row.
    max_hold : int
        Most readings one SENSOR_BLOCK carries (its sealed datagram fits
        :data:`MAX_DATAGRAM`), at most :data:`MAX_HOLD`.
    row_dtype : numpy.dtype
        One SENSOR_BLOCK row (fields ``status``, ``time``, ``sensors``, ``currents``).
    """

    n_sensors: int
    n_currents: int
    sensor_size: int = field(init=False, repr=False)
    command_size: int = field(init=False, repr=False)
    row_size: int = field(init=False, repr=False)
    max_hold: int = field(init=False, repr=False)
    row_dtype: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("n_sensors", "n_currents"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_CHANNELS:
                raise ValueError(f"{name} must be an integer in 1..{MAX_CHANNELS}; got {name}={v!r}")
        ns, na = self.n_sensors, self.n_currents
        row = _ROW_HEAD.size + 8 * (ns + na)
        s = object.__setattr__
        s(self, "sensor_size", _SENSOR_HEAD.size + 8 * (ns + na))
        s(self, "command_size", _COMMAND_HEAD.size + 8 * na)
        s(self, "row_size", row)
        s(self, "max_hold", max(1, min(MAX_HOLD, (MAX_DATAGRAM - _BLOCK_HEAD.size - TRAILER_SIZE) // row)))
        s(self, "row_dtype", np.dtype([("status", "<u2"), ("pad", "V6"), ("time", "<f8"),
                                       ("sensors", "<f8", (ns,)), ("currents", "<f8", (na,))]))
        s(self, "_sensor", struct.Struct(f"<4sBBHIIQd{ns}d{na}d"))
        s(self, "_command", struct.Struct(f"<4sBBHIIQ{na}d"))
        s(self, "_row", struct.Struct(f"<H6xd{ns}d{na}d"))

    def unpack_row(self, rows: bytes, k: int) -> tuple:
        """Row ``k`` of a SENSOR_BLOCK's rows: ``(status, time, *sensors, *currents)``."""
        return self._row.unpack_from(rows, k * self.row_size)  # type: ignore[attr-defined]


def request_sizes(layout: Layout, sealed: bool) -> frozenset[int]:
    """Datagram sizes a server of ``layout`` can accept (controller -> server types, and
    SENSOR, whose arrival is counted as ``unexpected_type``): a cheap first filter before
    decoding. The HELLO (and the requests of older versions, which are refused with a
    version message) are in the set either way."""
    plain = (_RESET.size, layout.command_size, layout.sensor_size, STATS_PADDED)
    own = [s + TRAILER_SIZE for s in plain] if sealed else list(plain)
    return frozenset(own + [HANDSHAKE_SIZE, _RESET.size, STATS_PADDED, STATS_PADDED + TRAILER_SIZE,
                            _RESET.size + TRAILER_SIZE])


class Status:
    """Bits of the 16-bit status word of a SENSOR packet (and a STATS_REPLY).

    Trips (bits 0-3) are latched: the amplifier drives zero current until the owner of the
    session clears them (a RESET from rest, or ``RESET_CLEAR_FAULTS_ONLY`` when allowed).
    Bits 4-6 describe the tick that just ended, ``[t_{i-1}, t_i)``. Bit 7 tells that
    repeated trips locked the machine out (only a RESET from rest clears it); bit 8 the
    mode.
    """

    WATCHDOG = 0x0001          #: trip: no valid command for longer than the watchdog time
    STROKE = 0x0002            #: trip: a sensor left the stroke (SafetyLimits.stroke)
    NON_FINITE = 0x0004        #: trip: non-finite sensor reading (numerical blow-up)
    OVERCURRENT = 0x0008       #: trip: the coil's heat account or the saturation rule tripped
    CURRENT_LIMITED = 0x0010   #: the previous tick's command was clipped to +-current_limit
    COMMAND_MISSING = 0x0020   #: no valid command arrived for the previous tick (held / zero)
    DEADLINE_MISSED = 0x0040   #: the previous tick finished after its wall-clock deadline
    LOCKED_OUT = 0x0080        #: repeated trips: CLEAR refused until a RESET from rest
    LOCKSTEP = 0x0100          #: the server runs in lockstep mode (else real time)


#: Mask of the latched trip bits.
TRIP_MASK: int = Status.WATCHDOG | Status.STROKE | Status.NON_FINITE | Status.OVERCURRENT

_STATUS_NAMES = {v: k.lower() for k, v in vars(Status).items() if k.isupper()}


def status_names(status: int) -> list[str]:
    """Names of the bits set in a status word, e.g. ``["watchdog", "lockstep"]``."""
    return [name for bit, name in sorted(_STATUS_NAMES.items()) if status & bit]


class ProtocolError(ValueError):
    """A packet that cannot be decoded; ``cause`` names the drop counter."""

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause


class SensorPacket(NamedTuple):
    """SENSOR (type 1, server -> client): the machine at tick ``tick``.

    Attributes
    ----------
    status : int
        :class:`Status` bits.
    epoch : int
        Trial counter of the server, incremented by every RESET that restarts from rest;
        commands must echo it.
    nonce : int
        Nonce of the last RESET (or CLEAR) the server answered (lets a client match its
        reply).
    tick : int
        Tick index i within the epoch.
    time : float
        Plant time t_i = i * tick, s.
    sensors : tuple of float
        The ``n_s`` sensors at t_i after the sensor model (delay, noise, quantisation), in
        the machine's order and units.
    currents : tuple of float
        The ``n_a`` currents the amplifier drove during the previous tick [t_{i-1}, t_i), A
        (zeros at tick 0).
    """

    status: int
    epoch: int
    nonce: int
    tick: int
    time: float
    sensors: tuple
    currents: tuple


class CommandPacket(NamedTuple):
    """COMMAND (type 2, client -> server): currents for [t_tick, t_tick+1), A."""

    epoch: int
    tick: int
    currents: tuple


class HoldPacket(NamedTuple):
    """HOLD (type 6, client -> server): currents held on [t_tick, t_tick+n), A (lockstep)."""

    n: int
    epoch: int
    tick: int
    currents: tuple


class ResetPacket(NamedTuple):
    """RESET (type 3, client -> server): start a new trial from rest (or clear faults)."""

    options: int
    trial_index: int
    nonce: int


class ReleasePacket(NamedTuple):
    """RELEASE (type 8, client -> server): the owner ends its session."""

    epoch: int
    nonce: int


class StatsRequest(NamedTuple):
    """STATS_REQUEST (type 4, client -> server); ``padded``: sent as :data:`STATS_PADDED` bytes."""

    nonce: int
    padded: bool = False


class StatsReply(NamedTuple):
    """STATS_REPLY (type 5, server -> client): the statistics as a JSON object."""

    status: int
    epoch: int
    nonce: int
    stats: dict


class SensorBlock(NamedTuple):
    """SENSOR_BLOCK (type 7, server -> client): the readings of ticks ``first .. first + n - 1``.

    Attributes
    ----------
    status : int
        Status of the last reading.
    epoch, nonce : int
        As in :class:`SensorPacket`.
    first : int
        Tick of the first reading (the HOLD's tick + 1).
    n : int
        Number of readings.
    rows : bytes
        The ``n`` rows of :attr:`Layout.row_size` bytes; :attr:`packets` and :meth:`arrays`
        read them.
    layout : Layout
        The session's layout (the rows' size).
    """

    status: int
    epoch: int
    nonce: int
    first: int
    n: int
    rows: bytes
    layout: Layout

    @property
    def packets(self) -> tuple:
        """One :class:`SensorPacket` per tick, each exactly the SENSOR packet of per-tick lockstep."""
        lay = self.layout
        ns = lay.n_sensors
        out = []
        for k in range(self.n):
            f = lay.unpack_row(self.rows, k)
            out.append(SensorPacket(f[0], self.epoch, self.nonce, self.first + k, f[1], f[2:2 + ns], f[2 + ns:]))
        return tuple(out)

    def arrays(self) -> np.ndarray:
        """The rows as a structured array of :attr:`Layout.row_dtype` (fields ``status``,
        ``time``, ``sensors`` (n, n_s), ``currents`` (n, n_a)); read-only, no copy."""
        return np.frombuffer(self.rows, dtype=self.layout.row_dtype)


class BusyPacket(NamedTuple):
    """BUSY (type 11, server -> client): the plant is owned by another session.

    Attributes
    ----------
    nonce : int
        The nonce of the refused request.
    owner_for_s : float
        How long the owner has held the plant, s.
    lease_left_s : float
        When the owner's lease ends without more control traffic, s from now.
    """

    nonce: int
    owner_for_s: float
    lease_left_s: float

    def message(self) -> str:
        """One line for humans."""
        return (f"busy (owner since {self.owner_for_s:.1f} s ago, lease ends in {self.lease_left_s:.1f} s "
                "unless the owner keeps commanding)")


class RefusedPacket(NamedTuple):
    """REFUSED (type 12, server -> client): a packet of a version the server does not speak.

    Attributes
    ----------
    lowest, highest : int
        The protocol versions the server speaks.
    text : str
        Why, for humans (one line).
    """

    lowest: int
    highest: int
    text: str

    def message(self) -> str:
        """One line for humans."""
        speaks = str(self.lowest) if self.lowest == self.highest else f"{self.lowest}..{self.highest}"
        return f"speaks protocol version {speaks} only: {self.text}"


class Challenge(NamedTuple):
    """CHALLENGE (type 10, server -> client): the server's half of the handshake."""

    sid: int
    cn: bytes
    sn: bytes
    peer: str


# ---------------------------------------------------------------------- authentication
def check_secret(name: str, secret: Any) -> bytes | None:
    """``secret`` as bytes (str: UTF-8; None: no authentication), at least 16 bytes.

    Raises
    ------
    TypeError, ValueError
        Naming ``name``, the expectation and what was received (never the secret).
    """
    if secret is None:
        return None
    if isinstance(secret, str):
        secret = secret.encode()
    if not isinstance(secret, (bytes, bytearray)):
        raise TypeError(f"{name} must be bytes, a str or None; got a {type(secret).__name__}")
    if len(secret) < MIN_SECRET:
        raise ValueError(f"{name} must hold at least {MIN_SECRET} bytes; got {len(secret)} bytes")
    return bytes(secret)


def seal(data: bytes, ch: Any) -> bytes:
    """Seal a plain packet for the session ``ch``: set :data:`SEALED` in the type byte and
    append the trailer (``ch.sid``, the next counter of ``ch``) and
    ``HMAC-SHA256(ch.send_key, every byte before the tag)``; no channel: ``data`` unchanged."""
    if ch is None:
        return data
    data = data[:5] + bytes([data[5] | SEALED]) + data[6:] + _TRAILER.pack(ch.sid, ch.next_counter())
    return data + hmac.digest(ch.send_key, data, "sha256")


def sealed_sid(data: bytes) -> int:
    """The session id in the trailer of a sealed packet (before any check)."""
    if len(data) < _PREFIX.size + TRAILER_SIZE:
        raise ProtocolError("malformed", f"a sealed packet must be at least {_PREFIX.size + TRAILER_SIZE} "
                            f"bytes; got {len(data)}")
    return _TRAILER.unpack_from(data, len(data) - TRAILER_SIZE)[0]


def _unseal(data: bytes, ch: Any) -> bytes:
    """Check the trailer of a sealed packet against ``ch``; the plain packet (type bit 7
    cleared, trailer removed)."""
    n = len(data) - TRAILER_SIZE
    if n < _PREFIX.size:
        raise ProtocolError("malformed", f"a sealed packet must be at least {_PREFIX.size + TRAILER_SIZE} "
                            f"bytes; got {len(data)}")
    sid, counter = _TRAILER.unpack_from(data, n)
    if sid != ch.sid:
        raise ProtocolError("unknown_session", f"session id must be {ch.sid}; got {sid}")
    m = len(data) - TAG_SIZE
    if not hmac.compare_digest(hmac.digest(ch.recv_key, data[:m], "sha256"), data[m:]):
        raise ProtocolError("bad_auth", "HMAC-SHA256 tag does not verify (wrong key or altered packet)")
    if not ch.window.accept(counter):
        raise ProtocolError("replay", f"counter {counter} was seen already or is older than the window "
                            f"(newest {ch.window.top}): a replayed packet")
    return data[:5] + bytes([data[5] & ~SEALED & 0xFF]) + data[6:n]


def pack_hello(cn: bytes) -> bytes:
    """Encode a HELLO: the client's fresh nonce, padded to :data:`HANDSHAKE_SIZE`."""
    return _HELLO.pack(MAGIC, VERSION, HELLO, cn).ljust(HANDSHAKE_SIZE, b"\x00")


def decode_hello(data: bytes) -> bytes:
    """The client nonce of a HELLO (raises :class:`ProtocolError` ``malformed``)."""
    if len(data) != HANDSHAKE_SIZE or data[:6] != MAGIC + bytes([VERSION, HELLO]):
        raise ProtocolError("malformed", f"HELLO must be {HANDSHAKE_SIZE} bytes of version {VERSION}; "
                            f"got {len(data)}")
    return _HELLO.unpack_from(data)[3]


def pack_challenge(sid: int, cn: bytes, sn: bytes, peer: str, k_hs: bytes) -> bytes:
    """Encode a CHALLENGE tagged with the handshake key ``k_hs``."""
    p = peer.encode()[:63]
    data = _CHALLENGE.pack(MAGIC, VERSION, CHALLENGE, sid, cn, sn, len(p), p)
    return data + hmac.digest(k_hs, data, "sha256")


def decode_challenge(data: bytes, k_hs: bytes) -> Challenge:
    """Decode and verify a CHALLENGE (``malformed`` / ``bad_auth``)."""
    if len(data) != HANDSHAKE_SIZE or data[:6] != MAGIC + bytes([VERSION, CHALLENGE]):
        raise ProtocolError("malformed", f"CHALLENGE must be {HANDSHAKE_SIZE} bytes of version {VERSION}; "
                            f"got {len(data)}")
    m = _CHALLENGE.size
    if not hmac.compare_digest(hmac.digest(k_hs, data[:m], "sha256"), data[m:]):
        raise ProtocolError("bad_auth", "CHALLENGE tag does not verify: the server does not hold the secret")
    _, _, _, sid, cn, sn, n, p = _CHALLENGE.unpack_from(data)
    if n > 63:
        raise ProtocolError("malformed", f"CHALLENGE address length must be at most 63; got {n}")
    try:
        peer = p[:n].decode()
    except UnicodeDecodeError:
        raise ProtocolError("malformed", "CHALLENGE address must be UTF-8") from None
    return Challenge(sid, cn, sn, peer)


def pack_busy(nonce: int, owner_for_s: float, lease_left_s: float, ch: Any = None) -> bytes:
    """Encode a BUSY answer (32 bytes)."""
    return seal(_BUSY.pack(MAGIC, VERSION, BUSY, 0, nonce, owner_for_s, lease_left_s), ch)


def pack_refused(text: str, limit: int) -> bytes:
    """Encode a REFUSED answer (never sealed) of at most ``limit`` bytes (the server gives 3x the
    refused request's size: no amplification beyond that); ``text`` is cut to fit."""
    room = max(0, limit - _REFUSED.size)
    t = text.encode()[:room]
    return _REFUSED.pack(MAGIC, VERSION, REFUSED, VERSION, VERSION, len(t)) + t


def decode_refused(data: bytes) -> RefusedPacket:
    """Decode a REFUSED packet of any version (its layout never changes).

    Raises
    ------
    ProtocolError
        ``malformed``: not a REFUSED packet.
    """
    n = len(data)
    if n < _REFUSED.size or data[:4] != MAGIC or data[5] != REFUSED:
        raise ProtocolError("malformed", f"REFUSED must be at least {_REFUSED.size} bytes with type {REFUSED}; "
                            f"got {n} bytes")
    _, _, _, lo, hi, k = _REFUSED.unpack_from(data)
    if n != _REFUSED.size + k:
        raise ProtocolError("malformed", f"REFUSED with a text of {k} bytes must be {_REFUSED.size + k} bytes; "
                            f"got {n}")
    return RefusedPacket(lo, hi, data[_REFUSED.size:].decode("utf-8", "replace"))


# ---------------------------------------------------------------------- packing
def pack_sensor(status: int, epoch: int, nonce: int, tick: int, time: float,
                sensors: Any, currents: Any, ch: Any = None) -> bytes:
    """Encode a SENSOR packet (32 + 8 (n_s + n_a) bytes; sealed for the session ``ch``)."""
    s, c = list(sensors), list(currents)
    return seal(_SENSOR_HEAD.pack(MAGIC, VERSION, SENSOR, status, epoch, nonce, tick, time)
                + struct.pack(f"<{len(s) + len(c)}d", *s, *c), ch)


def pack_sensor_block(epoch: int, nonce: int, first: int, rows: Any, ch: Any = None) -> bytes:
    """Encode a SENSOR_BLOCK: ``rows`` of ``(status, time, sensors, currents)`` for ticks
    ``first, first + 1, ...``; the header's status is the last row's."""
    rows = list(rows)
    if not 1 <= len(rows) <= MAX_HOLD:
        raise ValueError(f"rows must hold 1..{MAX_HOLD} readings; got {len(rows)}")
    parts = [_BLOCK_HEAD.pack(MAGIC, VERSION, SENSOR_BLOCK, rows[-1][0], epoch, nonce, first, len(rows))]
    _, _, s0, c0 = rows[0]
    row = struct.Struct(f"<H6xd{len(s0)}d{len(c0)}d").pack
    parts += [row(st, t, *s, *c) for st, t, s, c in rows]
    return seal(b"".join(parts), ch)


def pack_command(epoch: int, tick: int, currents: Any, ch: Any = None) -> bytes:
    """Encode a COMMAND packet (24 + 8 n_a bytes)."""
    c = list(currents)
    return seal(_COMMAND_HEAD.pack(MAGIC, VERSION, COMMAND, 0, epoch, 0, tick) + struct.pack(f"<{len(c)}d", *c), ch)


def pack_hold(epoch: int, tick: int, n: int, currents: Any, ch: Any = None) -> bytes:
    """Encode a HOLD packet (24 + 8 n_a bytes): ``currents`` held for ``n`` ticks from ``tick``."""
    c = list(currents)
    return seal(_COMMAND_HEAD.pack(MAGIC, VERSION, HOLD, n, epoch, 0, tick) + struct.pack(f"<{len(c)}d", *c), ch)


def pack_reset(trial_index: int = 0, nonce: int = 0, *, options: int = 0, ch: Any = None) -> bytes:
    """Encode a RESET packet (16 bytes)."""
    return seal(_RESET.pack(MAGIC, VERSION, RESET, options, trial_index, nonce), ch)


def pack_release(epoch: int = 0, nonce: int = 0, ch: Any = None) -> bytes:
    """Encode a RELEASE packet (16 bytes)."""
    return seal(_RELEASE.pack(MAGIC, VERSION, RELEASE, 0, epoch, nonce), ch)


def pack_stats_request(nonce: int = 0, ch: Any = None, *, padded: bool = False) -> bytes:
    """Encode a STATS_REQUEST packet (16 bytes, or :data:`STATS_PADDED` with ``padded``)."""
    data = _STATS_REQUEST.pack(MAGIC, VERSION, STATS_REQUEST, 0, 0, nonce)
    return seal(data.ljust(STATS_PADDED, b"\x00") if padded else data, ch)


def pack_stats_reply(status: int, epoch: int, nonce: int, stats: dict, ch: Any = None) -> bytes:
    """Encode a STATS_REPLY packet: 16-byte header + compact UTF-8 JSON (NaN as null)."""
    try:  # fast path: nothing to replace
        payload = json.dumps(stats, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        payload = json.dumps(_json_safe(stats), separators=(",", ":"), allow_nan=False).encode()
    if len(payload) > MAX_JSON:
        payload = json.dumps({"error": "statistics too large for one datagram",
                              "size": len(payload)}).encode()
    return seal(_STATS_HEAD.pack(MAGIC, VERSION, STATS_REPLY, status, epoch, nonce) + payload, ch)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


# ---------------------------------------------------------------------- decoding
def decode(data: bytes, ch: Any = None, layout: Layout | None = None) -> Any:
    """Decode one datagram (plain without ``ch``, sealed for the session ``ch``).

    Parameters
    ----------
    data : bytes
    ch : hil.net.session.Channel, optional
        The session whose receive key verifies the tag and whose window refuses replays
        (the counter of an accepted packet is recorded).
    layout : Layout, optional
        The session's row layout; without it, the packets that carry readings or currents
        (SENSOR, COMMAND, HOLD, SENSOR_BLOCK) are ``malformed``.

    Returns
    -------
    SensorPacket, CommandPacket, HoldPacket, ResetPacket, ReleasePacket, StatsRequest,
    StatsReply, SensorBlock, BusyPacket or RefusedPacket

    Raises
    ------
    ProtocolError
        ``cause="malformed"`` (too short, wrong magic, wrong size for its type or layout,
        bad JSON), ``"bad_version"`` (magic right, another version), ``"unauthenticated"``
        (a plain packet where a session requires sealed ones), ``"unknown_session"``
        (another session's id), ``"bad_auth"`` (the tag does not verify), ``"replay"`` (a
        counter seen before or older than the window) or ``"unknown_type"``.
    """
    data, ptype = _open(data, ch)
    if ptype == REFUSED:
        return decode_refused(data)
    if ptype == STATS_REPLY:
        return _stats_reply(data)
    n = len(data)
    if ptype in (SENSOR, COMMAND, HOLD, SENSOR_BLOCK):
        if layout is None:
            raise ProtocolError("malformed", f"{_TYPE_NAMES[ptype]} packet needs the session's layout "
                                "(the server's configuration: connect first)")
        if ptype == SENSOR_BLOCK:
            return _sensor_block(data, layout)
        size = layout.sensor_size if ptype == SENSOR else layout.command_size
        if n != size:
            raise ProtocolError("malformed", f"{_TYPE_NAMES[ptype]} packet of a layout of {layout.n_sensors} "
                                f"sensors and {layout.n_currents} currents must be {size} bytes; got {n}")
        if ptype == SENSOR:
            f = layout._sensor.unpack(data)  # type: ignore[attr-defined]
            ns = layout.n_sensors
            return SensorPacket(f[3], f[4], f[5], f[6], f[7], f[8:8 + ns], f[8 + ns:])
        f = layout._command.unpack(data)  # type: ignore[attr-defined]
        if ptype == COMMAND:
            return CommandPacket(f[4], f[6], f[7:])
        return HoldPacket(f[3], f[4], f[6], f[7:])
    if ptype == STATS_REQUEST and n == STATS_PADDED:
        return StatsRequest(_STATS_REQUEST.unpack_from(data)[5], True)
    fixed = _FIXED.get(ptype)
    if fixed is None:
        raise ProtocolError("unknown_type", f"packet type must be one of {sorted(_TYPE_NAMES)}; got {ptype}")
    st, build = fixed
    if n != st.size:
        raise ProtocolError("malformed", f"{_TYPE_NAMES[ptype]} packet must be {st.size} bytes; got {n}")
    return build(st.unpack(data))


def _open(data: bytes, ch: Any) -> tuple[bytes, int]:
    """Check magic and version (and, sealed, the session's trailer); the plain packet and
    its type."""
    n = len(data)
    if n < _PREFIX.size:
        raise ProtocolError("malformed", f"packet must be at least {_PREFIX.size} bytes; got {n}")
    magic, version, ptype = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("malformed", f"packet must start with magic {MAGIC!r}; got {magic!r}")
    if ptype == REFUSED:  # the same layout in every version
        return data, ptype
    if version != VERSION:
        raise ProtocolError("bad_version", f"protocol version must be {VERSION}; got {version}")
    if ch is None:
        if ptype & SEALED:
            raise ProtocolError("malformed", "a sealed packet needs a session (no secret configured)")
        return data, ptype
    if not ptype & SEALED:
        raise ProtocolError("unauthenticated", "packets must be sealed (a secret is configured); got a plain "
                            f"{_TYPE_NAMES.get(ptype, ptype)} packet")
    return _unseal(data, ch), ptype & ~SEALED & 0xFF


def _stats_reply(data: bytes) -> StatsReply:
    n = len(data)
    if n < _STATS_HEAD.size:
        raise ProtocolError("malformed", f"STATS_REPLY must be at least {_STATS_HEAD.size} bytes; got {n}")
    _, _, _, status, epoch, nonce = _STATS_HEAD.unpack_from(data)
    try:
        stats = json.loads(data[_STATS_HEAD.size:].decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError("malformed", f"STATS_REPLY payload must be UTF-8 JSON; got {type(exc).__name__}") from None
    if not isinstance(stats, dict):
        raise ProtocolError("malformed", "STATS_REPLY payload must be a JSON object")
    return StatsReply(status, epoch, nonce, stats)


def _sensor_block(data: bytes, layout: Layout) -> SensorBlock:
    n = len(data)
    if n < _BLOCK_HEAD.size:
        raise ProtocolError("malformed", f"SENSOR_BLOCK must be at least {_BLOCK_HEAD.size} bytes; got {n}")
    _, _, _, status, epoch, nonce, first, count = _BLOCK_HEAD.unpack_from(data)
    rs = layout.row_size
    if not 1 <= count <= layout.max_hold or n != _BLOCK_HEAD.size + count * rs:
        raise ProtocolError("malformed", f"SENSOR_BLOCK of n={count} readings must be {_BLOCK_HEAD.size} + "
                            f"{rs} n bytes with 1 <= n <= {layout.max_hold}; got {n} bytes")
    return SensorBlock(status, epoch, nonce, first, count, bytes(data[_BLOCK_HEAD.size:]), layout)


#: Fixed-size types (no readings): their layout and the packet built from its unpacked fields.
_FIXED: dict[int, tuple[struct.Struct, Any]] = {
    RESET: (_RESET, lambda f: ResetPacket(f[3], f[4], f[5])),
    RELEASE: (_RELEASE, lambda f: ReleasePacket(f[4], f[5])),
    BUSY: (_BUSY, lambda f: BusyPacket(f[4], f[5], f[6])),
    STATS_REQUEST: (_STATS_REQUEST, lambda f: StatsRequest(f[5])),
}


# ---------------------------------------------------------------------- addresses
def is_loopback(ip: str) -> bool:
    """Whether ``ip`` (a literal) is a loopback address (127.0.0.0/8, ::1, ::ffff:127.x)."""
    try:
        a = ipaddress.ip_address(ip.split("%", 1)[0])
    except ValueError:
        return False
    if a.version == 6 and a.ipv4_mapped is not None:
        a = a.ipv4_mapped
    return a.is_loopback


def resolve_host(name: str, host: Any) -> tuple[str, int]:
    """Resolve ``host`` (IPv4 / IPv6 literal or host name) to ``(ip, address family)``.

    Raises
    ------
    ValueError
        Naming ``name``, the expectation and the value received.
    """
    if not isinstance(host, str) or not host:
        raise ValueError(f"{name} must be an IPv4/IPv6 address or a host name; got {name}={host!r}")
    h = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        ip = ipaddress.ip_address(h)
    except ValueError:
        try:
            infos = socket.getaddrinfo(h, None, type=socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise ValueError(f"{name} must be an IPv4/IPv6 address or a resolvable host name; "
                             f"got {name}={host!r} ({exc})") from None
        infos.sort(key=lambda x: x[0] != socket.AF_INET)  # prefer IPv4
        return infos[0][4][0], infos[0][0]
    return str(ip), socket.AF_INET6 if ip.version == 6 else socket.AF_INET


def parse_address(address: Any, name: str = "address") -> tuple[str, int, int]:
    """Parse ``"udp://HOST:PORT"`` into ``(ip, port, address family)``.

    HOST is an IPv4 address, a bracketed IPv6 address (``udp://[::1]:5555``) or a host
    name; PORT is 1..65535.

    Raises
    ------
    ValueError
        Naming ``name``, the expected form and the value received.
    """
    expect = f"{name} must look like 'udp://HOST:PORT' (e.g. 'udp://127.0.0.1:5555')"
    if not isinstance(address, str):
        raise ValueError(f"{expect}; got {name}={address!r}")
    if not address.startswith("udp://"):
        raise ValueError(f"{expect}: scheme must be 'udp://'; got {name}={address!r}")
    rest = address[len("udp://"):]
    if rest.startswith("["):
        end = rest.find("]")
        if end < 0 or rest[end + 1:end + 2] != ":":
            raise ValueError(f"{expect}; got {name}={address!r}")
        host, port_s = rest[:end + 1], rest[end + 2:]
    else:
        host, sep, port_s = rest.rpartition(":")
        if not sep or not host or ":" in host:
            raise ValueError(f"{expect}; got {name}={address!r}")
    if not port_s.isdigit() or not 1 <= int(port_s) <= 65535:
        raise ValueError(f"{expect} with PORT an integer in 1..65535; got port {port_s!r} in {name}={address!r}")
    ip, family = resolve_host(name, host)
    return ip, int(port_s), family


def format_address(host: str, port: int) -> str:
    """``udp://HOST:PORT`` (IPv6 in brackets)."""
    return f"udp://[{host}]:{port}" if ":" in host else f"udp://{host}:{port}"
