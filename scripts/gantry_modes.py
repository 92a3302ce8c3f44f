#!/usr/bin/env python
"""The H-gantry's flexible modes per carriage position (MuJoCo's linearisation vs the FE model) into its README.

For x_c in (0, 0.025, 0.05, 0.075) m: the first three flexible modes (frequency / damping ratio) of
``hil.linear.machine_model.modes`` of ``mujoco_decoupled_model`` and of ``Machine.linear()`` (the FE
model of ``h_gantry_linear.py``), and the rigid-body coupling sqrt|M^-1_12 M^-1_21 / (M^-1_11 M^-1_22)|
of ``rigid_body_mass_matrix``. A second table (``chain``) justifies the crossbeam's discretisation: for chains of n segments with and
without the hinge armature (``GantryParameters.n_segments``, ``hinge_armature``), over 61 carriage
positions in +-75 mm, the largest relative error of the first three flexible modes against the FE model
(``natural_frequencies``), the chain's highest mode, and RK4 at one step per 8 kHz tick: the largest
|lambda dt| of the continuous linearisation and whether every non-rigid mode has an amplification
|R(lambda dt)| < 1 (R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24). ``--write-docs`` writes the tables between the
``<!-- generated:modes -->`` and ``<!-- generated:chain -->`` markers of ``hil/models/h_gantry/README.md``;
``--docs-dir DIR`` into a copy ``DIR/README.md``. A third block (``validate``) is the output of
``hil validate --machine h_gantry`` (``--small``: with ``--periods 2``), written as it prints.
Usage: ``python scripts/gantry_modes.py [--write-docs | --docs-dir DIR] [--small]``
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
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


#: The chains compared in the ``chain`` table: (n_segments, hinge_armature [kg m^2]); the default is among them.
CHAINS: tuple[tuple[int, float], ...] = ((7, 0.0), (9, 0.0), (7, 4e-4), (9, 5e-4), (11, 5e-4))


def chain_table(positions: list[float]) -> str:
    """The discretisation table (module docstring)."""
    import mujoco

    from hil.linear.mujoco_model import continuous_linearization, undamped_modes
    from hil.models.h_gantry.h_gantry_linear import natural_frequencies
    from hil.models.h_gantry.h_gantry_mjcf import GantryParameters, generate_mjcf

    fe = {x: natural_frequencies(GantryParameters(x_c=x))[2:5] for x in positions}
    default = GantryParameters()
    rows = []
    for n, arm in CHAINS:
        worst, at, hi, zmax, rmax = np.zeros(3), [0.0] * 3, 0.0, 0.0, 0.0
        for x in positions:
            p = GantryParameters(x_c=x, n_segments=n, hinge_armature=arm, timestep=1 / 8000)
            m = mujoco.MjModel.from_xml_string(generate_mjcf(p))
            w = undamped_modes(m)[0] / (2 * np.pi)
            rel = np.abs(w[2:5] / fe[x] - 1)
            for k in range(3):
                if rel[k] > worst[k]:
                    worst[k], at[k] = rel[k], x
            hi = max(hi, float(w[-1]))
            z = np.linalg.eigvals(np.asarray(continuous_linearization(m, sensor_rows=[1, 4]).A)) * p.timestep
            R = np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)
            zmax, rmax = max(zmax, float(np.abs(z).max())), max(rmax, float(R[np.abs(z) > 1e-6].max()))
        name = f"{n}, {arm:g}" + (" (default)" if (n, arm) == (default.n_segments, default.hinge_armature) else "")
        rows.append([name] + [f"{100 * worst[k]:.2f} % (x_c {at[k]:+.3f})" for k in range(3)]
                    + [f"{hi:.0f}", f"{zmax:.2f}", f"{rmax:.4f}", "yes" if rmax < 1 else "no"])
    head = ["segments, hinge armature [kg m^2]", "bending 1: largest error vs FE", "racking", "bending 2",
            "highest mode [Hz]", "max \|lambda dt\| (dt = 1/8000 s)", "max \|R\| (non-rigid)",
            "RK4 stable at one step per tick"]
    return (f"Over {len(positions)} carriage positions in +-{max(abs(x) for x in positions):g} m:\n\n"
            + markdown_table(head, rows))


def validate_block(small: bool) -> str:
    """The output of ``hil validate --machine h_gantry`` as a fenced block, with its command."""
    args = ["validate", "--machine", "h_gantry"] + (["--periods", "2"] if small else [])
    out = subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         check=False)
    if out.returncode != 0:
        raise SystemExit(f"gantry_modes.py: error: hil {' '.join(args)} failed: {out.stderr.strip()[-500:]}")
    return f"`hil {' '.join(args)}`:\n\n```\n{out.stdout.strip()}\n```"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-docs", action="store_true", help="write the table into the README")
    ap.add_argument("--docs-dir", default=None, help="write into a copy of the README in this folder")
    ap.add_argument("--small", action="store_true", help="x_c = 0 only")
    args = ap.parse_args(argv)
    if args.docs_dir is not None and Path(args.docs_dir).exists() and not Path(args.docs_dir).is_dir():
        ap.error(f"--docs-dir must be a folder; got --docs-dir {args.docs_dir}")
    text = table([0.0] if args.small else [0.0, 0.025, 0.05, 0.075])
    chain = chain_table([0.0, 0.075] if args.small else [float(x) for x in np.linspace(-0.075, 0.075, 61)])
    val = validate_block(args.small)
    print(text + "\n\n" + chain + "\n\n" + val)
    if args.write_docs or args.docs_dir:
        readme = README
        if args.docs_dir:
            Path(args.docs_dir).mkdir(parents=True, exist_ok=True)
            readme = Path(args.docs_dir) / "README.md"
            shutil.copyfile(README, readme)
        write_into(readme, "modes", text)
        write_into(readme, "chain", chain)
        write_into(readme, "validate", val)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
