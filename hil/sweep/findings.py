"""The paper's findings of sections 6.4 and 6.5 as distributions over a sweep's draws.

A findings sweep (``docs/sweeps/experiment.toml``) runs, for every draw of the realism
effects, the four campaigns of the grid structure x differentiator; each draw (``sample``)
is the same machine and noise in every variant. Per draw, with "final" the mean RMS over
the last ``last`` trials of a campaign (measured e(t) unless said otherwise):

(a) R_z gain of interaction compensation (6.4): RMS e_Rz diagonal (57) / full (58), both with
    the multirate ZOH differentiator (23). Paper: ~100 (simulation), ~10 (experiment).
(b) y gain of the sampled-data differentiator (6.5): RMS e_y backward (6) / multirate (23),
    both full. Paper: ~5 (simulation), "a little" (experiment).
(c) error scales experiment / simulation per axis: the draw's RMS over the simulation
    sweep's (``--simulation``), full + multirate (6.4; paper ~10 y, ~4 R_z) and full +
    backward (6.5; paper ~10 y, ~20 R_z).
(d) intersample: RMS e(t) / RMS e[k] of full + multirate per axis; the paper reports them
    "approximately the same" (6.4).

and the fraction of draws in which each qualitative finding holds: (a) > 1, (b) > 1,
(d) within :data:`INTERSAMPLE_TOLERANCE` of 1 on both axes, and (c) > 1 on both axes.

**Per DAC class.** The DAC's word length decides the qualitative findings (docs/realism.md), so
every fraction and median is also given per class of the draws' DAC step (:func:`dac_class`:
"16-bit", "12-bit", "no DAC" over the machine's +-current limit). The fraction over all draws
weights each class by its share of the draws, which is the sweep's own choice (its ``[random]``
table's distribution of ``effects.dac_resolution``), not a property of the machine: the
weights are reported next to it.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hil.model.machine import DEFAULT_MACHINE

__all__ = ["PAPER", "TITLES", "PAPER_MACHINE", "finding_axes", "INTERSAMPLE_TOLERANCE", "FindingsError", "Finding", "load_finals",
           "compute_findings", "findings_table", "findings_figure", "dac_class"]

#: The paper's numbers (sections 6.4-6.5); None where it gives no number.
PAPER: dict[str, dict[str, float | None]] = {
    "a_rz_gain": {"simulation": 100.0, "experiment": 10.0},
    "b_y_gain": {"simulation": 5.0, "experiment": None},  # "improved a little"
    "c_scale_y_6.4": {"simulation": 1.0, "experiment": 10.0},
    "c_scale_rz_6.4": {"simulation": 1.0, "experiment": 4.0},
    "c_scale_y_6.5": {"simulation": 1.0, "experiment": 10.0},
    "c_scale_rz_6.5": {"simulation": 1.0, "experiment": 20.0},
    "d_et_over_ek_y": {"simulation": 1.0, "experiment": 1.0},
    "d_et_over_ek_rz": {"simulation": 1.0, "experiment": 1.0},
}
#: What each finding is, for the panels' titles (a finding without an entry is titled by its name).
TITLES: dict[str, str] = {
    "a_rz_gain": "(a) R_z gain of interaction compensation,\nRMS e_Rz diagonal (57) / full (58)",
    "b_y_gain": "(b) y gain of the sampled-data differentiator,\nRMS e_y backward (6) / multirate (23)",
    "c_scale_y_6.4": "(c) y error, experiment / simulation,\nfull + multirate (6.4)",
    "c_scale_rz_6.4": "(c) R_z error, experiment / simulation,\nfull + multirate (6.4)",
    "c_scale_y_6.5": "(c) y error, experiment / simulation,\nfull + backward (6.5)",
    "c_scale_rz_6.5": "(c) R_z error, experiment / simulation,\nfull + backward (6.5)",
    "d_et_over_ek_y": "(d) intersample y,\nRMS e(t) / RMS e[k], full + multirate",
    "d_et_over_ek_rz": "(d) intersample R_z,\nRMS e(t) / RMS e[k], full + multirate",
}
#: The machine the paper's findings are about: the flexible beam (the default machine).
PAPER_MACHINE: str = DEFAULT_MACHINE


@functools.cache
def finding_axes() -> tuple[str, str]:
    """The axes the findings are about, from the paper machine's ``machine.toml``: the main axis (b) and the
    axis the interaction compensation acts on (a)."""
    from hil.model.machine import machine_folder, _from_toml, _read_toml

    folder = machine_folder(PAPER_MACHINE)
    axes = _from_toml(_read_toml(folder / "machine.toml"), folder).axis_names
    return axes[0], axes[1]


def __getattr__(name: str) -> Any:
    if name == "FINDING_AXES":  # the axes of the paper's machine (read from its folder)
        return finding_axes()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
#: RMS e(t) / RMS e[k] counts as "approximately the same" within 1 +- this (decided with the
#: held-out list of docs/realism.md, before the sweep ran).
INTERSAMPLE_TOLERANCE: float = 0.25
#: The findings' tags of the main axis and the interaction axis, as the keys of :data:`PAPER` spell them (the
#: paper's y and R_z): parts of the findings' names, not axis names of a machine.
_TAGS = tuple(k[len("d_et_over_ek_"):] for k in PAPER if k.startswith("d_et_over_ek_"))
_VARIANTS = {"full_multirate": ("full", "multirate"), "diagonal_multirate": ("diagonal", "multirate"),
             "full_backward": ("full", "backward")}


class FindingsError(ValueError):
    """A sweep folder cannot give the findings (missing table, variants or points)."""


@dataclass(frozen=True)
class Finding:
    """One quantity over the draws.

    Attributes
    ----------
    name : str
    values : numpy.ndarray
        One value per draw (finite).
    paper_simulation, paper_experiment : float or None
    """

    name: str
    values: np.ndarray
    paper_simulation: float | None
    paper_experiment: float | None

    def band(self) -> tuple[float, float, float]:
        """Median, 5 % and 95 % quantiles."""
        q = np.quantile(self.values, [0.5, 0.05, 0.95])
        return float(q[0]), float(q[1]), float(q[2])

    def summary(self) -> dict[str, Any]:
        """JSON-friendly median, band, draws, and whether the paper's experiment lies in the band."""
        med, lo, hi = self.band()
        pe = self.paper_experiment
        return {"n": int(self.values.size), "median": med, "p05": lo, "p95": hi,
                "paper_simulation": self.paper_simulation, "paper_experiment": pe,
                "paper_in_band": None if pe is None else bool(lo <= pe <= hi)}


