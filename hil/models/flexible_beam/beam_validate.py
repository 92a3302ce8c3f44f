"""The flexible beam's validation against two linear models (paper Fig. 9): ``hil validate`` on the beam.

The beam's ``machine.toml`` names :func:`validation` as its ``validation`` hook; every other machine
is validated by :func:`hil.linear.validate_machine.validate_machine`. Three views of the same 2x2
decoupled plant (F_y, T_z) -> (y, R_z):

1. **FRF data**: a multisine experiment on the emulator (closed loop with the PD + notch
   feedback, two experiments, one per input), nonparametric estimate
   ``G(f_k) = Y(f_k) U(f_k)^{-1}`` at the excited DFT bins of the controller's samples, averaged
   over steady-state periods, with the coherence of the periods
   (:func:`hil.linear.validate.period_coherence`);
2. **MuJoCo linearisation** (:func:`hil.linear.mujoco_model.linearize` at rest: RK4's closed-form step), one
   physics step lifted to the controller period: ``(A^n, sum_j A^j B)`` for the ``n`` physics steps in Ts,
   which is the exact ZOH-at-Ts equivalent of the linearised physics;
3. **Linear model** from Euler-Bernoulli finite elements (:mod:`hil.models.flexible_beam.beam_linear`),
   ZOH-discretised at Ts.

All three are compared as ZOH-equivalent discrete frequency responses at Ts, so the
comparison does not mix continuous and sampled responses.

With ``profile="experiment"`` the emulator runs with the realism effects that belong in
an FRF (:data:`hil.linear.validate.FRF_EFFECTS`: delay, current amplifier, DAC, per-coil mismatch and the
coupling masses, which the MuJoCo linearisation includes too, being of the same MJCF);
the disturbances (sensor noise, floor vibration) and the amplitude-dependent force
constant stay off, so the figure shows the plant the learning meets on the rig.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import control
import numpy as np

from sdff._validation import check_int
from sdff.trajectory import Reference, ZeroTrajectory

from hil.linear.mujoco_model import linearize, modal_frequencies
from hil.linear.validate import FRF_EFFECTS, FRF_FILE, MultisineFRF, multisine, period_coherence, save_frf
from hil.loop.emulator import BeamEmulator
from hil.models.flexible_beam.beam_feedback import design_feedback
from hil.models.flexible_beam.beam_linear import mimo_model, natural_frequencies
from hil.models.flexible_beam.beam_mjcf import BeamParameters
from hil.plant.io import SensorModel

__all__ = ["measure_frf", "mujoco_lifted_model", "validate", "validation", "result_table", "AXES_IN", "AXES_OUT"]

#: The beam's decoupled inputs and axes, and their units (its machine.toml's [decoupling]).
AXES_IN = ("F_y", "T_z")
AXES_OUT = ("y", "rz")
UNITS_IN = ("N", "N m")
UNITS_OUT = ("m", "rad")
#: Multisine period of ``hil validate`` on the beam, s (frequency resolution 1 / period).
DEFAULT_PERIOD_S = 8.0


def measure_frf(emulator: BeamEmulator, controller: Any, *, f_min: float = 0.5, f_max: float = 60.0,
                n_lines: int = 120, period_s: float = 8.0, periods: int = 3,
                rms_force: float = 0.01, rms_torque: float = 0.002, seed: int = 0,
                progress: Callable[[str], None] | None = None) -> MultisineFRF:
    """Closed-loop multisine FRF of the emulator's decoupled 2x2 plant.

    The first period is discarded (transient); the remaining ``periods - 1`` are averaged.
    Excitations are added to the controller output; ``u`` is the total input, so the
    estimate ``G = Y U^{-1}`` is the plant's, not the closed loop's. ``progress(text)``,
    when given, is called before each of the two experiments.
    """
    Ts = emulator.Ts
    P = int(round(period_s / Ts))
    periods = check_int("periods", periods, minimum=2)
    df = 1.0 / (P * Ts)
    bins = np.unique(np.round(np.geomspace(f_min, f_max, n_lines) / df).astype(int))
    bins = bins[(bins > 0) & (bins < P // 2)]
    N = P * periods
    ref = Reference([ZeroTrajectory(), ZeroTrajectory()])
    Y = np.zeros((len(bins), 2, 2), dtype=complex)
    U = np.zeros((len(bins), 2, 2), dtype=complex)
    peak = 0.0
    coh = np.zeros((len(bins), 2, 2))
    for j, amp in enumerate((rms_force, rms_torque)):
        if progress is not None:
            progress(f"multisine experiment {j + 1}/2 on {AXES_IN[j]}: {periods} x {P * Ts:g} s simulated")
        exc = np.zeros((N, 2))
        exc[:, j] = np.tile(multisine(P, bins, amp, seed=seed + j), periods)
        tr = emulator.run(ref, N, u_ff=exc, controller=controller, trial_index=j)
        if tr.aborted:
            raise RuntimeError(f"multisine experiment {j} aborted: {tr.abort_reason}")
        peak = max(peak, float(np.max(np.abs(tr.sensors_true_fine))))
        yp, up = tr.y[P:].reshape(periods - 1, P, 2), tr.u[P:].reshape(periods - 1, P, 2)
        for i in range(2):
            coh[:, i, j] = period_coherence(yp[:, :, i], up[:, :, j], bins)
        y, u = yp.mean(axis=0), up.mean(axis=0)
        Y[:, :, j] = np.fft.rfft(y, axis=0)[bins]
        U[:, :, j] = np.fft.rfft(u, axis=0)[bins]
    G = Y @ np.linalg.inv(U)
    return MultisineFRF(f_hz=bins * df, G=G, peak_displacement=peak, periods=periods, coherence=coh)


def mujoco_lifted_model(emulator: BeamEmulator) -> control.StateSpace:
    """MuJoCo's one-step linearisation lifted to Ts and decoupled: (F_y, T_z) -> (y, R_z)."""
    lin = linearize(emulator.model)
    n = emulator.substeps * emulator.ticks_per_sample
    A = np.asarray(lin.A)
    Ak = np.eye(A.shape[0])
    S = np.zeros_like(A)
    for _ in range(n):
        S = S + Ak
        Ak = A @ Ak
    iu, iy = list(emulator.mimo_actuators), list(emulator.mimo_sensors)
    B = (S @ lin.B)[:, iu] @ emulator.T_u
    C = emulator.T_y @ lin.C[iy, :]
    D = emulator.T_y @ lin.D[np.ix_(iy, iu)] @ emulator.T_u
    return control.ss(Ak, B, C, D, emulator.Ts)


