"""Sessions of the served plant: per-session keys, anti-replay windows and the owner's lease.

Authenticated sessions (protocol version 2, :mod:`hil.net.protocol`)
--------------------------------------------------------------------
1. The client sends HELLO with a fresh 16-byte nonce ``cn`` (padded to the size of the
   answer: no amplification).
2. The server answers CHALLENGE: ``cn`` echoed, its own fresh nonce ``sn``, a session id
   ``sid`` and the client's address as the server sees it, tagged with the handshake key
   ``K_hs = HKDF(secret, info="hil-plant v2 handshake")``. A client that sees its own
   ``cn`` under a valid tag knows it talks to a holder of the secret, now (not a replay).
3. Both derive the session keys (RFC 5869 HKDF-SHA256, :func:`hkdf`):
   ``prk = HKDF-Extract(salt=cn || sn, secret)``, ``K_c2s`` and ``K_s2c`` expanded with the
   direction, ``sid`` and the client's address in ``info``: a session's keys are fresh
   (both nonces), bound to the peer and different per direction (no reflection).
4. Every later packet carries ``sid``, a per-direction counter that strictly increases
   from 1, and ``HMAC-SHA256(K_dir, everything before the tag)``. The receiver accepts a
   counter once, within a 64-packet sliding window (:class:`ReplayWindow`, the bitmap
   of RFC 4303 section 3.4.3 / RFC 6347 section 4.1.2.6), and only from the session's peer.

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
from dataclasses import dataclass, field
from typing import Any, Callable

__all__ = ["hkdf", "handshake_key", "session_keys", "ReplayWindow", "Channel", "Lease", "NONCE_SIZE",
           "REPLAY_WINDOW", "fresh_nonce", "TokenBucket"]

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
    return hkdf(secret, salt=b"", info=b"hil-plant v2 handshake")


def session_keys(secret: bytes, cn: bytes, sn: bytes, sid: int, peer: str) -> tuple[bytes, bytes]:
    """``(K_c2s, K_s2c)`` of a session (module docstring, step 3)."""
    base = b"|" + sid.to_bytes(4, "little") + b"|" + peer.encode()
    salt = cn + sn
    return (hkdf(secret, salt=salt, info=b"hil-plant v2 c2s" + base),
            hkdf(secret, salt=salt, info=b"hil-plant v2 s2c" + base))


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
        self.owner: Any = None     # the owner's key: address (v1) or (address, sid) (v2)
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
