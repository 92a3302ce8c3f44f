#!/usr/bin/env python
"""The H-gantry's flexible modes per carriage position (MuJoCo's linearisation vs the FE model) into its README.

For x_c in (0, 0.025, 0.05, 0.075) m: the first three flexible modes (frequency / damping ratio) of
``hil.linear.machine_model.modes`` of ``mujoco_decoupled_model`` and of ``Machine.linear()`` (the FE
model of ``h_gantry_linear.py``), and the rigid-body coupling sqrt|M^-1_12 M^-1_21 / (M^-1_11 M^-1_22)|
of ``rigid_body_mass_matrix``. ``--write-docs`` writes the table between the ``<!-- generated:modes -->``
markers of ``hil/models/h_gantry/README.md``; ``--docs-dir DIR`` into a copy ``DIR/README.md``.
Usage: ``python scripts/gantry_modes.py [--write-docs | --docs-dir DIR] [--small]``
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import markdown_table, write_into  # noqa: E402

README = ROOT / "hil" / "models" / "h_gantry" / "README.md"


def table(positions: list[float]) -> str:
    """The Markdown table (module docstring)."""
    from hil.linear.machine_model import modes, mujoco_decoupled_model
    from hil.model.machine import load_machine
    from hil.models.h_gantry.h_gantry_linear import rigid_body_mass_matrix
    from hil.models.h_gantry.h_gantry_mjcf import GantryParameters

    rows = []
    for x in positions:
        p = GantryParameters(x_c=x)
        m = load_machine("h_gantry", p)
        fm, zm = modes(mujoco_decoupled_model(m))
        fl, _ = modes(m.linear())
        Mi = np.linalg.inv(rigid_body_mass_matrix(p))
        c = float(np.sqrt(abs(Mi[0, 1] * Mi[1, 0] / (Mi[0, 0] * Mi[1, 1]))))
        rows.append([f"{x:g}"] + [f"{fm[k]:.1f} / {zm[k]:.3f} (FE {fl[k]:.1f})" for k in range(3)] + [f"{c:.3g}"])
    head = ["x_c [m]", "bending 1 with the carriage", "racking (yaw vs the sliders)", "bending 2",
            "coupling sqrt\\|M^-1_12 M^-1_21 / (M^-1_11 M^-1_22)\\|"]
    return markdown_table(head, rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-docs", action="store_true", help="write the table into the README")
    ap.add_argument("--docs-dir", default=None, help="write into a copy of the README in this folder")
    ap.add_argument("--small", action="store_true", help="x_c = 0 only")
    args = ap.parse_args(argv)
    if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
        ap.error(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
    text = table([0.0] if args.small else [0.0, 0.025, 0.05, 0.075])
    print(text)
    if args.write_docs or args.docs_dir:
        readme = README
        if args.docs_dir:
            Path(args.docs_dir).mkdir(parents=True, exist_ok=True)
            readme = Path(args.docs_dir) / "README.md"
            shutil.copyfile(README, readme)
        write_into(readme, "modes", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
