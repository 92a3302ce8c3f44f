"""The paper's findings over a sweep's draws (hil.sweep.findings, ``hil findings``), on synthetic
sweep folders whose RMS values are known, so every finding has a closed form."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

import hil.cli.main
from hil.sweep.findings import (INTERSAMPLE_TOLERANCE, FindingsError, compute_findings, load_finals, report)

VARIANTS = [("diagonal", "multirate"), ("full", "multirate"), ("full", "backward")]


def _rms(y, rz, ek_factor=1.0):
    return {"rms_et": {"y": y, "rz": rz}, "rms_et_true": {"y": 0.5 * y, "rz": 0.5 * rz},
            "rms_ek": {"y": y / ek_factor, "rz": rz / ek_factor}}


def write_sweep(root: Path, values: dict[tuple[str, str], list[dict]], *, trials: int = 4,
                statuses: dict | None = None) -> Path:
    """A sweep folder: one point per (variant, sample) whose trials all have ``values[variant][sample]``
    except the first trial (10x larger: the 'unconverged' trial the final mean must skip)."""
    root.mkdir(parents=True)
    rows, p = [], 0
    for (st_, df), per_sample in values.items():
        for s, v in enumerate(per_sample):
            run = root / "points" / f"p{p:05d}"
            run.mkdir(parents=True)
            (run / "scenario.json").write_text(json.dumps({"structure": st_, "differentiator": df}))
            first = {k: {a: 10 * x for a, x in d.items()} for k, d in v.items()}
            tr = [{"trial": 0, "aborted": False, **first}] + [
                {"trial": j, "aborted": False, **v} for j in range(1, trials)]
            (run / "summary.json").write_text(json.dumps({"trials": tr}))
            status = (statuses or {}).get((st_, df, s), "completed")
            rows.append({"point": p, "variant": 0, "sample": s, "status": status, "run_dir": f"points/p{p:05d}"})
            p += 1
    with open(root / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return root


def _values(n, a=10.0, b=1.5, ek=1.0, base_y=1e-6, base_rz=1e-6):
    """n draws whose (a) is a * (1 + s / n), (b) is b, e(t) / e[k] is ek."""
    out = {v: [] for v in VARIANTS}
    for s in range(n):
        k = 1 + s / n
        out[("full", "multirate")].append(_rms(base_y, base_rz, ek))
        out[("diagonal", "multirate")].append(_rms(base_y, a * k * base_rz, ek))
        out[("full", "backward")].append(_rms(b * base_y, base_rz, ek))
    return out


def test_findings_have_their_closed_forms(tmp_path):
    n = 21
    exp = write_sweep(tmp_path / "exp", _values(n, a=8.0, b=1.5, base_y=2e-6, base_rz=4e-6))
    sim = write_sweep(tmp_path / "sim", _values(1, a=100.0, b=5.0, base_y=0.2e-6, base_rz=1e-6))
    finals = load_finals([exp], last=3)
    assert sorted(finals) == list(range(n))
    res = compute_findings(finals, load_finals([sim], 3))
    f = res["findings"]
    np.testing.assert_allclose(f["a_rz_gain"].values, 8.0 * (1 + np.arange(n) / n), rtol=1e-12)
    np.testing.assert_allclose(f["b_y_gain"].values, 1.5, rtol=1e-12)
    # scales: the draw's full-multirate (6.4) and full-backward (6.5) over the simulation's
    np.testing.assert_allclose(f["c_scale_y_6.4"].values, 10.0, rtol=1e-12)
    np.testing.assert_allclose(f["c_scale_rz_6.4"].values, 4.0, rtol=1e-12)
    np.testing.assert_allclose(f["c_scale_y_6.5"].values, (1.5 * 2e-6) / (5.0 * 0.2e-6), rtol=1e-12)
    np.testing.assert_allclose(f["d_et_over_ek_y"].values, 1.0, rtol=1e-12)
    med, lo, hi = f["a_rz_gain"].band()
    assert med == pytest.approx(8.0 * (1 + 10 / n)) and lo < med < hi
    assert lo < 10.0 < hi and f["a_rz_gain"].summary()["paper_in_band"] is True  # the paper's ~10
    assert res["holds"]["full beats diagonal in R_z (a > 1)"] == 1.0
    assert res["holds"]["multirate beats backward in y (b > 1)"] == 1.0
    assert res["simulation"]["a_rz_gain"] == pytest.approx(100.0)
    # the true view uses rms_et_true (half of the measured here): ratios unchanged
    true = compute_findings(finals, None, view="rms_et_true")
    np.testing.assert_allclose(true["findings"]["a_rz_gain"].values, f["a_rz_gain"].values)
    assert "c_scale_y_6.4" not in true["findings"]


def test_a_finding_that_fails_counts_as_failing_and_the_band_can_miss_the_paper(tmp_path):
    exp = write_sweep(tmp_path / "exp", _values(10, a=0.5, b=0.9, ek=2.0))
    res = compute_findings(load_finals(exp, 3))
    assert res["holds"]["full beats diagonal in R_z (a > 1)"] == 0.0
    assert res["holds"]["multirate beats backward in y (b > 1)"] == 0.0
    key = next(k for k in res["holds"] if k.startswith("e(t) ~ e[k]"))
    assert res["holds"][key] == 0.0 and INTERSAMPLE_TOLERANCE < 1.0
    assert res["findings"]["a_rz_gain"].summary()["paper_in_band"] is False


def test_only_draws_with_all_three_variants_completed_count(tmp_path):
    exp = write_sweep(tmp_path / "exp", _values(5), statuses={("full", "backward", 2): "failed"})
    assert sorted(load_finals(exp, 2)) == [0, 1, 3, 4]
    # one sweep per variant, joined by sample
    vals = _values(4)
    dirs = [write_sweep(tmp_path / f"v{i}", {v: vals[v]}) for i, v in enumerate(VARIANTS)]
    assert sorted(load_finals(dirs, 2)) == [0, 1, 2, 3]
    assert sorted(load_finals(dirs[:2], 2)) == []


def test_the_final_mean_skips_earlier_trials(tmp_path):
    exp = write_sweep(tmp_path / "exp", _values(2), trials=4)
    assert load_finals(exp, 3)[0]["full_multirate"]["rms_et"]["y"] == pytest.approx(1e-6)
    assert load_finals(exp, 4)[0]["full_multirate"]["rms_et"]["y"] == pytest.approx((10 + 3) / 4 * 1e-6)
    with pytest.raises(FindingsError, match="fewer than last=5"):
        load_finals(exp, 5)


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(1e-3, 1e3), n=st.integers(1, 6))
def test_gains_do_not_change_when_every_error_is_scaled(scale, n):
    """(a) and (b) are ratios of one draw's campaigns: a common factor on every RMS cancels."""
    rng = np.random.default_rng(n)
    finals = {s: {k: _rms(*rng.uniform(1e-7, 1e-5, 2)) for k in ("full_multirate", "diagonal_multirate",
                                                                  "full_backward")} for s in range(n)}
    scaled = {s: {k: {vw: {a: scale * x for a, x in d.items()} for vw, d in v.items()} for k, v in fv.items()}
              for s, fv in finals.items()}
    a, b = compute_findings(finals), compute_findings(scaled)
    for k in ("a_rz_gain", "b_y_gain", "d_et_over_ek_y", "d_et_over_ek_rz"):
        np.testing.assert_allclose(a["findings"][k].values, b["findings"][k].values, rtol=1e-9)
        med, lo, hi = a["findings"][k].band()
        assert lo <= med <= hi


