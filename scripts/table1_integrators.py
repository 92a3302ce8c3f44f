#!/usr/bin/env python
"""Table 1 on MuJoCo with other integrator settings: the largest deviation from the exact table.

For each integrator and timestep, the machines mass_damper_spring (G2) and two_mass (G4) are run
with their MJCF's <option> changed, and every entry of Table 1 (RMS e(t) and RMS e[k] of MRFF,
LPFF-model, LPFF-tuned) is compared with the exact ZOH table (sdff table1). The committed
setting is RK4 at 1/8000 s. Usage::

    python scripts/table1_integrators.py [--reference paper|steep]
"""

from __future__ import annotations

import argparse
import re

from sdff.paper import siso

from hil.linear.table1_mujoco import TABLE1_MACHINES, MujocoTable1Plant
from hil.model.machine import load_machine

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
    args = ap.parse_args()
    exact = _entries(siso.table1(args.reference))
    print(f"{'integrator':>12s} {'timestep [s]':>13s} {'max |mujoco/exact - 1|':>24s}  worst entry")
    for integ, dt in SETTINGS:
        plant = MujocoTable1Plant({case: _machine(name, integ, dt) for case, name in TABLE1_MACHINES.items()})
        mj = _entries(siso.table1(args.reference, plant=plant))
        dev = {k: abs(mj[k] / exact[k] - 1.0) for k in exact}
        worst = max(dev, key=dev.get)
        print(f"{integ:>12s} {dt:13.4g} {dev[worst]:24.3e}  {worst}")


if __name__ == "__main__":
    main()