def _frd(sys: control.StateSpace, f_hz: np.ndarray) -> np.ndarray:
    resp = sys(np.exp(2j * np.pi * f_hz * sys.dt)) if sys.dt else sys(2j * np.pi * f_hz)
    return np.moveaxis(np.asarray(resp), -1, 0)  # (n_f, ny, nu)


def _rel_err(Ga: np.ndarray, Gb: np.ndarray) -> np.ndarray:
    """Per-frequency relative error ||Ga - Gb||_2 / ||Gb||_2 (matrix 2-norms)."""
    num = np.linalg.norm(Ga - Gb, ord=2, axis=(1, 2))
    den = np.linalg.norm(Gb, ord=2, axis=(1, 2))
    return num / den


def validate(params: BeamParameters | None = None, *, out_dir: str | Path | None = None,
             n_modes: int = 6, profile: str = "ideal", progress: Callable[[str], None] | None = None,
             **frf_kwargs: Any) -> dict:
    """Modes and FRFs of the emulator vs MuJoCo's linearisation vs the Euler-Bernoulli model.

    Returns a JSON-friendly dict with ``modes_hz`` (``mujoco``, ``linear_model``) and
    ``frf`` (``max_rel_error_below_hz`` below 0.8 x the first bending mode,
    ``max_rel_error_around_first_resonance`` within +-15 % of it, per pair of views), and
    writes ``validate_bode.png`` (Fig. 9 style) and the measured FRF ``validate_frf.npz``
    (:func:`save_frf`; keys ``figure`` and ``frf_file``) when ``out_dir`` is given.
    ``profile`` (``"ideal"`` or ``"experiment"``) selects the plant's realism effects (module
    docstring); the result names them under ``effects``. ``progress(text)``, when given, is
    called at each step.
    """
    from hil.plant.effects import EFFECT_NAMES, profile_effects

    if frf_kwargs.get("period_s") is None:
        frf_kwargs["period_s"] = DEFAULT_PERIOD_S
    say = progress if progress is not None else (lambda text: None)
    say("MuJoCo linearization, modes and feedback design")
    if profile == "ideal":
        fx = profile_effects("ideal")
    else:
        fx = profile_effects(profile, {e: False for e in EFFECT_NAMES if e not in FRF_EFFECTS})
    emu = BeamEmulator(params, sensor=SensorModel.ideal(), effects=fx)
    on = [k for k, v in fx.enabled().items() if v]
    G_mj = mujoco_lifted_model(emu)
    # designed on the diagonal rigid-body model, checked on the MuJoCo plant itself
    fb = design_feedback(params, emu.Ts, plant=G_mj)
    om_mj, ze_mj = modal_frequencies(emu.model)
    om_mj = om_mj[ze_mj < 0.5][:n_modes]  # drop the overdamped chain artefacts
    om_lm = natural_frequencies(params, n_modes=n_modes)
    f_mj, f_lm = om_mj / (2 * np.pi), om_lm / (2 * np.pi)
    frf = measure_frf(emu, fb.K, progress=progress, **frf_kwargs)
    say("Euler-Bernoulli model and the comparison")
    G_lm = control.c2d(mimo_model(params, decoupled=True), emu.Ts, method="zoh")
    H_mj = _frd(G_mj, frf.f_hz)
    H_lm = _frd(G_lm, frf.f_hz)
    f1 = float(f_lm[2])  # first bending mode (two suspension modes first)
    below = frf.f_hz < 0.8 * f1
    around = np.abs(frf.f_hz - f1) <= 0.15 * f1
    pairs = {
        "frf_vs_mujoco_linearization": _rel_err(frf.G, H_mj),
        "frf_vs_linear_model": _rel_err(frf.G, H_lm),
        "mujoco_linearization_vs_linear_model": _rel_err(H_mj, H_lm),
    }
    result = {
        "modes_hz": {"mujoco": [float(x) for x in f_mj], "linear_model": [float(x) for x in f_lm]},
        "modes_rel_diff": [float(a / b - 1) for a, b in zip(f_mj, f_lm)],
        "frf": {
            "first_bending_hz": f1,
            "max_rel_error_below_hz": {"f_hz": 0.8 * f1, **{k: float(v[below].max()) for k, v in pairs.items()}},
            "max_rel_error_around_first_resonance": {
                "band_hz": [0.85 * f1, 1.15 * f1],
                **{k: float(v[around].max()) if around.any() else None for k, v in pairs.items()}},
            "n_lines": int(frf.f_hz.size),
            "f_range_hz": [float(frf.f_hz.min()), float(frf.f_hz.max())],
            "peak_displacement_m": frf.peak_displacement,
        },
        "feedback": fb.as_dict(),
        "profile": profile,
        "effects": on,
    }
    result["frf_file"] = None
    if out_dir is not None:
        cont = mimo_model(params, decoupled=True)
        f_fine = np.geomspace(float(frf.f_hz.min()), 0.5 / emu.tick, 1500)
        extra = (f_fine, _frd(cont, f_fine), 0.5 / emu.Ts, 0.5 / emu.tick)
        result["figure"] = str(_plot(Path(out_dir), frf, H_mj, H_lm, f_lm, profile, on, extra))
        result["frf_file"] = str(save_frf(Path(out_dir) / FRF_FILE, frf, emu.Ts, inputs=AXES_IN, outputs=AXES_OUT,
                                          input_units=UNITS_IN, output_units=UNITS_OUT))
    return result


