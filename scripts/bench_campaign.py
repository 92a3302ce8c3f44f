#!/usr/bin/env python3
"""Campaign figures for the notes: the structure / differentiator / quantization matrix on
the emulator, and the campaign's wall time with and without Rerun streaming.

Usage: ``python scripts/bench_campaign.py [--trials 20] [--repeats 3] [--out runs/bench] [--json]``

* matrix: final-trial RMS e[k] and e(t) per axis for {diagonal, full} x {multirate} and
  {full} x {backward, multirate}, each with 1 um sensor quantization and without;
* Rerun: median wall time of the default campaign with ``--rerun off`` and with
  ``--rerun save=...`` (the same code path as spawn/connect, without a viewer), and the
  streaming time as a fraction of the physics (emulator) time, from the campaign's own
  timers.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

from hil.campaign.learn import run_campaign
from hil.campaign.figures import compare_figure
from hil.campaign.scenario import resolve_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("runs/bench"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    configs = [("diagonal", "multirate"), ("full", "multirate"), ("full", "backward")]
    matrix = []
    dirs, labels = [], []
    for q in (1e-6, 0.0):
        for st, diff in configs:
            name = f"{st}_{diff}_{'q1um' if q else 'noq'}"
            sc = resolve_scenario(None, {"trials": args.trials, "structure": st, "differentiator": diff,
                                         "sensor.quantization": q})
            s = run_campaign(sc, args.out / name, figures=False)
            last = s["trials"][-1]
            matrix.append({"run": name, "structure": st, "differentiator": diff, "quantization": q,
                           "status": s["status"], "rms_ek": last["rms_ek"], "rms_et": last["rms_et"]})
            dirs.append(args.out / name)
            labels.append(name)
    fig = compare_figure(dirs, labels, args.out / "compare.png")
    walls = {"off": [], "save": []}
    fractions = []
    for rep in range(args.repeats):
        for mode in ("off", "save"):
            d = args.out / f"rerun_{mode}_{rep}"
            t0 = time.perf_counter()
            s = run_campaign(resolve_scenario(None, {"trials": args.trials}), d, figures=False,
                             rerun="off" if mode == "off" else f"save={d / 'campaign.rrd'}")
            walls[mode].append(time.perf_counter() - t0)
            if mode == "save":
                fractions.append(s["timing"]["rerun_s"] / s["timing"]["physics_s"])
    res = {
        "matrix": matrix,
        "figure": str(fig),
        "wall_s_median": {k: statistics.median(v) for k, v in walls.items()},
        "rerun_over_physics_median": statistics.median(fractions),
        "trials": args.trials,
    }
    m = {(r["structure"], r["differentiator"], r["quantization"]): r for r in matrix}
    for q in (1e-6, 0.0):
        d, f, b = m[("diagonal", "multirate", q)], m[("full", "multirate", q)], m[("full", "backward", q)]
        res[f"ratios_q{q:g}"] = {
            "rz_diagonal_over_full_et": d["rms_et"]["rz"] / f["rms_et"]["rz"],
            "y_backward_over_multirate_et": b["rms_et"]["y"] / f["rms_et"]["y"],
        }
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{'run':28s} {'e[k] y':>10} {'e(t) y':>10} {'e[k] rz':>10} {'e(t) rz':>10}")
    for r in matrix:
        print(f"{r['run']:28s} {r['rms_ek']['y']:10.3e} {r['rms_et']['y']:10.3e} "
              f"{r['rms_ek']['rz']:10.3e} {r['rms_et']['rz']:10.3e}")
    for q in (1e-6, 0.0):
        print(f"quantization {q:g}: {res[f'ratios_q{q:g}']}")
    print(f"campaign wall time (median of {args.repeats}, {args.trials} trials): "
          f"rerun off {res['wall_s_median']['off']:.2f} s, rerun save {res['wall_s_median']['save']:.2f} s; "
          f"streaming / physics time = {100 * res['rerun_over_physics_median']:.1f} %")
    print(f"wrote {fig}")


if __name__ == "__main__":
    main()
