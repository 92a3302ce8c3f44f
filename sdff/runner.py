"""Plant runners: anything that turns a feedforward ``u_ff`` into a measured trial.

The ILC loop (:func:`sdff.learning.learn`) talks only to the small :class:`PlantRunner`
protocol, so the same learning code runs against

* :class:`LinearPlantRunner` -- the exact linear sampled-data simulator
  (:func:`sdff.simulate.simulate_sampled_data` with a discrete feedback controller);
* :class:`DiscretePlantRunner` -- a purely discrete plant in closed loop (for tests in
  which the basis represents the plant's inverse exactly);
* the MuJoCo emulator (``hil``), written against this protocol.

Writing a runner
----------------
Provide ``Ts``, ``n_samples`` and ``run_trial(u_ff) -> TrialResult``. ``u_ff`` has shape
``(n_samples, n_u)`` and sample ``k`` is held on ``[k Ts, (k+1) Ts)``. Fill
``TrialResult.e`` with the sampled errors ``e[k] = r(k Ts) - y(k Ts)``; fill ``e_fine``
(and ``t_fine``) with the errors on the fine evaluation grid when the runner has them.
If the trial had to be stopped (safety limits, NaN, ...), return
``TrialResult(..., aborted=True, abort_reason="...")``: the learning loop records it,
never learns from it, and stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sdff._validation import check_finite_array, check_int, check_positive, check_signal

__all__ = ["TrialResult", "PlantRunner", "LinearPlantRunner", "DiscretePlantRunner", "check_u_ff"]


@dataclass
class TrialResult:
    """One measured trial.

    Attributes
    ----------
    e : ndarray, shape (N, n_y)
        Sampled tracking errors ``e[k]`` (may hold NaN after ``k`` when aborted).
    u_ff : ndarray, shape (N, n_u)
        The feedforward that was applied.
    y, u : ndarray, optional
        Sampled outputs ``y[k]`` (N, n_y) and total inputs ``u[k]`` (N, n_u).
    t : ndarray, optional
        Sample times (N,).
    e_fine, y_fine : ndarray, optional
        Errors / outputs on the fine grid (N * fine, n_y): the paper's e(t).
    t_fine : ndarray, optional
        Fine-grid times.
    aborted : bool
        True if the trial was stopped early (e.g. a safety abort of the emulator).
    abort_reason : str or None
        Why, when aborted.
    info : dict
        Anything else the runner wants to report (JSON-friendly preferred).
    """

    e: np.ndarray
    u_ff: np.ndarray
    y: np.ndarray | None = None
    u: np.ndarray | None = None
    t: np.ndarray | None = None
    e_fine: np.ndarray | None = None
    y_fine: np.ndarray | None = None
    t_fine: np.ndarray | None = None
    aborted: bool = False
    abort_reason: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.e = np.asarray(self.e, dtype=float)
        if self.e.ndim == 1:
            self.e = self.e[:, None]
        if self.e.ndim != 2:
            raise ValueError(f"e must have shape (N, n_y); got shape {self.e.shape}")
        self.u_ff = np.asarray(self.u_ff, dtype=float)
        if self.u_ff.ndim == 1:
            self.u_ff = self.u_ff[:, None]
        if self.aborted and not self.abort_reason:
            self.abort_reason = "aborted (no reason given)"
        if not self.aborted and not np.all(np.isfinite(self.e)):
            raise ValueError(
                "e must be finite for a trial that was not aborted; got non-finite errors "
                "(return aborted=True with an abort_reason instead)"
            )
        if self.e_fine is not None:
            self.e_fine = np.asarray(self.e_fine, dtype=float)
            if self.e_fine.ndim == 1:
                self.e_fine = self.e_fine[:, None]

    @property
    def n_samples(self) -> int:
        """N."""
        return self.e.shape[0]


@runtime_checkable
class PlantRunner(Protocol):
    """A machine (simulated or emulated) that runs one trial for a given feedforward.

    Attributes
    ----------
    Ts : float
        Controller sampling time.
    n_samples : int
        Samples per trial N.
    """

    Ts: float
    n_samples: int

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Run one trial with ``u_ff`` of shape (n_samples, n_u) and return its measurements."""
        ...


def check_u_ff(u_ff: Any, n_samples: int, n_u: int) -> np.ndarray:
    """Validate a feedforward signal: finite, shape (n_samples, n_u) ((N,) accepted if n_u = 1)."""
    return check_signal("u_ff", u_ff, n_samples, n_u, dims=("n_samples", "n_u"))


