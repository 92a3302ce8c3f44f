"""``hil fmu export``: the emulated machine as an FMI 2.0 co-simulation FMU (body: :mod:`hil.fmi.build`).

Every mistake (an unknown machine or profile, an ``--out`` that exists or cannot be written)
is one line on stderr with exit code 2, before anything is written.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from sdff.cli.usererrors import BadInput

__all__ = ["fmu"]


@click.group(short_help="FMI co-simulation: export the machine as an FMU.")
def fmu() -> None:
    """FMI 2.0 co-simulation (docs/guide/fmi.md): ``hil fmu export`` writes the emulated machine as an
    FMU for Simulink, OpenModelica, Dymola, FMPy, ...; ``--plant fmi://PATH.fmu`` on ``hil trial``
    and ``hil campaign`` runs the learning loop against any FMU."""


@fmu.command(short_help="Write the machine as a co-simulation FMU (pythonfmu, FMI 2.0).")
@click.option("--machine", default=None,
              help="A machine of the library or a machine folder [flexible_beam].")
@click.option("--profile", type=click.Choice(["ideal", "experiment"]), default="ideal", show_default=True,
              help="Default of the FMU's profile parameter (the plant's realism effects).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The FMU file [<machine>.fmu].")
@click.option("--force", is_flag=True, help="Replace an existing --out.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def export(machine, profile, out_file, force, as_json) -> None:
    """Write the emulated machine as an FMI 2.0 co-simulation FMU and validate it with FMPy.

    Inputs: the actuator currents [A]; outputs: the measured and true sensor readings, the
    decoupled axes, the driven currents and the fault; parameters: profile, seed, trial,
    stroke, current limit, sensor quantisation / noise / delay. The step is the I/O tick or
    a whole multiple of it. The FMU runs this project's plant core: sdff-hil must be
    installed in the Python that runs it.
    """
    from hil.fmi.build import export_fmu
    from hil.model.machine import MachineError, load_machine

    try:
        mach = load_machine(machine)
    except MachineError as exc:
        raise BadInput(f"--machine: {exc}") from None
    out = out_file if out_file is not None else Path(f"{mach.name}.fmu")
    try:
        res = export_fmu(out, machine=machine, profile=profile, force=force)
    except FileExistsError:
        raise BadInput(f"--out must not overwrite an existing file; {str(out)!r} exists: pass --force to replace "
                       "it or choose another path") from None
    except ValueError as exc:
        raise BadInput(f"--out: {exc}" if "out must" in str(exc) else str(exc)) from None
    except OSError as exc:  # the folder refused the FMU file while it was written
        raise BadInput(f"--out: could not write {str(out)!r}: {exc.strerror or exc}") from None
    if as_json:
        click.echo(json.dumps(res, indent=2))
    else:
        click.echo(f"wrote {res['fmu']}: FMI {res['fmi_version']} co-simulation, model {res['model_name']}, "
                   f"step {res['tick_s']} s or a whole multiple")
        click.echo(f"inputs [A]: {', '.join(res['inputs'])}")
        click.echo(f"outputs: {', '.join(res['outputs'])}")
        click.echo(f"parameters: {', '.join(res['parameters'])}")
        click.echo("FMPy validation: " + ("no problem" if not res["problems"] else "; ".join(res["problems"])))
    if res["problems"]:
        sys.exit(1)
