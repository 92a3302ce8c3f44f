"""Validate any machine of the library against its linear model: modes and a measured FRF.

The beam has its own validation (:mod:`hil.linear.validate`, Fig. 9); this is the same idea
for every other machine description, from the description alone:

1. **Modes** of MuJoCo's continuous linearisation (:func:`hil.linear.machine_model.mujoco_decoupled_model`,
   independent of the integrator) and of the folder's linear model (``Machine.linear()``: a
   closed form such as G4's, eq. (29), or finite elements);
2. **FRF data**: a closed-loop multisine experiment on the emulator (the machine's own PD
   feedback, :func:`hil.linear.control_design.machine_feedback`; one experiment per decoupled
   input, the excitation added to the controller's output), ``G(f_k) = Y(f_k) U(f_k)^{-1}`` at
   every DFT bin of the controller samples from ``f_min`` to ``f_max`` (a full multisine),
   averaged over the steady-state periods; compared with the ZOH discretisations (at Ts) of
   both linear models;
3. **The integrator's own step**: MuJoCo's one-step linearisation with the machine's integrator
   (:func:`hil.linear.mujoco_model.linearize`), lifted to Ts (``(A^n, sum_j A^j B)`` for the ``n``
   physics steps of a control period: the exact sampled-data model of the emulated physics). The
   FRF data must equal it; its difference from the ZOH linear model is the integrator's
   discretisation error (first order in the time step for ``implicitfast`` or ``Euler``: a phase
   lead of about half a physics step, largest in relative terms near the controller's Nyquist
   frequency, where the ZOH-equivalent response of a rigid body has its zero; RK4's is of fourth order);
4. **Resonances of the data**: for every flexible mode of the linear model below the
   controller's Nyquist frequency, the peak of ``f^2 |G_ii|`` (the rigid body's roll-off
   taken out) of the measured FRF within +-10 % of it on the axis where the mode shows most,
   refined by intersecting the two flanks of its inverse (straight lines through the bins on
   either side of the peak: exact for an undamped mode, whose ``1 / |G|`` vanishes linearly
   at the resonance); ``None`` when the band holds no interior peak.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import control
import numpy as np

from sdff._validation import check_int, check_positive
from sdff.trajectory import Reference, ZeroTrajectory

from hil.linear.control_design import machine_feedback, rigid_body_data
from hil.linear.machine_model import frequency_response, modes, mujoco_decoupled_model
from hil.linear.mujoco_model import linearize
from hil.linear.validate import multisine
from hil.loop.emulator import BeamEmulator
from hil.model.machine import Machine, load_machine
from hil.plant.io import SensorModel

__all__ = ["measure_machine_frf", "resonance_peaks", "validate_machine", "default_excitation", "bode_figure",
           "mujoco_step_model"]


def default_excitation(machine: Machine) -> list[float]:
    r"""RMS of the multisine per decoupled input: the rigid body's force for a 1e-3 x stroke motion at the
    feedback bandwidth, :math:`10^{-3} s_i m_i (2 \pi f_{bw})^2` with :math:`s_i` the axis motion that puts
    a sensor at the stroke (from :math:`T_y^+`) and :math:`m_i` the axis's rigid-body mass or inertia."""
    mass = rigid_body_data(machine)[0]
    w = 2 * np.pi * float(machine.feedback.get("bandwidth_hz", 5.0))
    P = np.linalg.pinv(machine.Ty)
    return [1e-3 * machine.stroke / float(np.max(np.abs(P[:, i]))) * mass[i] * w**2 for i in range(machine.n_axes)]


