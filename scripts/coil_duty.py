"""The duty cycle the coil's I^2t account allows a loop of RESET + saturating trials, measured.

A lockstep served plant (:class:`hil.net.server.PlantServer`, in process: packets go in through
``handle``, answers are collected) is driven by a client that repeats RESET + ``--ticks`` COMMANDs
with one coil at a given current: exactly at the amplifier's limit, one float step above and
below it, and far beyond it. Per current the script reports the share of ticks driven at the
limit over the cycles after the first (the coil hot), the account's trips, and the trip of the
first cycle; the bound of the account's model is ``1 / (cooling + 1)``
(:class:`hil.plant.safety.CoilHeat`). Lockstep counts plant time only, so the numbers do not
depend on this machine's speed. The table goes to ``docs/generated/coil-duty.md``::

    python scripts/coil_duty.py [--cycles 40] [--docs-dir DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))


def duty(current: float, cycles: int, ticks: int) -> dict:
    """Run ``cycles`` x (RESET + ``ticks`` COMMANDs of ``current`` on coil 1) on a fresh lockstep plant."""
    from hil.net import protocol as P
    from hil.net.server import PlantServer, ServerConfig
    from hil.plant.core import PlantCore
    from hil.plant.io import ActuatorModel, SensorModel
    from hil.plant.safety import SafetyLimits

    core = PlantCore(sensor=SensorModel.ideal(), actuator=ActuatorModel(), safety=SafetyLimits(stroke=1.0))
    srv = PlantServer(core, ServerConfig(mode="lockstep", port=0), clock=lambda: 0)
    out: list[bytes] = []
    srv._send = lambda data, addr: out.append(data)
    addr, lim = ("127.0.0.1", 40999), core.actuator.current_limit
    at_limit, first_trip = [], None
    try:
        for c in range(cycles):
            srv.handle(P.pack_reset(c, 1 + c), addr)
            for i in range(ticks):
                srv.handle(P.pack_command(srv.epoch, i, [current, 0.0, 0.0]), addr)
            pk = [P.decode(d, layout=P.Layout(core.n_sensors, core.n_actuators)) for d in out]
            out.clear()
            at_limit.append(sum(abs(p.currents[0]) >= lim for p in pk if isinstance(p, P.SensorPacket) and p.tick > 0))
            if c == 0:
                first_trip = next(((f.kind, f.tick) for f in core.faults), None)
    finally:
        srv.close()
    hot = at_limit[1:]
    return {"current": current, "first_trip": first_trip, "hot_duty": sum(hot) / (len(hot) * ticks) if hot else math.nan,
            "heat_trips": srv.counts["heat_trips"], "cooling": srv.config.cooling,
            "max_saturated_ticks": core.actuator.max_saturated_ticks}


def table(rows: list[dict], cycles: int, ticks: int) -> str:
    from _docgen import markdown_table

    lim = 1.5
    names = {lim: "exactly the limit, 1.5 A", math.nextafter(lim, math.inf): "one float step above",
             math.nextafter(lim, 0.0): "one float step below", 20.0: "far beyond, 20 A"}
    body = markdown_table(
        ["command (coil 1)", "first cycle's trip", f"ticks at the limit, cycles 2-{cycles}", "I2t trips"],
        [[names.get(r["current"], f"{r['current']!r} A"),
          "none" if r["first_trip"] is None else f"{r['first_trip'][0]} at tick {r['first_trip'][1]}",
          f"{r['hot_duty']:.1%}", r["heat_trips"]] for r in rows])
    r = rows[0]
    return (f"A lockstep client repeats RESET + {ticks} COMMANDs at one coil, {cycles} times (plant time only, so "
            f"the figures do not depend on the machine's speed). The account's model bounds the share of ticks at "
            f"the limit of a hot coil by 1 / (cooling + 1) = {1 / (r['cooling'] + 1):.1%} (cooling "
            f"{r['cooling']}, max_saturated_ticks {r['max_saturated_ticks']}).\n\n" + body)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=40, help="RESET + saturating cycles per current (>= 2)")
    p.add_argument("--ticks", type=int, default=103, help="COMMANDs per cycle (>= 1)")
    p.add_argument("--docs-dir", default=None, help="where the fragment goes (default docs/generated)")
    a = p.parse_args(argv)
    if a.cycles < 2:
        p.error(f"--cycles must be >= 2; got {a.cycles}")
    if a.ticks < 1:
        p.error(f"--ticks must be >= 1; got {a.ticks}")
    lim = 1.5
    rows = [duty(c, a.cycles, a.ticks) for c in (lim, math.nextafter(lim, math.inf), math.nextafter(lim, 0.0), 20.0)]
    from _docgen import write_fragment

    print(f"wrote {write_fragment('coil-duty', table(rows, a.cycles, a.ticks), docs_dir=a.docs_dir)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
