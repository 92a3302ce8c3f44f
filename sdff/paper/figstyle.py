"""One look for every figure of the project: a colour and marker per quantity, the paper's figure numbers.

Every figure (``sdff ilc-demo``, ``hil campaign``, ``hil compare``, ``hil sweep``) draws the
same quantity the same way:

* **e(t) true**: the error of the true (noise-free) position on the fine grid, the main trace;
* **e(t) measured**: what the sensors report on the fine grid (noise, quantisation, delay), lighter;
* **e[k]**: the error at the controller samples, markers only (open circles).

When several runs share a panel, the *colour* tells the run and the *marker / line style*
tells the quantity (:func:`run_style`). The paper's figures are cited by one table
(:data:`PAPER_FIGURES`): the simulation and experiment figures of section 6.4 (interaction
compensation) and 6.5 (sampled-data differentiators) show the same three quantities.
"""

from __future__ import annotations

from typing import Any

__all__ = ["AXIS_LABELS", "E_K", "E_MEASURED", "E_TRUE", "PAPER_FIGURES", "QUANTITY_STYLE", "RMS_STYLE",
           "THETA_STYLE", "UNITS", "paper_ref", "run_colour", "run_style"]

#: The decoupled axes' units (SI everywhere, as the trial arrays store them).
UNITS = {"y": "m", "rz": "rad"}
#: Axis names for labels.
AXIS_LABELS = {"y": "e_y", "rz": "e_Rz"}

E_TRUE = "e(t) true"
E_MEASURED = "e(t) measured"
E_K = "e[k]"

#: Time-series style of each quantity (matplotlib keyword arguments).
QUANTITY_STYLE: dict[str, dict[str, Any]] = {
    E_TRUE: {"color": "tab:blue", "lw": 1.3, "ls": "-", "zorder": 3},
    E_MEASURED: {"color": "0.6", "lw": 0.7, "ls": "-", "alpha": 0.7, "zorder": 2},
    E_K: {"color": "tab:red", "marker": "o", "ms": 3.5, "ls": "none", "mfc": "none", "mew": 0.9, "zorder": 4},
}
#: RMS-per-trial style of each quantity (same colours; a marker each so that overlapping lines show).
RMS_STYLE: dict[str, dict[str, Any]] = {
    E_TRUE: {"color": "tab:blue", "marker": "s", "ms": 4, "ls": "-", "mfc": "none"},
    E_MEASURED: {"color": "0.45", "marker": "^", "ms": 4, "ls": ":", "mfc": "none"},
    E_K: {"color": "tab:red", "marker": "o", "ms": 3.5, "ls": "--"},
}
#: Parameter-per-trial style (one run).
THETA_STYLE: dict[str, Any] = {"color": "tab:purple", "marker": "o", "ms": 3, "ls": "-"}

#: The paper's figures showing each kind of figure: (section 6.4 sim, exp), (section 6.5 sim, exp).
PAPER_FIGURES = {"errors": (11, 14, 17, 20), "rms": (12, 15, 18, 21), "parameters": (13, 16, 19, 22)}


def paper_ref(kind: str) -> str:
    """``"cf. Figs. 11, 14, 17, 20"`` for ``kind`` in :data:`PAPER_FIGURES`.

    Raises
    ------
    ValueError
        ``kind`` is not one of ``errors``, ``rms``, ``parameters``.
    """
    if kind not in PAPER_FIGURES:
        raise ValueError(f"kind must be one of {', '.join(PAPER_FIGURES)}; got {kind!r}")
    return "cf. Figs. " + ", ".join(str(n) for n in PAPER_FIGURES[kind])


def run_colour(index: int) -> str:
    """The colour of the ``index``-th run in a multi-run figure (matplotlib's cycle ``C0``, ``C1``, ...)."""
    return f"C{index % 10}"


def run_style(index: int, quantity: str, *, rms: bool = False) -> dict[str, Any]:
    """Style of ``quantity`` of the ``index``-th run: the run's colour, the quantity's marker and line.

    Parameters
    ----------
    index : int
        0-based position of the run.
    quantity : str
        :data:`E_TRUE`, :data:`E_MEASURED` or :data:`E_K`.
    rms : bool
        Per-trial RMS style (:data:`RMS_STYLE`) instead of the time-series style.
    """
    table = RMS_STYLE if rms else QUANTITY_STYLE
    if quantity not in table:
        raise ValueError(f"quantity must be one of {', '.join(table)}; got {quantity!r}")
    style = dict(table[quantity])
    style["color"] = run_colour(index)
    if quantity == E_MEASURED:
        style["alpha"] = 0.45
    return style
