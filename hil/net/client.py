"""Controllers for the served plant (``hil serve``): a protocol client and a PlantRunner.

* :class:`PlantClient` speaks the UDP protocol of :mod:`hil.net.protocol` (version 3):
  connect (fetch the server's statistics and configuration, whose channel counts give the
  session's row layout, :class:`hil.net.protocol.Layout`), reset (a new trial from rest),
  exchange one tick (send the COMMAND of tick i, receive the SENSOR packet of tick i + 1),
  hold a command for a controller period (lockstep: one HOLD, a SENSOR_BLOCK of its
  readings), clear faults, request statistics, release the session, close. With a
  ``secret`` it opens an authenticated session (:mod:`hil.net.session`): it checks that the
  server holds the secret (the CHALLENGE answers its fresh nonce), seals every packet and
  accepts only answers sealed for its session, once each (anti-replay). Everything
  received is validated (types, ranges, finiteness, lengths): a server that sends nonsense
  ends the run with :class:`PlantProtocolError`, a plant owned by somebody else with
  :class:`PlantBusy`, a server of another protocol version with :class:`PlantVersionError`
  (all :class:`ConnectionError`: exit 5 on the CLI).
* :class:`UdpPort` is the served plant as a plant port (:class:`hil.loop.ports.PlantPort`),
  registered as the transport ``udp`` (:data:`hil.loop.transports.TRANSPORTS`); it checks that
  the server serves the caller's machine (name, channels, tick, control rate, force
  constants) and sensor model.
* :class:`UdpPlantRunner` is :class:`hil.loop.batch.EmulatorRunner` on a :class:`UdpPort`:
  the one trial loop, the controller block on the client side. With a lockstep server the
  trial equals the in-process one bit for bit (the true, noise-free positions are not
  observable over the wire: ``e_fine_true`` is NaN); it sends one HOLD per controller period
  when the server offers it (``period_lockstep``), else one COMMAND per tick (always in
  real time).

Example
-------
>>> from hil.net.client import UdpPlantRunner                      # doctest: +SKIP
>>> runner = UdpPlantRunner("udp://127.0.0.1:5555", setup.reference, setup.n_samples,
...                         controller=setup.feedback.K)
>>> res = runner.run_trial(u_ff)                               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from sdff._validation import check_int, check_positive

from hil.net import protocol as P
from hil.net import session as S
from hil.model.beam import BeamParameters
from hil.loop.batch import EmulatorRunner
from hil.loop.ports import PortRecord
from hil.loop.transports import Transport, register_transport
from hil.loop.trial import EmulatorTrial
from hil.model.machine import Machine, load_machine
from hil.plant.io import SensorModel
from hil.plant.safety import FAULT_KINDS, Fault

if TYPE_CHECKING:  # annotations only (hil.net.realtime is imported where it is used)
    from hil.net.realtime import RealtimeOptions

__all__ = ["PlantClient", "UdpPort", "UdpPlantRunner", "UdpTransport", "PlantBusy", "PlantProtocolError",
           "PlantVersionError", "check_config", "scenario_plant", "MAX_READING"]


class PlantBusy(ConnectionError):
    """The served plant is owned by another session (its BUSY answer, one line)."""


class PlantProtocolError(ConnectionError):
    """The server sent something a plant server must not (a bad type, range, length, non-finite value)."""


class PlantVersionError(ConnectionError):
    """The server speaks another protocol version (its REFUSED answer, one line)."""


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

    tick = num("tick_s", 1e-6, 1.0)
    num("control_ts", 1e-6, 10.0)
    na = count("n_actuators", P.MAX_CHANNELS)
    ns = count("n_sensors", P.MAX_CHANNELS)
    count("substeps", 10**6)
    count("ticks_per_sample", 10**6)
    if not math.isclose(cfg["ticks_per_sample"] * tick, cfg["control_ts"], rel_tol=1e-9):
        raise _bad(address, f"config.control_ts must be ticks_per_sample x tick_s; got {cfg['control_ts']!r} vs "
                            f"{cfg['ticks_per_sample']} x {tick!r}")
    layout = P.Layout(ns, na)
    mh = cfg.get("max_hold_ticks")
    if mh is not None and (isinstance(mh, bool) or not isinstance(mh, int) or not 1 <= mh <= layout.max_hold):
        raise _bad(address, f"config.max_hold_ticks must be null or an integer in 1..{layout.max_hold}; got {mh!r}")
    for key, n in (("sensor_names", ns), ("actuator_names", na)):
        names = cfg.get(key)
        if (not isinstance(names, list) or len(names) != n
                or not all(isinstance(x, str) and 0 < len(x) <= 64 for x in names)):
            raise _bad(address, f"config.{key} must be a list of {n} names; got {names!r}")
    kf = cfg.get("force_constants")
    if (not isinstance(kf, list) or len(kf) != na or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                                          or not math.isfinite(x) for x in kf)):
        raise _bad(address, f"config.force_constants must be a list of {na} finite numbers; got {kf!r}")
    if not isinstance(cfg.get("machine"), str):
        raise _bad(address, f"config.machine must be a name; got {cfg.get('machine')!r}")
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
        The server's shared secret (>= 16 bytes): the client then opens an authenticated
        session and seals every packet; answers whose tag does not verify are ignored.

    Attributes
    ----------
    info : dict or None
        The server's statistics / configuration from :meth:`connect`.
    layout : Layout or None
        The session's row layout (from :meth:`connect`).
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
        self.ch: S.Channel | None = None  # the authenticated session
        self.layout: P.Layout | None = None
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
                pkt = P.decode(data, self.ch, self.layout)
            except P.ProtocolError:
                self._check_refused(data)
                self.ignored += 1
                continue
            if pkt.__class__ is P.SensorPacket and not _sane_packet(pkt, self._i_max):
                raise _bad(self.address, f"SENSOR of tick {pkt.tick} must hold finite readings within range "
                                         f"(|sensor| <= {MAX_READING} m, |current| <= {self._i_max} A); got "
                                         f"time={pkt.time!r}, sensors={pkt.sensors}, currents={pkt.currents}")
            return pkt

    def _check_refused(self, data: bytes) -> None:
        """A REFUSED answer (the server speaks another protocol version) ends the session."""
        if len(data) > 5 and data[5] == P.REFUSED:
            try:
                ref = P.decode_refused(data)
            except P.ProtocolError:
                return
            raise PlantVersionError(f"the plant server at {self.address} {ref.message()} (this client speaks "
                                    f"protocol {P.VERSION}: use the same hil release on both sides)")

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
                    self._check_refused(data)
                    self.ignored += 1  # not the server we expect (or not a CHALLENGE)
                    continue
                if ch.cn != cn:
                    self.ignored += 1  # an old CHALLENGE (replayed): not an answer to this HELLO
                    continue
                k_c2s, k_s2c = S.session_keys(self.secret, cn, ch.sn, ch.sid, ch.peer)
                self.ch = S.Channel(ch.sid, k_c2s, k_s2c)
                return
        raise TimeoutError(f"no valid CHALLENGE from the plant server at {self.address} within "
                           f"timeout={self.timeout} s ({deadline_tries} tries): it is not running, does not "
                           f"hold this secret (or runs without one), or speaks another protocol than version "
                           f"{P.VERSION}")

    def _request(self, data: Any, accept: Any, what: str, nonce: int | None = None) -> Any:
        pkt = self._retry(data, accept, nonce)
        if pkt is not None:
            return pkt
        hint = (f"; a server of an older hil release (protocol version < {P.VERSION}) does not answer this "
                "client" if what == "STATS_REQUEST" else "")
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
        if info.get("protocol_version") != P.VERSION:
            raise PlantVersionError(f"the plant server at {self.address} must speak protocol {P.VERSION}; it "
                                    f"reports protocol_version={info.get('protocol_version')!r}")
        mode = info.get("mode")
        if mode not in ("realtime", "lockstep"):
            raise _bad(self.address, f"STATS mode must be 'realtime' or 'lockstep'; got {mode!r}")
        cfg = check_config(info.get("config"), self.address)
        self._i_max = float(cfg["actuator"]["current_limit"])
        self.layout = P.Layout(cfg["n_sensors"], cfg["n_actuators"])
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
        """Start a new trial from rest; returns the SENSOR packet of tick 0 (connects first if
        :meth:`connect` was not called: the readings' layout is the server's).

        Parameters
        ----------
        trial_index : int
            Seeds the server's sensor noise like ``BeamEmulator.run(trial_index=...)``.
        """
        ti = check_int("trial_index", trial_index, minimum=0)
        if ti > 0xFFFFFFFF:
            raise ValueError(f"trial_index must fit in 32 bits (<= {0xFFFFFFFF}); got trial_index={trial_index!r}")
        if self.layout is None:  # the session's row layout comes with the server's configuration
            self.connect()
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
        c = self._currents(currents)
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
        c = self._currents(currents)
        if n > self.layout.max_hold:  # type: ignore[union-attr]
            raise ValueError(f"n must be at most {self.layout.max_hold} ticks per HOLD for this machine's "  # type: ignore[union-attr]
                             f"layout; got n={n}")
        return self._hold_period(c, n)

    def _currents(self, currents: Any) -> list[float]:
        """``currents`` as a list of one float per actuator of the session's layout."""
        c = [float(x) for x in currents]
        na = self.layout.n_currents if self.layout is not None else None
        if len(c) != na:
            raise ValueError(f"currents must hold {na} values (A, one per actuator of the served machine); "
                             f"got {len(c)}")
        return c

    def _hold_period(self, c: list, n: int) -> P.SensorBlock:
        """:meth:`hold_block` for checked arguments (``c`` one float per actuator, ``1 <= n <=
        layout.max_hold``): the runner's once-per-period call."""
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
            f = pkt.layout.unpack_row(pkt.rows, pkt.n - 1)
            ns = pkt.layout.n_sensors
            self.last = P.SensorPacket(f[0], epoch, pkt.nonce, i + pkt.n, f[1], f[2:2 + ns], f[2 + ns:])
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
        currents = self._currents(currents)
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


