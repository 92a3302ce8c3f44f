"""The served plant (hil serve) on loopback: protocol, lockstep equality, realtime, safety.

Every test starts its own ``python -m hil.cli.main serve --port 0 ...`` process, reads the
bound address from its ready line and always stops it (SIGTERM / SIGINT, kill as a last
resort). Everything is bounded in time.
"""

from __future__ import annotations

import math
import re
import signal
import socket
import struct
import time

import numpy as np
import pytest

from support import ZERO_REF, served

from hil.net import protocol as P

from hil.net.client import PlantClient, UdpPlantRunner
from hil.loop.emulator import BeamEmulator, SafetyLimits
from hil.plant.io import ActuatorModel, SensorModel
from hil.loop import EmulatorRunner
from sdff.runner import PlantRunner

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents

# ---------------------------------------------------------------------- protocol
def test_packet_layouts_round_trip_and_sizes():
    b = P.pack_sensor(P.Status.WATCHDOG | P.Status.LOCKSTEP, 7, 99, 2**40, 0.5, [1e-6, -2e-6, 0, 3.5, -1],
                      [0.1, -0.2, 1.5])
    assert len(b) == 96 and b[:4] == b"HILB" and b[4] == P.VERSION == 3 and b[5] == P.SENSOR
    assert struct.unpack_from("<Q", b, 16)[0] == 2**40 and struct.unpack_from("<d", b, 24)[0] == 0.5
    pkt = P.decode(b, layout=BEAM)
    assert pkt == P.SensorPacket(0x0101, 7, 99, 2**40, 0.5, (1e-6, -2e-6, 0.0, 3.5, -1.0), (0.1, -0.2, 1.5))
    assert P.status_names(pkt.status) == ["watchdog", "lockstep"]
    c = P.pack_command(3, 12, [0.25, -1e-9, 0.0])
    assert len(c) == 48 and P.decode(c, layout=BEAM) == P.CommandPacket(3, 12, (0.25, -1e-9, 0.0))
    assert struct.unpack_from("<3d", c, 24) == (0.25, -1e-9, 0.0)
    r = P.pack_reset(5, 42, options=P.RESET_CLEAR_FAULTS_ONLY)
    assert len(r) == 16 and P.decode(r, layout=BEAM) == P.ResetPacket(1, 5, 42)
    assert P.decode(P.pack_stats_request(8), layout=BEAM) == P.StatsRequest(8)
    rep = P.decode(P.pack_stats_reply(1, 2, 3, {"x": float("nan"), "y": [1, 2]}), layout=BEAM)
    assert rep == P.StatsReply(1, 2, 3, {"x": None, "y": [1, 2]})


@pytest.mark.parametrize("data, cause", [
    (b"", "malformed"),
    (b"HILB\x03", "malformed"),
    (b"XXXX" + P.pack_command(1, 1, [0, 0, 0])[4:], "malformed"),
    (P.pack_command(1, 1, [0, 0, 0])[:-1], "malformed"),
    (P.pack_command(1, 1, [0, 0, 0]) + b"\x00", "malformed"),
    (b"HILB\x02" + P.pack_command(1, 1, [0, 0, 0])[5:], "bad_version"),
    (b"HILB\x03\x09" + bytes(42), "unknown_type"),
    (P.pack_stats_reply(0, 0, 0, {})[:16] + b"{not json", "malformed"),
])
def test_decode_names_the_drop_cause(data, cause):
    with pytest.raises(P.ProtocolError) as exc:
        P.decode(data, layout=BEAM)
    assert exc.value.cause == cause


def test_addresses_are_checked():
    assert P.parse_address("udp://127.0.0.1:5555")[:2] == ("127.0.0.1", 5555)
    assert P.parse_address("udp://[::1]:6000")[:2] == ("::1", 6000)
    for bad, what in [("tcp://127.0.0.1:5555", "scheme must be 'udp://'"), ("udp://127.0.0.1", "got address="),
                      ("udp://127.0.0.1:0", "PORT an integer in 1..65535"), ("127.0.0.1:5555", "scheme"),
                      (5555, "got address=5555")]:
        with pytest.raises(ValueError, match=re.escape(what)):
            P.parse_address(bad)
    with pytest.raises(ValueError, match="address must look like 'udp://HOST:PORT'"):
        UdpPlantRunner("http://x:1", ZERO_REF, 8)


