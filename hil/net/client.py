"""Controllers for the served plant (``hil serve``): a protocol client and a PlantRunner.

* :class:`PlantClient` speaks the UDP protocol of :mod:`hil.net.protocol`: connect (fetch the
  server's statistics and configuration), reset (a new trial from rest), exchange one
  tick (send the COMMAND of tick i, receive the SENSOR packet of tick i + 1), hold a
  command for a controller period (lockstep: one HOLD, a SENSOR_BLOCK of its readings),
  clear faults, request statistics, release the session, close. With a ``secret`` it
  opens an authenticated session (protocol version 2, :mod:`hil.net.session`): it checks
  that the server holds the secret (the CHALLENGE answers its fresh nonce), seals every
  packet and accepts only answers sealed for its session, once each (anti-replay).
  Everything received is validated (types, ranges, finiteness, lengths): a server that
  sends nonsense ends the run with :class:`PlantProtocolError`, a plant owned by somebody
  else with :class:`PlantBusy` (both :class:`ConnectionError`: exit 5 on the CLI).
* :class:`UdpPlantRunner` implements sdff's :class:`~sdff.runner.PlantRunner` against a
  served plant: it runs the controller block :class:`hil.loop.controller.ControllerBlock`
  (the one the in-process runner runs) on the client side and assembles the trial with
  :func:`hil.loop.trial.assemble_trial`. With a lockstep server the trial equals the
  in-process one bit for bit (the true, noise-free positions are not observable over the
  wire: ``e_fine_true`` is NaN); it sends one HOLD per controller period when the server
  offers it (``period_lockstep``), else one COMMAND per tick (always in real time).

Example
-------
>>> from hil.net.client import UdpPlantRunner                      # doctest: +SKIP
>>> runner = UdpPlantRunner("udp://127.0.0.1:5555", setup.reference, setup.n_samples,
...                         controller=setup.feedback.K)
>>> res = runner.run_trial(u_ff)                               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from sdff._validation import check_int, check_integer_ratio, check_positive
from sdff.runner import TrialResult, check_u_ff

from hil.net import protocol as P
from hil.net import session as S
from hil.model.beam import BeamParameters
from hil.model.conditions import CONTROL_TS
from hil.loop.controller import ControllerBlock
from hil.loop.ports import PortRecord, register_transport
from hil.loop.trial import EmulatorTrial, run_trial, to_trial_result
from hil.model.machine import Machine, load_machine
from hil.plant.io import SensorModel
from hil.plant.safety import FAULT_KINDS, Fault

if TYPE_CHECKING:  # annotations only (hil.net.realtime is imported where it is used)
    from hil.net.realtime import RealtimeOptions

__all__ = ["PlantClient", "UdpPort", "UdpPlantRunner", "PlantBusy", "PlantProtocolError", "check_config",
           "MAX_READING"]


class PlantBusy(ConnectionError):
    """The served plant is owned by another session (its BUSY answer, one line)."""


class PlantProtocolError(ConnectionError):
    """The server sent something a plant server must not (a bad type, range, length, non-finite value)."""


#: Largest |sensor reading| a client accepts, m: far beyond the stroke of any machine this
#: protocol serves (mm strokes); a reading beyond it is a broken or hostile server.
MAX_READING: float = 1.0


def _bad(address: str, what: str) -> PlantProtocolError:
    return PlantProtocolError(f"the plant server at {address} sent an invalid answer: {what}")


def check_config(cfg: Any, address: str) -> dict:
    """Validate the ``config`` of a server's statistics; the checked dict.

    Raises
    ------
    PlantProtocolError
        Naming the field, the expectation and the value received.
    """
    if not isinstance(cfg, dict):
        raise _bad(address, f"STATS config must be a JSON object; got {type(cfg).__name__}")

    def num(key: str, lo: float, hi: float, d: dict = cfg, where: str = "config") -> float:
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo < v <= hi:
            raise _bad(address, f"{where}.{key} must be a finite number in ({lo}, {hi}]; got {v!r}")
        return float(v)

    def count(key: str, hi: int) -> int:
        v = cfg.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
            raise _bad(address, f"config.{key} must be an integer in 1..{hi}; got {v!r}")
        return v

    num("tick_s", 1e-6, 1.0)
    count("n_actuators", 64)
    count("n_sensors", 64)
    count("substeps", 10**6)
    mh = cfg.get("max_hold_ticks")
    if mh is not None and (isinstance(mh, bool) or not isinstance(mh, int) or not 1 <= mh <= P.MAX_HOLD):
        raise _bad(address, f"config.max_hold_ticks must be null or an integer in 1..{P.MAX_HOLD}; got {mh!r}")
    for key in ("actuator", "sensor"):
        if not isinstance(cfg.get(key), dict):
            raise _bad(address, f"config.{key} must be a JSON object; got {cfg.get(key)!r}")
    num("force_constant", 0.0, 1e6, cfg["actuator"], "config.actuator")
    num("current_limit", 0.0, 1e6, cfg["actuator"], "config.actuator")
    return cfg


class PlantClient:
    """A client of the served plant.

    Parameters
    ----------
    address : str
        ``"udp://HOST:PORT"`` of a ``hil serve`` process.
    timeout : float
        Seconds to wait for an answer before retrying (> 0).
    retries : int
        Retries after a timeout (lockstep exchange, reset, stats) before giving up.
    secret : bytes or str, optional
        The server's shared secret (>= 16 bytes): packets are then protocol version 2,
        and answers whose tag does not verify are ignored.

    Attributes
    ----------
    info : dict or None
        The server's statistics / configuration from :meth:`connect`.
    last : SensorPacket or None
        The last SENSOR packet received (the current tick).
    ignored : int
        Packets skipped: undecodable, of an old epoch or tick, or unexpected.
    """

    def __init__(self, address: str = "udp://127.0.0.1:5555", *, timeout: float = 1.0, retries: int = 3,
                 secret: bytes | str | None = None) -> None:
        ip, port, family = P.parse_address(address, "address")
        self.address = address
        self.timeout = check_positive("timeout", timeout)
        self.retries = check_int("retries", retries, minimum=0)
        self.secret = P.check_secret("secret", secret)
        self.ch: S.Channel | None = None  # the authenticated session (version 2)
        self._i_max = math.inf  # the amplifier's current limit once known (connect)
        self._loopback = P.is_loopback(ip)
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.connect((ip, port))
        self.info: dict | None = None
        self.mode: str | None = None
        self.last: P.SensorPacket | None = None
        self.epoch: int | None = None
        self.ignored = 0
        self._nonce = int.from_bytes(os.urandom(4), "little") or 1
        self._closed = False

    # ------------------------------------------------------------------ plumbing
    def _next_nonce(self) -> int:
        self._nonce = (self._nonce + 1) & 0xFFFFFFFF or 1
        return self._nonce

    def _send(self, data: bytes) -> None:
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            raise ConnectionError(f"no plant server at {self.address}: connection refused "
                                  "(is `hil serve` running there?)") from None

    def _recv(self, deadline: float) -> Any:
        """The next decodable packet before ``deadline`` (perf_counter), or None."""
        sock = self.sock
        while True:
            rem = deadline - time.perf_counter()
            if rem <= 0:
                return None
            t = sock.gettimeout()
            if t is None or abs(t - rem) > 2e-3:  # settimeout costs system calls: only when it matters
                sock.settimeout(rem)
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue  # the loop checks the deadline
            except ConnectionRefusedError:
                raise ConnectionError(f"no plant server at {self.address}: connection refused "
                                      "(is `hil serve` running there?)") from None
            try:
                pkt = P.decode(data, self.ch)
            except P.ProtocolError:
                self.ignored += 1
                continue
            if pkt.__class__ is P.SensorPacket and not _sane_packet(pkt, self._i_max):
                raise _bad(self.address, f"SENSOR of tick {pkt.tick} must hold finite readings within range "
                                         f"(|sensor| <= {MAX_READING} m, |current| <= {self._i_max} A); got "
                                         f"time={pkt.time!r}, sensors={pkt.sensors}, currents={pkt.currents}")
            return pkt

    def _flush(self) -> None:
        """Drop whatever is queued (e.g. realtime SENSOR packets of a finished trial)."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
                self.ignored += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass
        finally:
            self.sock.setblocking(True)

    def _retry(self, data: Any, accept: Any, nonce: int | None = None) -> Any:
        """Send ``data`` (bytes, or a callable building them: sealed anew, with a fresh
        counter, for every try) and return the first packet ``accept`` takes, sending
        again after each ``timeout`` up to ``retries`` times; None if none came. A BUSY
        answer to ``nonce`` raises :class:`PlantBusy`."""
        for _ in range(self.retries + 1):
            self._send(data() if callable(data) else data)
            deadline = time.perf_counter() + self.timeout
            while True:
                pkt = self._recv(deadline)
                if pkt is None:
                    break
                if accept(pkt):
                    return pkt
                if pkt.__class__ is P.BusyPacket and nonce is not None and pkt.nonce == nonce:
                    if not (math.isfinite(pkt.owner_for_s) and math.isfinite(pkt.lease_left_s)):
                        raise _bad(self.address, "BUSY must hold finite times")
                    raise PlantBusy(f"the plant server at {self.address} is {pkt.message()}")
                self.ignored += 1
        return None

    def handshake(self) -> None:
        """Version 2: open an authenticated session (HELLO, a CHALLENGE that answers our
        fresh nonce under the handshake key: the server holds the secret, now)."""
        if self.secret is None or self.ch is not None:
            return
        k_hs = S.handshake_key(self.secret)
        cn = S.fresh_nonce()
        deadline_tries = self.retries + 1
        for _ in range(deadline_tries):
            self._send(P.pack_hello(cn))
            deadline = time.perf_counter() + self.timeout
            while (rem := deadline - time.perf_counter()) > 0:
                self.sock.settimeout(rem)
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    break
                except ConnectionRefusedError:
                    raise ConnectionError(f"no plant server at {self.address}: connection refused "
                                          "(is `hil serve` running there?)") from None
                try:
                    ch = P.decode_challenge(data, k_hs)
                except P.ProtocolError:
                    self.ignored += 1  # not the server we expect (or not a CHALLENGE)
                    continue
                if ch.cn != cn:
                    self.ignored += 1  # an old CHALLENGE (replayed): not an answer to this HELLO
                    continue
                k_c2s, k_s2c = S.session_keys(self.secret, cn, ch.sn, ch.sid, ch.peer)
                self.ch = S.Channel(ch.sid, k_c2s, k_s2c)
                return
        raise TimeoutError(f"no valid CHALLENGE from the plant server at {self.address} within "
                           f"timeout={self.timeout} s ({deadline_tries} tries): it is not running, or does not "
                           "hold this secret (or runs without one)")

    def _request(self, data: Any, accept: Any, what: str, nonce: int | None = None) -> Any:
        pkt = self._retry(data, accept, nonce)
        if pkt is not None:
            return pkt
        hint = ""
        if not self._loopback and self.secret is None:
            hint = ("; a server beyond loopback needs the shared secret (secret=...), and answers "
                    "STATS_REQUESTs without it only to its session's owner")
        raise TimeoutError(f"no answer to {what} from the plant server at {self.address} within "
                           f"timeout={self.timeout} s ({self.retries + 1} tries){hint}")

    # ------------------------------------------------------------------ API
    def connect(self) -> dict:
        """Fetch the server's statistics and configuration (``self.info``, ``self.mode``).

        The request is padded (:data:`hil.net.protocol.STATS_PADDED`): a server answers
        strangers with at most 3x what it received. :class:`PlantBusy` if another session
        holds the plant; the configuration is validated (:func:`check_config`).
        """
        self.handshake()
        info = self.stats()
        mode = info.get("mode")
        if mode not in ("realtime", "lockstep"):
            raise _bad(self.address, f"STATS mode must be 'realtime' or 'lockstep'; got {mode!r}")
        check_config(info.get("config"), self.address)
        self._i_max = float(info["config"]["actuator"]["current_limit"])
        self.info, self.mode = info, mode
        return info

    def stats(self) -> dict:
        """Request the server's statistics (a STATS_REQUEST, answered with JSON).

        SENSOR packets that arrive meanwhile are skipped.
        """
        self.handshake()
        nonce = self._next_nonce()
        rep = self._request(lambda: P.pack_stats_request(nonce, self.ch, padded=True),
                            lambda p: isinstance(p, P.StatsReply) and p.nonce == nonce, "STATS_REQUEST", nonce)
        return rep.stats

    def reset(self, trial_index: int = 0) -> P.SensorPacket:
        """Start a new trial from rest; returns the SENSOR packet of tick 0.

        Parameters
        ----------
        trial_index : int
            Seeds the server's sensor noise like ``BeamEmulator.run(trial_index=...)``.
        """
        ti = check_int("trial_index", trial_index, minimum=0)
        if ti > 0xFFFFFFFF:
            raise ValueError(f"trial_index must fit in 32 bits (<= {0xFFFFFFFF}); got trial_index={trial_index!r}")
        self.handshake()
        self._flush()
        nonce = self._next_nonce()
        pkt = self._request(lambda: P.pack_reset(ti, nonce, ch=self.ch),
                            lambda p: isinstance(p, P.SensorPacket) and p.nonce == nonce and p.tick == 0,
                            "RESET", nonce)
        self.epoch, self.last = pkt.epoch, pkt
        self.mode = "lockstep" if pkt.status & P.Status.LOCKSTEP else "realtime"
        return pkt

    def clear_faults(self) -> P.SensorPacket:
        """Ask to clear latched trips without restarting; returns the current SENSOR packet.

        Only the session's owner may clear. The server refuses a CLEAR within
        ``clear_interval`` of the last one and any CLEAR once repeated trips locked the
        machine out (``Status.LOCKED_OUT``); the answer then still shows the trip bits.
        After a CLEAR the amplifier drives zero until the next command.
        """
        nonce = self._next_nonce()
        pkt = self._request(lambda: P.pack_reset(0, nonce, options=P.RESET_CLEAR_FAULTS_ONLY, ch=self.ch),
                            lambda p: isinstance(p, P.SensorPacket) and p.nonce == nonce, "RESET (clear faults)",
                            nonce)
        self.epoch, self.last = pkt.epoch, pkt
        return pkt

    def send_command(self, currents: Any, tick: int | None = None) -> None:
        """Send the COMMAND for ``tick`` (default: the current tick, ``self.last.tick``)."""
        if self.last is None:
            raise RuntimeError("send_command needs a trial; call reset() first")
        c = [float(x) for x in currents]
        if len(c) != P.WIRE_CURRENTS:
            raise ValueError(f"currents must hold {P.WIRE_CURRENTS} values (A, one per actuator); got {len(c)}")
        self._send(P.pack_command(self.epoch, self.last.tick if tick is None else tick, c, self.ch))

    def receive(self, timeout: float | None = None) -> P.SensorPacket | None:
        """The next SENSOR packet of this epoch after the current tick, or None on timeout."""
        if self.last is None:
            raise RuntimeError("receive needs a trial; call reset() first")
        deadline = time.perf_counter() + (self.timeout if timeout is None else timeout)
        while True:
            pkt = self._recv(deadline)
            if pkt is None:
                return None
            if isinstance(pkt, P.SensorPacket) and pkt.epoch == self.epoch and pkt.tick > self.last.tick:
                self.last = pkt
                return pkt
            self.ignored += 1

    def hold(self, currents: Any, n: int) -> tuple:
        """Lockstep: hold ``currents`` for ``n`` ticks from the current tick i (one HOLD packet).

        Returns the ``n`` SENSOR packets of ticks i + 1 .. i + n (from one SENSOR_BLOCK),
        each equal to the one a COMMAND per tick would have brought. On a timeout the HOLD
        is sent again (the server answers a duplicate with the block again), up to
        ``retries`` times.
        """
        return self.hold_block(currents, n).packets

    def hold_block(self, currents: Any, n: int) -> P.SensorBlock:
        """As :meth:`hold`, returning the :class:`~hil.net.protocol.SensorBlock` itself
        (``.arrays()`` reads its rows without building one packet per tick).

        Raises
        ------
        ValueError
            ``n`` outside 1..:data:`hil.net.protocol.MAX_HOLD`.
        TimeoutError
            If no SENSOR_BLOCK came.
        """
        if self.last is None:
            raise RuntimeError("hold needs a trial; call reset() first")
        n = check_int("n", n, minimum=1)
        if n > P.MAX_HOLD:
            raise ValueError(f"n must be at most {P.MAX_HOLD} ticks per HOLD; got n={n}")
        c = [float(x) for x in currents]
        if len(c) != P.WIRE_CURRENTS:
            raise ValueError(f"currents must hold {P.WIRE_CURRENTS} values (A, one per actuator); got {len(c)}")
        return self._hold_period(c, n)

    def _hold_period(self, c: list, n: int) -> P.SensorBlock:
        """:meth:`hold_block` for checked arguments (``c`` three floats, ``1 <= n <= MAX_HOLD``):
        the runner's once-per-period call."""
        i = self.last.tick
        epoch = self.epoch
        first = i + 1
        ch = self.ch
        pkt = self._retry(lambda: P.pack_hold(epoch, i, n, c, ch),
                          lambda p: p.__class__ is P.SensorBlock and p.epoch == epoch and p.first == first
                          and p.n == n)
        if pkt is not None:
            rows = pkt.arrays()
            if not (np.isfinite(rows["time"]).all() and (np.abs(rows["sensors"]) <= MAX_READING).all()
                    and (np.abs(rows["currents"]) <= self._i_max).all()):
                raise _bad(self.address, f"SENSOR_BLOCK after tick {i} must hold finite readings within range "
                                         f"(|sensor| <= {MAX_READING} m, |current| <= {self._i_max} A)")
            f = P.BLOCK_ROW_UNPACK(pkt.rows, (pkt.n - 1) * P.BLOCK_ROW_DTYPE.itemsize)
            self.last = P.SensorPacket(f[0], epoch, pkt.nonce, i + pkt.n, f[1], f[2:7], f[7:10])
            return pkt
        raise TimeoutError(f"no SENSOR_BLOCK after tick {i} from the plant server at {self.address} within "
                           f"timeout={self.timeout} s ({self.retries + 1} tries)")

    def exchange(self, currents: Any) -> P.SensorPacket:
        """Send the COMMAND of the current tick i and return the SENSOR packet of tick i + 1.

        Lockstep: on a timeout the command is sent again (the server answers a duplicate
        with the packet again), up to ``retries`` times. Realtime: the next packet in
        order (tick > i), whatever its tick.

        Raises
        ------
        TimeoutError
            If no SENSOR packet came.
        """
        if self.last is None:
            raise RuntimeError("exchange needs a trial; call reset() first")
        epoch, tick = self.epoch, self.last.tick
        tries = self.retries + 1 if self.mode == "lockstep" else 1
        for _ in range(tries):
            self._send(P.pack_command(epoch, tick, currents, self.ch))
            pkt = self.receive()
            if pkt is not None:
                return pkt
        raise TimeoutError(f"no SENSOR packet after tick {self.last.tick} from the plant server at "
                           f"{self.address} within timeout={self.timeout} s ({tries} tries)")

    def release(self) -> None:
        """End the session (a RELEASE packet, not answered): the server's amplifier drives
        zero and another client may start a session at once, without waiting for the lease."""
        if self.epoch is not None and not self._closed:
            try:
                self._send(P.pack_release(self.epoch, self._next_nonce(), self.ch))
            except ConnectionError:
                pass
            self.epoch = None
            self.last = None

    def close(self) -> None:
        """Release the session (if one was started) and close the socket."""
        if not self._closed:
            self.release()
            self.sock.close()
            self._closed = True

    def __enter__(self) -> "PlantClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _sane_packet(p: P.SensorPacket, i_max: float) -> bool:
    """Finite time; every sensor within +-MAX_READING and every current within +-i_max (NaN fails both)."""
    return (math.isfinite(p.time) and all(abs(x) <= MAX_READING for x in p.sensors)
            and all(abs(x) <= i_max for x in p.currents))


