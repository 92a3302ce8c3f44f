"""One trial of a machine as a Gymnasium episode, stepped at the machine's control rate.

:class:`HilEnv` runs the same loop as :func:`hil.loop.trial.run_trial` (the controller block
and the in-process plant core of a scenario), one controller sample per :meth:`HilEnv.step`:

* **action** -- the feedforward ``u_ff[k]`` of sample k in the machine's decoupled inputs
  (``Machine.input_names``, e.g. the beam's ``(F_y [N], T_z [N m])``), added to the feedback's
  command; the box is, per input, the command that alone drives an actuator to the amplifier's
  current limit (larger commands are clipped by the amplifier, as on the rig);
* **observation** -- the measured sensors (``Machine.sensor_names``, their units) read at tick
  ``(k + 1) F``, after the period's hold (what the controller reads next), float64, in the box
  of twice the machine's stroke (a true reading beyond the stroke ends the episode; the
  reading of that last step is clipped to the box);
* **reward** -- ``-sum_i e_i[k + 1]^2``: minus the squared tracking error of the axes after the
  step, in their SI units (the error term of criterion (39) with ``W_e = 1``);
* **terminated** -- a safety abort (stroke, current, coil heat; ``info["fault"]`` says which);
  **truncated** -- the trial's last sample (``N`` steps: ``reference.duration / Ts``);
* **info** -- ``k`` (samples done), ``t`` (s), ``r``, ``y``, ``e`` (per axis, after the step),
  ``currents`` (A, held during the step), ``fault`` (None or the reason). At the episode's end
  the attribute ``last_trial`` (of ``env.unwrapped``) is the
  :class:`hil.loop.trial.EmulatorTrial` of the whole episode (identical, bit for bit, to
  :func:`hil.loop.trial.run_trial` with the actions as ``u_ff``).

``reset(seed=s)`` starts a trial from rest with the sensor-noise stream of trial index ``s``
(the scenario's ``seed`` and ``s``, as trial ``s`` of a campaign): the same seed and the same
actions give the same episode bit for bit. Without a seed the episodes count on from 0.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["HilEnv", "action_bounds"]


def action_bounds(ctrl: Any, current_limit: float) -> np.ndarray:
    """Per decoupled input: the command that alone drives its largest actuator current to ``current_limit``."""
    c2i = np.abs(np.asarray(ctrl.command_to_currents))
    return current_limit / np.max(c2i, axis=0)


class HilEnv(gym.Env):
    """A machine's trial as an episode (module docstring).

    Parameters
    ----------
    machine : str, optional
        A machine of the library or a machine folder (default the scenario's).
    scenario : Scenario, mapping or path, optional
        The trial's reference, sensor, realism profile and feedback (:func:`hil.api.scenario`);
        default the machine's own default trial.
    feedback : bool
        Close the loop with the scenario's feedback (default); False: open loop (the action alone).
    """

    metadata = {"render_modes": []}

    def __init__(self, machine: str | None = None, scenario: Any = None, *, feedback: bool = True) -> None:
        from hil.api import build, scenario as make_scenario
        from hil.loop.controller import ControllerBlock
        from hil.loop.ports import CorePort

        keys: dict[str, Any] = {} if machine is None else {"machine": str(machine)}
        sc = make_scenario(scenario, **keys)
        setup = build(sc)
        self.scenario, self.machine = sc, setup.machine
        emu = setup.trial.emulator
        self.port = CorePort(emu.core)
        self.ctrl = ControllerBlock(setup.controller if feedback else None, self.machine, tick=emu.tick)
        self.N = setup.trial.n_samples
        self.F = self.ctrl.ticks_per_sample
        self.Ts = self.ctrl.Ts
        self.r, self.r_fine = self.ctrl.reference_samples(setup.reference, self.N)
        self._r_after = self.ctrl.reference_samples(setup.reference, self.N + 1)[0][1:]
        hi = action_bounds(self.ctrl, self.machine.current_limit)
        self.action_space = spaces.Box(-hi, hi, dtype=np.float64)
        lim = 2.0 * self.machine.stroke  # a true reading beyond the stroke aborts the trial (terminated)
        self.observation_space = spaces.Box(-lim, lim, shape=(self.machine.n_sensors,), dtype=np.float64)
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.Ts}
        self._next_index = 0
        self.trial_index = 0
        self._k: int | None = None
        self._u = np.zeros((self.N, self.machine.n_axes))
        self._meas: Any = None
        self.last_trial: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start a trial from rest; ``seed`` is its trial index (its sensor-noise stream)."""
        super().reset(seed=seed)
        if seed is not None:
            self._next_index = int(seed)
        self.trial_index = self._next_index
        self._next_index += 1
        self._meas, fault = self.port.start(self.trial_index, capacity=self.N * self.F)
        self._u = np.zeros((self.N, self.machine.n_axes))
        self.ctrl.start(self.r, self._u)
        self._k = 0 if fault is None else None
        obs = self._observation()
        return obs, {"k": 0, "t": 0.0, "trial_index": self.trial_index,
                     "fault": None if fault is None else fault.reason}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One controller sample with ``action`` as its feedforward (module docstring)."""
        k = self._k
        if k is None:
            raise RuntimeError("step needs a running episode: call reset() first (the last one ended)")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.machine.n_axes,) or not np.isfinite(a).all():
            raise ValueError(f"action must be {self.machine.n_axes} finite numbers (the feedforward in "
                             f"{list(self.machine.input_names)}); got {action!r}")
        self._u[k] = a
        self.ctrl.set_feedforward(k, a)
        currents = self.ctrl.sample(k, self._meas)
        self._meas, fault = self.port.hold(currents, self.F)
        meas = np.asarray(self._meas, dtype=np.float64)
        y = self.ctrl.T_y @ meas[list(self.ctrl.mimo_sensors)]
        e = self._r_after[k] - y
        terminated = fault is not None
        truncated = not terminated and k + 1 == self.N
        info: dict[str, Any] = {"k": k + 1, "t": (k + 1) * self.Ts, "r": self._r_after[k], "y": y, "e": e,
                                "currents": np.asarray(currents, dtype=np.float64),
                                "fault": None if fault is None else fault.reason}
        self._k = None if terminated or truncated else k + 1
        if self._k is None:
            self.last_trial = self._trial(fault)
        return self._observation(), float(-np.sum(np.nan_to_num(e, nan=0.0) ** 2)), terminated, truncated, info

    def _observation(self) -> np.ndarray:
        lim = self.observation_space.high
        return np.clip(np.nan_to_num(np.asarray(self._meas, dtype=np.float64), nan=0.0), -lim, lim)

    def _trial(self, fault: Any) -> Any:
        from hil.loop.trial import assemble_trial

        rec = self.port.record()
        n = self.N * self.F
        raw = None if rec.raw is None else rec.raw[:n]
        return assemble_trial(self.ctrl, self.r, self.r_fine, self._u, rec.measured[:n], raw, rec.applied[:n], fault)

    def close(self) -> None:
        """Nothing to release (the plant core is this environment's)."""
