"""Validate the emulator against a linear model (paper Fig. 9).

Three views of the same 2x2 decoupled plant (F_y, T_z) -> (y, R_z):

1. **FRF data**: a multisine experiment on the emulator (closed loop with the PD + notch
   feedback, two experiments, one per input), nonparametric estimate
   ``G(f_k) = Y(f_k) U(f_k)^{-1}`` at the excited DFT bins of the 128 Hz samples, averaged
   over steady-state periods;
2. **MuJoCo linearisation** (:func:`hil.linear.mujoco_model.linearize` at rest: RK4's closed-form step), one physics step lifted to the
   controller period: ``(A^n, sum_j A^j B)`` for the ``n`` physics steps in Ts, which is the
   exact ZOH-at-Ts equivalent of the linearised physics;
3. **Linear model** from Euler-Bernoulli finite elements (:mod:`hil.linear.euler_bernoulli`),
   ZOH-discretised at Ts.

All three are compared as ZOH-equivalent discrete frequency responses at Ts, so the
comparison does not mix continuous and sampled responses.

With ``profile="experiment"`` the emulator runs with the realism effects that belong in
an FRF (:data:`FRF_EFFECTS`: delay, current amplifier, DAC, per-coil mismatch and the
coupling masses, which the MuJoCo linearisation includes too, being of the same MJCF);
the disturbances (sensor noise, floor vibration) and the amplitude-dependent force
constant stay off, so the figure shows the plant the learning meets on the rig.

The measured FRF is saved as ``validate_frf.npz`` (:func:`save_frf`: frequencies and the
complex 2x2 responses, no pickles) and read back as a python-control
``FrequencyResponseData`` by :func:`load_frf`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import control
import numpy as np

from sdff._validation import check_int, check_positive
from sdff.trajectory import Reference, ZeroTrajectory

from hil.model.beam import BeamParameters
from hil.linear.control_design import design_feedback
from hil.loop.emulator import BeamEmulator
from hil.plant.io import SensorModel
from hil.linear.euler_bernoulli import mimo_model, natural_frequencies
from hil.linear.mujoco_model import linearize, modal_frequencies

__all__ = ["multisine", "MultisineFRF", "measure_frf", "mujoco_lifted_model", "period_coherence", "validate", "save_frf",
           "load_frf", "FRF_FILE", "FRF_EFFECTS"]

#: Effects of the ``experiment`` profile that belong in the FRF (linear dynamics and gains).
FRF_EFFECTS: tuple[str, ...] = ("delay", "amplifier", "dac", "mismatch", "coupling")

AXES_IN = ("F_y", "T_z")
AXES_OUT = ("y", "rz")
UNITS_IN = ("N", "N m")
UNITS_OUT = ("m", "rad")
#: File name of the saved FRF in ``out_dir``.
FRF_FILE = "validate_frf.npz"


def multisine(n_period: int, bins: np.ndarray, rms: float, *, seed: int = 0) -> np.ndarray:
    """Random-phase multisine over one period of ``n_period`` samples with unit-amplitude
    components at the DFT ``bins``, scaled to the requested RMS."""
    n_period = check_int("n_period", n_period, minimum=4)
    rms = check_positive("rms", rms)
    rng = np.random.default_rng(seed)
    spec = np.zeros(n_period // 2 + 1, dtype=complex)
    spec[bins] = np.exp(2j * np.pi * rng.random(len(bins)))
    x = np.fft.irfft(spec, n_period)
    return x * (rms / np.sqrt(np.mean(x**2)))


@dataclass
class MultisineFRF:
    """A measured 2x2 FRF at the excited frequencies."""

    f_hz: np.ndarray
    G: np.ndarray  # (n_f, 2, 2) complex
    peak_displacement: float
    periods: int
    #: Magnitude-squared coherence between input j and output i over the steady-state periods,
    #: (n_f, 2, 2) in [0, 1]; None when not measured (identically 1 with a single steady-state period).
    coherence: np.ndarray | None = None


def period_coherence(y: np.ndarray, u: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """Magnitude-squared coherence of ``u`` and ``y`` at ``bins``, averaged over whole periods.

    With ``Y_p``, ``U_p`` the DFTs of period ``p`` (rectangular window, exact for a periodic
    excitation), ``gamma^2 = |sum_p Y_p conj(U_p)|^2 / (sum_p |Y_p|^2 sum_p |U_p|^2)``
    (Cauchy-Schwarz: in [0, 1]; 1 when every period is the same up to a common gain, lower
    when noise or nonlinearity changes the periods).

    Parameters
    ----------
    y, u : ndarray, shape (n_periods, P)
        One row per steady-state period.
    bins : ndarray of int
        DFT bins (excited lines).
    """
    Y = np.fft.rfft(np.asarray(y, dtype=float), axis=1)[:, bins]
    U = np.fft.rfft(np.asarray(u, dtype=float), axis=1)[:, bins]
    num = np.abs((Y * np.conj(U)).sum(axis=0)) ** 2
    den = (np.abs(Y) ** 2).sum(axis=0) * (np.abs(U) ** 2).sum(axis=0)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0).clip(0.0, 1.0)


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
        result["frf_file"] = str(save_frf(Path(out_dir) / FRF_FILE, frf, emu.Ts))
    return result


def save_frf(path: str | Path, frf: MultisineFRF, Ts: float, *, inputs: tuple[str, ...] = AXES_IN,
             outputs: tuple[str, ...] = AXES_OUT, input_units: tuple[str, ...] = UNITS_IN,
             output_units: tuple[str, ...] = UNITS_OUT) -> Path:
    """Save a measured FRF as an ``.npz`` (numpy arrays only: no pickle); the beam's 2x2 by default,
    any machine's with its ``inputs`` / ``outputs`` names and units.

    Keys: ``f_hz`` (n_f,), ``G`` (n_f, n_outputs, n_inputs) complex128 with ``G[k, i, j]`` from input j to
    output i, ``inputs`` / ``outputs`` (names), ``input_units`` / ``output_units``, ``Ts``
    (s; the responses are ZOH-equivalent at Ts), ``peak_displacement`` (m) and
    ``periods``. Written atomically.

    Parameters
    ----------
    path : str or Path
        Target file.
    frf : MultisineFRF
        The measurement.
    Ts : float
        Sampling time of the data, s.

    Returns
    -------
    Path
    """
    import io

    from hil.campaign.runfolder import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, f_hz=np.asarray(frf.f_hz, dtype=float), G=np.asarray(frf.G, dtype=complex),
             inputs=np.array(inputs), outputs=np.array(outputs), input_units=np.array(input_units),
             output_units=np.array(output_units), Ts=np.float64(Ts),
             peak_displacement=np.float64(frf.peak_displacement), periods=np.int64(frf.periods))
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_frf(path: str | Path) -> control.FrequencyResponseData:
    """Read a FRF saved by :func:`save_frf` as a python-control ``FrequencyResponseData``.

    Parameters
    ----------
    path : str or Path
        A ``validate_frf.npz``.

    Returns
    -------
    control.FrequencyResponseData
        2 outputs (``y``, ``rz``) x 2 inputs (``F_y``, ``T_z``) at ``omega = 2 pi f_hz``
        rad/s, with ``dt = Ts``; the data are ``sys.frdata`` (2, 2, n_f) or ``sys.eval(w)``,
        and ``control.bode_plot(sys)`` draws them. (python-control 0.10's
        ``frequency_response`` of a discrete-time FRD raises; use ``eval``.)

    Raises
    ------
    ValueError
        The file lacks a key or its arrays have the wrong shape (names the file).
    """
    p = Path(path)
    with np.load(p, allow_pickle=False) as z:
        missing = [k for k in ("f_hz", "G", "inputs", "outputs", "Ts") if k not in z.files]
        if missing:
            raise ValueError(f"{p} must hold f_hz, G, inputs, outputs and Ts (a validate_frf.npz); it lacks "
                             f"{', '.join(missing)}")
        f_hz, G = np.asarray(z["f_hz"], dtype=float), np.asarray(z["G"])
        inputs, outputs, Ts = [str(x) for x in z["inputs"]], [str(x) for x in z["outputs"]], float(z["Ts"])
    if G.ndim != 3 or G.shape[0] != f_hz.size or G.shape[1:] != (len(outputs), len(inputs)):
        raise ValueError(f"{p}: G must have shape (n_f, n_outputs, n_inputs) = ({f_hz.size}, {len(outputs)}, "
                         f"{len(inputs)}); got {G.shape}")
    return control.frd(np.moveaxis(G, 0, -1), 2 * np.pi * f_hz, dt=Ts, inputs=inputs, outputs=outputs,
                       name="emulator FRF (multisine)")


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
