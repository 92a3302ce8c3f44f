"""The trial-to-trial learning loop, with pluggable stop rules and observers.

One loop for every plant runner (linear simulator, MuJoCo emulator in process, batched,
over UDP) and every learner that offers ``feedforward(theta)`` and ``update(theta, e)``
(the norm-optimal ILC of :mod:`sdff.ilc`, eq. 44: ``theta_{j+1} = Q theta_j + L e_j``):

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
(:meth:`StopRule.feed`) so that it decides as an uninterrupted loop would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Protocol, Sequence, runtime_checkable

import numpy as np

from sdff._validation import check_int, check_positive
from sdff.runner import PlantRunner, TrialResult

__all__ = ["Learner", "TrialObserver", "StopRule", "NormDivergence", "RmsGrowth", "LearningOutcome",
           "learn", "CallbackObserver"]


@runtime_checkable
class Learner(Protocol):
    """What the loop needs of a learning law."""

    def feedforward(self, theta: Any) -> np.ndarray:
        """The feedforward ``u_ff`` (N, n_u) of the parameters."""

    def update(self, theta: Any, e: Any) -> np.ndarray:
        """The next parameters from this trial's sampled error e (N, n_y)."""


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
    """

    status: str
    stop_reason: str | None
    trials_run: int
    next_trial: int
    theta: np.ndarray


def learn(runner: PlantRunner, learner: Learner, theta0: Any, trials: int, *, first_trial: int = 0,
          stop: StopRule | None = None, observers: Iterable[TrialObserver] = (),
          history: Iterable[np.ndarray] = (), learn_on_stop: bool = True) -> LearningOutcome:
    """Run trials ``first_trial .. trials - 1`` of trial-to-trial learning (module docstring).

    Parameters
    ----------
    runner : PlantRunner
        Produces the measured trials.
    learner : Learner
        ``feedforward(theta)`` and ``update(theta, e)``, e.g. :class:`sdff.ilc.NormOptimalILC`.
    theta0 : array_like
        Parameters of trial ``first_trial``.
    trials : int
        Index one past the last trial to run (the campaign's length).
    first_trial : int
        Index of the first trial to run (> 0 when resuming).
    stop : StopRule, optional
        Default :class:`NormDivergence` (factor 10).
    observers : iterable of TrialObserver
        Called after every trial, in order.
    history : iterable of ndarray
        Sampled errors of the trials before ``first_trial`` (resume), fed to ``stop``.
    learn_on_stop : bool
        Whether the trial that makes ``stop`` fire is still learned from (its
        ``theta_next`` is the update; a resumed campaign continues from it). False keeps
        ``theta_next = theta`` for it.

    Returns
    -------
    LearningOutcome
    """
    trials = check_int("trials", trials, minimum=1)
    first_trial = check_int("first_trial", first_trial, minimum=0)
    if not isinstance(runner, PlantRunner):
        raise TypeError("runner must implement the PlantRunner protocol (Ts, n_samples, run_trial); "
                        f"got {type(runner).__name__}")
    if not (callable(getattr(learner, "feedforward", None)) and callable(getattr(learner, "update", None))):
        raise TypeError(f"learner must have feedforward(theta) and update(theta, e); got {type(learner).__name__}")
    observers = list(observers)
    for o in observers:
        if not callable(getattr(o, "on_trial", None)):
            raise TypeError(f"observers must have on_trial(j, theta, theta_next, trial); got {type(o).__name__}")
    stop = NormDivergence() if stop is None else stop
    for jh, e in enumerate(history):
        stop.feed(jh, np.asarray(e, dtype=float))
    theta = np.array(theta0, dtype=float, copy=True)
    status, reason = "completed", None
    j = first_trial
    run = 0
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
        if why is not None and not learn_on_stop:
            new = theta.copy()
        else:
            new = np.asarray(learner.update(theta, trial.e), dtype=float)
        finite = bool(np.all(np.isfinite(new)))
        for o in observers:
            o.on_trial(j, theta, new if finite else theta.copy(), trial)
        j += 1
        if why is not None:
            status, reason = "diverged", why
            if finite:
                theta = new
            break
        if not finite:
            status, reason = "non_finite", f"non-finite parameters after trial {j - 1}"
            break
        theta = new
    return LearningOutcome(status=status, stop_reason=reason, trials_run=run, next_trial=j, theta=theta)
