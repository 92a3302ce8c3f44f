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

from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, atomic_write_bytes
from sdff.paper.figstyle import (E_K, E_MEASURED, E_TRUE, QUANTITY_STYLE, RMS_STYLE, THETA_STYLE, paper_ref,
                                 run_style)

__all__ = ["campaign_figures", "compare_figure", "compare_figures", "compare_labels", "compare_paths",
           "zoom_window"]

AXES = ("y", "rz")
UNITS = {"y": "m", "rz": "rad"}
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


def _save(fig, path: Path) -> Path:
    """Write a figure atomically (PNG rendered in memory, then temp file + rename).

    The layouts are fixed (``subplots_adjust``), not ``tight_layout``: that would draw
    every figure twice.
    """
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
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


def _axes(summary: dict) -> tuple[tuple[str, ...], dict[str, str]]:
    """The axes of a campaign and their units: those of its machine (the beam's ``(y, rz)`` by default)."""
    trials = summary.get("trials") or []
    names = tuple(trials[0].get("rms_ek", {})) if trials else ()
    if not names or names == AXES:
        return AXES, UNITS
    from hil.model.machine import MachineError, load_machine
    from hil.model.trust import check_machine_code

    try:
        machine = (summary.get("scenario") or {}).get("machine")
        check_machine_code(machine, origin="a run folder's summary.json")  # the units are not worth its code
        mach = load_machine(machine)
        units = dict(zip(mach.axis_names, mach.axis_units))
    except (MachineError, TypeError):
        units = {}
    return names, {a: units.get(a, "") for a in names}


def _rate(t: Any) -> str:
    """``"1024 Hz"``: the rate of a uniform time grid."""
    t = np.asarray(t)
    return f"{1.0 / (t[1] - t[0]):.0f} Hz" if t.size > 1 else ""


def _rms_table(rf: RunFolder) -> dict[str, Any]:
    s = rf.read_summary()
    axes, units = _axes(s)
    out: dict[str, Any] = {"aborted": np.array([bool(t.get("aborted")) for t in s["trials"]], dtype=bool),
                           "axes": axes, "units": units}
    for key in ("rms_ek", "rms_et", "rms_et_true"):
        for a in axes:
            out[f"{key}_{a}"] = np.array([np.nan if t.get(key, {}).get(a) is None else t[key][a]
                                          for t in s["trials"]])
    return out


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


def _fit_ylim(ax, *series: np.ndarray) -> None:
    """Fit the y axis to ``series`` (finite values only), 10 % margin; a flat series gets a unit-less pad."""
    v = np.concatenate([_finite(s) for s in series]) if series else np.zeros(0)
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    pad = 0.1 * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    ax.set_ylim(lo - pad, hi + pad)


def _error_panel(ax, tr: dict[str, Any], i: int, window: tuple[float, float] | None = None) -> None:
    """True e(t), measured e(t) (lighter) and e[k] (markers) of axis ``i``, y scale fitting true e(t) and e[k]."""
    tf, t = np.asarray(tr["t_fine"]), np.asarray(tr["t"])
    sel_f = slice(None) if window is None else (tf >= window[0]) & (tf <= window[1])
    sel = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    has_true = "e_fine_true" in tr and np.isfinite(tr["e_fine_true"][:, i]).any()
    ax.plot(tf[sel_f], tr["e_fine"][sel_f, i], label=f"{E_MEASURED} (sensors, {_rate(tf)})", **QUANTITY_STYLE[E_MEASURED])
    if has_true:
        ax.plot(tf[sel_f], tr["e_fine_true"][sel_f, i], label=f"{E_TRUE} (noise-free position)",
                **QUANTITY_STYLE[E_TRUE])
    ax.plot(t[sel], tr["e"][sel, i], label=f"{E_K} ({_rate(t)})", **QUANTITY_STYLE[E_K])
    fit = [tr["e"][sel, i]] + ([tr["e_fine_true"][sel_f, i]] if has_true else [tr["e_fine"][sel_f, i]])
    _fit_ylim(ax, *fit)
    if window is not None:
        ax.set_xlim(*window)
    if not np.isfinite(tr["e"][:, i]).any() and not np.isfinite(tr["e_fine"][:, i]).any():
        ax.text(0.5, 0.5, "no samples before the abort", ha="center", va="center", transform=ax.transAxes)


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


