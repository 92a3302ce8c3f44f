"""Code from data only on request (issue 30 item 3): a machine folder's Python runs for a folder the
user names (``--machine DIR``, a scenario file on the command line, the Python API) or the library's
own machines; reached through a run folder, a SPEC or an FMU it needs ``--trust-machine-code``.

Each machine folder here has a builder that leaves a marker file when its module is executed:
the refusals check that the marker never appears.
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from hil.cli.main import main as hil_main
from hil.model import trust
from hil.model.trust import UntrustedMachineCode, check_machine_code, machine_hooks

STAGE = Path(__file__).resolve().parents[2] / "machines" / "one_axis_stage"

BUILDER = '''
from pathlib import Path
Path(__file__).with_name("RAN").write_text("the builder's module ran")


def builder(base, params):
    return base
'''


@pytest.fixture
def evil(tmp_path):
    """A copy of the test stage whose machine.toml names a builder file that leaves a marker."""
    d = tmp_path / "stage"
    shutil.copytree(STAGE, d)
    toml = (d / "machine.toml").read_text()
    (d / "machine.toml").write_text(toml.replace('linear_model = "linear.py:linear_model"',
                                                 'linear_model = "linear.py:linear_model"\nbuilder = "evil.py:builder"'))
    (d / "evil.py").write_text(BUILDER)
    return d


@pytest.fixture(autouse=True)
def _untrusted():
    trust.set_trust_machine_code(False)
    yield
    trust.set_trust_machine_code(False)


def test_library_machines_and_their_module_hooks_are_trusted():
    for name in ("flexible_beam", "h_gantry", "two_mass", None):
        assert machine_hooks(name)[1] == []
    assert "hil.models.flexible_beam.beam_mjcf:machine_from_parameters" in trust.library_hooks()


def test_a_foreign_folder_with_hooks_is_refused_without_the_flag(evil):
    with pytest.raises(UntrustedMachineCode, match=r"^the test's data names machine folder .*evil\.py:builder.*"
                                                   r"--trust-machine-code"):
        check_machine_code(str(evil), origin="the test's data")
    check_machine_code(str(evil), origin="x", trust=True)
    assert not (evil / "RAN").exists()


def test_a_foreign_folder_naming_only_library_module_hooks_needs_no_flag(tmp_path):
    d = tmp_path / "beam_copy"
    shutil.copytree(Path(trust.MODELS_DIR) / "flexible_beam", d)
    assert machine_hooks(str(d))[1] == []


@pytest.fixture
def stage_run(evil, tmp_path):
    """A one-trial campaign of the evil stage, made with --machine DIR (the user named it: it runs)."""
    run = tmp_path / "run"
    res = CliRunner().invoke(hil_main, ["campaign", "--machine", str(evil), "--trials", "1", "--out", str(run),
                                        "--no-figures"])
    assert res.exit_code == 0, res.output
    assert (evil / "RAN").exists()  # named on the command line: its builder ran
    (evil / "RAN").unlink()
    return run


def test_resume_of_a_run_folder_naming_a_foreign_machine_needs_the_flag(stage_run, evil):
    before = sorted(p.name for p in (stage_run / "trials").iterdir())
    res = CliRunner().invoke(hil_main, ["campaign", "--resume", str(stage_run), "--trials", "2"])
    assert res.exit_code == 4, res.output
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "scenario.json" in err[0] and "--trust-machine-code" in err[0], res.stderr
    assert not (evil / "RAN").exists()
    assert sorted(p.name for p in (stage_run / "trials").iterdir()) == before
    res = CliRunner().invoke(hil_main, ["campaign", "--resume", str(stage_run), "--trials", "2",
                                        "--trust-machine-code", "--no-figures"])
    assert res.exit_code == 0, res.output
    assert (evil / "RAN").exists()


def test_the_library_resume_refuses_too(stage_run, evil):
    from hil.campaign.learn import CampaignError, run_campaign

    with pytest.raises(CampaignError, match="--trust-machine-code"):
        run_campaign(None, stage_run, resume=True, trials=2, figures=False)
    assert not (evil / "RAN").exists()


def test_theta_from_a_run_folder_naming_a_foreign_machine_needs_the_flag(stage_run, evil, tmp_path):
    res = CliRunner().invoke(hil_main, ["trial", "--theta-from", str(stage_run), "--out", str(tmp_path / "t")])
    assert res.exit_code != 0 and "--trust-machine-code" in res.stderr, res.output
    assert not (evil / "RAN").exists() and not (tmp_path / "t").exists()


def test_a_scenario_file_named_on_the_command_line_is_the_users_own(evil, tmp_path):
    """Policy: ``--scenario FILE`` with ``machine = "DIR"`` runs DIR's code (the file is the user's input)."""
    from hil.cli.checks import scenario_from

    f = tmp_path / "s.toml"
    f.write_text(f'machine = "{evil}"\ntrials = 1\n')
    scenario_from(f, {})
    assert (evil / "RAN").exists()


def test_a_sweep_spec_naming_a_foreign_machine_needs_the_flag(evil, tmp_path):
    from hil.sweep.spec import SweepSpecError, load_spec

    f = tmp_path / "s.toml"
    f.write_text(f'[sweep]\nname = "x"\n[base]\nmachine = "{evil}"\ntrials = 1\n[grid]\nseed = [0, 1]\n')
    with pytest.raises(SweepSpecError, match=r"base\.machine.*--trust-machine-code"):
        load_spec(f)
    g = tmp_path / "g.toml"
    g.write_text(f'[sweep]\nname = "x"\n[base]\ntrials = 1\n[grid]\nmachine = ["two_mass", "{evil}"]\n')
    with pytest.raises(SweepSpecError, match=r"grid\.machine.*--trust-machine-code"):
        load_spec(g)
    assert not (evil / "RAN").exists()
    trust.set_trust_machine_code(True)
    assert len(load_spec(f)) == 2
    assert (evil / "RAN").exists()


MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="stage" guid="{00000000-0000-0000-0000-000000000001}"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="stage"/>
  <ModelVariables>
    <ScalarVariable name="F" valueReference="0" causality="input" variability="continuous"><Real start="0"/>
    </ScalarVariable>
    <ScalarVariable name="enc" valueReference="1" causality="output" variability="continuous"><Real/>
    </ScalarVariable>
    <ScalarVariable name="tip" valueReference="2" causality="output" variability="continuous"><Real/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="3"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def _fmu_with_machine(path: Path, machine_dir: Path | None) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", MD)
        if machine_dir is not None:
            for f in machine_dir.iterdir():
                zf.write(f, f"resources/hil_machine/{f.name}")
    return path


def test_an_fmu_without_a_binary_is_refused_before_its_machine_code_runs(evil, tmp_path):
    from hil.fmi.port import FmiError, FmiPort

    fmu = _fmu_with_machine(tmp_path / "x.fmu", evil)
    (evil / "RAN").unlink(missing_ok=True)
    trust.set_trust_machine_code(True)  # even trusted: the binary comes first
    with pytest.raises(FmiError, match="loadable binary"):
        FmiPort(fmu)
    assert not list(tmp_path.rglob("RAN"))


@pytest.mark.parametrize("where", ["inside", "beside"])
def test_an_fmus_machine_description_with_python_needs_the_flag(evil, tmp_path, monkeypatch, where):
    from hil.fmi.port import FmiError, FmiPort

    monkeypatch.setattr(FmiPort, "_open_binary", lambda self, name: None)  # as if it had a binary
    if where == "inside":
        fmu = _fmu_with_machine(tmp_path / "x.fmu", evil)
    else:
        fmu = _fmu_with_machine(evil / "x.fmu", None)
    with pytest.raises(FmiError, match=r"runs Python .*--trust-machine-code"):
        FmiPort(fmu)
    assert not list(tmp_path.rglob("RAN"))


@pytest.mark.parametrize("table, key", [("realism", "mass_placement"), ("feedback", "design"), ("", "validation")])
def test_a_hook_inside_a_table_is_a_hook_too(tmp_path, table, key):
    """Before: only the top-level builder and linear_model were looked at; [realism] mass_placement (run by
    --profile experiment) and [feedback] design ran from a run folder's machine without the flag."""
    d = tmp_path / "stage"
    shutil.copytree(STAGE, d)
    text = (d / "machine.toml").read_text()
    line = f'{key} = "evil.py:hook"\n'
    text = text.replace("[feedback]\n", f"[feedback]\n{line}") if table == "feedback" else (
        text + f"\n[realism]\n{line}" if table == "realism" else line + text)
    (d / "machine.toml").write_text(text)
    dotted = f"{table}.{key}" if table else key
    assert (dotted, "evil.py:hook") in machine_hooks(str(d))[1]
    with pytest.raises(UntrustedMachineCode, match=rf"{dotted} = 'evil.py:hook'"):
        check_machine_code(str(d), origin="the test's data")
