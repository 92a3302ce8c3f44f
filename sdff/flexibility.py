r"""Task flexibility: learn on one reference, apply the result to others (Section 5.2).

The paper's argument for basis functions over classic ILC is *task flexibility*: theta
(43) parameterises the feedforward controller :math:`F(\theta)`, a property of the plant,
so a theta learned on reference A gives :math:`u_{ff} = \Psi(r_B)\theta` on any reference
B; the free signal f of lifted ILC (:mod:`sdff.lifted_ilc`) compensates one error signal
and has no meaning elsewhere. :func:`task_flexibility` measures this:

1. for every learner, run ILC on the learning reference A (:func:`sdff.learning.learn`);
2. apply the result to every test reference B: a basis learner (``reference_specific``
   False: :class:`~sdff.ilc.NormOptimalILC`, :class:`~sdff.rational.RationalBasisILC`) is
   rebuilt on B (recomputing :math:`\Psi(B)`) and the learned theta reused; a lifted
   learner's f is reused as is (truncated or zero-padded to B's length) -- it is
   reported as ``"f reused as is (learned for A only)"``;
   If learning stopped early (divergence, abort), the best parameters tried are used.
3. run one trial per (learner, reference) and tabulate RMS e(t) per axis (RMS e[k] where
   the runner has no fine grid), with a no-feedforward row for scale.

Everything the function needs from the machine is a runner factory
``make_runner(reference) -> PlantRunner`` (linear simulator, emulator, ...), and per
learner a factory ``make_learner(reference, n_samples) -> learner`` with an initial value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from sdff._validation import check_int
from sdff.defaults import CONTROL_TS
from sdff.learning import NormDivergence, learn
from sdff.runner import PlantRunner, TrialResult

__all__ = ["LearnerFactory", "FlexibilityRow", "FlexibilityTable", "task_flexibility", "linear_beam_case"]


@dataclass
class LearnerFactory:
    """How to build one learner on a given reference.

    Attributes
    ----------
    make : callable(reference, n_samples) -> learner
        Builds the learner (NormOptimalILC, LiftedILC, RationalBasisILC, ...) for a
        reference and trial length.
    initial : callable(learner) -> ndarray
        Initial parameters (theta0, or f0 for a lifted learner).
    """

    make: Callable[[Any, int], Any]
    initial: Callable[[Any], np.ndarray]


@dataclass(frozen=True)
class FlexibilityRow:
    """RMS errors of one learner on one reference."""

    learner: str
    reference: str
    learned_on: bool
    transfer: str
    rms_et: tuple[float, ...]
    rms_ek: tuple[float, ...]
    reference_specific: bool


@dataclass
class FlexibilityTable:
    """Result of :func:`task_flexibility`.

    Attributes
    ----------
    rows : list of FlexibilityRow
    axis_names : tuple of str
    learn_reference : str
    learned : dict
        Per learner: the learned parameters (theta, or f) and the :class:`~sdff.ilc.ILCResult`.
    """

    rows: list[FlexibilityRow]
    axis_names: tuple[str, ...]
    learn_reference: str
    learned: dict[str, Any] = field(default_factory=dict)

    def rms(self, learner: str, reference: str) -> tuple[float, ...]:
        """RMS e(t) per axis of one (learner, reference) pair."""
        for r in self.rows:
            if r.learner == learner and r.reference == reference:
                return r.rms_et
        raise KeyError(f"no row for learner={learner!r}, reference={reference!r}")

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly table."""
        num = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {
            "learn_reference": self.learn_reference,
            "axis_names": list(self.axis_names),
            "rows": [{
                "learner": r.learner, "reference": r.reference, "learned_on": r.learned_on,
                "transfer": r.transfer, "reference_specific": r.reference_specific,
                "rms_et": {a: num(v) for a, v in zip(self.axis_names, r.rms_et)},
                "rms_ek": {a: num(v) for a, v in zip(self.axis_names, r.rms_ek)},
            } for r in self.rows],
        }

    def format(self, scale: float = 1e6, unit: str = "um / urad") -> str:
        """Plain-text table of RMS e(t) (scaled, e.g. to um and urad)."""
        refs = list(dict.fromkeys(r.reference for r in self.rows))
        learners = list(dict.fromkeys(r.learner for r in self.rows))
        cell = {(r.learner, r.reference): "/".join(f"{scale * v:.3g}" for v in r.rms_et) + (" *" if r.learned_on else "")
                for r in self.rows}
        w = max(12, *(len(x) for x in refs), *(len(c) for c in cell.values()))
        lines = [f"RMS e(t) [{unit}] per axis ({'/'.join(self.axis_names)}); learned on '{self.learn_reference}'",
                 f"{'learner':<10} " + " ".join(f"{x:>{w}}" for x in refs)]
        for ln in learners:
            lines.append(f"{ln:<10} " + " ".join(f"{cell.get((ln, rf), '-'):>{w}}" for rf in refs))
        lines.append("* = learned on this reference. lifted: f reused as is on the other references "
                     "(it has no meaning there; reference_specific = True)")
        return "\n".join(lines)


