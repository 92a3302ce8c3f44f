"""The paper's SISO results (section 4): Fig. 3, Fig. 6 and Table 1.

Every function returns plain data (and writes PNG figures when given a directory) so
that the CLI, the tests and the README quote the same numbers.

The reference of section 4.2 is not given numerically in the paper. Two documented
4th-order point-to-point references are available (:data:`TABLE1_REFERENCES`):

* ``"paper"`` (default): chosen by a grid search over the profile's bounds and the
  simulated window so that the four ratios of Table 1 (LPFF-model / MRFF and
  LPFF-tuned / MRFF for G2 and G4) are reproduced within a factor 1.5
  (:func:`table1` reports each ratio side by side with the paper's). Distance 1,
  v 5, a 250, j 5e4, s 1e7 (units/s^k): one-sample (Ts) snap and jerk pulses, 4 Ts of
  acceleration build-up, 0.17 s of constant velocity (Fig. 6(b) discusses the "constant
  velocity regions"), 0.23 s of motion from t = 0.05 s, simulated for 0.58 s.
* ``"steep"``: the earlier choice, distance 1, v 20, a 1e3, j 1e5, s 1e7: 0.09 s of motion
  (18 samples, two-sample snap pulses), simulated for 0.4 s. Its G4 ratio
  LPFF-tuned / MRFF is about 7 where the paper has 1.8.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import control
import numpy as np

from sdff.basis import basis_matrix
from sdff.differentiators import (
    BackwardDifferentiator, MultirateZOHDifferentiator, SingleRatePoleWarning,
    SingleRateZOHDifferentiator,
)
from sdff.inversion import MultirateFeedforward
from sdff.metrics import rms
from sdff.plants import g2, g4
from sdff.simulate import simulate_sampled_data
from sdff.trajectory import plan_point_to_point

__all__ = ["FIG3_REFERENCE", "TABLE1_REFERENCE", "TABLE1_REFERENCES", "TABLE1_CASES", "PAPER_TABLE1", "Table1Plant",
           "ExactZOHPlant", "fig3", "table1", "table1_ratios", "fig6"]

TS = 5e-3
#: Fig. 3: 1st-order profile (ramp), m = 1, Ts = 5 ms; evaluated on a Ts/10 grid.
FIG3_REFERENCE = dict(distance=0.1, order=1, v_max=1.0, t_start=0.02)
#: Section 4.2 / Table 1: the 4th-order references (profile bounds, motion start) and the
#: simulated window ``duration`` (s); e(t) on a 0.5 ms grid. See the module docstring.
TABLE1_REFERENCES: dict[str, dict[str, float]] = {
    "paper": dict(distance=1.0, order=4, v_max=5.0, a_max=250.0, j_max=5e4, s_max=1e7, t_start=0.05,
                  duration=0.58),
    "steep": dict(distance=1.0, order=4, v_max=20.0, a_max=1e3, j_max=1e5, s_max=1e7, t_start=0.05,
                  duration=0.4),
}
#: The default Table 1 reference (``TABLE1_REFERENCES["paper"]``).
TABLE1_REFERENCE = TABLE1_REFERENCES["paper"]
#: Factor within which a ratio counts as reproduced.
RATIO_TOLERANCE = 1.5
FINE = 10  # 5 ms / 10 = 0.5 ms


def _reference(spec: dict):
    spec = dict(spec)
    spec.pop("duration", None)
    return plan_point_to_point(spec.pop("distance"), spec.pop("order"), **spec)


def _table1_spec(reference: str | Mapping[str, float]) -> dict[str, float]:
    if isinstance(reference, str):
        if reference not in TABLE1_REFERENCES:
            raise ValueError(f"reference must be one of {sorted(TABLE1_REFERENCES)} or a mapping of "
                             f"profile bounds; got {reference!r}")
        return dict(TABLE1_REFERENCES[reference])
    spec = dict(reference)
    missing = {"distance", "v_max", "a_max", "j_max", "s_max", "duration"} - set(spec)
    if missing:
        raise ValueError(f"reference must give distance, v_max, a_max, j_max, s_max and duration; "
                         f"got {sorted(spec)} (missing {sorted(missing)})")
    spec.setdefault("order", 4)
    spec.setdefault("t_start", 0.05)
    return spec


def fig3(out_dir: str | Path | None = None, *, n_samples: int = 40) -> dict:
    """Fig. 3: open-loop acceleration feedforward of G = 1/(m s^2) with three differentiators.

    Returns the RMS of e[k] and e(t) per differentiator and, if ``out_dir`` is given,
    writes ``fig3.png`` (inputs, outputs, errors).
    """
    m = 1.0
    G = control.tf([1.0], [m, 0.0, 0.0])
    r = _reference(FIG3_REFERENCE)
    diffs = {
        "backward": BackwardDifferentiator(TS),
        "single_rate": SingleRateZOHDifferentiator(TS),
        "multirate": MultirateZOHDifferentiator(TS),
    }
    results = {}
    for name, d in diffs.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SingleRatePoleWarning)
            u = m * d.apply(r, 2, n_samples)
        results[name] = simulate_sampled_data(G, TS, n_samples, u_ff=u, reference=r, fine=FINE)
    summary = {
        name: {"rms_ek": float(rms(res.e)[0]), "rms_et": float(rms(res.e_fine)[0])}
        for name, res in results.items()
    }
    if out_dir is not None:
        _plot_fig3(results, r, Path(out_dir))
    return {"reference": dict(FIG3_REFERENCE), "Ts": TS, "m": m, "results": summary}


def _plot_fig3(results, r, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    colors = {"backward": "tab:blue", "single_rate": "tab:orange", "multirate": "tab:green"}
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for name, res in results.items():
        ax[0].step(res.t * 1e3, res.u[:, 0], where="post", color=colors[name], label=name)
        ax[1].plot(res.t_fine * 1e3, res.y_fine[:, 0], color=colors[name])
        ax[2].plot(res.t_fine * 1e3, res.e_fine[:, 0] * 1e3, color=colors[name], label=f"{name} e(t)")
        ax[2].plot(res.t * 1e3, res.e[:, 0] * 1e3, "o", ms=3, color=colors[name])
    any_res = next(iter(results.values()))
    ax[1].plot(any_res.t_fine * 1e3, any_res.r_fine[:, 0], "k--", label="reference")
    ax[0].set_ylabel("u [N]")
    ax[1].set_ylabel("y [m]")
    ax[2].set_ylabel("e [mm]")
    ax[2].set_xlabel("time [ms]")
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    ax[0].set_title("Fig. 3: acceleration feedforward, G = 1/(m s^2), Ts = 5 ms (dots: e[k])")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = out / "fig3.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


#: The two plants of Table 1 with their basis orders and model parameters (eq. 28 / 31).
TABLE1_CASES: dict[str, tuple[Callable[[], control.TransferFunction], list[int], np.ndarray]] = {
    "G2": (g2, [0, 1, 2], np.array([4.0, 8e-2, 4e-4])),
    "G4": (g4, [2, 4], np.array([2e-4 + 2e-4, 2e-4 * 2e-4 / 20.0])),
}


class Table1Plant(Protocol):
    """An open-loop plant for Table 1 (the exact ZOH solution, or physics elsewhere).

    Called with the case name (``"G2"`` or ``"G4"``, :data:`TABLE1_CASES`), the input ``u``
    (shape (N,), held on [k Ts, (k+1) Ts)), ``Ts`` and a fine-grid factor ``fine``; returns the
    output y at ``t_i = i Ts / fine``, i = 0 .. N fine - 1 (shape (N fine,)), from rest.
    ``description`` says what computes it (shown by the CLI and stored in the result).
    """

    description: str

    def __call__(self, case: str, u: np.ndarray, Ts: float, fine: int) -> np.ndarray: ...


class ExactZOHPlant:
    """The default :class:`Table1Plant`: the exact ZOH solution (:func:`sdff.simulate.simulate_sampled_data`)."""

    description = "exact ZOH discretisation (matrix exponential), sdff.simulate"

    def __call__(self, case: str, u: np.ndarray, Ts: float, fine: int) -> np.ndarray:
        G = TABLE1_CASES[case][0]()
        return simulate_sampled_data(G, Ts, u.shape[0], u_ff=u, fine=fine).y_fine[:, 0]


@dataclass(frozen=True)
class _OpenLoop:
    """One open-loop run of Table 1: e[k] and e(t) (2-D, time x 1, as SampledDataResult)."""

    t: np.ndarray
    e: np.ndarray
    t_fine: np.ndarray
    e_fine: np.ndarray


def _open_loop(plant: Table1Plant, case: str, u: np.ndarray, r, N: int) -> _OpenLoop:
    y_fine = np.asarray(plant(case, u, TS, FINE), dtype=float)
    if y_fine.shape != (N * FINE,) or not np.all(np.isfinite(y_fine)):
        raise ValueError(f"plant must return {N * FINE} finite outputs for {case}; got shape {y_fine.shape}")
    t, t_fine = np.arange(N) * TS, np.arange(N * FINE) * (TS / FINE)
    e_fine = r.derivative(t_fine, 0)[:, None] - y_fine[:, None]
    return _OpenLoop(t=t, e=e_fine[::FINE], t_fine=t_fine, e_fine=e_fine)


def _table1_runs(spec: Mapping[str, float], plant: Table1Plant | None = None):
    plant = ExactZOHPlant() if plant is None else plant
    r = _reference(spec)
    N = int(round(spec["duration"] / TS))
    if r.t_end > N * TS:
        raise ValueError(f"reference duration must cover the motion (ends at {r.t_end:.3f} s); "
                         f"got duration={spec['duration']}")
    mr = MultirateZOHDifferentiator(TS)
    runs = {}
    for name, (make_G, orders, theta_model) in TABLE1_CASES.items():
        Psi = basis_matrix(r, orders, mr, N)
        u_mrff = MultirateFeedforward(make_G(), TS).feedforward(r, N)
        # tuning min ||e[k]||_2: e = r - Y theta with Y[:, i] the sampled response to Psi[:, i]
        Y = np.column_stack([plant(name, Psi[:, i], TS, 1) for i in range(len(orders))])
        rk = r.derivative(np.arange(N) * TS)
        theta_tuned, *_ = np.linalg.lstsq(Y, rk, rcond=None)
        inputs = {"mrff": u_mrff, "lpff_model": Psi @ theta_model, "lpff_tuned": Psi @ theta_tuned}
        sims = {k: _open_loop(plant, name, u, r, N) for k, u in inputs.items()}
        runs[name] = dict(sims=sims, theta_model=theta_model, theta_tuned=theta_tuned, orders=orders)
    return r, runs


PAPER_TABLE1 = {
    "G2": {"mrff": 1.81e-3, "lpff_model": 1.78e-1, "lpff_tuned": 2.20e-3},
    "G4": {"mrff": 4.65e-4, "lpff_model": 4.14e-3, "lpff_tuned": 8.35e-4},
}


def _ratios(values: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """The four ratios of Table 1: LPFF-model / MRFF and LPFF-tuned / MRFF per plant."""
    return {
        f"{g}_{k}_over_mrff": values[g][k] / values[g]["mrff"]
        for g in ("G2", "G4") for k in ("lpff_model", "lpff_tuned")
    }


def table1_ratios(reference: str | Mapping[str, float] = "paper") -> dict[str, Any]:
    """The four ratios of Table 1 for a reference, side by side with the paper's.

    Parameters
    ----------
    reference : {"paper", "steep"} or mapping
        A name of :data:`TABLE1_REFERENCES` or a mapping with ``distance, v_max, a_max,
        j_max, s_max, duration`` (and optionally ``t_start``, ``order``).

    Returns
    -------
    dict
        ``{name: {"paper": x, "ours": x, "factor": ours/paper, "within_1.5x": bool}}`` for
        the names ``G2_lpff_model_over_mrff``, ``G2_lpff_tuned_over_mrff``,
        ``G4_lpff_model_over_mrff``, ``G4_lpff_tuned_over_mrff``, plus ``"all_within"``.
    """
    return table1(reference)["ratios"]


def table1(reference: str | Mapping[str, float] = "paper", *, plant: Table1Plant | None = None) -> dict[str, Any]:
    """Table 1: RMS(e(t)) of MRFF and LPFF (model / tuned) for G2 (26) and G4 (29).

    MRFF is the multirate feedforward (exact model inversion, perfect state tracking every
    n samples); LPFF is eq. (43) with the multirate ZOH basis (27) / (30) and either the
    model parameters (28) / (31) or the parameters minimising ||e[k]||_2 (least squares on
    the sampled responses of the basis). Open loop, Ts = 5 ms, e(t) every 0.5 ms.

    Parameters
    ----------
    reference : {"paper", "steep"} or mapping
        See :func:`table1_ratios`.
    plant : Table1Plant, optional
        What computes the outputs (the tuning's sampled responses and the three runs);
        default :class:`ExactZOHPlant`. ``hil`` offers MuJoCo physics through the
        ``sdff.table1_plants`` entry point (``sdff table1 --plant mujoco``).

    Returns
    -------
    dict
        ``{"G2": {"mrff", "lpff_model", "lpff_tuned"}, "G4": {...}, "paper": {...},
        "ratios": {name: {"paper", "ours", "factor", "within_1.5x"}, "all_within": bool},
        "rms_ek": {...}, "theta": {...}, "reference": {...}, "ordering_matches_paper": {...},
        "plant": description}``.
    """
    spec = _table1_spec(reference)
    plant = ExactZOHPlant() if plant is None else plant
    _, runs = _table1_runs(spec, plant)
    out: dict = {}
    for name, run in runs.items():
        out[name] = {k: float(rms(s.e_fine)[0]) for k, s in run["sims"].items()}
    out["paper"] = PAPER_TABLE1
    ours, paper = _ratios(out), _ratios(PAPER_TABLE1)
    ratios: dict[str, Any] = {}
    for k in ours:
        factor = ours[k] / paper[k]
        ratios[k] = {"paper": paper[k], "ours": ours[k], "factor": factor,
                     f"within_{RATIO_TOLERANCE}x": bool(1.0 / RATIO_TOLERANCE <= factor <= RATIO_TOLERANCE)}
    ratios["all_within"] = all(v[f"within_{RATIO_TOLERANCE}x"] for v in ratios.values())
    out["ratios"] = ratios
    out["rms_ek"] = {name: {k: float(rms(s.e)[0]) for k, s in run["sims"].items()} for name, run in runs.items()}
    out["theta"] = {
        name: {"orders": run["orders"], "model": run["theta_model"].tolist(), "tuned": run["theta_tuned"].tolist()}
        for name, run in runs.items()
    }
    name = reference if isinstance(reference, str) else "custom"
    out["reference"] = dict(spec, name=name, Ts=TS, fine_grid=TS / FINE)
    out["ordering_matches_paper"] = {
        g: sorted(out[g], key=out[g].get) == sorted(PAPER_TABLE1[g], key=PAPER_TABLE1[g].get)
        for g in ("G2", "G4")
    }
    out["plant"] = str(getattr(plant, "description", type(plant).__name__))
    return out


def fig6(out_dir: str | Path, reference: str | Mapping[str, float] = "paper") -> Path:
    """Fig. 6: reference (a) and e(t) for G2 (b) and G4 (c); writes ``fig6.png``.

    ``reference`` as in :func:`table1` (the Table 1 runs are plotted).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = _table1_spec(reference)
    r, runs = _table1_runs(spec)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = {"mrff": "MRFF, model", "lpff_model": "LPFF, model", "lpff_tuned": "LPFF, tuned min ||e[k]||"}
    fig, ax = plt.subplots(3, 1, figsize=(7, 9))
    t = np.linspace(0, spec["duration"], 2000)
    for m, ls in zip(range(5), ["-", "--", "-.", ":", "-"]):
        sig = r.derivative(t, m)
        peak = np.max(np.abs(sig)) or 1.0
        ax[0].plot(t, sig / peak, ls, label=f"d^{m}r/dt^{m} / {peak:.3g}")
    ax[0].set_title("(a) 4th-order reference and derivatives (normalised)")
    ax[0].legend(fontsize=7)
    for a, name in zip(ax[1:], ("G2", "G4")):
        n = 2 if name == "G2" else 4
        for key, sim in runs[name]["sims"].items():
            (line,) = a.plot(sim.t_fine, sim.e_fine[:, 0], label=labels[key])
            a.plot(sim.t[::n], sim.e[::n, 0], "o", ms=3, color=line.get_color())
        a.set_yscale("symlog", linthresh=1e-5)
        a.set_title(f"({'b' if name == 'G2' else 'c'}) e(t) for {name} (dots every {n} Ts)")
        a.legend(fontsize=7)
    for a in ax:
        a.grid(alpha=0.3)
        a.set_xlabel("time [s]")
    fig.tight_layout()
    path = out / "fig6.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
