"""Typed run records: what a campaign's ``summary.json`` and ``trials.jsonl`` hold, versioned.

A run folder's summary is read by the figures, ``hil compare``, the findings, reuse
(``--theta-from``), the sweep's table and figure, the Rerun sink and the CLI's tables. They all
read it through :func:`read_run` (or :func:`run_from_dict`), which returns a :class:`RunRecord`:
the machine the campaign ran (:class:`MachineRecord`: its name, a fingerprint of its
description, its axes with units, inputs, actuators, sensors and rates), the trial layout
(:class:`TrialLayout`: samples per trial, channel counts: the shapes every trial array must
have), the parameters of the fixed structure (with units and, where the machine gives one,
the physical value), and one :class:`TrialEntry` per trial with its RMS values in the
machine's axis order. No reader takes the axis list from the order of a dict's keys, nor
recomputes a unit.

Versions (``"record_version"`` in ``summary.json``):

* ``1`` (implicit: no ``record_version``): the untyped summary of earlier versions. It is
  *migrated* when read: the machine record and the layout are rebuilt from the scenario it
  holds (``scenario.machine``, ``reference.duration``) by loading that machine; if the
  machine cannot be loaded here the summary is refused in one line that says how to rebuild
  it (``hil campaign --resume RUN_DIR`` rewrites it in the current version).
* ``2``: this module's :data:`RECORD_VERSION`.

The arrays of a trial file are checked against :meth:`TrialLayout.expected` before they are
loaded (:func:`hil.campaign.runfolder.RunFolder.read_trial`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

__all__ = ["RECORD_VERSION", "ROUNDOFF_RELATIVE", "Quantity", "MachineRecord", "TrialLayout", "ParameterRecord",
           "TrialEntry", "RunRecord", "RecordError", "machine_record", "layout_from_setup", "run_from_dict",
           "trial_entry", "read_run", "record_header", "parameter_records", "layout_from_scenario", "MAX_SAMPLES", "MAX_POINTS", "same_machine", "roundoff_floor", "format_value", "format_rms", "scaled_unit"]

#: The version of the run records this code writes (1: the untyped summary before it).
RECORD_VERSION: int = 2

#: An axis whose true error stays below this fraction of the largest reference excursion of the
#: machine (over all its axes, in SI units) is at floating-point round-off: double precision
#: resolves 2**-52 (2.2e-16) of a value, and a trial accumulates that over some 1e5-1e6
#: integrator steps. A chosen threshold (about 5e5 ulps of the reference), not a measured one.
ROUNDOFF_RELATIVE: float = 1e-10


class RecordError(ValueError):
    """A run record that cannot be read (names the file, what was expected, how to recover)."""

    def __init__(self, path: Path | str | None, message: str) -> None:
        self.path = None if path is None else Path(path)
        super().__init__(message)


@dataclass(frozen=True)
class Quantity:
    """A named channel with its SI unit (an axis, an input, a parameter)."""

    name: str
    unit: str

    def as_dict(self) -> dict[str, str]:
        return {"name": self.name, "unit": self.unit}


def _quantities(obj: Any, what: str) -> tuple[Quantity, ...]:
    if not isinstance(obj, list) or not all(isinstance(q, dict) and isinstance(q.get("name"), str)
                                            and isinstance(q.get("unit", ""), str) for q in obj):
        raise TypeError(f"{what} must be a list of {{name, unit}} objects; got {obj!r:.80}")
    return tuple(Quantity(q["name"], q.get("unit", "")) for q in obj)


@dataclass(frozen=True)
class MachineRecord:
    """The machine a campaign ran, as its records store it.

    Attributes
    ----------
    name : str
        The machine's name (``machine.toml``'s ``name``).
    source : str
        What the scenario named: a library name or a folder.
    fingerprint : str
        ``sha256:`` of the description's channels, rates, limits and decoupling (two builds with other
        builder parameters, e.g. the H-gantry's ``x_c``, have other fingerprints but the same name and axes).
    axes, inputs : tuple of Quantity
        The decoupled axes (the order of every per-axis array's columns) and inputs, with units.
    actuators, sensors : tuple of str
        The MIMO channels' names (the columns of ``currents`` and ``sensors_fine``).
    tick, control_ts : float
        I/O tick and controller sampling time, s.
    """

    name: str
    source: str
    fingerprint: str
    axes: tuple[Quantity, ...]
    inputs: tuple[Quantity, ...]
    actuators: tuple[str, ...]
    sensors: tuple[str, ...]
    tick: float
    control_ts: float

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(q.name for q in self.axes)

    @property
    def axis_units(self) -> tuple[str, ...]:
        return tuple(q.unit for q in self.axes)

    @property
    def units(self) -> dict[str, str]:
        """Axis name -> unit."""
        return {q.name: q.unit for q in self.axes}

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "source": self.source, "fingerprint": self.fingerprint,
                "axes": [q.as_dict() for q in self.axes], "inputs": [q.as_dict() for q in self.inputs],
                "actuators": list(self.actuators), "sensors": list(self.sensors),
                "tick": self.tick, "control_ts": self.control_ts}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MachineRecord:
        for k in ("tick", "control_ts"):
            if not isinstance(d.get(k), (int, float)) or not d[k] > 0:
                raise TypeError(f"machine.{k} must be a positive number of seconds; got {d.get(k)!r}")
        names = [d.get(k) for k in ("name", "source", "fingerprint")]
        if not all(isinstance(v, str) for v in names):
            raise TypeError(f"machine.name, .source and .fingerprint must be strings; got {names!r}")
        axes = _quantities(d.get("axes"), "machine.axes")
        if not 1 <= len(axes) or len({q.name for q in axes}) != len(axes):
            raise TypeError(f"machine.axes must name at least one axis, each once; got {[q.name for q in axes]}")
        for k in ("actuators", "sensors"):
            if not isinstance(d.get(k), list) or not all(isinstance(v, str) for v in d[k]):
                raise TypeError(f"machine.{k} must be a list of names; got {d.get(k)!r:.80}")
        return cls(name=d["name"], source=d["source"], fingerprint=d["fingerprint"], axes=axes,
                   inputs=_quantities(d.get("inputs"), "machine.inputs"), actuators=tuple(d["actuators"]),
                   sensors=tuple(d["sensors"]), tick=float(d["tick"]), control_ts=float(d["control_ts"]))


def machine_record(machine: Any, source: str | None = None) -> MachineRecord:
    """The record of a :class:`hil.model.machine.Machine` (``source``: what the scenario named)."""
    desc = {"name": machine.name, "axes": [[c.name, c.unit] for c in machine.axes],
            "inputs": [[c.name, c.unit] for c in machine.inputs],
            "actuators": [[a.name, a.mjcf, a.force_constant] for a in machine.actuators],
            "sensors": [[s.name, s.mjcf, s.component] for s in machine.sensors],
            "tick": machine.tick, "control_ts": machine.control_ts, "stroke": machine.stroke,
            "current_limit": machine.current_limit, "T_u": machine.T_u, "T_y": machine.T_y}
    fp = "sha256:" + hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()
    return MachineRecord(name=machine.name, source=str(source if source is not None else machine.name),
                         fingerprint=fp, axes=tuple(Quantity(c.name, c.unit) for c in machine.axes),
                         inputs=tuple(Quantity(c.name, c.unit) for c in machine.inputs),
                         actuators=machine.actuator_names, sensors=machine.sensor_names,
                         tick=float(machine.tick), control_ts=float(machine.control_ts))


#: The largest number of samples a trial may hold (a guard on the record itself: 2**26 controller samples).
MAX_SAMPLES: int = 1 << 26
#: The most points ``beam_points`` may hold when the layout does not know their number.
MAX_POINTS: int = 4096


@dataclass(frozen=True)
class TrialLayout:
    """The shape of every array of a trial file (``trials/trial_NNN.npz``).

    Attributes
    ----------
    n_samples : int
        Controller samples per trial ``N``.
    n_fine : int
        I/O ticks per trial (``N`` times the ticks per control period).
    n_axes, n_actuators, n_sensors, n_theta : int
        Channel counts (``n_theta``: the learned vector's length: theta, or the lifted learner's signal).
    n_points : int
        Points of ``beam_points`` when a viewer recorded them (0: none recorded).
    reference_peak : tuple of float
        ``max |r|`` per axis over the trial (SI): the scale against which round-off is judged.
    theta_signal : bool or None
        Whether ``theta`` is a signal ``(n_samples, n_axes)`` (a lifted learner's f) rather than a
        parameter vector ``(n_theta,)``; ``None``: not known (either is accepted).
    """

    n_samples: int
    n_fine: int
    n_axes: int
    n_actuators: int
    n_sensors: int
    n_theta: int | None
    n_points: int | None = None
    reference_peak: tuple[float, ...] = ()
    theta_signal: bool | None = None

    @property
    def max_theta(self) -> int:
        """The longest theta a trial file may hold when ``n_theta`` is not known: a lifted learner's
        signal (``n_samples * n_axes``) or 16 entries per pair of axes (four derivative orders, full)."""
        return self.n_theta if self.n_theta is not None else max(self.n_samples * self.n_axes, 16 * self.n_axes ** 2)

    @property
    def theta_shape(self) -> tuple[int | None, ...] | None:
        """``(n_theta,)``, ``(n_samples, n_axes)`` for a signal, or ``None`` when either may be stored."""
        if self.theta_signal:
            return (self.n_samples, self.n_axes)
        if self.theta_signal is None and self.n_theta is None:
            return None
        return (self.n_theta,)

    def expected(self) -> dict[str, tuple[tuple[int | None, ...] | None, str]]:
        """Entry -> (shape, dtype kind): ``f`` float64, ``b`` bool, ``i`` int64, ``U`` a unicode scalar.

        A ``None`` in a shape is a dimension the layout does not know (``n_theta`` or ``n_points``
        of a layout derived from a scenario alone); it is bounded by :attr:`max_theta` and
        :data:`MAX_POINTS`. ``beam_points`` is optional (recorded only for a viewer).
        """
        N, F, m = self.n_samples, self.n_fine, self.n_axes
        f = "f"
        out: dict[str, tuple[tuple[int | None, ...], str]] = {
            "trial": ((), "i"), "aborted": ((), "b"), "abort_reason": ((), "U"),
            "t": ((N,), f), "t_fine": ((F,), f), "theta": (self.theta_shape, f), "theta_next": (self.theta_shape, f),
            "currents": ((N, self.n_actuators), f), "sensors_fine": ((F, self.n_sensors), f),
            "beam_points": ((N, self.n_points, 3), f),
        }
        for k in ("r", "y", "e", "u_ff", "u_fb", "u"):
            out[k] = ((N, m), f)
        for k in ("r_fine", "y_fine", "e_fine", "e_fine_true"):
            out[k] = ((F, m), f)
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"n_samples": self.n_samples, "n_fine": self.n_fine, "n_axes": self.n_axes,
                "n_actuators": self.n_actuators, "n_sensors": self.n_sensors, "n_theta": self.n_theta,
                "n_points": self.n_points, "reference_peak": list(self.reference_peak),
                "theta_signal": self.theta_signal}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrialLayout:
        ints = {}
        for k in ("n_samples", "n_fine", "n_axes", "n_actuators", "n_sensors", "n_theta", "n_points"):
            v = d.get(k)
            if v is None and k in ("n_theta", "n_points"):
                ints[k] = None
                continue
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= MAX_SAMPLES * 64:
                raise TypeError(f"layout.{k} must be an integer in [0, {MAX_SAMPLES * 64}]; got {v!r}")
            ints[k] = v
        if not 1 <= ints["n_samples"] <= MAX_SAMPLES or ints["n_fine"] % ints["n_samples"]:
            raise TypeError(f"layout.n_samples must be in [1, {MAX_SAMPLES}] and divide layout.n_fine; got "
                            f"{ints['n_samples']} and {ints['n_fine']}")
        peak = d.get("reference_peak", [])
        if not isinstance(peak, list) or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in peak):
            raise TypeError(f"layout.reference_peak must be a list of finite numbers; got {peak!r:.80}")
        sig = d.get("theta_signal")
        if sig is not None and not isinstance(sig, bool):
            raise TypeError(f"layout.theta_signal must be true, false or null; got {sig!r}")
        return cls(**ints, reference_peak=tuple(float(v) for v in peak), theta_signal=sig)


def layout_from_setup(setup: Any) -> TrialLayout:
    """The layout of the trials a built campaign (:class:`hil.campaign.setup.Setup`) writes."""
    t, mach = setup.trial, setup.machine
    N = int(t.n_samples)
    per = int(round(t.emulator.Ts / t.emulator.tick))
    names, _ = t.emulator.core.beam_point_groups()
    n_points = len(names)
    r = np.asarray(t.reference(np.arange(N) * t.emulator.Ts), dtype=float).reshape(N, -1)
    peak = tuple(float(np.max(np.abs(r[:, i]))) if r.shape[1] > i else 0.0 for i in range(mach.n_axes))
    return TrialLayout(n_samples=N, n_fine=N * per, n_axes=mach.n_axes, n_actuators=mach.n_actuators,
                       n_sensors=mach.n_sensors, n_theta=int(np.asarray(setup.theta0).size), n_points=n_points,
                       reference_peak=peak, theta_signal=np.asarray(setup.theta0).ndim == 2)


def layout_from_scenario(scenario: Mapping[str, Any]) -> TrialLayout:
    """The layout a scenario's trials must have, without building the campaign.

    The machine is loaded (its channel counts and rates) and the samples follow from the
    reference's duration; ``n_theta`` and ``n_points`` are left unknown (bounded, see
    :meth:`TrialLayout.expected`): they need the structure and the compiled model.
    """
    from hil.campaign.scenario import parse_scenario
    from hil.model.machine import load_machine

    from hil.model.trust import check_machine_code

    sc = parse_scenario(dict(scenario))
    check_machine_code(sc.machine, origin="a run folder's scenario.json")
    mach = load_machine(sc.machine)
    N = int(round(sc.reference.duration / mach.control_ts))
    per = int(round(mach.control_ts / mach.tick))
    if not 1 <= N <= MAX_SAMPLES:
        raise ValueError(f"reference.duration must give 1 to {MAX_SAMPLES} controller samples; got {N}")
    return TrialLayout(n_samples=N, n_fine=N * per, n_axes=mach.n_axes, n_actuators=mach.n_actuators,
                       n_sensors=mach.n_sensors, n_theta=None, n_points=None)


@dataclass(frozen=True)
class ParameterRecord:
    """One learned parameter of the fixed structure: name, unit, and its physical value where the
    machine gives one (the nominal rigid-body model's diagonal entries; ``None`` otherwise)."""

    name: str
    unit: str
    physical: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "unit": self.unit, "physical": self.physical}


def parameter_records(setup: Any) -> list[ParameterRecord]:
    """Theta's entries of a built campaign with units and, where the machine's nominal rigid-body model
    gives one (a non-zero entry of :func:`hil.campaign.setup.nominal_theta`), the physical value; empty for a
    learner of a signal (the lifted learner)."""
    from hil.campaign.setup import nominal_theta

    if setup.learner.reference_specific:
        return []
    st = setup.structure
    try:
        phys = np.asarray(nominal_theta(st, setup.machine), dtype=float)
    except (TypeError, ValueError, KeyError):
        phys = np.zeros(len(st.parameters))
    return [ParameterRecord(p.name, p.unit, float(v) if v != 0 and np.isfinite(v) else None)
            for p, v in zip(st.parameters, phys)]


def record_header(setup: Any, layout: TrialLayout | None = None) -> dict[str, Any]:
    """The typed part of a summary written for a built campaign: ``record_version``, ``machine``,
    ``layout`` (default :func:`layout_from_setup`) and ``parameters``."""
    lay = layout if layout is not None and layout.n_theta is not None else layout_from_setup(setup)
    return {"record_version": RECORD_VERSION,
            "machine": machine_record(setup.machine, setup.scenario.machine).as_dict(),
            "layout": lay.as_dict(), "parameters": [p.as_dict() for p in parameter_records(setup)]}


@dataclass(frozen=True)
class TrialEntry:
    """One trial's line of ``trials.jsonl`` / entry of ``summary.json``.

    ``rms_ek``, ``rms_et``, ``rms_et_true``: per axis in the machine's axis order (``None``: no
    finite sample); ``theta``: the parameters used in the trial, in the structure's order.
    """

    trial: int
    rms_ek: tuple[float | None, ...]
    rms_et: tuple[float | None, ...]
    rms_et_true: tuple[float | None, ...]
    theta: tuple[float, ...]
    aborted: bool
    abort_reason: str | None = None

    def rms(self, view: str) -> tuple[float | None, ...]:
        """``view``: ``"rms_ek"``, ``"rms_et"`` or ``"rms_et_true"``."""
        return getattr(self, view)


def _opt_float(v: Any, what: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise TypeError(f"{what} must be a finite non-negative number or null; got {v!r}")
    return float(v)


def _per_axis(d: Any, axes: Sequence[str], what: str) -> tuple[float | None, ...]:
    if isinstance(d, list):
        if len(d) != len(axes):
            raise TypeError(f"{what} must hold one value per axis {list(axes)}; got {len(d)}")
        return tuple(_opt_float(v, what) for v in d)
    if not isinstance(d, dict):
        raise TypeError(f"{what} must be an object with one value per axis {list(axes)}; got {d!r:.80}")
    missing = [a for a in axes if a not in d]
    if missing:
        raise TypeError(f"{what} lacks axis {', '.join(missing)} (the machine's axes are {', '.join(axes)})")
    return tuple(_opt_float(d[a], f"{what}.{a}") for a in axes)


def _entry_from_dict(t: Any, axes: Sequence[str], names: Sequence[str] | None, j: int) -> tuple[TrialEntry, list]:
    if not isinstance(t, dict):
        raise TypeError(f"trials[{j}] must be an object; got {type(t).__name__}")
    idx = t.get("trial", j)
    if not isinstance(idx, int) or isinstance(idx, bool) or idx < 0:
        raise TypeError(f"trials[{j}].trial must be a non-negative integer; got {idx!r}")
    th = t.get("theta", {})
    if not isinstance(th, dict):
        raise TypeError(f"trials[{j}].theta must be an object name -> value; got {type(th).__name__}")
    keys = list(th) if names is None else list(names)
    vals = []
    for k in keys:
        v = th.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TypeError(f"trials[{j}].theta.{k} must be a finite number; got {v!r}")
        vals.append(float(v))
    reason = t.get("abort_reason")
    entry = TrialEntry(trial=idx, rms_ek=_per_axis(t.get("rms_ek"), axes, f"trials[{j}].rms_ek"),
                       rms_et=_per_axis(t.get("rms_et"), axes, f"trials[{j}].rms_et"),
                       rms_et_true=_per_axis(t.get("rms_et_true", {a: None for a in axes}), axes,
                                             f"trials[{j}].rms_et_true"),
                       theta=tuple(vals), aborted=bool(t.get("aborted", False)),
                       abort_reason=reason if isinstance(reason, str) and reason else None)
    return entry, keys


def _rms(x: np.ndarray | None, axes: Sequence[str]) -> dict[str, float | None]:
    """RMS per axis over the rows without NaN (an aborted trial's samples before the abort)."""
    from sdff.metrics import rms_per_axis

    if x is None:
        return {a: None for a in axes}
    x = np.asarray(x, dtype=float)
    ok = ~np.isnan(x).any(axis=1)
    return rms_per_axis(x[ok], tuple(axes)) if ok.any() else {a: None for a in axes}


def trial_entry(j: int, arrays: Mapping[str, Any], axes: Sequence[str], names: Sequence[str]) -> dict[str, Any]:
    """The JSON line of trial ``j`` from its arrays (RMS over the finite rows, per axis by name)."""
    theta = np.asarray(arrays["theta"], dtype=float)
    return {"trial": int(j),
            "rms_ek": _rms(arrays["e"], axes), "rms_et": _rms(arrays["e_fine"], axes),
            "rms_et_true": _rms(arrays.get("e_fine_true"), axes),
            "theta": {n: float(v) for n, v in zip(names, theta)} if names else {},
            "aborted": bool(arrays["aborted"]), "abort_reason": str(arrays["abort_reason"]) or None,
            "record_version": RECORD_VERSION}


@dataclass(frozen=True)
class RunRecord:
    """A campaign's summary, typed (module docstring).

    Attributes
    ----------
    version : int
        The record version it was written in (1: migrated from the untyped summary).
    path : Path or None
        The ``summary.json`` it was read from.
    status, stop_reason : str, str or None
    machine : MachineRecord
    layout : TrialLayout
    parameters : tuple of ParameterRecord
        Theta's entries (empty for a lifted learner, which learns a signal).
    trials : tuple of TrialEntry
    scenario : dict
        The resolved scenario.
    raw : dict
        The summary as stored (learner, convergence, feedback, timing, figures ...).
    """

    version: int
    path: Path | None
    status: str
    stop_reason: str | None
    machine: MachineRecord
    layout: TrialLayout
    parameters: tuple[ParameterRecord, ...]
    trials: tuple[TrialEntry, ...]
    scenario: dict[str, Any] = field(repr=False)
    raw: dict[str, Any] = field(repr=False)

    @property
    def axes(self) -> tuple[str, ...]:
        return self.machine.axis_names

    @property
    def units(self) -> dict[str, str]:
        return self.machine.units

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def parameter_units(self) -> dict[str, str]:
        return {p.name: p.unit for p in self.parameters}

    def rms(self, view: str) -> np.ndarray:
        """``(n_trials, n_axes)`` RMS of ``view`` (``rms_ek``, ``rms_et``, ``rms_et_true``); NaN where none."""
        return np.array([[np.nan if v is None else v for v in t.rms(view)] for t in self.trials],
                        dtype=float).reshape(len(self.trials), len(self.axes))

    def theta(self) -> np.ndarray:
        """``(n_trials, n_theta)``: the parameters used in each trial."""
        return np.array([t.theta for t in self.trials], dtype=float).reshape(len(self.trials), len(self.parameters))

    @property
    def aborted(self) -> np.ndarray:
        return np.array([t.aborted for t in self.trials], dtype=bool)

    def last_completed(self) -> TrialEntry | None:
        good = [t for t in self.trials if not t.aborted]
        return good[-1] if good else None

    def roundoff_floor(self) -> float:
        """The error below which an axis is at round-off (:func:`roundoff_floor`)."""
        return roundoff_floor(self.layout.reference_peak)


def roundoff_floor(reference_peak: Iterable[float]) -> float:
    """:data:`ROUNDOFF_RELATIVE` times the largest reference excursion (0 when nothing moves)."""
    peaks = [abs(float(v)) for v in reference_peak if math.isfinite(v)]
    return ROUNDOFF_RELATIVE * max(peaks, default=0.0)


def _recover(path: Path | None) -> str:
    run = path.parent if path is not None else "RUN_DIR"
    return f"delete it and run hil campaign --resume {run} to rebuild it from the trial files"


def _migrate(d: dict[str, Any], path: Path | None) -> tuple[MachineRecord, TrialLayout, list[ParameterRecord]]:
    """Machine, layout and parameters of a version-1 summary, rebuilt from its scenario."""
    from hil.model.machine import MachineError, load_machine

    if "scenario" not in d:
        raise KeyError("'scenario' (the campaign's resolved scenario)")
    sc = d.get("scenario")
    if not isinstance(sc, dict):
        raise TypeError("scenario must be an object (the campaign's resolved scenario)")
    source = sc.get("machine") or "flexible_beam"
    params = sc.get("plant") or None
    try:
        from hil.model.trust import check_machine_code

        check_machine_code(source, origin=f"{path or 'summary.json'} (a record of version 1)")
        try:
            mach = load_machine(source, params if not _is_beam(source) else None)
        except (TypeError, ValueError):
            mach = load_machine(source)
    except (MachineError, OSError, TypeError, ValueError) as exc:
        where = path if path is not None else "summary.json"
        raise RecordError(path, f"{where} (record version 1, before typed records) names machine {source!r}, which "
                                f"must be loadable to read it; loading it failed ({exc}): restore that machine "
                                f"folder, or run hil campaign --resume {path.parent if path else 'RUN_DIR'} "
                                "where it loads (the summary is rewritten in version "
                                f"{RECORD_VERSION})") from None
    ref = sc.get("reference") or {}
    base = layout_from_scenario(sc)
    trials = d.get("trials") or []
    th = trials[0].get("theta") if trials and isinstance(trials[0], dict) else None
    units = d.get("units") if isinstance(d.get("units"), dict) else {}
    names = list(th) if isinstance(th, dict) else list(units)
    peak = [abs(float(ref.get("distance", 0.0)))] + [abs(float(ref.get("rz_distance", 0.0)))] + [0.0] * mach.n_axes
    layout = TrialLayout(n_samples=base.n_samples, n_fine=base.n_fine, n_axes=base.n_axes,
                         n_actuators=base.n_actuators, n_sensors=base.n_sensors,
                         n_theta=len(names) if names else None, n_points=None,
                         reference_peak=tuple(peak[:mach.n_axes]), theta_signal=False if names else None)
    return (machine_record(mach, str(source)), layout,
            [ParameterRecord(n, str(units.get(n, ""))) for n in names])


def _is_beam(source: Any) -> bool:
    return source in (None, "flexible_beam")


def run_from_dict(d: Any, path: Path | str | None = None) -> RunRecord:
    """A :class:`RunRecord` from a summary's JSON object (version 1 migrated, module docstring).

    Raises
    ------
    RecordError
        One line naming the file, what is wrong and how to recover.
    """
    path = None if path is None else Path(path)
    where = str(path) if path is not None else "summary.json"
    if not isinstance(d, dict):
        raise RecordError(path, f"{where} must be a JSON object; got {type(d).__name__}: {_recover(path)}")
    version = d.get("record_version", 1)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise RecordError(path, f"{where} must have an integer record_version >= 1; got {version!r}: "
                                f"{_recover(path)}")
    if version > RECORD_VERSION:
        raise RecordError(path, f"{where} is record version {version}; this sdff-hil reads versions 1 to "
                                f"{RECORD_VERSION}: upgrade sdff-hil to read it")
    try:
        if not isinstance(d.get("scenario"), dict):  # compare, the labels and the migration read it
            raise KeyError("'scenario' (the campaign's resolved scenario, an object)")
        if version == 1:
            mach, layout, params = _migrate(d, path)
        else:
            mach = MachineRecord.from_dict(_obj(d, "machine"))
            layout = TrialLayout.from_dict(_obj(d, "layout"))
            plist = d.get("parameters")
            if not isinstance(plist, list):
                raise TypeError("parameters must be a list of {name, unit, physical}")
            params = [ParameterRecord(str(p["name"]), str(p.get("unit", "")),
                                      _finite_or_none(p.get("physical"), f"parameters.{p['name']}.physical"))
                      for p in plist]
            if layout.n_axes != len(mach.axes):
                raise TypeError(f"layout.n_axes ({layout.n_axes}) must equal the machine's {len(mach.axes)} axes")
        status = d.get("status")
        trials = d.get("trials")
        if not isinstance(status, str) or not isinstance(trials, list):
            raise TypeError(f"status (str) and trials (list) are required; got status={status!r}, trials of type "
                            f"{type(trials).__name__}")
        names = [p.name for p in params] if version > 1 else None
        entries = []
        for j, t in enumerate(trials):
            e, keys = _entry_from_dict(t, mach.axis_names, names, j)
            if names is None:
                names = keys
            entries.append(e)
        if version == 1 and names is not None and [p.name for p in params] != names:
            params = [ParameterRecord(n, "") for n in names]
        stop = d.get("stop_reason")
        return RunRecord(version=version, path=path, status=status, stop_reason=stop if isinstance(stop, str) else None,
                         machine=mach, layout=layout, parameters=tuple(params), trials=tuple(entries),
                         scenario=d.get("scenario") if isinstance(d.get("scenario"), dict) else {}, raw=d)
    except RecordError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        what = f"lacks {exc.args[0]}" if isinstance(exc, KeyError) and exc.args else f"is malformed ({exc})"
        raise RecordError(path, f"{where} must hold a run record of version {version}; it {what}: "
                                f"{_recover(path)}") from None


def _obj(d: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    v = d.get(key)
    if not isinstance(v, dict):
        raise TypeError(f"{key} must be an object; got {type(v).__name__}")
    return v


def _finite_or_none(v: Any, what: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TypeError(f"{what} must be a finite number or null; got {v!r}")
    return float(v)


def read_run(run_dir: str | Path) -> RunRecord:
    """The typed summary of a run folder (``RUN_DIR/summary.json``).

    Raises
    ------
    FileNotFoundError
        No ``summary.json``.
    RecordError
        Unreadable or malformed (one line naming the file, how to recover).
    """
    from hil.campaign.runfolder import RunFolder, RunFolderCorrupt

    rf = RunFolder(run_dir)
    try:
        d = rf.read_summary()
    except RunFolderCorrupt as exc:
        raise RecordError(exc.path, str(exc)) from None
    return run_from_dict(d, rf.summary_path)


def same_machine(runs: Sequence[RunRecord]) -> str | None:
    """``None`` if the runs are of one machine (same name and axes), else one line saying which differ."""
    if not runs:
        return None
    first = runs[0]
    for r in runs[1:]:
        if r.machine.name != first.machine.name or r.axes != first.axes or r.machine.units != first.machine.units:
            def desc(x: RunRecord) -> str:
                where = x.path.parent if x.path is not None else "?"
                return f"{where} is machine {x.machine.name!r} (axes {', '.join(x.axes)})"
            return f"runs to compare must be of one machine; {desc(first)}, {desc(r)}"
    return None


_PREFIXES = ((1e-15, "f"), (1e-12, "p"), (1e-9, "n"), (1e-6, "µ"), (1e-3, "m"), (1.0, ""))


def scaled_unit(unit: str, peak: float) -> tuple[float, str]:
    """A display scale and unit for values of ``unit`` up to ``peak``: ``(1e6, "µm")`` for 3e-6 m.

    Only the base units ``m`` and ``rad`` are prefixed (``N``, ``A``... and compound units keep
    their SI unit, scale 1).
    """
    if unit not in ("m", "rad") or not (math.isfinite(peak) and peak > 0):
        return 1.0, unit
    for f, p in _PREFIXES:
        if peak < 1000 * f:
            return 1.0 / f, p + unit
    return 1.0, unit


def format_value(v: float) -> str:
    """A parameter value for a label: ``0.025`` not ``0.024999999999999994`` (6 significant digits)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, int):
        return str(v)
    return f"{v:.6g}"


def format_rms(v: float | None, unit: str) -> str:
    """``"1.234e-06 m"`` (``"-"`` for no value)."""
    return "-" if v is None else f"{v:.4e} {unit}".rstrip()
