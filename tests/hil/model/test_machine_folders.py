"""A user's mistakes in a machine folder (issue 33 in the machine core): one line naming the file and the key,
exit 2, nothing written; and the beam read like any machine (issue 29)."""

from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

from hil.cli.main import main as hil_main
from hil.model.machine import MachineError, load_machine
from support import ROOT

XY = ROOT / "tests" / "machines" / "xy_stage"


def _folder(tmp_path, edit):
    folder = tmp_path / "m"
    shutil.copytree(XY, folder)
    edit(folder)
    return folder


def _toml(old: str, new: str):
    def edit(folder):
        p = folder / "machine.toml"
        text = p.read_text()
        assert old in text
        p.write_text(text.replace(old, new, 1))
    return edit


def _append_bytes(data: bytes):
    def edit(folder):
        with open(folder / "machine.toml", "ab") as fh:
            fh.write(data)
    return edit


MISTAKES = [
    (_toml("tick_hz = 4000", 'tick_hz = "fast"'), r"machine.toml: tick_hz must be a positive number \(Hz\); got "
                                                   r"tick_hz = 'fast'"),
    (_toml("tick_hz = 4000", "tick_hz = 0"), r"machine.toml: tick_hz must be a positive number \(Hz\); got tick_hz = 0"),
    (_toml("control_hz = 1000", "control_hz = -5"), r"control_hz must be a positive number \(Hz\); got control_hz = -5"),
    (_toml("stroke = 0.1 ", "stroke = true "), r"stroke must be a positive number \(m\); got stroke = True"),
    (_toml('force_constant = 20.0   # N/A', 'force_constant = "20"'), r"force_constant must be a positive number "
                                                                      r"\(actuators.Fx, N per A\); got "),
    (_toml('T_u = [[1.0, 0.0], [0.0, 1.0]]\n', 'T_u = [[1.0, 0.0], [0.0, 1.0]]\nsensors = ["enc_z"]\n'),
     r"decoupling.sensors must name sensors of the machine \['enc_x', 'enc_y'\]; got \['enc_z'\]"),
    (lambda f: (_toml('[realism]', '[spare]')(f), _toml('name = "xy_stage"', 'realism = 3\nname = "xy_stage"')(f)),
     r"realism must be a table; got realism = 3"),
    (_toml("tick_hz = 4000", "tick_hz = 4000\ntick_rate = 4000"), r"machine.toml: unknown key 'tick_rate' \(did you "
                                                                   r"mean 'tick_hz'\?\); the known keys are name, "),
    (_toml("force_constant = 20.0   # N/A", "force_constant = 20.0\nforce_konstant = 2"),
     r"unknown key 'actuators.Fx.force_konstant' \(did you mean 'force_constant'\?\); the known keys are name, mjcf"),
    (_toml("bandwidth_hz = 20.0", "bandwith_hz = 20.0"), r"unknown key 'feedback.bandwith_hz' \(did you mean "
                                                        r"'bandwidth_hz'\?\)"),
    (_toml("duration = 0.5", "duration = 0.5\n[reference.x]\ndistanse = 0.01"),
     r"unknown key 'reference.x.distanse' \(did you mean 'distance'\?\)"),
    (_toml("floor_direction", "floor_dir"), r"unknown key 'realism.floor_dir' \(did you mean 'floor_direction'\?\)"),
    (_toml('axes = [{ name = "x", unit = "m" }', 'axes = [{ name = "x", units = "m" }'),
     r"unknown key 'decoupling.axes.units' \(did you mean 'unit'\?\)"),
    (_append_bytes(b"\n# caf\xe9\n"), r"machine.toml must be UTF-8 text; got byte 0xe9 at offset \d+ \(line \d+\)"),
    (_append_bytes(b"\ndeep = " + b"[" * 4000 + b"]" * 4000 + b"\n"), r"machine.toml: its arrays or inline tables "
                                                                      r"are nested too deeply to parse"),
    (_append_bytes(b"\ntick_hz = \n"), r"machine.toml: not valid TOML"),
]


@pytest.mark.parametrize("edit, match", MISTAKES)
def test_a_broken_machine_toml_is_one_line_naming_file_and_key(tmp_path, edit, match):
    folder = _folder(tmp_path, edit)
    with pytest.raises(MachineError, match=match) as e:
        load_machine(folder)
    assert str(folder / "machine.toml") in str(e.value) and "\n" not in str(e.value)
    run = tmp_path / "run"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", str(folder), "--trials", "2", "--no-figures",
                                        "--out", str(run)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and not run.exists(), res.output
    res = CliRunner().invoke(hil_main, ["validate", "--machine", str(folder)])
    assert res.exit_code == 2 and res.stderr.strip().count("\n") == 0 and "machine.toml" in res.stderr, res.output