def _final(trials: Sequence[Mapping[str, Any]], last: int) -> dict[str, dict[str, float]]:
    good = [t for t in trials if not t.get("aborted")][-last:]
    if len(good) < last:
        raise FindingsError(f"a campaign has {len(good)} good trials, fewer than last={last}")
    return {view: {a: float(np.mean([t[view][a] for t in good])) for a in finding_axes()}
            for view in ("rms_et", "rms_et_true", "rms_ek")}


def dac_class(step: float, current_limit: float) -> str:
    """The class of a DAC step over the amplifier's +-``current_limit``: ``"N-bit"`` when the step is
    ``2 current_limit / 2**N`` for an integer N (to 1 %), ``"no DAC"`` for 0, else the step in A."""
    if not step:
        return "no DAC"
    bits = math.log2(2.0 * current_limit / step)
    n = round(bits)
    return f"{n}-bit" if abs(2.0**(bits - n) - 1.0) < 0.01 else f"DAC step {step:.3g} A"


def _draw_dac(sc: Mapping[str, Any]) -> str:
    """The DAC class of a point's scenario (its profile and effects, its machine's current limit)."""
    from hil.model.machine import load_machine
    from hil.plant.effects import profile_effects

    fx = profile_effects(sc.get("profile", "ideal"), sc.get("effects") or {})
    return dac_class(fx.dac_resolution, load_machine(sc.get("machine")).current_limit)


