"""The FMU slave: the plant core behind the FMI 2.0 co-simulation interface (pythonfmu).

:class:`MachineSlave` is the class an exported FMU instantiates (:mod:`hil.fmi.build` writes
the FMU; its resources hold the machine folder and ``hil_fmu.json``). It runs the one plant
core, :class:`hil.plant.core.PlantCore`, through :class:`hil.loop.ports.CorePort`: there is
no second physics path.

Sampling semantics (those of the plant core and of :mod:`hil.loop.ports`):

* at the end of initialisation (``fmi2ExitInitializationMode``) the core is built from the
  parameters and a trial starts from rest at tick 0; the outputs hold the reading of tick 0;
* ``fmi2DoStep(t, h)`` needs ``h = n tick`` for a whole ``n >= 1`` and ``t`` at the FMU's
  current tick (``t = start + i tick``); the inputs (currents, A) are held on ticks
  ``i .. i + n - 1`` (zero-order hold of the amplifier) and the outputs are the reading of
  tick ``i + n``, taken before the command of that tick acts;
* anything else (a step that is not a whole number of ticks, a step past the stop time, a
  non-finite input, a parameter set after initialisation) is refused with an
  :class:`FmuError`, whose one-line message the FMI logger receives (pythonfmu reports it
  with status fatal: the instance cannot go on).

A fault latches as in the core: ``fault`` > 0 and the amplifier drives zero from
``fault_tick`` on; the FMU keeps stepping (the plant coasts), as a real machine would.
"""

from __future__ import annotations

import ctypes
import functools
import json
import math
import operator
from pathlib import Path
from typing import Any, Callable
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment

from hil.fmi.wrapper_exit import binaries_of, release_static_state
from hil.fmi.variables import BASE_UNITS, FAULT_CODES, Variable, block_ticks, variable_table

__all__ = ["MachineSlave", "FmuError", "CONFIG_FILE", "MACHINE_DIR", "ticks_of_step"]

#: The FMU's configuration in its resources folder (written by :func:`hil.fmi.build.build_fmu`).
CONFIG_FILE = "hil_fmu.json"
#: The machine folder inside the FMU's resources.
MACHINE_DIR = "hil_machine"

_KINDS = {"Real": Real, "Integer": Integer, "String": String}
_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output, "parameter": Fmi2Causality.parameter,
              "local": Fmi2Causality.local}
_VARIABILITY = {"discrete": Fmi2Variability.discrete, "fixed": Fmi2Variability.fixed}


class FmuError(ValueError):
    """A call the FMU refuses (its message is one line: what was expected, what came)."""


def _guarded(method: Callable[..., Any]) -> Callable[..., Any]:
    """A method pythonfmu's wrapper calls: any exception leaves it as one-line :class:`FmuError`.

    pythonfmu 0.7.0 releases the instance, its class and its log queue once when a call
    raises (``cleanPyObject`` in ``handle_py_exception``) and once more when the instance is
    freed: one more reference to each, taken as the exception leaves, keeps ``fmi2FreeInstance``
    after an error from freeing them twice (a crash). The instance is then never released (a
    leak of one plant per refused call, the price of a clean error).
    """

    @functools.wraps(method)
    def call(self: Any, *args: Any) -> Any:
        try:
            return method(self, *args)
        except Exception as exc:
            for obj in (self, type(self), self.log_queue):
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
            if isinstance(exc, FmuError):
                raise
            raise FmuError(" ".join(f"{type(exc).__name__}: {exc}".split())) from None

    return call


def ticks_of_step(step: float, tick: float) -> int:
    """The whole number of ticks ``n >= 1`` of a communication step ``step = n tick``.

    ``step`` may differ from ``n tick`` by rounding only (1e-9 of a tick: an importer that
    accumulates float seconds); anything else is refused.

    Raises
    ------
    FmuError
    """
    ratio = step / tick if math.isfinite(step) else math.nan
    n = round(ratio) if math.isfinite(ratio) else 0
    if n < 1 or abs(ratio - n) > 1e-9 * max(n, 1):
        raise FmuError(f"communication step size must be a whole multiple of the I/O tick {tick!r} s "
                       f"({1 / tick:g} Hz); got step={step!r} s ({ratio:.6g} ticks)")
    return n


