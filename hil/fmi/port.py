"""Import: any FMI 2.0 co-simulation FMU as a plant port (``--plant fmi://PATH.fmu``).

:class:`FmiPort` implements :class:`hil.loop.ports.PlantPort` with FMPy: it loads the FMU's
binary, instantiates it once per trial and steps it so that every reading of the trial
crosses the FMI interface (the record at every tick is what the learning loop evaluates,
e(t)). The plant port's sampling semantics carry over: ``start`` ends initialisation and
returns the outputs, the reading of tick 0; ``hold(c, n)`` sets the inputs once (the FMU holds
them over a step: a zero-order hold) and returns the reading of tick ``i + n``. It steps:

* with ``fmi2DoStep`` of up to the FMU's ``block_ticks`` ticks when the FMU keeps every tick of
  a step in locals ``<output>_ticks[j]`` (an exported FMU: :mod:`hil.fmi.variables`), reading
  those once per step;
* else (a foreign FMU) with ``fmi2DoStep`` of one tick, reading the outputs after each.

Which FMU variables are the machine's channels comes from a machine description
(:func:`hil.model.machine.load_machine`), looked up in this order:

1. the ``machine`` argument (a machine name or folder);
2. the FMU's ``resources/hil_machine/`` (an FMU exported by ``hil fmu export``);
3. a ``machine.toml`` next to the FMU (its folder is the machine folder).

The FMU is untrusted input: its archive is checked and extracted with limits
(:mod:`hil.fmi.archive`), its binary for this platform is loaded (or refused: "no loadable
binary") *before* its machine description is read, and a description found in the FMU or next
to it (2., 3.) whose ``machine.toml`` names Python hooks is refused unless
``trust_machine_code=True`` (``--trust-machine-code``; :mod:`hil.model.trust`). Loading the
binary runs the FMU's own code: that is what importing an FMU means (an FMU made by
pythonfmu, as ``hil fmu export`` makes them, runs Python by design).

By default a channel's FMU variable has the channel's name (actuators: inputs, sensors:
outputs); a ``[fmi]`` table in ``machine.toml`` renames them and names the optional ones::

    [fmi]
    variables = { u1 = "F_left", s1 = "x_left" }   # channel -> FMU variable
    trial = "trial"          # Integer parameter set to the trial index (if the FMU has it)

Optional outputs, used when present: ``<sensor>_true`` (true readings), ``<actuator>_applied``
(driven currents; else the commanded ones are recorded), ``fault`` / ``fault_tick`` /
``fault_reason`` (the FMU's latched fault, :data:`hil.fmi.variables.FAULT_CODES`). An FMU
without a ``fault`` output gets the machine's stroke limit applied by the port to its
readings (a non-finite or out-of-stroke reading ends the trial with the reason texts of
:mod:`hil.plant.safety`); the port cannot switch such an FMU's drive off.
"""

from __future__ import annotations

import ctypes
import os
import itertools
import math
import re
import shutil
import tempfile
import tomllib
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from hil.fmi.archive import FmuArchiveError, extract_fmu, inspect_fmu
from hil.fmi.variables import APPLIED_SUFFIX, FAULT_KINDS_BY_CODE, TRUE_SUFFIX, tick_name
from hil.fmi.wrapper_exit import release_static_state
from hil.loop.ports import PortRecord
from hil.loop.transports import Transport, register_transport
from hil.plant.safety import Fault, non_finite_reason, stroke_reason

__all__ = ["FmiPort", "FmiError", "FmiTransport", "open_fmi_port", "fmu_path"]


_PY_ERROR = re.compile(r"(\w+)\((['\"])(.*)\2\)\s*$")


class FmiError(ValueError):
    """An FMU that cannot serve as the plant, or a call it refused (one line: expected, got)."""