def _rms(x: np.ndarray | None, n: int) -> tuple[float, ...]:
    if x is None:
        return tuple([float("nan")] * n)
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    return tuple(float(v) for v in np.sqrt(np.mean(a**2, axis=0)))


def _fit_length(f: np.ndarray, N: int) -> np.ndarray:
    """Truncate or zero-pad a (N_A, n_u) signal to N samples."""
    out = np.zeros((N, f.shape[1]))
    m = min(N, f.shape[0])
    out[:m] = f[:m]
    return out


def task_flexibility(
    make_runner: Callable[[Any], PlantRunner],
    references: Mapping[str, Any],
    learners: Mapping[str, LearnerFactory],
    *,
    learn_on: str,
    trials: int = 10,
    axis_names: tuple[str, ...] | None = None,
    include_no_feedforward: bool = True,
) -> FlexibilityTable:
    """Learn on one reference with each learner and apply the result to the others.

    Parameters
    ----------
    make_runner : callable(reference) -> PlantRunner
        Runner for one reference (its ``n_samples`` sets the trial length there).
    references : mapping name -> reference
        All references, including the learning one.
    learners : mapping name -> LearnerFactory
    learn_on : str
        Name of the learning reference (a key of ``references``).
    trials : int, default 10
        ILC trials on the learning reference.
    axis_names : tuple of str, optional
    include_no_feedforward : bool, default True
        Add a ``"none"`` row (u_ff = 0) per reference.

    Returns
    -------
    FlexibilityTable
    """
    if learn_on not in references:
        raise ValueError(f"learn_on must name one of the references {sorted(references)}; got {learn_on!r}")
    if not learners:
        raise ValueError("learners must hold at least one LearnerFactory; got none")
    trials = check_int("trials", trials, minimum=1)
    runners = {name: make_runner(ref) for name, ref in references.items()}
    for name, rn in runners.items():
        if not isinstance(rn, PlantRunner):
            raise TypeError(f"make_runner must return a PlantRunner; got {type(rn).__name__} for {name!r}")
    rows: list[FlexibilityRow] = []
    learned: dict[str, Any] = {}
    n_y = None

    def record(ln: str, rf: str, trial: TrialResult, transfer: str, spec: bool) -> None:
        nonlocal n_y
        n_y = trial.e.shape[1]
        et = _rms(trial.e_fine, n_y) if trial.e_fine is not None else _rms(trial.e, n_y)
        rows.append(FlexibilityRow(learner=ln, reference=rf, learned_on=(rf == learn_on and ln != "none"),
                                   transfer=transfer, rms_et=et, rms_ek=_rms(trial.e, n_y),
                                   reference_specific=spec))

    if include_no_feedforward:
        for rf, rn in runners.items():
            n_u = _n_u(rn)
            record("none", rf, rn.run_trial(np.zeros((rn.n_samples, n_u))), "no feedforward", False)
    ref_A = references[learn_on]
    run_A = runners[learn_on]
    for ln, fac in learners.items():
        lrn_A = fac.make(ref_A, int(run_A.n_samples))
        res = learn(run_A, lrn_A, fac.initial(lrn_A), trials, stop=NormDivergence(), learn_on_stop=False,
                    axis_names=axis_names, keep_trials="first_last").record
        if res.stopped_early:  # diverged / aborted: keep the best parameters actually tried
            norms = np.where(np.isfinite(res.rms_ek).all(axis=1), np.linalg.norm(res.rms_ek, axis=1), np.inf)
            x = res.thetas[int(np.argmin(norms))]
        else:
            x = res.theta_next
        spec = bool(lrn_A.reference_specific)
        learned[ln] = {"parameters": x, "result": res}
        for rf, rn in runners.items():
            N = int(rn.n_samples)
            if rf == learn_on:
                u = lrn_A.feedforward(x)
                transfer = "learned here"
            elif spec:
                u = _fit_length(np.asarray(lrn_A.feedforward(x)), N)
                transfer = "f reused as is (learned for the learning reference only)"
            else:
                u = fac.make(references[rf], N).feedforward(x)
                transfer = "theta reused, basis recomputed for this reference"
            record(ln, rf, rn.run_trial(u), transfer, spec)
    axes = tuple(axis_names) if axis_names is not None else tuple(f"e{i}" for i in range(n_y or 0))
    return FlexibilityTable(rows=rows, axis_names=axes, learn_reference=learn_on, learned=learned)


def _n_u(runner: PlantRunner) -> int:
    n_u = getattr(runner, "n_u", None)
    if n_u is None:
        raise ValueError(f"runner must expose n_u (number of inputs) for the no-feedforward row; "
                         f"got a {type(runner).__name__} without it")
    return int(n_u)


