"""Campaign scenarios: defaults, TOML scenario files, command-line overrides, validation.

A scenario file is TOML with top-level keys and four tables::

    trials = 20
    structure = "full"            # "diagonal" (57) or "full" (58)
    differentiator = "multirate"  # "multirate" (23) or "backward" (6)
    initial = "zero"              # initial theta: "zero" or "model" (nominal rigid body)
    learner = "basis"             # "basis" (theta, eq. 44) or "lifted" (free signal f[k])
    seed = 0                      # sensor-noise seed (trial j uses [seed, j])

    [weights]                     # criterion (39)
    W_e = 1.0                     # > 0: scalar or [w_y, w_rz]
    W_ff = 0.0                    # >= 0
    W_dff = 0.0                   # >= 0

    [reference]                   # 4th-order y profile, R_z = 0 (SI units)
    distance = 1e-3
    v_max = 1.5e-3
    a_max = 1e-2
    j_max = 0.1
    s_max = 2.0
    t_start = 0.25
    duration = 2.0                # trial length in s
    order = 4                     # profile order 1..4 (bounds above it are not used)
    rz_distance = 0.0             # rad: an R_z move with y's timing (0: R_z = 0)

    [sensor]
    quantization = 1e-6           # m, 0 = off
    noise = 0.0                   # m (standard deviation)
    delay_ticks = 0

    profile = "ideal"             # realism profile: "ideal" or "experiment" (a top-level key)
    [effects]                     # switch single effects of the profile on / off
    floor = false                 # names: hil.plant.effects.EFFECT_NAMES
    [plant]                       # the machine's physics; empty = the nominal machine
    coil_mass = [0.0115, 0.0140, 0.0120]   # kg, u1..u3, each in [0, 0.05]
    suspension_stiffness_y = 70.0          # N/m, [7, 700]
    suspension_stiffness_rz = 4.0          # N m/rad, [0.4, 40]
    suspension_damping_y = 0.15            # N s/m, [0, 1.5]
    suspension_damping_rz = 5e-3           # N m s/rad, [0, 0.05]
    suspension_x_offset = 4e-3             # m, [-0.02, 0.02]: suspension (and so centre-of-mass) offset
    youngs_modulus = 210e9                 # Pa, [5e10, 4e11]
    kelvin_voigt_time = 8e-5               # s, [0, 1e-3]: beam (structural) damping

The ``[plant]`` keys are fields of :class:`hil.model.beam.BeamParameters`; only the keys given
are stored in the resolved scenario (an empty table is the nominal machine, built from
the committed model files).

Unknown keys and out-of-range values raise :class:`ScenarioError` naming the key; the
command line overrides the file, which overrides the defaults (the paper's section 6.2).

Bounds that are not the physics' but the computer's:

* a scenario file must be a regular file of at most :data:`MAX_SCENARIO_BYTES` (1 MiB) of
  UTF-8 TOML, nested at most a few levels;
* ``reference.duration`` is at most :data:`hil.model.conditions.MAX_TRIAL_DURATION` (600 s: a trial
  asks for about 1 MB of memory per second) and must cover the motion;
* every non-zero weight lies in [:data:`MIN_WEIGHT`, :data:`MAX_WEIGHT`] = [1e-20, 1e20]: the
  criterion (39) depends only on the ratios of the weights, and beyond that range the
  weighted Gram matrices of the learning law (entries near 1e-8 for W_e = 1) overflow or
  underflow float64 and the eigenvalue / SVD checks of (48)-(52) fail.
"""

from __future__ import annotations

import copy
import math
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from sdff.registry import names as _registered

from sdff.cli.usererrors import short_repr as _r

from hil.model.conditions import CONTROL_TS, MAX_TRIAL_DURATION, MOTION_START, REFERENCE_BOUNDS, TRIAL_DURATION, TRIALS

__all__ = ["ScenarioError", "DEFAULT_SCENARIO", "PLANT_RANGES", "MAX_SCENARIO_BYTES", "MIN_WEIGHT", "MAX_WEIGHT",
           "load_scenario", "resolve_scenario", "validate_scenario"]

