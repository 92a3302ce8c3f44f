"""Every script of examples/ runs in its small mode (``--small --out TMP``) and writes its figure."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: script -> the figure it writes (None: it writes none).
FIGURES = {
    "own_controller.py": "own_controller.png",
    "ptype_ilc.py": "ptype_ilc.png",
    "own_machine.py": "own_machine.png",
    "fmu_fmpy.py": "fmu_fmpy.png",
    "sweep_dask_pandas.py": "sweep_dask_pandas.png",
    "measured_reference.py": "measured_reference.png",
    "mujoco_viewer.py": None,
}


def test_every_example_is_listed():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(FIGURES)


def _run(script: str, out: Path, env: dict) -> subprocess.CompletedProcess:
    args = [sys.executable, str(EXAMPLES / script), "--small", "--out", str(out)]
    if script == "sweep_dask_pandas.py":
        args += ["--workers", "1"]
    return subprocess.run(args, cwd=out.parent, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.parametrize("script", [s for s, f in FIGURES.items() if f])
def test_example_runs_and_writes_its_figure(script, tmp_path):
    out = tmp_path / "figures"
    res = _run(script, out, dict(os.environ, MPLBACKEND="Agg"))
    assert res.returncode == 0, res.stderr[-3000:]
    png = out / FIGURES[script]
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.iterdir()) == [FIGURES[script]]  # nothing else left behind


def test_own_controller_example_shows_one_accepted_and_one_refused(tmp_path):
    res = _run("own_controller.py", tmp_path / "f", dict(os.environ, MPLBACKEND="Agg"))
    assert res.returncode == 0, res.stderr[-3000:]
    assert "accepted: spectral radius" in res.stdout
    assert "refused: controller does not stabilise machine 'two_mass'" in res.stdout


def test_viewer_example_is_skipped_without_a_display(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = _run("mujoco_viewer.py", tmp_path / "f", env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("skipped: no display for mujoco.viewer")
