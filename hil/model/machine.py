"""Machines as data: the description of an emulated motion system, read from its machine folder.

A machine folder (``models/<name>/``, as in mujoco_menagerie) holds the MJCF, a
``machine.toml`` naming the actuators, the sensors, the controller's static decoupling
``T_u`` / ``T_y``, the limits, the feedback design data and the linear model, and a README
deriving every parameter. :func:`load_machine` reads it into a :class:`Machine`; the plant
core, the controller block, the ports and the sinks take their channel counts and names
from it and nowhere else.

The decoupled plant is ``G = T_y G_{u -> y} T_u`` (the paper's Fig. 8(c)): the controller's
decoupled inputs (the beam's ``(F_y, T_z)``) are mapped by ``T_u`` to the forces of the MIMO
actuators, and the MIMO sensors' readings by ``T_y`` to the decoupled axes (``(y, R_z)``).

A machine whose MJCF is generated from parameters (the flexible beam) names a ``builder``
in its ``machine.toml``: a function ``builder(base, params) -> Machine`` that derives the MJCF
and the decoupling from the parameters (so a perturbed build stays consistent), starting from
the description ``base`` read from the file.
"""

from __future__ import annotations

import copy
import difflib
import importlib
import importlib.util
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

__all__ = ["Channel", "Actuator", "Sensor", "Machine", "MachineError", "load_machine", "machine_folder",
           "MODELS_DIR", "DEFAULT_MACHINE", "default_description"]

#: The folder of the machine library (``models/`` at the top of the repository links here).
MODELS_DIR: Path = Path(__file__).resolve().parents[1] / "models"
#: The machine emulated by default: the paper's flexible beam.
DEFAULT_MACHINE: str = "flexible_beam"


class MachineError(ValueError):
    """A machine folder or ``machine.toml`` that cannot be used (names the file and the key)."""


@dataclass(frozen=True)
class Channel:
    """A named signal of the machine: a decoupled input or an axis."""

    name: str
    unit: str
    description: str = ""


@dataclass(frozen=True)
class Actuator:
    """A current-driven actuator: ``force = force_constant * current`` on the MJCF actuator ``mjcf``."""

    name: str
    mjcf: str
    force_constant: float
    unit: str = "A"
    description: str = ""


@dataclass(frozen=True)
class Sensor:
    """A displacement sensor: component ``component`` of the MJCF sensor ``mjcf``."""

    name: str
    mjcf: str
    component: int = 0
    unit: str = "m"
    description: str = ""
    resolution: float | None = None  # the encoder's resolution (machine.toml, optional): a scenario's default


def _matrix(value: Any) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(np.asarray(value, dtype=float)))