def validation(machine: Any, *, out_dir: str | Path | None = None, period_s: float | None = None, periods: int = 3,
               profile: str = "ideal", progress: Callable[[str], None] | None = None) -> dict:
    """The beam's ``validation`` hook (its ``machine.toml``): :func:`validate` on the machine's parameters.

    The result is :func:`validate`'s, with ``text``: the table ``hil validate`` prints
    (:func:`result_table`).
    """
    res = validate(machine.params, out_dir=out_dir, period_s=period_s, periods=periods, profile=profile,
                   progress=progress)
    return {**res, "text": result_table(res)}


def result_table(res: dict) -> str:
    """Human-readable result of :func:`validate`: modes, then the largest relative FRF errors."""
    lines = [f"{'mode':>4}  {'MuJoCo [Hz]':>11}  {'linear model [Hz]':>17}  difference"]
    for i, (a, b) in enumerate(zip(res["modes_hz"]["mujoco"], res["modes_hz"]["linear_model"]), start=1):
        lines.append(f"{i:>4}  {a:11.3f}  {b:17.3f}  {a / b - 1:+9.2%}")
    frf = res["frf"]
    below, around = frf["max_rel_error_below_hz"], frf["max_rel_error_around_first_resonance"]
    lo, hi = around["band_hz"]
    c1, c2 = f"below {below['f_hz']:.1f} Hz", f"{lo:.1f}-{hi:.1f} Hz"
    lines += ["", f"{'largest relative 2x2 FRF error ||Ga - Gb|| / ||Gb||':52s} {c1:>14}  {c2:>14}"]
    names = {"frf_vs_mujoco_linearization": "FRF data vs MuJoCo linearization",
             "frf_vs_linear_model": "FRF data vs Euler-Bernoulli model",
             "mujoco_linearization_vs_linear_model": "MuJoCo linearization vs Euler-Bernoulli"}
    for key, label in names.items():
        b = around.get(key)
        lines.append(f"{label:52s} {below[key]:14.3g}  {'-' if b is None else f'{b:.3g}':>14}")
    lines.append(f"first bending mode {frf['first_bending_hz']:.2f} Hz; {frf['n_lines']} lines from "
                 f"{frf['f_range_hz'][0]:.3g} to {frf['f_range_hz'][1]:.3g} Hz; peak displacement "
                 f"{frf['peak_displacement_m']:.3g} m")
    return "\n".join(lines)


