"""Issue 23: the served plant against a process on the same machine that knows the protocol, not the key.

Most tests drive a :class:`PlantServer` in process on a clock they control (``Clock``):
packets go in through :meth:`PlantServer.handle` with the sender's address, the answers are
collected instead of sent, the realtime ticks are run by ``begin_tick`` / ``end_tick``. So the
rules (leases, CLEAR rate, watchdog, the coil's cooling) hold whatever the machine's load.
"""

from __future__ import annotations

import socket

import numpy as np
import pytest

from hil.net import protocol as P

from hil.net import session as S
from hil.net.server import PlantServer, ServerConfig
from hil.plant.core import PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import SafetyLimits

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents

SECRET = b"0123456789abcdef-attack-secret"
OWNER, EVIL = ("127.0.0.1", 40001), ("127.0.0.1", 40002)


class Clock:
    """A clock the test advances (ns)."""

    def __init__(self) -> None:
        self.t = 10**12

    def __call__(self) -> int:
        return self.t

    def advance(self, s: float) -> None:
        self.t += round(s * 1e9)


def make_server(mode="lockstep", *, secret=None, max_sat=102, lease=0.5, **cfg):
    clock = Clock()
    core = PlantCore(sensor=SensorModel.ideal(), actuator=ActuatorModel(max_saturated_ticks=max_sat),
                     safety=SafetyLimits(stroke=1.0))
    srv = PlantServer(core, ServerConfig(mode=mode, port=0, secret=secret, lease=lease, **cfg), clock=clock)
    srv.out = []
    srv._send = lambda data, addr: srv.out.append((data, addr))
    return srv, clock


def answers(srv, addr, ch=None):
    """Decode (and forget) what the server sent to ``addr``."""
    got = [d for d, a in srv.out if a == addr]
    srv.out[:] = [(d, a) for d, a in srv.out if a != addr]
    out = []
    for d in got:
        out.append(P.decode_challenge(d, S.handshake_key(SECRET)) if d[5] == P.CHALLENGE else P.decode(d, ch, BEAM))
    return out


def open_session(srv, addr):
    """The client side of the v2 handshake, through ``srv.handle``; the client's channel."""
    cn = S.fresh_nonce()
    srv.out.clear()
    srv.handle(P.pack_hello(cn), addr)
    (chal,) = answers(srv, addr)
    assert chal.cn == cn
    c2s, s2c = S.session_keys(SECRET, cn, chal.sn, chal.sid, chal.peer)
    return S.Channel(chal.sid, c2s, s2c)


# ---------------------------------------------------------------------- 1. exclusive endpoint
def test_the_servers_port_cannot_be_shared_and_a_client_verifies_the_server():
    """Before: the server set SO_REUSEPORT, so a process of the same user could bind the port
    too and answer new clients. After: the second bind fails; and a v2 client refuses a
    CHALLENGE that does not prove the secret."""
    srv = PlantServer(PlantCore(), ServerConfig(mode="lockstep", port=0))
    try:
        host, port = srv.sock.getsockname()[:2]
        squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if hasattr(socket, "SO_REUSEPORT"):
            squat.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        with pytest.raises(OSError):
            squat.bind((host, port))
        squat.close()
        with pytest.raises(OSError, match="cannot bind UDP"):
            PlantServer(PlantCore(), ServerConfig(mode="lockstep", port=port))
    finally:
        srv.close()
    # a fake server that does not hold the secret: its CHALLENGE is refused, the client times out
    from hil.net.client import PlantClient

    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(2.0)
    client = PlantClient(P.format_address(*fake.getsockname()), secret=SECRET, timeout=0.2, retries=0)
    import threading

    def answer():
        data, addr = fake.recvfrom(2048)
        cn = P.decode_hello(data)
        fake.sendto(P.pack_challenge(9, cn, S.fresh_nonce(), "x", S.handshake_key(b"a-guess-of-the-secret")), addr)

    th = threading.Thread(target=answer)
    th.start()
    with pytest.raises(TimeoutError, match="does not\n?.*hold this secret"):
        client.connect()
    th.join()
    client.close()
    fake.close()
    assert client.ignored == 1


