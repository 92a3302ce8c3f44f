"""Packaging: a built wheel installed into a clean venv runs the emulator from any folder."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from support import ROOT



@pytest.mark.slow
def test_wheel_installs_and_runs_trial_and_campaign_from_an_unrelated_folder(tmp_path):
    wheels = tmp_path / "wheels"
    src = tmp_path / "src"  # build from a copy: setuptools writes build/ next to the sources
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".venv", ".git", "runs", "build", "*.egg-info", "__pycache__", ".hypothesis", ".pytest_cache", "*.rrd"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(src)],
                   check=True, timeout=600, capture_output=True)
    wheel = next(wheels.glob("sdff_hil-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    vpy = venv / "bin" / "python"
    site = Path(subprocess.run([str(vpy), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    # the dependencies (mujoco, scipy, ...) come from the project's venv, appended after the
    # clean venv's own site-packages; sdff and hil come only from the wheel
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(vpy), "install", "-q", "--no-deps", str(wheel)],
                   check=True, timeout=300, capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}:{env.get('PATH', '')}"
    where = subprocess.run([str(vpy), "-c", "import hil, hil.models.flexible_beam.beam_mjcf; print(hil.__file__); "
                            "print(hil.models.flexible_beam.beam_mjcf.default_model_path())"], cwd=elsewhere, env=env, check=True,
                           capture_output=True, text=True).stdout.split()
    assert all(p.startswith(str(site)) for p in where), where
    trial = subprocess.run([str(venv / "bin" / "hil"), "trial", "--json"], cwd=elsewhere, env=env,
                           capture_output=True, text=True, timeout=300)
    assert trial.returncode == 0, trial.stderr
    assert json.loads(trial.stdout)["aborted"] is False
    camp = subprocess.run([str(venv / "bin" / "hil"), "campaign", "--trials", "2", "--out", "run", "--no-figures",
                           "--json"], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
    assert camp.returncode == 0, camp.stderr
    out = json.loads(camp.stdout)
    assert out["status"] == "completed" and len(out["trials"]) == 2
    assert (elsewhere / "run" / "trials" / "trial_001.npz").is_file()
