"""Diagonal PD + notch feedback design with bandwidth and modulus-margin checks.

Section 6.2 of the paper: "The feedback controller K is designed diagonally with a PD
controller and a notch filter as a 5 Hz closed-loop bandwidth and a 6 dB modulus
margin". This module designs such a controller per axis on a discrete (dt = Ts)
diagonal design model (the rigid-body ``G_d``), and checks it against the full plant.

Conventions
-----------
* The controller maps the sampled error ``e[k] = r(k Ts) - y(k Ts)`` to
  ``u_fb[k]`` (negative feedback, direct feedthrough, no computation delay), so it plugs
  into ``simulate_sampled_data(controller=...)``.
* Per axis ``K_i(z)`` is the Tustin discretisation of the lead-type (filtered) PD

  .. math:: K_{PD}(s) = k_p \\frac{1 + s/\\omega_d}{1 + s/\\omega_t},\\quad
            \\omega_d = \\omega_c/\\beta,\\ \\omega_t = \\beta\\omega_c,

  (maximum phase lead at the requested crossover :math:`\\omega_c`) in series with the
  notch :math:`(s^2 + 2\\zeta_z\\omega_n s + \\omega_n^2)/(s^2 + 2\\zeta_p\\omega_n s
  + \\omega_n^2)` discretised by Tustin pre-warped at :math:`\\omega_n`.
  :math:`k_p` is set so that the discrete open loop :math:`|K_i G_{d,ii}|` is 1 at
  :math:`\\omega_c`.
* *Bandwidth* is the open-loop gain-crossover frequency: the highest frequency below
  Nyquist where :math:`|L(e^{j\\omega T_s})| \\ge 1`.
* *Modulus margin* is :math:`1/\\max_\\omega|S|`; the "6 dB modulus margin" requirement
  is :math:`\\max|S| \\le 6` dB (:math:`\\max|S| \\le 2`), checked per axis. With the
  full (coupled) plant the per-axis value is :math:`\\max_\\omega |S_{ii}|` of the MIMO
  sensitivity :math:`S = (I + G K)^{-1}`; :math:`\\max_\\omega\\bar\\sigma(S)` is reported
  too, but it mixes units (m and rad) and is not used for the requirement.
* Closed-loop stability with the full continuous plant is checked on its exact ZOH
  discretisation (the sampled-data loop is stable iff this discrete loop is, for a
  plant without hidden unstable modes).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from sdff._validation import check_positive

if TYPE_CHECKING:  # python-control is imported where used (start-up time)
    import control

__all__ = [
    "FeedbackWarning",
    "FeedbackCheck",
    "FeedbackDesign",
    "pd_notch_siso",
    "design_pd_notch",
    "design_beam_feedback",
    "check_feedback",
]


class FeedbackWarning(UserWarning):
    """A designed feedback controller misses a requirement (bandwidth, margin, stability)."""


def _dt_of(sys: Any, name: str) -> float:
    dt = getattr(sys, "dt", None)
    if dt is None or dt is True or not isinstance(dt, (int, float)) or dt <= 0:
        raise ValueError(
            f"{name} must be a discrete-time python-control system with a numeric dt = Ts > 0; "
            f"got dt={dt!r}"
        )
    return float(dt)


def _freq_grid(Ts: float, n: int = 3000, f_min: float = 0.01) -> np.ndarray:
    f_nyq = 0.5 / Ts
    return np.geomspace(min(f_min, f_nyq / 1e3), f_nyq * (1 - 1e-6), n)


def _frd(sys: Any, f_hz: np.ndarray) -> np.ndarray:
    """Frequency response as an array (n_f, n_y, n_u).

    ``C (zI - A)^-1 B + D`` of the state-space realisation at every point in one batched
    solve (python-control's frequency response evaluates point by point, one solve per
    frequency; the result is the same to rounding).
    """
    import control

    ss = control.ss(sys)
    z = np.exp(1j * 2 * np.pi * f_hz * ss.dt) if ss.isdtime() else 1j * 2 * np.pi * f_hz
    A, B, C, D = (np.asarray(M, dtype=float) for M in (ss.A, ss.B, ss.C, ss.D))
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D.astype(complex), (z.size,) + D.shape).copy()
    M = z[:, None, None] * np.eye(n) - A
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (z.size,) + B.shape))
    return C @ X + D


def _crossover_hz(L: np.ndarray, f_hz: np.ndarray) -> float:
    """Highest frequency where |L| >= 1 (linear interpolation in log), or nan if none."""
    mag = np.abs(L)
    above = np.nonzero(mag >= 1.0)[0]
    if above.size == 0:
        return float("nan")
    i = int(above[-1])
    if i == f_hz.size - 1:
        return float(f_hz[-1])
    m0, m1 = np.log(mag[i]), np.log(mag[i + 1])
    x0, x1 = np.log(f_hz[i]), np.log(f_hz[i + 1])
    x = x0 + (0.0 - m0) * (x1 - x0) / (m1 - m0) if m1 != m0 else x0
    return float(np.exp(x))


def pd_notch_siso(
    kp: float,
    bandwidth_hz: float,
    Ts: float,
    *,
    notch_hz: float | None = None,
    lead_ratio: float = 3.0,
    notch_depth: float = 0.02,
    notch_width: float = 0.3,
) -> control.StateSpace:
    r"""Discrete (dt = Ts) SISO lead-type PD (filtered derivative) with optional notch.

    Parameters
    ----------
    kp : float
        Proportional gain (> 0); the low-frequency gain of the PD.
    bandwidth_hz : float
        Frequency of maximum phase lead (the intended crossover), > 0, below Nyquist.
    Ts : float
        Sampling time (> 0).
    notch_hz : float, optional
        Notch centre frequency, must be below the Nyquist frequency ``1/(2 Ts)``.
    lead_ratio : float, default 3
        :math:`\beta`: derivative corner at ``bandwidth/beta``, filter pole at
        ``bandwidth*beta`` (> 1).
    notch_depth, notch_width : float
        Zero and pole damping ratios of the notch (0 <= depth < width).

    Returns
    -------
    control.StateSpace
        Discrete-time controller, dt = Ts.
    """
    import control

    kp = check_positive("kp", kp)
    Ts = check_positive("Ts", Ts)
    f_nyq = 0.5 / Ts
    fc = check_positive("bandwidth_hz", bandwidth_hz)
    if fc >= f_nyq:
        raise ValueError(f"bandwidth_hz must be below the Nyquist frequency {f_nyq} Hz; got {fc}")
    beta = check_positive("lead_ratio", lead_ratio)
    if beta <= 1.0:
        raise ValueError(f"lead_ratio must be > 1; got lead_ratio={lead_ratio!r}")
    wc = 2 * np.pi * fc
    wd, wt = wc / beta, wc * beta
    pd_c = control.tf([kp / wd, kp], [1.0 / wt, 1.0])
    K = control.c2d(control.ss(pd_c), Ts, method="bilinear")
    if notch_hz is not None:
        fn = check_positive("notch_hz", notch_hz)
        if fn >= f_nyq:
            raise ValueError(
                f"notch_hz must be below the Nyquist frequency {f_nyq} Hz (a mode above it "
                f"aliases; give its aliased frequency instead); got notch_hz={fn}"
            )
        zz = float(notch_depth)
        zp = check_positive("notch_width", notch_width)
        if not (0.0 <= zz < zp):
            raise ValueError(
                f"notch_depth must satisfy 0 <= notch_depth < notch_width={zp}; got {notch_depth!r}"
            )
        wn = 2 * np.pi * fn
        notch_c = control.tf([1.0, 2 * zz * wn, wn**2], [1.0, 2 * zp * wn, wn**2])
        N = control.c2d(control.ss(notch_c), Ts, method="bilinear", prewarp_frequency=wn)
        K = control.series(N, K)
    return K


@dataclass(frozen=True)
class FeedbackCheck:
    """Check of a controller against a (full) plant.

    Attributes
    ----------
    stable : bool
        All closed-loop poles of the discrete loop (ZOH plant, controller) inside the unit
        circle.
    spectral_radius : float
        Largest closed-loop pole magnitude.
    max_sensitivity_db : ndarray, shape (n_axes,)
        Per axis :math:`\\max_\\omega |S_{ii}(e^{j\\omega T_s})|` of the MIMO sensitivity in
        dB; the requirement is <= the design's limit (6 dB).
    max_sigma_sensitivity_db : float
        :math:`\\max_\\omega \\bar\\sigma(S)` in dB (unit-dependent, informative only).
    bandwidth_hz : ndarray, shape (n_axes,)
        Per-axis gain crossover of the diagonal loops ``K_ii G_ii``.
    """

    stable: bool
    spectral_radius: float
    max_sensitivity_db: np.ndarray
    max_sigma_sensitivity_db: float
    bandwidth_hz: np.ndarray

    @property
    def modulus_margin(self) -> np.ndarray:
        """Per-axis modulus margin ``1 / max|S_ii|`` (linear; >= 0.5 for the 6 dB rule)."""
        return 10.0 ** (-self.max_sensitivity_db / 20.0)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict."""
        return {
            "stable": bool(self.stable),
            "spectral_radius": float(self.spectral_radius),
            "max_sensitivity_db": [float(x) for x in self.max_sensitivity_db],
            "modulus_margin": [float(x) for x in self.modulus_margin],
            "max_sigma_sensitivity_db": float(self.max_sigma_sensitivity_db),
            "bandwidth_hz": [float(x) if np.isfinite(x) else None for x in self.bandwidth_hz],
        }