def test_a_machine_folder_without_its_mjcf_is_refused_before_anything_is_written(tmp_path):
    folder = _folder(tmp_path, lambda f: (f / "xy_stage.xml").unlink())
    load_machine(folder)  # the description reads (an FMU-only plant needs no MJCF) ...
    with pytest.raises(MachineError, match=r"mjcf must name the MJCF file of the machine folder; got mjcf = "
                                           r"'xy_stage.xml', and .*xy_stage.xml is not a file"):
        load_machine(folder).load_mujoco()  # ... but compiling it does not
    run = tmp_path / "run"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", str(folder), "--trials", "2", "--no-figures",
                                        "--out", str(run)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "xy_stage.xml is not a file" in res.stderr
    assert not run.exists()
    res = CliRunner().invoke(hil_main, ["validate", "--machine", str(folder)])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "xy_stage.xml is not a file" in res.stderr
    out = tmp_path / "x.fmu"
    res = CliRunner().invoke(hil_main, ["fmu", "export", "--machine", str(folder), "--out", str(out)])
    assert res.exit_code == 2 and not out.exists()


def test_the_beam_is_read_from_its_folder_like_any_machine():
    beam = load_machine(None)
    assert beam.builder == "hil.models.flexible_beam.beam_mjcf:machine_from_parameters"
    assert set(beam.parameters) >= {"coil_mass", "youngs_modulus"} and beam.parameters["coil_mass"]["length"] == 3
    assert beam.feedback["rigid_body"][0] > 0 and len(beam.feedback["stiffness"]) == beam.n_axes  # from its build
    built = load_machine(None, {"coil_mass": [0.02, 0.02, 0.02]})
    assert built.params.coil_mass == (0.02, 0.02, 0.02) and built.feedback["rigid_body"][0] > beam.feedback[
        "rigid_body"][0]
    import hil.model.beam as shim

    from hil.models.flexible_beam import beam_mjcf

    assert shim.BeamParameters is beam_mjcf.BeamParameters  # older imports still work


def test_the_plant_keys_and_their_ranges_come_from_the_machine():
    from hil.campaign.scenario import ScenarioError, plant_ranges, resolve

    assert plant_ranges(None)["youngs_modulus"] == (5e10, 4e11, 0) and plant_ranges("h_gantry") == {}
    with pytest.raises(ScenarioError, match=r"plant.youngs_modulus must be a finite number >= 5e\+10"):
        resolve(None, {"plant.youngs_modulus": 1.0})
    with pytest.raises(ScenarioError, match=r"unknown scenario key 'plant.x_c'"):
        resolve(None, {"plant.x_c": 0.01})
    assert dict(resolve(None, {"machine": "h_gantry", "plant.x_c": 0.05}).plant) == {"x_c": 0.05}


ALL_FOLDERS = sorted(p.parent for base in ("hil/models", "tests/machines", "examples/machines")
                     for p in (ROOT / base).glob("*/machine.toml"))


@pytest.mark.parametrize("folder", ALL_FOLDERS, ids=lambda p: p.name)
def test_every_machine_folder_of_the_project_has_only_known_keys(folder):
    """Every library, test and example machine loads under the unknown-key check (and names its axes)."""
    m = load_machine(folder)
    assert m.n_axes >= 1 and len(m.axis_names) == m.n_axes


def test_an_unknown_key_of_a_parameter_range_is_refused(tmp_path):
    def edit(folder):
        with open(folder / "machine.toml", "a") as fh:
            fh.write('\n[parameters]\ntool_mass = { low = 0.1, hihg = 0.3, unit = "kg" }\n')
    folder = _folder(tmp_path, edit)
    with pytest.raises(MachineError, match=r"unknown key 'parameters.tool_mass.hihg' \(did you mean 'high'\?\); "
                                           r"the known keys are low, high, length, unit"):
        load_machine(folder)


def test_parameters_give_ranges_for_every_key_or_units_only(tmp_path):
    def edit(folder):
        with open(folder / "machine.toml", "a") as fh:
            fh.write('\n[parameters]\na = { low = 0.0, high = 1.0, unit = "kg" }\nb = { unit = "m" }\n')
    with pytest.raises(MachineError, match=r"every \[parameters\] entry must give low and high, or none .* got "
                                           r"ranges for \['a'\] and none for \['b'\]"):
        load_machine(_folder(tmp_path, edit))
