"""The plant core: per-tick and per-hold interfaces agree bit for bit, and every runner
(in process, tick by tick, batched, over UDP in lockstep) gives the same trial, including
a stroke abort and an overcurrent trip at the same tick."""

from __future__ import annotations

import numpy as np
import pytest

from support import CASES, NOISY, ROOT, assert_same_trial, make_case, per_tick_trial, trip_actuator
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.loop import BatchedRunner, TrialJob, run_trial
from hil.plant import PlantCore, SafetyLimits, SensorModel



@pytest.fixture(scope="module")
def cores():
    return PlantCore(sensor=NOISY), PlantCore(sensor=NOISY)


def _tapes(core: PlantCore) -> dict[str, np.ndarray]:
    return core.record()


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**16), holds=st.lists(st.integers(1, 12), min_size=3, max_size=12))
def test_hold_of_n_ticks_equals_n_single_ticks(cores, seed, holds):
    a, b = cores
    rng = np.random.default_rng(seed)
    cmds = rng.normal(scale=0.05, size=(len(holds), 3))
    a.start(seed)
    b.start(seed)
    for c, n in zip(cmds, holds):
        blk = a.hold(c, n)
        for _ in range(n):
            last = b.tick(c)
        np.testing.assert_array_equal(blk.measured[-1], last.measured[-1])
    ra, rb = _tapes(a), _tapes(b)
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    np.testing.assert_array_equal(a.data.qvel, b.data.qvel)


@pytest.mark.parametrize("max_sat", [40, 43, 47])
def test_overcurrent_trips_at_the_same_tick_per_tick_and_per_hold(max_sat):
    act = trip_actuator(max_sat)
    a = PlantCore(sensor=SensorModel.ideal(), actuator=act, safety=SafetyLimits(stroke=1.0))
    b = PlantCore(sensor=SensorModel.ideal(), actuator=act, safety=SafetyLimits(stroke=1.0))
    a.start(0)
    b.start(0)
    big = [3.0, -3.0, 0.0]  # clipped to +-1.5 A: a torque that pins the beam at its end stops
    faults = []
    for _ in range(10):
        blk = a.hold(big, 8)
        faults.append(blk.fault)
    per_tick = []
    for _ in range(80):
        per_tick.append(b.tick(big).fault)
    fa = [f for f in faults if f is not None]
    fb = [f for f in per_tick if f is not None]
    assert len(fa) == len(fb) == 1 and fa[0] == fb[0]
    assert fa[0].kind == "overcurrent" and fa[0].tick == max_sat  # saturated from tick 0: the (max+1)-th trips
    assert f"more than {max_sat} ticks" in fa[0].reason and f"(tick {max_sat})" in fa[0].reason
    ra, rb = a.record(), b.record()
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    assert np.all(ra["applied"][max_sat:-1] == 0.0) and np.all(np.abs(ra["applied"][:max_sat, :2]) == 1.5)


def test_a_stroke_trip_inside_a_hold_acts_from_its_tick():
    """The hold is run again from its start with zero current from the offending tick on."""
    a, b = PlantCore(sensor=SensorModel.ideal()), PlantCore(sensor=SensorModel.ideal())
    a.start(0)
    b.start(0)
    push = [1.2, 1.2, 0.0]  # 9.6 N on the beam: the stroke goes within a few ms
    fa = fb = None
    for _ in range(6):
        f = a.hold(push, 8).fault
        fa = fa or f
    for _ in range(48):
        f = b.tick(push).fault
        fb = fb or f
    assert fa is not None and fa == fb and fa.kind == "stroke" and fa.tick % 8 != 0
    assert "stroke exceeded: sensor s" in fa.reason and f"(tick {fa.tick})" in fa.reason
    ra, rb = a.record(), b.record()
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    assert np.all(ra["applied"][fa.tick:-1] == 0.0) and np.all(ra["applied"][:fa.tick] == push)
    assert np.max(np.abs(ra["raw"][fa.tick])) > 1.2e-3 >= np.max(np.abs(ra["raw"][:fa.tick]))