#: Largest scenario file read, bytes (a scenario is a few hundred bytes).
MAX_SCENARIO_BYTES: int = 1 << 20
#: Smallest and largest non-zero weight (see the module docstring for why).
MIN_WEIGHT: float = 1e-20
MAX_WEIGHT: float = 1e20
#: Largest reference bound (v_max, a_max, j_max, s_max), SI.
MAX_REFERENCE_BOUND: float = 1e6
_WEIGHT_WHY = ("the criterion depends only on the ratios of the weights, and beyond this range the "
               "learning matrices overflow or underflow float64")


class ScenarioError(ValueError):
    """A scenario key is unknown or its value is out of range.

    Parameters
    ----------
    message : str
        The key, the expectation and the value received.
    key : str, optional
        The dotted key at fault (e.g. ``"reference.duration"``), for a caller that maps keys
        to its own option names.
    """

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


DEFAULT_SCENARIO: dict[str, Any] = {
    "trials": TRIALS,
    "structure": "full",
    "differentiator": "multirate",
    "initial": "zero",
    "learner": "basis",
    "seed": 0,
    "weights": {"W_e": 1.0, "W_ff": 0.0, "W_dff": 0.0},
    "reference": {**REFERENCE_BOUNDS, "t_start": MOTION_START, "duration": TRIAL_DURATION, "order": 4,
                  "rz_distance": 0.0},
    "sensor": {"quantization": 1e-6, "noise": 0.0, "delay_ticks": 0},
    "profile": "ideal",
    "effects": {},
    "plant": {},
    "machine": "flexible_beam",
}

#: The ``[plant]`` keys (fields of :class:`hil.model.beam.BeamParameters`): (low, high, length),
#: length 0 for a scalar; the ranges are physically sensible bounds around the nominal machine.
PLANT_RANGES: dict[str, tuple[float, float, int]] = {
    "coil_mass": (0.0, 0.05, 3),
    "suspension_stiffness_y": (7.0, 700.0, 0),
    "suspension_stiffness_rz": (0.4, 40.0, 0),
    "suspension_damping_y": (0.0, 1.5, 0),
    "suspension_damping_rz": (0.0, 0.05, 0),
    "suspension_x_offset": (-0.02, 0.02, 0),
    "youngs_modulus": (5e10, 4e11, 0),
    "kelvin_voigt_time": (0.0, 1e-3, 0),
}

_PROFILES = ("ideal", "experiment")  # hil.plant.effects.PROFILES (not imported: keeps scenario light)
_EFFECTS = ("delay", "amplifier", "dac", "sensor_noise", "floor", "force_constant", "mismatch", "coupling")

#: Keys whose values are registered choices (:mod:`sdff.registry`, campaign-capable only).
_CHOICES = {key: tuple(_registered(key, campaign=True))
            for key in ("structure", "differentiator", "initial", "learner")}


def _num(key: str, v: Any, *, lo: float, lo_open: bool = False, hi: float = math.inf, why: str = "",
         err_key: str | None = None) -> float:
    ek = err_key or key
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{key} must be a number; got {key}={_r(v)}", ek)
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float64
        x = math.inf
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi
    if not ok:
        rng = f"{'>' if lo_open else '>='} {lo:g}" + (f" and <= {hi:g}" if math.isfinite(hi) else "")
        raise ScenarioError(f"{key} must be a finite number {rng}{f' ({why})' if why else ''}; "
                            f"got {key}={_r(v)}", ek)
    return x


