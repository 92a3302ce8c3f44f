"""Lifted norm-optimal ILC on a free signal (sdff.lifted_ilc): the O(N) two-sweep Riccati
solution against the dense least-norm minimiser, and convergence to the exact inverse."""

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.signal import lfilter

from sdff.feedback import design_pd_notch
from sdff.ilc import ConvergenceError, lifted_matrix, process_sensitivity
from sdff.lifted_ilc import LiftedILC, dense_lifted_update
from sdff.plants import rigid_body_model
from sdff.runner import DiscretePlantRunner
from sdff.learning import NormDivergence, learn

TS = 1 / 128



def run(runner, ilc, theta0, trials, **kw):
    """The learning loop as the tests drive it: stop at 10x divergence, without learning from that trial."""
    kw.setdefault("keep_trials", "first_last")
    return learn(runner, ilc, theta0, trials, stop=NormDivergence(), learn_on_stop=False, **kw).record


@pytest.fixture(scope="module")
def loop():
    Gd = rigid_body_model([0.25, 0.0035], stiffnesses=[60.0, 2.0], Ts=TS)
    fb = design_pd_notch(Gd, bandwidth_hz=5.0)
    return process_sensitivity(Gd, fb.K)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), wff=st.sampled_from([0.0, 1e-9, 1e-6]),
       wdff=st.sampled_from([1e-8, 1e-5]), coupled=st.booleans())
def test_update_matches_dense_least_norm_minimiser(loop, seed, wff, wdff, coupled):
    """Small N: every sample is in the time-varying part; the model has relative degree 1,
    so the last f sample is fixed by W_ff/W_dff alone (unchanged when W_ff = 0). W_dff > 0:
    with W_ff = W_dff = 0 the inverse of this model (ZOH zero at z = -1) is ill-posed and
    the dense reference itself loses digits; that case is tested on an invertible plant."""
    rng = np.random.default_rng(seed)
    N = 30
    if coupled:
        B = rng.normal(size=(2, 2))
        We, Wf, Wd = np.eye(2) + 0.3 * B @ B.T, wff * np.array([[1.0, 0.2], [0.2, 0.5]]), wdff * np.eye(2)
    else:
        We, Wf, Wd = np.array([1.0, 2.0]), np.array([wff, 3 * wff]), np.array([wdff, 0.5 * wdff])
    ilc = LiftedILC(loop, N, W_e=We, W_ff=Wf, W_dff=Wd)
    assert ilc.delay == 1 and ilc.reference_specific and ilc.report.reference_specific
    f, e = rng.normal(size=(N, 2)), rng.normal(size=(N, 2))
    ref = dense_lifted_update(lifted_matrix(loop, N), f, e, We, Wf, Wd)
    got = ilc.update(f, e)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-7 * np.max(np.abs(ref)))
    if wff == 0.0:
        np.testing.assert_array_equal(got[-1], f[-1])


@pytest.mark.parametrize("W", [dict(W_e=[1.0, 3.0], W_ff=[1e-7, 1e-7], W_dff=[1e-4, 2e-4]),
                               dict(W_e=1.0, W_ff=0.0, W_dff=1e-6)])
def test_stationary_bulk_matches_dense(loop, W):
    """Long enough that the Riccati gains settle: the bulk runs as LTI filters (sdff.lti)."""
    N = 260
    rng = np.random.default_rng(4)
    ilc = LiftedILC(loop, N, **W)
    assert ilc.report.stationary and ilc.report.n_time_varying < N - 100
    f, e = rng.normal(size=(N, 2)), rng.normal(size=(N, 2))
    ref = dense_lifted_update(lifted_matrix(loop, N), f, e, W["W_e"], W["W_ff"], W["W_dff"])
    np.testing.assert_allclose(ilc.update(f, e), ref, rtol=0, atol=1e-8 * np.max(np.abs(ref)))


def _two_sweep_loop(ilc, f, e):
    """The two-sweep Riccati solution written out sample by sample with the learner's gains
    (straightforward reference for the LTI fast path of LiftedILC.update)."""
    d, M, ks = ilc.delay, ilc.M, ilc._ks
    A, B, C, D, We, Wf = ilc.A, ilc.B, ilc.C, ilc.D, ilc.W_e, ilc.W_ff
    _, H_inf, K_inf = ilc._stationary
    Ks = [K_inf] * ks + list(ilc._K_tail)
    His = [np.linalg.inv(H_inf)] * ks + list(ilc._Hinv_tail)
    eps = e[d:]
    p = np.zeros(A.shape[0])
    g = np.empty((M, ilc.n_u))
    for k in range(M - 1, -1, -1):
        r_k = D.T @ We @ eps[k] - Wf @ f[k]
        g[k] = His[k] @ (r_k + B.T @ p)
        p = (A - B @ Ks[k]).T @ p + C.T @ We @ eps[k] - Ks[k].T @ r_k
    out = f.copy()
    x = np.zeros(A.shape[0])
    for k in range(M):
        dk = -Ks[k] @ x + g[k]
        out[k] += dk
        x = A @ x + B @ dk
    out[M:] += f[M:] @ ilc._tail_gain.T
    return out


