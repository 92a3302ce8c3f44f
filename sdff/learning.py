"""The trial-to-trial learning loop, the learner protocol, stop rules and observers.

One loop for every plant runner (linear simulator, MuJoCo emulator in process, batched,
over UDP) and every learner of the :class:`Learner` protocol: the norm-optimal ILC of
:mod:`sdff.ilc` (eq. 44: ``theta_{j+1} = Q theta_j + L e_j``), the lifted ILC of
:mod:`sdff.lifted_ilc` and the rational-basis ILC of :mod:`sdff.rational`. Learners are
registered in :data:`sdff.registry.LEARNERS` with a factory that builds them from a
:class:`LearningProblem`:

    for j = first_trial .. trials - 1:
        u_ff = learner.feedforward(theta_j)          # Psi theta_j, eq. (38)
        trial = runner.run_trial(u_ff)
        theta_{j+1} = theta_j          if the trial aborted (never learn from it)
                    = learner.update(theta_j, e_j)   otherwise
        observers see (j, theta_j, theta_{j+1}, trial)
        a stop rule may end the loop (divergence, ...)

The loop stops at an aborted trial (status ``"aborted"``), at non-finite parameters
(``"non_finite"``) or when a stop rule says so (``"diverged"``); otherwise it completes.
A resumed loop (``first_trial > 0``) replays the earlier trials' errors into the stop rule
(:meth:`StopRule.feed`) so that it decides as an uninterrupted loop would. Every run keeps
its record (:class:`ILCResult`: the parameters, RMS errors and abort flags per trial) in
:attr:`LearningOutcome.record`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Protocol, Sequence, runtime_checkable

import numpy as np

from sdff._validation import check_int, check_positive
from sdff.runner import PlantRunner, TrialResult

__all__ = ["Learner", "LearnerReport", "LearningProblem", "TrialObserver", "StopRule", "NormDivergence",
           "RmsGrowth", "LearningOutcome", "ILCResult", "TrialLog", "learn", "CallbackObserver", "check_learner"]


@runtime_checkable
class LearnerReport(Protocol):
    """A learner's settings and admissibility checks, JSON-friendly through ``as_dict``."""

    def as_dict(self) -> dict[str, Any]:
        """The report as a JSON-friendly dict."""


@runtime_checkable
class Learner(Protocol):
    """What every learning law offers the loop, the campaigns and their records.

    Attributes
    ----------
    N : int
        Samples per trial.
    n_y : int
        Outputs (columns of the error e).
    Ts : float or None
        Sampling time of the learning model (``None``: not known, not checked).
    names : tuple of str or None
        Parameter names; ``None`` for a learner of a free signal (the lifted ILC's f[k]).
    reference_specific : bool
        True when what is learned applies only to the reference it was learned on.
    inactive : tuple of str
        Parameters the learning cannot move (zero basis columns).
    report : LearnerReport
        Settings and the admissibility of the update (eqs. 48-52 for the basis ILC).
    """

    N: int
    n_y: int
    Ts: float | None
    names: tuple[str, ...] | None
    reference_specific: bool
    inactive: tuple[str, ...]
    report: LearnerReport

    def check_parameters(self, theta: Any) -> np.ndarray:
        """Validate parameters (theta, or the signal f of a lifted learner); a clean copy."""

    def feedforward(self, theta: Any) -> np.ndarray:
        """The feedforward ``u_ff`` (N, n_u) of the parameters (eq. 38 / 43)."""

    def update(self, theta: Any, e: Any) -> np.ndarray:
        """The next parameters from this trial's sampled error e (N, n_y) (eq. 44)."""