def _plot(out: Path, frf: MultisineFRF, H_mj: np.ndarray, H_lm: np.ndarray, f_lm: np.ndarray,
          profile: str = "ideal", effects: list[str] | None = None, continuous: tuple | None = None) -> Path:
    """Bode plot of the 2x2 decoupled plant: magnitude and phase per output, one column per input,
    and the measured FRF's coherence (cf. the paper's Fig. 9).

    ``continuous``: ``(f_hz, H, nyquist_ts, nyquist_tick)``, the continuous Euler-Bernoulli model drawn up
    to the I/O tick's Nyquist frequency (the bending modes above the controller's Nyquist frequency),
    beyond the ZOH-at-Ts views, which repeat past the controller's Nyquist frequency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    f_ctrl = continuous[2] if continuous is not None else 64.0  # the controller's Nyquist frequency
    fig, ax = plt.subplots(5, 2, figsize=(11, 12.5), sharex=True,
                           gridspec_kw={"height_ratios": [3, 1.6, 3, 1.6, 1.4]})
    units = {(i, j): f"{UNITS_OUT[i]}/{UNITS_IN[j]}" if " " not in UNITS_IN[j] else f"{UNITS_OUT[i]}/({UNITS_IN[j]})"
             for i in range(2) for j in range(2)}
    views = ((frf.G, {"ls": "none", "marker": ".", "ms": 4, "color": "k"},
              "FRF data (emulator multisine, with the profile's effects)"),
             (H_mj, {"ls": "-", "color": "tab:blue"}, "MuJoCo linearization" + (
                 " (with the coupling masses)" if "coupling" in (effects or []) else "")
              + ", no delay / amplifier / mismatch"),
             (H_lm, {"ls": "--", "color": "tab:orange"}, "Euler-Bernoulli model (nominal)"))
    for i in range(2):
        for j in range(2):
            mag, ph = ax[2 * i, j], ax[2 * i + 1, j]
            for H, style, label in views:
                mag.loglog(frf.f_hz, np.abs(H[:, i, j]), label=label, **style)
                ph.semilogx(frf.f_hz, np.degrees(np.unwrap(np.angle(H[:, i, j]))), **style)
            if continuous is not None:
                fc, Hc, _, f_tick = continuous
                mag.loglog(fc, np.abs(Hc[:, i, j]), color="tab:green", lw=0.9,
                           label=f"Euler-Bernoulli model, continuous, up to the tick's Nyquist {f_tick:g} Hz")
                ph.semilogx(fc, np.degrees(np.unwrap(np.angle(Hc[:, i, j]))), color="tab:green", lw=0.9)
                for a in (mag, ph):
                    a.axvline(f_tick, color="k", ls="-.", lw=1)
            mag.set_title(f"{AXES_IN[j]} -> {AXES_OUT[i]}", fontsize=9, loc="left")
            mag.set_ylabel(f"|G| [{units[(i, j)]}]", fontsize=8)
            ph.set_ylabel("phase [deg]", fontsize=8)
            for a in (mag, ph):
                a.axvline(f_ctrl, color="k", ls=":", lw=1)
                a.grid(alpha=0.3, which="both")
                a.tick_params(labelsize=7)
    for j in range(2):
        c = ax[4, j]
        if frf.coherence is not None:
            for i, mk in ((0, "o"), (1, "s")):
                c.semilogx(frf.f_hz, frf.coherence[:, i, j], ls="none", marker=mk, ms=3, mfc="none",
                           label=f"{AXES_IN[j]} -> {AXES_OUT[i]}")
            c.legend(fontsize=7, loc="lower left")
        else:
            c.text(0.5, 0.5, "coherence not measured", ha="center", va="center", transform=c.transAxes)
        c.set_ylim(-0.05, 1.05)
        c.set_ylabel(f"coherence ({max(frf.periods - 1, 1)} periods)", fontsize=8)
        c.set_xlabel("frequency [Hz]  (ZOH-equivalent at Ts; dotted: the controller's Nyquist, dash-dot: "
                     "the tick's)", fontsize=8)
        c.axvline(f_ctrl, color="k", ls=":", lw=1)
        c.grid(alpha=0.3, which="both")
        c.tick_params(labelsize=7)
    handles, labels = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", fontsize=7, ncol=1, frameon=False)
    fx = ", ".join(effects or []) or "none"
    fig.suptitle(f"Emulator validation (cf. paper Fig. 9), profile {profile!r}\neffects in the FRF data: {fx}",
                 fontsize=10, x=0.01, ha="left")
    fig.subplots_adjust(left=0.1, right=0.98, top=0.93, bottom=0.05, hspace=0.35, wspace=0.25)
    path = out / "validate_bode.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
