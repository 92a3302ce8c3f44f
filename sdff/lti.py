r"""Fast simulation of a discrete LTI system on many input signals at once.

The learning laws need the response of a discrete model :math:`x_{k+1} = A x_k + B u_k`,
:math:`y_k = C x_k + D u_k` to many signals of length N (the basis columns of
:math:`SG\Psi` in eqs. (45)-(46), the causal and anti-causal sweeps of the lifted ILC).
A Python loop over samples costs microseconds per sample. Two fast paths are provided:

**Block-lifted ("block", the default of "auto").** The recursion is lifted over blocks
of T samples (the lifted-system description of eq. (41), applied to T samples instead of
the whole trial): with :math:`X_j` the state at the start of block j and
:math:`u_j, y_j` the stacked inputs and outputs of the block,

.. math::
    y_j = \mathcal T u_j + \mathcal O X_j, \qquad X_{j+1} = A^T X_j + \mathcal C u_j,

with :math:`\mathcal T` the T x T block-Toeplitz matrix of the Markov parameters
:math:`h[0] = D,\ h[i] = C A^{i-1} B`, :math:`\mathcal O` the stacked :math:`C A^i`
and :math:`\mathcal C` the stacked :math:`A^{T-1-l} B`. The block-state recursion of a
tile of ``nb`` blocks is itself solved in closed form (a block lower-triangular matrix of
powers of :math:`A^T`), so one tile of ``nb T`` samples costs five small dense matrix
products (BLAS, in cache) for all signals at once, and the state is carried exactly from
tile to tile. The arithmetic is that of the recursion regrouped (no eigen-decomposition,
no conditioning requirement; defective A such as a double integrator is fine); rounding
is of the order of T eps relative. Memory: O(N n_c) for the result plus O(tile) work
space. When a power of A overflows over a tile (strongly unstable A) the plain recursion
is used.

**Real modal filters ("modal").** Kept for comparison; run in C through
:func:`scipy.signal.lfilter` in *real* arithmetic:

* A is diagonalised, :math:`A = V \Lambda V^{-1}`. A real eigenvalue :math:`\lambda`
  is a first-order real filter :math:`1/(1 - \lambda q^{-1})`. A conjugate pair
  :math:`\lambda, \bar\lambda` is one real second-order all-pole filter
  :math:`1/(1 - 2\,\mathrm{Re}\lambda\, q^{-1} + |\lambda|^2 q^{-2})` applied to at most
  two real signals (the real and imaginary parts of the modal input
  :math:`w = (V^{-1}B)_m u`, or the single input itself for a one-input subsystem), from
  which the modal state is :math:`\xi[k] = s[k] - \bar\lambda s[k-1]` -- the real
  block-diagonal (2 x 2) modal form, never complex arrays of length N.
* A SISO subsystem without initial or final state runs as a cascade of real
  second-order sections (:func:`scipy.signal.sosfilt`), in tiles of samples.
* When A is not diagonalisable with a well-conditioned eigenvector matrix (cond >= 1e6,
  e.g. a Jordan block of an open-loop double integrator) a Python loop over samples,
  with all signals batched, is used instead (exact, slower).

Both paths simulate decoupled subsystems (connected components of the state graph, e.g.
the axes of a diagonal model with a diagonal controller) separately; the modal path also
skips signals that are identically zero on a subsystem's inputs (and have no initial state
there), the block path computes their (zero) response, which costs about what finding them
would. Initial
states (``x0``) and final states (``final_state=True``, the state after the last sample)
are supported, so a recursion can be split into pieces (used by the Riccati sweeps of
:mod:`sdff.lifted_ilc`). ``"loop"`` is the plain recursion (reference).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdff._validation import check_finite_array

__all__ = ["lti_response", "state_components"]

_METHODS = ("auto", "block", "modal", "loop")
# columns are processed in blocks so that the temporaries stay below ~2**20 samples x columns
_BLOCK = 1 << 20


def state_components(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> list[tuple[list[int], list[int], list[int]]]:
    """Decoupled subsystems of (A, B, C).

    Returns
    -------
    list of (states, inputs, outputs)
        Connected components of the state graph (states linked by nonzero entries of A),
        each with the inputs that drive it and the outputs that read it (either may be
        empty).
    """
    nx = A.shape[0]
    parent = list(range(nx))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    rows, cols = np.nonzero(A)
    for i, j in zip(rows, cols):
        ri, rj = find(int(i)), find(int(j))
        if ri != rj:
            parent[ri] = rj
    groups: dict[int, list[int]] = {}
    for i in range(nx):
        groups.setdefault(find(i), []).append(i)
    out = []
    for idx in groups.values():
        ins = [int(u) for u in np.nonzero(np.any(B[idx] != 0, axis=0))[0]]
        outs = [int(y) for y in np.nonzero(np.any(C[:, idx] != 0, axis=1))[0]]
        out.append((idx, ins, outs))
    return out


def lti_response(
    A: Any,
    B: Any,
    C: Any,
    D: Any,
    U: Any,
    *,
    x0: Any = None,
    final_state: bool = False,
    method: str = "auto",
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Response of :math:`x_{k+1} = A x_k + B u_k,\\ y_k = C x_k + D u_k` to many signals.

    Parameters
    ----------
    A, B, C, D : array_like
        Real state-space matrices, shapes (n_x, n_x), (n_x, n_u), (n_y, n_x), (n_y, n_u).
    U : array_like, shape (N, n_u, n_c)
        ``n_c`` input signals of N samples.
    x0 : array_like, shape (n_x,) or (n_x, n_c), optional
        Initial state (one per signal, or shared); default zero.
    final_state : bool, default False
        Also return the state :math:`x_N` after the last sample.
    method : {"auto", "block", "modal", "loop"}
        ``"block"`` (and ``"auto"``): block-lifted matrix products (see the module
        docstring); ``"modal"``: real modal filters, modal per subsystem when its
        eigenvector matrix has cond < 1e6, else the loop; ``"loop"``: Python loop over
        samples (reference).

    Returns
    -------
    Y : ndarray, shape (N, n_y, n_c)
    x_N : ndarray, shape (n_x, n_c)
        Only when ``final_state`` is True.
    """
    if method not in _METHODS:
        raise ValueError(f"method must be 'auto', 'block', 'modal' or 'loop'; got {method!r}")
    A, B, C, D = _check_system(A, B, C, D)
    X = check_finite_array("U", U)
    n_u = B.shape[1]
    if X.ndim != 3 or X.shape[1] != n_u:
        raise ValueError(f"U must have shape (N, n_u={n_u}, n_c); got shape {X.shape}")
    X0 = _check_x0(x0, A.shape[0], X.shape[2])
    if method in ("auto", "block"):
        Y, XN = _lti_block(A, B, C, D, X, X0, final_state)
    else:
        Y, XN = _lti_modal(A, B, C, D, X, X0, final_state, method)
    return (Y, XN) if final_state else Y


