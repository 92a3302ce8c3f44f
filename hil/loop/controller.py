"""The controller block: 128 Hz sampling, static decoupling, discrete feedback and ZOH.

One implementation, used by every runner (in-process, batched, and the UDP client):

* sample k reads the *measured* MIMO sensors ``(y_1, y_2)`` of tick ``k F`` (``F = Ts /
  tick``, 8 for the paper's 128 Hz controller on 1024 Hz I/O), before the command of
  period k acts;
* the decoupled output is ``T_y (y_1, y_2)`` = ``(y, R_z)``, the error ``e[k] = r(k Ts) -
  T_y y``;
* the discrete feedback ``K`` (dt = Ts) gives ``u_fb[k]``; the total decoupled command is
  ``u[k] = u_ff[k] + u_fb[k]`` in ``(F_y, T_z)``;
* ``T_u`` maps it to the two MIMO actuator forces (the third coil carries no command), and
  the currents ``T_u u[k] / k_f`` are held for the F ticks of period k (zero-order hold).

No computation delay is modelled here (the command of sample k acts from t = k Ts on); a
delay belongs to the plant (its realism effects), where every runner gets it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdff._validation import check_finite_array, check_int, check_integer_ratio, check_positive
from sdff.trajectory import as_reference

from hil.model.beam import IO_TICK, BeamParameters, decoupling_matrices
from hil.model.conditions import CONTROL_TS

__all__ = ["ControllerBlock", "controller_matrices", "SampleLog"]


def controller_matrices(controller: Any, Ts: float) -> tuple[np.ndarray, ...] | None:
    """``(A, B, C, D)`` of a discrete 2x2 feedback ``(e_y, e_rz) -> (F_y, T_z)`` with dt = Ts.

    ``None`` passes through (no feedback); a tuple ``(A, B, C, D)`` of arrays is taken as
    the realisation of a system with dt = Ts; anything else is checked and converted with
    python-control.
    """
    if controller is None:
        return None
    if isinstance(controller, tuple) and len(controller) == 4:
        mats = tuple(check_finite_array(f"controller[{i}]", M) for i, M in enumerate(controller))
        A, B, C, D = (np.atleast_2d(M) for M in mats)
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, 2) or C.shape != (2, n) or D.shape != (2, 2):
            raise ValueError(f"controller (A, B, C, D) must have shapes (n, n), (n, 2), (2, n), (2, 2); got "
                             f"{A.shape}, {B.shape}, {C.shape}, {D.shape}")
        return A, B, C, D
    import control

    try:
        K = control.ss(controller)
    except Exception as exc:  # python-control raises several types for non-systems
        raise TypeError(f"controller must be a discrete LTI system (python-control) or None; "
                        f"got {type(controller).__name__}: {exc}") from None
    if not control.isdtime(K, strict=True) or not np.isclose(float(K.dt), Ts, rtol=1e-12):
        raise ValueError(f"controller must be discrete with dt=Ts={Ts!r}; got dt={K.dt!r}")
    if K.ninputs != 2 or K.noutputs != 2:
        raise ValueError(f"controller must be 2x2 (e_y, e_rz) -> (F_y, T_z); got {K.noutputs}x{K.ninputs}")
    return tuple(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))


class SampleLog:
    """What the controller saw and did at each sample of a trial (arrays of N rows)."""

    def __init__(self, N: int, nk: int) -> None:
        self.Z = np.zeros((N, nk + 7))  # [x_K, r (2), i_ff (3), y_1, y_2] per sample
        self.n = 0                       # samples taken


class ControllerBlock:
    """The sampled controller of the machine (see the module docstring).

    Parameters
    ----------
    controller : control.StateSpace or None
        Discrete feedback with dt = Ts from ``(e_y, e_rz)`` to ``(F_y, T_z)``; None for
        feedforward only.
    params : BeamParameters, optional
        Nominal geometry (for ``T_u``, ``T_y``), the MIMO channels and the force
        constant the controller assumes.
    Ts : float
        Controller sampling time; an integer multiple of ``tick``.
    tick : float
        I/O tick of the plant.
    n_actuators, n_sensors : int
        Channel counts of the machine (3 and 5).
    """

    def __init__(self, controller: Any = None, params: BeamParameters | None = None, *,
                 Ts: float = CONTROL_TS, tick: float = IO_TICK, n_actuators: int = 3,
                 n_sensors: int = 5) -> None:
        self.params = BeamParameters() if params is None else params
        if not isinstance(self.params, BeamParameters):
            raise TypeError(f"params must be a BeamParameters or None; got params={params!r}")
        self.Ts = check_positive("Ts", Ts)
        self.tick = check_positive("tick", tick)
        self.ticks_per_sample = check_integer_ratio("Ts", self.Ts, "tick", self.tick)
        self.controller = controller
        self.mats = controller_matrices(controller, self.Ts)
        self.T_u, self.T_y = decoupling_matrices(self.params)
        self.mimo_actuators = np.array(self.params.mimo_actuators)
        self.mimo_sensors = tuple(int(s) for s in self.params.mimo_sensors)
        if max(self.mimo_sensors) >= n_sensors or max(self.params.mimo_actuators) >= n_actuators:
            raise ValueError(f"params' MIMO channels must exist on the machine ({n_actuators} actuators, "
                             f"{n_sensors} sensors); got actuators {self.params.mimo_actuators}, "
                             f"sensors {self.params.mimo_sensors}")
        self.n_actuators = n_actuators
        kf = self.params.force_constant
        # decoupled command (F_y, T_z) -> currents of all actuators (n_act,)
        c2i = np.zeros((n_actuators, 2))
        c2i[self.mimo_actuators, :] = self.T_u / kf
        self.command_to_currents = c2i
        if self.mats is None:
            Ak, Bk, Ck, Dk = np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.zeros((2, 2))
        else:
            Ak, Bk, Ck, Dk = self.mats
        self.nk = nk = Ak.shape[0]
        T_y = self.T_y
        # one fused matrix per sample: z = [x_K, r(2), i_ff(3), y_1, y_2] -> [currents (n_act), x_K next]
        self._M = np.block([
            [c2i @ Ck, c2i @ Dk, np.eye(n_actuators), -c2i @ Dk @ T_y],
            [Ak, Bk, np.zeros((nk, n_actuators)), -Bk @ T_y],
        ])
        self._Ck, self._Dk = Ck, Dk
        self._N = 0
        self.log: SampleLog | None = None

    # ------------------------------------------------------------------ a trial
    def start(self, r: np.ndarray, u_ff: np.ndarray) -> None:
        """Start a trial from rest: reference samples ``r`` (N, 2) and feedforward ``u_ff`` (N, 2)."""
        N = r.shape[0]
        log = SampleLog(N, self.nk)
        nk = self.nk
        log.Z[:, nk:nk + 2] = r
        log.Z[:, nk + 2:nk + 2 + self.n_actuators] = u_ff @ self.command_to_currents.T
        self.log = log
        self._N = N

    def sample(self, k: int, measured: Any) -> np.ndarray:
        """Sample k: the measured sensors (5,) of tick k F in, the currents (n_act,) to hold out.

        The row k of the sample log is the controller's input vector
        ``[x_K, r(k Ts), T_u u_ff[k] / k_f, y_1, y_2]``; one matrix product gives the
        currents and the next controller state.
        """
        log = self.log
        zk = log.Z[k]
        m0, m1 = self.mimo_sensors
        zk[-2] = measured[m0]
        zk[-1] = measured[m1]
        out = self._M @ zk
        nk = self.nk
        if nk and k + 1 < self._N:
            log.Z[k + 1, :nk] = out[self.n_actuators:]
        log.n = k + 1
        return out[:self.n_actuators]

    def signals(self, n_done: int | None = None) -> dict[str, np.ndarray]:
        """The trial's controller signals, vectorised from the log (NaN for samples not taken).

        Returns
        -------
        dict
            ``e`` (N, 2) the error the controller saw, ``u_fb`` and ``u`` (N, 2) the
            feedback and total decoupled command, ``i_cmd`` (N, n_act) the commanded
            currents before the amplifier.
        """
        log = self.log
        N = log.Z.shape[0]
        n = log.n if n_done is None else n_done
        nk = self.nk
        out = {k: np.full((N, 2), np.nan) for k in ("e", "u_fb", "u")}
        out["i_cmd"] = np.full((N, self.n_actuators), np.nan)
        if n:
            Z = log.Z[:n]
            e = Z[:, nk:nk + 2] - Z[:, -2:] @ self.T_y.T
            u_fb = Z[:, :nk] @ self._Ck.T + e @ self._Dk.T
            out["e"][:n] = e
            out["u_fb"][:n] = u_fb
            out["i_cmd"][:n] = (Z @ self._M.T)[:, :self.n_actuators]
        return out

    def reference_samples(self, reference: Any, N: int) -> tuple[np.ndarray, np.ndarray]:
        """The reference at the samples (N, 2) and on the tick grid (N F, 2)."""
        N = check_int("n_samples", N, minimum=1)
        ref = as_reference(reference, 2)
        if ref is None:
            raise ValueError("reference must be a two-axis Reference (y, R_z); got None")
        t = np.arange(N) * self.Ts
        t_fine = np.arange(N * self.ticks_per_sample) * self.tick
        return ref.derivative(t, 0), ref.derivative(t_fine, 0)

    @staticmethod
    def check_u_ff(u_ff: Any, N: int) -> np.ndarray:
        """``u_ff`` as a finite (N, 2) array (zeros for None)."""
        if u_ff is None:
            return np.zeros((N, 2))
        u = check_finite_array("u_ff", u_ff)
        if u.shape != (N, 2):
            raise ValueError(f"u_ff must have shape (n_samples, 2)=({N}, 2); got shape {u.shape}")
        return u
