"""FMI co-simulation, both directions (pythonfmu, FMI 2.0; checked with FMPy).

* export: :func:`build_fmu` writes an emulated machine as a co-simulation FMU whose slave,
  :class:`hil.fmi.slave.MachineSlave`, runs the plant core (``hil fmu export``);
* import: :class:`hil.fmi.port.FmiPort` drives any FMI 2.0 co-simulation FMU as a plant
  port (``--plant fmi://PATH.fmu``), with a machine description inside the FMU's resources or
  next to it.

The submodules are imported on use (the slave needs pythonfmu, the port FMPy).
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_fmu", "export_fmu", "FmiPort", "MachineSlave"]

_WHERE = {"build_fmu": "hil.fmi.build", "export_fmu": "hil.fmi.build", "FmiPort": "hil.fmi.port",
          "MachineSlave": "hil.fmi.slave"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'hil.fmi' has no attribute {name!r}")