def _check_system(A: Any, B: Any, C: Any, D: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) as 2-D float arrays of consistent shapes."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, D))
    nx = A.shape[0]
    if A.shape != (nx, nx) or B.shape[0] != nx or C.shape[1] != nx or D.shape != (C.shape[0], B.shape[1]):
        raise ValueError(
            f"A, B, C, D must have consistent shapes (n_x, n_x), (n_x, n_u), (n_y, n_x), (n_y, n_u); "
            f"got {A.shape}, {B.shape}, {C.shape}, {D.shape}"
        )
    return A, B, C, D


def _check_x0(x0: Any, nx: int, n_c: int) -> np.ndarray | None:
    """The initial states as an (n_x, n_c) array, or None when absent or all zero."""
    if x0 is None:
        return None
    X0 = check_finite_array("x0", x0)
    if X0.ndim == 1:
        X0 = np.repeat(X0[:, None], n_c, axis=1)
    if X0.shape != (nx, n_c):
        raise ValueError(f"x0 must have shape (n_x={nx},) or (n_x, n_c)=({nx}, {n_c}); got shape {X0.shape}")
    return X0 if np.any(X0) else None


# ---------------------------------------------------------------------------
# Modal and loop paths: per subsystem, real modal filters, SISO cascades or the recursion
# ---------------------------------------------------------------------------


