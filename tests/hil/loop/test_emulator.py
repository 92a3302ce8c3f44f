"""The emulator's sampling semantics, sensor/actuator models and safety aborts."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hil.loop.emulator import BeamEmulator, SafetyLimits
from hil.plant.io import ActuatorModel, SensorModel
from hil.loop import EmulatorRunner
from sdff.runner import PlantRunner, TrialResult
from sdff.trajectory import Reference, ZeroTrajectory

ZERO_REF = Reference([ZeroTrajectory(), ZeroTrajectory()])


@pytest.fixture(scope="module")
def emu():
    return BeamEmulator(sensor=SensorModel.ideal())


def test_zoh_holds_each_command_exactly_8_ticks(emu):
    """Replay the trial's currents with plain mj_step calls: same readings, tick by tick."""
    import mujoco

    N = 12
    rng = np.random.default_rng(1)
    u_ff = rng.normal(scale=0.01, size=(N, 2))
    tr = emu.run(ZERO_REF, N, u_ff=u_ff)
    applied = emu.core.record()["applied"][: N * 8]
    cb = emu.controller_block(None)
    expected = u_ff @ cb.command_to_currents.T  # (N, 3): no feedback, ideal amplifier
    np.testing.assert_allclose(applied, np.repeat(expected, 8, axis=0), rtol=1e-15, atol=0)
    m = emu.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    kf = emu.actuator.force_constant
    for i in range(N * 8):
        mujoco.mj_step1(m, d)  # the reading of tick i: the state at t_i, before its command acts
        np.testing.assert_array_equal(d.sensordata[emu.sensor_index], tr.sensors_true_fine[i])
        d.ctrl[:] = kf * applied[i]
        if m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:  # mj_step2 would integrate with Euler:
            mujoco.mj_step(m, d)  # a whole step from the state mj_step1 evaluated (hil/plant/core.py)
        else:
            mujoco.mj_step2(m, d)
        mujoco.mj_step(m, d, emu.substeps - 1)
    assert emu.ticks_per_sample == 8 and emu.substeps * emu.model.opt.timestep == pytest.approx(1 / 1024)


def test_sensor_is_read_before_the_new_input_acts(emu):
    N, k0 = 8, 3
    base = np.zeros((N, 2))
    kick = base.copy()
    kick[k0, 0] = 0.05
    a = emu.run(ZERO_REF, N, u_ff=base)
    b = emu.run(ZERO_REF, N, u_ff=kick)
    i0 = 8 * k0
    np.testing.assert_array_equal(a.sensors_true_fine[: i0 + 1], b.sensors_true_fine[: i0 + 1])
    assert np.all(np.abs(b.sensors_true_fine[i0 + 1] - a.sensors_true_fine[i0 + 1]) > 0)
    # the sampled output is the tick-(8k) reading, the one the controller saw
    np.testing.assert_array_equal(b.y, b.y_fine[::8])


def test_rate_combinations_are_checked():
    with pytest.raises(ValueError, match="Ts must be an integer multiple of tick"):
        BeamEmulator(Ts=0.01)
    with pytest.raises(ValueError, match="tick must be an integer multiple of model timestep"):
        BeamEmulator(tick=1 / 384)  # Ts = 3 ticks, but 8192/384 substeps is not an integer
    with pytest.raises(ValueError, match="Ts must be a finite number > 0"):
        BeamEmulator(Ts=-1 / 128)


def test_bad_trial_inputs(emu):
    with pytest.raises(ValueError, match=r"u_ff must have shape \(n_samples, 2\)=\(4, 2\); got shape \(4, 3\)"):
        emu.run(ZERO_REF, 4, u_ff=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="u_ff must be finite"):
        emu.run(ZERO_REF, 2, u_ff=np.array([[np.nan, 0], [0, 0]]))
    with pytest.raises(ValueError, match="one axis per plant output"):
        emu.run(Reference([ZeroTrajectory()]), 2)


