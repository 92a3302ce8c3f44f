"""Typed run records: version 2 written, version 1 migrated, hostile trial files refused before they are read."""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

import hil.cli.main
from hil.campaign.records import (RECORD_VERSION, MachineRecord, Quantity, RecordError, TrialLayout, format_value,
                                  read_run, roundoff_floor, run_from_dict, scaled_unit)
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, read_checked_npz

STAGE = Path(__file__).resolve().parents[2] / "machines" / "one_axis_stage"
XYZ = Path(__file__).resolve().parents[2] / "machines" / "xyz_stage"


@pytest.fixture(scope="module")
def stage_runs(tmp_path_factory):
    """Two 2-trial runs of the one-axis stage (a machine other than the beam), without figures."""
    from hil.campaign.learn import run_campaign

    root = tmp_path_factory.mktemp("rec")
    out = []
    for name, structure in (("full", "full"), ("diag", "diagonal")):
        run_campaign({"machine": str(STAGE), "trials": 2, "structure": structure}, root / name, figures=False)
        out.append(root / name)
    return out


def _as_version_1(run: Path, dst: Path) -> Path:
    """A copy of ``run`` whose summary is in the untyped format of before record version 2."""
    shutil.copytree(run, dst)
    p = dst / "summary.json"
    d = json.loads(p.read_text())
    for k in ("record_version", "machine", "layout", "parameters"):
        d.pop(k)
    for t in d["trials"]:
        t.pop("record_version")
    p.write_text(json.dumps(d))
    return dst


def test_a_campaign_writes_a_version_2_record_with_its_machine(stage_runs):
    run = read_run(stage_runs[0])
    assert run.version == RECORD_VERSION == 2
    assert run.machine.name == "one_axis_stage" and run.axes == ("x",) and run.units == {"x": "m"}
    assert run.machine.actuators == ("F",) and run.machine.sensors == ("enc", "tip")
    assert run.machine.tick == pytest.approx(1 / 1024) and run.machine.control_ts == pytest.approx(1 / 128)
    assert (run.layout.n_samples, run.layout.n_fine, run.layout.n_axes) == (256, 2048, 1)
    assert run.layout.reference_peak == pytest.approx((1e-3,))
    data = RunFolder(stage_runs[0]).read_trial(1)
    for key, (shape, _) in run.layout.expected().items():
        if key in data:
            assert data[key].shape == shape, key
    a11 = {p.name: p for p in run.parameters}["a11"]
    assert a11.unit == "kg" and a11.physical == pytest.approx(1.0)  # the stage's 1 kg carriage
    assert run.rms("rms_ek").shape == (2, 1) and np.all(np.isfinite(run.rms("rms_ek")))


def test_a_version_1_summary_of_another_machine_is_migrated_and_compared(stage_runs, tmp_path):
    """Before: 'summary.json lacks 'rz': delete it and run hil campaign --resume', for every machine but the beam."""
    old = [_as_version_1(r, tmp_path / f"v1_{r.name}") for r in stage_runs]
    runs = [read_run(r) for r in old]
    assert all(r.version == 1 and r.axes == ("x",) and r.units == {"x": "m"} for r in runs)
    np.testing.assert_array_equal(runs[0].rms("rms_ek"), read_run(stage_runs[0]).rms("rms_ek"))
    res = CliRunner().invoke(hil.cli.main.main, ["compare", *map(str, old), "--out", str(tmp_path / "c.png")])
    assert res.exit_code == 0, res.stderr
    assert "e[k] x [m]" in res.stdout and "true e(t) x [m]" in res.stdout


def test_a_version_1_summary_of_a_machine_that_does_not_load_says_how_to_rebuild(stage_runs, tmp_path):
    old = _as_version_1(stage_runs[0], tmp_path / "gone")
    p = old / "summary.json"
    d = json.loads(p.read_text())
    d["scenario"]["machine"] = str(tmp_path / "no_such_machine")
    p.write_text(json.dumps(d))
    with pytest.raises(RecordError, match="restore that machine folder") as info:
        read_run(old)
    assert "\n" not in str(info.value) and str(p) in str(info.value)


def test_a_newer_record_version_is_refused_in_one_line(stage_runs, tmp_path):
    shutil.copytree(stage_runs[0], tmp_path / "new")
    p = tmp_path / "new" / "summary.json"
    d = json.loads(p.read_text())
    d["record_version"] = RECORD_VERSION + 1
    p.write_text(json.dumps(d))
    res = CliRunner().invoke(hil.cli.main.main, ["compare", str(tmp_path / "new"), str(stage_runs[0])])
    assert res.exit_code == 4 and "upgrade sdff-hil" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_runs_of_different_machines_are_refused_in_one_line(stage_runs, tmp_path):
    from hil.campaign.learn import run_campaign

    beam = tmp_path / "beam"
    run_campaign({"trials": 1}, beam, figures=False)
    res = CliRunner().invoke(hil.cli.main.main, ["compare", str(beam), str(stage_runs[0]),
                                                 "--out", str(tmp_path / "c.png")])
    assert res.exit_code == 2, res.output
    assert "must be of one machine" in res.stderr and "one_axis_stage" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not list(tmp_path.glob("c*.png"))