def _lti_modal(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, X: np.ndarray,
               X0: np.ndarray | None, final_state: bool, method: str) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`lti_response` by the ``"modal"`` or ``"loop"`` path (see the module docstring).

    Each subsystem without initial or final state whose SISO cascade passes its check
    (:func:`_siso_cascade`) is run tile by tile at the end (:func:`_cascades_tiled`); every
    other one runs on a signal-major copy of the inputs (:func:`_run_columns`). D is added
    last.
    """
    N, _, n_c = X.shape
    nx, n_y = A.shape[0], C.shape[0]
    Yi = None  # signal-major accumulator (n_y, n_c, N) of the whole-array paths
    XT = None  # signal-major copy of the inputs, made only when a whole-array path needs it
    XN = np.zeros((nx, n_c)) if final_state else None
    tiled: list[tuple[int, int, tuple, np.ndarray]] = []  # SISO cascades run tile by tile
    active = None
    for idx, ins, outs in state_components(A, B, C):
        if not outs and not final_state:
            continue
        if not ins and X0 is None:
            continue
        Ac, Bc, Cc = A[np.ix_(idx, idx)], B[np.ix_(idx, ins)], C[np.ix_(outs, idx)]
        modal, sos = _subsystem_filters(Ac, Bc, Cc, method, X0 is None and not final_state)
        if sos is not None:
            if active is None:
                active = np.any(X, axis=0)  # (n_u, n_c), one pass over the inputs
            act = active[ins[0]]
            if np.any(act):
                tiled.append((ins[0], outs[0], sos, np.nonzero(act)[0]))
            continue
        if XT is None:
            XT = _tiled_transpose_to_signal_major(X)
            Yi = np.zeros((n_y, n_c, N))
        sub = (idx, ins, outs, Ac, Bc, Cc)
        _run_columns(sub, modal, XT, None if X0 is None else X0[idx], Yi, XN)
    del XT
    Y = np.zeros((N, n_y, n_c)) if Yi is None else _tiled_transpose_to_sample_major(Yi)
    del Yi
    if tiled:
        _cascades_tiled(X, Y, tiled)
    if np.any(D):
        Y += np.einsum("yu,kuc->kyc", D, X)
    return Y, XN


def _subsystem_filters(A: np.ndarray, B: np.ndarray, C: np.ndarray, method: str,
                       zero_state: bool) -> tuple[dict | None, tuple | None]:
    """(modal data, SISO cascade) of one subsystem; either None when that form is not used.

    ``"loop"`` uses neither; ``"modal"`` the modal form when every complex eigenvalue has a
    conjugate partner, ``"auto"`` also only when cond(V) < 1e6; a SISO subsystem with
    ``zero_state`` (no initial, no final state) in modal form is tried as a cascade.
    """
    if method == "loop":
        return None, None
    modal, sos = None, None
    lam, V = np.linalg.eig(A)
    if method == "modal" or np.linalg.cond(V) < 1e6:
        modal = _modal_data(lam, V, B, C)
    if modal is not None and B.shape[1] == 1 and C.shape[0] == 1 and zero_state:
        sos = _siso_cascade(A, B, C, lam)
    return modal, sos


def _run_columns(sub: tuple, modal: dict | None, XT: np.ndarray, x0: np.ndarray | None,
                 Yi: np.ndarray, XN: np.ndarray | None) -> None:
    """Add one subsystem's response to Yi (n_y, n_c, N) and write its final state into XN.

    ``sub`` is (states, inputs, outputs, A, B, C) of the subsystem, ``XT`` the signal-major
    inputs (n_u, n_c, N), ``x0`` its initial states (n_x_sub, n_c) or None. Signals are
    taken in chunks of at most ``_BLOCK`` samples x columns; signals that are zero on the
    subsystem's inputs and have no initial state are skipped. Runs the modal filters
    (:func:`_modal_run`) when ``modal`` is given, else the recursion (:func:`_loop_run`).
    """
    idx, ins, outs, Ac, Bc, Cc = sub
    _, n_c, N = XT.shape
    final_state = XN is not None
    chunk = max(1, min(n_c, _BLOCK // max(N, 1)))
    for c0 in range(0, n_c, chunk):
        c1 = min(n_c, c0 + chunk)
        U2 = XT[ins, c0:c1]  # (n_in, nc, N)
        x0c = None if x0 is None else x0[:, c0:c1]
        # skip signals that are zero on this subsystem (no input, no initial state)
        act = np.array([np.any(U2[:, c]) for c in range(c1 - c0)], dtype=bool)
        if x0c is not None:
            act |= np.any(x0c != 0, axis=0)
        if not np.any(act):
            continue
        cols = np.nonzero(act)[0]
        full = cols.size == c1 - c0
        Ua = U2 if full else U2[:, cols]
        xa = None if x0c is None else (x0c if full else x0c[:, cols])
        if modal is not None:
            Yc, xN = _modal_run(modal, Ua, xa, final_state)
        else:
            Yc, xN = _loop_run(Ac, Bc, Cc, Ua, xa, final_state)
        for i, o in enumerate(outs):
            if full:
                Yi[o, c0:c1] += Yc[i]
            else:
                Yi[o, c0 + cols] += Yc[i]
        if final_state:
            XN[np.ix_(idx, c0 + cols)] = xN


# ---------------------------------------------------------------------------
# Block-lifted path: the recursion over T-sample blocks as BLAS matrix products
# ---------------------------------------------------------------------------

_BLOCK_NB = 64  # at most this many blocks per tile (the unit of work that stays in cache)
_SINGLE_THREAD_MNK = 1 << 18  # OpenBLAS runs a product with m n k <= 4 * 65536 on one thread


def _matrix_powers(A: np.ndarray, n: int) -> np.ndarray:
    """``A^0 .. A^{n-1}`` by repeated multiplication, shape (n, n_x, n_x)."""
    out = np.empty((n,) + A.shape)
    out[0] = np.eye(A.shape[0])
    for i in range(1, n):
        out[i] = out[i - 1] @ A
    return out


_PLAN_CACHE: dict[tuple, dict | None] = {}
_PLAN_CACHE_SIZE = 64
_PLAN_LOCK = threading.Lock()


def _block_plan(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, T: int, nb: int) -> dict | None:
    """:func:`_block_plan_build`, memoised on the exact matrices (repeated calls with the same
    system, e.g. one lifted-ILC update per trial, reuse the plan)."""
    key = (T, nb, A.shape, B.shape, C.shape, A.tobytes(), B.tobytes(), C.tobytes(), D.tobytes())
    with _PLAN_LOCK:
        if key in _PLAN_CACHE:
            return _PLAN_CACHE[key]
    plan = _block_plan_build(A, B, C, D, T, nb)
    with _PLAN_LOCK:
        if len(_PLAN_CACHE) >= _PLAN_CACHE_SIZE:
            _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
        _PLAN_CACHE[key] = plan
    return plan


def _block_plan_build(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, T: int, nb: int) -> dict | None:
    r"""Matrices of the block-lifted recursion for tiles of ``nb`` blocks of ``T`` samples.

    With the state :math:`X_j` at the start of block j and the block input
    :math:`u_j = (u[jT], \dots, u[jT + T - 1])`:

    * ``Toep`` (T n_y x T n_u): the lifted Toeplitz block of the Markov parameters
      :math:`h[0] = D,\ h[i] = C A^{i-1} B` (rows (i, output), columns (l, input));
    * ``Obs`` (T n_y x n_x): :math:`C A^i`; ``Ctrb`` (n_x x T n_u): :math:`A^{T-1-l} B`;
      so that :math:`y_j = \mathrm{Toep}\,u_j + \mathrm{Obs}\,X_j` and
      :math:`X_{j+1} = \bar A X_j + W_j`, :math:`\bar A = A^T`, :math:`W_j = \mathrm{Ctrb}\,u_j`;
    * ``G`` (n_x (nb + 1) x n_x nb) and ``Pw`` (n_x (nb + 1) x n_x): the block-state
      recursion of one tile solved in closed form, :math:`X_{j'} = \bar A^{j'} X_0 +
      \sum_{l < j'} \bar A^{j'-1-l} W_l` for j' = 0..nb (rows (state, j'), columns
      (state, l)), so a tile costs a few matrix products and no loop over samples.

    Returns None when a power of A overflows (unstable A over T nb samples): the caller
    then uses the plain recursion.
    """
    nx, m, p = A.shape[0], B.shape[1], C.shape[0]
    with np.errstate(over="ignore", invalid="ignore"):
        P = _matrix_powers(A, T + 1)
        PB = P[:T] @ B  # A^i B, (T, n_x, m)
        h = np.empty((T, p, m))
        h[0] = D
        h[1:] = np.einsum("ok,ikm->iom", C, PB[: T - 1])
        Toep = np.zeros((T, p, T, m))
        for i in range(T):
            Toep[i, :, : i + 1, :] = h[i::-1].transpose(1, 0, 2)
        Q = _matrix_powers(P[T], nb + 1)  # Abar^0 .. Abar^nb
        G = np.zeros((nx, nb + 1, nx, nb))
        for j in range(1, nb + 1):
            for l in range(j):
                G[:, j, :, l] = Q[j - 1 - l]
        plan = {
            "T": T, "nb": nb, "nx": nx, "m": m, "p": p,
            "Toep": Toep.reshape(T * p, T * m),
            "Ctrb": np.ascontiguousarray(PB[::-1].transpose(1, 0, 2).reshape(nx, T * m)),
            "Obs": np.einsum("ok,ikj->ioj", C, P[:T]).reshape(T * p, nx),
            "G": G.reshape(nx * (nb + 1), nx * nb),
            "Pw": np.ascontiguousarray(Q.transpose(1, 0, 2).reshape(nx * (nb + 1), nx)),
        }
    arrays = [v for v in plan.values() if isinstance(v, np.ndarray)]
    if not all(np.all(np.isfinite(v)) for v in arrays):
        return None
    for v in arrays:  # shared through the cache
        v.setflags(write=False)
    return plan


def _block_sizes(n_c: int, subsystems: list[tuple[int, int, int]]) -> tuple[int, int]:
    """(T, nb): samples per block and blocks per tile for ``n_c`` signals.

    ``subsystems`` holds (n_x, n_in, n_out) of every subsystem. Few signals get longer
    blocks, so that a tile still holds enough work to amortise the per-tile Python
    overhead. Every product of a tile is kept at m n k <= 2^18, the size below which
    OpenBLAS runs a product on one thread: a threaded small product hands its work to
    another thread, which waits whenever the other core is busy (a shared machine).
    """
    T = 128 if n_c == 1 else 64 if n_c <= 3 else 32
    nb = _BLOCK_NB
    for nx, m, p in subsystems:
        m, p = max(m, 1), max(p, 1)
        while nb > 1 and (T * p * nb * n_c * T * m > _SINGLE_THREAD_MNK
                          or nx * (nb + 1) * n_c * nx * nb > _SINGLE_THREAD_MNK):
            nb //= 2
    return T, nb


@dataclass
class _Sub:
    """One decoupled subsystem of the block path: its matrices, state and tile buffers."""

    idx: list[int]
    ins: list[int]
    outs: list[int]
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x: np.ndarray
    plans: dict = field(default_factory=dict)


def _lti_block(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, X: np.ndarray,
               X0: np.ndarray | None, final_state: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`lti_response` by the block-lifted path (see the module docstring).

    All subsystems advance together, tile by tile: a tile of ``nb`` blocks of ``T``
    samples (:func:`_block_sizes`) of all inputs is transposed once, in cache, to
    block-major layout (T, n_u, nb, n_c); every subsystem applies its plan
    (:func:`_block_plan`: five small BLAS products, its state carried exactly from tile
    to tile) and adds its outputs into one tile buffer, which is transposed back into Y
    once. A shorter last tile uses a smaller plan, the last ``N mod T`` samples the plain
    recursion. A subsystem whose plan overflows (powers of A over a tile; strongly
    unstable A) is run by the plain recursion instead. Signals that are zero on a
    subsystem's inputs are not skipped (finding them costs a pass over the inputs, about
    what simulating them costs here); their response is computed, and is zero.
    """
    N, n_u, n_c = X.shape
    nx, n_y = A.shape[0], C.shape[0]
    XN = np.zeros((nx, n_c)) if final_state else None
    d_left = D.copy()  # feedthrough not yet assigned to a subsystem
    subs: list[_Sub] = []
    for idx, ins, outs in state_components(A, B, C):
        if (not outs and not final_state) or (not ins and X0 is None):
            continue  # no effect on Y and no final state wanted / zero response
        Dc = d_left[np.ix_(outs, ins)].copy()
        d_left[np.ix_(outs, ins)] = 0.0
        x = np.zeros((len(idx), n_c)) if X0 is None else np.array(X0[idx], dtype=float)
        subs.append(_Sub(idx, ins, outs, A[np.ix_(idx, idx)], B[np.ix_(idx, ins)], C[np.ix_(outs, idx)], Dc, x))
    T, nb_full = _block_sizes(n_c, [(len(s.idx), len(s.ins), len(s.outs)) for s in subs])
    n_full = N // (T * nb_full)
    nb_last = (N - n_full * T * nb_full) // T
    segments = [(nb, count) for nb, count in ((nb_full, n_full), (nb_last, 1)) if nb and count]
    loop_subs = []
    for s in subs:
        for nb, _ in segments:
            s.plans[nb] = _block_plan(s.A, s.B, s.C, s.D, T, nb)
        if any(p is None for p in s.plans.values()):
            loop_subs.append(s)
    block_subs = [s for s in subs if s not in loop_subs]
    k_end = sum(nb * count for nb, count in segments) * T if block_subs else 0
    Y = np.empty((N, n_y, n_c)) if k_end else np.zeros((N, n_y, n_c))
    k0 = 0
    for nb, count in segments if block_subs else []:
        k0 = _block_segment(X, Y, block_subs, T, nb, count, k0)
    Y[k_end:] = 0.0
    for s in block_subs:  # the last N mod T samples: plain recursion
        x = s.x
        for k in range(k_end, N):
            uk = X[k, s.ins]  # (m, n_c)
            Y[k, s.outs] += s.C @ x + s.D @ uk
            x = s.A @ x + s.B @ uk
        s.x = x
    for s in loop_subs:
        U2 = np.ascontiguousarray(X[:, s.ins].transpose(1, 2, 0))
        Yc, s.x = _loop_run(s.A, s.B, s.C, U2, s.x, True)
        Y[:, s.outs] += Yc.transpose(2, 0, 1) + np.einsum("yu,kuc->kyc", s.D, X[:, s.ins])
    if final_state:
        for s in subs:
            XN[s.idx] = s.x
    if np.any(d_left):
        Y += np.einsum("yu,kuc->kyc", d_left, X)
    return Y, XN


