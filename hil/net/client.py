"""Controllers for the served plant (``hil serve``): a protocol client and a PlantRunner.

* :class:`PlantClient` speaks the UDP protocol of :mod:`hil.net.protocol`: connect (fetch the
  server's statistics and configuration), reset (a new trial from rest), exchange one
  tick (send the COMMAND of tick i, receive the SENSOR packet of tick i + 1), hold a
  command for a controller period (lockstep: one HOLD, a SENSOR_BLOCK of its readings),
  clear faults, request statistics, release the session, close. With a ``secret`` it
  speaks protocol version 2 (HMAC-SHA256 tags, needed for a server bound beyond loopback).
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
import os
import socket
import time
from typing import Any

import numpy as np

from sdff._validation import check_int, check_integer_ratio, check_positive
from sdff.runner import TrialResult, check_u_ff

from hil.net import protocol as P
from hil.model.beam import BeamParameters
from hil.model.conditions import CONTROL_TS
from hil.loop.controller import ControllerBlock
from hil.loop.trial import EmulatorTrial, assemble_trial, to_trial_result
from hil.plant.io import SensorModel
from hil.plant.safety import Fault

__all__ = ["PlantClient", "UdpPlantRunner", "PlantTripped"]


class PlantTripped(RuntimeError):
    """Raised by :meth:`PlantClient.require_ok` when the plant shows a latched trip."""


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
        self.key = P.check_secret("secret", secret)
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
                return P.decode(data, self.key)
            except P.ProtocolError:
                self.ignored += 1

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

    def _retry(self, data: bytes, accept: Any) -> Any:
        """Send ``data`` and return the first packet ``accept`` takes, sending again after
        each ``timeout`` up to ``retries`` times; None if none came."""
        for _ in range(self.retries + 1):
            self._send(data)
            deadline = time.perf_counter() + self.timeout
            while True:
                pkt = self._recv(deadline)
                if pkt is None:
                    break
                if accept(pkt):
                    return pkt
                self.ignored += 1
        return None

    def _request(self, data: bytes, accept: Any, what: str) -> Any:
        pkt = self._retry(data, accept)
        if pkt is not None:
            return pkt
        hint = ""
        if not self._loopback and self.key is None:
            hint = ("; a server beyond loopback needs the shared secret (secret=...), and answers "
                    "STATS_REQUESTs without it only to its session's owner")
        raise TimeoutError(f"no answer to {what} from the plant server at {self.address} within "
                           f"timeout={self.timeout} s ({self.retries + 1} tries){hint}")

    # ------------------------------------------------------------------ API
    def connect(self) -> dict:
        """Fetch the server's statistics and configuration (``self.info``, ``self.mode``)."""
        self.info = self.stats()
        self.mode = self.info.get("mode")
        return self.info

    def stats(self) -> dict:
        """Request the server's statistics (a STATS_REQUEST, answered with JSON).

        SENSOR packets that arrive meanwhile are skipped.
        """
        nonce = self._next_nonce()
        rep = self._request(P.pack_stats_request(nonce, self.key),
                            lambda p: isinstance(p, P.StatsReply) and p.nonce == nonce, "STATS_REQUEST")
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
        self._flush()
        nonce = self._next_nonce()
        pkt = self._request(P.pack_reset(ti, nonce, key=self.key),
                            lambda p: isinstance(p, P.SensorPacket) and p.nonce == nonce and p.tick == 0,
                            "RESET")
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
        pkt = self._request(P.pack_reset(0, nonce, options=P.RESET_CLEAR_FAULTS_ONLY, key=self.key),
                            lambda p: isinstance(p, P.SensorPacket) and p.nonce == nonce, "RESET (clear faults)")
        self.epoch, self.last = pkt.epoch, pkt
        return pkt

    def send_command(self, currents: Any, tick: int | None = None) -> None:
        """Send the COMMAND for ``tick`` (default: the current tick, ``self.last.tick``)."""
        if self.last is None:
            raise RuntimeError("send_command needs a trial; call reset() first")
        c = [float(x) for x in currents]
        if len(c) != 3:
            raise ValueError(f"currents must hold 3 values (u1, u2, u3 in A); got {len(c)}")
        self._send(P.pack_command(self.epoch, self.last.tick if tick is None else tick, c, self.key))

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
        if len(c) != 3:
            raise ValueError(f"currents must hold 3 values (u1, u2, u3 in A); got {len(c)}")
        return self._hold_period(c, n)

    def _hold_period(self, c: list, n: int) -> P.SensorBlock:
        """:meth:`hold_block` for checked arguments (``c`` three floats, ``1 <= n <= MAX_HOLD``):
        the runner's once-per-period call."""
        i = self.last.tick
        epoch = self.epoch
        first = i + 1
        pkt = self._retry(P.pack_hold(epoch, i, n, c, self.key),
                          lambda p: p.__class__ is P.SensorBlock and p.epoch == epoch and p.first == first
                          and p.n == n)
        if pkt is not None:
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
        data = P.pack_command(self.epoch, self.last.tick, currents, self.key)
        tries = self.retries + 1 if self.mode == "lockstep" else 1
        for _ in range(tries):
            self._send(data)
            pkt = self.receive()
            if pkt is not None:
                return pkt
        raise TimeoutError(f"no SENSOR packet after tick {self.last.tick} from the plant server at "
                           f"{self.address} within timeout={self.timeout} s ({tries} tries)")

    def require_ok(self) -> None:
        """Raise :class:`PlantTripped` if the last SENSOR packet shows a latched trip."""
        if self.last is not None and self.last.status & P.TRIP_MASK:
            raise PlantTripped(f"plant tripped at tick {self.last.tick}: "
                               f"{P.status_names(self.last.status & P.TRIP_MASK)}")

    def release(self) -> None:
        """End the session (a RELEASE packet, not answered): the server's amplifier drives
        zero and another client may start a session at once, without waiting for the lease."""
        if self.epoch is not None and not self._closed:
            try:
                self._send(P.pack_release(self.epoch, self._next_nonce(), self.key))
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


