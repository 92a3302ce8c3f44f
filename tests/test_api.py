"""The stable surface of hil (hil.api): its names, its calls, and the CLI as a thin layer over them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import hil
import hil.api
from hil.cli.main import main

STABLE = {"load_machine", "Machine", "MachineError", "scenario", "Scenario", "ScenarioError", "build", "Setup",
          "run_trial", "EmulatorTrial", "run_campaign", "CampaignError", "user_feedback", "UserFeedback",
          "ControllerRefused", "save_controller", "open_port", "PlantPort", "check_port", "open_run", "RunFolder", "read_run", "RunRecord",
          "CampaignSink", "CampaignInfo", "TrialRecord"}


def test_the_stable_names_and_nothing_beam_specific():
    assert set(hil.__all__) >= STABLE
    for name in hil.__all__:
        assert getattr(hil, name) is not None, name
    for beam in ("BeamParameters", "BeamEmulator", "IO_TICK", "generate_mjcf"):
        assert beam not in hil.__all__
        with pytest.raises(AttributeError, match=rf"from hil\.(models\.flexible_beam\.beam_mjcf|model\.conditions) "
                                                 rf"import {beam}|from hil\.loop\.emulator"):
            getattr(hil, beam)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        hil.nothing  # noqa: B018


def test_scenario_merges_source_tables_with_keyword_tables(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('machine = "two_mass"\ntrials = 4\n[sensor]\nnoise = 1e-8\n')
    sc = hil.scenario(f, sensor={"delay_ticks": 2}, trials=2)
    assert (sc.machine, sc.trials, sc.sensor.noise, sc.sensor.delay_ticks) == ("two_mass", 2, 1e-8, 2)
    assert hil.scenario(sc) == sc and hil.scenario(sc.to_dict()) == sc
    with pytest.raises(hil.ScenarioError, match="must be a TOML file, a mapping or a Scenario"):
        hil.scenario(3)
    with pytest.raises(hil.ScenarioError) as exc:
        hil.scenario(machine="two_mass", weights={"W_e": -1.0})
    assert exc.value.key == "weights.W_e"


def test_run_trial_theta_and_u_ff():
    sc = hil.scenario(machine="two_mass", initial="model")
    setup = hil.build(sc)
    a = hil.run_trial(sc)
    b = hil.run_trial(sc, theta=setup.theta0)
    c = hil.run_trial(sc, u_ff=setup.learner.feedforward(setup.theta0))
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.y, c.y)
    zero = hil.run_trial(sc, theta=np.zeros_like(setup.theta0))
    assert np.sqrt(np.mean(zero.e ** 2)) > 10 * np.sqrt(np.mean(a.e ** 2))  # the rigid-body feedforward helps
    with pytest.raises(ValueError, match="theta must have shape"):
        hil.run_trial(sc, theta=[1.0])
    with pytest.raises(ValueError, match="not both"):
        hil.run_trial(sc, theta=setup.theta0, u_ff=c.u_ff)


def test_open_run_refuses_a_folder_without_a_campaign(tmp_path):
    with pytest.raises(FileNotFoundError, match="run_dir must be a run folder"):
        hil.open_run(tmp_path)


def test_hil_campaign_calls_the_api(tmp_path, monkeypatch):
    calls = []
    real = hil.api.run_campaign

    def spy(*args, **kwargs):
        calls.append((args, kwargs))
        return real(*args, **kwargs)

    monkeypatch.setattr(hil.api, "run_campaign", spy)
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["campaign", "--machine", "two_mass", "--trials", "2", "--out", str(out),
                                    "--no-figures", "--json"])
    assert res.exit_code == 0, res.output
    assert len(calls) == 1 and calls[0][0][0].machine == "two_mass"
    on_disk = hil.open_run(out).read_summary()
    api = hil.run_campaign(hil.scenario(machine="two_mass", trials=2), tmp_path / "api", figures=False)
    assert [t["rms_ek"] for t in on_disk["trials"]] == [t["rms_ek"] for t in api["trials"]]


def test_hil_trial_is_the_apis_trial():
    # hil trial's sensor defaults to the paper's 1 um quantisation; the scenario's to the machine's resolution
    q = hil.load_machine("two_mass").sensors[0].resolution
    res = CliRunner().invoke(main, ["trial", "--machine", "two_mass", "--quantization", repr(q), "--json"])
    assert res.exit_code == 0, res.output
    cli = json.loads(res.output)
    tr = hil.run_trial(hil.scenario(machine="two_mass", initial="model"))
    assert cli["rms_ek"]["x"] == float(np.sqrt(np.mean(tr.e[:, 0] ** 2)))
