#!/usr/bin/env python3
"""Sweep speed: per-campaign overhead over the physics, 1 vs 2 workers, extrapolation to 1000 campaigns.

Usage: ``python scripts/bench_sweep.py [--points 8] [--trials 20] [--out runs/bench_sweep] [--json]``

All in one run, on the default campaign (the paper's section 6.2: 20 trials of 2 s),
``--points`` points differing only in the noise seed:

* in process: the campaigns one by one with :func:`hil.campaign.learn.run_campaign` (wall and
  physics time from the campaign's own timers);
* the control: the same campaigns in 1 and in 2 plain Python processes started together
  (no Dask), for the machine's own parallel efficiency (a campaign's physics alone and
  with a second campaign beside it);
* a sweep with 1 worker and one with 2 workers (``LocalCluster``, ``threads_per_worker=1``):
  the cluster start (processes, imports, warm-up) and the wall time from the first
  submission to the last row; the physics time of every campaign from its row.

Reported: ``overhead = points wall / sum(physics) - 1`` of the 1-worker sweep (the target
is <= 10 %: set-up, run-folder writes, Dask, the table), the throughput ratio 2 workers / 1
worker (target >= 1.8 on 2 idle cores), the load average around every phase (the machine
may be shared), and the extrapolated wall time of 1000 default campaigns here (2 workers)
and on a 64-core machine (64 workers, at the 1-worker rate per core times the measured
2-worker parallel efficiency; the scheduler's cost per task, ~1 ms, is far below a
campaign's ~1.5 s).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import time
from pathlib import Path

from hil.campaign.learn import run_campaign
from hil.sweep import ResultsTable, parse_spec, run_sweep


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _sweep(spec, out: Path, workers: int, transfer: str = "shared") -> dict:
    load0 = _load()
    s = run_sweep(spec, out, workers=workers, progress=False, figure=False, transfer=transfer)
    rows = ResultsTable.read(out / "results.csv")
    assert s["failed"] == 0 and len(rows) == len(spec), s
    physics = [float(r["physics_s"]) for r in rows]
    walls = [float(r["wall_s"]) for r in rows]
    wall = s["session"]["points_wall_s"]
    return {"workers": workers, "cluster_start_s": s["session"]["cluster_start_s"], "points_wall_s": wall,
            "campaigns_per_s": len(rows) / wall, "physics_s_sum": sum(physics),
            "physics_s_median": statistics.median(physics),
            "campaign_wall_s_median": statistics.median(walls),
            "in_campaign_overhead": sum(walls) / sum(physics) - 1,  # set-up, run folder, learning, on the worker
            "dispatch_overhead": wall * workers / sum(walls) - 1,  # Dask, the table, idle workers
            "loadavg_before": load0, "loadavg_after": _load()}


_CONTROL = """
import json, sys, time
from pathlib import Path
from hil.campaign.learn import run_campaign
from hil.campaign.scenario import resolve_scenario
out, seeds, trials = Path(sys.argv[1]), [int(x) for x in sys.argv[2].split(",")], int(sys.argv[3])
res = []
for s in seeds:
    t0 = time.perf_counter()
    summ = run_campaign(resolve_scenario(None, {"trials": trials, "seed": s}), out / f"p{s}", figures=False)
    res.append({"wall_s": time.perf_counter() - t0, "physics_s": summ["timing"]["physics_s"]})
