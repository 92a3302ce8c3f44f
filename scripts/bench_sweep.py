#!/usr/bin/env python3
"""Sweep speed: a sweep over its campaigns' physics, 2 workers over 1, 1000 campaigns, a 64-core estimate.

Usage: ``python scripts/bench_sweep.py [--points 8] [--trials 20] [--repeats 2] [--out runs/bench_sweep]
[--transfer shared|dask] [--write-docs | --docs-dir DIR] [--small] [--json OUT]``

On the default campaign (the paper's section 6.2: 20 trials of 2 s), ``--points`` points
differing only in the noise seed:

* in process: the campaigns one by one with :func:`hil.campaign.learn.run_campaign` (wall
  and physics time from the campaign's own timers, the run-folder sink's time from its
  summary);
* a sweep with 1 worker and one with 2 workers (``LocalCluster``, ``threads_per_worker=1``),
  ``--repeats`` times, interleaved (1, 2, then 2, 1, ...): the cluster start and the wall
  time from the first submission to the last row; the physics of every campaign from its row;
* the control: the same campaigns in 1 and in 2 plain Python processes started together
  (no Dask): what the machine's cores give in parallel by themselves at this load.

Printed, each next to its target (issue 34) and with the 1-minute load around it, medians
over the repeats: the 1-worker sweep over its campaigns' physics (target <= 5 %, split into
the time inside the campaigns -- set-up, run-folder writes, learning -- and the dispatch);
the throughput of 2 workers over 1 (target >= 1.9x on two idle cores); 1000 default
campaigns with the 2-worker sweep over their physics (measured alone, on one worker)
divided by the 2 cores (target <= 1.15x); and an estimate for a 64-core Dask cluster from
the measured per-task costs. The table is printed, and with ``--write-docs`` written to
``docs/generated/sweep-speed.md`` (``--docs-dir DIR``: into DIR; :func:`_docgen.write_fragment`).
Nothing is asserted: on a loaded machine the ratios say what the load left, and the table
says the load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _docgen import markdown_table, write_fragment  # noqa: E402

from hil.campaign.learn import run_campaign  # noqa: E402
from hil.sweep import ResultsTable, parse_spec, run_sweep  # noqa: E402

#: The targets of issue 34.
TARGET_OVERHEAD = 0.05
TARGET_SPEEDUP = 1.9
TARGET_1000 = 1.15
TASKS, CLUSTER_CORES = 1000, 64


def _load() -> float:
    return round(os.getloadavg()[0], 1)


def _sinks_s(run_dir: Path) -> float:
    """The run-folder sink's time of a finished campaign (its summary's timing)."""
    return float(json.loads((run_dir / "summary.json").read_text())["timing"].get("sinks_s") or 0.0)


def _sweep(spec, out: Path, workers: int, transfer: str) -> dict:
    load0 = _load()
    s = run_sweep(spec, out, workers=workers, progress=False, figure=False, transfer=transfer)
    rows = ResultsTable.read(out / "results.csv")
    if s["failed"] or len(rows) != len(spec):
        raise SystemExit(f"bench_sweep: the {workers}-worker sweep must complete every point; got {s['by_status']}")
    physics = [float(r["physics_s"]) for r in rows]
    walls = [float(r["wall_s"]) for r in rows]
    sinks = [_sinks_s(out / r["run_dir"]) for r in rows]
    wall = s["session"]["points_wall_s"]
    return {"workers": workers, "cluster_start_s": s["session"]["cluster_start_s"], "points_wall_s": wall,
            "campaigns_per_s": len(rows) / wall, "physics_s_sum": sum(physics),
            "physics_s_median": statistics.median(physics), "campaign_wall_s_median": statistics.median(walls),
            "overhead": wall * workers / sum(physics) - 1,
            "in_campaign_overhead": sum(walls) / sum(physics) - 1,  # set-up, run folder, learning, on the worker
            "trial_writes_share": sum(sinks) / sum(walls),  # the run-folder sink, of the campaigns' wall
            "dispatch_s_per_task": max(0.0, wall * workers - sum(walls)) / len(rows),  # Dask, the table, idle
            "dispatch_overhead": wall * workers / sum(walls) - 1,
            "load": [load0, _load()]}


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
    chunks = [list(range(k, points, procs)) for k in range(procs)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                         os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    load0 = _load()
    t0 = time.perf_counter()
    ps = [subprocess.Popen([sys.executable, "-c", _CONTROL, str(out / f"proc{k}"), ",".join(map(str, c)),
                            str(trials)], stdout=subprocess.PIPE, text=True, env=env)
          for k, c in enumerate(chunks) if c]
    rows = [r for p in ps for r in json.loads(p.communicate()[0])]
    wall = time.perf_counter() - t0  # includes each process's imports (once)
    return {"processes": procs, "wall_s": wall, "physics_s_median": statistics.median(r["physics_s"] for r in rows),
            "campaign_wall_s_median": statistics.median(r["wall_s"] for r in rows),
            "physics_s_sum": sum(r["physics_s"] for r in rows), "load": [load0, _load()]}


def _in_process(spec, out: Path) -> dict:
    # one campaign first, untimed: the process's one-off costs (lazy imports, the design
    # cache) are not a campaign's (a sweep's workers pay them at their start, WarmUp)
    run_campaign({"trials": 1}, out / "warm-up", figures=False)
    load0, walls, physics, sinks = _load(), [], [], []
    for p in spec.points():
        t0 = time.perf_counter()
        s = run_campaign(p.scenario, out / f"p{p.index}", figures=False)
        walls.append(time.perf_counter() - t0)
        physics.append(s["timing"]["physics_s"])
        sinks.append(s["timing"].get("sinks_s") or 0.0)
    return {"wall_s_median": statistics.median(walls), "physics_s_median": statistics.median(physics),
            "overhead": sum(walls) / sum(physics) - 1, "trial_writes_share": sum(sinks) / sum(walls),
            "load": [load0, _load()]}


def _med(xs: list[float]) -> float:
    return statistics.median(xs)


def summarise(res: dict) -> dict:
    """The ratios of issue 34 from the measured phases (medians over the repeats)."""
    ones, twos = res["sweep_1_worker"], res["sweep_2_workers"]
    speedups = [b["campaigns_per_s"] / a["campaigns_per_s"] for a, b in zip(ones, twos)]
    points = res["points"]
    # 1000 campaigns on the 2 workers, against their physics alone (1 worker) divided by the 2 cores
    t1000 = [b["cluster_start_s"] + TASKS * b["points_wall_s"] / points for b in twos]
    phys_alone = _med([a["physics_s_median"] for a in ones])
    ideal = TASKS * phys_alone / 2
    ratios_1000 = [t / ideal for t in t1000]
    # 64 cores: ceil(1000 / 64) rounds of one task each per worker, a task costing its campaign's
    # wall on a worker alone plus the measured dispatch per task, plus the cluster start measured here
    task_s = _med([a["campaign_wall_s_median"] + a["dispatch_s_per_task"] for a in ones])
    rounds = math.ceil(TASKS / CLUSTER_CORES)
    start = _med([b["cluster_start_s"] for b in twos])
    c1, c2 = res["control_plain_processes"]["one"], res["control_plain_processes"]["two"]
    return {
        "overhead_1_worker": _med([a["overhead"] for a in ones]),
        "overhead_1_worker_runs": [a["overhead"] for a in ones],
        "in_campaign_overhead": _med([a["in_campaign_overhead"] for a in ones]),
        "dispatch_overhead": _med([a["dispatch_overhead"] for a in ones]),
        "trial_writes_share": _med([a["trial_writes_share"] for a in ones]),
        "throughput_2_over_1": _med(speedups), "throughput_2_over_1_runs": speedups,
        "control_2_over_1": (c1["wall_s"] / c2["wall_s"]) if c2["wall_s"] else None,
        "physics_s_alone_median": phys_alone,
        "t1000_s": _med(t1000), "t1000_physics_over_cores_s": ideal,
        "ratio_1000": _med(ratios_1000), "ratio_1000_runs": ratios_1000,
        "cluster64_s": start + rounds * task_s,
        "cluster64_assumptions": (f"{rounds} rounds of a {task_s:.2f} s task (a campaign's wall on a worker alone "
                                  f"+ the measured dispatch per task) on 64 workers of this machine's per-core "
                                  f"speed, each on its own core; plus {start:.1f} s of cluster start (measured "
                                  "here for 2 workers; a 64-worker start is not measured)"),
        "load_sweeps": [ld for r in (*ones, *twos) for ld in r["load"]],
    }


def _verdict(value: float, target: float, above: bool) -> str:
    ok = value >= target if above else value <= target
    return "met" if ok else "missed"


def table(res: dict, s: dict) -> str:
    """The Markdown table: each ratio, its target, the load."""
    ones, twos = res["sweep_1_worker"], res["sweep_2_workers"]
    ld = lambda rs: ", ".join(f"{a:g}->{b:g}" for r in rs for a, b in [r["load"]])  # noqa: E731
    ip = res["in_process"]
    c = res["control_plain_processes"]
    rows = [
        ["a sweep over its campaigns' physics, 1 worker",
         f"{s['overhead_1_worker']:+.1%} (in the campaigns {s['in_campaign_overhead']:+.1%}, dispatch "
         f"{s['dispatch_overhead']:+.1%}; trial writes {s['trial_writes_share']:.1%} of the campaigns' wall)",
         f"<= {TARGET_OVERHEAD:.0%}: {_verdict(s['overhead_1_worker'], TARGET_OVERHEAD, False)}", ld(ones)],
        ["throughput, 2 workers over 1", f"{s['throughput_2_over_1']:.2f}x",
         f">= {TARGET_SPEEDUP}x on 2 idle cores: {_verdict(s['throughput_2_over_1'], TARGET_SPEEDUP, True)}",
         ld(twos)],
        ["control: 2 plain processes over 1 (no Dask)",
         "n/a" if s["control_2_over_1"] is None else f"{s['control_2_over_1']:.2f}x", "(what the cores gave)",
         ld([c["one"], c["two"]])],
        [f"{TASKS} default campaigns, 2 workers, over their physics alone / 2 cores",
         f"{s['ratio_1000']:.2f}x ({s['t1000_s'] / 60:.1f} min against {s['t1000_physics_over_cores_s'] / 60:.1f} min)",
         f"<= {TARGET_1000}x: {_verdict(s['ratio_1000'], TARGET_1000, False)}", ld(twos)],
        [f"{TASKS} default campaigns on a {CLUSTER_CORES}-core Dask cluster (estimate)",
         f"{s['cluster64_s'] / 60:.1f} min", "(from the per-task costs)", s["cluster64_assumptions"]],
        ["a campaign in process over its physics", f"{ip['overhead']:+.1%} (trial writes "
         f"{ip['trial_writes_share']:.1%} of its wall)", "", ld([ip])],
        ["a default campaign's physics (median, 1 worker)", f"{s['physics_s_alone_median']:.2f} s", "", ld(ones)],
    ]
    head = (f"{res['points']} default campaigns of {res['trials']} trials per phase, {res['repeats']} interleaved "
            f"repeat(s), transfer {res['transfer']}, {res['cpus']} CPUs; ratios are medians over the repeats; "
            "the load is the 1-minute load average before->after each phase.\n\n")
    return head + markdown_table(["quantity", "measured", "target (issue 34)", "load"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8, help="campaigns per phase (>= 2)")
    ap.add_argument("--trials", type=int, default=20, help="trials per campaign (>= 1)")
    ap.add_argument("--repeats", type=int, default=2, help="interleaved repeats of the two sweeps (>= 1)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_sweep"))
    ap.add_argument("--transfer", choices=["shared", "dask"], default="shared",
                    help="how the sweeps' points reach the sweep folder (hil sweep --transfer)")
    ap.add_argument("--write-docs", action="store_true", help="write docs/generated/sweep-speed.md")
    ap.add_argument("--docs-dir", default=None, help="write sweep-speed.md into this folder instead")
    ap.add_argument("--small", action="store_true", help="2 points of 1 trial, 1 repeat (the suite's mode)")
    ap.add_argument("--json", type=Path, default=None, help="also write the measurements to this file")
    args = ap.parse_args(argv)
    if args.small:
        args.points, args.trials, args.repeats = 2, 1, 1
    if args.points < 2 or args.trials < 1 or args.repeats < 1:
        ap.error(f"--points must be >= 2 (one per worker), --trials >= 1 and --repeats >= 1; got --points "
                 f"{args.points}, --trials {args.trials}, --repeats {args.repeats}")
    if args.out.exists():
        shutil.rmtree(args.out)
    spec = parse_spec({"sweep": {"name": "bench"}, "base": {"trials": args.trials},
                       "grid": {"seed": {"range": [0, args.points]}}})
    res: dict = {"points": args.points, "trials": args.trials, "repeats": args.repeats, "cpus": os.cpu_count(),
                 "transfer": args.transfer, "sweep_1_worker": [], "sweep_2_workers": []}
    res["in_process"] = _in_process(spec, args.out / "in_process")
    for k in range(args.repeats):
        for w in ((1, 2) if k % 2 == 0 else (2, 1)):
            key = "sweep_1_worker" if w == 1 else "sweep_2_workers"
            res[key].append(_sweep(spec, args.out / f"sweep{w}_{k}", w, args.transfer))
    res["control_plain_processes"] = {"one": _plain_processes(args.out / "control1", args.points, args.trials, 1),
                                      "two": _plain_processes(args.out / "control2", args.points, args.trials, 2)}
    s = res["summary"] = summarise(res)
    body = table(res, s)
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2))
    print(body)
    if args.write_docs or args.docs_dir is not None:
        print(f"\n(written to {write_fragment('sweep-speed', body, docs_dir=args.docs_dir)})")
    return 0


class _Parser(argparse.ArgumentParser):
    """A mistake in the arguments is one line and exit status 2, before anything runs."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"bench_sweep.py: error: {message}\n")


if __name__ == "__main__":
    raise SystemExit(main())
