"""Export: write an emulated machine as an FMI 2.0 co-simulation FMU (``hil fmu export``).

The FMU is built with pythonfmu (FMI 2.0: the version Simulink's FMU Import block,
OpenModelica, Dymola, dSPACE VEOS and FMPy all import; pythonfmu is the maintained library
for it, with prebuilt Linux and Windows wrappers). Its content:

* ``modelDescription.xml``: the variables of :mod:`hil.fmi.variables` with units,
  descriptions and causality, ``DefaultExperiment`` with the machine's tick as step size;
* ``binaries/``: pythonfmu's wrapper, which runs the Python class in the resources;
* ``resources/``: ``hil_fmu_slave.py`` (a subclass of :class:`hil.fmi.slave.MachineSlave`),
  ``hil_fmu.json`` (model name, parameter defaults) and ``hil_machine/``, a copy of the
  machine folder (MJCF, ``machine.toml``, README): the FMU's machine description, which
  :class:`hil.fmi.port.FmiPort` reads too;
* ``documentation/_main.html``: what the plant is and how to drive it, and the machine's
  README.

The FMU imports this project (``hil``, ``sdff``) and its dependencies (MuJoCo, numpy, ...)
from the Python that runs it: sdff-hil must be installed there (pythonfmu bundles no
interpreter).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import sys
import tempfile
import uuid
from pathlib import Path
from typing import Any

from hil.fmi.slave import CONFIG_FILE, MACHINE_DIR
from hil.fmi.variables import parameter_defaults, variable_table

__all__ = ["build_fmu", "export_fmu", "SCRIPT_NAME"]

#: The slave script in the FMU's resources (its module name).
SCRIPT_NAME = "hil_fmu_slave"

_SCRIPT = '''"""Entry point of an FMU exported by sdff-hil (``hil fmu export``).

The FMU runs this project's plant core (hil.fmi.slave.MachineSlave): sdff-hil must be installed
in the Python that runs the FMU. The machine is the folder hil_machine/ next to this file.
"""

import ctypes as _ctypes

# pythonfmu's wrapper (0.7.0) runs this file's code once more at every fmi2Instantiate and then
# releases a reference to this module's namespace that it does not own (Py_DECREF of the borrowed
# PyModule_GetDict): after the second instantiation in one process the namespace would be freed
# while in use (a crash at the next garbage collection). One reference per run balances it.
_ctypes.pythonapi.Py_IncRef(_ctypes.py_object(globals()))

from hil.fmi.slave import MachineSlave  # noqa: E402


class HilMachineFmu(MachineSlave):
    """The machine of this FMU's resources (hil_fmu.json, hil_machine/)."""
