"""The reference of a campaign, for every axis of any machine, and its feasibility check.

Two kinds of reference (the scenario's ``[reference]`` table, :mod:`hil.campaign.scenario`):

* **point-to-point moves** (:func:`point_to_point_reference`): per axis an ``order``-th order
  profile (:func:`sdff.trajectory.plan_point_to_point`) of its own distance and bounds, all
  starting at ``t_start``; an axis of distance 0 stays at rest. A diagonal XY move is two
  axes with the same distance and bounds.
* **a user's own sampled reference** (:func:`sampled_reference`, :func:`read_reference_file`):
  one column per axis, sampled at ``rate_hz`` (the control rate or finer) from t = 0, starting
  at rest at 0. Between samples it is the quintic interpolating spline of the samples
  (:func:`scipy.interpolate.make_interp_spline`), whose derivatives the basis Psi (eq. 43) and
  the feasibility check read; after the last sample it holds the last value.

:func:`check_feasible` checks a reference against the machine before any trial: the stroke
(the MIMO sensors' readings of a rigid move, ``pinv(T_y) r``, against the machine's
``stroke``) and the current the rigid-body model needs (``T_u (M r'' + C r' + K r)`` per
MIMO actuator divided by its force constant, against ``current_limit``; M, C, K of
:func:`hil.linear.control_design.rigid_body_data`). It raises :class:`BadReference`, one
line naming the key, the axis, the time and the margin.
"""

from __future__ import annotations

import hashlib
import io
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

__all__ = ["BadReference", "BOUND_NAMES", "SampledTrajectory", "default_moves", "point_to_point_reference", "sampled_reference",
           "read_reference_file", "reference_file_hash", "check_feasible", "MAX_REFERENCE_SAMPLES"]

#: The bounds of a point-to-point profile, in order (order n uses the first n).
BOUND_NAMES: tuple[str, ...] = ("v_max", "a_max", "j_max", "s_max")
#: Most samples of a user's reference file (per axis): a 600 s trial at 100 kHz.
MAX_REFERENCE_SAMPLES: int = 60_000_000


class BadReference(ValueError):
    """A reference the machine cannot follow, or a reference file that cannot be read (one line).

    Parameters
    ----------
    message : str
    key : str, optional
        The scenario key at fault (``"reference.distance"``, ``"reference.file"``).
    """

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


def default_moves(machine: Any) -> list[dict[str, float]]:
    """The machine's default moves, one per axis, from the ``[reference]`` table of its ``machine.toml``.

    ``distance`` is one number (the first axis; the others at rest) or one per axis; a bound is one
    number for every axis or one per axis; a ``[reference.AXIS]`` table sets one axis by name. The
    scenario's ``[reference]`` table reads the same way (:mod:`hil.campaign.scenario`).
    """
    n, tab = machine.n_axes, machine.reference
    moves: list[dict[str, float]] = [{} for _ in range(n)]
    for k in ("distance", *BOUND_NAMES):
        v = tab.get(k)
        if v is None:
            continue
        vals = list(v) if isinstance(v, (list, tuple)) else ([v] + [0.0] * (n - 1) if k == "distance" else [v] * n)
        if len(vals) != n:
            raise ValueError(f"machine {machine.name!r}: reference.{k} must be one number or {n} (one per axis); "
                             f"got {v!r}")
        for i, x in enumerate(vals):
            moves[i][k] = float(x)
    for i, a in enumerate(machine.axis_names):
        for k, x in (tab.get(a) or {}).items():
            moves[i][k] = float(x)
    return moves


def point_to_point_reference(axes: Sequence[str], moves: Sequence[Mapping[str, float]], *, t_start: float,
                             order: int = 4) -> Reference:
    """Per axis an ``order``-th order point-to-point move (module docstring).

    Parameters
    ----------
    axes : sequence of str
        The machine's axis names.
    moves : sequence of mapping
        One per axis: ``distance`` (in the axis's unit) and the bounds ``v_max`` .. ``s_max``
        (those above ``order`` are not used).
    t_start : float
        Start of every move, s.
    order : int
        Profile order 1..4.
    """
    if len(moves) != len(axes):
        raise ValueError(f"moves must hold one move per axis {tuple(axes)}; got {len(moves)}")
    trajs = []
    for mv in moves:
        d = float(mv["distance"])
        if d == 0.0:
            trajs.append(ZeroTrajectory())
            continue
        trajs.append(plan_point_to_point(d, order, t_start=t_start, **{k: mv[k] for k in BOUND_NAMES[:order]}))
    return Reference(trajs, names=tuple(axes))


