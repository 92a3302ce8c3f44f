"""Shared argument checks (sdff._validation): signals of (N, n) and state-space systems."""

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sdff._validation import as_state_space, check_signal


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 20), st.integers(1, 4)),
              elements=st.floats(-1e6, 1e6, allow_nan=False)))
def test_a_signal_of_the_right_shape_passes_unchanged(x):
    out = check_signal("e", x, x.shape[0], x.shape[1])
    assert out.shape == x.shape and np.array_equal(out, x)


def test_a_1d_signal_is_one_column_only_for_one_channel():
    x = np.arange(5.0)
    assert check_signal("f", x, 5, 1, dims=("N", "n_u")).shape == (5, 1)
    with pytest.raises(ValueError, match=r"^f must have shape \(N, n_u\)=\(5, 2\); got shape \(5,\)$"):
        check_signal("f", x, 5, 2, dims=("N", "n_u"))


def test_a_signal_of_the_wrong_shape_or_with_nan_is_refused():
    with pytest.raises(ValueError, match=r"^e must have shape \(N, n_y\)=\(4, 2\); got shape \(4, 3\)$"):
        check_signal("e", np.zeros((4, 3)), 4, 2)
    bad = np.zeros((4, 2))
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match=r"^e must be finite; got 1 non-finite entries in e$"):
        check_signal("e", bad, 4, 2)


def test_as_state_space_realises_a_transfer_function():
    tf = control.tf([1.0], [2.0, 0.5, 3.0])
    ss = as_state_space("plant", tf)
    assert isinstance(ss, control.StateSpace)
    w = np.array([0.1, 1.0, 10.0])
    assert np.allclose(ss(1j * w), tf(1j * w), rtol=1e-12, atol=0)
    same = control.ss(tf)
    assert as_state_space("plant", same) is same


def test_as_state_space_names_the_argument_and_the_type():
    with pytest.raises(TypeError, match=r"^controller must be a python-control StateSpace or TransferFunction; "
                                        r"got ndarray$"):
        as_state_space("controller", np.eye(2))