class UdpPlantRunner:
    """sdff :class:`~sdff.runner.PlantRunner` for a served plant (``hil serve``).

    Runs the controller block (:class:`hil.loop.controller.ControllerBlock`) on the
    client side: at every ``Ts / tick``-th tick (sample k) it reads that tick's SENSOR
    packet and computes the currents, which are sent every tick until the next sample
    (ZOH); the server's amplifier clips them. Use a lockstep server for
    deterministic trials (equal to the in-process emulator to rounding); a realtime server
    works too, as long as the client keeps up (a lost tick aborts the trial).

    Parameters
    ----------
    address : str
        ``"udp://HOST:PORT"`` of the server.
    reference : Reference
        Two-axis reference ``(y, R_z)``.
    n_samples : int
        Controller samples per trial N.
    controller : control.StateSpace, optional
        Discrete feedback, dt = Ts, ``(e_y, e_rz) -> (F_y, T_z)``.
    params : BeamParameters, optional
        The machine's nominal parameters (decoupling geometry, force constant); must
        match the server's force constant.
    timeout : float
        Seconds to wait for each answer of the server.
    Ts : float
        Controller sampling time; an integer multiple of the server's tick.
    first_trial_index : int
        Index of the next trial (seeds the server's sensor noise).
    sensor : SensorModel, optional
        The sensor model the caller expects (e.g. a scenario's); checked against the
        server's, which applies it. ``None`` accepts whatever the server runs.
    secret : bytes or str, optional
        The server's shared secret (protocol version 2), see :class:`PlantClient`.
    period_lockstep : bool or None
        Lockstep: send one HOLD per controller period (``Ts / tick`` ticks) and receive
        its readings in one SENSOR_BLOCK, instead of one COMMAND per tick (the same
        trial bit for bit, one round trip per period instead of one per tick). ``None`` (default): whenever the server
        offers it; ``True``: require it (ValueError otherwise); ``False``: per tick.
        Real time always runs per tick.

    Raises
    ------
    ValueError, TypeError
        Bad arguments (named, with the expectation and the value received).
    TimeoutError, ConnectionError
        No server answering at ``address``.
    """

    def __init__(self, address: str, reference: Any, n_samples: int, *, controller: Any = None,
                 params: BeamParameters | None = None, timeout: float = 1.0, Ts: float = CONTROL_TS,
                 first_trial_index: int = 0, sensor: SensorModel | None = None,
                 secret: bytes | str | None = None, period_lockstep: bool | None = None) -> None:
        self.params = BeamParameters() if params is None else params
        if not isinstance(self.params, BeamParameters):
            raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        self.Ts = check_positive("Ts", Ts)
        self.trial_index = check_int("first_trial_index", first_trial_index, minimum=0)
        self.reference = reference
        self.controller = controller
        if period_lockstep not in (None, True, False):
            raise TypeError(f"period_lockstep must be None, True or False; got period_lockstep={period_lockstep!r}")
        self.client = PlantClient(address, timeout=timeout, secret=secret)
        try:
            info = self.client.connect()
            cfg = info["config"]
            self.tick = float(cfg["tick_s"])
            self.fine = check_integer_ratio("Ts", self.Ts, "tick", self.tick)
            kf = float(cfg["actuator"]["force_constant"])
            if not np.isclose(kf, self.params.force_constant, rtol=1e-12):
                raise ValueError(f"params.force_constant must equal the server's force constant {kf!r} N/A; "
                                 f"got params.force_constant={self.params.force_constant!r}")
            if sensor is not None:
                if not isinstance(sensor, SensorModel):
                    raise TypeError(f"sensor must be a SensorModel or None; got sensor={sensor!r}")
                want, got = dataclasses.asdict(sensor), dict(cfg["sensor"])
                if want != got:
                    raise ValueError(f"sensor must match the server's sensor model {got} (start hil serve with "
                                     f"matching --quantization/--noise/--delay/--seed); got sensor={want}")
            if int(cfg["n_actuators"]) != 3:
                raise ValueError(f"the server must drive 3 actuators; got n_actuators={cfg['n_actuators']!r}")
            offered = (info.get("mode") == "lockstep" and (cfg.get("max_hold_ticks") or 0) >= self.fine)
            if period_lockstep and not offered:
                raise ValueError(f"period_lockstep=True needs a lockstep server that holds >= {self.fine} ticks "
                                 f"per HOLD; the server at {address} runs mode={info.get('mode')!r} with "
                                 f"max_hold_ticks={cfg.get('max_hold_ticks')!r}")
            self.period_lockstep = offered if period_lockstep is None else bool(period_lockstep)
        except BaseException:
            self.client.close()
            raise
        self.address = address
        self.server_info = info
        self.controller_block = ControllerBlock(controller, self.params, Ts=self.Ts, tick=self.tick,
                                                n_actuators=3)
        self._r, self._r_fine = self.controller_block.reference_samples(reference, self.n_samples)
        self.last_trial: EmulatorTrial | None = None

    def close(self) -> None:
        """Close the connection to the server."""
        self.client.close()

    def __enter__(self) -> "UdpPlantRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _run_periods(self, pkt: P.SensorPacket, meas: np.ndarray, applied: np.ndarray) -> tuple:
        """Lockstep, one HOLD per controller period: the same records as the per-tick loop
        (reading of tick i into ``meas[i]``, its currents into ``applied[i - 1]``, stop at the
        first reading that shows a trip). Returns ``(last packet, fault, tripped)``.

        Per period only the block's bytes are kept (one slice copy) and the controller's
        reading is unpacked from its last row; the records are read from all the blocks in
        one vectorised pass at the end.
        """
        N, F = self.n_samples, self.fine
        ctrl, client = self.controller_block, self.client
        meas[0] = pkt.sensors
        if pkt.status & P.TRIP_MASK:
            return pkt, None, True
        size = P.BLOCK_ROW_DTYPE.itemsize
        buf = bytearray(N * F * size)  # the rows of ticks 1 .. N F, in order
        unpack, off_last, span = P.BLOCK_ROW_UNPACK, (F - 1) * size, F * size
        hold = client._hold_period
        s: Any = pkt.sensors
        trip_row = None  # the row, within the last block, of the first reading that shows a trip
        k = 0
        for k in range(N):
            blk = hold(ctrl.sample(k, s).tolist(), F)
            o = k * span
            buf[o:o + span] = blk.rows
            if blk.status & P.TRIP_MASK:  # trip bits are latched: the last row has them if any row has
                st = np.frombuffer(blk.rows, dtype=P.BLOCK_ROW_DTYPE)["status"]
                trip_row = int(np.flatnonzero(st & P.TRIP_MASK)[0])
                break
            s = unpack(blk.rows, off_last)[2:7]
        rows = np.frombuffer(buf, dtype=P.BLOCK_ROW_DTYPE)
        m = N * F if trip_row is None else k * F + trip_row + 1  # readings to record
        hi = min(m + 1, len(meas))  # (the reading of the last tick has no row in meas)
        meas[1:hi] = rows["sensors"][:hi - 1]
        applied[:m] = rows["currents"][:m]
        if trip_row is not None:
            r = rows[m - 1]
            last = P.SensorPacket(int(r["status"]), blk.epoch, blk.nonce, m, float(r["time"]),
                                  tuple(r["sensors"].tolist()), tuple(r["currents"].tolist()))
            return last, None, True
        return client.last, None, bool(client.last.status & P.TRIP_MASK)

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Run one trial from rest on the served plant with ``u_ff`` (n_samples, 2) in (F_y, T_z).

        Returns
        -------
        TrialResult
            As :func:`hil.runner.to_trial_result`; ``aborted`` / ``abort_reason`` (the
            server's trip reason) when the plant tripped or a realtime tick was lost.
            ``info`` adds ``plant`` (the address), ``epoch``, ``trial_index`` and
            ``server_mode``.
        """
        N, F = self.n_samples, self.fine
        uff = check_u_ff(u_ff, N, 2)
        n_ticks = N * F
        ctrl = self.controller_block
        ctrl.start(self._r, uff)
        client = self.client
        ti = self.trial_index
        pkt = client.reset(ti)
        epoch = pkt.epoch
        meas = np.full((n_ticks, 5), np.nan)
        applied = np.full((n_ticks, 3), np.nan)
        cur = [0.0, 0.0, 0.0]
        fault: Fault | None = None
        tripped = False
        block = self.period_lockstep and client.mode == "lockstep"
        if block:
            pkt, fault, tripped = self._run_periods(pkt, meas, applied)
        for i in range(0 if not block else n_ticks, n_ticks):
            if pkt.tick != i:  # realtime only: the client fell behind
                fault = Fault("lost_packets", i, f"lost SENSOR packets: expected tick {i}, got tick {pkt.tick} "
                              f"(realtime server at {self.address}; the client did not keep up)")
                break
            s = pkt.sensors
            meas[i] = s
            if i:
                applied[i - 1] = pkt.currents
            if pkt.status & P.TRIP_MASK:
                tripped = True
                break
            if i % F == 0:
                cur = ctrl.sample(i // F, s).tolist()
            pkt = client.exchange(cur)
        else:
            if not block:
                applied[n_ticks - 1] = pkt.currents
                tripped = bool(pkt.status & P.TRIP_MASK)  # a trip during the last tick counts
        if tripped:
            trip = client.stats().get("trip")
            if trip is not None and trip.get("epoch") == epoch:
                if trip["tick"] < n_ticks:
                    fault = Fault(str(trip["cause"]), int(trip["tick"]), str(trip["reason"]))
            else:
                fault = Fault("unknown", pkt.tick,
                              f"plant tripped: {P.status_names(pkt.status & P.TRIP_MASK)} at tick {pkt.tick}")
        tr = assemble_trial(ctrl, self._r, self._r_fine, uff, meas, None, applied, fault)
        cfg = self.server_info["config"]
        tr.info = {"substeps": cfg["substeps"], "ticks_per_sample": F, "sensor": cfg["sensor"],
                   "actuator": cfg["actuator"], "plant": self.address, "epoch": epoch,
                   "trial_index": ti, "server_mode": client.mode, "period_lockstep": block}
        self.trial_index += 1
        self.last_trial = tr
        return to_trial_result(tr)