def test_client_without_server_fails_clearly():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    with PlantClient(f"udp://127.0.0.1:{port}", timeout=0.2, retries=0) as c:
        with pytest.raises((ConnectionError, TimeoutError), match=f"127.0.0.1:{port}"):
            c.connect()


def test_client_ignores_a_sensor_block_of_the_wrong_length():
    """A HOLD of n ticks accepts only a SENSOR_BLOCK of n readings: a shorter one (a buggy or
    hostile server) is counted as ignored and the HOLD ends in a TimeoutError, never in
    records shifted against their ticks."""
    import threading

    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    srv.settimeout(5.0)
    port = srv.getsockname()[1]
    row = (P.Status.LOCKSTEP, 0.0, [0.0] * 5, [0.0] * 3)
    from hil.net.server import PlantServer, ServerConfig

    real = PlantServer(None, ServerConfig(mode="lockstep", port=0))
    stats = real.stats()
    real.close()

    def fake() -> None:  # RESET -> SENSOR of tick 0; every HOLD -> a block one reading short
        try:
            while True:
                data, addr = srv.recvfrom(2048)
                pkt = P.decode(data, layout=BEAM)
                if isinstance(pkt, P.StatsRequest):
                    srv.sendto(P.pack_stats_reply(P.Status.LOCKSTEP, 0, pkt.nonce, stats), addr)
                elif isinstance(pkt, P.ResetPacket):
                    srv.sendto(P.pack_sensor(P.Status.LOCKSTEP, 7, pkt.nonce, 0, 0.0, [0.0] * 5, [0.0] * 3), addr)
                elif isinstance(pkt, P.HoldPacket):
                    srv.sendto(P.pack_sensor_block(7, 0, pkt.tick + 1, [row] * (pkt.n - 1)), addr)
        except (OSError, TimeoutError):
            return

    t = threading.Thread(target=fake, daemon=True)
    t.start()
    try:
        with PlantClient(f"udp://127.0.0.1:{port}", timeout=0.2, retries=1) as c:
            c.reset()
            with pytest.raises(TimeoutError, match="no SENSOR_BLOCK after tick 0"):
                c.hold_block([0.0, 0.0, 0.0], 8)
            assert c.ignored == 2  # one short block per try
            assert c.last.tick == 0  # nothing recorded
    finally:
        srv.close()
        t.join(5)


