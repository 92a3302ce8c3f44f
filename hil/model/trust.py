"""Code from data only on request: when a machine folder's Python may run.

A machine folder's ``machine.toml`` may name Python *hooks*: ``builder`` (derives the MJCF from
parameters) and ``linear_model`` (the continuous linear model), either ``"file.py:function"``
(a file of the folder, executed) or ``"package.module:function"`` (imported). Loading such a
folder runs that code with the user's rights. The policy (docs: ``docs/guide/untrusted-input.md``,
"Whose Python runs"):

* **Runs without asking**: the library's own machines (``hil/models/<name>``, installed with
  the package); a folder the user names on the command line (``--machine DIR``) or in their own
  Python code (:func:`hil.model.machine.load_machine`); a folder named by a scenario file the
  user names on the command line (``--scenario FILE`` with ``machine = "DIR"``: the file is the
  user's own input, like ``--machine``); and, from any folder, a module hook that one of the
  library's own machines names (``hil.models.flexible_beam.beam_mjcf:machine_from_parameters``, ...), or a file hook
  whose file is byte for byte one of the library machines' own files (the copy of a library
  machine that ``hil fmu export`` puts into an FMU): that is installed code, not the folder's.
* **Needs** ``--trust-machine-code`` (``trust_machine_code=True`` in Python): a machine folder
  reached through data someone else may have made: the ``machine`` of a run folder's
  ``scenario.json`` (``hil campaign --resume``, ``hil trial --theta-from``, ``hil compare``),
  of a sweep SPEC (``hil sweep``, its base scenario file included), the ``resources/hil_machine/``
  inside an FMU or a ``machine.toml`` next to it (``--plant fmi://``). Without the flag such a
  folder is refused in one line (:class:`UntrustedMachineCode`) before any of its code runs.

:func:`check_machine_code` only reads ``machine.toml`` (TOML, no code) to find the hooks.
"""

from __future__ import annotations

import functools
import tomllib
from pathlib import Path
from typing import Any

from hil.model.machine import MODELS_DIR, MachineError, machine_folder

__all__ = ["UntrustedMachineCode", "HOOK_KEYS", "TRUST_FLAG", "check_machine_code", "library_hooks", "machine_hooks",
           "set_trust_machine_code", "trust_machine_code"]

#: The keys of ``machine.toml`` whose value names Python that loading the machine may run.
HOOK_KEYS: tuple[str, ...] = ("builder", "linear_model", "validation", "feedback.design", "realism.mass_placement")


def _hook(doc: Any, dotted: str) -> Any:
    """``doc[a][b]`` of a dotted key (``None`` where a table or the key is missing)."""
    for part in dotted.split("."):
        if not isinstance(doc, dict):
            return None
        doc = doc.get(part)
    return doc

#: The command-line flag that allows a machine folder's code reached through data.
TRUST_FLAG = "--trust-machine-code"

_TRUST = {"all": False}


def set_trust_machine_code(flag: bool) -> None:
    """Allow (``True``) or refuse (``False``, the default) the code of machine folders reached through data.

    The process-wide default of :func:`check_machine_code`'s ``trust``; the ``hil`` commands
    set it from ``--trust-machine-code``.
    """
    _TRUST["all"] = bool(flag)


def trust_machine_code() -> bool:
    """Whether the code of machine folders reached through data runs (:func:`set_trust_machine_code`)."""
    return _TRUST["all"]


class UntrustedMachineCode(MachineError):
    """A machine folder reached through data (a run folder, a SPEC, an FMU) names Python; not run without the flag."""


@functools.cache
def library_hooks() -> frozenset[str]:
    """The module hooks (``package.module:function``) named by the library's own machines."""
    out = set()
    for toml in sorted(MODELS_DIR.glob("*/machine.toml")):
        try:
            doc = tomllib.loads(toml.read_text())
        except (OSError, ValueError):  # pragma: no cover - the library's own files parse
            continue
        for k in HOOK_KEYS:
            v = _hook(doc, k)
            if isinstance(v, str) and not v.partition(":")[0].endswith(".py"):
                out.add(v)
    return frozenset(out)


def _is_library(folder: Path) -> bool:
    try:
        folder.resolve().relative_to(MODELS_DIR)
    except ValueError:
        return False
    return True


def machine_hooks(machine: Any) -> tuple[Path | None, list[tuple[str, str]]]:
    """The machine folder of ``machine`` and the hooks of its ``machine.toml`` that could run its code.

    Parameters
    ----------
    machine : str, Path or None
        A library name, a folder or its ``machine.toml`` (``None``: the default machine).

    Returns
    -------
    folder : Path or None
        The folder (``None`` when ``machine`` names none: the later loading reports that).
    hooks : list of (key, value)
        The ``builder`` / ``linear_model`` entries that are not safe without trust: none for a
        library machine; for another folder, every file hook and every module hook that no
        library machine names.
    """
    if machine is None or not isinstance(machine, (str, Path)):
        return None, []
    try:
        folder = machine_folder(machine)
    except (MachineError, OSError, ValueError):
        return None, []
    if _is_library(folder):
        return folder, []
    try:
        raw = (folder / "machine.toml").read_bytes()
        doc = tomllib.loads(raw.decode("utf-8"))
    except (OSError, ValueError, RecursionError):  # the loader reports a machine.toml it cannot read
        return folder, []
    safe = library_hooks()
    hooks = [(k, str(_hook(doc, k))) for k in HOOK_KEYS if _hook(doc, k) not in (None, "")
             and str(_hook(doc, k)) not in safe and not _library_file(folder, str(_hook(doc, k)))]
    return folder, hooks


def _library_file(folder: Path, hook: str) -> bool:
    """Whether a ``file.py:function`` hook's file is byte for byte a file of a library machine's folder."""
    name = hook.partition(":")[0]
    if not name.endswith(".py") or "/" in name or "\\" in name or name in (".", ".."):
        return False
    try:
        data = (folder / name).read_bytes()
    except OSError:
        return False
    return any(p.read_bytes() == data for p in MODELS_DIR.glob(f"*/{name}") if p.is_file())


def check_machine_code(machine: Any, *, origin: str, trust: bool | None = None) -> None:
    """Refuse a machine folder reached through data whose ``machine.toml`` names Python, unless trusted.

    Parameters
    ----------
    machine : str, Path or None
        The machine a scenario, SPEC or FMU names.
    origin : str
        Where the name came from, for the message (``"run folder 'runs/x' (scenario.json)"``).
    trust : bool, optional
        ``True``: the user passed ``--trust-machine-code``, nothing is refused; default the
        process-wide setting (:func:`set_trust_machine_code`, off).

    Raises
    ------
    UntrustedMachineCode
        One line: the origin, the folder, the hook and the flag that allows it.
    """
    if trust if trust is not None else _TRUST["all"]:
        return
    folder, hooks = machine_hooks(machine)
    if hooks:
        named = ", ".join(f"{k} = {v!r}" for k, v in hooks)
        raise UntrustedMachineCode(
            f"{origin} names machine folder {str(folder)!r}, whose machine.toml runs Python ({named}); sdff-hil "
            f"runs a machine folder's code only for a folder you name with --machine or one installed as a "
            f"package: read that code, then pass {TRUST_FLAG} to run it")
