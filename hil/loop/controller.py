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

Your own feedback controller (instead of the PD + notch designed from the machine's
``[feedback]`` table) is taken by :func:`user_feedback`: a python-control ``StateSpace`` or
``TransferFunction`` with one input (the axis's error) and one output (the decoupled input)
per axis, continuous (discretised with the zero-order hold at the machine's control rate) or
discrete at that rate; before any trial the closed loop with the machine's linear model
(``Machine.linear()``, ZOH-discretised) is checked, and an unstable or badly sized controller
is refused with :class:`ControllerRefused`, one line naming the unstable poles or the shapes.
A scenario names it with its ``controller`` key (:func:`load_controller`: a ``.npz`` file of
``A``, ``B``, ``C``, ``D`` and optionally ``dt``, or a ``module:function`` hook).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdff._validation import check_finite_array, check_int, check_integer_ratio, check_positive
from sdff.trajectory import as_reference

from hil.model.machine import Machine, load_machine

__all__ = ["ControllerBlock", "controller_matrices", "SampleLog", "ControllerRefused", "UserFeedback",
           "discretise_controller", "user_feedback", "load_controller", "machine_plant_model", "check_controller_code"]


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

    def set_feedforward(self, k: int, u_ff_k: np.ndarray) -> None:
        """Set the feedforward of sample ``k`` (n_axes,) after :meth:`start` (a stepped trial's action)."""
        nk, p = self.nk, self.n_axes
        self.log.Z[k, nk + p:nk + p + self.n_actuators] = self.command_to_currents @ u_ff_k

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


# ----------------------------------------------------------------------------- your own controller

class ControllerRefused(ValueError):
    """A user's feedback controller cannot run on the machine (its shapes, its rate, or an unstable loop)."""


def _shape_text(K: Any) -> str:
    return f"{K.noutputs} output(s) x {K.ninputs} input(s)"


def discretise_controller(controller: Any, machine: Machine, *, Ts: float | None = None) -> Any:
    """The discrete ``control.StateSpace`` (dt = Ts) of a user's controller, checked for shape and rate.

    Parameters
    ----------
    controller : control.StateSpace, control.TransferFunction or tuple
        Errors of the machine's axes -> its decoupled inputs (one input and one output per axis).
        Continuous (``dt = 0``): discretised with the zero-order hold at ``Ts``; discrete: its
        ``dt`` must be ``Ts``; a tuple ``(A, B, C, D)`` is discrete at ``Ts``.
    machine : Machine
    Ts : float, optional
        The control rate's period (default the machine's ``control_ts``).

    Raises
    ------
    ControllerRefused
        Not an LTI system, the wrong shape, a discrete system at another rate (or with an
        unspecified ``dt=True``).
    """
    import control

    Ts = machine.control_ts if Ts is None else check_positive("Ts", Ts)
    p = machine.n_axes
    want = f"{p} output(s) x {p} input(s) (one per axis {list(machine.axis_names)})"
    if isinstance(controller, tuple) and len(controller) == 4:
        try:
            A, B, C, D = controller_matrices(controller, Ts, p)
        except ValueError as exc:
            raise ControllerRefused(f"controller for machine {machine.name!r}: {exc}") from None
        return control.ss(A, B, C, D, Ts)
    if not isinstance(controller, (control.StateSpace, control.TransferFunction)):
        raise ControllerRefused(f"controller must be a python-control StateSpace or TransferFunction (or a tuple "
                                f"(A, B, C, D)); got {type(controller).__name__}")
    if controller.ninputs != p or controller.noutputs != p:
        raise ControllerRefused(f"controller for machine {machine.name!r} must have {want}; got "
                                f"{_shape_text(controller)}")
    dt = controller.dt
    if dt is True or dt is None:
        raise ControllerRefused(f"controller must be continuous (dt=0) or discrete at the machine's control rate "
                                f"(dt={Ts!r} s); got dt={dt!r} (unspecified sampling time)")
    try:
        Kss = control.ss(controller)
    except ValueError as exc:  # an improper transfer function (a PD without its filter)
        raise ControllerRefused(f"controller for machine {machine.name!r} must be proper (a realisable state space); "
                                f"got {exc}") from None
    if dt == 0:
        K = control.c2d(Kss, Ts, method="zoh")
    elif np.isclose(float(dt), Ts, rtol=1e-9, atol=0.0):
        K = control.ss(Kss.A, Kss.B, Kss.C, Kss.D, Ts)
    else:
        raise ControllerRefused(f"a discrete controller must run at machine {machine.name!r}'s control rate "
                                f"(dt={Ts!r} s, {1 / Ts:g} Hz); got dt={float(dt)!r} s ({1 / float(dt):g} Hz)")
    mats = [np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D)]
    if not all(np.isfinite(M).all() for M in mats):
        raise ControllerRefused(f"controller for machine {machine.name!r} must have finite matrices; got NaN or inf")
    return K


def machine_plant_model(machine: Machine) -> Any:
    """The continuous linear model the closed loop is checked with: inputs -> axes.

    ``Machine.linear()`` (the folder's model) when the machine names one, else MuJoCo's own
    linearisation (:func:`hil.linear.machine_model.mujoco_decoupled_model`).
    """
    if machine.linear_model:
        return machine.linear()
    from hil.linear.machine_model import mujoco_decoupled_model

    return mujoco_decoupled_model(machine)


@dataclass(frozen=True)
class UserFeedback:
    """A user's feedback controller, accepted for a machine by :func:`user_feedback`.

    Stands for :class:`sdff.feedback.FeedbackDesign` where a trial or a campaign uses it:
    ``K`` drives the loop, :meth:`as_dict` goes into the run summary.

    Attributes
    ----------
    K : control.StateSpace
        The discrete controller (dt = Ts), errors -> decoupled inputs.
    Ts : float
        The machine's control period, s.
    check : sdff.feedback.FeedbackCheck
        The closed loop with the machine's linear model: stable, spectral radius, modulus
        margins and crossover per axis.
    poles : ndarray
        The closed-loop poles (z-plane).
    source : str
        Where it came from (``"python"``, a file or a hook).
    """

    K: Any
    Ts: float
    check: Any
    poles: np.ndarray = field(repr=False)
    source: str = "python"

    @property
    def ok(self) -> bool:
        """The loop is stable (a controller that is not is never accepted)."""
        return bool(self.check.stable)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly: where it came from, its matrices, and the closed-loop check."""
        return {"design": "user", "source": self.source, "Ts": self.Ts, "ok": self.ok,
                "states": int(self.K.nstates), "check": self.check.as_dict(),
                "matrices": {k: np.asarray(getattr(self.K, k), dtype=float).tolist() for k in "ABCD"}}


def _pole_text(z: np.ndarray, limit: int = 4) -> str:
    z = z[np.argsort(-np.abs(z))]
    z = z[z.imag >= -1e-12]  # one of each conjugate pair
    txt = ", ".join((f"z={x.real:.4g}+-{x.imag:.4g}j" if x.imag > 1e-12 else f"z={x.real:.4g}") + f" (|z|={abs(x):.4g})"
                    for x in z[:limit])
    return txt + (f" and {len(z) - limit} more" if len(z) > limit else "")


def user_feedback(controller: Any, machine: Machine | str | None = None, *, plant: Any = None,
                  source: str = "python") -> UserFeedback:
    """Accept a user's feedback controller for ``machine``, or refuse it in one line.

    The controller is discretised (:func:`discretise_controller`), and the closed loop of its
    discrete form with the ZOH-discretised linear model of the machine (``plant``, default
    :func:`machine_plant_model`) is checked with :func:`sdff.feedback.check_feedback`
    (negative feedback ``u_fb = K e``, ``e = r - y``).

    Parameters
    ----------
    controller : control.StateSpace, control.TransferFunction or tuple (A, B, C, D)
    machine : Machine or str, optional
        Default the flexible beam.
    plant : control.LTI, optional
        The linear model to check against (continuous, inputs -> axes).
    source : str
        Recorded with it.

    Raises
    ------
    ControllerRefused
        The shapes or the rate are wrong, or a closed-loop pole lies on or outside the unit
        circle (the message lists the largest).
    """
    from sdff.feedback import check_feedback

    mach = machine if isinstance(machine, Machine) else load_machine(machine)
    K = discretise_controller(controller, mach)
    G = machine_plant_model(mach) if plant is None else plant
    chk = check_feedback(K, G, mach.control_ts)
    import control

    Gd = control.c2d(control.ss(G), mach.control_ts, method="zoh") if control.isctime(G) else control.ss(G)
    cl = control.feedback(Gd, K, sign=-1)
    poles = np.linalg.eigvals(np.asarray(cl.A)) if cl.nstates else np.zeros(0, dtype=complex)
    bad = poles[np.abs(poles) >= 1.0]
    if not chk.stable or bad.size:
        raise ControllerRefused(f"controller does not stabilise machine {mach.name!r}: {bad.size} closed-loop "
                                f"pole(s) on or outside the unit circle (spectral radius {chk.spectral_radius:.6g}): "
                                f"{_pole_text(bad)}")
    return UserFeedback(K=K, Ts=mach.control_ts, check=chk, poles=poles, source=source)


def load_controller(spec: str, machine: Machine | str | None = None, *, base: Path | None = None) -> Any:
    """The controller a scenario's ``controller`` key names (not yet checked: see :func:`user_feedback`).

    Parameters
    ----------
    spec : str
        ``PATH.npz`` holding arrays ``A``, ``B``, ``C``, ``D`` and optionally ``dt`` (0:
        continuous, discretised with the ZOH; absent: discrete at the control rate); or a hook
        ``module:function`` / ``file.py:function`` called with the :class:`Machine` and
        returning a python-control system.
    machine : Machine or str, optional
    base : Path, optional
        Folder relative paths are taken from (default the working directory).

    Raises
    ------
    ControllerRefused
        The file or hook is missing or holds no controller.
    """
    import importlib
    import importlib.util

    mach = machine if isinstance(machine, Machine) else load_machine(machine)
    if not isinstance(spec, str) or not spec:
        raise ControllerRefused(f"controller must be a PATH.npz or a 'module:function' hook; got {spec!r}")
    base = Path.cwd() if base is None else Path(base)
    if spec.endswith(".npz"):
        path = base / spec
        if not path.is_file():
            raise ControllerRefused(f"controller file must exist; got {str(path)!r}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: np.asarray(z[k], dtype=float) for k in z.files}
        except Exception as exc:  # a corrupt or foreign file
            raise ControllerRefused(f"controller file {str(path)!r} is not a .npz of arrays: {exc}") from None
        missing = [k for k in "ABCD" if k not in data]
        if missing:
            raise ControllerRefused(f"controller file {str(path)!r} must hold arrays A, B, C, D; missing {missing}")
        A, B, C, D = (np.atleast_2d(data[k]) if data[k].size else data[k].reshape(
            {"A": (0, 0), "B": (0, mach.n_axes), "C": (mach.n_axes, 0), "D": (mach.n_axes, mach.n_axes)}[k])
            for k in "ABCD")
        dt = data.get("dt")
        if dt is None:
            return (A, B, C, D)
        import control

        try:
            return control.ss(A, B, C, D, float(dt))
        except Exception as exc:
            raise ControllerRefused(f"controller file {str(path)!r}: A, B, C, D do not form a system: {exc}") from None
    mod_name, _, attr = spec.partition(":")
    if not attr:
        raise ControllerRefused(f"controller must be a PATH.npz or a 'module:function' hook; got {spec!r}")
    try:
        if mod_name.endswith(".py"):
            path = base / mod_name
            sp = importlib.util.spec_from_file_location(f"_controller_{path.stem}", path)
            if sp is None or sp.loader is None or not path.is_file():
                raise ControllerRefused(f"controller hook {spec!r}: no file {str(path)!r}")
            mod = importlib.util.module_from_spec(sp)
            sp.loader.exec_module(mod)
        else:
            mod = importlib.import_module(mod_name)
        fn = getattr(mod, attr)
        return fn(mach)
    except ControllerRefused:
        raise
    except Exception as exc:  # the user's hook: its failure in one line
        raise ControllerRefused(f"controller hook {spec!r} failed: {type(exc).__name__}: {exc}") from None


def check_controller_code(spec: Any, *, origin: str, trust: bool | None = None) -> None:
    """Refuse a controller hook reached through data (a run folder's or a SPEC's ``controller``), unless trusted.

    A ``.npz`` file holds arrays only (read without pickles) and always loads; a hook
    (``module:function``, ``file.py:function``) runs Python, so it follows the policy of a machine
    folder's hooks (:mod:`hil.model.trust`): from a scenario you give (``--controller``, a
    ``--scenario`` file, Python) it runs, from a run folder or a sweep SPEC only with
    ``--trust-machine-code``.

    Raises
    ------
    hil.model.trust.UntrustedMachineCode
        One line: the origin, the hook and the flag that allows it.
    """
    from hil.model.trust import TRUST_FLAG, UntrustedMachineCode, trust_machine_code

    if not isinstance(spec, str) or not spec or spec.endswith(".npz"):
        return
    if trust if trust is not None else trust_machine_code():
        return
    raise UntrustedMachineCode(f"{origin} names controller hook {spec!r}, which runs Python; sdff-hil runs a "
                               f"controller hook only from a scenario you give (--controller, --scenario, Python) or "
                               f"a .npz file: read that code, then pass {TRUST_FLAG} to run it")