@dataclass(frozen=True)
class Machine:
    """The description of an emulated machine (module docstring).

    Attributes
    ----------
    name, description : str
    folder : Path or None
        The machine folder (``None`` for a machine built in code).
    mjcf : str
        The MJCF file of the machine, relative to ``folder`` (or the MJCF text itself when
        ``mjcf_text`` is set by a builder).
    tick : float
        I/O tick, s: the sensors are read and the amplifier's command is held per tick.
    control_ts : float
        The controller's sampling time, s (an integer number of ticks).
    stroke : float
        Safety limit on every true sensor reading, m.
    current_limit : float
        The amplifier's clip of every actuator current, A.
    actuators, sensors : tuple
        :class:`Actuator` and :class:`Sensor` in the order of the MJCF's actuators and of the
        plant's readings.
    inputs, axes : tuple of Channel
        The decoupled inputs and outputs of the controller.
    mimo_actuators, mimo_sensors : tuple of int
        Indices of the actuators driven by the controller (rows of ``T_u``) and of the sensors
        it reads (columns of ``T_y``).
    T_u, T_y : tuple of tuples
        The static decoupling (as nested tuples, so that the description is hashable; the
        properties ``Tu`` and ``Ty`` give arrays).
    feedback, feedforward, reference : Mapping
        Design data of the feedback (bandwidth, the rigid-body model), the fixed structure
        (derivative orders) and the machine's default trial.
    linear_model : str or None
        ``"file.py:function"`` in the folder returning the continuous linear model
        (``control.StateSpace`` from the decoupled inputs to the axes).
    params : object or None
        The builder's parameters (e.g. the beam's, from its folder's ``beam_mjcf.py``).
    builder : str or None
        The ``builder`` hook of ``machine.toml`` (``"module:function"``), if the MJCF is built
        from parameters (a scenario's ``[plant]`` table sets them).
    parameters : Mapping
        The ``[parameters]`` table: per builder parameter a scenario's ``[plant]`` table may set,
        ``{"low", "high", "length", "unit"}`` (``length`` 0 for a scalar). Empty: the builder
        checks the keys itself.
    realism : Mapping
        The ``[realism]`` table: the machine's own parts of the realism effects
        (:mod:`hil.plant.effects`): the force-constant mismatch per actuator, the coupling masses
        and where they sit, the floor's direction (module docstring of :mod:`hil.plant.effects`).
    validation : str or None
        The ``validation`` hook of ``machine.toml`` (``"module:function"`` or ``"file.py:function"``):
        the machine's own ``hil validate`` (the beam's Fig. 9 comparison); ``None``: the generic
        :func:`hil.linear.validate_machine.validate_machine`.
    """

    name: str
    tick: float
    control_ts: float
    actuators: tuple[Actuator, ...]
    sensors: tuple[Sensor, ...]
    inputs: tuple[Channel, ...]
    axes: tuple[Channel, ...]
    mimo_actuators: tuple[int, ...]
    mimo_sensors: tuple[int, ...]
    T_u: tuple[tuple[float, ...], ...]
    T_y: tuple[tuple[float, ...], ...]
    stroke: float
    current_limit: float
    mjcf: str = ""
    mjcf_text: str | None = field(default=None, repr=False, compare=False)
    folder: Path | None = None
    description: str = ""
    feedback: Mapping[str, Any] = field(default_factory=dict, compare=False)
    feedforward: Mapping[str, Any] = field(default_factory=dict, compare=False)
    reference: Mapping[str, Any] = field(default_factory=dict, compare=False)
    linear_model: str | None = None
    params: Any = None
    builder: str | None = None
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, compare=False)
    realism: Mapping[str, Any] = field(default_factory=dict, compare=False)
    validation: str | None = None

    def __post_init__(self) -> None:
        _check_machine(self)

    # ------------------------------------------------------------------ counts and names
    @property
    def n_actuators(self) -> int:
        """Number of actuators (all of them, driven or not)."""
        return len(self.actuators)

    @property
    def n_sensors(self) -> int:
        """Number of sensors (all of them, read or not)."""
        return len(self.sensors)

    @property
    def n_axes(self) -> int:
        """Number of decoupled axes (= decoupled inputs)."""
        return len(self.axes)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.axes)

    @property
    def axis_units(self) -> tuple[str, ...]:
        return tuple(c.unit for c in self.axes)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.inputs)

    @property
    def input_units(self) -> tuple[str, ...]:
        return tuple(c.unit for c in self.inputs)

    @property
    def actuator_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    @property
    def sensor_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @property
    def Tu(self) -> np.ndarray:
        """``T_u`` as an array (n_mimo_actuators, n_axes)."""
        return np.array(self.T_u, dtype=float)

    @property
    def Ty(self) -> np.ndarray:
        """``T_y`` as an array (n_axes, n_mimo_sensors)."""
        return np.array(self.T_y, dtype=float)

    @property
    def force_constants(self) -> tuple[float, ...]:
        return tuple(a.force_constant for a in self.actuators)

    @property
    def ticks_per_sample(self) -> int:
        """Ticks per controller sample (``control_ts / tick``, an integer)."""
        return int(round(self.control_ts / self.tick))

    # ------------------------------------------------------------------ physics
    def xml(self) -> str:
        """The machine's MJCF text (the builder's, or the folder's file)."""
        if self.mjcf_text is not None:
            return self.mjcf_text
        self.check_mjcf()
        return self.mjcf_path().read_text()

    def mjcf_path(self) -> Path:
        """The MJCF file in the machine folder."""
        if self.folder is None:
            raise MachineError(f"machine {self.name!r} has no folder; its MJCF is built in code")
        return self.folder / self.mjcf

    def load_mujoco(self) -> Any:
        """Compile the machine's MJCF (``mujoco.MjModel``), with its folder for relative includes."""
        import mujoco

        if self.mjcf_text is None and self.folder is not None:
            self.check_mjcf()
            try:
                return mujoco.MjModel.from_xml_path(str(self.mjcf_path()))
            except ValueError as exc:
                raise MachineError(f"{self.mjcf_path()}: MuJoCo cannot compile the machine's MJCF: "
                                   f"{str(exc).splitlines()[0] if str(exc) else exc}") from None
        return mujoco.MjModel.from_xml_string(self.xml())

    def check_mjcf(self) -> None:
        """Refuse (:class:`MachineError`, one line) a machine whose MJCF file is not in its folder."""
        if self.mjcf_text is None and self.folder is not None and not self.mjcf_path().is_file():
            raise MachineError(f"{self.folder / 'machine.toml'}: mjcf must name the MJCF file of the machine "
                               f"folder; got mjcf = {self.mjcf!r}, and {self.mjcf_path()} is not a file")

    def sensor_indices(self, model: Any) -> list[int]:
        """Indices into ``data.sensordata`` of the machine's sensors, in order."""
        import mujoco

        out = []
        for s in self.sensors:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, s.mjcf)
            if sid < 0:
                raise MachineError(f"machine {self.name!r}: sensors.{s.name}.mjcf must name a sensor of the MJCF; "
                                   f"got {s.mjcf!r}, which it does not have")
            if not 0 <= s.component < int(model.sensor_dim[sid]):
                raise MachineError(f"machine {self.name!r}: sensors.{s.name}.component must be below the sensor's "
                                   f"dimension {int(model.sensor_dim[sid])}; got {s.component}")
            out.append(int(model.sensor_adr[sid]) + s.component)
        return out

    def check_model(self, model: Any) -> None:
        """Check the compiled MJCF against the description (actuator names and order, tick)."""
        import mujoco

        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(model.nu)]
        want = [a.mjcf for a in self.actuators]
        if names != want:
            raise MachineError(f"machine {self.name!r}: actuators must list the MJCF's actuators in order; "
                               f"got {want}, the MJCF has {names}")

    def linear(self) -> Any:
        """The machine's continuous linear model (``control.StateSpace``), from ``linear_model``."""
        if not self.linear_model:
            raise MachineError(f"machine {self.name!r} names no linear_model in its machine.toml")
        sys = _load_callable(self, self.linear_model)(self)
        import control

        if isinstance(sys, control.TransferFunction):  # a transfer function is accepted: its state-space form
            sys = control.ss(sys)
        if not isinstance(sys, control.StateSpace):
            raise MachineError(f"machine {self.name!r}: linear_model {self.linear_model!r} must return a "
                               f"control.StateSpace (or TransferFunction); got {type(sys).__name__}")
        if (sys.ninputs, sys.noutputs) != (self.n_axes, self.n_axes):
            raise MachineError(f"machine {self.name!r}: linear_model {self.linear_model!r} must map the {self.n_axes} "
                               f"decoupled inputs to the {self.n_axes} axes; got {sys.ninputs} inputs, "
                               f"{sys.noutputs} outputs")
        return sys

    def with_changes(self, **changes: Any) -> "Machine":
        """A copy with some fields replaced (checked again)."""
        return replace(self, **changes)

    def describe(self) -> dict[str, Any]:
        """JSON-friendly summary: name, channels, decoupling, rates and limits."""
        return {
            "name": self.name, "folder": None if self.folder is None else str(self.folder),
            "tick_s": self.tick, "control_ts": self.control_ts,
            "actuators": [a.name for a in self.actuators], "sensors": [s.name for s in self.sensors],
            "inputs": [[c.name, c.unit] for c in self.inputs], "axes": [[c.name, c.unit] for c in self.axes],
            "mimo_actuators": list(self.mimo_actuators), "mimo_sensors": list(self.mimo_sensors),
            "T_u": [list(r) for r in self.T_u], "T_y": [list(r) for r in self.T_y],
            "stroke_m": self.stroke, "current_limit_a": self.current_limit,
        }