class _Template:
    """What every instance of one FMU shares: its configuration, machine and variable table."""

    def __init__(self, res: Path) -> None:
        from hil.model.machine import load_machine

        try:
            self.config = json.loads((res / CONFIG_FILE).read_text())
        except (OSError, ValueError) as exc:
            raise FmuError(f"the FMU's resources must hold {CONFIG_FILE}; got {res}: {exc}") from None
        self.machine = load_machine(res / self.config.get("machine", MACHINE_DIR))
        table = self.table = variable_table(self.machine, dict(self.config["defaults"]))
        self.starts = tuple(v.start if v.start is not None else MachineSlave._empty(v) for v in table)
        self.of_kind = {k: frozenset(i for i, v in enumerate(table) if v.type == k)
                        for k in ("Real", "Integer", "String", "Boolean")}
        self.vr = {v.name: i for i, v in enumerate(table)}
        self.inputs = [i for i, v in enumerate(table) if v.role == "actuator"]
        #: the Real inputs (the currents): settable in every mode, only their finiteness to check
        self.free_inputs = frozenset(i for i in self.inputs if table[i].causality == "input" and table[i].type == "Real")
        self.role = {r: [i for i, v in enumerate(table) if v.role == r] for r in ("measured", "true", "axis", "applied")}
        # the outputs per group, and the locals of every tick of the last step (one run of value
        # references, tick-major: per tick the measured, true and applied values)
        self.span = {r: (ix[0], ix[-1] + 1) for r, ix in self.role.items()}
        self.block = block_ticks(self.machine)
        ticks = [i for i, v in enumerate(table) if v.role.endswith("_ticks")]
        self.ticks = (ticks[0], ticks[-1] + 1) if ticks else (0, 0)
        if ticks != list(range(*self.ticks)) or any(ix != list(range(*self.span[r])) for r, ix in self.role.items()):
            raise RuntimeError("hil.fmi.variables must list each group of outputs as one run of value references")
        # one FMU, however often extracted (simulate_fmu extracts it at every call): its build id
        self.build = str(self.config.get("build_id") or res)


_TEMPLATES: dict[Path, _Template] = {}
#: Plant cores of ended trials, by (FMU build, parameters): at most :data:`_IDLE_MAX` each.
_IDLE: dict[tuple, list[Any]] = {}
_IDLE_MAX = 2


def _template(res: Path) -> _Template:
    key = res.resolve()
    if key not in _TEMPLATES:
        _TEMPLATES[key] = _Template(key)
    return _TEMPLATES[key]