class UdpPort:
    """A served plant (``hil serve``) as a plant port (:class:`hil.loop.ports.PlantPort`).

    An adapter, not a loop: :func:`hil.loop.trial.run_trial` drives it like the in-process
    core. :meth:`start` sends a RESET, :meth:`hold` one HOLD of ``n`` ticks (lockstep, one
    SENSOR_BLOCK back, in blocks of the layout's ``max_hold_ticks``) or ``n`` COMMANDs (per
    tick; always in real time); the readings are kept for :meth:`record`. A reading with trip
    bits ends the hold with the server's fault (its tick and reason, as in process); in real
    time a lost tick ends it with a ``lost_packets`` fault. The true positions are not
    observable over the wire (:attr:`PortRecord.raw` is None, :meth:`points` raises).

    Parameters
    ----------
    address : str
        ``"udp://HOST:PORT"``.
    machine : Machine, optional
        What the caller expects the server to serve (default: the machine the server names,
        when it is one of the library's): its name, channel names, tick, control rate and
        force constants are checked against the server's configuration.
    timeout : float
        Seconds to wait for each answer.
    secret : bytes or str, optional
        The server's shared secret, see :class:`PlantClient`.
    sensor : SensorModel, optional
        The sensor model the caller expects; checked against the server's.
    effects : dict, optional
        The realism effects the caller expects (:meth:`hil.plant.effects.Effects.describe`);
        checked against the server's.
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
                 effects: dict | None = None, period_lockstep: bool | None = None,
                 realtime: RealtimeOptions | None = None) -> None:
        if period_lockstep not in (None, True, False):
            raise TypeError(f"period_lockstep must be None, True or False; got period_lockstep={period_lockstep!r}")
        if sensor is not None and not isinstance(sensor, SensorModel):
            raise TypeError(f"sensor must be a SensorModel or None; got sensor={sensor!r}")
        if machine is not None and not isinstance(machine, Machine):
            raise TypeError(f"machine must be a Machine or None; got machine={machine!r}")
        self.address = address
        self.client = PlantClient(address, timeout=timeout, secret=secret)
        try:
            self.info = self.client.connect()
            cfg = self.info["config"]
            self.machine = _served_machine(cfg["machine"], address) if machine is None else machine
            self._check_server(cfg, sensor, effects)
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

    def _check_server(self, cfg: dict, sensor: SensorModel | None, effects: dict | None) -> None:
        """The server must serve this machine (first: a machine mismatch is named as such), with
        the expected realism effects, then the expected sensor model."""
        m, a = self.machine, self.address
        served = (f"the server at {a} serves the machine {cfg['machine']!r} ({cfg['n_sensors']} sensors "
                  f"{cfg['sensor_names']}, {cfg['n_actuators']} actuators {cfg['actuator_names']})")
        fix = f"start hil serve --machine {m.folder if m.folder is not None else m.name}"
        if cfg["machine"] != m.name:
            raise ValueError(f"{served}; the machine here is {m.name!r}: {fix}")
        for key, got, want in (("sensor_names", cfg["sensor_names"], list(m.sensor_names)),
                               ("actuator_names", cfg["actuator_names"], list(m.actuator_names))):
            if got != want:
                raise ValueError(f"{served}; machine {m.name!r} here has {key} {want}: {fix} (the same folder)")
        for key, got, want in (("tick_s", cfg["tick_s"], m.tick), ("control_ts", cfg["control_ts"], m.control_ts)):
            if not math.isclose(float(got), want, rel_tol=1e-12):
                raise ValueError(f"{served} with {key}={got!r} s; machine {m.name!r} here has {want!r} s: {fix} "
                                 "(the same folder)")
        if not np.allclose(m.force_constants, cfg["force_constants"], rtol=1e-12, atol=0):
            raise ValueError(f"the machine's force constants {list(m.force_constants)} N/A must equal those of the "
                             f"server at {a} {cfg['force_constants']}")
        if effects is not None:
            want_fx, got_fx = _plain(effects), _plain(cfg.get("effects"))
            if want_fx != got_fx:
                diff = ", ".join(f"{k} {got_fx.get(k)!r} vs {want_fx.get(k)!r}" for k in sorted(set(want_fx) | set(got_fx))
                                 if got_fx.get(k) != want_fx.get(k))
                raise ValueError(f"the realism effects must match those of the server at {a} (start hil serve with "
                                 f"the same --profile); server vs here: {diff}")
        if sensor is not None:
            want, got = dataclasses.asdict(sensor), dict(cfg["sensor"])
            if want != got:
                diff = ", ".join(f"{k} {got.get(k)!r} vs {want.get(k)!r}" for k in sorted(set(want) | set(got))
                                 if got.get(k) != want.get(k))
                raise ValueError(f"the sensor model must match that of the server at {a} (start hil serve with "
                                 f"matching --quantization/--noise/--delay/--seed); server vs here: {diff}")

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
        if len(c) != self.machine.n_actuators:
            raise ValueError(f"currents must hold {self.machine.n_actuators} values (A, one per actuator); "
                             f"got {len(c)}")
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

    def points(self) -> np.ndarray:
        """Not observable over the wire (the port contract's answer)."""
        raise NotImplementedError("a served plant does not send the machine's points")

    def close(self) -> None:
        """Release the session and close the socket (and give back the real-time requests)."""
        if self._rt is not None:
            self._rt.restore()
            self._rt = None
        self.client.close()


def _served_machine(name: str, address: str) -> Machine:
    """The library's machine of the name a server reports (a caller without a machine of its own)."""
    from hil.model.machine import MachineError

    try:
        return load_machine(name)
    except MachineError:
        raise ValueError(f"the server at {address} serves the machine {name!r}, which is not one of the library's: "
                         f"give the machine it serves (machine=load_machine(FOLDER), or --machine FOLDER)") from None


def _plain(obj: Any) -> dict:
    """A JSON-like dict as it crosses the wire (tuples as lists, non-finite floats as None)."""
    return json.loads(json.dumps(P._json_safe(obj or {})))


def scenario_plant(scenario: Any) -> tuple[SensorModel, dict]:
    """The sensor model and the realism effects (described) a scenario asks of its plant: those a
    served plant must have (the sensor's resolution is the ADC's when the effects set one, as
    in :class:`hil.plant.core.PlantCore`)."""
    from hil.plant.effects import profile_effects

    sc = scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario or {})
    sen = sc.get("sensor") or {}
    sensor = SensorModel(resolution=sen.get("quantization", SensorModel.resolution),
                         noise_std=sen.get("noise", SensorModel.noise_std),
                         delay_ticks=sen.get("delay_ticks", SensorModel.delay_ticks), seed=sc.get("seed", 0))
    fx = profile_effects(sc.get("profile", "ideal"), sc.get("effects") or None)
    if fx.sensor_quantization is not None:
        sensor = dataclasses.replace(sensor, resolution=fx.sensor_quantization)
    return sensor, fx.describe()


