"""Norm-optimal ILC with basis functions (39)-(52): O(N) vs dense, convergence checks,
learning of physical (incl. interaction) parameters, the learning loop and runners."""


import math

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sdff.differentiators import make_differentiator
from sdff.feedback import design_pd_notch
from sdff.ilc import (
    ConvergenceError,
    ConvergenceWarning,
    NormOptimalILC,
    dense_convergence,
    dense_learning_matrices,
    lifted_matrix,
    lifted_weight,
    process_sensitivity,
    simulate_columns,
)
from sdff.plants import rigid_body_model
from sdff.runner import DiscretePlantRunner, LinearPlantRunner, PlantRunner, TrialResult
from sdff.structure import FeedforwardStructure, stack_basis
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point
from sdff.learning import NormDivergence, learn

TS = 1 / 128
M_TRUE = np.array([[0.2, 1.6e-3], [1.6e-3, 4.2e-3]])
C_TRUE = np.array([[0.3, 1e-3], [1e-3, 6e-3]])
K_TRUE = np.array([[70.0, 0.05], [0.05, 2.5]])



def run(runner, ilc, theta0, trials, **kw):
    """The learning loop as the tests drive it: stop at 10x divergence, without learning from that trial."""
    kw.setdefault("keep_trials", "first_last")
    return learn(runner, ilc, theta0, trials, stop=NormDivergence(), learn_on_stop=False, **kw).record


@pytest.fixture(scope="module")
def loop():
    """Diagonal rigid-body model (wrong masses and stiffness) with a PD controller."""
    Gd = rigid_body_model([0.25, 0.0035], stiffnesses=[60.0, 2.0], Ts=TS)
    fb = design_pd_notch(Gd, bandwidth_hz=5.0)
    return Gd, fb.K, process_sensitivity(Gd, fb.K)


@pytest.fixture(scope="module")
def reference():
    ry = plan_point_to_point(1e-3, 4, v_max=1.5e-3, a_max=1e-2, j_max=0.1, s_max=2.0, t_start=0.1)
    rz = plan_point_to_point(-2e-3, 3, v_max=5e-3, a_max=4e-2, j_max=0.8, t_start=0.3)
    return Reference([ry, rz])


def _central_difference_plant(M, C, K):
    """Discrete plant whose inverse is exactly M xi_bd^2 + C xi_bd + K (backward
    differentiator (6) with phase compensation = central differences)."""
    A2 = M / TS**2 + C / (2 * TS)
    A1 = -2 * M / TS**2 + K
    A0 = M / TS**2 - C / (2 * TS)
    A2i = np.linalg.inv(A2)
    n = M.shape[0]
    A = np.block([[-A2i @ A1, -A2i @ A0], [np.eye(n), np.zeros((n, n))]])
    B = np.vstack([A2i, np.zeros((n, n))])
    Cm = np.hstack([np.eye(n), np.zeros((n, n))])
    return control.ss(A, B, Cm, np.zeros((n, n)), TS)


# --- O(N) building blocks against the dense lifted reference -------------------------


@pytest.mark.parametrize("method", ["block", "modal", "loop", "auto"])
def test_simulate_columns_matches_lifted_matrix(loop, method):
    SG = loop[2]
    rng = np.random.default_rng(1)
    N = 50
    U = rng.normal(size=(N, 2, 3))
    Y = simulate_columns(SG, U, method=method)
    Yd = (lifted_matrix(SG, N) @ U.reshape(N * 2, 3)).reshape(N, 2, 3)
    np.testing.assert_allclose(Y, Yd, rtol=1e-9, atol=1e-9 * np.max(np.abs(Yd)))


