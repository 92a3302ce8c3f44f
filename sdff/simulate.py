r"""Exact sampled-data simulation: continuous LTI plant, ZOH input, discrete feedback.

Sampling semantics (the same as the emulator's):

* sample k reads ``y(k Ts)`` *before* the input of period k acts (for a strictly proper
  plant the output is continuous, so this is just ``y(k Ts)``);
* the feedback ``u_fb[k] = K e[k]`` is computed without delay (direct feedthrough of K
  allowed), and ``u[k] = u_ff[k] + u_fb[k]`` is held on ``[k Ts, (k+1) Ts)`` (eq. 2);
* ``e[k] = r(k Ts) - y(k Ts)``; the fine grid is ``t_i = i Ts / F`` for
  ``i = 0..N F - 1`` and ``e(t_i) = r(t_i) - y(t_i)`` (the paper's "continuous-time" error).

The plant is discretised exactly (matrix exponential) at ``Ts`` and at every fine offset
``f Ts / F``; no input interpolation is involved (python-control's ``forced_response``
interpolates inputs linearly and is therefore not a ZOH).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from sdff._validation import as_state_space, check_finite_array, check_int, check_positive, check_signal
from sdff.sampling import zoh_discretize
from sdff.trajectory import as_reference

__all__ = ["SampledDataResult", "simulate_sampled_data", "as_reference"]


@dataclass(frozen=True)
class SampledDataResult:
    """Output of :func:`simulate_sampled_data` (all arrays 2-D: time x axis)."""

    Ts: float
    fine: int
    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    e: np.ndarray
    t_fine: np.ndarray
    r_fine: np.ndarray
    y_fine: np.ndarray
    e_fine: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    u: np.ndarray
    x: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of controller samples N."""
        return self.t.size


def simulate_sampled_data(
    plant,
    Ts: float,
    n_samples: int,
    *,
    u_ff: np.ndarray | None = None,
    reference=None,
    fine: int = 8,
    controller=None,
    x0: np.ndarray | None = None,
) -> SampledDataResult:
    """Simulate the sampled-data loop of Fig. 1 exactly.

    Parameters
    ----------
    plant : control.StateSpace or control.TransferFunction
        Continuous-time plant G with n_u inputs and n_y outputs.
    Ts : float
        Controller sampling time (> 0).
    n_samples : int
        Number of controller samples N.
    u_ff : ndarray, shape (N, n_u) or (N,) for n_u = 1, optional
        Feedforward, held by the ZOH. Default zero.
    reference : Reference or Trajectory, optional
        Reference r(t) with n_y axes; default zero.
    fine : int
        Fine-grid factor F (>= 1): e(t) is evaluated every ``Ts / F``.
    controller : control.StateSpace or TransferFunction, optional
        Discrete feedback K with ``dt = Ts`` from e (n_y) to u_fb (n_u).
    x0 : ndarray, optional
        Initial plant state (default zero).

    Returns
    -------
    SampledDataResult
    """
    Ts = check_positive("Ts", Ts)
    N = check_int("n_samples", n_samples, minimum=1)
    F = check_int("fine", fine, minimum=1)
    G = as_state_space("plant", plant)
    if not control.isctime(G, strict=True):
        raise ValueError(f"plant must be continuous-time (dt=0); got dt={G.dt!r}")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (G.A, G.B, G.C, G.D))
    nx, n_u = B.shape
    n_y = C.shape[0]
    uff = _check_feedforward(u_ff, N, n_u)
    ref = as_reference(reference, n_y)
    t = np.arange(N) * Ts
    t_fine = np.arange(N * F) * (Ts / F)
    if ref is None:
        r = np.zeros((N, n_y))
        r_fine = np.zeros((N * F, n_y))
    else:
        r = ref.derivative(t, 0)
        r_fine = ref.derivative(t_fine, 0)
    x = np.zeros(nx) if x0 is None else check_finite_array("x0", x0, ndim=1).copy()
    if x.shape != (nx,):
        raise ValueError(f"x0 must have shape ({nx},); got shape {x.shape}")

    Ad, Bd = zoh_discretize(A, B, Ts)
    if controller is None:
        X, u, u_fb = _open_loop(Ad, Bd, x, uff)
    else:
        K = _check_controller(controller, Ts, n_y, n_u)
        if np.any(D != 0):
            raise ValueError("plant must be strictly proper (D = 0) when a controller closes the loop")
        X, u, u_fb = _closed_loop(Ad, Bd, C, K, x, uff, r)
    y = X @ C.T + (u @ D.T if np.any(D) else 0.0)
    y_fine = _intersample_outputs(A, B, C, D, Ts, F, X, u)
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(y_fine))):
        raise FloatingPointError("simulation produced non-finite outputs (unstable loop?)")
    return SampledDataResult(
        Ts=Ts, fine=F, t=t, r=r, y=y, e=r - y, t_fine=t_fine, r_fine=r_fine,
        y_fine=y_fine, e_fine=r_fine - y_fine, u_ff=uff, u_fb=u_fb, u=u, x=X,
    )


