"""PD + notch feedback design: bandwidth, modulus margin, stability with the full plant."""

import warnings

import control
import numpy as np
import pytest

from sdff.feedback import (
    FeedbackWarning,
    check_feedback,
    design_beam_feedback,
    design_pd_notch,
    pd_notch_siso,
)
from sdff.plants import beam_model, rigid_body_model

TS = 1 / 128


@pytest.fixture(scope="module")
def beam():
    return beam_model(TS)


@pytest.fixture(scope="module")
def design(beam):
    with warnings.catch_warnings():
        warnings.simplefilter("error", FeedbackWarning)
        return design_beam_feedback(beam)


def test_beam_design_meets_requirements(design, beam):
    assert design.K.dt == pytest.approx(TS)
    np.testing.assert_allclose(design.bandwidth_hz, [5.0, 5.0], rtol=1e-3)
    assert np.all(design.max_sensitivity_db <= 6.0)
    fp = design.full_plant
    assert fp is not None and fp.stable and fp.spectral_radius < 1
    assert np.all(fp.max_sensitivity_db <= 6.0)
    assert np.all(fp.modulus_margin >= 0.5)
    assert design.ok
    assert design.notch_hz == (35.0, 35.0)
    # diagonal controller
    Kf = np.asarray(design.K(np.exp(1j * 0.2)))
    assert abs(Kf[0, 1]) == 0 and abs(Kf[1, 0]) == 0
    d = design.as_dict()
    assert d["ok"] and len(d["bandwidth_hz"]) == 2
    assert "bandwidth" in design.summary()


def test_closed_loop_simulation_is_stable(design, beam):
    from sdff.simulate import simulate_sampled_data

    res = simulate_sampled_data(beam.G_c, TS, 512, u_ff=np.ones((512, 2)) * [1e-3, 1e-5], controller=design.K)
    # a step disturbance settles: the last second is nearly constant
    tail = res.y[-128:]
    assert np.max(np.abs(tail - tail[-1])) < 1e-3 * np.max(np.abs(res.y))


def test_crossover_matches_request_for_a_mass():
    Gd = rigid_body_model([0.5], Ts=TS)
    for fc in (2.0, 5.0, 10.0):
        d = design_pd_notch(Gd, bandwidth_hz=fc)
        L = complex(d.K(np.exp(2j * np.pi * fc * TS))) * complex(Gd(np.exp(2j * np.pi * fc * TS)))
        assert abs(L) == pytest.approx(1.0, rel=1e-9)
        assert d.bandwidth_hz[0] == pytest.approx(fc, rel=1e-3)


def test_notch_attenuates_at_its_frequency():
    fn = 35.0
    K = pd_notch_siso(1.0, 5.0, TS, notch_hz=fn, notch_depth=0.02, notch_width=0.3)
    K0 = pd_notch_siso(1.0, 5.0, TS)
    z = np.exp(2j * np.pi * fn * TS)
    ratio = abs(complex(K(z))) / abs(complex(K0(z)))
    assert ratio == pytest.approx(0.02 / 0.3, rel=1e-6)  # pre-warped: exact depth at fn


def test_requirement_miss_warns_or_raises():
    Gd = rigid_body_model([0.5], Ts=TS)
    with pytest.warns(FeedbackWarning, match="max"):
        d = design_pd_notch(Gd, bandwidth_hz=5.0, max_sensitivity_db=1.0)
    assert not d.ok
    with pytest.raises(ValueError, match="requirements"):
        design_pd_notch(Gd, bandwidth_hz=5.0, max_sensitivity_db=1.0, strict=True)


def test_check_feedback_flags_instability():
    Gd = rigid_body_model([0.5], Ts=TS)
    K = control.ss([], [], [], [[-10.0]], TS)  # positive feedback
    chk = check_feedback(K, Gd)
    assert not chk.stable and chk.spectral_radius > 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(bandwidth_hz=70.0), "bandwidth_hz must be below the Nyquist"),
        (dict(bandwidth_hz=-1.0), r"bandwidth_hz\[0\]"),
        (dict(notch_hz=100.0), "notch_hz must be below the Nyquist"),
        (dict(notch_hz=30.0, notch_depth=0.5, notch_width=0.3), "notch_depth"),
        (dict(lead_ratio=0.5), "lead_ratio must be > 1"),
        (dict(bandwidth_hz=[5.0, 5.0]), "length n_axes=1"),
    ],
)
def test_bad_design_input(kwargs, match):
    Gd = rigid_body_model([0.5], Ts=TS)
    with pytest.raises(ValueError, match=match):
        design_pd_notch(Gd, **kwargs)


def test_design_needs_discrete_model():
    with pytest.raises(ValueError, match="model must be a discrete-time"):
        design_pd_notch(rigid_body_model([0.5]))
    Gd = rigid_body_model([0.5], Ts=TS)
    K = design_pd_notch(Gd).K
    with pytest.raises(ValueError, match="controller.dt must equal"):
        check_feedback(K, Gd, Ts=0.01)
