#!/usr/bin/env python
"""The machine library's table of docs/machines.md: every machine's rates, integrator and modes.

For each machine folder under ``hil/models/`` (or the ``--machines`` given): its inputs and axes,
its control period and I/O tick (``machine.toml``: design parameters, not measurements), the
integrator and timestep of its compiled MJCF (the accuracy study's choice,
``scripts/accuracy_study.py``), and the flexible modes (frequency / damping ratio) of MuJoCo's
linearisation in the decoupled axes (``hil.linear.machine_model.modes`` of
``mujoco_decoupled_model``; poles with a damping ratio of 0.5 or more are not modes there).

Usage: ``python scripts/machine_table.py [--machines NAME ...] [--modes 3] [--write-docs | --docs-dir DIR]``
(writes the fragment ``docs/generated/machine-table.md``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _docgen import add_docs_options, docs_target, markdown_table, write_fragment  # noqa: E402

_INTEGRATORS = {0: "Euler", 1: "RK4", 2: "implicit", 3: "implicitfast"}


def _hz(v: float) -> str:
    return f"{v:,.0f} Hz" if v >= 100 else f"{v:g} Hz"


def row(name: str, n_modes: int) -> list[str]:
    """One machine's row (module docstring)."""
    from hil.linear.machine_model import modes, mujoco_decoupled_model
    from hil.model.machine import load_machine

    m = load_machine(name)
    model = m.load_mujoco()
    f, z = modes(mujoco_decoupled_model(m))
    shown = "; ".join(f"{fk:.4g} Hz / {max(zk, 0.0) or 0.0:.3f}" for fk, zk in zip(f[:n_modes], z[:n_modes])) or "none (zeta >= 0.5)"
    if len(f) > n_modes:
        shown += f" (+{len(f) - n_modes} more)"
    steps = round(m.tick / model.opt.timestep)
    return [f"`{name}`", f"({', '.join(m.input_names)}) -> ({', '.join(m.axis_names)})",
            f"{_hz(1 / m.control_ts)} / {_hz(1 / m.tick)}",
            f"{_INTEGRATORS.get(int(model.opt.integrator), str(model.opt.integrator))} at {model.opt.timestep:.4g} s "
            f"({steps} per tick)", f"{model.nv}", shown]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machines", nargs="+", default=None, help="machine names (default: every folder of hil/models)")
    ap.add_argument("--modes", type=int, default=5, help="flexible modes shown per machine (>= 1)")
    add_docs_options(ap)
    args = ap.parse_args(argv)
    found = sorted(p.name for p in (ROOT / "hil" / "models").iterdir() if (p / "machine.toml").is_file())
    names = args.machines or found
    bad = [n for n in names if n not in found]
    if bad:
        ap.error(f"--machines must name folders of hil/models ({', '.join(found)}); got {' '.join(bad)}")
    if args.modes < 1:
        ap.error(f"--modes must be >= 1; got --modes {args.modes}")
    write, docs_dir = docs_target(ap, args)
    head = ["machine", "inputs -> axes", "control / I/O rate (design)", "integrator, timestep", "dof",
            "flexible modes, MuJoCo linearisation (f / zeta)"]
    text = markdown_table(head, [row(n, args.modes) for n in names])
    print(text)
    if write:
        write_fragment("machine-table", text, docs_dir=docs_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