# ---------------------------------------------------------------------- 2. replay takeover
def test_replayed_packets_of_a_released_session_take_nothing_over():
    """Before: after the owner's RELEASE a replayed RESET from another address made the
    attacker the owner, and replayed STATS kept its lease. After: v2 packets are bound to
    their session, its peer and a counter: replays are refused from anywhere."""
    srv, clock = make_server(secret=SECRET)
    ch = open_session(srv, OWNER)
    sniffed = [P.pack_reset(0, 11, ch=ch), P.pack_stats_request(12, ch)]
    for d in sniffed:
        srv.handle(d, OWNER)
    assert srv.lease.owner == (OWNER, ch.sid)
    srv.handle(P.pack_release(srv.epoch, 13, ch), OWNER)
    assert srv.lease.owner is None
    for _ in range(5):
        for d in sniffed:
            srv.handle(d, EVIL)   # from another address: the session is bound to its peer
            srv.handle(d, OWNER)  # spoofed from the owner's address: a replayed counter
        clock.advance(0.5)
    assert srv.lease.owner is None and srv.counts["resets"] == 1
    assert srv.drops["unknown_session"] == 10 and srv.drops["replay"] == 10
    assert answers(srv, EVIL) == []
    # the real client opens a fresh session and owns the plant
    ch2 = open_session(srv, OWNER)
    srv.handle(P.pack_reset(0, 14, ch=ch2), OWNER)
    assert srv.lease.owner == (OWNER, ch2.sid)


# ---------------------------------------------------------------------- 3. squatting
def test_a_squatter_with_stats_only_loses_the_lease_and_others_hear_busy():
    """Before: RESET once, then STATS every 0.5 s held the plant forever, and the campaign saw
    only 'no answer to RESET'. After: STATS renews nothing; until the lease ends a newcomer
    is told BUSY (owner since, lease ends in)."""
    srv, clock = make_server(lease=2.0)
    srv.handle(P.pack_reset(0, 1), EVIL)
    assert srv.peer == EVIL
    clock.advance(0.5)
    srv.handle(P.pack_reset(0, 2), OWNER)
    busy = [p for p in answers(srv, OWNER) if isinstance(p, P.BusyPacket)]
    assert len(busy) == 1 and busy[0].nonce == 2
    assert busy[0].owner_for_s == pytest.approx(0.5) and busy[0].lease_left_s == pytest.approx(1.5)
    assert busy[0].message().startswith("busy (owner since 0.5 s ago, lease ends in 1.5 s")
    for _ in range(4):  # the squatter's STATS every 0.5 s
        srv.handle(P.pack_stats_request(3), EVIL)
        clock.advance(0.5)
    clock.advance(0.01)
    srv.handle(P.pack_reset(0, 4), OWNER)
    assert srv.peer == OWNER and srv.counts["takeovers"] == 1
    pkt = [p for p in answers(srv, OWNER) if isinstance(p, P.SensorPacket)]
    assert pkt and pkt[-1].nonce == 4 and pkt[-1].tick == 0


def test_a_busy_plant_is_a_one_line_exit_5(tmp_path):
    """The campaign against an owned plant: one line naming the owner's lease, exit 5."""
    from click.testing import CliRunner

    from support import served

    from hil.cli.main import main

    with served(tmp_path, "--mode", "lockstep", "--lease-s", "30") as srv:
        host, port = srv.address[len("udp://"):].rsplit(":", 1)
        squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        squat.sendto(P.pack_reset(0, 1), (host, int(port)))
        squat.settimeout(5.0)
        assert isinstance(P.decode(squat.recv(2048), layout=BEAM), P.SensorPacket)
        res = CliRunner().invoke(main, ["campaign", "--trials", "1", "--plant", srv.address,
                                        "--out", str(tmp_path / "run"), "--no-figures"])
        squat.close()
        srv.stop()
    lines = res.output.strip().splitlines()
    assert res.exit_code == 5, res.output
    assert len(lines) == 1 and "busy (owner since" in lines[0] and "lease ends in" in lines[0]
    assert not (tmp_path / "run").exists()  # refused before the run folder is created


