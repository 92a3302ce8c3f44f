"""An emulated machine as a plant process on UDP (``hil serve``): hardware-in-the-loop.

An external controller drives the MuJoCo model of any machine (:class:`hil.plant.core.PlantCore`)
over the binary protocol of :mod:`hil.net.protocol`, version 3, whose row layout is the
machine's (:class:`hil.net.protocol.Layout`; documented in ``docs/guide/udp-protocol.md``). One
server process runs many trials: a RESET packet starts a new trial from rest.

Modes
-----
``realtime``
    The machine's I/O tick is paced to the wall clock (``time.perf_counter_ns``, integer tick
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
A RESET from rest makes its sender the *owner* (:class:`hil.net.session.Lease`). While
the lease is live only the owner may RESET, CLEAR, COMMAND, HOLD or RELEASE; a RESET or
STATS_REQUEST of anybody else is answered BUSY (owner since, lease ends in), anything
else is refused and counted (``foreign_peer``). Only the owner's control traffic
(COMMAND, HOLD, RESET, CLEAR) renews the lease; after ``lease`` seconds without it
another sender may take over with a RESET. The socket is the server's alone (no
``SO_REUSEPORT``: a second bind of the port fails). With a secret, a sender is a session
(sealed packets: a HELLO / CHALLENGE handshake with fresh nonces, per-session keys,
counters under a sliding anti-replay window, bound to the sender's address; pending sessions
bounded per address and evicted by inactivity, HELLOs rate-limited per address before any
work; see :mod:`hil.net.session`), and nothing unauthenticated is answered. A HELLO, RESET
or STATS_REQUEST of an older protocol version is answered REFUSED (the version spoken).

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
  rate-limited (one per ``clear_interval``), leaves the coil's heat as it is (below),
  holds zero current until a new command arrives, and is refused once ``lockout_trips`` trips happened within
  ``lockout_window`` seconds of one trial (LOCKED_OUT: only a RESET from rest leaves it);
* the coils' I^2t account (:class:`hil.plant.safety.CoilHeat`) belongs to the machine: it
  persists across RESET, sessions and takeovers and cools with wall-clock time.

Robustness: every datagram is filtered by size and magic, then decoded and checked
(:meth:`PlantServer.handle`); what is malformed, of a wrong version, unauthenticated, of a
wrong type, non-finite, of another peer or epoch, duplicated, late or for a future tick is
counted by cause and dropped. The tick loop reads at most ``drain_budget`` datagrams
per tick; the full STATS go only to the owner and authenticated sessions (others get a
small answer), at most ``stats_rate`` per second, and (realtime) only in the slack before
a tick's deadline. All time rules (lease, watchdog, CLEAR rate, lockout window, the
coil's cooling) read an injected clock, so tests run them on a clock they control. Statistics (packets, drops, kernel receive-buffer drops,
tick jitter p50/p99/max, missed deadlines, faults) answer a STATS_REQUEST and are printed
as one JSON object on stdout at exit (SIGINT / SIGTERM give a clean exit).
"""

from __future__ import annotations

import json
import math
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Callable, TextIO


from sdff._validation import check_int, check_nonnegative, check_positive

from hil.net import protocol as P
from hil.net import session as S
from hil.net.stats import DROP_CAUSES, ServerStats
from hil.loop.emulator import BeamEmulator
from hil.plant.core import PlantCore
from hil.plant.safety import CoilHeat, Fault, heat_reason, watchdog_reason

if TYPE_CHECKING:  # annotations only (hil.net.realtime is imported where it is used)
    from hil.net.realtime import PhysicsCost, RealtimeOptions

__all__ = ["ServerConfig", "PlantServer", "serve", "MODES", "DROP_CAUSES"]


MODES: tuple[str, ...] = ("realtime", "lockstep")