def _server_fault(client: PlantClient, epoch: int, status: int, tick: int) -> Fault:
    """The fault behind trip bits seen at ``tick``: the server's own trip record (validated)."""
    trip = client.stats().get("trip")
    if isinstance(trip, dict) and trip.get("epoch") == epoch:
        cause, t, reason = trip.get("cause"), trip.get("tick"), trip.get("reason")
        if (cause not in FAULT_KINDS or isinstance(t, bool) or not isinstance(t, int) or not 0 <= t <= tick
                or not isinstance(reason, str)):
            raise _bad(client.address, f"STATS trip must name a fault kind of {FAULT_KINDS}, a tick in 0..{tick} "
                                       f"and a reason; got {trip!r}")
        return Fault(cause, t, reason)
    return Fault("unknown", tick, f"plant tripped: {P.status_names(status & P.TRIP_MASK)} at tick {tick}")


@register_transport("udp")
class UdpPort:
    """A served plant (``hil serve``) as a plant port (:class:`hil.loop.ports.PlantPort`).

    An adapter, not a loop: :func:`hil.loop.trial.run_trial` drives it like the in-process
    core. :meth:`start` sends a RESET, :meth:`hold` one HOLD of ``n`` ticks (lockstep, one
    SENSOR_BLOCK back) or ``n`` COMMANDs (per tick; always in real time); the readings are
    kept for :meth:`record`. A reading with trip bits ends the hold with the server's fault
    (its tick and reason, as in process); in real time a lost tick ends it with a
    ``lost_packets`` fault. The true positions are not observable over the wire
    (:attr:`PortRecord.raw` is None).

    Parameters
    ----------
    address : str
        ``"udp://HOST:PORT"``.
    machine : Machine, optional
        What the caller expects the server to serve (default the beam): channel counts,
        tick and force constants are checked against the server's configuration.
    timeout : float
        Seconds to wait for each answer.
    secret : bytes or str, optional
        The server's shared secret (protocol version 2), see :class:`PlantClient`.
    sensor : SensorModel, optional
        The sensor model the caller expects; checked against the server's.
    period_lockstep : bool or None
        Lockstep: one HOLD per :meth:`hold` (``None``: whenever the server offers it;
        ``True``: require it; ``False``: one COMMAND per tick).
    realtime : hil.net.realtime.RealtimeOptions, optional
        What the client's loop asks of the kernel (real-time class, locked memory, CPUs:
        :func:`hil.net.realtime.apply_realtime`, undone by :meth:`close`) and whether each
        trial runs with the garbage collector quiet (``gc_freeze``); a refusal is a
        :class:`hil.net.realtime.RealtimeRefused` naming the missing permission. What it got:
        :attr:`realtime_report`.
    """

    def __init__(self, address: str, *, machine: Machine | None = None, timeout: float = 1.0,
                 secret: bytes | str | None = None, sensor: SensorModel | None = None,
                 period_lockstep: bool | None = None, realtime: RealtimeOptions | None = None) -> None:
        if period_lockstep not in (None, True, False):
            raise TypeError(f"period_lockstep must be None, True or False; got period_lockstep={period_lockstep!r}")
        if sensor is not None and not isinstance(sensor, SensorModel):
            raise TypeError(f"sensor must be a SensorModel or None; got sensor={sensor!r}")
        self.machine = load_machine(machine)
        self.address = address
        self.client = PlantClient(address, timeout=timeout, secret=secret)
        try:
            self.info = self.client.connect()
            self._check_server(self.info["config"], sensor)
            cfg = self.info["config"]
            self.mode = self.info["mode"]
            offered = self.mode == "lockstep" and cfg.get("max_hold_ticks") is not None
            if period_lockstep and not offered:
                raise ValueError(f"period_lockstep=True needs a lockstep server that holds several ticks per HOLD; "
                                 f"the server at {address} runs mode={self.mode!r} with "
                                 f"max_hold_ticks={cfg.get('max_hold_ticks')!r}")
            self.period_lockstep = offered if period_lockstep is None else bool(period_lockstep)
            self._max_hold = int(cfg.get("max_hold_ticks") or 1)
        except BaseException:
            self.client.close()
            raise
        self.tick = float(cfg["tick_s"])
        self.epoch: int | None = None
        self._meas = self._applied = np.zeros((0, 0))
        self._i = 0
        self._rt = self.realtime_report = None
        if realtime is not None:  # the client's own real-time requests (hil.net.realtime)
            from hil.net.realtime import apply_realtime

            try:
                self._rt = apply_realtime(realtime)
            except BaseException:
                self.client.close()
                raise
            self.realtime_report = self._rt.report
        self.quiet_gc = bool(realtime is not None and realtime.gc_freeze)

    def _check_server(self, cfg: dict, sensor: SensorModel | None) -> None:
        m = self.machine
        for name, got, want in (("n_actuators", cfg["n_actuators"], m.n_actuators),
                                ("n_sensors", cfg["n_sensors"], m.n_sensors)):
            if got != want:
                raise ValueError(f"the server at {self.address} must serve the machine {m.name!r} with {want} "
                                 f"{name[2:]}; it reports {name}={got}")
        if (m.n_actuators, m.n_sensors) != (P.WIRE_CURRENTS, P.WIRE_SENSORS):
            raise ValueError(f"the UDP protocol carries {P.WIRE_SENSORS} sensors and {P.WIRE_CURRENTS} currents "
                             f"per reading; machine {m.name!r} has {m.n_sensors} and {m.n_actuators}")
        if not math.isclose(float(cfg["tick_s"]), m.tick, rel_tol=1e-12):
            raise ValueError(f"the server's tick {cfg['tick_s']!r} s must be the machine's {m.tick!r} s")
        kf = float(cfg["actuator"]["force_constant"])
        if not np.allclose(m.force_constants, kf, rtol=1e-12, atol=0):
            raise ValueError(f"the machine's force constants {m.force_constants} must equal the server's force "
                             f"constant {kf!r} N/A")
        if sensor is not None:
            want, got = dataclasses.asdict(sensor), dict(cfg["sensor"])
            if want != got:
                raise ValueError(f"sensor must match the server's sensor model {got} (start hil serve with "
                                 f"matching --quantization/--noise/--delay/--seed); got sensor={want}")

    def start(self, trial_index: int, *, capacity: int) -> tuple[list[float], Fault | None]:
        """RESET: trial ``trial_index`` from rest; the reading of tick 0 (and a fault, if any)."""
        pkt = self.client.reset(trial_index)
        self.epoch = pkt.epoch
        m = self.machine
        self._meas = np.full((capacity + 1, m.n_sensors), np.nan)
        self._applied = np.full((capacity + 1, m.n_actuators), np.nan)
        self._meas[0] = pkt.sensors
        self._i = 0
        fault = _server_fault(self.client, pkt.epoch, pkt.status, 0) if pkt.status & P.TRIP_MASK else None
        return list(pkt.sensors), fault

    def hold(self, currents: Any, n: int) -> tuple[list[float], Fault | None]:
        """Hold ``currents`` for ``n`` ticks (HOLD blocks of at most the server's maximum, or COMMANDs)."""
        c = currents.tolist() if isinstance(currents, np.ndarray) else [float(x) for x in currents]
        fault = None
        done = 0
        while done < n and fault is None:
            if self.period_lockstep:
                m = min(self._max_hold, n - done)
                fault = self._hold_block(c, m)
            else:
                m = 1
                fault = self._exchange(c)
            done += m
        return self._meas[self._i].tolist(), fault

    def _hold_block(self, c: list[float], m: int) -> Fault | None:
        blk = self.client._hold_period(c, m)
        rows, i = blk.arrays(), self._i
        self._meas[i + 1:i + m + 1] = rows["sensors"]
        self._applied[i:i + m] = rows["currents"]
        self._i = i + m
        if blk.status & P.TRIP_MASK:  # trip bits are latched: the last row has them if any row has
            k = int(np.flatnonzero(rows["status"] & P.TRIP_MASK)[0])
            return _server_fault(self.client, blk.epoch, int(rows["status"][k]), i + k + 1)
        return None

    def _exchange(self, c: list[float]) -> Fault | None:
        i = self._i
        pkt = self.client.exchange(c)
        if pkt.tick != i + 1:  # realtime only: the client fell behind
            return Fault("lost_packets", i + 1, f"lost SENSOR packets: expected tick {i + 1}, got tick {pkt.tick} "
                         f"(realtime server at {self.address}; the client did not keep up)")
        self._meas[i + 1] = pkt.sensors
        self._applied[i] = pkt.currents
        self._i = i + 1
        if pkt.status & P.TRIP_MASK:
            return _server_fault(self.client, pkt.epoch, pkt.status, i + 1)
        return None

    def record(self) -> PortRecord:
        """The current trial's rows, ticks 0 .. capacity (NaN where not reached; ``raw`` None:
        the true positions are not on the wire)."""
        return PortRecord(self._meas, None, self._applied)

    def describe(self) -> dict[str, Any]:
        """The server's configuration (``substeps``, ``sensor``, ``actuator``)."""
        cfg = self.info["config"]
        return {"substeps": cfg["substeps"], "sensor": cfg["sensor"], "actuator": cfg["actuator"]}

    def close(self) -> None:
        """Release the session and close the socket (and give back the real-time requests)."""
        if self._rt is not None:
            self._rt.restore()
            self._rt = None
        self.client.close()


