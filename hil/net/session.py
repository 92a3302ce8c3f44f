"""Sessions of the served plant: per-session keys, anti-replay windows, the table of sessions and the owner's lease.

Authenticated sessions (protocol version 3, sealed packets, :mod:`hil.net.protocol`)
------------------------------------------------------------------------------------
1. The client sends HELLO with a fresh 16-byte nonce ``cn`` (padded to the size of the
   answer: no amplification).
2. The server answers CHALLENGE: ``cn`` echoed, its own fresh nonce ``sn``, a session id
   ``sid`` and the client's address as the server sees it, tagged with the handshake key
   ``K_hs = HKDF(secret, info="hil-plant v3 handshake")``. A client that sees its own
   ``cn`` under a valid tag knows it talks to a holder of the secret, now (not a replay).
3. Both derive the session keys (RFC 5869 HKDF-SHA256, :func:`hkdf`):
   ``prk = HKDF-Extract(salt=cn || sn, secret)``, ``K_c2s`` and ``K_s2c`` expanded with the
   direction, ``sid`` and the client's address in ``info``: a session's keys are fresh
   (both nonces), bound to the peer and different per direction (no reflection).
4. Every later packet carries ``sid``, a per-direction counter that strictly increases
   from 1, and ``HMAC-SHA256(K_dir, everything before the tag)``. The receiver accepts a
   counter once, within a 64-packet sliding window (:class:`ReplayWindow`, the bitmap
   of RFC 4303 section 3.4.3 / RFC 6347 section 4.1.2.6), and only from the session's peer.

The table of sessions (:class:`SessionTable`)
----------------------------------------------
A HELLO costs its sender nothing and needs no secret, so what it creates on the server is
*pending* (:class:`Pending`: the nonces, the session id and the peer; no keys are derived
yet) and bounded: at most ``per_address`` pending sessions per source address (host and
port) and ``max_pending`` in all. A new HELLO from an address at its limit replaces that
address's own least recently active pending session; when the table is full, the least
recently active pending session of the address holding the most goes. A flood from some
addresses therefore churns their own entries and leaves a connecting client's pending
session in place. The first sealed packet that verifies under a pending session's keys
makes it *established* (only a holder of the secret can); at most ``max_established`` are
kept, the least recently active non-owner evicted first (the owner's never). Session ids
are random 32-bit numbers, never 0, unique among the table's sessions.

Before any of that, a HELLO passes an :class:`AddressGate`: a token bucket per source address
(``rate`` HELLOs per second, a small burst), so that a flooding address costs the server one
dictionary look-up per datagram (no random nonce, no HMAC, no answer) while other addresses'
HELLOs are answered.

The owner's lease (:class:`Lease`)
-----------------------------------
The sender whose RESET from rest started the trial owns the plant. Only its *control*
traffic (COMMAND, HOLD, RESET, CLEAR) renews the lease; statistics requests do not. After
``lease`` seconds without control traffic the session may be taken over; a non-owner
asking meanwhile gets a BUSY answer (owner since, lease ends in). Time comes from an
injected clock (nanoseconds), so the rules are tested on a clock the test controls.
"""

from __future__ import annotations

import hmac
import os
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable

__all__ = ["hkdf", "handshake_key", "session_keys", "ReplayWindow", "Channel", "Lease", "NONCE_SIZE",
           "REPLAY_WINDOW", "fresh_nonce", "TokenBucket", "Pending", "SessionTable", "AddressGate"]

#: Size of the handshake nonces, bytes.
NONCE_SIZE: int = 16
#: Width of the anti-replay window, packets.
REPLAY_WINDOW: int = 64


def hkdf(secret: bytes, *, salt: bytes, info: bytes, length: int = 32) -> bytes:
    """HKDF-SHA256 (RFC 5869): extract with ``salt``, expand with ``info`` to ``length`` bytes."""
    prk = hmac.digest(salt or bytes(32), secret, "sha256")
    out, block, i = b"", b"", 1
    while len(out) < length:
        block = hmac.digest(prk, block + info + bytes([i]), "sha256")
        out += block
        i += 1
    return out[:length]