def test_stroke_abort_zeroes_actuators_and_keeps_data(emu):
    N = 64
    u_ff = np.zeros((N, 2))
    u_ff[:, 0] = 2.0  # 2 N on a 0.2 kg beam: leaves the +-1.2 mm stroke within ms
    tr = emu.run(ZERO_REF, N, u_ff=u_ff)
    assert tr.aborted and "stroke exceeded" in tr.abort_reason
    assert tr.abort_tick is not None and 0 < tr.abort_tick < 8 * N
    assert f"tick {tr.abort_tick}" in tr.abort_reason
    i = tr.abort_tick
    assert np.all(emu.core.record()["applied"][i:-1] == 0.0)  # actuators off from the trip on
    assert np.all(np.isfinite(tr.sensors_true_fine[:i]))
    assert np.all(np.isnan(tr.sensors_true_fine[i + 1:]))
    assert np.max(np.abs(tr.sensors_true_fine[i])) > 1.2e-3
    k = i // 8
    assert np.all(np.isfinite(tr.e[:k])) and np.all(np.isnan(tr.e[k + 1:]))


def test_saturation_abort():
    emu = BeamEmulator(sensor=SensorModel.ideal(), safety=SafetyLimits(stroke=1.0),
                       actuator=ActuatorModel(force_constant=4.0, current_limit=1.5, max_saturated_ticks=40))
    N = 20
    u_ff = np.zeros((N, 2))
    u_ff[:, 0] = 20.0  # > 2 x 6 N: both actuators saturate
    tr = emu.run(ZERO_REF, N, u_ff=u_ff)
    assert tr.aborted and "saturated for more than 40 ticks" in tr.abort_reason
    assert tr.abort_tick == 40  # saturated from tick 0, counted per tick: the 41st tick trips
    np.testing.assert_allclose(np.abs(tr.currents[0, :2]), 1.5)


def test_sensor_quantization_noise_and_delay():
    N = 40
    u_ff = np.zeros((N, 2))
    u_ff[:, 0] = 0.02  # static 0.3 mm, well inside the stroke
    q = BeamEmulator(sensor=SensorModel(resolution=1e-6)).run(ZERO_REF, N, u_ff=u_ff)
    steps = q.sensors_fine / 1e-6
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.max(np.abs(q.sensors_fine - q.sensors_true_fine)) <= 0.5e-6 + 1e-15
    n1 = BeamEmulator(sensor=SensorModel(resolution=0, noise_std=1e-7, seed=3)).run(ZERO_REF, N, u_ff=u_ff)
    n2 = BeamEmulator(sensor=SensorModel(resolution=0, noise_std=1e-7, seed=3)).run(ZERO_REF, N, u_ff=u_ff)
    n3 = BeamEmulator(sensor=SensorModel(resolution=0, noise_std=1e-7, seed=4)).run(ZERO_REF, N, u_ff=u_ff)
    np.testing.assert_array_equal(n1.sensors_fine, n2.sensors_fine)
    assert np.std(n1.sensors_fine - n3.sensors_fine) > 1e-8
    assert np.std(n1.sensors_fine - n1.sensors_true_fine) == pytest.approx(1e-7, rel=0.1)
    d = BeamEmulator(sensor=SensorModel(resolution=0, delay_ticks=5)).run(ZERO_REF, N, u_ff=u_ff)
    np.testing.assert_array_equal(d.sensors_fine[5:], d.sensors_true_fine[:-5])


def test_runner_implements_plant_runner(emu):
    runner = EmulatorRunner(emu, ZERO_REF, 16)
    assert isinstance(runner, PlantRunner)
    res = runner.run_trial(np.zeros((16, 2)))
    assert isinstance(res, TrialResult)
    assert res.e.shape == (16, 2) and res.e_fine.shape == (128, 2)
    assert not res.aborted and runner.trial_index == 1


def test_trial_cli_prints_one_json_object():
    out = subprocess.run([sys.executable, "-m", "hil.cli", "trial", "--json"], capture_output=True,
                         text=True, check=True, timeout=300)
    obj = json.loads(out.stdout)
    for key in ("rms_ek", "rms_et"):
        assert set(obj[key]) >= {"y", "rz"}
        assert all(0 < v < 1e-3 for v in obj[key].values())
    assert obj["aborted"] is False