# ---------------------------------------------------------------------------
# The linear-model case (section-6 beam, exact sampled-data simulation)
# ---------------------------------------------------------------------------


def linear_beam_case(*, Ts: float = CONTROL_TS, fine: int = 8, settle: float = 0.75,
                     lifted_W_dff: float = 1e-6, rational_tau0: float = 1e-3) -> dict[str, Any]:
    """References, runner factory and learner factories for the section-6 linear model.

    Plant, feedback, learning model and basis as :func:`sdff.paper.ilc_demo.demo_setup` (2x2
    beam, PD + notch, ``S G_d`` with the diagonal rigid-body ``G_d``, full structure (58)
    with the multirate ZOH differentiator). Trials last ``max(2 s, t_end + settle)``.

    Returns
    -------
    dict
        ``{"references", "make_runner", "learners", "learn_on", "axis_names", "beam",
        "feedback", "model", "structure", "differentiator"}``; ``learners`` holds
        ``"basis"`` (:class:`~sdff.ilc.NormOptimalILC`), ``"lifted"``
        (:class:`~sdff.lifted_ilc.LiftedILC`, ``W_dff = lifted_W_dff``: with 1e-8 it
        diverges after 5 trials on this plant, the inverse of the model's ZOH zero at
        z = -1 being ill-posed) and ``"rational"``
        (:class:`~sdff.rational.RationalBasisILC`, first-order denominators starting at
        the time constant ``rational_tau0``).
    """
    import warnings

    from sdff.differentiators import make_differentiator
    from sdff.feedback import design_beam_feedback
    from sdff.ilc import NormOptimalILC, process_sensitivity
    from sdff.paper.ilc_demo import REFERENCE_BOUNDS
    from sdff.lifted_ilc import LiftedILC
    from sdff.plants import beam_model
    from sdff.rational import RationalBasisILC
    from sdff.runner import LinearPlantRunner
    from sdff.structure import FeedforwardStructure
    from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

    bm = beam_model(Ts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fb = design_beam_feedback(bm)
    model = process_sensitivity(bm.G_d, fb.K)
    st = FeedforwardStructure.full()
    diff = make_differentiator("multirate", Ts)
    b = REFERENCE_BOUNDS
    y4 = dict(v_max=b["v_max"], a_max=b["a_max"], j_max=b["j_max"], s_max=b["s_max"], t_start=0.25)
    rz4 = dict(v_max=5e-3, a_max=4e-2, j_max=0.8, s_max=20.0, t_start=0.25)
    Z = ZeroTrajectory()
    references = {
        "A: y 1 mm": Reference([plan_point_to_point(b["distance"], 4, **y4), Z]),
        "y 2 mm": Reference([plan_point_to_point(2 * b["distance"], 4, **y4), Z]),
        "y 1 mm slow": Reference([plan_point_to_point(b["distance"], 4, **{**y4, "v_max": b["v_max"] / 2,
                                                                          "a_max": b["a_max"] / 4}), Z]),
        "y -1 mm": Reference([plan_point_to_point(-b["distance"], 4, **y4), Z]),
        "y 1 mm 3rd order": Reference([plan_point_to_point(b["distance"], 3, v_max=b["v_max"], a_max=b["a_max"],
                                                           j_max=b["j_max"], t_start=0.25), Z]),
        "y 1 mm + Rz 2 mrad": Reference([plan_point_to_point(b["distance"], 4, **y4),
                                         plan_point_to_point(2e-3, 4, **rz4)]),
    }

    def n_samples(ref: Any) -> int:
        return int(np.ceil(max(2.0, ref.t_end + settle) / Ts))

    def make_runner(ref: Any) -> LinearPlantRunner:
        return LinearPlantRunner(bm.G_c, Ts, n_samples(ref), reference=ref, controller=fb.K, fine=fine)

    def basis(ref: Any, N: int) -> NormOptimalILC:
        return NormOptimalILC(st.basis(ref, diff, N), model, names=st.names, on_violation="ignore")

    def lifted(ref: Any, N: int) -> LiftedILC:
        return LiftedILC(model, N, W_dff=lifted_W_dff)

    def rational(ref: Any, N: int) -> RationalBasisILC:
        return RationalBasisILC(st.basis(ref, diff, N), model, den_order=1, names=st.names)

    learners = {
        "basis": LearnerFactory(basis, lambda lr: np.zeros(lr.n_theta)),
        "lifted": LearnerFactory(lifted, lambda lr: np.zeros((lr.N, lr.n_u))),
        "rational": LearnerFactory(rational, lambda lr: np.concatenate([np.zeros(lr.n_b),
                                                                        np.full(lr.n_u, rational_tau0)])),
    }
    return {"references": references, "make_runner": make_runner, "learners": learners,
            "learn_on": "A: y 1 mm", "axis_names": ("y", "rz"), "beam": bm, "feedback": fb, "model": model,
            "structure": st, "differentiator": diff, "n_samples": n_samples}
