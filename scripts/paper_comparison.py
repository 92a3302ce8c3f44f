"""The paper's comparisons (sections 6.4 and 6.5) on the emulator's realism profiles.

Runs, per profile (``ideal``, ``experiment``), three ILC campaigns of the paper's set-up
(section 6.2; W_e = I, W_ff = W_dff = 0):

* 6.4: diagonal (57) vs full (58) structure, both with the multirate ZOH differentiator (23);
* 6.5: backward (6) vs multirate ZOH (23) differentiator, both with the full structure;

and prints one table next to the paper's numbers (Mae et al. 2025, sections 6.4-6.5):

(a) R_z gain of the full over the diagonal structure: RMS e(t) R_z (diagonal) / (full);
(b) y gain of the multirate ZOH over the backward differentiator: RMS e(t) y (backward) /
    (multirate);
(c) error scale "experiment / simulation" per axis: the experiment profile's RMS e(t) over
    the ideal profile's, for the full structure with the multirate differentiator (6.4)
    and with the backward one (6.5).

"Final" RMS is the mean over the last ``--last`` trials (default 5: the random effects make
single trials scatter). Both e(t) views are given: measured (what the 1024 Hz sensors
report, as the paper's figures) and true (from the noise-free positions).

An ablation then switches each effect of the experiment profile off in turn, and each
effect (named by the paper or not) on alone on the ideal profile, and shows what that does
to (a), (b) and (c). The findings as distributions over the effects' sourced ranges are
``hil findings`` (docs/realism.md); this script is the nominal point and its ablation.

Usage::

    python scripts/paper_comparison.py [--trials 20] [--last 5] [--out DIR] [--json]
                                       [--no-ablation] [--ablation-trials N] [--seed 0]

``--seed`` seeds the random effects (sensor noise, floor) of every campaign (the scenario's
``seed``); the ideal profile has none, so its results do not depend on it.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil, not an installed one

from hil.campaign.learn import run_campaign  # noqa: E402
from hil.plant.effects import EFFECT_NAMES, EXPERIMENT  # noqa: E402
from hil.campaign.scenario import resolve_scenario  # noqa: E402

#: The paper's numbers (sections 6.4-6.5): simulation and experiment.
PAPER = {
    "simulation": {"a_rz_gain_full_over_diagonal": 100.0, "b_y_gain_multirate_over_backward": 5.0,
                   "c_scale_y_6.4": 1.0, "c_scale_rz_6.4": 1.0, "c_scale_y_6.5": 1.0, "c_scale_rz_6.5": 1.0},
    "experiment": {"a_rz_gain_full_over_diagonal": 10.0, "b_y_gain_multirate_over_backward": "a little",
                   "c_scale_y_6.4": 10.0, "c_scale_rz_6.4": 4.0, "c_scale_y_6.5": 10.0, "c_scale_rz_6.5": 20.0},
}
CAMPAIGNS = {"full_multirate": ("full", "multirate"), "diagonal_multirate": ("diagonal", "multirate"),
             "full_backward": ("full", "backward")}


def final_rms(trials: list[dict], last: int) -> dict[str, dict[str, float]]:
    """Mean RMS e(t) (measured and true) per axis over the last ``last`` trials."""
    good = [t for t in trials if not t["aborted"]][-last:]
    if not good:
        raise RuntimeError("every trial of the campaign aborted")
    return {view: {a: float(np.mean([t[key][a] for t in good])) for a in ("y", "rz")}
            for view, key in (("measured", "rms_et"), ("true", "rms_et_true"))}


def run_set(profile: str, effects: dict[str, bool], trials: int, last: int, root: Path,
            tag: str, seed: int = 0) -> dict[str, Any]:
    """The three campaigns of one profile / effect set; their final RMS and statuses."""
    out = {}
    for name, (st, df) in CAMPAIGNS.items():
        sc = resolve_scenario(None, {"structure": st, "differentiator": df, "trials": trials, "seed": seed,
                                     "profile": profile, "effects": dict(effects)})
        s = run_campaign(sc, root / f"{tag}_{name}", figures=False)
        out[name] = {"status": s["status"], **final_rms(s["trials"], last)}
    return out


def ratios(ideal: dict, exp: dict | None, view: str) -> dict[str, float]:
    """(a), (b) of ``exp`` (or of ``ideal`` when ``exp`` is None) and (c) exp / ideal."""
    x = ideal if exp is None else exp
    r = {"a_rz_gain_full_over_diagonal": x["diagonal_multirate"][view]["rz"] / x["full_multirate"][view]["rz"],
         "b_y_gain_multirate_over_backward": x["full_backward"][view]["y"] / x["full_multirate"][view]["y"]}
    for sec, name in (("6.4", "full_multirate"), ("6.5", "full_backward")):
        for a in ("y", "rz"):
            r[f"c_scale_{a}_{sec}"] = x[name][view][a] / ideal[name][view][a]
    return r


def _fmt(v: Any) -> str:
    return f"{v:10.3g}" if isinstance(v, float) else f"{str(v):>10}"


def table(rows: dict[str, dict[str, Any]]) -> str:
    keys = list(next(iter(rows.values())))
    lines = [f"{'quantity':34s}" + "".join(f"{c:>22s}" for c in rows)]
    for k in keys:
        lines.append(f"{k:34s}" + "".join(f"{_fmt(rows[c][k]):>22s}" for c in rows))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20, help="ILC trials per campaign [20]")
    ap.add_argument("--last", type=int, default=5, help="final RMS = mean over the last N trials [5]")
    ap.add_argument("--out", type=Path, default=None, help="folder for the run folders [a temp folder]")
    ap.add_argument("--no-ablation", action="store_true", help="skip the ablation")
    ap.add_argument("--ablation-trials", type=int, default=None, help="trials per ablation campaign [--trials]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random effects (scenario seed) [0]")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.last < 1:
        ap.error(f"--trials and --last must be >= 1; got --trials {args.trials}, --last {args.last}")
    root = args.out or Path(tempfile.mkdtemp(prefix="paper_comparison_"))
    root.mkdir(parents=True, exist_ok=True)
    log = (lambda *a: print(*a, file=sys.stderr, flush=True))
    log(f"run folders: {root}")
    sd = args.seed
    res = {p: run_set(p, {}, args.trials, args.last, root, p, sd) for p in ("ideal", "experiment")}
    out: dict[str, Any] = {"trials": args.trials, "last": args.last, "seed": sd, "run_root": str(root),
                           "campaigns": res, "paper": PAPER}
    for view in ("measured", "true"):
        out[f"table_{view}"] = {"paper simulation": PAPER["simulation"], "paper experiment": PAPER["experiment"],
                                "emulator ideal": ratios(res["ideal"], None, view),
                                "emulator experiment": ratios(res["ideal"], res["experiment"], view)}
    if not args.no_ablation:
        n_ab = args.ablation_trials or args.trials
        ideal = res["ideal"] if n_ab == args.trials else run_set("ideal", {}, n_ab, min(args.last, n_ab), root,
                                                                  "ablation_ideal", sd)
        ab = {}
        for eff in [e for e, on in EXPERIMENT.enabled().items() if on]:
            log(f"ablation: experiment without {eff}")
            r = run_set("experiment", {eff: False}, n_ab, min(args.last, n_ab), root, f"without_{eff}", sd)
            ab[f"without {eff}"] = {v: ratios(ideal, r, v) for v in ("measured", "true")}
        for eff in EFFECT_NAMES:
            log(f"ablation: ideal with only {eff}")
            r = run_set("ideal", {eff: True}, n_ab, min(args.last, n_ab), root, f"only_{eff}", sd)
            ab[f"only {eff}"] = {v: ratios(ideal, r, v) for v in ("measured", "true")}
        out["ablation"] = ab
        out["ablation_trials"] = n_ab
    if args.json:
        print(json.dumps(out, indent=2, default=float))
        return 0
    for view in ("measured", "true"):
        label = "measured (sensors)" if view == "measured" else "true (noise-free position)"
        print(f"\nfinal RMS e(t), {label}; mean of the last {args.last} of {args.trials} trials")
        print(table(out[f"table_{view}"]))
    if "ablation" in out:
        for view in ("measured", "true"):
            print(f"\nablation ({view} e(t), {out['ablation_trials']} trials): experiment profile with one "
                  f"effect off, and the ideal profile with one effect on")
            print(table({k: v[view] for k, v in out["ablation"].items()}) if False else
                  _ablation_table(out["ablation"], view))
    return 0


def _ablation_table(ab: dict, view: str) -> str:
    keys = list(next(iter(ab.values()))[view])
    short = {"a_rz_gain_full_over_diagonal": "(a) Rz", "b_y_gain_multirate_over_backward": "(b) y",
             "c_scale_y_6.4": "(c) y 6.4", "c_scale_rz_6.4": "(c) rz 6.4", "c_scale_y_6.5": "(c) y 6.5",
             "c_scale_rz_6.5": "(c) rz 6.5"}
    lines = [f"{'set':28s}" + "".join(f"{short.get(k, k):>12s}" for k in keys)]
    for name, v in ab.items():
        lines.append(f"{name:28s}" + "".join(f"{v[view][k]:12.3g}" for k in keys))
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
