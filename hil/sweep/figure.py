"""The summary figure of a sweep (matplotlib PNG, from ``results.csv``).

Four panels, for the final RMS of the *true* e(t) (without sensor noise; the measured
e(t) when the true one is missing) of the points that ran (not ``failed``):

* top: its distribution per variant (grid combination) and axis, box plot plus points, log scale;
* bottom left: |Spearman rank correlation| between each varied numeric key (or element
  of a list-valued key) and the final RMS divided by the median of its variant (so the
  grid's own effect does not count), per axis -- which parameter matters most. Identifiers
  (``seed``: a noise realisation's number, not a quantity) are left out; correlations that
  are not significant (p >= 0.05) are drawn light, and with fewer than
  :data:`MIN_RANK_POINTS` points the panel says that the ranking means nothing yet;
* bottom right: the final RMS against the most influential parameter (largest |rho|,
  on the axis where it is largest), one colour per variant, its unit on the axis.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hil.campaign.runfolder import atomic_write_bytes
from hil.sweep.spec import SweepSpec
from hil.sweep.table import ResultsTable

__all__ = ["sweep_figure", "influence", "is_identifier", "key_unit", "MIN_RANK_POINTS"]

#: Fewest points for which a rank correlation is worth ranking parameters by.
MIN_RANK_POINTS = 10
#: Units of the scenario keys a sweep varies that do not depend on the machine.
KEY_UNITS = {"reference.duration": "s", "reference.t_start": "s", "trials": "trials"}
#: The reference keys in the unit of the axes, and the power of 1/s of each.
_AXIS_KEYS = {"reference.distance": "", "reference.v_max": "/s", "reference.a_max": "/s^2",
              "reference.j_max": "/s^3", "reference.s_max": "/s^4"}


def is_identifier(column: str) -> bool:
    """True for columns that number things rather than measure them (``seed``, ``*.seed``)."""
    return column.split("[")[0].split(".")[-1] in ("seed", "point", "variant", "sample")


def _one(units: Sequence[str]) -> str:
    """The unit every entry shares, else ``""``."""
    return units[0] if units and all(u == units[0] for u in units) else ""


def key_unit(column: str, machine: Any = None) -> str:
    """The unit of a sweep column on ``machine`` (``plant.coil_mass[1]`` -> ``kg`` on the beam), or ``""``.

    ``plant.*`` from the ``unit`` of the machine's ``[parameters]`` table; the reference's
    distance and bounds from its axes' units (an indexed column ``[i]`` from axis ``i``; a key
    of axes of different units has none); the sensor keys from its sensors' unit; the delay in
    its I/O ticks. ``machine``: a :class:`hil.model.machine.Machine` (``None``: the units that do
    not depend on a machine only).
    """
    key, _, rest = column.partition("[")
    if key in KEY_UNITS:
        return KEY_UNITS[key]
    if machine is None:
        return ""
    index = int(rest.rstrip("]")) if rest.rstrip("]").isdigit() else None
    if key.startswith("plant."):
        return str(machine.parameters.get(key[len("plant."):], {}).get("unit", ""))
    if key in _AXIS_KEYS:
        units = list(machine.axis_units)
        u = units[index] if index is not None and index < len(units) else _one(units)
        return f"{u}{_AXIS_KEYS[key]}" if u else ""
    if key == "reference.rz_distance":  # the old spelling of the second axis's distance
        return machine.axis_units[1] if machine.n_axes > 1 else ""
    if key in ("sensor.noise", "sensor.quantization"):
        return _one([s.unit for s in machine.sensors])
    if key == "sensor.delay_ticks":
        return f"ticks of {machine.tick:.6g} s"
    return ""


def _with_unit(column: str, machine: Any = None) -> str:
    u = key_unit(column, machine)
    return f"{column} [{u}]" if u else column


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


def influence(rows: list[dict[str, str]], param_columns: list[str], metric: np.ndarray, *,
              with_p: bool = False) -> dict[str, float] | dict[str, tuple[float, float]]:
    """|Spearman rho| of each numeric, non-constant parameter column with ``metric`` (NaNs skipped).

    Identifier columns (:func:`is_identifier`) are skipped. With ``with_p``, each value is
    ``(|rho|, p)``, ``p`` the two-sided p-value of the rank correlation.
    """
    from scipy.stats import spearmanr

    out: dict = {}
    for c in param_columns:
        if is_identifier(c):
            continue
        x = np.array([_float(r.get(c, "")) for r in rows])
        ok = np.isfinite(x) & np.isfinite(metric)
        if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(metric[ok]) == 0:
            continue
        res = spearmanr(x[ok], metric[ok])
        if np.isfinite(res.statistic):
            out[c] = (abs(float(res.statistic)), float(res.pvalue)) if with_p else abs(float(res.statistic))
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


def _distribution_panel(ax, rows, variants, vals, spec: SweepSpec, name: str, a: str, colours,
                        units: dict[str, str], machine: Any = None) -> None:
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
    import textwrap

    if keep:
        ax.set_yscale("log")
    else:  # an axis that never moves: its error is exactly 0 at every point (nothing to log-scale)
        ax.text(0.5, 0.5, "final RMS exactly 0 at every point", ha="center", va="center", transform=ax.transAxes)
        ax.set_yticks([])
    ax.set_xticks(pos)
    labels = [spec.variant_label(v).replace('"', "") for v in variants]
    if len(variants) > 3:  # many variants: slanted, one line each
        ax.set_xticklabels(labels, fontsize=6.5, rotation=35, ha="right")
    else:
        ax.set_xticklabels([textwrap.fill(lab, 28) for lab in labels], fontsize=7)
    ax.set_xlabel("variant (grid combination)", fontsize=8)
    ax.set_ylabel(f"final {_LABELS[name]}, {a} [{units.get(a, '')}]")
    ax.set_title(f"{a}: distribution per variant", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)


def _influence_panel(ax, rho: dict, n_points: int, grid: tuple[str, ...] = (), machine: Any = None) -> list[str]:
    """Bars of |rho| per parameter and axis (light: p >= 0.05); returns the names, most influential first."""
    axes = tuple(rho)
    names = sorted(set().union(*(set(rho[a]) for a in axes)),
                   key=lambda c: -max(rho[a].get(c, (0, 1))[0] for a in axes))
    if names:
        y = np.arange(len(names))
        for k, a in enumerate(axes):
            vals = [rho[a].get(c, (0.0, 1.0)) for c in names]
            bars = ax.barh(y + (k - 0.5) * 0.38, [v[0] for v in vals], height=0.38, label=a, color=f"C{k}")
            for b, (_, p) in zip(bars, vals):
                b.set_alpha(1.0 if p < 0.05 else 0.3)
        ax.set_yticks(y)
        ax.set_yticklabels([_with_unit(c, machine) for c in names], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlim(0, 1)
        ax.legend(fontsize=8, title="light: p >= 0.05", title_fontsize=7)
    else:
        what = ("no numeric parameter varies within a variant" + (
            f"\n(grid keys {', '.join(k.split('.')[-1] for k in grid)}: see the variants above"
            "\nand, for a numeric one, the final RMS against it, right)"
            if grid else "\n(identifiers such as seed are not ranked)"))
        ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, fontsize=9)
    if n_points < MIN_RANK_POINTS:
        ax.text(0.5, 0.02, f"{n_points} points: too few for a meaningful ranking (needs >= {MIN_RANK_POINTS})",
                ha="center", va="bottom", transform=ax.transAxes, fontsize=8, color="darkred",
                bbox={"fc": "white", "ec": "darkred", "alpha": 0.9})
    ax.set_xlabel("|Spearman rank correlation| with the final RMS (within variant)")
    ax.set_title(f"influence of the varied parameters ({n_points} points)", fontsize=10)
    return names


def _scatter_panel(ax, rows, variants, metrics, rho, names, spec: SweepSpec, colours,
                   units: dict[str, str], machine: Any = None) -> None:
    if not names:
        ax.axis("off")
        return
    from matplotlib.ticker import MaxNLocator

    top = names[0]
    axis = max(rho, key=lambda a: rho[a].get(top, (0.0, 1.0))[0]) if top in set().union(*map(set, rho.values())) \
        else next(a for a in rho if (np.isfinite(metrics[a][1]) & (metrics[a][1] > 0)).any()) if any(
            (np.isfinite(metrics[a][1]) & (metrics[a][1] > 0)).any() for a in rho) else next(iter(rho))
    x = np.array([_float(r.get(top, "")) for r in rows])
    _, vals = metrics[axis]
    for i, v in enumerate(variants):
        sel = np.array([int(r["variant"]) == v for r in rows]) & np.isfinite(x) & np.isfinite(vals)
        ax.scatter(x[sel], vals[sel], s=14, color=colours[i % len(colours)], label=spec.variant_label(v))
    if (np.isfinite(vals) & (vals > 0)).any():
        ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
    ax.set_xlabel(_with_unit(top, machine))
    ax.set_ylabel(f"final {_LABELS[metrics[axis][0]]}, {axis} [{units.get(axis, '')}]")
    ax.set_title(f"{axis} against {'the most influential parameter' if top not in spec.grid else top.split('.')[-1]}",
                 fontsize=10)
    if len(variants) > 1:
        ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)


def _sweep_machine(spec: SweepSpec) -> Any:
    """The sweep's machine (its ``[base]`` machine), ``None`` if it cannot be read."""
    from hil.model.machine import MachineError, load_machine

    try:
        return load_machine(spec.base.get("machine"))
    except (MachineError, TypeError, AttributeError):
        return None


