"""Plug-ins that other packages offer to sdff, found through entry points.

sdff knows no physics engine: a package that can compute the open-loop outputs of Table 1
another way (``hil`` steps them with MuJoCo) registers a factory in the entry-point group
:data:`TABLE1_PLANTS` (``[project.entry-points."sdff.table1_plants"]`` in its
``pyproject.toml``); ``sdff table1 --plant NAME`` loads it by name, lazily, the way
Gymnasium's ``registration.register(entry_point="module:attr")`` does. Nothing is imported
until a plug-in is asked for.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

__all__ = ["TABLE1_PLANTS", "EXACT", "table1_plant_names", "load_table1_plant"]

#: Entry-point group of the Table 1 plants: ``name = "module:factory"``, the factory called
#: without arguments returns a :class:`sdff.paper.siso.Table1Plant`.
TABLE1_PLANTS = "sdff.table1_plants"
#: The built-in plant (the exact ZOH solution), always available.
EXACT = "exact"


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=TABLE1_PLANTS)}


def table1_plant_names() -> list[str]:
    """The names ``--plant`` accepts: ``"exact"`` and every registered plug-in, sorted."""
    return [EXACT] + sorted(n for n in _entry_points() if n != EXACT)


def load_table1_plant(name: str) -> Any:
    """The Table 1 plant called ``name``: ``None`` for ``"exact"`` (sdff's own), else the
    registered factory's product.

    Raises
    ------
    ValueError
        If no plug-in of that name is registered (the message lists the available ones).
    """
    if name == EXACT:
        return None
    eps = _entry_points()
    if name not in eps:
        raise ValueError(f"plant must be one of {table1_plant_names()} (plug-ins of the entry-point group "
                         f"{TABLE1_PLANTS!r}); got {name!r}")
    return eps[name].load()()