def _check_machine(m: Machine) -> None:
    """Shapes, indices and positive rates of a description (errors name the field)."""
    where = f"machine {m.name!r}"
    if not m.actuators or not m.sensors or not m.axes:
        raise MachineError(f"{where}: actuators, sensors and decoupling.axes must not be empty")
    for key, val in (("tick", m.tick), ("control_ts", m.control_ts), ("stroke", m.stroke),
                     ("current_limit", m.current_limit)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise MachineError(f"{where}: {key} must be a positive number; got {val!r}")
    ratio = m.control_ts / m.tick
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise MachineError(f"{where}: control period must be a whole number of ticks; got "
                           f"control_ts={m.control_ts!r}, tick={m.tick!r}")
    if len(m.inputs) != len(m.axes):
        raise MachineError(f"{where}: decoupling.inputs and decoupling.axes must have the same length; got "
                           f"{len(m.inputs)} and {len(m.axes)}")
    for key, idx, n in (("actuators", m.mimo_actuators, m.n_actuators), ("sensors", m.mimo_sensors, m.n_sensors)):
        if not idx or len(set(idx)) != len(idx) or not all(0 <= i < n for i in idx):
            raise MachineError(f"{where}: decoupling.{key} must name distinct {key} of the machine; got {idx}")
    Tu, Ty = np.array(m.T_u), np.array(m.T_y)
    if Tu.shape != (len(m.mimo_actuators), m.n_axes) or Ty.shape != (m.n_axes, len(m.mimo_sensors)):
        raise MachineError(f"{where}: T_u must be ({len(m.mimo_actuators)}, {m.n_axes}) and T_y "
                           f"({m.n_axes}, {len(m.mimo_sensors)}); got {Tu.shape} and {Ty.shape}")
    if not (np.isfinite(Tu).all() and np.isfinite(Ty).all()):
        raise MachineError(f"{where}: T_u and T_y must be finite")
    for a in m.actuators:
        if not (math.isfinite(a.force_constant) and a.force_constant > 0):
            raise MachineError(f"{where}: actuators.{a.name}.force_constant must be positive; got {a.force_constant!r}")
    names = [c.name for c in (*m.actuators, *m.sensors)]
    if len(set(names)) != len(names):
        raise MachineError(f"{where}: actuator and sensor names must be unique; got {names}")


# ---------------------------------------------------------------------- loading
def machine_folder(name_or_path: str | Path) -> Path:
    """The folder of a machine: a name of the library (``models/<name>``) or a path to a folder
    (or to its ``machine.toml``)."""
    p = Path(name_or_path)
    if p.name == "machine.toml":
        p = p.parent
    if isinstance(name_or_path, str) and "/" not in name_or_path and not p.exists():
        p = MODELS_DIR / name_or_path
    if not (p / "machine.toml").is_file():
        known = sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())
        raise MachineError(f"machine must be a machine folder with a machine.toml or one of {known}; "
                           f"got {str(name_or_path)!r}")
    return p.resolve()