def _errors_figure(plt, first: tuple[int, dict], last: tuple[int, dict], path: Path,
                   axes: tuple[tuple[str, ...], dict[str, str]] = (AXES, UNITS)) -> Path:
    """errors.png: first trial, last trial, and a zoom on the last trial around its largest true error."""
    (j0, tr0), (j1, tr1) = first, last
    names, units = axes
    n = len(names)
    fig, ax = plt.subplots(n, 3, figsize=(14, 3.2 * n), squeeze=False)
    ref = tr1["e_fine_true"] if "e_fine_true" in tr1 and np.isfinite(tr1["e_fine_true"]).any() else tr1["e_fine"]
    wins = [zoom_window(np.asarray(tr1["t_fine"]), ref[:, i]) for i in range(n)]
    for col, (j, tr) in enumerate(((j0, tr0), (j1, tr1), (j1, tr1))):
        for i, a in enumerate(names):
            w = wins[i] if col == 2 else None
            _error_panel(ax[i][col], tr, i, w)
            _abort_marks(ax[i][col], tr, w)
            zoom = f", zoom {w[0]:.2f}-{w[1]:.2f} s" if w else ""
            ax[i][col].set_title(f"trial {j}{zoom}: {a}", fontsize=9, loc="left")
            ax[i][col].set_xlabel("time in trial [s]", fontsize=8)
            ax[i][col].grid(alpha=0.3)
            ax[i][col].tick_params(labelsize=8)
        for i, a in enumerate(names):
            ax[i][col].set_ylabel(f"e_{a} [{units[a]}]") if col == 0 else None
    handles, labels = ax[0][2].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"Tracking error, first and last trial ({paper_ref('errors')})", x=0.01, ha="left", fontsize=11)
    note = _abort_lines((first, last))
    if note:
        fig.text(0.01, 0.94, note, color="darkred", fontsize=8, va="top")
    k = 6.4 / (3.2 * n)  # the margins in inches of the beam's two-axis figure
    top = 1 - (0.12 + 0.025 * (note.count("\n") + 1 if note else 0)) * k
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.08 * k, top=top, wspace=0.28, hspace=0.42)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _rms_panel(ax, tab: dict[str, np.ndarray], a: str, index: int | None = None, label: str = "") -> None:
    """RMS e[k], e(t) measured and e(t) true per trial of one axis; aborted trials marked with a cross."""
    n = np.arange(len(tab[f"rms_ek_{a}"]))
    prefix = f"{label} " if label else ""
    for key, q in (("rms_ek", E_K), ("rms_et", E_MEASURED), ("rms_et_true", E_TRUE)):
        v = tab[f"{key}_{a}"]
        if not (np.isfinite(v) & (v > 0)).any():
            continue
        style = RMS_STYLE[q] if index is None else run_style(index, q, rms=True)
        ax.semilogy(n, np.where(v > 0, v, np.nan), label=f"{prefix}RMS {q}", **style)
    if tab["aborted"].any():
        k = np.flatnonzero(tab["aborted"])
        v = tab[f"rms_ek_{a}"][k]
        ax.semilogy(k, np.where(np.isfinite(v) & (v > 0), v, np.nan), "x", color="darkred", ms=8,
                    label=f"{prefix}aborted (RMS of the samples before the abort)")
    ax.set_xlabel("trial")
    ax.set_ylabel(f"RMS {a} [{tab.get('units', UNITS).get(a, '')}]")
    _lean_log_axis(ax)


