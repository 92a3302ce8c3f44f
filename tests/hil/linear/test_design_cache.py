"""The design cache: keyed by what the design depends on, verified on read, and a cached
campaign that imports neither python-control nor matplotlib and equals an uncached one bit for bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import hil.linear.design_cache as dc
from hil.campaign.runfolder import RunFolder
from hil.cli.main import main
from hil.models.flexible_beam.beam_mjcf import BeamParameters

TS = 1.0 / 128.0
HEAVY = ("control", "matplotlib", "scipy.signal", "scipy.interpolate")

# run `hil ARGS...` and write which heavy modules were imported to the file named first
PROBE = f"""
import atexit, json, sys
out = sys.argv[1]
atexit.register(lambda: open(out, "w").write(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}})))
from hil.cli.main import main
main(sys.argv[2:])
"""


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(dc.CACHE_ENV, str(folder))
    dc._memory.clear()
    yield folder
    dc._memory.clear()


def _hil(tmp_path, cache_folder, *args):
    probe = tmp_path / f"modules_{len(list(tmp_path.glob('modules_*')))}.json"
    env = {**os.environ, dc.CACHE_ENV: str(cache_folder)}
    out = subprocess.run([sys.executable, "-c", PROBE, str(probe), *args], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr
    return json.loads(probe.read_text())


def test_a_cached_campaign_imports_no_control_nor_matplotlib_and_equals_an_uncached_one(tmp_path, cache):
    first = _hil(tmp_path, cache, "campaign", "--trials", "3", "--no-figures", "--out", str(tmp_path / "a"))
    assert first["control"], "the first campaign designs with python-control (else this test proves nothing)"
    assert [r["state"] for r in dc.cache_entries(cache)] == ["ok"]
    second = _hil(tmp_path, cache, "campaign", "--trials", "3", "--no-figures", "--out", str(tmp_path / "b"))
    assert second == {m: False for m in HEAVY}
    a, b = RunFolder(tmp_path / "a"), RunFolder(tmp_path / "b")
    assert a.completed_trials() == b.completed_trials() == [0, 1, 2]
    for j in range(3):
        ta, tb = a.read_trial(j), b.read_trial(j)
        assert sorted(ta) == sorted(tb)
        for k in ta:
            assert ta[k].dtype == tb[k].dtype and np.array_equal(ta[k], tb[k]), (j, k)
    sa, sb = a.read_summary(), b.read_summary()
    for s in (sa, sb):
        s.pop("run_dir"), s.pop("timing")
    assert sa == sb
    assert a.read_records() == b.read_records()


def test_figures_are_drawn_after_the_trials_only_when_asked(tmp_path, cache):
    _hil(tmp_path, cache, "campaign", "--trials", "2", "--no-figures", "--out", str(tmp_path / "warm"))
    drawn = _hil(tmp_path, cache, "campaign", "--trials", "2", "--out", str(tmp_path / "fig"))
    assert not drawn["control"]  # matplotlib loads in this process or in the figure process beside it
    assert sorted(p.suffix for p in (tmp_path / "fig" / "figures").iterdir()) and \
        not (tmp_path / "warm" / "figures").exists()


def test_the_cached_design_equals_the_fresh_one(cache):
    from sdff.ilc import process_sensitivity

    from hil.models.flexible_beam.beam_feedback import design_feedback, nominal_rigid_body_model

    made = dc.campaign_design(None, TS)
    assert made.source == "designed"
    dc._memory.clear()
    read = dc.campaign_design(None, TS)
    assert read.source == "disk" and isinstance(read.feedback, dc.CachedFeedback)
    assert dc.campaign_design(None, TS).source == "memory"
    fb = design_feedback(None, TS)
    SG = process_sensitivity(nominal_rigid_body_model(None, TS), fb.K)
    for got, want in ((read.K, fb.K), (read.learning_model, SG)):
        assert got.dt == float(want.dt)
        for M, W in zip(got, (want.A, want.B, want.C, want.D)):
            assert np.array_equal(M, W)
    assert read.feedback.as_dict() == fb.as_dict() and read.feedback.ok == fb.ok


def test_the_key_depends_on_machine_design_and_versions(monkeypatch):
    base = dc.design_key(None, TS)
    from hil.model.machine import load_machine

    assert dc.design_key(load_machine(None), TS) == base  # None is the nominal machine
    assert dc.design_key(BeamParameters(), TS) == dc.design_key(BeamParameters(), TS)
    assert dc.design_key(BeamParameters().replace(density=7800.0), TS) != base
    assert dc.design_key(None, TS / 2) != base
    for what, change in (("versions", {"control": "0.0.0"}), ("sources_sha256", "0" * 64)):
        parts = dc._static_key_parts()
        monkeypatch.setattr(dc, "_static_doc", {**parts, what: change if what != "versions"
                                                else {**parts["versions"], **change}})
        assert dc.design_key(None, TS) != base
        monkeypatch.undo()
    with pytest.raises(ValueError, match="Ts"):
        dc.design_key(None, -1.0)
    with pytest.raises(TypeError, match="machine must be a hil.model.machine.Machine"):
        dc.design_key(3.0, TS)  # neither a Machine nor parameters of its builder (a mapping of fields is: a build)


def _damage_truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _damage_garbage(p):
    p.write_bytes(b"not a cache entry")


def _damage_array(p):
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["K_D"] = arrays["K_D"] + 1.0  # a different matrix under the old checksum
    np.savez(p, **arrays)


def _damage_stale(p):
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes())
    meta["key"]["machine"]["density"] = 1.0  # written for another machine
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(p, **arrays)


@pytest.mark.parametrize("damage", [_damage_truncate, _damage_garbage, _damage_array, _damage_stale])
def test_a_corrupt_or_stale_entry_is_never_used_and_is_recomputed(cache, damage):
    good = dc.campaign_design(None, TS)
    entry = cache / f"{good.key}.npz"
    damage(entry)
    dc._memory.clear()
    again = dc.campaign_design(None, TS)
    assert again.source == "designed"
    for M, W in zip(again.K, good.K):
        assert np.array_equal(M, W)
    dc._memory.clear()
    assert dc.campaign_design(None, TS).source == "disk"  # rewritten whole


def test_off_disables_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(dc.CACHE_ENV, "off")
    dc._memory.clear()
    assert dc.cache_dir() is None
    assert dc.campaign_design(None, TS).source == "designed"
    assert dc.campaign_design(None, TS, use_cache=False).source == "designed"


def test_hil_cache_info_and_clear(cache):
    dc.campaign_design(None, TS)
    (cache / f"{'0' * 64}.npz").write_bytes(b"junk")
    r = CliRunner().invoke(main, ["cache", "info", "--json"])
    assert r.exit_code == 0, r.output
    states = sorted(e["state"] for e in json.loads(r.output)["entries"])
    assert states == ["corrupt", "ok"]
    r = CliRunner().invoke(main, ["cache", "clear", "--stale"])
    assert r.exit_code == 0 and "removed 1 entry" in r.output
    r = CliRunner().invoke(main, ["cache", "clear"])
    assert r.exit_code == 0 and "removed 1 entry" in r.output
    assert dc.cache_entries(cache) == []
    r = CliRunner().invoke(main, ["cache", "info"])
    assert r.exit_code == 0 and "0 entries" in r.output
