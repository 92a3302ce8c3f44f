"""Tracking metrics: RMS of e[k] and e(t) per axis (Definition 3, eq. 4)."""

from __future__ import annotations

import numpy as np

from sdff._validation import check_finite_array

__all__ = ["rms", "rms_per_axis"]


def rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along ``axis`` (per axis of a (N, n_y) error by default)."""
    arr = check_finite_array("x", x)
    if arr.size == 0:
        raise ValueError("x must not be empty; got an empty array")
    return np.sqrt(np.mean(arr**2, axis=axis))


def rms_per_axis(e: np.ndarray, names) -> dict[str, float]:
    """RMS of a (N, n_y) error as ``{name: value}``, the form the JSON outputs use."""
    r = np.atleast_1d(rms(np.asarray(e).reshape(len(e), -1)))
    names = list(names)
    if len(names) != r.size:
        raise ValueError(f"names must have {r.size} entries; got {len(names)}")
    return {n: float(v) for n, v in zip(names, r)}