def _rms_figure(plt, tabs: Sequence[tuple[str, dict]], path: Path, title: str) -> Path:
    """RMS per trial, one panel per axis; one run (quantity colours) or several (run colours)."""
    axes = tabs[0][1].get("axes", AXES) if tabs else AXES
    fig, ax = plt.subplots(1, len(axes), figsize=(5.5 * len(axes), 4.4), squeeze=False)
    ax = ax[0]
    for i, a in enumerate(axes):
        for idx, (label, tab) in enumerate(tabs):
            _rms_panel(ax[i], tab, a, None if len(tabs) == 1 else idx, label if len(tabs) > 1 else "")
        ax[i].set_title(f"{a}", fontsize=9, loc="left")
    handles, labels = ax[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))), fontsize=7, frameon=False)
    fig.suptitle(f"{title} ({paper_ref('rms')})", x=0.01, ha="left", fontsize=11)
    rows = -(-len(labels) // 3)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14 + 0.035 * rows, top=0.88, wspace=0.25)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _theta_grid(plt, names: Sequence[str], units: dict[str, str]):
    cols = 4
    rows = max(1, -(-len(names) // cols))
    fig, ax = plt.subplots(rows, cols, figsize=(3 * cols, 2.5 * rows + 0.9), squeeze=False)
    for idx in range(len(names), rows * cols):
        ax[idx // cols][idx % cols].axis("off")
    panels = []
    for idx, n in enumerate(names):
        a_ = ax[idx // cols][idx % cols]
        a_.set_title(f"theta_{n} [{units.get(n, '')}]", fontsize=8, loc="left", pad=10)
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


def _parameters_figure(plt, runs: Sequence[tuple[str, dict]], path: Path, title: str) -> Path:
    """theta per trial, one panel per parameter that is non-zero in some run."""
    names: list[str] = []
    units: dict[str, str] = {}
    for _, s in runs:
        units.update(s.get("units", {}))
        for t in s["trials"]:
            names += [n for n, v in t["theta"].items() if v != 0 and n not in names]
    fig, ax, panels, rows = _theta_grid(plt, names, units)
    for a_, n in zip(panels, names):
        for idx, (label, s) in enumerate(runs):
            vals = [t["theta"].get(n, np.nan) for t in s["trials"]]
            style = THETA_STYLE if len(runs) == 1 else {**THETA_STYLE, "color": run_style(idx, E_K)["color"]}
            a_.plot(vals, label=label or None, **style)
    if not names:
        ax[0][0].axis("on")
        ax[0][0].text(0.5, 0.5, "no non-zero parameters", ha="center", va="center", transform=ax[0][0].transAxes)
    elif len(runs) > 1:
        handles, labels = panels[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize=7, frameon=False)
    fig.suptitle(f"{title} ({paper_ref('parameters')})", x=0.01, ha="left", fontsize=11)
    h = 2.5 * rows + 0.9
    bottom = (0.55 + (0.25 * -(-len(runs) // 3) if len(runs) > 1 else 0)) / h
    fig.subplots_adjust(left=0.07, right=0.98, bottom=bottom, top=1 - 0.6 / h, wspace=0.4, hspace=0.75)
    out = _save(fig, path)
    plt.close(fig)
    return out


def campaign_figures(run_dir: str | Path) -> list[Path]:
    """Write ``errors.png``, ``rms.png`` and ``parameters.png`` into ``RUN_DIR/figures``.

    ``errors.png``: the first and last trial and a :data:`ZOOM_WIDTH` zoom on the last one
    (true e(t) main trace, measured e(t) lighter, e[k] markers; an aborted trial says why);
    ``rms.png``: RMS per trial of e[k] and both e(t) (aborted trials crossed);
    ``parameters.png``: every parameter that is non-zero in some trial. Nothing is written
    if no trial completed.
    """
    plt = _plt()
    rf = RunFolder(run_dir)
    done = rf.completed_trials()
    if not done:
        return []
    out = rf.make_dir(rf.figures_dir)  # no link inside the run folder is followed
    s = rf.read_summary()
    paths = [_errors_figure(plt, (done[0], rf.read_trial(done[0])), (done[-1], rf.read_trial(done[-1])),
                            out / "errors.png", _axes(s)),
             _rms_figure(plt, [("", _rms_table(rf))], out / "rms.png", "RMS of the tracking error per trial")]
    if any(v != 0 for t in s["trials"] for v in t["theta"].values()):
        paths.append(_parameters_figure(plt, [("", s)], out / "parameters.png", "Feedforward parameters per trial"))
    return paths


def compare_figure(run_dirs: Sequence[str | Path], labels: Sequence[str], out: str | Path) -> Path:
    """RMS e[k] and e(t) per trial of several runs side by side (cf. Figs. 12, 15, 18, 21)."""
    tabs = [(lab, _rms_table(RunFolder(rd))) for rd, lab in zip(run_dirs, labels)]
    return _rms_figure(_plt(), tabs, Path(out), "RMS of the tracking error per trial")


def _dig(d: dict, dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _short(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def compare_labels(rows: Sequence[dict]) -> list[str]:
    """Unique legend labels for compared runs, naming what differs between them.

    With a ``scenario`` in each row, the label is ``structure/differentiator`` followed by
    every other field of :data:`LABEL_FIELDS` whose value is not the same in all runs
    (``distance=0.002``, ``noise=1e-07``, ``profile=experiment``, ...). Without one, it is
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
        differ = [f for f in LABEL_FIELDS[2:] if len({repr(_dig(r["scenario"], f)) for r in rows}) > 1]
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


def _last_trial(rf: RunFolder, summary: dict) -> tuple[int, dict[str, np.ndarray]] | None:
    good = [t["trial"] for t in summary["trials"] if not t["aborted"]]
    if not good:
        return None
    j = int(good[-1])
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
    """The last completed trial of each run: one row per run and axis, each on its own scale.

    Runs that differ by orders of magnitude (diagonal vs full structure in rz) stay readable:
    no run lies flat at 0 on another run's scale.
    """
    shown = [r for r in runs if r["last"] is not None]
    nrows = max(1, len(shown))
    fig, ax = plt.subplots(nrows, 2, figsize=(12, 1.9 * nrows + 1.2), squeeze=False, sharex=True)
    for row, r in enumerate(shown):
        j, tr = r["last"]
        for i, a in enumerate(AXES):
            _error_panel(ax[row][i], tr, i)
            ax[row][i].set_title(f"{r['label']}, trial {j}: {a} [{UNITS[a]}]", fontsize=8, loc="left")
            ax[row][i].grid(alpha=0.3)
            ax[row][i].tick_params(labelsize=7)
            ax[row][i].yaxis.get_offset_text().set_fontsize(7)
    if not shown:
        ax[0][0].text(0.5, 0.5, "no completed trial in any run", ha="center", va="center",
                      transform=ax[0][0].transAxes)
    for i in range(2):
        ax[-1][i].set_xlabel("time in trial [s]")
    handles, labels = ax[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"Tracking error of each run's last completed trial ({paper_ref('errors')})", x=0.01, ha="left",
                 fontsize=11)
    h = 1.9 * nrows + 1.2
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.5 / h, top=1 - 0.75 / h, hspace=0.55, wspace=0.2)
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
      row per run on its own scale (cf. Figs. 11, 14, 17, 20);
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
    """
    runs = []
    for rd, lab in zip(run_dirs, labels):
        rf = RunFolder(rd)
        s = rf.read_summary()
        runs.append({"label": lab, "rms": _rms_table(rf), "summary": s, "last": _last_trial(rf, s)})
    plt = _plt()
    paths = compare_paths(out)
    return {
        "rms": _rms_figure(plt, [(r["label"], r["rms"]) for r in runs], paths["rms"],
                           "RMS of the tracking error per trial"),
        "errors": _compare_errors_figure(plt, runs, paths["errors"]),
        "parameters": _parameters_figure(plt, [(r["label"], r["summary"]) for r in runs], paths["parameters"],
                                         "Feedforward parameters per trial"),
    }