# ----------------------------------------------------------------------------- hostile trial files

ROWS = 1 << 28  # e of (2**28, 1) float64: 2 GiB inflated, about 2 MB deflated


def _bomb(src: Path, dst: Path) -> Path:
    """Copy ``src`` with trial 1's ``e`` replaced by a 2 GiB run of zeros (about 2 MB on disk)."""
    shutil.copytree(src, dst)
    p = dst / "trials" / "trial_001.npz"
    z = dict(np.load(p))
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False, "shape": (ROWS, 1)})
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for k, v in z.items():
            if k == "e":
                with zf.open("e.npy", "w", force_zip64=True) as f:
                    f.write(hdr.getvalue())
                    chunk = bytes(1 << 24)
                    for _ in range(ROWS * 8 // len(chunk)):
                        f.write(chunk)
            else:
                b = io.BytesIO()
                np.save(b, v)
                zf.writestr(k + ".npy", b.getvalue())
    assert p.stat().st_size < 20 << 20
    return dst


@pytest.fixture(scope="module")
def bomb(stage_runs, tmp_path_factory):
    return _bomb(stage_runs[0], tmp_path_factory.mktemp("bomb") / "run")


def test_an_entry_that_inflates_past_the_layout_is_refused_before_it_is_read(bomb, monkeypatch):
    """The header says (2**28, 1): refused from the header, read_array is never called for it."""
    read = []
    orig = np.lib.format.read_array
    monkeypatch.setattr(np.lib.format, "read_array", lambda f, **kw: read.append(1) or orig(f, **kw))
    p = bomb / "trials" / "trial_001.npz"
    with pytest.raises(RunFolderCorrupt, match=r"entry 'e' must be float64 of shape \(256, 1\)") as info:
        RunFolder(bomb).read_trial(1)
    assert str(p) in str(info.value) and "2.0 GiB" in str(info.value) and "\n" not in str(info.value)
    assert read == []


@pytest.mark.parametrize("command", ["resume", "compare"])
def test_resume_and_compare_refuse_the_bomb_in_one_line(bomb, stage_runs, command, tmp_path):
    args = (["campaign", "--resume", str(bomb), "--no-figures"] if command == "resume"
            else ["compare", str(bomb), str(stage_runs[1]), "--out", str(tmp_path / "c.png")])
    res = CliRunner().invoke(hil.cli.main.main, args)
    assert res.exit_code == 4, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "trial_001.npz" in lines[0] and "'e'" in lines[0], lines
    assert not list(tmp_path.glob("c*.png"))


def _rewrite(p: Path, **entries: np.ndarray) -> None:
    z = dict(np.load(p))
    z.update(entries)
    buf = io.BytesIO()
    np.savez(buf, **z)
    p.write_bytes(buf.getvalue())


@pytest.mark.parametrize("entry, value, found", [
    ("e", np.zeros((256, 2)), "shape (256, 2)"),                       # another machine's axis count
    ("e", np.zeros((256, 1), dtype=np.float32), "float32"),            # another dtype
    ("theta", np.zeros((10 ** 6,)), "theta"),                          # far past any structure's length
    ("extra", np.zeros(3), "'extra'"),                                 # an entry no trial holds
    ("abort_reason", np.array(["x"], dtype=object), "object"),         # objects (pickles) never load
])
def test_each_entry_is_checked_against_the_layout(stage_runs, tmp_path, entry, value, found):
    run = tmp_path / "run"
    shutil.copytree(stage_runs[0], run)
    p = run / "trials" / "trial_001.npz"
    if value.dtype == object:  # np.savez would pickle it: write the zip by hand
        z = dict(np.load(p))
        with zipfile.ZipFile(p, "w") as zf:
            for k, v in z.items():
                b = io.BytesIO()
                np.save(b, v if k != entry else value, allow_pickle=True)
                zf.writestr(k + ".npy", b.getvalue())
    else:
        _rewrite(p, **{entry: value})
    with pytest.raises(RunFolderCorrupt, match="trial_001.npz") as info:
        RunFolder(run).verify()
    assert found in str(info.value) and "\n" not in str(info.value)


def test_a_zip_that_lies_about_an_entrys_size_is_refused(stage_runs, tmp_path):
    """A header declaring (256, 1) over more stored bytes: the declared size and the header disagree."""
    p = tmp_path / "t.npz"
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False, "shape": (256, 1)})
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("e.npy", hdr.getvalue() + bytes(8 * 256 * 4))
    layout = read_run(stage_runs[0]).layout
    with pytest.raises(RunFolderCorrupt, match="the zip declares"):
        read_checked_npz(p, layout)


