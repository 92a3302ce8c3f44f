"""The plant core with every effect on (hil.plant.effects.NOMINAL: the experiment profile's and
the floor and force-stroke curve too): hold(n) equals n ticks bit for bit (with faults and the
open-ended tape roll-over), and every runner gives the same trial."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.loop import BatchedRunner, ControllerBlock, TrialJob, run_trial
from hil.plant import ActuatorModel, PlantCore, SafetyLimits, SensorModel
from hil.plant.effects import NOMINAL  # every effect on (the experiment profile leaves two off)

from support import assert_same_trial, per_tick_trial

SENSOR = SensorModel(resolution=1e-6, seed=5)


@pytest.fixture(scope="module")
def cores():
    return PlantCore(sensor=SENSOR, effects=NOMINAL), PlantCore(sensor=SENSOR, effects=NOMINAL)


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**16), holds=st.lists(st.integers(1, 12), min_size=3, max_size=10))
def test_hold_of_n_ticks_equals_n_single_ticks_with_every_effect(cores, seed, holds):
    a, b = cores
    rng = np.random.default_rng(seed)
    cmds = rng.normal(scale=0.02, size=(len(holds), 3))
    a.start(seed)
    b.start(seed)
    for c, n in zip(cmds, holds):
        blk = a.hold(c, n)
        for _ in range(n):
            last = b.tick(c)
        np.testing.assert_array_equal(blk.measured[-1], last.measured[-1])
    ra, rb = a.record(), b.record()
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.data.qvel, b.data.qvel)
    np.testing.assert_array_equal(a._i_amp, b._i_amp)


def test_a_stroke_trip_inside_a_hold_acts_from_its_tick_with_every_effect():
    a, b = PlantCore(sensor=SENSOR, effects=NOMINAL), PlantCore(sensor=SENSOR, effects=NOMINAL)
    a.start(0)
    b.start(0)
    push = [1.2, 1.2, 0.0]
    fa = fb = None
    for _ in range(6):
        f = a.hold(push, 8).fault
        fa = fa or f
    for _ in range(48):
        f = b.tick(push).fault
        fb = fb or f
    assert fa is not None and fa == fb and fa.kind == "stroke"
    ra, rb = a.record(), b.record()
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    assert np.all(ra["applied"][fa.tick:-1] == 0.0)
    d = NOMINAL.actuation_delay_ticks
    np.testing.assert_array_equal(ra["applied"][:d], 0.0)  # the delay line starts empty
    assert np.all(np.abs(ra["applied"][d:fa.tick, :2] - 1.2) <= NOMINAL.dac_resolution)


def test_overcurrent_trips_at_the_same_tick_with_every_effect():
    act = ActuatorModel(force_constant=4.0, current_limit=1.5, max_saturated_ticks=43)
    a = PlantCore(sensor=SENSOR, actuator=act, safety=SafetyLimits(stroke=1.0), effects=NOMINAL)
    b = PlantCore(sensor=SENSOR, actuator=act, safety=SafetyLimits(stroke=1.0), effects=NOMINAL)
    a.start(0)
    b.start(0)
    big = [3.0, -3.0, 0.0]
    fa = [f for f in (a.hold(big, 8).fault for _ in range(10)) if f]
    fb = [f for f in (b.tick(big).fault for _ in range(80)) if f]
    assert len(fa) == len(fb) == 1 and fa[0] == fb[0] and fa[0].kind == "overcurrent" and fa[0].tick == 43
    ra, rb = a.record(), b.record()
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)


def test_an_open_ended_trial_keeps_the_noise_and_floor_streams_across_the_roll_over():
    a, b = PlantCore(sensor=SENSOR, effects=NOMINAL), PlantCore(sensor=SENSOR, effects=NOMINAL)
    n_ticks = 4096 + 800  # past one roll-over of the open-ended tape
    a.start(2, capacity=n_ticks)
    b.start(2)
    c = [0.004, 0.004, 0.0]
    for _ in range(n_ticks // 8):
        a.hold(c, 8)
        b.hold(c, 8)
    assert b.tape.base > 0
    ra, rb = a.record(), b.record(b.tape.base, n_ticks)
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key][b.tape.base:], rb[key], err_msg=key)


def test_in_process_per_tick_and_batched_trials_are_identical_with_every_effect():
    from hil.campaign.setup import TrialSetup, nominal_theta

    s = TrialSetup.build(duration=1.5)
    u = s.structure.feedforward(s.Psi, nominal_theta(s.structure))
    cores = [PlantCore(sensor=SENSOR, effects=NOMINAL) for _ in range(3)]
    ctrls = [ControllerBlock(s.feedback.K) for _ in range(3)]
    r, rf = ctrls[0].reference_samples(s.reference, s.n_samples)
    a = run_trial(cores[0], ctrls[0], r, rf, u, trial_index=4)
    b = per_tick_trial(cores[1], ctrls[1], r, rf, u, 4)
    with BatchedRunner(2) as br:
        c, d = br.run([TrialJob(cores[1], ctrls[1], r, rf, u, 4), TrialJob(cores[2], ctrls[2], r, rf, u, 5)])
    assert_same_trial(a, b)
    assert_same_trial(a, c)
    assert not a.aborted and not np.array_equal(a.sensors_fine, d.sensors_fine)
    assert not np.array_equal(a.e_fine, a.e_fine_true)
