"""The served plant against careless or hostile neighbours (loopback only, bounded in time).

Ownership of a session, leases, protocol v2 (HMAC), CLEAR rules (rate limit, saturation
history, zero until a new command, lockout), HOLD blocks equal to per-tick lockstep, and a
packet flood during a real-time trial. Each test starts its own ``hil serve --port 0``
process (the helpers of ``test_server``) and always stops it.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from hil.net import protocol as P
from hil.net.client import PlantClient

from support import ROOT, served

LIMIT = 1.5  # A, the default current limit
SECRET = b"0123456789abcdef-test-secret"


def _target(address: str) -> tuple[str, int]:
    host, port = address[len("udp://"):].rsplit(":", 1)
    return host, int(port)


# ---------------------------------------------------------------------- protocol v2
def _pair(sid: int = 7, peer: str = "udp://127.0.0.1:4000"):
    """Both ends of one session: (client channel, server channel)."""
    from hil.net import session as S

    cn, sn = bytes(range(16)), bytes(range(16, 32))
    c2s, s2c = S.session_keys(SECRET, cn, sn, sid, peer)
    return S.Channel(sid, c2s, s2c), S.Channel(sid, s2c, c2s, peer)


def test_v2_sessions_verify_refuse_replays_and_name_the_drop_cause():
    client, server = _pair()
    c = P.pack_command(3, 12, [0.25, -1e-9, 0.0], client)
    assert len(c) == 48 + P.TRAILER_SIZE and c[4] == 2 and P.sealed_sid(c) == 7
    assert P.decode(c, server) == P.CommandPacket(3, 12, (0.25, -1e-9, 0.0))
    h = P.pack_hold(3, 16, 8, [1.0, 2.0, 3.0], client)
    assert P.decode(h, server) == P.HoldPacket(8, 3, 16, (1.0, 2.0, 3.0))
    assert P.decode(P.pack_release(4, 9, client), server) == P.ReleasePacket(4, 9)
    rows = [(P.Status.CURRENT_LIMITED, 0.5, [1, 2, 3, 4, 5], [0.1, 0.2, 0.3]), (0, 0.6, [0] * 5, [0] * 3)]
    blk = P.decode(P.pack_sensor_block(2, 7, 100, rows, server), client)
    assert blk.first == 100 and blk.status == 0 and len(blk.packets) == 2
    assert blk.packets[0] == P.SensorPacket(0x10, 2, 7, 100, 0.5, (1.0, 2.0, 3.0, 4.0, 5.0), (0.1, 0.2, 0.3))
    other_session, _ = _pair(sid=8)
    other_peer, _ = _pair(peer="udp://127.0.0.1:4001")  # the same sid, keys bound to another peer
    fresh = P.pack_command(3, 13, [0, 0, 0], client)
    cases = [
        (c, server, "replay"),                                       # the same packet again
        (fresh[:-1] + bytes([fresh[-1] ^ 1]), server, "bad_auth"),   # altered tag
        (fresh[:30] + bytes([fresh[30] ^ 1]) + fresh[31:], server, "bad_auth"),  # altered body
        (P.pack_command(3, 12, [0, 0, 0], other_peer), server, "bad_auth"),
        (P.pack_command(3, 12, [0, 0, 0], other_session), server, "unknown_session"),
        (P.pack_command(3, 12, [0, 0, 0], server), server, "bad_auth"),  # reflected: the other direction's key
        (P.pack_command(3, 12, [0, 0, 0]), server, "unauthenticated"),  # v1 to a keyed end
        (c, None, "bad_version"),                                     # v2 to an end without a key
        (c[:20], server, "malformed"),
    ]
    for data, ch, cause in cases:
        with pytest.raises(P.ProtocolError) as exc:
            P.decode(data, ch)
        assert exc.value.cause == cause, cause
    assert P.decode(fresh, server).tick == 13  # the refusals above did not consume its counter
    with pytest.raises(ValueError, match="secret must hold at least 16 bytes; got 5 bytes"):
        P.check_secret("secret", "short")


def test_replay_window_accepts_each_counter_once_within_the_window():
    from hypothesis import given, strategies as st

    from hil.net.session import ReplayWindow

    @given(st.lists(st.integers(0, 300), max_size=200))
    def prop(counters):
        w, seen = ReplayWindow(64), set()
        for c in counters:
            top = max(seen, default=0)
            want = c > 0 and c not in seen and c > top - 64
            assert w.accept(c) == want
            if want:
                seen.add(c)

    prop()


def test_handshake_answers_a_fresh_nonce_and_a_forged_server_is_refused():
    """A CHALLENGE proves the secret (and is bound to the client's fresh nonce)."""
    from hil.net import session as S

    k_hs = S.handshake_key(SECRET)
    cn, sn = S.fresh_nonce(), S.fresh_nonce()
    ch = P.pack_challenge(5, cn, sn, "udp://127.0.0.1:9", k_hs)
    assert len(ch) == len(P.pack_hello(cn)) == P.HANDSHAKE_SIZE  # no amplification
    assert P.decode_challenge(ch, k_hs) == P.Challenge(5, cn, sn, "udp://127.0.0.1:9")
    forged = P.pack_challenge(5, cn, sn, "udp://127.0.0.1:9", S.handshake_key(b"not-the-secret-at-all"))
    with pytest.raises(P.ProtocolError, match="does not hold the secret"):
        P.decode_challenge(forged, k_hs)
    assert S.hkdf(SECRET, salt=cn, info=b"a") != S.hkdf(SECRET, salt=sn, info=b"a")  # fresh keys per session


def test_non_loopback_bind_needs_a_secret_and_v2_works_end_to_end(tmp_path):
    from click.testing import CliRunner

    from hil.cli.main import main
    from hil.net.server import ServerConfig

    res = CliRunner().invoke(main, ["serve", "--bind", "0.0.0.0"], env={"HIL_SECRET": ""})
    assert res.exit_code == 2 and "--bind" in res.output and "--insecure" in res.output
    res = CliRunner().invoke(main, ["serve", "--secret-file", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "--secret-file" in res.output and "missing" in res.output
    (tmp_path / "short").write_bytes(b"abc\n")
    (tmp_path / "short").chmod(0o600)
    res = CliRunner().invoke(main, ["serve", "--secret-file", str(tmp_path / "short")])
    assert res.exit_code == 2 and "at least 16 bytes; got 3 bytes" in res.output
    for args, needle in [(["--stroke", "nan"], "--stroke"), (["--duration", "1e300"], "--duration"),
                         (["--lease-s", "-1"], "--lease-s"), (["--noise", "inf"], "--noise")]:
        res = CliRunner().invoke(main, ["serve", *args])
        assert res.exit_code == 2 and needle in res.output.splitlines()[-1], res.output
    with pytest.raises(ValueError, match="host must be a loopback address unless a secret"):
        ServerConfig(host="0.0.0.0")
    ServerConfig(host="0.0.0.0", insecure=True)
    (tmp_path / "secret").write_bytes(SECRET + b"\n")
    (tmp_path / "secret").chmod(0o600)
    with served(tmp_path, "--mode", "lockstep", "--secret-file", str(tmp_path / "secret")) as srv:
        with PlantClient(srv.address, timeout=0.3, retries=1) as plain:  # v1: refused, counted
            with pytest.raises(TimeoutError):
                plain.connect()
        with PlantClient(srv.address, secret=SECRET) as c:
            info = c.connect()
            assert info["protocol_version"] == 2 and info["config"]["authenticated"]
            pkt = c.reset(0)
            for _ in range(5):
                pkt = c.exchange([0.01, 0.0, 0.0])
            assert pkt.tick == 5
            blk = c.hold([0.01, 0.0, 0.0], 8)
            assert [p.tick for p in blk] == list(range(6, 14))
            stats = c.stats()
        srv.stop()
    assert stats["drops"]["unauthenticated"] == 2 and stats["drops_total"] == 2


# ---------------------------------------------------------------------- HOLD == per tick
@pytest.mark.parametrize("args, command", [
    (("--stroke", "1.0", "--max-saturated-ticks", "43"), [20.0, -20.0, 0.0]),  # overcurrent mid-block
    (("--noise", "5e-8", "--delay", "2", "--seed", "3"), [1.5, 1.5, 1.5]),        # a stroke trip mid-block
    (("--noise", "5e-8", "--seed", "3"), [0.05, -0.02, 0.01]),                   # nothing happens
])
def test_hold_blocks_equal_per_tick_sensor_packets(tmp_path, args, command):
    """Every reading of a SENSOR_BLOCK (status word included) equals the SENSOR packet that
    one COMMAND per tick brings, through trips inside a block."""
    n_blocks = 12
    with served(tmp_path, "--mode", "lockstep", *args) as srv:
        with PlantClient(srv.address) as c:
            c.reset(7)
            per_tick = [c.exchange(command) for _ in range(8 * n_blocks)]
            time.sleep(1.0)  # the coil's heat outlives the trial: it cools with wall-clock time (< 0.5 s here)
            c.reset(7)
            blocks = [p for _ in range(n_blocks) for p in c.hold(command, 8)]
            stats = c.stats()
        srv.stop()
    assert [p.tick for p in blocks] == list(range(1, 8 * n_blocks + 1))
    for a, b in zip(per_tick, blocks):
        assert (a.status, a.tick, a.time, a.sensors, a.currents) == (b.status, b.tick, b.time, b.sensors, b.currents)
    assert stats["packets"]["holds_applied"] == n_blocks and stats["drops_total"] == 0
    assert stats["current_limited_ticks"] % 2 == 0  # the same count in both trials


# ---------------------------------------------------------------------- ownership
def test_foreign_reset_clear_command_during_a_live_session_change_nothing(tmp_path):
    cmds = [[0.02 * np.sin(0.1 * i), -0.01, 0.005] for i in range(60)]
    with served(tmp_path, "--mode", "lockstep", "--lease-s", "0.5") as srv:
        target = _target(srv.address)
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with PlantClient(srv.address) as c:
            clean = [c.reset(0)] + [c.exchange(u) for u in cmds]
            pkt = c.reset(0)
            attacked = [pkt]
            for i, u in enumerate(cmds):
                e, t = c.epoch, pkt.tick
                evil.sendto(P.pack_reset(0, 1234 + i), target)                       # take over
                evil.sendto(P.pack_reset(0, 99, options=P.RESET_CLEAR_FAULTS_ONLY), target)
                evil.sendto(P.pack_command(e, t, [1.5, 1.5, 1.5]), target)          # right epoch / tick
                evil.sendto(P.pack_hold(e, t, 8, [1.5, 1.5, 1.5]), target)
                evil.sendto(P.pack_release(e, 5), target)
                pkt = c.exchange(u)
                attacked.append(pkt)
            time.sleep(0.1)
            evil.settimeout(1.0)
            evil.sendto(P.pack_stats_request(76), target)   # a stranger's small request: BUSY, 32 bytes
            busy = P.decode(evil.recv(65536))
            while busy.nonce != 76:  # (the BUSY answers to its RESETs came first)
                assert isinstance(busy, P.BusyPacket) and busy.nonce >= 1234
                busy = P.decode(evil.recv(65536))
            assert isinstance(busy, P.BusyPacket) and busy.nonce == 76 and 0 < busy.lease_left_s <= 0.5
            stats = c.stats()  # the owner's
            # a released session may be taken over at once; an expired one after the lease
            c.release()
            # the RELEASE (on the owner's socket) and this RESET (on the shared port) reach the
            # server through two sockets: a RESET read first is refused as foreign, like any
            # lost answer the client retries it
            got = None
            evil.settimeout(0.5)
            for _ in range(4):
                evil.sendto(P.pack_reset(3, 4242), target)
                try:
                    got = P.decode(evil.recv(65536))
                    break
                except TimeoutError:
                    continue
            assert isinstance(got, P.SensorPacket) and got.tick == 0 and got.nonce == 4242
            time.sleep(0.8)  # evil goes silent past the 0.5 s lease: the client may take over
            back = c.reset(1)
            assert back.tick == 0 and back.epoch == got.epoch + 1
            after = c.stats()
        evil.close()
        srv.stop()
    assert [p.tick for p in attacked] == list(range(len(cmds) + 1))
    for a, b in zip(clean, attacked):
        assert (a.sensors, a.currents, a.status, a.epoch) == (b.sensors, b.currents, b.status, b.epoch - 1)
    n = len(cmds)
    pk = stats["packets"]
    # every hostile datagram is refused and counted, or (a busy machine) dropped by the kernel
    # before the server could read it, and counted there (SO_RXQ_OVFL)
    kd = stats["kernel_drops"]["total"]  # Linux (SO_RXQ_OVFL)
    assert stats["drops"]["foreign_peer"] + kd == 5 * n and stats["drops_total"] == stats["drops"]["foreign_peer"]
    assert pk["foreign_resets"] <= n and pk["foreign_clears"] <= n and pk["foreign_commands"] <= 3 * n
    assert pk["foreign_resets"] + pk["foreign_clears"] + pk["foreign_commands"] + kd == 5 * n
    assert pk["resets"] == 2 and pk["clears"] == 0 and pk["releases"] == 0 and stats["trip"] is None
    assert after["packets"]["releases"] == 1 and after["packets"]["takeovers"] >= 1
    assert after["packets"]["leases_expired"] >= 1


# ---------------------------------------------------------------------- trips stay tripped
def test_clear_spam_after_an_overcurrent_trip_cannot_keep_current_flowing(tmp_path):
    """The owner saturates the amplifier and then sends CLEAR every 5 ms for 1.1 s while
    commanding the limit (a foreign socket joins in): the saturation history survives the
    clears, clears are rate-limited, the third trip locks the machine out."""
    M = 40
    with served(tmp_path, "--mode", "lockstep", "--stroke", "1.0", "--max-saturated-ticks", str(M)) as srv:
        target = _target(srv.address)
        evil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with PlantClient(srv.address, timeout=0.5) as c:
            pkt = c.reset(0)
            seen = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.1:
                if pkt.status & P.TRIP_MASK:
                    c.sock.send(P.pack_reset(0, 1, options=P.RESET_CLEAR_FAULTS_ONLY))  # owner's CLEAR
                    evil.sendto(P.pack_reset(0, 2, options=P.RESET_CLEAR_FAULTS_ONLY), target)
                for _ in range(5):
                    pkt = c.exchange([20.0, -20.0, 0.0])
                    seen.append(pkt)
                time.sleep(0.005)
            time.sleep(0.05)
            stats = c.stats()
            refused = c.clear_faults()  # locked out: the answer still shows the trip
        evil.close()
        srv.stop()
    driven = [p for p in seen if p.currents != (0.0, 0.0, 0.0)]
    assert all(abs(p.currents[0]) == LIMIT for p in driven)
    cool, limit = stats["config"]["cooling"], stats["saturation_history"]["limit"]
    assert limit == cool * M
    # trip 1 after M ticks; each accepted CLEAR gives back at most (ticks since the trip) / cooling
    # ticks of saturation; the 0.1 s rate limit allows few clears before the lockout
    ticks_between = [b.tick - a.tick for a, b in zip(seen, seen[1:])]
    assert set(ticks_between) == {1}
    assert stats["faults"]["overcurrent"] == 3 and stats["locked_out"] and stats["packets"]["lockouts"] == 1
    assert stats["packets"]["clears"] == 2 and stats["packets"]["heat_trips"] == 2
    assert stats["drops"]["rate_limited"] > 0 and stats["drops"]["locked_out"] > 0
    assert stats["packets"]["foreign_clears"] > 0
    assert len(driven) <= M + 2 * (len(seen) // cool + 1)
    assert len(driven) < 0.2 * len(seen)  # was: flowing all the time (11x the limit) before
    last_on = max(p.tick for p in driven)
    assert all(p.currents == (0.0, 0.0, 0.0) for p in seen if p.tick > last_on)
    assert refused.status & P.Status.LOCKED_OUT and refused.status & P.Status.OVERCURRENT


def test_a_cleared_plant_holds_zero_until_a_new_command(tmp_path):
    """Real time: a watchdog trip, then a CLEAR: the dead client's current is never re-applied;
    zero flows until a new command arrives, then the new command."""
    stale, new = (0.006, -0.006, 0.003), (0.004, 0.004, 0.0)  # small: no stroke trip
    with served(tmp_path, "--watchdog-ms", "50") as srv:
        with PlantClient(srv.address) as c:
            after: list = []
            for attempt in range(6):  # a client descheduled for > 50 ms on a busy machine trips: retry
                c.reset()
                active = [c.exchange(stale) for _ in range(50)]
                if any(p.status & P.TRIP_MASK for p in active):
                    continue
                while not (c.receive(timeout=1.0).status & P.Status.WATCHDOG):
                    pass  # silence: the watchdog trips
                time.sleep(0.15)  # past the CLEAR rate limit
                cleared = c.clear_faults()
                after = [c.receive(timeout=1.0) for _ in range(3)]  # no command yet
                after += [c.exchange(new) for _ in range(20)]
                assert not cleared.status & P.TRIP_MASK
                assert all(p.currents != stale for p in after)  # never the stale current
                if not any(p.status & P.Status.WATCHDOG for p in after):
                    break  # (else the client was too slow after the CLEAR: the watchdog tripped again)
            stats = c.stats()
        srv.stop()
    on = [k for k, p in enumerate(after) if p.currents != (0.0, 0.0, 0.0)]
    assert on and on[0] >= 3
    assert all(p.currents == (0.0, 0.0, 0.0) and p.status & P.Status.COMMAND_MISSING for p in after[:on[0]])
    assert all(p.currents == new for p in after[on[0]:])
    assert stats["packets"]["clears"] >= 1


# ---------------------------------------------------------------------- flood in real time
FLOOD = ROOT / "scripts" / "udp_flood.py"  # the attacker process


def _realtime_run(address: str, seconds: float, flood: tuple, at_server: bool) -> dict:
    """A well-behaved 1024 Hz client for ``seconds`` while another process floods, from tick
    100 on, the server's port (``at_server``) or a socket nobody reads (the control: the
    same CPU and kernel load, no packet for the server)."""
    proc = None
    sink = None
    if flood is not None:  # started (and forked) before the real-time run; floods on "go"
        host, port = _target(address)
        if not at_server:
            sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sink.bind(("127.0.0.1", 0))
            port = sink.getsockname()[1]
        proc = subprocess.Popen([sys.executable, str(FLOOD), host, str(port), str(flood[0]), str(flood[1])],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
    with PlantClient(address) as c:
        try:
            pkt = c.reset()
            t0 = time.perf_counter()
            flooding = proc is not None
            # run for ``seconds`` and until the flood is over (released before it ends, the session
            # would be free for the flooder's RESETs to take)
            while ((time.perf_counter() - t0 < seconds or flooding) and not pkt.status & P.TRIP_MASK):
                pkt = c.exchange([0.0, 0.0, 0.0])
                if proc is not None and pkt.tick == 100:
                    proc.stdin.write("go\n")
                    proc.stdin.flush()
                if flooding and not pkt.tick % 64 and pkt.tick > 100:
                    flooding = proc.poll() is None
            st = c.stats()  # as the owner, before the release (the flooder could take over then)
        finally:
            c.release()  # no watchdog trip after the run
            sent = None
            if proc is not None:
                out, _ = proc.communicate("go\n" if pkt.tick < 100 else None, timeout=60)
                sent = int(out.split()[0])
            if sink is not None:
                sink.close()
    rt = st["realtime"]["since_reset"]
    # a trip after the last packet the client saw (while it waited for the statistics) is not the run's
    trip = st["trip"] if st["trip"] and st["trip"]["tick"] < pkt.tick else None
    return {"tripped": bool(pkt.status & P.TRIP_MASK), "trip": trip, "ticks": pkt.tick,
            "sent": sent, "drops": st["drops_total"], "kernel_drops": st["kernel_drops"],
            "foreign": st["packets"]["foreign_resets"] + st["packets"]["foreign_clears"]
            + st["packets"]["foreign_commands"], "missing": rt["commands_missing"],
            "p99_us": rt["jitter"]["p99_us"]}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the owner's own socket needs Linux SO_REUSEPORT")
def test_a_flood_during_a_realtime_trial_leaves_the_good_client_intact(tmp_path):
    """100k hostile packets at full speed from another process while a client runs at 1024 Hz.

    Not flaky on a shared machine: each attempt runs the same client while the same flood
    goes to a socket nobody reads (the control: the attacker's CPU and kernel load without
    a packet for the server) before and after the attacked run; an attempt whose controls
    do not both stay intact (the machine could not keep real time around it) does not count.
    The test passes on an attempt whose controls and attacked run are all intact, fails when
    two counted attempts trip under attack (at most 4 attempts), and is skipped only if the
    machine never keeps real time even without an attack.
    """
    load = os.getloadavg()[0]
    if load > 1.5:  # the assertion is about a machine with a core to spare (issue 13: "on an idle machine")
        pytest.skip(f"needs an idle machine: the 1-min load average is {load:.2f} on {os.cpu_count()} cores "
                    "(> 1.5); a real-time client with a 10 ms watchdog cannot be judged on a busy one")
    counted, runs, ok = 0, [], None
    flood = (100_000, 4.0)
    with served(tmp_path) as srv:
        before = _realtime_run(srv.address, 2.5, flood, at_server=False)
        for _ in range(4):
            hit = _realtime_run(srv.address, 2.5, flood, at_server=True)
            after = _realtime_run(srv.address, 2.5, flood, at_server=False)
            runs.append((before, hit, after))
            print(f"\nbaseline {before}\nattacked {hit}\nbaseline {after}")
            assert hit["sent"] > 0 and hit["drops"] + (hit["kernel_drops"] or {}).get("total", 0) > 0
            assert hit["foreign"] > 0  # the attack reached the server, and was refused
            controls_ok = not before["tripped"] and not after["tripped"]
            before = after
            if not controls_ok:
                continue  # the machine cannot keep real time right now: this attempt does not count
            counted += 1
            if not hit["tripped"]:
                ok = hit
                break
            assert counted < 2, f"the flood tripped the good client's trial twice: {runs}"
        srv.stop()
    if ok is None and counted == 0:
        pytest.skip(f"the machine does not keep real time even with the flood aimed elsewhere: {runs}")
    assert ok is not None, f"the flood tripped the good client's trial: {runs}"
    assert ok["trip"] is None and ok["ticks"] > 2000