@dataclass(frozen=True)
class LearningProblem:
    """What a registered learner factory (:data:`sdff.registry.LEARNERS`) builds a learner from.

    Attributes
    ----------
    Psi : ndarray, shape (N, n_u, n_theta)
        The fixed-structure basis (eq. 43).
    G_d : LTI system
        The discrete learning model of the plant (dt = Ts).
    K : LTI system
        The discrete feedback controller; the learning model is ``S G_d`` (process sensitivity).
    W_e, W_ff, W_dff : float or sequence
        Weights of criterion (39).
    names : tuple of str
        Names of theta's entries.
    theta0 : ndarray, shape (n_theta,)
        Initial parameters; a learner of a free signal starts from ``Psi theta0``.
    on_violation : str
        ``"raise"``, ``"warn"`` or ``"ignore"`` an inadmissible update.
    SG : tuple, optional
        The learning model ``S G_d`` already computed, as discrete matrices ``(A, B, C, D)`` (an
        object that unpacks to them and offers ``to_control()``, e.g. from a design cache);
        when given, ``G_d`` is not used and the factories need no python-control.
    """

    Psi: np.ndarray
    G_d: Any
    K: Any
    W_e: Any = 1.0
    W_ff: Any = 0.0
    W_dff: Any = 0.0
    names: tuple[str, ...] = ()
    theta0: np.ndarray | None = None
    on_violation: str = "raise"
    SG: Any = None


def check_learner(learner: Any) -> Learner:
    """``learner`` if it implements :class:`Learner`, else a TypeError naming what it lacks."""
    missing = [m for m in ("N", "n_y", "Ts", "names", "reference_specific", "inactive", "report",
                           "check_parameters", "feedforward", "update") if not hasattr(learner, m)]
    if missing:
        raise TypeError(f"learner must implement the Learner protocol (sdff.learning.Learner); got "
                        f"{type(learner).__name__}, which lacks {', '.join(missing)}")
    return learner


@runtime_checkable
class TrialObserver(Protocol):
    """Receives every finished trial (run folders, viewers, progress bars, records)."""

    def on_trial(self, j: int, theta: np.ndarray, theta_next: np.ndarray, trial: TrialResult) -> None:
        """Trial ``j`` ran with ``theta``; ``theta_next`` is what the next trial will use."""


class CallbackObserver:
    """An observer from a plain function ``f(j, theta, theta_next, trial)``."""

    def __init__(self, fn: Callable[[int, np.ndarray, np.ndarray, TrialResult], None]) -> None:
        self.fn = fn

    def on_trial(self, j: int, theta: np.ndarray, theta_next: np.ndarray, trial: TrialResult) -> None:
        self.fn(j, theta, theta_next, trial)


class StopRule(Protocol):
    """Decides after each (non-aborted) trial whether learning should stop."""

    def feed(self, j: int, e: np.ndarray) -> None:
        """Take trial j's sampled error into the rule's history (also used on resume)."""

    def check(self, j: int, e: np.ndarray) -> str | None:
        """Feed trial j and return a reason to stop, or None to go on."""


def _rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.asarray(e, dtype=float) ** 2, axis=0))


class NormDivergence:
    """Stop when ``||e_j||_2`` exceeds ``factor`` times the smallest error norm so far.

    The smallest norm is floored at ``floor`` times the first trial's (so that an error
    that reached rounding level does not count as divergence when it wiggles).
    """

    def __init__(self, factor: float = 10.0, *, floor: float = 1e-6) -> None:
        self.factor = check_positive("factor", factor)
        self.floor = check_positive("floor", floor)
        self.best = math.inf
        self.first: float | None = None

    def feed(self, j: int, e: np.ndarray) -> None:
        norm = float(np.linalg.norm(e))
        if self.first is None:
            self.first = norm
        self.best = min(self.best, norm)

    def check(self, j: int, e: np.ndarray) -> str | None:
        norm = float(np.linalg.norm(e))
        first = norm if self.first is None else self.first
        best = self.best
        self.feed(j, e)
        if norm > self.factor * max(best, self.floor * first) and math.isfinite(best):
            return (f"diverged at trial {j}: ||e||_2 = {norm:.4g} > {self.factor:g} x best so far "
                    f"{best:.4g}")
        return None


