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

    [reference]                   # per axis an order-th order point-to-point move (SI, the axes' units)
    distance = 1e-3               # one number: the first axis (the others at rest); or one per axis: [0.1, 0.1]
    v_max = 1.5e-3                # one number for every axis, or one per axis
    a_max = 1e-2
    j_max = 0.1
    s_max = 2.0
    t_start = 0.25
    duration = 2.0                # trial length in s (a whole number of the machine's control periods)
    order = 4                     # profile order 1..4 (bounds above it are not used)
    file = ""                     # a user's own reference: .csv / .npy, one column per axis (replaces the moves)
    file_hz = 0.0                 # its sample rate in Hz (0: the machine's control rate)
    [reference.y]                 # optional, per axis name: that axis's distance and bounds
    distance = 5e-4

    The old ``rz_distance = R`` (a move of the second axis with the first axis's timing) is read as
    ``distance[1] = R`` with the first axis's bounds scaled by ``|R / distance[0]|``.
    Every move is checked against the machine before anything runs: the MIMO sensors' readings of
    the rigid move stay within its ``stroke``, and the current its rigid-body model needs stays
    within its ``current_limit`` (:func:`hil.campaign.reference.check_feasible`).

    [sensor]
    quantization = 1e-6           # m, 0 = off
    noise = 0.0                   # m (standard deviation)
    delay_ticks = 0

    profile = "ideal"             # realism profile: "ideal" or "experiment" (a top-level key)
    [effects]                     # switch single effects of the profile on / off
    floor = false                 # names: hil.plant.effects.EFFECT_NAMES
    amplifier_bandwidth_hz = 1500.0  # or set one value (hil.plant.effects.OVERRIDES; docs/realism.md)
    [plant]                       # the machine's physics; empty = the nominal machine
    coil_mass = [0.0115, 0.0140, 0.0120]   # kg, u1..u3, each in [0, 0.05]
    suspension_stiffness_y = 70.0          # N/m, [7, 700]
    suspension_stiffness_rz = 4.0          # N m/rad, [0.4, 40]
    suspension_damping_y = 0.15            # N s/m, [0, 1.5]
    suspension_damping_rz = 5e-3           # N m s/rad, [0, 0.05]
    suspension_x_offset = 4e-3             # m, [-0.02, 0.02]: suspension (and so centre-of-mass) offset
    youngs_modulus = 210e9                 # Pa, [5e10, 4e11]
    kelvin_voigt_time = 8e-5               # s, [0, 1e-3]: beam (structural) damping

    machine = "flexible_beam"     # the machine description: a name under models/ or a path (a top-level key)
    controller = "my_controller.npz"  # your own feedback (A, B, C, D[, dt]) or "module:function";
                                  # absent: the machine's PD + notch (hil.loop.controller.user_feedback)

The ``[plant]`` keys are parameters of the machine's builder, with the ranges of the
``[parameters]`` table of its ``machine.toml`` (:func:`plant_ranges`; a machine without that
table has its builder check them); only the keys given are stored in the resolved scenario (an
empty table is the nominal machine, built from the committed model files).

Unknown keys and out-of-range values raise :class:`ScenarioError` naming the key; the
command line overrides the file, which overrides the defaults (the paper's section 6.2).

One table, :data:`KEYS`, lists every scalar key once: its default, its check, its help and
the ``hil campaign`` flag that sets it (the CLI generates its options from it,
:func:`hil.cli.checks.scenario_options`). A scenario is parsed and validated once, from a
TOML file, flags (dotted keys, :func:`merge_overrides`) or sweep keys (the same path), into
the frozen :class:`Scenario`; below the campaign builder nobody reads a dict. The run
folder's ``scenario.json`` is :meth:`Scenario.to_dict` (the layout of the tables above; a
folder written before ``machine`` existed reads as the default machine).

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

import math
import os
import stat
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Mapping

from sdff import defaults as _paper
from sdff.cli.usererrors import short_repr as _r
from sdff.registry import registry as _registry

__all__ = ["ScenarioError", "ReferenceFileChanged", "Scenario", "Weights", "ReferenceSpec", "SensorSpec", "Key", "KEYS", "DEFAULT_SCENARIO",
           "DEFAULT_MACHINE", "plant_ranges", "MAX_SCENARIO_BYTES", "MAX_TRIALS", "MIN_WEIGHT", "MAX_WEIGHT",
           "load_scenario", "merge_overrides", "parse_scenario", "resolve", "resolve_scenario", "validate_scenario"]

#: Largest scenario file read, bytes (a scenario is a few hundred bytes).
MAX_SCENARIO_BYTES: int = 1 << 20
#: Most trials of a campaign.
MAX_TRIALS: int = 10_000
#: Smallest and largest non-zero weight (see the module docstring for why).
MIN_WEIGHT: float = 1e-20
MAX_WEIGHT: float = 1e20
#: Largest reference bound (v_max, a_max, j_max, s_max), SI.
MAX_REFERENCE_BOUND: float = 1e6
#: The machine a scenario runs on unless it says otherwise (``models/flexible_beam``).
DEFAULT_MACHINE: str = "flexible_beam"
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


# ----------------------------------------------------------------------------- checks of single values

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


def _weight(positive: bool) -> Callable[[str, Any], float | tuple[float, ...]]:
    def check(key: str, v: Any) -> float | tuple[float, ...]:
        if isinstance(v, (list, tuple)):
            if not v or len(v) > 64:
                raise ScenarioError(f"{key} must be a scalar or a list of one weight per axis; got {key}={_r(v)}", key)
            return tuple(_weight1(f"{key}[{i}]", x, positive=positive, err_key=key) for i, x in enumerate(v))
        return _weight1(key, v, positive=positive, err_key=key)
    return check


def _number(lo: float, hi: float = math.inf, *, lo_open: bool = False, why: str = "") -> Callable[[str, Any], float]:
    return lambda key, v: _num(key, v, lo=lo, lo_open=lo_open, hi=hi, why=why)


def _integer(lo: int, hi: int) -> Callable[[str, Any], int]:
    return lambda key, v: _int(key, v, lo=lo, hi=hi)


def _choice(kind: str) -> Callable[[str, Any], str]:
    def check(key: str, v: Any) -> str:
        choices = _registry(kind).names(campaign=True)
        if not isinstance(v, str) or v not in choices:
            raise ScenarioError(f"{key} must be one of {choices}; got {key}={_r(v)}", key)
        return v
    return check


def _profile(key: str, v: Any) -> str:
    from hil.plant.effects import PROFILES

    if not isinstance(v, str) or v not in PROFILES:
        raise ScenarioError(f"profile must be one of {list(PROFILES)}; got profile={_r(v)}", key)
    return v


def _machine(key: str, v: Any) -> str:
    """A machine of the library or a machine folder that :func:`hil.model.machine.load_machine` reads."""
    from hil.model.machine import MachineError, load_machine

    if not isinstance(v, str) or not v:
        raise ScenarioError(f"machine must be a machine name or folder (a string); got machine={_r(v)}", key)
    try:
        load_machine(v)
    except MachineError as exc:
        raise ScenarioError(str(exc), key) from None
    return v


def _check_machine_plant(machine: str, plant: tuple) -> None:
    """``[plant]`` overrides are the flexible beam's parameters: a machine without them takes none."""
    from hil.model.machine import load_machine

    if plant and load_machine(machine).params is None and not load_machine(machine).builder:
        raise ScenarioError(f"[plant] overrides are parameters of the flexible beam; machine "
                            f"{load_machine(machine).name!r} takes none (got plant keys {sorted(k for k, _ in plant)})",
                            "plant")


def _per_axis(lo: float, hi: float, *, lo_open: bool = False) -> Callable[[str, Any], float | tuple[float, ...]]:
    """One number, or a list of numbers (one per axis; the count is checked against the machine)."""
    def check(key: str, v: Any) -> float | tuple[float, ...]:
        if isinstance(v, (list, tuple)):
            if not v or len(v) > 64:
                raise ScenarioError(f"{key} must be one number or a list of one number per axis; got {key}={_r(v)}",
                                    key)
            return tuple(_num(f"{key}[{i}]", x, lo=lo, hi=hi, lo_open=lo_open, err_key=key) for i, x in enumerate(v))
        return _num(key, v, lo=lo, hi=hi, lo_open=lo_open)
    return check


def _file(key: str, v: Any) -> str:
    """A reference file's path (absolute once checked; "" for none)."""
    if not isinstance(v, str):
        raise ScenarioError(f"{key} must be a path (a string; \"\" for none); got {key}={_r(v)}", key)
    if not v:
        return ""
    p = Path(v).expanduser()
    if not p.is_file():
        raise ScenarioError(f"{key} must be a .csv or .npy file; got {key}={_r(v)} (no such file)", key)
    if p.suffix.lower() not in (".csv", ".npy"):
        raise ScenarioError(f"{key} must be a .csv or .npy file; got {key}={_r(v)}", key)
    return str(p.resolve())


def _sha256(key: str, v: Any) -> str:
    """A recorded content hash: ``""`` or ``"sha256:"`` and 64 hex digits."""
    ok = isinstance(v, str) and (v == "" or (v.startswith("sha256:") and len(v) == 71
                                             and all(c in "0123456789abcdef" for c in v[7:])))
    if not ok:
        raise ScenarioError(f"{key} must be \"sha256:\" and 64 lowercase hex digits (\"\" to take the file as it "
                            f"is); got {key}={_r(v)}", key)
    return v


def _controller(key: str, v: Any) -> str:
    """A user's feedback controller: ``""`` (the machine's own), ``PATH.npz`` or a ``module:function`` hook;
    file paths are made absolute (a resumed run finds them from any directory)."""
    if not isinstance(v, str):
        raise ScenarioError(f"controller must be a string (PATH.npz or module:function); got controller={_r(v)}", key)
    if not v:
        return v
    mod, _, attr = v.partition(":")
    if v.endswith(".npz"):
        return str(Path(v).expanduser().resolve())
    if not attr or not mod:
        raise ScenarioError(f"controller must be PATH.npz or 'module:function'; got controller={_r(v)}", key)
    return f"{Path(mod).expanduser().resolve()}:{attr}" if mod.endswith(".py") else v


def _check_controller(sc: "Scenario") -> None:
    """Load the scenario's own controller and check its closed loop with the machine (before any trial)."""
    if not sc.controller:
        return
    from hil.loop.controller import ControllerRefused, load_controller, user_feedback
    from hil.model.machine import load_machine

    mach = load_machine(sc.machine)
    try:
        user_feedback(load_controller(sc.controller, mach), mach, source=sc.controller)
    except ControllerRefused as exc:
        raise ScenarioError(str(exc), "controller") from None


def _duration(key: str, v: Any) -> float:
    from hil.model.conditions import MAX_TRIAL_DURATION

    return _num(key, v, lo=0.0, lo_open=True, hi=MAX_TRIAL_DURATION,
                why="the longest trial; about 1 MB of memory per second of trial")


def _t_start(key: str, v: Any) -> float:
    from hil.model.conditions import MAX_TRIAL_DURATION

    return _num(key, v, lo=0.0, hi=MAX_TRIAL_DURATION)


# ----------------------------------------------------------------------------- the one table

@dataclass(frozen=True)
class Key:
    """One scalar scenario key: its default, its check, its help and its command-line flag.

    Attributes
    ----------
    key : str
        Dotted key (``"reference.duration"``).
    default : object
        The default value (the paper's section 6.2 conditions).
    check : callable
        ``check(key, value) -> value``: the normalised value, or :class:`ScenarioError`.
    help : str
        One line for ``--help`` (with the unit).
    flag : str or None
        The ``hil campaign`` option that sets it (None: only in scenario files and sweeps).
    param : str or None
        The Python name of the option's parameter (default: the key's last part).
    kind : str
        ``"float"``, ``"int"``, ``"str"``, ``"profile"`` or ``"choice:KIND"`` (a registry, :mod:`sdff.registry`).
    """

    key: str
    default: Any
    check: Callable[[str, Any], Any]
    help: str
    flag: str | None = None
    param: str | None = None
    kind: str = "float"

    @property
    def name(self) -> str:
        """The option's parameter name."""
        return self.param or self.key.rsplit(".", 1)[-1]


_B = _paper.REFERENCE_BOUNDS
#: Every scalar key, in the order it is checked and listed by ``hil campaign --help`` (``effects``
#: and ``plant`` are the open tables, checked after these).
KEYS: tuple[Key, ...] = (
    Key("trials", _paper.N_TRIALS, _integer(1, MAX_TRIALS), f"Number of ILC trials, at most {MAX_TRIALS}",
        "--trials", kind="int"),
    Key("structure", "full", _choice("structure"), "Feedforward structure", "--structure", kind="choice:structure"),
    Key("differentiator", "multirate", _choice("differentiator"), "Differentiator of the basis", "--differentiator",
        kind="choice:differentiator"),
    Key("initial", "zero", _choice("initial"), "Initial parameters", "--initial", kind="choice:initial"),
    Key("learner", "basis", _choice("learner"), "Learning law", "--learner", kind="choice:learner"),
    Key("weights.W_e", _paper.ILC_WEIGHTS["W_e"], _weight(True), "Error weight W_e > 0 (a scenario file may give "
        "one per axis)",
        "--W-e", "W_e"),
    Key("weights.W_ff", _paper.ILC_WEIGHTS["W_ff"], _weight(False), "Feedforward weight W_ff >= 0", "--W-ff", "W_ff"),
    Key("weights.W_dff", _paper.ILC_WEIGHTS["W_dff"], _weight(False), "Change weight W_dff >= 0", "--W-dff",
        "W_dff"),
    Key("reference.distance", _B["distance"], _per_axis(-MAX_REFERENCE_BOUND, MAX_REFERENCE_BOUND),
        "Move in the axes' units: one number (the first axis; the others stay at rest) or a list, one per "
        "axis (a scenario file may also give a [reference.AXIS] table per axis)", "--distance"),
    *(Key(f"reference.{k}", _B[k], _per_axis(0.0, MAX_REFERENCE_BOUND, lo_open=True),
          f"{what} bound in {unit}: one number for every axis or a list, one per axis")
      for k, what, unit in (("v_max", "Velocity", "unit/s"), ("a_max", "Acceleration", "unit/s^2"),
                            ("j_max", "Jerk", "unit/s^3"), ("s_max", "Snap", "unit/s^4"))),
    Key("reference.duration", _paper.TRIAL_DURATION, _duration, "Trial length in s", "--duration"),
    Key("reference.t_start", _paper.MOTION_START, _t_start, "Start of the move in s"),
    Key("reference.order", 4, _integer(1, 4), "Profile order 1..4", kind="int"),
    Key("reference.rz_distance", 0.0, _number(-MAX_REFERENCE_BOUND, MAX_REFERENCE_BOUND),
        "Old spelling: a move of the second axis with the first axis's timing (its bounds scaled by "
        "rz_distance / distance); new spelling: reference.distance = [d1, d2] with per-axis bounds"),
    Key("reference.file", "", _file, "A user's own reference: a .csv or .npy file, one column per axis at the "
        "control rate or a whole multiple of it (replaces the point-to-point moves)", "--reference-file",
        "reference_file", kind="str"),
    Key("reference.file_hz", 0.0, _number(0.0, 1e7), "Sample rate of reference.file in Hz (0: the control rate)"),
    Key("reference.file_sha256", "", _sha256, "The sha256 of reference.file's content, recorded when the scenario is "
        "first read (empty: taken from the file); a file whose content differs is refused (a resumed run "
        "learns on the reference it started with)", kind="str"),
    Key("sensor.quantization", _paper.SENSOR_RESOLUTION, _number(0.0, 1e-4), "Sensor quantization in m, 0 = off",
        "--quantization"),
    Key("sensor.noise", 0.0, _number(0.0, 1e-4), "Sensor noise std in m", "--noise"),
    Key("sensor.delay_ticks", 0, _integer(0, 1024), "Sensor delay in the machine's I/O ticks", "--delay", "delay_ticks",
        kind="int"),
    Key("seed", 0, _integer(0, 2**32 - 1), "Sensor-noise seed (trial j uses [seed, j])", "--seed", kind="int"),
    Key("profile", "ideal", _profile, "Realism profile of the plant (hil.plant.effects): ideal twin or the "
        "experiment's effects", "--profile", kind="profile"),
    Key("machine", DEFAULT_MACHINE, _machine, "Machine description: a name under models/ or a machine folder",
        "--machine", kind="str"),
    Key("controller", "", _controller, "Your own feedback controller: PATH.npz (A, B, C, D, optional dt) or "
        "module:function (docs/guide/controller.md); empty: the machine's PD + notch", "--controller", kind="str"),
)
_BY_KEY: dict[str, Key] = {k.key: k for k in KEYS}
#: Top-level keys in the layout of ``scenario.json``, and the tables among them.
_TOP: tuple[str, ...] = ("trials", "structure", "differentiator", "initial", "learner", "seed", "weights",
                         "reference", "sensor", "profile", "effects", "plant", "machine", "controller")
_TABLES = ("weights", "reference", "sensor", "effects", "plant")
_REFERENCE_LAYOUT = ("distance", "v_max", "a_max", "j_max", "s_max", "t_start", "duration", "order", "file", "file_hz")
#: The per-axis keys of ``[reference]`` (one number or one per axis; a ``[reference.AXIS]`` table sets one axis).
_PER_AXIS = ("distance", "v_max", "a_max", "j_max", "s_max")

def plant_ranges(machine: Any) -> dict[str, tuple[float, float, int]]:
    """The ``[plant]`` keys of a machine and their ranges: (low, high, length), length 0 for a scalar.

    From the ``[parameters]`` table of its ``machine.toml`` (:attr:`hil.model.machine.Machine.parameters`);
    empty for a machine whose builder checks its keys itself (its table gives units only, or it has none)
    or that has no builder.
    """
    from hil.model.machine import load_machine

    mach = load_machine(machine)
    return {k: (v["low"], v["high"], int(v["length"])) for k, v in mach.parameters.items() if v["low"] is not None}


def __getattr__(name: str) -> Any:
    if name == "PLANT_RANGES":  # older code: the default machine's [plant] ranges
        return plant_ranges(DEFAULT_MACHINE)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ----------------------------------------------------------------------------- the typed scenario

@dataclass(frozen=True)
class Weights:
    """Weights of criterion (39): scalars, or (y, rz) pairs for W_e / W_ff / W_dff."""

    W_e: float | tuple[float, ...] = 1.0
    W_ff: float | tuple[float, ...] = 0.0
    W_dff: float | tuple[float, ...] = 0.0

    def lists(self) -> dict[str, float | list[float]]:
        """The weights as ``scenario.json`` writes them (pairs as lists)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class ReferenceSpec:
    """The reference of a campaign (SI units, the axes' units): per axis an ``order``-th order
    point-to-point move of its own distance and bounds, or a user's sampled reference ``file``.

    ``distance`` and the bounds hold one value per axis of the machine, in its axis order.
    """

    distance: tuple[float, ...]
    v_max: tuple[float, ...]
    a_max: tuple[float, ...]
    j_max: tuple[float, ...]
    s_max: tuple[float, ...]
    t_start: float
    duration: float
    order: int
    file: str = ""
    file_hz: float = 0.0
    file_sha256: str = ""

    def moves(self) -> list[dict[str, float]]:
        """Per axis: ``distance`` and the bounds ``v_max .. s_max`` (those above ``order`` are not used)."""
        return [{k: getattr(self, k)[i] for k in _PER_AXIS} for i in range(len(self.distance))]

    def bounds(self) -> dict[str, float]:
        """The first axis's ``distance`` and bounds (older callers)."""
        return self.moves()[0]

    def build(self, machine: Any) -> Any:
        """The :class:`sdff.trajectory.Reference` on ``machine``'s axes (:mod:`hil.campaign.reference`)."""
        from hil.campaign.reference import point_to_point_reference, read_reference_file, sampled_reference

        if self.file:
            rate = self.file_hz or 1.0 / machine.control_ts
            samples = read_reference_file(self.file, machine.axis_names, sha256=self.file_sha256 or None)
            return sampled_reference(samples, rate, machine.axis_names,
                                     control_ts=machine.control_ts, key="reference.file")
        return point_to_point_reference(machine.axis_names, self.moves(), t_start=self.t_start, order=self.order)


@dataclass(frozen=True)
class SensorSpec:
    """The displacement sensors: quantisation step and noise std in m, delay in I/O ticks."""

    quantization: float
    noise: float
    delay_ticks: int


@dataclass(frozen=True)
class Scenario:
    """A validated campaign scenario (module docstring); build it with :meth:`parse`.

    ``effects`` (switches of single realism effects) and ``plant`` (the physics that differ
    from the nominal machine) hold only the keys given, as (name, value) pairs in the order given.
    """

    trials: int
    structure: str
    differentiator: str
    initial: str
    learner: str
    seed: int
    weights: Weights
    reference: ReferenceSpec
    sensor: SensorSpec
    profile: str
    effects: tuple[tuple[str, Any], ...] = ()
    plant: tuple[tuple[str, float | tuple[float, ...]], ...] = ()
    machine: str = DEFAULT_MACHINE
    controller: str = ""

    @classmethod
    def parse(cls, data: Mapping[str, Any] | "Scenario") -> "Scenario":
        """Validate a scenario mapping (defaults fill what it omits); see :func:`parse_scenario`."""
        return parse_scenario(data)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-friendly form ``scenario.json`` stores (the module docstring's layout)."""
        out: dict[str, Any] = {}
        for key in _TOP:
            v = getattr(self, key)
            if key == "weights":
                out[key] = v.lists()
            elif key == "reference":
                out[key] = {k: _compact(k, getattr(v, k)) for k in _REFERENCE_LAYOUT}
                if v.file_sha256:  # only with a file (the scenario.json of a run without one unchanged)
                    out[key]["file_sha256"] = v.file_sha256
            elif key == "sensor":
                out[key] = {f.name: getattr(v, f.name) for f in fields(v)}
            elif key in ("effects", "plant"):
                out[key] = {k: _plain(x) for k, x in v}
            elif key == "controller":
                if v:  # absent = the machine's own (scenario.json of older runs unchanged)
                    out[key] = v
            else:
                out[key] = v
        return out

    def replace(self, overrides: Mapping[str, Any]) -> "Scenario":
        """A new scenario with dotted-key ``overrides`` (validated as a whole)."""
        return parse_scenario(merge_overrides(self.to_dict(), overrides))

    @property
    def effects_dict(self) -> dict[str, Any]:
        """The effect switches and values as a dict (for :func:`hil.plant.effects.profile_effects`)."""
        return dict(self.effects)

    @property
    def plant_dict(self) -> dict[str, Any]:
        """The ``[plant]`` values as the machine's builder takes them (:func:`hil.model.machine.load_machine`)."""
        return {k: _plain(v) for k, v in self.plant}


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _compact(key: str, v: Any) -> Any:
    """A per-axis value in its shortest spelling that reads back equal: a distance of the first axis
    alone as one number, a bound equal on every axis as one number, else the list."""
    if not isinstance(v, tuple):
        return v
    if key == "distance" and all(x == 0.0 for x in v[1:]):
        return v[0]
    if key != "distance" and all(x == v[0] for x in v):
        return v[0]
    return list(v)


def _defaults() -> dict[str, Any]:
    out: dict[str, Any] = {"effects": {}, "plant": {}}
    for k in KEYS:
        if "." in k.key:
            table, sub = k.key.split(".", 1)
            out.setdefault(table, {})[sub] = k.default
        else:
            out[k.key] = k.default
    out["reference"] = {k: out["reference"][k] for k in _REFERENCE_LAYOUT}
    return {k: out[k] for k in _TOP if k != "controller"}  # no controller key: the machine's own


#: The defaults as a scenario mapping (what an empty scenario file resolves to).
DEFAULT_SCENARIO: dict[str, Any] = _defaults()


# ----------------------------------------------------------------------------- parsing

def _unknown(key: str, expected: list[str]) -> ScenarioError:
    return ScenarioError(f"unknown scenario key {_r(key)}; expected one of {expected}", key[:80])


def _flatten(sc: Mapping[str, Any], mach: Any) -> dict[str, Any]:
    """Top-level keys and table entries -> dotted keys; unknown names and bad tables refused.

    The ``[plant]`` keys are those of the machine's ``[parameters]`` table (open when it has none:
    its builder checks them, :func:`_machine_plant`); ``[reference.AXIS]`` tables name its axes.
    """
    from hil.plant.effects import EFFECT_NAMES, OVERRIDES

    flat: dict[str, Any] = {}
    for key, val in sc.items():
        if key not in _TOP:
            raise ScenarioError(f"unknown scenario key {_r(key)}; expected one of {sorted(_TOP)}", str(key)[:80])
        if key not in _TABLES:
            flat[key] = val
            continue
        if not isinstance(val, Mapping):
            raise ScenarioError(f"{key} must be a table; got {key}={_r(val)}", key)
        ranges = plant_ranges(mach)
        known = (EFFECT_NAMES + OVERRIDES if key == "effects" else list(ranges) if key == "plant"
                 else [k.split(".", 1)[1] for k in _BY_KEY if k.startswith(f"{key}.")])
        for sub, v in val.items():
            dotted = f"{key}.{str(sub)[:80]}"
            if key == "reference" and sub in mach.axis_names:
                flat.update(_axis_table(dotted, v))
                continue
            if sub not in known and not (key == "plant" and not ranges):
                extra = [f"reference.{a}" for a in mach.axis_names] if key == "reference" else []
                raise _unknown(dotted, sorted(f"{key}.{s}" for s in known) + extra)
            if key == "effects":
                v = _effect_entry(dotted, v, switch=sub in EFFECT_NAMES)
            flat[f"{key}.{sub}"] = v
    return flat


def _axis_table(dotted: str, v: Any) -> dict[str, Any]:
    """A ``[reference.AXIS]`` table: that axis's distance and bounds (``reference.AXIS.distance`` ...)."""
    if not isinstance(v, Mapping):
        raise ScenarioError(f"{dotted} must be a table of {list(_PER_AXIS)}; got {dotted}={_r(v)}", dotted)
    out = {}
    for k, x in v.items():
        if k not in _PER_AXIS:
            raise _unknown(f"{dotted}.{str(k)[:80]}", [f"{dotted}.{p}" for p in _PER_AXIS])
        if isinstance(x, (list, tuple)):
            raise ScenarioError(f"{dotted}.{k} must be one number (the axis's own); got {dotted}.{k}={_r(x)}",
                                f"{dotted}.{k}")
        out[f"{dotted}.{k}"] = x
    return out


def _effect_entry(dotted: str, v: Any, *, switch: bool) -> Any:
    """``effects.NAME`` is a switch (bool); ``effects.KEY`` of hil.plant.effects.OVERRIDES finite numbers."""
    if switch:
        if not isinstance(v, bool):
            raise ScenarioError(f"{dotted} must be true or false; got {dotted}={_r(v)}", dotted)
        return v
    items = list(v) if isinstance(v, (list, tuple)) else [v]
    if not items or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in items):
        raise ScenarioError(f"{dotted} must be a finite number or a list of finite numbers; got {dotted}={_r(v)}",
                            dotted)
    return tuple(items) if isinstance(v, (list, tuple)) else v


def _check_effect_values(profile: str, effects: Mapping[str, Any], mach: Any) -> None:
    """The effects' values against the effects module's own checks (ranges, lengths, physical ranges with
    the machine's current limit), and the profile against what the machine can take
    (:func:`hil.plant.effects.machine_effects`)."""
    from hil.plant.effects import EffectsError, check_physical, machine_effects

    try:
        fx = machine_effects(mach, profile, effects)
        check_physical(fx, current_limit=mach.current_limit)
    except EffectsError as exc:
        raise ScenarioError(str(exc), "profile") from None
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"effects: {exc}", "effects") from None


def _plant(flat: Mapping[str, Any], ranges: Mapping[str, tuple[float, float, int]]
           ) -> tuple[tuple[str, float | tuple[float, ...]], ...]:
    """Check the ``[plant]`` values against the machine's ranges (:func:`plant_ranges`; tuples for vector fields)."""
    out = []
    for dotted, v in flat.items():
        if not dotted.startswith("plant."):
            continue
        sub = dotted[len("plant."):]
        lo, hi, n = ranges[sub]
        if n:
            if not isinstance(v, (list, tuple)) or len(v) != n:
                raise ScenarioError(f"{dotted} must be a list of {n} numbers; got {dotted}={v!r}")
            out.append((sub, tuple(_num(f"{dotted}[{i}]", x, lo=lo, hi=hi) for i, x in enumerate(v))))
        else:
            out.append((sub, _num(dotted, v, lo=lo, hi=hi)))
    return tuple(out)


def _check_lifted(learner: str, w: Weights) -> None:
    def anyw(x: float | tuple[float, ...]) -> bool:
        return any(x) if isinstance(x, tuple) else bool(x)

    if learner == "lifted" and not (anyw(w.W_ff) or anyw(w.W_dff)):
        raise ScenarioError("learner = 'lifted' needs weights.W_ff > 0 or weights.W_dff > 0 (e.g. W_dff = 1e-6): "
                            "with both zero the lifted problem is singular at the ZOH zero z = -1; "
                            f"got W_ff={_plain(w.W_ff)!r}, W_dff={_plain(w.W_dff)!r}")


def _check_motion_fits(ref: ReferenceSpec, mach: Any) -> None:
    """The reference of ``ref`` must be computable, end within the trial (on the machine's own control
    period) and be feasible: stroke and current (:func:`hil.campaign.reference.check_feasible`)."""
    from hil.campaign.reference import BadReference, check_feasible
    from hil.model.conditions import MAX_TRIAL_DURATION

    try:
        reference = ref.build(mach)
    except BadReference as exc:
        raise ScenarioError(str(exc), exc.key) from None
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        order = ref.order
        bounds = {k: _plain(getattr(ref, k)) for k in ("v_max", "a_max", "j_max", "s_max")[:order]}
        raise ScenarioError(f"reference bounds must give a computable order-{order} profile; got "
                            f"{', '.join(f'reference.{k}={v!r}' for k, v in bounds.items())} "
                            f"({type(exc).__name__}: {exc})", "reference") from None
    t_end = float(reference.t_end)
    Ts = mach.control_ts
    n = int(round(ref.duration / Ts))
    horizon = min(max(n * Ts, t_end if math.isfinite(t_end) else 0.0), MAX_TRIAL_DURATION)
    try:  # the stroke and current first: a move too far is refused as such, whatever its duration
        check_feasible(mach, reference, horizon, key="reference.file" if ref.file else "reference.distance")
    except BadReference as exc:
        raise ScenarioError(str(exc), exc.key) from None
    if not (math.isfinite(t_end) and t_end <= n * Ts):
        what = "the reference file's samples, which end" if ref.file else "the motion, which ends"
        raise ScenarioError(
            f"reference.duration must cover {what} at {t_end:.4g} s"
            + ("" if ref.file else f" (t_start {ref.t_start:g} s + the profile)")
            + f"; got reference.duration={ref.duration!r}"
            + ("" if t_end <= MAX_TRIAL_DURATION or ref.file else
               f" (and a trial is at most {MAX_TRIAL_DURATION:g} s: raise v_max/a_max/j_max/s_max)"),
            "reference.duration")


def _scenario_machine(data: Mapping[str, Any]) -> Any:
    """The scenario's machine (a :class:`hil.model.machine.Machine`, its nominal build)."""
    from hil.model.machine import MachineError, load_machine

    name = _machine("machine", data.get("machine", DEFAULT_MACHINE))
    try:
        return load_machine(name)
    except (MachineError, TypeError, ValueError) as exc:
        raise ScenarioError(f"machine: {exc}", "machine") from None


def _machine_defaults(mach: Any) -> dict[str, Any]:
    """A machine's defaults as dotted keys: its default trial (``[reference]`` of its ``machine.toml``, with
    ``[reference.AXIS]`` tables) and its encoders' resolution."""
    out: dict[str, Any] = {}
    for k, v in mach.reference.items():
        if isinstance(v, Mapping) and k in mach.axis_names:
            out.update({f"reference.{k}.{sub}": x for sub, x in v.items() if sub in _PER_AXIS})
        elif f"reference.{k}" in _BY_KEY:
            out[f"reference.{k}"] = tuple(v) if isinstance(v, list) else v
    res = [s.resolution for s in mach.sensors if s.resolution is not None]
    if res:
        out["sensor.quantization"] = float(min(res))
    if "structure" in mach.feedforward:  # the machine's default fixed structure ([feedforward] structure)
        out["structure"] = mach.feedforward["structure"]
    return out


def _machine_plant(mach: Any, flat: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """``[plant]``: parameters of the machine's builder, checked by building it."""
    from hil.model.machine import MachineError, load_machine

    plant = {k[len("plant."):]: v for k, v in flat.items() if k.startswith("plant.")}
    if not plant:
        return ()
    if not mach.builder:
        raise ScenarioError(f"[plant] overrides are parameters of a machine's builder; machine {mach.name!r} has "
                            f"none (got plant keys {sorted(plant)})", "plant")
    try:
        load_machine(mach, {k: _plain(x) for k, x in plant.items()})
    except (MachineError, TypeError, ValueError) as exc:
        msg = str(exc)
        field = msg.split(" ", 1)[0]
        key = field if field.startswith("plant.") else f"plant.{field}" if field in plant else "plant"
        raise ScenarioError(msg if msg.startswith("plant.") or key == "plant" else f"plant.{msg}", key) from None
    return tuple(plant.items())


class ReferenceFileChanged(ScenarioError):
    """The content of a scenario's ``reference.file`` is not the one its ``reference.file_sha256`` records
    (a resumed campaign would learn on another reference than the trials on disk)."""


def _file_hash(path: str, recorded: str) -> str:
    """The content hash of the reference file ``path`` ("" without one); refused if ``recorded`` differs."""
    if not path:
        if recorded:
            raise ScenarioError(f"reference.file_sha256 goes with a reference.file; got reference.file_sha256="
                                f"{_r(recorded)} and no file", "reference.file_sha256")
        return ""
    from hil.campaign.reference import BadReference, reference_file_hash

    try:
        now = reference_file_hash(path)
    except BadReference as exc:
        raise ScenarioError(str(exc), exc.key) from None
    if recorded and recorded != now:
        raise ReferenceFileChanged(f"reference.file {path!r} changed since the scenario was recorded: its content hashes to "
                            f"{now}, the scenario records reference.file_sha256={recorded!r} (restore the file; "
                            "or start a new campaign, without reference.file_sha256, to learn on the new one)",
                            "reference.file")
    return now


def _reference_spec(tables: Mapping[str, Any], flat: Mapping[str, Any], defaults: Mapping[str, Any],
                    mach: Any) -> ReferenceSpec:
    """The ``[reference]`` values on the machine's axes: one value or one per axis, ``[reference.AXIS]``
    tables, and the old ``rz_distance`` (the second axis with the first's timing)."""
    axes, n = mach.axis_names, mach.n_axes
    tab = dict(tables)
    per: dict[str, list[float]] = {}
    for k in _PER_AXIS:
        v = tab.pop(k)
        if isinstance(v, tuple):
            if len(v) != n:
                raise ScenarioError(f"reference.{k} must be one number or {n} (one per axis {list(axes)}); got "
                                    f"reference.{k}={_r(list(v))}", f"reference.{k}")
            per[k] = list(v)
        else:
            per[k] = [v] + [0.0] * (n - 1) if k == "distance" else [v] * n
    for i, a in enumerate(axes):
        for k in _PER_AXIS:
            dotted = f"reference.{a}.{k}"
            if dotted in flat or dotted in defaults:
                check = _BY_KEY[f"reference.{k}"].check
                per[k][i] = check(dotted, flat.get(dotted, defaults.get(dotted)))
    tab["file_sha256"] = _file_hash(tab.get("file", ""), tab.get("file_sha256", ""))
    rz = tab.pop("rz_distance")
    if rz:
        if n < 2:
            raise ScenarioError(f"reference.rz_distance (old spelling) moves the second axis; machine {mach.name!r} "
                                f"has only {list(axes)}", "reference.rz_distance")
        d0 = per["distance"][0]
        if d0 == 0:
            raise ScenarioError("reference.rz_distance (old spelling) takes its timing from the first axis's move; "
                                f"got reference.distance=0, reference.rz_distance={rz!r} (new spelling: "
                                "reference.distance = [d1, d2] with per-axis bounds)", "reference.rz_distance")
        scale = abs(rz / d0)
        per["distance"][1] = rz
        for k in _PER_AXIS[1:]:
            per[k][1] = per[k][0] * scale
    return ReferenceSpec(**{k: tuple(v) for k, v in per.items()}, **tab)


def _check_weights(w: Weights, mach: Any) -> None:
    for f in fields(w):
        x = getattr(w, f.name)
        if isinstance(x, tuple) and len(x) != mach.n_axes:
            raise ScenarioError(f"weights.{f.name} must be a scalar or a list of {mach.n_axes} (one per axis "
                                f"{list(mach.axis_names)}); got weights.{f.name}={_r(list(x))}", f"weights.{f.name}")


def parse_scenario(data: Mapping[str, Any] | Scenario) -> Scenario:
    """Check every key and value of a scenario mapping once; the defaults fill what it omits.

    The machine's ``machine.toml`` gives the defaults of its trial (``[reference]``), its encoders'
    resolution, its ``[plant]`` keys and their ranges (``[parameters]``); every check of a value that
    depends on the machine (axis counts, the control period, the stroke and the current limit of the
    reference, the realism effects it can take) is made here, before anything runs.

    Parameters
    ----------
    data : mapping or Scenario
        Top-level keys and tables as in a scenario file (or ``scenario.json``); a
        :class:`Scenario` is returned as it is.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the key, the expectation and the value received.
    """
    if isinstance(data, Scenario):
        return data
    if not isinstance(data, Mapping):
        raise ScenarioError(f"scenario must be a table of keys; got {_r(data)}")
    mach = _scenario_machine(data)
    flat = _flatten(data, mach)
    defaults = _machine_defaults(mach)
    v = {k.key: k.check(k.key, flat.get(k.key, defaults.get(k.key, k.default))) for k in KEYS}
    tables: dict[str, dict[str, Any]] = {}
    for key, val in v.items():
        if "." in key:
            table, sub = key.split(".", 1)
            tables.setdefault(table, {})[sub] = val
    weights = Weights(**tables["weights"])
    _check_weights(weights, mach)
    _check_lifted(v["learner"], weights)
    ref = _reference_spec(tables["reference"], flat, defaults, mach)
    ranges = plant_ranges(mach)
    plant = _plant(flat, ranges) if ranges else ()
    sc = Scenario(trials=v["trials"], structure=v["structure"], differentiator=v["differentiator"],
                  initial=v["initial"], learner=v["learner"], seed=v["seed"], weights=weights, reference=ref,
                  sensor=SensorSpec(**tables["sensor"]), profile=v["profile"],
                  effects=tuple((k[len("effects."):], b) for k, b in flat.items() if k.startswith("effects.")),
                  plant=plant or _machine_plant(mach, flat), machine=v["machine"],
                  controller=v["controller"])
    if ranges and plant:
        _machine_plant(mach, flat)
    _check_machine_plant(sc.machine, sc.plant)
    _check_effect_values(sc.profile, sc.effects_dict, mach)
    _check_motion_fits(ref, mach)
    _check_controller(sc)
    return sc


def validate_scenario(sc: Mapping[str, Any]) -> dict[str, Any]:
    """Check every key and value of a scenario; return its normalised JSON form (:meth:`Scenario.to_dict`)."""
    return parse_scenario(sc).to_dict()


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


def merge_overrides(base: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """``base`` with dotted-key ``overrides`` set (``"sensor.noise"``; ``None`` values skipped).

    The one way flags (:func:`hil.cli.checks.scenario_from`) and sweep keys
    (:mod:`hil.sweep.spec`) change a scenario; the result is checked by :func:`parse_scenario`.
    """
    merged: dict[str, Any] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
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
    return merged


def resolve(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Defaults <- scenario file <- command-line overrides (dotted keys like ``'sensor.noise'``)."""
    return parse_scenario(merge_overrides(load_scenario(path) if path is not None else {}, overrides))


def resolve_scenario(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """:func:`resolve`, in the JSON form of ``scenario.json`` (:meth:`Scenario.to_dict`)."""
    return resolve(path, overrides).to_dict()
