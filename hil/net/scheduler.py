"""The served plant's loops: when ticks run and when datagrams are read (:mod:`hil.net.server`).

:func:`run_lockstep` waits for packets (the plant advances only on the owner's COMMAND or
HOLD); :func:`run_realtime` paces the machine's I/O tick to the wall clock: at the deadline
``t0 + i * tick`` (integer nanoseconds) tick i begins (:meth:`PlantServer.begin_tick`,
the SENSOR packet of tick i), the loop waits up to ``command_window`` for the owner's
COMMAND and ends the tick with it (:meth:`PlantServer.end_tick`). Between ticks it reads
at most ``drain_budget`` datagrams and answers pending STATS only in the slack before a
deadline. What a tick *does* (the rules) lives in the server and is tested on a clock
the test controls; how well this loop keeps real time (jitter, missed deadlines, a
flood) is measured by ``scripts/bench_server.py`` and ``scripts/udp_flood.py``.
"""

from __future__ import annotations

import select
import socket
import sys
import time
from typing import Any

from hil.net import protocol as P

__all__ = ["run_lockstep", "run_realtime", "drain", "service"]

_RESYNC_NS = 100_000_000     # realtime: a tick later than 0.1 s re-anchors the clock
_STATS_SLACK_NS = 300_000    # realtime: a STATS reply is built only this long before a deadline
_STATS_WAIT_NS = 20_000_000  # ... or, should the slack never be that long, after waiting this long
_RECV = 2048                 # receive buffer: larger datagrams are truncated (and malformed)
_CMSG = socket.CMSG_SPACE(4) if hasattr(socket, "CMSG_SPACE") else 0


#: Datagrams dropped at no cost (a flooding address's HELLOs) read per counted datagram at most
_FREE_PER_BUDGET = 16


def drain(srv: Any, budget: int) -> int:
    """Read and handle up to ``budget`` datagrams of the server's socket; how many were counted.

    Datagrams the server drops at no cost (:meth:`PlantServer.handle` returns True: a HELLO of
    an address over its rate) are not counted against ``budget``, up to
    ``_FREE_PER_BUDGET * budget`` of them: a flood from one address is read off the socket (and
    forgotten) instead of filling the kernel's buffer, where it would crowd out other senders.
    """
    n = free = 0
    free_max = _FREE_PER_BUDGET * budget
    sock, handle, rxq = srv.sock, srv.handle, srv._rxq
    while n < budget and free < free_max:
        try:
            if rxq:
                data, anc, _, addr = sock.recvmsg(_RECV, _CMSG)
                if anc:  # (SOL_SOCKET, SO_RXQ_OVFL, u32 drops so far)
                    srv._kdrop = int.from_bytes(anc[0][2][:4], "little")
            else:
                data, addr = sock.recvfrom(_RECV)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            srv.counts["recv_errors"] += 1  # e.g. an ICMP error reported late
            break
        if handle(data, addr) is True:
            free += 1
        else:
            n += 1
    return n


def service(srv: Any, timeout_s: float) -> None:
    """Wait up to ``timeout_s`` for datagrams (while the tick's budget lasts) and handle them."""
    if srv._budget <= 0:
        if timeout_s > 0:
            time.sleep(timeout_s)
        return
    if timeout_s > 0:
        r, _, _ = select.select([srv.sock], [], [], timeout_s)
        if not r:
            return
    srv._budget -= drain(srv, srv._budget)


def run_lockstep(srv: Any, t_end_ns: int | None) -> None:
    """Serve lockstep until ``srv.stop()`` or the clock reaches ``t_end_ns``."""
    srv._begin()  # tick 0 of the idle machine (nobody to send it to yet)
    while not srv._stop:
        if t_end_ns is not None and srv.clock() >= t_end_ns:
            return
        srv._budget = srv.config.drain_budget * 4
        try:
            service(srv, 0.05)
        except InterruptedError:  # pragma: no cover - PEP 475 retries
            continue
        srv._check_lease(srv.clock())


def _wait_until(srv: Any, t_ns: int) -> None:
    """Service packets until the clock reaches ``t_ns`` (or a restart / stop)."""
    clock, spin = srv.clock, srv._spin_ns
    while not (srv._stop or srv._restart):
        rem = t_ns - clock()
        if rem <= 0:
            return
        pend = srv._pending_stats
        if pend and (rem > _STATS_SLACK_NS or clock() - pend[0][3] > _STATS_WAIT_NS):
            srv.answer_pending_stats()
            continue
        service(srv, (rem - spin) * 1e-9 if rem > spin else 0.0)


def _command_window(srv: Any, cdl: int) -> None:
    """Service packets until the tick's command came or its window closed at ``cdl``."""
    clock = srv.clock
    while srv._cmd is None and not (srv._restart or srv._stop):
        rem = cdl - clock()
        if rem <= 0:
            break
        service(srv, rem * 1e-9)


def run_realtime(srv: Any, t_end_ns: int | None) -> None:
    """Serve in real time until ``srv.stop()`` or the clock reaches ``t_end_ns`` (module docstring)."""
    _set_timer_slack()
    clock = srv.clock
    st = srv.stats_rec
    t0 = clock()
    budget = srv.config.drain_budget
    while not srv._stop:
        if srv._restart:  # a RESET: tick 0 of the new trial starts now
            srv._restart = False
            t0 = clock()
        if srv._budget <= 0:
            srv.counts["budget_exhausted_ticks"] += 1
        srv._budget = budget  # datagrams read during this tick
        i = srv.core.tick_index
        dl = t0 + srv._ns(i)
        _wait_until(srv, dl)
        if srv._stop:
            return
        if srv._restart:
            continue
        now = clock()
        if t_end_ns is not None and now >= t_end_ns:
            return
        late = now - dl
        if late > _RESYNC_NS:  # descheduled for long: re-anchor instead of a burst
            st.resyncs += 1
            t0 = now - srv._ns(i)
            dl = now
            late = 0
        st.record_jitter(late)
        srv.begin_tick()
        _command_window(srv, dl + srv._window_ns)
        if srv._restart:
            continue
        srv.end_tick()
        if clock() > dl + srv._tick_ns:
            st.missed_deadlines += 1
            srv._prev_flags |= P.Status.DEADLINE_MISSED


def _set_timer_slack(ns: int = 1000) -> None:
    """Linux: shrink the timer slack (default 50 us) so that sleeps wake on time."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):  # pragma: no cover
        pass
