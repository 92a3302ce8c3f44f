"""Static figures of campaigns (matplotlib, PNG), like the paper's Figs. 11-16 and 17-22.

Every e(t) is shown in both views the trial records carry: **true** (from the true,
noise-free positions of the beam; the main trace) and **measured** (what the 1024 Hz sensors
report with their delay, noise and quantisation; lighter), with **e[k]** (128 Hz) as open
markers. Colours, markers and the paper's figure numbers come from :mod:`sdff.paper.figstyle`.
The y scale of an error panel fits the true e(t) and e[k] (the measured trace may be
clipped by it: its quantisation chatter would otherwise hide the intersample behaviour
that separates the differentiators, eq. (6) vs eq. (23)).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hil.campaign.records import RecordError, RunRecord, read_run, same_machine, scaled_unit
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, atomic_write_bytes
from sdff.paper.figstyle import (E_K, E_MEASURED, E_TRUE, QUANTITY_STYLE, RMS_STYLE, THETA_STYLE, paper_ref,
                                 run_style)

__all__ = ["campaign_figures", "compare_figure", "compare_figures", "compare_labels", "compare_paths",
           "zoom_window"]

#: Points a time series is drawn with at most (min/max envelope per bin beyond it: what a
#: panel about 500 pixels wide can show, some five points per pixel column).
MAX_POINTS = 2400
#: zlib level of the PNGs (Pillow's default is 6): the same pixels, a few per cent larger files, in
#: well under the encoding time.
PNG_COMPRESS_LEVEL = 3
#: FreeType hinting of the figures' text: unhinted glyphs (anti-aliased as ever) take less time to
#: render than matplotlib's default autohinting and read as well at these sizes.
TEXT_HINTING = "no_hinting"
#: Titles at a fixed height: matplotlib otherwise places each title clear of the tick labels above
#: the axes, which needs the axes' tight bounding box (about a third of a figure's drawing time),
#: and no panel here has tick labels on top.
_TITLE_Y = 1.0
#: Panels per row of the parameter figure.
_THETA_COLS = 4
#: Width of the zoom on the last trial [s] (about 26 controller samples at 128 Hz).
ZOOM_WIDTH = 0.2
#: Scenario fields that tell compared runs apart (dotted paths into the scenario), in label order.
LABEL_FIELDS = ("structure", "differentiator", "learner", "initial", "profile", "reference.distance",
                "reference.duration", "reference.order", "sensor.quantization", "sensor.noise", "sensor.delay_ticks",
                "weights.W_ff", "weights.W_dff", "seed", "trials")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: Figures built ahead of the data (:func:`prepare_figures`), by their ``subplots`` arguments.
_PREPARED: dict[tuple, list] = {}


def _key(rows: int, cols: int, kw: dict[str, Any]) -> tuple:
    return rows, cols, tuple(sorted(kw.items()))


def _subplots(plt, rows: int, cols: int, **kw: Any):
    """``plt.subplots(rows, cols, **kw)``, or a figure :func:`prepare_figures` built with the same arguments."""
    pool = _PREPARED.get(_key(rows, cols, kw))
    return pool.pop() if pool else plt.subplots(rows, cols, **kw)


def _layouts(n_axes: int, parameter_rows: int) -> list[tuple[int, int, dict[str, Any]]]:
    """The ``subplots`` arguments of :func:`campaign_figures`' three figures (errors, rms, parameters)."""
    return [(n_axes, 3, {"figsize": (14, 3.0 * n_axes + 0.6), "squeeze": False}),
            (1, n_axes, {"figsize": (max(7.0, 4.6 * n_axes), 4.4), "squeeze": False}),
            (parameter_rows, _THETA_COLS, {"figsize": (3 * _THETA_COLS, 2.5 * parameter_rows + 0.9), "squeeze": False})]


def prepare_figures(n_axes: int, parameter_rows: int, ticks: int = 9) -> None:
    """Build :func:`campaign_figures`' figures before the data exist: the axes of ``n_axes`` output axes and
    a parameter grid of ``parameter_rows`` rows, with ``ticks`` tick artists made on every axis (drawing
    makes the ticks it needs, a large share of the drawing time; made here, the same are reused). A figure
    whose arguments turn out different is simply built when drawn; the PNGs are the same bytes either way.
    """
    plt = _plt()
    for rows, cols, kw in _layouts(n_axes, parameter_rows):
        fig, ax = plt.subplots(rows, cols, **kw)
        for a in ax.flat:
            a.xaxis.get_major_ticks(ticks)
            a.yaxis.get_major_ticks(ticks)
        _PREPARED.setdefault(_key(rows, cols, kw), []).append((fig, ax))


