"""Export: the FMU's model description (checked by FMPy), its content, and the refusals of the build."""

from __future__ import annotations

import zipfile

import pytest
from click.testing import CliRunner

from hil.cli.main import main
from hil.fmi.build import build_fmu
from hil.models.flexible_beam.beam_mjcf import IO_TICK
from hil.model.machine import MachineError


def test_fmpy_validation_reports_no_problem(beam_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(beam_fmu)) == []


def test_model_description_has_units_descriptions_and_causality(beam_fmu):
    from fmpy import read_model_description

    md = read_model_description(str(beam_fmu), validate=True)
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert float(md.defaultExperiment.stepSize) == IO_TICK
    v = {x.name: x for x in md.modelVariables}
    assert [x.name for x in md.modelVariables if x.causality == "input"] == ["u1", "u2", "u3"]
    for name in ("u1", "u2", "u3", "u1_applied"):
        assert v[name].unit == "A"
    for s in range(1, 6):
        assert v[f"s{s}"].unit == "m" and v[f"s{s}"].causality == "output"
        assert v[f"s{s}_true"].unit == "m" and v[f"s{s}_true"].causality == "output"
    assert (v["y"].unit, v["rz"].unit) == ("m", "rad")
    assert (v["fault"].type, v["fault_tick"].type, v["fault_reason"].type) == ("Integer", "Integer", "String")
    params = {x.name: x for x in md.modelVariables if x.causality == "parameter"}
    assert set(params) == {"profile", "seed", "trial", "stroke", "current_limit", "quantization", "noise", "delay"}
    assert (params["stroke"].unit, float(params["stroke"].start)) == ("m", 1.2e-3)
    assert (params["current_limit"].unit, float(params["current_limit"].start)) == ("A", 1.5)
    assert params["profile"].start == "ideal"
    assert all(x.description for x in md.modelVariables)
    assert {u.name for u in md.unitDefinitions} == {"A", "m", "rad"}


def test_fmu_carries_its_machine_description_and_documentation(beam_fmu):
    names = set(zipfile.ZipFile(beam_fmu).namelist())
    assert {"resources/hil_machine/machine.toml", "resources/hil_machine/beam.xml", "resources/hil_fmu.json",
            "resources/hil_fmu_slave.py", "documentation/_main.html", "documentation/machine_README.md",
            "binaries/linux64/flexible_beam.so"} <= names
    doc = zipfile.ZipFile(beam_fmu).read("documentation/_main.html").decode()
    for text in ("doStep", "0.0009765625", "sdff-hil and its dependencies installed", "u1", "fault_tick"):
        assert text in doc


def test_profile_sets_the_default_of_the_profile_parameter(tmp_path):
    from fmpy import read_model_description

    p = build_fmu(tmp_path / "exp.fmu", profile="experiment")
    md = read_model_description(str(p))
    assert {x.name: x.start for x in md.modelVariables}["profile"] == "experiment"


@pytest.mark.parametrize("kwargs, exc, text", [
    ({"out": "beam.zip"}, ValueError, "ending in .fmu"),
    ({"out": "missing/beam.fmu"}, ValueError, "existing, writable folder"),
    ({"out": "b.fmu", "profile": "rough"}, ValueError, "profile must be one of"),
    ({"out": "b.fmu", "machine": "no_such_machine"}, MachineError, "no_such_machine"),
])
def test_build_refuses_bad_arguments_before_writing(tmp_path, kwargs, exc, text):
    kw = dict(kwargs)
    out = tmp_path / kw.pop("out")
    with pytest.raises(exc, match=text):
        build_fmu(out, **kw)
    assert list(tmp_path.iterdir()) == []


def test_build_does_not_overwrite_without_force(tmp_path):
    out = tmp_path / "b.fmu"
    out.write_bytes(b"keep")
    with pytest.raises(FileExistsError, match="exists"):
        build_fmu(out)
    assert out.read_bytes() == b"keep" and sorted(p.name for p in tmp_path.iterdir()) == ["b.fmu"]
    build_fmu(out, force=True)
    assert zipfile.is_zipfile(out)


def test_cli_export_and_its_one_line_errors(tmp_path):
    out = tmp_path / "beam.fmu"
    r = CliRunner().invoke(main, ["fmu", "export", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "FMPy validation: no problem" in r.output and "inputs [A]: u1, u2, u3" in r.output
    before = out.read_bytes()
    for args, text in ((["--out", str(out)], "--out must not overwrite"),
                       (["--out", str(tmp_path / "x.zip")], "ending in .fmu"),
                       (["--machine", "nope", "--out", str(tmp_path / "n.fmu")], "--machine"),
                       (["--profile", "rough", "--out", str(tmp_path / "p.fmu")], "rough")):
        r = CliRunner().invoke(main, ["fmu", "export", *args])
        assert r.exit_code == 2, r.output
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and text in lines[0] and "Traceback" not in r.output, r.output
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["beam.fmu"]


def test_another_machine_exports_with_its_own_channels_and_runs_its_core(tmp_path):
    """The one-axis test stage: one input F [A], sensors enc and tip, axis x; FMPy reproduces the core."""
    import numpy as np
    from fmpy import read_model_description, simulate_fmu
    from fmpy.validation import validate_fmu

    from hil.loop.ports import CorePort
    from hil.plant.core import PlantCore
    from support import ROOT

    folder = ROOT / "tests" / "machines" / "one_axis_stage"
    p = build_fmu(tmp_path / "stage.fmu", machine=folder)
    assert validate_fmu(str(p)) == []
    md = read_model_description(str(p))
    v = {x.name: x for x in md.modelVariables}
    assert md.modelName == "one_axis_stage" and [x.name for x in md.modelVariables if x.causality == "input"] == ["F"]
    assert {"enc", "tip", "enc_true", "tip_true", "x", "F_applied", "fault"} <= set(v)
    assert float(v["current_limit"].start) == 3.0 and float(v["stroke"].start) == 0.01
    cmds = [0.5, -0.25, 1.0, 0.0]
    port = CorePort(PlantCore(machine=folder))
    port.start(0, capacity=32)
    for c in cmds:
        port.hold([c], 8)
    rec = port.record()
    table = np.array([(k * 8 * IO_TICK, c) for k, c in enumerate(cmds)], dtype=[("time", float), ("F", float)])
    res = simulate_fmu(str(p), stop_time=32 * IO_TICK, output_interval=IO_TICK, input=table,
                       output=["enc", "tip", "x"])
    assert np.array_equal(np.column_stack([res["enc"], res["tip"]]), rec.measured)
    assert np.array_equal(res["x"], rec.measured[:, 0])


def test_a_pythonfmu_without_its_wrapper_binary_is_refused(tmp_path, monkeypatch):
    from pythonfmu import FmuBuilder

    monkeypatch.setattr(FmuBuilder, "has_binary", staticmethod(lambda: False))
    with pytest.raises(RuntimeError, match="no prebuilt wrapper for this platform"):
        build_fmu(tmp_path / "b.fmu")
    assert list(tmp_path.iterdir()) == []