def _check_feedforward(u_ff: np.ndarray | None, N: int, n_u: int) -> np.ndarray:
    """``u_ff`` as an (N, n_u) array (zero when None; a 1-D signal for n_u = 1)."""
    if u_ff is None:
        return np.zeros((N, n_u))
    return check_signal("u_ff", u_ff, N, n_u, dims=("n_samples", "n_u"))


def _check_controller(controller, Ts: float, n_y: int, n_u: int) -> control.StateSpace:
    """The feedback K as a discrete StateSpace with ``dt = Ts`` from n_y errors to n_u inputs."""
    K = as_state_space("controller", controller)
    if not control.isdtime(K, strict=True) or not np.isclose(float(K.dt), Ts, rtol=1e-12):
        raise ValueError(
            f"controller must be discrete with dt=Ts={Ts!r}; got dt={K.dt!r}"
        )
    if K.ninputs != n_y or K.noutputs != n_u:
        raise ValueError(
            f"controller must map n_y={n_y} errors to n_u={n_u} inputs; got "
            f"{K.ninputs} inputs and {K.noutputs} outputs"
        )
    return K


def _open_loop(Ad: np.ndarray, Bd: np.ndarray, x: np.ndarray,
               uff: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States x_k at the samples, inputs u = u_ff and u_fb = 0 of the loop without feedback."""
    N, n_u = uff.shape
    X = np.empty((N, x.size))
    for k in range(N):
        X[k] = x
        x = Ad @ x + Bd @ uff[k]
    return X, uff.copy(), np.zeros((N, n_u))


def _closed_loop(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, K: control.StateSpace, x: np.ndarray,
                 uff: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States, held inputs u[k] = u_ff[k] + K e[k] (eq. 2) and u_fb of the loop closed by K."""
    N, n_u = uff.shape
    Ak, Bk, Ck, Dk = (np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))
    X = np.empty((N, x.size))
    u = np.empty((N, n_u))
    u_fb = np.zeros((N, n_u))
    xk = np.zeros(Ak.shape[0])
    for k in range(N):
        X[k] = x
        ek = r[k] - C @ x
        ufb = Ck @ xk + Dk @ ek
        xk = Ak @ xk + Bk @ ek
        u_fb[k] = ufb
        uk = uff[k] + ufb
        u[k] = uk
        x = Ad @ x + Bd @ uk
    return X, u, u_fb


def _intersample_outputs(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, Ts: float, F: int,
                         X: np.ndarray, u: np.ndarray) -> np.ndarray:
    """y(t_i) on the fine grid, shape (N F, n_y): x(k Ts + f h) = A_f x_k + B_f u_k, h = Ts / F."""
    N, n_y = X.shape[0], C.shape[0]
    Y_fine = np.empty((N, F, n_y))
    for f in range(F):
        if f == 0:
            Xf = X
        else:
            Af, Bf = zoh_discretize(A, B, f * Ts / F)
            Xf = X @ Af.T + u @ Bf.T
        Y_fine[:, f, :] = Xf @ C.T + u @ D.T
    return Y_fine.reshape(N * F, n_y)