class RmsGrowth:
    """Stop when the RMS of e[k] of any axis exceeds ``factor`` times the first trial's.

    Parameters
    ----------
    factor : float
        Growth that counts as divergence (> 0). Default 10.
    axis_names : sequence of str, optional
        For the message.
    floor : float
        The first trial's RMS is floored at this value per axis (default 1e-12).
    """

    def __init__(self, factor: float = 10.0, *, axis_names: Sequence[str] | None = None,
                 floor: float = 1e-12) -> None:
        self.factor = check_positive("factor", factor)
        self.floor = check_positive("floor", floor)
        self.axis_names = None if axis_names is None else tuple(axis_names)
        self.first: np.ndarray | None = None

    def feed(self, j: int, e: np.ndarray) -> None:
        if self.first is None:
            self.first = _rms(e)

    def check(self, j: int, e: np.ndarray) -> str | None:
        rms = _rms(e)
        self.feed(j, e)
        grown = rms > self.factor * np.maximum(self.first, self.floor)
        if np.any(grown):
            names = self.axis_names or tuple(f"e{i}" for i in range(rms.size))
            what = ", ".join(f"{n} {a:.4g} vs {b:.4g}" for n, a, b, g in zip(names, rms, self.first, grown) if g)
            return f"RMS e[k] grew more than {self.factor:g}x over the first trial's at trial {j} ({what}); stopped"
        return None


def _rms_cols(x: np.ndarray | None, n: int) -> np.ndarray:
    if x is None:
        return np.full(n, np.nan)
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.mean(a**2, axis=0))


