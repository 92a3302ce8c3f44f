"""Your own loop-shaped feedback controller on the two-mass machine (G4 of eq. 29), checked and used.

A lead filter shaped on the rigid body 1 / (m s^2) of the machine's ``[feedback]`` table (crossover
5 Hz, phase lead at the crossover), accepted by :func:`hil.user_feedback` (the closed loop with the
machine's linear model), saved for a scenario's ``controller`` key and used in an ILC campaign
beside the machine's own PD; the same filter with the wrong sign is refused.

    python examples/own_controller.py [--small] [--out DIR]

Writes ``DIR/own_controller.png`` (default docs/img/examples): the loop gains and the RMS error per trial.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hil  # noqa: E402
from hil.linear.control_design import machine_feedback  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "examples"


def lead(mass: float, crossover_hz: float = 5.0, ratio: float = 3.0) -> control.TransferFunction:
    """K(s) = k (1 + s / w_z) / (1 + s / w_p), w_z = w_c / ratio, w_p = w_c ratio, |K G| = 1 at w_c for G = 1 / (m s^2)."""
    s = control.tf("s")
    wc = 2 * np.pi * crossover_hz
    return mass * wc**2 / ratio * (1 + s / (wc / ratio)) / (1 + s / (wc * ratio))


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="3 trials instead of 10 (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    args = ap.parse_args(argv)
    machine = hil.load_machine("two_mass")
    K = lead(machine.feedback["rigid_body"][0])

    fb = hil.user_feedback(K, machine)  # the closed loop with machine.linear(), ZOH at the control rate
    print(f"accepted: spectral radius {fb.check.spectral_radius:.4f}, "
          f"max |S| {fb.check.max_sensitivity_db[0]:.2f} dB")
    try:
        hil.user_feedback(-K, machine)
    except hil.ControllerRefused as exc:
        print(f"refused: {exc}")

    trials = 3 if args.small else 10
    with tempfile.TemporaryDirectory() as tmp:
        path = hil.save_controller(K, Path(tmp) / "lead.npz", machine)
        own = hil.run_campaign(hil.scenario(machine="two_mass", trials=trials, controller=str(path)),
                               Path(tmp) / "own", figures=False)
        pd = hil.run_campaign(hil.scenario(machine="two_mass", trials=trials), Path(tmp) / "pd", figures=False)

    G = machine.linear()
    f = np.logspace(-1, np.log10(0.5 / machine.control_ts), 400)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, Kd in (("your lead", fb.K), ("machine's PD", machine_feedback(machine).K)):
        Gd = control.c2d(G, machine.control_ts, "zoh")
        L = (Gd * Kd)(np.exp(2j * np.pi * f * machine.control_ts))
        ax1.loglog(f, np.abs(np.squeeze(L)), label=name)
    ax1.axhline(1.0, color="0.6", lw=0.8)
    ax1.set_ylim(1e-3, None)
    ax1.set(xlabel="frequency [Hz]", ylabel="|L| = |G K|", title="loop gain (two_mass)")
    ax1.legend()
    for name, s in (("your lead", own), ("machine's PD", pd)):
        ax2.semilogy([t["rms_ek"]["x"] for t in s["trials"]], "o-", label=name)
    ax2.set(xlabel="trial", ylabel="RMS e[k] [m]", title="norm-optimal ILC, both loops")
    ax2.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "own_controller.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