def test_an_open_ended_trial_keeps_the_noise_stream_across_the_tape_roll_over():
    a, b = PlantCore(sensor=NOISY), PlantCore(sensor=NOISY)
    n_ticks = 9000  # more than two roll-overs of the open-ended tape
    a.start(5, capacity=n_ticks)
    b.start(5)
    c = [0.01, 0.02, 0.0]
    for _ in range(n_ticks // 8):
        a.hold(c, 8)
        b.hold(c, 8)
    ra = a.record()
    rb = b.record(b.tape.base, n_ticks)
    for key in ("raw", "measured", "applied"):
        np.testing.assert_array_equal(ra[key][b.tape.base:], rb[key], err_msg=key)
    assert b.tape.base > 0


def test_sensor_delay_shifts_the_measurement_by_whole_ticks():
    for d in (1, 3, 8):
        ref, dly = PlantCore(sensor=SensorModel(resolution=0.0)), PlantCore(sensor=SensorModel(resolution=0.0, delay_ticks=d))
        for core in (ref, dly):
            core.start(0)
            for k in range(10):
                core.hold([0.02 * (k % 3), 0.01, 0.0], 8)
        m0, m1 = ref.record()["measured"], dly.record()["measured"]
        np.testing.assert_array_equal(m1[d:], m0[:-d])
        np.testing.assert_array_equal(m1[:d], np.repeat(m0[:1], d, axis=0))  # tick 0 before that


@settings(max_examples=12, deadline=None)
@given(resolution=st.sampled_from([0.0, 1e-6, 2.5e-7]), noise=st.sampled_from([0.0, 3e-7]),
       delay=st.integers(0, 4), seed=st.integers(0, 2**16), holds=st.lists(st.integers(1, 9), min_size=1, max_size=6))
def test_measured_now_is_the_tapes_measured_row_bit_for_bit(resolution, noise, delay, seed, holds):
    """The runner's per-row sensor model (Python floats) equals the tape's vectorised one,
    the sign of zero included (np.rint(-0.3) is -0.0)."""
    core = PlantCore(sensor=SensorModel(resolution=resolution, noise_std=noise, delay_ticks=delay, seed=seed))
    core.start(seed % 7, capacity=sum(holds))
    rng = np.random.default_rng(seed)
    for n in holds:
        now = core.measured_now()
        tape_row = core.reading()[0]
        assert np.array_equal(now, tape_row) and np.array_equal(np.signbit(now), np.signbit(tape_row))
        core.advance(rng.uniform(-0.05, 0.05, 3), n)
    assert np.array_equal(core.measured_now(), core.reading()[0])


def test_bad_hold_inputs_are_named():
    core = PlantCore()
    with pytest.raises(RuntimeError, match="call start"):
        core.hold([0, 0, 0], 8)
    core.start(0, capacity=16)
    with pytest.raises(ValueError, match="currents must hold 3 values"):
        core.hold([0, 0], 8)
    with pytest.raises(ValueError, match="currents must be finite"):
        core.hold([np.nan, 0, 0], 8)
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        core.hold([0, 0, 0], 0)
    with pytest.raises(ValueError, match="capacity of 16 ticks"):
        core.hold([0, 0, 0], 17)


# ---------------------------------------------------------------------- runners
@pytest.mark.parametrize("name", sorted(CASES))
def test_in_process_per_tick_and_batched_trials_are_identical(paper, name):
    cores, ctrls, r, rf, u = make_case(paper, name, n_cores=3)
    a = run_trial(cores[0], ctrls[0], r, rf, u, trial_index=4)
    b = per_tick_trial(cores[1], ctrls[1], r, rf, u, 4)
    with BatchedRunner(2) as br:  # worker processes
        c, d = br.run([TrialJob(cores[1], ctrls[1], r, rf, u, 4), TrialJob(cores[2], ctrls[2], r, rf, u, 5)])
    with BatchedRunner(2, backend="thread") as br:
        c2, d2 = br.run([TrialJob(cores[1], ctrls[1], r, rf, u, 4), TrialJob(cores[2], ctrls[2], r, rf, u, 5)])
    assert_same_trial(a, b)
    assert_same_trial(a, c)
    assert_same_trial(a, c2)
    assert_same_trial(d, d2)
    if name == "normal":
        assert not a.aborted and not np.array_equal(a.sensors_fine, d.sensors_fine)  # other seed, other noise
        assert np.isfinite(a.e_fine_true).all() and not np.array_equal(a.e_fine, a.e_fine_true)
    else:
        assert a.aborted and a.abort_kind == name and a.abort_tick % 8 != 0, (a.abort_kind, a.abort_tick)


def test_the_registry_drives_the_command_line_choices():
    """Adding a choice is one registry entry: both CLIs and the scenario validation follow it."""
    from click.testing import CliRunner

    import hil.cli.main
    import sdff.cli.commands
    from hil.campaign.scenario import ScenarioError, validate_scenario
    from sdff.registry import names

    for cli, cmd in ((hil.cli.main.main, ["campaign", "--help"]), (sdff.cli.commands.main, ["ilc-demo", "--help"])):
        out = CliRunner().invoke(cli, cmd).output
        for kind in ("structure", "differentiator"):
            for n in names(kind, campaign=True):
                assert n in out, (kind, n, cmd)
    with pytest.raises(ScenarioError, match=r"differentiator must be one of \['multirate', 'backward'\]"):
        validate_scenario({"differentiator": "single_rate"})  # registered, but not for campaigns


def test_only_the_plant_core_steps_mujoco():
    """grep: hil/plant/core.py is the one module that calls mj_step / mj_step1 / mj_step2 / rollout."""
    import re

    root = ROOT / "hil"
    pat = re.compile(r"\bmj_step[12]?\b|\brollout\s*\(")
    callers = sorted(str(p.relative_to(root)) for p in root.rglob("*.py") if pat.search(p.read_text()))
    assert callers == ["plant/core.py"], callers


def test_hil_public_names_resolve():
    import hil

    for name in hil.__all__:
        assert getattr(hil, name) is not None, name
