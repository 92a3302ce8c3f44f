"""A P-type ILC as a plug-in learner, against the norm-optimal ILC of the paper (eq. 44), on two machines.

The learner lives in a package of its own, ``examples/hil_ptype_plugin`` (installed, it adds
``ptype`` to the entry-point group ``sdff.learners``: ``hil campaign --learner ptype``). Here it
is registered in this process with the registry's decorator, which is what the entry point
does on first use, so the example runs without installing anything.

    python examples/ptype_ilc.py [--small] [--out DIR]

Writes ``DIR/ptype_ilc.png`` (default docs/img/examples): the RMS error per trial of each learner.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import hil  # noqa: E402
from sdff.registry import LEARNERS  # noqa: E402

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "docs" / "img" / "examples"


def register_ptype() -> None:
    """Make ``ptype`` a learner: from the installed plug-in if there is one, else from the example's source."""
    if "ptype" in LEARNERS:
        return
    sys.path.insert(0, str(HERE / "hil_ptype_plugin" / "src"))
    from hil_ptype.learner import ptype_learner

    LEARNERS.add("ptype", "P-type ILC with a time shift and a Q filter (examples/hil_ptype_plugin)")(ptype_learner)


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="4 trials instead of 12 (the suite's mode)")
    ap.add_argument("--out", type=Path, default=OUT, help="folder of the figure")
    args = ap.parse_args(argv)
    register_ptype()
    trials = 4 if args.small else 12
    machines = ("two_mass", "mass_damper_spring")
    fig, axes = plt.subplots(1, len(machines), figsize=(10, 3.8))
    with tempfile.TemporaryDirectory() as tmp:
        for ax, name in zip(axes, machines):
            for learner, label in (("basis", "norm-optimal, basis Psi (eq. 44)"), ("ptype", "P-type (plug-in)")):
                sc = hil.scenario(machine=name, trials=trials, learner=learner)
                s = hil.run_campaign(sc, Path(tmp) / f"{name}_{learner}", figures=False)
                rms = [t["rms_ek"]["x"] for t in s["trials"]]
                print(f"{name:20s} {learner:6s} RMS e[k] per trial: " + " ".join(f"{x:.2e}" for x in rms))
                ax.semilogy(rms, "o-", label=label)
            ax.set(xlabel="trial", ylabel="RMS e[k] [m]", title=name)
            ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "ptype_ilc.png"
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return png


if __name__ == "__main__":
    main()
