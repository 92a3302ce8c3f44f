"""The one protocol every campaign sink implements (run folder, Rerun, progress bar).

A campaign calls, in order::

    sink.start(info)            # once, before the first trial (also on resume)
    sink.trial(record)          # after every trial (a resumed campaign replays the
                                # trials already on disk with record.replayed = True)
    sink.close(status, reason)  # once; returns a warning string or None

Sinks receive arrays and JSON-friendly values only, never the MuJoCo engine: the 3D
shape of the beam comes as world coordinates of named points recorded by the plant
(``record.arrays["beam_points"]``, shape ``(N, P, 3)``, with the point groups in
``info.beam_groups``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sdff.registry import Registry

__all__ = ["CampaignInfo", "TrialRecord", "CampaignSink", "SINKS", "BUILT_IN_SINKS", "make_sink", "plugin_sinks"]


@dataclass(frozen=True)
class CampaignInfo:
    """What a sink needs to know about a campaign before its first trial.

    Attributes
    ----------
    run_dir : str
        The campaign's run folder.
    scenario : dict
        The resolved scenario (JSON-friendly).
    trials : int
        Trials asked for.
    axes : tuple of str
        Output axes of the machine (keyword, required).
    axis_units : tuple of str
        Units of the axes (keyword, required).
    inputs : tuple of str
        The machine's decoupled inputs (keyword, required).
    input_units : tuple of str
        Their units (keyword, required).
    parameter_names : tuple of str
        Names of theta's entries (e.g. ``"a11"``).
    parameter_units : tuple of str
        Their units (e.g. ``"kg"``).
    frozen : tuple of str
        Parameters the learning cannot move (zero basis columns); a viewer may hide them.
    Ts, tick : float
        The machine's controller sampling time and I/O tick, s (keyword, required).
    beam_groups : dict of str -> list of int
        Indices into the ``P`` points of ``beam_points``: ``"beam"`` (the beam's centre
        line, in order along x, for a line strip), ``"sensors"`` (s1..s5) and
        ``"actuators"`` (u1..u3).
    beam_point_names : tuple of str
        Name of each of the ``P`` points.
    first_trial : int
        Index of the first trial this run will compute (> 0 when resuming).
    """

    run_dir: str
    scenario: dict[str, Any]
    trials: int
    axes: tuple[str, ...] = field(kw_only=True)
    axis_units: tuple[str, ...] = field(kw_only=True)
    inputs: tuple[str, ...] = field(kw_only=True)
    input_units: tuple[str, ...] = field(kw_only=True)
    Ts: float = field(kw_only=True)
    tick: float = field(kw_only=True)
    parameter_names: tuple[str, ...] = ()
    parameter_units: tuple[str, ...] = ()
    frozen: tuple[str, ...] = ()
    beam_groups: dict[str, list[int]] = field(default_factory=dict)
    beam_point_names: tuple[str, ...] = ()
    first_trial: int = 0


@dataclass
class TrialRecord:
    """One finished trial, as every sink sees it.

    Attributes
    ----------
    index : int
        Trial index j (0-based, the same numbering everywhere).
    arrays : dict of str -> ndarray
        The trial's arrays, with the keys of the run folder's ``trials/trial_NNN.npz``:
        ``t`` (N,), ``t_fine`` (N F,), ``r``, ``y``, ``e`` (N, 2) at the controller
        samples; ``r_fine``, ``y_fine``, ``e_fine`` (measured, what the sensors report)
        and ``e_fine_true`` (from the noise-free positions) (N F, 2) on the 1024 Hz grid;
        ``u_ff``, ``u_fb``, ``u`` (N, 2); ``currents`` (N, 3); ``sensors_fine`` (N F, 5);
        ``theta``, ``theta_next`` (n_theta,); ``beam_points`` (N, P, 3) when recorded;
        ``aborted``, ``abort_reason``. Rows after an abort are NaN.
    summary : dict
        JSON-friendly: ``trial``, ``rms_ek``, ``rms_et``, ``rms_et_true`` (per axis),
        ``theta`` (name -> value), ``aborted``, ``abort_reason``.
    replayed : bool
        True when a resumed campaign re-sends a trial already on disk.
    """

    index: int
    arrays: dict[str, np.ndarray]
    summary: dict[str, Any]
    replayed: bool = False


@runtime_checkable
class CampaignSink(Protocol):
    """The protocol of a campaign sink (see the module docstring)."""

    def start(self, info: CampaignInfo) -> None:
        """Called once before the first trial."""

    def trial(self, record: TrialRecord) -> None:
        """Called after every trial; keep it cheap (the next trial waits)."""

    def close(self, status: str, reason: str | None) -> str | None:
        """Called once at the end; returns a warning (e.g. a stream not flushed) or None."""


#: The sink registry: each sink registers its factory next to its implementation
#: (``@SINKS.add("name", "summary")``); ``rerun`` is listed before its module (and the
#: Rerun SDK) is imported. Other packages add sinks through the entry-point group
#: ``hil.sinks`` (``name = "pkg.mod:Factory"``, a factory called without arguments; the sink
#: learns the campaign from :meth:`CampaignSink.start`), which ``hil campaign --sink NAME`` builds.
SINKS = Registry("sink", ("hil.sinks.persist", "hil.sinks.callback"), lazy={"rerun": "hil.sinks.rerun"},
                 entry_points="hil.sinks")

#: The sinks a campaign builds itself (from its run folder, ``--rerun`` and its progress bar).
BUILT_IN_SINKS: tuple[str, ...] = ("runfolder", "progress", "rerun")


def plugin_sinks(names: Any) -> list[CampaignSink]:
    """Build the sinks ``names`` (entry points of ``hil.sinks``, factories without arguments), checked.

    Raises
    ------
    ValueError
        A name is not a registered sink, is one a campaign builds itself, or its factory does not
        return a :class:`CampaignSink`.
    """
    out = []
    for name in names:
        if name in BUILT_IN_SINKS:
            raise ValueError(f"sink {name!r} is built by the campaign itself (run folder, --rerun, progress); "
                             f"--sink takes the others: {[n for n in SINKS.names() if n not in BUILT_IN_SINKS]}")
        choice = SINKS.get(name, key="sink")
        sink = choice.factory()
        if not isinstance(sink, CampaignSink):
            raise ValueError(f"sink {name!r} must build a CampaignSink (start, trial, close); got {type(sink).__name__}")
        out.append(sink)
    return out


def make_sink(name: str, *args: Any, **kwargs: Any) -> CampaignSink:
    """Build the registered sink ``name`` (``"runfolder"``, ``"progress"``, ``"rerun"``) with its factory."""
    return SINKS.create(name, *args, **kwargs)