@pytest.mark.parametrize("which", ["identical_axes", "coupled"])
def test_simulate_columns_repeated_eigenvalues_and_coupling(which):
    if which == "identical_axes":  # two identical loops: repeated eigenvalues
        Gd = rigid_body_model([1.0, 1.0], Ts=TS)
        sys = process_sensitivity(Gd, design_pd_notch(Gd, bandwidth_hz=5.0, notch_hz=30.0).K)
    else:  # a fully coupled plant in closed loop
        Gd = rigid_body_model([0.2, 0.004], Ts=TS)
        sys = process_sensitivity(_central_difference_plant(M_TRUE, C_TRUE, K_TRUE),
                                  design_pd_notch(Gd, bandwidth_hz=5.0).K)
    U = np.random.default_rng(8).normal(size=(60, 2, 3))
    Yd = (lifted_matrix(sys, 60) @ U.reshape(120, 3)).reshape(60, 2, 3)
    for method in ("auto", "block", "modal", "loop"):
        np.testing.assert_allclose(simulate_columns(sys, U, method=method), Yd, rtol=1e-9,
                                   atol=1e-9 * np.max(np.abs(Yd)))


def test_simulate_columns_defective_A_falls_back():
    G = rigid_body_model([2.0], Ts=TS)  # open-loop double integrator: Jordan block at z = 1
    U = np.random.default_rng(2).normal(size=(40, 1, 2))
    Yd = (lifted_matrix(G, 40) @ U.reshape(40, 2)).reshape(40, 1, 2)
    np.testing.assert_allclose(simulate_columns(G, U), Yd, rtol=1e-9, atol=1e-12)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), wff=st.floats(0.0, 2.0), wdff=st.floats(0.0, 2.0),
       per_axis=st.booleans())