print(json.dumps(res))
"""


def _plain_processes(out: Path, points: int, trials: int, procs: int) -> dict:
    """The control: ``points`` campaigns split over ``procs`` plain Python processes started
    together (no Dask): what this machine's cores give in parallel by themselves."""
    import subprocess
    import sys

    chunks = [list(range(k, points, procs)) for k in range(procs)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]),
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    ps = [subprocess.Popen([sys.executable, "-c", _CONTROL, str(out / f"proc{k}"), ",".join(map(str, c)),
                            str(trials)], stdout=subprocess.PIPE, text=True, env=env)
          for k, c in enumerate(chunks) if c]
    rows = [r for p in ps for r in json.loads(p.communicate()[0])]
    wall = time.perf_counter() - t0  # includes each process's imports (once)
    return {"processes": procs, "wall_s": wall, "physics_s_median": statistics.median(r["physics_s"] for r in rows),
            "campaign_wall_s_median": statistics.median(r["wall_s"] for r in rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8, help="campaigns per phase")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("runs/bench_sweep"))
    ap.add_argument("--transfer", choices=["shared", "dask"], default="shared",
                    help="how the sweeps' points reach the sweep folder (hil sweep --transfer)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.points < 2 or args.trials < 1:
        ap.error(f"--points must be >= 2 (one per worker) and --trials >= 1; got --points {args.points}, "
                 f"--trials {args.trials}")
    if args.out.exists():
        shutil.rmtree(args.out)
    spec = parse_spec({"sweep": {"name": "bench"}, "base": {"trials": args.trials},
                       "grid": {"seed": {"range": [0, args.points]}}})
    res: dict = {"points": args.points, "trials": args.trials, "cpus": os.cpu_count()}
    load0, walls, physics = _load(), [], []
    for p in spec.points():
        t0 = time.perf_counter()
        s = run_campaign(p.scenario, args.out / "in_process" / f"p{p.index}", figures=False)
        walls.append(time.perf_counter() - t0)
        physics.append(s["timing"]["physics_s"])
    res["in_process"] = {"wall_s_median": statistics.median(walls), "physics_s_median": statistics.median(physics),
                         "overhead": sum(walls) / sum(physics) - 1, "loadavg_before": load0, "loadavg_after": _load()}
    res["transfer"] = args.transfer
    one = res["sweep_1_worker"] = _sweep(spec, args.out / "sweep1", 1, args.transfer)
    two = res["sweep_2_workers"] = _sweep(spec, args.out / "sweep2", 2, args.transfer)
    c1 = _plain_processes(args.out / "control1", args.points, args.trials, 1)
    c2 = _plain_processes(args.out / "control2", args.points, args.trials, 2)
    res["control_plain_processes"] = {
        "one": c1, "two": c2,
        "physics_slowdown_in_parallel": c2["physics_s_median"] / c1["physics_s_median"],
        "campaign_slowdown_in_parallel": c2["campaign_wall_s_median"] / c1["campaign_wall_s_median"],
        "note": "the same campaigns in 1 and in 2 plain processes (no Dask): the machine's own parallel efficiency"}
    res["overhead_1_worker"] = one["points_wall_s"] / one["physics_s_sum"] - 1
    res["throughput_2_over_1"] = two["campaigns_per_s"] / one["campaigns_per_s"]
    eff = min(1.0, res["throughput_2_over_1"] / 2)
    res["extrapolated_1000_s"] = {
        "this_machine_2_workers": two["cluster_start_s"] + 1000 / two["campaigns_per_s"],
        "this_machine_plain_2_processes": 1000 * c2["wall_s"] / args.points,
        "64_cores": one["cluster_start_s"] + 1000 / (64 * one["campaigns_per_s"] * eff),
        "64_cores_ideal": one["cluster_start_s"] + 1000 / (64 * one["campaigns_per_s"]),
        "assumptions": "64 workers of this machine's per-core speed at the measured 2-worker parallel efficiency "
                       f"({eff:.2f}); ideal: efficiency 1; plus one cluster start",
    }
    if args.json:
        print(json.dumps(res, indent=2))
        return
    ip = res["in_process"]
    print(f"in process : campaign wall {ip['wall_s_median']:.3f} s, physics {ip['physics_s_median']:.3f} s "
          f"(overhead {ip['overhead']:+.1%}); load {ip['loadavg_before']} -> {ip['loadavg_after']}")
    for r in (one, two):
        print(f"sweep {r['workers']} w  : cluster start {r['cluster_start_s']:.1f} s, {args.points} campaigns in "
              f"{r['points_wall_s']:.2f} s ({r['campaigns_per_s']:.3f}/s), physics median {r['physics_s_median']:.3f} s;"
              f" load {r['loadavg_before']} -> {r['loadavg_after']}")
    print(f"overhead of the sweep (1 worker) over the physics: {res['overhead_1_worker']:+.1%} (target <= 10 %): "
          f"in the campaign {one['in_campaign_overhead']:+.1%}, dispatch {one['dispatch_overhead']:+.1%}")
    print(f"throughput 2 workers / 1 worker: {res['throughput_2_over_1']:.2f}x (target >= 1.8x on 2 idle cores)")
    c = res["control_plain_processes"]
    print(f"control, plain processes (no Dask): a campaign's physics {c['one']['physics_s_median']:.3f} s alone, "
          f"{c['two']['physics_s_median']:.3f} s with a second one beside it ({c['physics_slowdown_in_parallel']:.2f}x; "
          f"campaign wall {c['campaign_slowdown_in_parallel']:.2f}x)")
    e = res["extrapolated_1000_s"]
    print(f"1000 default campaigns here: {e['this_machine_2_workers'] / 60:.1f} min with the sweep (2 workers, "
          f"transfer {args.transfer}), {e['this_machine_plain_2_processes'] / 60:.1f} min in 2 plain processes "
          f"(the control); {e['64_cores'] / 60:.1f} min on 64 cores ({e['64_cores_ideal'] / 60:.1f} min ideal)")


if __name__ == "__main__":
    main()