def _block_segment(X: np.ndarray, Y: np.ndarray, subs: list[_Sub], T: int, nb: int, count: int, k0: int) -> int:
    """``count`` tiles of ``nb`` blocks from sample k0 (see :func:`_lti_block`); returns the end."""
    _, n_u, n_c = X.shape
    n_y = Y.shape[1]
    S = nb * T
    k1 = k0 + count * S
    src = X[k0:k1].reshape(count, nb, T, n_u, n_c).transpose(0, 2, 3, 1, 4)  # (count, T, n_u, nb, n_c)
    dst = Y[k0:k1].reshape(count, nb, T, n_y, n_c)
    Vall = np.empty((T, n_u, nb, n_c))
    Yall = np.zeros((T, n_y, nb, n_c))  # outputs no subsystem writes stay zero
    Yall_t = Yall.transpose(2, 0, 1, 3)  # (nb, T, n_y, n_c)
    first = set()
    work = []
    for s in subs:
        pl = s.plans[nb]
        nx, m, p = len(s.idx), len(s.ins), len(s.outs)
        if s.ins == list(range(n_u)):
            V2, gather = Vall.reshape(T * n_u, nb * n_c), None
        elif m == 1:
            V2, gather = Vall[:, s.ins[0]].reshape(T, nb * n_c), None
        else:
            gather = np.empty((T, m, nb, n_c))
            V2 = gather.reshape(T * m, nb * n_c)
        Yt = np.empty((T * p, nb * n_c))
        Yt4 = Yt.reshape(T, p, nb, n_c)
        Wt = np.empty((nx, nb * n_c))
        XX = np.empty((nx * (nb + 1), n_c))
        X3 = XX.reshape(nx, nb + 1, n_c)
        put = []
        for i, o in enumerate(s.outs):
            put.append((Yall[:, o], Yt4[:, i], o not in first))
            first.add(o)
        work.append((s, pl, V2, gather, Yt, np.empty_like(Yt), Wt, Wt.reshape(nx * nb, n_c), XX,
                     X3[:, :nb].reshape(nx, nb * n_c), X3[:, nb], put))
    for t in range(count):
        np.copyto(Vall, src[t])
        for s, pl, V2, gather, Yt, Yo, Wt, W2, XX, Xs, Xe, put in work:
            if gather is not None:
                np.take(Vall, s.ins, axis=1, out=gather)
            np.matmul(pl["Toep"], V2, out=Yt)
            np.matmul(pl["Ctrb"], V2, out=Wt)
            np.matmul(pl["G"], W2, out=XX)
            XX += pl["Pw"] @ s.x
            np.matmul(pl["Obs"], Xs, out=Yo)
            Yt += Yo
            s.x = Xe.copy()
            for target, val, assign in put:
                if assign:
                    np.copyto(target, val)
                else:
                    target += val
        np.copyto(dst[t], Yall_t)
    return k1