def test_on_update_matches_dense_reference(loop, seed, wff, wdff, per_axis):
    SG = loop[2]
    rng = np.random.default_rng(seed)
    N, n_th = 40, 5
    Psi = rng.normal(size=(N, 2, n_th))
    if per_axis:
        We, Wf, Wd = np.array([1.0, 3.0]), np.array([wff, 0.5 * wff]), np.array([wdff, 2 * wdff])
    else:
        B = rng.normal(size=(2, 2))
        We, Wf, Wd = np.eye(2) + B @ B.T, wff * np.eye(2), wdff * np.array([[1.0, 0.3], [0.3, 0.5]])
    ilc = NormOptimalILC(Psi, SG, W_e=We, W_ff=Wf, W_dff=Wd)
    T = lifted_matrix(SG, N)
    lw = [lifted_weight(W, 2, N) for W in (We, Wf, Wd)]
    Q, L = dense_learning_matrices(T, stack_basis(Psi), *lw)
    e = rng.normal(size=(N, 2))
    theta = rng.normal(size=n_th)
    np.testing.assert_allclose(ilc.Q, Q, rtol=1e-9, atol=1e-9 * np.max(np.abs(Q)))
    Le = L @ e.reshape(-1)
    np.testing.assert_allclose(ilc.learning_gain(e), Le, rtol=1e-9, atol=1e-9 * np.max(np.abs(Le)))
    np.testing.assert_allclose(ilc.update(theta, e), Q @ theta + Le, rtol=1e-9,
                               atol=1e-9 * np.max(np.abs(Q @ theta + Le)))
    np.testing.assert_allclose(ilc.L_dense(), L, rtol=1e-9, atol=1e-9 * np.max(np.abs(L)))
    dc = dense_convergence(T, stack_basis(Psi), *lw)
    assert ilc.report.sigma_48 == pytest.approx(dc["sigma_48"], rel=1e-7, abs=1e-12)
    assert ilc.report.sigma_48_theta == pytest.approx(dc["sigma_48_theta"], rel=1e-7, abs=1e-12)
    assert ilc.report.sigma_51 == pytest.approx(dc["sigma_51"], rel=1e-7, abs=1e-12)
    assert ilc.report.min_eig_52 == pytest.approx(dc["min_eig_52"], rel=1e-7)
    # PSD weights: every condition holds
    assert ilc.report.ok


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_one_step_convergence_on_the_model(loop, seed):
    """W_ff = W_dff = 0 and data from the model itself: Q = I, L SG Psi = I, so theta
    jumps in one update to the minimiser of ||e||, eq. (47)."""
    SG = loop[2]
    rng = np.random.default_rng(seed)
    N = 30
    Psi = rng.normal(size=(N, 2, 4))
    ilc = NormOptimalILC(Psi, SG)
    np.testing.assert_allclose(ilc.Q, np.eye(4), atol=1e-12)
    assert ilc.report.sigma_48 < 1e-9
    th_star, th0 = rng.normal(size=4), rng.normal(size=4)
    e0 = ilc.response @ (th_star - th0)  # e = S r - SG Psi theta with S r = SG Psi theta*
    np.testing.assert_allclose(ilc.update(th0, e0), th_star, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(ilc.predicted_error(e0, th_star, th0), 0.0, atol=1e-12 * np.max(np.abs(e0)))


# --- convergence checks ------------------------------------------------------------


def test_negative_dff_weight_violates_48(loop):
    SG = loop[2]
    rng = np.random.default_rng(3)
    N = 30
    Psi = rng.normal(size=(N, 2, 1))
    a = NormOptimalILC(Psi, SG).R[0, 0]  # Psi^T SG^T SG Psi
    p = float(np.sum(Psi**2))
    w = -0.7 * a / p  # R = 0.3 a > 0, but (48): |-0.7 / 0.3| > 1
    with pytest.raises(ConvergenceError, match=r"\(48\) violated: sigma_max\(Q - L SG Psi\) = 2.33"):
        NormOptimalILC(Psi, SG, W_dff=w)
    with pytest.warns(ConvergenceWarning, match="W_dff must be positive semi-definite"):
        ilc = NormOptimalILC(Psi, SG, W_dff=w, on_violation="warn")
    r = ilc.report
    assert not r.ok_48 and r.sigma_48 == pytest.approx(7 / 3, rel=1e-9)
    assert r.ok_52 and not r.weights_ok and not r.ok
    assert r.as_dict()["ok_48"] is False


def test_singular_basis_violates_52_and_uses_least_norm(loop):
    SG = loop[2]
    rng = np.random.default_rng(4)
    col = rng.normal(size=(30, 2, 1))
    Psi = np.concatenate([col, 2 * col], axis=2)  # collinear columns
    with pytest.raises(ConvergenceError, match=r"\(52\)"):
        NormOptimalILC(Psi, SG)
    with pytest.warns(ConvergenceWarning):
        ilc = NormOptimalILC(Psi, SG, on_violation="warn")
    assert not ilc.report.ok_52 and ilc.report.rank == 1
    e = rng.normal(size=(30, 2))
    g = ilc.learning_gain(e)
    assert np.all(np.isfinite(g))
    # least-norm in the unit-free normalised coordinates (columns scaled to equal norm):
    # both columns get the same normalised share, theta_1 * |col| = theta_2 * |2 col|
    assert g[0] == pytest.approx(2 * g[1], rel=1e-9)
    # and it is a least-squares minimiser: same fit as the single-column problem
    ilc1 = NormOptimalILC(col, SG)
    np.testing.assert_allclose(ilc.Psi @ g, ilc1.Psi @ ilc1.learning_gain(e), rtol=1e-9)


def test_zero_rz_reference_freezes_its_columns(loop):
    """Full structure with r_Rz = 0: theta_12, theta_22 have zero basis columns; they are
    frozen (the paper keeps them 0), reported, and the rest is learned -- no crash."""
    ry = plan_point_to_point(1e-3, 4, v_max=1.5e-3, a_max=1e-2, j_max=0.1, s_max=2.0, t_start=0.1)
    s = FeedforwardStructure.full()
    Psi = s.basis(Reference([ry, ZeroTrajectory()]), make_differentiator("multirate", TS), 160)
    ilc = NormOptimalILC(Psi, loop[2], names=s.names)
    r = ilc.report
    frozen = ("p12", "v12", "a12", "s12", "p22", "v22", "a22", "s22")
    assert r.inactive == frozen and r.n_active == 8
    assert r.min_eig_52_all == 0.0 and r.ok_52 and r.ok
    assert "identically zero" in " ".join(r.messages)
    theta = np.arange(16.0)
    new = ilc.update(theta, np.random.default_rng(5).normal(size=(160, 2)))
    for name in frozen:
        assert new[s.index(name)] == theta[s.index(name)]


# --- learning physical parameters ------------------------------------------------------


def test_learns_physical_values_exactly_representable_plant(loop, reference):
    """Discrete plant whose inverse is in the span of the backward-differentiator basis:
    learning with a wrong diagonal model converges to the true M, C, K, including the
    interaction (off-diagonal) terms."""
    Gd, K, SG = loop
    N = 192
    s = FeedforwardStructure.full(orders=(0, 1, 2))
    Psi = s.basis(reference, make_differentiator("backward", TS), N)
    runner = DiscretePlantRunner(_central_difference_plant(M_TRUE, C_TRUE, K_TRUE),
                                 reference.derivative(np.arange(N) * TS), controller=K)
    ilc = NormOptimalILC(Psi, SG, names=s.names)
    assert ilc.report.ok
    th_true = s.theta(matrices={0: K_TRUE, 1: C_TRUE, 2: M_TRUE})
    assert np.max(np.abs(runner.run_trial(ilc.feedforward(th_true)).e)) < 1e-15
    res = run(runner, ilc, np.zeros(s.n_theta), 25, axis_names=("y", "rz"))
    assert not res.stopped_early
    np.testing.assert_allclose(res.theta_next, th_true, rtol=1e-8)
    assert res.rms_ek[-1, 0] < 1e-10 * res.rms_ek[0, 0]
    assert np.all(np.isnan(res.rms_et))  # no fine grid from a discrete runner


def test_learns_coupled_mass_with_multirate_and_sampled_data(loop, reference):
    """Continuous coupled double integrator in the sampled-data loop: the multirate ZOH
    acceleration basis is exact at every 2nd sample, and the diagonal learning model finds
    the full mass matrix (the interaction terms a12, a21 = m d) to 1e-3."""
    N = 256
    Gd = rigid_body_model([0.16, 0.0052], Ts=TS)
    K = design_pd_notch(Gd, bandwidth_hz=5.0).K
    Minv = np.linalg.inv(M_TRUE)
    Gc = control.ss(np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]]),
                    np.vstack([np.zeros((2, 2)), Minv]), np.hstack([np.eye(2), np.zeros((2, 2))]),
                    np.zeros((2, 2)))
    s = FeedforwardStructure.full(orders=(2,))
    Psi = s.basis(reference, make_differentiator("multirate", TS), N)
    ilc = NormOptimalILC.from_loop(Psi, Gd, K, names=s.names)
    runner = LinearPlantRunner(Gc, TS, N, reference=reference, controller=K, fine=8)
    res = run(runner, ilc, np.zeros(4), 8)
    np.testing.assert_allclose(res.theta_next, s.theta(matrices={2: M_TRUE}), rtol=1e-3)
    # e(t) ~ e[k]: no intersample ripple with the multirate basis
    assert res.rms_et[-1, 0] < 5 * res.rms_ek[-1, 0]
    assert res.rms_ek[-1, 0] < 1e-5 * res.rms_ek[0, 0]


