"""The served plant's coil protection at exactly the limit (issue 30, item 1), and in lockstep on the
plant's own time (issue 28): the same trips however fast or slow the client is.

The server runs in process on a clock the test controls: packets go in through
:meth:`PlantServer.handle`, the answers are collected instead of sent.
"""

from __future__ import annotations

import math


from hil.net import protocol as P
from hil.net import session as S
from hil.net.server import PlantServer, ServerConfig
from hil.plant.core import PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import SafetyLimits

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents
HOLD = 16  # ticks per HOLD block (within every served machine's max_hold_ticks)

SECRET = b"0123456789abcdef-coil-secret"
OWNER = ("127.0.0.1", 40011)
LIMIT = 1.5


class Clock:
    """A wall clock the test advances (ns)."""

    def __init__(self) -> None:
        self.t = 10**12

    def __call__(self) -> int:
        return self.t

    def advance(self, s: float) -> None:
        self.t += round(s * 1e9)


def make_server(mode="lockstep", secret=None, **cfg):
    clock = Clock()
    core = PlantCore(sensor=SensorModel.ideal(), actuator=ActuatorModel(), safety=SafetyLimits(stroke=1.0))
    srv = PlantServer(core, ServerConfig(mode=mode, port=0, secret=secret, **cfg), clock=clock)
    srv.out = []
    srv._send = lambda data, addr: srv.out.append((data, addr))
    return srv, clock


def decoded(srv, ch=None):
    got = [P.decode(d, ch, BEAM) for d, _ in srv.out]
    srv.out.clear()
    return got


def open_session(srv, addr):
    """The v2 handshake through ``srv.handle``: the client's channel."""
    cn = S.fresh_nonce()
    srv.handle(P.pack_hello(cn), addr)
    (data, _), = srv.out
    srv.out.clear()
    chal = P.decode_challenge(data, S.handshake_key(SECRET))
    c2s, s2c = S.session_keys(SECRET, cn, chal.sn, chal.sid, chal.peer)
    return S.Channel(chal.sid, c2s, s2c)


def test_a_lockstep_client_at_exactly_the_limit_for_20_s_trips():
    """The issue's reproduction: with the secret, all three coils at exactly 1.5 A for 20 s of plant
    time (20,480 ticks, in HOLD blocks). Before: no trip, heat 0. Now: OVERCURRENT at tick 102, the
    tick where ``nextafter(1.5, inf)`` trips, and the coil's account holds the heat."""
    trips = {}
    for c in (LIMIT, math.nextafter(LIMIT, math.inf)):
        srv, _ = make_server(secret=SECRET)
        ch = open_session(srv, OWNER)
        srv.handle(P.pack_reset(0, 1, ch=ch), OWNER)
        peak = 0.0
        for b in range(20480 // HOLD):
            srv.handle(P.pack_hold(srv.epoch, b * HOLD, HOLD, [c, c, c], ch), OWNER)
            peak = max(peak, srv.heat.value)
        answers = decoded(srv, ch)
        assert srv.core.tick_index == 20480
        ((kind, tick),) = {(f.kind, f.tick) for f in srv.core.faults}
        assert answers[-1].status & P.Status.OVERCURRENT
        # the 102 ticks at the limit heated the coil (+10 each); the tripped ticks after cool it
        assert peak >= 10 * 102 - HOLD
        trips[c] = (kind, tick)
    assert trips[LIMIT] == trips[math.nextafter(LIMIT, math.inf)] == ("overcurrent", 102)


def _per_command(c):
    srv, _ = make_server()
    srv.handle(P.pack_reset(0, 1), OWNER)
    for i in range(103):
        srv.handle(P.pack_command(srv.epoch, i, [0.0, -c, 0.0]), OWNER)
    pk = [p for p in decoded(srv) if isinstance(p, P.SensorPacket) and p.tick > 0]
    limited = sum(bool(p.status & P.Status.CURRENT_LIMITED) for p in pk)
    return limited, [(f.kind, f.tick) for f in srv.core.faults], srv.heat.value


def test_current_limited_the_trip_and_the_heat_at_the_limit_are_those_of_a_clipped_current():
    """One COMMAND per tick on one coil: exactly at the limit reads as clipped (one float step
    beyond it); one float step below it is an ordinary current."""
    at, above, below = (_per_command(c) for c in (LIMIT, math.nextafter(LIMIT, math.inf),
                                                   math.nextafter(LIMIT, 0.0)))
    assert at == above and at[0] >= 102 and at[1] == [("overcurrent", 102)] and at[2] > 0
    assert below == (0, [], 0.0)


def _cycles(srv, clock, pause_per_packet):
    """RESET + 103 commands at the limit, then 40 at rest, five times; the clock advances by
    ``pause_per_packet`` seconds before each packet (a fast or a slow client). The trips seen."""
    seen = []
    for cycle in range(5):
        clock.advance(pause_per_packet)
        srv.handle(P.pack_reset(cycle, 100 + cycle), OWNER)
        for i in range(143):
            clock.advance(pause_per_packet)
            srv.handle(P.pack_command(srv.epoch, i, [LIMIT, -LIMIT, 0.0] if i < 103 else [0.0] * 3), OWNER)
        pk = [p for p in decoded(srv) if isinstance(p, P.SensorPacket)]
        seen.append(([p.status for p in pk], [(f.kind, f.tick) for f in srv.core.faults]))
    return seen, srv.counts["heat_trips"], srv.heat.value


def test_lockstep_trips_are_the_same_for_a_fast_and_a_deliberately_slow_client():
    """In lockstep the coil cools with the plant's simulated time (its ticks), not the wall clock:
    a client that waits a second before every packet (long enough to cool a coil completely on
    the wall clock) gets the same trips, heat trips and status words as one at a microsecond."""
    fast = _cycles(*make_server(), 1e-6)
    slow = _cycles(*make_server(), 1.0)
    assert fast == slow
    assert fast[1] >= 3  # the account trips in the later cycles: the scenario exercises it


def test_realtime_still_cools_with_wall_clock_time():
    srv, clock = make_server("realtime")
    srv.heat.add(50, 0)
    before = srv.heat.value
    clock.advance(0.01)  # about 10 tick lengths with no tick
    srv.heat.cool_wall(0)
    assert before - 11 < srv.heat.value < before - 9
