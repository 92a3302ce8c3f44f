"""Argument checks shared by the whole package.

Every check raises an error that names the argument, states what was expected and
shows the value received, e.g. ``ValueError: Ts must be a finite number > 0; got Ts=-0.005``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "check_positive",
    "check_nonnegative",
    "check_int",
    "check_integer_ratio",
    "check_finite_array",
    "check_signal",
    "as_state_space",
]


def check_positive(name: str, value: Any) -> float:
    """Return ``value`` as float if it is finite and > 0, else raise ``ValueError``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number > 0; got {name}={value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0; got {name}={value!r}")
    return v


def check_nonnegative(name: str, value: Any) -> float:
    """Return ``value`` as float if it is finite and >= 0, else raise ``ValueError``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number >= 0; got {name}={value!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{name} must be a finite number >= 0; got {name}={value!r}")
    return v


def check_int(name: str, value: Any, *, minimum: int | None = None) -> int:
    """Return ``value`` as int if it is an integer (not bool) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise TypeError(f"{name} must be an integer; got {name}={value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {name}={value!r}")
    return v


def check_integer_ratio(
    name_slow: str, slow: float, name_fast: str, fast: float, *, rtol: float = 1e-9
) -> int:
    """Return the integer ratio ``slow / fast`` or raise if it is not an integer.

    Used wherever a slower period must be an exact multiple of a faster one
    (controller period vs I/O tick, Ts vs the fine evaluation grid, ...).
    """
    slow = check_positive(name_slow, slow)
    fast = check_positive(name_fast, fast)
    ratio = slow / fast
    n = round(ratio)
    if n < 1 or abs(ratio - n) > rtol * max(1.0, ratio):
        raise ValueError(
            f"{name_slow} must be an integer multiple of {name_fast}; "
            f"got {name_slow}={slow!r}, {name_fast}={fast!r} (ratio {ratio!r})"
        )
    return int(n)


def check_finite_array(name: str, value: Any, *, ndim: int | None = None) -> np.ndarray:
    """Return ``value`` as a float ndarray, raising if it holds NaN/inf or has the wrong ndim."""
    arr = np.asarray(value, dtype=float)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(
            f"{name} must be a {ndim}-D array; got {name} with shape {arr.shape}"
        )
    # a sum is finite iff every entry is (barring overflow of huge finite entries, which
    # the elementwise test then clears) -- and it needs no N-sized temporary
    with np.errstate(over="ignore", invalid="ignore"):
        quick = bool(np.isfinite(np.sum(arr))) if arr.size else True
    if not quick and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name} must be finite; got {bad} non-finite entries in {name}")
    return arr


def check_signal(name: str, value: Any, n_samples: int, n_channels: int, *,
                 dims: tuple[str, str] = ("N", "n_y")) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (n_samples, n_channels).

    A 1-D signal is accepted (as one column) when ``n_channels == 1``. ``dims`` names the
    two dimensions in the error, e.g. ``e must have shape (N, n_y)=(256, 2); got shape (256,)``.
    """
    arr = check_finite_array(name, value)
    if arr.ndim == 1 and n_channels == 1:
        arr = arr[:, None]
    if arr.shape != (n_samples, n_channels):
        raise ValueError(f"{name} must have shape ({dims[0]}, {dims[1]})=({n_samples}, {n_channels}); "
                         f"got shape {arr.shape}")
    return arr


def as_state_space(name: str, sys: Any) -> Any:
    """Return ``sys`` as a python-control ``StateSpace`` (a ``TransferFunction`` is realised
    with ``tf2ss``), else raise ``TypeError`` naming the argument and the type received."""
    import control  # python-control only where a system is checked

    if isinstance(sys, control.TransferFunction):
        sys = control.tf2ss(sys)
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"{name} must be a python-control StateSpace or TransferFunction; got {type(sys).__name__}")
    return sys