def _load_callable(m: Machine | None, spec: str, folder: Path | None = None) -> Callable[..., Any]:
    """``"module:attr"`` (importable) or ``"file.py:attr"`` (in the machine folder)."""
    mod_name, _, attr = spec.partition(":")
    if not attr:
        raise MachineError(f"a hook must be 'module:function' or 'file.py:function'; got {spec!r}")
    folder = folder if folder is not None else (m.folder if m is not None else None)
    if mod_name.endswith(".py"):
        if folder is None:
            raise MachineError(f"hook {spec!r} names a file, but the machine has no folder")
        path = folder / mod_name
        sp = importlib.util.spec_from_file_location(f"_machine_{folder.name}_{path.stem}", path)
        if sp is None or sp.loader is None or not path.is_file():
            raise MachineError(f"hook {spec!r}: no file {path}")
        mod = importlib.util.module_from_spec(sp)
        sp.loader.exec_module(mod)
    else:
        mod = importlib.import_module(mod_name)
    try:
        return getattr(mod, attr)
    except AttributeError:
        raise MachineError(f"hook {spec!r}: {mod_name} has no {attr!r}") from None


def _channels(doc: Mapping[str, Any], key: str, where: str) -> tuple[Channel, ...]:
    items = doc.get(key, [])
    if not isinstance(items, list) or not all(isinstance(c, dict) and "name" in c for c in items):
        raise MachineError(f"{where}: decoupling.{key} must be a list of {{name, unit}} tables; got {items!r}")
    return tuple(Channel(str(c["name"]), str(c.get("unit", "")), str(c.get("description", ""))) for c in items)


