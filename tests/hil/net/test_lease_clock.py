"""The served plant's lease on a clock the test controls: an owner that goes silent loses the plant
after ``lease`` seconds, the expiry is counted once, and another sender takes over."""

from __future__ import annotations

from hil.net import protocol as P
from hil.net.server import PlantServer, ServerConfig
from hil.plant.core import PlantCore
from hil.plant.io import SensorModel

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents

OWNER, OTHER = ("127.0.0.1", 40021), ("127.0.0.1", 40022)


class Clock:
    def __init__(self) -> None:
        self.t = 10**12

    def __call__(self) -> int:
        return self.t

    def advance(self, s: float) -> None:
        self.t += round(s * 1e9)


def test_a_silent_owner_loses_the_lease_after_it_and_the_expiry_is_counted_once():
    clock = Clock()
    srv = PlantServer(PlantCore(sensor=SensorModel.ideal()), ServerConfig(mode="lockstep", port=0, lease=0.5),
                      clock=clock)
    sent = []
    srv._send = lambda data, addr: sent.append((P.decode(data, layout=BEAM), addr))
    try:
        srv.handle(P.pack_reset(0, 1), OWNER)
        clock.advance(0.49)
        srv._check_lease(clock())  # what the lockstep loop does after each service
        srv.handle(P.pack_reset(1, 2), OTHER)
        assert isinstance(sent[-1][0], P.BusyPacket) and srv.lease.owner[0] == OWNER
        clock.advance(0.02)  # 0.51 s after the owner's last control traffic
        srv._check_lease(clock())
        srv._check_lease(clock())
        assert srv.counts["leases_expired"] == 1
        srv.handle(P.pack_reset(1, 3), OTHER)
        got = sent[-1][0]
        assert isinstance(got, P.SensorPacket) and got.nonce == 3 and srv.lease.owner[0] == OTHER
        assert srv.counts["takeovers"] == 1
    finally:
        srv.close()
