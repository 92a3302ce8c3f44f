"""The emulated machine as an FMU, driven from FMPy: a step response, against the same trial in process.

:func:`hil.fmi.build.build_fmu` writes a machine (here the example machine folder
``examples/machines/my_stage``) as an FMI 2.0 co-simulation FMU; FMPy's ``simulate_fmu`` drives
it with a current step held per tick, and the in-process plant core runs the same currents.

    python examples/fmu_fmpy.py [--small] [--out DIR]

Writes ``DIR/fmu_fmpy.png`` (default docs/img/examples).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from fmpy import simulate_fmu  # noqa: E402

import hil  # noqa: E402
from hil.fmi.build import build_fmu  # noqa: E402
from hil.plant.core import PlantCore  # noqa: E402

HERE = Path(__file__).resolve().parent
FOLDER = HERE / "machines" / "my_stage"
OUT = HERE.parent / "docs" / "img" / "examples"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="0.5 s instead of 3 s (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    args = ap.parse_args(argv)
    machine = hil.load_machine(FOLDER)
    stop = 0.5 if args.small else 3.0
    n = int(round(stop / machine.tick))
    current = 0.02  # A: 5 N/A x 0.02 A = 0.1 N, a static deflection of 0.1 / 40 = 2.5 mm (within the 10 mm stroke)
    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(Path(tmp) / "my_stage.fmu", machine=machine)
        t_in = np.arange(n) * machine.tick
        inp = np.zeros(n, dtype=[("time", float), ("F", float)])
        inp["time"], inp["F"] = t_in, current
        res = simulate_fmu(str(fmu), stop_time=stop, output_interval=machine.tick, input=inp,
                           output=["enc", "x", "fault"])
    core = PlantCore(machine=machine)  # the same plant in process, one tick at a time
    core.start(0, capacity=n)
    enc = [core.measured_now()[0]]
    for _ in range(n - 1):
        core.advance([current], 1)
        enc.append(core.measured_now()[0])
    enc = np.array(enc)
    m = min(len(enc), len(res))
    diff = np.max(np.abs(res["enc"][:m] - enc[:m]))
    print(f"{m} ticks: largest |FMU - in process| of the encoder reading {diff:.3e} m; "
          f"final {res['enc'][m - 1]:.4e} m, static deflection F / k = {current * 5.0 / 40.0:.4e} m")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(res["time"], res["enc"] * 1e3, label="FMU in FMPy (simulate_fmu)")
    ax.plot(np.arange(len(enc)) * machine.tick, enc * 1e3, "--", label="in-process plant core")
    ax.set(xlabel="t [s]", ylabel="enc [mm]", title=f"{machine.name}: {current} A step (5 N/A)")
    ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "fmu_fmpy.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
