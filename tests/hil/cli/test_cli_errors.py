"""Every mistake a user can make on the command line: one line on stderr, the documented
exit code, no traceback, nothing written.

Most cases run in process (click's CliRunner: the same group, parser and error wrapper as
the installed commands); a subset also runs as a subprocess to prove "no traceback" end to end.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from support import ROOT
from click.testing import CliRunner

import hil.cli.main
import sdff.cli.commands
from sdff.cli.usererrors import EXIT_PLANT, EXIT_RUN_FOLDER, EXIT_USAGE

UNWRITABLE = Path("/sys/hil-cli-test")  # /sys refuses new entries even to root


def snapshot(path: Path) -> dict[str, str] | None:
    """Every file under ``path`` (relative name -> sha256), or None if ``path`` does not exist."""
    if not path.exists() and not path.is_symlink():
        return None
    if path.is_file():
        return {".": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(path.rglob("*"))}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A completed 2-trial campaign (copied before each case that needs to damage it)."""
    from hil.campaign.learn import run_campaign
    from hil.campaign.scenario import resolve_scenario

    run = tmp_path_factory.mktemp("runs") / "done"
    run_campaign(resolve_scenario(None, {"trials": 2}), run, figures=False)
    return run


def free_tcp_port() -> int:
    """A TCP port on loopback that nothing listens on (bound, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- the cases
# Each case: tmp -> (cli, argv, watched path). The watched path must be unchanged afterwards
# (None before = must still not exist).


def _file(tmp: Path, name: str = "afile", data: bytes = b"not a folder\n") -> Path:
    p = tmp / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


def _fifo(tmp: Path) -> Path:
    p = tmp / "fifo.toml"
    os.mkfifo(p)
    return p


def _scenario(tmp: Path, data: bytes) -> Path:
    return _file(tmp, "scenario.toml", data)


def _copy(run: Path, tmp: Path) -> Path:
    dst = tmp / "copy"
    shutil.copytree(run, dst)
    return dst


def _corrupt_summary(run: Path, tmp: Path) -> Path:
    d = _copy(run, tmp)
    (d / "summary.json").write_bytes((d / "summary.json").read_bytes()[:50])  # truncated
    return d


def _summary_without_keys(run: Path, tmp: Path) -> Path:
    d = _copy(run, tmp)
    s = json.loads((d / "summary.json").read_text())
    del s["scenario"]
    for t in s["trials"]:
        del t["rms_ek"]
    (d / "summary.json").write_text(json.dumps(s))
    return d


def _truncated_trial(run: Path, tmp: Path) -> Path:
    d = _copy(run, tmp)
    p = d / "trials" / "trial_001.npz"
    p.write_bytes(p.read_bytes()[:1000])
    return d


def _trial_without_keys(run: Path, tmp: Path) -> Path:
    d = _copy(run, tmp)
    p = d / "trials" / "trial_001.npz"
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files if k not in ("theta_next", "e_fine")}
    np.savez(p, **arrays)
    return d


def _missing_trial(run: Path, tmp: Path) -> Path:
    d = _copy(run, tmp)
    (d / "trials" / "trial_001.npz").unlink()
    return d


_HELD: list = []  # locks held by a case until the end of the module


def _locked(run: Path, tmp: Path) -> Path:
    """A copy of the run whose lock another campaign (here: another RunFolder object) holds."""
    from hil.campaign.runfolder import RunFolder

    d = _copy(run, tmp)
    _HELD.append(RunFolder(d).lock())
    return d


def _locked_new(tmp: Path) -> Path:
    """A new run folder whose campaign has just taken the lock (no scenario yet)."""
    from hil.campaign.runfolder import RunFolder

    _HELD.append(RunFolder(tmp / "starting").lock())
    return tmp / "starting"


@pytest.fixture(autouse=True)
def _release_locks():
    yield
    while _HELD:
        _HELD.pop().unlock()


H, S = hil.cli.main.main, sdff.cli.commands.main
DEEP = b"trials = " + b"[" * 50_000 + b"]" * 50_000 + b"\n"

CASES = {
    # --out of a campaign
    "campaign --out into a file": (lambda t, r: (H, ["campaign", "--out", str(_file(t))], t / "afile"), 2, "--out"),
    "campaign --out under a file": (lambda t, r: (H, ["campaign", "--out", str(_file(t) / "run")], t / "afile"), 2,
                                    "is a file"),
    "campaign --out unwritable": (lambda t, r: (H, ["campaign", "--out", str(UNWRITABLE / "run")], UNWRITABLE), 2,
                                  "writable"),
    "campaign --out a foreign folder": (lambda t, r: (H, ["campaign", "--out", str(_file(t, "mine/notes.txt").parent)],
                                                      t / "mine"), 4, "notes.txt"),
    "campaign --out a finished run": (lambda t, r: (H, ["campaign", "--out", str(_copy(r, t))], t / "copy"), 4,
                                      "--resume"),
    # --duration and the other numbers
    "campaign --duration too short": (lambda t, r: (H, ["campaign", "--duration", "0.01", "--out", str(t / "o")],
                                                    t / "o"), 2, "--duration"),
    "campaign --duration 1e9": (lambda t, r: (H, ["campaign", "--duration", "1e9", "--out", str(t / "o")], t / "o"), 2,
                                "<= 600"),
    "campaign --duration nan": (lambda t, r: (H, ["campaign", "--duration", "nan", "--out", str(t / "o")], t / "o"), 2,
                                "--duration"),
    "campaign --W-e 1e308": (lambda t, r: (H, ["campaign", "--W-e", "1e308", "--out", str(t / "o")], t / "o"), 2,
                             "ratios of the weights"),
    "campaign --W-e 1e-308": (lambda t, r: (H, ["campaign", "--W-e", "1e-308", "--out", str(t / "o")], t / "o"), 2,
                              "--W-e"),
    "campaign --W-ff 1e-308": (lambda t, r: (H, ["campaign", "--W-ff", "1e-308", "--out", str(t / "o")], t / "o"), 2,
                               "0 or between 1e-20 and 1e+20"),
    "campaign --trials 0": (lambda t, r: (H, ["campaign", "--trials", "0", "--out", str(t / "o")], t / "o"), 2,
                            "--trials"),
    "campaign --machine empty": (lambda t, r: (H, ["campaign", "--machine", " ", "--out", str(t / "o")], t / "o"), 2,
                                 "--machine: machine must be a machine folder with a machine.toml"),
    "campaign --rerun save=FOLDER": (lambda t, r: (H, ["campaign", "--rerun", f"save={t}", "--out", str(t / "o")],
                                                   t / "o"), 2, "--rerun"),
    "campaign --rerun connect=bad:addr": (lambda t, r: (H, ["campaign", "--rerun", "connect=bad:addr", "--out",
                                                            str(t / "o")], t / "o"), 2, "rerun+http://HOST:PORT/proxy"),
    "campaign --trials 1000000": (lambda t, r: (H, ["campaign", "--trials", "1000000", "--out", str(t / "o")], t / "o"),
                                  2, "--trials"),
    "sweep --scheduler notaurl": (lambda t, r: (H, ["sweep", str(_file(t, "s.toml")), "--scheduler", "notaurl",
                                                    "--out", str(t / "o")], t / "s.toml"), 2, "tcp://HOST:PORT"),
    "sweep --scheduler nothing listening": (lambda t, r: (H, ["sweep", str(_file(t, "s.toml")), "--scheduler",
                                                              f"tcp://127.0.0.1:{free_tcp_port()}", "--out",
                                                              str(t / "o")], t / "s.toml"), 5, "accept connections"),
    # --plant
    "campaign --plant bad scheme": (lambda t, r: (H, ["campaign", "--plant", "tcp://127.0.0.1:5555", "--out",
                                                      str(t / "o")], t / "o"), 2, "udp://"),
    "campaign --plant bad port": (lambda t, r: (H, ["campaign", "--plant", "udp://127.0.0.1:99999", "--out",
                                                    str(t / "o")], t / "o"), 2, "1..65535"),
    "campaign --plant no server": (lambda t, r: (H, ["campaign", "--plant", f"udp://127.0.0.1:{free_udp_port()}",
                                                     "--out", str(t / "o")], t / "o"), EXIT_PLANT, "does not answer"),
    # scenario files
    "scenario not UTF-8": (lambda t, r: (H, ["campaign", "--scenario", str(_scenario(t, b"trials = 3\n\xff\xfe\n")),
                                             "--out", str(t / "o")], t / "o"), 2, "UTF-8"),
    "scenario deeply nested": (lambda t, r: (H, ["campaign", "--scenario", str(_scenario(t, DEEP)), "--out",
                                                 str(t / "o")], t / "o"), 2, "nested too deeply"),
    "scenario huge": (lambda t, r: (H, ["campaign", "--scenario", str(_scenario(t, b"#" * (2 << 20) + b"\n")),
                                        "--out", str(t / "o")], t / "o"), 2, "1048576 bytes"),
    "scenario a folder": (lambda t, r: (H, ["campaign", "--scenario", str(t), "--out", str(t / "o")], t / "o"), 2,
                          "--scenario"),
    "scenario a FIFO": (lambda t, r: (H, ["campaign", "--scenario", str(_fifo(t)), "--out", str(t / "o")], t / "o"),
                        2, "regular file"),
    "scenario missing": (lambda t, r: (H, ["campaign", "--scenario", str(t / "nope.toml"), "--out", str(t / "o")],
                                       t / "o"), 2, "no such file"),
    "scenario weight 1e308": (lambda t, r: (H, ["campaign", "--scenario", str(_scenario(t, b"[weights]\nW_dff = 1e308\n")),
                                                "--out", str(t / "o")], t / "o"), 2, "weights.W_dff"),
    # --resume
    "resume a missing folder": (lambda t, r: (H, ["campaign", "--resume", str(t / "nope")], t / "nope"), 4,
                                "no such folder"),
    "resume a non-run folder": (lambda t, r: (H, ["campaign", "--resume", str(_file(t, "d/x").parent)], t / "d"), 4,
                                "scenario.json"),
    "resume corrupt summary": (lambda t, r: (H, ["campaign", "--resume", str(_corrupt_summary(r, t))], t / "copy"), 4,
                               "summary.json"),
    "resume truncated trial": (lambda t, r: (H, ["campaign", "--resume", str(_truncated_trial(r, t))], t / "copy"), 4,
                               "trial_001.npz"),
    "resume trial missing keys": (lambda t, r: (H, ["campaign", "--resume", str(_trial_without_keys(r, t))],
                                                t / "copy"), 4, "lacks theta_next, e_fine"),
    "resume a locked run folder": (lambda t, r: (H, ["campaign", "--resume", str(_locked(r, t))], t / "copy"), 4,
                                   "locked by pid"),
    "campaign --out a folder being started": (lambda t, r: (H, ["campaign", "--out", str(_locked_new(t)), "--trials",
                                                                "1"], t / "starting"), 4, "locked by pid"),
    "resume --trials below done": (lambda t, r: (H, ["campaign", "--resume", str(_copy(r, t)), "--trials", "1"],
                                                 t / "copy"), 2, "--trials must be >= the 2"),
    "resume with other options": (lambda t, r: (H, ["campaign", "--resume", str(_copy(r, t)), "--seed", "3"],
                                                t / "copy"), 2, "--resume"),
    # compare
    "compare a non-run folder": (lambda t, r: (H, ["compare", str(_file(t, "d/x").parent)], t / "d"), 4,
                                 "summary.json"),
    "compare a missing folder": (lambda t, r: (H, ["compare", str(t / "nope")], t), 4, "no such folder"),
    "compare corrupt summary": (lambda t, r: (H, ["compare", str(_corrupt_summary(r, t))], t), 4, "summary.json"),
    "compare summary missing keys": (lambda t, r: (H, ["compare", str(_summary_without_keys(r, t))], t), 4,
                                     "lacks 'scenario'"),
    "compare truncated last trial": (lambda t, r: (H, ["compare", str(_truncated_trial(r, t)), "--out",
                                                       str(t / "c.png")], t), 4, "trial_001.npz"),
    "compare missing last trial": (lambda t, r: (H, ["compare", str(_missing_trial(r, t)), "--out", str(t / "c.png")],
                                                 t), 4, "trial_001.npz"),
    "compare --out a folder": (lambda t, r: (H, ["compare", str(r), "--out", str(t)], t.parent), 2, "folder"),
    "compare existing figure": (lambda t, r: (H, ["compare", str(r), "--out", str(_file(t, "c.png"))], t), 2,
                                "--force"),
    # serve, trial, validate, demo
    "serve --stroke nan": (lambda t, r: (H, ["serve", "--stroke", "nan"], t), 2, "--stroke"),
    "serve --duration 1e300": (lambda t, r: (H, ["serve", "--duration", "1e300"], t), 2, "30 days"),
    "serve --command-window-ms nan": (lambda t, r: (H, ["serve", "--command-window-ms", "nan"], t), 2,
                                      "--command-window-ms"),
    "serve --spin-us 1e9": (lambda t, r: (H, ["serve", "--spin-us", "1e9"], t), 2, "tick"),
    "serve --quantization inf": (lambda t, r: (H, ["serve", "--quantization", "inf"], t), 2, "finite"),
    "trial --noise nan": (lambda t, r: (H, ["trial", "--noise", "nan"], t), 2, "--noise"),
    "validate --out into a file": (lambda t, r: (H, ["validate", "--out", str(_file(t))], t / "afile"), 2, "--out"),
    "validate --out unwritable": (lambda t, r: (H, ["validate", "--out", str(UNWRITABLE)], UNWRITABLE), 2, "writable"),
    "validate --period 1e300": (lambda t, r: (H, ["validate", "--period", "1e300"], t), 2, "--period"),
    "demo --out into a file": (lambda t, r: (H, ["demo", "--out", str(_file(t))], t / "afile"), 2, "--out"),
    "demo --out another campaign": (lambda t, r: (H, ["demo", "--out", str(_copy(r, t))], t / "copy"), 4,
                                    "not the demo's"),
    # sdff
    "sdff fig3 --out into a file": (lambda t, r: (S, ["fig3", "--out", str(_file(t))], t / "afile"), 2, "--out"),
    "sdff fig6 --out unwritable": (lambda t, r: (S, ["fig6", "--out", str(UNWRITABLE)], UNWRITABLE), 2, "writable"),
    "sdff demo --out under a file": (lambda t, r: (S, ["demo", "--out", str(_file(t) / "x")], t / "afile"), 2,
                                     "is a file"),
    "sdff ilc-demo --trials 0": (lambda t, r: (S, ["ilc-demo", "--trials", "0"], t), 2, "--trials"),
    "sdff ilc-demo --out under a file": (lambda t, r: (S, ["ilc-demo", "--trials", "1", "--out",
                                                           str(_file(t) / "x")], t / "afile"), 2, "is a file"),
    "sdff unknown option": (lambda t, r: (S, ["table1", "--bogus"], t), 2, "--bogus"),
}


def _check(stderr: str, code: int, expect_code: int, needle: str) -> None:
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1 and lines[0].startswith("Error: "), stderr
    assert needle in lines[0], (needle, lines[0])
    assert code == expect_code, (code, stderr)


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_with_its_exit_code_and_writes_nothing(name, tmp_path, finished_run, monkeypatch):
    make, expect_code, needle = CASES[name]
    work = tmp_path / "case"
    work.mkdir()
    cli, argv, watched = make(work, finished_run)
    before = snapshot(watched)
    run_before = snapshot(finished_run)
    monkeypatch.chdir(work)  # a default runs/ would appear here
    res = CliRunner().invoke(cli, argv)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    _check(res.stderr, res.exit_code, expect_code, needle)
    assert res.stdout == ""
    assert snapshot(watched) == before, "the command wrote into the watched path"
    assert snapshot(finished_run) == run_before
    assert not (work / "runs").exists() and not (work / "o").exists()


END_TO_END = ["campaign --duration 1e9", "campaign --plant no server", "scenario not UTF-8", "resume corrupt summary",
              "compare a non-run folder", "serve --stroke nan", "sdff fig3 --out into a file",
              "campaign --out a finished run"]


@pytest.mark.parametrize("name", END_TO_END)
def test_bad_input_end_to_end_no_traceback(name, tmp_path, finished_run):
    make, expect_code, needle = CASES[name]
    cli, argv, watched = make(tmp_path, finished_run)
    before = snapshot(watched)
    module = "hil.cli.main" if cli is H else "sdff.cli.commands"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path, env=env)
    _check(out.stderr, out.returncode, expect_code, needle)
    assert out.stdout == ""
    assert snapshot(watched) == before
    assert not (tmp_path / "runs").exists()


def test_the_exit_codes_are_the_documented_ones():
    """The docs' table (docs/guide/usage.md) lists exactly the codes of sdff.cli.usererrors."""
    from sdff.cli.usererrors import EXIT_CODES

    readme = (ROOT / "docs" / "guide" / "usage.md").read_text()
    table = readme.split("## Exit codes", 1)[1].split("\n\n", 2)[1]
    listed = {int(line.split("|")[1].strip().strip("`")) for line in table.splitlines()[2:] if line.startswith("|")}
    assert listed == set(EXIT_CODES) == {0, 1, 2, 3, 4, 5, 130}
    assert (EXIT_USAGE, EXIT_RUN_FOLDER, EXIT_PLANT) == (2, 4, 5)


