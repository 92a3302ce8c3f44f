#!/usr/bin/env python3
"""Where a lockstep exchange of the served plant goes, without the network (wall clock).

A lockstep :class:`hil.net.server.PlantServer` is fed its own packets in process (its sends
captured, no socket traffic): one trial of ``--samples`` controller periods, interleaved
over ``--repeats`` rounds,

* ``hold``: one HOLD of 8 ticks per period through :meth:`PlantServer.handle` (decode, the
  session checks, :meth:`PlantCore.hold`, the SENSOR_BLOCK's rows and packing);
* ``tick``: one COMMAND per tick through :meth:`PlantServer.handle` (8 per period);
* ``advance 8`` / ``advance 1``: the plant core's physics, amplifier and safety alone
  (:meth:`PlantCore.advance`, no tape read), for the same ticks.

The differences are the server's own Python per exchange. Together with the round trips
that ``scripts/bench_server.py`` measures they give the costs behind its HOLD-vs-per-tick
speed-up: a HOLD period costs the 8 ticks of physics plus one exchange, a per-tick period 8
exchanges.

Usage: ``python scripts/bench_server_breakdown.py [--samples 256] [--repeats 7] [--json] [--small]
[--write-docs | --docs-dir DIR]``

``--write-docs`` writes the table into ``docs/generated/bench-server-breakdown.md`` (``--docs-dir
DIR``: into DIR); ``--small`` is ``--samples 32 --repeats 1`` (the tests).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil

import argparse
import json
import statistics
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import add_docs_options, docs_target, load_text, markdown_table, write_fragment  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=256, help="controller periods per trial (8 ticks each)")
    ap.add_argument("--repeats", type=int, default=7, help="interleaved rounds (median)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--small", action="store_true", help="--samples 32 --repeats 1 (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args()
    if args.small:
        args.samples, args.repeats = 32, 1
    write, docs_dir = docs_target(ap, args)
    load0 = load_text()
    if not 1 <= args.samples <= 100_000:
        ap.error(f"--samples must be an integer in 1..100000; got {args.samples}")
    if args.repeats < 1:
        ap.error(f"--repeats must be an integer >= 1; got {args.repeats}")

    from hil.net import protocol as P
    from hil.loop.emulator import BeamEmulator
    from hil.net.server import PlantServer, ServerConfig

    srv = PlantServer(config=ServerConfig(mode="lockstep", port=0))
    sent: list[bytes] = []
    srv._send = lambda data, addr: sent.append(data)  # no network: the answers are captured
    addr = ("127.0.0.1", 40000)
    core = BeamEmulator().core  # the same machine, driven directly (open-ended, as the server's)
    F, S = 8, args.samples
    cur = [0.01, 0.0, -0.01]
    nonce = [0]

    def start() -> int:
        sent.clear()
        nonce[0] += 1  # a new RESET (the same nonce would be answered as a retransmission)
        srv.handle(P.pack_reset(0, nonce[0]), addr)
        pkt = P.decode(sent[-1], layout=srv.layout)
        if not isinstance(pkt, P.SensorPacket) or pkt.tick != 0:
            raise RuntimeError(f"the server did not start a trial: {pkt!r}")
        return pkt.epoch

    def hold() -> float:
        ep = start()
        t0 = time.perf_counter()
        for k in range(S):
            srv.handle(P.pack_hold(ep, k * F, F, cur), addr)
        return time.perf_counter() - t0

    def tick() -> float:
        ep = start()
        t0 = time.perf_counter()
        for i in range(S * F):
            srv.handle(P.pack_command(ep, i, cur), addr)
        return time.perf_counter() - t0

    def advance(n: int) -> float:
        core.start(0)
        t0 = time.perf_counter()
        for _ in range(S * F // n):
            core.advance(cur, n)
        return time.perf_counter() - t0

    runs = {"hold": hold, "tick": tick, "advance 8": lambda: advance(8), "advance 1": lambda: advance(1)}
    for f in runs.values():  # warm-up
        f()
    walls: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, f in runs.items():
            walls[k].append(f())
    us = {k: 1e6 * statistics.median(v) / S for k, v in walls.items()}  # per controller period
    dropped = {k: v for k, v in srv.drops.items() if v}
    if dropped or srv.counts["holds_applied"] != S * (args.repeats + 1) or any(srv.faults.values()):
        raise RuntimeError(f"the benchmark trials did not run as intended: drops {dropped}, "
                           f"holds {srv.counts['holds_applied']}, faults {srv.faults}")
    res = {
        "samples": S, "repeats": args.repeats, "us_per_period": us,
        "server_python_us_per_hold": us["hold"] - us["advance 8"],
        "server_python_us_per_tick_exchange": (us["tick"] - us["advance 1"]) / F,
    }
    if write:
        what = {"hold": "one HOLD of 8 ticks through `PlantServer.handle`",
                "tick": "8 COMMANDs (one per tick) through `PlantServer.handle`",
                "advance 8": "the plant core alone, `advance` of 8 ticks",
                "advance 1": "the plant core alone, 8 x `advance` of 1 tick"}
        body = (f"A lockstep `PlantServer` fed its own packets in process (no network), {args.samples} controller "
                f"periods per trial, medians of {args.repeats} interleaved rounds (1-min load {load0} at the start, "
                f"{load_text()} at the end):\n\n"
                + markdown_table(["per controller period (8 ticks)", "wall [us]"],
                                 [[what[k], f"{v:.1f}"] for k, v in us.items()])
                + f"\n\nThe server's own Python: {res['server_python_us_per_hold']:.1f} us per HOLD, "
                f"{res['server_python_us_per_tick_exchange']:.1f} us per per-tick exchange.")
        write_fragment("bench-server-breakdown", body, docs_dir=docs_dir)
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"per controller period (8 ticks), median of {args.repeats}:")
    for k, v in us.items():
        print(f"  {k:10s} {v:7.1f} us")
    print(f"server Python: {res['server_python_us_per_hold']:.1f} us per HOLD, "
          f"{res['server_python_us_per_tick_exchange']:.1f} us per per-tick exchange")


if __name__ == "__main__":
    main()