class UdpPlantRunner:
    """sdff :class:`~sdff.runner.PlantRunner` for a served plant (``hil serve``).

    The one trial loop (:func:`hil.loop.trial.run_trial`) drives a :class:`UdpPort`: the
    controller block runs on the client side, the server's amplifier clips the currents.
    Use a lockstep server for deterministic trials (equal to the in-process emulator bit
    for bit; the true positions are not observable over the wire: ``e_fine_true`` is NaN);
    a realtime server works too, as long as the client keeps up (a lost tick aborts).

    Parameters
    ----------
    address : str
        ``"udp://HOST:PORT"`` of the server.
    reference : Reference
        The reference of the machine's axes.
    n_samples : int
        Controller samples per trial N.
    controller : control.StateSpace, optional
        Discrete feedback, dt = Ts, from the axes' errors to the decoupled inputs.
    params : Machine or BeamParameters, optional
        The machine (default the beam); its channel counts, tick and force constants must
        be the server's.
    timeout : float
        Seconds to wait for each answer of the server.
    Ts : float
        Controller sampling time; an integer multiple of the server's tick.
    first_trial_index : int
        Index of the next trial (seeds the server's sensor noise).
    sensor : SensorModel, optional
        The sensor model the caller expects; checked against the server's.
    secret : bytes or str, optional
        The server's shared secret (protocol version 2), see :class:`PlantClient`.
    period_lockstep : bool or None
        See :class:`UdpPort`.
    realtime : hil.net.realtime.RealtimeOptions, optional
        See :class:`UdpPort`; with ``gc_freeze`` each trial runs under
        :func:`hil.net.realtime.quiet_gc`.

    Raises
    ------
    ValueError, TypeError
        Bad arguments (named, with the expectation and the value received).
    TimeoutError, ConnectionError
        No server answering at ``address``, a busy plant or invalid answers.
    """

    def __init__(self, address: str, reference: Any, n_samples: int, *, controller: Any = None,
                 params: Machine | BeamParameters | None = None, timeout: float = 1.0, Ts: float = CONTROL_TS,
                 first_trial_index: int = 0, sensor: SensorModel | None = None,
                 secret: bytes | str | None = None, period_lockstep: bool | None = None,
                 realtime: RealtimeOptions | None = None) -> None:
        if params is not None and not isinstance(params, (Machine, BeamParameters)):
            raise TypeError(f"params must be a Machine, a BeamParameters or None; got params={params!r}")
        machine = params if isinstance(params, Machine) else load_machine(None, params)
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        self.Ts = check_positive("Ts", Ts)
        self.trial_index = check_int("first_trial_index", first_trial_index, minimum=0)
        self.reference = reference
        self.controller = controller
        self.port = UdpPort(address, machine=machine, timeout=timeout, secret=secret, sensor=sensor,
                            period_lockstep=period_lockstep, realtime=realtime)
        try:
            self.tick = self.port.tick
            self.fine = check_integer_ratio("Ts", self.Ts, "tick", self.tick)
            self.controller_block = ControllerBlock(controller, machine, Ts=self.Ts, tick=self.tick)
            self._r, self._r_fine = self.controller_block.reference_samples(reference, self.n_samples)
        except BaseException:
            self.port.close()
            raise
        self.params = machine.params
        self.address = address
        self.client = self.port.client
        self.server_info = self.port.info
        self.period_lockstep = self.port.period_lockstep
        self.last_trial: EmulatorTrial | None = None

    def close(self) -> None:
        """Close the connection to the server."""
        self.port.close()

    def __enter__(self) -> "UdpPlantRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Run one trial from rest on the served plant with ``u_ff`` (n_samples, n_axes).

        Returns
        -------
        TrialResult
            As :func:`hil.loop.trial.to_trial_result`; ``aborted`` / ``abort_reason`` (the
            server's trip reason) when the plant tripped or a realtime tick was lost.
            ``info`` adds ``plant`` (the address), ``epoch``, ``trial_index``,
            ``server_mode`` and ``period_lockstep``.
        """
        uff = check_u_ff(u_ff, self.n_samples, self.port.machine.n_axes)
        ti = self.trial_index
        from hil.net.realtime import quiet_gc

        with quiet_gc(self.port.quiet_gc):
            tr = run_trial(self.port, self.controller_block, self._r, self._r_fine, uff, trial_index=ti)
        tr.info.update(plant=self.address, epoch=self.port.epoch, server_mode=self.port.mode,
                       period_lockstep=self.period_lockstep)
        self.trial_index += 1
        self.last_trial = tr
        return to_trial_result(tr)
