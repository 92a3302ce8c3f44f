"""Section 6 in linear simulation: the ILC demo's output, figures and headline results."""

import json

import pytest

from sdff.paper.ilc_demo import demo_setup, ilc_comparison, ilc_demo

FROZEN = ("p12", "v12", "a12", "s12", "p22", "v22", "a22", "s22")


def test_demo_output_and_figures(tmp_path):
    out = ilc_demo("full", "multirate", trials=3, out_dir=tmp_path)
    json.dumps(out)  # JSON-serialisable
    assert len(out["trials"]) == 3
    t0 = out["trials"][0]
    assert set(t0["rms_ek"]) == {"y", "rz"} and set(t0["rms_et"]) == {"y", "rz"}
    assert len(t0["theta"]) == 16 and all(v == 0.0 for v in t0["theta"].values())  # zero start
    ys = [t["rms_ek"]["y"] for t in out["trials"]]
    assert ys[1] < 0.7 * ys[0] and ys[2] < 0.7 * ys[1]
    conv = out["convergence"]
    assert conv["ok"] and conv["sigma_48"] == 0.0 and conv["sigma_51"] == 0.0
    assert tuple(conv["inactive"]) == FROZEN and not conv["stopped_early"]
    for t in out["trials"]:
        assert all(t["theta"][n] == 0.0 for n in FROZEN)
    assert out["feedback"]["ok"] and out["units"]["a21"] == "kg m"
    assert len(out["figures"]) == 3
    for f in out["figures"]:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "ilc_full_multirate_result.json").exists()


def test_demo_initial_model_and_bad_input():
    s = demo_setup("diagonal", "backward", initial="model")
    th = s.structure.as_dict(s.theta0)
    assert th["a11"] == pytest.approx(0.2) and th["p11"] == pytest.approx(70.0)
    with pytest.raises(ValueError, match="structure must be 'diagonal' or 'full'"):
        ilc_demo("upper", "multirate", trials=1)
    with pytest.raises(ValueError, match="differentiator|name must be one of"):
        ilc_demo("full", "forward", trials=1)
    with pytest.raises(ValueError, match="trials must be an integer >= 1"):
        ilc_demo("full", "multirate", trials=0)


@pytest.mark.slow
def test_section6_headline_results():
    """(a) interaction compensation cuts the R_z error; (b) the multirate ZOH basis beats
    the backward one in y. The paper reports ~100x and ~5x in simulation; this idealised
    linear model gives larger factors (see ilc_demo docs), so only lower bounds are asserted."""
    out = ilc_comparison(trials=20)
    f = out["factors"]
    assert f["rz_diagonal_over_full_et"] > 30
    assert f["y_backward_over_multirate_et"] > 3
    full = out["runs"]["full_multirate"]
    # e(t) ~ e[k] with the multirate ZOH differentiator (no intersample ripple)
    last = full["trials"][-1]
    assert last["rms_et"]["y"] < 1.2 * last["rms_ek"]["y"]
    # the interaction term theta_a21 ~ m d is learned with the diagonal learning model
    assert full["theta_final"]["a21"] == pytest.approx(full["targets"]["a21"], rel=5e-3)
    assert full["theta_final"]["a11"] == pytest.approx(full["targets"]["a11"], rel=5e-3)
    diag = out["runs"]["diagonal_multirate"]
    assert "a21" not in diag["theta_final"]


def test_ilc_demo_cli_prints_one_json_object():
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "sdff.cli", "ilc-demo", "--structure", "diagonal",
                          "--differentiator", "backward", "--trials", "2", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert len(obj["trials"]) == 2 and "convergence" in obj
    assert set(obj["trials"][0]["rms_ek"]) == {"y", "rz"} and set(obj["trials"][0]["rms_et"]) == {"y", "rz"}
    assert "a11" in obj["trials"][1]["theta"] and "a21" not in obj["trials"][1]["theta"]


def test_learning_targets_series_of_a_mass_damper_spring():
    """For G = 1/(m s^2 + c s + k) and the multirate basis (0, 1, 2, 4) the converged values are
    p = k, v = c + k Ts/2 (the position basis is held by the ZOH, i.e. delayed by Ts/2) and
    a = m - k Ts^2/6; the plain model value c is off by k Ts/2."""
    import control
    import numpy as np

    from sdff.differentiators import make_differentiator
    from sdff.paper.ilc_demo import learning_targets

    m, c, k, Ts = 0.2, 0.5, 70.0, 1.0 / 128.0
    tg = learning_targets(control.tf([1.0], [m, c, k]), Ts, (0, 1, 2, 4), make_differentiator("multirate", Ts))
    th = {n: float(M[0, 0]) for n, M in tg.matrices.items()}
    assert th[0] == pytest.approx(k, rel=1e-9)
    assert th[1] == pytest.approx(c + k * Ts / 2, rel=1e-5)
    assert abs(th[1] - c) > 0.5 * k * Ts / 2  # not the model value
    assert th[2] == pytest.approx(m - k * Ts**2 / 6, rel=1e-5)
    # the series is solved exactly on the matched orders: sum_n Theta_n e_{n,k} = Q_k
    assert set(tg.unmatched) == {3}
    assert np.all(np.isfinite(tg.inverse_series))
    with pytest.raises(ValueError, match="differentiator.Ts must equal Ts"):
        learning_targets(control.tf([1.0], [m, c, k]), Ts, (0, 1, 2), make_differentiator("multirate", 2 * Ts))


def test_ilc_demo_targets_are_what_learning_converges_to():
    """20 trials of the section-6 ILC (diagonal structure, multirate basis, zero start) end at
    the reported targets for p, v and a; the plain model values are reported separately and
    are measurably different (v = C + K Ts/2, not C)."""
    out = ilc_demo("diagonal", "multirate", trials=20)
    learned, tg, model = out["theta_final"], out["targets"], out["model_parameters"]
    assert set(tg) == set(learned) == set(model)
    for name in ("p11", "v11", "a11"):
        assert learned[name] == pytest.approx(tg[name], rel=2e-3), name
    # the model values are not the converged ones (K: flexible compliance; C: + K Ts/2; M: - K Ts^2/6 ...)
    assert learned["v11"] != pytest.approx(model["v11"], rel=0.3)
    for name in ("p11", "a11"):
        assert learned[name] != pytest.approx(model[name], rel=5e-3), name
    assert "order_3" in out["targets_unmatched"]
