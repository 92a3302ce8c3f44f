"""The binary UDP protocol of the served plant (``hil serve``), versions 1 and 2.

Every packet starts with the four ASCII bytes ``b"HILB"`` (the magic), a protocol version
byte and a packet type byte. All multi-byte fields are **little-endian**; sensor values,
times and currents are IEEE-754 float64 so that a lockstep trial through the server
equals the in-process emulator bit for bit. Layouts (``struct`` formats, byte offsets)
are tabulated in docs/guide/udp-protocol.md; this module is the single
implementation used by the server (:mod:`hil.net.server`) and the client (:mod:`hil.net.client`).

Versions
--------
1
    The plain packets below; accepted by a server without a secret, which binds to a
    loopback address only (unless started ``--insecure``). Nothing is authenticated.
2
    Authenticated sessions (:mod:`hil.net.session`): HELLO / CHALLENGE with fresh nonces
    from both sides, then every packet has the layout of version 1 with version byte 2,
    followed by a 44-byte trailer: session id (u32), counter (u64, strictly increasing per
    direction, checked by a sliding anti-replay window) and
    ``HMAC-SHA256(K_dir, every byte before the tag)`` with the session's key of that
    direction. A server with a secret accepts only version 2 and answers with version 2.

=====  ================  =========  ======================================================
type   name              direction  size (version 1; version 2 adds 44 bytes)
=====  ================  =========  ======================================================
1      SENSOR            S -> C     96 bytes: status, epoch, nonce, tick, time, 5 sensors,
                                    3 applied currents
2      COMMAND           C -> S     48 bytes: epoch, tick, 3 currents
3      RESET             C -> S     16 bytes: options, trial index, nonce
4      STATS_REQUEST     C -> S     16 bytes: nonce; or padded with zeros to 1200 bytes
5      STATS_REPLY       S -> C     16 bytes + UTF-8 JSON: the full statistics to the owner,
                                    an authenticated session or a padded request (at most
                                    3x its size: no amplification); else a small one
6      HOLD              C -> S     48 bytes: n (1..16), epoch, tick, 3 currents held n
                                    ticks (lockstep: one packet per controller period)
7      SENSOR_BLOCK      S -> C     32 + 80 n bytes: the n readings of a HOLD
8      RELEASE           C -> S     16 bytes: epoch, nonce (ends the session)
9      HELLO             C -> S     140 bytes, version 2 only: client nonce (padded to the
                                    size of the CHALLENGE: no amplification)
10     CHALLENGE         S -> C     140 bytes, version 2 only: client nonce, server nonce,
                                    session id, the client's address, handshake tag
11     BUSY              S -> C     32 bytes: nonce, owner for (s), lease ends in (s)
=====  ================  =========  ======================================================

:func:`decode` turns bytes into one of the packet classes or raises
:class:`ProtocolError` whose ``cause`` is the drop counter the server increments
(``"malformed"``, ``"bad_version"``, ``"unauthenticated"``, ``"bad_auth"``,
``"unknown_type"``).
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import math
import socket
import struct
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "MAGIC",
    "VERSION",
    "VERSION_AUTH",
    "TAG_SIZE",
    "MAX_HOLD",
    "WIRE_SENSORS",
    "WIRE_CURRENTS",
    "STATS_PADDED",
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
    "TRAILER_SIZE",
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
    "Challenge",
    "BLOCK_ROW_DTYPE",
    "BLOCK_ROW_UNPACK",
    "ProtocolError",
    "decode",
    "pack_sensor",
    "pack_sensor_block",
    "pack_command",
    "pack_hold",
    "pack_reset",
    "pack_release",
    "pack_stats_request",
    "pack_stats_reply",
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
#: Protocol version of the plain packets (byte 4).
VERSION: int = 1
#: Protocol version of the authenticated packets (byte 4): layout of version 1 + HMAC tag.
VERSION_AUTH: int = 2
#: Size of the HMAC-SHA256 tag that ends a version-2 packet, bytes.
TAG_SIZE: int = 32
#: Size of the version-2 trailer: session id (u32), counter (u64), tag.
TRAILER_SIZE: int = 12 + TAG_SIZE
#: Sensors and currents one reading carries on the wire (the layouts below).
WIRE_SENSORS: int = 5
WIRE_CURRENTS: int = 3
#: Most ticks one HOLD packet may hold (its SENSOR_BLOCK answer stays below 1472 bytes).
MAX_HOLD: int = 16
#: Size of a padded STATS_REQUEST (version 1), bytes: answered with at most 3x as many.
STATS_PADDED: int = 1200
#: Shortest secret accepted, bytes.
MIN_SECRET: int = 16

SENSOR, COMMAND, RESET, STATS_REQUEST, STATS_REPLY, HOLD, SENSOR_BLOCK, RELEASE = 1, 2, 3, 4, 5, 6, 7, 8
HELLO, CHALLENGE, BUSY = 9, 10, 11
_TYPE_NAMES = {SENSOR: "SENSOR", COMMAND: "COMMAND", RESET: "RESET", STATS_REQUEST: "STATS_REQUEST",
               STATS_REPLY: "STATS_REPLY", HOLD: "HOLD", SENSOR_BLOCK: "SENSOR_BLOCK", RELEASE: "RELEASE",
               HELLO: "HELLO", CHALLENGE: "CHALLENGE", BUSY: "BUSY"}

_PREFIX = struct.Struct("<4sBB")                # magic, version, type
_SENSOR = struct.Struct("<4sBBHIIQd5d3d")        # 96 bytes
_COMMAND = struct.Struct("<4sBBHIIQ3d")          # 48 bytes (HOLD: the u16 at offset 6 is n)
_RESET = struct.Struct("<4sBBHII")               # 16 bytes
_STATS_REQUEST = struct.Struct("<4sBBHII")       # 16 bytes
_STATS_HEAD = struct.Struct("<4sBBHII")          # 16 bytes + JSON
_RELEASE = struct.Struct("<4sBBHII")             # 16 bytes: reserved, epoch, nonce
_BLOCK_HEAD = struct.Struct("<4sBBHIIQH6x")      # 32 bytes: status, epoch, nonce, first tick, n
_BLOCK_ROW = struct.Struct("<H6xd5d3d")          # 80 bytes: status, time, 5 sensors, 3 currents
_BUSY = struct.Struct("<4sBBHIdd4x")             # 32 bytes: reserved, nonce, owner for s, lease ends in s
_CHALLENGE = struct.Struct("<4sBB2xI16s16sB63s")  # 108 bytes + tag: sid, cn, sn, peer address (len, text)
_HELLO = struct.Struct("<4sBB2x16s")              # 24 bytes, padded to the CHALLENGE's size
_TRAILER = struct.Struct("<IQ")                  # session id, counter
HANDSHAKE_SIZE = _CHALLENGE.size + TAG_SIZE      # 140 bytes
#: unpack one SENSOR_BLOCK row at an offset: (status, time, 5 sensors, 3 currents)
BLOCK_ROW_UNPACK = _BLOCK_ROW.unpack_from
#: Fixed sizes of the fixed-size types (version 1; version 2 adds TAG_SIZE).
SIZES = {SENSOR: _SENSOR.size, COMMAND: _COMMAND.size, RESET: _RESET.size,
         STATS_REQUEST: _STATS_REQUEST.size, HOLD: _COMMAND.size, RELEASE: _RELEASE.size, BUSY: _BUSY.size}
assert (_SENSOR.size, _COMMAND.size, _RESET.size, _BLOCK_HEAD.size, _BLOCK_ROW.size) == (96, 48, 16, 32, 80)

#: Largest JSON payload of a STATS_REPLY (fits one UDP datagram, with a tag).
MAX_JSON = 65507 - _STATS_HEAD.size - TRAILER_SIZE

#: RESET option bit 0: clear latched faults only, keep the state and the tick counter.
RESET_CLEAR_FAULTS_ONLY: int = 0x0001


def request_sizes(version: int) -> frozenset[int]:
    """Datagram sizes a server can accept (controller -> server types, and SENSOR, whose
    arrival is counted as ``unexpected_type``): a cheap first filter before decoding."""
    if version == VERSION_AUTH:
        return frozenset([HANDSHAKE_SIZE] + [s + TRAILER_SIZE for s in (_RESET.size, _COMMAND.size, _SENSOR.size,
                                                                        STATS_PADDED)])
    return frozenset((_RESET.size, _COMMAND.size, _SENSOR.size, STATS_PADDED))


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
    OVERCURRENT = 0x0008       #: trip: current clipped for more than max_saturated_ticks ticks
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
    sensors : tuple of 5 float
        Sensors s1..s5 at t_i after the sensor model (delay, noise, quantisation), m.
    currents : tuple of 3 float
        Currents the amplifier drove during the previous tick [t_{i-1}, t_i), A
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


#: numpy dtype of one SENSOR_BLOCK row (80 bytes, little-endian).
BLOCK_ROW_DTYPE = np.dtype([("status", "<u2"), ("pad", "V6"), ("time", "<f8"), ("sensors", "<f8", (WIRE_SENSORS,)),
                            ("currents", "<f8", (WIRE_CURRENTS,))])
assert BLOCK_ROW_DTYPE.itemsize == 80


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
        The ``n`` 80-byte rows; :attr:`packets` and :meth:`arrays` read them.
    """

    status: int
    epoch: int
    nonce: int
    first: int
    n: int
    rows: bytes

    @property
    def packets(self) -> tuple:
        """One :class:`SensorPacket` per tick, each exactly the SENSOR packet of per-tick lockstep."""
        out = []
        for k in range(self.n):
            f = _BLOCK_ROW.unpack_from(self.rows, k * _BLOCK_ROW.size)
            out.append(SensorPacket(f[0], self.epoch, self.nonce, self.first + k, f[1], f[2:7], f[7:10]))
        return tuple(out)

    def arrays(self) -> np.ndarray:
        """The rows as a structured array of :data:`BLOCK_ROW_DTYPE` (fields ``status``,
        ``time``, ``sensors`` (n, 5), ``currents`` (n, 3)); read-only, no copy."""
        return np.frombuffer(self.rows, dtype=BLOCK_ROW_DTYPE)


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
    """Version 2: set the version byte to 2 and append the trailer (``ch.sid``, the next
    counter of ``ch``) and ``HMAC-SHA256(ch.send_key, every byte before the tag)``; no
    channel: ``data`` unchanged (version 1)."""
    if ch is None:
        return data
    data = data[:4] + b"\x02" + data[5:] + _TRAILER.pack(ch.sid, ch.next_counter())
    return data + hmac.digest(ch.send_key, data, "sha256")