_TILE = 16384


def _tiled_transpose_to_signal_major(X: np.ndarray) -> np.ndarray:
    """(N, n, c) -> contiguous (n, c, N), in tiles of samples (cache friendly)."""
    N, n, c = X.shape
    out = np.empty((n, c, N))
    for k0 in range(0, N, _TILE):
        k1 = min(N, k0 + _TILE)
        out[:, :, k0:k1] = X[k0:k1].transpose(1, 2, 0)
    return out


def _tiled_transpose_to_sample_major(Yi: np.ndarray) -> np.ndarray:
    """(n, c, N) -> contiguous (N, n, c), in tiles of samples (cache friendly)."""
    n, c, N = Yi.shape
    out = np.empty((N, n, c))
    for k0 in range(0, N, _TILE):
        k1 = min(N, k0 + _TILE)
        out[k0:k1] = Yi[:, :, k0:k1].transpose(2, 0, 1)
    return out


def _siso_cascade(A: np.ndarray, B: np.ndarray, C: np.ndarray, lam: np.ndarray) -> tuple | None:
    """Second-order-section cascade of a SISO subsystem (D excluded), or None.

    Poles are the eigenvalues of A, zeros the finite invariant zeros (generalised
    eigenvalues of the Rosenbrock pencil), the gain the first nonzero Markov parameter
    :math:`C A^{d-1} B` with relative degree d. The cascade is checked against the first
    Markov parameters of (A, B, C); any mismatch (e.g. badly conditioned zeros) returns
    None and the caller keeps the parallel modal form.
    """
    nx = A.shape[0]
    n_chk = 2 * nx + 8
    h = np.empty(n_chk)
    x = B[:, 0].copy()
    for i in range(n_chk):
        h[i] = C[0] @ x
        x = A @ x
    scale = float(np.max(np.abs(h)))
    if not scale > 0:
        return None
    nz = np.nonzero(np.abs(h) > 1e-13 * scale)[0]
    d = int(nz[0]) + 1  # h[i] = C A^i B is the Markov parameter of lag i + 1
    M = np.block([[A, B], [C, np.zeros((1, 1))]])
    E = np.zeros_like(M)
    E[:nx, :nx] = np.eye(nx)
    with np.errstate(divide="ignore", invalid="ignore"):
        from scipy.linalg import eigvals  # imported where used (start-up time)

        zz = eigvals(M, E)
    big = 1e8 * max(1.0, float(np.max(np.abs(lam))))
    zz = zz[np.isfinite(zz) & (np.abs(zz) < big)]
    if zz.size != nx - d:
        return None
    # exact conjugate pairing for zpk2sos
    zz = _pair_conjugates(zz)
    pp = _pair_conjugates(lam)
    if zz is None or pp is None:
        return None
    from scipy.signal import sosfilt, zpk2sos  # imported where used (start-up time)

    sos = zpk2sos(zz, pp, h[d - 1])
    imp = np.zeros(n_chk + d)
    imp[0] = 1.0
    chk = sosfilt(sos, imp)[: n_chk]  # advanced by d samples: chk[i] = h[i + d - 1]
    ref = h[d - 1: d - 1 + n_chk - d + 1]
    if not np.allclose(chk[: ref.size], ref, rtol=0, atol=1e-11 * scale):
        return None
    return sos, d


