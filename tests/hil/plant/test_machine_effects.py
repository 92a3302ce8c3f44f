"""Realism for every machine: effects per actuator and sensor, the machine's own parts in its folder, and a
profile a machine cannot take refused in one line before anything is written (issue 29)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from hil.campaign.scenario import ScenarioError, resolve
from hil.cli.main import main as hil_main
from hil.model.machine import load_machine
from hil.plant.effects import (COUPLING_X, DAC_BITS, EXPERIMENT, RANGES, EffectsError, machine_effects,
                               machine_model_with_masses, profile_effects)
from support import ROOT

XY = str(ROOT / "tests" / "machines" / "xy_stage")


def test_the_beams_realism_table_is_the_documented_nominal():
    beam = load_machine(None)
    nominal = {r.key: r.nominal for r in RANGES}
    assert tuple(beam.realism["kf_gain"]) == nominal["kf_gain"]
    assert tuple(beam.realism["coupling_masses"]) == nominal["coupling_masses"]
    assert tuple(beam.realism["coupling_x"]) == COUPLING_X
    assert machine_effects(beam, "experiment") == EXPERIMENT == profile_effects("experiment")
    assert machine_effects(beam, "experiment").dac_resolution == 2 * beam.current_limit / 2**DAC_BITS


def test_a_machine_without_realism_data_refuses_the_effects_that_need_them():
    g = load_machine("h_gantry")
    with pytest.raises(EffectsError, match=r"^machine 'h_gantry' cannot take profile 'experiment' with effects "
                                           r"\['coupling', 'mismatch'\]: .*effects.coupling = false, "
                                           r"effects.mismatch = false") as e:
        machine_effects(g, "experiment")
    assert "\n" not in str(e.value)
    fx = machine_effects(g, "experiment", {"coupling": False, "mismatch": False})
    assert fx.dac_resolution == 2 * 8.0 / 2**DAC_BITS and fx.kf_gain == () and fx.added_masses == ()
    assert fx.actuation_delay_ticks == 1 and fx.noise_white_std > 0  # the machine-independent effects stay on
    fx = machine_effects(g, "experiment", {"coupling": False, "kf_gain": [1.05, 0.95]})  # a draw given: no need
    assert fx.kf_gain == (1.05, 0.95)
    with pytest.raises(ValueError, match=r"kf_gain must hold one factor per actuator of machine 'h_gantry' "
                                         r"\(2: \['F1', 'F2'\]\); got kf_gain=\[1.02, 0.985, 1.01\]"):
        machine_effects(g, "ideal", {"kf_gain": [1.02, 0.985, 1.01]})
    with pytest.raises(EffectsError, match=r"with effects \['floor'\]: .*floor_direction"):
        machine_effects(g, "ideal", {"floor": True})


def test_a_campaign_sweep_and_fmu_refuse_the_profile_before_anything_is_written(tmp_path):
    run = tmp_path / "run"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", "h_gantry", "--profile", "experiment", "--trials", "2",
                                        "--no-figures", "--out", str(run)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "cannot take profile 'experiment'" in res.stderr
    assert not run.exists()
    fmu = tmp_path / "g.fmu"
    res = CliRunner().invoke(hil_main, ["fmu", "export", "--machine", "h_gantry", "--profile", "experiment",
                                        "--out", str(fmu)])
    assert res.exit_code == 2 and "cannot take profile 'experiment'" in res.stderr and not fmu.exists()
    from hil.sweep.spec import SweepSpecError, parse_spec

    with pytest.raises(SweepSpecError, match="^base: machine 'h_gantry' cannot take profile 'experiment'"):
        parse_spec({"base": {"machine": "h_gantry", "profile": "experiment", "trials": 2}})
    with pytest.raises((SweepSpecError, ScenarioError), match="cannot take profile 'experiment'"):
        parse_spec({"base": {"machine": "h_gantry", "trials": 2},  # every point is checked before the sweep starts
                    "grid": {"profile": ["ideal", "experiment"]}})


def test_the_xy_stage_takes_the_experiment_profile_with_its_own_parts():
    m = load_machine(XY)
    fx = machine_effects(m, "experiment")
    assert fx.kf_gain == (1.015, 0.99) and fx.added_masses == ((0.05, 0.03), (0.02, -0.03))
    import mujoco

    base, heavy = m.load_mujoco(), machine_model_with_masses(m, fx.added_masses)
    b = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, "x_carriage")
    assert heavy.body_mass[b] == pytest.approx(base.body_mass[b] + 0.07, rel=1e-12)
    x_com = (0.05 * 0.03 + 0.02 * -0.03) / (base.body_mass[b] + 0.07)  # the carriage's own centre is at x = 0
    assert heavy.body_ipos[b, 0] == pytest.approx(x_com, rel=1e-12)
    assert resolve(None, {"machine": XY, "profile": "experiment", "effects.floor": True}).profile == "experiment"


def test_the_floor_acts_along_the_machines_own_direction():
    from hil.plant.core import PlantCore
    from hil.plant.io import SensorModel

    m = load_machine(XY)  # the floor along y: it moves the y-carriage, never x (the guides are orthogonal)
    core = PlantCore(machine=m, sensor=SensorModel(resolution=0.0), effects=machine_effects(m, "ideal", {"floor": True}))
    core.start(0, capacity=4000)
    core.hold([0.0, 0.0], 4000)
    raw = core.record()["raw"]
    assert np.abs(raw[:, 1]).max() > 1e-9 and np.abs(raw[:, 0]).max() < 1e-12


def test_the_floor_and_the_drive_superpose_on_a_linear_machine():
    """The floor's load and the motors' force add on the XY stage (linear guides, no force-stroke curve): a
    regression test for a floor loop that once changed the force constant."""
    from hil.plant.core import PlantCore
    from hil.plant.io import SensorModel

    m = load_machine(XY)

    def run(switches, cmd):
        core = PlantCore(machine=m, sensor=SensorModel(resolution=0.0), effects=machine_effects(m, "ideal", switches))
        core.start(0, capacity=4000)
        core.hold(cmd, 4000)
        return core.record()["raw"]

    cmd, zero = [2.0, 3.0], [0.0, 0.0]  # about 0.1 m in a second: the stroke trips only past 0.1 m
    both = run({"floor": True, "amplifier": True}, cmd)
    only_floor, only_drive = run({"floor": True, "amplifier": True}, zero), run({"amplifier": True}, cmd)
    scale = np.abs(only_drive).max()
    assert scale > 1e-3
    np.testing.assert_allclose(both - only_floor, only_drive, rtol=0, atol=1e-12 * scale)


def _xy_copy(tmp_path, old: str, new: str):
    import shutil

    folder = tmp_path / "xy"
    if not folder.exists():
        shutil.copytree(XY, folder)
    toml = folder / "machine.toml"
    assert old in toml.read_text()
    toml.write_text(toml.read_text().replace(old, new))
    return load_machine(folder)


def test_an_encoder_machine_reads_at_its_own_resolution_under_the_adc_effect(tmp_path):
    """Before: the beam's analog chain's ADC step (0.1 um) replaced every machine's sensor step."""
    m = _xy_copy(tmp_path, "resolution = 1e-7", "resolution = 1e-8")
    assert machine_effects(m, "experiment").sensor_quantization == 1e-8
    assert machine_effects(load_machine(None), "experiment").sensor_quantization == EXPERIMENT.sensor_quantization


