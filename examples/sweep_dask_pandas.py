"""A sweep on Dask, analysed with pandas: how does the learned feedforward's error depend on the structure?

Two structures (eq. 57 diagonal, eq. 58 full) times random suspension stiffnesses of the flexible
beam, each point an ILC campaign, run by :func:`hil.sweep.engine.run_sweep` on a Dask LocalCluster;
its ``results.csv`` (one row per point) is read with pandas.

    python examples/sweep_dask_pandas.py [--small] [--out DIR]

Writes ``DIR/sweep_dask_pandas.png`` (default docs/img/examples).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from hil.sweep.engine import run_sweep  # noqa: E402
from hil.sweep.spec import parse_spec  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "examples"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="2 samples of 2 trials instead of 6 of 6 (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    ap.add_argument("--workers", type=int, default=2, help="Dask worker processes")
    args = ap.parse_args(argv)
    samples, trials = (2, 2) if args.small else (6, 6)
    spec = parse_spec({
        "sweep": {"name": "structures", "seed": 3, "samples": samples},
        "base": {"trials": trials},
        "grid": {"structure": ["diagonal", "full"]},
        "random": {"plant.suspension_stiffness_y": {"dist": "uniform", "low": 35.0, "high": 140.0}},
    })
    with tempfile.TemporaryDirectory() as tmp:
        session = run_sweep(spec, Path(tmp) / "sweep", workers=args.workers, progress=False, figure=False)
        df = pd.read_csv(Path(tmp) / "sweep" / "results.csv")
    print(f"sweep: {session.get('points', len(df))} points, status counts {df['status'].value_counts().to_dict()}")
    table = df.groupby("structure")["final_rms_ek_y"].describe()[["count", "mean", "min", "max"]]
    print(table.to_string(float_format=lambda x: f"{x:.3e}"))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for s, g in df.groupby("structure"):
        ax.semilogy(g["plant.suspension_stiffness_y"], g["final_rms_ek_y"], "o", label=s)
    ax.set(xlabel="suspension stiffness y [N/m]", ylabel="final RMS e[k] y [m]",
           title=f"flexible beam, {trials} trials per point")
    ax.legend(title="structure")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "sweep_dask_pandas.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
