"""A conformance check of the plant port contract (:mod:`hil.loop.ports`), for a transport's author.

:func:`check_port` drives a port through short trials from rest and checks every rule the
one trial loop (:func:`hil.loop.trial.run_trial`) relies on, in the manner of Gymnasium's
``gymnasium/utils/env_checker.py:check_env`` (each check names the method, the rule, what
was expected and what came) and of dm_control's ``suite/suite_test.py`` (every environment
through the same checks). It raises :class:`PortConformanceError` at the first rule broken.

The checks, in order (``F`` the machine's ticks per controller sample, ``C = 2 F``):

1. **contract**: the port is a :class:`~hil.loop.ports.PlantPort` (it has ``machine``,
   ``start``, ``hold``, ``record``, ``describe``, ``points``, ``close``) and ``machine`` is a
   :class:`~hil.model.machine.Machine`;
2. **start**: ``start(0, capacity=C)`` returns ``(reading, fault)``: a list of
   ``n_sensors`` finite floats and ``None`` (a machine at rest does not trip);
3. **hold**: ``hold(zeros, F)`` then ``hold(zeros, F)`` each return a list of ``n_sensors``
   finite floats and ``None``; a list of the wrong length is refused by the caller, so
   ``currents`` of ``n_actuators`` floats are always given;
4. **record**: ``record()`` is a :class:`~hil.loop.ports.PortRecord` with ``measured`` of
   shape ``(C + 1, n_sensors)``, ``applied`` of shape ``(C + 1, n_actuators)`` and ``raw``
   ``None`` or the shape of ``measured``; row 0 is the reading ``start`` returned, row
   ``F`` and row ``2 F`` the readings the holds returned; rows ``0 .. C`` of ``measured``
   are finite; the applied currents of ticks ``0 .. C - 1`` are finite and within the
   machine's current limit (zero commanded: zero applied, up to the amplifier's own
   effects);
5. **zero-order hold**: a second trial from rest with the same ``trial_index`` and one
   ``hold(c, 1)`` per tick gives the record of a trial with ``hold(c, F)`` per period, bit
   for bit (``c`` a small current on every actuator, ``small`` x the current limit): a hold
   of ``n`` ticks is ``n`` ticks of the same command;
6. **from rest**: a third trial repeats the second one bit for bit (``start`` resets the
   machine and its noise stream; ``deterministic=False`` skips 5 and 6 for a port that
   cannot repeat a trial, e.g. a real-time served plant);
7. **describe**: a ``dict`` that :func:`json.dumps` accepts;
8. **points**: an array of shape ``(P, 3)``, finite, or :class:`NotImplementedError`.

``close()`` is not called: the caller owns the port.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from hil.loop.ports import PlantPort, PortRecord

__all__ = ["check_port", "PortConformanceError"]


class PortConformanceError(AssertionError):
    """A port that breaks a rule of the plant port contract (the message names the rule)."""


def _fail(rule: str, message: str) -> PortConformanceError:
    return PortConformanceError(f"check_port [{rule}]: {message}")


def _reading(rule: str, call: str, out: Any, n_sensors: int) -> list[float]:
    if not (isinstance(out, tuple) and len(out) == 2):
        raise _fail(rule, f"{call} must return a tuple (reading, fault); got {type(out).__name__} {out!r:.80}")
    reading, fault = out
    if not isinstance(reading, list):
        raise _fail(rule, f"{call} must return the reading as a list (the loop's controller indexes it); "
                          f"got {type(reading).__name__}")
    if len(reading) != n_sensors:
        raise _fail(rule, f"{call} must return a reading of {n_sensors} values (one per sensor of the machine); "
                          f"got {len(reading)}")
    if not all(isinstance(x, float) and math.isfinite(x) for x in reading):
        raise _fail(rule, f"{call} must return finite floats; got {reading}")
    if fault is not None:
        raise _fail(rule, f"{call} must not fault for a machine at rest with zero or small currents; got {fault!r}")
    return reading


def _record(rule: str, port: Any, C: int, m: Any) -> PortRecord:
    rec = port.record()
    if not isinstance(rec, PortRecord):
        raise _fail(rule, f"record() must return a PortRecord; got {type(rec).__name__}")
    for name, arr, width in (("measured", rec.measured, m.n_sensors), ("applied", rec.applied, m.n_actuators)):
        if not isinstance(arr, np.ndarray) or arr.shape != (C + 1, width):
            raise _fail(rule, f"record().{name} must be an array of shape {(C + 1, width)} (ticks 0..capacity, one "
                              f"column per {'sensor' if name == 'measured' else 'actuator'}); got "
                              f"{getattr(arr, 'shape', type(arr).__name__)}")
    if rec.raw is not None and (not isinstance(rec.raw, np.ndarray) or rec.raw.shape != rec.measured.shape):
        raise _fail(rule, f"record().raw must be None or an array of the shape of measured {rec.measured.shape}; "
                          f"got {getattr(rec.raw, 'shape', type(rec.raw).__name__)}")
    return rec


def _trial(port: Any, m: Any, C: int, currents: list[float], n: int, trial_index: int) -> PortRecord:
    port.start(trial_index, capacity=C)
    for _ in range(C // n):
        port.hold(list(currents), n)
    rec = port.record()
    return PortRecord(np.array(rec.measured, copy=True), None if rec.raw is None else np.array(rec.raw, copy=True),
                      np.array(rec.applied, copy=True))


def _same(rule: str, a: PortRecord, b: PortRecord, what: str) -> None:
    for name in ("measured", "applied", "raw"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None and y is None:
            continue
        if x is None or y is None or not np.array_equal(x, y, equal_nan=True):
            diff = "" if x is None or y is None else (
                f" (first difference at tick {int(np.argwhere(~((x == y) | (np.isnan(x) & np.isnan(y))))[0][0])})")
            raise _fail(rule, f"{what}: record().{name} must be equal bit for bit{diff}")


def check_port(port: Any, *, deterministic: bool = True, trial_index: int = 0, small: float = 0.01) -> None:
    """Check ``port`` against the plant port contract (module docstring); raise at the first rule broken.

    Parameters
    ----------
    port : PlantPort
        The port to check; left open (the caller closes it).
    deterministic : bool
        Whether the port repeats a trial bit for bit (lockstep, in process, an FMU); False
        skips the zero-order-hold and from-rest checks (5, 6).
    trial_index : int
        The trial (noise stream) the checks run.
    small : float
        The test current as a fraction of the machine's current limit (0 < small <= 0.1):
        small enough that no machine leaves its stroke in two controller periods.

    Raises
    ------
    PortConformanceError
        An :class:`AssertionError` whose message names the rule, the method, the
        expectation and what the port returned.
    """
    from hil.model.machine import Machine

    if not 0 < small <= 0.1:
        raise ValueError(f"small must be in (0, 0.1]; got small={small!r}")
    missing = [a for a in ("machine", "start", "hold", "record", "describe", "points", "close")
               if not hasattr(port, a)]
    if missing or not isinstance(port, PlantPort):
        raise _fail("contract", f"the port must offer machine, start, hold, record, describe, points and close "
                                f"(hil.loop.ports.PlantPort); {type(port).__name__} lacks {missing}")
    m = port.machine
    if not isinstance(m, Machine):
        raise _fail("contract", f"port.machine must be a hil.model.machine.Machine; got {type(m).__name__}")
    F = m.ticks_per_sample
    C = 2 * F
    zeros = [0.0] * m.n_actuators
    r0 = _reading("start", f"start({trial_index}, capacity={C})", port.start(trial_index, capacity=C), m.n_sensors)
    r1 = _reading("hold", f"hold(zeros, {F})", port.hold(list(zeros), F), m.n_sensors)
    r2 = _reading("hold", f"the second hold(zeros, {F})", port.hold(list(zeros), F), m.n_sensors)
    rec = _record("record", port, C, m)
    for k, r in ((0, r0), (F, r1), (C, r2)):
        if not np.array_equal(rec.measured[k], np.asarray(r)):
            raise _fail("record", f"record().measured[{k}] must be the reading returned for tick {k} {r}; got "
                                  f"{rec.measured[k].tolist()}")
    if not np.isfinite(rec.measured).all():
        raise _fail("record", f"record().measured must be finite on ticks 0..{C} (all reached); got NaN or inf at "
                              f"ticks {np.flatnonzero(~np.isfinite(rec.measured).all(axis=1)).tolist()}")
    app = rec.applied[:C]
    lim = float(m.current_limit)
    if not np.isfinite(app).all() or (np.abs(app) > lim * (1 + 1e-12)).any():
        raise _fail("record", f"record().applied must be finite and within +-{lim} A on ticks 0..{C - 1}; got "
                              f"{app.tolist()}")
    if np.abs(app).max(initial=0.0) > 1e-3 * lim:
        raise _fail("record", f"record().applied must be (about) zero where zero was commanded; got max "
                              f"|applied| {np.abs(app).max()} A")
    if deterministic:
        c = [small * lim] * m.n_actuators
        per_period = _trial(port, m, C, c, F, trial_index)
        per_tick = _trial(port, m, C, c, 1, trial_index)
        _same("zero-order hold", per_tick, per_period,
              f"a trial of hold(c, 1) per tick vs one of hold(c, {F}) per period (c = {c[0]!r} A on every actuator)")
        again = _trial(port, m, C, c, F, trial_index)
        _same("from rest", again, per_period, f"trial {trial_index} started again from rest")
    desc = port.describe()
    if not isinstance(desc, dict):
        raise _fail("describe", f"describe() must return a dict; got {type(desc).__name__}")
    try:
        json.dumps(desc)
    except (TypeError, ValueError) as exc:
        raise _fail("describe", f"describe() must be JSON-friendly; json.dumps says {exc}") from None
    try:
        pts = port.points()
    except NotImplementedError:
        return
    if not isinstance(pts, np.ndarray) or pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
        raise _fail("points", f"points() must be a finite array of shape (P, 3) or raise NotImplementedError; got "
                              f"{getattr(pts, 'shape', type(pts).__name__)}")