class MachineSlave(Fmi2Slave):
    """An emulated machine as an FMI 2.0 co-simulation slave (module docstring).

    Parameters
    ----------
    **kwargs
        pythonfmu's: ``instance_name`` and ``resources``, the FMU's resources folder (with
        :data:`CONFIG_FILE` and :data:`MACHINE_DIR`).
    """

    author = "sdff-hil"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        t = _template(Path(self.resources or "."))
        self.config, self.machine, self.table = t.config, t.machine, t.table
        self.modelName = str(t.config["model_name"])
        self.description = str(t.config.get("description") or t.machine.description)
        self.tick = float(t.machine.tick)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=float(t.config.get("stop_time", 2.0)),
                                                    step_size=self.tick)
        self._t = t
        self._values: list[Any] = list(t.starts)
        self._of_kind, self._vr, self._inputs, self._span = t.of_kind, t.vr, t.inputs, t.span
        self._free_inputs = t.free_inputs
        self._block, self._ticks = t.block, t.ticks
        self._block_filled = 0
        self._t0 = 0.0
        self._capacity: int | None = None
        self._port: Any = None
        self._initialized = False

    def _register(self) -> None:
        """pythonfmu's variable objects (only :meth:`to_xml` reads them: get_* / set_* use the table)."""
        if self.vars:
            return
        for i, v in enumerate(self.table):
            self.register_variable(_KINDS[v.type](v.name, causality=_CAUSALITY[v.causality],
                                                  variability=_VARIABILITY[v.variability], description=v.description,
                                                  getter=lambda i=i: self._values[i], setter=lambda x: None),
                                   nested=False)

    @staticmethod
    def _empty(v: Variable) -> Any:
        return {"Real": math.nan, "Integer": 0, "String": ""}[v.type] if v.role != "fault_tick" else -1

    # ------------------------------------------------------------------ the model description
    def to_xml(self, model_options: dict[str, str] = dict()) -> Element:  # noqa: B006 - pythonfmu's signature
        """pythonfmu's model description with units (``UnitDefinitions``), exact start values
        (``repr``) and the ``InitialUnknowns`` FMI 2.0 asks for (the outputs)."""
        self._register()
        root = super().to_xml(model_options)
        units = sorted({v.unit for v in self.table if v.unit})
        defs = Element("UnitDefinitions")
        for u in units:
            SubElement(SubElement(defs, "Unit", {"name": u}), "BaseUnit", BASE_UNITS.get(u, {}))
        kids = list(root)
        root.insert(kids.index(root.find("CoSimulation")) + 1, defs)
        for el, v in zip(root.find("ModelVariables"), self.table):
            typed = el.find(v.type)
            if v.unit:
                typed.set("unit", v.unit)
            if v.type == "Real" and v.start is not None:
                typed.set("start", repr(float(v.start)))
        structure = root.find("ModelStructure")
        init = SubElement(structure, "InitialUnknowns")
        for i, v in enumerate(self.table):
            if v.causality == "output":
                SubElement(init, "Unknown", {"index": str(i + 1)})
        return root

    # ------------------------------------------------------------------ getters and setters
    def _check(self, vrs: list[int], kind: str) -> None:
        if not self._of_kind[kind].issuperset(vrs):
            bad = [vr for vr in vrs if vr not in self._of_kind[kind]]
            raise FmuError(f"value references must name {kind} variables of this FMU; got {bad}")

    @_guarded
    def get_real(self, vrs: list[int]) -> list[float]:
        self._check(vrs, "Real")
        vals = self._values
        return [vals[vr] for vr in vrs]

    @_guarded
    def get_integer(self, vrs: list[int]) -> list[int]:
        self._check(vrs, "Integer")
        return [int(self._values[vr]) for vr in vrs]

    @_guarded
    def get_string(self, vrs: list[int]) -> list[str]:
        self._check(vrs, "String")
        return [str(self._values[vr]) for vr in vrs]

    @_guarded
    def get_boolean(self, vrs: list[int]) -> list[bool]:
        self._check(vrs, "Boolean")
        return []

    def _set(self, vrs: list[int], values: list[Any], kind: str) -> None:
        self._check(vrs, kind)
        for vr, x in zip(vrs, values):
            v = self.table[vr]
            if v.causality == "output":
                raise FmuError(f"{v.name} is an output of this FMU; it cannot be set")
            if v.causality == "parameter" and self._initialized:
                raise FmuError(f"parameter {v.name} must be set before initialisation ends; got {v.name}={x!r} "
                               "in step mode")
            if kind == "Real" and not math.isfinite(x):
                raise FmuError(f"{v.name} must be finite ({v.unit or 'no unit'}); got {v.name}={x!r}")
            self._values[vr] = x

    @_guarded
    def set_real(self, vrs: list[int], values: list[float]) -> None:
        vals = [float(x) for x in values]
        if len(vals) == len(vrs) and self._free_inputs.issuperset(vrs) and all(map(math.isfinite, vals)):
            store = self._values  # the currents of every step: what _set would check, in one pass
            for vr, x in zip(vrs, vals):
                store[vr] = x
            return
        self._set(vrs, vals, "Real")

    @_guarded
    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, [int(x) for x in values], "Integer")

    @_guarded
    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, [str(x) for x in values], "String")

    @_guarded
    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, list(values), "Boolean")

    # ------------------------------------------------------------------ the run
    def parameter(self, name: str) -> Any:
        """The current value of parameter ``name``."""
        return self._values[self._vr[name]]

    @_guarded
    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        """Start time (any finite value: tick ``i`` is at ``start + i tick``) and stop time (the trial's length)."""
        if not math.isfinite(start_time):
            raise FmuError(f"start time must be finite; got startTime={start_time!r}")
        self._t0 = float(start_time)
        self._capacity = None
        if stop_time is not None:
            span = (stop_time - start_time) / self.tick
            if not span >= 0:
                raise FmuError(f"stop time must not precede the start time; got startTime={start_time!r}, "
                               f"stopTime={stop_time!r}")
            self._capacity = max(1, math.ceil(span - 1e-9))

    @_guarded
    def exit_initialization_mode(self) -> None:
        """Build the plant core from the parameters and start the trial (its reading of tick 0)."""
        from hil.loop.ports import CorePort

        key = tuple(self.parameter(n) for n in ("profile", "seed", "stroke", "current_limit", "quantization", "noise",
                                                  "delay"))
        key = (self._t.build, *key)
        idle = _IDLE.get(key)
        core = idle.pop() if idle else self._build_core()  # a core of an ended trial: start() resets it all
        self._core_key = key
        self._port = CorePort(core)
        reading, _ = self._port.start(int(self.parameter("trial")), capacity=self._capacity)
        self._initialized = True
        self._publish(reading)

    def _build_core(self) -> Any:
        from hil.plant.core import PlantCore
        from hil.plant.effects import machine_effects
        from hil.plant.io import SensorModel

        p = self.parameter
        profile = str(p("profile"))
        try:
            effects = machine_effects(self.machine, profile)
            sensor = SensorModel(resolution=float(p("quantization")), noise_std=float(p("noise")),
                                 delay_ticks=int(p("delay")), seed=int(p("seed")))
            if int(p("trial")) < 0:
                raise ValueError(f"trial must be >= 0; got trial={int(p('trial'))}")
            mach = self.machine
            stroke, limit = float(p("stroke")), float(p("current_limit"))
            if (stroke, limit) != (mach.stroke, mach.current_limit):
                mach = mach.with_changes(stroke=stroke, current_limit=limit)
        except ValueError as exc:
            raise FmuError(f"parameters: {exc}") from None
        return PlantCore(machine=mach, sensor=sensor, effects=effects)

    @_guarded
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Hold the inputs for ``step_size / tick`` ticks (module docstring)."""
        port = self._port
        if port is None:
            raise FmuError("doStep needs an initialised FMU (call exitInitializationMode first)")
        n = 1 if step_size == self.tick else ticks_of_step(step_size, self.tick)
        core = port.core
        i = core.tick_index
        if abs(current_time - (self._t0 + i * self.tick)) > 1e-9 * self.tick * max(i, 1):
            raise FmuError(f"doStep must continue from the FMU's time {self._t0 + i * self.tick!r} s "
                           f"(tick {i}); got currentCommunicationPoint={current_time!r}")
        if self._capacity is not None and i + n > self._capacity:
            raise FmuError(f"doStep must stay within the stop time {self._t0 + self._capacity * self.tick!r} s "
                           f"({self._capacity} ticks); got a step of {n} ticks at tick {i}")
        vals = self._values
        reading, _ = port.hold([vals[j] for j in self._inputs], n)
        self._publish(reading, n)
        return True

    def _publish(self, reading: list[float], n: int = 0) -> None:
        """The outputs of the current tick (readings, axes, driven currents, the latched fault) and
        the locals of the ``n`` ticks of the step."""
        vals, span, core = self._values, self._span, self._port.core
        a, b = span["measured"]
        vals[a:b] = reading
        tape = core.tape  # the record up to this tick (the measured and applied rows filled in)
        r = core.tick_index - tape.base
        a, b = span["true"]
        raw = vals[a:b] = tape.raw[r].tolist()
        a, b = span["applied"]
        applied = vals[a:b] = tape.applied[r - 1].tolist() if r > 0 else [0.0] * core.n_actuators
        if n == 1:  # the block of one tick is what was just published (no numpy for one row)
            self._publish_ticks(reading + raw + applied)
        else:
            self._publish_ticks(np.concatenate((tape.meas[r - n + 1:r + 1], tape.raw[r - n + 1:r + 1],
                                                tape.applied[r - n:r]), axis=1).ravel().tolist()
                                if 0 < n <= self._block else [])
        mach = self.machine
        mimo = [reading[j] for j in mach.mimo_sensors]
        a, _ = span["axis"]
        vals[a:a + len(mach.T_y)] = [sum(map(operator.mul, row, mimo)) for row in mach.T_y]
        f = core.fault
        vals[self._vr["fault"]] = 0 if f is None else FAULT_CODES[f.kind]
        vals[self._vr["fault_tick"]] = -1 if f is None else int(f.tick)
        vals[self._vr["fault_reason"]] = "" if f is None else f.reason

    def _publish_ticks(self, flat: list[float]) -> None:
        """``*_ticks[j]``: ``flat`` holds the ticks of the last step, tick-major (NaN beyond them)."""
        vals, a = self._values, self._ticks[0]
        vals[a:a + len(flat)] = flat
        if self._block_filled > len(flat):
            vals[a + len(flat):a + self._block_filled] = [math.nan] * (self._block_filled - len(flat))
        self._block_filled = len(flat)

    @_guarded
    def terminate(self) -> None:
        """End the trial; its plant core serves the next instance of this FMU with the same parameters
        (as one core serves every trial in process: :meth:`PlantCore.start` resets it)."""
        if self._port is not None:
            idle = _IDLE.setdefault(self._core_key, [])
            if len(idle) < _IDLE_MAX:
                idle.append(self._port.core)
        self._port = None
        for lib in binaries_of(self.resources or "."):  # a Python host would crash at exit otherwise
            release_static_state(lib)