_MAX_PENDING_STATS = 4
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
    command_window : float or None
        Realtime: how long after the deadline t_i the server waits for the COMMAND of
        tick i before holding the previous current, s; in (0, tick). Default (None) 60 % of
        the machine's tick.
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
        Shared secret (>= 16 bytes): every sender must then open an authenticated session
        (sealed packets), and the answers are sealed for it. None: plain packets (loopback
        only).
    insecure : bool
        Allow a non-loopback bind without a secret (version 1 on the network).
    lease : float
        A session whose owner sent no control traffic (COMMAND, HOLD, RESET, CLEAR) for
        this long, s, may be taken over by another sender's RESET. Default 2.0.
    clear_interval : float
        At most one CLEAR per this many seconds; CLEARs in between are refused and
        counted (``rate_limited``). Default 0.1.
    lockout_trips, lockout_window : int, float
        This many trips within ``lockout_window`` seconds of one trial lock the machine out
        (LOCKED_OUT: CLEAR refused, only a RESET from rest starts again). Default 3 in 10 s.
    cooling : int
        The coils' I^2t account (:class:`hil.plant.safety.CoilHeat`): +``cooling`` per tick
        the amplifier drives clipped current, -1 per other tick and per tick length of
        idle wall-clock time; a clipped tick above ``cooling * max_saturated_ticks`` trips
        OVERCURRENT. The account survives RESET, sessions and takeovers. Default 10.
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
    command_window: float | None = None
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
        if self.command_window is not None:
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


def _nominal_force_constants(core: PlantCore) -> tuple[float, ...]:
    """The coils' nominal force constants, N/A, as the plant core uses them (the machine's own,
    or the amplifier model's for every coil when one is given; the realism effects' mismatch,
    which a controller cannot know, left out)."""
    own = tuple(float(k) for k in core.machine.force_constants)
    if core.spec.get("actuator") is not None or all(k == own[0] for k in own):
        return (float(core.actuator.force_constant),) * core.n_actuators
    return own


