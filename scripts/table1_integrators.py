#!/usr/bin/env python
"""Table 1 on MuJoCo with other integrator settings: the largest deviation from the exact table.

For each integrator and timestep, the machines mass_damper_spring (G2) and two_mass (G4) are run
with their MJCF's <option> changed, and every entry of Table 1 (RMS e(t) and RMS e[k] of MRFF,
LPFF-model, LPFF-tuned) is compared with the exact ZOH table (sdff table1). The committed
settings are the accuracy study's (the machines' MJCF). Usage::

    python scripts/table1_integrators.py [--reference paper|steep] [--small] [--write-docs | --docs-dir DIR]

``--write-docs`` writes the table between the ``<!-- generated:table1 -->`` markers of
``hil/models/mass_damper_spring/README.md`` (``--docs-dir DIR``: into a copy ``DIR/README.md``);
``--small`` runs the first two settings (the tests).
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

from sdff.paper import siso

from hil.linear.table1_mujoco import TABLE1_MACHINES, MujocoTable1Plant
from hil.model.machine import load_machine

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from _docgen import add_docs_options, docs_target, markdown_table, write_into  # noqa: E402

README = ROOT / "hil" / "models" / "mass_damper_spring" / "README.md"

SETTINGS = [("RK4", 1 / 2000), ("RK4", 1 / 8000), ("RK4", 1 / 40000),
            ("Euler", 1 / 8000), ("Euler", 1 / 40000), ("implicitfast", 1 / 40000)]


def _entries(res):
    return {f"{g} {k} {e}": (res[g][k] if e == "e(t)" else res["rms_ek"][g][k])
            for g in ("G2", "G4") for k in ("mrff", "lpff_model", "lpff_tuned") for e in ("e(t)", "e[k]")}


def _machine(name: str, integrator: str, dt: float):
    m = load_machine(name)
    xml = re.sub(r'timestep="[^"]*" integrator="[^"]*"', f'timestep="{dt!r}" integrator="{integrator}"', m.xml())
    return m.with_changes(mjcf_text=xml)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", choices=sorted(siso.TABLE1_REFERENCES), default="paper")
    ap.add_argument("--small", action="store_true", help="the first two settings (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args()
    write, docs_dir = docs_target(ap, args)
    exact = _entries(siso.table1(args.reference))
    rows = []
    print(f"{'integrator':>12s} {'timestep [s]':>13s} {'max |mujoco/exact - 1|':>24s}  worst entry")
    for integ, dt in SETTINGS[:2] if args.small else SETTINGS:
        plant = MujocoTable1Plant({case: _machine(name, integ, dt) for case, name in TABLE1_MACHINES.items()})
        mj = _entries(siso.table1(args.reference, plant=plant))
        dev = {k: abs(mj[k] / exact[k] - 1.0) for k in exact}
        worst = max(dev, key=dev.get)
        print(f"{integ:>12s} {dt:13.4g} {dev[worst]:24.3e}  {worst}")
        rows.append([integ, f"{dt:.4g}", f"{dev[worst]:.2g}", worst])
    if write:
        readme = README
        if docs_dir:
            Path(docs_dir).mkdir(parents=True, exist_ok=True)
            readme = shutil.copyfile(README, Path(docs_dir) / "README.md")
        write_into(readme, "table1", markdown_table(["integrator", "timestep [s]", "max \\|mujoco / exact - 1\\|",
                                                     "worst entry"], rows)
                   + f"\n\nReference: `{args.reference}`; the committed settings: G2 and G4 of the machine table "
                   "(`docs/machines.md`).")


if __name__ == "__main__":
    main()
