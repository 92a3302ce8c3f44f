#!/usr/bin/env python
"""The H-gantry's x_c question, measured: the sweep, the transfer trials, the figure and the table.

1. The sweep ``docs/sweeps/gantry_xc.toml`` on Dask (``hil.sweep.run_sweep``): a 10-trial campaign
   per structure (diagonal (57), full (58)) and carriage position x_c;
2. the transfer trials on the same cluster: the parameters each full-structure campaign learned
   (at x_train) used for one trial at every other x_test (``hil trial --theta-from RUN --param
   x_c=X``, i.e. :func:`hil.campaign.reuse.run_with_theta`);
3. ``gantry_xc.json`` (every number) in the sweep folder, the figure (default
   ``docs/img/gantry_xc.png``) and the tables of docs/machines.md on stdout.

Usage::

    python scripts/gantry_xc.py [--workers 2] [--out runs/sweeps/gantry_xc] [--figure docs/img/gantry_xc.png]
        [--write-docs | --docs-dir DIR] [--small] [--replot]

``--out`` of an earlier run resumes its sweep (points done are kept) and reruns the transfer trials.
``--write-docs`` writes the tables and the numbers docs/machines.md quotes into the fragment
``docs/generated/gantry-xc.md`` (``--docs-dir DIR``: into DIR, and the figure too unless
``--figure`` is given); ``--small`` runs 3 positions x 3 trials on one worker (the tests);
``--replot`` redraws the figure and rewrites the fragment from ``OUT/gantry_xc.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import sys

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's hil
sys.path.insert(0, str(ROOT / "scripts"))
from _docgen import add_docs_options, docs_target, write_fragment  # noqa: E402

AXES = ("y", "yaw")


def _transfer(run_dir: str, x_test: float, out: str) -> dict:
    """One trial with the parameters of ``run_dir`` at the carriage position ``x_test`` (a Dask task)."""
    import shutil

    from hil.campaign.reuse import run_with_theta

    shutil.rmtree(out, ignore_errors=True)
    res = run_with_theta(run_dir, plant={"x_c": x_test}, out=out)
    rec = res["trials"][0]
    return {"rms_ek": rec["rms_ek"], "rms_et_true": rec["rms_et_true"], "aborted": rec["aborted"]}


def _campaigns(sweep_dir: Path) -> list[dict]:
    """Per point: structure, x_c, RMS e[k] per trial and axis, the final theta, the run folder."""
    from hil.sweep.table import ResultsTable

    out = []
    for row in ResultsTable.read(sweep_dir / "results.csv"):
        if row["status"] != "completed":
            raise RuntimeError(f"point {row['point']} did not complete: {row['status']} {row['reason']}")
        run = sweep_dir / row["run_dir"]
        s = json.loads((run / "summary.json").read_text())
        out.append({"structure": row["structure"], "x_c": round(float(row["plant.x_c"]), 6), "run_dir": str(run),
                    "rms_ek": {a: [t["rms_ek"][a] for t in s["trials"]] for a in AXES},
                    "rms_et_true": {a: [t["rms_et_true"][a] for t in s["trials"]] for a in AXES},
                    "theta": s["trials"][-1]["theta"]})
    return sorted(out, key=lambda c: (c["structure"], c["x_c"]))


def _pos(v) -> np.ndarray:
    """Values for a log axis: zeros (the symmetric gantry's yaw at x_c = 0) left out."""
    v = np.asarray(v, dtype=float)
    return np.where(v > 0, v, np.nan)


def _figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    camps, tr = res["campaigns"], res["transfer"]
    xs = sorted({c["x_c"] for c in camps})
    get = {(c["structure"], c["x_c"]): c for c in camps}
    X = np.array(xs) * 1e3
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    cmap = plt.get_cmap("coolwarm")
    for i, a in enumerate(AXES):
        unit = "m" if a == "y" else "rad"
        for st, mk in (("diagonal", "s--"), ("full", "o-")):
            ax[0][i].semilogy(X, _pos([get[(st, x)]["rms_ek"][a][-1] for x in xs]), mk,
                              label=f"{st} ({'57' if st == 'diagonal' else '58'}), trial 9")
        ax[0][i].semilogy(X, _pos([get[("full", x)]["rms_ek"][a][0] for x in xs]), "k:",
                          label="trial 0 (theta = 0, feedback only)")
        ax[0][i].set_title(f"(a{i + 1}) learned in place: RMS e[k] of {a} [{unit}]", fontsize=9, loc="left")
        ax[0][i].set_xlabel("carriage position x_c [mm]")
        for x in xs:
            pts = [((x - xt) * 1e3, tr[f"{xt:g}"][f"{x:g}"]["rms_ek"][a]) for xt in res["transfer_from"]]
            d, v = np.array(pts).T
            ax[1][i].semilogy(d, _pos(v), "o", ms=4, color=cmap((x - xs[0]) / (xs[-1] - xs[0])),
                              label=f"used at x_c = {x * 1e3:+.0f} mm")
        ax[1][i].set_title(f"(b{i + 1}) full structure's theta learned at x_train, used at x_c: RMS e[k] of {a} "
                           f"[{unit}]", fontsize=9, loc="left")
        ax[1][i].set_xlabel("x_c - x_train [mm]")
        for r in (0, 1):
            ax[r][i].grid(alpha=0.3, which="both")
            ax[r][i].legend(fontsize=7)
    ax[0][1].text(0.5, 0.55, "yaw = 0 at x_c = 0 (symmetric gantry)", transform=ax[0][1].transAxes, ha="center",
                  fontsize=7)
    fig.suptitle("H-gantry: interaction compensation vs the carriage position (10-trial campaigns, ideal profile)",
                 fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ratio(a: float, b: float) -> str:
    """``a / b`` to 3 digits, or ``-`` when both are zero (the symmetric gantry does not yaw at x_c = 0)."""
    return f"{a / b:.3g}" if b > 0 else ("-" if a == 0 else "inf")


def _carriage_mass() -> float:
    """The H-gantry's carriage mass m_c, kg (its builder's parameters)."""
    from hil.models.h_gantry.h_gantry_mjcf import GantryParameters

    return float(GantryParameters().carriage_mass)


def _tables(res: dict) -> str:
    camps, tr = res["campaigns"], res["transfer"]
    m_c = res.get("carriage_mass", 2.0)
    xs = sorted({c["x_c"] for c in camps})
    get = {(c["structure"], c["x_c"]): c for c in camps}
    lines = ["| x_c [mm] | y diagonal [m] | y full [m] | gain y | yaw diagonal [rad] | yaw full [rad] | gain yaw |"
             " a21 learned [kg m] | m_c x_c [kg m] |", "|" + "---|" * 9]
    for x in xs:
        d, f = get[("diagonal", x)]["rms_ek"], get[("full", x)]["rms_ek"]
        lines.append(f"| {x * 1e3:+.1f} | {d['y'][-1]:.3g} | {f['y'][-1]:.3g} | {_ratio(d['y'][-1], f['y'][-1])} | "
                     f"{d['yaw'][-1]:.3g} | {f['yaw'][-1]:.3g} | {_ratio(d['yaw'][-1], f['yaw'][-1])} | "
                     f"{get[('full', x)]['theta'].get('a21', 0.0):.4g} | {m_c * x:.4g} |")
    lines += ["", "RMS e[k] of yaw [rad] with the full structure's theta learned at x_train (rows) used at x_test "
              "(columns):", "", "| x_train \\ x_test [mm] | " + " | ".join(f"{x * 1e3:+.0f}" for x in xs) + " |",
              "|" + "---|" * (len(xs) + 1)]
    for xt in res["transfer_from"]:
        lines.append(f"| {xt * 1e3:+.0f} | " + " | ".join(f"{tr[f'{xt:g}'][f'{x:g}']['rms_ek']['yaw']:.2g}"
                                                        for x in xs) + " |")
    lines += ["", "the same for y [m]:", "", "| x_train \\ x_test [mm] | " + " | ".join(f"{x * 1e3:+.0f}" for x in xs)
              + " |", "|" + "---|" * (len(xs) + 1)]
    for xt in res["transfer_from"]:
        lines.append(f"| {xt * 1e3:+.0f} | " + " | ".join(f"{tr[f'{xt:g}'][f'{x:g}']['rms_ek']['y']:.2g}"
                                                        for x in xs) + " |")
    return "\n".join(lines)


def _summary(res: dict) -> str:
    """The numbers docs/machines.md's text reads off the tables, computed (a list)."""
    camps, tr = res["campaigns"], res["transfer"]
    xs = sorted({c["x_c"] for c in camps})
    get = {(c["structure"], c["x_c"]): c for c in camps}
    off = [x for x in xs if x != 0]
    last = len(get[("full", xs[0])]["rms_ek"]["y"]) - 1
    yaw_d = {x: get[("diagonal", x)]["rms_ek"]["yaw"][-1] for x in xs}
    yaw_f = {x: get[("full", x)]["rms_ek"]["yaw"][-1] for x in xs}
    y_d = {x: get[("diagonal", x)]["rms_ek"]["y"][-1] for x in xs}
    y_f = {x: get[("full", x)]["rms_ek"]["y"][-1] for x in xs}
    slope = float(np.median([yaw_d[x] / abs(x) for x in off])) if off else float("nan")  # rad per m of offset
    a21 = [abs(get[("full", x)]["theta"].get("a21", 0.0) - res["carriage_mass"] * x) for x in xs]
    lines = [f"- Final trial: trial {last} of {last + 1}; carriage mass m_c = {res['carriage_mass']:g} kg.",
             f"- Diagonal structure's yaw: {1e3 * slope * 0.025:.3g} mrad RMS per 25 mm of offset (median of "
             f"RMS / |x_c|); at |x_c| = {1e3 * max(abs(x) for x in xs):.0f} mm "
             f"{1e3 * max(yaw_d.values()):.3g} mrad; trial 0 (feedback only) at the same place "
             f"{1e3 * max(get[('full', x)]['rms_ek']['yaw'][0] for x in xs):.3g} mrad.",
             f"- Full structure: |a21 - m_c x_c| at most {max(a21):.2g} kg m; its yaw {min(yaw_f[x] for x in off):.2g}"
             f"-{max(yaw_f[x] for x in off):.2g} rad at x_c != 0 (at x_c = 0: diagonal {yaw_d.get(0.0, float('nan')):.2g}, "
             f"full {yaw_f.get(0.0, float('nan')):.2g}); yaw gain "
             + ", ".join(f"{yaw_d[x] / yaw_f[x]:,.0f}x at {1e3 * x:+.0f} mm" for x in off if x > 0 and yaw_f[x] > 0)
             + ".",
             "- y gain (diagonal / full): " + ", ".join(f"{y_d[x] / y_f[x]:.3g}x at {1e3 * x:+.0f} mm" for x in off
                                                        if x > 0)
             + f"; the full structure's y {min(y_f.values()):.2g}-{max(y_f.values()):.2g} m everywhere.",
             ]
    if off:
        miss = [abs(tr[f"{xt:g}"][f"{x:g}"]["rms_ek"]["yaw"] - yaw_d.get(round(x - xt, 6), np.nan))
                / max(yaw_d.get(round(x - xt, 6), np.nan), 1e-30)
                for xt in res["transfer_from"] for x in xs if x != xt and round(x - xt, 6) in yaw_d]
        worst_y = max(tr[f"{xt:g}"][f"{x:g}"]["rms_ek"]["y"] for xt in res["transfer_from"] for x in xs)
        near = min(abs(x - xt) for xt in xs for x in xs if x != xt)
        used = [tr[f"{xt:g}"][f"{x:g}"]["rms_ek"]["yaw"] / yaw_f[x] for xt in xs for x in xs
                if abs(abs(x - xt) - near) < 1e-9 and yaw_f[x] > 0]
        lines.append(f"- Transfer: the yaw of theta learned at x_train and used at x_c differs from the diagonal "
                     f"structure's yaw at the offset x_c - x_train by at most {100 * max(miss, default=0):.2g} % "
                     f"({len(miss)} pairs with that offset in the sweep); used {1e3 * near:.0f} mm away it is "
                     f"{min(used):,.0f}-{max(used):,.0f}x the in-place yaw; the largest y of a transfer trial "
                     f"{worst_y:.2g} m.")
    w = res.get("wall_s")
    if w:
        lines.append(f"- Cost: {len(camps)} campaigns and {sum(len(v) for v in tr.values())} transfer trials in "
                     f"{w['total']:.0f} s wall (the sweep {w['sweep']:.0f} s) on {res['workers']} Dask workers, "
                     + ("1-min load {:.1f} at the start, {:.1f} at the end.".format(*res["load_1min"])
                        if "load_1min" in res else "the load during the run not recorded (an older run's json)."))
    return "\n".join(lines)


def _small_spec(path: Path):
    """The SPEC with 3 carriage positions and 3 trials (the tests' quick check)."""
    import tomllib

    from hil.sweep import parse_spec

    raw = tomllib.loads(path.read_text())
    raw["base"]["trials"] = 3
    raw["grid"]["plant.x_c"] = {"linspace": [-0.075, 0.075, 3]}
    return parse_spec(raw, base_dir=path.parent)


def _write(res: dict, args, write: bool, docs_dir: str | None) -> None:
    _figure(res, args.figure)
    tables = _tables(res)
    print(tables)
    if write:
        last = len(res["campaigns"][0]["rms_ek"]["y"]) - 1
        body = (f"Final-trial (trial {last}) RMS of e[k] per structure and carriage position; \"gain\" is diagonal "
                f"/ full; a21 is what the full structure learned, m_c x_c the closed form "
                f"({res['carriage_mass']:g} kg carriage):\n\n" + tables + "\n\nRead off the tables:\n\n"
                + _summary(res))
        write_fragment("gantry-xc", body, docs_dir=docs_dir)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", type=Path, default=ROOT / "docs" / "sweeps" / "gantry_xc.toml")
    ap.add_argument("--out", type=Path, default=Path("runs/sweeps/gantry_xc"))
    ap.add_argument("--workers", type=int, default=None, help="Dask workers (default 2; 1 with --small)")
    ap.add_argument("--figure", type=Path, default=None, help="default docs/img/gantry_xc.png (DIR/ with --docs-dir)")
    ap.add_argument("--replot", action="store_true", help="Only redraw the figure and tables from OUT/gantry_xc.json.")
    ap.add_argument("--small", action="store_true", help="3 positions x 3 trials on one worker (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args()
    if args.workers is None:
        args.workers = 1 if args.small else 2
    if args.workers < 1:
        ap.error(f"--workers must be >= 1; got --workers {args.workers}")
    write, docs_dir = docs_target(ap, args)
    if args.figure is None:
        args.figure = Path(docs_dir) / "gantry_xc.png" if docs_dir else ROOT / "docs" / "img" / "gantry_xc.png"
    if args.replot:
        src = args.out / "gantry_xc.json"
        if not src.is_file():
            ap.error(f"--replot needs {src} (a finished run's --out); got --out {args.out}")
        res = json.loads(src.read_text())
        res.setdefault("carriage_mass", _carriage_mass())
        _write(res, args, write, docs_dir)
        return

    from distributed import Client, LocalCluster

    from hil.sweep import load_spec, run_sweep

    spec = _small_spec(args.spec) if args.small else load_spec(args.spec)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            Client(cl) as client:
        sweep = run_sweep(spec, args.out, scheduler=cl.scheduler_address, resume=(args.out / "results.csv").exists(),
                          figure=False, spec_text=None if args.small else args.spec.read_text(), progress=False)
        t_sweep = time.perf_counter() - t0
        camps = _campaigns(Path(sweep["sweep_dir"]))
        full = {c["x_c"]: c for c in camps if c["structure"] == "full"}
        xs = sorted(full)
        jobs = [(xt, x) for xt in xs for x in xs]
        futs = client.map(_transfer, [full[xt]["run_dir"] for xt, _ in jobs], [x for _, x in jobs],
                          [str(Path(sweep["sweep_dir"]) / "transfer" / f"from_{xt:+.3f}_at_{x:+.3f}") for xt, x in jobs],
                          pure=False)
        out = client.gather(futs)
    transfer: dict[str, dict[str, dict]] = {}
    for (xt, x), r in zip(jobs, out):
        transfer.setdefault(f"{xt:g}", {})[f"{x:g}"] = r
    res = {"spec": str(args.spec), "sweep_dir": sweep["sweep_dir"], "campaigns": camps, "transfer_from": xs,
           "transfer": transfer, "wall_s": {"sweep": t_sweep, "total": time.perf_counter() - t0},
           "workers": args.workers, "carriage_mass": _carriage_mass(),
           "load_1min": [load0, os.getloadavg()[0]]}
    (Path(sweep["sweep_dir"]) / "gantry_xc.json").write_text(json.dumps(res, indent=1, allow_nan=False))
    _write(res, args, write, docs_dir)
    print(f"\nsweep folder {sweep['sweep_dir']}, figure {args.figure}; wall {res['wall_s']['total']:.0f} s "
          f"(sweep {t_sweep:.0f} s) on {args.workers} workers")


if __name__ == "__main__":
    main()