@pytest.mark.parametrize("args, needle", [
    (["--bind", "999.1.1.1"], "--bind"),
    (["--port", "70000"], "--port"),
    (["--mode", "turbo"], "--mode"),
    (["--command-window-ms", "2"], "--command-window-ms"),
    (["--watchdog-ms", "0"], "--watchdog-ms"),
])
def test_cli_rejects_bad_options(args, needle):
    from click.testing import CliRunner

    from hil.cli.main import main

    res = CliRunner().invoke(main, ["serve", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output and args[1] in res.output


# ---------------------------------------------------------------------- lockstep equality
def test_lockstep_trial_equals_in_process_and_sigterm_exits_cleanly(tmp_path, paper):
    s, u_ff = paper
    N, K = s.n_samples, s.feedback.K
    local = EmulatorRunner(BeamEmulator(), s.reference, N, controller=K).run_trial(u_ff)
    with served(tmp_path, "--mode", "lockstep") as srv:
        with UdpPlantRunner(srv.address, s.reference, N, controller=K) as runner:
            assert isinstance(runner, PlantRunner) and runner.Ts == s.emulator.Ts
            res = runner.run_trial(u_ff)
            again = runner.run_trial(u_ff)  # a new trial from rest on the same server process
        # closing the runner released its session: another client may start one at once
        # a stroke abort: same tick and reason as in-process
        push = np.zeros((64, 2))
        push[:, 0] = 2.0
        with UdpPlantRunner(srv.address, ZERO_REF, 64) as ab_runner:
            ab = ab_runner.run_trial(push)
        rc, stats, err = srv.stop(signal.SIGTERM)
    assert not res.aborted and not local.aborted
    for r in (res, again):
        for key in ("e", "e_fine", "y", "y_fine", "u"):
            np.testing.assert_allclose(getattr(r, key), getattr(local, key), rtol=0, atol=1e-12, err_msg=key)
        for key in ("u_fb", "currents", "sensors_fine", "r_fine"):
            np.testing.assert_allclose(r.info[key], local.info[key], rtol=0, atol=1e-12, err_msg=key)
    local_ab = BeamEmulator().run(ZERO_REF, 64, u_ff=push)
    assert ab.aborted and ab.abort_reason == local_ab.abort_reason and "stroke exceeded" in ab.abort_reason
    assert ab.info["abort_tick"] == local_ab.abort_tick
    np.testing.assert_allclose(ab.e_fine, local_ab.e_fine, rtol=0, atol=1e-12)  # NaN after the abort too
    np.testing.assert_allclose(ab.e, local_ab.e, rtol=0, atol=1e-12)
    # SIGTERM: clean exit, statistics as JSON on stdout, summary on stderr
    assert rc == 0 and stats["stopped_by"] == "SIGTERM" and stats["mode"] == "lockstep"
    assert stats["epoch"] == 3 and stats["packets"]["resets"] == 3
    # one HOLD per controller period: the stroke trial ran to the end of the period of its abort
    assert res.info["period_lockstep"] and stats["packets"]["holds_applied"] == 2 * N + math.ceil(
        ab.info["abort_tick"] / 8)
    assert stats["ticks"] == 2 * 8 * N + 8 * math.ceil(ab.info["abort_tick"] / 8)
    assert stats["drops_total"] == 0 and stats["faults"]["stroke"] == 1
    assert stats["packets"]["releases"] == 2 and stats["packets"]["takeovers"] == 0
    assert "stopped (SIGTERM)" in err


def test_lockstep_noise_delay_seeding_and_overcurrent_trip(tmp_path, paper):
    s, u_ff = paper
    N, K = 64, s.feedback.K
    sensor = SensorModel(resolution=1e-6, noise_std=2e-7, delay_ticks=3, seed=5)
    local = BeamEmulator(sensor=sensor).run(s.reference, N, u_ff=u_ff[:N], controller=K, trial_index=4)
    with served(tmp_path, "--mode", "lockstep", "--noise", "2e-7", "--delay", "3", "--seed", "5",
                "--stroke", "1.0", "--max-saturated-ticks", "40") as srv:
        runner = UdpPlantRunner(srv.address, s.reference, N, controller=K, first_trial_index=4)
        res = runner.run_trial(u_ff[:N])
        assert runner.trial_index == 5 and res.info["trial_index"] == 4
        runner.close()  # release the session: only its owner may use the plant meanwhile
        with UdpPlantRunner(srv.address, ZERO_REF, 8, sensor=sensor) as ok:
            assert ok.server_info["config"]["sensor"]["seed"] == 5
        with pytest.raises(ValueError, match="the sensor model must match that of the server"):
            UdpPlantRunner(srv.address, ZERO_REF, 8, sensor=SensorModel())
        # amplifier: clipped currents are flagged; clipped > 40 ticks trips OVERCURRENT
        big = np.zeros((20, 2))
        big[:, 0] = 20.0
        with UdpPlantRunner(srv.address, ZERO_REF, 20) as sat_runner:
            sat = sat_runner.run_trial(big)
        with PlantClient(srv.address) as c:
            stats = c.stats()
        srv.stop()
    np.testing.assert_allclose(res.e, local.e, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.e_fine, local.e_fine, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.info["sensors_fine"], local.sensors_fine, rtol=0, atol=1e-12)
    local_sat = BeamEmulator(sensor=SensorModel.ideal(), safety=SafetyLimits(stroke=1.0),
                             actuator=ActuatorModel(max_saturated_ticks=40)).run(ZERO_REF, 20, u_ff=big)
    assert sat.aborted and "saturated for more than 40 ticks" in sat.abort_reason
    assert sat.info["abort_tick"] == local_sat.abort_tick == 40
    np.testing.assert_allclose(np.abs(sat.info["currents"][0, :2]), 1.5)
    assert stats["faults"]["overcurrent"] == 1 and stats["current_limited_ticks"] == 41
    assert stats["trip"]["cause"] == "overcurrent" and stats["trip"]["tick"] == 40


@pytest.mark.parametrize("period", [False, True], ids=["per_tick", "per_period"])
@pytest.mark.parametrize("name, args", [
    ("normal", ("--noise", "5e-8", "--delay", "2", "--seed", "11")),
    ("stroke", ("--noise", "5e-8", "--delay", "2", "--seed", "11")),
    ("overcurrent", ("--stroke", "1.0", "--max-saturated-ticks", "43")),
])
def test_lockstep_trials_equal_in_process_bit_for_bit(tmp_path, paper, name, args, period):
    """The same controller block and plant core over the wire: every measured array equal,
    a stroke abort and an overcurrent trip at the same (non-sample) tick, same reason; with
    one COMMAND per tick and with one HOLD per controller period."""
    from support import CASES, TRIAL_KEYS

    from hil.loop import ControllerBlock, run_trial
    from hil.plant import PlantCore

    s, u_ff = paper
    sensor, act, safety, scale = CASES[name]
    u = u_ff * scale
    K = s.feedback.K
    cb = ControllerBlock(K)
    r, rf = cb.reference_samples(s.reference, s.n_samples)
    local = run_trial(PlantCore(sensor=sensor, actuator=act, safety=safety), cb, r, rf, u, trial_index=4)
    with served(tmp_path, "--mode", "lockstep", *args) as srv:
        with UdpPlantRunner(srv.address, s.reference, s.n_samples, controller=K, first_trial_index=4,
                            period_lockstep=period) as runner:
            res = runner.run_trial(u)
            got = runner.last_trial
        srv.stop()
    assert res.info["period_lockstep"] is period
    for key in TRIAL_KEYS:
        np.testing.assert_array_equal(getattr(got, key), getattr(local, key), err_msg=key)
    assert (got.aborted, got.abort_tick, got.abort_reason, got.abort_kind) == (
        local.aborted, local.abort_tick, local.abort_reason, local.abort_kind)
    assert local.aborted == (name != "normal")
    assert np.isnan(got.e_fine_true).all()  # the true positions are not observable over the wire


# ---------------------------------------------------------------------- realtime
def test_realtime_run_reports_jitter_and_missed_deadlines(tmp_path):
    with served(tmp_path) as srv:
        with PlantClient(srv.address) as c:
            pkt = c.reset()
            assert not pkt.status & P.Status.LOCKSTEP and c.mode == "realtime"
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 2.5:
                pkt = c.exchange([0.0, 0.0, 0.0])
            elapsed = time.perf_counter() - t0
            live = c.stats()
        rc, stats, err = srv.stop(signal.SIGINT)
    # paced to the wall clock (never faster; under load it may fall behind and re-anchor): the
    # pacing rule itself is tested on a controlled clock (test_attacks.py), the pace measured by
    # scripts/bench_server.py
    assert 0 < pkt.tick < 1024 * elapsed + 20
    rt = live["realtime"]["since_reset"]
    j = rt["jitter"]
    print(f"\nrealtime over {elapsed:.2f} s: jitter p50 {j['p50_us']:.1f} us, p99 {j['p99_us']:.1f} us, "
          f"max {j['max_us']:.1f} us; missed deadlines {rt['missed_deadlines']} / {rt['ticks']} "
          f"({rt['missed_deadline_fraction']:.2%}); commands missing {rt['command_missing_fraction']:.2%}")
    assert rt["ticks"] >= pkt.tick and j["n"] >= pkt.tick
    assert 0 <= j["p50_us"] <= j["p99_us"] <= j["max_us"]
    assert 0.0 <= rt["missed_deadline_fraction"] <= 1.0 and 0.0 <= rt["command_missing_fraction"] <= 1.0
    assert rc == 0 and stats["stopped_by"] == "SIGINT" and stats["realtime"]["jitter"]["n"] >= rt["ticks"]
    assert "jitter p50" in err and "missed deadlines" in err


# ---------------------------------------------------------------------- hostile input
def test_malformed_and_hostile_packets_are_counted_and_dropped(tmp_path):
    rng = np.random.default_rng(0)
    n = 200
    currents = [[0.02 * math.sin(0.05 * i), -0.01, 0.005] for i in range(n)]
    with served(tmp_path, "--mode", "lockstep") as srv:
        host, port = srv.address[len("udp://"):].rsplit(":", 1)
        target = (host, int(port))
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with PlantClient(srv.address) as c:
            clean = [c.reset(0)] + [c.exchange(cur) for cur in currents]
            pkt = c.reset(0)
            hostile = [pkt]
            sent = dict.fromkeys(("malformed", "bad_version", "unknown_type", "unexpected_type", "non_finite",
                                  "stale_epoch", "foreign_peer", "duplicate", "late", "future"), 0)
            for i, cur in enumerate(currents):
                e, t = c.epoch, pkt.tick
                for _ in range(2):
                    evil.sendto(rng.bytes(int(rng.integers(0, 120))), target)
                    sent["malformed"] += 1
                evil.sendto(P.pack_command(e, t, cur)[: int(rng.integers(6, 48))], target)  # truncated
                evil.sendto(P.pack_command(e, t, cur) + b"\x00" * 8, target)  # oversized
                sent["malformed"] += 2
                evil.sendto(b"HILB\x07" + P.pack_command(e, t, cur)[5:], target)
                sent["bad_version"] += 1
                evil.sendto(b"HILB\x03\x6e" + bytes(42), target)
                sent["unknown_type"] += 1
                evil.sendto(P.pack_sensor(0, e, 0, t, 0.0, [0] * 5, [0] * 3), target)
                sent["unexpected_type"] += 1
                evil.sendto(P.pack_command(e, t, [float("nan"), 0.0, 0.0]), target)
                c.sock.send(P.pack_command(e, t, [0.0, float("inf"), 0.0]))
                sent["non_finite"] += 2
                evil.sendto(P.pack_command(e, t, [1.0, 1.0, 1.0]), target)  # right epoch/tick, wrong peer
                sent["foreign_peer"] += 1
                c.sock.send(P.pack_command((e - 1) & 0xFFFFFFFF, t, [1.0, 1.0, 1.0]))
                sent["stale_epoch"] += 1
                c.sock.send(P.pack_command(e, 2**64 - 1, [1.0, 1.0, 1.0]))  # huge tick
                c.sock.send(P.pack_command(e, t + 1, [1.0, 1.0, 1.0]))
                sent["future"] += 2
                if t >= 5:
                    c.sock.send(P.pack_command(e, t - 5, [1.0, 1.0, 1.0]))
                    sent["late"] += 1
                if t >= 1:  # a duplicate of the last applied command (answered by a retransmission)
                    c.sock.send(P.pack_command(e, t - 1, [1.0, 1.0, 1.0]))
                    sent["duplicate"] += 1
                pkt = c.exchange(cur)
                hostile.append(pkt)
            time.sleep(0.2)  # let the foreign packets of the last tick arrive
            stats = c.stats()
            # a lost answer: the retried command is a duplicate, answered by a retransmission
            before = pkt.tick
            c.send_command(currents[0])
            time.sleep(0.1)
            c._flush()
            assert c.exchange(currents[0]).tick == before + 1
            retrans = c.stats()["packets"]["retransmissions"]
        evil.close()
        alive = srv.proc.poll() is None
        srv.stop()
    assert alive
    # the well-behaved client saw exactly the same machine as without the attack
    assert [p.tick for p in hostile] == list(range(n + 1))
    for a, b in zip(clean, hostile):
        assert a.sensors == b.sensors and a.currents == b.currents and a.status == b.status
    for cause, count in sent.items():
        assert stats["drops"][cause] == count, cause
    assert stats["drops_total"] == sum(sent.values())
    assert stats["packets"]["retransmissions"] == sent["duplicate"]
    assert retrans == sent["duplicate"] + 1


def test_open_port_udp_is_a_plant_port_driven_by_the_one_run_trial(tmp_path, paper):
    """``open_port("udp://...")`` gives the UDP adapter (a PlantPort); the one run_trial drives it
    and the in-process core alike, to the same arrays."""
    from support import TRIAL_KEYS

    from hil.loop import ControllerBlock, run_trial
    from hil.loop.ports import PlantPort, open_port
    from hil.net.client import UdpPort
    from hil.plant import PlantCore

    s, u_ff = paper
    cb = ControllerBlock(s.feedback.K)
    r, rf = cb.reference_samples(s.reference, 64)
    local = run_trial(PlantCore(), cb, r, rf, u_ff[:64], trial_index=2)
    with served(tmp_path, "--mode", "lockstep") as srv:
        port = open_port(srv.address, timeout=1.0)
        try:
            assert isinstance(port, UdpPort) and isinstance(port, PlantPort)
            assert port.machine.n_sensors == 5 and port.period_lockstep
            got = run_trial(port, cb, r, rf, u_ff[:64], trial_index=2)
        finally:
            port.close()
        srv.stop()
    for key in TRIAL_KEYS:
        np.testing.assert_array_equal(getattr(got, key), getattr(local, key), err_msg=key)
