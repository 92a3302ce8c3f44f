#!/usr/bin/env python
"""Accuracy against cost of the physics integration, per machine: integrator x timestep.

For every machine folder (``hil/models/*``) and every setting (MuJoCo integrator x physics
steps per I/O tick), the machine's MJCF ``<option>`` is changed in a copy of its folder and

* **nominal trial**: the machine's default trial (rigid-body feedforward, ideal profile, no
  sensor quantisation) is run; its error is the RMS over the trial of the true e(t) minus the
  reference setting's, per axis;
* **campaign**: an ILC campaign of ``--trials`` trials (ideal profile, no quantiser, the
  machine's default structure (58) and multirate differentiator (23)) is run; its final
  residual is the mean true RMS e(t) of the last (up to) three trials, its error the
  difference to the reference setting's final residual, per axis;
* **cost**: the CPU time of this thread for one trial's ``emulator.run`` (median of ``--repeats``
  after one warm-up) per simulated second; ``x real time`` is its inverse, what one free core
  would reach. CPU time, not wall time, so that a shared, loaded machine does not decide the
  choice (wall time on such a machine is several times the CPU time).

The **reference** is RK4 at a step ``--ref-factor`` (16) times finer than the finest setting of
the machine's grid. A setting **passes** when, on every judged axis, both errors are below
``--criterion`` (1 %) of the reference's final residual (the "ideal-profile residual"); an axis
whose reference residual is below 1e-12 in SI units (a zero by symmetry, e.g. the H-gantry's
yaw at x_c = 0) is not judged. The cheapest passing setting is the one a machine folder should
take; unstable settings (a trial that trips or diverges) are listed as such.

Usage::

    python scripts/accuracy_study.py [--machines NAME ...] [--trials 6] [--write-docs] [--docs-dir DIR]
    python scripts/accuracy_study.py --small --docs-dir /tmp/x      # a quick check (tests)

``--write-docs`` writes ``docs/generated/accuracy-study.md`` and the table into each machine's
README (between ``<!-- generated:accuracy -->`` markers); ``--docs-dir DIR`` writes the fragment
into DIR and the README tables into copies under ``DIR/readmes/<machine>/README.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import DOCS_GENERATED, markdown_table, provenance, write_fragment, write_into  # noqa: E402

INTEGRATORS = ("Euler", "implicitfast", "RK4")
#: Physics steps per I/O tick studied per machine (the grid; the committed setting is in it).
GRID: dict[str, tuple[int, ...]] = {
    "flexible_beam": (2, 4, 8),
    "h_gantry": (1, 2, 4),
    "mass_damper_spring": (1, 2, 4),
    "two_mass": (1, 2, 4),
}
SMALL_GRID: dict[str, tuple[int, ...]] = {"two_mass": (1, 2)}
ZERO_FLOOR = 1e-12
_OPTION = re.compile(r'timestep="[^"]*" integrator="[^"]*"')


def _fail(msg: str) -> None:
    print(f"accuracy_study.py: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def machine_copy(name: str, integrator: str, substeps: int, root: Path) -> tuple[str, float]:
    """A copy of the machine folder with its MJCF's integrator and timestep changed; (folder, timestep)."""
    from hil.model.machine import load_machine

    m = load_machine(name)
    dt = m.tick / substeps
    dst = root / f"{name}_{integrator}_{substeps}"
    if not dst.exists():
        shutil.copytree(m.folder, dst, ignore=shutil.ignore_patterns("__pycache__"))
        xml = dst / m.mjcf
        text = xml.read_text()
        new, n = _OPTION.subn(f'timestep="{dt!r}" integrator="{integrator}"', text)
        if n != 1:
            raise RuntimeError(f"{xml}: expected one <option timestep=... integrator=...>; found {n}")
        xml.write_text(new)
    return str(dst), dt