@dataclass
class ILCResult:
    """Record of a learning run (:attr:`LearningOutcome.record`).

    Attributes
    ----------
    thetas : ndarray (n_run, n_theta)
        ``thetas[j]`` is the parameter vector used in the j-th trial run.
    theta_next : ndarray (n_theta,)
        Parameters after the last learning update (for the next trial).
    rms_ek, rms_et : ndarray (n_run, n_y)
        RMS of the sampled errors e[k] and of the fine-grid errors e(t) per trial and axis
        (NaN where the runner gives no fine grid, or for aborted trials).
    aborted : ndarray of bool (n_run,)
    trials : list of TrialResult
        The kept trials (see ``keep_trials`` of :func:`learn`).
    stopped_early : bool
    stop_reason : str or None
    report : LearnerReport
        The learner's report (anything with ``as_dict()``).
    names : tuple of str or None
        Parameter names (None for a learner without named parameters, e.g. the lifted
        learner, whose "parameters" are the N n_u samples of f).
    axis_names : tuple of str
    kept_indices : list of int
        Trial indices of ``trials``.
    reference_specific : bool
        True when the learned result applies only to the reference it was learned on
        (:class:`sdff.lifted_ilc.LiftedILC`); False for basis-function learners.
    """

    thetas: np.ndarray
    theta_next: np.ndarray
    rms_ek: np.ndarray
    rms_et: np.ndarray
    aborted: np.ndarray
    trials: list
    stopped_early: bool
    stop_reason: str | None
    report: Any
    names: tuple[str, ...] | None
    axis_names: tuple[str, ...]
    kept_indices: list = field(default_factory=list)
    reference_specific: bool = False

    @property
    def n_trials(self) -> int:
        """Number of trials run."""
        return self.thetas.shape[0]

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly per-trial records and the convergence report."""
        def num(x: float) -> float | None:
            return None if not np.isfinite(x) else float(x)

        trials = []
        for j in range(self.n_trials):
            rec = {
                "rms_ek": {a: num(self.rms_ek[j, i]) for i, a in enumerate(self.axis_names)},
                "rms_et": {a: num(self.rms_et[j, i]) for i, a in enumerate(self.axis_names)},
                "aborted": bool(self.aborted[j]),
            }
            if self.names is not None:
                rec["theta"] = {n: float(v) for n, v in zip(self.names, self.thetas[j])}
            trials.append(rec)
        out: dict[str, Any] = {"trials": trials}
        if self.names is not None:
            out["theta_final"] = {n: float(v) for n, v in zip(self.names, self.theta_next)}
        out["reference_specific"] = bool(self.reference_specific)
        out["convergence"] = {**self.report.as_dict(), "stopped_early": self.stopped_early,
                              "stop_reason": self.stop_reason, "n_trials": self.n_trials}
        return out


class TrialLog:
    """The observer :func:`learn` always runs: per-trial parameters, RMS errors, kept trials.

    Parameters
    ----------
    learner : Learner
        For the shapes (N, n_y) the trials must have.
    axis_names : tuple of str
        Output names.
    keep_trials : {"all", "first_last", "none"}
        Which :class:`TrialResult` objects to keep (memory).
    callback : callable(j, theta_j, trial), optional
        Called after each trial that did not abort.
    """

    def __init__(self, learner: Learner, axis_names: tuple[str, ...], keep_trials: str = "none",
                 callback: Callable[[int, np.ndarray, TrialResult], None] | None = None) -> None:
        if keep_trials not in ("all", "first_last", "none"):
            raise ValueError(f"keep_trials must be 'all', 'first_last' or 'none'; got {keep_trials!r}")
        self.learner, self.axis_names, self.keep, self.callback = learner, axis_names, keep_trials, callback
        self.thetas: list[np.ndarray] = []
        self.ek: list[np.ndarray] = []
        self.et: list[np.ndarray] = []
        self.aborted: list[bool] = []
        self.kept: list[TrialResult] = []
        self.kept_idx: list[int] = []
        self.first: int | None = None
        self.last: TrialResult | None = None

    def on_trial(self, j: int, theta: np.ndarray, theta_next: np.ndarray, trial: TrialResult) -> None:
        N, n_y = self.learner.N, self.learner.n_y
        if not trial.aborted and trial.e.shape != (N, n_y):
            raise ValueError(f"trial.e must have shape ({N}, {n_y}); got {trial.e.shape}")
        self.first = j if self.first is None else self.first
        self.thetas.append(theta.copy())
        self.aborted.append(bool(trial.aborted))
        self.ek.append(np.full(n_y, np.nan) if trial.aborted else _rms_cols(trial.e, n_y))
        self.et.append(np.full(n_y, np.nan) if trial.aborted else _rms_cols(trial.e_fine, n_y))
        if self.keep == "all" or (self.keep == "first_last" and j == self.first):
            self.kept.append(trial)
            self.kept_idx.append(j)
        self.last = trial
        if self.callback is not None and not trial.aborted:
            self.callback(j, theta.copy(), trial)

    def result(self, theta_next: np.ndarray, stop_reason: str | None) -> ILCResult:
        """The record, once the loop has ended."""
        last_j = (self.first or 0) + len(self.thetas) - 1
        if self.keep == "first_last" and self.kept_idx and self.kept_idx[-1] != last_j:
            self.kept.append(self.last)
            self.kept_idx.append(last_j)
        n_y = self.learner.n_y
        return ILCResult(
            thetas=np.array(self.thetas), theta_next=np.array(theta_next, dtype=float, copy=True),
            rms_ek=np.array(self.ek).reshape(-1, n_y), rms_et=np.array(self.et).reshape(-1, n_y),
            aborted=np.array(self.aborted, dtype=bool), trials=self.kept, stopped_early=stop_reason is not None,
            stop_reason=stop_reason, report=self.learner.report, names=self.learner.names,
            axis_names=self.axis_names, kept_indices=self.kept_idx,
            reference_specific=bool(self.learner.reference_specific))


@dataclass
class LearningOutcome:
    """How a learning loop ended.

    Attributes
    ----------
    status : str
        ``"completed"``, ``"aborted"`` (a trial was aborted), ``"diverged"`` (a stop
        rule), or ``"non_finite"`` (the update produced non-finite parameters).
    stop_reason : str or None
    trials_run : int
        Trials run by this call (not counting replayed ones).
    next_trial : int
        Index of the next trial.
    theta : ndarray
        The parameters the next trial would use.
    record : ILCResult or None
        Parameters, RMS errors and abort flags of the trials run.
    """

    status: str
    stop_reason: str | None
    trials_run: int
    next_trial: int
    theta: np.ndarray
    record: ILCResult | None = None


def _check_loop(runner: PlantRunner, learner: Any, axis_names: Sequence[str] | None,
                observers: list) -> tuple[str, ...]:
    """The runner and the learner fit each other; the observers observe; the output names."""
    if not isinstance(runner, PlantRunner):
        raise TypeError("runner must implement the PlantRunner protocol (Ts, n_samples, run_trial); "
                        f"got {type(runner).__name__}")
    check_learner(learner)
    if int(runner.n_samples) != learner.N:
        raise ValueError(f"runner.n_samples must equal the basis length N={learner.N}; got {runner.n_samples}")
    if learner.Ts is not None and not math.isclose(float(runner.Ts), learner.Ts, rel_tol=1e-9):
        raise ValueError(f"runner.Ts must equal the learning model's dt={learner.Ts}; got {runner.Ts}")
    names = tuple(axis_names) if axis_names is not None else tuple(f"e{i}" for i in range(learner.n_y))
    if len(names) != learner.n_y:
        raise ValueError(f"axis_names must have n_y={learner.n_y} entries; got {len(names)}")
    for o in observers:
        if not callable(getattr(o, "on_trial", None)):
            raise TypeError(f"observers must have on_trial(j, theta, theta_next, trial); got {type(o).__name__}")
    return names


def learn(runner: PlantRunner, learner: Learner, theta0: Any, trials: int, *, first_trial: int = 0,
          stop: StopRule | None = None, observers: Iterable[TrialObserver] = (),
          history: Iterable[np.ndarray] = (), learn_on_stop: bool = True, axis_names: Sequence[str] | None = None,
          keep_trials: str = "none",
          callback: Callable[[int, np.ndarray, TrialResult], None] | None = None) -> LearningOutcome:
    """Run trials ``first_trial .. trials - 1`` of trial-to-trial learning (module docstring).

    Parameters
    ----------
    runner : PlantRunner
        Produces the measured trials; its ``n_samples`` and ``Ts`` must be the learner's.
    learner : Learner
        E.g. :class:`sdff.ilc.NormOptimalILC` (eq. 44).
    theta0 : array_like
        Parameters of trial ``first_trial`` (checked by ``learner.check_parameters``).
    trials : int
        Index one past the last trial to run (the campaign's length).
    first_trial : int
        Index of the first trial to run (> 0 when resuming).
    stop : StopRule, optional
        Default :class:`NormDivergence` (factor 10).
    observers : iterable of TrialObserver
        Called after every trial, in order (after the record, :class:`TrialLog`).
    history : iterable of ndarray
        Sampled errors of the trials before ``first_trial`` (resume), fed to ``stop``.
    learn_on_stop : bool
        Whether the trial that makes ``stop`` fire is still learned from (its
        ``theta_next`` is the update; a resumed campaign continues from it). False keeps
        ``theta_next = theta`` for it.
    axis_names : sequence of str, optional
        Output names of the record (default ``e0, e1, ...``).
    keep_trials : {"all", "first_last", "none"}
        Which TrialResult objects the record keeps.
    callback : callable(j, theta_j, trial), optional
        Called after each trial that did not abort (logging, streaming).

    Returns
    -------
    LearningOutcome
        With the record of the trials run (:class:`ILCResult`).
    """
    trials = check_int("trials", trials, minimum=1)
    first_trial = check_int("first_trial", first_trial, minimum=0)
    observers = list(observers)
    names = _check_loop(runner, learner, axis_names, observers)
    log = TrialLog(learner, names, keep_trials, callback)
    observers.insert(0, log)
    stop = NormDivergence() if stop is None else stop
    for jh, e in enumerate(history):
        stop.feed(jh, np.asarray(e, dtype=float))
    theta = np.array(learner.check_parameters(theta0), dtype=float, copy=True)
    status, reason, j, run = "completed", None, first_trial, 0
    while j < trials:
        trial = runner.run_trial(learner.feedforward(theta))
        if not isinstance(trial, TrialResult):
            raise TypeError(f"runner.run_trial must return a TrialResult; got {type(trial).__name__}")
        run += 1
        if trial.aborted:
            for o in observers:
                o.on_trial(j, theta, theta.copy(), trial)
            status, reason = "aborted", f"trial {j} aborted: {trial.abort_reason}; not learning from it"
            j += 1
            break
        why = stop.check(j, trial.e)
        new = theta.copy() if why is not None and not learn_on_stop else np.asarray(learner.update(theta, trial.e),
                                                                                     dtype=float)
        finite = bool(np.all(np.isfinite(new)))
        for o in observers:
            o.on_trial(j, theta, new if finite else theta.copy(), trial)
        j += 1
        if why is not None:
            status, reason = "diverged", why
            theta = new if finite else theta
            break
        if not finite:
            status, reason = "non_finite", f"non-finite parameters after trial {j - 1}"
            break
        theta = new
    return LearningOutcome(status=status, stop_reason=reason, trials_run=run, next_trial=j, theta=theta,
                           record=log.result(theta, reason))
