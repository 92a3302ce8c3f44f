"""Every machine first-class (issue 29): each machine of the library and the test-only stages (one, two,
three and six axes, written from scratch) learns a move of every axis and takes or refuses the experiment profile
in one line. Validation against each machine's own linear model is in the matrix of every user path
(tests/test_every_path.py)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from hil.campaign.learn import run_campaign
from hil.campaign.scenario import ScenarioError, resolve
from hil.cli.main import main as hil_main
from hil.model.machine import MODELS_DIR, load_machine
from support import ROOT

LIBRARY = sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())
TEST_ONLY = [str(ROOT / "tests" / "machines" / n) for n in ("one_axis_stage", "xy_stage", "uvw_stage",
                                                                "six_axis_stage")]
MACHINES = LIBRARY + TEST_ONLY


def _every_axis_moves(name: str) -> dict:
    """Every axis moves: the machine's default first-axis distance, scaled down axis by axis (each its own
    profile, so that the full structure's cross terms stay identifiable)."""
    m = load_machine(name)
    d0 = resolve(None, {"machine": name}).reference.distance[0]
    return {"machine": name, "reference.distance": [0.5 * d0 * 0.8**i for i in range(m.n_axes)]}


@pytest.mark.parametrize("name", MACHINES)
def test_a_campaign_moving_every_axis_learns(tmp_path, name):
    m = load_machine(name)
    sc = resolve(None, {**_every_axis_moves(name), "trials": 4})
    assert all(d != 0 for d in sc.reference.distance) and len(sc.reference.distance) == m.n_axes
    out = run_campaign(sc.to_dict(), tmp_path / "run", figures=False)
    first, last = out["trials"][0]["rms_ek"], out["trials"][-1]["rms_ek"]
    assert tuple(first) == m.axis_names
    for a in m.axis_names:
        assert last[a] < first[a] / 10, (a, first[a], last[a])


@pytest.mark.parametrize("name", MACHINES)
def test_the_experiment_profile_runs_or_is_refused_in_one_line(tmp_path, name):
    run = tmp_path / "run"
    args = ["campaign", "--machine", name, "--profile", "experiment", "--trials", "2", "--no-figures", "--out", str(run)]
    res = CliRunner().invoke(hil_main, args)
    m = load_machine(name)
    takes = bool(m.realism.get("kf_gain")) and bool(m.realism.get("mass_placement"))
    if takes:
        assert res.exit_code == 0, res.output
        assert json.loads((run / "summary.json").read_text())["scenario"]["profile"] == "experiment"
    else:
        assert res.exit_code == 2 and res.stderr.count("\n") == 1 and not run.exists(), res.output
        assert f"machine {m.name!r} cannot take profile 'experiment'" in res.stderr
        with pytest.raises(ScenarioError):
            resolve(None, {"machine": name, "profile": "experiment"})
        # without the effects it lacks data for, the profile runs
        sc = resolve(None, {"machine": name, "profile": "experiment", "trials": 2,
                            "effects": {"mismatch": False, "coupling": False}})
        out = run_campaign(sc.to_dict(), tmp_path / "run2", figures=False)
        assert len(out["trials"]) == 2 and not out["trials"][-1]["aborted"]
