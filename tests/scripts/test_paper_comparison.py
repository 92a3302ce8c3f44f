"""scripts/paper_comparison.py: one short run end to end (the table's keys and the (c) scale of
the ideal profile over itself), and the ratios it prints from the campaigns' final RMS."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

from support import ROOT

_spec = importlib.util.spec_from_file_location("paper_comparison", ROOT / "scripts" / "paper_comparison.py")
pc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pc)


def test_ratios_are_the_papers_quantities():
    def camp(y_m, rz_m):
        return {"measured": {"y": y_m, "rz": rz_m}, "true": {"y": y_m / 2, "rz": rz_m / 2}}

    ideal = {"full_multirate": camp(1.0, 1.0), "diagonal_multirate": camp(1.0, 200.0), "full_backward": camp(2.0, 1.5)}
    exp = {"full_multirate": camp(10.0, 5.0), "diagonal_multirate": camp(11.0, 60.0), "full_backward": camp(12.0, 30.0)}
    r = pc.ratios(ideal, exp, "measured")
    assert r["a_rz_gain_full_over_diagonal"] == pytest.approx(12.0)
    assert r["b_y_gain_multirate_over_backward"] == pytest.approx(1.2)
    assert r["c_scale_y_6.4"] == pytest.approx(10.0) and r["c_scale_rz_6.4"] == pytest.approx(5.0)
    assert r["c_scale_y_6.5"] == pytest.approx(6.0) and r["c_scale_rz_6.5"] == pytest.approx(20.0)
    assert pc.ratios(ideal, None, "true")["c_scale_y_6.4"] == 1.0


def test_a_one_trial_run_prints_the_table_as_json(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "paper_comparison.py"), "--trials", "1", "--last", "1",
                          "--no-ablation", "--json", "--seed", "3", "--out", str(tmp_path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")})
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["seed"] == 3 and "ablation" not in res
    for view in ("measured", "true"):
        t = res[f"table_{view}"]
        assert set(t) == {"paper simulation", "paper experiment", "emulator ideal", "emulator experiment"}
        assert all(v == 1.0 for k, v in t["emulator ideal"].items() if k.startswith("c_scale"))
        assert all(v > 0 for v in t["emulator experiment"].values())
    assert res["campaigns"]["experiment"]["full_multirate"]["status"] == "completed"
    sc = json.loads((tmp_path / "experiment_full_multirate" / "scenario.json").read_text())
    assert sc["profile"] == "experiment" and sc["seed"] == 3