def _conjugate_pairs(v: np.ndarray) -> list[tuple[int, complex, bool]] | None:
    """Group eigenvalues into real ones and conjugate pairs: ``(index, value, paired)`` per
    real value (imaginary part dropped) or pair (the member first met; its partner is its
    conjugate), or None if a complex value has no near-conjugate partner."""
    v = np.asarray(v, dtype=complex)
    out = []
    used = np.zeros(v.size, dtype=bool)
    for m in range(v.size):
        if used[m]:
            continue
        used[m] = True
        vm = v[m]
        if abs(vm.imag) <= 1e-14 * max(1.0, abs(vm)):
            out.append((m, complex(vm.real, 0.0), False))
            continue
        dist = np.abs(v - np.conj(vm))
        dist[used] = np.inf
        j = int(np.argmin(dist))
        if not dist[j] <= 1e-9 * max(1.0, abs(vm)):
            return None
        used[j] = True
        out.append((m, complex(vm), True))
    return out


def _pair_conjugates(v: np.ndarray) -> np.ndarray | None:
    """Make near-conjugate pairs exact conjugates (real parts kept real), or None."""
    pairs = _conjugate_pairs(v)
    if pairs is None:
        return None
    out: list[complex] = []
    for _, vm, paired in pairs:
        out.extend([vm, vm.conjugate()] if paired else [vm])
    return np.array(out, dtype=complex)


