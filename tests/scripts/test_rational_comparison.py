"""scripts/rational_comparison.py: rational vs polynomial basis, per trial, on both plants
(a few trials only; the numbers are in the notes, not asserted here)."""

import importlib.util
import json
import math

import pytest

from support import ROOT

_spec = importlib.util.spec_from_file_location("rational_comparison", ROOT / "scripts" / "rational_comparison.py")
rc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rc)


def _check(res, trials):
    assert set(res["learners"]) == {"polynomial", "rational"}
    for r in res["learners"].values():
        assert len(r["rms_et"]) == trials and all(len(row) == 2 for row in r["rms_et"])
    # trial 0 runs with zero feedforward for both (theta_b = 0): the same trial
    p0, r0 = res["learners"]["polynomial"]["rms_et"][0], res["learners"]["rational"]["rms_et"][0]
    assert all(math.isclose(a, b, rel_tol=1e-9) for a, b in zip(p0, r0))
    rat = res["learners"]["rational"]
    assert set(rat["denominators"]) == {"u0", "u1"} and len(rat["halvings"]) == trials
    text = rc.format_table(res)
    assert "polynomial y" in text and "rational rz" in text and "learned denominators" in text
    assert len([ln for ln in text.splitlines() if ln.strip()[:1].isdigit()]) == trials


def test_linear_plant(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert rc.main(["--plant", "linear", "--trials", "2", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    _check(res, 2)
    assert res["plant"] == "linear" and res["profile"] is None
    assert "RMS e(t)" in capsys.readouterr().out


def test_emulator_plant_second_order_denominator():
    args = rc.argparse.Namespace(plant="emulator", profile="ideal", trials=2, den_order=2, tau0=1e-3, reference=None)
    res = rc.compare(args)
    _check(res, 2)
    assert all(len(c) == 2 for c in res["learners"]["rational"]["denominators"].values())


@pytest.mark.parametrize("argv, msg", [(["--trials", "0"], "--trials must be >= 1"),
                                       (["--den-order", "0"], "--den-order must be >= 1"),
                                       (["--tau0", "-1"], "--tau0 must be a finite number > 0")])
def test_bad_arguments(argv, msg, capsys):
    with pytest.raises(SystemExit) as exc:
        rc.main(argv)
    assert exc.value.code == 2 and msg in capsys.readouterr().err


def test_unknown_reference():
    args = rc.argparse.Namespace(plant="linear", profile="ideal", trials=1, den_order=1, tau0=1e-3, reference="nope")
    with pytest.raises(SystemExit, match="--reference must be one of"):
        rc.compare(args)
