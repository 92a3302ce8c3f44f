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
from sdff.learning import NormDivergence, learn
from sdff.runner import PlantRunner, TrialResult

__all__ = ["LearnerFactory", "FlexibilityRow", "FlexibilityTable", "task_flexibility", "basis_and_lifted_learners"]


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


def basis_and_lifted_learners(structure: Any, differentiator: Any, model: Any, *,
                              lifted_W_dff: float) -> dict[str, LearnerFactory]:
    """The two learners the task-flexibility comparison always holds, both from zero.

    ``"basis"``: :class:`~sdff.ilc.NormOptimalILC` on ``structure.basis(reference,
    differentiator, N)`` (eq. 44, conditions reported, not enforced); ``"lifted"``:
    :class:`~sdff.lifted_ilc.LiftedILC` on the free signal f with ``W_dff = lifted_W_dff``.
    ``model`` is the learning model S G_d of both.
    """
    from sdff.ilc import NormOptimalILC
    from sdff.lifted_ilc import LiftedILC

    def basis(ref: Any, N: int) -> NormOptimalILC:
        return NormOptimalILC(structure.basis(ref, differentiator, N), model, names=structure.names,
                              on_violation="ignore")

    def lifted(ref: Any, N: int) -> LiftedILC:
        return LiftedILC(model, N, W_dff=lifted_W_dff)

    return {
        "basis": LearnerFactory(basis, lambda lr: np.zeros(lr.n_theta)),
        "lifted": LearnerFactory(lifted, lambda lr: np.zeros((lr.N, lr.n_u))),
    }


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
    if include_no_feedforward:
        for rf, rn in runners.items():
            n_u = _n_u(rn)
            rows.append(_row("none", rf, learn_on, rn.run_trial(np.zeros((rn.n_samples, n_u))),
                             "no feedforward", False))
    ref_A = references[learn_on]
    run_A = runners[learn_on]
    for ln, fac in learners.items():
        lrn_A = fac.make(ref_A, int(run_A.n_samples))
        res = learn(run_A, lrn_A, fac.initial(lrn_A), trials, stop=NormDivergence(), learn_on_stop=False,
                    axis_names=axis_names, keep_trials="first_last").record
        x = _learned_parameters(res)
        spec = bool(lrn_A.reference_specific)
        learned[ln] = {"parameters": x, "result": res}
        for rf, rn in runners.items():
            u, transfer = _transferred_feedforward(fac, lrn_A, x, references[rf], int(rn.n_samples),
                                                   here=rf == learn_on, spec=spec)
            rows.append(_row(ln, rf, learn_on, rn.run_trial(u), transfer, spec))
    n_y = len(rows[-1].rms_ek) if rows else 0
    axes = tuple(axis_names) if axis_names is not None else tuple(f"e{i}" for i in range(n_y))
    return FlexibilityTable(rows=rows, axis_names=axes, learn_reference=learn_on, learned=learned)


def _row(ln: str, rf: str, learn_on: str, trial: TrialResult, transfer: str, spec: bool) -> FlexibilityRow:
    """The table row of one trial: RMS e(t) (RMS e[k] without a fine grid) and RMS e[k] per axis."""
    n_y = trial.e.shape[1]
    et = _rms(trial.e_fine, n_y) if trial.e_fine is not None else _rms(trial.e, n_y)
    return FlexibilityRow(learner=ln, reference=rf, learned_on=(rf == learn_on and ln != "none"),
                          transfer=transfer, rms_et=et, rms_ek=_rms(trial.e, n_y), reference_specific=spec)


def _learned_parameters(res: Any) -> np.ndarray:
    """The parameters learned in ``res``: the next ones, or, when learning stopped early
    (diverged, aborted), the best ones actually tried (smallest norm of RMS e[k])."""
    if not res.stopped_early:
        return res.theta_next
    norms = np.where(np.isfinite(res.rms_ek).all(axis=1), np.linalg.norm(res.rms_ek, axis=1), np.inf)
    return res.thetas[int(np.argmin(norms))]


def _transferred_feedforward(fac: LearnerFactory, lrn_A: Any, x: np.ndarray, reference: Any, N: int, *,
                             here: bool, spec: bool) -> tuple[np.ndarray, str]:
    """u_ff of the parameters x (learned with ``lrn_A``) on another reference, and how it was made.

    On the learning reference itself, the learner's own feedforward; a reference-specific
    (lifted) learner's f truncated or zero-padded to N samples; a basis learner rebuilt on
    the reference (Psi recomputed) with theta reused, u_ff = Psi(r) theta (43).
    """
    if here:
        return lrn_A.feedforward(x), "learned here"
    if spec:
        return _fit_length(np.asarray(lrn_A.feedforward(x)), N), "f reused as is (learned for the learning reference only)"
    return fac.make(reference, N).feedforward(x), "theta reused, basis recomputed for this reference"


def _n_u(runner: PlantRunner) -> int:
    n_u = getattr(runner, "n_u", None)
    if n_u is None:
        raise ValueError(f"runner must expose n_u (number of inputs) for the no-feedforward row; "
                         f"got a {type(runner).__name__} without it")
    return int(n_u)