# --- the learning loop -------------------------------------------------------------------


class _ModelRunner:
    """e = e_star - J_true theta: a linear 'machine' defined by its response matrix."""

    def __init__(self, J_true, theta_star, abort_at=None):
        self.Ts, self.n_samples = TS, J_true.shape[0]
        self.J, self.th = J_true, theta_star
        self.calls = 0
        self.abort_at = abort_at
        self.Psi = None

    def run_trial(self, u_ff):
        j = self.calls
        self.calls += 1
        theta = np.linalg.lstsq(self.Psi.reshape(-1, self.Psi.shape[2]), u_ff.reshape(-1), rcond=None)[0]
        e = self.J @ (self.th - theta)
        if self.abort_at is not None and j == self.abort_at:
            return TrialResult(e=np.full_like(e, np.nan), u_ff=u_ff, aborted=True, abort_reason="safety: |y| > 1 mm")
        return TrialResult(e=e, u_ff=u_ff)


def _model_setup(loop, sign=1.0, abort_at=None):
    rng = np.random.default_rng(6)
    N = 30
    Psi = rng.normal(size=(N, 2, 3))
    ilc = NormOptimalILC(Psi, loop[2])
    runner = _ModelRunner(sign * ilc.response, rng.normal(size=3), abort_at=abort_at)
    runner.Psi = Psi
    assert isinstance(runner, PlantRunner)
    return ilc, runner


