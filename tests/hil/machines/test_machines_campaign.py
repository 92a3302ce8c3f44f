"""Learning campaigns on the machines of the library: RMS of e[k] falls at least 10x in 10 trials (ideal profile)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.cli.main import main as hil_main
from hil.campaign.scenario import resolve_scenario
from hil.model.machine import load_machine


def _scenario(name: str, **extra):
    """10 trials of the machine's default move, its encoders' 1 nm resolution (machine.toml, README)."""
    m = load_machine(name)
    return resolve_scenario(overrides={"trials": 10, "machine": name, "reference": dict(m.reference),
                                       "sensor": {"quantization": 1e-9}, **extra})


@pytest.mark.parametrize("name", ["mass_damper_spring", "two_mass"])
def test_campaign_learns_tenfold(tmp_path, name):
    out = run_campaign(_scenario(name), tmp_path / "run", figures=False)
    assert out["status"] == "completed" and len(out["trials"]) == 10
    rms = np.array([t["rms_ek"]["x"] for t in out["trials"]])
    assert rms[-1] < rms[0] / 10, rms
    assert not any(t["aborted"] for t in out["trials"])


def test_gantry_full_structure_learns_the_interaction(tmp_path):
    """H-gantry, carriage at x_c = 50 mm: the full structure (58) learns both axes tenfold and its interaction
    parameter a21 is the carriage's m_c x_c; the diagonal one (57) cannot compensate the yaw the offset causes."""
    out = {}
    for st in ("full", "diagonal"):
        sc = resolve_scenario(overrides={"trials": 10, "machine": "h_gantry", "structure": st,
                                         "plant": {"x_c": 0.05}})
        assert sc["reference"]["distance"] == 0.1 and sc["sensor"]["quantization"] == 1e-7  # the machine's
        out[st] = run_campaign(sc, tmp_path / st, figures=False)
        assert out[st]["status"] == "completed"
    rms = {st: {a: np.array([t["rms_ek"][a] for t in out[st]["trials"]]) for a in ("y", "yaw")} for st in out}
    for a in ("y", "yaw"):
        assert rms["full"][a][-1] < rms["full"][a][0] / 10, (a, rms["full"][a])
    assert rms["diagonal"]["yaw"][-1] > 100 * rms["full"]["yaw"][-1]
    theta = out["full"]["trials"][-1]["theta"]
    assert theta["a21"] == pytest.approx(2.0 * 0.05, rel=0.02)  # m_c x_c: T_z per unit y acceleration
    assert theta["a11"] == pytest.approx(4.3644, rel=0.01)      # the moving mass
    # the parameters learned at +50 mm used with the carriage at -50 mm (hil trial --theta-from RUN --param x_c=-0.05):
    # a21 has the wrong sign there, so the yaw error is about twice the uncompensated one of the diagonal structure
    res = CliRunner().invoke(hil_main, ["trial", "--theta-from", str(tmp_path / "full"), "--param", "x_c=-0.05",
                                        "--out", str(tmp_path / "moved"), "--json"])
    assert res.exit_code == 0, res.output
    moved = json.loads(res.stdout)
    assert moved["rms_ek"]["yaw"] > 1.5 * rms["diagonal"]["yaw"][-1]
    assert RunFolder(tmp_path / "moved").read_scenario()["plant"] == {"x_c": -0.05}