def _holds(vals: Mapping[str, np.ndarray], simulation: bool) -> dict[str, float]:
    """The fraction of draws in which each qualitative finding holds (module docstring)."""
    holds = {"full beats diagonal in R_z (a > 1)": float(np.mean(vals["a_rz_gain"] > 1)),
             "multirate beats backward in y (b > 1)": float(np.mean(vals["b_y_gain"] > 1)),
             f"e(t) ~ e[k] with multirate (|ratio - 1| <= {INTERSAMPLE_TOLERANCE:g}, both axes)": float(np.mean(
                 (np.abs(vals["d_et_over_ek_y"] - 1) <= INTERSAMPLE_TOLERANCE)
                 & (np.abs(vals["d_et_over_ek_rz"] - 1) <= INTERSAMPLE_TOLERANCE)))}
    if simulation:
        for sec in ("6.4", "6.5"):
            holds[f"experiment errors above the simulation's ({sec}, both axes)"] = float(np.mean(
                (vals[f"c_scale_y_{sec}"] > 1) & (vals[f"c_scale_rz_{sec}"] > 1)))
    return holds


def _check_beam(summary: Mapping[str, Any], run: Path) -> None:
    """The findings are the paper's, about the beam's axes (y, R_z): refuse another machine in one line."""
    from hil.campaign.records import RecordError, run_from_dict

    if "record_version" in summary:
        try:
            rec = run_from_dict(summary, run / "summary.json")
        except RecordError as exc:
            raise FindingsError(str(exc)) from None
        name, axes = repr(rec.machine.name), rec.axes
    else:  # a summary of before the typed records: its trials' axes
        trials = summary.get("trials") or [{}]
        name, axes = "of another machine", tuple((trials[0] or {}).get("rms_ek") or ())
    if tuple(axes) != finding_axes():
        raise FindingsError(f"the findings (a)-(d) are the paper's, about the axes of its machine {PAPER_MACHINE} "
                            f"({', '.join(finding_axes())}); {run} is machine {name} with axes "
                            f"({', '.join(axes)}): compare its runs with hil compare or its sweep's sweep.png")


def _sweep_rows(root: Path) -> list[dict[str, str]]:
    from hil.sweep.table import ResultsTable

    table = root / "results.csv"
    if not table.is_file():
        raise FindingsError(f"SWEEP_DIR must be a sweep folder with results.csv; got {str(root)!r}")
    return ResultsTable.read(table)


def load_finals(sweep_dirs: str | Path | Sequence[str | Path], last: int) -> dict[int, dict[str, Any]]:
    """Final RMS per draw and variant: ``{sample: {variant: {view: {axis: value}}}}``.

    Parameters
    ----------
    sweep_dirs : path or sequence of paths
        Sweep folders (``results.csv`` and ``points/``) of the same draws (the same
        ``[sweep] seed`` and ``[random]`` table): one sweep with a structure x differentiator
        grid, or one sweep per variant. A point's variant is read from its ``scenario.json``.
    last : int
        Final RMS = mean over the last ``last`` non-aborted trials (>= 1).

    Returns
    -------
    dict
        Only draws whose three compared variants (diagonal + multirate, full + multirate,
        full + backward) all completed.
    """
    if isinstance(last, bool) or not isinstance(last, int) or last < 1:
        raise FindingsError(f"last must be an integer >= 1; got last={last!r}")
    dirs = [sweep_dirs] if isinstance(sweep_dirs, (str, Path)) else list(sweep_dirs)
    if not dirs:
        raise FindingsError("give at least one SWEEP_DIR")
    names = {v: k for k, v in _VARIANTS.items()}
    out: dict[int, dict[str, Any]] = {}
    for d in dirs:
        root = Path(d)
        for r in _sweep_rows(root):
            if r["status"] != "completed":
                continue
            run = root / r["run_dir"]
            sc = json.loads((run / "scenario.json").read_text())
            key = names.get((sc["structure"], sc["differentiator"]))
            if key is None:
                continue
            summary = json.loads((run / "summary.json").read_text())
            _check_beam(summary, run)
            draw = out.setdefault(int(r["sample"]), {})
            draw[key] = _final(summary["trials"], last)
            draw.setdefault("dac", _draw_dac(sc))
    return {s: v for s, v in sorted(out.items()) if all(k in v for k in _VARIANTS)}


def _ratio_findings(draws: list[dict[str, Any]], view: str) -> dict[str, np.ndarray]:
    main, inter = finding_axes()
    fm = [d["full_multirate"][view] for d in draws]
    a = np.array([d["diagonal_multirate"][view][inter] for d in draws]) / np.array([f[inter] for f in fm])
    b = np.array([d["full_backward"][view][main] for d in draws]) / np.array([f[main] for f in fm])
    return {"a_rz_gain": a, "b_y_gain": b}