@pytest.mark.parametrize("W", [dict(W_e=[1.0, 3.0], W_ff=[1e-7, 2e-7], W_dff=[1e-4, 2e-4]),
                               dict(W_e=[[1.0, 0.3], [0.3, 2.0]], W_ff=0.0, W_dff=1e-6)])
def test_fast_sweeps_match_the_sample_by_sample_recursion(loop, W):
    """N over several tiles of sdff.lti's block path (full tiles, a shorter one, the last
    N mod T samples): the stationary sweeps as LTI systems equal the per-sample recursion."""
    N = 4500
    rng = np.random.default_rng(7)
    ilc = LiftedILC(loop, N, **W)
    assert ilc.report.stationary and ilc._ks > 4000
    f, e = rng.normal(size=(N, 2)), rng.normal(size=(N, 2))
    ref = _two_sweep_loop(ilc, f, e)
    np.testing.assert_allclose(ilc.update(f, e), ref, rtol=0, atol=1e-10 * np.max(np.abs(ref)))


def _invertible_plant():
    """G(z) = 0.01 (z - 0.5) / ((z - 1)(z - 0.8)): relative degree 1, minimum phase."""
    return control.ss(control.tf([0.01, -0.005], np.polymul([1, -1], [1, -0.8]), TS))


def test_converges_to_the_exact_inverse_with_a_mismatched_model():
    G = _invertible_plant()
    K = control.ss([], [], [], [[20.0]], TS)
    N = 300
    t = np.arange(N) * TS
    r = (np.clip(t - 0.2, 0, None) ** 2 * (3 - 2 * np.clip(t - 0.2, 0, 1)))[:, None] * 1e-3
    r[t > 1.2] = r[t <= 1.2][-1]
    runner = DiscretePlantRunner(G, r, controller=K)
    model = process_sensitivity(1.25 * G, K)  # 25 % gain error in the learning model
    ilc = LiftedILC(model, N)
    res = run(runner, ilc, np.zeros((N, 1)), 14)
    assert res.reference_specific and res.as_dict()["reference_specific"] is True
    assert "theta_final" not in res.as_dict()
    # exact inverse of G: f*[k] = 100 (1 - q^-1)(1 - 0.8 q^-1)/(1 - 0.5 q^-1) r[k + 1]
    f_star = lfilter(100 * np.polymul([1, -1], [1, -0.8]), [1, -0.5], r[1:, 0])
    f = res.theta_next[:, 0]
    np.testing.assert_allclose(f[: N - 1], f_star, rtol=0, atol=1e-6 * np.max(np.abs(f_star)))
    assert f[N - 1] == 0.0  # no effect on e: unchanged
    # the error contracts by |1 - 1/1.25| = 0.2 per trial
    assert res.rms_ek[-1, 0] < 1e-8 * res.rms_ek[0, 0]


def test_one_update_on_the_exact_model_zeroes_the_error():
    G = _invertible_plant()
    K = control.ss([], [], [], [[20.0]], TS)
    N = 200
    r = np.sin(np.linspace(0, 3, N))[:, None] ** 2
    runner = DiscretePlantRunner(G, r, controller=K)
    ilc = LiftedILC(process_sensitivity(G, K), N)
    f0 = np.zeros((N, 1))
    f1 = ilc.update(f0, runner.run_trial(f0).e)
    e1 = runner.run_trial(f1).e
    np.testing.assert_allclose(e1[1:], 0.0, atol=1e-10 * np.max(np.abs(r)))


def test_bad_inputs(loop):
    with pytest.raises(ConvergenceError, match="singular"):
        LiftedILC(loop, 20, delay=0)  # D = 0: f[k] cannot act on e[k]
    ilc = LiftedILC(loop, 20, W_dff=1e-6)
    with pytest.raises(ValueError, match=r"f must have shape \(N, n_u\)=\(20, 2\); got shape \(19, 2\)"):
        ilc.update(np.zeros((19, 2)), np.zeros((20, 2)))
    with pytest.raises(ValueError, match="e must have shape"):
        ilc.update(np.zeros((20, 2)), np.zeros((20, 3)))
    with pytest.raises(ValueError, match="delay must be smaller than N"):
        LiftedILC(loop, 3, delay=3)