def test_a_machine_sets_its_own_nominal_values_in_its_realism_table(tmp_path):
    m = _xy_copy(tmp_path, "[realism]\n", "[realism]\nnoise_white_std = 2e-8\namplifier_bandwidth_hz = 4000.0\n"
                                          "floor_band_hz = [5.0, 600.0]\n")
    fx = machine_effects(m, "experiment", {"floor": True})
    assert (fx.noise_white_std, fx.amplifier_bandwidth_hz, fx.floor_band_hz) == (2e-8, 4000.0, (5.0, 600.0))
    assert machine_effects(m, "experiment").floor_velocity_rms == 0.0  # the profile leaves the floor off
    bad = _xy_copy(tmp_path, "floor_band_hz = [5.0, 600.0]", "floor_band_hz = [5.0, 3000.0]")
    with pytest.raises(EffectsError, match=r"floor_band_hz must lie below the machine's Nyquist frequency 2000 Hz"):
        machine_effects(bad, "ideal")
    bad = _xy_copy(tmp_path, "noise_white_std = 2e-8", "noise_white_std = -1.0")
    with pytest.raises(EffectsError, match=r"machine 'xy_stage': realism.noise_white_std must be a finite number "
                                           r">= 0; got -1.0"):
        machine_effects(bad, "ideal")


def test_a_sweep_draws_kf_gain_one_factor_per_actuator_of_the_swept_machine():
    """Before: a random effects.kf_gain without size was a scalar (every point refused)."""
    from hil.model.trust import set_trust_machine_code
    from hil.sweep import parse_spec

    set_trust_machine_code(True)
    try:
        spec = parse_spec({"sweep": {"name": "kf", "seed": 3, "samples": 2},
                           "base": {"machine": XY, "trials": 2, "profile": "experiment"},
                           "random": {"effects": {"kf_gain": {"dist": "uniform", "low": 0.9, "high": 1.1}}}})
    finally:
        set_trust_machine_code(False)
    gains = [p.params["effects.kf_gain"] for p in spec.points()]
    assert all(len(g) == 2 and all(0.9 <= x <= 1.1 for x in g) for g in gains)
