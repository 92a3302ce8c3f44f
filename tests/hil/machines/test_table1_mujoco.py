"""Table 1 with the outputs stepped by MuJoCo (G2, G4 machines) equals the exact ZOH table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from sdff.paper import siso
from sdff.plugins import TABLE1_PLANTS

from hil.linear.table1_mujoco import MujocoTable1Plant
from support import ROOT

#: The issue's requirement: every entry within 1 % of the exact table.
REQUIRED = 1e-2
#: What RK4 at the machines' steps (1/2000 s for G2, 1/4000 s for G4: scripts/accuracy_study.py) reaches:
#: the largest deviation is 4.6e-5 (G4, LPFF with model parameters; 2.5e-6 at 1/8000 s, fourth order in the
#: step); Euler misses 1e-4 by far (8.2 at 1/8000 s, 1.2 at 1/40000 s: scripts/table1_integrators.py).
RK4_SETTINGS = 1e-4


@pytest.fixture(scope="module")
def tables():
    return siso.table1("paper"), siso.table1("paper", plant=MujocoTable1Plant())


def _entries(res):
    for g in ("G2", "G4"):
        for k in ("mrff", "lpff_model", "lpff_tuned"):
            yield f"{g} {k} e(t)", res[g][k]
            yield f"{g} {k} e[k]", res["rms_ek"][g][k]


def test_every_entry_within_one_percent_of_the_exact_table(tables):
    exact, mj = tables
    dev = {name: abs(b / a - 1.0) for (name, a), (_, b) in zip(_entries(exact), _entries(mj))}
    assert max(dev.values()) < REQUIRED, dev
    assert max(dev.values()) < RK4_SETTINGS, dev
    for g in ("G2", "G4"):  # the tuned parameters come from MuJoCo's sampled basis responses
        np.testing.assert_allclose(mj["theta"][g]["tuned"], exact["theta"][g]["tuned"], rtol=1e-4)
    assert mj["ratios"]["all_within"] and mj["ordering_matches_paper"] == {"G2": True, "G4": True}
    assert "RK4" in mj["plant"] and "mass_damper_spring" in mj["plant"] and "two_mass" in mj["plant"]


def test_the_plant_checks_its_arguments():
    plant = MujocoTable1Plant()
    with pytest.raises(ValueError, match="Ts must be"):
        plant("G2", np.zeros(4), 0.01, 10)
    with pytest.raises(ValueError, match="fine must divide"):
        plant("G2", np.zeros(4), 0.005, 3)
    with pytest.raises(ValueError, match="case must be one of"):
        plant("G3", np.zeros(4), 0.005, 10)
    with pytest.raises(ValueError, match="finite 1-D"):
        plant("G2", np.array([0.0, np.nan]), 0.005, 10)


def _plugin_path(tmp_path):
    """A distribution declaring pyproject's sdff.table1_plants entry points (what ``pip install``
    writes), so the subprocess finds the plug-in through importlib.metadata as an installed
    sdff-hil would, whether or not the venv's editable install predates the entry point."""
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"][TABLE1_PLANTS]
    dist = tmp_path / "site" / "sdff_hil_plugins-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: sdff-hil-plugins\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text(f"[{TABLE1_PLANTS}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    return tmp_path / "site"


def test_sdff_cli_reaches_mujoco_through_the_plugin(tmp_path, tables):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(_plugin_path(tmp_path)), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-m", "sdff.cli", "table1", "--plant", "mujoco", "--json"],
                         capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["plant"] == tables[1]["plant"]
    for g in ("G2", "G4"):
        assert res[g] == pytest.approx(tables[1][g], rel=1e-12)


def test_unknown_plant_is_one_line_and_exit_2(tmp_path):
    out = subprocess.run([sys.executable, "-m", "sdff.cli", "table1", "--plant", "bullet"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 2 and out.stdout == ""
    assert len(out.stderr.strip().splitlines()) == 1 and "--plant" in out.stderr and "'bullet'" in out.stderr