def handshake_key(secret: bytes) -> bytes:
    """``K_hs``: the key of the CHALLENGE tag (derived from the secret, never the secret itself)."""
    return hkdf(secret, salt=b"", info=b"hil-plant v3 handshake")


def session_keys(secret: bytes, cn: bytes, sn: bytes, sid: int, peer: str) -> tuple[bytes, bytes]:
    """``(K_c2s, K_s2c)`` of a session (module docstring, step 3)."""
    base = b"|" + sid.to_bytes(4, "little") + b"|" + peer.encode()
    salt = cn + sn
    return (hkdf(secret, salt=salt, info=b"hil-plant v3 c2s" + base),
            hkdf(secret, salt=salt, info=b"hil-plant v3 s2c" + base))


class ReplayWindow:
    """Sliding anti-replay window over strictly increasing 64-bit counters.

    A counter is accepted once: newer than the highest seen (the window slides), or within
    the last :data:`REPLAY_WINDOW` counters and not seen yet; older ones and repeats are
    refused. Counter 0 is never valid (senders start at 1).
    """

    __slots__ = ("top", "bits", "size")

    def __init__(self, size: int = REPLAY_WINDOW) -> None:
        self.top = 0
        self.bits = 0
        self.size = size

    def check(self, counter: int) -> bool:
        """Whether ``counter`` would be accepted (does not record it)."""
        if counter <= 0:
            return False
        if counter > self.top:
            return True
        off = self.top - counter
        return off < self.size and not (self.bits >> off) & 1

    def accept(self, counter: int) -> bool:
        """Record ``counter`` if acceptable (call only after the tag verified); whether it was."""
        if not self.check(counter):
            return False
        if counter > self.top:
            shift = counter - self.top
            self.bits = ((self.bits << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            self.top = counter
        else:
            self.bits |= 1 << (self.top - counter)
        return True


@dataclass
class Channel:
    """One end of an authenticated session: its keys, its send counter, the peer's window.

    Attributes
    ----------
    sid : int
        Session id (from the CHALLENGE).
    send_key, recv_key : bytes
        ``K_c2s`` / ``K_s2c`` (client) or ``K_s2c`` / ``K_c2s`` (server).
    peer : Any
        The address the session is bound to (server side), or None (client side).
    """

    sid: int
    send_key: bytes
    recv_key: bytes
    peer: Any = None
    counter: int = 0
    window: ReplayWindow = field(default_factory=ReplayWindow)

    def next_counter(self) -> int:
        """The counter of the next packet sent (strictly increasing from 1)."""
        self.counter += 1
        return self.counter


def fresh_nonce() -> bytes:
    """A fresh random handshake nonce (``os.urandom``)."""
    return os.urandom(NONCE_SIZE)


class Lease:
    """Who owns the plant, since when, and until when without control traffic.

    Parameters
    ----------
    lease_ns : int
        Lease length, ns.
    clock : callable
        ``() -> int`` nanoseconds (``time.perf_counter_ns`` in service; a test's clock).
    """

    def __init__(self, lease_ns: int, clock: Callable[[], int]) -> None:
        self.lease_ns = lease_ns
        self.clock = clock
        self.owner: Any = None     # the owner's key: (address, session id), the id 0 without a secret
        self.since_ns = 0
        self.renewed_ns = 0
        self.expired = False

    def live(self, now_ns: int | None = None) -> bool:
        """Whether an owner holds the plant (it sent control traffic within the lease)."""
        if self.owner is None:
            return False
        now = self.clock() if now_ns is None else now_ns
        return now - self.renewed_ns <= self.lease_ns

    def acquire(self, owner: Any) -> bool:
        """``owner`` takes the plant (a RESET from rest); whether it was a takeover of another owner."""
        now = self.clock()
        takeover = self.owner is not None and owner != self.owner
        if owner != self.owner:
            self.since_ns = now
        self.owner, self.renewed_ns, self.expired = owner, now, False
        return takeover

    def renew(self, owner: Any) -> None:
        """Control traffic of ``owner`` renews its lease (anything else never does)."""
        if owner == self.owner and owner is not None:
            self.renewed_ns = self.clock()
            self.expired = False

    def release(self) -> None:
        """No owner any more (RELEASE)."""
        self.owner, self.expired = None, False

    def check(self, now_ns: int) -> bool:
        """Mark the lease expired once it ran out; whether it expired just now."""
        if self.owner is not None and not self.expired and now_ns - self.renewed_ns > self.lease_ns:
            self.expired = True
            return True
        return False

    def busy(self, now_ns: int | None = None) -> tuple[float, float]:
        """``(owner for s, lease ends in s)`` for a BUSY answer."""
        now = self.clock() if now_ns is None else now_ns
        return (now - self.since_ns) * 1e-9, max(0.0, (self.renewed_ns + self.lease_ns - now) * 1e-9)


class TokenBucket:
    """A token bucket on an injected clock: ``rate`` tokens per second, at most ``burst``."""

    def __init__(self, rate: float, burst: float, clock: Callable[[], int]) -> None:
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self.tokens = float(burst)
        self._t = clock()

    def take(self) -> bool:
        """Take one token if there is one; whether there was."""
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self._t) * 1e-9 * self.rate)
        self._t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