def _positive(table: Mapping[str, Any], key: str, where: str, default: Any = None, *, what: str = "") -> float:
    """``table[key]`` as a positive finite float; else one line naming the file and the key."""
    v = table.get(key, default)
    if v is None:
        raise MachineError(f"{where}: a required key is missing: {key!r}")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(float(v)) and v > 0):
        raise MachineError(f"{where}: {key} must be a positive number{what}; got {key} = {v!r}")
    return float(v)


def _table_list(doc: Mapping[str, Any], key: str, where: str) -> list[Mapping[str, Any]]:
    items = doc.get(key)
    if items is None:
        raise MachineError(f"{where}: a required key is missing: {key!r}")
    if not isinstance(items, list) or not items or not all(isinstance(t, dict) and "name" in t for t in items):
        raise MachineError(f"{where}: {key} must be a non-empty list of [[{key}]] tables, each with a name; "
                           f"got {key} = {_short(items)}")
    return items


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 80 else r[:77] + "..."


def _parameters(doc: Mapping[str, Any], where: str) -> dict[str, dict[str, Any]]:
    """The ``[parameters]`` table: per builder parameter its range ``{low, high, length, unit}``, or its ``unit``
    alone (a machine whose builder checks the values itself: ``low`` and ``high`` are then ``None``)."""
    table = doc.get("parameters", {})
    if not isinstance(table, dict):
        raise MachineError(f"{where}: parameters must be a table of {{low, high}} tables; got {_short(table)}")
    out = {}
    for name, spec in table.items():
        key = f"parameters.{name}"
        if not isinstance(spec, dict):
            raise MachineError(f"{where}: {key} must be a table {{low, high[, length, unit]}}; got {_short(spec)}")
        lo, hi, n = spec.get("low"), spec.get("high"), spec.get("length", 0)
        unit = spec.get("unit", "")
        if not isinstance(unit, str):
            raise MachineError(f"{where}: {key}.unit must be a string; got {unit!r}")
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise MachineError(f"{where}: {key}.length must be a whole number >= 0 (0: a scalar); got {n!r}")
        if lo is None and hi is None:  # a unit only: the builder checks the value
            out[str(name)] = {"low": None, "high": None, "length": n, "unit": unit}
            continue
        ok = all(not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in (lo, hi))
        if not ok or lo > hi:
            raise MachineError(f"{where}: {key}.low and .high must be finite numbers with low <= high; got "
                               f"low = {lo!r}, high = {hi!r}")
        out[str(name)] = {"low": float(lo), "high": float(hi), "length": n, "unit": unit}
    ranged = [k for k, v in out.items() if v["low"] is not None]
    if ranged and len(ranged) != len(out):
        bare = sorted(set(out) - set(ranged))
        raise MachineError(f"{where}: every [parameters] entry must give low and high, or none (a unit only, the "
                           f"builder checking the values); got ranges for {ranged} and none for {bare}")
    return out


