"""Section 6 of the paper in linear simulation: MIMO ILC with structured basis functions.

Setup (documented choices; the paper gives the conditions of section 6.2 only):

* plant: :func:`sdff.plants.beam_model` -- the 2x2 (F_y, T_z) -> (y, R_z) flexible beam
  with residual coupling (8 mm centre-of-mass offset), flexible modes at 35 and 100 Hz;
* feedback: diagonal PD + notch at the first flexible mode, 5 Hz bandwidth, checked
  for the 6 dB modulus margin and closed-loop stability with the full plant
  (:func:`sdff.feedback.design_beam_feedback`);
* sampling: Ts = 1/128 s; e(t) on the 1/1024 s grid (fine = 8); these conditions, the
  reference bounds, the ILC weights and the number of trials live in :mod:`sdff.defaults`;
* reference: y is a 4th-order point-to-point move of 1 mm (v <= 1.5 mm/s,
  a <= 10 mm/s^2, j <= 0.1 m/s^3, s <= 2 m/s^4: about 0.97 s of motion, starting at
  0.25 s, 2 s trials), R_z = 0 (Fig. 10);
* learning model: the diagonal rigid-body ``G_d = diag(1/(m s^2), 1/(J s^2))`` (ZOH; no
  suspension, coupling or flexibility) in closed loop with K, i.e. ``S G_d``; W_e = I,
  W_ff = W_dff = 0; 20 trials;
* initial parameters: zero (``initial="zero"``, the default, so that every parameter,
  including the interaction terms, is learned from data); ``initial="model"`` starts from
  the diagonal rigid-body model values (M_ii, C_ii, K_ii).

With r_Rz = 0 the R_z-reference columns of the full structure (58) are zero: those
parameters (theta_12, theta_22) are frozen at 0 and reported, as in the paper (Fig. 13).

:func:`ilc_comparison` runs the full and diagonal structures with the multirate ZOH and
backward bases and reports the RMS errors of every trial (``sdff ilc-demo`` runs one of
them); the paper reports the full structure cutting the R_z error ~100x against the
diagonal one and the multirate ZOH basis the y error ~5x against the backward one in its
simulation. This linear model has no delay, noise or dynamics outside the basis besides
the two bending modes, so learning can get closer to perfect tracking than the paper's
simulation; the mechanisms (interaction terms theta_21 ~ m d learned with a diagonal
model; no intersample ripple, RMS e(t) ~ RMS e[k], with the multirate basis) are the
paper's.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdff._validation import check_int, check_positive
from sdff.defaults import CONTROL_TS, FINE, ILC_WEIGHTS, MOTION_START, N_TRIALS, REFERENCE_BOUNDS, TRIAL_DURATION
from sdff.differentiators import (
    BackwardDifferentiator, Differentiator, MultirateZOHDifferentiator, SingleRateZOHDifferentiator,
    make_differentiator,
)
from sdff.feedback import FeedbackDesign, design_beam_feedback
from sdff.ilc import ILCResult, NormOptimalILC, process_sensitivity
from sdff.learning import NormDivergence, learn
from sdff.plants import BeamModel, beam_model
from sdff.paper import figstyle
from sdff.sampling import zoh_discretize, zoh_integrator
from sdff.runner import LinearPlantRunner
from sdff.structure import FeedforwardStructure
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

__all__ = ["DemoSetup", "demo_setup", "ilc_demo", "ilc_comparison", "LearningTargets", "learning_targets",
           "differentiator_gain", "REFERENCE_BOUNDS"]

# REFERENCE_BOUNDS is re-exported from :mod:`sdff.defaults` (kept here as an alias for
# existing callers; new code should import it from sdff.defaults).
_AXES = ("y", "rz")


@dataclass
class DemoSetup:
    """Everything one ILC run of section 6 needs."""

    beam: BeamModel
    feedback: FeedbackDesign
    reference: Reference
    structure: FeedforwardStructure
    differentiator: Any
    Psi: np.ndarray
    ilc: NormOptimalILC
    runner: LinearPlantRunner
    theta0: np.ndarray
    Ts: float
    fine: int
    n_samples: int


def demo_setup(
    structure: str = "full",
    differentiator: str = "multirate",
    *,
    initial: str = "zero",
    Ts: float = CONTROL_TS,
    fine: int = FINE,
    trial_duration: float = TRIAL_DURATION,
    t_start: float = MOTION_START,
    beam: BeamModel | None = None,
) -> DemoSetup:
    """Build the plant, feedback, reference, basis, learning law and runner.

    Parameters
    ----------
    structure : {"diagonal", "full"}
        Eq. (57) or (58), orders (0, 1, 2, 4).
    differentiator : {"multirate", "backward", "single_rate"}
    initial : {"zero", "model"}
        Initial parameters (see module docstring).
    Ts, fine, trial_duration, t_start
        Sampling time, fine-grid factor, trial length (s) and motion start (s).
    beam : BeamModel, optional
        Defaults to :func:`sdff.plants.beam_model` at ``Ts``.
    """
    if structure not in ("diagonal", "full"):
        raise ValueError(f"structure must be 'diagonal' or 'full'; got {structure!r}")
    if initial not in ("zero", "model"):
        raise ValueError(f"initial must be 'zero' or 'model'; got {initial!r}")
    bm = beam_model(Ts) if beam is None else beam
    fb = design_beam_feedback(bm)
    N = int(round(trial_duration / Ts))
    if N < 2:
        raise ValueError(f"trial_duration must hold at least 2 samples of Ts={Ts}; got {trial_duration}")
    b = REFERENCE_BOUNDS
    ry = plan_point_to_point(b["distance"], 4, v_max=b["v_max"], a_max=b["a_max"], j_max=b["j_max"],
                             s_max=b["s_max"], t_start=t_start)
    if ry.t_end > N * Ts:
        raise ValueError(f"trial_duration must cover the motion (ends at {ry.t_end:.3f} s); got {trial_duration}")
    ref = Reference([ry, ZeroTrajectory()], names=_AXES)
    st = FeedforwardStructure(structure, (0, 1, 2, 4), input_names=bm.input_names,
                              output_names=bm.output_names, input_units=bm.input_units,
                              output_units=bm.output_units)
    diff = make_differentiator(differentiator, Ts)
    Psi = st.basis(ref, diff, N)
    model = process_sensitivity(bm.G_d, fb.K)
    ilc = NormOptimalILC(Psi, model, **ILC_WEIGHTS, names=st.names)
    runner = LinearPlantRunner(bm.G_c, Ts, N, reference=ref, controller=fb.K, fine=fine)
    if initial == "zero":
        theta0 = np.zeros(st.n_theta)
    else:
        theta0 = st.theta(matrices={0: np.diag(np.diag(bm.K)), 1: np.diag(np.diag(bm.C)),
                                    2: np.diag(np.diag(bm.M))})
    return DemoSetup(beam=bm, feedback=fb, reference=ref, structure=st, differentiator=diff, Psi=Psi,
                     ilc=ilc, runner=runner, theta0=theta0, Ts=Ts, fine=fine, n_samples=N)


def differentiator_gain(differentiator: Differentiator, order: int, s: complex) -> complex:
    r"""Low-frequency (baseband) gain :math:`E_n(s)` of the basis :math:`\xi^n r` for
    :math:`r(t) = e^{st}`.

    For the LTI differentiators this is the transfer function at :math:`z = e^{sT_s}`:
    eq. (6) with its phase compensation (backward) or eq. (8) (single-rate ZOH). The
    multirate ZOH differentiator (23) is periodic with period n: for :math:`r = e^{st}`
    its block :math:`i` is :math:`e^{s i n T_s} w(s)` with
    :math:`w(s) = \underline{B}_{nd}^{-1}(e^{s n T_s} I - \underline{A}_{nd})[1, s, \dots, s^{n-1}]^T`
    (eqs. 18, 21-23), and :math:`E_n(s) = \frac{1}{n}\sum_j w_j(s) e^{-s j T_s}` is the
    block-average of the demodulated input -- its component at the reference's own
    frequency (the other n-1 components are the period-n ripple). Order 0 is plain
    sampling, :math:`E_0 = 1`.

    Parameters
    ----------
    differentiator : Differentiator
        Backward (6), single-rate ZOH (8) or multirate ZOH (23), with its ``Ts``.
    order : int
        Derivative order n >= 0.
    s : complex
        Laplace variable (rad/s), small compared with pi / Ts.

    Returns
    -------
    complex
        :math:`E_n(s) = s^n (1 + O(s T_s))`; for the multirate differentiator
        :math:`E_1 = (e^{sT_s} - 1)/T_s` and, for n >= 2,
        :math:`E_n = s^n (1 + sT_s/2 + (sT_s)^2/12 + O(s^4 T_s^4))`.
    """
    n = check_int("order", order, minimum=0)
    if not isinstance(differentiator, Differentiator):
        raise TypeError(f"differentiator must be a Differentiator; got {type(differentiator).__name__}")
    Ts = differentiator.Ts
    s = complex(s)
    if n == 0:
        return 1.0 + 0.0j
    if isinstance(differentiator, MultirateZOHDifferentiator):
        A, b, _ = zoh_integrator(n, Ts)
        powers = [np.eye(n)]
        for _ in range(n):
            powers.append(A @ powers[-1])
        B_l = np.hstack([powers[n - 1 - j] @ b for j in range(n)])
        v = np.array([s**i for i in range(n)])
        w = np.linalg.solve(B_l, (np.exp(s * n * Ts) * np.eye(n) - powers[n]) @ v)
        return complex(np.mean(w * np.exp(-s * np.arange(n) * Ts)))
    if isinstance(differentiator, BackwardDifferentiator):
        p, shift = differentiator.coefficients(n, Ts)
        return complex(np.sum(p * np.exp(-s * Ts * np.arange(len(p)))) * np.exp(s * shift * Ts))
    if isinstance(differentiator, SingleRateZOHDifferentiator):
        return complex(differentiator.transfer_function(n)(np.exp(s * Ts)))
    raise TypeError(
        "differentiator must be a BackwardDifferentiator, SingleRateZOHDifferentiator or "
        f"MultirateZOHDifferentiator; got {type(differentiator).__name__}"
    )


def _taylor(f, n_max: int, radius: float, n_points: int = 64) -> np.ndarray:
    """Taylor coefficients ``a_0..a_{n_max}`` of an analytic ``f`` about 0 (Cauchy integral,
    trapezoidal rule on the circle ``|s| = radius``; exact up to ``(radius / R)^n_points``
    with R the distance to the nearest singularity). Returns shape ``(n_max + 1, *f(0).shape)``."""
    phi = 2.0 * np.pi * np.arange(n_points) / n_points
    vals = np.array([f(radius * np.exp(1j * p)) for p in phi])
    k = np.arange(n_max + 1)
    W = np.exp(-1j * np.outer(k, phi)) / n_points / radius ** k[:, None]
    return np.tensordot(W, vals, axes=(1, 0))


def _nearest_zero(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, D: np.ndarray, Ts: float) -> float:
    """|s| (rad/s) of the nearest finite transmission zero z = e^{s Ts} of the square discrete
    system (invariant zeros: generalised eigenvalues of the Rosenbrock pencil)."""
    import scipy.linalg

    nx, nu = Bd.shape
    M = np.block([[Ad, Bd], [C, D]])
    N = np.block([[np.eye(nx), np.zeros((nx, nu))], [np.zeros((C.shape[0], nx + nu))]])
    z = scipy.linalg.eigvals(M, N)
    z = z[np.isfinite(z) & (np.abs(z) > 1e-12)]
    s = np.abs(np.log(z.astype(complex))) / Ts
    return float(np.min(s)) if s.size else np.inf


@dataclass(frozen=True)
class LearningTargets:
    """What the learned parameters converge to, and the residual they cannot remove.

    Attributes
    ----------
    matrices : dict[int, ndarray]
        :math:`\\Theta_n` (n_u x n_y) per basis order n.
    inverse_series : ndarray, shape (max_order + 1, n_u, n_y)
        Taylor coefficients :math:`Q_k` of :math:`G_d(e^{sT_s})^{-1}`.
    unmatched : dict[int, ndarray]
        For each order k <= max order without a basis function (k = 3 for orders
        (0, 1, 2, 4): jerk), the series term the basis leaves over,
        :math:`\\sum_n \\Theta_n e_{n,k} - Q_k`.
    radius : float
        Radius (rad/s) of the circle used for the Taylor coefficients.
    """

    matrices: dict
    inverse_series: np.ndarray
    unmatched: dict
    radius: float


def learning_targets(plant, Ts: float, orders, differentiator: Differentiator, *,
                     radius: float | None = None) -> LearningTargets:
    r"""Parameters the norm-optimal ILC converges to: the low-frequency series of the inverse
    of the ZOH-discretised plant, seen through the basis functions.

    Learning drives e[k] to zero on the samples (W_e = I, W_ff = W_dff = 0, eqs. 44-47), so
    for a slow reference it finds :math:`\Theta_n` with
    :math:`\sum_n \Theta_n E_n(s) = G_d(e^{sT_s})^{-1}`, where :math:`G_d` is the true plant
    discretised with a ZOH (not the continuous :math:`G_c^{-1} = K + Cs + Ms^2 + Ds^4 + \dots`
    of eqs. 33-37) and :math:`E_n(s)` the baseband gain of the basis
    (:func:`differentiator_gain`). Writing :math:`E_n(s) = \sum_k e_{n,k} s^k` and
    :math:`G_d(e^{sT_s})^{-1} = \sum_k Q_k s^k`, the coefficients of :math:`s^k` for k in
    ``orders`` give the square, unit-lower-triangular system
    :math:`\sum_n \Theta_n e_{n,k} = Q_k`. For the multirate ZOH basis and
    :math:`G^{-1} = K + Cs + Ms^2`: :math:`\Theta_p = K`, :math:`\Theta_v = C + K T_s/2` (the
    position basis is held by the ZOH, i.e. delayed by half a sample, while
    :math:`\xi_{mr}` is state compatible) and :math:`\Theta_a = M + O(T_s^2)`.

    The orders without a basis function (jerk, k = 3) are left over
    (:attr:`LearningTargets.unmatched`); least squares over a finite trial trades them
    against the other parameters, which mostly moves the snap parameters (a few 10 %
    for the beam's reference) and leaves p, v and a within 1e-3.

    Parameters
    ----------
    plant : control.StateSpace or control.TransferFunction
        Continuous true plant (n_y = n_u), e.g. ``BeamModel.G_c``.
    Ts : float
        Sampling time (s) of the ZOH.
    orders : sequence of int
        Basis orders, e.g. (0, 1, 2, 4) of eq. (54).
    differentiator : Differentiator
        The sampled-data differentiator of the basis (its ``Ts`` must equal ``Ts``).
    radius : float, optional
        Radius (rad/s) of the Cauchy circle; default a quarter of the smaller of pi / Ts and
        the nearest transmission zero of :math:`G_d(e^{sT_s})` (the singularities of its
        inverse). The coefficients are checked against those at half the radius.

    Returns
    -------
    LearningTargets

    Raises
    ------
    ValueError
        If the arguments are inconsistent, or if the series does not converge on the circle
        (the two radii disagree), naming the radius.
    """
    Ts = check_positive("Ts", Ts)
    orders = [check_int(f"orders[{i}]", m, minimum=0) for i, m in enumerate(orders)]
    if not orders or len(set(orders)) != len(orders):
        raise ValueError(f"orders must be non-empty without repeats; got {orders}")
    if not isinstance(differentiator, Differentiator):
        raise TypeError(f"differentiator must be a Differentiator; got {type(differentiator).__name__}")
    if not np.isclose(differentiator.Ts, Ts, rtol=1e-12):
        raise ValueError(f"differentiator.Ts must equal Ts={Ts}; got differentiator.Ts={differentiator.Ts}")
    A, B, C, D = _square_continuous_plant(plant)
    Ad, Bd = zoh_discretize(A, B, Ts)
    nx = A.shape[0]

    def inverse(s: complex) -> np.ndarray:
        z = np.exp(s * Ts)
        return np.linalg.inv(C @ np.linalg.solve(z * np.eye(nx) - Ad, Bd) + D)

    if radius is None:
        radius = 0.25 * min(np.pi / Ts, _nearest_zero(Ad, Bd, C, D, Ts))
    radius = check_positive("radius", radius)
    k_max = max(orders)
    Q, e = _checked_series(inverse, lambda s: np.array([differentiator_gain(differentiator, n, s) for n in orders]),
                           k_max, radius)
    T = e[orders, :]  # T[k, n]: coefficient of s^k in E_n, k and n over `orders`
    n_y = Q.shape[1]
    Theta = np.linalg.solve(T, Q[orders].reshape(len(orders), -1)).reshape(len(orders), n_y, n_y)
    matrices = {n: Theta[i] for i, n in enumerate(orders)}
    unmatched = {k: np.tensordot(e[k], Theta, axes=(0, 0)) - Q[k]
                 for k in range(k_max + 1) if k not in orders}
    return LearningTargets(matrices=matrices, inverse_series=Q, unmatched=unmatched, radius=float(radius))


def _square_continuous_plant(plant: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of a square continuous-time StateSpace or TransferFunction."""
    import control

    G = control.tf2ss(plant) if isinstance(plant, control.TransferFunction) else plant
    if not isinstance(G, control.StateSpace) or not control.isctime(G, strict=True):
        raise ValueError(f"plant must be a continuous-time StateSpace or TransferFunction; got {plant!r}")
    if G.ninputs != G.noutputs:
        raise ValueError(f"plant must be square; got {G.ninputs} inputs and {G.noutputs} outputs")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
    return A, B, C, D


def _checked_series(inverse: Any, gains: Any, k_max: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Real Taylor coefficients up to s^k_max of the inverse plant and of the basis gains,
    on the circle of ``radius``; a ValueError when those of the inverse at radius / 2 differ
    (the circle leaves the series' convergence disc)."""
    series = []
    for rho in (radius, radius / 2.0):
        Q = _taylor(inverse, k_max, rho)
        e = _taylor(gains, k_max, rho)
        series.append((Q.real, e.real))
    (Q, e), (Q2, e2) = series
    scale = np.max(np.abs(Q) * radius ** np.arange(k_max + 1)[:, None, None])
    dev = np.max(np.abs(Q - Q2) * radius ** np.arange(k_max + 1)[:, None, None])
    if not dev <= 1e-7 * scale:
        raise ValueError(
            f"radius must lie inside the convergence disc of the inverse plant's series; got "
            f"radius={radius} rad/s (coefficients at radius and radius/2 differ by {dev / scale:.1e})"
        )
    return Q, e


def _run(setup: DemoSetup, trials: int, callback: Any = None) -> ILCResult:
    return learn(setup.runner, setup.ilc, setup.theta0, trials, stop=NormDivergence(), learn_on_stop=False,
                 axis_names=_AXES, keep_trials="first_last", callback=callback).record


def _result_dict(setup: DemoSetup, res: ILCResult, structure: str, differentiator: str) -> dict[str, Any]:
    d = res.as_dict()
    st = setup.structure
    d["config"] = {
        "structure": structure,
        "differentiator": differentiator,
        "Ts": setup.Ts,
        "fine": setup.fine,
        "n_samples": setup.n_samples,
        "reference": dict(REFERENCE_BOUNDS),
        "weights": dict(ILC_WEIGHTS),
        "initial_theta": st.as_dict(setup.theta0),
    }
    d["units"] = {p.name: p.unit for p in st.parameters}
    tg = learning_targets(setup.beam.G_c, setup.Ts, st.orders, setup.differentiator)
    d["targets"] = st.as_dict(st.theta(matrices=tg.matrices))
    d["targets_note"] = (
        "converged values: low-frequency series of the inverse ZOH-discretised true plant G_c seen "
        "through the basis (sdff.paper.ilc_demo.learning_targets), e.g. v = C + K Ts/2; the snap terms also "
        "absorb the unmatched jerk term 'targets_unmatched' and depend on the reference")
    d["targets_unmatched"] = {f"order_{k}": M.tolist() for k, M in tg.unmatched.items()}
    d["model_parameters"] = st.as_dict(st.theta(matrices=setup.beam.physical_parameters()))
    d["model_parameters_note"] = "plain model values K, C, M and the compliance D of eq. (36); not what learning converges to"
    d["feedback"] = setup.feedback.as_dict()
    return d


def ilc_demo(structure: str = "full", differentiator: str = "multirate", trials: int = N_TRIALS,
             out_dir: str | os.PathLike | None = None, *, initial: str = "zero",
             progress: Any = None) -> dict[str, Any]:
    """Run the section-6 ILC in linear simulation for one structure and differentiator.

    Parameters
    ----------
    structure : {"diagonal", "full"}
    differentiator : {"multirate", "backward", "single_rate"}
    trials : int, default 20
    out_dir : path, optional
        If given, writes ``ilc_<structure>_<differentiator>_{errors,rms,parameters}.png``
        (like Figs. 11-13 / 17-19) and ``..._result.json``.
    initial : {"zero", "model"}
    progress : callable, optional
        ``progress(j, trials, rms_ek)`` after each completed trial j (0-based), with
        ``rms_ek`` the RMS of e[k] per axis (``{"y": m, "rz": rad}``).

    Returns
    -------
    dict
        ``{"trials": [{"rms_ek": {"y", "rz"}, "rms_et": {...}, "theta": {name: value},
        "aborted": bool}, ...], "convergence": {...}, "theta_final": {...}, "config": {...},
        "units": {...}, "physical": {...}, "feedback": {...}}`` (+ ``"figures"`` when written).
    """
    trials = check_int("trials", trials, minimum=1)
    setup = demo_setup(structure, differentiator, initial=initial)
    callback = None
    if progress is not None:
        def callback(j: int, theta: Any, trial: Any) -> None:
            e = np.asarray(trial.e)
            progress(j, trials, {a: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, a in enumerate(_AXES)})
    res = _run(setup, trials, callback)
    out = _result_dict(setup, res, structure, differentiator)
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        tag = f"ilc_{structure}_{differentiator}"
        label = f"{structure}, {differentiator}"
        figs = [
            _plot_errors(d / f"{tag}_errors.png", [(label, res)], setup),
            _plot_rms(d / f"{tag}_rms.png", [(label, res)]),
            _plot_parameters(d / f"{tag}_parameters.png", [(label, res, setup.structure)]),
        ]
        out["figures"] = [str(f) for f in figs]
        (d / f"{tag}_result.json").write_text(json.dumps(out, indent=2))
    return out


def ilc_comparison(trials: int = N_TRIALS, out_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Both comparisons of section 6: (a) diagonal vs full with the multirate ZOH
    differentiator (Figs. 11-13), (b) backward vs multirate ZOH with the full structure
    (Figs. 17-19).

    Returns
    -------
    dict
        ``{"runs": {"diagonal_multirate": ..., "full_multirate": ..., "full_backward": ...},
        "final": {run: {"rms_ek": .., "rms_et": ..}}, "factors": {"rz_diagonal_over_full_et",
        "rz_diagonal_over_full_ek", "y_backward_over_multirate_et", "y_backward_over_multirate_ek"}}``
    """
    trials = check_int("trials", trials, minimum=1)
    configs = {"diagonal_multirate": ("diagonal", "multirate"), "full_multirate": ("full", "multirate"),
               "full_backward": ("full", "backward")}
    runs, results, setups = {}, {}, {}
    for key, (s, dname) in configs.items():
        setups[key] = demo_setup(s, dname)
        results[key] = _run(setups[key], trials)
        runs[key] = _result_dict(setups[key], results[key], s, dname)
    final = {k: {"rms_ek": dict(zip(_AXES, map(float, r.rms_ek[-1]))),
                 "rms_et": dict(zip(_AXES, map(float, r.rms_et[-1])))} for k, r in results.items()}
    fac = {
        "rz_diagonal_over_full_et": final["diagonal_multirate"]["rms_et"]["rz"] / final["full_multirate"]["rms_et"]["rz"],
        "rz_diagonal_over_full_ek": final["diagonal_multirate"]["rms_ek"]["rz"] / final["full_multirate"]["rms_ek"]["rz"],
        "y_backward_over_multirate_et": final["full_backward"]["rms_et"]["y"] / final["full_multirate"]["rms_et"]["y"],
        "y_backward_over_multirate_ek": final["full_backward"]["rms_ek"]["y"] / final["full_multirate"]["rms_ek"]["y"],
    }
    out: dict[str, Any] = {"runs": runs, "final": final, "factors": fac}
    if out_dir is not None:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        a = [("diagonal (57)", results["diagonal_multirate"]), ("full (58)", results["full_multirate"])]
        b = [("backward (6)", results["full_backward"]), ("multirate ZOH (23)", results["full_multirate"])]
        figs = [
            _plot_errors(d / "fig11_errors_diagonal_vs_full.png", a, setups["full_multirate"]),
            _plot_rms(d / "fig12_rms_diagonal_vs_full.png", a),
            _plot_parameters(d / "fig13_parameters_diagonal_vs_full.png",
                             [("diagonal", results["diagonal_multirate"], setups["diagonal_multirate"].structure),
                              ("full", results["full_multirate"], setups["full_multirate"].structure)]),
            _plot_errors(d / "fig17_errors_backward_vs_multirate.png", b, setups["full_multirate"]),
            _plot_rms(d / "fig18_rms_backward_vs_multirate.png", b),
            _plot_parameters(d / "fig19_parameters_backward_vs_multirate.png",
                             [("backward", results["full_backward"], setups["full_backward"].structure),
                              ("multirate", results["full_multirate"], setups["full_multirate"].structure)]),
        ]
        out["figures"] = [str(f) for f in figs]
        (d / "ilc_comparison.json").write_text(json.dumps(out, indent=2))
    return out


# ---------------------------------------------------------------------------
# Figures (matplotlib, Agg)
# ---------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


#: Axis labels and SI units (the same as ``hil``'s figures: m and rad).
_UNITS_ERR = {"y": ("e_y", "m"), "rz": ("e_Rz", "rad")}


def _plot_errors(path: Path, runs: list, setup: DemoSetup) -> Path:
    """e(t) (line) and e[k] (open markers) of the last trial of each run, per axis (cf. Figs. 11, 14, 17, 20).

    In the linear simulation e(t) is the exact error on the fine grid (no sensor), drawn as
    :mod:`sdff.paper.figstyle`'s true e(t); with one run the quantities keep their own
    colours, with several each run has a colour and the quantity its marker.
    """
    plt = _plt()
    fig, axs = plt.subplots(2, 1, figsize=(8, 6.2), sharex=True)
    for idx, (label, res) in enumerate(runs):
        tr = res.trials[-1]
        j = res.kept_indices[-1]
        st_t = figstyle.QUANTITY_STYLE[figstyle.E_TRUE] if len(runs) == 1 else figstyle.run_style(idx, figstyle.E_TRUE)
        st_k = figstyle.QUANTITY_STYLE[figstyle.E_K] if len(runs) == 1 else figstyle.run_style(idx, figstyle.E_K)
        for i, ax_name in enumerate(_AXES):
            nm, un = _UNITS_ERR[ax_name]
            ax = axs[i]
            if tr.e_fine is not None and tr.t_fine is not None:
                ax.plot(tr.t_fine, tr.e_fine[:, i], label=f"{label}: e(t), trial {j}", **st_t)
            t = tr.t if tr.t is not None else np.arange(tr.n_samples) * setup.Ts
            ax.plot(t, tr.e[:, i], label=f"{label}: e[k], trial {j}", **st_k)
            ax.set_ylabel(f"{nm} [{un}]")
            ax.set_xlabel("time in trial [s]")
            ax.grid(True, alpha=0.3)
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, frameon=False)
    fig.suptitle(f"Tracking error of the last trial: e(t) on Ts/8, e[k] at Ts ({figstyle.paper_ref('errors')})",
                 fontsize=10, x=0.01, ha="left")
    rows = -(-len(labels) // 2)
    fig.subplots_adjust(left=0.12, right=0.97, top=0.92, bottom=0.1 + 0.035 * rows, hspace=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _plot_rms(path: Path, runs: list) -> Path:
    """RMS of e[k] and e(t) per trial (numbered from 0) and axis (cf. Figs. 12, 15, 18, 21)."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.4))
    for idx, (label, res) in enumerate(runs):
        n = np.arange(res.n_trials)
        for i, ax_name in enumerate(_AXES):
            nm, un = _UNITS_ERR[ax_name]
            for q, v in ((figstyle.E_TRUE, res.rms_et[:, i]), (figstyle.E_K, res.rms_ek[:, i])):
                st = figstyle.RMS_STYLE[q] if len(runs) == 1 else figstyle.run_style(idx, q, rms=True)
                axs[i].semilogy(n, v, label=f"{label}: RMS {'e[k]' if q == figstyle.E_K else 'e(t)'}", **st)
            axs[i].set_title(f"RMS {nm}", fontsize=9, loc="left")
            axs[i].set_xlabel("trial")
            axs[i].set_ylabel(f"RMS {nm} [{un}]")
            axs[i].grid(True, which="both", alpha=0.3)
            from matplotlib.ticker import MaxNLocator

            axs[i].xaxis.set_major_locator(MaxNLocator(integer=True))
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, frameon=False)
    fig.suptitle(f"RMS of the tracking error per trial ({figstyle.paper_ref('rms')})", fontsize=10, x=0.01,
                 ha="left")
    fig.subplots_adjust(left=0.09, right=0.98, top=0.88, bottom=0.16 + 0.04 * -(-len(labels) // 2), wspace=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _shown_parameters(runs: list) -> list[str]:
    """Parameter names that moved in some run (all of them if none moved)."""
    names: list[str] = []
    for _, _, st in runs:
        names += [p.name for p in st.parameters if p.name not in names]
    shown = [nm for nm in names
             if any(nm in st.names and np.any(res.thetas[:, st.index(nm)] != 0) for _, res, st in runs)]
    return shown or names


def _plot_parameters(path: Path, runs: list) -> Path:
    """Parameters used in each trial (numbered from 0), one panel per parameter (cf. Figs. 13, 16, 19, 22)."""
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    shown = _shown_parameters(runs)
    ncol = 4
    nrow = -(-len(shown) // ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.5 * nrow + 0.9), squeeze=False)
    for k, nm in enumerate(shown):
        ax = axs[k // ncol][k % ncol]
        unit = ""
        for idx, (label, res, st) in enumerate(runs):
            if nm in st.names:
                style = dict(figstyle.THETA_STYLE)
                if len(runs) > 1:
                    style["color"] = figstyle.run_colour(idx)
                ax.plot(np.arange(res.n_trials), res.thetas[:, st.index(nm)], label=label, **style)
                unit = st.parameter(nm).unit
        ax.set_title(f"theta_{nm} [{unit}]", fontsize=8, loc="left", pad=10)
        ax.set_xlabel("trial", fontsize=7)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.yaxis.get_offset_text().set_fontsize(6)
        ax.yaxis.get_offset_text().set_x(-0.12)
    for k in range(len(shown), nrow * ncol):
        axs[k // ncol][k % ncol].axis("off")
    handles, labels = axs[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle("Parameters used in each trial (theta_12 = theta_22 = 0 are frozen: r_Rz = 0; "
                 f"{figstyle.paper_ref('parameters')})", fontsize=10, x=0.01, ha="left")
    h = 2.5 * nrow + 0.9
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.6 / h, bottom=0.75 / h, wspace=0.4, hspace=0.75)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
