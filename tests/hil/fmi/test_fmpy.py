"""Checked by a client this project did not write: FMPy runs the exported FMU.

* ``simulate_fmu``, given the currents an in-process trial commanded, reproduces that trial's
  measured and true sensor readings at every tick, bit for bit (ideal, and the experiment
  profile with sensor noise and a trial index);
* a closed loop FMPy drives step by step (``instantiate``, ``doStep`` at 1024 Hz, a PD on the
  decoupled axes) holds the beam at a set-point, as its closed form says, and equals the same
  loop on the in-process port;
* the FMU refuses a step that is not a whole number of ticks, a non-finite input, a parameter
  in step mode, a step past the stop time, with one line in the FMI log.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from hil.campaign.setup import TrialSetup, nominal_theta
from hil.loop.ports import CorePort
from hil.models.flexible_beam.beam_mjcf import IO_TICK, BeamParameters
from hil.plant.core import PlantCore
from hil.plant.io import SensorModel

SENSORS = [f"s{i}" for i in range(1, 6)]


class RecordingPort(CorePort):
    """The in-process port, keeping the currents each hold commanded (what the FMU is given)."""

    def __init__(self, core):
        super().__init__(core)
        self.commands = []
        self.hold = self._record

    def _record(self, currents, n):
        self.commands.append((self.core.tick_index, list(currents)))
        return self._hold(currents, n)


def _in_process(profile, sensor, trial_index):
    setup = TrialSetup.build(profile=profile, sensor=sensor)
    u_ff = setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))
    port = RecordingPort(setup.emulator.core)
    tr = setup.emulator.run(setup.reference, setup.n_samples, u_ff=u_ff, controller=setup.feedback.K,
                            trial_index=trial_index, port=port)
    assert not tr.aborted
    rec = port.record()
    return port.commands, rec.measured.copy(), rec.raw.copy(), setup.n_samples * setup.emulator.ticks_per_sample


@pytest.mark.parametrize("profile, sensor, trial_index, start", [
    ("ideal", SensorModel(), 0, {}),
    ("experiment", SensorModel(resolution=1e-6, noise_std=5e-8, delay_ticks=1, seed=11), 3,
     {"profile": "experiment", "noise": 5e-8, "delay": 1, "seed": 11, "trial": 3}),
])
def test_simulate_fmu_reproduces_an_in_process_trial_bit_for_bit(beam_fmu, profile, sensor, trial_index, start):
    from fmpy import simulate_fmu

    commands, meas, raw, n = _in_process(profile, sensor, trial_index)
    table = np.zeros(len(commands), dtype=[("time", float), ("u1", float), ("u2", float), ("u3", float)])
    table["time"] = [i * IO_TICK for i, _ in commands]  # one row per controller sample: FMPy holds it (discrete)
    for j in range(3):
        table[f"u{j + 1}"] = [c[j] for _, c in commands]
    res = simulate_fmu(str(beam_fmu), stop_time=n * IO_TICK, output_interval=IO_TICK, input=table,
                       start_values=start, output=SENSORS + [s + "_true" for s in SENSORS] + ["fault"])
    assert np.array_equal(res["time"], np.arange(n + 1) * IO_TICK)
    got_meas = np.column_stack([res[s] for s in SENSORS])
    got_raw = np.column_stack([res[s + "_true"] for s in SENSORS])
    assert got_meas.shape == meas.shape == (n + 1, 5)
    assert np.array_equal(got_meas, meas), np.abs(got_meas - meas).max()
    assert np.array_equal(got_raw, raw), np.abs(got_raw - raw).max()
    assert not res["fault"].any()
    if profile == "experiment":  # the noise and the effects are there (not a trivially equal pair)
        assert np.abs(meas - raw).max() > 1e-8


def _pd_gains(bandwidth_hz=5.0, zeta=0.7):
    p = BeamParameters()
    m, J = p.total_mass, p.inertia_about(0.0)
    w = 2 * math.pi * bandwidth_hz
    return (m * w * w, 2 * zeta * m * w), (J * w * w, 2 * zeta * J * w)


def _pd_loop(step, n_ticks, r_y):
    """A PD on the decoupled axes at 1024 Hz: ``step(currents) -> (y, rz)``, the same code for both plants."""
    (kpy, kdy), (kpr, kdr) = _pd_gains()
    T_u = np.array(PlantCore().machine.T_u)
    kf = BeamParameters().force_constant
    y, rz = step(None)
    ys, cur = [(y, rz)], []
    prev = (y, rz)
    for _ in range(n_ticks):
        F = kpy * (r_y - y) - kdy * (y - prev[0]) / IO_TICK
        T = kpr * (0.0 - rz) - kdr * (rz - prev[1]) / IO_TICK
        c = T_u @ np.array([F, T]) / kf
        u = [float(c[0]), float(c[1]), 0.0]
        prev = (y, rz)
        y, rz = step(u)
        ys.append((y, rz))
        cur.append(u)
    return np.array(ys), np.array(cur)


def test_fmpy_closed_loop_holds_the_beam_and_equals_the_in_process_loop(beam_fmu):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    n, r_y = 1024, 2e-4
    md = read_model_description(str(beam_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(beam_fmu)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="pd")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0, stopTime=n * IO_TICK)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    clock = {"i": 0}

    def fmu_step(u):
        if u is not None:
            fmu.setReal([vr["u1"], vr["u2"], vr["u3"]], u)
            fmu.doStep(clock["i"] * IO_TICK, IO_TICK)
            clock["i"] += 1
        return tuple(fmu.getReal([vr["y"], vr["rz"]]))

    ys_fmu, cur_fmu = _pd_loop(fmu_step, n, r_y)
    assert fmu.getInteger([vr["fault"]]) == [0]
    fmu.terminate()
    fmu.freeInstance()

    core = PlantCore()
    port, mach = CorePort(core), core.machine

    def core_step(u):
        meas, fault = port.start(0, capacity=n) if u is None else port.hold(u, 1)
        assert fault is None
        mimo = [meas[j] for j in mach.mimo_sensors]
        return tuple(sum(map(lambda a, b: a * b, row, mimo)) for row in mach.T_y)

    ys_core, cur_core = _pd_loop(core_step, n, r_y)
    assert np.array_equal(ys_fmu, ys_core) and np.array_equal(cur_fmu, cur_core)
    # it holds the set-point: the static closed form of a PD against the suspension stiffness,
    # y = kp r / (kp + k_y), within the sensor's quantisation and the residual coupling
    (kpy, _), _ = _pd_gains()
    k_y = BeamParameters().suspension_stiffness_y
    y_ss = kpy * r_y / (kpy + k_y)
    tail = ys_fmu[-256:]
    assert np.abs(tail[:, 0] - y_ss).max() < 0.03 * y_ss, (tail[:, 0].min(), tail[:, 0].max(), y_ss)
    assert np.abs(tail[:, 1]).max() < 2e-5  # rz held at zero (rad)
    assert np.abs(ys_fmu[:, 0]).max() < 1.2e-3  # within the stroke all the way


class _Logged:
    """An FMPy instance of the beam FMU whose FMI log is kept (errors only)."""

    def __init__(self, path):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.fmi1 import calloc, free
        from fmpy.logging import addLoggerProxy

        self.md = md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.log = []

        def logger(_env, _name, status, _cat, msg):
            if status >= 2:
                self.log.append(msg.decode())

        self._fn = fmi2CallbackLoggerTYPE(logger)
        cb = fmi2CallbackFunctions()
        cb.logger, cb.allocateMemory = self._fn, fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        self.cb = cb
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0, stopTime=64 * IO_TICK)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def close(self):
        self.fmu.freeInstance()


@pytest.mark.parametrize("call, text", [
    (lambda f: f.fmu.doStep(0.0, 1e-3), "whole multiple of the I/O tick"),
    (lambda f: f.fmu.doStep(0.0, 0.0), "whole multiple of the I/O tick"),
    (lambda f: f.fmu.doStep(0.0, 1.5 * IO_TICK), "got step=0.00146484375 s (1.5 ticks)"),
    (lambda f: f.fmu.setReal([f.vr["u2"]], [float("nan")]), "u2 must be finite (A); got u2=nan"),
    (lambda f: f.fmu.setReal([f.vr["u1"]], [float("inf")]), "u1 must be finite"),
    (lambda f: f.fmu.setReal([f.vr["stroke"]], [1e-3]), "parameter stroke must be set before initialisation"),
    (lambda f: f.fmu.doStep(0.0, 65 * IO_TICK), "within the stop time"),
    (lambda f: f.fmu.doStep(8 * IO_TICK, IO_TICK), "must continue from the FMU's time 0.0 s (tick 0)"),
])
def test_the_fmu_refuses_bad_calls_with_one_clear_line(beam_fmu, call, text):
    from fmpy.fmi1 import FMICallException

    f = _Logged(beam_fmu)
    try:
        with pytest.raises(FMICallException):
            call(f)
        assert len(f.log) == 1 and text in f.log[0], f.log
        assert "\n" not in f.log[0].split("FmuError(", 1)[1]
    finally:
        f.close()


def test_fmu_steps_of_whole_multiples_equal_single_ticks(beam_fmu):
    """doStep of 8 ticks = 8 doSteps of one tick (the hold of the plant core), bit for bit."""
    outs = []
    for steps in ((8,) * 4, (1,) * 32, (3, 5, 8, 1, 7, 8)):
        f = _Logged(beam_fmu)
        try:
            vr = f.vr
            f.fmu.setReal([vr["u1"], vr["u2"]], [0.05, -0.02])
            i, got = 0, []
            for k in steps:
                f.fmu.doStep(i * IO_TICK, k * IO_TICK)
                i += k
            got = f.fmu.getReal([vr[s] for s in SENSORS] + [vr[s + "_true"] for s in SENSORS])
            outs.append(got)
        finally:
            f.close()
    assert outs[0] == outs[1] == outs[2]


def test_fmpys_command_line_validates_and_runs_the_fmu_in_a_fresh_python(beam_fmu, tmp_path):
    """A process of FMPy's own (the FMU imports hil from that Python, as any host's would)."""
    import csv
    import subprocess
    import sys

    fmpy = [sys.executable, "-m", "fmpy"]
    v = subprocess.run([*fmpy, "validate", str(beam_fmu)], capture_output=True, text=True, timeout=300)
    assert v.returncode == 0 and "No problems found" in v.stdout, v.stdout + v.stderr
    out = tmp_path / "sim.csv"
    s = subprocess.run([*fmpy, "simulate", str(beam_fmu), "--stop-time", str(64 * IO_TICK), "--output-interval",
                        str(IO_TICK), "--output-file", str(out)], capture_output=True, text=True, timeout=300)
    assert s.returncode == 0, s.stdout + s.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 65 and all(float(r["s1"]) == 0.0 and r["fault"] == "0" for r in rows)  # at rest, no input


def test_the_ticks_locals_hold_every_tick_of_the_last_step(beam_fmu):
    """After a step of 5 ticks, s1_ticks[1..5] are the readings one-tick steps give; [6..8] are NaN."""
    from hil.fmi.variables import tick_name

    names = [tick_name(f"s{k}{sfx}", j) for j in range(1, 9) for k in range(1, 6) for sfx in ("", "_true")]
    f, g = _Logged(beam_fmu), _Logged(beam_fmu)
    try:
        for x in (f, g):
            x.fmu.setReal([x.vr["u1"], x.vr["u2"]], [0.2, 0.1])
        f.fmu.doStep(0.0, 5 * IO_TICK)
        block = dict(zip(names, f.fmu.getReal([f.vr[n] for n in names])))
        for j in range(1, 6):
            g.fmu.doStep((j - 1) * IO_TICK, IO_TICK)
            one = g.fmu.getReal([g.vr[f"s{k}{sfx}"] for k in range(1, 6) for sfx in ("", "_true")])
            assert one == [block[tick_name(f"s{k}{sfx}", j)] for k in range(1, 6) for sfx in ("", "_true")]
        assert all(math.isnan(block[tick_name(f"s{k}", j)]) for j in (6, 7, 8) for k in range(1, 6))
        assert f.md.modelVariables[f.vr[tick_name("s1", 1)]].causality == "local"
    finally:
        f.close()
        g.close()
