"""``--plant fmi://PATH.fmu`` on ``hil campaign`` and ``hil trial``: the round trip, and bad plants refused."""

from __future__ import annotations

import json
import shutil
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner

from hil.cli.main import main


def _run(args):
    r = CliRunner().invoke(main, args)
    return r.exit_code, r.output


@pytest.mark.slow
def test_campaign_on_the_fmu_equals_the_in_process_campaign_trial_for_trial(beam_fmu, tmp_path):
    a, b = tmp_path / "inprocess", tmp_path / "fmu"
    code, out = _run(["campaign", "--trials", "5", "--out", str(a), "--no-figures", "--json"])
    assert code == 0, out
    code, out = _run(["campaign", "--trials", "5", "--out", str(b), "--no-figures", "--json",
                      "--plant", f"fmi://{beam_fmu}"])
    assert code == 0, out
    files = sorted(p.name for p in (a / "trials").iterdir())
    assert files == sorted(p.name for p in (b / "trials").iterdir()) and len(files) == 5
    for name in files:
        x, y = np.load(a / "trials" / name), np.load(b / "trials" / name)
        assert x.files == y.files
        for key in x.files:
            assert np.array_equal(x[key], y[key], equal_nan=x[key].dtype.kind == "f"), (name, key)
    ra = [json.loads(ln) for ln in (a / "trials.jsonl").read_text().splitlines()]
    rb = [json.loads(ln) for ln in (b / "trials.jsonl").read_text().splitlines()]
    assert ra == rb


def test_trial_on_the_fmu_equals_the_in_process_trial(beam_fmu):
    code, inproc = _run(["trial", "--json"])
    assert code == 0, inproc
    code, on_fmu = _run(["trial", "--json", "--plant", f"fmi://{beam_fmu}"])
    assert code == 0, on_fmu
    assert json.loads(inproc) == json.loads(on_fmu)


def _with_machine_toml(src_fmu, dest, edit):
    """A copy of ``src_fmu`` whose machine description (resources/hil_machine/machine.toml) is edited."""
    with zipfile.ZipFile(src_fmu) as zi, zipfile.ZipFile(dest, "w") as zo:
        for item in zi.infolist():
            data = zi.read(item)
            if item.filename == "resources/hil_machine/machine.toml":
                data = edit(data.decode()).encode()
            zo.writestr(item, data)
    return dest


@pytest.fixture
def bad_plants(tmp_path, beam_fmu, toy_fmu):
    (tmp_path / "text.fmu").write_text("not an FMU")
    beam_names = tmp_path / "beam_names"
    beam_names.mkdir()
    shutil.copy(toy_fmu, beam_names / "ToyStage.fmu")  # a machine.toml whose channels the FMU does not have
    text = (toy_fmu.parent / "machine.toml").read_text().split("[fmi]")[0]
    (beam_names / "machine.toml").write_text(text)
    fast = _with_machine_toml(beam_fmu, tmp_path / "fast.fmu", lambda t: t.replace("tick_hz = 1024", "tick_hz = 2048"))
    return [
        (tmp_path / "missing.fmu", "does not exist"),
        (tmp_path / "text.fmu", "not a zip archive"),
        (beam_names / "ToyStage.fmu", "missing or of another kind: u1 (input, actuator u1)"),
        (toy_fmu, "must serve the scenario's machine 'flexible_beam'"),
        (fast, "must run at the machine's I/O tick 0.0009765625 s"),
    ]


def test_bad_plants_are_refused_in_one_line_and_nothing_is_written(bad_plants, tmp_path):
    for path, text in bad_plants:
        out = tmp_path / "run"
        for cmd in (["campaign", "--trials", "2", "--out", str(out), "--no-figures"], ["trial"]):
            code, output = _run([*cmd, "--plant", f"fmi://{path}"])
            lines = [ln for ln in output.splitlines() if ln.strip()]
            assert code == 2 and len(lines) == 1 and text in lines[0], (cmd, output)
            assert "Traceback" not in output and not out.exists()


def test_settings_an_fmu_cannot_take_are_refused(beam_fmu, tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text("[plant]\nsuspension_stiffness_y = 80.0\n")
    code, output = _run(["campaign", "--scenario", str(scen), "--trials", "2", "--out", str(tmp_path / "r"),
                         "--plant", f"fmi://{beam_fmu}"])
    assert code == 2 and "[plant] overrides cannot be applied" in output and not (tmp_path / "r").exists()
    code, output = _run(["trial", "--theta-from", str(tmp_path), "--plant", f"fmi://{beam_fmu}"])
    assert code == 2 and "with --theta-from the trial runs in process" in output


def test_another_machine_as_an_fmu_runs_its_default_trial_as_in_process(beam_fmu, tmp_path):
    """The H-gantry exported by ``hil fmu export --machine h_gantry``; the beam's FMU is refused for it."""
    fmu = tmp_path / "gantry.fmu"
    code, out = _run(["fmu", "export", "--machine", "h_gantry", "--out", str(fmu)])
    assert code == 0, out
    code, inproc = _run(["trial", "--machine", "h_gantry", "--json"])
    assert code == 0, inproc
    code, on_fmu = _run(["trial", "--machine", "h_gantry", "--json", "--plant", f"fmi://{fmu}"])
    assert code == 0, on_fmu
    assert json.loads(inproc) == json.loads(on_fmu)
    code, out = _run(["trial", "--machine", "h_gantry", "--plant", f"fmi://{beam_fmu}"])
    assert code == 2 and "must serve the scenario's machine 'h_gantry'" in out
    code, out = _run(["trial", "--param", "suspension_stiffness_y=80", "--plant", f"fmi://{beam_fmu}"])
    assert code == 2 and "[plant] overrides cannot be applied" in out
