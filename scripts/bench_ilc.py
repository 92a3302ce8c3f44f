#!/usr/bin/env python
"""Benchmark the ILC learners (sdff.ilc, sdff.lifted_ilc): construction and one update, for growing N.

Two numbers per learner and trial length N, reported separately:

* **construction** (once per learner; Psi and the learning model are trial-invariant):
  ``--learner basis``: simulate the learning model S G_d once per basis column (SG Psi,
  :func:`sdff.ilc.simulate_columns`, O(N n_theta)), then build Q and R (n_theta x n_theta
  sums over samples) and check (48)/(51)/(52) (:class:`sdff.ilc.NormOptimalILC`);
  ``--learner lifted``: the Riccati recursion of :class:`sdff.lifted_ilc.LiftedILC`
  (W_dff = 1e-6).
* **update** (per trial): basis: ``theta_{j+1} = Q theta_j + L e_j`` with L e a
  contraction (no N x N matrix); lifted: the two Riccati sweeps over the N samples.

The model is the section-6 learning model (diagonal rigid-body G_d of the beam with the
PD + notch feedback), the basis has the size of the full structure (58): n_u = 2,
n_theta = 16 (random entries; the cost does not depend on their values). ``--basis
random`` fills every column on both inputs (worst case); ``--basis structured`` puts
each column on one input, as in (58) (half the columns per input).

Every repeat builds a new learner (timed) and times ``--updates`` updates with it; the
table gives the median construction time over the repeats and the median update time over
all updates. The machine may be shared: the 1-minute load average before and after is
printed, and medians (not minima) are reported. Peak memory (tracemalloc, one extra
untimed run) is given for the construction and for one update.

Usage::

    .venv/bin/python scripts/bench_ilc.py [--sizes 1000 10000 100000 1000000]
        [--repeats 5] [--updates 5] [--basis random|structured] [--learner basis|lifted]
        [--method auto|block|modal|loop] [--json out.json] [--small] [--write-docs | --docs-dir DIR]

``--write-docs`` writes the table into ``docs/generated/bench-ilc-<learner>[-<basis>].md``
(``--docs-dir DIR``: into DIR); ``--small`` is ``--sizes 1000 --repeats 1 --updates 1`` (the tests).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's sdff
sys.path.insert(0, str(Path(__file__).resolve().parent))

import argparse
import json
import os
import platform
import statistics
import time
import tracemalloc
import warnings

import numpy as np

from _docgen import add_docs_options, docs_target, markdown_table, write_fragment  # noqa: E402


def _setup():
    from sdff.feedback import design_beam_feedback
    from sdff.ilc import process_sensitivity
    from sdff.plants import beam_model

    bm = beam_model()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fb = design_beam_feedback(bm)
    return process_sensitivity(bm.G_d, fb.K)


def _build(learner: str, SG, N: int, Psi, method: str):
    """(learner object, {part: seconds}) -- the timed construction."""
    if learner == "lifted":
        from sdff.lifted_ilc import LiftedILC

        t0 = time.perf_counter()
        ilc = LiftedILC(SG, N, W_dff=1e-6)
        return ilc, {"riccati_s": time.perf_counter() - t0}
    from sdff.ilc import NormOptimalILC, simulate_columns

    t0 = time.perf_counter()
    J = simulate_columns(SG, Psi, method=method)
    t1 = time.perf_counter()
    ilc = NormOptimalILC(Psi, SG, response=J, on_violation="ignore")
    t2 = time.perf_counter()
    return ilc, {"sg_psi_s": t1 - t0, "qr_checks_s": t2 - t1}


def _peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n-theta", type=int, default=16)
    ap.add_argument("--updates", type=int, default=5, help="updates timed per constructed learner")
    ap.add_argument("--method", default="auto", choices=["auto", "block", "modal", "loop"],
                    help="simulation method of simulate_columns (basis learner)")
    ap.add_argument("--basis", default="random", choices=["random", "structured"])
    ap.add_argument("--learner", default="basis", choices=["basis", "lifted"])
    ap.add_argument("--json", dest="json_path", default=None, help="also write the JSON here")
    ap.add_argument("--small", action="store_true", help="--sizes 1000 --repeats 1 --updates 1 (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args(argv)
    if args.small:
        args.sizes, args.repeats, args.updates = [1000], 1, 1
    write, docs_dir = docs_target(ap, args)
    if args.repeats < 1 or args.updates < 1 or any(n < 1 for n in args.sizes) or args.n_theta < 1:
        ap.error("--sizes, --repeats, --updates and --n-theta must be >= 1")

    SG = _setup()
    rng = np.random.default_rng(0)
    load0 = os.getloadavg()[0]
    rows = []
    for N in args.sizes:
        e = rng.normal(size=(N, 2))
        if args.learner == "lifted":
            Psi = None
            x = rng.normal(size=(N, 2))  # f_j
        else:
            Psi = rng.normal(size=(N, 2, args.n_theta))
            if args.basis == "structured":
                half = args.n_theta // 2
                Psi[:, 1, :half] = 0.0
                Psi[:, 0, half:] = 0.0
            x = rng.normal(size=args.n_theta)  # theta_j
        ilc, _ = _build(args.learner, SG, N, Psi, args.method)  # warm-up
        ilc.update(x, e)
        del ilc
        reps = max(1, args.repeats if N <= 10**4 else min(args.repeats, 3))
        builds, updates = [], []
        for _ in range(reps):
            ilc, parts = _build(args.learner, SG, N, Psi, args.method)
            parts["construct_s"] = sum(parts.values())
            builds.append(parts)
            for _ in range(args.updates):
                t0 = time.perf_counter()
                ilc.update(x, e)
                updates.append(time.perf_counter() - t0)
            del ilc
        peak_build = _peak_mb(lambda: _build(args.learner, SG, N, Psi, args.method))
        learner, _ = _build(args.learner, SG, N, Psi, args.method)
        peak_update = _peak_mb(lambda: learner.update(x, e))
        learner = None  # free it before the next size
        med = {k: statistics.median(b[k] for b in builds) for k in builds[0]}
        rows.append({
            "N": N, "n_theta": args.n_theta if args.learner == "basis" else None, "repeats": reps,
            "n_updates": len(updates), **med,
            "update_s": statistics.median(updates), "update_min_s": min(updates), "update_max_s": max(updates),
            "peak_construct_MB": peak_build, "peak_update_MB": peak_update,
            "basis_MB": 0.0 if Psi is None else Psi.nbytes / 1e6,
        })
    load1 = os.getloadavg()[0]

    print(f"ILC benchmark (model: S G_d, {SG.nstates} states; n_u = 2, learner = {args.learner}"
          + (f", basis = {args.basis}, n_theta = {args.n_theta}" if args.learner == "basis" else ", W_dff = 1e-6")
          + f", method = {args.method}; {os.cpu_count()} CPUs, load average {load0:.2f} -> {load1:.2f})")
    if args.learner == "basis":
        print(f"{'N':>8} | {'construct [s]':>13} {'= SG Psi':>9} {'+ Q,R,chk':>10} | {'update [s]':>10} "
              f"{'(min-max)':>17} | {'peak MB build':>13} {'update':>7} {'Psi MB':>7}")
        for r in rows:
            print(f"{r['N']:>8d} | {r['construct_s']:>13.4f} {r['sg_psi_s']:>9.4f} {r['qr_checks_s']:>10.4f} | "
                  f"{r['update_s']:>10.5f} {r['update_min_s']:>8.5f}-{r['update_max_s']:<8.5f} | "
                  f"{r['peak_construct_MB']:>13.1f} {r['peak_update_MB']:>7.1f} {r['basis_MB']:>7.1f}")
    else:
        print(f"{'N':>8} | {'construct (Riccati) [s]':>23} | {'update [s]':>10} {'(min-max)':>17} | "
              f"{'peak MB build':>13} {'update':>7}")
        for r in rows:
            print(f"{r['N']:>8d} | {r['construct_s']:>23.4f} | {r['update_s']:>10.5f} "
                  f"{r['update_min_s']:>8.5f}-{r['update_max_s']:<8.5f} | "
                  f"{r['peak_construct_MB']:>13.1f} {r['peak_update_MB']:>7.1f}")
    print("medians: construction over the repeats, update over all updates (repeats x --updates)")
    doc = {
        "benchmark": "sdff ILC learner construction and update",
        "load_average_1min": [load0, load1],
        "cpus": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "machine": platform.machine(),
        "model_states": int(SG.nstates),
        "method": args.method,
        "learner": args.learner,
        "basis": args.basis,
        "results": rows,
    }
    text = json.dumps(doc, indent=2)
    print(text)
    if write:
        _fragment(args, rows, load0, load1, int(SG.nstates), docs_dir)
    if args.json_path:
        with open(args.json_path, "w") as fh:
            fh.write(text)
    return 0


def _fragment(args, rows: list[dict], load0: float, load1: float, nstates: int, docs_dir: str | None) -> None:
    """The fragment ``bench-ilc-<learner>[-<basis>]``: construction and update per N."""
    what = (f"basis learner (`sdff.ilc`), {args.basis} basis, n_theta = {args.n_theta}, method {args.method}"
            if args.learner == "basis" else "lifted learner (`sdff.lifted_ilc`, W_dff = 1e-6)")
    table = markdown_table(
        ["N", "construction [s]", "one update [s] (min-max)", "peak memory: construction / update [MB]"],
        [[f"{r['N']:,}", f"{r['construct_s']:.3g}", f"{r['update_s']:.3g} ({r['update_min_s']:.3g}-"
          f"{r['update_max_s']:.3g})", f"{r['peak_construct_MB']:.1f} / {r['peak_update_MB']:.1f}"] for r in rows])
    body = (f"ILC {what}; learning model S G_d of {nstates} states, n_u = 2. Medians: construction over the repeats, "
            f"the update over all updates (repeats x {args.updates}); 1-min load {load0:.1f} at the start, "
            f"{load1:.1f} at the end:\n\n" + table)
    name = f"bench-ilc-{args.learner}" + (f"-{args.basis}" if args.learner == "basis" else "")
    write_fragment(name, body, docs_dir=docs_dir)


if __name__ == "__main__":
    raise SystemExit(main())
