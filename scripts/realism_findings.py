#!/usr/bin/env python
"""docs/realism.md section 3: the findings sweeps, `hil findings` over them, the fragment and the figure.

Runs the three one-variant experiment sweeps (``docs/sweeps/experiment-{diagonal-multirate,
full-multirate,full-backward}.toml``: the same seed and ``[random]``, so draw s is the same machine
and noise in all three), the simulation sweep (``docs/sweeps/simulation.toml``, the ideal profile
without quantisation) and the quantised one (``simulation-quantised.toml``), each with
``--samples N`` draws (the specs say 200: hours on two cores), then
:func:`hil.sweep.findings.compute_findings` over them (measured and true e(t)) and writes

* the fragment ``realism-findings``: each finding's median and 5-95 % band next to the paper's
  numbers; the fraction of draws in which each qualitative finding holds **per DAC class**
  (12-bit and 16-bit apart) and over all draws, with each class's share of the draws (the
  specs' choice of drawing the two word lengths with equal probability: a scenario choice, not a
  property of the machine); the true-e(t) gains; the scales against the quantised simulation;
* the figure (default ``docs/img/realism_findings.png``).

Usage::

    python scripts/realism_findings.py [--samples 12] [--out runs/findings] [--workers 2]
        [--write-docs | --docs-dir DIR] [--small]

``--out`` of an earlier run with the same ``--samples`` resumes its sweeps (points done are kept); another
``--samples`` is another SPEC and needs a new ``--out`` (the draws are the specs' own, so its first
draws are the same machines and noise).
``--small``: 2 draws of 4-trial campaigns on one worker (the tests).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import add_docs_options, docs_target, markdown_table, write_fragment  # noqa: E402

EXPERIMENT = ("diagonal-multirate", "full-multirate", "full-backward")
SIMULATIONS = ("simulation", "simulation-quantised")
LAST = 3  # final = mean of the last 3 trials (docs/realism.md, section 1)


def _spec(name: str, samples: int | None, trials: int | None):
    from hil.sweep import parse_spec

    path = ROOT / "docs" / "sweeps" / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    if samples is not None and name.startswith("experiment"):
        raw["sweep"]["samples"] = samples
    if trials is not None:
        raw["base"]["trials"] = trials
    return parse_spec(raw, base_dir=path.parent)


def run(out: Path, samples: int, trials: int | None, workers: int) -> dict[str, float]:
    """Run (or resume) the five sweeps into ``out/<name>``; the wall seconds of each."""
    from hil.sweep import run_sweep

    walls = {}
    for name in [f"experiment-{v}" for v in EXPERIMENT] + list(SIMULATIONS):
        d = out / name
        t0 = time.perf_counter()
        s = run_sweep(_spec(name, samples, trials), d, workers=workers, resume=(d / "results.csv").exists(),
                      figure=False, progress=False)
        walls[name] = time.perf_counter() - t0
        if s.get("failed"):
            print(f"{name}: {s['failed']} point(s) failed (a diverged campaign counts as completed)", file=sys.stderr)
    return walls


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:,.3g}"


def body(out: Path, walls: dict[str, float] | None, workers: int, loads: tuple[float, float]) -> str:
    """The fragment (module docstring)."""
    from hil.sweep.findings import TITLES, compute_findings, load_finals

    finals = load_finals([out / f"experiment-{v}" for v in EXPERIMENT], LAST)
    sim = load_finals([out / "simulation"], LAST)
    simq = load_finals([out / "simulation-quantised"], LAST)
    meas = compute_findings(finals, sim, view="rms_et")
    true = compute_findings(finals, sim, view="rms_et_true")
    quant = compute_findings(finals, simq, view="rms_et")
    rows = []
    for k, f in meas["findings"].items():
        s = f.summary()
        inb = "-" if s["paper_in_band"] is None else ("yes" if s["paper_in_band"] else "**no**")
        rows.append([TITLES.get(k, k).replace("\n", " "), _f(s["paper_simulation"]), _f(s["paper_experiment"]),
                     _f(s["median"]), _f(s["p05"]), _f(s["p95"]), inb])
    n = meas["n_draws"]
    by = meas["by_dac"]
    classes = list(by)
    head = ["finding", f"all {n} draws"] + [f"{c} DAC ({by[c]['n_draws']} draws, {by[c]['weight']:.0%})"
                                            for c in classes]
    holds = [[k, f"{v:.0%}"] + [f"{by[c]['holds'][k]:.0%}" for c in classes] for k, v in meas["holds"].items()]
    holds.append(["median (a) R_z gain", _f(meas["findings"]["a_rz_gain"].band()[0])]
                 + [_f(by[c]["median"]["a_rz_gain"]) for c in classes])
    holds.append(["median (b) y gain", _f(meas["findings"]["b_y_gain"].band()[0])]
                 + [_f(by[c]["median"]["b_y_gain"]) for c in classes])
    ta, tb = true["findings"]["a_rz_gain"].band(), true["findings"]["b_y_gain"].band()
    q = {k: quant["findings"][k].band() for k in quant["findings"] if k.startswith("c_scale")}
    fin = meas["simulation"]["final_rms"]["full_multirate"]
    lines = [
        f"Measured e(t), {n} draws with all three campaigns completed, final = mean of the last {LAST} trials; "
        "the simulation is the `ideal` profile without sensor quantisation (`docs/sweeps/simulation.toml`), whose "
        f"full structure + multirate leaves {fin['y'] * 1e9:.3g} nm (y) and {fin['rz'] * 1e9:.3g} nrad (R_z):",
        "", markdown_table(["quantity", "paper sim.", "paper exp.", "median", "5 %", "95 %",
                            "paper exp. in the 5-95 % band"], rows), "",
        "Fraction of the draws in which each qualitative finding holds, **per DAC class** and over all draws. "
        "The all-draws column weights each class by its share of the draws, which follows from the sweeps' own "
        "choice (`effects.dac_resolution = { dist = \"choice\", values = [16 bit, 12 bit] }`, equal probability): "
        "a scenario choice, not a property of the machine, that alone moves that column anywhere between the "
        "classes':", "", markdown_table(head, holds), "",
        f"True e(t): (a) {_f(ta[0])} ({_f(ta[1])}-{_f(ta[2])}), (b) {_f(tb[0])} ({_f(tb[1])}-{_f(tb[2])}). "
        "Against the ideal profile *with* its 1 um quantiser as the simulation "
        "(`docs/sweeps/simulation-quantised.toml`), the scales (median, 5-95 %): "
        + "; ".join(f"{k[len('c_scale_'):]} {_f(v[0])} ({_f(v[1])}-{_f(v[2])})" for k, v in q.items()) + ".",
    ]
    if walls:
        lines += ["", f"Sweeps: {sum(walls.values()):.0f} s wall on {workers} Dask worker(s); 1-min load {loads[0]:.1f} "
                  f"at the start, {loads[1]:.1f} at the end."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=12, help="draws per experiment sweep (the specs: 200)")
    ap.add_argument("--out", type=Path, default=Path("runs/findings"))
    ap.add_argument("--workers", type=int, default=None, help="Dask workers (default 2; 1 with --small)")
    ap.add_argument("--figure", type=Path, default=None,
                    help="default docs/img/realism_findings.png (DIR/realism_findings.png with --docs-dir)")
    ap.add_argument("--small", action="store_true", help="2 draws of 4-trial campaigns on one worker")
    add_docs_options(ap)
    args = ap.parse_args(argv)
    trials = None
    if args.small:
        args.samples, trials = 2, 4
    if args.workers is None:
        args.workers = 1 if args.small else 2
    if args.samples < 1:
        ap.error(f"--samples must be >= 1; got --samples {args.samples}")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1; got --workers {args.workers}")
    write, docs_dir = docs_target(ap, args)
    figure = args.figure or (Path(docs_dir) / "realism_findings.png" if docs_dir else
                             ROOT / "docs" / "img" / "realism_findings.png")
    figure.parent.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    walls = run(args.out, args.samples, trials, args.workers)
    from hil.sweep.findings import report

    text, _ = report([args.out / f"experiment-{v}" for v in EXPERIMENT], simulation=args.out / "simulation",
                     last=LAST, figure=figure)
    print(text)
    if write:
        write_fragment("realism-findings", body(args.out, walls, args.workers, (load0, os.getloadavg()[0])),
                       docs_dir=docs_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
