"""Emulator vs MuJoCo linearization vs Euler-Bernoulli model (short multisine)."""

import numpy as np
import pytest

from hil.linear.validate import multisine
from hil.models.flexible_beam.beam_validate import validate


def test_multisine_has_energy_only_at_its_bins():
    x = multisine(256, np.array([3, 7, 20]), 0.5, seed=1)
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.5)
    X = np.abs(np.fft.rfft(x))
    assert set(np.nonzero(X > 1e-9 * X.max())[0]) == {3, 7, 20}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("validate")
    return validate(out_dir=out, period_s=4.0, periods=2, n_lines=40)


def test_modes_agree(result):
    mj, lm = result["modes_hz"]["mujoco"], result["modes_hz"]["linear_model"]
    # suspension modes and the first two bending modes within 2 % (Euler-Bernoulli)
    for a, b in zip(mj[:4], lm[:4]):
        assert a == pytest.approx(b, rel=0.02)
    assert 2.0 < mj[0] < 6.0 and 20.0 < mj[2] < 64.0


def test_frf_matches_models_below_first_resonance(result):
    below = result["frf"]["max_rel_error_below_hz"]
    assert below["frf_vs_mujoco_linearization"] < 0.05
    assert below["frf_vs_linear_model"] < 0.05
    assert result["frf"]["peak_displacement_m"] < 1e-3
    assert result["figure"].endswith("validate_bode.png")


def test_validate_cli_prints_one_json_object(tmp_path):
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "hil.cli", "validate", "--json", "--period", "4", "--periods", "2",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert len(obj["modes_hz"]["mujoco"]) >= 4 and len(obj["modes_hz"]["linear_model"]) >= 4
    assert "frf_vs_linear_model" in obj["frf"]["max_rel_error_below_hz"]
    assert obj["feedback"]["full_plant"]["stable"] is True
    assert max(obj["feedback"]["full_plant"]["max_sensitivity_db"]) <= 6.0
    assert (tmp_path / "validate_bode.png").stat().st_size > 10_000
    assert obj["frf_file"] == str(tmp_path / "validate_frf.npz") and (tmp_path / "validate_frf.npz").is_file()
    assert "multisine experiment 2/2" in out.stderr  # progress on stderr


def test_the_measured_frf_is_saved_and_loads_as_python_control_frd(result):
    import control

    from hil.linear.validate import load_frf

    sys = load_frf(result["frf_file"])
    assert isinstance(sys, control.FrequencyResponseData)
    assert sys.ninputs == 2 and sys.noutputs == 2 and sys.dt == pytest.approx(1 / 128)
    assert sys.input_labels == ["F_y", "T_z"] and sys.output_labels == ["y", "rz"]
    f = sys.omega / (2 * np.pi)
    assert f.size == result["frf"]["n_lines"]
    assert [f.min(), f.max()] == pytest.approx(result["frf"]["f_range_hz"])
    with np.load(result["frf_file"], allow_pickle=False) as z:  # plain arrays, no pickles
        G = z["G"]
        assert G.dtype == np.complex128 and G.shape == (f.size, 2, 2)
    np.testing.assert_array_equal(np.moveaxis(sys.frdata, -1, 0), G)
    np.testing.assert_array_equal(sys.eval(sys.omega[3]), G[3])
    # the data are the emulator's plant: F_y -> y at low frequency is a compliance of order 1/(m w^2) or the spring
    assert np.all(np.abs(G[:, 0, 0]) > 0) and np.abs(G[0, 0, 0]) > 100 * np.abs(G[-1, 0, 0])


def test_save_and_load_frf_round_trip(tmp_path):
    from hil.linear.validate import MultisineFRF, load_frf, save_frf

    rng = np.random.default_rng(0)
    G = rng.normal(size=(5, 2, 2)) + 1j * rng.normal(size=(5, 2, 2))
    frf = MultisineFRF(f_hz=np.array([0.5, 1.0, 2.0, 4.0, 8.0]), G=G, peak_displacement=1e-5, periods=3)
    names = {"inputs": ("F_a", "F_b"), "outputs": ("a", "b"), "input_units": ("N", "N"), "output_units": ("m", "m")}
    p = save_frf(tmp_path / "f.npz", frf, 1 / 128, **names)
    assert load_frf(p).input_labels == ["F_a", "F_b"] and load_frf(p).output_labels == ["a", "b"]
    with pytest.raises(ValueError, match=r"frf.G must have shape \(n_f, 3, 2\) for outputs \['a', 'b', 'c'\]"):
        save_frf(tmp_path / "g.npz", frf, 1 / 128, **{**names, "outputs": ("a", "b", "c"),
                                                     "output_units": ("m",) * 3})
    sys = load_frf(p)
    np.testing.assert_array_equal(sys.omega, 2 * np.pi * frf.f_hz)
    np.testing.assert_array_equal(np.moveaxis(sys.frdata, -1, 0), G)
    np.savez(tmp_path / "bad.npz", f_hz=frf.f_hz)
    with pytest.raises(ValueError, match="lacks G"):
        load_frf(tmp_path / "bad.npz")


def test_period_coherence_is_one_for_identical_periods_and_drops_with_noise():
    from hil.linear.validate import period_coherence

    rng = np.random.default_rng(0)
    bins = np.array([3, 7, 20])
    u = np.tile(multisine(256, bins, 1.0, seed=2), (4, 1))
    y = 2.5 * np.roll(u, 5, axis=1)  # a gain and a delay: every period the same
    np.testing.assert_allclose(period_coherence(y, u, bins), 1.0, atol=1e-12)
    noisy = y + rng.normal(0, 3.0, y.shape)
    c = period_coherence(noisy, u, bins)
    assert np.all((c >= 0) & (c < 0.999))
    # closed form for one period: always 1 (Cauchy-Schwarz with equality)
    np.testing.assert_allclose(period_coherence(noisy[:1], u[:1], bins), 1.0, atol=1e-12)