class SampledTrajectory:
    """A user's sampled reference of one axis: the quintic spline through its samples (module docstring).

    Parameters
    ----------
    samples : array_like, shape (n,)
        Positions at ``t_k = k / rate_hz``, k = 0 .. n - 1 (n >= 6).
    rate_hz : float
        Sample rate, Hz.
    """

    def __init__(self, samples: Any, rate_hz: float) -> None:
        from scipy.interpolate import make_interp_spline

        x = np.asarray(samples, dtype=float)
        if x.ndim != 1 or x.size < 6 or not np.isfinite(x).all():
            raise ValueError(f"samples must be at least 6 finite values in a row; got shape {x.shape}")
        self.rate_hz = float(rate_hz)
        self.samples = x
        self.t_start = 0.0
        self.t_end = (x.size - 1) / self.rate_hz
        t = np.arange(x.size) / self.rate_hz
        self._spline = make_interp_spline(t, x, k=5)
        self._derivs: dict[int, Any] = {0: self._spline}

    def derivative(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """m-th derivative at times ``t`` (the last sample held after the end, rest before 0)."""
        tt = np.asarray(t, dtype=float)
        if m not in self._derivs:
            self._derivs[m] = self._spline.derivative(m) if m <= 5 else None
        f = self._derivs[m]
        inside = (tt >= 0.0) & (tt <= self.t_end)
        out = np.zeros(tt.shape) if f is None else np.where(inside, f(np.clip(tt, 0.0, self.t_end)), 0.0)
        if m == 0:
            out = np.where(tt > self.t_end, self.samples[-1], out)
        return out

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        return self.derivative(t, 0)


def sampled_reference(samples: Any, rate_hz: float, axes: Sequence[str], *, control_ts: float,
                      key: str = "reference") -> Reference:
    """A user's own reference from arrays: one column per axis, sampled at ``rate_hz`` from t = 0.

    Parameters
    ----------
    samples : array_like, shape (n, n_axes) (or (n,) for one axis)
        Positions in the axes' units; the first row must be 0 (the machine starts at rest there).
    rate_hz : float
        Sample rate, Hz: the control rate ``1 / control_ts`` or a whole multiple of it.
    axes : sequence of str
        The machine's axis names (the columns, in order).
    control_ts : float
        The machine's control period, s.
    key : str
        The scenario key named in errors.

    Raises
    ------
    BadReference
        Wrong shape, non-finite values, a rate below the control rate or not a whole multiple of
        it, or a first row that is not at rest at 0.
    """
    x = np.asarray(samples, dtype=float)
    if x.ndim == 1 and len(axes) == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[1] != len(axes):
        raise BadReference(f"{key} must hold one column per axis {tuple(axes)}; got an array of shape {x.shape}",
                             key)
    if x.shape[0] < 6 or x.shape[0] > MAX_REFERENCE_SAMPLES:
        raise BadReference(f"{key} must hold 6 to {MAX_REFERENCE_SAMPLES} samples per axis; got {x.shape[0]}", key)
    if not np.isfinite(x).all():
        bad = np.argwhere(~np.isfinite(x))[0]
        raise BadReference(f"{key} must be finite; got {float(x[bad[0], bad[1]])!r} at sample {bad[0]} of axis "
                             f"{axes[bad[1]]!r}", key)
    fs = float(rate_hz)
    ratio = fs * control_ts
    if not (math.isfinite(fs) and fs > 0 and ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) <= 1e-9 * ratio):
        raise BadReference(f"{key}'s sample rate must be the control rate {1 / control_ts:g} Hz or a whole "
                             f"multiple of it; got {rate_hz!r} Hz", key)
    if np.any(x[0] != 0.0):
        j = int(np.flatnonzero(x[0] != 0.0)[0])
        raise BadReference(f"{key} must start at rest at 0 (the machine starts there); got {float(x[0, j])!r} on axis "
                             f"{axes[j]!r} at t = 0", key)
    return Reference([SampledTrajectory(x[:, j], fs) for j in range(x.shape[1])], names=tuple(axes))