class PlantServer:
    """Serve a machine's :class:`PlantCore` over UDP (see the module docstring).

    Parameters
    ----------
    emulator : PlantCore or BeamEmulator, optional
        The machine (its model, sensor model, actuator model, safety limits, effects); default
        ``BeamEmulator()`` (the library's default machine, 1 um quantisation, no noise).
    config : ServerConfig, optional

    Notes
    -----
    Single-threaded: :meth:`serve_forever` runs the loop; :meth:`stop` (e.g. from a
    signal handler) ends it within one tick (realtime) or 50 ms (lockstep).
    """

    def __init__(self, emulator: BeamEmulator | PlantCore | None = None, config: ServerConfig | None = None, *,
                 clock: Callable[[], int] = time.perf_counter_ns) -> None:
        emu = BeamEmulator() if emulator is None else emulator
        if isinstance(emu, BeamEmulator):
            emu = emu.core
        if not isinstance(emu, PlantCore):
            raise TypeError(f"emulator must be a PlantCore or a BeamEmulator; got {type(emulator).__name__}")
        self.core = emu
        self.config = ServerConfig() if config is None else config
        if not isinstance(self.config, ServerConfig):
            raise TypeError(f"config must be a ServerConfig; got {type(config).__name__}")
        if not callable(clock):
            raise TypeError(f"clock must be a callable returning nanoseconds; got clock={clock!r}")
        self.clock = clock
        cfg = self.config
        self.lockstep = cfg.mode == "lockstep"
        self.tick_s = self.core.tick_s
        frac = Fraction(self.tick_s).limit_denominator(10**9)
        self._tick_num, self._tick_den = frac.numerator * 10**9, frac.denominator
        self._tick_ns = self._ns(1)
        #: realtime: how long the server waits for a tick's command, s
        self.command_window = 0.6 * self.tick_s if cfg.command_window is None else cfg.command_window
        if not self.command_window < self.tick_s:
            raise ValueError(f"command_window must be shorter than the tick ({self.tick_s!r} s); "
                             f"got command_window={cfg.command_window!r}")
        self._window_ns = round(self.command_window * 1e9)
        self._spin_ns = round(cfg.spin * 1e9)
        self._clear_ns = round(cfg.clear_interval * 1e9)
        self.secret: bytes | None = cfg.secret  # type: ignore[assignment]
        self._k_hs = None if self.secret is None else S.handshake_key(self.secret)
        self.sessions = S.SessionTable(clock)  # authenticated sessions: pending and established
        self.hello_gate = S.AddressGate(clock)  # HELLOs per source address, before any work
        self.n_act = self.core.n_actuators
        #: the session's row layout: the machine's sensors and actuators (hil.net.protocol.Layout)
        self.layout = P.Layout(self.core.n_sensors, self.n_act)
        self._sizes = P.request_sizes(self.layout, self.secret is not None)
        self._open_socket(cfg)
        self._zeros = [0.0] * self.n_act
        self._mode_bit = P.Status.LOCKSTEP if self.lockstep else 0
        self._desc = self.core.describe()  # static: the machine's configuration
        self._desc_kf = _nominal_force_constants(self.core)
        self.heat = CoilHeat(cfg.cooling, self.core.actuator.max_saturated_ticks, self._tick_ns, clock)
        self.lease = S.Lease(round(cfg.lease * 1e9), clock)
        self.stats_rec = ServerStats(cfg.jitter_range)
        self.drops, self.counts, self.faults = self.stats_rec.drops, self.stats_rec.counts, self.stats_rec.faults
        self._t_start = clock()
        self._stop = False
        self.stopped_by: str | None = None
        #: What the process got for real time and the machine's margin (:func:`serve` fills it in).
        self.realtime_setup: dict | None = None
        self._budget = cfg.drain_budget
        self._stats_bucket = [S.TokenBucket(cfg.stats_rate, 10.0, clock) for _ in range(2)]  # owner, others
        self._refuse_bucket = S.TokenBucket(cfg.stats_rate, 10.0, clock)  # version messages to old clients
        self._pending_stats: list[tuple[int, Any, int]] = []
        # trial state
        self.epoch = 0
        self.nonce = 0
        self.trial_index = 0
        self.owner_ch: S.Channel | None = None
        self._last_clear_ns = -(10**18)
        self._restart = False
        self._new_trial(0)

    @property
    def peer(self) -> Any:
        """The owner's address (None without an owner)."""
        own = self.lease.owner
        return None if own is None else own[0]

    # ------------------------------------------------------------------ socket
    def _open_socket(self, cfg: ServerConfig) -> None:
        """Bind the server's socket, exclusively: no SO_REUSEPORT / SO_REUSEADDR, so a second
        bind of the port (another process, another server) fails."""
        ip, family = P.resolve_host("host", cfg.host)
        self.family = family
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.bind((ip, cfg.port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"cannot bind UDP {P.format_address(ip, cfg.port)} (host={cfg.host!r}, "
                          f"port={cfg.port!r}): {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self._rxq = self._enable_rxq_ovfl(self.sock)
        self._kdrop = 0  # kernel drop counter (SO_RXQ_OVFL)
        self._bound = self.sock.getsockname()
        self.address = P.format_address(*self._bound[:2])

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

    # ------------------------------------------------------------------ helpers
    def _ns(self, i: int) -> int:
        """Integer nanoseconds of i ticks (exact tick counting, no float accumulation)."""
        return (i * self._tick_num) // self._tick_den

    def _send(self, data: bytes, addr: Any) -> None:
        try:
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
        """Close the socket."""
        self.sock.close()

    def _live(self, now_ns: int | None = None) -> bool:
        """Whether a session is live (an owner whose control traffic came within the lease)."""
        return self.lease.live(now_ns)

    def _check_lease(self, now_ns: int) -> None:
        if self.lease.check(now_ns):
            self.counts["leases_expired"] += 1

    def _end_session(self) -> None:
        """RELEASE: no owner any more; the amplifier drives zero until the next trial."""
        self.lease.release()
        self.owner_ch = None
        self._held = list(self._zeros)
        self._cmd = None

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
                t = self.clock() * 1e-9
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
                             measured.tolist(), self._applied, self.owner_ch)

    def _begin(self) -> None:
        """Send the SENSOR packet of tick i (the state at t_i, read when tick i - 1 ended)."""
        self.tick, self.open, self._cmd = self.core.tick_index, True, None
        self._last_answer = self._sensor_packet()
        if self.peer is not None and not self.lease.expired:
            self._send(self._last_answer, self.peer)
            self.counts["sensor_sent"] += 1

    def _end(self, cmd: list[float] | None) -> None:
        """Close tick i: watchdog, the coil's I2t account, then the plant core's tick."""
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
                self.stats_rec.commands_missing += 1
                if (silence > self.config.watchdog
                        and not any(f.kind == "watchdog" for f in core.faults)):
                    core.trip(Fault("watchdog", i, watchdog_reason(silence, self.config.watchdog, i,
                                                                   self.tick_s)))
        pre = core.fault
        heat = self.heat
        heat.cool_wall(1)
        if pre is None and heat.trips_now(core.actuator.drive(cmd)[1]):  # the coil's I2t account
            core.trip(Fault("overcurrent", i, heat_reason(heat.value, heat.limit, i, self.tick_s)))
            self.counts["heat_trips"] += 1
            heat.trips += 1
            pre = core.fault
        blk = core.tick(cmd)
        if blk.saturated:
            flags |= P.Status.CURRENT_LIMITED
            self.stats_rec.current_limited_ticks += 1
        a = blk.applied[-1]
        driven = pre is None and blk.saturated and a.any()
        heat.add(int(driven), int(not driven))
        self._note_faults()
        self._applied = a.tolist()
        self._prev_flags = flags
        self.open = False
        self.stats_rec.ticks += 1

    def _hold(self, cmd: list[float], n: int) -> None:
        """Lockstep HOLD: ``n`` ticks of ``cmd`` in one :meth:`PlantCore.hold`; answer with a
        SENSOR_BLOCK whose readings equal the SENSOR packets of ``n`` COMMANDs."""
        i = self.tick
        self.last_applied = self.last_cmd_tick = i
        self.counts["holds_applied"] += 1
        core = self.core
        if not self.heat.safe_for(n):  # the coil's I2t account may trip inside the hold: tick by tick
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
                        self.stats_rec.current_limited_ticks += 1
                        if any(app[k]):
                            driven += 1
                    rows.append((bits | flags | base, (j + 1) * self.tick_s, meas[k], app[k]))
                    self._prev_flags = flags
            self.heat.cool_wall(n)
            self.heat.add(driven, n - driven)
            self.stats_rec.ticks += n
            self._applied = app[-1]
            self._note_faults()
        self.tick, self.open, self._cmd = core.tick_index, True, None
        self._last_answer = P.pack_sensor_block(self.epoch, self.nonce, i + 1, rows, self.owner_ch)
        self._send(self._last_answer, self.peer)
        self.counts["sensor_sent"] += 1

    # ------------------------------------------------------------------ packets
    def handle(self, data: bytes, addr: Any) -> bool:
        """Filter, authenticate, decode, check and act on one datagram; everything invalid is
        counted and dropped. Whether it was dropped at no cost (a HELLO of an address over its
        rate: the loop need not count it against the tick's budget)."""
        self.counts["received"] += 1
        if (self.secret is not None and len(data) == P.HANDSHAKE_SIZE and data[5] == P.HELLO
                and not self.hello_gate.allow(addr)):  # a flooding address: one look-up, no answer
            self.drops["hello_rate"] += 1
            return True
        if len(data) not in self._sizes or data[:4] != P.MAGIC:  # cheap first filter
            self.drops["unauthenticated" if self.secret is not None and len(data) > 5 and not data[5] & P.SEALED
                       and data[4] == P.VERSION else "malformed"] += 1
            return False
        if data[4] != P.VERSION:
            self.drops["bad_version"] += 1
            if data[4] in P.OLD_VERSIONS and data[5] in (P.HELLO, P.RESET, P.STATS_REQUEST):
                self._refuse_version(data, addr)
            return False
        try:
            if self.secret is None:
                sid, ch, pkt = 0, None, P.decode(data, None, self.layout)
            elif len(data) == P.HANDSHAKE_SIZE and data[5] == P.HELLO:
                self._on_hello(data, addr)
                return False
            else:
                sid, ch = self._channel(data, addr)
                pkt = P.decode(data, ch, self.layout)
                if sid not in self.sessions.established:
                    self.sessions.establish(ch, None if self.lease.owner is None else self.lease.owner[1])
                else:
                    self.sessions.touch(sid)
        except P.ProtocolError as exc:
            self.drops[exc.cause] += 1
            return False
        who = (addr, sid)
        cls = pkt.__class__
        if cls is P.CommandPacket:
            self._on_command(pkt, who, pkt.currents, 0, False)
        elif cls is P.HoldPacket:
            self._on_command(pkt, who, pkt.currents, pkt.n, True)
        elif cls is P.ResetPacket:
            if pkt.options & P.RESET_CLEAR_FAULTS_ONLY:
                self._on_clear(pkt, who, ch)
            else:
                self._on_reset(pkt, who, ch)
        elif cls is P.StatsRequest:
            self._on_stats(pkt, who, ch)
        elif cls is P.ReleasePacket:
            self._on_release(pkt, who)
        else:  # SENSOR / STATS_REPLY / SENSOR_BLOCK / BUSY are server -> client only
            self.drops["unexpected_type"] += 1
        return False

    def _channel(self, data: bytes, addr: Any) -> tuple[int, S.Channel]:
        """The session a sealed packet claims, if it is known and bound to ``addr`` (a pending
        session's keys are derived here, on its first sealed packet)."""
        if not data[5] & P.SEALED:
            raise P.ProtocolError("unauthenticated", "packets must be sealed (a secret is configured)")
        sid = P.sealed_sid(data)
        ses = self.sessions.get(sid)
        if ses is None:
            raise P.ProtocolError("unknown_session", f"no session {sid}")
        if ses.__class__ is S.Pending:
            if ses.addr != addr:
                raise P.ProtocolError("unknown_session", f"session {sid} belongs to another address")
            k_c2s, k_s2c = S.session_keys(self.secret, ses.cn, ses.sn, sid, ses.peer)  # type: ignore[arg-type]
            return sid, S.Channel(sid, k_s2c, k_c2s, addr)
        if ses.peer != addr:  # a session is bound to its peer's address
            raise P.ProtocolError("unknown_session", f"session {sid} belongs to another address")
        return sid, ses

    def _on_hello(self, data: bytes, addr: Any) -> None:
        """Handshake: a pending session bound to ``addr`` (:class:`hil.net.session.SessionTable`:
        bounded per address, evicted by inactivity), answered CHALLENGE."""
        cn = P.decode_hello(data)
        peer = P.format_address(*addr[:2])
        p = self.sessions.add_pending(cn, S.fresh_nonce(), peer, addr)
        self.counts["handshakes"] += 1
        self._send(P.pack_challenge(p.sid, cn, p.sn, peer, self._k_hs), addr)  # type: ignore[arg-type]

    def _refuse_version(self, data: bytes, addr: Any) -> None:
        """A HELLO, RESET or STATS_REQUEST of an older protocol version: a REFUSED answer (at most
        3x the request, rate-limited), so that its client can say why."""
        if not self._refuse_bucket.take():
            return
        self.counts["version_refusals"] += 1
        self._send(P.pack_refused(f"protocol {P.VERSION} needed; got {data[4]} (upgrade)", 3 * len(data)), addr)

    def _owner(self, who: Any, what: str) -> bool:
        """Whether ``who`` owns the session; counts the drop otherwise."""
        if self.lease.owner is None:
            self.drops["no_session"] += 1
            return False
        if who != self.lease.owner:
            self.drops["foreign_peer"] += 1
            self.counts[f"foreign_{what}"] += 1
            return False
        return True

    def _busy(self, nonce: int, who: Any, ch: S.Channel | None) -> None:
        """Tell a non-owner who holds the plant (rate-limited like STATS)."""
        if not self._stats_bucket[1].take():
            self.counts["busy_suppressed"] += 1  # (the request itself is counted once, by its cause)
            return
        self.counts["busy_replies"] += 1
        self._send(P.pack_busy(nonce, *self.lease.busy(), ch), who[0])

    def _on_command(self, pkt: Any, who: Any, c: tuple, n: int, hold: bool) -> None:
        if not all(map(math.isfinite, c)):
            self.drops["non_finite"] += 1
            return
        if not self._owner(who, "commands"):
            return
        if pkt.epoch != self.epoch:
            self.drops["stale_epoch"] += 1
            return
        if hold and (not self.lockstep or not 1 <= n <= self.layout.max_hold):
            self.drops["bad_hold"] += 1
            return
        self.lease.renew(who)  # the owner's control traffic
        t = pkt.tick
        if t == self.last_applied:
            self.drops["duplicate"] += 1
            if self.lockstep and self.open:  # the client may have lost our answer: resend it
                self._send(self._last_answer, who[0])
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
            if hold:
                self._hold(list(c), n)
            else:
                self._end(list(c))
                self._begin()
        else:
            self._cmd = list(c)

    def _on_clear(self, pkt: P.ResetPacket, who: Any, ch: S.Channel | None) -> None:
        if not self._owner(who, "clears"):
            return
        self.lease.renew(who)
        now = self.clock()
        self.nonce = pkt.nonce
        if self.locked_out:
            self.drops["locked_out"] += 1
        elif now - self._last_clear_ns < self._clear_ns:
            self.drops["rate_limited"] += 1
        else:
            self._last_clear_ns = now
            self.counts["clears"] += 1
            if self.core.fault is not None:
                self.core.clear_faults()  # the core's run restarts; the coil's heat does not
            self._seen_faults = 0
            self._was_latched = False
            self.trip = None
            self._held = list(self._zeros)  # never re-apply a stale current: zero until a new command
            self._cmd = None
            self.last_cmd_tick = self.tick - 1 if self.open else self.tick
        # answer the owner with the current SENSOR packet: new status (trips still set if refused)
        self._send(self._sensor_packet(), who[0])

    def _on_release(self, pkt: P.ReleasePacket, who: Any) -> None:
        if not self._owner(who, "commands"):
            return
        self.counts["releases"] += 1
        self._end_session()

    def _on_reset(self, pkt: P.ResetPacket, who: Any, ch: S.Channel | None) -> None:
        lease = self.lease
        if lease.owner is not None and who != lease.owner:
            if lease.live():
                self.drops["foreign_peer"] += 1
                self.counts["foreign_resets"] += 1
                self._busy(pkt.nonce, who, ch)
                return
            self.counts["takeovers"] += 1
        if (who == lease.owner and pkt.nonce == self.nonce and pkt.trial_index == self.trial_index
                and self.epoch and self.tick == 0 and self.last_applied < 0):
            self.counts["duplicate_resets"] += 1  # a retried RESET: answer again, do not restart
            lease.renew(who)
            if self._last_answer and not self._restart:
                self._send(self._last_answer, who[0])
            return
        self.counts["resets"] += 1
        self.epoch = (self.epoch + 1) & 0xFFFFFFFF
        self.nonce = pkt.nonce
        lease.acquire(who)
        self.owner_ch = ch
        self.stats_rec.new_mark()
        self._new_trial(pkt.trial_index)
        if self.lockstep:
            self._begin()
        else:
            self._restart = True

    def _on_stats(self, pkt: P.StatsRequest, who: Any, ch: S.Channel | None) -> None:
        """Full statistics to the owner; BUSY to anybody else while the owner's lease is live;
        with the plant free, full statistics to authenticated sessions and padded requests
        (a reply at most 3x the request: no amplification), a small answer to the rest."""
        self.counts["stats_requests"] += 1
        owner = who == self.lease.owner
        full = owner or ch is not None or pkt.padded
        if not owner and self.lease.live():
            self._busy(pkt.nonce, who, ch)
            return
        if not self._stats_bucket[0 if owner else 1].take() or len(self._pending_stats) >= _MAX_PENDING_STATS:
            self.drops["rate_limited"] += 1
            return
        if self.lockstep:
            self._reply_stats(pkt.nonce, who, full)
        else:  # realtime: built in the slack before a deadline, never inside a tick
            self._pending_stats.append((pkt.nonce, who, full, self.clock()))

    def _reply_stats(self, nonce: int, who: Any, full: bool) -> None:
        ch = self.sessions.channel(who[1]) if who[1] else None
        reply = P.pack_stats_reply(self._status(), self.epoch, nonce, self.stats() if full else self.public_stats(), ch)
        if full and ch is None and who != self.lease.owner and len(reply) > 3 * P.STATS_PADDED:
            reply = P.pack_stats_reply(self._status(), self.epoch, nonce, self.public_stats(), ch)
        self.counts["stats_replies"] += 1
        self._send(reply, who[0])

    def public_stats(self) -> dict:
        """The small answer to an unpadded STATS_REQUEST of a non-owner (version 1)."""
        return {"protocol_version": P.VERSION, "mode": self.config.mode, "owned": self.lease.owner is not None,
                "authenticated": self.secret is not None, "public": True}

    # ------------------------------------------------------------------ loops
    def serve_forever(self) -> None:
        """Run until :meth:`stop` (or ``config.duration``): :mod:`hil.net.scheduler`'s loop of the mode."""
        from hil.net.scheduler import run_lockstep, run_realtime

        t_end = None if self.config.duration is None else self.clock() + round(self.config.duration * 1e9)
        try:
            (run_lockstep if self.lockstep else run_realtime)(self, t_end)
        finally:
            if self.stopped_by is None:
                self.stopped_by = "duration"

    def begin_tick(self) -> None:
        """Realtime: tick i starts (lease check, the SENSOR packet of tick i to the owner)."""
        self._check_lease(self.clock())
        self._begin()

    def end_tick(self) -> None:
        """Realtime: the command window of tick i closed; integrate the tick with its command."""
        self._end(self._cmd)
        self.stats_rec.rt_ticks += 1

    def answer_pending_stats(self) -> None:
        """Realtime: build and send the oldest pending STATS reply (in the slack of a tick)."""
        nonce, who, full, _ = self._pending_stats.pop(0)
        self._reply_stats(nonce, who, full)

    # ------------------------------------------------------------------ statistics
    def kernel_drops(self) -> dict | None:
        """Datagrams the kernel dropped because the receive buffer was full (Linux
        ``SO_RXQ_OVFL``: the count the kernel attaches to each datagram received, so drops
        show once the next datagram is read) as ``{"total": n}``; None where unavailable."""
        return {"total": self._kdrop} if self._rxq else None

    def stats(self) -> dict:
        """Statistics and configuration as a JSON-friendly dict (docs/served-plant.md)."""
        desc = self._desc
        st = self.stats_rec
        cfg = self.config
        now = self.clock()
        return {
            "protocol_version": P.VERSION,
            "mode": cfg.mode,
            "address": self.address,
            "uptime_s": (now - self._t_start) * 1e-9,
            "stopped_by": self.stopped_by,
            "epoch": self.epoch,
            "trial_index": self.trial_index,
            "tick": self.tick,
            "last_command_tick": self.last_applied,
            "peer": None if self.peer is None else P.format_address(*self.peer[:2]),
            "session": {"live": self.lease.live(now), "expired": self.lease.expired,
                        "idle_s": None if self.peer is None else (now - self.lease.renewed_ns) * 1e-9,
                        "sessions": len(self.sessions.established), "pending": len(self.sessions.pending),
                        "evicted_pending": self.sessions.evicted_pending,
                        "evicted_established": self.sessions.evicted_established,
                        "sid_collisions": self.sessions.collisions},
            "status": self._status(),
            "status_names": P.status_names(self._status()),
            "trip": self.trip,
            "locked_out": self.locked_out,
            "saturation_history": {"value": self.heat.value, "limit": self.heat.limit, "trips": self.heat.trips},
            "ticks": st.ticks,
            "packets": dict(self.counts),
            "drops": dict(self.drops),
            "drops_total": sum(self.drops.values()),
            "kernel_drops": self.kernel_drops(),
            "faults": dict(self.faults),
            "current_limited_ticks": st.current_limited_ticks,
            "realtime_setup": self.realtime_setup,
            "realtime": None if self.lockstep else {
                **st.rt_stats(False),
                "resyncs": st.resyncs,
                "since_reset": st.rt_stats(True) if self.epoch else None,
            },
            "config": {
                "machine": desc["machine"],
                "tick_s": self.tick_s,
                "control_ts": self.core.machine.control_ts,
                "ticks_per_sample": self.core.machine.ticks_per_sample,
                "substeps": desc["substeps"],
                "watchdog_s": cfg.watchdog if not self.lockstep else None,
                "command_window_s": self.command_window if not self.lockstep else None,
                "spin_s": cfg.spin,
                "max_hold_ticks": self.layout.max_hold if self.lockstep else None,
                "authenticated": self.secret is not None,
                "lease_s": cfg.lease,
                "clear_interval_s": cfg.clear_interval,
                "lockout": {"trips": cfg.lockout_trips, "window_s": cfg.lockout_window},
                "cooling": cfg.cooling,
                "drain_budget": cfg.drain_budget,
                "stats_rate": cfg.stats_rate,
                "n_actuators": self.n_act,
                "n_sensors": self.layout.n_sensors,
                "actuator_names": list(self.core.machine.actuator_names),
                "sensor_names": list(self.core.machine.sensor_names),
                "force_constants": list(self._desc_kf),
                "actuator": desc["actuator"],
                "sensor": desc["sensor"],
                "stroke_m": desc["stroke_m"],
                "effects": desc["effects"],
            },
        }


def serve(config: ServerConfig, emulator: BeamEmulator | PlantCore | None = None, *,
          out: TextIO | None = None, err: TextIO | None = None,
          realtime: RealtimeOptions | None = None,
          measure: Callable[[PlantCore], PhysicsCost] | None = None) -> dict:
    """Run a :class:`PlantServer` until SIGINT / SIGTERM (or ``config.duration``).

    Real time first (:mod:`hil.net.realtime`): the scheduling class, locked memory and CPUs
    of ``realtime`` are asked for (:class:`~hil.net.realtime.RealtimeRefused` if refused);
    then, in realtime mode, the machine's physics is timed in that class (``measure``,
    default :func:`hil.net.realtime.measure_physics`) and a margin below
    ``realtime.min_margin`` is refused (:class:`~hil.net.realtime.MarginRefused`, the
    requests given back), all before the port is bound.
    Prints a ready line (``hil serve: listening on udp://HOST:PORT (MODE)``) and a line of
    what the process got (``hil serve: real time: ...``) on ``err``; the loop runs with the
    garbage collector quiet (:func:`~hil.net.realtime.quiet_gc`); at exit the requests are
    undone, and the statistics (with ``realtime_setup`` and, in realtime, the lateness
    histogram ``realtime.histogram``) are printed as one JSON object on ``out`` and a
    one-line summary on ``err``.

    Parameters
    ----------
    realtime : RealtimeOptions, optional
        Default ``RealtimeOptions()``: no class, no lock, no CPUs, the collector quiet, the
        default least margin.
    measure : callable, optional
        ``measure(core) -> PhysicsCost`` (tests pass one that returns a fixed cost).

    Returns
    -------
    dict
        The final statistics.
    """
    from hil.net import realtime as R

    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    opts = R.RealtimeOptions() if realtime is None else realtime
    if not isinstance(opts, R.RealtimeOptions):
        raise TypeError(f"realtime must be a RealtimeOptions or None; got {type(realtime).__name__}")
    core = emulator.core if isinstance(emulator, BeamEmulator) else emulator
    if core is None:
        core = BeamEmulator().core
    granted = R.apply_realtime(opts)  # first: the physics is then timed in the class it will run in
    margin = None
    try:
        if config.mode == "realtime":  # lockstep needs no margin: the plant waits for its controller
            margin = R.check_margin((measure or R.measure_physics)(core), opts.min_margin)
        server = PlantServer(core, config)
    except BaseException:
        granted.restore()
        raise
    server.realtime_setup = {**granted.report, "margin": None if margin is None else margin.as_dict()}

    def on_signal(signum: int, frame: Any) -> None:
        server.stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    auth = ", authenticated (sealed sessions)" if server.secret is not None else ""
    print(f"hil serve: listening on {server.address} ({config.mode}){auth}", file=err, flush=True)
    print(f"hil serve: real time: {granted.summary()}; "
          + (margin.line() if margin is not None else "no margin needed (lockstep)"), file=err, flush=True)
    try:
        with R.quiet_gc(opts.gc_freeze):
            server.serve_forever()
    finally:
        granted.restore()
        for s, h in old.items():
            signal.signal(s, h)
        stats = server.stats()
        server.close()
        if stats["realtime"] is not None:
            stats["realtime"]["histogram"] = server.stats_rec.histogram()
        print(json.dumps(P._json_safe(stats), indent=2, allow_nan=False), file=out, flush=True)
        print(_summary_line(stats), file=err, flush=True)
    return stats


def _summary_line(stats: dict) -> str:
    """The one line ``hil serve`` prints at exit."""
    rt = stats["realtime"]
    kd = stats["kernel_drops"]
    msg = (f"hil serve: stopped ({stats['stopped_by']}); {stats['ticks']} ticks, "
           f"{stats['packets']['received']} packets in, {stats['drops_total']} dropped"
           + (f" (+{kd['total']} by the kernel)" if kd and kd["total"] else ""))
    if rt and rt["jitter"]:
        msg += (f"; jitter p50 {rt['jitter']['p50_us']:.1f} us, p99 {rt['jitter']['p99_us']:.1f} us, "
                f"max {rt['jitter']['max_us']:.1f} us; missed deadlines {rt['missed_deadlines']} "
                f"({100 * rt['missed_deadline_fraction']:.3f} %)")
    return msg
