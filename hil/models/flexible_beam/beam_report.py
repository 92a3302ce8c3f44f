"""The flexible beam's modes report: MuJoCo's linearisation against the Euler-Bernoulli model.

The text of the README's "modes" block (written by ``scripts/beam_modes.py``): the modes of the
as-built beam, the free-free bending modes, the bare beam against the analytic Euler-Bernoulli
frequencies, the residual coupling after the geometric decoupling, and the stiffest chain mode.
"""

from __future__ import annotations

import numpy as np

from hil.linear.mujoco_model import (highest_frequency, linearize, modal_frequencies, mujoco_frf, static_gain,
                                     undamped_modes)
from hil.models.flexible_beam import beam_linear as lm
from hil.models.flexible_beam.beam_mjcf import (BeamParameters, decoupling_matrices, load_model,
                                                suspension_frequencies)

__all__ = ["modes_report"]


def modes_report() -> str:
    """The beam's modes, MuJoCo against the Euler-Bernoulli model, as the README's text (scripts/beam_modes.py)."""
    lines = []
    p = BeamParameters()
    model = load_model(p)
    w_mj, _ = undamped_modes(model)
    w_d, z_d = modal_frequencies(model)
    fe = lm.modal_analysis(lm.assemble(p))
    lines.append("Default model (as built), with suspension and coils:")
    lines.append("| mode | MuJoCo undamped [Hz] | MuJoCo discrete [Hz] | zeta (MuJoCo) "
                 "| FE Euler-Bernoulli [Hz] | zeta (FE) | MuJoCo/FE - 1 |")
    lines.append("|---|---|---|---|---|---|---|")
    for k in range(6):
        lines.append(
            f"| {k + 1} | {w_mj[k] / 2 / np.pi:.4f} | {w_d[k] / 2 / np.pi:.4f} | "
            f"{z_d[k]:.4f} | {fe.omegas[k] / 2 / np.pi:.4f} | {fe.zetas[k]:.4f} | "
            f"{(w_mj[k] / fe.omegas[k] - 1) * 100:+.3f} % |"
        )
    ws = suspension_frequencies(p)
    lines.append("")
    lines.append(f"Closed-form rigid suspension modes: {ws[0] / 2 / np.pi:.4f} Hz, "
                 f"{ws[1] / 2 / np.pi:.4f} Hz")
    free = p.replace(suspension_stiffness_y=0.0, suspension_stiffness_rz=0.0)
    wf = undamped_modes(load_model(free, scene=False))[0]
    fef = lm.natural_frequencies(free, n_modes=6)
    lines.append("")
    lines.append("Free-free (suspension removed), with coils: bending modes 1-3 "
                 "(MuJoCo vs FE):")
    for k in range(2, 5):
        lines.append(f"  bending {k - 1}: {wf[k] / 2 / np.pi:.4f} Hz vs "
                     f"{fef[k] / 2 / np.pi:.4f} Hz ({(wf[k] / fef[k] - 1) * 100:+.3f} %)")
    bare = free.replace(coil_mass=(0.0, 0.0, 0.0))
    wb = undamped_modes(load_model(bare, scene=False))[0]
    feb = lm.natural_frequencies(bare, n_modes=5, include_coils=False, include_suspension=False)
    an = lm.free_free_frequencies(p, 3)
    lines.append("")
    lines.append("Bare beam free-free: MuJoCo / FE / analytic Euler-Bernoulli:")
    for k in range(3):
        lines.append(f"  bending {k + 1}: {wb[k + 2] / 2 / np.pi:.4f} / {feb[k + 2] / 2 / np.pi:.4f}"
                     f" / {an[k] / 2 / np.pi:.4f} Hz")
    lines.append("")
    lines.append("Residual coupling after geometric decoupling T_y G T_u, |G_ij| / sqrt(|G_ii G_jj|):")
    for label, prm in (("as built (default)", p), ("symmetric", BeamParameters.symmetric())):
        mdl = model if prm is p else load_model(prm, scene=False)
        T_u, T_y = decoupling_matrices(prm)
        iy, iu = list(prm.mimo_sensors), list(prm.mimo_actuators)
        for name, g in (("static", static_gain(mdl)), ("15 Hz", mujoco_frf(mdl, [15.0])[0])):
            gd = T_y @ g[np.ix_(iy, iu)] @ T_u
            sc = np.sqrt(abs(gd[0, 0] * gd[1, 1]))
            lines.append(f"  {label}, {name}: F_y->R_z {abs(gd[1, 0]) / sc:.2e}, "
                         f"T_z->y {abs(gd[0, 1]) / sc:.2e}")
    wmax = highest_frequency(model)
    lines.append("")
    lines.append(f"Highest MuJoCo chain mode: {wmax / 2 / np.pi:.1f} Hz; omega_max*dt = "
                 f"{wmax * model.opt.timestep:.3f} (dt = {model.opt.timestep!r} s)")
    rho = max(abs(np.linalg.eigvals(linearize(model).A)))
    lines.append(f"Spectral radius of the one-step transition A: {rho:.9f}")
    return "\n".join(lines)
