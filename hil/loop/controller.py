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

from hil.model.machine import Machine, load_machine

__all__ = ["ControllerBlock", "controller_matrices", "SampleLog"]


def controller_matrices(controller: Any, Ts: float, n_axes: int = 2) -> tuple[np.ndarray, ...] | None:
    """``(A, B, C, D)`` of a discrete ``n_axes`` x ``n_axes`` feedback (errors -> decoupled inputs), dt = Ts.

    ``None`` passes through (no feedback); a tuple ``(A, B, C, D)`` of arrays is taken as
    the realisation of a system with dt = Ts; anything else is checked and converted with
    python-control.
    """
    if controller is None:
        return None
    p = n_axes
    if isinstance(controller, tuple) and len(controller) == 4:
        mats = tuple(check_finite_array(f"controller[{i}]", M) for i, M in enumerate(controller))
        A, B, C, D = (np.atleast_2d(M) for M in mats)
        n = A.shape[0]
        if A.shape != (n, n) or B.shape != (n, p) or C.shape != (p, n) or D.shape != (p, p):
            raise ValueError(f"controller (A, B, C, D) must have shapes (n, n), (n, {p}), ({p}, n), ({p}, {p}); got "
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
    if K.ninputs != p or K.noutputs != p:
        raise ValueError(f"controller must be {p}x{p} (the machine's axes -> its decoupled inputs); "
                         f"got {K.noutputs}x{K.ninputs}")
    return tuple(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))


class SampleLog:
    """What the controller saw and did at each sample of a trial (arrays of N rows)."""

    def __init__(self, N: int, width: int) -> None:
        self.Z = np.zeros((N, width))  # [x_K, r (n_axes), i_ff (n_act), y_mimo (n_mimo)] per sample
        self.n = 0                       # samples taken


