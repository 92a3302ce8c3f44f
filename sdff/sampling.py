"""Sampling, multirate sampling, lifting and ZOH discretisation.

Implements the sampler S (1), the multirate sampler S_n (9), the lifting operator
L_n and its inverse (11)-(12), the n-sample lifted state-space system (15) and the
exact zero-order-hold discretisation of the n-th order integrator (7), (16).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from math import factorial

import numpy as np

from sdff._validation import check_int, check_positive

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = [
    "sample",
    "multirate_sample",
    "lift",
    "unlift",
    "lifted_system",
    "integrator_cc",
    "zoh_integrator",
    "zoh_discretize",
]


def sample(signal, Ts: float, n_samples: int, *, m: int = 0) -> np.ndarray:
    """Sampler S of eq. (1): ``r[k] = r(k Ts)`` for ``k = 0..n_samples-1``.

    Parameters
    ----------
    signal : Trajectory or Reference
        Anything with ``derivative(t, m)``.
    Ts : float
        Sampling time (> 0).
    n_samples : int
        Number of samples (>= 1).
    m : int
        Derivative order to sample (0 = the signal itself).
    """
    Ts = check_positive("Ts", Ts)
    n_samples = check_int("n_samples", n_samples, minimum=1)
    return signal.derivative(np.arange(n_samples) * Ts, m)


def multirate_sample(signal, Ts: float, n: int, n_blocks: int) -> np.ndarray:
    r"""Multirate sampler S_n of eq. (9) applied to the stacked derivatives (22).

    Returns :math:`\bar r_n[i_n] = [r, \dot r, ..., r^{(n-1)}](i_n n T_s)` for
    ``i_n = 0..n_blocks-1`` as an array of shape ``(n_blocks, n)``.
    """
    Ts = check_positive("Ts", Ts)
    n = check_int("n", n, minimum=1)
    n_blocks = check_int("n_blocks", n_blocks, minimum=1)
    t = np.arange(n_blocks) * (n * Ts)
    return np.stack([np.asarray(signal.derivative(t, m), dtype=float) for m in range(n)], axis=-1)


def lift(u: np.ndarray, n: int) -> np.ndarray:
    """Lifting operator L_n of eqs. (11)-(12).

    Parameters
    ----------
    u : ndarray, shape (N,) or (N, p)
        Signal at rate Ts; ``N`` must be a multiple of ``n``.
    n : int
        Lifting factor.

    Returns
    -------
    ndarray, shape (N // n, n) or (N // n, n * p)
        Row ``i`` is ``[u[n i], u[n i + 1], ..., u[n i + n - 1]]`` (for vector
        signals the samples are stacked sample-major).
    """
    n = check_int("n", n, minimum=1)
    arr = np.asarray(u, dtype=float)
    if arr.ndim not in (1, 2):
        raise ValueError(f"u must be 1-D or 2-D; got u with shape {arr.shape}")
    N = arr.shape[0]
    if N % n:
        raise ValueError(f"len(u) must be a multiple of n={n}; got len(u)={N}")
    if arr.ndim == 1:
        return arr.reshape(N // n, n)
    return arr.reshape(N // n, n * arr.shape[1])


def unlift(u_lifted: np.ndarray, n: int, p: int | None = None) -> np.ndarray:
    """Inverse lifting L_n^{-1}: undo :func:`lift`.

    ``p`` is the signal dimension for vector signals (``None`` for scalar signals).
    """
    n = check_int("n", n, minimum=1)
    arr = np.asarray(u_lifted, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"u_lifted must be 2-D; got shape {arr.shape}")
    if p is None:
        if arr.shape[1] != n:
            raise ValueError(f"u_lifted must have n={n} columns; got {arr.shape[1]}")
        return arr.reshape(-1)
    p = check_int("p", p, minimum=1)
    if arr.shape[1] != n * p:
        raise ValueError(f"u_lifted must have n*p={n * p} columns; got {arr.shape[1]}")
    return arr.reshape(-1, p)


def lifted_system(sys_d: control.StateSpace, n: int) -> control.StateSpace:
    """n-sample lifted system of a discrete LTI system, eq. (15).

    Parameters
    ----------
    sys_d : control.StateSpace
        Discrete-time system with ``dt = Ts`` (inputs p, outputs q).
    n : int
        Lifting factor.

    Returns
    -------
    control.StateSpace
        Discrete system with ``dt = n Ts``, ``n p`` inputs and ``n q`` outputs:
        ``A = A_d^n``, ``B = [A_d^{n-1} B_d, ..., A_d B_d, B_d]``, ``C`` stacks
        ``C_d A_d^j`` and ``D`` is block lower-triangular Toeplitz in the Markov
        parameters.
    """
    import control

    n = check_int("n", n, minimum=1)
    if not isinstance(sys_d, control.StateSpace):
        sys_d = control.ss(sys_d)
    if not control.isdtime(sys_d, strict=True):
        raise ValueError(f"sys_d must be a discrete-time system; got dt={sys_d.dt!r}")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_d.A, sys_d.B, sys_d.C, sys_d.D))
    nx, p = B.shape
    q = C.shape[0]
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(A @ powers[-1])
    A_l = powers[n]
    B_l = np.hstack([powers[n - 1 - j] @ B for j in range(n)])
    C_l = np.vstack([C @ powers[i] for i in range(n)])
    D_l = np.zeros((n * q, n * p))
    for i in range(n):
        for j in range(n):
            if i == j:
                blk = D
            elif i > j:
                blk = C @ powers[i - j - 1] @ B
            else:
                continue
            D_l[i * q:(i + 1) * q, j * p:(j + 1) * p] = blk
    return control.ss(A_l, B_l, C_l, D_l, dt=n * sys_d.dt)


def integrator_cc(n: int) -> control.StateSpace:
    """Continuous n-th order integrator 1/s^n in controllable canonical form, eq. (7).

    The state is ``[y, y', ..., y^(n-1)]``: ``A`` has ones on the superdiagonal,
    ``b = e_n`` and ``c = e_1``.
    """
    import control

    n = check_int("n", n, minimum=1)
    A = np.diag(np.ones(n - 1), 1)
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return control.ss(A, B, C, np.zeros((1, 1)))


def zoh_discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation ``(e^{A h}, int_0^h e^{A s} ds B)`` via one matrix exponential."""
    h = check_positive("h", h)
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    nx, p = B.shape
    M = np.zeros((nx + p, nx + p))
    M[:nx, :nx] = A * h
    M[:nx, nx:] = B * h
    from scipy.linalg import expm  # imported where used (start-up time)

    E = expm(M)
    return E[:nx, :nx], E[:nx, nx:]


def zoh_integrator(n: int, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Exact ZOH discretisation of the n-th order integrator, eq. (16).

    Returns ``(A_nd, b_nd, c_nd)`` in closed form: ``A_nd[i, j] = Ts^{j-i}/(j-i)!``
    for ``j >= i`` and ``b_nd[i] = Ts^{n-i}/(n-i)!`` (0-based ``i``), which equal
    :math:`e^{A_{nc}T_s}` and :math:`A_{nc}^{-1}(e^{A_{nc}T_s}-I)b_{nc}` of (16)
    (the latter written without the inverse, which does not exist for an integrator).
    """
    n = check_int("n", n, minimum=1)
    Ts = check_positive("Ts", Ts)
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            A[i, j] = Ts ** (j - i) / factorial(j - i)
    b = np.array([Ts ** (n - i) / factorial(n - i) for i in range(n)]).reshape(n, 1)
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    return A, b, c