def measure_machine_frf(emulator: BeamEmulator, controller: Any, *, f_min: float, f_max: float, period_s: float,
                        periods: int = 3, rms: Sequence[float], seed: int = 0,
                        progress: Callable[[str], None] | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Closed-loop multisine FRF of an emulated machine's decoupled plant (inputs -> axes).

    Returns ``(f_hz, G, peak)``: the excited frequencies (every bin in [f_min, f_max]), the
    estimate ``G`` (n_f, n_axes, n_axes) complex and the largest true sensor displacement, m.
    """
    Ts, n = emulator.Ts, emulator.machine.n_axes
    P = int(round(check_positive("period_s", period_s) / Ts))
    periods = check_int("periods", periods, minimum=2)
    df = 1.0 / (P * Ts)
    bins = np.arange(max(1, int(np.ceil(f_min / df))), min(int(f_max / df), P // 2 - 1) + 1)
    if bins.size == 0:
        raise ValueError(f"f_min..f_max must hold a DFT bin of the {df:g} Hz grid below Nyquist; got {f_min}..{f_max}")
    if len(rms) != n:
        raise ValueError(f"rms must hold one value per input ({n}); got {list(rms)}")
    N = P * periods
    ref = Reference([ZeroTrajectory() for _ in range(n)], names=emulator.machine.axis_names)
    Y = np.zeros((bins.size, n, n), dtype=complex)
    U = np.zeros((bins.size, n, n), dtype=complex)
    peak = 0.0
    for j in range(n):
        if progress is not None:
            progress(f"multisine experiment {j + 1}/{n} on {emulator.machine.input_names[j]}: "
                     f"{periods} x {P * Ts:g} s simulated, {bins.size} lines")
        exc = np.zeros((N, n))
        exc[:, j] = np.tile(multisine(P, bins, rms[j], seed=seed + j), periods)
        tr = emulator.run(ref, N, u_ff=exc, controller=controller, trial_index=j)
        if tr.aborted:
            raise RuntimeError(f"multisine experiment {j} aborted: {tr.abort_reason}")
        peak = max(peak, float(np.max(np.abs(tr.sensors_true_fine))))
        y = tr.y[P:].reshape(periods - 1, P, n).mean(axis=0)
        u = tr.u[P:].reshape(periods - 1, P, n).mean(axis=0)
        Y[:, :, j] = np.fft.rfft(y, axis=0)[bins]
        U[:, :, j] = np.fft.rfft(u, axis=0)[bins]
    return bins * df, Y @ np.linalg.inv(U), peak


def _flank_intersection(f: np.ndarray, inv: np.ndarray, k: int) -> float:
    """Where the lines through the two bins left and the two right of the minimum ``k`` of ``1/|G|`` meet."""
    if k < 2 or k > f.size - 3:
        return float(f[k])
    (f0, f1), (g0, g1) = f[k - 2:k], inv[k - 2:k]
    (f2, f3), (g2, g3) = f[k + 1:k + 3], inv[k + 1:k + 3]
    a1, a2 = (g1 - g0) / (f1 - f0), (g3 - g2) / (f3 - f2)
    if a1 >= 0 or a2 <= 0:
        return float(f[k])
    x = (g2 - a2 * f2 - g1 + a1 * f1) / (a1 - a2)
    return float(x) if f[k - 1] <= x <= f[k + 1] else float(f[k])


def _mode_axis(mags: np.ndarray) -> int:
    """The axis of ``mags`` (n_bins, n_axes) where a mode shows most: of the axes whose largest value lies
    inside the band (a peak, not a neighbouring mode's flank), the one of the highest peak over its lower band
    edge; without such an axis, the one of the highest peak over its median."""
    k = np.argmax(mags, axis=0)
    interior = (k > 0) & (k < mags.shape[0] - 1)
    if interior.any():
        score = mags.max(axis=0) / np.minimum(mags[0], mags[-1])
        return int(np.flatnonzero(interior)[np.argmax(score[interior])])
    return int(np.argmax(mags.max(axis=0) / np.median(mags, axis=0)))


def resonance_peaks(f_hz: np.ndarray, G: np.ndarray, modes_hz: Sequence[float], *,
                    band: float = 0.1, model: np.ndarray | None = None) -> list[dict[str, Any]]:
    """The measured resonance near each mode (module docstring, step 3); a mode without bins is skipped.

    ``model`` (the linear model's response at ``f_hz``, shaped as ``G``) picks the axis where each mode
    shows most; without it the data do (on a machine of several close modes, a neighbouring mode's flank
    can then outweigh the mode's own peak).
    """
    out = []
    for fm in modes_hz:
        sel = np.flatnonzero(np.abs(f_hz - fm) <= band * fm)
        if sel.size < 5:
            continue
        mags = np.abs(np.diagonal(G[sel], axis1=1, axis2=2)) * f_hz[sel, None] ** 2  # (n_sel, n_axes)
        pick = mags if model is None else np.abs(np.diagonal(model[sel], axis1=1, axis2=2)) * f_hz[sel, None] ** 2
        i = _mode_axis(pick)
        k = int(np.argmax(mags[:, i]))
        if k in (0, sel.size - 1):
            out.append({"mode_hz": float(fm), "axis": i, "measured_hz": None, "rel_diff": None})
            continue
        f_peak = _flank_intersection(f_hz[sel], 1.0 / mags[:, i], k)
        out.append({"mode_hz": float(fm), "axis": i, "measured_hz": f_peak, "rel_diff": f_peak / float(fm) - 1.0})
    return out


def _rel_err(Ga: np.ndarray, Gb: np.ndarray) -> np.ndarray:
    return np.linalg.norm(Ga - Gb, ord=2, axis=(1, 2)) / np.linalg.norm(Gb, ord=2, axis=(1, 2))


def mujoco_step_model(emulator: BeamEmulator) -> control.StateSpace:
    """MuJoCo's one-step linearisation (the machine's integrator) lifted to Ts and decoupled (module step 3)."""
    mach, model = emulator.machine, emulator.model
    lin = linearize(model, sensor_rows=mach.sensor_indices(model))
    n = emulator.substeps * emulator.ticks_per_sample
    A = np.asarray(lin.A)
    Ak, S = np.eye(A.shape[0]), np.zeros_like(A)
    for _ in range(n):
        S = S + Ak
        Ak = A @ Ak
    iu, iy = list(mach.mimo_actuators), list(mach.mimo_sensors)
    return control.ss(Ak, (S @ lin.B)[:, iu] @ mach.Tu, mach.Ty @ lin.C[iy, :],
                      mach.Ty @ lin.D[np.ix_(iy, iu)] @ mach.Tu, emulator.Ts)


def validate_machine(machine: Machine | str, *, f_min: float | None = None, f_max: float | None = None,
                     period_s: float | None = None, periods: int = 3, rms: Sequence[float] | None = None,
                     progress: Callable[[str], None] | None = None, out_dir: str | Path | None = None
                     ) -> dict[str, Any]:
    """Modes, FRF data and resonances of a machine against its linear models (module docstring).

    Parameters
    ----------
    machine : Machine or str
    f_min, f_max : float, optional
        Excited band, Hz (default: 2 bins up to 0.95 x the controller's Nyquist frequency).
    period_s : float, optional
        Multisine period, s (default ``400 Ts``, a bin every ``1 / (400 Ts)`` Hz).
    periods : int
        Periods simulated; the first is discarded.
    rms : sequence of float, optional
        Multisine RMS per decoupled input (default :func:`default_excitation`).
    out_dir : path, optional
        Write ``validate_bode.png`` (:func:`bode_figure`) and the measured FRF ``validate_frf.npz``
        (:func:`hil.linear.validate.save_frf`, read with :func:`hil.linear.validate.load_frf`) here.

    Returns
    -------
    dict
        ``modes`` (``mujoco``, ``linear_model``: Hz and damping ratios), ``resonances`` (measured vs
        the linear model's modes), ``frf`` (largest relative errors of the data against both ZOH
        models and of the two models against each other, and of the data and the linear model
        against the integrator's lifted step (module step 3), below 0.8 x the first mode and overall),
        ``feedback`` and the experiment's settings.
    """
    mach = load_machine(machine)
    mach.check_mjcf()  # a folder without its MJCF: one line, before any progress is printed
    say = progress if progress is not None else (lambda text: None)
    say(f"machine {mach.name}: MuJoCo linearisation, linear model, feedback design")
    emu = BeamEmulator(machine=mach, sensor=SensorModel.ideal())
    Ts = emu.Ts
    G_mj, G_lm = mujoco_decoupled_model(mach, emu.model), mach.linear()
    (f_mj, z_mj), (f_lm, z_lm) = modes(G_mj), modes(G_lm)
    fb = machine_feedback(mach, Ts, plant=control.c2d(G_lm, Ts, method="zoh"))
    period_s = 400 * Ts if period_s is None else period_s
    f_min = 2.0 / period_s if f_min is None else f_min
    f_max = 0.95 * 0.5 / Ts if f_max is None else f_max
    rms = default_excitation(mach) if rms is None else list(rms)
    f, G, peak = measure_machine_frf(emu, fb.K, f_min=f_min, f_max=f_max, period_s=period_s, periods=periods,
                                     rms=rms, progress=progress)
    say("comparison with the ZOH models")
    H_mj = frequency_response(control.c2d(G_mj, Ts, method="zoh"), f)
    H_lm = frequency_response(control.c2d(G_lm, Ts, method="zoh"), f)
    H_step = frequency_response(mujoco_step_model(emu), f)
    pairs = {"frf_vs_mujoco_linearization": _rel_err(G, H_mj), "frf_vs_linear_model": _rel_err(G, H_lm),
             "mujoco_linearization_vs_linear_model": _rel_err(H_mj, H_lm),
             "frf_vs_integrator_step": _rel_err(G, H_step), "integrator_step_vs_linear_model": _rel_err(H_step, H_lm)}
    f1 = float(f_lm[0]) if f_lm.size else None
    below = f < 0.8 * f1 if f1 is not None else np.ones(f.size, dtype=bool)
    files: dict[str, Any] = {"figure": None, "frf_file": None}
    if out_dir is not None:
        from hil.linear.validate import FRF_FILE, MultisineFRF, save_frf

        out = Path(out_dir)
        say("Bode figure and FRF file")
        files["figure"] = str(bode_figure(out / "validate_bode.png", mach, f, G, H_mj, H_lm, G_mj, G_lm,
                                          Ts=Ts, tick=emu.tick, modes_hz=f_lm))
        files["frf_file"] = str(save_frf(out / FRF_FILE, MultisineFRF(f, G, peak, periods), Ts,
                                         inputs=mach.input_names, outputs=mach.axis_names,
                                         input_units=mach.input_units, output_units=mach.axis_units))
    return {
        **files,
        "machine": mach.name, "Ts": Ts,
        "modes": {"mujoco": {"hz": f_mj.tolist(), "zeta": z_mj.tolist()},
                  "linear_model": {"hz": f_lm.tolist(), "zeta": z_lm.tolist()}},
        "resonances": resonance_peaks(f, G, [x for x in f_lm if x < 0.5 / Ts], model=H_lm),
        "frf": {"f_range_hz": [float(f[0]), float(f[-1])], "n_lines": int(f.size), "first_mode_hz": f1,
                "max_rel_error_below_0.8_first_mode": {k: float(v[below].max()) if below.any() else None
                                                       for k, v in pairs.items()},
                "max_rel_error": {k: float(v.max()) for k, v in pairs.items()},
                "peak_displacement_m": peak, "excitation_rms": rms, "periods": periods, "period_s": period_s},
        "feedback": fb.as_dict(),
    }


#: An off-diagonal panel of the Bode figure whose curves all stay below this fraction of the input's largest
#: response (any axis) shows a coupling neither model has: its data are round-off, said in words, not drawn.
ROUND_OFF = 1e-9


def _unit(out: str, inp: str) -> str:
    return f"{out}/{inp}" if " " not in inp else f"{out}/({inp})"


def bode_figure(path: str | Path, machine: Machine, f: np.ndarray, G: np.ndarray, H_mj: np.ndarray,
                H_lm: np.ndarray, G_mj: control.StateSpace, G_lm: Any, *, Ts: float, tick: float,
                modes_hz: Sequence[float] = ()) -> Path:
    """The Bode magnitude of every input -> axis pair of a machine, written atomically as a PNG.

    The FRF data and the ZOH-at-Ts views of both linear models up to the controller's Nyquist
    frequency ``1 / (2 Ts)`` (where the ZOH-equivalent responses begin to repeat), and both models'
    continuous responses up to the I/O tick's Nyquist frequency ``1 / (2 tick)``, so modes above the
    controller's Nyquist frequency show; the linear model's modes marked. An off-diagonal pair that
    neither model couples, and whose data stay at round-off (:data:`ROUND_OFF`), is said in words
    (exactly 0, or the round-off's size) instead of drawn.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.campaign.runfolder import atomic_write_bytes

    n = machine.n_axes
    f_ctrl, f_tick = 0.5 / Ts, 0.5 / tick
    fc = np.geomspace(float(f[0]), f_tick, 1200)
    C_mj, C_lm = frequency_response(G_mj, fc), frequency_response(control.ss(G_lm), fc)
    fig, ax = plt.subplots(n, n, figsize=(max(6.0, 4.6 * n), 3.2 * n + 1.0), squeeze=False, sharex=True)
    for i in range(n):
        for j in range(n):
            a = ax[i][j]
            col = max(float(np.abs(G[:, :, j]).max()), float(np.abs(H_lm[:, :, j]).max()))  # input j's response
            panel = max(float(np.abs(x[:, i, j]).max()) for x in (G, H_mj, H_lm, C_mj, C_lm))
            if i != j and panel <= ROUND_OFF * col:  # a coupling both models lack: the data are round-off
                a.set_xscale("log")
                a.set_xlim(float(fc[0]), float(fc[-1]))
                a.set_yticks([])
                peak = float(np.abs(G[:, i, j]).max())
                data = ("FRF data exactly 0" if peak == 0 else f"FRF data at round-off: max {peak:.1e},\n"
                        f"below {ROUND_OFF:g} x the largest response to {machine.input_names[j]}")
                a.text(0.5, 0.5, f"no coupling in either model\n{data}", transform=a.transAxes, ha="center",
                       va="center", fontsize=7, color="0.35")
            else:
                a.loglog(f, np.abs(G[:, i, j]), ls="none", marker=".", ms=3, color="k", label="FRF data (multisine)")
                a.loglog(f, np.abs(H_mj[:, i, j]), color="tab:blue", label="MuJoCo linearization, ZOH at Ts")
                a.loglog(f, np.abs(H_lm[:, i, j]), color="tab:orange", ls="--", label="linear model, ZOH at Ts")
                a.loglog(fc, np.abs(C_mj[:, i, j]), color="tab:blue", lw=0.7, alpha=0.6,
                         label="MuJoCo linearization, continuous")
                a.loglog(fc, np.abs(C_lm[:, i, j]), color="tab:green", lw=0.7, alpha=0.8,
                         label="linear model, continuous")
            a.axvline(f_ctrl, color="k", ls=":", lw=1)
            a.axvline(f_tick, color="k", ls="-.", lw=1)
            for fm in modes_hz:
                if fm <= f_tick:
                    a.axvline(fm, color="0.6", lw=0.6)
            a.set_title(f"{machine.input_names[j]} -> {machine.axis_names[i]}", fontsize=9, loc="left")
            a.set_ylabel(f"|G| [{_unit(machine.axis_units[i], machine.input_units[j])}]", fontsize=8)
            a.grid(alpha=0.3, which="both")
            a.tick_params(labelsize=7)
    for j in range(n):
        ax[-1][j].set_xlabel("frequency [Hz] (dotted: controller's Nyquist, dash-dot: tick's; grey: modes)",
                             fontsize=7)
    handles, labels = ax[0][0].get_legend_handles_labels()
    h = 3.2 * n + 1.0
    fig.legend(handles, labels, loc="upper right", fontsize=7, ncol=2, frameon=False)
    fig.suptitle(f"Emulator validation: {machine.name}", fontsize=10, x=0.01, ha="left")
    fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.85 / h, bottom=0.6 / h, hspace=0.35, wspace=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path