def _cascades_tiled(X: np.ndarray, Y: np.ndarray, tasks: list) -> None:
    """Add the SISO cascade responses to Y (N, n_y, n_c) in place, in tiles of samples.

    Each task is ``(input, output, (sos, d), columns)``: the filter state is carried from
    tile to tile (``zi``/``zf`` of :func:`scipy.signal.sosfilt`), so a tile's inputs and
    outputs stay in cache and the basis is read once.
    """
    from scipy.signal import sosfilt

    N = X.shape[0]
    states = [np.zeros((sos.shape[0], cols.size, 2)) for _, _, (sos, _), cols in tasks]
    for k0 in range(0, N, _TILE):
        k1 = min(N, k0 + _TILE)
        for t, (u, o, (sos, d), cols) in enumerate(tasks):
            # y[k] = v[k - d] with v the advanced cascade output: inputs k0..k1-1 give y[k0+d..k1+d-1]
            if k0 + d >= N:
                continue
            sel = slice(cols[0], cols[-1] + 1) if cols[-1] - cols[0] + 1 == cols.size else cols
            xin = X[k0:k1, u, sel].T
            v, states[t] = sosfilt(sos, xin, axis=-1, zi=states[t])
            m = min(k1 + d, N) - (k0 + d)
            Y[k0 + d:k0 + d + m, o, sel] += v[:, :m].T


