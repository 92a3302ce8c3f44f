#!/usr/bin/env python
"""Rational vs polynomial basis functions: RMS e(t) per axis and trial, on the emulator or the linear model.

Both learners run ILC for ``--trials`` trials on the same reference (default: the
training reference "A: y 1 mm" of the task-flexibility cases) from zero numerator
parameters, with the same numerator basis, the full structure (58) with the multirate
ZOH differentiator (23), and the same learning model S G_d:

* **polynomial**: the fixed-structure basis ILC of eqs. (43)-(46),
  u_ff = Psi theta (:class:`sdff.ilc.NormOptimalILC`);
* **rational**: u_ff = A(theta_a)^{-1} Psi theta_b with a learned denominator of order
  ``--den-order`` per input in the backward difference (the paper's outlook, Section 7;
  Bolder and Oomen, IEEE TCST 23(2), 2015), learned by the linearised
  Steiglitz-McBride/Gauss-Newton step of :mod:`sdff.rational`, every input's denominator
  starting at (1 + tau0 delta)^order.

On the emulator (``--plant emulator``, :func:`hil.campaign.task_flexibility.emulator_case`) the plant
has the flexible beam's modes, which the rigid-body polynomial structure cannot
represent; the rational basis can shape its feedforward with the learned poles. The
printed table has one row per trial: RMS e(t) per axis for each learner (RMS e[k] on a
runner without a fine grid), then the learned denominators.

Usage::

    .venv/bin/python scripts/rational_comparison.py [--plant emulator|linear]
        [--profile ideal|experiment] [--trials 10] [--den-order 1] [--tau0 1e-3]
        [--reference NAME] [--json out.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's sdff and hil

import argparse
import json
import math
import time
from typing import Any

import numpy as np


def _case(args: argparse.Namespace) -> dict[str, Any]:
    if args.plant == "emulator":
        from hil.campaign.task_flexibility import emulator_case

        return emulator_case(profile=args.profile, rational=True, rational_den_order=args.den_order,
                             rational_tau0=args.tau0)
    from sdff.flexibility import LearnerFactory
    from sdff.paper.beam_flexibility import linear_beam_case
    from sdff.rational import RationalBasisILC

    case = linear_beam_case(rational_tau0=args.tau0)
    st, diff, model = case["structure"], case["differentiator"], case["model"]
    order, tau0 = args.den_order, args.tau0

    def rational(ref: Any, N: int) -> RationalBasisILC:
        return RationalBasisILC(st.basis(ref, diff, N), model, den_order=order, names=st.names)

    def initial(lr: RationalBasisILC) -> np.ndarray:
        a = [math.comb(order, l) * tau0**l for l in range(1, order + 1)]
        return np.concatenate([np.zeros(lr.n_b), np.tile(a, lr.n_u)])

    case["learners"]["rational"] = LearnerFactory(rational, initial)
    return case


def compare(args: argparse.Namespace) -> dict[str, Any]:
    """Run both learners; returns the JSON-friendly result (see :func:`main`)."""
    from sdff.learning import NormDivergence, learn

    case = _case(args)
    ref_name = args.reference or case["learn_on"]
    if ref_name not in case["references"]:
        raise SystemExit(f"--reference must be one of {sorted(case['references'])}; got {ref_name!r}")
    ref = case["references"][ref_name]
    axes = tuple(case["axis_names"])
    out: dict[str, Any] = {"plant": args.plant, "profile": args.profile if args.plant == "emulator" else None,
                           "reference": ref_name, "trials": args.trials, "den_order": args.den_order,
                           "tau0": args.tau0, "axis_names": list(axes), "learners": {}}
    for label, key in (("polynomial", "basis"), ("rational", "rational")):
        fac = case["learners"][key]
        runner = case["make_runner"](ref)
        ilc = fac.make(ref, int(runner.n_samples))
        t0 = time.perf_counter()
        res = learn(runner, ilc, fac.initial(ilc), args.trials, stop=NormDivergence(), learn_on_stop=False,
                    axis_names=axes).record
        rec: dict[str, Any] = {
            "rms_et": res.rms_et.tolist(), "rms_ek": res.rms_ek.tolist(),
            "stopped_early": res.stopped_early, "stop_reason": res.stop_reason,
            "theta_final": {n: float(v) for n, v in zip(res.names, res.theta_next)},
            "seconds": time.perf_counter() - t0,
        }
        if key == "rational":
            rec["halvings"] = [h["halvings"] for h in ilc.history]
            a = ilc._theta_a(res.theta_next)
            rec["denominators"] = {f"u{i}": a[i].tolist() for i in range(ilc.n_u)}
        out["learners"][label] = rec
    return out


def format_table(res: dict[str, Any], scale: float = 1e6) -> str:
    """One row per trial: RMS e(t) per axis and learner (e[k] where there is no fine grid)."""
    axes = res["axis_names"]
    labels = list(res["learners"])
    cols = [(lb, i, a) for lb in labels for i, a in enumerate(axes)]
    where = res["plant"] + (f", profile {res['profile']}" if res["profile"] else "")
    lines = [f"RMS e(t) [um / urad] per trial on {res['reference']!r} ({where}; "
             f"rational: denominator order {res['den_order']}, tau0 = {res['tau0']:g} s)",
             f"{'trial':>5} " + " ".join(f"{lb + ' ' + a:>15}" for lb, _, a in cols)]
    n = max(len(r["rms_et"]) for r in res["learners"].values())
    for j in range(n):
        cells = []
        for lb, i, _ in cols:
            r = res["learners"][lb]
            if j >= len(r["rms_et"]):
                cells.append(f"{'-':>15}")
                continue
            v = r["rms_et"][j][i]
            if v is None or not math.isfinite(v):
                v = r["rms_ek"][j][i]
            cells.append(f"{v * scale:>15.4g}" if v is not None and math.isfinite(v) else f"{'nan':>15}")
        lines.append(f"{j:>5} " + " ".join(cells))
    for lb, r in res["learners"].items():
        if r["stopped_early"]:
            lines.append(f"{lb}: stopped early: {r['stop_reason']}")
    rat = res["learners"].get("rational")
    if rat is not None:
        dens = "; ".join(f"{u}: " + ", ".join(f"a{l + 1} = {v:.4g} s^{l + 1}" for l, v in enumerate(c))
                         for u, c in rat["denominators"].items())
        lines.append(f"rational: learned denominators 1 + a1 delta + ... per input: {dens}; "
                     f"step halvings per update {rat['halvings']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--plant", choices=["emulator", "linear"], default="emulator",
                    help="the MuJoCo emulator (1 um quantisation) or the section-6 linear model")
    ap.add_argument("--profile", choices=["ideal", "experiment"], default="ideal",
                    help="the emulator's realism profile (with --plant emulator)")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--den-order", type=int, default=1, help="denominator order per input (>= 1)")
    ap.add_argument("--tau0", type=float, default=1e-3, help="initial time constant of every denominator, s (> 0)")
    ap.add_argument("--reference", default=None, help="reference name (default: the training reference)")
    ap.add_argument("--json", dest="json_path", default=None)
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error("--trials must be >= 1")
    if args.den_order < 1:
        ap.error("--den-order must be >= 1")
    if not (args.tau0 > 0 and math.isfinite(args.tau0)):
        ap.error("--tau0 must be a finite number > 0")
    t0 = time.perf_counter()
    res = compare(args)
    print(format_table(res))
    print(f"({time.perf_counter() - t0:.1f} s)")
    if args.json_path:
        with open(args.json_path, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
