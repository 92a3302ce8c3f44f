#!/usr/bin/env python3
"""Per machine, the rate it can serve: tick, physics cost per tick and margin of every machine folder.

For every machine of the library (``hil/models/*/machine.toml``; ``--machine NAME|DIR`` for
others) this builds the plant core as ``hil serve`` runs it (the ideal profile, default sensor
and amplifier), times it with the server's own start-up measurement
(:func:`hil.net.realtime.measure_physics`: bursts of :meth:`PlantCore.tick` with zero current,
the fastest burst's cost per tick) ``--repeats`` times, and reports the fastest of the repeats
(the physics' own cost, which a real-time class gives it) with the median of the repeats (what
the load of the moment left): the tick, the physics cost per tick, the margin (tick period /
the fastest cost) and whether the server
serves the machine in real time at the default least margin (``--min-margin`` of ``hil serve``)
or refuses it (lockstep only). The machine is shared: the load is printed with the table.

Writes the doc fragment ``machine-margins`` (scripts/_docgen.py) into ``--docs-dir`` (default
docs/generated); ``--smoke`` measures less (the suite's mode).

Usage: ``python scripts/bench_margins.py [--repeats 5] [--machine NAME|DIR ...] [--smoke]
[--docs-dir DIR] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this tree's hil, not an installed one
sys.path.insert(0, str(ROOT / "scripts"))


def library() -> list[str]:
    """The machine folders of the library, by name."""
    from hil.model.machine import MODELS_DIR

    return sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())


def measure(name: str, repeats: int, bursts: int) -> dict:
    """The margin of one machine (the fastest of ``repeats`` start-up measurements)."""
    from hil.net.realtime import DEFAULT_MIN_MARGIN, PhysicsCost, check_margin, measure_physics
    from hil.plant.core import PlantCore

    core = PlantCore(machine=name)
    costs = [measure_physics(core, bursts=bursts) for _ in range(repeats)]
    fastest = [c.per_tick_s for c in costs]
    cost = min(fastest)
    m = check_margin(PhysicsCost(costs[0].machine, costs[0].tick_s, costs[0].ticks, (cost,)),
                     DEFAULT_MIN_MARGIN, refuse=False)
    return {"machine": core.machine.name, "tick_s": core.tick_s, "substeps": core.substeps,
            "actuators": core.n_actuators, "sensors": core.n_sensors,
            "cost_s": cost, "cost_median_s": statistics.median(fastest), "margin": m.margin,
            "min_margin": DEFAULT_MIN_MARGIN, "serves_realtime": m.ok}


def table(rows: list[dict], command: str) -> str:
    from _docgen import markdown_table

    body = markdown_table(
        ["machine", "tick", "physics steps per tick", "physics cost per tick (median of the repeats)", "margin",
         f"real time at --min-margin {rows[0]['min_margin']:g}" if rows else "real time"],
        [[f"`{r['machine']}`", f"{1 / r['tick_s']:g} Hz ({r['tick_s'] * 1e6:.1f} us)", r["substeps"],
          f"{r['cost_s'] * 1e6:.1f} us ({r['cost_median_s'] * 1e6:.1f})",
          f"{r['margin']:.2f}x", "served" if r["serves_realtime"] else "refused (lockstep only)"] for r in rows])
    from hil.net.realtime import MarginRefused, PhysicsCost, check_margin

    refusals = []
    for r in rows:
        if not r["serves_realtime"]:
            try:
                check_margin(PhysicsCost(r["machine"], r["tick_s"], 8, (r["cost_s"],)), r["min_margin"])
            except MarginRefused as exc:
                refusals.append(f"Error: {exc}")
    text = body + (f"\n\nCommand: `{command}` (the fastest of the repeats of the server's start-up measurement; "
                   "the margin is the tick over it).")
    if refusals:
        text += ("\n\nWhat `hil serve` answers for the refused machines, with these costs:\n\n```text\n"
                 + "\n".join(refusals) + "\n```")
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="start-up measurements per machine (median) [5]")
    ap.add_argument("--machine", action="append", default=None, help="a machine name or folder (repeatable) "
                                                                     "[every machine of the library]")
    ap.add_argument("--smoke", action="store_true", help="one short measurement per machine (the suite's mode)")
    ap.add_argument("--docs-dir", default=None, help="where the fragment goes [docs/generated]")
    ap.add_argument("--json", default=None, help="write the numbers here")
    args = ap.parse_args(argv)
    if not 1 <= args.repeats <= 1000:
        ap.error(f"--repeats must be in 1..1000; got {args.repeats}")
    repeats, bursts = (1, 5) if args.smoke else (args.repeats, 40)
    from hil.model.machine import MachineError
    from _docgen import write_fragment

    names = args.machine or library()
    rows = []
    for name in names:
        try:
            rows.append(measure(name, repeats, bursts))
        except (MachineError, ValueError) as exc:
            ap.error(f"--machine {name}: {exc}")
        r = rows[-1]
        print(f"{r['machine']:20s} {1 / r['tick_s']:8g} Hz  physics {r['cost_s'] * 1e6:8.1f} us/tick  "
              f"margin {r['margin']:6.2f}x  {'served' if r['serves_realtime'] else 'refused'}", file=sys.stderr)
    command = "python scripts/bench_margins.py" + ("" if args.repeats == 5 else f" --repeats {args.repeats}")
    write_fragment("machine-margins", table(rows, command), docs_dir=args.docs_dir)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