def _modal_data(lam: np.ndarray, V: np.ndarray, B: np.ndarray, C: np.ndarray) -> dict | None:
    """Real and paired complex modes of A = V diag(lam) V^{-1}; None if a complex
    eigenvalue has no conjugate partner (then the caller falls back to the loop)."""
    ViB = np.linalg.solve(V, B.astype(complex))
    CV = C @ V
    pairs = _conjugate_pairs(lam)
    if pairs is None:
        return None
    # a pair's contribution is twice the real part of its first member's
    modes = [(m, lm, 2.0 if paired else 1.0) for m, lm, paired in pairs]
    return {"V": V, "ViB": ViB, "CV": CV, "modes": modes}


def _modal_run(md: dict, U: np.ndarray, x0: np.ndarray | None,
               final_state: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Zero-state (+ free) response through the real modal filters (see module docstring).

    Every signal is extended by one leading sample that carries the initial modal state,
    so that the modal state is :math:`\\xi[k] = s[k] - \\bar\\lambda s[k-1]` for
    k = 0..N with :math:`s` the all-pole-filtered extended signals.
    """
    from scipy.signal import lfilter

    V, ViB, CV = md["V"], md["ViB"], md["CV"]
    n_in, nc, N = U.shape
    n_out = CV.shape[0]
    nx = V.shape[0]
    X2 = np.zeros((n_in, nc, N + 1))
    X2[:, :, 1:] = U
    Xi0 = None if x0 is None else np.linalg.solve(V, x0.astype(complex))  # (nx, nc)
    Y2 = np.zeros((n_out, nc, N))
    XN = np.zeros((nx, nc)) if final_state else None
    tmp = np.empty((nc, N))
    shared = x0 is None and n_in == 1  # one-input subsystem: filter the input itself
    for m, lm, fac in md["modes"]:
        if fac == 1.0:
            a = [1.0, -lm.real]
        else:
            a = [1.0, -2.0 * lm.real, abs(lm) ** 2]
        # real basis signals sigma_j and their complex weights gamma_j: w = sum_j gamma_j sigma_j
        if shared:
            sig = [X2[0]]
            gam = [ViB[m, 0]]
        elif fac == 1.0:
            s0 = np.tensordot(ViB[m].real, X2, axes=1)
            if Xi0 is not None:
                s0[:, 0] = Xi0[m].real
            sig, gam = [s0], [1.0 + 0j]
        else:
            sr = np.tensordot(ViB[m].real, X2, axes=1)
            si = np.tensordot(ViB[m].imag, X2, axes=1)
            if Xi0 is not None:
                sr[:, 0] = Xi0[m].real
                si[:, 0] = Xi0[m].imag
            sig, gam = [sr, si], [1.0 + 0j, 1j]
        lbar = np.conj(lm)
        for sj, gj in zip(sig, gam):
            s = lfilter([1.0], a, sj, axis=-1)  # (nc, N + 1)
            for i in range(n_out):
                c = CV[i, m] * gj
                if fac == 1.0:
                    # xi[k] = s[k] for a real mode
                    a0 = fac * (c.real)
                    if a0 != 0.0:
                        np.multiply(s[:, :N], a0, out=tmp)
                        Y2[i] += tmp
                else:
                    a0 = fac * c.real
                    a1 = fac * (c * lbar).real
                    if a0 != 0.0:
                        np.multiply(s[:, :N], a0, out=tmp)
                        Y2[i] += tmp
                    if a1 != 0.0 and N > 1:
                        np.multiply(s[:, : N - 1], a1, out=tmp[:, 1:])
                        Y2[i][:, 1:] -= tmp[:, 1:]
            if final_state:
                xi_N = gj * (s[:, N] - (lbar * s[:, N - 1] if fac != 1.0 else 0.0))  # (nc,)
                XN += fac * np.real(np.outer(V[:, m], xi_N))
    return Y2, XN


def _loop_run(A: np.ndarray, B: np.ndarray, C: np.ndarray, U: np.ndarray, x0: np.ndarray | None,
              final_state: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The recursion as a Python loop over samples, all signals batched (exact, slow).
    U is (n_in, nc, N); returns (n_out, nc, N)."""
    _, nc, N = U.shape
    x = np.zeros((A.shape[0], nc)) if x0 is None else np.array(x0, dtype=float)
    Uk = np.ascontiguousarray(U.transpose(2, 0, 1))
    Yc = np.empty((N, C.shape[0], nc))
    for k in range(N):
        Yc[k] = C @ x
        x = A @ x + B @ Uk[k]
    return Yc.transpose(1, 2, 0), (x if final_state else None)
