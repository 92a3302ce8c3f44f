"""Your own machine folder: load it, compare its linear model with MuJoCo's, run its default trial.

``examples/machines/my_stage`` is a complete machine folder (machine.toml, the MJCF, a linear model
and a README): a one-axis stage. Any folder like it runs everywhere a library machine does
(``hil campaign --machine examples/machines/my_stage``, sweeps, the FMU, the Gymnasium environment).

    python examples/own_machine.py [--small] [--out DIR]

Writes ``DIR/own_machine.png`` (default docs/img/examples): the two models' frequency responses and
the default trial's error without and with the nominal rigid-body feedforward.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hil  # noqa: E402
from hil.linear.machine_model import frequency_response, mujoco_decoupled_model  # noqa: E402

HERE = Path(__file__).resolve().parent
FOLDER = HERE / "machines" / "my_stage"
OUT = HERE.parent / "docs" / "img" / "examples"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="a 1.25 s trial instead of the machine's 2 s (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    args = ap.parse_args(argv)
    machine = hil.load_machine(FOLDER)
    print(f"{machine.name}: axes {machine.axis_names}, inputs {machine.input_names}, sensors {machine.sensor_names}, "
          f"{1 / machine.control_ts:g} Hz control, {1 / machine.tick:g} Hz I/O")

    f = np.logspace(-1, np.log10(0.5 / machine.control_ts), 300)
    H_folder = frequency_response(control.ss(machine.linear()), f)[:, 0, 0]
    H_mujoco = frequency_response(mujoco_decoupled_model(machine), f)[:, 0, 0]
    print(f"largest relative difference of the two models on the grid: "
          f"{np.max(np.abs(H_mujoco - H_folder) / np.abs(H_folder)):.2e}")

    ref = {"duration": 1.25} if args.small else {}
    trials = {ff: hil.run_trial(hil.scenario(machine=str(FOLDER), initial=ff, reference=ref))
              for ff in ("zero", "model")}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.loglog(f, np.abs(H_folder), label="the folder's linear.py")
    ax1.loglog(f, np.abs(H_mujoco), "--", label="MuJoCo's linearisation")
    ax1.set(xlabel="frequency [Hz]", ylabel="|G| [m/N]", title=f"{machine.name}: F_x -> x")
    ax1.legend()
    for ff, tr in trials.items():
        label = "feedback only" if ff == "zero" else "nominal rigid-body feedforward"
        ax2.plot(tr.t_fine, tr.e_fine[:, 0] * 1e6, label=label)
        print(f"{label}: RMS e(t) {np.sqrt(np.mean(tr.e_fine[:, 0] ** 2)):.3e} m")
    ax2.set(xlabel="t [s]", ylabel="e(t) [um]", title="default trial")
    ax2.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "own_machine.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
