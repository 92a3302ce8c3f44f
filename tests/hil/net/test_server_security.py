"""The served plant against careless or hostile neighbours (loopback only, bounded in time).

Ownership of a session, leases, sealed packets (authenticated sessions), HOLD blocks equal to
per-tick lockstep. Each test starts its own ``hil serve --port 0`` process and always stops
it. The time rules (CLEAR rate limit, watchdog, lockout, the coil's cooling) are tested on
a controlled clock in ``test_attacks.py``; how well the server keeps real time under a
packet flood is measured, not asserted: ``scripts/bench_server.py --attack``.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from hil.net import protocol as P

from hil.net.client import PlantClient

from support import served

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents

LIMIT = 1.5  # A, the default current limit
SECRET = b"0123456789abcdef-test-secret"


def _target(address: str) -> tuple[str, int]:
    host, port = address[len("udp://"):].rsplit(":", 1)
    return host, int(port)


# ---------------------------------------------------------------------- sealed sessions
def _pair(sid: int = 7, peer: str = "udp://127.0.0.1:4000"):
    """Both ends of one session: (client channel, server channel)."""
    from hil.net import session as S

    cn, sn = bytes(range(16)), bytes(range(16, 32))
    c2s, s2c = S.session_keys(SECRET, cn, sn, sid, peer)
    return S.Channel(sid, c2s, s2c), S.Channel(sid, s2c, c2s, peer)


def test_v2_sessions_verify_refuse_replays_and_name_the_drop_cause():
    client, server = _pair()
    c = P.pack_command(3, 12, [0.25, -1e-9, 0.0], client)
    assert len(c) == 48 + P.TRAILER_SIZE and c[4] == 3 and c[5] == P.COMMAND | P.SEALED and P.sealed_sid(c) == 7
    assert P.decode(c, server, BEAM) == P.CommandPacket(3, 12, (0.25, -1e-9, 0.0))
    h = P.pack_hold(3, 16, 8, [1.0, 2.0, 3.0], client)
    assert P.decode(h, server, BEAM) == P.HoldPacket(8, 3, 16, (1.0, 2.0, 3.0))
    assert P.decode(P.pack_release(4, 9, client), server, BEAM) == P.ReleasePacket(4, 9)
    rows = [(P.Status.CURRENT_LIMITED, 0.5, [1, 2, 3, 4, 5], [0.1, 0.2, 0.3]), (0, 0.6, [0] * 5, [0] * 3)]
    blk = P.decode(P.pack_sensor_block(2, 7, 100, rows, server), client, BEAM)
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
        (P.pack_command(3, 12, [0, 0, 0]), server, "unauthenticated"),  # plain to a keyed end
        (c, None, "malformed"),                                       # sealed to an end without a key
        (b"HILB\x02" + c[5:], server, "bad_version"),                 # an older version's byte
        (c[:20], server, "malformed"),
    ]
    for data, ch, cause in cases:
        with pytest.raises(P.ProtocolError) as exc:
            P.decode(data, ch, BEAM)
        assert exc.value.cause == cause, cause
    assert P.decode(fresh, server, BEAM).tick == 13  # the refusals above did not consume its counter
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
            assert info["protocol_version"] == 3 and info["config"]["authenticated"]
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
            busy = P.decode(evil.recv(65536), layout=BEAM)
            while busy.nonce != 76:  # (the BUSY answers to its RESETs came first)
                assert isinstance(busy, P.BusyPacket) and busy.nonce >= 1234
                busy = P.decode(evil.recv(65536), layout=BEAM)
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
                    got = P.decode(evil.recv(65536), layout=BEAM)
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