class ControllerBlock:
    """The sampled controller of the machine (see the module docstring).

    Parameters
    ----------
    controller : control.StateSpace or None
        Discrete feedback with dt = Ts from the axes' errors to the decoupled inputs (the
        beam's ``(e_y, e_rz) -> (F_y, T_z)``); None for feedforward only.
    machine : Machine, builder parameters or None
        The machine description (:mod:`hil.model.machine`): the decoupling ``T_u`` /
        ``T_y``, the MIMO channels, the force constants the controller assumes, the
        channel counts. Anything else is the default machine built with these parameters of its
        builder; None its nominal build.
    Ts : float, optional
        Controller sampling time (default the machine's); an integer multiple of ``tick``.
    tick : float, optional
        I/O tick of the plant (default the machine's).
    n_actuators, n_sensors : int, optional
        Channel counts of the plant, when given checked against the machine's.
    """

    def __init__(self, controller: Any = None, machine: Any = None, *,
                 Ts: float | None = None, tick: float | None = None, n_actuators: int | None = None,
                 n_sensors: int | None = None) -> None:
        mach = machine if isinstance(machine, Machine) else load_machine(None, machine)
        self.machine = mach
        self.params = mach.params
        self.Ts = check_positive("Ts", mach.control_ts if Ts is None else Ts)
        self.tick = check_positive("tick", mach.tick if tick is None else tick)
        self.ticks_per_sample = check_integer_ratio("Ts", self.Ts, "tick", self.tick)
        for name, got, want in (("n_actuators", n_actuators, mach.n_actuators), ("n_sensors", n_sensors,
                                                                                 mach.n_sensors)):
            if got is not None and got != want:
                raise ValueError(f"{name} must be the machine's {want} ({mach.name}); got {name}={got}")
        self.n_axes = p = mach.n_axes
        self.controller = controller
        self.mats = controller_matrices(controller, self.Ts, p)
        self.T_u, self.T_y = mach.Tu, mach.Ty
        self.mimo_actuators = np.array(mach.mimo_actuators)
        self.mimo_sensors = tuple(int(s) for s in mach.mimo_sensors)
        self.n_actuators = n_act = mach.n_actuators
        kf = np.array([mach.force_constants[i] for i in mach.mimo_actuators])
        # decoupled command (n_axes,) -> currents of all actuators (n_act,)
        c2i = np.zeros((n_act, p))
        c2i[self.mimo_actuators, :] = self.T_u / (kf[0] if np.all(kf == kf[0]) else kf[:, None])
        self.command_to_currents = c2i
        self._M, self._Ck, self._Dk, self.nk = self._fused(self.mats, c2i, self.T_y)
        self._N = 0
        self.log: SampleLog | None = None

    @staticmethod
    def _fused(mats: Any, c2i: np.ndarray, T_y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """One matrix per sample: ``z = [x_K, r, i_ff, y_mimo] -> [currents, x_K next]``."""
        n_act, p = c2i.shape
        if mats is None:
            Ak, Bk, Ck, Dk = np.zeros((0, 0)), np.zeros((0, p)), np.zeros((p, 0)), np.zeros((p, p))
        else:
            Ak, Bk, Ck, Dk = mats
        nk = Ak.shape[0]
        M = np.block([
            [c2i @ Ck, c2i @ Dk, np.eye(n_act), -c2i @ Dk @ T_y],
            [Ak, Bk, np.zeros((nk, n_act)), -Bk @ T_y],
        ])
        return M, Ck, Dk, nk

    # ------------------------------------------------------------------ a trial
    def start(self, r: np.ndarray, u_ff: np.ndarray) -> None:
        """Start a trial from rest: reference samples ``r`` (N, 2) and feedforward ``u_ff`` (N, 2)."""
        N = r.shape[0]
        nk, p = self.nk, self.n_axes
        log = SampleLog(N, nk + p + self.n_actuators + len(self.mimo_sensors))
        log.Z[:, nk:nk + p] = r
        log.Z[:, nk + p:nk + p + self.n_actuators] = u_ff @ self.command_to_currents.T
        self.log = log
        self._N = N

    def sample(self, k: int, measured: Any) -> np.ndarray:
        """Sample k: the measured sensors (n_sensors,) of tick k F in, the currents (n_act,) to hold out.

        The row k of the sample log is the controller's input vector
        ``[x_K, r(k Ts), T_u u_ff[k] / k_f, y_mimo]``; one matrix product gives the
        currents and the next controller state.
        """
        log = self.log
        zk = log.Z[k]
        ms = self.mimo_sensors
        if len(ms) == 2:
            zk[-2] = measured[ms[0]]
            zk[-1] = measured[ms[1]]
        else:
            zk[-len(ms):] = [measured[i] for i in ms]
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
        nk, p, q = self.nk, self.n_axes, len(self.mimo_sensors)
        out = {k: np.full((N, p), np.nan) for k in ("e", "u_fb", "u")}
        out["i_cmd"] = np.full((N, self.n_actuators), np.nan)
        if n:
            Z = log.Z[:n]
            e = Z[:, nk:nk + p] - Z[:, -q:] @ self.T_y.T
            u_fb = Z[:, :nk] @ self._Ck.T + e @ self._Dk.T
            out["e"][:n] = e
            out["u_fb"][:n] = u_fb
            out["i_cmd"][:n] = (Z @ self._M.T)[:, :self.n_actuators]
        return out

    def reference_samples(self, reference: Any, N: int) -> tuple[np.ndarray, np.ndarray]:
        """The reference at the samples (N, n_axes) and on the tick grid (N F, n_axes)."""
        N = check_int("n_samples", N, minimum=1)
        p = self.n_axes
        ref = as_reference(reference, p)
        if ref is None:
            raise ValueError(f"reference must be a {p}-axis Reference {self.machine.axis_names}; got None")
        t = np.arange(N) * self.Ts
        t_fine = np.arange(N * self.ticks_per_sample) * self.tick
        return ref.derivative(t, 0), ref.derivative(t_fine, 0)

    def check_u_ff(self, u_ff: Any, N: int) -> np.ndarray:
        """``u_ff`` as a finite (N, n_axes) array (zeros for None)."""
        p = self.n_axes
        if u_ff is None:
            return np.zeros((N, p))
        u = check_finite_array("u_ff", u_ff)
        if u.shape != (N, p):
            raise ValueError(f"u_ff must have shape (n_samples, {p})=({N}, {p}); got shape {u.shape}")
        return u
