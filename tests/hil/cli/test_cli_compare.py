"""``hil compare``: unique labels, the paper's side-by-side figures, no silent overwrite."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

import hil.cli.main
from hil.campaign.figures import compare_figures, compare_labels, compare_paths
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two runs with the same structure and differentiator (different seeds and noise), and a
    copy of the first under the same folder name in another parent."""
    from hil.campaign.learn import run_campaign
    from hil.campaign.scenario import resolve_scenario

    root = tmp_path_factory.mktemp("cmp")
    a, b = root / "a" / "run", root / "b"
    run_campaign(resolve_scenario(None, {"trials": 2}), a, figures=False)
    run_campaign(resolve_scenario(None, {"trials": 3, "sensor.noise": 1e-7, "seed": 1}), b, figures=False)
    same_name = root / "c" / "run"
    shutil.copytree(a, same_name)
    return a, b, same_name


def test_labels_are_unique_even_for_the_same_structure_and_folder_name():
    rows = [{"run_dir": p, "structure": "full", "differentiator": "multirate", "quantization": q}
            for p, q in (("x/run", 1e-6), ("y/run", 1e-6), ("z/other", 1e-6), ("w", 0.0))]
    labels = compare_labels(rows)
    assert len(set(labels)) == 4
    assert labels == ["#0 full/multirate (run)", "#1 full/multirate (run)", "full/multirate (other)",
                      "full/multirate/noq"]
    distinct = [{"run_dir": "p", "structure": "full", "differentiator": "multirate", "quantization": 1e-6},
                {"run_dir": "q", "structure": "diagonal", "differentiator": "multirate", "quantization": 1e-6}]
    assert compare_labels(distinct) == ["full/multirate", "diagonal/multirate"]


def test_compare_writes_three_figures_with_unique_labels_and_refuses_to_overwrite(runs, tmp_path):
    a, b, same_name = runs
    out = tmp_path / "figs" / "cmp.png"
    args = ["compare", str(a), str(b), str(same_name), "--out", str(out), "--json"]
    res = CliRunner().invoke(hil.cli.main.main, args)
    assert res.exit_code == 0, res.stderr
    obj = json.loads(res.stdout)
    labels = [r["label"] for r in obj["runs"]]
    assert len(set(labels)) == 3 and all("full/multirate" in lab for lab in labels), labels
    assert [r["trials"] for r in obj["runs"]] == [2, 3, 2]
    paths = compare_paths(out)
    assert obj["figures"] == {k: str(v) for k, v in paths.items()} and obj["figure"] == str(out)
    for p in paths.values():
        assert p.stat().st_size > 10_000, p
    before = {k: p.read_bytes() for k, p in paths.items()}
    again = CliRunner().invoke(hil.cli.main.main, args)
    assert again.exit_code == 2 and "--force" in again.stderr and again.stdout == ""
    assert {k: p.read_bytes() for k, p in paths.items()} == before
    forced = CliRunner().invoke(hil.cli.main.main, args + ["--force"])
    assert forced.exit_code == 0, forced.stderr


def test_the_figures_show_the_last_trial_and_the_parameters_per_trial(runs, tmp_path, monkeypatch):
    """What is drawn: e(t) of each run's last completed trial and theta per trial, per run."""
    import matplotlib.axes

    a, b, _ = runs
    drawn = []
    orig = matplotlib.axes.Axes.plot

    def spy(self, *args, **kw):
        drawn.append((self, kw.get("label"), [np.asarray(x) for x in args if not isinstance(x, str)]))
        return orig(self, *args, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    compare_figures([a, b], ["A", "B"], tmp_path / "c.png")
    drawn = [(ax.get_title(loc="left"), label, xs) for ax, label, xs in drawn]  # titles are set after plotting
    last_b = RunFolder(b).read_trial(2)
    # one row per run, its own scale: run B's panels hold B's last trial, measured, true and e[k]
    for i, a_ in enumerate(("y", "rz")):
        (title,) = {d[0] for d in drawn if d[0].startswith(f"B, trial 2: {a_} [")}
        unit = title.split("[")[-1].rstrip("]")
        scale = {"µm": 1e6, "nm": 1e9, "mm": 1e3, "m": 1.0, "µrad": 1e6, "nrad": 1e9, "mrad": 1e3, "rad": 1.0}[unit]
        assert unit.endswith(("m", "rad")[i])  # the axis's SI unit, with a prefix that fits its size
        panel = {d[1].split(" (")[0]: d[2] for d in drawn if d[0] == title}
        assert set(panel) == {"e(t) measured", "e(t) true", "e[k]"}, panel.keys()
        np.testing.assert_allclose(panel["e(t) measured"][1], last_b["e_fine"][:, i] * scale, rtol=1e-12)
        np.testing.assert_allclose(panel["e(t) true"][1], last_b["e_fine_true"][:, i] * scale, rtol=1e-12)
        np.testing.assert_array_equal(panel["e[k]"][0], last_b["t"])
        np.testing.assert_allclose(panel["e[k]"][1], last_b["e"][:, i] * scale, rtol=1e-12)
    theta_b = [t["theta"]["a21"] for t in RunFolder(b).read_summary()["trials"]]
    (a21,) = [d for d in drawn if d[1] == "B" and len(d[2]) == 1 and np.array_equal(d[2][0], theta_b)]
    assert len(a21[2][0]) == 3


def test_a_corrupt_trial_stops_compare_before_any_figure_is_written(runs, tmp_path):
    a, _, _ = runs
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    p = bad / "trials" / "trial_001.npz"
    p.write_bytes(p.read_bytes()[:500])
    with pytest.raises(RunFolderCorrupt, match="trial_001.npz"):
        compare_figures([a, bad], ["A", "bad"], tmp_path / "c.png")
    assert not list(tmp_path.glob("c*.png"))


def test_the_compare_table_keeps_units_in_its_header_and_labels_say_what_differs(runs, tmp_path):
    a, b, _ = runs
    res = CliRunner().invoke(hil.cli.main.main, ["compare", str(a), str(b), "--out", str(tmp_path / "t.png")])
    assert res.exit_code == 0, res.stderr
    lines = res.stdout.splitlines()
    assert "e[k] rz [rad]" in lines[0] and not any(ln.strip() in ("[rad]", "[rad] [rad]") for ln in lines)
    labels = [ln.split(":")[0] for ln in lines[-2:]]
    assert labels == ["full/multirate noise=0 seed=0 trials=2", "full/multirate noise=1e-07 seed=1 trials=3"]