def _axis_units(machine: Any, axes: tuple[str, ...]) -> dict[str, str]:
    """The units of the machine's axes named in ``axes`` (empty without a machine)."""
    if machine is None:
        return {}
    return {a: u for a, u in zip(machine.axis_names, machine.axis_units) if a in axes}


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
    first = next((c for c in header if c.startswith("final_rms_ek_")), None)  # the metric columns' start
    hi = header.index(first) if first is not None else lo
    # the machine's axes, in the order of the table's metric columns (written from the run records)
    axes = tuple(c[len("final_rms_ek_"):] for c in header if c.startswith("final_rms_ek_"))
    machine = _sweep_machine(spec)
    units = _axis_units(machine, axes)
    params = header[lo:hi]
    variants = sorted({int(r["variant"]) for r in rows})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig = plt.figure(figsize=(11, 8.5), dpi=100)
    fig.subplots_adjust(left=0.2, right=0.98, top=0.91, bottom=0.08, hspace=0.75, wspace=0.3)
    failed = len(all_rows) - len(rows)
    fig.suptitle(f"sweep {spec.name}: {len(all_rows)} points, {failed} failed; final-trial RMS of e(t)")
    metrics = {a: _metric(rows, a) for a in axes}
    for k, a in enumerate(axes):  # one distribution panel per axis of the machine, side by side
        _distribution_panel(fig.add_subplot(2, len(axes), k + 1), rows, variants, metrics[a][1], spec,
                            metrics[a][0], a, colours, units)
    vidx = np.array([int(r["variant"]) for r in rows])
    rho = {a: influence(rows, params, _within_variant(metrics[a][1], vidx), with_p=True) for a in axes}
    names = _influence_panel(fig.add_subplot(2, 2, 3), rho, len(rows), tuple(spec.grid), machine)
    if not names:  # nothing varies within a variant: show the final RMS against a numeric grid key (the x_c question)
        names = [c for c in params if c in spec.grid and not is_identifier(c)
                 and np.isfinite([_float(r.get(c, "")) for r in rows]).all()][:1]
    _scatter_panel(fig.add_subplot(2, 2, 4), rows, variants, metrics, rho, names, spec, colours, units, machine)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
