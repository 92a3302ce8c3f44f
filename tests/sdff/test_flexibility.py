"""Task flexibility (sdff.flexibility): a theta learned on reference A, applied to
reference B on the linear plant, gives exactly the error the linear model predicts."""

import control
import numpy as np
import pytest

from sdff.flexibility import LearnerFactory, task_flexibility
from sdff.paper.beam_flexibility import linear_beam_case
from sdff.ilc import process_sensitivity, simulate_columns


@pytest.fixture(scope="module")
def table_and_case():
    case = linear_beam_case()
    refs = {k: case["references"][k] for k in ("A: y 1 mm", "y 1 mm + Rz 2 mrad", "y 1 mm slow")}
    learners = {k: case["learners"][k] for k in ("basis", "lifted")}
    table = task_flexibility(case["make_runner"], refs, learners, learn_on="A: y 1 mm", trials=3,
                             axis_names=case["axis_names"])
    return table, case, refs


def test_transfer_matches_the_linear_model_prediction(table_and_case):
    """e_B = S r_B - S G Psi_B theta with the exact ZOH discretisation of the continuous
    beam (not the sampled-data simulator that produced the table)."""
    table, case, refs = table_and_case
    bm, K, st, d = case["beam"], case["feedback"].K, case["structure"], case["differentiator"]
    Gd_true = control.c2d(control.ss(bm.G_c), K.dt, method="zoh")
    SG = process_sensitivity(Gd_true, K)
    S = control.feedback(control.ss([], [], [], np.eye(2), K.dt), Gd_true * K, sign=-1)
    theta = table.learned["basis"]["parameters"]
    for name in ("y 1 mm + Rz 2 mrad", "y 1 mm slow"):
        ref = refs[name]
        N = case["n_samples"](ref)
        r = ref.derivative(np.arange(N) * K.dt, 0)
        Psi = st.basis(ref, d, N)
        e_pred = simulate_columns(S, r[:, :, None])[:, :, 0] - simulate_columns(SG, (Psi @ theta)[:, :, None])[:, :, 0]
        rms_pred = np.sqrt(np.mean(e_pred**2, axis=0))
        row = next(rw for rw in table.rows if rw.learner == "basis" and rw.reference == name)
        assert row.transfer.startswith("theta reused") and not row.reference_specific
        np.testing.assert_allclose(row.rms_ek, rms_pred, rtol=1e-7)


def test_lifted_result_is_marked_reference_specific(table_and_case):
    table, _, _ = table_and_case
    rows = [r for r in table.rows if r.learner == "lifted"]
    assert all(r.reference_specific for r in rows)
    assert {r.transfer for r in rows if not r.learned_on} == {"f reused as is (learned for the learning reference only)"}
    # after 3 trials (measured, RMS e_y(t) in um): none 381 / 381 / 360, basis 48.6 / 48.9 / 46.3,
    # lifted 49.4 on A but 270 on the slower reference, where its f is out of place
    none = {r.reference: r.rms_et[0] for r in table.rows if r.learner == "none"}
    assert table.rms("lifted", "A: y 1 mm")[0] < 0.2 * none["A: y 1 mm"]
    assert all(table.rms("basis", k)[0] < 0.2 * v for k, v in none.items())
    assert table.rms("lifted", "y 1 mm slow")[0] > 3 * table.rms("basis", "y 1 mm slow")[0]
    assert "learned on 'A: y 1 mm'" in table.format()
    assert table.as_dict()["rows"][0]["learner"] == "none"


def test_bad_arguments(table_and_case):
    _, case, refs = table_and_case
    with pytest.raises(ValueError, match="learn_on must name one of the references"):
        task_flexibility(case["make_runner"], refs, case["learners"], learn_on="B")
    with pytest.raises(TypeError, match="make_runner must return a PlantRunner"):
        task_flexibility(lambda r: object(), refs, {"x": LearnerFactory(None, None)}, learn_on="A: y 1 mm")


def test_learning_that_stopped_early_keeps_the_best_parameters_tried():
    """Diverged or aborted: the parameters of the trial with the smallest RMS e[k] norm
    (non-finite trials never chosen); else the next parameters."""
    from types import SimpleNamespace

    from sdff.flexibility import _learned_parameters

    thetas = np.array([[0.0], [1.0], [2.0], [3.0]])
    rms = np.array([[3.0, 4.0], [0.6, 0.8], [np.nan, 0.1], [2.0, 0.0]])
    stopped = SimpleNamespace(stopped_early=True, thetas=thetas, rms_ek=rms, theta_next=np.array([9.0]))
    assert _learned_parameters(stopped).tolist() == [1.0]
    done = SimpleNamespace(stopped_early=False, thetas=thetas, rms_ek=rms, theta_next=np.array([9.0]))
    assert _learned_parameters(done).tolist() == [9.0]