def nominal_trial(folder: str, repeats: int) -> dict:
    """The default trial's true e(t) and the median wall time of its emulator run per simulated second."""
    from hil.campaign.setup import TrialSetup, nominal_theta
    from hil.model.machine import load_machine
    from hil.plant.io import SensorModel

    mach = load_machine(folder)
    kw = {}
    if mach.reference:
        ref = {k: float(v) for k, v in mach.reference.items()}
        kw = {"bounds": {k: ref[k] for k in ("distance", "v_max", "a_max", "j_max", "s_max") if k in ref},
              "duration": ref["duration"], "t_start": ref["t_start"]}
    st = TrialSetup.build(sensor=SensorModel(resolution=0.0), machine=mach, **kw)
    u_ff = st.structure.feedforward(st.Psi, nominal_theta(st.structure, mach))
    times, tr = [], None
    for _ in range(repeats + 1):
        t0 = time.thread_time()
        tr = st.emulator.run(st.reference, st.n_samples, u_ff=u_ff, controller=st.feedback.K)
        times.append(time.thread_time() - t0)
    sim = st.n_samples * st.emulator.Ts
    e = np.asarray(tr.e_fine_true, dtype=float)
    return {"e": e, "aborted": bool(tr.aborted) or not np.isfinite(e).all(),
            "cost": statistics.median(times[1:] or times) / sim, "axes": mach.axis_names, "units": mach.axis_units}


def campaign(folder: str, trials: int, root: Path) -> dict:
    """Final residual (mean true RMS e(t) of the last <= 3 trials) of an ideal-profile campaign."""
    from hil.campaign.learn import run_campaign

    run_dir = Path(tempfile.mkdtemp(prefix="camp_", dir=root))
    out = run_campaign({"machine": folder, "trials": trials, "sensor": {"quantization": 0.0}}, run_dir,
                       figures=False, rerun="off")
    tr = out["trials"]
    if any(t["aborted"] for t in tr):
        return {"aborted": True}
    last = tr[-min(3, len(tr)):]
    axes = list(last[0]["rms_et_true"])
    fin = {a: float(np.mean([t["rms_et_true"][a] for t in last])) for a in axes}
    shutil.rmtree(run_dir, ignore_errors=True)
    return {"aborted": False, "final": fin}


def study_machine(name: str, grid: tuple[int, ...], *, trials: int, repeats: int, ref_factor: int,
                  criterion: float, root: Path, log) -> dict:
    """Every setting of one machine against its RK4 reference (module docstring)."""
    ref_n = ref_factor * max(grid)
    folder, ref_dt = machine_copy(name, "RK4", ref_n, root)
    log(f"{name}: reference RK4, {ref_n} steps per tick (dt = {ref_dt:.4g} s)")
    ref_trial = nominal_trial(folder, 0)
    ref_camp = campaign(folder, trials, root)
    if ref_trial["aborted"] or ref_camp["aborted"]:
        raise RuntimeError(f"{name}: the reference setting aborted")
    axes = list(ref_trial["axes"])
    resid = ref_camp["final"]
    judged = [a for a in axes if resid[a] >= ZERO_FLOOR]
    rows = []
    for integ in INTEGRATORS:
        for n in grid:
            folder, dt = machine_copy(name, integ, n, root)
            tri = nominal_trial(folder, repeats)
            row = {"integrator": integ, "substeps": n, "timestep": dt, "cost": tri["cost"], "stable": True}
            cmp = campaign(folder, trials, root) if not tri["aborted"] else {"aborted": True}
            if tri["aborted"] or cmp["aborted"]:
                row.update(stable=False, passes=False)
            else:
                d = tri["e"] - ref_trial["e"]
                row["trial_error"] = {a: float(np.sqrt(np.mean(d[:, i] ** 2))) for i, a in enumerate(axes)}
                row["campaign_error"] = {a: abs(cmp["final"][a] - resid[a]) for a in axes}
                row["final"] = cmp["final"]
                row["trial_rel"] = max(row["trial_error"][a] / resid[a] for a in judged)
                row["campaign_rel"] = max(row["campaign_error"][a] / resid[a] for a in judged)
                row["passes"] = row["trial_rel"] < criterion and row["campaign_rel"] < criterion
            rows.append(row)
            log(f"  {integ:12s} n={n:3d} cost {row['cost']:.4f} s/s "
                + (f"trial {row['trial_rel']:.2e} campaign {row['campaign_rel']:.2e} pass {row['passes']}"
                   if row["stable"] else "unstable"))
    passing = [r for r in rows if r["passes"]]
    chosen = min(passing, key=lambda r: r["cost"]) if passing else None
    return {"machine": name, "axes": axes, "units": list(ref_trial["units"]), "reference_substeps": ref_n,
            "reference_timestep": ref_dt, "residual": resid, "judged": judged, "rows": rows,
            "chosen": None if chosen is None else {k: chosen[k] for k in ("integrator", "substeps", "timestep")},
            "trials": trials, "criterion": criterion}


