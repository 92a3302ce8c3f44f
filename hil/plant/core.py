"""The plant core: the one place that steps MuJoCo for the emulated machine.

Sampling semantics (integer tick counting, never accumulated float seconds):

* the physics steps ``substeps`` times per I/O tick (``tick / model.opt.timestep``,
  checked to be an integer);
* the reading of tick i is the state at t_i = i * tick, taken *before* the command of
  tick i acts (read-before-act);
* the command of tick i is held on [t_i, t_{i+1}) (zero-order hold of the amplifier);
* the sensor model maps the true displacements to what the sensors report: a delay of
  ``delay_ticks`` (tick i reports tick ``max(i - delay, 0)``), additive Gaussian noise
  seeded by ``[seed, trial_index]`` (one row per tick, drawn in tick order), then
  quantisation;
* the amplifier (:meth:`hil.plant.io.ActuatorModel.drive`) quantises (DAC) and clips the
  commanded currents; force = force constant x current;
* safety (:mod:`hil.plant.safety`): stroke and non-finite readings are checked at every
  tick on the *true* displacements, saturation is counted per tick; a fault is latched and
  the amplifier drives zero from the tick of the fault on;
* the realism effects (:mod:`hil.plant.effects`, all off in the ``ideal`` profile): a
  measurement delay (added to the sensor's), sensor noise (white plus drift), DAC
  resolution, per-coil force-constant mismatch and point masses in the MJCF act in the
  paths above; an actuation delay, the amplifier's current loop, the floor vibration and
  the position-dependent force constant need the physics step by step
  (:meth:`PlantCore._physics_fx`, only when one of them is on).

Two interfaces, one implementation: :meth:`PlantCore.hold` holds a command for ``n``
ticks and returns their ``n`` readings; :meth:`PlantCore.tick` is ``hold(currents, 1)``.
Holding a command for n ticks equals n single ticks with that command bit for bit (tested).

The physics of a hold (:meth:`PlantCore._physics`, the only code that steps MuJoCo for
the machine) runs one ``mj_step`` call per tick: MuJoCo computes position sensors in the
forward pass that starts a step, so a call that ends with the first physics step of tick
i leaves the reading of t_i in ``sensordata``; the tick where a command starts is split
into ``mj_step1`` (the reading, before the command acts) and ``mj_step2`` (the step with
it), which equals ``mj_step`` bit for bit. MuJoCo's ``mj_step2`` integrates with Euler when the
model asks for RK4, so for an RK4 model (the section-4 machines) the step with the command is
a whole ``mj_step`` from the state ``mj_step1`` evaluated (the state is unchanged by
``mj_step1``; the position sensors it wrote do not depend on the command). A fault found inside a hold (a stroke trip at
tick t) rewinds the hold to its start (``mj_setState``) and runs it again with zero
current from tick t on, so that the trip acts at the same tick as in a tick-by-tick run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple, Sequence

import mujoco
import numpy as np

from sdff._validation import check_int, check_integer_ratio, check_positive

from hil.model.machine import Machine, load_machine
from hil.plant.effects import (EFFECT_IDS, Effects, FloorStream, NoiseStream, check_physical, floor_direction,
                               machine_model_with_masses)
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import (Fault, SafetyLimits, non_finite_reason, overcurrent_reason,
                     stroke_reason)

__all__ = ["PlantCore", "Block", "POINT_GROUPS"]

#: Names of the point groups of :meth:`PlantCore.beam_points`.
POINT_GROUPS: tuple[str, ...] = ("beam", "sensors", "actuators")

_SNAP_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)  # everything a step depends on
_divide, _rint, _multiply = np.divide, np.rint, np.multiply
_ROLL_ROWS = 4096  # open-ended trials: tape rows before the tape is rolled over (kept small:
# the served plant allocates it at every RESET, inside its real-time loop)


_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL


def _rk4_step2(m: Any, d: Any) -> None:
    """``mj_step2`` for an RK4 model: the rest of one whole RK4 step (``mj_step2`` alone would use Euler).

    ``mj_step1`` has computed the position and velocity stages of the state; ``mj_step`` would
    compute them again. The acceleration stage, the check and the RK4 update are what is left
    (the same calls as ``mj_step``, so the same state bit for bit, tested).
    """
    mujoco.mj_forwardSkip(m, d, _STAGE_VEL, 0)
    mujoco.mj_checkAcc(m, d)
    mujoco.mj_RungeKutta(m, d, 4)


class Block(NamedTuple):
    """What a hold (or the start of a trial) produced.

    The arrays are views into the core's tape: valid until the next :meth:`PlantCore.start`
    (bounded trials) or for at least the next 4000 ticks (open-ended trials).

    Attributes
    ----------
    first : int
        Tick of the first reading (``i + 1`` for a hold that started at tick ``i``; 0 for
        :meth:`PlantCore.start`).
    raw : ndarray, shape (n, n_sensors)
        True displacements of the machine's sensors at ticks ``first .. first + n - 1``, m.
    measured : ndarray, shape (n, n_sensors)
        The same after the sensor model (delay, noise, quantisation), m.
    applied : ndarray, shape (n, n_actuators)
        Currents the amplifier drove on ticks ``first - 1 .. first + n - 2`` (the ticks
        of the hold), A; empty for :meth:`PlantCore.start`.
    saturated : bool
        Whether the amplifier clipped the command of this hold.
    fault : Fault or None
        The fault raised during this hold (the first one), if any.
    """

    first: int
    raw: np.ndarray
    measured: np.ndarray
    applied: np.ndarray
    saturated: bool
    fault: Fault | None


@dataclass
class _Tape:
    """Per-trial record of the readings; row r holds tick ``base + r``."""

    raw: np.ndarray       # (rows, n_sensors) true displacements
    meas: np.ndarray      # (rows, n_sensors) measured
    summed: np.ndarray | None  # (rows, n_sensors) raw + noise (before quantisation), with a delay
    noise: np.ndarray | None   # (rows, n_sensors)
    applied: np.ndarray   # (rows, n_act) currents driven on the tick of the row
    floor: np.ndarray | None = None  # (rows,) floor acceleration of the tick of the row (effects)
    base: int = 0
    bounded: bool = True
    meas_upto: int = 0    # rows [0, meas_upto) of ``meas`` (and ``summed``) are filled
    pending: list = field(default_factory=list)  # (row_lo, row_hi, currents) not yet in ``applied``

    def __post_init__(self) -> None:
        self.n_rows = self.raw.shape[0]  # an attribute, not a property: read on every hold


class PlantCore:
    """The emulated machine: MuJoCo physics, sensors, amplifier and safety (module docstring).

    Parameters
    ----------
    params : object, optional
        Parameters of the machine's builder (a mapping of its fields, or the builder's own
        parameter object); ``None`` uses the machine folder's committed model.
    machine : Machine or str, optional
        The machine (:func:`hil.model.machine.load_machine`); default the default machine.
    tick : float, optional
        I/O tick (default the machine's); an integer multiple of the model's physics timestep.
    sensor : SensorModel, optional
        Default: 1 um quantisation, no noise, no delay.
    actuator : ActuatorModel, optional
        Default from ``params`` (force constant, current limit).
    safety : SafetyLimits, optional
    effects : Effects, optional
        Realism effects (:mod:`hil.plant.effects`); default none (the ideal twin).

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
        The physics. Read them, but drive the machine only through :meth:`start`,
        :meth:`hold` and :meth:`tick`.
    substeps : int
        Physics steps per I/O tick.
    tick_index : int
        The current tick i: its reading is known, its command not yet applied.
    fault : Fault or None
        The latched fault of the trial (the first one), if any.
    """

    def __init__(self, params: Any = None, *, machine: Machine | str | None = None,
                 tick: float | None = None, sensor: SensorModel | None = None, actuator: ActuatorModel | None = None,
                 safety: SafetyLimits | None = None, effects: Effects | None = None) -> None:
        #: The constructor's arguments: ``PlantCore(**core.spec)`` builds the same machine
        #: (e.g. in another process, for the batched runner).
        self.spec: dict[str, Any] = {"params": params, "machine": machine, "tick": tick, "sensor": sensor,
                                     "actuator": actuator, "safety": safety, "effects": effects}
        self.machine = mach = load_machine(machine, params)
        self.params = mach.params  # the builder's parameters, None for a machine without a builder
        self.sensor, self.actuator, self.safety, self.effects = self._io_models(sensor, actuator, safety, effects)
        fx = self.effects
        self.model = self._compile(mach, fx)
        self.data = mujoco.MjData(self.model)
        self.tick_s = check_positive("tick", mach.tick if tick is None else tick)
        self.substeps = check_integer_ratio("tick", self.tick_s, "model timestep", self.model.opt.timestep)
        self.n_actuators = int(self.model.nu)
        self.n_sensors = mach.n_sensors
        self.sensor_index = np.array(mach.sensor_indices(self.model), dtype=int)
        self._sd_y = self.data.sensordata[self._sensor_slice(self.sensor_index)]  # the readings (a view into MjData)
        self._snap = np.empty(mujoco.mj_stateSize(self.model, _SNAP_SPEC))
        self._zeros = [0.0] * self.n_actuators
        self._point_index: tuple | None = None
        self._tape: _Tape | None = None
        self._raw_flat = np.empty(0)
        self.tick_index = 0
        self.fault: Fault | None = None
        self.faults: list[Fault] = []
        self._sat_run = 0
        self._rng: np.random.Generator | None = None
        self.trial_index = 0
        self._delay = self.sensor.delay_ticks + fx.measurement_delay_ticks
        self._kfg = self._force_constants(mach, fx)
        #: The step with a new command after ``mj_step1`` (module docstring): ``mj_step2``, or a
        #: whole RK4 step for an RK4 model (whose ``mj_step2`` would integrate with Euler).
        self._step2 = (_rk4_step2 if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
                       else mujoco.mj_step2)
        self._fx = fx if fx.steps_in_python else None
        self._noise_fx: NoiseStream | None = None
        self._floor: FloorStream | None = None
        if self._fx is not None:
            dt = float(self.model.opt.timestep)
            w = 2.0 * np.pi * fx.amplifier_bandwidth_hz
            self._amp_a = float(np.exp(-w * dt))              # current after a step, from its start
            self._amp_g = float((1.0 - self._amp_a) / (w * dt)) if w else 0.0  # mean over the step
            kf = self.actuator.force_constant
            self._kf_vec = np.array(self._kfg if self._kfg is not None else [kf] * self.n_actuators)
            self._body_mass = np.array(self.model.body_mass)
            if fx.floor_velocity_rms:  # the floor's direction (the machine's [realism] table): nonzero components
                fd = floor_direction(mach)
                self._floor_dir = [(c, float(fd[c])) for c in range(3) if fd[c] != 0.0]

    def _io_models(self, sensor: Any, actuator: Any, safety: Any, effects: Any) -> tuple:
        """The sensor, amplifier, safety and effects models (checked; defaults from the machine)."""
        mach = self.machine
        sensor = SensorModel() if sensor is None else sensor
        if not isinstance(sensor, SensorModel):
            raise TypeError(f"sensor must be a SensorModel or None; got sensor={sensor!r}")
        actuator = actuator or ActuatorModel(force_constant=mach.force_constants[0], current_limit=mach.current_limit)
        if not isinstance(actuator, ActuatorModel):
            raise TypeError(f"actuator must be an ActuatorModel or None; got actuator={actuator!r}")
        safety = SafetyLimits(stroke=mach.stroke) if safety is None else safety
        if not isinstance(safety, SafetyLimits):
            raise TypeError(f"safety must be a SafetyLimits or None; got safety={safety!r}")
        fx = Effects() if effects is None else effects
        if not isinstance(fx, Effects):
            raise TypeError(f"effects must be an Effects or None; got effects={effects!r}")
        check_physical(fx, current_limit=mach.current_limit, tick=mach.tick)
        if fx.dac_resolution and not actuator.current_resolution:
            actuator = replace(actuator, current_resolution=fx.dac_resolution)
        if fx.sensor_quantization is not None:  # the ADC is the sensors' one quantiser (effects module)
            sensor = replace(sensor, resolution=fx.sensor_quantization)
        return sensor, actuator, safety, fx

    @staticmethod
    def _compile(mach: Machine, fx: Effects) -> Any:
        """The machine's MuJoCo model (with the effects' point masses in its MJCF), auto-reset off."""
        model = machine_model_with_masses(mach, fx.added_masses) if fx.added_masses else mach.load_mujoco()
        mach.check_model(model)
        # MuJoCo would silently reset the state on a numerical blow-up; with auto-reset off
        # the blow-up shows as a non-finite reading, which trips the machine
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        return model

    def _sensor_slice(self, idx: np.ndarray) -> slice:
        """The readings' ``sensordata`` indices as a strided slice (basic indexing: a view, no copy)."""
        si = [int(x) for x in idx]
        step = si[1] - si[0] if len(si) > 1 else 1
        if step <= 0 or si != list(range(si[0], si[-1] + 1, step)):
            raise ValueError(f"machine {self.machine.name!r}: the sensors must lie at evenly spaced sensordata "
                             f"indices (order the MJCF's sensors like machine.toml's, of equal dimension); "
                             f"got indices {si}")
        return slice(si[0], si[-1] + 1, step)

    def _force_constants(self, mach: Machine, fx: Effects) -> list[float] | None:
        """Per-actuator force constants x the effects' mismatch; None when all equal the amplifier's."""
        kf = self.actuator.force_constant
        gains = tuple(fx.kf_gain) or (1.0,) * self.n_actuators
        if len(gains) != self.n_actuators:
            raise ValueError(f"effects.kf_gain must hold one factor per actuator of machine {mach.name!r} "
                             f"({self.n_actuators}); got {gains}")
        own = mach.force_constants
        if self.spec["actuator"] is not None or all(k == own[0] for k in own):
            own = (kf,) * self.n_actuators  # an explicit amplifier model sets the constant of every coil
        if all(g == 1.0 for g in gains) and all(k == kf for k in own):
            return None
        return [k * g for k, g in zip(own, gains)]

    # ------------------------------------------------------------------ trial
    def start(self, trial_index: int = 0, *, capacity: int | None = None) -> Block:
        """Start a trial from rest at tick 0 (actuators off, faults cleared).

        Parameters
        ----------
        trial_index : int
            Seeds the trial's sensor noise (``default_rng([seed, trial_index])``).
        capacity : int, optional
            Number of ticks the trial will hold (its readings 0..capacity are kept
            whole, e.g. ``N * ticks_per_sample``); ``None`` for an open-ended trial (the
            served plant), whose tape rolls over.

        Returns
        -------
        Block
            The reading of tick 0.
        """
        self.trial_index = check_int("trial_index", trial_index, minimum=0)
        if capacity is not None:
            capacity = check_int("capacity", capacity, minimum=0)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        mujoco.mj_step1(m, d)  # the reading of tick 0 (the invariant of _physics)
        rows = (capacity + 1) if capacity is not None else _ROLL_ROWS
        s = self.sensor
        self._rng = s.noise_generator(self.trial_index)
        fx, seed = self.effects, 0 if s.seed is None else s.seed
        self._noise_fx = (NoiseStream(fx, np.random.default_rng([seed, self.trial_index, EFFECT_IDS["sensor_noise"]]),
                                      1.0 / self.tick_s, self.n_sensors) if fx.noisy else None)
        noise = self._draw_noise(rows)
        delayed = self._delay > 0
        floor = None
        if self._fx is not None:
            self._floor = (FloorStream(fx, np.random.default_rng([seed, self.trial_index, EFFECT_IDS["floor"]]),
                                       1.0 / self.tick_s) if fx.floor_velocity_rms else None)
            floor = self._floor.draw(rows) if self._floor is not None else None
            self._pipe = [[0.0] * self.n_actuators for _ in range(fx.actuation_delay_ticks)]
            self._i_amp = np.zeros(self.n_actuators)
            d.xfrc_applied[:] = 0.0
        ns = self.n_sensors
        tape = self._tape = _Tape(raw=np.full((rows, ns), np.nan), meas=np.full((rows, ns), np.nan),
                                  summed=np.full((rows, ns), np.nan) if delayed else None, noise=noise,
                                  applied=np.full((rows, self.n_actuators), np.nan), floor=floor, base=0,
                                  bounded=capacity is not None)
        self._raw_flat = tape.raw.reshape(-1)  # a view: the stroke scan reads it as a flat list
        self.tick_index = 0
        self.fault = None
        self.faults = []
        self._sat_run = 0
        tape.raw[0] = self._sd_y
        self._flush()
        fault = self._scan(0, 1)
        if fault is not None:
            self._trip(fault)
        return Block(0, tape.raw[0:1], tape.meas[0:1], tape.applied[0:0], False, fault)

    @property
    def tape(self) -> _Tape | None:
        """The trial's record so far (all rows up to the current tick filled in)."""
        if self._tape is not None:
            self._flush()
        return self._tape

    def trip(self, fault: Fault) -> None:
        """Latch a fault raised outside the machine (the served plant's watchdog).

        From the fault's tick on (it must be the current tick) the amplifier drives zero.
        """
        if not isinstance(fault, Fault) or fault.tick != self.tick_index:
            raise ValueError(f"fault must be a Fault at the current tick {self.tick_index}; got {fault!r}")
        self._trip(fault)

    def reading(self) -> tuple[np.ndarray, np.ndarray]:
        """The current tick's reading: ``(measured, raw)``, each (n_sensors,) m (views)."""
        tape = self.tape
        if tape is None:
            raise RuntimeError("reading needs a trial; call start() first")
        r = self.tick_index - tape.base
        return tape.meas[r], tape.raw[r]

    def measured_now(self) -> list[float]:
        """The current tick's measured reading s1..s5 as floats, m (what ``reading()[0]`` holds).

        The in-process runner's fast path: it computes one row of the sensor model
        (delay, noise, quantisation) in Python instead of the tape's vectorised pass,
        bit for bit the same values (IEEE arithmetic; ``round`` is half to even like
        ``np.rint``, and keeps the sign of a zero).
        """
        tape = self._tape
        if tape is None:
            raise RuntimeError("measured_now needs a trial; call start() first")
        i = self.tick_index
        j = (i - self._delay if i > self._delay else 0) - tape.base
        y = tape.raw[j].tolist()
        if tape.noise is not None:
            y = [a + b for a, b in zip(y, tape.noise[j].tolist())]
        q = self.sensor.resolution
        if not q:
            return y
        try:
            return [(k * q if (k := round(v / q)) else 0.0 * v) for v in y]
        except (ValueError, OverflowError):  # a non-finite reading (the machine has tripped)
            return self.reading()[0].tolist()

    def clear_faults(self) -> None:
        """Clear the latched fault (the served plant's CLEAR); the saturation count restarts."""
        self.fault = None
        self.faults = []
        self._sat_run = 0

    # ------------------------------------------------------------------ hold
    def hold(self, currents: Sequence[float], n: int) -> Block:
        """Drive ``currents`` on ticks i .. i + n - 1 and return the readings of i + 1 .. i + n.

        Parameters
        ----------
        currents : sequence of float, length n_actuators
            Commanded currents, A; the amplifier quantises and clips them. A latched
            fault overrides them with zero.
        n : int
            Number of ticks to hold the command (>= 1).

        Returns
        -------
        Block
        """
        fault, saturated = self._advance(currents, n)
        self._flush()
        tape = self._tape
        r0 = self.tick_index - n - tape.base
        return Block(r0 + tape.base + 1, tape.raw[r0 + 1:r0 + n + 1], tape.meas[r0 + 1:r0 + n + 1],
                     tape.applied[r0:r0 + n], saturated, fault)

    def advance(self, currents: Sequence[float], n: int) -> Fault | None:
        """:meth:`hold` without its :class:`Block`: the fault of the hold, or None.

        The in-process runner's fast path (with :meth:`measured_now` for the reading the
        controller needs): the physics, the amplifier and the safety checks are those of
        :meth:`hold` (which calls this), while the tape's measured and applied rows are
        filled in later, in one vectorised pass, when the tape is read.
        """
        return self._advance(currents, n)[0]

    def _advance(self, currents: Sequence[float], n: int) -> tuple[Fault | None, bool]:
        tape = self._tape
        if tape is None:
            raise RuntimeError("hold needs a trial; call start() first")
        if n.__class__ is not int or n < 1:
            n = check_int("n", n, minimum=1)
        cur = (currents.tolist() if currents.__class__ is np.ndarray else currents if currents.__class__ is list
               else list(currents))
        if len(cur) != self.n_actuators:
            raise ValueError(f"currents must hold {self.n_actuators} values (one per actuator, A); "
                             f"got {len(cur)}")
        i = self.tick_index
        r0 = i - tape.base
        if r0 + n >= tape.n_rows:
            if tape.bounded:
                raise ValueError(f"n must keep the trial within its capacity of {tape.n_rows - 1} "
                                 f"ticks; got n={n} at tick {i}")
            self._roll(n)
            r0 = i - tape.base
        act = self.actuator
        applied, saturated = act.drive(cur)  # raises on non-finite commands
        trip = None  # the tick the amplifier trips at, if within this hold
        if self.fault is not None:
            applied, saturated, k_on = self._zeros, False, 0
        else:
            k_on = n  # ticks of the hold driven with the command
            if saturated:
                run0 = self._sat_run
                k = act.max_saturated_ticks - run0  # the tick i + k would be one too many
                if k < n:
                    k_on = max(k, 0)
                    trip = i + k_on
                    self._sat_run = run0 + k_on + 1
                else:
                    self._sat_run = run0 + n
            else:
                self._sat_run = 0
        m, d = self.model, self.data
        fx = self._fx is not None
        if not fx:
            kf, kfg = act.force_constant, self._kfg
            forces = [kf * c for c in applied] if kfg is None else [k * c for k, c in zip(kfg, applied)]
            snap = n > 1 and not tape.bounded  # open-ended tapes rewind from a snapshot
            if snap:
                mujoco.mj_getState(m, d, self._snap, _SNAP_SPEC)
            self._physics(n, forces, k_on)
        else:  # step by step; a stroke fault cuts the drive at its tick inside the loop (no rewind)
            k_on = self._physics_fx(n, applied, k_on)
        bad = self._scan(r0 + 1, r0 + n + 1)
        fault = None
        if trip is not None or bad is not None:
            events = []
            if trip is not None and (bad is None or trip < bad.tick):
                events.append(Fault("overcurrent", trip, overcurrent_reason(
                    applied, act.current_limit, act.max_saturated_ticks, trip, self.tick_s)))
            if bad is not None:
                t = bad.tick  # actuators off from tick t on: run the hold again if it drove past t
                if t - i < k_on and not fx:
                    k_on = t - i
                    self._rewind(snap)
                    self._physics(n, forces, k_on)
                if not any(g.kind == bad.kind for g in self.faults):
                    events.append(bad)
            for f in events:
                self._trip(f)
            fault = events[0] if events else None
        if not fx:
            pend = tape.pending
            if k_on:
                pend.append((r0, r0 + k_on, applied))
            if k_on < n:
                pend.append((r0 + k_on, r0 + n, self._zeros))
        self.tick_index = i + n
        return fault, saturated

    def _rewind(self, snap: bool) -> None:
        """Back to the state at t_i (after its ``mj_step1``), to run the current hold again.

        Open-ended tapes restore the snapshot taken before the hold; bounded trials replay
        the trial from rest with the currents on the tape (deterministic physics: the same
        steps with the same controls give the same state bit for bit), which costs nothing
        on the holds that do not fault.
        """
        m, d = self.model, self.data
        if snap:
            mujoco.mj_setState(m, d, self._snap, _SNAP_SPEC)
            mujoco.mj_step1(m, d)
            return
        self._flush_applied()
        tape = self._tape
        r0 = self.tick_index - tape.base
        app = tape.applied[:r0]
        forces = app * (self.actuator.force_constant if self._kfg is None else np.array(self._kfg))
        mujoco.mj_resetData(m, d)  # as start()
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        mujoco.mj_step1(m, d)
        ss, ctrl = self.substeps, d.ctrl
        for t in range(r0):
            ctrl[:] = forces[t]
            self._step2(m, d)
            if ss > 1:
                mujoco.mj_step(m, d, ss - 1)
            mujoco.mj_step1(m, d)

    def tick(self, currents: Sequence[float]) -> Block:
        """One I/O tick: ``hold(currents, 1)``."""
        return self.hold(currents, 1)

    # ------------------------------------------------------------------ internals
    def _physics(self, n: int, forces: list[float], k_on: int) -> None:
        """The only physics of the machine: ticks i .. i + n - 1 from the state at t_i in ``data``.

        ``forces`` act on the first ``k_on`` ticks, zero on the rest. On entry ``mj_step1``
        has run for the state at t_i (the reading of tick i is in ``sensordata``); on exit
        it has run for t_{i+n}. Inside, one ``mj_step`` call of ``substeps`` steps spans the
        rest of a tick and the first physics step of the next: MuJoCo computes the sensors
        at the start of a step, so that call leaves the reading of the next tick (mj_step
        equals mj_step1 + mj_step2 bit for bit). Where the command changes, the tick is
        split with mj_step1 / mj_step2 instead.
        """
        m, d = self.model, self.data
        step, ss = mujoco.mj_step, self.substeps
        tape = self._tape
        raw, sdy = tape.raw, self._sd_y
        r = self.tick_index - tape.base
        ctrl = d.ctrl
        step2 = self._step2
        ctrl[:] = forces if k_on else 0.0
        step2(m, d)  # the first physics step of tick i, with its command
        for t in range(1, n):
            if t == k_on:  # the amplifier switches off at tick i + t
                step(m, d, ss - 1)
                mujoco.mj_step1(m, d)
                raw[r + t] = sdy
                ctrl[:] = 0.0
                step2(m, d)
            else:
                step(m, d, ss)
                raw[r + t] = sdy
        if ss > 1:
            step(m, d, ss - 1)
        mujoco.mj_step1(m, d)  # the state at t_{i+n}: its reading, before the next command acts
        raw[r + n] = sdy

    def _physics_fx(self, n: int, applied: list[float], k_on: int) -> int:
        """Ticks i .. i + n - 1 step by step, with the effects that act inside a tick.

        Per tick: the set-point of the tick (``applied`` on the first ``k_on`` ticks, zero
        after) enters the actuation delay line; the set-point leaving it drives the
        first-order current loop, integrated exactly per physics step (the force of a step
        uses the step's mean current); the force is ``k_f,j (1 - c x_j^2) i_j`` with ``x_j``
        the coil's displacement in its magnet at the start of the step; the floor
        acceleration of the tick acts as the inertial load ``-m_b a`` on every body
        (``xfrc_applied``, at the bodies' centres of mass). A reading beyond the stroke (or
        non-finite) at tick t switches the drive off from tick t on, as a fault does.

        Same entry / exit invariant as :meth:`_physics`. Returns the number of ticks driven
        with the command (``k_on``, cut at a stroke fault).
        """
        m, d = self.model, self.data
        fx = self._fx
        step1, step2 = mujoco.mj_step1, self._step2
        tape = self._tape
        raw, sdy, app, floor = tape.raw, self._sd_y, tape.applied, tape.floor
        r = self.tick_index - tape.base
        ctrl, alen, xfrc = d.ctrl, d.actuator_length, d.xfrc_applied
        ss, stroke, zeros = self.substeps, self.safety.stroke, self._zeros
        pipe, amp_a, amp_g = self._pipe, self._amp_a, self._amp_g
        amp = fx.amplifier_bandwidth_hz > 0
        c, kfv, mass = fx.kf_curvature, self._kf_vec, self._body_mass
        ia = self._i_amp
        for t in range(n):
            on = t < k_on
            sp = applied if on else zeros
            if pipe:
                pipe.append(sp)
                sp = pipe.pop(0)
                if not on:  # a trip acts at the drive, not through the delay line
                    sp = zeros
            app[r + t] = sp
            spa = np.array(sp)
            if floor is not None:
                for comp, dc in self._floor_dir:  # (not ``c``: that is the force-stroke curvature)
                    xfrc[:, comp] = mass * (-floor[r + t] * dc) if dc != 1.0 else mass * -floor[r + t]
            for _ in range(ss):
                if amp:
                    dev = ia - spa
                    cur = spa + dev * amp_g
                    ia = spa + dev * amp_a
                else:
                    cur = spa
                ctrl[:] = (kfv * (1.0 - c * alen * alen) * cur) if c else kfv * cur
                step2(m, d)
                step1(m, d)
            row = raw[r + t + 1]
            row[:] = sdy
            if on and t + 1 < k_on and not (row.max() <= stroke and row.min() >= -stroke):
                k_on = t + 1
        self._i_amp = ia
        return min(k_on, n)

    def _scan(self, lo: int, hi: int) -> Fault | None:
        """Stroke / non-finite check of tape rows [lo, hi): the first offending tick, or None."""
        stroke = self.safety.stroke
        ns = self.n_sensors
        vals = self._raw_flat[lo * ns:hi * ns].tolist()  # a few dozen floats: lists
        if max(vals) <= stroke and min(vals) >= -stroke:              # beat numpy's reductions
            s = sum(vals)  # max / min may step over a NaN; the sum does not (nor over an inf)
            if s - s == 0.0:
                return None
        tape = self._tape
        blk = tape.raw[lo:hi]
        bad = ~(np.abs(blk) <= stroke).all(axis=1)  # NaN fails too
        if not bad.any():  # the sum overflowed: large but in-stroke values
            return None
        r = lo + int(np.argmax(bad))
        tick = tape.base + r
        row = tape.raw[r]
        if not np.all(np.isfinite(row)):
            return Fault("non_finite", tick, non_finite_reason(tick, self.tick_s))
        return Fault("stroke", tick, stroke_reason(row, stroke, tick, self.tick_s, self.machine.sensor_names))

    def _trip(self, f: Fault) -> Fault:
        self.faults.append(f)
        if self.fault is None:
            self.fault = f
        return f

    def _flush(self) -> None:
        """Fill in the tape's applied and measured rows up to the current tick."""
        tape = self._tape
        if tape.pending:
            self._flush_applied()
        hi = self.tick_index - tape.base + 1
        if tape.meas_upto < hi:
            self._measure(tape.meas_upto, hi)
            tape.meas_upto = hi

    def _flush_applied(self) -> None:
        """Write the pending holds' currents (consecutive row ranges) into ``tape.applied``."""
        tape = self._tape
        pend = tape.pending
        if not pend:
            return
        if len(pend) == 1:
            lo, hi, cur = pend[0]
            tape.applied[lo:hi] = cur
        else:
            lo, hi = pend[0][0], pend[-1][1]
            tape.applied[lo:hi] = np.repeat(np.array([c for _, _, c in pend]), [b - a for a, b, _ in pend], axis=0)
        tape.pending = []

    def _measure(self, lo: int, hi: int) -> None:
        """The sensor model on tape rows [lo, hi): delay, noise, quantisation."""
        tape = self._tape
        s = self.sensor
        y = tape.raw[lo:hi]
        if tape.noise is not None:
            y = y + tape.noise[lo:hi]
        d = self._delay
        if d:
            tape.summed[lo:hi] = y
            t0 = tape.base + lo - d
            if t0 >= tape.base:
                y = tape.summed[lo - d:hi - d]
            else:  # tick i reports tick max(i - delay, 0)
                idx = np.maximum(np.arange(lo, hi) + tape.base - d, 0) - tape.base
                y = tape.summed[idx]
        q = s.resolution
        out = tape.meas[lo:hi]
        if q:  # round(y / q) * q, half to even
            _divide(y, q, out=out)
            _rint(out, out=out)
            _multiply(out, q, out=out)
        else:
            out[...] = y

    def _roll(self, n: int) -> None:
        """Open-ended trials: move the last rows to the front of the tape and draw new noise."""
        self._flush()
        tape = self._tape
        r = self.tick_index - tape.base
        keep = self._delay + 1
        rows = tape.n_rows
        if n + keep + 1 > rows:
            raise ValueError(f"n must be below {rows - keep - 1} ticks for an open-ended trial; got n={n}")
        lo = r + 1 - keep
        for a in (tape.raw, tape.meas, tape.summed, tape.applied):
            if a is not None:
                a[:keep] = a[lo:r + 1]
                a[keep:] = np.nan
        if tape.noise is not None:  # rows already drawn move along: one stream, in tick order
            tape.noise[:rows - lo] = tape.noise[lo:]
            tape.noise[rows - lo:] = self._draw_noise(lo)
        if tape.floor is not None:
            tape.floor[:rows - lo] = tape.floor[lo:]
            tape.floor[rows - lo:] = self._floor.draw(lo)
        tape.base += lo
        tape.meas_upto = keep

    def _draw_noise(self, n: int) -> np.ndarray | None:
        """The next ``n`` rows of sensor noise (the sensor model's white noise plus the effects')."""
        noise = None if self._rng is None else self._rng.normal(0.0, self.sensor.noise_std, size=(n, self.n_sensors))
        if self._noise_fx is not None:
            extra = self._noise_fx.draw(n)
            noise = extra if noise is None else noise + extra
        return noise

    # ------------------------------------------------------------------ records
    def record(self, first: int = 0, last: int | None = None) -> dict[str, np.ndarray]:
        """Copies of the tape for ticks ``first .. last`` (default: the whole trial so far).

        Returns
        -------
        dict
            ``raw`` and ``measured`` (n, 5) m, ``applied`` (n, n_actuators) A (the current
            of the tick; NaN for the current tick, whose command is not applied yet).
        """
        tape = self.tape
        if tape is None:
            raise RuntimeError("record needs a trial; call start() first")
        last = self.tick_index if last is None else last
        if first < tape.base or last > self.tick_index or first > last:
            raise ValueError(f"first..last must lie within ticks {tape.base}..{self.tick_index}; "
                             f"got {first}..{last}")
        sl = slice(first - tape.base, last - tape.base + 1)
        return {"raw": tape.raw[sl].copy(), "measured": tape.meas[sl].copy(),
                "applied": tape.applied[sl].copy()}

    def beam_points(self) -> np.ndarray:
        """World coordinates of the machine's points for the current state, shape (P, 3), m.

        The points are the bodies' frames, the sensors' sites (or their bodies, for sensors
        not on a site) and the actuators' sites (or bodies); the group ``"beam"`` lists the
        bodies and sensors in order along x (a line strip of the structure, e.g. the beam's
        centre line); their names and groups are :meth:`beam_point_groups`. The positions are
        those of the last reading (the kinematics of the current state).
        """
        body_rows, bodies, site_rows, sites, _, _ = self._points()
        d = self.data
        out = np.empty((len(body_rows) + len(site_rows), 3))
        out[body_rows] = d.xpos[bodies]
        out[site_rows] = d.site_xpos[sites]
        return out

    def beam_point_groups(self) -> tuple[list[str], dict[str, list[int]]]:
        """Names of the points of :meth:`beam_points` and their groups (``POINT_GROUPS``)."""
        *_, names, groups = self._points()
        return list(names), {k: list(v) for k, v in groups.items()}

    def _object_point(self, objtype: int, objid: int) -> tuple[bool, int]:
        """(is a site, index) of the point that shows a sensor's or actuator's object."""
        m, O = self.model, mujoco.mjtObj
        if objtype == O.mjOBJ_SITE:
            return True, int(objid)
        if objtype == O.mjOBJ_JOINT:
            return False, int(m.jnt_bodyid[objid])
        if objtype == O.mjOBJ_BODY or objtype == O.mjOBJ_XBODY:
            return False, int(objid)
        return False, 0

    def _points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], dict[str, list[int]]]:
        if self._point_index is None:
            m, mach = self.model, self.machine
            d = mujoco.MjData(m)
            mujoco.mj_forward(m, d)
            bodies = sorted(range(1, m.nbody), key=lambda b: d.xpos[b, 0])
            sens = [self._object_point(int(m.sensor_objtype[sid]), int(m.sensor_objid[sid]))
                    for sid in (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, s.mjcf) for s in mach.sensors)]
            trn = {int(mujoco.mjtTrn.mjTRN_SITE): int(mujoco.mjtObj.mjOBJ_SITE),
                   int(mujoco.mjtTrn.mjTRN_JOINT): int(mujoco.mjtObj.mjOBJ_JOINT)}
            acts = [self._object_point(trn.get(int(m.actuator_trntype[a]), -1), int(m.actuator_trnid[a, 0]))
                    for a in range(m.nu)]
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in bodies]
            names += list(mach.sensor_names) + list(mach.actuator_names)
            refs = [(False, b) for b in bodies] + sens + acts
            nb, ns = len(bodies), len(sens)
            xs = [(d.site_xpos if site else d.xpos)[i, 0] for site, i in refs[:nb + ns]]
            line = sorted(range(nb + ns), key=lambda k: xs[k])  # the structure's line along x
            groups = {"beam": line, "sensors": list(range(nb, nb + ns)), "actuators": list(range(nb + ns, len(refs)))}
            body_rows = np.array([k for k, (site, _) in enumerate(refs) if not site], dtype=int)
            site_rows = np.array([k for k, (site, _) in enumerate(refs) if site], dtype=int)
            self._point_index = (body_rows, np.array([i for site, i in refs if not site], dtype=int), site_rows,
                                 np.array([i for site, i in refs if site], dtype=int), names, groups)
        return self._point_index

    def describe(self) -> dict[str, Any]:
        """The machine's configuration as a JSON-friendly dict."""
        from dataclasses import asdict

        return {"tick_s": self.tick_s, "substeps": self.substeps, "timestep_s": float(self.model.opt.timestep),
                "n_actuators": self.n_actuators, "n_sensors": self.n_sensors, "machine": self.machine.name, "sensor": asdict(self.sensor),
                "actuator": asdict(self.actuator), "stroke_m": self.safety.stroke,
                "effects": self.effects.describe()}