def check_feedback(controller: control.StateSpace, plant: Any, Ts: float | None = None) -> FeedbackCheck:
    """Closed-loop stability, bandwidth and modulus margin of ``controller`` with ``plant``.

    Parameters
    ----------
    controller : control.StateSpace
        Discrete controller (dt = Ts), n_u outputs, n_y inputs.
    plant : control.LTI
        Continuous plant (discretised exactly with ZOH at Ts) or a discrete plant with
        dt = Ts.
    Ts : float, optional
        Defaults to ``controller.dt``.

    Returns
    -------
    FeedbackCheck
    """
    import control

    Tk = _dt_of(controller, "controller")
    Ts = Tk if Ts is None else check_positive("Ts", Ts)
    if abs(Ts - Tk) > 1e-12 * Ts:
        raise ValueError(f"controller.dt must equal Ts={Ts}; got controller.dt={Tk}")
    P = control.ss(plant)
    if P.isctime():
        Pd = control.c2d(P, Ts, method="zoh")
    else:
        if abs(_dt_of(P, "plant") - Ts) > 1e-12 * Ts:
            raise ValueError(f"a discrete plant must have dt = Ts={Ts}; got dt={P.dt}")
        Pd = P
    Kss = control.ss(controller)
    if Pd.ninputs != Kss.noutputs or Pd.noutputs != Kss.ninputs or Pd.ninputs != Pd.noutputs:
        raise ValueError(
            "plant must be square and match the controller (plant n_u = controller outputs, "
            f"plant n_y = controller inputs); got plant {Pd.noutputs}x{Pd.ninputs}, controller "
            f"{Kss.noutputs}x{Kss.ninputs}"
        )
    cl = control.feedback(Pd, Kss, sign=-1)
    poles = np.linalg.eigvals(cl.A) if cl.nstates else np.zeros(0)
    rho = float(np.max(np.abs(poles))) if poles.size else 0.0
    f = _freq_grid(Ts)
    Gf = _frd(Pd, f)
    Kf = _frd(Kss, f)
    n = Gf.shape[1]
    S = np.linalg.inv(np.eye(n)[None] + Gf @ Kf)
    smax = float(np.max(np.linalg.svd(S, compute_uv=False)))
    sii = np.array([np.max(np.abs(S[:, i, i])) for i in range(n)])
    bw = np.array([_crossover_hz(Gf[:, i, i] * Kf[:, i, i], f) for i in range(n)])
    return FeedbackCheck(
        stable=rho < 1.0,
        spectral_radius=rho,
        max_sensitivity_db=20.0 * np.log10(sii),
        max_sigma_sensitivity_db=float(20.0 * np.log10(smax)),
        bandwidth_hz=bw,
    )