def _g(x: float) -> str:
    return f"{x:.2g}"


def machine_table(res: dict) -> str:
    """The Markdown table of one machine's study (with its reference residual and choice)."""
    axes, units = res["axes"], res["units"]
    header = ["integrator", "timestep [s]", "steps / tick",
              "nominal-trial error (RMS, " + ", ".join(f"{a} [{u}]" for a, u in zip(axes, units)) + ")",
              "final-residual error", "max error / residual", "cost [CPU s per simulated s]", "x real time (one core)", "passes"]
    rows = []
    for r in res["rows"]:
        if not r["stable"]:
            rows.append([r["integrator"], f"{r['timestep']:.4g}", r["substeps"], "unstable", "-", "-",
                         f"{r['cost']:.3g}", f"{1 / r['cost']:.1f}", "no"])
            continue
        rows.append([r["integrator"], f"{r['timestep']:.4g}", r["substeps"],
                     ", ".join(_g(r["trial_error"][a]) for a in axes),
                     ", ".join(_g(r["campaign_error"][a]) for a in axes),
                     f"{100 * max(r['trial_rel'], r['campaign_rel']):.2g} %",
                     f"{r['cost']:.3g}", f"{1 / r['cost']:.1f}", "yes" if r["passes"] else "no"])
    resid = ", ".join(f"{a} {_g(res['residual'][a])} {u}" for a, u in zip(axes, units))
    skipped = [a for a in axes if a not in res["judged"]]
    ch = res["chosen"]
    lines = [f"Reference: RK4 at {res['reference_timestep']:.4g} s ({res['reference_substeps']} steps per tick); "
             f"its ideal-profile final residual after {res['trials']} trials (true RMS e(t), no quantiser): {resid}."
             + (f" Not judged (residual below {ZERO_FLOOR:g}, a zero by symmetry): {', '.join(skipped)}." if skipped
                else ""),
             "",
             markdown_table(header, rows),
             "",
             ("Cheapest setting with both errors below "
              f"{100 * res['criterion']:g} % of the residual: **{ch['integrator']} at {ch['timestep']:.4g} s "
              f"({ch['substeps']} step{'s' if ch['substeps'] != 1 else ''} per tick)**." if ch else "No setting of the grid passes.")]
    return "\n".join(lines)


def _kept_sections(path: Path, studied: set[str]) -> dict[str, str]:
    """The sections (``### machine``) of an existing fragment for the machines not studied in this run.

    Each kept section keeps the provenance line it was written with (a section of an older fragment
    without one takes the fragment's last line), so that a run for some machines leaves the others'
    tables as their own command made them.
    """
    if not path.is_file():
        return {}
    text = path.read_text().rstrip()
    lines = text.splitlines()
    tail = lines[-1] if lines and lines[-1].startswith("*Generated by") else ""
    if tail:
        text = "\n".join(lines[:-1]).rstrip()
    kept = {}
    for chunk in re.split(r"(?m)^### ", text):
        if not chunk.strip():
            continue
        name, _, rest = chunk.partition("\n")
        name = name.strip()
        if name in studied:
            continue
        rest = rest.strip()
        if tail and "*Generated by" not in rest:
            rest += "\n\n" + tail
        kept[name] = f"### {name}\n\n{rest}"
    return kept


