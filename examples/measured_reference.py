"""A measured reference: a recorded trajectory as the reference of an ILC campaign, checked before it runs.

The "measurement" is the true position of the two-mass machine's second mass in a trial under
feedback only, recorded at its 2 kHz I/O rate (finer than the 200 Hz control rate): a smooth
trajectory that no point-to-point profile describes. Written as a CSV file (a header naming the
axis), it becomes the scenario's ``reference.file`` (``reference.file_hz`` its rate) for a campaign
on the mass-damper-spring machine; the same file scaled beyond the machine's stroke is refused
before anything is written.

    python examples/measured_reference.py [--small] [--out DIR]

Writes ``DIR/measured_reference.png`` (default docs/img/examples).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hil  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "examples"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="3 trials instead of 8 (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    args = ap.parse_args(argv)
    recorded = hil.run_trial(hil.scenario(machine="two_mass", initial="zero"))
    x = recorded.y_fine_true[:, 0]  # m, at the 2 kHz I/O ticks
    rate = 1.0 / recorded.tick
    trials = 3 if args.small else 8
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "measured.csv"
        np.savetxt(csv, x[:, None], header="x", comments="", fmt="%.12e")
        sc = hil.scenario(machine="mass_damper_spring", trials=trials,
                          reference={"file": str(csv), "file_hz": rate, "duration": recorded.t_fine[-1] + recorded.tick})
        summary = hil.run_campaign(sc, Path(tmp) / "run", figures=False)
        run = hil.open_run(Path(tmp) / "run")
        last = run.read_trial(run.completed_trials()[-1])
        far = Path(tmp) / "far.csv"
        np.savetxt(far, 10 * x[:, None], header="x", comments="", fmt="%.12e")
        try:
            hil.scenario(machine="mass_damper_spring", reference={"file": str(far), "file_hz": rate})
        except hil.ScenarioError as exc:
            print(f"refused: {exc}")
    rms = [t["rms_ek"]["x"] for t in summary["trials"]]
    print("RMS e[k] per trial: " + " ".join(f"{v:.2e}" for v in rms))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.plot(recorded.t_fine, x * 1e3, label="recorded at 2 kHz (the reference)")
    ax1.plot(last["t_fine"], last["y_fine"][:, 0] * 1e3, "--", label=f"mass_damper_spring, trial {len(rms) - 1}")
    ax1.set(xlabel="t [s]", ylabel="x [mm]", title="a measured reference")
    ax1.legend()
    ax2.semilogy(rms, "o-")
    ax2.set(xlabel="trial", ylabel="RMS e[k] [m]", title="norm-optimal ILC on it")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "measured_reference.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