class LinearPlantRunner:
    """The exact linear sampled-data loop as a :class:`PlantRunner`.

    Parameters
    ----------
    plant : control.StateSpace or TransferFunction
        Continuous plant (n_u inputs, n_y outputs), e.g. ``beam_model().G_c``.
    Ts : float
        Controller sampling time.
    n_samples : int
        Samples per trial.
    reference : Reference or Trajectory
        The (trial-invariant) reference.
    controller : control.StateSpace, optional
        Discrete feedback (dt = Ts), e.g. ``design_beam_feedback(beam).K``.
    fine : int, default 8
        Fine-grid factor for e(t) (1/1024 s for Ts = 1/128 s).
    """

    def __init__(self, plant: Any, Ts: float, n_samples: int, *, reference: Any,
                 controller: Any = None, fine: int = 8):
        self.plant = plant
        self.Ts = check_positive("Ts", Ts)
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        self.fine = check_int("fine", fine, minimum=1)
        if reference is None:
            raise ValueError("reference must be a Reference or trajectory; got None")
        self.reference = reference
        self.controller = controller
        import control  # imported here: the protocol and TrialResult need only numpy

        self.n_u = int(control.ss(plant).ninputs)

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Simulate one trial; a non-finite simulation is returned as an aborted trial."""
        from sdff.simulate import simulate_sampled_data

        u = check_u_ff(u_ff, self.n_samples, self.n_u)
        try:
            res = simulate_sampled_data(
                self.plant, self.Ts, self.n_samples, u_ff=u, reference=self.reference,
                fine=self.fine, controller=self.controller,
            )
        except FloatingPointError as exc:
            import control

            n_y = int(control.ss(self.plant).noutputs)
            return TrialResult(e=np.full((self.n_samples, n_y), np.nan), u_ff=u, aborted=True,
                               abort_reason=f"simulation failed: {exc}")
        return TrialResult(
            e=res.e, u_ff=u, y=res.y, u=res.u, t=res.t, e_fine=res.e_fine, y_fine=res.y_fine,
            t_fine=res.t_fine,
        )


class DiscretePlantRunner:
    """A discrete plant (dt = Ts) in closed loop with a discrete controller.

    ``y[k] = G_d u[k]``, ``e[k] = r[k] - y[k]``, ``u[k] = u_ff[k] + K e[k]`` (no fine
    grid: ``e_fine`` is None). Useful where the basis must represent the plant's inverse
    exactly, e.g. a plant whose inverse is ``M xi_bd^2``.

    Parameters
    ----------
    plant : control.StateSpace or TransferFunction
        Discrete plant with dt = Ts and D = 0 (strictly proper) when a controller is used.
    r : ndarray, shape (N, n_y)
        Sampled reference ``r[k]``.
    controller : control.StateSpace, optional
        Discrete feedback, dt = Ts.
    """

    def __init__(self, plant: Any, r: Any, *, controller: Any = None):
        import control

        G = control.ss(plant)
        if not G.isdtime(strict=True) or G.dt is True:
            raise ValueError(f"plant must be discrete with a numeric dt; got dt={G.dt!r}")
        self.Ts = float(G.dt)
        R = check_finite_array("r", r)
        if R.ndim == 1:
            R = R[:, None]
        if R.ndim != 2 or R.shape[1] != G.noutputs:
            raise ValueError(f"r must have shape (N, n_y={G.noutputs}); got shape {R.shape}")
        self.r = R
        self.n_samples = R.shape[0]
        self.G = G
        self.K = None
        if controller is not None:
            K = control.ss(controller)
            if not K.isdtime(strict=True) or not np.isclose(float(K.dt), self.Ts, rtol=1e-12):
                raise ValueError(f"controller must be discrete with dt=Ts={self.Ts}; got dt={K.dt!r}")
            if K.ninputs != G.noutputs or K.noutputs != G.ninputs:
                raise ValueError(
                    f"controller must map n_y={G.noutputs} errors to n_u={G.ninputs} inputs; got "
                    f"{K.ninputs} inputs and {K.noutputs} outputs"
                )
            if np.any(np.asarray(G.D) != 0):
                raise ValueError("plant must be strictly proper (D = 0) when a controller closes the loop")
            self.K = K

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Simulate one trial from rest."""
        G = self.G
        N = self.n_samples
        u_ff = check_u_ff(u_ff, N, G.ninputs)
        A, B, C, D = (np.asarray(M, float) for M in (G.A, G.B, G.C, G.D))
        x = np.zeros(A.shape[0])
        y = np.zeros((N, G.noutputs))
        u = np.zeros((N, G.ninputs))
        if self.K is not None:
            Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in (self.K.A, self.K.B, self.K.C, self.K.D))
            xk = np.zeros(Ak.shape[0])
        for k in range(N):
            yk = C @ x
            if self.K is not None:
                ek = self.r[k] - yk
                uk = u_ff[k] + Ck @ xk + Dk @ ek
                xk = Ak @ xk + Bk @ ek
            else:
                uk = u_ff[k]
                yk = yk + D @ uk
            y[k] = yk
            u[k] = uk
            x = A @ x + B @ uk
        if not np.all(np.isfinite(y)):
            return TrialResult(e=np.full_like(y, np.nan), u_ff=u_ff, aborted=True,
                               abort_reason="simulation produced non-finite outputs")
        return TrialResult(e=self.r - y, u_ff=u_ff, y=y, u=u, t=np.arange(N) * self.Ts)