def _save(fig, path: Path) -> Path:
    """Write a figure atomically (PNG rendered in memory, then temp file + rename), its text with
    :data:`TEXT_HINTING` and the PNG at :data:`PNG_COMPRESS_LEVEL`.

    The layouts are fixed (``subplots_adjust``), not ``tight_layout``: that would draw
    every figure twice.
    """
    import io

    import matplotlib

    buf = io.BytesIO()
    with matplotlib.rc_context({"text.hinting": TEXT_HINTING}):
        fig.savefig(buf, format="png", dpi=110, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    atomic_write_bytes(path, buf.getvalue())
    return path


def _lean_log_axis(ax) -> None:
    """A log y axis with minor ticks at 2 and 5 only (fewer ticks to lay out and draw than all
    eight per decade; 2 and 5 still get labels when the data span less than a decade) and grid lines at the decades, over integer trial numbers."""
    from matplotlib.ticker import LogLocator, MaxNLocator

    ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # the x axis counts trials
    ax.grid(alpha=0.3)


def _finite(x: np.ndarray | None) -> np.ndarray:
    return np.zeros(0) if x is None else np.asarray(x, dtype=float)[np.isfinite(x)]


def _record(rf: RunFolder) -> RunRecord:
    """The run's typed summary (:func:`hil.campaign.records.read_run`); a bad one is :class:`RunFolderCorrupt`."""
    try:
        run = read_run(rf.path)
    except RecordError as exc:
        raise RunFolderCorrupt(exc.path or rf.summary_path, str(exc)) from None
    if rf.layout is None:
        rf.layout = run.layout
    return run


def _rate(t: Any) -> str:
    """``"1024 Hz"``: the rate of a uniform time grid."""
    t = np.asarray(t)
    return f"{1.0 / (t[1] - t[0]):.0f} Hz" if t.size > 1 else ""


def _rms_table(run: RunRecord) -> dict[str, Any]:
    """Per-trial RMS of each view and axis, with the record's axes, units and round-off floor."""
    out: dict[str, Any] = {"aborted": run.aborted, "axes": run.axes, "units": run.units,
                           "floor": run.roundoff_floor()}
    for key in ("rms_ek", "rms_et", "rms_et_true"):
        v = run.rms(key)
        for i, a in enumerate(run.axes):
            out[f"{key}_{a}"] = v[:, i]
    return out


def _decimated(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with at most about ``n`` points: the min and max of each bin, in time order
    (what the eye sees of a dense trace; NaN gaps kept)."""
    t, y = np.asarray(t), np.asarray(y)
    if len(t) <= n:
        return t, y
    k = -(-len(t) // (n // 2))
    m = len(t) // k * k
    tb, yb = t[:m].reshape(-1, k), y[:m].reshape(-1, k)
    with np.errstate(invalid="ignore"):
        bad = np.isnan(yb).all(axis=1)
        yf = np.where(np.isnan(yb), 0.0, yb)
        lo, hi = np.argmin(np.where(np.isnan(yb), np.inf, yb), axis=1), np.argmax(np.where(np.isnan(yb), -np.inf, yb), axis=1)
    rows = np.arange(len(tb))
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    tt = np.stack([tb[rows, first], tb[rows, second]], axis=1).ravel()
    yy = np.stack([yf[rows, first], yf[rows, second]], axis=1).ravel()
    yy[np.repeat(bad, 2)] = np.nan
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def zoom_window(t: np.ndarray, e: np.ndarray, width: float = ZOOM_WIDTH) -> tuple[float, float]:
    """A window of ``width`` seconds centred on the largest finite ``|e|`` (clipped to ``t``'s span).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times [s], increasing.
    e : ndarray, shape (N,) or (N, m)
        Errors; NaN rows are ignored.
    width : float
        Window length [s], > 0.

    Returns
    -------
    (float, float)
        ``(t0, t1)`` with ``t[0] <= t0 < t1 <= t[-1]`` (the whole span if it is shorter than ``width``).
    """
    if not width > 0:
        raise ValueError(f"width must be > 0 s; got {width!r}")
    mag = np.abs(np.asarray(e, dtype=float)).reshape(len(t), -1).max(axis=1)
    mag = np.where(np.isfinite(mag), mag, -np.inf)
    if len(t) < 2 or t[-1] - t[0] <= width or not np.isfinite(mag).any():
        return float(t[0]), float(t[-1])
    c = float(t[int(np.argmax(mag))])
    t0 = min(max(c - width / 2, float(t[0])), float(t[-1]) - width)
    return t0, t0 + width


def _extent(*series: np.ndarray) -> tuple[float, float] | None:
    v = np.concatenate([_finite(x) for x in series]) if series else np.zeros(0)
    return (float(v.min()), float(v.max())) if v.size else None


def _fit_ylim(ax, lim: tuple[float, float] | None, scale: float = 1.0) -> None:
    """The y axis over ``lim`` (in SI, shown times ``scale``), 10 % margin; a flat series gets a pad of its size."""
    if lim is None:
        return
    lo, hi = lim[0] * scale, lim[1] * scale
    pad = 0.1 * (hi - lo) if hi > lo else max(abs(hi), 1e-300)
    ax.set_ylim(lo - pad, hi + pad)


def _true(tr: dict[str, Any], i: int) -> np.ndarray | None:
    x = tr.get("e_fine_true")
    return np.asarray(x[:, i]) if x is not None and np.isfinite(x[:, i]).any() else None


def _panel_extent(tr: dict[str, Any], i: int, window: tuple[float, float] | None = None) -> tuple[float, float] | None:
    """The y range an error panel is scaled to: the true e(t) (the measured e(t) and e[k] where no true one)."""
    tf, t = np.asarray(tr["t_fine"]), np.asarray(tr["t"])
    sel_f = slice(None) if window is None else (tf >= window[0]) & (tf <= window[1])
    sel = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    true = _true(tr, i)
    if true is not None:
        return _extent(true[sel_f])
    return _extent(tr["e"][sel, i], tr["e_fine"][sel_f, i])


def _error_panel(ax, tr: dict[str, Any], i: int, window: tuple[float, float] | None = None, *,
                 unit: str = "", floor: float = 0.0, lim: tuple[float, float] | None = None) -> str:
    """True e(t), measured e(t) (lighter) and e[k] (markers) of axis ``i``; returns the unit shown.

    The y scale fits the true e(t) (``lim`` if given: a scale shared with other panels); the
    measured e(t) and e[k] beyond it are clipped, and the panel says so with their peak. An
    axis whose true error is exactly zero or below ``floor`` (round-off, :func:`hil.campaign.records.roundoff_floor`)
    says that instead of drawing noise as a signal.
    """
    tf, t = np.asarray(tr["t_fine"]), np.asarray(tr["t"])
    sel_f = slice(None) if window is None else (tf >= window[0]) & (tf <= window[1])
    sel = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    true = _true(tr, i)
    lim = lim if lim is not None else _panel_extent(tr, i, window)
    peak = max(abs(lim[0]), abs(lim[1])) if lim else 0.0
    scale, shown = scaled_unit(unit, peak)
    meas, ek = np.asarray(tr["e_fine"][sel_f, i]), np.asarray(tr["e"][sel, i])
    ax.plot(*_decimated(tf[sel_f], meas * scale), label=f"{E_MEASURED} (sensors, {_rate(tf)})",
            **QUANTITY_STYLE[E_MEASURED])
    if true is not None:
        ax.plot(*_decimated(tf[sel_f], true[sel_f] * scale), label=f"{E_TRUE} (noise-free position)",
                **QUANTITY_STYLE[E_TRUE])
    ax.plot(t[sel], ek * scale, label=f"{E_K} ({_rate(t)})", **QUANTITY_STYLE[E_K])
    _fit_ylim(ax, lim, scale)
    if window is not None:
        ax.set_xlim(*window)
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(nbins=5))  # fewer tick artists: most of a panel's drawing time
    ax.xaxis.set_major_locator(MaxNLocator(nbins=6))
    notes = []
    if true is not None and peak == 0.0:
        notes.append("true error exactly 0")
    elif true is not None and peak <= floor:
        notes.append(f"round-off: |e| <= {peak:.1g} {unit} (< {floor:.1g} {unit}, 1e-10 of the reference)")
    elif lim is not None and true is not None:
        out = _extent(meas, ek)
        if out is not None and (out[0] < lim[0] - 0.1 * (lim[1] - lim[0]) or out[1] > lim[1] + 0.1 * (lim[1] - lim[0])):
            notes.append(f"measured e(t), e[k] clipped: {out[0] * scale:.3g} to {out[1] * scale:.3g} {shown}")
    if notes:
        ax.text(0.99, 0.97, "; ".join(notes), ha="right", va="top", fontsize=6.5, color="0.25",
                transform=ax.transAxes)
    if not np.isfinite(tr["e"][:, i]).any() and not np.isfinite(tr["e_fine"][:, i]).any():
        ax.text(0.5, 0.5, "no samples before the abort", ha="center", va="center", transform=ax.transAxes)
    return shown


def _abort_time(tr: dict[str, Any]) -> float | None:
    """The time of the last finite sample of an aborted trial (None if the trial was not aborted)."""
    if not bool(tr.get("aborted", False)):
        return None
    t, ok = np.asarray(tr["t_fine"]), np.isfinite(np.asarray(tr["e_fine"])).all(axis=1)
    return float(t[ok][-1]) if ok.any() else float(t[0])


def _abort_marks(ax, tr: dict[str, Any], window: tuple[float, float] | None) -> None:
    """On an aborted trial's panel: the whole trial's time span and a line where it stopped."""
    ta = _abort_time(tr)
    if ta is None:
        return
    if window is None:
        ax.set_xlim(float(tr["t_fine"][0]), float(tr["t_fine"][-1]))
    ax.axvline(ta, color="darkred", lw=1, ls="--")
    ax.text(ta, 0.5, " aborted", color="darkred", fontsize=7, transform=ax.get_xaxis_transform(), va="center")


def _abort_lines(trials: Sequence[tuple[int, dict]]) -> str:
    """One line per aborted trial: ``trial j aborted: <reason>``."""
    seen, lines = set(), []
    for j, tr in trials:
        if j not in seen and bool(tr.get("aborted", False)):
            seen.add(j)
            lines.append(f"trial {j} aborted: {str(tr.get('abort_reason', '')) or 'no reason recorded'}")
    return "\n".join(lines)


def _errors_figure(plt, first: tuple[int, dict], last: tuple[int, dict], path: Path, run: RunRecord,
                   aborted: tuple[int, dict] | None = None) -> Path:
    """errors.png: first trial, last completed trial, and a zoom on it around its largest true error
    (or, after an abort, the aborted trial in place of the zoom, beside the last completed one)."""
    (j0, tr0), (j1, tr1) = first, last
    names, units, floor = run.axes, run.units, run.roundoff_floor()
    n = len(names)
    fig, ax = _subplots(plt, n, 3, figsize=(14, 3.0 * n + 0.6), squeeze=False)
    ref = tr1["e_fine_true"] if "e_fine_true" in tr1 and np.isfinite(tr1["e_fine_true"]).any() else tr1["e_fine"]
    wins = [zoom_window(np.asarray(tr1["t_fine"]), ref[:, i]) for i in range(n)]
    cols = ((j0, tr0, None), (j1, tr1, None), (aborted[0], aborted[1], None) if aborted else (j1, tr1, "zoom"))
    for col, (j, tr, kind) in enumerate(cols):
        for i, a in enumerate(names):
            w = wins[i] if kind == "zoom" else None
            shown = _error_panel(ax[i][col], tr, i, w, unit=units[a], floor=floor)
            _abort_marks(ax[i][col], tr, w)
            what = (f", zoom {w[0]:.2f}-{w[1]:.2f} s" if w else
                    ", aborted" if bool(tr.get("aborted", False)) else ", last completed" if col == 1 else "")
            ax[i][col].set_title(f"trial {j}{what}: e_{a} [{shown}]", fontsize=9, loc="left", y=_TITLE_Y)
            ax[i][col].set_xlabel("time in trial [s]", fontsize=8)
            ax[i][col].grid(alpha=0.3)
            ax[i][col].tick_params(labelsize=8)
    handles, labels = ax[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"Tracking error, first and last trial ({paper_ref('errors')}), {run.machine.name}", x=0.01,
                 ha="left", fontsize=11)
    note = _abort_lines((first, last) + ((aborted,) if aborted else ()))
    h = 3.0 * n + 0.6
    if note:
        fig.text(0.01, 1 - 0.42 / h, note, color="darkred", fontsize=8, va="top")
    top = 1 - (0.75 + 0.16 * (note.count("\n") + 1 if note else 0)) / h
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.5 / h, top=top, wspace=0.22, hspace=0.55)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _rms_panel(ax, tab: dict[str, np.ndarray], a: str, index: int | None = None, label: str = "") -> None:
    """RMS e[k], e(t) measured and e(t) true per trial of one axis; aborted trials marked with a cross.

    Log scale; an axis whose every RMS is exactly zero gets a linear axis and says so (nothing can be
    log-scaled there), and values below the round-off floor are shaded as such.
    """
    n = np.arange(len(tab[f"rms_ek_{a}"]))
    prefix = f"{label} " if label else ""
    unit = tab.get("units", {}).get(a, "")
    drawn = False
    for key, q in (("rms_ek", E_K), ("rms_et", E_MEASURED), ("rms_et_true", E_TRUE)):
        v = tab[f"{key}_{a}"]
        if not (np.isfinite(v) & (v > 0)).any():
            continue
        style = RMS_STYLE[q] if index is None else run_style(index, q, rms=True)
        ax.plot(n, np.where(v > 0, v, np.nan), label=f"{prefix}RMS {q}", **style)
        drawn = True
    if drawn and tab["aborted"].any():
        k = np.flatnonzero(tab["aborted"])
        v = tab[f"rms_ek_{a}"][k]
        ax.plot(k, np.where(np.isfinite(v) & (v > 0), v, np.nan), "x", color="darkred", ms=8,
                label=f"{prefix}aborted (RMS of the samples before the abort)")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"RMS e_{a} [{unit}]")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if not drawn:
        if not ax.get_lines():
            ax.text(0.5, 0.5, f"{prefix}error exactly 0 on every trial", ha="center", va="center",
                    transform=ax.transAxes, fontsize=8)
            ax.set_yticks([])
            ax.set_xlim(-0.5, max(0.5, len(n) - 0.5))
        ax.grid(alpha=0.3)
        return
    ax.set_yscale("log")
    _lean_log_axis(ax)
    floor = float(tab.get("floor", 0.0))
    if floor > 0:
        lo = ax.get_ylim()[0]
        if lo < floor:
            ax.axhspan(lo, floor, color="0.9", zorder=0)
            ax.text(0.01, 0.02, f"round-off (< {floor:.0e} {unit})", transform=ax.transAxes, fontsize=7,
                    color="0.35")


def _rms_figure(plt, tabs: Sequence[tuple[str, dict]], path: Path, title: str) -> Path:
    """RMS per trial, one panel per axis; one run (quantity colours) or several (run colours)."""
    axes = tabs[0][1]["axes"]
    fig, ax = _subplots(plt, 1, len(axes), figsize=(max(7.0, 4.6 * len(axes)), 4.4), squeeze=False)
    ax = ax[0]
    for i, a in enumerate(axes):
        for idx, (label, tab) in enumerate(tabs):
            _rms_panel(ax[i], tab, a, None if len(tabs) == 1 else idx, label if len(tabs) > 1 else "")
        ax[i].set_title(f"{a} [{tabs[0][1]['units'].get(a, '')}]", fontsize=9, loc="left", y=_TITLE_Y)
    handles, labels = ax[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))), fontsize=7, frameon=False)
    fig.suptitle(f"{title} ({paper_ref('rms')})", x=0.01, ha="left", fontsize=11)
    rows = -(-len(labels) // 3)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14 + 0.035 * rows, top=0.88, wspace=0.25)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _theta_grid(plt, names: Sequence[str], units: dict[str, str]):
    cols = _THETA_COLS
    rows = max(1, -(-len(names) // cols))
    fig, ax = _subplots(plt, rows, cols, figsize=(3 * cols, 2.5 * rows + 0.9), squeeze=False)
    for idx in range(len(names), rows * cols):
        ax[idx // cols][idx % cols].axis("off")
    panels = []
    for idx, n in enumerate(names):
        a_ = ax[idx // cols][idx % cols]
        a_.set_title(f"theta_{n} [{units.get(n, '')}]", fontsize=8, loc="left", pad=10, y=_TITLE_Y)
        a_.set_xlabel("trial", fontsize=7)
        a_.grid(alpha=0.3)
        a_.tick_params(labelsize=7)
        a_.locator_params(axis="y", nbins=4)  # fewer tick artists: most of a small panel's drawing time
        from matplotlib.ticker import MaxNLocator

        a_.xaxis.set_major_locator(MaxNLocator(integer=True))
        a_.yaxis.get_offset_text().set_fontsize(6)
        a_.yaxis.get_offset_text().set_x(-0.12)  # the offset (e.g. 1e-6) left of the panel, clear of the title
        panels.append(a_)
    return fig, ax, panels, rows


def _parameters_figure(plt, runs: Sequence[tuple[str, RunRecord]], path: Path, title: str) -> Path:
    """theta per trial, one panel per parameter that is non-zero in some run, with a dashed line at the
    physical value where the machine's nominal model gives one (:class:`hil.campaign.records.ParameterRecord`)."""
    names: list[str] = []
    units: dict[str, str] = {}
    physical: dict[str, float] = {}
    for _, r in runs:
        units.update(r.parameter_units)
        th = r.theta()
        for k, p in enumerate(r.parameters):
            if p.physical is not None:
                physical.setdefault(p.name, p.physical)
            if th.size and np.any(th[:, k] != 0) and p.name not in names:
                names.append(p.name)
    fig, ax, panels, rows = _theta_grid(plt, names, units)
    for a_, n in zip(panels, names):
        for idx, (label, r) in enumerate(runs):
            if n not in r.parameter_names:
                continue
            vals = r.theta()[:, r.parameter_names.index(n)]
            style = THETA_STYLE if len(runs) == 1 else {**THETA_STYLE, "color": run_style(idx, E_K)["color"]}
            a_.plot(vals, label=label or None, **style)
        if n in physical:
            a_.axhline(physical[n], color="0.3", lw=1, ls="--", zorder=1)
            a_.text(0.99, 0.03, f"nominal {physical[n]:.4g}", ha="right", va="bottom", fontsize=6, color="0.3",
                    transform=a_.transAxes)
    if not names:
        ax[0][0].axis("on")
        ax[0][0].text(0.5, 0.5, "no non-zero parameters", ha="center", va="center", transform=ax[0][0].transAxes)
    elif len(runs) > 1:
        handles, labels = panels[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize=7, frameon=False)
    note = " (dashed: the machine's nominal rigid-body value)" if physical.keys() & set(names) else ""
    fig.suptitle(f"{title} ({paper_ref('parameters')}){note}", x=0.01, ha="left", fontsize=11)
    h = 2.5 * rows + 0.9
    bottom = (0.55 + (0.25 * -(-len(runs) // 3) if len(runs) > 1 else 0)) / h
    fig.subplots_adjust(left=0.07, right=0.98, bottom=bottom, top=1 - 0.6 / h, wspace=0.4, hspace=0.75)
    out = _save(fig, path)
    plt.close(fig)
    return out


def campaign_figures(run_dir: str | Path, *, parallel: bool | None = None) -> list[Path]:
    """Write ``errors.png``, ``rms.png`` and ``parameters.png`` into ``RUN_DIR/figures``.

    ``errors.png``: the first trial, the last completed trial and a :data:`ZOOM_WIDTH` zoom on it
    (true e(t) main trace and the scale, measured e(t) lighter and clipped, e[k] markers); when the
    campaign's last trial aborted, that trial in place of the zoom (it says why);
    ``rms.png``: RMS per trial of e[k] and both e(t) (aborted trials crossed, round-off shaded);
    ``parameters.png``: every parameter that is non-zero in some trial, with its nominal value.
    Axes, units and parameters come from the run record (:mod:`hil.campaign.records`). Nothing
    is written if no trial completed. ``parallel``: draw the figures in forked children, one
    each (default: where :func:`_can_fork` says it is safe), else one after the other; the
    PNGs are the same either way.
    """
    rf = RunFolder(run_dir)
    done = rf.completed_trials()
    if not done:
        return []
    run = _record(rf)
    out = rf.make_dir(rf.figures_dir)  # no link inside the run folder is followed
    aborted = {t.trial for t in run.trials if t.aborted}
    good = [j for j in done if j not in aborted]
    last_j = done[-1]
    last = (last_j, rf.read_trial(last_j))
    extra = None
    if last_j in aborted and good:
        extra, last = last, (good[-1], rf.read_trial(good[-1]))
    first = (done[0], rf.read_trial(done[0])) if done[0] != last[0] else last
    jobs = [("errors", (first, last, out / "errors.png", run, extra)),
            ("rms", ([("", _rms_table(run))], out / "rms.png", "RMS of the tracking error per trial"))]
    if run.parameters and np.any(run.theta() != 0):
        jobs.append(("parameters", ([("", run)], out / "parameters.png", "Feedforward parameters per trial")))
    return _render_all(jobs, parallel)


_RENDER = {"errors": "_errors_figure", "rms": "_rms_figure", "parameters": "_parameters_figure"}


def _render(kind: str, args: tuple) -> Path:
    """Draw one figure (a job of :func:`_render_all`; also the body of a forked child)."""
    return globals()[_RENDER[kind]](_plt(), *args)


def _can_fork() -> bool:
    """Render in forked children only where it is safe and pays: ``fork`` exists, this process runs no
    other thread (a child of a threaded process may inherit a held lock), and a CPU is idle (the 1-min
    load average at least one below the usable CPUs: on busy CPUs the children only take turns, and the
    forks cost more than they save)."""
    import os
    import threading

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        idle = os.getloadavg()[0] <= cpus - 1
    except OSError:
        idle = False
    return hasattr(os, "fork") and cpus > 1 and idle and threading.active_count() == 1


def _render_all(jobs: list[tuple[str, tuple]], parallel: bool | None = None) -> list[Path]:
    """Draw the figures, each in a forked child when ``parallel`` (default :func:`_can_fork`), else in turn.

    The children inherit the arrays already read (nothing is read twice) and write their PNG
    atomically; a child that fails raises here, as the serial path would.
    """
    if (parallel if parallel is not None else _can_fork()) and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(len(jobs), mp_context=multiprocessing.get_context("fork")) as pool:
            futures = [pool.submit(_render, kind, args) for kind, args in jobs]
            return [f.result() for f in futures]
    return [_render(kind, args) for kind, args in jobs]


def compare_figure(run_dirs: Sequence[str | Path], labels: Sequence[str], out: str | Path) -> Path:
    """RMS e[k] and e(t) per trial of several runs side by side (cf. Figs. 12, 15, 18, 21)."""
    tabs = [(lab, _rms_table(_record(RunFolder(rd)))) for rd, lab in zip(run_dirs, labels)]
    return _rms_figure(_plt(), tabs, Path(out), "RMS of the tracking error per trial")


def _dig(d: dict, dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _short(v: Any) -> str:
    from hil.campaign.records import format_value

    return format_value(v) if isinstance(v, float) else "default" if v is None else str(v)


def compare_labels(rows: Sequence[dict]) -> list[str]:
    """Unique legend labels for compared runs, naming what differs between them.

    With a ``scenario`` in each row, the label is ``structure/differentiator`` followed by
    every other field of :data:`LABEL_FIELDS` and of the ``[plant]`` tables (a machine's builder
    parameters, ``x_c=0.05``) whose value is not the same in all runs (``distance=0.002``,
    ``noise=1e-07``, ``profile=experiment``, ...). Without one, it is
    ``structure/differentiator`` (``/noq`` without quantization). Runs whose labels still
    coincide get their run folder's name appended, and if that still coincides (same folder
    name under different parents) their 0-based position ``#i``.

    Parameters
    ----------
    rows : sequence of dict
        One per run, with ``run_dir``, ``structure``, ``differentiator``, ``quantization``
        and optionally ``scenario`` (the run's scenario dict).

    Returns
    -------
    list of str
        Pairwise different labels, in the order of ``rows``.
    """
    if rows and all(isinstance(r.get("scenario"), dict) for r in rows):
        plant = sorted({f"plant.{k}" for r in rows for k in (r["scenario"].get("plant") or {})})
        differ = [f for f in (*LABEL_FIELDS[2:], *plant) if len({repr(_dig(r["scenario"], f)) for r in rows}) > 1]
        base = [" ".join([f"{r['structure']}/{r['differentiator']}"]
                         + [f"{f.split('.')[-1]}={_short(_dig(r['scenario'], f))}" for f in differ]) for r in rows]
    else:
        base = [f"{r['structure']}/{r['differentiator']}" + ("" if r["quantization"] else "/noq") for r in rows]
    labels = [b if base.count(b) == 1 else f"{b} ({Path(r['run_dir']).name})" for b, r in zip(base, rows)]
    return [lab if labels.count(lab) == 1 else f"#{i} {lab}" for i, lab in enumerate(labels)]


def compare_paths(out: str | Path) -> dict[str, Path]:
    """The three compare figures for ``--out FILE.png``: ``FILE.png`` (RMS per trial),
    ``FILE_errors.png`` (errors of the last trial) and ``FILE_parameters.png`` (theta per trial)."""
    out = Path(out)
    stem, suffix = out.stem, out.suffix or ".png"
    return {"rms": out.with_suffix(suffix), "errors": out.with_name(f"{stem}_errors{suffix}"),
            "parameters": out.with_name(f"{stem}_parameters{suffix}")}


def _last_trial(rf: RunFolder, run: RunRecord) -> tuple[int, dict[str, np.ndarray]] | None:
    last = run.last_completed()
    if last is None:
        return None
    j = last.trial
    p = rf.trial_path(j)
    try:
        data = rf.read_trial(j)
    except FileNotFoundError:
        raise RunFolderCorrupt(p, f"{p} must exist (summary.json lists trial {j}); it is missing: restore it, or "
                                  f"delete summary.json and resume the campaign to rebuild it") from None
    missing = [k for k in ("t", "t_fine", "e", "e_fine") if k not in data]
    if missing:
        raise RunFolderCorrupt(p, f"{p} must hold t, t_fine, e and e_fine; it lacks {', '.join(missing)}: delete "
                                  f"{p.name} and the trial files after it, then resume the campaign")
    return j, data


def _compare_errors_figure(plt, runs: Sequence[dict], path: Path) -> Path:
    """The last completed trial of each run: one row per run, one column per axis, one scale per axis.

    Every run's panel of an axis has the same y range (the union of the runs' true e(t)), so a
    run ten times better looks ten times smaller; a measured trace beyond it is clipped and says so.
    """
    shown = [r for r in runs if r["last"] is not None]
    rec: RunRecord = runs[0]["record"]
    axes, units, floor = rec.axes, rec.units, max(r["record"].roundoff_floor() for r in runs)
    nrows, ncols = max(1, len(shown)), len(axes)
    h = 1.9 * nrows + 1.2
    fig, ax = plt.subplots(nrows, ncols, figsize=(max(7.0, 5.5 * ncols), h), squeeze=False, sharex=True)
    lims = []
    for i in range(ncols):
        ext = [e for e in (_panel_extent(r["last"][1], i) for r in shown) if e is not None]
        lims.append((min(e[0] for e in ext), max(e[1] for e in ext)) if ext else None)
    for row, r in enumerate(shown):
        j, tr = r["last"]
        for i, a in enumerate(axes):
            shown_unit = _error_panel(ax[row][i], tr, i, unit=units[a], floor=floor, lim=lims[i])
            ax[row][i].set_title(f"{r['label']}, trial {j}: {a} [{shown_unit}]", fontsize=8, loc="left", y=_TITLE_Y)
            ax[row][i].grid(alpha=0.3)
            ax[row][i].tick_params(labelsize=7)
            ax[row][i].yaxis.get_offset_text().set_fontsize(7)
    if not shown:
        ax[0][0].text(0.5, 0.5, "no completed trial in any run", ha="center", va="center",
                      transform=ax[0][0].transAxes)
    for i in range(ncols):
        ax[-1][i].set_xlabel("time in trial [s]")
    handles, labels = ax[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", bbox_to_anchor=(0.99, 1 - 0.3 / h), ncol=3, fontsize=8,
               frameon=False)
    fig.suptitle(f"Tracking error of each run's last completed trial, one scale per axis ({paper_ref('errors')})",
                 x=0.01, ha="left", fontsize=11)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.5 / h, top=1 - 0.9 / h, hspace=0.55, wspace=0.2)
    out = _save(fig, path)
    plt.close(fig)
    return out


def compare_figures(run_dirs: Sequence[str | Path], labels: Sequence[str], out: str | Path) -> dict[str, Path]:
    """Several runs side by side, as the paper compares structures and differentiators.

    Everything is read first (a corrupt run folder raises before any figure is written),
    then three figures are written atomically (paths: :func:`compare_paths`):

    * ``rms``: RMS e[k] and both e(t) per trial, colour per run, marker per quantity
      (cf. Figs. 12, 15, 18, 21);
    * ``errors``: true e(t), measured e(t) and e[k] of each run's last completed trial, one
      row per run, one scale per axis shared by the runs (cf. Figs. 11, 14, 17, 20);
    * ``parameters``: every parameter that is non-zero in some run, per trial, one line per
      run (cf. Figs. 13, 16, 19, 22).

    Parameters
    ----------
    run_dirs : sequence of path
        Campaign run folders (with ``summary.json``).
    labels : sequence of str
        One legend label per run (:func:`compare_labels` makes them unique).
    out : path
        The RMS figure's path; the other two are named after it.

    Returns
    -------
    dict
        ``{"rms": Path, "errors": Path, "parameters": Path}``.

    Raises
    ------
    RunFolderCorrupt
        A summary or trial file is unreadable or lacks keys (names the file, how to recover).
    ValueError
        The runs are of different machines (one line naming them).
    """
    runs = []
    for rd, lab in zip(run_dirs, labels):
        rf = RunFolder(rd)
        rec = _record(rf)
        runs.append({"label": lab, "rms": _rms_table(rec), "record": rec, "last": _last_trial(rf, rec)})
    mismatch = same_machine([r["record"] for r in runs])
    if mismatch:
        raise ValueError(mismatch)
    plt = _plt()
    paths = compare_paths(out)
    return {
        "rms": _rms_figure(plt, [(r["label"], r["rms"]) for r in runs], paths["rms"],
                           "RMS of the tracking error per trial"),
        "errors": _compare_errors_figure(plt, runs, paths["errors"]),
        "parameters": _parameters_figure(plt, [(r["label"], r["record"]) for r in runs], paths["parameters"],
                                         "Feedforward parameters per trial"),
    }
