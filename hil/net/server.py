"""The emulated machine as a plant process on UDP (``hil serve``): hardware-in-the-loop.

An external controller drives the MuJoCo beam over the binary protocol of
:mod:`hil.net.protocol` (documented in the README (section "Hardware in the loop")). One server
process runs many trials: a RESET packet starts a new trial from rest.

Modes
-----
``realtime``
    The 1024 Hz tick is paced to the wall clock (``time.perf_counter_ns``, integer tick
    deadlines ``t0 + i * tick``). At the deadline of tick i the server reads the sensors
    (state at t_i, computed by the plant core when tick i - 1 ended) and sends the SENSOR
    packet; it then waits up to ``command_window`` for the COMMAND of tick i and integrates
    the physics over [t_i, t_{i+1}) with it (:meth:`hil.plant.core.PlantCore.tick`). The
    command therefore acts from t_i on, as in the in-process emulator (no computation delay
    is modelled); a command that has not arrived by the end of the window is *missing*: the
    amplifier holds the previous current (ZOH; zero before the first command of a trial
    and after a CLEAR) and the watchdog counts.
``lockstep``
    The plant advances exactly one tick per valid COMMAND packet and answers it with the
    next SENSOR packet, or ``n`` ticks per HOLD packet (one per controller period; the
    answer is a SENSOR_BLOCK of the ``n`` readings, :meth:`PlantCore.hold`, bit-identical
    to ``n`` COMMANDs), for deterministic tests and faster-than-real-time runs. There is no
    watchdog (the plant does not move while nobody commands it).

Sampling semantics are those of the plant core (:mod:`hil.plant.core`), the same as in
process: the SENSOR packet of tick i carries the reading of the state at t_i (before the
new input acts), with the sensor model (delay, noise seeded by ``[seed, trial_index]``,
quantisation) applied here, server-side; the COMMAND of tick i holds on [t_i, t_{i+1}).
The amplifier, the stroke / non-finite / overcurrent trips and their reason texts are
the core's, so a trip happens at the same tick as in process.

Sessions
--------
A RESET from rest starts a session: its sender becomes the *owner* (the peer). While the
session is live only the owner may RESET, CLEAR, COMMAND, HOLD or RELEASE; anything else
from another address is refused and counted (``foreign_peer``). The session ends when
the owner sends RELEASE, or is *expired* after ``lease`` seconds without a valid packet
from the owner: then another sender may start a new session with a RESET (until then the
former owner's packets resume it). On Linux the server opens, per session, a second
socket on its port connected to the owner (``SO_REUSEPORT``): the kernel delivers the
owner's datagrams there, so a flood on the shared port neither delays nor drops them.

Safety, as an amplifier would do it
-----------------------------------
* current limit: commands are clipped to +-``current_limit`` (flag CURRENT_LIMITED);
  clipped for more than ``max_saturated_ticks`` consecutive ticks trips OVERCURRENT
  (the rule of the plant core, counted per tick);
* a true sensor reading beyond ``SafetyLimits.stroke`` trips STROKE, a non-finite one
  NON_FINITE (checked at every tick by the plant core);
* realtime only: no valid command for longer than ``watchdog`` trips WATCHDOG;
* a trip is latched: the actuators are driven at zero until the owner clears it: a
  RESET from rest (a new trial), or a CLEAR (``RESET_CLEAR_FAULTS_ONLY``), which is
  rate-limited (one per ``clear_interval``), leaves the saturation history as it is (see
  :class:`ServerConfig` ``cooling``: after a CLEAR the amplifier trips as soon as the
  history exceeds ``max_saturated_ticks`` ticks of saturation), holds zero current until
  a new command arrives, and is refused once ``lockout_trips`` trips happened within
  ``lockout_window`` seconds of one trial (LOCKED_OUT: only a RESET from rest leaves it).

Robustness: every datagram is filtered by size and magic, then decoded and checked
(:meth:`PlantServer.handle`); what is malformed, of a wrong version, unauthenticated, of a
wrong type, non-finite, of another peer or epoch, duplicated, late or for a future tick is
counted by cause and dropped. The tick loop reads at most ``drain_budget`` datagrams of
the shared socket per tick; STATS are answered only to the owner, loopback senders and
authenticated senders, at most ``stats_rate`` per second, and (realtime) only in the
slack before a tick's deadline. Statistics (packets, drops, kernel receive-buffer drops,
tick jitter p50/p99/max, missed deadlines, faults) answer a STATS_REQUEST and are printed
as one JSON object on stdout at exit (SIGINT / SIGTERM give a clean exit).
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, TextIO

import numpy as np

from sdff._validation import check_int, check_nonnegative, check_positive

from hil.net import protocol as P
from hil.loop.emulator import BeamEmulator
from hil.plant.core import PlantCore
from hil.plant.safety import Fault, overcurrent_reason, watchdog_reason

__all__ = ["ServerConfig", "PlantServer", "serve", "MODES", "DROP_CAUSES"]

MODES: tuple[str, ...] = ("realtime", "lockstep")

#: Drop counters, in the order the checks are made (see README.md (section "Hardware in the loop")).
DROP_CAUSES: tuple[str, ...] = (
    "malformed", "bad_version", "unauthenticated", "bad_auth", "unknown_type", "unexpected_type",
    "non_finite", "no_session", "foreign_peer", "stale_epoch", "bad_hold", "duplicate", "late", "future",
    "rate_limited", "locked_out", "stats_refused",
)

_RESYNC_NS = 100_000_000  # realtime: a tick later than 0.1 s re-anchors the clock
_SESSION_BUDGET = 64      # datagrams of the owner's socket read per tick at most
_STATS_SLACK_NS = 300_000  # realtime: a STATS reply (~0.15 ms) is built only this long before a deadline
_STATS_WAIT_NS = 20_000_000  # ... or, should the slack never be that long, after waiting this long
_MAX_PENDING_STATS = 4
_RECV = 2048              # receive buffer: larger datagrams are truncated (and malformed)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
_CMSG = socket.CMSG_SPACE(4) if hasattr(socket, "CMSG_SPACE") else 0
_BIT = {"watchdog": P.Status.WATCHDOG, "stroke": P.Status.STROKE, "non_finite": P.Status.NON_FINITE,
        "overcurrent": P.Status.OVERCURRENT}


@dataclass(frozen=True)
class ServerConfig:
    """Options of :class:`PlantServer`.

    Parameters
    ----------
    mode : {"realtime", "lockstep"}
    host : str
        Bind address (IPv4 / IPv6 literal or host name). Default loopback 127.0.0.1. A
        non-loopback address needs ``secret`` (or ``insecure=True``).
    port : int
        UDP port, 0 for any free port (the bound address is printed / in the stats).
    watchdog : float
        Realtime: a trip when no valid command came for longer than this, s (> 0).
        Default 0.010.
    command_window : float
        Realtime: how long after the deadline t_i the server waits for the COMMAND of
        tick i before holding the previous current, s; in (0, tick). Default 0.0006.
    spin : float
        Realtime: busy-wait this long before each deadline instead of sleeping, s (>= 0).
        Lowers the jitter at the cost of CPU. Default 0.
    duration : float or None
        Stop after this many wall-clock seconds (None: until SIGINT / SIGTERM); at most
        ``1e7`` (about 116 days).
    jitter_range : float
        Realtime: the jitter histogram has 1 us bins up to this lateness, s (the
        percentiles are exact to the bin; beyond it they read as the range, the max is
        exact). Default 0.02.
    secret : bytes or str or None
        Shared secret (>= 16 bytes): every packet must then be protocol version 2 (an
        HMAC-SHA256 tag), and the answers are. None: version 1 (loopback only).
    insecure : bool
        Allow a non-loopback bind without a secret (version 1 on the network).
    lease : float
        A session whose owner sent no valid packet for this long, s, may be taken over
        by another sender's RESET. Default 2.0.
    clear_interval : float
        At most one CLEAR per this many seconds; CLEARs in between are refused and
        counted (``rate_limited``). Default 0.1.
    lockout_trips, lockout_window : int, float
        This many trips within ``lockout_window`` seconds of one trial lock the machine out
        (LOCKED_OUT: CLEAR refused, only a RESET from rest starts again). Default 3 in 10 s.
    cooling : int
        The saturation history: +``cooling`` per tick the amplifier drives clipped
        current, -1 per other tick (floored at 0; integer arithmetic), i.e. it cools
        ``cooling`` times slower than it heats. After a CLEAR the amplifier trips
        OVERCURRENT at a clipped tick that would take the history above
        ``cooling * max_saturated_ticks``. Default 10.
    drain_budget : int
        Realtime: at most this many datagrams of the shared socket are read per tick
        (the rest waits in the kernel, which drops what overflows). Default 16.
    stats_rate : float
        STATS_REQUESTs answered per second at most (token bucket, burst 10). Default 20.
    """

    mode: str = "realtime"
    host: str = "127.0.0.1"
    port: int = 5555
    watchdog: float = 0.010
    command_window: float = 0.0006
    spin: float = 0.0
    duration: float | None = None
    jitter_range: float = 0.02
    secret: bytes | str | None = None
    insecure: bool = False
    lease: float = 2.0
    clear_interval: float = 0.1
    lockout_trips: int = 3
    lockout_window: float = 10.0
    cooling: int = 10
    drain_budget: int = 16
    stats_rate: float = 20.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}; got mode={self.mode!r}")
        port = check_int("port", self.port, minimum=0)
        if port > 65535:
            raise ValueError(f"port must be an integer in 0..65535; got port={self.port!r}")
        object.__setattr__(self, "port", port)
        object.__setattr__(self, "watchdog", check_positive("watchdog", self.watchdog))
        object.__setattr__(self, "command_window", check_positive("command_window", self.command_window))
        object.__setattr__(self, "spin", check_nonnegative("spin", self.spin))
        if self.duration is not None:
            d = check_positive("duration", self.duration)
            if d > 1e7:
                raise ValueError(f"duration must be at most 1e7 s (or None: until a signal); "
                                 f"got duration={self.duration!r}")
            object.__setattr__(self, "duration", d)
        object.__setattr__(self, "jitter_range", check_positive("jitter_range", self.jitter_range))
        object.__setattr__(self, "secret", P.check_secret("secret", self.secret))
        if not isinstance(self.insecure, bool):
            raise TypeError(f"insecure must be a bool; got insecure={self.insecure!r}")
        for name in ("lease", "clear_interval", "lockout_window", "stats_rate"):
            object.__setattr__(self, name, check_positive(name, getattr(self, name)))
        for name in ("lockout_trips", "cooling", "drain_budget"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), minimum=1))
        ip, _ = P.resolve_host("host", self.host)
        if not P.is_loopback(ip) and self.secret is None and not self.insecure:
            raise ValueError(f"host must be a loopback address unless a secret authenticates the packets "
                             f"(secret=..., hil serve --secret-file) or insecure=True; got host={self.host!r} "
                             f"({ip})")


class PlantServer:
    """Serve a :class:`BeamEmulator` over UDP (see the module docstring).

    Parameters
    ----------
    emulator : BeamEmulator or PlantCore, optional
        The machine (sensor model, actuator model, safety limits); default
        ``BeamEmulator()`` (1 um quantisation, no noise).
    config : ServerConfig, optional

    Notes
    -----
    Single-threaded: :meth:`serve_forever` runs the loop; :meth:`stop` (e.g. from a
    signal handler) ends it within one tick (realtime) or 50 ms (lockstep).
    """

    def __init__(self, emulator: BeamEmulator | PlantCore | None = None, config: ServerConfig | None = None) -> None:
        emu = BeamEmulator() if emulator is None else emulator
        if isinstance(emu, BeamEmulator):
            emu = emu.core
        if not isinstance(emu, PlantCore):
            raise TypeError(f"emulator must be a PlantCore or a BeamEmulator; got {type(emulator).__name__}")
        self.core = emu
        self.config = ServerConfig() if config is None else config
        if not isinstance(self.config, ServerConfig):
            raise TypeError(f"config must be a ServerConfig; got {type(config).__name__}")
        cfg = self.config
        self.lockstep = cfg.mode == "lockstep"
        self.tick_s = self.core.tick_s
        frac = Fraction(self.tick_s).limit_denominator(10**9)
        self._tick_num, self._tick_den = frac.numerator * 10**9, frac.denominator
        self._tick_ns = self._ns(1)
        if not cfg.command_window < self.tick_s:
            raise ValueError(f"command_window must be shorter than the tick ({self.tick_s!r} s); "
                             f"got command_window={cfg.command_window!r}")
        self._window_ns = round(cfg.command_window * 1e9)
        self._spin_ns = round(cfg.spin * 1e9)
        self._lease_ns = round(cfg.lease * 1e9)
        self._clear_ns = round(cfg.clear_interval * 1e9)
        self.key: bytes | None = cfg.secret  # type: ignore[assignment]
        self._sizes = P.request_sizes(P.VERSION) | P.request_sizes(P.VERSION_AUTH)
        self._open_sockets(cfg)
        self.n_act = self.core.n_actuators
        self._zeros = [0.0] * self.n_act
        self._mode_bit = P.Status.LOCKSTEP if self.lockstep else 0
        self._desc = self.core.describe()  # static: the machine's configuration
        act = self.core.actuator
        self._heat_max = cfg.cooling * act.max_saturated_ticks
        # statistics
        self.drops = dict.fromkeys(DROP_CAUSES, 0)
        self.counts = dict.fromkeys(("received", "sent", "sensor_sent", "commands_applied", "holds_applied",
                                     "commands_overridden", "resets", "duplicate_resets", "clears",
                                     "foreign_resets", "foreign_clears", "foreign_commands", "releases",
                                     "leases_expired", "takeovers", "lockouts", "heat_trips",
                                     "stats_requests", "stats_replies", "retransmissions", "send_errors",
                                     "recv_errors", "budget_exhausted_ticks", "session_socket_errors"), 0)
        self.faults = dict.fromkeys(("watchdog", "stroke", "non_finite", "overcurrent"), 0)
        self.ticks = 0
        self.rt_ticks = 0
        self.missed_deadlines = 0
        self.commands_missing = 0
        self.current_limited_ticks = 0
        self.resyncs = 0
        # tick lateness: a histogram of 1 us bins (+ overflow), so that a STATS_REQUEST costs
        # microseconds, not a sort of every tick ever run
        self._jit_bins = max(1, round(cfg.jitter_range * 1e6))
        self._jit_hist = np.zeros(self._jit_bins + 1, dtype=np.int64)
        self._jit_n = 0
        self._jit_sum = 0
        self._jit_max = 0
        self._jit_max_since = 0
        self._rt_mark = self._rt_counters()
        self._t_start = time.perf_counter()
        self._stop = False
        self.stopped_by: str | None = None
        self._budget = cfg.drain_budget
        self._stats_tokens = [10.0, 10.0]  # token buckets: the owner, everybody else
        self._stats_t = [time.monotonic()] * 2
        self._pending_stats: list[tuple[int, Any, int]] = []
        # session / trial state
        self.epoch = 0
        self.nonce = 0
        self.trial_index = 0
        self.peer: Any = None
        self._peer_ns = 0
        self._expired = False
        self._last_clear_ns = -(10**18)
        self._restart = False
        self._new_trial(0)

    # ------------------------------------------------------------------ sockets
    def _open_sockets(self, cfg: ServerConfig) -> None:
        ip, family = P.resolve_host("host", cfg.host)
        self.family = family
        self._reuseport = sys.platform.startswith("linux") and hasattr(socket, "SO_REUSEPORT")
        port = cfg.port
        if self._reuseport:
            # check that the port is free with a plain socket first: with SO_REUSEPORT alone a
            # second server of the same user could silently share the port
            probe = socket.socket(family, socket.SOCK_DGRAM)
            try:
                probe.bind((ip, port))
                port = probe.getsockname()[1]
            except OSError as exc:
                probe.close()
                raise OSError(f"cannot bind UDP {P.format_address(ip, cfg.port)} (host={cfg.host!r}, "
                              f"port={cfg.port!r}): {exc.strerror or exc}") from None
            probe.close()
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if self._reuseport:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            self.sock.bind((ip, port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"cannot bind UDP {P.format_address(ip, port)} (host={cfg.host!r}, "
                          f"port={cfg.port!r}): {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self._rxq = self._enable_rxq_ovfl(self.sock)
        self._kdrops = [0, 0]  # kernel drop counters (SO_RXQ_OVFL) of the shared / owner's socket
        self._bound = self.sock.getsockname()
        self.address = P.format_address(*self._bound[:2])
        self.ssock: socket.socket | None = None  # the owner's connected socket
        self._ssock_peer: Any = None
        self._closed_session_drops = 0

    @staticmethod
    def _enable_rxq_ovfl(sock: socket.socket) -> bool:
        """Linux: ask for the socket's receive-buffer drop counter with every datagram."""
        if _SO_RXQ_OVFL is None or not _CMSG:
            return False
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        except OSError:
            return False
        return True

    def _open_session_socket(self, addr: Any) -> None:
        """Linux: a socket on the server's port connected to the owner (its datagrams go there)."""
        if self._ssock_peer == addr and self.ssock is not None:
            return
        self._close_session_socket()
        if not self._reuseport:
            return
        s = socket.socket(self.family, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(self._bound)
            s.connect(addr)
            s.setblocking(False)
            self._enable_rxq_ovfl(s)
        except OSError:
            s.close()
            self.counts["session_socket_errors"] += 1
            return
        self.ssock, self._ssock_peer = s, addr
        self._kdrops[1] = 0

    def _close_session_socket(self) -> None:
        if self.ssock is not None:
            self._closed_session_drops += self._kdrops[1]
            self._kdrops[1] = 0
            self.ssock.close()
            self.ssock, self._ssock_peer = None, None

    # ------------------------------------------------------------------ helpers
    def _ns(self, i: int) -> int:
        """Integer nanoseconds of i ticks (exact tick counting, no float accumulation)."""
        return (i * self._tick_num) // self._tick_den

    def _send(self, data: bytes, addr: Any) -> None:
        try:
            if self.ssock is not None and addr == self._ssock_peer:
                self.ssock.send(data)
            else:
                self.sock.sendto(data, addr)
            self.counts["sent"] += 1
        except OSError:
            self.counts["send_errors"] += 1

    def stop(self, reason: str = "stop()") -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop = True
        if self.stopped_by is None:
            self.stopped_by = reason

    def close(self) -> None:
        """Close the sockets."""
        self._close_session_socket()
        self.sock.close()

    def _live(self, now_ns: int | None = None) -> bool:
        """Whether a session is live (an owner that spoke within the lease)."""
        if self.peer is None:
            return False
        now = time.perf_counter_ns() if now_ns is None else now_ns
        return now - self._peer_ns <= self._lease_ns

    def _check_lease(self, now_ns: int) -> None:
        if self.peer is not None and not self._expired and now_ns - self._peer_ns > self._lease_ns:
            self._expired = True
            self.counts["leases_expired"] += 1

    def _end_session(self) -> None:
        """RELEASE: no owner any more; the amplifier drives zero until the next trial."""
        self.peer = None
        self._expired = False
        self._held = list(self._zeros)
        self._cmd = None
        self._close_session_socket()

    # ------------------------------------------------------------------ trial state
    def _new_trial(self, trial_index: int) -> None:
        self.core.start(trial_index)
        self.trial_index = trial_index
        self.tick = 0            # tick of the last SENSOR packet (the current tick)
        self.open = False        # whether the current tick still takes its command
        self.last_applied = -1   # tick of the last applied command packet
        self.last_cmd_tick = -1  # the watchdog's reference (the reset counts as a command)
        self._cmd: list[float] | None = None
        self._held = list(self._zeros)
        self._applied = list(self._zeros)
        self._prev_flags = 0
        self._seen_faults = 0
        self._was_latched = False
        self._trip_times: deque = deque(maxlen=self.config.lockout_trips)
        self.locked_out = False
        self._cleared = False    # a CLEAR happened in this trial: the saturation history rules
        self._heat = 0
        self.trip: dict | None = None
        self._last_answer = b""
        self._note_faults()

    def _note_faults(self) -> None:
        """Count the plant's new faults, keep the first one as ``trip``, escalate repeated trips."""
        core = self.core
        faults = core.faults
        if len(faults) > self._seen_faults:
            for f in faults[self._seen_faults:]:
                self.faults[f.kind] += 1
                if self.trip is None:
                    self.trip = {"cause": f.kind, "tick": f.tick, "time": f.tick * self.tick_s,
                                 "reason": f.reason, "epoch": self.epoch}
            if not self._was_latched:  # a trip event (not a second fault while latched)
                t = time.monotonic()
                self._trip_times.append(t)
                n = self.config.lockout_trips
                if (not self.locked_out and len(self._trip_times) == n
                        and t - self._trip_times[0] <= self.config.lockout_window):
                    self.locked_out = True
                    self.counts["lockouts"] += 1
            self._seen_faults = len(faults)
        self._was_latched = core.fault is not None

    def _latched_bits(self, faults: list) -> int:
        bits = 0
        for f in faults:
            bits |= _BIT[f.kind]
        return bits

    def _status(self) -> int:
        latched = self._latched_bits(self.core.faults) if self.core.fault is not None else 0
        return (latched | self._prev_flags | self._mode_bit
                | (P.Status.LOCKED_OUT if self.locked_out else 0))

    def _sensor_packet(self) -> bytes:
        i = self.core.tick_index
        measured, _ = self.core.reading()
        return P.pack_sensor(self._status(), self.epoch, self.nonce, i, i * self.tick_s,
                             measured.tolist(), self._applied, self.key)

    def _begin(self) -> None:
        """Send the SENSOR packet of tick i (the state at t_i, read when tick i - 1 ended)."""
        self.tick, self.open, self._cmd = self.core.tick_index, True, None
        self._last_answer = self._sensor_packet()
        if self.peer is not None and not self._expired:
            self._send(self._last_answer, self.peer)
            self.counts["sensor_sent"] += 1

    def _end(self, cmd: list[float] | None) -> None:
        """Close tick i: watchdog, saturation history, then the plant core's tick."""
        i = self.tick
        flags = 0
        core = self.core
        if cmd is not None:
            self.last_applied = self.last_cmd_tick = i
            self._held = cmd
            self.counts["commands_applied"] += 1
            if core.fault is not None:
                self.counts["commands_overridden"] += 1
        else:
            cmd = self._held  # the amplifier holds its last command (ZOH; zero after a CLEAR)
            silence = (i - self.last_cmd_tick) * self.tick_s
            if self.peer is not None:  # no session: the idle machine expects nothing
                flags |= P.Status.COMMAND_MISSING
                self.commands_missing += 1
                if (silence > self.config.watchdog
                        and not any(f.kind == "watchdog" for f in core.faults)):
                    core.trip(Fault("watchdog", i, watchdog_reason(silence, self.config.watchdog, i,
                                                                   self.tick_s)))
        pre = core.fault
        if pre is None and self._cleared:  # after a CLEAR the saturation history rules
            applied, sat = core.actuator.drive(cmd)
            if sat and self._heat + self.config.cooling > self._heat_max:
                act = core.actuator
                core.trip(Fault("overcurrent", i, overcurrent_reason(
                    applied, act.current_limit, act.max_saturated_ticks, i, self.tick_s)))
                self.counts["heat_trips"] += 1
                pre = core.fault
        blk = core.tick(cmd)
        if blk.saturated:
            flags |= P.Status.CURRENT_LIMITED
            self.current_limited_ticks += 1
        a = blk.applied[-1]
        if pre is None and blk.saturated and a.any():
            self._heat += self.config.cooling
        elif self._heat:
            self._heat -= 1
        self._note_faults()
        self._applied = a.tolist()
        self._prev_flags = flags
        self.open = False
        self.ticks += 1

    def _hold(self, cmd: list[float], n: int) -> None:
        """Lockstep HOLD: ``n`` ticks of ``cmd`` in one :meth:`PlantCore.hold`; answer with a
        SENSOR_BLOCK whose readings equal the SENSOR packets of ``n`` COMMANDs."""
        i = self.tick
        self.last_applied = self.last_cmd_tick = i
        self.counts["holds_applied"] += 1
        core = self.core
        if self._cleared:  # the saturation history may trip inside the hold: tick by tick
            rows = []
            for _ in range(n):
                self.tick = core.tick_index
                self._end(cmd)
                self.counts["commands_applied"] -= 1
                j = core.tick_index
                rows.append((self._status(), j * self.tick_s, core.reading()[0].tolist(), self._applied))
            self.last_applied = i
        else:
            pre = core.fault
            nf0 = len(core.faults)
            pre_bits = self._latched_bits(core.faults) if pre is not None else 0
            if pre is not None:
                self.counts["commands_overridden"] += 1
            blk = core.hold(cmd, n)
            new = core.faults[nf0:]
            # the tick whose per-tick hold raises a fault: stroke / non-finite are found in the
            # reading after the tick, an overcurrent trip at the tick itself
            raised = [(f.tick - 1 if f.kind in ("stroke", "non_finite") else f.tick, _BIT[f.kind]) for f in new]
            first_raise = min((r for r, _ in raised), default=None)
            sat = blk.saturated and pre is None
            base = self._mode_bit | (P.Status.LOCKED_OUT if self.locked_out else 0)
            meas, app = blk.measured.tolist(), blk.applied.tolist()
            driven = 0
            if not raised and not sat:  # the common case: every row has the same status bits
                bits, ts = pre_bits | base, self.tick_s
                rows = [(bits, (i + k + 1) * ts, meas[k], app[k]) for k in range(n)]
                self._prev_flags = 0
            else:
                rows = []
                for k in range(n):
                    j = i + k  # the tick that ends; the row is the reading of tick j + 1
                    bits = pre_bits
                    for r, b in raised:
                        if r <= j:
                            bits |= b
                    flags = 0
                    if sat and (first_raise is None or j <= first_raise):
                        flags = P.Status.CURRENT_LIMITED
                        self.current_limited_ticks += 1
                        if any(app[k]):
                            driven += 1
                    rows.append((bits | flags | base, (j + 1) * self.tick_s, meas[k], app[k]))
                    self._prev_flags = flags
            heat = self._heat + driven * self.config.cooling
            self._heat = max(0, heat - (n - driven))
            self.ticks += n
            self._applied = app[-1]
            self._note_faults()
        self.tick, self.open, self._cmd = core.tick_index, True, None
        self._last_answer = P.pack_sensor_block(self.epoch, self.nonce, i + 1, rows, self.key)
        self._send(self._last_answer, self.peer)
        self.counts["sensor_sent"] += 1

    # ------------------------------------------------------------------ packets
    def handle(self, data: bytes, addr: Any) -> None:
        """Filter, decode, check and act on one datagram; everything invalid is counted and dropped."""
        self.counts["received"] += 1
        if len(data) not in self._sizes or data[:4] != P.MAGIC:  # cheap first filter
            self.drops["malformed"] += 1
            return
        try:
            pkt = P.decode(data, self.key)
        except P.ProtocolError as exc:
            self.drops[exc.cause] += 1
            return
        if addr == self.peer:  # any valid packet of the owner renews its lease
            self._peer_ns = time.perf_counter_ns()
            self._expired = False
        cls = pkt.__class__
        if cls is P.CommandPacket:
            self._on_command(pkt, addr, pkt.currents, 0)
        elif cls is P.HoldPacket:
            self._on_command(pkt, addr, pkt.currents, pkt.n)
        elif cls is P.ResetPacket:
            if pkt.options & P.RESET_CLEAR_FAULTS_ONLY:
                self._on_clear(pkt, addr)
            else:
                self._on_reset(pkt, addr)
        elif cls is P.StatsRequest:
            self._on_stats(pkt, addr)
        elif cls is P.ReleasePacket:
            self._on_release(pkt, addr)
        else:  # SENSOR / STATS_REPLY / SENSOR_BLOCK are server -> client only
            self.drops["unexpected_type"] += 1

    def _owner(self, addr: Any, what: str) -> bool:
        """Whether ``addr`` owns the session; counts the drop otherwise."""
        if self.peer is None:
            self.drops["no_session"] += 1
            return False
        if addr != self.peer:
            self.drops["foreign_peer"] += 1
            self.counts[f"foreign_{what}"] += 1
            return False
        return True

    def _on_command(self, pkt: Any, addr: Any, c: tuple, n: int) -> None:
        if not (math.isfinite(c[0]) and math.isfinite(c[1]) and math.isfinite(c[2])):
            self.drops["non_finite"] += 1
            return
        if not self._owner(addr, "commands"):
            return
        if pkt.epoch != self.epoch:
            self.drops["stale_epoch"] += 1
            return
        if n and (not self.lockstep or n > P.MAX_HOLD):
            self.drops["bad_hold"] += 1
            return
        t = pkt.tick
        if t == self.last_applied:
            self.drops["duplicate"] += 1
            if self.lockstep and self.open:  # the client may have lost our answer: resend it
                self._send(self._last_answer, addr)
                self.counts["retransmissions"] += 1
            return
        if t > self.tick:
            self.drops["future"] += 1
            return
        if t < self.tick or not self.open:
            self.drops["late"] += 1
            return
        if self._cmd is not None:
            self.drops["duplicate"] += 1
            return
        if self.lockstep:
            if n:
                self._hold(list(c), n)
            else:
                self._end(list(c))
                self._begin()
        else:
            self._cmd = list(c)

    def _on_clear(self, pkt: P.ResetPacket, addr: Any) -> None:
        if not self._owner(addr, "clears"):
            return
        now = time.perf_counter_ns()
        self.nonce = pkt.nonce
        if self.locked_out:
            self.drops["locked_out"] += 1
        elif now - self._last_clear_ns < self._clear_ns:
            self.drops["rate_limited"] += 1
        else:
            self._last_clear_ns = now
            self.counts["clears"] += 1
            if self.core.fault is not None:
                self.core.clear_faults()  # the core's run restarts; the server's history does not
                self._cleared = True
            self._seen_faults = 0
            self._was_latched = False
            self.trip = None
            self._held = list(self._zeros)  # never re-apply a stale current: zero until a new command
            self._cmd = None
            self.last_cmd_tick = self.tick - 1 if self.open else self.tick
        # answer the owner with the current SENSOR packet: new status (trips still set if refused)
        self._send(self._sensor_packet(), addr)

    def _on_release(self, pkt: P.ReleasePacket, addr: Any) -> None:
        if not self._owner(addr, "commands"):
            return
        self.counts["releases"] += 1
        self._end_session()

    def _on_reset(self, pkt: P.ResetPacket, addr: Any) -> None:
        now = time.perf_counter_ns()
        if self.peer is not None and addr != self.peer:
            if self._live(now):
                self.drops["foreign_peer"] += 1
                self.counts["foreign_resets"] += 1
                return
            self.counts["takeovers"] += 1
        if (addr == self.peer and pkt.nonce == self.nonce and pkt.trial_index == self.trial_index
                and self.epoch and self.tick == 0 and self.last_applied < 0):
            self.counts["duplicate_resets"] += 1  # a retried RESET: answer again, do not restart
            if self._last_answer and not self._restart:
                self._send(self._last_answer, addr)
            return
        self.counts["resets"] += 1
        self.epoch = (self.epoch + 1) & 0xFFFFFFFF
        self.nonce = pkt.nonce
        if addr != self.peer:
            self._open_session_socket(addr)
        self.peer = addr
        self._peer_ns = now
        self._expired = False
        self._rt_mark = self._rt_counters()
        self._jit_max_since = 0
        self._new_trial(pkt.trial_index)
        if self.lockstep:
            self._begin()
        else:
            self._restart = True

    def _on_stats(self, pkt: P.StatsRequest, addr: Any) -> None:
        self.counts["stats_requests"] += 1
        if not (addr == self.peer or self.key is not None or P.is_loopback(addr[0])):
            self.drops["stats_refused"] += 1  # no amplification towards unknown senders
            return
        k = 0 if addr == self.peer else 1  # the owner has a bucket of its own
        t = time.monotonic()
        tokens = min(10.0, self._stats_tokens[k] + (t - self._stats_t[k]) * self.config.stats_rate)
        self._stats_t[k] = t
        if tokens < 1.0 or len(self._pending_stats) >= _MAX_PENDING_STATS:
            self._stats_tokens[k] = tokens
            self.drops["rate_limited"] += 1
            return
        self._stats_tokens[k] = tokens - 1.0
        if self.lockstep:
            self._reply_stats(pkt.nonce, addr)
        else:  # realtime: built in the slack before a deadline, never inside a tick
            self._pending_stats.append((pkt.nonce, addr, time.perf_counter_ns()))

    def _reply_stats(self, nonce: int, addr: Any) -> None:
        self.counts["stats_replies"] += 1
        self._send(P.pack_stats_reply(self._status(), self.epoch, nonce, self.stats(), self.key), addr)

    # ------------------------------------------------------------------ loops
    def serve_forever(self) -> None:
        """Run until :meth:`stop` (or ``config.duration``)."""
        t_end = None if self.config.duration is None else time.perf_counter() + self.config.duration
        try:
            if self.lockstep:
                self._loop_lockstep(t_end)
            else:
                self._loop_realtime(t_end)
        finally:
            if self.stopped_by is None:
                self.stopped_by = "duration"

    def _drain(self, sock: socket.socket, budget: int) -> int:
        """Read and handle up to ``budget`` datagrams of ``sock``; returns how many."""
        n = 0
        session = sock is self.ssock
        peer = self._ssock_peer
        handle = self.handle
        rxq = self._rxq
        k = 1 if session else 0
        while n < budget:
            try:
                if rxq:
                    data, anc, _, addr = sock.recvmsg(_RECV, _CMSG)
                    if anc:  # (SOL_SOCKET, SO_RXQ_OVFL, u32 drops so far)
                        self._kdrops[k] = int.from_bytes(anc[0][2][:4], "little")
                    if session:
                        addr = peer
                elif session:
                    data, addr = sock.recv(_RECV), peer
                else:
                    data, addr = sock.recvfrom(_RECV)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counts["recv_errors"] += 1  # e.g. an ICMP error reported late
                break
            n += 1
            handle(data, addr)
            if session and sock is not self.ssock:  # the session ended or moved
                break
        return n

    def _service(self, timeout_s: float) -> None:
        """One select over the owner's socket and (budget left) the shared one, then drain."""
        rlist = [self.ssock] if self.ssock is not None else []
        if self._budget > 0:
            rlist.append(self.sock)
        if not rlist:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return
        if timeout_s > 0:
            r, _, _ = select.select(rlist, [], [], timeout_s)
        else:
            r = rlist
        for s in r:
            if s is self.sock:
                self._budget -= self._drain(s, self._budget)
            elif s is self.ssock:
                self._drain(s, _SESSION_BUDGET)

    def _loop_lockstep(self, t_end: float | None) -> None:
        self._begin()  # tick 0 of the idle machine (nobody to send it to yet)
        while not self._stop:
            if t_end is not None and time.perf_counter() >= t_end:
                return
            self._budget = self.config.drain_budget * 4
            try:
                self._service(0.05)
            except InterruptedError:  # pragma: no cover - PEP 475 retries
                continue
            self._check_lease(time.perf_counter_ns())

    def _wait_until(self, t_ns: int) -> None:
        """Service packets until the wall clock reaches t_ns (or a restart / stop)."""
        clock = time.perf_counter_ns
        spin = self._spin_ns
        while not (self._stop or self._restart):
            rem = t_ns - clock()
            if rem <= 0:
                return
            if self._pending_stats and (rem > _STATS_SLACK_NS
                                        or clock() - self._pending_stats[0][2] > _STATS_WAIT_NS):
                nonce, addr, _ = self._pending_stats.pop(0)
                self._reply_stats(nonce, addr)
                continue
            self._service((rem - spin) * 1e-9 if rem > spin else 0.0)

    def _record_jitter(self, late_ns: int) -> None:
        b = late_ns // 1000
        self._jit_hist[min(b, self._jit_bins)] += 1
        self._jit_n += 1
        self._jit_sum += late_ns
        self._jit_max = max(self._jit_max, late_ns)
        self._jit_max_since = max(self._jit_max_since, late_ns)

    def _loop_realtime(self, t_end: float | None) -> None:
        _set_timer_slack()
        clock = time.perf_counter_ns
        t0 = clock()
        stop_ns = None if t_end is None else t0 + int((t_end - time.perf_counter()) * 1e9)
        budget = self.config.drain_budget
        while not self._stop:
            if self._restart:  # a RESET: tick 0 of the new trial starts now
                self._restart = False
                t0 = clock()
            if self._budget <= 0:
                self.counts["budget_exhausted_ticks"] += 1
            self._budget = budget  # datagrams of the shared socket read during this tick
            i = self.core.tick_index
            dl = t0 + self._ns(i)
            self._wait_until(dl)
            if self._stop:
                return
            if self._restart:
                continue
            now = clock()
            if stop_ns is not None and now >= stop_ns:
                return
            late = now - dl
            if late > _RESYNC_NS:  # descheduled for long: re-anchor instead of a burst
                self.resyncs += 1
                t0 = now - self._ns(i)
                dl = now
                late = 0
            self._record_jitter(late)
            self._check_lease(now)
            self._begin()
            cdl = dl + self._window_ns
            while self._cmd is None and not (self._restart or self._stop):
                rem = cdl - clock()
                if rem <= 0:
                    break
                self._service(rem * 1e-9)
            if self._restart:
                continue
            self._end(self._cmd)
            self.rt_ticks += 1
            if clock() > dl + self._tick_ns:
                self.missed_deadlines += 1
                self._prev_flags |= P.Status.DEADLINE_MISSED

    # ------------------------------------------------------------------ statistics
    def _rt_counters(self) -> tuple:
        return (self._jit_hist.copy(), self._jit_n, self._jit_sum, self.rt_ticks, self.missed_deadlines,
                self.commands_missing)

    def _rt_stats(self, mark: tuple | None) -> dict:
        """Realtime tick statistics since ``mark`` (a :meth:`_rt_counters` snapshot; None: all)."""
        if mark is None:
            hist, n, tot, t0, m0, c0 = self._jit_hist, self._jit_n, self._jit_sum, 0, 0, 0
            jmax = self._jit_max
        else:
            h0, n0, s0, t0, m0, c0 = mark
            hist, n, tot = self._jit_hist - h0, self._jit_n - n0, self._jit_sum - s0
            jmax = self._jit_max_since
        if n:
            cum = np.cumsum(hist)

            def pct(q: float) -> float:
                b = int(np.searchsorted(cum, max(1, math.ceil(q * n))))
                return min(b + 0.5, float(self._jit_bins))  # bin centre, us

            jitter = {"p50_us": min(pct(0.5), jmax * 1e-3), "p99_us": min(pct(0.99), jmax * 1e-3),
                      "max_us": jmax * 1e-3, "mean_us": tot / n * 1e-3, "n": int(n), "bin_us": 1.0}
        else:
            jitter = None
        ticks = self.rt_ticks - t0
        missed = self.missed_deadlines - m0
        missing = self.commands_missing - c0
        return {"ticks": ticks, "jitter": jitter, "missed_deadlines": missed,
                "missed_deadline_fraction": missed / ticks if ticks else None,
                "commands_missing": missing,
                "command_missing_fraction": missing / ticks if ticks else None}

    def kernel_drops(self) -> dict | None:
        """Datagrams the kernel dropped because a receive buffer was full (Linux
        ``SO_RXQ_OVFL``: the count the kernel attaches to each datagram received, so drops
        show once the next datagram is read): ``shared`` (the server's port), ``session``
        (the owners' sockets) and ``total``; None where unavailable."""
        if not self._rxq:
            return None
        shared, session = self._kdrops[0], self._closed_session_drops + self._kdrops[1]
        return {"shared": shared, "session": session, "total": shared + session}

    def stats(self) -> dict:
        """Statistics and configuration as a JSON-friendly dict (see README.md (section "Hardware in the loop"))."""
        desc = self._desc
        drops_total = sum(self.drops.values())
        cfg = self.config
        now = time.perf_counter_ns()
        return {
            "protocol_version": P.VERSION_AUTH if self.key is not None else P.VERSION,
            "mode": cfg.mode,
            "address": self.address,
            "uptime_s": time.perf_counter() - self._t_start,
            "stopped_by": self.stopped_by,
            "epoch": self.epoch,
            "trial_index": self.trial_index,
            "tick": self.tick,
            "last_command_tick": self.last_applied,
            "peer": None if self.peer is None else P.format_address(*self.peer[:2]),
            "session": {"live": self._live(now), "expired": self._expired,
                        "idle_s": None if self.peer is None else (now - self._peer_ns) * 1e-9,
                        "own_socket": self.ssock is not None},
            "status": self._status(),
            "status_names": P.status_names(self._status()),
            "trip": self.trip,
            "locked_out": self.locked_out,
            "saturation_history": {"value": self._heat, "limit": self._heat_max, "enforced": self._cleared},
            "ticks": self.ticks,
            "packets": dict(self.counts),
            "drops": dict(self.drops),
            "drops_total": drops_total,
            "kernel_drops": self.kernel_drops(),
            "faults": dict(self.faults),
            "current_limited_ticks": self.current_limited_ticks,
            "realtime": None if self.lockstep else {
                **self._rt_stats(None),
                "resyncs": self.resyncs,
                "since_reset": self._rt_stats(self._rt_mark) if self.epoch else None,
            },
            "config": {
                "tick_s": self.tick_s,
                "substeps": desc["substeps"],
                "watchdog_s": cfg.watchdog if not self.lockstep else None,
                "command_window_s": cfg.command_window if not self.lockstep else None,
                "spin_s": cfg.spin,
                "max_hold_ticks": P.MAX_HOLD if self.lockstep else None,
                "authenticated": self.key is not None,
                "lease_s": cfg.lease,
                "clear_interval_s": cfg.clear_interval,
                "lockout": {"trips": cfg.lockout_trips, "window_s": cfg.lockout_window},
                "cooling": cfg.cooling,
                "drain_budget": cfg.drain_budget,
                "stats_rate": cfg.stats_rate,
                "n_actuators": self.n_act,
                "n_sensors": 5,
                "actuator": desc["actuator"],
                "sensor": desc["sensor"],
                "stroke_m": desc["stroke_m"],
            },
        }


def _set_timer_slack(ns: int = 1000) -> None:
    """Linux: shrink the timer slack (default 50 us) so that sleeps wake on time."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):  # pragma: no cover
        pass


def serve(config: ServerConfig, emulator: BeamEmulator | None = None, *,
          out: TextIO | None = None, err: TextIO | None = None) -> dict:
    """Run a :class:`PlantServer` until SIGINT / SIGTERM (or ``config.duration``).

    Prints a ready line (``hil serve: listening on udp://HOST:PORT (MODE)``) on ``err``,
    and at exit the statistics as one JSON object on ``out`` and a one-line summary on
    ``err``.

    Returns
    -------
    dict
        The final statistics.
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    server = PlantServer(emulator, config)

    def on_signal(signum: int, frame: Any) -> None:
        server.stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    auth = ", authenticated (protocol v2)" if server.key is not None else ""
    print(f"hil serve: listening on {server.address} ({config.mode}){auth}", file=err, flush=True)
    try:
        server.serve_forever()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        stats = server.stats()
        server.close()
        print(json.dumps(P._json_safe(stats), indent=2, allow_nan=False), file=out, flush=True)
        rt = stats["realtime"]
        kd = stats["kernel_drops"]
        msg = (f"hil serve: stopped ({stats['stopped_by']}); {stats['ticks']} ticks, "
               f"{stats['packets']['received']} packets in, {stats['drops_total']} dropped"
               + (f" (+{kd['total']} by the kernel)" if kd and kd["total"] else ""))
        if rt and rt["jitter"]:
            msg += (f"; jitter p50 {rt['jitter']['p50_us']:.1f} us, p99 {rt['jitter']['p99_us']:.1f} us, "
                    f"max {rt['jitter']['max_us']:.1f} us; missed deadlines {rt['missed_deadlines']} "
                    f"({100 * rt['missed_deadline_fraction']:.3f} %)")
        print(msg, file=err, flush=True)
    return stats