def compute_findings(finals: Mapping[int, Any], simulation: Mapping[int, Any] | None = None, *,
                     view: str = "rms_et") -> dict[str, Any]:
    """The findings (module docstring) of a sweep, optionally against a simulation sweep.

    Parameters
    ----------
    finals : mapping
        :func:`load_finals` of the experiment sweep (>= 1 draw).
    simulation : mapping, optional
        :func:`load_finals` of the simulation sweep; its draws are averaged (a deterministic
        simulation has one). Without it the scales (c) are left out.
    view : {"rms_et", "rms_et_true"}
        Measured (the paper's figures) or true e(t).

    Returns
    -------
    dict
        ``findings`` (name -> :class:`Finding`), ``holds`` (qualitative finding -> fraction
        of draws), ``n_draws``, ``view``, and ``simulation`` (its own (a), (b) when given).
    """
    if view not in ("rms_et", "rms_et_true"):
        raise FindingsError(f"view must be 'rms_et' or 'rms_et_true'; got view={view!r}")
    draws = list(finals.values())
    if not draws:
        raise FindingsError("the sweep has no draw with all of diagonal+multirate, full+multirate and "
                            "full+backward completed")
    vals = _ratio_findings(draws, view)
    axes = finding_axes()
    for ax, tag in zip(axes, _TAGS):
        vals[f"d_et_over_ek_{tag}"] = np.array([d["full_multirate"][view][ax] / d["full_multirate"]["rms_ek"][ax]
                                                for d in draws])
    sim_out = None
    if simulation:
        sim = list(simulation.values())
        mean = {k: {a: float(np.mean([s[k][view][a] for s in sim])) for a in axes} for k in _VARIANTS}
        for sec, k in (("6.4", "full_multirate"), ("6.5", "full_backward")):
            for ax, tag in zip(axes, _TAGS):
                vals[f"c_scale_{tag}_{sec}"] = np.array([d[k][view][ax] for d in draws]) / mean[k][ax]
        sim_out = {k: float(np.median(v)) for k, v in _ratio_findings(sim, view).items()}
        sim_out["final_rms"] = mean
    for k, v in vals.items():
        if not np.all(np.isfinite(v)):
            raise FindingsError(f"finding {k} is not finite in every draw (a zero RMS?)")
    findings = {k: Finding(k, v, PAPER[k]["simulation"], PAPER[k]["experiment"]) for k, v in vals.items()}
    labels = np.array([d.get("dac", "no DAC") for d in draws])
    by_dac = {}
    for lab in sorted(set(labels), key=lambda s: (len(s), s)):
        sel = labels == lab
        sub = {k: v[sel] for k, v in vals.items()}
        by_dac[str(lab)] = {"n_draws": int(sel.sum()), "weight": float(sel.mean()),
                            "holds": _holds(sub, bool(simulation)),
                            "median": {k: float(np.median(v)) for k, v in sub.items()}}
    return {"findings": findings, "holds": _holds(vals, bool(simulation)), "n_draws": len(draws), "view": view,
            "simulation": sim_out, "by_dac": by_dac}


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def findings_table(result: Mapping[str, Any]) -> str:
    """Plain-text table: each finding's median and 5-95 % band next to the paper's numbers."""
    lines = [f"{result['n_draws']} draws, {'measured' if result['view'] == 'rms_et' else 'true'} e(t)",
             f"{'quantity':18s}{'paper sim':>10s}{'paper exp':>10s}{'median':>10s}{'5 %':>10s}{'95 %':>10s}"
             f"{'paper exp in band':>19s}"]
    for k, f in result["findings"].items():
        s = f.summary()
        inb = "-" if s["paper_in_band"] is None else ("yes" if s["paper_in_band"] else "NO")
        lines.append(f"{k:18s}{_num(s['paper_simulation']):>10s}{_num(s['paper_experiment']):>10s}"
                     f"{_num(s['median']):>10s}{_num(s['p05']):>10s}{_num(s['p95']):>10s}{inb:>19s}")
    if result.get("simulation"):
        sim = result["simulation"]
        lines.append(f"simulation sweep: (a) {sim['a_rz_gain']:.3g}, (b) {sim['b_y_gain']:.3g}")
    lines.append("fraction of draws in which a qualitative finding holds:")
    lines += [f"  {v:6.1%}  {k}" for k, v in result["holds"].items()]
    by = result.get("by_dac") or {}
    if by:
        mix = ", ".join(f"{lab} {c['weight']:.0%}" for lab, c in by.items())
        lines.append(f"per DAC class (the all-draws fraction above weights the classes by their share of the draws, "
                     f"the sweep's choice: {mix}):")
        for lab, c in by.items():
            lines.append(f"  {lab} ({c['n_draws']} draws): median (a) {c['median']['a_rz_gain']:.3g}, "
                         f"(b) {c['median']['b_y_gain']:.3g}")
            lines += [f"    {v:6.1%}  {k}" for k, v in c["holds"].items()]
    return "\n".join(lines)


