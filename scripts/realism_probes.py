"""Probes behind docs/realism.md sections 4 and 5: paper-sim candidates and convergence.

``candidates``
    The R_z gain (a) and y gain (b) of the ideal profile without sensor quantisation, plus
    one change per row (docs/realism.md, section 4): true e(t), final = mean of the last 3
    trials. Some rows change BeamParameters fields the scenario's ``[plant]`` table does
    not expose (actuator and sensor offsets, the MIMO sensor pair): this script lets them
    through for the probe only.
``convergence``
    Trials until the measured RMS e(t) stays within max(1.1 x, final + 3 std) of its final
    level (mean of trials 11-20), per profile and variant; with ``--model-gain g`` the
    learning model G_d is g x the machine's design model (``machine_design_model``, the nominal
    rigid body: an identification error), designed without the design cache.

The ``offset alone`` rows keep everything symmetric (``BeamParameters.symmetric``) but the
suspension's x offset: their full-structure R_z residual against the as-built one is the share of
the as-built residual that a rigid coupling leaves; the rest is the flexible share.

Usage::

    python scripts/realism_probes.py candidates [--trials 10] [--write-docs | --docs-dir DIR] [--small]
    python scripts/realism_probes.py ranges [--write-docs | --docs-dir DIR]
    python scripts/realism_probes.py convergence [--model-gain 1 1.5 2 3] [--trials 20] [--small]
        [--write-docs | --docs-dir DIR]

``--write-docs`` writes the fragments ``realism-candidates`` (the table of docs/realism.md
section 4) and ``realism-shares`` (the rigid and flexible shares) into ``docs/generated``;
``--docs-dir DIR`` into DIR; ``--small`` runs two rows of 4 trials (the tests). ``convergence
--write-docs`` writes ``realism-convergence`` (per profile and variant, model gain 1) and
``realism-convergence-gain`` (the ideal profile's full + multirate per model gain; ``--small``: 4
trials of the ideal profile's full + multirate only).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil

import hil.campaign.learn as learn  # noqa: E402
import hil.campaign.scenario as scen  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import markdown_table, write_fragment  # noqa: E402

Q0 = {"sensor": {"quantization": 0.0}}
SYM = {"suspension_x_offset": 0.0, "coil_mass": [0.0125] * 3}
FULL_SYM = {**SYM, "actuator_x_offset": [0.0] * 3, "sensor_x_offset": [0.0] * 5}
CANDIDATES = {
    "as built": {},
    "+ coupling masses": {"effects": {"coupling": True}},
    "+ amplifier 2 kHz": {"effects": {"amplifier": True}},
    "+ k_f mismatch": {"effects": {"mismatch": True}},
    "+ amplifier, mismatch, coupling": {"effects": {"amplifier": True, "mismatch": True, "coupling": True}},
    "beam damping x3.75": {"plant": {"kelvin_voigt_time": 3e-4}},
    "E = 100 GPa": {"plant": {"youngs_modulus": 1e11}},
    "40 g coils": {"plant": {"coil_mass": [0.04, 0.042, 0.04]}},
    "symmetric suspension and coils": {"plant": SYM},
    "symmetric + coupling masses": {"plant": SYM, "effects": {"coupling": True}},
    "fully symmetric + coupling masses": {"plant": FULL_SYM, "effects": {"coupling": True}},
    "suspension offset 2 mm alone": {"plant": {**FULL_SYM, "suspension_x_offset": 2e-3}},
    "suspension offset 4 mm alone (as built)": {"plant": {**FULL_SYM, "suspension_x_offset": 4e-3}},
    "suspension offset 8 mm alone": {"plant": {**FULL_SYM, "suspension_x_offset": 8e-3}},
    "sensors s1 / s4": {"plant": {"mimo_sensors": [0, 3]}},
    "delay 1 + 1 tick": {"effects": {"delay": True}},
    "DAC 16 bit": {"effects": {"dac": True}},
}
VARIANTS = (("full", "multirate"), ("diagonal", "multirate"), ("full", "backward"))
_PROBE_FIELDS = ("actuator_x_offset", "sensor_x_offset", "mimo_sensors")


def _open_plant_table() -> None:
    """Let the probe's extra BeamParameters fields through the scenario's [plant] check (the beam's
    ``[parameters]`` table, opened in this process only)."""
    from hil.model.machine import load_machine

    table = load_machine(None).parameters  # the cached description's dict: every build shares it
    for k in _PROBE_FIELDS:
        table.setdefault(k, {"low": -0.01, "high": 0.01, "length": 0, "unit": ""})
    orig = scen._plant

    def _plant(flat: dict, ranges: dict) -> tuple:
        extra = {k: v for k, v in flat.items() if k[len("plant."):] in _PROBE_FIELDS}
        out = orig({k: v for k, v in flat.items() if k not in extra}, ranges)
        more = []
        for k, v in extra.items():
            name = k[len("plant."):]
            v = [int(i) for i in v] if name == "mimo_sensors" else v
            more.append((name, tuple(v) if isinstance(v, list) else v))
        return tuple(out) + tuple(more)

    _plant.probe = True
    scen._plant = _plant


def _campaign(overrides: dict, root: Path, tag: str) -> list[dict]:
    sc = scen.resolve_scenario(None, overrides)
    return learn.run_campaign(sc, root / tag, figures=False, rerun="off")["trials"]


def _final(ov: dict, trials: int, root: Path, tag: str) -> dict:
    """Final true RMS e(t) per axis (mean of the last 3 trials) of the three variants."""
    fin = {}
    for st, df in VARIANTS:
        tr = [t for t in _campaign({**Q0, **ov, "structure": st, "differentiator": df, "trials": trials},
                                   root, f"{tag}_{st}_{df}") if not t["aborted"]]
        if len(tr) < 3:
            raise RuntimeError(f"{tag}: fewer than 3 trials completed ({st}, {df})")
        fin[st, df] = {a: float(np.mean([t["rms_et_true"][a] for t in tr[-3:]])) for a in ("y", "rz")}
    return fin


def candidates(trials: int, rows: list[str]) -> dict[str, dict]:
    """The final residuals of each candidate row (module docstring); prints one line per row."""
    _open_plant_table()
    root = Path(tempfile.mkdtemp(prefix="paper_sim_"))
    print(f"{'build (ideal, no quantiser)':40s}{'R_z gain':>10s}{'y gain':>8s}{'full-mr y nm':>14s}"
          f"{'full-mr rz nrad':>17s}{'diag rz nrad':>14s}")
    out = {}
    for i, name in enumerate(rows):
        fin = _final(CANDIDATES[name], trials, root, str(i))
        out[name] = fin
        fm, dm = fin["full", "multirate"], fin["diagonal", "multirate"]
        print(f"{name:40s}{dm['rz'] / fm['rz']:10.3g}{fin['full', 'backward']['y'] / fm['y']:8.3g}"
              f"{fm['y'] * 1e9:14.3g}{fm['rz'] * 1e9:17.3g}{dm['rz'] * 1e9:14.3g}", flush=True)
    return out


def candidates_table(res: dict[str, dict], trials: int) -> str:
    """The Markdown table of docs/realism.md section 4."""
    rows = []
    for name, fin in res.items():
        fm, dm, fb = fin["full", "multirate"], fin["diagonal", "multirate"], fin["full", "backward"]
        rows.append([name, f"{dm['rz'] / fm['rz']:,.3g}", f"{fb['y'] / fm['y']:.3g}", f"{fm['y'] * 1e9:.3g}",
                     f"{fm['rz'] * 1e9:.3g}", f"{dm['rz'] * 1e9:.3g}"])
    head = ["build (ideal profile, `[sensor] quantization = 0`, plus ...)", "R_z gain (a)", "y gain (b)",
            "full, multirate: y [nm]", "full, multirate: R_z [nrad]", "diagonal, multirate: R_z [nrad]"]
    return (f"True RMS e(t), mean of the last 3 of {trials} trials per campaign.\n\n"
            + markdown_table(head, rows))


def shares_text(res: dict[str, dict]) -> str:
    """The rigid and flexible shares of the as-built full-structure R_z residual (module docstring)."""
    asb = res.get("as built")
    if asb is None:
        return "(the as-built row was not run)"
    lines = []
    r0 = asb["full", "multirate"]["rz"]
    for name, fin in res.items():
        if "alone" not in name:
            continue
        r, d = fin["full", "multirate"]["rz"], fin["diagonal", "multirate"]["rz"]
        lines.append(f"- {name}: full-structure R_z residual {r * 1e9:.3g} nrad = 1/{d / r:,.0f} of its diagonal "
                     f"error, {100 * r / r0:.0f} % of the as-built residual ({r0 * 1e9:.3g} nrad).")
    if "suspension offset 4 mm alone (as built)" in res:
        r = res["suspension offset 4 mm alone (as built)"]["full", "multirate"]["rz"]
        d0 = asb["diagonal", "multirate"]["rz"]
        flex = max(r0 - r, 0.0)
        line = (f"- So the rigid coupling of the as-built suspension offset leaves {100 * r / r0:.0f} % of the "
                f"as-built full-structure R_z residual; the flexible coupling leaves at most the rest, "
                f"{100 * flex / r0:.0f} % ({flex * 1e9:.2g} nrad, {flex / d0:.2g} of the diagonal error)")
        fs = res.get("fully symmetric + coupling masses")
        if fs is not None:
            g = fs["diagonal", "multirate"]["rz"] / fs["full", "multirate"]["rz"]
            line += (f". A purely flexible coupling (the fully symmetric beam with coupling masses) leaves 1/{g:.3g} "
                     f"of its diagonal error, so the flexible part of the as-built coupling is about "
                     f"{g:.3g} x {flex / d0:.2g} = {100 * g * flex / d0:.2g} % of it")
        lines.append(line + ".")
    return "\n".join(lines) if lines else "(no offset-alone rows were run)"


def _val(v) -> str:
    return " / ".join(f"{x:g}" for x in v) if isinstance(v, (list, tuple)) else f"{v:g}"


def ranges_table() -> str:
    """The range table of docs/realism.md section 2 from hil.plant.effects.RANGES (no computation)."""
    from hil.plant.effects import PHYSICAL_LIMITS, range_table

    rows = [[r["effect"], f"`{r['key']}`", _val(r["low"]), _val(r["nominal"]), _val(r["high"]), r["unit"],
             "yes" if r["named_by_paper"] else "**no: off**", "**assumption**" if r["assumption"] else "source",
             r["source"]] for r in range_table()]
    head = ["effect", "value (key)", "low", "nominal", "high", "unit", "named by the paper", "basis", "source"]
    lim = [[f"`{x.field}`", f"{x.low:g}", f"{x.high:g}", x.unit, x.why] for x in PHYSICAL_LIMITS]
    return (markdown_table(head, rows) + "\n\nPhysical ranges (`hil.plant.effects.PHYSICAL_LIMITS`): a non-zero value "
            "outside them is refused before anything runs.\n\n"
            + markdown_table(["value", "low", "high", "unit", "why"], lim))


def _converged_at(v: np.ndarray) -> int:
    """The trial (1-based) from which the RMS stays within max(1.1 x, final + 3 std) of the final level,
    final = the mean of the second half of the campaign (trials 11-20 of 20)."""
    fin = v[len(v) // 2:]
    thr = max(1.1 * fin.mean(), fin.mean() + 3 * fin.std())
    return next(i for i in range(len(v)) if (v[i:] <= thr).all()) + 1


PROFILES = {"ideal (1 um quantiser)": {}, "ideal, no quantiser": Q0, "experiment (nominal)": {"profile": "experiment"}}


def convergence(gains: list[float], trials: int = 20, profiles: list[str] | None = None,
                variants: tuple = VARIANTS) -> dict:
    """Trials to converge (module docstring): ``{"profiles": {(profile, st, df): {"y": n, "rz": n}},
    "gains": {g: {"y": n, "rz": n}}}``; the profiles at model gain 1, the other gains on the ideal
    profile, full structure + multirate (a gain of 1 is in both without a second run)."""
    import os

    import hil.linear.control_design as cd
    import hil.linear.design_cache as dcache

    root = Path(tempfile.mkdtemp(prefix="convergence_"))
    orig, cache = cd.machine_design_model, os.environ.get("HIL_CACHE_DIR")
    out: dict = {"profiles": {}, "gains": {}, "trials": trials}

    def one(g: float, name: str, st: str, df: str) -> dict:
        if g != 1.0:  # the learning model G_d scaled by g: designed now (the design cache holds g = 1)
            cd.machine_design_model = lambda m, Ts=None, g=g: orig(m, Ts) * g
            os.environ["HIL_CACHE_DIR"] = "off"
            dcache._memory.clear()  # the process's designs of g = 1 (and never keep a scaled one)
        try:
            tr = _campaign({**PROFILES[name], "structure": st, "differentiator": df, "trials": trials}, root,
                           f"{g}_{name}_{st}_{df}".replace(" ", "_").replace(",", "").replace("(", "").replace(")", ""))
        finally:
            if g != 1.0:
                dcache._memory.clear()
            cd.machine_design_model = orig
            if cache is None:
                os.environ.pop("HIL_CACHE_DIR", None)
            else:
                os.environ["HIL_CACHE_DIR"] = cache
        n = {a: _converged_at(np.array([t["rms_et"][a] for t in tr])) for a in ("y", "rz")}
        print(f"model gain {g:4.2g}  {name:24s} {st:8s} {df:9s} converged at trial y {n['y']:2d}, R_z {n['rz']:2d}",
              flush=True)
        return n

    for name in profiles or list(PROFILES):
        for st, df in variants:
            out["profiles"][name, st, df] = one(1.0, name, st, df)
    for g in gains:
        key = ("ideal (1 um quantiser)", "full", "multirate")
        out["gains"][g] = out["profiles"][key] if g == 1.0 and key in out["profiles"] else one(g, key[0], "full",
                                                                                                "multirate")
    return out


def convergence_tables(res: dict) -> tuple[str, str]:
    """The two fragments of docs/realism.md section 5: per profile and variant; per model gain."""
    T = res["trials"]
    names = list(dict.fromkeys(k[0] for k in res["profiles"]))
    cols = list(dict.fromkeys((st, df) for _, st, df in res["profiles"]))
    head = ["profile"] + [f"{st} + {df}: y / R_z" for st, df in cols]
    rows = [[n] + [("{y} / {rz}".format(**res["profiles"][n, st, df]) if (n, st, df) in res["profiles"] else "-")
                   for st, df in cols] for n in names]
    a = (f"Trial at which the measured RMS e(t) stays within max(1.1 x, final + 3 std) of its final level "
         f"(final: mean of trials {T // 2 + 1}-{T}), {T}-trial campaigns, model gain 1:\n\n" + markdown_table(head, rows))
    g = markdown_table(["model gain g (G_d = g x the nominal rigid body)", "y", "R_z"],
                       [[f"{k:g}", v["y"], v["rz"]] for k, v in res["gains"].items()])
    b = (f"The same with the learning model scaled by g (ideal profile, full + multirate, {T} trials):\n\n" + g)
    return a, b


SMALL_ROWS = ["as built", "suspension offset 4 mm alone (as built)"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("candidates", help="paper-sim candidate builds (section 4)")
    c.add_argument("--trials", type=int, default=10)
    c.add_argument("--small", action="store_true", help="two rows of 4 trials (a quick check)")
    c.add_argument("--write-docs", action="store_true", help="write docs/generated/realism-*.md")
    c.add_argument("--docs-dir", default=None, help="write the fragments into this folder")
    r = sub.add_parser("ranges", help="the range table of section 2 (from hil.plant.effects.RANGES)")
    r.add_argument("--write-docs", action="store_true", help="write docs/generated/realism-ranges.md")
    r.add_argument("--docs-dir", default=None, help="write the fragment into this folder")
    v = sub.add_parser("convergence", help="trials to converge per profile (section 5)")
    v.add_argument("--model-gain", type=float, nargs="+", default=[1.0])
    v.add_argument("--trials", type=int, default=20)
    v.add_argument("--small", action="store_true", help="4 trials, the ideal profile, full + multirate")
    v.add_argument("--write-docs", action="store_true", help="write docs/generated/realism-convergence*.md")
    v.add_argument("--docs-dir", default=None, help="write the fragments into this folder")
    args = ap.parse_args(argv)
    if args.cmd == "candidates":
        if args.small:
            args.trials = 4
        if args.trials < 4:
            ap.error(f"--trials must be >= 4 (final = mean of the last 3); got --trials {args.trials}")
        if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
            ap.error(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
        res = candidates(args.trials, SMALL_ROWS if args.small else list(CANDIDATES))
        if args.write_docs or args.docs_dir:
            write_fragment("realism-candidates", candidates_table(res, args.trials), docs_dir=args.docs_dir)
            write_fragment("realism-shares", shares_text(res), docs_dir=args.docs_dir)
    elif args.cmd == "ranges":
        table = ranges_table()
        print(table)
        if args.write_docs or args.docs_dir:
            write_fragment("realism-ranges", table, docs_dir=args.docs_dir)
    else:
        if not all(g > 0 for g in args.model_gain):
            ap.error(f"--model-gain values must be > 0; got {args.model_gain}")
        if args.small:
            args.trials = 4
        if args.trials < 4:
            ap.error(f"--trials must be >= 4; got --trials {args.trials}")
        if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
            ap.error(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
        res = convergence(args.model_gain, args.trials, ["ideal (1 um quantiser)"] if args.small else None,
                          VARIANTS[:1] if args.small else VARIANTS)
        if args.write_docs or args.docs_dir:
            a, b = convergence_tables(res)
            write_fragment("realism-convergence", a, docs_dir=args.docs_dir)
            write_fragment("realism-convergence-gain", b, docs_dir=args.docs_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