# ----------------------------------------------------------------------------- runs that work


def test_resume_extends_a_finished_campaign_with_trials(finished_run, tmp_path, monkeypatch):
    from hil.campaign.runfolder import RunFolder

    run = _copy(finished_run, tmp_path)
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(hil.cli.main.main, ["campaign", "--resume", str(run), "--trials", "3", "--no-figures",
                                            "--json"])
    assert res.exit_code == 0, res.stderr
    obj = json.loads(res.stdout)
    assert obj["status"] == "completed" and len(obj["trials"]) == 3
    assert RunFolder(run).verify() == [0, 1, 2]  # the theta chain continues across the extension
    assert RunFolder(run).read_scenario()["trials"] == 3
    first = RunFolder(finished_run).read_trial(1)
    np.testing.assert_array_equal(RunFolder(run).read_trial(2)["theta"], first["theta_next"])
    again = CliRunner().invoke(hil.cli.main.main, ["campaign", "--out", str(run)])
    assert again.exit_code == 4 and "--resume" in again.stderr


def test_demo_twice_continues_the_demo_campaign(tmp_path, monkeypatch):
    """The second ``hil demo --out DIR`` resumes the folder's demo campaign (stubbed run)."""
    import hil.campaign.learn
    from hil.campaign.runfolder import RunFolder
    from hil.campaign.scenario import resolve_scenario

    calls = []

    def fake_run_campaign(scenario, run_dir, *, resume=False, **kw):
        calls.append({"run_dir": Path(run_dir), "resume": resume, "rerun": kw["rerun"]})
        return {"run_dir": str(run_dir), "status": "completed", "trials": [], "scenario": dict(resolve_scenario())}

    monkeypatch.setattr(hil.campaign.learn, "run_campaign", fake_run_campaign)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "runs" / "demo"
    first = CliRunner().invoke(hil.cli.main.main, ["demo", "--out", str(out)])
    assert first.exit_code == 0, first.stderr
    with RunFolder(out).lock() as rf:  # what the first run leaves: the demo's scenario
        rf.create(resolve_scenario())
    second = CliRunner().invoke(hil.cli.main.main, ["demo", "--out", str(out)])
    assert second.exit_code == 0, second.stderr
    assert "already holds the demo campaign (0 of 20 trials done): continuing it" in second.stderr
    assert [c["resume"] for c in calls] == [False, True]
    assert all(c["run_dir"] == out and c["rerun"] == f"save={out / 'campaign.rrd'}" for c in calls)