def test_learn_stops_on_abort_without_learning(loop):
    ilc, runner = _model_setup(loop, sign=0.5, abort_at=2)
    res = run(runner, ilc, np.zeros(3), 10, keep_trials="all")
    assert res.stopped_early and "trial 2 aborted: safety" in res.stop_reason
    assert res.n_trials == 3 and list(res.aborted) == [False, False, True]
    np.testing.assert_array_equal(res.theta_next, res.thetas[2])  # nothing learned from trial 2
    assert np.all(np.isnan(res.rms_ek[2]))
    d = res.as_dict()
    assert d["trials"][2]["aborted"] is True and d["trials"][2]["rms_ek"]["e0"] is None
    assert d["convergence"]["stopped_early"] is True


def test_learn_stops_on_divergence(loop):
    ilc, runner = _model_setup(loop, sign=-1.0)  # the machine responds with the opposite sign
    res = run(runner, ilc, np.zeros(3), 20)
    assert res.stopped_early and res.stop_reason.startswith("diverged")
    assert res.n_trials < 20


def test_learn_converges_on_mismatched_gain(loop):
    ilc, runner = _model_setup(loop, sign=0.6)
    res = run(runner, ilc, np.zeros(3), 40, keep_trials="none")
    np.testing.assert_allclose(res.theta_next, runner.th, rtol=1e-9)
    assert np.all(np.diff(res.rms_ek[:, 0]) <= 1e-15)  # monotonic
    assert res.trials == []


# --- bad input -----------------------------------------------------------------------------


def test_bad_inputs(loop):
    SG = loop[2]
    Psi = np.random.default_rng(7).normal(size=(10, 2, 3))
    with pytest.raises(ValueError, match="Psi must have shape"):
        NormOptimalILC(Psi[:, 0], SG)
    with pytest.raises(ValueError, match="model must be discrete-time"):
        NormOptimalILC(Psi, rigid_body_model([1.0, 1.0]))
    with pytest.raises(ValueError, match="model must have n_u=2"):
        NormOptimalILC(Psi, rigid_body_model([1.0], Ts=TS))
    with pytest.raises(ValueError, match="W_e as a per-axis vector must have length 2"):
        NormOptimalILC(Psi, SG, W_e=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="W_ff must be symmetric"):
        NormOptimalILC(Psi, SG, W_ff=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match="W_e must be finite"):
        NormOptimalILC(Psi, SG, W_e=float("nan"))
    with pytest.raises(ConvergenceError, match="W_e must be positive definite"):
        NormOptimalILC(Psi, SG, W_e=0.0)
    with pytest.raises(ValueError, match="on_violation must be"):
        NormOptimalILC(Psi, SG, on_violation="maybe")
    ilc = NormOptimalILC(Psi, SG)
    with pytest.raises(ValueError, match=r"e must have shape \(N, n_y\)=\(10, 2\)"):
        ilc.learning_gain(np.zeros((9, 2)))
    with pytest.raises(ValueError, match="theta must have length n_theta=3"):
        ilc.update(np.zeros(2), np.zeros((10, 2)))
    with pytest.raises(TypeError, match="PlantRunner protocol"):
        run(object(), ilc, np.zeros(3), 2)
    runner = _ModelRunner(ilc.response, np.zeros(3))
    runner.n_samples = 11
    with pytest.raises(ValueError, match="runner.n_samples must equal"):
        run(runner, ilc, np.zeros(3), 2)
    with pytest.raises(ValueError, match="trials must be an integer >= 1"):
        run(runner, ilc, np.zeros(3), 0)
    with pytest.raises(ValueError, match="e must be finite for a trial that was not aborted"):
        TrialResult(e=np.full((3, 1), np.nan), u_ff=np.zeros((3, 1)))
    with pytest.raises(ValueError, match="K must have the same dt"):
        process_sensitivity(rigid_body_model([1.0], Ts=TS), control.ss([], [], [], [[1.0]], 0.01))


