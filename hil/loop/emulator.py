"""The emulated machine with its controller in one object: :class:`BeamEmulator`.

A convenience facade over the two blocks everything is built from: the plant core
(:class:`hil.plant.core.PlantCore`: MuJoCo physics at 1024 Hz I/O, sensors, amplifier,
safety) and the controller block (:class:`hil.loop.controller.ControllerBlock`: 128 Hz
sampling, T_u / T_y decoupling, discrete feedback, ZOH). :meth:`BeamEmulator.run` is
:func:`hil.loop.trial.run_trial` on them; read those modules for the sampling semantics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdff._validation import check_int, check_integer_ratio, check_positive

from hil.model.conditions import CONTROL_TS
from hil.loop.controller import ControllerBlock
from hil.loop.trial import EmulatorTrial, run_trial
from hil.plant.core import PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import SafetyLimits

__all__ = ["BeamEmulator", "EmulatorTrial", "SafetyLimits", "CONTROL_TS"]


class BeamEmulator:
    """The emulated flexible-beam machine and its sampled controller.

    Parameters
    ----------
    params : object, optional
        Parameters of the machine's builder; ``None`` uses the machine folder's committed model.
    machine : Machine or str, optional
        The machine description (:func:`hil.model.machine.load_machine`); default the beam.
    Ts : float, optional
        Controller sampling time (default the machine's); an integer multiple of the I/O tick.
    tick : float, optional
        I/O tick (default the machine's); an integer multiple of the physics timestep.
    sensor : SensorModel, optional
        Default: 1 um quantisation, no noise, no delay.
    actuator : ActuatorModel, optional
        Default from ``params`` (force constant and current limit).
    safety : SafetyLimits, optional
    effects : hil.plant.effects.Effects, optional
        Realism effects of the plant core (default none: the ideal twin).

    Attributes
    ----------
    core : PlantCore
        The machine; ``model`` and ``data`` are its MuJoCo objects.
    """

    def __init__(self, params: Any = None, *, machine: Any = None, Ts: float | None = None,
                 tick: float | None = None, sensor: SensorModel | None = None,
                 actuator: ActuatorModel | None = None, safety: SafetyLimits | None = None,
                 effects: Any = None) -> None:
        self.core = PlantCore(params, machine=machine, tick=tick, sensor=sensor, actuator=actuator, safety=safety,
                              effects=effects)
        self.machine = self.core.machine
        self.params = self.core.params
        Ts = self.machine.control_ts if Ts is None else Ts
        self.model, self.data = self.core.model, self.core.data
        self.tick = self.core.tick_s
        self.Ts = check_positive("Ts", Ts)
        self.ticks_per_sample = check_integer_ratio("Ts", self.Ts, "tick", self.tick)
        self.substeps = self.core.substeps
        self.sensor, self.actuator, self.safety = self.core.sensor, self.core.actuator, self.core.safety
        self.sensor_index = self.core.sensor_index
        self.n_actuators = self.core.n_actuators
        self.axis_names = self.machine.axis_names
        self._blocks: dict[int, tuple[Any, ControllerBlock]] = {}
        self._refs: dict[int, tuple[Any, int, np.ndarray, np.ndarray]] = {}
        self._base = ControllerBlock(None, self.machine, Ts=self.Ts, tick=self.tick)
        self.T_u, self.T_y = self._base.T_u, self._base.T_y
        self.mimo_actuators = list(self.machine.mimo_actuators)
        self.mimo_sensors = list(self.machine.mimo_sensors)

    def reset(self) -> None:
        """Put the machine at rest in its equilibrium, actuators off (tick 0 of a new trial)."""
        self.core.start(0)

    def controller_block(self, controller: Any) -> ControllerBlock:
        """The controller block for ``controller`` (cached on its identity: systems are immutable)."""
        hit = self._blocks.get(id(controller))
        if hit is None or hit[0] is not controller:
            hit = (controller, ControllerBlock(controller, self.machine, Ts=self.Ts, tick=self.tick))
            self._blocks = {id(controller): hit}
        return hit[1]

    def reference_samples(self, reference: Any, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """``r`` at the samples and ticks (cached on the reference's identity and N)."""
        hit = self._refs.get(id(reference))
        if hit is None or hit[0] is not reference or hit[1] != n_samples:
            r, rf = self._base.reference_samples(reference, n_samples)
            r.flags.writeable = rf.flags.writeable = False
            hit = (reference, n_samples, r, rf)
            self._refs = {id(reference): hit}
        return hit[2], hit[3]

    def run(self, reference: Any, n_samples: int, *, u_ff: np.ndarray | None = None,
            controller: Any = None, trial_index: int = 0, record_points: bool = False,
            port: Any = None) -> EmulatorTrial:
        """Run one trial from rest.

        Parameters
        ----------
        reference : Reference
            Two-axis reference ``(y, R_z)``.
        n_samples : int
            Controller samples N; the trial lasts ``N * Ts`` seconds.
        u_ff : ndarray, shape (N, 2), optional
            Feedforward in ``(F_y [N], T_z [N m])``, held by the ZOH. Default zero.
        controller : control.StateSpace, optional
            Discrete feedback with ``dt = Ts`` from ``(e_y, e_rz)`` to ``(F_y, T_z)``.
        trial_index : int
            Seeds this trial's sensor noise.
        record_points : bool
            Record the beam's points at every sample (``EmulatorTrial.beam_points``).
        port : PlantPort, optional
            Run the trial on this port (e.g. an FMU, :mod:`hil.fmi.port`) instead of the
            in-process core; the controller and reference are this emulator's.

        Returns
        -------
        EmulatorTrial
        """
        N = check_int("n_samples", n_samples, minimum=1)
        cb = self.controller_block(controller)
        r, rf = self.reference_samples(reference, N)
        u = cb.check_u_ff(u_ff, N)
        return run_trial(self.core if port is None else port, cb, r, rf, u, trial_index=trial_index,
                         record_points=record_points)