def _actuators(doc: Mapping[str, Any], where: str) -> tuple[Actuator, ...]:
    return tuple(Actuator(str(a["name"]), str(a.get("mjcf", a["name"])),
                          _positive(a, "force_constant", where, 1.0, what=f" (actuators.{a['name']}, N per A)"),
                          description=str(a.get("description", ""))) for a in _table_list(doc, "actuators", where))


def _sensors(doc: Mapping[str, Any], where: str) -> tuple[Sensor, ...]:
    out = []
    for s in _table_list(doc, "sensors", where):
        comp = s.get("component", 0)
        if isinstance(comp, bool) or not isinstance(comp, int) or comp < 0:
            raise MachineError(f"{where}: sensors.{s['name']}.component must be a whole number >= 0; got {comp!r}")
        res = s.get("resolution")
        out.append(Sensor(str(s["name"]), str(s.get("mjcf", s["name"])), comp, unit=str(s.get("unit", "m")),
                          description=str(s.get("description", "")),
                          resolution=None if res is None else _positive(s, "resolution", where,
                                                                        what=f" (sensors.{s['name']}, m)")))
    return tuple(out)


#: The keys a ``machine.toml`` may hold, per table (``[[actuators]]`` / ``[[sensors]]``: per entry); any other
#: key is refused (a misspelt key would otherwise be ignored and its default used silently).
KNOWN_KEYS: dict[str, tuple[str, ...]] = {
    "": ("name", "description", "mjcf", "builder", "tick_hz", "control_hz", "stroke", "current_limit",
         "linear_model", "actuators", "sensors", "decoupling", "feedback", "feedforward", "reference",
         "parameters", "realism", "validation", "fmi"),
    "fmi": ("variables",),
    "actuators": ("name", "mjcf", "force_constant", "description"),
    "sensors": ("name", "mjcf", "component", "unit", "resolution", "description"),
    "decoupling": ("inputs", "axes", "actuators", "sensors", "T_u", "T_y"),
    "decoupling.inputs": ("name", "unit", "description"),
    "decoupling.axes": ("name", "unit", "description"),
    "feedback": ("bandwidth_hz", "modulus_margin_db", "design", "rigid_body", "damping", "stiffness", "notch_hz"),
    "feedforward": ("orders", "structure"),
    "reference": ("distance", "v_max", "a_max", "j_max", "s_max", "t_start", "duration"),
    "reference.AXIS": ("distance", "v_max", "a_max", "j_max", "s_max"),
    "parameters.*": ("low", "high", "length", "unit"),
    "realism": ("kf_gain", "coupling_masses", "coupling_x", "mass_placement", "floor_direction",
                "actuation_delay_ticks", "measurement_delay_ticks", "amplifier_bandwidth_hz", "sensor_quantization",
                "noise_white_std", "noise_drift_std", "noise_drift_corner_hz", "floor_velocity_rms", "floor_band_hz",
                "kf_curvature"),
}


