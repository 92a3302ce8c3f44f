"""Task flexibility on the emulator: a campaign's theta reused on another reference."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hil.campaign.learn import run_campaign
from hil.campaign.setup import build
from hil.campaign.reuse import final_theta, run_with_theta
from hil.campaign.runfolder import RunFolder
from hil.campaign.scenario import ScenarioError, resolve_scenario


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    run = tmp_path_factory.mktemp("learn") / "run"
    run_campaign(resolve_scenario(None, {"trials": 3, "reference.duration": 1.5}), run, figures=False)
    return run


def test_theta_from_a_campaign_drives_a_trial_on_a_new_reference(learned, tmp_path):
    theta, scenario, source = final_theta(learned)
    np.testing.assert_array_equal(theta, RunFolder(learned).read_trial(2)["theta_next"])
    out = tmp_path / "reuse"
    s = run_with_theta(learned, {"distance": -8e-4, "order": 3}, out=out)
    assert s["theta_from"]["run_dir"] == str(learned.resolve()) and s["theta_from"]["trial"] == 2
    assert "Psi recomputed" in s["theta_from"]["transfer"]
    rf = RunFolder(out)
    assert rf.read_summary()["theta_from"]["scenario_sha256"] == source["scenario_sha256"]
    sc = rf.read_scenario()
    assert sc["reference"]["distance"] == -8e-4 and sc["reference"]["order"] == 3
    # the feedforward is Psi(new reference) theta: rebuild it independently
    setup = build(sc).trial
    u_expected = setup.structure.feedforward(setup.Psi, theta)
    t0 = rf.read_trial(0)
    np.testing.assert_array_equal(t0["u_ff"], u_expected)
    np.testing.assert_array_equal(t0["theta"], theta)
    assert not s["trials"][0]["aborted"]
    again = run_with_theta(learned, {"distance": -8e-4, "order": 3}, out=tmp_path / "again")
    assert again["trials"][0]["rms_et"] == s["trials"][0]["rms_et"]  # the same trial, bit for bit
    with pytest.raises(ScenarioError, match="unknown reference key 'speed'"):
        run_with_theta(learned, {"speed": 1.0}, out=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


def test_hil_trial_theta_from_cli(learned, tmp_path):
    out = subprocess.run([sys.executable, "-m", "hil.cli", "trial", "--theta-from", str(learned), "--distance",
                          "-1e-3", "--out", str(tmp_path / "t"), "--json"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert obj["theta_from"]["trial"] == 2 and obj["reference"]["distance"] == -1e-3
    assert 0 < obj["rms_et"]["y"] < 1e-5 and obj["rms_et_true"]["y"] > 0