@dataclass
class Pending:
    """A session after its HELLO, before its first sealed packet (module docstring).

    Attributes
    ----------
    sid : int
    cn, sn : bytes
        The client's and the server's nonces.
    peer : str
        The client's address as the CHALLENGE names it (``udp://HOST:PORT``).
    addr : Any
        The socket address the session is bound to.
    last_ns : int
        When it was last active (its HELLO, or a retransmitted HELLO), ns.
    """

    sid: int
    cn: bytes
    sn: bytes
    peer: str
    addr: Any
    last_ns: int


class SessionTable:
    """Pending and established sessions of a server, bounded (module docstring).

    Every operation costs O(1) but for the eviction of an established session (at most
    ``max_established`` compared): a flood of HELLOs costs the server a CHALLENGE each,
    never a scan of the table.

    Parameters
    ----------
    clock : callable
        ``() -> int`` nanoseconds.
    per_address : int
        Pending sessions kept per source address.
    max_pending : int
        Pending sessions kept in all.
    max_established : int
        Established sessions kept (the owner's is never evicted).
    random_sid : callable, optional
        ``() -> int`` a random 32-bit id (tests inject collisions); default ``os.urandom``.
    """

    def __init__(self, clock: Callable[[], int], *, per_address: int = 2, max_pending: int = 256,
                 max_established: int = 8, random_sid: Callable[[], int] | None = None) -> None:
        for name, v in (("per_address", per_address), ("max_pending", max_pending),
                        ("max_established", max_established)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1; got {name}={v!r}")
        self.clock = clock
        self.per_address, self.max_pending, self.max_established = per_address, max_pending, max_established
        #: pending sessions, least recently active first
        self.pending: OrderedDict[int, Pending] = OrderedDict()
        self.established: dict[int, Channel] = {}
        self._last: dict[int, int] = {}  # established sid -> last activity, ns
        self._by_addr: dict[Any, OrderedDict[int, None]] = {}
        self._random_sid = random_sid or (lambda: int.from_bytes(os.urandom(4), "little"))
        self.collisions = 0
        self.evicted_pending = 0
        self.evicted_established = 0

    def __len__(self) -> int:
        return len(self.pending) + len(self.established)

    def new_sid(self) -> int:
        """A random session id, not 0 and not held by any session of the table."""
        for _ in range(64):
            sid = self._random_sid() & 0xFFFFFFFF
            if sid and sid not in self.pending and sid not in self.established:
                return sid
            self.collisions += 1
        raise RuntimeError("no free session id after 64 draws: the random source is broken")

    def add_pending(self, cn: bytes, sn: bytes, peer: str, addr: Any) -> Pending:
        """A HELLO from ``addr``: a new pending session (the table's bounds kept); a HELLO
        retransmitted (the same address and client nonce) makes its pending session active
        again instead."""
        now = self.clock()
        own = self._by_addr.get(addr)
        if own is not None:
            for sid in own:
                p = self.pending[sid]
                if p.cn == cn:
                    p.last_ns = now
                    own.move_to_end(sid)
                    self.pending.move_to_end(sid)
                    return p
            if len(own) >= self.per_address:  # the address's own least recently active goes
                self._drop_pending(next(iter(own)))
                self.evicted_pending += 1
        if len(self.pending) >= self.max_pending:  # the least recently active of all goes
            self._drop_pending(next(iter(self.pending)))
            self.evicted_pending += 1
        p = Pending(self.new_sid(), cn, sn, peer, addr, now)
        self.pending[p.sid] = p
        self._by_addr.setdefault(addr, OrderedDict())[p.sid] = None
        return p

    def _drop_pending(self, sid: int) -> Pending:
        p = self.pending.pop(sid)
        own = self._by_addr[p.addr]
        del own[sid]
        if not own:
            del self._by_addr[p.addr]
        return p

    def get(self, sid: int) -> Channel | Pending | None:
        """The session ``sid`` (established :class:`Channel` or :class:`Pending`), or None."""
        ch = self.established.get(sid)
        return ch if ch is not None else self.pending.get(sid)

    def channel(self, sid: int) -> Channel | None:
        """The established session ``sid``, or None."""
        return self.established.get(sid)

    def establish(self, ch: Channel, owner_sid: int | None) -> None:
        """``ch`` (built from its pending session's keys) verified a sealed packet: established."""
        if ch.sid in self.pending:
            self._drop_pending(ch.sid)
        while len(self.established) >= self.max_established:
            cands = [s for s in self.established if s != owner_sid]
            if not cands:
                break
            old = min(cands, key=lambda s: self._last[s])
            del self.established[old]
            del self._last[old]
            self.evicted_established += 1
        self.established[ch.sid] = ch
        self._last[ch.sid] = self.clock()

    def touch(self, sid: int) -> None:
        """A packet of the established session ``sid`` verified: it is active now."""
        if sid in self._last:
            self._last[sid] = self.clock()


class AddressGate:
    """A token bucket per source address, for a bounded number of addresses (module docstring).

    Parameters
    ----------
    clock : callable
        ``() -> int`` nanoseconds.
    rate : float
        Tokens per second per address.
    burst : float
        Tokens an address may spend at once.
    max_addresses : int
        Addresses remembered (the least recently seen forgotten first: it starts again full).
    """

    def __init__(self, clock: Callable[[], int], *, rate: float = 1.0, burst: float = 3.0,
                 max_addresses: int = 4096) -> None:
        self.clock, self.rate, self.burst, self.max_addresses = clock, float(rate), float(burst), max_addresses
        self._b: OrderedDict[Any, list[float]] = OrderedDict()
        self.refused = 0

    def allow(self, addr: Any) -> bool:
        """Whether ``addr`` may send one more now (takes its token)."""
        now = self.clock()
        b = self._b.get(addr)
        if b is None:
            if len(self._b) >= self.max_addresses:
                self._b.popitem(last=False)
            b = self._b[addr] = [self.burst, now]
        else:
            self._b.move_to_end(addr)
            b[0] = min(self.burst, b[0] + (now - b[1]) * 1e-9 * self.rate)
            b[1] = now
        if b[0] < 1.0:
            self.refused += 1
            return False
        b[0] -= 1.0
        return True