def _refuse_unknown(table: Any, section: str, where: str, *, extra: tuple[str, ...] = (),
                    label: str | None = None) -> None:
    """One line naming the first key of ``table`` that :data:`KNOWN_KEYS` [section] does not list."""
    if not isinstance(table, dict):
        return
    known = KNOWN_KEYS[section] + tuple(extra)
    for key in table:
        if key not in known:
            near = difflib.get_close_matches(str(key), known, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            name = f"{label or section}.{key}" if (label or section) else str(key)
            raise MachineError(f"{where}: unknown key {name!r}{hint}; the known keys are {', '.join(known)}")


def _check_keys(doc: Mapping[str, Any], where: str) -> None:
    """Refuse every key of ``machine.toml`` the loader does not read (:data:`KNOWN_KEYS`)."""
    _refuse_unknown(doc, "", where)
    for section in ("actuators", "sensors"):
        items = doc.get(section)
        for k, item in enumerate(items if isinstance(items, list) else []):
            label = f"{section}.{item.get('name', k)}" if isinstance(item, dict) else section
            _refuse_unknown(item, section, where, label=label)
    dec = doc.get("decoupling")
    _refuse_unknown(dec, "decoupling", where)
    for key in ("inputs", "axes"):
        items = dec.get(key) if isinstance(dec, dict) else None
        for item in items if isinstance(items, list) else []:
            _refuse_unknown(item, f"decoupling.{key}", where)
    for section in ("feedback", "feedforward", "realism", "fmi"):  # [fmi]: a foreign FMU's variable names
        _refuse_unknown(doc.get(section), section, where)
    axes = dec.get("axes") if isinstance(dec, dict) else None
    names = tuple(str(a["name"]) for a in axes if isinstance(a, dict) and "name" in a) if isinstance(axes, list) else ()
    ref = doc.get("reference")
    _refuse_unknown(ref, "reference", where, extra=names)
    for a in names:  # a [reference.AXIS] table sets the distance and the bounds of one axis
        sub = ref.get(a) if isinstance(ref, dict) else None
        _refuse_unknown(sub, "reference.AXIS", where, label=f"reference.{a}")
    params = doc.get("parameters")
    for name, spec in (params.items() if isinstance(params, dict) else ()):
        _refuse_unknown(spec, "parameters.*", where, label=f"parameters.{name}")


def _from_toml(doc: Mapping[str, Any], folder: Path) -> Machine:
    where = str(folder / "machine.toml")
    try:
        acts, sens = _actuators(doc, where), _sensors(doc, where)
        dec = doc["decoupling"]
        if not isinstance(dec, dict):
            raise MachineError(f"{where}: decoupling must be a table; got decoupling = {_short(dec)}")
        an, sn = [a.name for a in acts], [s.name for s in sens]
        for key, names in (("actuators", an), ("sensors", sn)):
            unknown = [n for n in dec.get(key, names) if n not in names]
            if unknown:
                raise MachineError(f"{where}: decoupling.{key} must name {key} of the machine {names}; got {unknown}")
        mimo_a = tuple(an.index(n) for n in dec.get("actuators", an))
        mimo_s = tuple(sn.index(n) for n in dec.get("sensors", sn))
        for key in ("feedback", "feedforward", "reference", "realism"):
            if not isinstance(doc.get(key, {}), dict):
                raise MachineError(f"{where}: {key} must be a table; got {key} = {_short(doc[key])}")
        _check_keys(doc, where)
        return Machine(
            name=str(doc.get("name", folder.name)), description=str(doc.get("description", "")), folder=folder,
            mjcf=str(doc["mjcf"]), tick=1.0 / _positive(doc, "tick_hz", where, what=" (Hz)"),
            control_ts=1.0 / _positive(doc, "control_hz", where, what=" (Hz)"),
            stroke=_positive(doc, "stroke", where, what=" (m)"),
            current_limit=_positive(doc, "current_limit", where, what=" (A)"), actuators=acts, sensors=sens,
            inputs=_channels(dec, "inputs", where), axes=_channels(dec, "axes", where),
            mimo_actuators=mimo_a, mimo_sensors=mimo_s, T_u=_matrix(dec["T_u"]), T_y=_matrix(dec["T_y"]),
            feedback=dict(doc.get("feedback", {})), feedforward=dict(doc.get("feedforward", {})),
            reference=dict(doc.get("reference", {})), linear_model=doc.get("linear_model"),
            builder=None if doc.get("builder") is None else str(doc["builder"]),
            parameters=_parameters(doc, where), realism=dict(doc.get("realism", {})),
            validation=None if doc.get("validation") is None else str(doc["validation"]))
    except KeyError as exc:
        raise MachineError(f"{where}: a required key is missing: {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, MachineError):
            if str(exc).startswith(where):
                raise
            raise MachineError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None
        raise MachineError(f"{where}: {exc}") from None


#: Largest machine.toml read, bytes (a description is a few kB).
MAX_MACHINE_TOML_BYTES: int = 1 << 20


def _read_toml(doc_path: Path) -> dict[str, Any]:
    """``machine.toml`` parsed; every failure one :class:`MachineError` line naming the file."""
    try:
        data = doc_path.read_bytes()[:MAX_MACHINE_TOML_BYTES + 1]
    except OSError as exc:
        raise MachineError(f"{doc_path} must be readable; got {exc.strerror or exc}") from None
    if len(data) > MAX_MACHINE_TOML_BYTES:
        raise MachineError(f"{doc_path} must be at most {MAX_MACHINE_TOML_BYTES} bytes; it is larger")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise MachineError(f"{doc_path} must be UTF-8 text; got byte 0x{data[exc.start]:02x} at offset {exc.start} "
                           f"(line {line})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MachineError(f"{doc_path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise MachineError(f"{doc_path}: its arrays or inline tables are nested too deeply to parse (a "
                           "machine.toml nests tables a few levels at most)") from None


#: The description read from a folder's machine.toml, with the file's (mtime, size) it was read at: a
#: machine.toml changed in a running process is read again.
_CACHE: dict[Path, tuple[Any, Machine]] = {}
_DOCS: dict[Path, tuple[tuple[int, int], dict[str, Any]]] = {}


def _read_doc(doc_path: Path) -> dict[str, Any]:
    """``machine.toml`` parsed, memoised per file while its modification time and size stay the same.

    A campaign's set-up asks for its machine several times; each caller gets its own copy
    of the parsed document (a caller that changes it changes no other's).
    """
    try:
        st = doc_path.stat()
    except OSError:
        st = None
    key = None if st is None else (st.st_mtime_ns, st.st_size)
    hit = _DOCS.get(doc_path)
    if key is None or hit is None or hit[0] != key:
        doc = _read_toml(doc_path)
        if key is None:
            return doc
        hit = _DOCS[doc_path] = (key, doc)
    return copy.deepcopy(hit[1])


def default_description() -> Machine:
    """The default machine's description as its ``machine.toml`` reads (no builder run, no physics)."""
    folder = machine_folder(DEFAULT_MACHINE)
    return _cached(folder, None)


def _stamp(doc_path: Path) -> Any:
    try:
        st = doc_path.stat()
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size)


def _cached(folder: Path, doc: dict[str, Any] | None) -> Machine:
    """The description of ``folder`` (``doc``: its parsed machine.toml, read if None), cached per file stamp."""
    stamp = _stamp(folder / "machine.toml")
    hit = _CACHE.get(folder)
    if hit is None or stamp is None or hit[0] != stamp:
        m = _from_toml(_read_doc(folder / "machine.toml") if doc is None else doc, folder)
        if stamp is None:
            return m
        hit = _CACHE[folder] = (stamp, m)
    return hit[1]


def load_machine(name_or_path: str | Path | Machine | None = None, params: Any = None) -> Machine:
    """The :class:`Machine` of a machine folder (a library name or a path); default the beam.

    Parameters
    ----------
    name_or_path : str, Path or Machine, optional
        ``"flexible_beam"``, ``"two_mass"``, a folder, or its ``machine.toml``; a Machine is
        returned as it is (with ``params`` applied through its builder).
    params : object, optional
        Parameters for the machine's builder (a mapping of its fields, e.g. a scenario's
        ``[plant]`` table, or the builder's own parameter object); a machine without a builder
        refuses them.
    """
    if isinstance(name_or_path, Machine):
        if params is None:
            return name_or_path
        name_or_path = name_or_path.folder or name_or_path.name
    folder = machine_folder(DEFAULT_MACHINE if name_or_path is None else name_or_path)
    doc = _read_doc(folder / "machine.toml")
    base = _cached(folder, doc)
    builder = doc.get("builder")
    if builder:
        return _load_callable(None, str(builder), folder)(base, params)
    if params is not None:
        raise MachineError(f"machine {base.name!r} has no builder; it takes no params (got params={params!r})")
    return base