def test_every_hil_help_summary_is_a_whole_sentence():
    res = CliRunner().invoke(hil.cli.main.main, ["--help"], terminal_width=200)
    commands = res.stdout.split("Commands:")[1].strip().splitlines()
    assert {line.split()[0] for line in commands} == {"cache", "campaign", "compare", "demo", "findings", "fmu",
                                                      "serve", "sweep", "trial", "validate"}
    for line in commands:
        summary = line.split(None, 1)[1]
        assert summary.endswith(".") and "..." not in summary and summary[0].isupper(), line
        assert len(summary.split()) >= 5, line


def test_plant_with_another_sensor_model_is_refused_before_the_run_folder(tmp_path):
    """--plant reaches a server, but its sensor model differs from the scenario's: exit 2, no folder."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    srv = subprocess.Popen([sys.executable, "-m", "hil.cli", "serve", "--mode", "lockstep", "--port", "0",
                            "--noise", "1e-7", "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env=env)
    try:
        line = srv.stderr.readline()
        assert "listening on udp://" in line, line
        address = line.split("listening on ")[1].split()[0]
        out = tmp_path / "run"
        res = CliRunner().invoke(hil.cli.main.main, ["campaign", "--plant", address, "--out", str(out)])
        _check(res.stderr, res.exit_code, EXIT_USAGE, "sensor model")
        assert "noise_std 1e-07 vs 0.0" in res.stderr
        assert not out.exists()
    finally:
        srv.terminate()
        srv.communicate(timeout=30)


def test_spawn_without_a_display_is_refused_with_the_modes_that_work(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(H, ["campaign", "--rerun", "spawn", "--out", str(tmp_path / "o")])
    _check(res.stderr, res.exit_code, 2, "spawn needs a display")
    assert "--rerun serve" in res.stderr and not (tmp_path / "o").exists() and not (tmp_path / "runs").exists()


def test_the_trials_limit_is_in_the_help():
    assert "at most 10000" in CliRunner().invoke(H, ["campaign", "--help"]).stdout


def test_serve_on_a_port_in_use_is_bad_input_before_anything_starts():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        res = CliRunner().invoke(H, ["serve", "--port", str(port), "--duration", "1"])
    _check(res.stderr, res.exit_code, 2, f"got --port {port}, which is in use")


@pytest.mark.parametrize("grid, needle", [
    ("seed = { range = [0, 10_000_000] }", "at most 100000 values (MAX_POINTS); got 10000000"),
    ("seed = { range = [0, 5000] }\nsensor.noise = { linspace = [0.0, 1e-7, 2000] }",
     "at most 100000 points (MAX_POINTS); got 10000000 = 5000 (seed) x 2000 (sensor.noise)"),
])
def test_a_huge_sweep_is_counted_and_refused_at_once(grid, needle, tmp_path, monkeypatch):
    from hil.sweep.spec import SweepSpec

    def never(self):
        raise AssertionError("the points of a refused sweep must not be made")

    monkeypatch.setattr(SweepSpec, "points", never)  # counted, not enumerated
    spec = _file(tmp_path, "big.toml", f'[sweep]\nname = "big"\n[grid]\n{grid}\n'.encode())
    res = CliRunner().invoke(H, ["sweep", str(spec), "--out", str(tmp_path / "o")])
    _check(res.stderr, res.exit_code, 2, needle)
    assert not (tmp_path / "o").exists()


def test_campaign_options_are_generated_from_the_scenario_table():
    """Every flagged scenario key is an option of hil campaign (and nothing else sets the scenario),
    its help shows the table's default, and a flag's bad value is reported with the flag's name."""
    from hil.campaign.scenario import DEFAULT_SCENARIO, KEYS

    cmd = hil.cli.main.main.commands["campaign"]
    opts = {o.name: o for o in cmd.params}
    for k in KEYS:
        if k.flag is None:
            continue
        assert k.flag in opts[k.name].opts and opts[k.name].default is None, k.key
    help_text = CliRunner().invoke(hil.cli.main.main, ["campaign", "--help"]).output
    assert "[flexible_beam]" in help_text and "[1e-06]" in help_text and "multirate: Multirate ZOH" in help_text
    assert DEFAULT_SCENARIO["sensor"]["quantization"] == 1e-6 and DEFAULT_SCENARIO["machine"] == "flexible_beam"
    res = CliRunner().invoke(hil.cli.main.main, ["campaign", "--delay", "5000"])
    assert res.exit_code == EXIT_USAGE and res.stderr.startswith("Error: --delay: sensor.delay_ticks must be an "
                                                                 "integer in [0, 1024]; got sensor.delay_ticks=5000")


def test_hil_help_imports_neither_the_engine_nor_the_learners():
    code = ("import sys, hil.cli.main; print(sorted(m for m in ('mujoco', 'control', 'rerun', 'numpy', 'sdff.ilc', "
            "'sdff.differentiators') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr
