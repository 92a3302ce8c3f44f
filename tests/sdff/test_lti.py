"""sdff.lti: the block-lifted path and the real modal filters against the plain recursion (zero
state, initial and final states, multi-input subsystems, zero signals, decoupled subsystems,
several tiles and partial tiles)."""

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from sdff.lti import lti_response, state_components


def _random_stable(rng, nx, n_u, n_y, radius=0.98):
    """Random real A with spectral radius `radius` (complex and real modes)."""
    A = rng.normal(size=(nx, nx))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=(nx, n_u)), rng.normal(size=(n_y, nx)), rng.normal(size=(n_y, n_u))


def _recursion(A, B, C, D, U, x0):
    N, _, nc = U.shape
    x = np.array(x0, dtype=float)
    Y = np.empty((N, C.shape[0], nc))
    for k in range(N):
        Y[k] = C @ x + D @ U[k]
        x = A @ x + B @ U[k]
    return Y, x


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), nx=st.integers(1, 6), n_u=st.integers(1, 3), n_y=st.integers(1, 3),
       with_x0=st.booleans())
def test_modal_matches_recursion(seed, nx, n_u, n_y, with_x0):
    rng = np.random.default_rng(seed)
    A, B, C, D = _random_stable(rng, nx, n_u, n_y)
    N, nc = 70, 3
    U = rng.normal(size=(N, n_u, nc))
    U[:, :, 1] = 0.0  # an all-zero signal is skipped, its response is the free response
    x0 = rng.normal(size=(nx, nc)) if with_x0 else np.zeros((nx, nc))
    Yr, xr = _recursion(A, B, C, D, U, x0)
    for method in ("block", "modal", "auto", "loop"):
        Y, xN = lti_response(A, B, C, D, U, x0=x0 if with_x0 else None, final_state=True, method=method)
        scale = max(1.0, np.max(np.abs(Yr)))
        np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(xN, xr, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(xr))))
        if not with_x0:  # without a final state a SISO subsystem runs as an SOS cascade, in tiles
            np.testing.assert_allclose(lti_response(A, B, C, D, U, method=method), Yr, rtol=0,
                                       atol=1e-10 * scale)


def test_cascade_across_tiles_matches_recursion():
    """A SISO closed loop with relative degree 2, longer than one tile of the cascade path."""
    import sdff.lti as lti

    rng = np.random.default_rng(5)
    A, B, C, _ = _random_stable(rng, 4, 1, 1, 0.97)
    C = C @ A  # make C B small but keep a generic system; then force relative degree 2:
    C = C - (C @ B) / (B.T @ B) * B.T
    D = np.zeros((1, 1))
    assert abs((C @ B).item()) < 1e-12
    sos = lti._siso_cascade(A, B, C, np.linalg.eigvals(A))
    assert sos is not None and sos[1] == 2  # the cascade path is taken, with a 2-sample delay
    N = 2 * lti._TILE + 123
    U = rng.normal(size=(N, 1, 2))
    Yr, _ = _recursion(A, B, C, D, U, np.zeros((4, 2)))
    Y = lti_response(A, B, C, D, U, method="modal")
    np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-10 * np.max(np.abs(Yr)))


def test_decoupled_subsystems_and_shared_initial_state():
    rng = np.random.default_rng(3)
    A1, B1, C1, _ = _random_stable(rng, 3, 1, 1, 0.9)
    A2, B2, C2, _ = _random_stable(rng, 2, 1, 1, 0.95)
    A = np.block([[A1, np.zeros((3, 2))], [np.zeros((2, 3)), A2]])
    B = np.block([[B1, np.zeros((3, 1))], [np.zeros((2, 1)), B2]])
    C = np.block([[C1, np.zeros((1, 2))], [np.zeros((1, 3)), C2]])
    D = np.zeros((2, 2))
    comps = state_components(A, B, C)
    assert sorted(sorted(c[0]) for c in comps) == [[0, 1, 2], [3, 4]]
    U = rng.normal(size=(50, 2, 2))
    x0 = rng.normal(size=5)
    Yr, xr = _recursion(A, B, C, D, U, np.repeat(x0[:, None], 2, axis=1))
    for method in ("block", "modal"):
        Y, xN = lti_response(A, B, C, D, U, x0=x0, final_state=True, method=method)
        np.testing.assert_allclose(Y, Yr, atol=1e-11 * np.max(np.abs(Yr)))
        np.testing.assert_allclose(xN, xr, atol=1e-11 * np.max(np.abs(xr)))


def test_bad_shapes():
    A, B, C, D = np.eye(2) * 0.5, np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1))
    with pytest.raises(ValueError, match="U must have shape"):
        lti_response(A, B, C, D, np.zeros((10, 2, 1)))
    with pytest.raises(ValueError, match="x0 must have shape"):
        lti_response(A, B, C, D, np.zeros((10, 1, 1)), x0=np.zeros(3))
    with pytest.raises(ValueError, match="method must be 'auto', 'block'"):
        lti_response(A, B, C, D, np.zeros((10, 1, 1)), method="fast")


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), nx=st.integers(1, 6), n_u=st.integers(1, 3), n_y=st.integers(1, 3),
       nc=st.sampled_from([1, 2, 5, 9]), N=st.sampled_from([1, 31, 129, 2047, 2048, 2049, 5000]),
       with_x0=st.booleans(), decoupled=st.booleans())
@example(seed=21903266, nx=3, n_u=1, n_y=1, nc=5, N=2047, with_x0=False, decoupled=True)  # radius 1.73 before
def test_block_matches_recursion_across_tiles(seed, nx, n_u, n_y, nc, N, with_x0, decoupled):
    """Full tiles, a shorter last tile and the last N mod T samples (recursion), with initial
    and final states, feedthrough, zero signals inside the active span and subsystems that
    share outputs."""
    rng = np.random.default_rng(seed)
    A, B, C, D = _random_stable(rng, nx, n_u, n_y, radius=0.995)
    if decoupled and nx > 1:  # two subsystems, both read by every output
        h = nx // 2
        A[:h, h:] = 0.0
        A[h:, :h] = 0.0
        A *= 0.995 / np.max(np.abs(np.linalg.eigvals(A)))  # stable again (zeroing moved the eigenvalues)
    U = rng.normal(size=(N, n_u, nc))
    if nc > 2:
        U[:, :, 1] = 0.0  # a zero signal between active ones
    x0 = rng.normal(size=(nx, nc)) if with_x0 else np.zeros((nx, nc))
    Yr, xr = _recursion(A, B, C, D, U, x0)
    Y, xN = lti_response(A, B, C, D, U, x0=x0 if with_x0 else None, final_state=True, method="block")
    np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(Yr))))
    np.testing.assert_allclose(xN, xr, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(xr))))


def test_block_defective_and_overflowing_A():
    """A Jordan block (double integrator) is exact in the block path; an A whose powers over a
    tile overflow falls back to the recursion."""
    rng = np.random.default_rng(11)
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B, C, D = np.array([[0.5], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))
    U = rng.normal(size=(3000, 1, 2))
    Yr, xr = _recursion(A, B, C, D, U, np.zeros((2, 2)))
    Y, xN = lti_response(A, B, C, D, U, final_state=True)
    np.testing.assert_allclose(Y, Yr, rtol=0, atol=1e-10 * np.max(np.abs(Yr)))
    np.testing.assert_allclose(xN, xr, rtol=0, atol=1e-10 * np.max(np.abs(xr)))
    A1, B1, C1 = np.array([[1.5]]), np.ones((1, 1)), np.ones((1, 1))
    U1 = 1e-300 * rng.normal(size=(2100, 1, 1))  # 1.5^2100 * 1e-300 stays finite; 1.5^2048 per tile does not fit
    Yr1, _ = _recursion(A1, B1, C1, D, U1, np.zeros((1, 1)))
    Y1 = lti_response(A1, B1, C1, D, U1)
    assert np.all(np.isfinite(Y1))
    np.testing.assert_allclose(Y1, Yr1, rtol=1e-12, atol=0)