@register_transport("udp", "A served plant (hil serve) over the UDP protocol, lockstep or real time.")
class UdpTransport(Transport):
    """The transport ``udp://HOST:PORT``: a served plant (``hil serve``), :class:`UdpPort`."""

    takes_secret = True

    def check_address(self, address: str) -> None:
        P.parse_address(address, "plant")

    def port(self, address: str, **options: Any) -> UdpPort:
        return UdpPort(address, **options)

    def open(self, address: str, *, machine: Machine, scenario: Any = None, secret: bytes | None = None) -> UdpPort:
        """The served plant, checked to be ``machine`` with the scenario's sensor model and effects."""
        sensor, effects = scenario_plant(scenario) if scenario is not None else (None, None)
        return UdpPort(address, machine=machine, secret=secret, sensor=sensor, effects=effects)

    def check(self, address: str, *, machine: Machine, scenario: Any = None, secret: bytes | None = None) -> None:
        """Connect (a few tries), check the machine, effects and sensor, release."""
        self.check_address(address)
        sensor, effects = scenario_plant(scenario) if scenario is not None else (None, None)
        port = UdpPort(address, machine=machine, secret=secret, sensor=sensor, effects=effects, timeout=1.0)
        port.close()


class UdpPlantRunner(EmulatorRunner):
    """sdff :class:`~sdff.runner.PlantRunner` for a served plant (``hil serve``): the
    in-process runner (:class:`hil.loop.batch.EmulatorRunner`) on a :class:`UdpPort`.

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
        The machine (default: the one the server serves); its name, channels, tick and
        force constants must be the server's.
    timeout : float
        Seconds to wait for each answer of the server.
    Ts : float, optional
        Controller sampling time (default the machine's); an integer multiple of the tick.
    first_trial_index : int
        Index of the next trial (seeds the server's sensor noise).
    sensor : SensorModel, optional
        The sensor model the caller expects; checked against the server's.
    secret : bytes or str, optional
        The server's shared secret, see :class:`PlantClient`.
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
                 params: Machine | BeamParameters | None = None, timeout: float = 1.0, Ts: float | None = None,
                 first_trial_index: int = 0, sensor: SensorModel | None = None,
                 secret: bytes | str | None = None, period_lockstep: bool | None = None,
                 realtime: RealtimeOptions | None = None) -> None:
        if params is not None and not isinstance(params, (Machine, BeamParameters)):
            raise TypeError(f"params must be a Machine, a BeamParameters or None; got params={params!r}")
        machine = params if isinstance(params, Machine) or params is None else load_machine(None, params)
        check_int("n_samples", n_samples, minimum=1)
        check_int("first_trial_index", first_trial_index, minimum=0)
        if Ts is not None:
            check_positive("Ts", Ts)
        port = UdpPort(address, machine=machine, timeout=timeout, secret=secret, sensor=sensor,
                       period_lockstep=period_lockstep, realtime=realtime)
        try:
            super().__init__(port, reference, n_samples, controller=controller, Ts=Ts,
                             first_trial_index=first_trial_index)
        except BaseException:
            port.close()
            raise
        self.params = port.machine.params
        self.address = address
        self.client = port.client
        self.tick = port.tick
        self.server_info = port.info
        self.period_lockstep = port.period_lockstep

    def __enter__(self) -> "UdpPlantRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def run_emulator_trial(self, u_ff: np.ndarray) -> EmulatorTrial:
        """Run one trial from rest on the served plant; ``info`` adds ``plant`` (the address),
        ``epoch``, ``server_mode`` and ``period_lockstep``."""
        from hil.net.realtime import quiet_gc

        with quiet_gc(self.port.quiet_gc):
            tr = super().run_emulator_trial(u_ff)
        tr.info.update(plant=self.address, epoch=self.port.epoch, server_mode=self.port.mode,
                       period_lockstep=self.period_lockstep)
        return tr