def write_docs(results: list[dict], docs_dir: str | None) -> None:
    """The fragment ``accuracy-study`` and each machine README's ``accuracy`` table (module docstring).

    A run for some machines (``--machines``) replaces their sections of the fragment and keeps the
    others' (:func:`_kept_sections`); each section carries its own provenance line.
    """
    out = Path(docs_dir) if docs_dir else None
    here = provenance()
    new = {res["machine"]: f"### {res['machine']}\n\n{machine_table(res)}\n\n*{here}*" for res in results}
    kept = _kept_sections((out or DOCS_GENERATED) / "accuracy-study.md", set(new))
    sections = {**kept, **new}
    order = [m for m in GRID if m in sections] + sorted(m for m in sections if m not in GRID)
    write_fragment("accuracy-study", "\n\n".join(sections[m] for m in order), docs_dir=out)
    for res in results:
        readme = ROOT / "hil" / "models" / res["machine"] / "README.md"
        if out is not None:
            copy = out / "readmes" / res["machine"] / "README.md"
            copy.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(readme, copy)
            readme = copy
        write_into(readme, "accuracy", machine_table(res))


def _grid(args: argparse.Namespace) -> dict[str, tuple[int, ...]]:
    """The machines and steps per tick to study; checks the arguments (one clear line on a mistake)."""
    if args.machines is not None:
        unknown = [m for m in args.machines if m not in GRID]
        if unknown:
            _fail(f"--machines must be among {sorted(GRID)}; got {unknown}")
    for flag, v, lo in (("--trials", args.trials, 1), ("--repeats", args.repeats, 1), ("--ref-factor", args.ref_factor, 2)):
        if v < lo:
            _fail(f"{flag} must be >= {lo}; got {flag} {v}")
    if not 0 < args.criterion < 1:
        _fail(f"--criterion must lie in (0, 1); got --criterion {args.criterion}")
    if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
        _fail(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
    if args.small:
        args.trials, args.repeats, args.ref_factor = min(args.trials, 2), 1, min(args.ref_factor, 4)
    names = args.machines or list(SMALL_GRID if args.small else GRID)
    return {m: (SMALL_GRID.get(m, GRID[m][:2]) if args.small else GRID[m]) for m in names}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machines", nargs="+", default=None, help="machine names (default: all of the grid)")
    ap.add_argument("--trials", type=int, default=6, help="campaign trials per setting (default 6)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per setting (default 3)")
    ap.add_argument("--ref-factor", type=int, default=16, help="reference step = finest / this (default 16)")
    ap.add_argument("--criterion", type=float, default=0.01, help="error / residual to pass (default 0.01)")
    ap.add_argument("--small", action="store_true", help="a quick check: two_mass, 2 settings, 2 trials, factor 4")
    ap.add_argument("--write-docs", action="store_true", help="write docs/generated and the machine READMEs")
    ap.add_argument("--docs-dir", default=None, help="write the fragment and README copies into this folder")
    ap.add_argument("--json", default=None, help="also write the results as JSON to this file")
    args = ap.parse_args(argv)
    grid = _grid(args)
    work = Path(tempfile.mkdtemp(prefix="accuracy_study_"))
    results = []
    try:
        for name, g in grid.items():
            results.append(study_machine(name, g, trials=args.trials, repeats=args.repeats,
                                         ref_factor=args.ref_factor, criterion=args.criterion, root=work,
                                         log=lambda msg: print(msg, flush=True)))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for res in results:
        print(f"\n## {res['machine']}\n\n{machine_table(res)}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    if args.write_docs or args.docs_dir:
        write_docs(results, args.docs_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