def test_report_and_figure(tmp_path):
    exp = write_sweep(tmp_path / "exp", _values(8))
    sim = write_sweep(tmp_path / "sim", _values(1, a=100.0, b=5.0))
    text, obj = report([exp], simulation=sim, last=3, figure=tmp_path / "f.png")
    assert "a_rz_gain" in text and "paper exp in band" in text and "fraction of draws" in text
    assert obj["measured"]["n_draws"] == 8 and (tmp_path / "f.png").stat().st_size > 10_000
    json.dumps(obj, allow_nan=False)


def test_cli_findings(tmp_path):
    exp = write_sweep(tmp_path / "exp", _values(6))
    res = CliRunner().invoke(hil.cli.main.main, ["findings", str(exp), "--last", "2", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["measured"]["findings"]["b_y_gain"]["median"] == pytest.approx(1.5)
    bad = CliRunner().invoke(hil.cli.main.main, ["findings", str(tmp_path / "nothing")])
    assert bad.exit_code == 2 and "results.csv" in bad.output and "Traceback" not in bad.output
    assert len(bad.output.strip().splitlines()) == 1
    zero = CliRunner().invoke(hil.cli.main.main, ["findings", str(exp), "--last", "0"])
    assert zero.exit_code == 2


def test_findings_per_dac_class_and_the_weighting_is_the_sweeps_share(tmp_path):
    """4 draws with a 16-bit DAC where (a) = 10, 2 with a 12-bit DAC where (a) = 0.5: per class 100 % and
    0 %; all draws 4/6, the 16-bit class weighted 2/3 (the sweep's choice of the DAC's distribution)."""
    from hil.sweep.findings import dac_class

    n16, n12 = 4, 2
    vals = _values(n16 + n12, a=10.0)
    for s in range(n16, n16 + n12):
        vals[("diagonal", "multirate")][s] = _rms(1e-6, 0.5e-6)
    root = write_sweep(tmp_path / "sw", vals)
    steps = {16: 3.0 / 2**16, 12: 3.0 / 2**12}
    rows = list(csv.DictReader(open(root / "results.csv")))
    for r in rows:
        sc_path = root / r["run_dir"] / "scenario.json"
        sc = json.loads(sc_path.read_text())
        bits = 16 if int(r["sample"]) < n16 else 12
        sc.update(profile="ideal", effects={"dac_resolution": steps[bits]})
        sc_path.write_text(json.dumps(sc))
    res = compute_findings(load_finals(root, last=3))
    by = res["by_dac"]
    assert set(by) == {"16-bit", "12-bit"}
    assert by["16-bit"]["n_draws"] == n16 and by["12-bit"]["n_draws"] == n12
    assert by["16-bit"]["weight"] == pytest.approx(n16 / (n16 + n12))
    key = "full beats diagonal in R_z (a > 1)"
    assert by["16-bit"]["holds"][key] == 1.0 and by["12-bit"]["holds"][key] == 0.0
    assert res["holds"][key] == pytest.approx(n16 / (n16 + n12))
    assert by["12-bit"]["median"]["a_rz_gain"] == pytest.approx(0.5)
    assert dac_class(0.0, 1.5) == "no DAC" and dac_class(3.0 / 2**12, 1.5) == "12-bit"
    assert dac_class(1e-3, 1.5).startswith("DAC step")


def test_a_sweep_of_another_machine_is_refused_in_one_line(tmp_path):
    """The findings are about the beam's (y, rz): a 2-axis machine with other axes is refused, naming it."""
    import hil.sweep.findings as fnd

    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(fnd.FindingsError, match=r"about the axes of its machine flexible_beam \(y, rz\)") as info:
        fnd._check_beam({"trials": [{"rms_ek": {"y": 1.0, "yaw": 1.0}}]}, run)
    assert "\n" not in str(info.value) and "yaw" in str(info.value)