def sealed_sid(data: bytes) -> int:
    """The session id in the trailer of a version-2 packet (before any check)."""
    if len(data) < _PREFIX.size + TRAILER_SIZE:
        raise ProtocolError("malformed", f"version-2 packet must be at least {_PREFIX.size + TRAILER_SIZE} "
                            f"bytes; got {len(data)}")
    return _TRAILER.unpack_from(data, len(data) - TRAILER_SIZE)[0]


def _unseal(data: bytes, ch: Any) -> bytes:
    """Check the trailer of a version-2 packet against ``ch``; the packet without it."""
    n = len(data) - TRAILER_SIZE
    if n < _PREFIX.size:
        raise ProtocolError("malformed", f"version-2 packet must be at least {_PREFIX.size + TRAILER_SIZE} "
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
    return data[:n]


def pack_hello(cn: bytes) -> bytes:
    """Encode a HELLO (version 2): the client's fresh nonce, padded to :data:`HANDSHAKE_SIZE`."""
    return _HELLO.pack(MAGIC, VERSION_AUTH, HELLO, cn).ljust(HANDSHAKE_SIZE, b"\x00")


def decode_hello(data: bytes) -> bytes:
    """The client nonce of a HELLO (raises :class:`ProtocolError` ``malformed``)."""
    if len(data) != HANDSHAKE_SIZE or data[:6] != MAGIC + bytes([VERSION_AUTH, HELLO]):
        raise ProtocolError("malformed", f"HELLO must be {HANDSHAKE_SIZE} bytes of version 2; got {len(data)}")
    return _HELLO.unpack_from(data)[3]


def pack_challenge(sid: int, cn: bytes, sn: bytes, peer: str, k_hs: bytes) -> bytes:
    """Encode a CHALLENGE tagged with the handshake key ``k_hs``."""
    p = peer.encode()[:63]
    data = _CHALLENGE.pack(MAGIC, VERSION_AUTH, CHALLENGE, sid, cn, sn, len(p), p)
    return data + hmac.digest(k_hs, data, "sha256")


def decode_challenge(data: bytes, k_hs: bytes) -> Challenge:
    """Decode and verify a CHALLENGE (``malformed`` / ``bad_auth``)."""
    if len(data) != HANDSHAKE_SIZE or data[:6] != MAGIC + bytes([VERSION_AUTH, CHALLENGE]):
        raise ProtocolError("malformed", f"CHALLENGE must be {HANDSHAKE_SIZE} bytes of version 2; got {len(data)}")
    m = _CHALLENGE.size
    if not hmac.compare_digest(hmac.digest(k_hs, data[:m], "sha256"), data[m:]):
        raise ProtocolError("bad_auth", "CHALLENGE tag does not verify: the server does not hold the secret")
    _, _, _, sid, cn, sn, n, p = _CHALLENGE.unpack_from(data)
    try:
        peer = p[:n].decode()
    except UnicodeDecodeError:
        raise ProtocolError("malformed", "CHALLENGE address must be UTF-8") from None
    return Challenge(sid, cn, sn, peer)


def pack_busy(nonce: int, owner_for_s: float, lease_left_s: float, ch: Any = None) -> bytes:
    """Encode a BUSY answer (32 bytes)."""
    return seal(_BUSY.pack(MAGIC, VERSION, BUSY, 0, nonce, owner_for_s, lease_left_s), ch)


# ---------------------------------------------------------------------- packing
def pack_sensor(status: int, epoch: int, nonce: int, tick: int, time: float,
                sensors: Any, currents: Any, ch: Any = None) -> bytes:
    """Encode a SENSOR packet (96 bytes; version 2 sealed for the session ``ch``)."""
    return seal(_SENSOR.pack(MAGIC, VERSION, SENSOR, status, epoch, nonce, tick, time, *sensors, *currents), ch)


def pack_sensor_block(epoch: int, nonce: int, first: int, rows: Any, ch: Any = None) -> bytes:
    """Encode a SENSOR_BLOCK: ``rows`` of ``(status, time, sensors, currents)`` for ticks
    ``first, first + 1, ...``; the header's status is the last row's."""
    rows = list(rows)
    if not 1 <= len(rows) <= MAX_HOLD:
        raise ValueError(f"rows must hold 1..{MAX_HOLD} readings; got {len(rows)}")
    parts = [_BLOCK_HEAD.pack(MAGIC, VERSION, SENSOR_BLOCK, rows[-1][0], epoch, nonce, first, len(rows))]
    row = _BLOCK_ROW.pack
    parts += [row(st, t, *s, *c) for st, t, s, c in rows]
    return seal(b"".join(parts), ch)


def pack_command(epoch: int, tick: int, currents: Any, ch: Any = None) -> bytes:
    """Encode a COMMAND packet (48 bytes)."""
    return seal(_COMMAND.pack(MAGIC, VERSION, COMMAND, 0, epoch, 0, tick, *currents), ch)


def pack_hold(epoch: int, tick: int, n: int, currents: Any, ch: Any = None) -> bytes:
    """Encode a HOLD packet (48 bytes): ``currents`` held for ``n`` ticks from ``tick``."""
    return seal(_COMMAND.pack(MAGIC, VERSION, HOLD, n, epoch, 0, tick, *currents), ch)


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
def decode(data: bytes, ch: Any = None) -> Any:
    """Decode one datagram (version 1 without ``ch``, version 2 sealed for the session ``ch``).

    Parameters
    ----------
    data : bytes
    ch : hil.net.session.Channel, optional
        The session whose receive key verifies the tag and whose window refuses replays
        (the counter of an accepted packet is recorded).

    Returns
    -------
    SensorPacket, CommandPacket, HoldPacket, ResetPacket, ReleasePacket, StatsRequest,
    StatsReply, SensorBlock or BusyPacket

    Raises
    ------
    ProtocolError
        ``cause="malformed"`` (too short, wrong magic, wrong size for its type, bad JSON),
        ``"bad_version"`` (magic right, version neither 1 nor 2, or 2 without a session),
        ``"unauthenticated"`` (version 1 where a session requires version 2),
        ``"unknown_session"`` (another session's id), ``"bad_auth"`` (the tag does not
        verify), ``"replay"`` (a counter seen before or older than the window) or
        ``"unknown_type"``.
    """
    data, ptype = _open(data, ch)
    if ptype == STATS_REPLY:
        return _stats_reply(data)
    if ptype == SENSOR_BLOCK:
        return _sensor_block(data)
    n = len(data)
    size = SIZES.get(ptype)
    if ptype == STATS_REQUEST and n == STATS_PADDED:
        return StatsRequest(_STATS_REQUEST.unpack_from(data)[5], True)
    if size is None:
        raise ProtocolError("unknown_type", f"packet type must be one of {sorted(_TYPE_NAMES)}; got {ptype}")
    if n != size:
        raise ProtocolError("malformed", f"{_TYPE_NAMES[ptype]} packet must be {size} bytes; got {n}")
    st, build = _FIXED[ptype]
    return build(st.unpack(data))


def _open(data: bytes, ch: Any) -> tuple[bytes, int]:
    """Check magic and version (and, version 2, the session's trailer); the packet without
    the trailer and its type."""
    n = len(data)
    if n < _PREFIX.size:
        raise ProtocolError("malformed", f"packet must be at least {_PREFIX.size} bytes; got {n}")
    magic, version, ptype = _PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("malformed", f"packet must start with magic {MAGIC!r}; got {magic!r}")
    if ch is None:
        if version != VERSION:
            raise ProtocolError("bad_version", f"protocol version must be {VERSION} (no secret configured); "
                                f"got {version}")
        return data, ptype
    if version == VERSION:
        raise ProtocolError("unauthenticated", f"protocol version must be {VERSION_AUTH} "
                            "(authenticated: a secret is configured); got 1")
    if version != VERSION_AUTH:
        raise ProtocolError("bad_version", f"protocol version must be {VERSION_AUTH}; got {version}")
    return _unseal(data, ch), ptype


def _stats_reply(data: bytes) -> StatsReply:
    n = len(data)
    if n < _STATS_HEAD.size:
        raise ProtocolError("malformed", f"STATS_REPLY must be at least {_STATS_HEAD.size} bytes; got {n}")
    _, _, _, status, epoch, nonce = _STATS_HEAD.unpack_from(data)
    try:
        stats = json.loads(data[_STATS_HEAD.size:].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ProtocolError("malformed", f"STATS_REPLY payload must be UTF-8 JSON; got {exc}") from None
    if not isinstance(stats, dict):
        raise ProtocolError("malformed", "STATS_REPLY payload must be a JSON object")
    return StatsReply(status, epoch, nonce, stats)


def _sensor_block(data: bytes) -> SensorBlock:
    n = len(data)
    if n < _BLOCK_HEAD.size:
        raise ProtocolError("malformed", f"SENSOR_BLOCK must be at least {_BLOCK_HEAD.size} bytes; got {n}")
    _, _, _, status, epoch, nonce, first, count = _BLOCK_HEAD.unpack_from(data)
    if not 1 <= count <= MAX_HOLD or n != _BLOCK_HEAD.size + count * _BLOCK_ROW.size:
        raise ProtocolError("malformed", f"SENSOR_BLOCK of n={count} readings must be "
                            f"{_BLOCK_HEAD.size} + 80 n bytes with 1 <= n <= {MAX_HOLD}; got {n} bytes")
    return SensorBlock(status, epoch, nonce, first, count, bytes(data[_BLOCK_HEAD.size:]))


#: Fixed-size types: their layout and the packet built from its unpacked fields.
_FIXED: dict[int, tuple[struct.Struct, Any]] = {
    COMMAND: (_COMMAND, lambda f: CommandPacket(f[4], f[6], f[7:10])),
    HOLD: (_COMMAND, lambda f: HoldPacket(f[3], f[4], f[6], f[7:10])),
    SENSOR: (_SENSOR, lambda f: SensorPacket(f[3], f[4], f[5], f[6], f[7], f[8:13], f[13:16])),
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