@dataclass(frozen=True)
class FeedbackDesign:
    """Result of :func:`design_pd_notch`.

    Attributes
    ----------
    K : control.StateSpace
        Diagonal discrete controller (dt = Ts), ``u_fb = K e``.
    Ts : float
    requested_bandwidth_hz : ndarray, shape (n_axes,)
    kp : ndarray, shape (n_axes,)
        Proportional gains found per axis.
    notch_hz : tuple of (float or None)
        Notch frequency per axis.
    bandwidth_hz : ndarray, shape (n_axes,)
        Achieved gain crossover per axis on the design model.
    max_sensitivity_db : ndarray, shape (n_axes,)
        Per-axis :math:`\\max|S_i|` on the design model, dB.
    max_sensitivity_limit_db : float
        The requirement (6 dB).
    full_plant : FeedbackCheck or None
        Check with the full plant, when one was given.
    """

    K: control.StateSpace
    Ts: float
    requested_bandwidth_hz: np.ndarray
    kp: np.ndarray
    notch_hz: tuple
    bandwidth_hz: np.ndarray
    max_sensitivity_db: np.ndarray
    max_sensitivity_limit_db: float
    full_plant: FeedbackCheck | None = None
    messages: tuple[str, ...] = field(default_factory=tuple)

    @property
    def modulus_margin(self) -> np.ndarray:
        """Per-axis modulus margin ``1 / max|S_i|`` on the design model (linear)."""
        return 10.0 ** (-self.max_sensitivity_db / 20.0)

    @property
    def ok(self) -> bool:
        """True if every per-axis margin meets the limit and, when checked, the full
        closed loop is stable and meets the limit too."""
        ok = bool(np.all(self.max_sensitivity_db <= self.max_sensitivity_limit_db + 1e-9))
        if self.full_plant is not None:
            ok = ok and self.full_plant.stable and bool(
                np.all(self.full_plant.max_sensitivity_db <= self.max_sensitivity_limit_db + 1e-9)
            )
        return ok

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly report."""
        return {
            "Ts": self.Ts,
            "requested_bandwidth_hz": [float(x) for x in self.requested_bandwidth_hz],
            "bandwidth_hz": [float(x) if np.isfinite(x) else None for x in self.bandwidth_hz],
            "kp": [float(x) for x in self.kp],
            "notch_hz": [None if x is None else float(x) for x in self.notch_hz],
            "max_sensitivity_db": [float(x) for x in self.max_sensitivity_db],
            "modulus_margin": [float(x) for x in self.modulus_margin],
            "max_sensitivity_limit_db": self.max_sensitivity_limit_db,
            "full_plant": None if self.full_plant is None else self.full_plant.as_dict(),
            "ok": self.ok,
            "messages": list(self.messages),
        }

    def summary(self) -> str:
        """Human-readable report."""
        lines = [f"PD + notch feedback, Ts = {self.Ts:g} s"]
        for i in range(self.kp.size):
            n = self.notch_hz[i]
            lines.append(
                f"  axis {i}: kp = {self.kp[i]:.4g}, bandwidth {self.bandwidth_hz[i]:.3f} Hz "
                f"(requested {self.requested_bandwidth_hz[i]:.3f}), max|S| = "
                f"{self.max_sensitivity_db[i]:.2f} dB, notch "
                + ("none" if n is None else f"{n:.2f} Hz")
            )
        if self.full_plant is not None:
            fp = self.full_plant
            lines.append(
                f"  full plant: {'stable' if fp.stable else 'UNSTABLE'} (spectral radius "
                f"{fp.spectral_radius:.4f}), max|S_ii| = "
                + ", ".join(f"{x:.2f}" for x in fp.max_sensitivity_db)
                + f" dB (max sigma(S) = {fp.max_sigma_sensitivity_db:.2f} dB), bandwidths "
                + ", ".join(f"{b:.3f}" for b in fp.bandwidth_hz) + " Hz"
            )
        lines.append(f"  requirement max|S| <= {self.max_sensitivity_limit_db:g} dB: "
                     + ("met" if self.ok else "NOT met"))
        lines.extend("  " + m for m in self.messages)
        return "\n".join(lines)


def _per_axis(name: str, value: Any, n: int, *, allow_none: bool) -> list:
    if value is None or np.isscalar(value):
        return [value] * n
    vals = list(value)
    if len(vals) != n:
        raise ValueError(f"{name} must be a scalar or a sequence of length n_axes={n}; got length {len(vals)}")
    if not allow_none and any(v is None for v in vals):
        raise ValueError(f"{name} must not contain None; got {vals!r}")
    return vals


def design_pd_notch(
    model: control.StateSpace,
    *,
    bandwidth_hz: float | Sequence[float] = 5.0,
    notch_hz: float | Sequence[float | None] | None = None,
    plant: Any = None,
    lead_ratio: float = 3.0,
    notch_depth: float = 0.02,
    notch_width: float = 0.3,
    max_sensitivity_db: float = 6.0,
    strict: bool = False,
) -> FeedbackDesign:
    """Design a diagonal PD + notch controller on a diagonal discrete design model.

    Parameters
    ----------
    model : control.StateSpace
        Discrete (dt = Ts) square design model; only its diagonal ``G_ii`` is used
        (e.g. the diagonal rigid-body ``G_d`` of :func:`sdff.plants.beam_model`).
    bandwidth_hz : float or sequence, default 5
        Requested gain crossover per axis.
    notch_hz : float, sequence of (float or None), or None
        Notch frequency per axis (None: no notch on that axis). Must be below Nyquist.
    plant : control.LTI, optional
        Full plant (continuous or discrete with dt = Ts) for the stability and MIMO
        modulus-margin check (:func:`check_feedback`).
    lead_ratio, notch_depth, notch_width
        See :func:`pd_notch_siso`.
    max_sensitivity_db : float, default 6
        The modulus-margin requirement, ``max|S| <= max_sensitivity_db``.
    strict : bool, default False
        Raise ``ValueError`` instead of warning (:class:`FeedbackWarning`) when a
        requirement is missed.

    Returns
    -------
    FeedbackDesign
    """
    import control

    Ts = _dt_of(model, "model")
    G = control.ss(model)
    if G.ninputs != G.noutputs:
        raise ValueError(f"model must be square; got {G.noutputs} outputs x {G.ninputs} inputs")
    n = G.ninputs
    bws = [check_positive(f"bandwidth_hz[{i}]", b) for i, b in enumerate(_per_axis("bandwidth_hz", bandwidth_hz, n, allow_none=False))]
    notches = _per_axis("notch_hz", notch_hz, n, allow_none=True)
    limit = float(max_sensitivity_db)
    f = _freq_grid(Ts)
    Gf = _frd(G, f)
    blocks, kps, bw_ach, smax = [], [], [], []
    for i in range(n):
        Ki, kp, bw_i, s_i = _design_axis(G, i, bws[i], notches[i], Ts, f, Gf[:, i, i], lead_ratio=lead_ratio,
                                         notch_depth=notch_depth, notch_width=notch_width)
        bw_ach.append(bw_i)
        smax.append(s_i)
        kps.append(kp)
        blocks.append(Ki)
    K = control.append(*blocks) if n > 1 else blocks[0]
    K = control.ss(K.A, K.B, K.C, K.D, Ts)
    check = check_feedback(K, plant, Ts) if plant is not None else None
    design = FeedbackDesign(
        K=K, Ts=Ts, requested_bandwidth_hz=np.array(bws), kp=np.array(kps),
        notch_hz=tuple(notches), bandwidth_hz=np.array(bw_ach),
        max_sensitivity_db=np.array(smax), max_sensitivity_limit_db=limit, full_plant=check,
    )
    msgs = _requirement_messages(smax, check, limit)
    if msgs:
        text = "; ".join(msgs)
        if strict:
            raise ValueError(f"feedback design misses its requirements: {text}")
        warnings.warn(f"feedback design misses its requirements: {text}", FeedbackWarning, stacklevel=2)
    return FeedbackDesign(**{**design.__dict__, "messages": tuple(msgs)})


def _design_axis(G: control.StateSpace, i: int, bw: float, notch: float | None, Ts: float, f: np.ndarray,
                 G_ii: np.ndarray, **shape: float) -> tuple[control.StateSpace, float, float, float]:
    """One axis of :func:`design_pd_notch`: (K_i, kp, achieved crossover [Hz], max|S_ii| [dB]).

    kp makes ``|K_i G_ii| = 1`` at the requested bandwidth ``bw``; ``G_ii`` is the diagonal
    element on the grid ``f`` and ``shape`` the lead and notch options of :func:`pd_notch_siso`.
    """
    K1 = pd_notch_siso(1.0, bw, Ts, notch_hz=notch, **shape)
    Lc = _frd(K1, np.array([bw]))[0, 0, 0] * _G_at(G, i, bw)
    if not np.isfinite(Lc) or abs(Lc) == 0:
        raise ValueError(f"model diagonal G[{i},{i}] has no usable gain at {bw} Hz; got {Lc!r}")
    kp = 1.0 / abs(Lc)
    Ki = pd_notch_siso(kp, bw, Ts, notch_hz=notch, **shape)
    L = _frd(Ki, f)[:, 0, 0] * G_ii
    return Ki, kp, _crossover_hz(L, f), float(20 * np.log10(np.max(np.abs(1.0 / (1.0 + L)))))


def _requirement_messages(smax: list[float], check: "FeedbackCheck | None", limit: float) -> list[str]:
    """The modulus-margin (and, with the full plant, stability) requirements that are missed."""
    msgs = []
    for i in range(len(smax)):
        if smax[i] > limit + 1e-9:
            msgs.append(f"axis {i}: max|S| = {smax[i]:.2f} dB exceeds {limit:g} dB on the design model")
    if check is not None:
        if not check.stable:
            msgs.append(f"closed loop with the full plant is UNSTABLE (spectral radius {check.spectral_radius:.4f})")
        for i, v in enumerate(check.max_sensitivity_db):
            if v > limit + 1e-9:
                msgs.append(f"full plant axis {i}: max|S_ii| = {v:.2f} dB exceeds {limit:g} dB")
    return msgs


def _G_at(G: control.StateSpace, i: int, f_hz: float) -> complex:
    """Diagonal element ``G[i, i]`` of a discrete system at ``f_hz``."""
    return complex(_frd(G, np.array([f_hz]))[0, i, i])


def design_beam_feedback(
    beam: Any,
    *,
    bandwidth_hz: float | Sequence[float] = 5.0,
    notch_hz: float | Sequence[float | None] | None | str = "first_flexible",
    **kwargs: Any,
) -> FeedbackDesign:
    """PD + notch for a :class:`sdff.plants.BeamModel`: designed on ``beam.G_d``, checked
    with ``beam.G_c``; by default the notch is at the first flexible mode on every axis.

    Parameters
    ----------
    beam : sdff.plants.BeamModel
    bandwidth_hz : float or sequence, default 5
    notch_hz : "first_flexible", float, sequence or None
    **kwargs
        Passed to :func:`design_pd_notch`.
    """
    if isinstance(notch_hz, str):
        if notch_hz != "first_flexible":
            raise ValueError(f"notch_hz must be 'first_flexible', a number, a sequence or None; got {notch_hz!r}")
        notch_hz = float(np.min(beam.flexible_hz))
    return design_pd_notch(beam.G_d, bandwidth_hz=bandwidth_hz, notch_hz=notch_hz, plant=beam.G_c, **kwargs)