def findings_figure(result: Mapping[str, Any], path: str | Path) -> Path:
    """One panel per finding: the draws' histogram (log axis), the 5-95 % band, the paper's numbers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    items = list(result["findings"].values())
    ncol = 4
    nrow = math.ceil(len(items) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 3.0 * nrow), squeeze=False)
    for ax, f in zip(axes.flat, items):
        med, lo, hi = f.band()
        v = f.values
        edges = np.geomspace(min(v.min(), lo) * 0.9, max(v.max(), hi) * 1.1, 30)
        ax.hist(v, bins=edges, color="0.6")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())  # decade labels only (no overlapping minor labels)
        ax.axvspan(lo, hi, color="tab:blue", alpha=0.15, label="5-95 %")
        ax.axvline(med, color="tab:blue", lw=1.5, label="median")
        for val, c, lab in ((f.paper_experiment, "tab:red", "paper exp."), (f.paper_simulation, "k", "paper sim.")):
            if val is not None:
                ax.axvline(val, color=c, ls="--", lw=1.2, label=lab)
        ax.set_title(TITLES.get(f.name, f.name), fontsize=8, loc="left")
        ax.set_xlabel("ratio [-] (log)", fontsize=7)
        ax.set_ylabel("draws", fontsize=7)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(items):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    fig.suptitle(f"paper findings over {result['n_draws']} draws ({'measured' if result['view'] == 'rms_et' else 'true'}"
                 " e(t))", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def report(sweep_dirs: Sequence[str | Path], *, simulation: str | Path | None = None, last: int = 3,
           figure: str | Path | None = None) -> tuple[str, dict[str, Any]]:
    """The findings of sweeps as a text table and a JSON-friendly dict (``hil findings``).

    Parameters
    ----------
    sweep_dirs : sequence of paths
        The experiment sweeps (:func:`load_finals`).
    simulation : path, optional
        The simulation sweep (same variants); without it the scales (c) are left out.
    last : int
        Final RMS = mean of the last ``last`` trials.
    figure : path, optional
        Where to write the figure (:func:`findings_figure`, measured e(t)).

    Returns
    -------
    (str, dict)
        The tables (measured and true e(t)) and ``{"measured": ..., "true": ...}`` with each
        finding's :meth:`Finding.summary` and the fractions of draws.
    """
    finals = load_finals(sweep_dirs, last)
    sim = load_finals([simulation], last) if simulation is not None else None
    if sim is not None and not sim:
        raise FindingsError(f"the simulation sweep {str(simulation)!r} has no draw with all three variants completed")
    texts, obj = [], {"last": last, "sweeps": [str(d) for d in sweep_dirs],
                      "simulation": None if simulation is None else str(simulation)}
    for label, view in (("measured", "rms_et"), ("true", "rms_et_true")):
        res = compute_findings(finals, sim, view=view)
        texts.append(findings_table(res))
        obj[label] = {"n_draws": res["n_draws"], "holds": res["holds"], "simulation": res["simulation"],
                      "by_dac": res["by_dac"],
                      "findings": {k: f.summary() for k, f in res["findings"].items()}}
        if figure is not None and view == "rms_et":
            obj["figure"] = str(findings_figure(res, figure))
    return "\n\n".join(texts), obj