def fmu_path(address: str) -> Path:
    """The FMU file of an address ``fmi://PATH.fmu`` (``PATH`` relative to the working folder)."""
    if not isinstance(address, str) or not address.startswith("fmi://") or len(address) <= len("fmi://"):
        raise FmiError(f"plant must be fmi://PATH.fmu; got plant={address!r}")
    return Path(address[len("fmi://"):])


def _check_file(path: Path) -> None:
    if not path.exists():
        raise FmiError(f"plant must name an existing FMU file; got {str(path)!r}, which does not exist")
    if not path.is_file():
        raise FmiError(f"plant must name an FMU file; got {str(path)!r}, which is a folder")
    try:
        inspect_fmu(path)
    except FmuArchiveError as exc:
        raise FmiError(f"plant must name an FMU (a zip archive with a modelDescription.xml): {exc}") from None


def _read_description(path: Path, extracted: Path | None = None) -> Any:
    from fmpy import read_model_description
    from fmpy.model_description import ValidationError

    try:
        md = read_model_description(str(path if extracted is None else extracted), validate=True)
    except ValidationError as exc:
        raise FmiError(f"plant must be a valid FMU; {str(path)!r} has problems in its modelDescription.xml: "
                       + "; ".join(str(p) for p in exc.problems)) from None
    except Exception as exc:  # lxml / zip errors: not an FMU
        raise FmiError(f"plant must be a valid FMU; cannot read the modelDescription.xml of {str(path)!r}: "
                       f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise FmiError(f"plant must be an FMI 2.0 co-simulation FMU; got {str(path)!r} with fmiVersion="
                       f"{md.fmiVersion!r}{'' if md.coSimulation is not None else ' and no CoSimulation'}")
    return md


def _fmi_table(folder: Path) -> dict[str, Any]:
    """The ``[fmi]`` table of the machine's ``machine.toml`` (empty when absent)."""
    p = folder / "machine.toml"
    try:
        doc = tomllib.loads(p.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise FmiError(f"{p} must be a readable UTF-8 TOML file; {type(exc).__name__}: "
                       f"{' '.join(str(exc).split())}") from None
    fmi = doc.get("fmi", {})
    if not isinstance(fmi, dict) or not isinstance(fmi.get("variables", {}), dict):
        raise FmiError(f"{folder / 'machine.toml'}: [fmi] must be a table with a 'variables' table; got {fmi!r}")
    return fmi


class FmiPort:
    """An FMI 2.0 co-simulation FMU as a plant port (module docstring).

    Parameters
    ----------
    path : path
        The FMU file.
    machine : str or Path, optional
        The machine description (a name or folder); default: in the FMU, then next to it.
    parameters : dict, optional
        FMU parameters to set before every trial (name -> value; each must be a parameter
        of the FMU).
    instance_name : str
    per_tick : bool
        Step one tick at a time even when the FMU keeps every tick of a longer step (the
        ``*_ticks[j]`` locals of an exported FMU); the records are the same.
    trust_machine_code : bool, optional
        Run the Python hooks of a machine description found in the FMU or next to it
        (:mod:`hil.model.trust`); default the process-wide setting (off:
        :func:`hil.model.trust.set_trust_machine_code`). A ``machine`` given here is trusted.

    Attributes
    ----------
    machine : hil.model.machine.Machine
    model_description : fmpy.model_description.ModelDescription
    parameter_names : set of str
        The FMU's parameters.
    block_ticks : int
        Ticks of a step whose every reading the FMU keeps (0: none; the port then steps one
        tick at a time).
    """

    def __init__(self, path: str | Path, *, machine: Any = None, parameters: dict[str, Any] | None = None,
                 instance_name: str = "hil", per_tick: bool = False, trust_machine_code: bool | None = None) -> None:
        self.path = Path(path)
        self.per_tick = bool(per_tick)
        self.trust_machine_code = trust_machine_code
        _check_file(self.path)
        self._tmp = Path(tempfile.mkdtemp(prefix="hil_fmi_"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self._fmu: Any = None
        try:
            try:
                self._dir = extract_fmu(self.path, self._tmp / "fmu")
            except FmuArchiveError as exc:
                raise FmiError(f"plant must name an FMU that can be extracted: {exc}") from None
            self.model_description = md = _read_description(self.path, self._dir)
            self._vars = {v.name: v for v in md.modelVariables}
            self.parameter_names = {v.name for v in md.modelVariables if v.causality == "parameter"}
            self._open_binary(instance_name)  # "no loadable binary" before any machine code is read
            self.machine, fmi = self._machine(machine)
            self._map(fmi)
            self.parameters: dict[str, Any] = {}
            self.set_parameters(parameters or {})
            self._load(instance_name)
        except BaseException:
            if self._fmu is not None:
                try:
                    release_static_state(self._fmu.dll)
                    self._fmu.freeLibrary()
                except Exception:  # pragma: no cover - unloading after a refusal
                    pass
                self._fmu = None
            self._cleanup()
            raise
        self._component: Any = None
        self._broken = False
        self._started = False
        self._messages: list[str] = []
        self._rows: list[list[float]] = []
        self._capacity = 0

    # ------------------------------------------------------------------ set-up
    def _machine(self, machine: Any) -> tuple[Any, dict[str, Any]]:
        from hil.model.machine import MachineError, load_machine
        from hil.model.trust import check_machine_code

        inside = self._dir / "resources" / "hil_machine"
        beside = self.path.resolve().parent
        if machine is not None:
            where = machine
        elif (inside / "machine.toml").is_file():
            where = inside
        elif (beside / "machine.toml").is_file():
            where = beside
        else:
            raise FmiError(f"plant {str(self.path)!r} needs a machine description: none in the FMU's "
                           f"resources/hil_machine/ and no machine.toml next to it in {str(beside)!r}")
        try:
            if machine is None:  # a description from the FMU or beside it is data, not the user's choice
                origin = (f"plant {str(self.path)!r} (its resources/hil_machine/)" if where == inside else
                          f"plant {str(self.path)!r} (the machine.toml next to it)")
                check_machine_code(where, origin=origin, trust=self.trust_machine_code)
            mach = load_machine(where)
        except MachineError as exc:
            raise FmiError(f"the machine description of plant {str(self.path)!r}: {exc}") from None
        return mach, _fmi_table(mach.folder) if mach.folder is not None else {}

    def _map(self, fmi: dict[str, Any]) -> None:
        """Value references of the channels; the declared ones must exist with the right causality."""
        names = dict(fmi.get("variables", {}))
        mach, have = self.machine, self._vars
        fmu_name = {c: str(names.get(c, c)) for c in (*mach.actuator_names, *mach.sensor_names)}
        missing = [f"{fmu_name[c]} (input, actuator {c})" for c in mach.actuator_names
                   if not self._is(fmu_name[c], "input", "Real")]
        missing += [f"{fmu_name[c]} (output, sensor {c})" for c in mach.sensor_names
                    if not self._is(fmu_name[c], "output", "Real")]
        if missing:
            raise FmiError(f"plant {str(self.path)!r} must declare the channels of machine {mach.name!r} as Real "
                           f"FMU variables; missing or of another kind: {', '.join(missing)}")
        self._in_vr = [have[fmu_name[c]].valueReference for c in mach.actuator_names]
        meas = [have[fmu_name[c]].valueReference for c in mach.sensor_names]
        true = [fmu_name[c] + TRUE_SUFFIX for c in mach.sensor_names]
        app = [fmu_name[c] + APPLIED_SUFFIX for c in mach.actuator_names]
        self.has_true = all(self._is(n, "output", "Real") for n in true)
        self.has_applied = all(self._is(n, "output", "Real") for n in app)
        out = meas + ([have[n].valueReference for n in true] if self.has_true else [])
        out += [have[n].valueReference for n in app] if self.has_applied else []
        self._out_vr = out
        chans = [fmu_name[c] for c in mach.sensor_names] + (true if self.has_true else []) + (
            app if self.has_applied else [])
        K = 0  # the FMU's locals with every tick of the last step (hil.fmi.variables._tick_block), if any
        while K < 4096 and all(self._is(tick_name(c, K + 1), "local", "Real") for c in chans):
            K += 1
        self.block_ticks = K
        self._block_names = chans
        self._blocks: dict[int, tuple[Any, Any]] = {}
        self.has_fault = self._is("fault", "output", "Integer") and self._is("fault_tick", "output", "Integer")
        self._fault_vr = [have["fault"].valueReference, have["fault_tick"].valueReference] if self.has_fault else []
        self._reason_vr = ([have["fault_reason"].valueReference]
                           if self._is("fault_reason", "output", "String") else [])
        trial = str(fmi.get("trial", "trial"))
        self._trial_vr = have[trial].valueReference if self._is(trial, "parameter", "Integer") else None

    def _is(self, name: str, causality: str, typ: str) -> bool:
        v = self._vars.get(name)
        return v is not None and v.causality == causality and v.type == typ

    def set_parameters(self, parameters: dict[str, Any]) -> None:
        """FMU parameters to set before every trial (each must be a parameter of the FMU, of its type)."""
        for name, value in parameters.items():
            v = self._vars.get(name)
            if v is None or v.causality != "parameter":
                raise FmiError(f"parameters must name parameters of plant {str(self.path)!r} "
                               f"({sorted(self.parameter_names)}); got {name!r}")
            conv = {"Real": float, "Integer": int, "Boolean": bool, "String": str}.get(v.type)
            if conv is None:
                raise FmiError(f"parameter {name} of plant {str(self.path)!r} has type {v.type}, which the port "
                               "cannot set")
            val = conv(value)
            if v.type == "Real" and not math.isfinite(val):
                raise FmiError(f"parameter {name} must be finite; got {name}={value!r}")
            self.parameters[name] = val

    def _open_binary(self, instance_name: str) -> None:
        """Load the FMU's binary for this platform (FMPy's FMU2Slave), or refuse: no loadable binary."""
        from fmpy.fmi2 import FMU2Slave

        md = self.model_description
        cwd = os.open(".", os.O_RDONLY)  # FMPy changes into the binary's folder and, when the load fails,
        try:                              # stays there (a folder removed with the extraction)
            self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(self._dir),
                                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
        except Exception as exc:  # no binary for this platform, or it does not load
            raise FmiError(f"plant {str(self.path)!r} must have a loadable binary for this platform: "
                           f"{' '.join(str(exc).split())}") from None
        finally:
            os.fchdir(cwd)
            os.close(cwd)

    def _load(self, instance_name: str) -> None:
        f = self._fmu._functions
        self._do_step, self._get_real, self._set_real = f["fmi2DoStep"], f["fmi2GetReal"], f["fmi2SetReal"]
        self._get_integer = f["fmi2GetInteger"]
        self._fault_arr = (ctypes.c_uint * 2)(*(self._fault_vr or [0, 0]))
        self._fault_buf = (ctypes.c_int * 2)()
        n_in, n_out = len(self._in_vr), len(self._out_vr)
        self._in_arr = (ctypes.c_uint * n_in)(*self._in_vr)
        self._in_buf = (ctypes.c_double * n_in)()
        self._out_arr = (ctypes.c_uint * n_out)(*self._out_vr)
        self._out_buf = (ctypes.c_double * n_out)()
        self._callbacks = self._make_callbacks()

    def _make_callbacks(self) -> Any:
        """FMI callbacks whose logger keeps the FMU's messages (the error of a refused call)."""
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy.fmi1 import calloc, free

        def log(_env: Any, _name: Any, status: int, _cat: Any, message: bytes) -> None:
            if status >= 2:  # discard, error, fatal
                self._messages.append(message.decode("utf-8", "replace"))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # pragma: no cover - FMPy's proxy only formats printf arguments
            pass
        self._log_fn = log
        return cb

    # ------------------------------------------------------------------ errors
    def _fail(self, what: str, exc: BaseException | None = None) -> FmiError:
        """An FmiError for a refused call, with the FMU's last message in one line."""
        self._broken = True
        msg = self._messages[-1] if self._messages else (str(exc) if exc is not None else "no message")
        msg = " ".join(msg.split())
        m = _PY_ERROR.search(msg)  # pythonfmu: "Fatal py exception encountered: [doStep] ... FmuError('...')"
        return FmiError(f"plant {str(self.path)!r} refused {what}: {m.group(3) if m else msg}")

    def _call(self, what: str, f: Any, *args: Any) -> Any:
        try:
            return f(*args)
        except Exception as exc:
            raise self._fail(what, exc) from None

    # ------------------------------------------------------------------ the port
    def start(self, trial_index: int, *, capacity: int) -> tuple[list[float], Fault | None]:
        """A new trial from rest: (re)instantiate, set the parameters and the trial index, initialise."""
        from fmpy.fmi2 import fmi2Integer, fmi2ValueReference

        fmu = self._fmu
        if self._component is not None and self._broken:  # after a refused call only freeing is allowed
            fmu.fmi2FreeInstance(self._component)
            self._component = None
        self._messages.clear()
        self._broken = False
        if self._component is not None:  # the last trial ends (terminate), the instance restarts (reset)
            if self._started:
                self._call("fmi2Terminate", fmu.terminate)
            self._call("fmi2Reset", fmu.reset)
        else:
            self._call("fmi2Instantiate", fmu.instantiate, False, self._callbacks, True)
            self._component = fmu.component
        self._started = False
        tick = self.machine.tick
        self._capacity = int(capacity)
        for name, val in self.parameters.items():
            self._set_one(name, val)
        if self._trial_vr is not None:
            self._call("the trial index", fmu.fmi2SetInteger, fmu.component,
                       (fmi2ValueReference * 1)(self._trial_vr), 1, (fmi2Integer * 1)(int(trial_index)))
        self._call("fmi2SetupExperiment", fmu.setupExperiment, None, 0.0, self._capacity * tick)
        self._call("fmi2EnterInitializationMode", fmu.enterInitializationMode)
        self._call("fmi2ExitInitializationMode", fmu.exitInitializationMode)
        self._started = True
        self._tick = 0
        self._last_cmd: list[float] | None = None
        row = self._read()
        self._rows = [row]
        self._commands: list[list[float]] = []
        self._fault = None
        return row[:self.machine.n_sensors], self._check_fault(0)

    def _set_one(self, name: str, val: Any) -> None:
        fmu, vr = self._fmu, [self._vars[name].valueReference]
        setter = {float: fmu.setReal, int: fmu.setInteger, bool: fmu.setBoolean, str: fmu.setString}[type(val)]
        self._call(f"parameter {name}={val!r}", setter, vr, [val])

    def _read(self) -> list[float]:
        buf = self._out_buf
        if self._get_real(self._component, self._out_arr, len(buf), buf) > 1:
            raise self._fail("fmi2GetReal")
        return buf[:]

    def hold(self, currents: list[float], n: int) -> tuple[list[float], Fault | None]:
        """Hold ``currents`` (A) for ``n`` ticks: one ``fmi2SetReal``, ``n`` steps of one tick."""
        if self._component is None:
            raise RuntimeError("hold needs a trial; call start() first")
        buf = self._in_buf
        if len(currents) != len(buf):
            raise ValueError(f"currents must hold {len(buf)} values (one per actuator, A); got {len(currents)}")
        if n.__class__ is not int or n < 1:
            raise ValueError(f"n must be an int >= 1; got n={n!r}")
        comp = self._component
        cur = list(currents)
        if cur != self._last_cmd:
            buf[:] = cur
            if self._set_real(comp, self._in_arr, len(buf), buf) > 1:
                raise self._fail(f"the currents {cur} A")
            self._last_cmd = cur
        if not self.has_applied:
            self._commands.extend([cur] * n)
        i0 = self._tick
        if self.block_ticks and not self.per_tick:
            self._hold_blocks(n)
        else:
            self._hold_ticks(n)
        return self._rows[-1][:self.machine.n_sensors], self._check_fault(i0 + 1)

    def _hold_ticks(self, n: int) -> None:
        """``n`` steps of one tick, the outputs read after each."""
        comp, step, get, arr, out = self._component, self._do_step, self._get_real, self._out_arr, self._out_buf
        tick, i0, rows, k = self.machine.tick, self._tick, self._rows, len(out)
        for j in range(n):
            if step(comp, (i0 + j) * tick, tick, 1) > 1:
                self._tick = i0 + j
                raise self._fail(f"fmi2DoStep at tick {i0 + j}")
            if get(comp, arr, k, out) > 1:
                raise self._fail("fmi2GetReal")
            rows.append(out[:])
        self._tick = i0 + n

    def _hold_blocks(self, n: int) -> None:
        """Steps of up to ``block_ticks`` ticks, each tick's outputs read from the FMU's ``*_ticks[j]``."""
        comp, step, get = self._component, self._do_step, self._get_real
        tick, rows, k = self.machine.tick, self._rows, len(self._out_buf)
        done = 0
        while done < n:
            m = min(self.block_ticks, n - done)
            i = self._tick
            if step(comp, i * tick, m * tick, 1) > 1:
                raise self._fail(f"fmi2DoStep of {m} ticks at tick {i}")
            arr, buf = self._block(m)
            if get(comp, arr, len(buf), buf) > 1:
                raise self._fail("fmi2GetReal")
            flat = buf[:]
            rows.extend(flat[j * k:(j + 1) * k] for j in range(m))
            self._tick = i + m
            done += m

    def _block(self, m: int) -> tuple[Any, Any]:
        """Value references (tick-major, the per-tick row layout) and a buffer for a step of ``m`` ticks."""
        hit = self._blocks.get(m)
        if hit is None:
            vrs = [self._vars[tick_name(c, j)].valueReference for j in range(1, m + 1) for c in self._block_names]
            hit = self._blocks[m] = ((ctypes.c_uint * len(vrs))(*vrs), (ctypes.c_double * len(vrs))())
        return hit

    def _check_fault(self, first: int) -> Fault | None:
        """The fault that appeared in ticks ``first .. current`` (the FMU's, or the stroke check's)."""
        if self._fault is not None:
            return None
        if self.has_fault:
            vals = self._fault_buf
            if self._get_integer(self._component, self._fault_arr, 2, vals) > 1:
                raise self._fail("fmi2GetInteger")
            code, tick = int(vals[0]), int(vals[1])
            if code == 0:
                return None
            reason = (self._fmu.getString(self._reason_vr)[0].decode("utf-8", "replace") if self._reason_vr
                      else f"fault code {code} at tick {tick}")
            self._fault = Fault(FAULT_KINDS_BY_CODE.get(code, f"code_{code}"), tick, reason)
            return self._fault
        self._fault = self._stroke_check(first)
        return self._fault

    def _stroke_check(self, first: int) -> Fault | None:
        """The machine's stroke limit on the readings of ticks ``first ..`` (FMUs without a fault output)."""
        ns, tick_s, stroke = self.machine.n_sensors, self.machine.tick, self.machine.stroke
        lo, hi = (ns, 2 * ns) if self.has_true else (0, ns)
        for t in range(first, len(self._rows)):
            row = self._rows[t][lo:hi]
            if not all(math.isfinite(x) for x in row):
                return Fault("non_finite", t, non_finite_reason(t, tick_s))
            if max(abs(x) for x in row) > stroke:
                return Fault("stroke", t, stroke_reason(row, stroke, t, tick_s))
        return None

    def record(self) -> PortRecord:
        """The trial's record, one row per tick ``0 .. capacity`` (NaN for ticks not reached):
        measured, true (``None`` without ``<sensor>_true`` outputs), applied (the commanded
        currents when the FMU does not output the driven ones)."""
        if not self._rows:
            raise RuntimeError("record needs a trial; call start() first")
        ns, na = self.machine.n_sensors, self.machine.n_actuators
        rows = self._rows
        k, w = len(rows), len(rows[0])  # every row: the same outputs of one tick
        A = np.fromiter(itertools.chain.from_iterable(rows), float, count=k * w).reshape(k, w)
        meas = np.full((self._capacity + 1, ns), np.nan)
        meas[:k] = A[:, :ns]
        raw = None
        if self.has_true:
            raw = np.full_like(meas, np.nan)
            raw[:k] = A[:, ns:2 * ns]
        applied = np.full((self._capacity + 1, na), np.nan)
        if self.has_applied:
            a0 = 2 * ns if self.has_true else ns
            applied[:k - 1] = A[1:, a0:a0 + na]
        else:
            applied[:k - 1] = self._commands
        return PortRecord(meas, raw, applied)

    def describe(self) -> dict[str, Any]:
        """The FMU and the machine it serves, as a JSON-friendly dict."""
        md = self.model_description
        return {"fmu": str(self.path), "model_name": md.modelName, "generation_tool": md.generationTool,
                "parameters": dict(self.parameters), "machine": self.machine.describe(),
                "true_readings": self.has_true, "applied_currents": self.has_applied, "fault_output": self.has_fault}

    def points(self) -> np.ndarray:
        """Not observable through an FMU's outputs (the port contract's answer)."""
        raise NotImplementedError("an FMU port does not observe the machine's points")

    def close(self) -> None:
        """Terminate and free the instance, unload the binary, remove the extracted FMU."""
        fmu = getattr(self, "_fmu", None)
        if fmu is not None:
            try:
                if self._component is not None:
                    if self._started and not self._broken:
                        try:
                            fmu.terminate()
                        except Exception:  # free it all the same
                            pass
                    fmu.fmi2FreeInstance(self._component)
                release_static_state(fmu.dll)  # pythonfmu's wrapper releases it twice at unload
                fmu.freeLibrary()
            finally:
                self._component = None
                self._fmu = None
        self._cleanup()

    def __enter__(self) -> "FmiPort":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_fmi_port(address: str, **options: Any) -> FmiPort:
    """The port of ``fmi://PATH.fmu`` (options: those of :class:`FmiPort`)."""
    return FmiPort(fmu_path(address), **options)


@register_transport("fmi", "An FMI 2.0 co-simulation FMU (fmi://PATH.fmu), stepped with FMPy.")
class FmiTransport(Transport):
    """The transport ``fmi://PATH.fmu``: an FMU as the plant (:class:`FmiPort`)."""

    def check_address(self, address: str) -> None:
        fmu_path(address)

    def port(self, address: str, **options: Any) -> FmiPort:
        return open_fmi_port(address, **options)

    def open(self, address: str, *, machine: Any, scenario: Any = None, secret: bytes | None = None) -> FmiPort:
        """The FMU with the scenario's plant settings as its parameters (:func:`hil.fmi.plant.open_fmi_plant`)."""
        from hil.fmi.plant import open_fmi_plant

        return open_fmi_plant(address, scenario or {}, machine)

    def check(self, address: str, *, machine: Any, scenario: Any = None, secret: bytes | None = None) -> None:
        """One controller period from rest (:func:`hil.fmi.plant.check_fmi_plant`)."""
        from hil.fmi.plant import check_fmi_plant

        check_fmi_plant(address, scenario or {}, machine)