def test_linear_runner_checks_u_ff(reference):
    G = rigid_body_model([0.2, 0.004])
    r = LinearPlantRunner(G, TS, 20, reference=reference)
    with pytest.raises(ValueError, match=r"u_ff must have shape \(n_samples, n_u\)=\(20, 2\)"):
        r.run_trial(np.zeros((20, 3)))
    tr = r.run_trial(np.zeros((20, 2)))
    assert tr.e.shape == (20, 2) and tr.e_fine.shape == (160, 2) and not tr.aborted


def test_run_ilc_is_a_deprecated_alias_of_learn(loop):
    import sdff.ilc

    ilc, runner = _model_setup(loop, sign=0.6)
    with pytest.deprecated_call(match="use sdff.learning.learn"):
        old = sdff.ilc.run_ilc(runner, ilc, np.zeros(3), 5)
    new = run(runner, ilc, np.zeros(3), 5)
    np.testing.assert_array_equal(old.thetas, new.thetas)
    np.testing.assert_array_equal(old.rms_ek, new.rms_ek)
    assert old.kept_indices == new.kept_indices == [0, 4]


@pytest.mark.parametrize("name", ["basis", "lifted", "rational"])
def test_every_registered_learner_implements_the_protocol(name):
    from sdff.learning import Learner, LearningProblem, check_learner
    from sdff.registry import LEARNERS

    Ts = 1 / 128
    G_d = rigid_body_model([1.0], Ts=Ts)
    K = control.ss([], [], [], [[2.0]], Ts)
    N = 64
    ref = plan_point_to_point(1e-3, 2, t_start=0.05, v_max=0.05, a_max=1.0)
    st = FeedforwardStructure("diagonal", (0, 1, 2), n_axes=1)
    Psi = st.basis(Reference([ref]), make_differentiator("multirate", Ts), N)
    problem = LearningProblem(Psi=Psi, G_d=G_d, K=K, W_e=1.0, W_ff=0.0, W_dff=1e-6, names=st.names,
                              theta0=np.zeros(st.n_theta), on_violation="ignore")
    learner, x0 = LEARNERS.create(name, problem)
    assert isinstance(learner, Learner) and check_learner(learner) is learner
    assert learner.N == N and learner.n_y == 1 and math.isclose(learner.Ts, Ts)
    x = learner.check_parameters(x0)
    assert learner.feedforward(x).shape == (N, 1)
    assert np.asarray(learner.update(x, np.zeros((N, 1)))).shape == np.asarray(x).shape
    assert isinstance(learner.report.as_dict(), dict) and isinstance(learner.inactive, tuple)
    with pytest.raises(TypeError, match="lacks check_parameters"):
        check_learner(type("Half", (), {"N": 1, "n_y": 1, "Ts": None, "names": None, "reference_specific": False,
                                        "inactive": (), "report": None, "feedforward": 0, "update": 0})())
