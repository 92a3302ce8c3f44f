#!/usr/bin/env python3
"""Campaign figures for the notes: the structure / differentiator / quantization matrix on
the emulator, and the campaign's wall time with and without Rerun streaming.

Usage: ``python scripts/bench_campaign.py [--trials 20] [--repeats 3] [--out runs/bench] [--json]``
or ``python scripts/bench_campaign.py --startup [--repeats 5] [--before /work/main] [--json]``;
``--write-docs`` writes ``docs/generated/bench-campaign.md`` (the matrix) or, with ``--startup``,
``docs/generated/bench-startup.md``; ``--docs-dir DIR`` writes into DIR.

``--startup``: the default 20-trial campaign from the shell (``python -m hil.cli campaign``),
wall time over its own physics time (``summary.json`` ``timing.physics_s``), and the
run-folder writes (every ``RunFolder`` write method, timed in the campaign's process) as a
fraction of an in-process campaign's wall time; variants run interleaved, ``--repeats``
rounds, medians reported with the 1-min load. Variants: this tree with the design cached,
with figures, with the cache off (``HIL_CACHE_DIR=off``: what a cache miss costs), and,
with ``--before CHECKOUT``, another checkout (e.g. main before this work) run the same way.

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
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from hil.campaign.learn import run_campaign
from hil.campaign.figures import compare_figure
from hil.campaign.scenario import resolve_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import markdown_table, write_fragment  # noqa: E402


# a campaign in a child process: wall of the whole process (imports included) is measured by
# the parent; the child times run_campaign and every RunFolder write method it calls
_CHILD = """
import json, sys, time
t_start = time.perf_counter()
from hil.campaign import runfolder
spent = [0.0]
def timed(f):
    def g(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent[0] += time.perf_counter() - t0
    return g
for name in ("create", "write_trial", "write_trial_group", "append_record", "write_summary", "reset_records",
             "write_manifest", "write_scenario", "unlock"):
    if hasattr(runfolder.RunFolder, name):
        setattr(runfolder.RunFolder, name, timed(getattr(runfolder.RunFolder, name)))
from hil.campaign.learn import run_campaign
from hil.campaign.scenario import resolve_scenario
t0 = time.perf_counter()
s = run_campaign(resolve_scenario(None, {"trials": int(sys.argv[2])}), sys.argv[1], figures=False)
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "writes_s": spent[0], "physics_s": s["timing"]["physics_s"]}))
"""


def _load1() -> float:
    return round(os.getloadavg()[0], 2)


def _shell_run(tree: Path, out: Path, trials: int, figures: bool, cache: str | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    if cache is not None:
        env["HIL_CACHE_DIR"] = cache
    cmd = [sys.executable, "-m", "hil.cli", "campaign", "--trials", str(trials), "--out", str(out),
           "--figures" if figures else "--no-figures"]
    load = _load1()
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=tree, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    physics = json.loads((out / "summary.json").read_text())["timing"]["physics_s"]
    return {"wall_s": wall, "physics_s": physics, "ratio": wall / physics, "load1": load}


def _in_process(tree: Path, out: Path, trials: int, cache: str | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    if cache is not None:
        env["HIL_CACHE_DIR"] = cache
    load = _load1()
    r = json.loads(subprocess.run([sys.executable, "-c", _CHILD, str(out), str(trials)], env=env, cwd=tree,
                                  check=True, capture_output=True, text=True).stdout)
    return {**r, "writes_fraction": r["writes_s"] / r["wall_s"], "load1": load}


#: Issue 34's target for a campaign with figures: wall time within this factor of its physics.
FIGURES_TARGET = 2.5
#: Issue 34's target for the run-folder writes: at most this share of an in-process campaign's wall time.
WRITES_TARGET = 0.03


def _verdict(ok: bool) -> str:
    return "met" if ok else "not met"


def _figures_time(run: Path, repeats: int) -> dict:
    """Median wall time of :func:`hil.campaign.figures.campaign_figures` on a finished run, in a child."""
    code = ("import json, sys, time\nt0 = time.perf_counter()\nfrom hil.campaign.figures import campaign_figures, _plt\n"
            "_plt()\nimp = time.perf_counter() - t0\nts = []\n"
            f"for _ in range({repeats}):\n    t = time.perf_counter(); campaign_figures(sys.argv[1]); "
            "ts.append(time.perf_counter() - t)\nprint(json.dumps({'import_s': imp, 'render_s': ts}))")
    load = _load1()
    r = json.loads(subprocess.run([sys.executable, "-c", code, str(run)], check=True, capture_output=True,
                                  text=True).stdout)
    return {"import_s": r["import_s"], "render_s_median": statistics.median(r["render_s"]), "load1": load}


def startup(args: argparse.Namespace) -> None:
    """The ``--startup`` benchmark (module docstring)."""
    here = Path(__file__).resolve().parents[1]
    cache = str((args.out / "design_cache").resolve())
    variants = {"cached_no_figures": (here, False, cache), "cached_figures": (here, True, cache),
                "cache_off_no_figures": (here, False, "off")}
    if args.before is not None:
        variants["before_no_figures"] = (args.before.resolve(), False, None)
        variants["before_figures"] = (args.before.resolve(), True, None)
    _shell_run(here, args.out / "warm", args.trials, False, cache)  # fills the cache
    shell: dict[str, list] = {k: [] for k in variants}
    inproc: dict[str, list] = {k: [] for k in ("after", "before") if k == "after" or args.before is not None}
    for rep in range(args.repeats):
        for name, (tree, figures, c) in variants.items():
            shell[name].append(_shell_run(tree, args.out / f"{name}_{rep}", args.trials, figures, c))
        for name in inproc:
            tree, c = (here, cache) if name == "after" else (args.before.resolve(), None)
            inproc[name].append(_in_process(tree, args.out / f"inproc_{name}_{rep}", args.trials, c))
    med = statistics.median
    figs = _figures_time(args.out / "cached_figures_0", max(3, args.repeats))
    res = {"trials": args.trials, "repeats": args.repeats, "figures": figs, "figures_target": FIGURES_TARGET,
           "shell": {k: {"wall_s": med(r["wall_s"] for r in v), "physics_s": med(r["physics_s"] for r in v),
                         "wall_over_physics": med(r["ratio"] for r in v), "load1": [r["load1"] for r in v]}
                     for k, v in shell.items()},
           "in_process_writes": {k: {"wall_s": med(r["wall_s"] for r in v), "writes_s": med(r["writes_s"] for r in v),
                                     "writes_fraction": med(r["writes_fraction"] for r in v),
                                     "load1": [r["load1"] for r in v]} for k, v in inproc.items()}}
    # the figure process runs beside the trials: also over the physics of the same round's campaign without
    # figures (a figure process that slowed the trials would flatter wall / physics, never this ratio)
    res["figures_over_no_figures_physics"] = {
        p: med(a["wall_s"] / b["physics_s"] for a, b in zip(shell[f"{p}_figures"], shell[f"{p}_no_figures"]))
        for p in ("cached", "before") if f"{p}_figures" in shell and f"{p}_no_figures" in shell}
    _write_docs(args, "bench-startup", docs_startup(res))
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"default {args.trials}-trial campaign from the shell, medians of {args.repeats} interleaved rounds:")
    for k, v in res["shell"].items():
        target = ""
        if k.endswith("_figures") and not k.endswith("no_figures"):
            met = "met" if v["wall_over_physics"] <= FIGURES_TARGET else "not met"
            target = f" (target {FIGURES_TARGET:g}x: {met})"
        print(f"  {k:22s} wall {v['wall_s']:.2f} s, physics {v['physics_s']:.2f} s, wall/physics "
              f"{v['wall_over_physics']:.2f}x{target}; 1-min load {v['load1']}")
    for p, r in res["figures_over_no_figures_physics"].items():
        print(f"  {p}: with figures over the physics of the same round's campaign without figures: {r:.2f}x "
              f"(target {FIGURES_TARGET:g}x: {_verdict(r <= FIGURES_TARGET)})")
    f = res["figures"]
    print(f"  figures alone (campaign_figures on a finished run, in process): {f['render_s_median']:.2f} s median, "
          f"matplotlib import {f['import_s']:.2f} s; 1-min load {f['load1']}")
    for k, v in res["in_process_writes"].items():
        print(f"  run-folder writes, in process ({k}): {v['writes_s'] * 1e3:.1f} ms of {v['wall_s']:.2f} s "
              f"= {v['writes_fraction']:.1%} (target {WRITES_TARGET:.0%}: {_verdict(v['writes_fraction'] <= WRITES_TARGET)}); "
              f"1-min load {v['load1']}")


# ---------------------------------------------------------------------- docs (generated fragments)
_RUN_LABELS = {("diagonal", "multirate"): "diagonal structure (57), multirate ZOH",
               ("full", "multirate"): "full structure (58), multirate ZOH",
               ("full", "backward"): "full structure (58), backward"}


def docs_matrix(res: dict) -> str:
    """``bench-campaign.md``: the final-trial matrix and the two gains (the main mode's result)."""
    rows = [[_RUN_LABELS[r["structure"], r["differentiator"]],
             f"{r['quantization'] * 1e6:g} um quantization" if r["quantization"] else "ideal",
             f"{r['rms_et']['y']:.2g}", f"{r['rms_et']['rz']:.2g}"] for r in res["matrix"]]
    q1, q0 = res.get("ratios_q1e-06", {}), res.get("ratios_q0", {})
    text = markdown_table(["run", "sensor", "RMS e(t) y [m]", "RMS e(t) R_z [rad]"], rows)
    if q1 and q0:
        text += (f"\n\nInteraction compensation lowers the final R_z error "
                 f"{q1['rz_diagonal_over_full_et']:,.0f}x with 1 um quantization and "
                 f"{q0['rz_diagonal_over_full_et']:,.0f}x without; the multirate ZOH differentiator lowers the y "
                 f"error {q1['y_backward_over_multirate_et']:.2g}x with quantization and "
                 f"{q0['y_backward_over_multirate_et']:.2g}x without (final trial of {res['trials']}).")
    w = res.get("wall_s_median")
    if w:
        text += (f" Campaign wall time in process (median of the repeats, {res['trials']} trials): rerun off "
                 f"{w['off']:.2f} s, rerun save {w['save']:.2f} s; sinks {100 * res['rerun_over_physics_median']:.1f} "
                 f"% of the physics time (every sink: the Rerun stream and the run folder).")
    return text


def docs_startup(res: dict) -> str:
    """``bench-startup.md``: the shell campaign's wall time over its physics (the ``--startup`` result)."""
    def target(k: str, v: dict) -> str:
        if k.endswith("_figures") and not k.endswith("no_figures"):
            return f"<= {FIGURES_TARGET:g}x: {_verdict(v['wall_over_physics'] <= FIGURES_TARGET)}"
        return ""

    rows = [[k, f"{v['wall_s']:.2f}", f"{v['physics_s']:.2f}", f"{v['wall_over_physics']:.2f}x", target(k, v),
             ", ".join(f"{x:.1f}" for x in v["load1"])] for k, v in res["shell"].items()]
    text = (f"`hil campaign` from the shell, {res['trials']} trials, medians of {res['repeats']} interleaved "
            "rounds:\n\n" + markdown_table(["variant", "wall [s]", "physics [s]", "wall / physics",
                                              "target (issue 34)", "1-min load"], rows))
    for p, r in res.get("figures_over_no_figures_physics", {}).items():
        text += (f"\n\n`{p}`: with figures over the physics of the same round's campaign without figures (the "
                 f"figure process runs beside the trials; this ratio is not flattered by trials it slows): {r:.2f}x "
                 f"(target <= {FIGURES_TARGET:g}x: {_verdict(r <= FIGURES_TARGET)}).")
    f = res.get("figures")
    if f:
        text += (f" The figures alone, drawn again on a finished run in one process: {f['render_s_median']:.2f} s "
                 f"(matplotlib import {f['import_s']:.2f} s; load {f['load1']:.1f}).")
    for k, v in res["in_process_writes"].items():
        text += (f"\n\nRun-folder writes in process ({k}; every RunFolder write method and the wait for the last "
                 f"sync at unlock): {v['writes_s'] * 1e3:.1f} ms of {v['wall_s']:.2f} s ({v['writes_fraction']:.1%}; "
                 f"target <= {WRITES_TARGET:.0%}: {_verdict(v['writes_fraction'] <= WRITES_TARGET)}).")
    return text


def _write_docs(args: argparse.Namespace, name: str, body: str) -> None:
    if args.write_docs or args.docs_dir:
        write_fragment(name, body, docs_dir=args.docs_dir)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("runs/bench"))
    ap.add_argument("--startup", action="store_true", help="the start-up and run-folder-write benchmark only")
    ap.add_argument("--before", type=Path, default=None, help="with --startup: a checkout to compare against")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-docs", action="store_true", help="write the docs fragment (docs/generated)")
    ap.add_argument("--docs-dir", default=None, help="write the docs fragment into this folder")
    args = ap.parse_args()
    if args.trials < 1 or args.repeats < 1:
        ap.error(f"--trials and --repeats must be >= 1; got --trials {args.trials} --repeats {args.repeats}")
    if args.startup:
        if args.out.exists():
            shutil.rmtree(args.out)
        startup(args)
        return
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
                fractions.append(s["timing"]["sinks_s"] / s["timing"]["physics_s"])  # every sink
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
    _write_docs(args, "bench-campaign", docs_matrix(res))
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