# ---------------------------------------------------------------------- 4. the coil's heat
def _saturating_cycles(srv, addr, cycles, ticks, ch=None, clock=None, pause=0.0):
    at_limit = 0
    for c in range(cycles):
        srv.handle(P.pack_reset(c, 100 + c, ch=ch), addr)
        for i in range(ticks):
            srv.handle(P.pack_command(srv.epoch, i, [20.0, -20.0, 0.0], ch), addr)
        pk = [p for p in answers(srv, addr, ch) if isinstance(p, P.SensorPacket) and p.tick > 0]
        at_limit += sum(abs(p.currents[0]) == 1.5 for p in pk)
        if clock is not None:
            clock.advance(pause)
    return at_limit


def test_the_rest_loop_cannot_run_the_coil_at_its_limit():
    """Before: ten cycles of RESET + 103 saturating ticks gave 1,020 of 1,030 ticks at the
    current limit (99 %). After: the I2t account belongs to the coil: the duty is what its
    model allows (first cycle: the 102-tick limit; then heat +10 per driven tick, -1 per other)."""
    srv, clock = make_server()
    n = _saturating_cycles(srv, OWNER, 10, 103)
    cool, limit = srv.config.cooling, srv.heat.limit
    # 102 ticks of the first cycle, then at most (cooling ticks per driven tick) one driven tick in every cooling + 1
    assert n <= 102 + (9 * 103) / (cool + 1) + 9
    assert n < 0.2 * 1030
    assert srv.counts["heat_trips"] >= 9 and srv.heat.value > limit - 103
    # a reconnect (another session) or a takeover does not cool it either
    srv.handle(P.pack_release(srv.epoch, 1), OWNER)
    assert _saturating_cycles(srv, EVIL, 1, 103) <= 103 / (cool + 1) + 1
    # wall-clock time does: a second of rest (1024 ticks) cools the coil completely
    clock.advance(1.0)
    srv.handle(P.pack_release(srv.epoch, 1), EVIL)
    assert _saturating_cycles(srv, OWNER, 1, 103) == 102


# ---------------------------------------------------------------------- 7. real-time rules on a controlled clock
def _rt_tick(srv, clock, addr=None, command=None):
    """One realtime tick: begin (SENSOR out), the command (if any) inside the window, end."""
    srv.begin_tick()
    if command is not None:
        srv.handle(P.pack_command(srv.epoch, srv.tick, command), addr)
    srv.end_tick()
    clock.advance(1 / 1024)


def test_a_cleared_plant_holds_zero_until_a_new_command_on_a_controlled_clock():
    """Realtime: a watchdog trip, then a CLEAR: the dead client's current is never
    re-applied; zero flows until a new command arrives, then the new command."""
    srv, clock = make_server("realtime", watchdog=0.05)
    stale, new = (0.006, -0.006, 0.003), (0.004, 0.004, 0.0)
    srv.handle(P.pack_reset(0, 1), OWNER)
    srv._restart = False
    for _ in range(50):
        _rt_tick(srv, clock, OWNER, stale)
    for _ in range(60):  # silence: 60 ticks > 50 ms
        _rt_tick(srv, clock)
    assert srv.trip and srv.trip["cause"] == "watchdog"
    clock.advance(0.15)
    srv.handle(P.pack_reset(0, 2, options=P.RESET_CLEAR_FAULTS_ONLY), OWNER)
    srv.out.clear()
    for _ in range(3):
        _rt_tick(srv, clock)
    for _ in range(20):
        _rt_tick(srv, clock, OWNER, new)
    _rt_tick(srv, clock)
    pk = [p for p in answers(srv, OWNER) if isinstance(p, P.SensorPacket)]
    # the reading of tick i + 1 carries the current of tick i: ticks 0..2 zero, then the new command
    assert all(p.currents == (0.0, 0.0, 0.0) for p in pk[1:4])
    assert all(p.status & P.Status.COMMAND_MISSING for p in pk[1:4])
    assert all(p.currents == new for p in pk[4:24])
    assert not any(p.status & P.TRIP_MASK for p in pk) and srv.counts["clears"] == 1