def _int(key: str, v: Any, *, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(f"{key} must be an integer; got {key}={_r(v)}", key)
    if not lo <= v <= hi:
        raise ScenarioError(f"{key} must be an integer in [{lo}, {hi}]; got {key}={_r(v)}", key)
    return int(v)


def _weight1(key: str, v: Any, *, positive: bool, err_key: str) -> float:
    x = _num(key, v, lo=0.0, lo_open=positive, err_key=err_key)
    if x != 0.0 and not MIN_WEIGHT <= x <= MAX_WEIGHT:
        zero = "" if positive else "0 or "
        raise ScenarioError(f"{key} must be {zero}between {MIN_WEIGHT:g} and {MAX_WEIGHT:g} ({_WEIGHT_WHY}); "
                            f"got {key}={_r(v)}", err_key)
    return x


def _weight(key: str, v: Any, *, positive: bool) -> float | list[float]:
    if isinstance(v, list):
        if len(v) != 2:
            raise ScenarioError(f"{key} must be a scalar or a list of 2 (y, rz); got {key}={_r(v)}", key)
        return [_weight1(f"{key}[{i}]", x, positive=positive, err_key=key) for i, x in enumerate(v)]
    return _weight1(key, v, positive=positive, err_key=key)


def _check_motion_fits(ref: dict[str, float]) -> None:
    """The profile of ``ref`` (its ``order``) must be computable and end within the trial."""
    from sdff.trajectory import plan_point_to_point  # lazy: scipy

    order = int(ref.get("order", 4))
    bounds = {k: ref[k] for k in ("v_max", "a_max", "j_max", "s_max")[:order]}
    try:
        t_end = float(plan_point_to_point(ref["distance"], order, t_start=ref["t_start"], **bounds).t_end)
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        raise ScenarioError(f"reference bounds must give a computable order-{order} profile; got "
                            f"{', '.join(f'reference.{k}={v!r}' for k, v in bounds.items())} "
                            f"({type(exc).__name__}: {exc})", "reference") from None
    n = int(round(ref["duration"] / CONTROL_TS))
    if not (math.isfinite(t_end) and t_end <= n * CONTROL_TS):
        raise ScenarioError(
            f"reference.duration must cover the motion, which ends at {t_end:.4g} s (t_start "
            f"{ref['t_start']:g} s + the profile); got reference.duration={ref['duration']!r}"
            + ("" if t_end <= MAX_TRIAL_DURATION else
               f" (and a trial is at most {MAX_TRIAL_DURATION:g} s: raise v_max/a_max/j_max/s_max)"),
            "reference.duration")


def _as_list(v: float | list[float]) -> list[float]:
    return list(v) if isinstance(v, list) else [v]


def validate_scenario(sc: dict[str, Any]) -> dict[str, Any]:
    """Check every key and value of a full scenario; return a normalised copy."""
    out = copy.deepcopy(DEFAULT_SCENARIO)
    mach = _machine_defaults(out, sc.get("machine"))
    for key, val in sc.items():
        if key not in DEFAULT_SCENARIO:
            raise ScenarioError(f"unknown scenario key {_r(key)}; expected one of {sorted(DEFAULT_SCENARIO)}",
                                str(key)[:80])
        default = DEFAULT_SCENARIO[key]
        if isinstance(default, dict):
            if not isinstance(val, dict):
                raise ScenarioError(f"{key} must be a table; got {key}={_r(val)}", key)
            for sub in val:
                if key == "effects":
                    if sub not in _EFFECTS:
                        raise ScenarioError(f"unknown scenario key 'effects.{str(sub)[:80]}'; expected one of "
                                            f"{sorted(f'effects.{s}' for s in _EFFECTS)}", f"effects.{str(sub)[:80]}")
                    if not isinstance(val[sub], bool):
                        raise ScenarioError(f"effects.{sub} must be true or false; got effects.{sub}={_r(val[sub])}",
                                            f"effects.{sub}")
                elif (key != "plant" or mach is None) and sub not in (PLANT_RANGES if key == "plant" else default):
                    raise ScenarioError(f"unknown scenario key '{key}.{str(sub)[:80]}'; expected one of "
                                        f"{sorted(f'{key}.{s}' for s in (PLANT_RANGES if key == 'plant' else default))}", f"{key}.{str(sub)[:80]}")
            out[key].update(val)
        else:
            out[key] = val
    out["trials"] = _int("trials", out["trials"], lo=1, hi=10_000)
    out["seed"] = _int("seed", out["seed"], lo=0, hi=2**32 - 1)
    if out["profile"] not in _PROFILES:
        raise ScenarioError(f"profile must be one of {list(_PROFILES)}; got profile={out['profile']!r}")
    for key, choices in _CHOICES.items():
        if out[key] not in choices:
            raise ScenarioError(f"{key} must be one of {list(choices)}; got {key}={_r(out[key])}", key)
    w = out["weights"]
    w["W_e"] = _weight("weights.W_e", w["W_e"], positive=True)
    w["W_ff"] = _weight("weights.W_ff", w["W_ff"], positive=False)
    w["W_dff"] = _weight("weights.W_dff", w["W_dff"], positive=False)
    if out["learner"] == "lifted" and not (any(_as_list(w["W_ff"])) or any(_as_list(w["W_dff"]))):
        raise ScenarioError("learner = 'lifted' needs weights.W_ff > 0 or weights.W_dff > 0 (e.g. W_dff = 1e-6): "
                            "with both zero the lifted problem is singular at the ZOH zero z = -1; "
                            f"got W_ff={w['W_ff']!r}, W_dff={w['W_dff']!r}")
    ref = out["reference"]
    travel = 1e-3 if mach is None else mach.stroke  # the beam's +-1 mm; any other machine's stroke
    ref["distance"] = _num("reference.distance", ref["distance"], lo=-travel, hi=travel)
    for k in ("v_max", "a_max", "j_max", "s_max"):
        ref[k] = _num(f"reference.{k}", ref[k], lo=0.0, lo_open=True, hi=MAX_REFERENCE_BOUND)
    ref["duration"] = _num("reference.duration", ref["duration"], lo=0.0, lo_open=True, hi=MAX_TRIAL_DURATION,
                           why="the longest trial; about 1 MB of memory per second of trial")
    ref["t_start"] = _num("reference.t_start", ref["t_start"], lo=0.0, hi=MAX_TRIAL_DURATION)
    ref["order"] = _int("reference.order", ref["order"], lo=1, hi=4)
    ref["rz_distance"] = _num("reference.rz_distance", ref["rz_distance"], lo=-1e-3, hi=1e-3)
    sen = out["sensor"]
    sen["quantization"] = _num("sensor.quantization", sen["quantization"], lo=0.0, hi=1e-4)
    sen["noise"] = _num("sensor.noise", sen["noise"], lo=0.0, hi=1e-4)
    sen["delay_ticks"] = _int("sensor.delay_ticks", sen["delay_ticks"], lo=0, hi=1024)
    out["plant"] = _plant(out["plant"]) if mach is None else _machine_plant(mach, out["plant"])
    out["machine"] = _machine(out["machine"], out["plant"])
    _check_motion_fits(ref)
    return out


def _machine(value: Any, plant: dict[str, Any]) -> str:
    """The ``machine`` key: a machine of the library or a machine folder (:func:`hil.model.machine.load_machine`)."""
    from hil.model.machine import MachineError, load_machine

    if not isinstance(value, str) or not value:
        raise ScenarioError(f"machine must be a machine name or folder (a string); got machine={_r(value)}", "machine")
    try:
        mach = load_machine(value)
    except MachineError as exc:
        raise ScenarioError(str(exc), "machine") from None
    if plant and mach.params is None and not mach.builder:
        raise ScenarioError(f"[plant] overrides are parameters of the flexible beam; machine {mach.name!r} takes "
                            f"none (got plant keys {sorted(plant)})", "plant")
    return value


def _machine_defaults(out: dict[str, Any], machine: Any) -> Any:
    """A machine other than the beam: its default trial (``[reference]`` of its ``machine.toml``) and
    its sensors' resolution replace the beam's defaults in ``out``; returns the Machine (None: the beam)."""
    from hil.model.beam import BeamParameters
    from hil.model.machine import MachineError, load_machine

    if not isinstance(machine, str) or not machine or machine == DEFAULT_SCENARIO["machine"]:
        return None
    try:
        mach = load_machine(machine)
    except MachineError as exc:
        raise ScenarioError(str(exc), "machine") from None
    if isinstance(mach.params, BeamParameters):
        return None
    out["reference"].update({k: v for k, v in mach.reference.items() if k in out["reference"]})
    res = [s.resolution for s in mach.sensors if s.resolution is not None]
    if res:
        out["sensor"]["quantization"] = float(min(res))
    return mach


def _machine_plant(mach: Any, plant: dict[str, Any]) -> dict[str, Any]:
    """``[plant]`` of a machine other than the beam: parameters of its builder, checked by building it."""
    from hil.model.machine import MachineError, load_machine

    if not plant:
        return {}
    if not mach.builder:
        raise ScenarioError(f"[plant] overrides are parameters of a machine's builder; machine {mach.name!r} has "
                            f"none (got plant keys {sorted(plant)})", "plant")
    try:
        load_machine(mach, dict(plant))
    except (MachineError, TypeError, ValueError) as exc:
        msg = str(exc)
        field = msg.split(" ", 1)[0]
        key = field if field.startswith("plant.") else f"plant.{field}" if field in plant else "plant"
        raise ScenarioError(msg if msg.startswith("plant.") or key == "plant" else f"plant.{msg}", key) from None
    return dict(plant)


def _plant(plant: dict[str, Any]) -> dict[str, Any]:
    """Check the ``[plant]`` values against :data:`PLANT_RANGES` (lists for vector fields)."""
    out: dict[str, Any] = {}
    for sub, v in plant.items():
        lo, hi, n = PLANT_RANGES[sub]
        key = f"plant.{sub}"
        if n:
            if not isinstance(v, (list, tuple)) or len(v) != n:
                raise ScenarioError(f"{key} must be a list of {n} numbers; got {key}={v!r}")
            out[sub] = [_num(f"{key}[{i}]", x, lo=lo, hi=hi) for i, x in enumerate(v)]
        else:
            out[sub] = _num(key, v, lo=lo, hi=hi)
    return out


def load_scenario(path: str | Path) -> dict[str, Any]:
    """Read a TOML scenario file (not yet merged with the defaults).

    Parameters
    ----------
    path : str or Path
        A regular file of at most :data:`MAX_SCENARIO_BYTES` bytes of UTF-8 TOML.

    Returns
    -------
    dict
        The parsed tables.

    Raises
    ------
    ScenarioError
        The file is missing, not a regular file (a folder, a FIFO, a device), unreadable,
        too large, not UTF-8, nested too deeply or not valid TOML; one line naming the file.
    """
    p = Path(path)
    what = f"scenario file {str(p)!r}"
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise ScenarioError(f"scenario file must exist; got {str(p)!r} (no such file)", "scenario") from None
    except OSError as exc:
        raise ScenarioError(f"{what} must be readable; got {exc.strerror or exc}", "scenario") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO, device or socket)"
        raise ScenarioError(f"scenario file must be a regular file; got {str(p)!r}, which is {kind}", "scenario")
    if st.st_size > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{what} must be at most {MAX_SCENARIO_BYTES} bytes (1 MiB; a scenario is a few "
                            f"hundred); got {st.st_size} bytes", "scenario")
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_SCENARIO_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{what} must be readable; got {exc.strerror or exc}", "scenario") from None
    if len(data) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{what} must be at most {MAX_SCENARIO_BYTES} bytes (1 MiB); it grew while read",
                            "scenario")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ScenarioError(f"{what} must be UTF-8 text; got byte 0x{data[exc.start]:02x} at offset {exc.start} "
                            f"(line {line})", "scenario") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} is not valid TOML: {exc}", "scenario") from None
    except RecursionError:
        raise ScenarioError(f"{what} must be a flat TOML scenario (tables at most one level deep); its arrays "
                            "or inline tables are nested too deeply to parse", "scenario") from None


def resolve_scenario(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Defaults <- scenario file <- command-line overrides (dotted keys like 'sensor.noise')."""
    merged: dict[str, Any] = load_scenario(path) if path is not None else {}
    for key, val in (overrides or {}).items():
        if val is None:
            continue
        if "." in key:
            table, sub = key.split(".", 1)
            merged.setdefault(table, {})
            if not isinstance(merged[table], dict):
                raise ScenarioError(f"{table} must be a table; got {table}={_r(merged[table])}", table)
            merged[table][sub] = val
        else:
            merged[key] = val
    return validate_scenario(merged)
