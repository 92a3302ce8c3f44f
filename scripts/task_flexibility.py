#!/usr/bin/env python
"""Task flexibility on the linear model or the emulator: learn on one reference, apply to others.

Learners: the basis-function ILC of the paper (full structure (58), multirate ZOH), the
classic lifted ILC on a free signal f, and ILC with rational basis functions (first-order
denominators). Each learns for ``--trials`` trials on "A: y 1 mm" (the section-6
reference); theta is then reused on the other references with the basis recomputed,
while the lifted f is reused as is (it has no meaning off its reference).

Usage::

    .venv/bin/python scripts/task_flexibility.py [--plant linear|emulator] [--trials 10] [--json out.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's sdff

import argparse
import json
import time


def main(argv=None) -> int:
    from sdff.flexibility import task_flexibility
    from sdff.paper.beam_flexibility import linear_beam_case

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--plant", choices=["linear", "emulator"], default="linear",
                    help="the section-6 linear model, or the MuJoCo emulator (1 um quantisation)")
    ap.add_argument("--profile", choices=["ideal", "experiment"], default="ideal",
                    help="the emulator's realism profile (with --plant emulator)")
    ap.add_argument("--json", dest="json_path", default=None)
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error("--trials must be >= 1")
    if args.plant == "emulator":
        from hil.campaign.task_flexibility import emulator_case

        case = emulator_case(profile=args.profile)
    else:
        case = linear_beam_case()
    t0 = time.perf_counter()
    table = task_flexibility(case["make_runner"], case["references"], case["learners"],
                             learn_on=case["learn_on"], trials=args.trials, axis_names=case["axis_names"])
    print(table.format())
    print(f"({time.perf_counter() - t0:.1f} s)")
    if args.json_path:
        with open(args.json_path, "w") as fh:
            json.dump(table.as_dict(), fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