def test_clear_spam_cannot_keep_current_flowing_on_a_controlled_clock():
    """CLEAR every 5 ms for 1.1 s while commanding the limit: clears are rate-limited (0.1 s),
    the coil's heat survives them, the third trip locks the machine out."""
    M = 40
    srv, clock = make_server(max_sat=M)
    srv.handle(P.pack_reset(0, 1), OWNER)
    seen = []
    tick = 0
    for step in range(220):  # 1.1 s of 5 ms steps, 5 ticks each
        if seen and seen[-1].status & P.TRIP_MASK:
            srv.handle(P.pack_reset(0, 1, options=P.RESET_CLEAR_FAULTS_ONLY), OWNER)
            srv.handle(P.pack_reset(0, 2, options=P.RESET_CLEAR_FAULTS_ONLY), EVIL)
        answers(srv, OWNER)
        for _ in range(5):
            srv.handle(P.pack_command(srv.epoch, tick, [20.0, -20.0, 0.0]), OWNER)
            tick += 1
            seen += [p for p in answers(srv, OWNER) if isinstance(p, P.SensorPacket)]
        clock.advance(0.005)  # lockstep: 5 ticks per 5 ms of wall time
    stats = srv.stats()
    driven = [p for p in seen if p.currents != (0.0, 0.0, 0.0)]
    assert [p.tick for p in seen] == list(range(1, len(seen) + 1))
    assert stats["faults"]["overcurrent"] == 3 and stats["locked_out"] and stats["packets"]["lockouts"] == 1
    assert stats["packets"]["clears"] == 2 and stats["packets"]["heat_trips"] == 2
    assert stats["drops"]["rate_limited"] > 0 and stats["drops"]["locked_out"] > 0
    assert stats["packets"]["foreign_clears"] > 0
    assert len(driven) <= M + 2 * (len(seen) // srv.config.cooling + 1)
    assert len(driven) < 0.2 * len(seen)


# ---------------------------------------------------------------------- 8. minor
def test_hold_of_zero_ticks_is_refused_and_stats_do_not_amplify():
    """Before: HOLD n=0 was applied as a COMMAND, and any loopback sender got 1.9 kB of
    statistics for 16 bytes. After: n must be 1..max_hold_ticks (the layout's); a stranger's small request gets at most
    a 32-byte BUSY or a small JSON answer; the full statistics cost a padded request."""
    srv, clock = make_server()
    srv.handle(P.pack_stats_request(1), EVIL)  # nobody owns the plant: a small answer
    (small,) = answers(srv, EVIL)
    assert small.stats.get("public") and "config" not in small.stats
    assert len(P.pack_stats_reply(0, 0, 1, small.stats)) <= 8 * 16
    srv.handle(P.pack_reset(0, 1), OWNER)
    answers(srv, OWNER)
    srv.handle(P.pack_hold(srv.epoch, 0, 0, [0.1, 0.0, 0.0]), OWNER)
    assert srv.drops["bad_hold"] == 1 and srv.tick == 0 and answers(srv, OWNER) == []
    srv.handle(P.pack_hold(srv.epoch, 0, BEAM.max_hold + 1, [0.1, 0.0, 0.0]), OWNER)
    assert srv.drops["bad_hold"] == 2 and srv.tick == 0
    for padded in (False, True):  # the plant is owned: BUSY, whatever the request's size
        srv.handle(P.pack_stats_request(2, padded=padded), EVIL)
        (busy,) = [d for d, a in srv.out if a == EVIL]
        assert len(busy) == 32 and isinstance(P.decode(busy, layout=BEAM), P.BusyPacket)
        srv.out.clear()
    srv.handle(P.pack_release(srv.epoch, 3), OWNER)
    srv.handle(P.pack_stats_request(3, padded=True), EVIL)  # free: padded requests get the full statistics
    (full,) = [d for d, a in srv.out if a == EVIL]
    assert len(full) <= 3 * P.STATS_PADDED and "config" in P.decode(full, layout=BEAM).stats


def test_secret_files_readable_by_others_are_refused(tmp_path):
    from hil.net.secret import SecretFileError, read_secret_file

    f = tmp_path / "secret"
    f.write_bytes(SECRET + b"\n")
    for mode in (0o644, 0o666, 0o640, 0o604):
        f.chmod(mode)
        with pytest.raises(SecretFileError, match=f"group or others.*mode {mode:04o}"):
            read_secret_file(f)
    f.chmod(0o600)
    assert read_secret_file(f) == SECRET
    f.chmod(0o400)
    assert read_secret_file(f) == SECRET


def test_lease_rules_on_a_controlled_clock():
    clock = Clock()
    lease = S.Lease(round(2e9), clock)
    assert not lease.live() and not lease.acquire("a")
    clock.advance(1.5)
    lease.renew("b")  # not the owner: nothing
    clock.advance(0.6)
    assert not lease.live() and lease.check(clock())
    assert lease.acquire("b")  # a takeover
    assert lease.busy() == (0.0, 2.0)
    np.testing.assert_allclose(lease.busy(clock() + round(0.5e9)), (0.5, 1.5))


def test_watchdog_zeroes_the_actuators_when_the_client_goes_silent_on_a_controlled_clock():
    """Realtime, 40 ms watchdog: the amplifier holds the last command (ZOH, flagged missing)
    until the first tick whose silence exceeds 40 ms (41 ticks after the last command),
    then drives zero; a RESET from rest clears the trip."""
    srv, clock = make_server("realtime", watchdog=0.04)
    srv.handle(P.pack_reset(0, 1), OWNER)
    srv._restart = False
    for _ in range(100):
        _rt_tick(srv, clock, OWNER, [0.003, 0.003, 0.0])
    last_cmd = srv.last_applied
    for _ in range(80):
        _rt_tick(srv, clock)
    pk = [p for p in answers(srv, OWNER) if isinstance(p, P.SensorPacket)]
    trip = srv.trip
    assert trip["cause"] == "watchdog" and trip["tick"] - last_cmd == 41 and "watchdog" in trip["reason"]
    assert all(p.currents == (0.003, 0.003, 0.0) for p in pk[1:101])
    for p in pk[101:]:
        if p.tick <= trip["tick"]:
            assert p.currents == (0.003, 0.003, 0.0) and p.status & P.Status.COMMAND_MISSING
            assert not p.status & P.Status.WATCHDOG
        else:
            assert p.status & P.Status.WATCHDOG and p.currents == (0.0, 0.0, 0.0)
    srv.handle(P.pack_reset(0, 2), OWNER)
    assert srv.trip is None and srv.core.fault is None


def test_the_realtime_loop_paces_ticks_to_the_clock(monkeypatch):
    """The scheduler on a controlled clock: one tick per 1/1024 s at its deadline, a tick that
    overruns its deadline is counted and flagged, a long stall re-anchors instead of a burst."""
    from hil.net import scheduler

    srv, clock = make_server("realtime")
    stall = {500: 0.2, 700: 0.0015}  # at these ticks time jumps (a descheduled process)

    def no_packets(s, timeout_s):  # nothing arrives; the time of the wait passes
        clock.advance(max(timeout_s, 1e-7))
        jump = stall.pop(s.core.tick_index, None) if s.open else None
        if jump:
            clock.advance(jump)

    monkeypatch.setattr(scheduler, "service", no_packets)
    monkeypatch.setattr(scheduler, "_set_timer_slack", lambda: None)
    t_end = clock() + 10**9
    scheduler.run_realtime(srv, t_end)
    st = srv.stats_rec
    # the 0.2 s stall: tick 500 overruns, tick 501 re-anchors (no burst of 200 catch-up ticks); the
    # 1.5 ms stall: ticks 700 and 701 overrun (a late tick runs late, none is skipped), 702 is in time
    assert st.resyncs == 1 and st.missed_deadlines == 3
    assert 819 <= st.rt_ticks <= 820  # (1 s - 0.2 s) * 1024, the re-anchored schedule starting within a tick
    assert st.jit_n == st.rt_ticks and 1_000_000 < st.jit_max < 1_500_000


# ---------------------------------------------------------------------- issue 30 item 5: the HELLO flood
def test_a_hello_flood_cannot_evict_a_connecting_client_s_pending_session():
    """Before: every HELLO evicted the oldest of 8 sessions, a connecting client's included, so 20k
    HELLO/s kept a new owner out (0/5). After: pending sessions are bounded per source address and in
    all, evicted by inactivity; a flood from other addresses churns its own entries. A client whose
    HELLO came before 10,000 foreign HELLOs (from one address, then from 100 addresses: 200 pending
    sessions, within the table's bound of 256) still completes its handshake and becomes the owner.
    (More flooding addresses than the table holds evict the least recently active: a client then has
    ``max_pending`` foreign HELLOs' time, 12.8 ms at 20k HELLO/s, to answer its CHALLENGE.)"""
    srv, clock = make_server(secret=SECRET)
    me = ("127.0.0.1", 40100)
    cn = S.fresh_nonce()
    srv.handle(P.pack_hello(cn), me)
    (chal,) = answers(srv, me)
    for i in range(5000):  # one flooder
        clock.advance(50e-6)  # 20k HELLO/s
        srv.handle(P.pack_hello(S.fresh_nonce()), EVIL)
    for i in range(5000):  # then 100 flooder addresses, 50 HELLOs each
        clock.advance(50e-6)
        srv.handle(P.pack_hello(S.fresh_nonce()), ("127.0.0.1", 50000 + i % 100))
    srv.out.clear()
    t = srv.sessions
    assert len(t.pending) <= t.max_pending and all(len(v) <= t.per_address for v in t._by_addr.values())
    assert chal.sid in t.pending and t.evicted_pending > 0
    # the single flooder is stopped at its address's rate (1 HELLO/s, burst 3) before any work
    assert srv.drops["hello_rate"] >= 5000 - 3 - 1 and srv.counts["handshakes"] < 5000 + 5000
    c2s, s2c = S.session_keys(SECRET, cn, chal.sn, chal.sid, chal.peer)
    ch = S.Channel(chal.sid, c2s, s2c)
    srv.handle(P.pack_reset(0, 7, ch=ch), me)
    (pkt,) = answers(srv, me, ch)
    assert isinstance(pkt, P.SensorPacket) and pkt.nonce == 7 and srv.peer == me
    assert chal.sid in t.established and chal.sid not in t.pending


def test_pending_sessions_are_evicted_by_inactivity_and_session_ids_never_collide():
    """The table's rules on a clock the test controls: an address keeps at most ``per_address``
    pending sessions (its own least recently active goes); a full table drops its least recently
    active; a retransmitted HELLO makes its session active again; an id already held is never given
    twice (the random source forced to collide)."""
    clock = Clock()
    draws = iter([5, 5, 0, 5, 6, 7, 8, 9, 10, 11])
    t = S.SessionTable(clock, per_address=2, max_pending=3, random_sid=lambda: next(draws))
    a, b, c = ("h", 1), ("h", 2), ("h", 3)
    p1 = t.add_pending(b"1" * 16, b"s", "p", a)
    clock.advance(1)
    p2 = t.add_pending(b"2" * 16, b"s", "p", a)
    assert (p1.sid, p2.sid) == (5, 6) and t.collisions == 3  # 5 again, 0 and 5: redrawn
    clock.advance(1)
    assert t.add_pending(b"1" * 16, b"s", "p", a) is p1  # retransmitted: p1 is now the more recent
    clock.advance(1)
    p3 = t.add_pending(b"3" * 16, b"s", "p", a)  # a at its limit: its least recently active (p2) goes
    assert set(t.pending) == {p1.sid, p3.sid}
    clock.advance(1)
    q = t.add_pending(b"4" * 16, b"s", "p", b)
    clock.advance(1)
    r = t.add_pending(b"5" * 16, b"s", "p", c)  # full (3): the least recently active of all (p1) goes
    assert set(t.pending) == {p3.sid, q.sid, r.sid} and t.evicted_pending == 2
    ch = S.Channel(q.sid, b"k", b"k", b)
    t.establish(ch, owner_sid=None)
    assert t.channel(q.sid) is ch and q.sid not in t.pending
    with pytest.raises(ValueError, match="per_address must be an integer >= 1; got per_address=0"):
        S.SessionTable(clock, per_address=0)