def _file_bytes(path: str | Path, key: str) -> bytes:
    """The content of a reference file (at most ``16 * MAX_REFERENCE_SAMPLES`` bytes), one line if not."""
    p = Path(path)
    if not p.is_file():
        raise BadReference(f"{key} must be a .csv or .npy file; got {str(p)!r} (no such file)", key)
    limit = 16 * MAX_REFERENCE_SAMPLES
    try:
        with open(p, "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise BadReference(f"{key} {str(p)!r} cannot be read: {exc.strerror or exc}", key) from None
    if len(data) > limit:
        raise BadReference(f"{key} {str(p)!r} is larger than {limit} bytes", key)
    return data


def reference_file_hash(path: str | Path, *, key: str = "reference.file") -> str:
    """``"sha256:<64 hex digits>"`` of a reference file's content (the scenario records it: a resumed
    campaign whose file changed is refused, :mod:`hil.campaign.scenario`)."""
    return "sha256:" + hashlib.sha256(_file_bytes(path, key)).hexdigest()


def read_reference_file(path: str | Path, axes: Sequence[str], *, key: str = "reference.file",
                        sha256: str | None = None) -> np.ndarray:
    """The samples of a user's reference file: ``.npy`` (shape (n, n_axes) or (n,)) or ``.csv``.

    A CSV has one column per axis, optionally under a header row naming the axes (then the
    columns are taken by name, in any order); ``#`` starts a comment line. The file is read
    once; with ``sha256`` (``"sha256:<hex>"``) the bytes read must hash to it.

    Raises
    ------
    BadReference
        The file is missing, of another kind, unreadable, not numeric, or (with ``sha256``) its
        content is not the one recorded (one line naming it).
    """
    p = Path(path)
    data = _file_bytes(p, key)
    if sha256 is not None:
        now = "sha256:" + hashlib.sha256(data).hexdigest()
        if now != sha256:
            raise BadReference(f"{key} {str(p)!r} changed since the scenario was recorded: its content hashes to "
                               f"{now}, the scenario records {sha256}", key)
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            arr = np.load(io.BytesIO(data), allow_pickle=False)
            if arr.dtype.kind not in "fiu":
                raise ValueError(f"dtype {arr.dtype} is not numeric")
            return np.asarray(arr, dtype=float)
        if suffix == ".csv":
            return _read_csv(p, data.decode("utf-8"), tuple(axes), key)
    except BadReference:
        raise
    except (OSError, ValueError) as exc:
        raise BadReference(f"{key} {str(p)!r} cannot be read: {str(exc).splitlines()[0] if str(exc) else exc}",
                             key) from None
    raise BadReference(f"{key} must be a .csv or .npy file; got {str(p)!r}", key)


def _read_csv(p: Path, text: str, axes: tuple[str, ...], key: str) -> np.ndarray:
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError("no data rows")
    head = [c.strip() for c in lines[0].split(",")]
    order = None
    try:
        [float(c) for c in head]
    except ValueError:
        missing = [a for a in axes if a not in head]
        if missing:
            raise BadReference(f"{key} {str(p)!r}: its header {head} must name every axis {list(axes)}; "
                                 f"missing {missing}", key) from None
        order = [head.index(a) for a in axes]
        lines = lines[1:]
    rows = np.array([[float(c) for c in ln.split(",")] for ln in lines], dtype=float)
    if rows.ndim != 2:
        raise ValueError("rows of unequal length")
    return rows[:, order] if order is not None else rows


def check_feasible(machine: Any, reference: Reference, duration: float, *, key: str = "reference") -> dict[str, float]:
    """Stroke and current of a reference through the machine's rigid-body model (module docstring).

    Parameters
    ----------
    machine : hil.model.machine.Machine
    reference : sdff.trajectory.Reference
        One axis per machine axis.
    duration : float
        Trial length, s: the reference is checked on the I/O ticks of ``[0, duration]``.
    key : str
        The scenario key named in a refusal.

    Returns
    -------
    dict
        ``peak_sensor`` (m) and ``peak_current`` (A; NaN when the machine has no rigid-body data).

    Raises
    ------
    BadReference
        The move takes a sensor beyond the stroke, or needs more current than the limit.
    """
    from hil.linear.control_design import rigid_body_data

    t = np.arange(int(round(duration / machine.tick)) + 1) * machine.tick
    r = reference.derivative(t, 0)
    s = r @ np.linalg.pinv(machine.Ty).T  # (n, n_mimo_sensors): the readings of a rigid move
    peak = np.abs(s).max(axis=0)
    j = int(np.argmax(peak))
    if peak[j] > machine.stroke:
        k = int(np.argmax(np.abs(s[:, j])))
        sensor = machine.sensors[machine.mimo_sensors[j]].name
        raise BadReference(f"{key} must keep every sensor within the machine's stroke {machine.stroke:g} m; the "
                             f"move takes sensor {sensor!r} to {s[k, j]:.4g} m at t = {t[k]:.4g} s "
                             f"({peak[j] / machine.stroke:.3g}x the stroke)", key)
    try:
        mass, damping, stiffness = (np.asarray(x) for x in rigid_body_data(machine))
    except ValueError:
        if machine.feedback.get("design"):  # a machine with its own design and no rigid-body data
            return {"peak_sensor": float(peak.max()), "peak_current": float("nan")}
        raise
    u = mass * reference.derivative(t, 2) + damping * reference.derivative(t, 1) + stiffness * r
    kf = np.array([machine.actuators[i].force_constant for i in machine.mimo_actuators])
    cur = (u @ machine.Tu.T) / kf
    ipk = np.abs(cur).max(axis=0)
    a = int(np.argmax(ipk))
    if ipk[a] > machine.current_limit:
        k = int(np.argmax(np.abs(cur[:, a])))
        act = machine.actuators[machine.mimo_actuators[a]].name
        raise BadReference(f"{key} must need at most the machine's current limit {machine.current_limit:g} A "
                             f"through its rigid-body model; the move needs {cur[k, a]:.4g} A on actuator {act!r} "
                             f"at t = {t[k]:.4g} s ({ipk[a] / machine.current_limit:.3g}x the limit): lower the "
                             "acceleration bound or the distance", key)
    return {"peak_sensor": float(peak.max()), "peak_current": float(ipk.max())}
