"""The summary figure of a sweep (matplotlib PNG, from ``results.csv``).

Four panels, for the final RMS of the *true* e(t) (without sensor noise; the measured
e(t) when the true one is missing) of the points that ran (not ``failed``):

* top: its distribution per variant (grid combination) and axis, box plot plus points, log scale;
* bottom left: |Spearman rank correlation| between each varied numeric key (or element
  of a list-valued key) and the final RMS divided by the median of its variant (so the
  grid's own effect does not count), per axis -- which parameter matters most;
* bottom right: the final RMS against the most influential parameter (largest |rho|,
  on the axis where it is largest), one colour per variant.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.campaign.runfolder import atomic_write_bytes
from hil.sweep.spec import SweepSpec
from hil.sweep.table import METRIC_COLUMNS, ResultsTable

__all__ = ["sweep_figure", "influence"]

_AXES = ("y", "rz")
_UNITS = {"y": "m", "rz": "rad"}


def _float(s: str) -> float:
    try:
        return float(s) if s != "" else math.nan
    except ValueError:
        return math.nan


def _metric(rows: list[dict[str, str]], axis: str) -> tuple[str, np.ndarray]:
    for m in ("rms_et_true", "rms_et"):
        vals = np.array([_float(r.get(f"final_{m}_{axis}", "")) for r in rows])
        if np.isfinite(vals).any():
            return m, vals
    return "rms_et", np.full(len(rows), math.nan)


def influence(rows: list[dict[str, str]], param_columns: list[str], metric: np.ndarray) -> dict[str, float]:
    """|Spearman rho| of each numeric, non-constant parameter column with ``metric`` (NaNs skipped)."""
    from scipy.stats import spearmanr

    out = {}
    for c in param_columns:
        x = np.array([_float(r.get(c, "")) for r in rows])
        ok = np.isfinite(x) & np.isfinite(metric)
        if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(metric[ok]) == 0:
            continue
        rho = spearmanr(x[ok], metric[ok]).statistic
        if np.isfinite(rho):
            out[c] = abs(float(rho))
    return out


def _within_variant(vals: np.ndarray, variant: np.ndarray) -> np.ndarray:
    """``vals`` over the median of its variant: the grid's own effect taken out."""
    out = np.full(vals.shape, math.nan)
    for v in np.unique(variant):
        sel = (variant == v) & np.isfinite(vals) & (vals > 0)
        if sel.any():
            out[sel] = vals[sel] / np.median(vals[sel])
    return out


_LABELS = {"rms_et_true": "RMS e(t) true", "rms_et": "RMS e(t)"}


def sweep_figure(table: str | Path, out: str | Path, spec: SweepSpec) -> Path:
    """Draw the summary figure of ``table`` into ``out`` (PNG, written atomically).

    Parameters
    ----------
    table : path
        ``results.csv`` of the sweep.
    out : path
        The PNG to write.
    spec : SweepSpec
        The sweep's SPEC (variant labels, the varied keys).

    Returns
    -------
    Path
        ``out``.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_rows = ResultsTable.read(table)
    rows = [r for r in all_rows if r["status"] != "failed"]
    header = list(all_rows[0]) if all_rows else []
    lo = header.index("resumed_from") + 1 if "resumed_from" in header else 0
    hi = header.index(METRIC_COLUMNS[0]) if METRIC_COLUMNS[0] in header else lo
    params = header[lo:hi]
    variants = sorted({int(r["variant"]) for r in rows})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig = plt.figure(figsize=(11, 8.5), dpi=100)
    fig.subplots_adjust(left=0.16, right=0.98, top=0.91, bottom=0.08, hspace=0.45, wspace=0.3)
    failed = len(all_rows) - len(rows)
    fig.suptitle(f"sweep {spec.name}: {len(all_rows)} points, {failed} failed; final-trial RMS of e(t)")
    metrics = {a: _metric(rows, a) for a in _AXES}
    for k, a in enumerate(_AXES):
        ax = fig.add_subplot(2, 2, k + 1)
        name, vals = metrics[a]
        data = [vals[[int(r["variant"]) == v for r in rows]] for v in variants]
        data = [d[np.isfinite(d) & (d > 0)] for d in data]
        pos = np.arange(1, len(variants) + 1)
        keep = [i for i, d in enumerate(data) if d.size]
        if keep:
            ax.boxplot([data[i] for i in keep], positions=pos[keep], widths=0.5, showfliers=False)
        rng = np.random.default_rng(0)
        for i, d in enumerate(data):
            ax.scatter(pos[i] + rng.uniform(-0.12, 0.12, d.size), d, s=12, color=colours[i % len(colours)],
                       alpha=0.7, zorder=3)
        ax.set_yscale("log")
        ax.set_xticks(pos)
        ax.set_xticklabels([spec.variant_label(v) for v in variants], rotation=12, fontsize=7, ha="right")
        ax.set_ylabel(f"final {_LABELS[name]}, {a} [{_UNITS[a]}]")
        ax.set_title(f"{a}: distribution per variant", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    vidx = np.array([int(r["variant"]) for r in rows])
    rho = {a: influence(rows, params, _within_variant(metrics[a][1], vidx)) for a in _AXES}
    ax = fig.add_subplot(2, 2, 3)
    names = sorted(set(rho["y"]) | set(rho["rz"]), key=lambda c: -max(rho["y"].get(c, 0), rho["rz"].get(c, 0)))
    if names:
        y = np.arange(len(names))
        for k, a in enumerate(_AXES):
            ax.barh(y + (k - 0.5) * 0.38, [rho[a].get(c, 0.0) for c in names], height=0.38, label=a)
        ax.set_yticks(y)
        ax.set_yticklabels(names, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlim(0, 1)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no numeric parameter varied", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("|Spearman rank correlation| with the final RMS (within variant)")
    ax.set_title("influence of the varied parameters", fontsize=10)
    ax = fig.add_subplot(2, 2, 4)
    if names:
        top = names[0]
        axis = max(_AXES, key=lambda a: rho[a].get(top, 0.0))
        x = np.array([_float(r.get(top, "")) for r in rows])
        _, vals = metrics[axis]
        for i, v in enumerate(variants):
            sel = np.array([int(r["variant"]) == v for r in rows]) & np.isfinite(x) & np.isfinite(vals)
            ax.scatter(x[sel], vals[sel], s=14, color=colours[i % len(colours)], label=spec.variant_label(v))
        ax.set_yscale("log")
        ax.set_xlabel(top)
        ax.set_ylabel(f"final {_LABELS[metrics[axis][0]]}, {axis} [{_UNITS[axis]}]")
        ax.set_title(f"{axis} against the most influential parameter", fontsize=10)
        if len(variants) > 1:
            ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    else:
        ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