'''


def _model_name(name: str) -> str:
    """A C identifier from the machine's name (the FMU's modelIdentifier and binary name)."""
    ident = re.sub(r"\W", "_", name, flags=re.ASCII)
    return ident if re.match(r"[A-Za-z_]", ident) else "m_" + ident


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sdff-hil")
    except PackageNotFoundError:  # pragma: no cover - a source tree
        return "unknown"


def _check_out(out: Any, force: bool) -> Path:
    p = Path(out)
    if p.suffix.lower() != ".fmu":
        raise ValueError(f"out must be a file path ending in .fmu; got out={str(p)!r}")
    if p.is_dir():
        raise ValueError(f"out must be a file path; got out={str(p)!r}, which is a folder")
    if p.exists() and not force:
        raise FileExistsError(f"out must not overwrite an existing file; {str(p)!r} exists (force it to replace)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ValueError(f"out must be in an existing, writable folder; got out={str(p)!r}")
    probe = parent / f".{p.name}.{os.getpid()}.probe"  # os.access says yes for root in /proc, /sys, ...
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600))
    except OSError as exc:
        raise ValueError(f"out must be in a folder where files can be created; got out={str(p)!r} "
                         f"({exc.strerror or exc})") from None
    try:
        os.unlink(probe)
    except OSError:  # pragma: no cover - created a moment ago
        pass
    return p


def _documentation(folder: Path, machine: Any, table: list, defaults: dict[str, Any]) -> None:
    """``_main.html`` (the FMI 2.0 entry point of the documentation) and the machine's README."""
    folder.mkdir()
    rows = "\n".join(f"<tr><td><code>{html.escape(v.name)}</code></td><td>{v.causality}</td><td>{v.type}</td>"
                     f"<td>{html.escape(v.unit)}</td><td>{html.escape(str(v.start if v.start is not None else ''))}"
                     f"</td><td>{html.escape(v.description)}</td></tr>" for v in table)
    tick = machine.tick
    acts = ", ".join(a.name for a in machine.actuators)
    text = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(machine.name)} (sdff-hil FMU)</title></head><body>
<h1>{html.escape(machine.name)}: an emulated motion system (MuJoCo physics)</h1>
<p>{html.escape(machine.description)}</p>
<p>This co-simulation FMU (FMI 2.0, built with pythonfmu by sdff-hil {_version()}) runs the plant core of
sdff-hil: MuJoCo physics stepped inside each I/O tick, the sensor model (quantisation, noise, delay), the
current amplifier (clip at <code>current_limit</code>) and the safety trips (stroke, overcurrent). The machine
description it runs is <code>resources/{MACHINE_DIR}/machine.toml</code>; its README is
<a href="machine_README.md">machine_README.md</a>.</p>
<h2>How to drive it</h2>
<ul>
<li>Set the parameters (optional) before initialisation; the trial starts from rest at the end of
initialisation, and the outputs then hold the reading of tick 0.</li>
<li>Step with <code>doStep</code> of the I/O tick, {tick!r} s ({1 / tick:g} Hz), or a whole multiple of it
(the controller period {machine.control_ts!r} s is {machine.ticks_per_sample} ticks). Any other step is refused.
The inputs ({html.escape(acts)}, currents in A) are held over the step (zero-order hold); the outputs after a
step are the reading of its last tick, taken before the next command acts.</li>
<li>Inputs must be finite. A fault (<code>fault</code> &gt; 0) latches: the amplifier drives zero from
<code>fault_tick</code> on; re-instantiate (or reset) the FMU for a new trial.</li>
<li>Errors are reported through the FMI logger (turn debug logging on to see the message).</li>
</ul>
<h2>Requirements</h2>
<p>pythonfmu FMUs run Python code: the Python that runs this FMU (the one whose <code>libpython</code> the host
loads) must have sdff-hil and its dependencies installed. In a non-Python host on Linux, preload that
<code>libpython3.X.so</code> (<code>LD_PRELOAD</code>).</p>
<h2>Variables</h2>
<table border="1"><tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th><th>description</th>
</tr>
{rows}
</table>
<p>Default parameters: <code>{html.escape(json.dumps(defaults))}</code></p>
</body></html>
"""
    (folder / "_main.html").write_text(text)
    readme = machine.folder / "README.md" if machine.folder is not None else None
    if readme is not None and readme.is_file():
        shutil.copy2(readme, folder / "machine_README.md")


def build_fmu(out: str | os.PathLike, *, machine: Any = None, profile: str = "ideal",
              force: bool = False) -> Path:
    """Write ``machine`` as a co-simulation FMU at ``out`` (module docstring).

    Parameters
    ----------
    out : path
        The FMU file (``.fmu``); written whole or not at all.
    machine : str, Path or Machine, optional
        A machine of the library (``"flexible_beam"``, the default) or a machine folder.
    profile : {"ideal", "experiment"}
        The default of the FMU's ``profile`` parameter (the realism effects).
    force : bool
        Replace an existing ``out``.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ValueError
        A bad ``out``, ``profile`` or ``machine`` (:class:`hil.model.machine.MachineError`).
    FileExistsError
        ``out`` exists and ``force`` is false.
    """
    from hil.model.machine import load_machine
    from hil.plant.effects import PROFILES

    p = _check_out(out, force)
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {list(PROFILES)}; got profile={profile!r}")
    mach = load_machine(machine)
    if mach.folder is None:
        raise ValueError(f"machine must have a machine folder to put into the FMU; got machine {mach.name!r} "
                         "built in code")
    defaults = parameter_defaults(mach, profile)
    table = variable_table(mach, defaults)
    config = {"format": 1, "model_name": _model_name(mach.name), "machine": MACHINE_DIR, "defaults": defaults,
              "stop_time": float(mach.reference.get("duration", 2.0)), "description": mach.description,
              "built_with": {"sdff-hil": _version()}, "build_id": str(uuid.uuid4())}
    with tempfile.TemporaryDirectory(prefix="hil_fmu_") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        (src / f"{SCRIPT_NAME}.py").write_text(_SCRIPT)
        (src / CONFIG_FILE).write_text(json.dumps(config, indent=2))
        shutil.copytree(mach.folder, src / MACHINE_DIR, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        _documentation(Path(tmp) / "doc", mach, table, defaults)
        part = p.with_name(f".{p.name}.{os.getpid()}.part.fmu")
        try:
            _pythonfmu_build(src / f"{SCRIPT_NAME}.py", part, [src / CONFIG_FILE, src / MACHINE_DIR],
                             Path(tmp) / "doc")
            os.replace(part, p)
        finally:
            part.unlink(missing_ok=True)
    return p


def _pythonfmu_build(script: Path, dest: Path, files: list[Path], doc: Path) -> None:
    """pythonfmu's builder, leaving the process as it was (it imports the script by name)."""
    import pythonfmu
    from pythonfmu import FmuBuilder

    if not FmuBuilder.has_binary():  # its builder would write an FMU without a binary, silently
        raise RuntimeError(f"pythonfmu at {Path(pythonfmu.__file__).parent} has no prebuilt wrapper for this "
                           "platform (resources/binaries/); install pythonfmu from its wheel")
    path0 = list(sys.path)
    try:
        FmuBuilder.build_FMU(script, dest=dest, project_files=files, documentation_folder=doc,
                             canHandleVariableCommunicationStepSize=True, canGetAndSetFMUstate=False)
    finally:
        sys.path[:] = path0
        sys.modules.pop(script.stem, None)  # the FMU imports its own copy (same code) when it runs


def export_fmu(out: str | os.PathLike, *, machine: str | None = None, profile: str = "ideal",
               force: bool = False) -> dict[str, Any]:
    """The body of ``hil fmu export``: build the FMU, check it with FMPy, summarise it.

    Returns
    -------
    dict
        ``fmu`` (path), ``model_name``, ``machine``, ``profile``, ``tick_s``, ``inputs``,
        ``outputs``, ``parameters`` (names), ``fmi_version`` and ``problems`` (FMPy's
        validation of the model description: empty when it reports none).
    """
    from fmpy.validation import validate_fmu

    path = build_fmu(out, machine=machine, profile=profile, force=force)
    from fmpy import read_model_description

    md = read_model_description(str(path))
    by = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("input", "output", "parameter")}
    return {"fmu": str(path), "model_name": md.modelName, "machine": machine or "flexible_beam", "profile": profile,
            "tick_s": md.defaultExperiment.stepSize and float(md.defaultExperiment.stepSize),
            "inputs": by["input"], "outputs": by["output"], "parameters": by["parameter"],
            "fmi_version": md.fmiVersion, "problems": validate_fmu(str(path))}
