"""Static figures of campaigns (matplotlib, PNG), like the paper's Figs. 11-16 and 17-22.

Every e(t) is shown in both views the trial records carry: **measured (sensors)**, what the
1024 Hz sensors report with their delay, noise and quantisation (the paper's figures), and
**true (noise-free position)**, from the true positions of the beam.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, atomic_write_bytes

__all__ = ["campaign_figures", "compare_figure", "compare_figures", "compare_labels", "compare_paths"]

AXES = ("y", "rz")
UNITS = {"y": "m", "rz": "rad"}
MEASURED = "measured (sensors)"
TRUE = "true (noise-free position)"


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


def _rms_axes(ax, xlabel: str) -> None:
    """Titles, labels, log axes and legends of a (y, rz) pair of RMS-per-trial panels."""
    for i, a in enumerate(AXES):
        ax[i].set_title(f"RMS error {a} [{UNITS[a]}]")
        ax[i].set_xlabel(xlabel)
        _lean_log_axis(ax[i])
        ax[i].legend(fontsize=7)


def _axes(summary: dict) -> tuple[tuple[str, ...], dict[str, str]]:
    """The axes of a campaign and their units: those of its machine (the beam's ``(y, rz)`` by default)."""
    trials = summary.get("trials") or []
    names = tuple(trials[0].get("rms_ek", {})) if trials else ()
    if not names or names == AXES:
        return AXES, UNITS
    from hil.model.machine import MachineError, load_machine

    try:
        mach = load_machine((summary.get("scenario") or {}).get("machine"))
        units = dict(zip(mach.axis_names, mach.axis_units))
    except (MachineError, TypeError):
        units = {}
    return names, {a: units.get(a, "") for a in names}


def _rate(t: np.ndarray) -> str:
    return f"{1.0 / (t[1] - t[0]):.0f} Hz" if t.size > 1 else ""


def _rms_table(rf: RunFolder) -> dict[str, np.ndarray]:
    s = rf.read_summary()
    out = {}
    for key in ("rms_ek", "rms_et", "rms_et_true"):
        for a in _axes(s)[0]:
            out[f"{key}_{a}"] = np.array([np.nan if t.get(key, {}).get(a) is None else t[key][a]
                                          for t in s["trials"]])
    return out


def campaign_figures(run_dir: str | Path) -> list[Path]:
    """Write ``errors.png``, ``rms.png`` and ``parameters.png`` into ``RUN_DIR/figures``."""
    plt = _plt()
    rf = RunFolder(run_dir)
    done = rf.completed_trials()
    if not done:
        return []
    out = rf.figures_dir
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    first, last = rf.read_trial(done[0]), rf.read_trial(done[-1])
    axes, units = _axes(rf.read_summary())
    n = len(axes)
    height = 3.0 * n + 0.6
    fig, ax = plt.subplots(n, 2, figsize=(11, height), sharex=True, squeeze=False)
    for col, (tr, lab) in enumerate(((first, f"trial {done[0]}"), (last, f"trial {done[-1]}"))):
        for i, a in enumerate(axes):
            ax[i][col].plot(tr["t_fine"], tr["e_fine"][:, i], color="tab:blue", lw=1,
                            label=f"e(t) {MEASURED}, {_rate(tr['t_fine'])}")
            if "e_fine_true" in tr and np.isfinite(tr["e_fine_true"]).any():
                ax[i][col].plot(tr["t_fine"], tr["e_fine_true"][:, i], color="tab:green", lw=1, alpha=0.8,
                                label=f"e(t) {TRUE}")
            ax[i][col].plot(tr["t"], tr["e"][:, i], ".", color="tab:red", ms=3, label=f"e[k], {_rate(tr['t'])}")
            ax[i][col].set_ylabel(f"e_{a} [{units[a]}]")
            ax[i][col].grid(alpha=0.3)
            ax[i][col].set_title(f"{lab}: {a}", fontsize=9)
        ax[n - 1][col].set_xlabel("time in trial [s]")
    ax[0][0].legend(fontsize=7)
    fig.suptitle("Tracking error e(t) and e[k], first and last trial (cf. Fig. 11/14)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.6 / height, top=1 - 0.65 / height, wspace=0.22, hspace=0.25)
    paths.append(_save(fig, out / "errors.png"))
    plt.close(fig)

    tab = _rms_table(rf)
    fig, ax = plt.subplots(1, n, figsize=(5 * n, 4), squeeze=False)
    ax = ax[0]
    for i, a in enumerate(axes):
        ax[i].semilogy(tab[f"rms_ek_{a}"], "o-", label="RMS e[k]")
        ax[i].semilogy(tab[f"rms_et_{a}"], "s--", mfc="none", label=f"RMS e(t) {MEASURED}")
        if np.isfinite(tab[f"rms_et_true_{a}"]).any():
            ax[i].semilogy(tab[f"rms_et_true_{a}"], "^:", mfc="none", label=f"RMS e(t) {TRUE}")
        ax[i].set_title(f"{a} [{units[a]}]")
        ax[i].set_xlabel("trial")
        _lean_log_axis(ax[i])
        ax[i].legend(fontsize=7)
    fig.suptitle("RMS of the tracking error per trial (cf. Fig. 12/15)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.85, wspace=0.25)
    paths.append(_save(fig, out / "rms.png"))
    plt.close(fig)

    s = rf.read_summary()
    names = list(s["trials"][0]["theta"])
    thetas = np.array([[t["theta"][n] for n in names] for t in s["trials"]])
    active = [k for k, n in enumerate(names) if np.any(thetas[:, k] != 0)]
    if active:
        cols = 4
        rows = -(-len(active) // cols)
        fig, ax = plt.subplots(rows, cols, figsize=(3 * cols, 2.4 * rows), squeeze=False)
        units = s.get("units", {})
        for idx, k in enumerate(active):
            a_ = ax[idx // cols][idx % cols]
            a_.plot(thetas[:, k], "o-", ms=3)
            a_.set_title(f"theta_{names[k]} [{units.get(names[k], '')}]", fontsize=8)
            a_.grid(alpha=0.3)
            a_.locator_params(nbins=4)  # fewer tick artists: most of a small panel's drawing time
            a_.tick_params(labelsize=7)
        for idx in range(len(active), rows * cols):
            ax[idx // cols][idx % cols].axis("off")
        fig.suptitle("Feedforward parameters per trial (cf. Fig. 13/16)")
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=1 - 0.5 / (2.4 * rows), wspace=0.35,
                            hspace=0.55)
        paths.append(_save(fig, out / "parameters.png"))
        plt.close(fig)
    return paths


def compare_figure(run_dirs: Sequence[str | Path], labels: Sequence[str], out: str | Path) -> Path:
    """RMS e[k] and e(t) per trial of several runs side by side (cf. Figs. 18/21)."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for rd, lab in zip(run_dirs, labels):
        tab = _rms_table(RunFolder(rd))
        for i, a in enumerate(AXES):
            (line,) = ax[i].semilogy(tab[f"rms_ek_{a}"], "o-", ms=3, label=f"{lab} e[k]")
            ax[i].semilogy(tab[f"rms_et_{a}"], "s--", ms=3, mfc="none", color=line.get_color(),
                           label=f"{lab} e(t) {MEASURED}")
            if np.isfinite(tab[f"rms_et_true_{a}"]).any():
                ax[i].semilogy(tab[f"rms_et_true_{a}"], "^:", ms=3, mfc="none", color=line.get_color(),
                               label=f"{lab} e(t) {TRUE}")
    _rms_axes(ax, "trial")
    fig.tight_layout()
    out = _save(fig, Path(out))
    plt.close(fig)
    return out


def compare_labels(rows: Sequence[dict]) -> list[str]:
    """Unique legend labels for compared runs.

    The label is ``structure/differentiator`` (``/noq`` without quantization); runs whose
    labels coincide get their run folder's name appended, and if that still coincides
    (same folder name under different parents) their 0-based position ``#i``.

    Parameters
    ----------
    rows : sequence of dict
        One per run, with ``run_dir``, ``structure``, ``differentiator``, ``quantization``.

    Returns
    -------
    list of str
        Pairwise different labels, in the order of ``rows``.
    """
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


def compare_figures(run_dirs: Sequence[str | Path], labels: Sequence[str], out: str | Path) -> dict[str, Path]:
    """Several runs side by side, as the paper compares structures and differentiators.

    Everything is read first (a corrupt run folder raises before any figure is written),
    then three figures are written atomically (paths: :func:`compare_paths`):

    * ``rms``: RMS e[k] and e(t) per trial (cf. Figs. 12/18);
    * ``errors``: e(t) (1024 Hz) and e[k] (128 Hz) of each run's last completed trial, per
      axis (cf. Figs. 11/17);
    * ``parameters``: every parameter that is non-zero in some run, per trial, one line per
      run (cf. Figs. 13/19).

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
    written: dict[str, Path] = {}

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for r in runs:
        for i, a in enumerate(AXES):
            (line,) = ax[i].semilogy(r["rms"][f"rms_ek_{a}"], "o-", ms=3, label=f"{r['label']} e[k]")
            ax[i].semilogy(r["rms"][f"rms_et_{a}"], "s--", ms=3, mfc="none", color=line.get_color(),
                           label=f"{r['label']} e(t)")
    _rms_axes(ax, "trial (0-based)")
    fig.suptitle("RMS of the tracking error per trial (cf. Figs. 12/18)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.13, top=0.85, wspace=0.25)
    written["rms"] = _save(fig, paths["rms"])
    plt.close(fig)

    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for r in runs:
        if r["last"] is None:
            continue
        j, tr = r["last"]
        for i, a in enumerate(AXES):
            (line,) = ax[i].plot(tr["t_fine"], tr["e_fine"][:, i], lw=1, label=f"{r['label']}, trial {j}: e(t)")
            ax[i].plot(tr["t"], tr["e"][:, i], ".", ms=2, color=line.get_color())
    for i, a in enumerate(AXES):
        ax[i].set_ylabel(f"e_{a} [{UNITS[a]}]")
        ax[i].grid(alpha=0.3)
        ax[i].legend(fontsize=7)
    ax[1].set_xlabel("time in trial [s]   (lines: e(t), 1024 Hz; dots: e[k], 128 Hz)")
    fig.suptitle("Tracking error of the last completed trial (cf. Figs. 11/17)")
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.1, top=0.92, hspace=0.15)
    written["errors"] = _save(fig, paths["errors"])
    plt.close(fig)

    from matplotlib.ticker import MaxNLocator

    names: list[str] = []
    units: dict[str, str] = {}
    for r in runs:
        units.update(r["summary"].get("units", {}))
        for t in r["summary"]["trials"]:
            for n, v in t["theta"].items():
                if v != 0 and n not in names:
                    names.append(n)
    cols = 4
    rows = max(1, -(-len(names) // cols))
    fig, ax = plt.subplots(rows, cols, figsize=(3 * cols, 2.4 * rows + 0.6), squeeze=False)
    for idx, n in enumerate(names):
        a_ = ax[idx // cols][idx % cols]
        for r in runs:
            vals = [t["theta"].get(n, np.nan) for t in r["summary"]["trials"]]
            a_.plot(vals, "o-", ms=3, label=r["label"])
        a_.set_title(f"theta_{n} [{units.get(n, '')}]", fontsize=8)
        a_.grid(alpha=0.3)
        a_.tick_params(labelsize=7)
        a_.xaxis.set_major_locator(MaxNLocator(integer=True))
    for idx in range(len(names), rows * cols):
        ax[idx // cols][idx % cols].axis("off")
    if names:
        ax[0][0].legend(fontsize=6)
    else:
        ax[0][0].text(0.5, 0.5, "no non-zero parameters", ha="center", va="center", transform=ax[0][0].transAxes)
    fig.suptitle("Feedforward parameters per trial (0-based; cf. Figs. 13/19)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=1 - 0.5 / (2.4 * rows + 0.6), wspace=0.35,
                        hspace=0.55)
    written["parameters"] = _save(fig, paths["parameters"])
    plt.close(fig)
    return written