# ----------------------------------------------------------------------------- the record's own invariants

names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)


@settings(max_examples=50, deadline=None)
@given(axes=st.lists(names, min_size=1, max_size=6, unique=True), n=st.integers(1, 5000),
       per=st.integers(1, 16), theta=st.none() | st.integers(0, 200))
def test_machine_and_layout_records_round_trip_through_json(axes, n, per, theta):
    m = MachineRecord(name="m", source="dir", fingerprint="sha256:0", axes=tuple(Quantity(a, "m") for a in axes),
                      inputs=tuple(Quantity(f"F_{a}", "N") for a in axes), actuators=("a",), sensors=("s",),
                      tick=1e-4, control_ts=1e-4 * per)
    lay = TrialLayout(n_samples=n, n_fine=n * per, n_axes=len(axes), n_actuators=1, n_sensors=1, n_theta=theta,
                      reference_peak=tuple(0.1 for _ in axes))
    assert MachineRecord.from_dict(json.loads(json.dumps(m.as_dict()))) == m
    assert TrialLayout.from_dict(json.loads(json.dumps(lay.as_dict()))) == lay
    exp = lay.expected()
    assert exp["e"][0] == (n, len(axes)) and exp["e_fine"][0] == (n * per, len(axes))


def test_a_malformed_record_names_the_file_and_the_field(tmp_path):
    with pytest.raises(RecordError, match="layout.n_samples"):
        run_from_dict({"record_version": 2, "machine": MachineRecord("m", "m", "x", (Quantity("x", "m"),), (), (),
                                                                     (), 1e-3, 1e-3).as_dict(),
                       "layout": {"n_samples": -1}, "parameters": [], "status": "completed", "trials": [], "scenario": {}},
                      tmp_path / "summary.json")


def test_labels_units_and_the_round_off_floor():
    assert format_value(0.024999999999999994) == "0.025" and format_value(3) == "3"
    assert scaled_unit("m", 3e-6) == (1e6, "µm") and scaled_unit("rad", 3e-15)[1] == "frad"
    assert scaled_unit("N", 3e-6) == (1.0, "N") and scaled_unit("m", 0.0) == (1.0, "m")
    assert roundoff_floor((1e-3, 0.0)) == pytest.approx(1e-13) and roundoff_floor(()) == 0.0


def test_figures_of_a_three_axis_machine_with_two_axes_at_exactly_zero(tmp_path):
    """Before: ValueError: Data cannot be log-scaled (rms.png), for an axis that never moves."""
    import matplotlib.axes

    from hil.campaign.learn import run_campaign

    texts = []
    orig = matplotlib.axes.Axes.text
    summary = None
    try:
        matplotlib.axes.Axes.text = lambda self, *a, **k: texts.append(a[2]) or orig(self, *a, **k)
        summary = run_campaign({"machine": str(XYZ), "trials": 2}, tmp_path / "run", figures=True)
    finally:
        matplotlib.axes.Axes.text = orig
    assert [Path(p).name for p in summary["figures"]] == ["errors.png", "rms.png", "parameters.png"]
    run = read_run(tmp_path / "run")
    assert run.axes == ("x", "y", "z") and np.all(run.rms("rms_et_true")[:, 1:] == 0)
    assert texts.count("error exactly 0 on every trial") == 2  # the RMS panels of y and z
    assert texts.count("true error exactly 0") == 2 * 3  # errors.png: y and z, three columns


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 40), per=st.integers(1, 4), m=st.integers(1, 6), extra=st.integers(-2, 2),
       which=st.sampled_from(["e", "e_fine", "t", "currents", "theta"]))
def test_a_trial_file_loads_exactly_when_its_shapes_are_the_layouts(tmp_path_factory, n, per, m, extra, which):
    """Property: the entries of the layout's shapes load unchanged; one entry off by ``extra`` rows is refused."""
    lay = TrialLayout(n_samples=n, n_fine=n * per, n_axes=m, n_actuators=2, n_sensors=3, n_theta=4 * m * m)
    rng = np.random.default_rng(n * 1000 + per * 100 + m)
    arrays = {k: (rng.standard_normal(shape) if kind == "f" else np.int64(1) if kind == "i" else
                  np.bool_(False) if kind == "b" else np.str_("why"))
              for k, (shape, kind) in lay.expected().items() if k != "beam_points"}
    p = tmp_path_factory.mktemp("npz") / "t.npz"
    np.savez(p, **arrays)
    got = read_checked_npz(p, lay)
    assert set(got) == set(arrays) and all(np.array_equal(got[k], arrays[k]) for k in arrays)
    if extra:
        shape = list(arrays[which].shape)
        shape[0] = max(0, shape[0] + extra)
        if tuple(shape) != arrays[which].shape:
            np.savez(p, **{**arrays, which: np.zeros(shape)})
            with pytest.raises(RunFolderCorrupt, match=f"entry '{which}'"):
                read_checked_npz(p, lay)
