"""Machines as data: the machine description, its loader, and a machine that is not the beam."""

from __future__ import annotations

import shutil

import control
import numpy as np
import pytest

from hil.models.flexible_beam.beam_mjcf import BeamParameters, decoupling_matrices
from hil.model.machine import MachineError, load_machine
from hil.plant.core import PlantCore
from support import ROOT

STAGE = ROOT / "tests" / "machines" / "one_axis_stage"


def test_the_beams_machine_toml_lists_the_decoupling_its_builder_derives():
    m = load_machine("flexible_beam")
    T_u, T_y = decoupling_matrices(BeamParameters())
    assert np.array_equal(m.Tu, T_u) and np.array_equal(m.Ty, T_y)
    import tomllib

    doc = tomllib.loads((ROOT / "hil" / "models" / "flexible_beam" / "machine.toml").read_text())
    assert np.array_equal(np.array(doc["decoupling"]["T_u"]), T_u)
    assert np.array_equal(np.array(doc["decoupling"]["T_y"]), T_y)
    assert (m.n_actuators, m.n_sensors, m.axis_names, m.input_names) == (3, 5, ("y", "rz"), ("F_y", "T_z"))
    assert m.ticks_per_sample == 8 and m.tick == 1 / 1024


def test_a_perturbed_beam_build_moves_its_decoupling_with_it():
    p = BeamParameters(force_constant=3.0)
    m = load_machine("flexible_beam", p)
    assert m.force_constants == (3.0, 3.0, 3.0) and m.params is p and m.mjcf_text is not None
    core = PlantCore(p)
    assert core.machine.force_constants == (3.0, 3.0, 3.0)


def test_a_machine_folder_gives_the_channel_counts():
    core = PlantCore(machine=str(STAGE))
    assert (core.n_actuators, core.n_sensors) == (1, 2)
    assert core.machine.sensor_names == ("enc", "tip") and core.machine.axis_names == ("x",)
    blk = core.start(0, capacity=8)
    assert blk.raw.shape == (1, 2) and blk.applied.shape == (0, 1)
    names, groups = core.beam_point_groups()
    assert names[-3:] == ["enc", "tip", "F"] and core.beam_points().shape == (len(names), 3)


def test_the_stage_steps_like_its_exact_zoh_model():
    """A current step on the stage: MuJoCo's steps against the exact ZOH of 1 / (m s^2 + c s + k)."""
    core = PlantCore(machine=str(STAGE))
    mach = core.machine
    n = 2048
    core.start(0, capacity=n)
    i = 0.02  # A -> 0.1 N
    core.hold([i], n)
    x = core.record()["raw"][:, 0]
    G = control.c2d(mach.linear(), mach.tick, "zoh")
    _, y = control.forced_response(G, np.arange(n + 1) * mach.tick, np.full(n + 1, i * 5.0))
    assert abs(x[-1] - 0.1 / 40.0) < 0.02 * 0.1 / 40.0  # settled near F / k after 2 s (time constant 0.5 s)
    # implicitfast at 4096 Hz against the exact solution: within 0.2 % of the static deflection
    np.testing.assert_allclose(x, y, rtol=0, atol=2e-3 * 0.1 / 40.0)


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace('T_y = [[1.0]]', 'T_y = [[1.0, 2.0]]'), "T_y (1, 1); got (1, 1) and (1, 2)"),
    (lambda t: t.replace('mjcf = "enc"', 'mjcf = "nope"'), "sensors.enc.mjcf must name a sensor of the MJCF"),
    (lambda t: t.replace('control_hz = 128', 'control_hz = 100'), "whole number of ticks"),
    (lambda t: t.replace('stroke = 0.01 ', 'stroke = -1 '), "stroke must be a positive number"),
    (lambda t: t.replace('tick_hz = 1024\n', ''), "required key is missing: 'tick_hz'"),
    (lambda t: t.replace('sensors = ["enc"]', 'sensors = ["zzz"]'), "machine.toml"),
    (lambda t: t + "\n[[[", "not valid TOML"),
])
def test_a_broken_machine_folder_is_refused_naming_what_is_wrong(tmp_path, edit, needle):
    folder = tmp_path / "stage"
    shutil.copytree(STAGE, folder)
    toml = folder / "machine.toml"
    toml.write_text(edit(toml.read_text()))
    with pytest.raises(MachineError, match=needle.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        PlantCore(machine=str(folder))


def test_an_unknown_machine_names_the_library():
    with pytest.raises(MachineError, match=r"one of \['flexible_beam'"):
        load_machine("no_such_machine")


def test_a_machine_without_a_builder_takes_no_beam_parameters():
    with pytest.raises(MachineError, match="has no builder"):
        load_machine(str(STAGE), BeamParameters())


def test_a_three_trial_campaign_learns_on_the_stage(tmp_path):
    from hil.campaign.learn import run_campaign
    from hil.campaign.scenario import resolve_scenario

    out = run_campaign(resolve_scenario(overrides={"trials": 3, "machine": str(STAGE)}), tmp_path / "run",
                       figures=False)
    rms = [t["rms_ek"]["x"] for t in out["trials"]]
    assert set(out["trials"][0]["rms_ek"]) == {"x"} and not any(t["aborted"] for t in out["trials"])
    assert rms[2] < 0.1 * rms[0]


def test_an_edited_machine_toml_is_read_again(tmp_path):
    """machine.toml is parsed once per version of the file: an edit after a load is seen by the next load."""
    from hil.model import machine as machine_mod

    folder = tmp_path / "stage"
    shutil.copytree(STAGE, folder)
    assert load_machine(str(folder)).axis_names == ("x",)
    doc = machine_mod._read_doc(folder / "machine.toml")
    doc.clear()  # a caller's copy: the memoised document is untouched
    assert machine_mod._read_doc(folder / "machine.toml") != {}
    toml = folder / "machine.toml"
    toml.write_text(toml.read_text() + "\n[[[")
    with pytest.raises(MachineError, match="not valid TOML"):
        load_machine(str(folder))
