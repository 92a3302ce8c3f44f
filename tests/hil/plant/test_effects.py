"""Realism effects of the plant core (hil.plant.effects): each one by its physical signature,
the profiles and their switches, the seeding, and the ideal profile's fast path."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import csd, welch

from hil.models.flexible_beam.beam_mjcf import IO_TICK, BeamParameters, decoupling_matrices
from hil.plant import PlantCore, SensorModel
from hil.plant.effects import EFFECT_NAMES, EXPERIMENT, NOMINAL, PAPER_NAMED, Effects, NoiseStream, profile_effects

FS = 1.0 / IO_TICK
EXACT = SensorModel(resolution=0.0)


def _run(core: PlantCore, cmds: list[tuple[list[float], int]], trial: int = 0, capacity: int | None = None) -> dict:
    core.start(trial, capacity=capacity)
    for c, n in cmds:
        core.hold(c, n)
    return core.record()


# ---------------------------------------------------------------------- delay
@pytest.mark.parametrize("d", [1, 2, 5])
def test_actuation_delay_of_n_ticks_shifts_the_response_by_n_ticks(d):
    cmds = [([0.004, 0.003, 0.0], 8), ([0.0, -0.002, 0.001], 24), ([0.003, 0.003, 0.0], 40)]
    ref = _run(PlantCore(sensor=EXACT, effects=Effects(amplifier_bandwidth_hz=0.0, kf_curvature=0.0)), cmds)
    dly = _run(PlantCore(sensor=EXACT, effects=Effects(actuation_delay_ticks=d)), cmds)
    np.testing.assert_allclose(dly["raw"][d:], ref["raw"][:-d], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(dly["raw"][:d + 1], 0.0)  # nothing moves before the first command acts
    np.testing.assert_array_equal(dly["applied"][d:-1], ref["applied"][:-1 - d])  # the set-points, d ticks later
    assert np.max(np.abs(dly["raw"] - ref["raw"])) > 1e-8  # not the same response


def test_measurement_delay_adds_to_the_sensor_delay():
    cmds = [([0.004, 0.003, 0.0], 8), ([0.0, -0.002, 0.001], 40)]
    ref = _run(PlantCore(sensor=EXACT), cmds)
    dly = _run(PlantCore(sensor=SensorModel(resolution=0.0, delay_ticks=1),
                         effects=Effects(measurement_delay_ticks=2)), cmds)
    np.testing.assert_array_equal(dly["raw"], ref["raw"])
    np.testing.assert_array_equal(dly["measured"][3:], ref["measured"][:-3])


# ---------------------------------------------------------------------- amplifier
def test_amplifier_bandwidth_shows_as_its_time_constant_in_the_step_response():
    """A first-order current loop under a slow mechanics delays the response by tau = 1/(2 pi f_bw)."""
    f_bw = 100.0  # low enough to see against the tick (tau = 1.59 ms)
    tau = 1.0 / (2 * np.pi * f_bw)
    cmds = [([0.004, 0.004, 0.0], 200)]
    ref = _run(PlantCore(sensor=EXACT), cmds)["raw"][:, 2]
    amp = _run(PlantCore(sensor=EXACT, effects=Effects(amplifier_bandwidth_hz=f_bw)), cmds)["raw"][:, 2]
    t = np.arange(ref.size) * IO_TICK
    k = t > 10 * tau
    shifted = np.interp(t[k] - tau, t, ref)
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(amp[k] - shifted)) < 0.01 * scale
    assert np.max(np.abs(amp[k] - ref[k])) > 0.05 * np.max(np.abs(amp[k] - shifted))  # the lag is visible
    # the current-loop state after the step: 1 - exp(-t / tau) of the set-point, exactly per step
    core = PlantCore(sensor=EXACT, effects=Effects(amplifier_bandwidth_hz=2000.0))
    core.start(0)
    core.hold([1e-3, 0.0, 0.0], 1)
    np.testing.assert_allclose(core._i_amp[0], 1e-3 * (1 - np.exp(-2 * np.pi * 2000.0 * IO_TICK)), rtol=1e-12)


# ---------------------------------------------------------------------- DAC
def test_dac_quantises_the_current_set_point():
    q = EXPERIMENT.dac_resolution
    core = PlantCore(sensor=EXACT, effects=Effects(dac_resolution=q))
    rec = _run(core, [([0.0123456, -0.0004321, 1e-6], 4)])
    a = rec["applied"][:-1]
    np.testing.assert_allclose(a / q, np.round(a / q), rtol=0, atol=1e-9)
    assert a[0, 2] == 0.0 and abs(a[0, 0] - 0.0123456) <= q / 2


# ---------------------------------------------------------------------- sensor noise
def test_sensor_noise_has_the_stated_spectrum():
    fx = Effects(noise_white_std=0.2e-6, noise_drift_std=0.1e-6, noise_drift_corner_hz=0.5)
    core = PlantCore(sensor=EXACT, effects=fx)
    n = 64 * 1024
    rec = _run(core, [([0.0, 0.0, 0.0], 1024)] * (n // 1024), capacity=n)
    noise = rec["measured"] - rec["raw"]
    f, P = welch(noise, fs=FS, nperseg=8192, axis=0)
    P = P.mean(axis=1)  # 5 independent sensors
    S = NoiseStream.psd(fx, f, FS)
    for lo, hi in ((0.2, 1.0), (2.0, 8.0), (50.0, 400.0)):
        band = (f >= lo) & (f <= hi)
        assert np.mean(P[band]) / np.mean(S[band]) == pytest.approx(1.0, abs=0.15), (lo, hi)
    assert np.mean(S[(f >= 0.2) & (f <= 1.0)]) > 5 * np.mean(S[(f >= 50) & (f <= 400)])  # drift is visible
    c = np.corrcoef(noise.T)
    assert np.max(np.abs(c - np.eye(5))) < 0.1  # independent per sensor


def test_noise_and_floor_are_seeded_per_trial_and_effect():
    fx = profile_effects("experiment", {"floor": True})
    a, b = PlantCore(sensor=SensorModel(seed=7), effects=fx), PlantCore(sensor=SensorModel(seed=7), effects=fx)
    a.start(3, capacity=64)
    b.start(3, capacity=64)
    np.testing.assert_array_equal(a.tape.noise, b.tape.noise)
    np.testing.assert_array_equal(a.tape.floor, b.tape.floor)
    b.start(4, capacity=64)
    assert not np.array_equal(a.tape.noise, b.tape.noise) and not np.array_equal(a.tape.floor, b.tape.floor)
    rng = np.random.default_rng([7, 3, 1])  # [seed, trial_index, effect id of the sensor noise]
    drift0 = rng.normal(0.0, fx.noise_drift_std, 5)
    white0 = fx.noise_white_std * rng.normal(0.0, 1.0, 10)[:5]
    np.testing.assert_allclose(a.tape.noise[0], white0 + drift0, rtol=1e-12)


def test_sensor_noise_is_the_stated_rms_per_sample_and_the_adc_its_one_quantiser():
    """The sensor_noise effect gives white noise of the stated RMS per 1024 Hz sample (plus the
    drift); in the experiment profile the ADC step replaces the [sensor] table's 1 um quantiser
    (the D64-NQ's ~1 um is its noise, not also a quantiser)."""
    fx = profile_effects("ideal", {"sensor_noise": True})
    assert fx.noise_white_std == NOMINAL.noise_white_std == EXPERIMENT.noise_white_std == 0.41e-6
    n = 16 * 1024
    rec = _run(PlantCore(sensor=EXACT, effects=fx), [([0.0, 0.0, 0.0], 1024)] * (n // 1024), capacity=n)
    noise = rec["measured"] - rec["raw"]
    rms = np.sqrt(np.mean(noise**2, axis=0))
    stated = np.hypot(fx.noise_white_std, fx.noise_drift_std)
    np.testing.assert_allclose(rms, stated, rtol=0.08)
    f, P = welch(noise, fs=FS, nperseg=2048, axis=0)
    hf = (f >= 50) & (f <= 450)  # the white part: 2 sigma^2 / f_s
    assert np.mean(P[hf]) == pytest.approx(2 * fx.noise_white_std**2 / FS, rel=0.05)
    assert np.mean(NoiseStream.psd(fx, f[hf], FS)) == pytest.approx(2 * 0.41e-6**2 / FS, rel=0.01)
    # the experiment profile: the sensor model's 1 um step is replaced by the ADC's 0.1 um
    q = 1e-6
    core = PlantCore(sensor=SensorModel(resolution=q), effects=profile_effects("experiment", {"sensor_noise": False}))
    assert core.sensor.resolution == EXPERIMENT.sensor_quantization == 0.1e-6
    rec_off = _run(core, [([0.002, 0.001, 0.0], 64)])
    assert core._noise_fx is None and core.tape.noise is None
    d = EXPERIMENT.measurement_delay_ticks
    step = EXPERIMENT.sensor_quantization
    np.testing.assert_array_equal(rec_off["measured"][d:], np.round(rec_off["raw"][:-d] / step) * step)
    # without the adc effect the [sensor] step stays
    keep = PlantCore(sensor=SensorModel(resolution=q), effects=profile_effects("experiment", {"adc": False}))
    assert keep.sensor.resolution == q


# ---------------------------------------------------------------------- floor
def test_floor_vibration_moves_the_beam_as_a_base_excitation_in_its_band():
    """Above the 3 Hz suspension the beam stays put: the sensed displacement follows the floor,
    |X_rel / A_floor| = 1 / omega^2; the floor acceleration's power lies in its band."""
    fx = Effects(floor_velocity_rms=10e-6, floor_band_hz=(2.0, 40.0))
    core = PlantCore(sensor=EXACT, effects=fx)
    n = 20 * 1024
    rec = _run(core, [([0.0, 0.0, 0.0], 1024)] * (n // 1024), capacity=n)
    a = core.tape.floor[:n]
    y = rec["raw"][:n, 2]  # s3, next to the suspension centre: translation
    f, Paa = welch(a, fs=FS, nperseg=4096)
    _, Pya = csd(a, y, fs=FS, nperseg=4096)
    band = (f >= 12) & (f <= 25)
    H = np.abs(Pya[band] / Paa[band]) * (2 * np.pi * f[band]) ** 2
    assert np.median(H) == pytest.approx(1.0, abs=0.15)
    S = core._floor.psd(f)  # the stated spectrum: one-third-octave bands 2-40 Hz
    for lo, hi in ((3.0, 10.0), (10.0, 30.0)):
        b = (f >= lo) & (f <= hi)
        assert np.mean(Paa[b]) / np.mean(S[b]) == pytest.approx(1.0, abs=0.2), (lo, hi)
    assert Paa[(f >= 1) & (f <= 100)].sum() / Paa.sum() > 0.95
    assert np.mean(Paa[(f > 150) & (f < 400)]) < 1e-3 * np.mean(Paa[(f >= 5) & (f <= 20)])
    v2 = np.trapezoid(Paa[f > 0.5] / (2 * np.pi * f[f > 0.5]) ** 2, f[f > 0.5])
    # 10 um/s in each of the 14 one-third-octave bands from 2 to 40 Hz: about sqrt(14) x 10 um/s broadband
    assert np.sqrt(v2) == pytest.approx(np.sqrt(14) * 10e-6, rel=0.3)


def test_the_floor_bands_are_the_iec_one_third_octave_bands_of_its_range():
    from hil.plant.effects import third_octave_bands

    fc, edges = third_octave_bands((2.0, 40.0))
    nominal = [2, 2.5, 3.15, 4, 5, 6.3, 8, 10, 12.5, 16, 20, 25, 31.5, 40]
    np.testing.assert_allclose(fc, nominal, rtol=0.02)  # IEC 61260's nominal centres
    np.testing.assert_allclose(edges[:, 1] / edges[:, 0], 10 ** 0.1)  # one third of an octave (base 10)
    np.testing.assert_allclose(edges[1:, 0], edges[:-1, 1])  # contiguous
    np.testing.assert_allclose(np.sqrt(edges[:, 0] * edges[:, 1]), fc)


@pytest.mark.parametrize("fs", [FS, 8000.0])
@pytest.mark.parametrize("level", [3.12e-6, 12.5e-6, 50e-6])  # VC-E, VC-C, VC-A
def test_the_stated_floor_spectrum_is_at_the_level_in_every_one_third_octave_band(fs, level):
    """The vibration criteria are one-third-octave band limits: the floor's stated velocity spectrum
    has the level's RMS in each band of 2-40 Hz (by its gains, to the integration's accuracy), so
    its broadband RMS is about sqrt(14) x the level, and falls off outside the range."""
    from hil.plant.effects import FloorStream, third_octave_bands

    st = FloorStream(Effects(floor_velocity_rms=level), np.random.default_rng(0), fs)
    _, edges = third_octave_bands((2.0, 40.0))
    f = np.geomspace(0.05, fs / 2, 400_000)
    S_v = st.psd(f) / (2 * np.pi * f) ** 2
    for lo, hi in edges:  # an independent integration of the stated PSD, per band
        b = (f >= lo) & (f <= hi)
        assert np.sqrt(np.trapezoid(S_v[b], f[b])) == pytest.approx(level, rel=2e-3), (lo, hi)
    assert np.sqrt(np.trapezoid(S_v, f)) == pytest.approx(np.sqrt(14) * level, rel=0.05)
    out = st.band_velocity_rms([[1.0, 1.26], [63.0, 79.4]])  # one band further out on each side
    assert (out < 0.2 * level).all()


def test_a_synthesised_floor_has_the_criterion_in_every_band():
    """The drawn stream (10 min at 1024 Hz), measured as an analyser would: its velocity's Welch
    spectrum integrated over each one-third-octave band gives the VC-C level within the
    statistical spread of the estimate (the lowest band holds ~7 of its bins, averaged over
    ~75 segments: ~5 % in RMS)."""
    from hil.plant.effects import RANGES, FloorStream, third_octave_bands

    vc_c = next(r.nominal for r in RANGES if r.key == "floor_velocity_rms")
    assert vc_c == 12.5e-6 and EXPERIMENT.floor_velocity_rms == 0.0  # not named by the paper: off
    st = FloorStream(profile_effects("ideal", {"floor": True}), np.random.default_rng(7), FS)
    a = st.draw(600 * 1024)
    f, Paa = welch(a, fs=FS, nperseg=16384)
    k = f > 0
    f, S_v = f[k], Paa[k] / (2 * np.pi * f[k]) ** 2
    _, edges = third_octave_bands((2.0, 40.0))
    band = [np.sqrt(np.trapezoid(S_v[(f >= lo) & (f <= hi)], f[(f >= lo) & (f <= hi)])) for lo, hi in edges]
    np.testing.assert_allclose(band, vc_c, rtol=0.15)
    assert np.median(np.abs(np.array(band) / vc_c - 1)) < 0.06


def test_switching_the_floor_off_leaves_the_beam_at_rest_at_zero_command():
    """Every other effect of the experiment profile on: with the floor off nothing moves the beam
    at zero current; with it on, the beam moves by the floor motion (1.9 um RMS in band), amplified
    near the lightly damped 3 Hz suspension mode (open loop: no feedback here)."""
    n = 4 * 1024
    cmds = [([0.0, 0.0, 0.0], 1024)] * (n // 1024)
    off = PlantCore(sensor=EXACT, effects=profile_effects("experiment", {"floor": False}))
    rec = _run(off, cmds, capacity=n)
    assert off.tape.floor is None
    np.testing.assert_array_equal(rec["raw"], 0.0)
    on = PlantCore(sensor=EXACT, effects=profile_effects("experiment", {"floor_velocity_rms": 50e-6}))
    y = _run(on, cmds, capacity=n)["raw"][1024:, 2]  # after the first second
    assert 0.5e-6 < np.std(y) < 40e-6


# ---------------------------------------------------------------------- force constant, mismatch
def test_force_constant_varies_with_the_coil_position_as_stated():
    c = 1.0e5  # large, to see it well within the stroke
    core = PlantCore(sensor=EXACT, effects=Effects(kf_curvature=c))
    core.start(0)
    i = [0.005, 0.005, 0.0]
    for _ in range(60):
        core.hold(i, 8)
    d = core.data
    x = np.array(d.actuator_length)
    assert core.fault is None and np.max(np.abs(x[:2])) > 3e-4
    factor = np.array(d.ctrl[:2]) / (4.0 * np.array(i[:2]))  # the force MuJoCo applies, N per k_f0 i
    # x of the last step's start, one physics step (0.24 ms) before the state read here: 5e-4 covers that
    np.testing.assert_allclose(factor, 1.0 - c * x[:2] ** 2, rtol=0, atol=5e-4)
    assert np.all(1.0 - factor > 0.05)  # a clear drop at this position


def test_mismatch_shows_as_a_gain_error_per_coil():
    g = (1.02, 0.985, 1.01)
    for j in range(3):
        cmd = [0.0, 0.0, 0.0]
        cmd[j] = 0.004
        ref = _run(PlantCore(sensor=EXACT), [(cmd, 64)])["raw"]
        mis = _run(PlantCore(sensor=EXACT, effects=Effects(kf_gain=g)), [(cmd, 64)])["raw"]
        k = np.abs(ref) > 1e-7
        np.testing.assert_allclose(mis[k] / ref[k], g[j], rtol=1e-5)


# ---------------------------------------------------------------------- coupling
def test_coupling_masses_put_a_bending_mode_peak_into_the_y_to_rz_frf():
    from hil.linear.mujoco_model import mujoco_frf

    p = BeamParameters()
    T_u, T_y = decoupling_matrices(p)
    f = np.linspace(2.0, 80.0, 400)

    def g21(fx):
        core = PlantCore(effects=fx)
        H = mujoco_frf(core.model, f, kind="continuous")[:, [0, 4], :][:, :, [0, 1]]
        return np.abs(np.einsum("ij,fjk,kl->fil", T_y, H, T_u)[:, 1, 0]), core

    base, c0 = g21(Effects())
    fx = Effects(added_masses=EXPERIMENT.added_masses)
    mass, c1 = g21(fx)
    hi = f > 20
    f_peak = f[hi][np.argmax(mass[hi])]
    assert 30.0 < f_peak < 45.0  # the first bending mode
    assert mass[hi].max() > 3.0 * base[hi].max()
    assert mass[0] == pytest.approx(base[0], rel=0.1)  # the static (rigid-body) coupling barely moves
    assert c1.model.body_subtreemass[1] == pytest.approx(c0.model.body_subtreemass[1] + 0.012, abs=1e-12)


# ---------------------------------------------------------------------- profiles
def test_profiles_and_switches():
    assert profile_effects("ideal") == Effects()
    assert not any(Effects().enabled().values())
    assert all(NOMINAL.enabled().values()) and tuple(NOMINAL.enabled()) == EFFECT_NAMES
    # the experiment profile: exactly the effects the paper names
    assert {k for k, v in EXPERIMENT.enabled().items() if v} == set(PAPER_NAMED)
    assert not EXPERIMENT.enabled()["floor"] and not EXPERIMENT.enabled()["force_constant"]
    off = profile_effects("experiment", {"delay": False})
    assert not off.enabled()["delay"] and sum(off.enabled().values()) == len(PAPER_NAMED) - 1
    fl = profile_effects("experiment", {"floor": True})
    assert fl.floor_velocity_rms == NOMINAL.floor_velocity_rms == 12.5e-6
    on = profile_effects("ideal", {"delay": True})
    assert on.actuation_delay_ticks == 1 and on.measurement_delay_ticks == 1 and on.kf_curvature == 0
    with pytest.raises(ValueError, match="profile must be one of"):
        profile_effects("lab")
    with pytest.raises(ValueError, match="effect names must be in"):
        profile_effects("ideal", {"wind": True})


def test_the_ideal_profile_keeps_the_fast_path_and_the_same_results():
    a, b = PlantCore(), PlantCore(effects=profile_effects("ideal"))
    assert a._fx is None and b._fx is None and b._noise_fx is None
    cmds = [([0.01, 0.02, 0.0], 8)] * 30
    ra, rb = _run(a, cmds), _run(b, cmds)
    for k in ra:
        np.testing.assert_array_equal(ra[k], rb[k])


def test_scenario_profile_and_effects_are_validated():
    from hil.campaign.scenario import ScenarioError, validate_scenario

    sc = validate_scenario({"profile": "experiment", "effects": {"floor": False}})
    assert sc["profile"] == "experiment" and sc["effects"] == {"floor": False}
    assert validate_scenario({})["profile"] == "ideal"
    with pytest.raises(ScenarioError, match="profile must be one of"):
        validate_scenario({"profile": "rig"})
    with pytest.raises(ScenarioError, match="unknown scenario key 'effects.wind'"):
        validate_scenario({"effects": {"wind": True}})
    with pytest.raises(ScenarioError, match="effects.floor must be true or false"):
        validate_scenario({"effects": {"floor": 1}})


# ---------------------------------------------------------------------- ranges and overrides
def test_every_effect_has_a_sourced_range_around_its_nominal():
    from hil.plant.effects import OVERRIDES, RANGES, range_table

    assert {r.effect for r in RANGES} == set(EFFECT_NAMES)
    for r in RANGES:
        lo, nom, hi = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (r.low, r.nominal, r.high))
        assert np.all(lo <= nom) and np.all(nom <= hi), r.key
        assert len(r.source) > 20 and r.unit, r.key
        # NOMINAL carries the nominal value, an override sets the value
        assert profile_effects("ideal", {r.key: r.nominal}) == dataclasses_replace_nominal(r)
    assert set(OVERRIDES) == {r.key for r in RANGES}
    rows = range_table()
    assert [x["named_by_paper"] for x in rows] == [r.effect in PAPER_NAMED for r in RANGES]
    # effects the paper does not name say so in their source
    assert all("not named by the paper" in r.source for r in RANGES if r.effect not in PAPER_NAMED)


def dataclasses_replace_nominal(r):
    """Effects() with the NOMINAL fields of range ``r``'s key only."""
    import dataclasses

    from hil.plant.effects import _field_values

    return dataclasses.replace(Effects(), **{f: getattr(NOMINAL, f) for f in _field_values(r.key, r.nominal)})


def test_overrides_set_one_value_and_are_checked():
    fx = profile_effects("experiment", {"amplifier_bandwidth_hz": 1500.0, "coupling_masses": [0.002, 0.01],
                                        "kf_gain": [0.95, 1.0, 1.05], "actuation_delay_ticks": 2})
    assert fx.amplifier_bandwidth_hz == 1500.0 and fx.actuation_delay_ticks == 2
    assert fx.added_masses == ((0.002, 0.24), (0.01, -0.12)) and fx.kf_gain == (0.95, 1.0, 1.05)
    assert fx.noise_white_std == EXPERIMENT.noise_white_std  # the rest of the profile stays
    # a value after a switch: the switch turns the effect off, the value then sets it
    assert profile_effects("experiment", {"floor": False, "floor_velocity_rms": 3e-6}).floor_velocity_rms == 3e-6
    with pytest.raises(ValueError, match="noise_white_std"):
        profile_effects("ideal", {"noise_white_std": -1e-6})
    with pytest.raises(ValueError, match="must be a number"):
        profile_effects("ideal", {"dac_resolution": True})
    with pytest.raises(ValueError, match="coupling_masses must be 2 masses"):
        profile_effects("ideal", {"coupling_masses": [0.001]})


def test_scenario_effect_values_are_validated_before_running():
    from hil.campaign.scenario import ScenarioError, validate_scenario

    sc = validate_scenario({"profile": "experiment", "effects": {"amplifier_bandwidth_hz": 1500.0, "floor": True}})
    assert sc["effects"] == {"amplifier_bandwidth_hz": 1500.0, "floor": True}
    with pytest.raises(ScenarioError, match=r"effects.noise_white_std must be a finite number.*got"):
        validate_scenario({"effects": {"noise_white_std": "1um"}})
    with pytest.raises(ScenarioError, match=r"kf_gain must hold one factor per actuator of machine 'flexible_beam' \(3"):
        validate_scenario({"effects": {"kf_gain": [1.0, 1.0]}})
    with pytest.raises(ScenarioError, match="effects.delay must be true or false"):
        validate_scenario({"effects": {"delay": 2}})


def test_the_floor_stream_drawn_in_pieces_equals_one_draw():
    """A trial's tape draws the floor per block (and again at a roll-over): the pieces are one stream."""
    from hil.plant.effects import FloorStream

    fx = Effects(floor_velocity_rms=12.5e-6)
    a, b = (FloorStream(fx, np.random.default_rng(3), FS) for _ in range(2))
    np.testing.assert_array_equal(np.concatenate([a.draw(700), a.draw(1), a.draw(3000)]), b.draw(3701))
