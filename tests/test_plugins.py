"""Plug-ins from another package: a learner (`--learner ptype`, a sweep key) and a sink (`--sink jsonl`).

The package is examples/hil_ptype_plugin. It is put on a temporary sys.path with a
dist-info written from its own pyproject.toml (the entry points a `pip install` would write),
and the command lines run in subprocesses with that PYTHONPATH: this project's files and its
virtual environment are left as they are.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "hil_ptype_plugin"


def install_beside(site: Path, project: Path = PLUGIN) -> Path:
    """Put ``project`` (src layout) into ``site`` with a dist-info carrying its entry points; return ``site``."""
    meta = tomllib.loads((project / "pyproject.toml").read_text())["project"]
    for pkg in (project / "src").iterdir():
        if pkg.is_dir():
            shutil.copytree(pkg, site / pkg.name, ignore=shutil.ignore_patterns("__pycache__"))
    dist = site / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {target}" for name, target in eps.items()]
        lines.append("")
    (dist / "entry_points.txt").write_text("\n".join(lines))
    return site


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    site = install_beside(tmp_path_factory.mktemp("site"))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
               MPLBACKEND="Agg")
    return env


def hil(args, env, cwd):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_a_learner_and_a_sink_from_another_package_run_a_campaign(plugin_env, tmp_path):
    out = tmp_path / "run"
    res = hil(["campaign", "--machine", "two_mass", "--learner", "ptype", "--sink", "jsonl", "--trials", "4",
               "--out", str(out), "--no-figures", "--json"], plugin_env, tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learner"]["name"] == "ptype"
    rms = [t["rms_ek"]["x"] for t in summary["trials"]]
    # the tuned P-type law contracts in the band it learns: the error falls trial by trial
    assert len(rms) == 4 and all(b < a for a, b in zip(rms, rms[1:])) and rms[-1] < 0.7 * rms[0], rms
    lines = [json.loads(x) for x in (out / "plugin_trials.jsonl").read_text().splitlines()]
    assert [x["trial"] for x in lines] == [0, 1, 2, 3]
    assert [x["rms_ek"]["x"] for x in lines] == rms


def test_the_plugin_learner_is_listed_and_unknown_without_the_package(plugin_env, tmp_path):
    res = hil(["campaign", "--help"], plugin_env, tmp_path)
    assert res.returncode == 0 and "ptype" in res.stdout
    bare = dict(plugin_env)
    bare["PYTHONPATH"] = os.environ.get("PYTHONPATH", "")
    res = hil(["campaign", "--learner", "ptype", "--trials", "1", "--out", str(tmp_path / "r")], bare, tmp_path)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "ptype" in res.stderr, res.stderr
    assert not (tmp_path / "r").exists()
    res = hil(["campaign", "--sink", "nosuch", "--trials", "1", "--out", str(tmp_path / "r")], plugin_env, tmp_path)
    assert res.returncode == 2 and "--sink" in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "r").exists()


def test_a_sweep_key_takes_the_plugin_learner(plugin_env, tmp_path):
    spec = tmp_path / "sweep.toml"
    spec.write_text('[sweep]\nname = "plugin"\n\n[base]\ntrials = 2\nmachine = "two_mass"\n\n'
                    '[grid]\nlearner = ["basis", "ptype"]\n')
    out = tmp_path / "sweep"
    res = hil(["sweep", str(spec), "--workers", "1", "--out", str(out), "--no-figure", "--no-progress", "--json"],
              plugin_env, tmp_path)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc.get("failed", 0) == 0, doc
    learners = sorted(json.loads(p.read_text())["learner"] for p in out.glob("points/*/scenario.json"))
    assert learners == ["basis", "ptype"], learners
