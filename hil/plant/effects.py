"""Realism effects of the emulated machine and the named profiles that group them.

The paper (Mae et al. 2025, sections 6.4-6.5) measured smaller gains on the real set-up
than in its simulation (interaction compensation: about 10x on R_z instead of 100x; the
multirate ZOH differentiator: "a little" on y instead of 5x) and errors about 10x (y) and
4-20x (R_z) larger, which it puts down to "dynamics not included in the simulation model,
measurement noise, quantization of the sensors and actuators, and communication delay".
:class:`Effects` holds those phenomena for the emulator; :class:`hil.plant.core.PlantCore`
applies them, once, so every runner (in process, batched, served over UDP) gets them.

Profiles (:func:`profile_effects`):

``ideal``
    Today's ideal twin: no effect on (the scenario's ``[sensor]`` table still sets the 1 um
    quantisation). Bit-identical to the emulator before the profiles existed.
``experiment``
    The effects a real version of this rig has, each with its value and source (the
    table below; "assumption" marks an engineering assumption where the paper and the
    parts it names give no number).

============== ======================================== ===============================================
effect         value (``experiment``)                   source
============== ======================================== ===============================================
delay          1 tick measurement + 1 tick actuation    paper 6.1: 1024 Hz real-time controller on
               (2 x 1/1024 s = 1.95 ms read-to-act)     EtherCAT; the inputs of cycle k are latched at
                                                        its start, the outputs computed from them leave
                                                        with the frame of cycle k+1 (one cycle each way)
amplifier      first-order current loop, 2 kHz          assumption: a servo current amplifier driving a
               bandwidth (tau = 80 us), exact per       low-inductance voice coil (AVM19-5 class) has a
               physics step                             current-loop bandwidth of a few kHz
dac            16 bit over +-1.5 A: 45.8 uA             assumption: 16-bit +-10 V analog output terminal
                                                        for the +-I_max amplifier input (ADC: the sensors'
                                                        1 um quantisation of the ``[sensor]`` table, paper)
sensor_noise   white 1.0 um RMS per sensor and 1024 Hz  paper 6.1: the Philtec D64-NQ sensors' resolution
               sample (PSD 2 sigma^2 / f_s =            "~1 um", read as their RMS noise per sample (the
               1.95e-15 m^2/Hz, 44 nm/sqrt(Hz)) plus    resolution of an analog displacement sensor is its
               first-order (Ornstein-Uhlenbeck) drift   noise-equivalent displacement; its wide-band noise
               0.1 um RMS, corner 0.5 Hz; independent   aliases into the 1024 Hz samples); white spectrum
               per sensor (on top of the ``[sensor]``   and the drift of a reflectance sensor (source
               table's 1 um quantisation)               intensity, temperature): assumption
floor          floor acceleration along y, white noise  the VC-A vibration criterion (50 um/s, the usual
               through a 4th-order Butterworth band     class of a precision laboratory floor; VC-B is
               pass 2-40 Hz, scaled to 50 um/s RMS      25 um/s); assumption: the rig stands on a lab
               floor velocity (about 1.9 um RMS floor   table whose top reaches VC-A over the band (VC-A
               displacement within 2-40 Hz; no          bounds each one-third-octave band, so this floor
               one-third-octave band above 18 um/s)     is within VC-A in every band); applied as the
                                                        inertial load -m a_floor(t) on every body (the
                                                        machine frame carries the suspension, magnets
                                                        and sensor heads)
force_constant k_f(x) = k_f0 (1 - c x^2), c = 1e4 m^-2  assumption: the bell-shaped force-stroke curve of
               (-1 % at the +-1 mm stroke, -6 % at      a voice coil (AVM19-5: 5 mm stroke); x is the
               +-2.5 mm), x the coil's displacement     coil's displacement in its magnet, evaluated at
               in its magnet                            every physics step
mismatch       k_f per coil x (1.02, 0.985, 1.01)       assumption: a few % coil-to-coil spread of the
                                                        force constant (datasheets give +-10 % tolerance)
coupling       +4 g at x = +0.24 m (sensor target at    assumption: parts a real beam carries; the two
               the tip) and +8 g at x = -0.12 m (cable  masses have no net first moment (the centre of
               clamp), in the MJCF                      mass does not move) but make the bending modes
                                                        asymmetric, so bending couples into R_z
============== ======================================== ===============================================

Considered and left out: a rotational (yaw, about z) floor component. Horizontal floor
motion over the ~0.5 m footprint of the frame is coherent (floor wavelengths of metres at
these frequencies), so the frame's yaw is of order (differential floor motion) / footprint,
a fraction of 1.9 um / 0.5 m: well below 1 urad RMS, against the ~4 urad R_z error the DAC
already leaves in the full structure (order-of-magnitude estimate; no source gives more).

Each effect is switched on or off on its own (:data:`EFFECT_NAMES`); a switch turns the
profile's value of that effect on or off. Random effects are seeded per trial like the
sensor noise: ``default_rng([seed, trial_index, effect_id])`` with :data:`EFFECT_IDS`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from sdff._validation import check_int, check_nonnegative

__all__ = ["Effects", "EFFECT_NAMES", "EFFECT_IDS", "PROFILES", "profile_effects", "EXPERIMENT",
           "NoiseStream", "FloorStream", "model_with_masses"]

#: Names of the effects, in the order of the module table.
EFFECT_NAMES: tuple[str, ...] = ("delay", "amplifier", "dac", "sensor_noise", "floor", "force_constant",
                                 "mismatch", "coupling")
#: Third entry of the seed of the random effects: ``default_rng([seed, trial_index, id])``.
EFFECT_IDS: dict[str, int] = {"sensor_noise": 1, "floor": 2}
#: Names of the realism profiles.
PROFILES: tuple[str, ...] = ("ideal", "experiment")


@dataclass(frozen=True)
class Effects:
    """The realism effects of the machine (all off by default: the ideal twin).

    Parameters
    ----------
    actuation_delay_ticks : int
        The command handed to the plant at tick i acts from tick ``i + d`` (computation and
        EtherCAT output), I/O ticks (>= 0).
    measurement_delay_ticks : int
        Added to the sensor model's delay (EtherCAT input), ticks (>= 0).
    amplifier_bandwidth_hz : float
        Bandwidth of the first-order current loop, Hz; 0 = ideal (the current follows the
        set-point at once). Integrated exactly per physics step: the force of a step uses
        the step's mean current.
    dac_resolution : float
        Quantisation of the current set-point, A (0 = none).
    noise_white_std : float
        White Gaussian sensor noise, m RMS per sensor.
    noise_drift_std : float
        Stationary RMS of the first-order (Ornstein-Uhlenbeck) sensor drift, m.
    noise_drift_corner_hz : float
        Corner frequency of the drift, Hz (> 0 when the drift is on).
    floor_velocity_rms : float
        RMS floor velocity along y in the band, m/s (0 = off).
    floor_band_hz : tuple of 2 float
        Pass band of the floor acceleration (4th-order Butterworth band pass), Hz.
    kf_curvature : float
        c of ``k_f(x) = k_f0 (1 - c x^2)``, 1/m^2 (x: coil displacement in its magnet).
    kf_gain : tuple of 3 float
        Per-coil force-constant factors (1 = nominal).
    added_masses : tuple of (mass kg, x m) pairs
        Point masses welded to the beam at x (merged into the segment that holds x).
    """

    actuation_delay_ticks: int = 0
    measurement_delay_ticks: int = 0
    amplifier_bandwidth_hz: float = 0.0
    dac_resolution: float = 0.0
    noise_white_std: float = 0.0
    noise_drift_std: float = 0.0
    noise_drift_corner_hz: float = 0.5
    floor_velocity_rms: float = 0.0
    floor_band_hz: tuple[float, float] = (2.0, 40.0)
    kf_curvature: float = 0.0
    kf_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    added_masses: tuple[tuple[float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("actuation_delay_ticks", "measurement_delay_ticks"):
            set_(self, name, check_int(name, getattr(self, name), minimum=0))
        for name in ("amplifier_bandwidth_hz", "dac_resolution", "noise_white_std", "noise_drift_std",
                     "floor_velocity_rms", "kf_curvature"):
            set_(self, name, check_nonnegative(name, getattr(self, name)))
        if self.noise_drift_std > 0 and not self.noise_drift_corner_hz > 0:
            raise ValueError(f"noise_drift_corner_hz must be > 0 when the drift is on; "
                             f"got noise_drift_corner_hz={self.noise_drift_corner_hz!r}")
        lo, hi = (float(v) for v in self.floor_band_hz)
        if not 0 < lo < hi < 512.0:
            raise ValueError(f"floor_band_hz must be (lo, hi) with 0 < lo < hi < 512 Hz; "
                             f"got floor_band_hz={self.floor_band_hz!r}")
        set_(self, "floor_band_hz", (lo, hi))
        g = tuple(float(v) for v in self.kf_gain)
        if len(g) != 3 or not all(0.5 <= v <= 1.5 for v in g):
            raise ValueError(f"kf_gain must be 3 factors in [0.5, 1.5]; got kf_gain={self.kf_gain!r}")
        set_(self, "kf_gain", g)
        masses = tuple((float(m), float(x)) for m, x in self.added_masses)
        for m, x in masses:
            if not (m >= 0 and math.isfinite(x)):
                raise ValueError(f"added_masses must be (mass >= 0 kg, finite x m) pairs; "
                                 f"got added_masses={self.added_masses!r}")
        set_(self, "added_masses", masses)

    # ------------------------------------------------------------------ which parts are on
    @property
    def steps_in_python(self) -> bool:
        """Whether the physics must run step by step in Python (delay, amplifier, floor, k_f(x))."""
        return bool(self.actuation_delay_ticks or self.amplifier_bandwidth_hz or self.floor_velocity_rms
                    or self.kf_curvature)

    @property
    def noisy(self) -> bool:
        """Whether the effects add sensor noise."""
        return bool(self.noise_white_std or self.noise_drift_std)

    def enabled(self) -> dict[str, bool]:
        """Which of :data:`EFFECT_NAMES` are on."""
        return {
            "delay": bool(self.actuation_delay_ticks or self.measurement_delay_ticks),
            "amplifier": bool(self.amplifier_bandwidth_hz),
            "dac": bool(self.dac_resolution),
            "sensor_noise": self.noisy,
            "floor": bool(self.floor_velocity_rms),
            "force_constant": bool(self.kf_curvature),
            "mismatch": self.kf_gain != (1.0, 1.0, 1.0),
            "coupling": bool(self.added_masses),
        }

    def describe(self) -> dict[str, Any]:
        """JSON-friendly values and on/off switches."""
        d = dataclasses.asdict(self)
        d["enabled"] = self.enabled()
        return d


#: The ``experiment`` profile's values (module table).
EXPERIMENT: Effects = Effects(
    actuation_delay_ticks=1, measurement_delay_ticks=1, amplifier_bandwidth_hz=2000.0,
    dac_resolution=3.0 / 2**16, noise_white_std=1.0e-6, noise_drift_std=0.1e-6, noise_drift_corner_hz=0.5,
    floor_velocity_rms=50e-6, floor_band_hz=(2.0, 40.0), kf_curvature=1.0e4, kf_gain=(1.02, 0.985, 1.01),
    added_masses=((0.004, 0.24), (0.008, -0.12)),
)

_FIELDS: dict[str, tuple[str, ...]] = {
    "delay": ("actuation_delay_ticks", "measurement_delay_ticks"),
    "amplifier": ("amplifier_bandwidth_hz",),
    "dac": ("dac_resolution",),
    "sensor_noise": ("noise_white_std", "noise_drift_std", "noise_drift_corner_hz"),
    "floor": ("floor_velocity_rms", "floor_band_hz"),
    "force_constant": ("kf_curvature",),
    "mismatch": ("kf_gain",),
    "coupling": ("added_masses",),
}


def profile_effects(profile: str = "ideal", switches: Mapping[str, bool] | None = None) -> Effects:
    """The :class:`Effects` of a profile, with single effects switched on or off.

    Parameters
    ----------
    profile : {"ideal", "experiment"}
    switches : mapping of effect name to bool, optional
        ``{"floor": False}`` turns the floor vibration off; ``{"delay": True}`` on an ideal
        profile turns the experiment's delay on. Names: :data:`EFFECT_NAMES`.

    Returns
    -------
    Effects
    """
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {list(PROFILES)}; got profile={profile!r}")
    base = EXPERIMENT if profile == "experiment" else Effects()
    changes: dict[str, Any] = {}
    off = Effects()
    for name, on in (switches or {}).items():
        if name not in _FIELDS:
            raise ValueError(f"effect names must be in {list(EFFECT_NAMES)}; got {name!r}")
        if not isinstance(on, (bool, np.bool_)):
            raise ValueError(f"effects.{name} must be true or false; got {name}={on!r}")
        src = EXPERIMENT if on else off
        for f in _FIELDS[name]:
            changes[f] = getattr(src, f)
    return dataclasses.replace(base, **changes) if changes else base


# ---------------------------------------------------------------------- random streams
class NoiseStream:
    """Sensor noise of the effects, drawn tick after tick: white plus first-order drift.

    Per sensor, ``n[k] = w[k] + d[k]`` with ``w ~ N(0, sigma_w^2)`` and
    ``d[k+1] = rho d[k] + sqrt(1 - rho^2) sigma_d v[k]``, ``rho = exp(-2 pi f_c / f_s)``,
    ``d[0] ~ N(0, sigma_d^2)`` (stationary from the first tick). One-sided PSD:

    .. math:: S(f) = \\frac{2 \\sigma_w^2}{f_s} + \\frac{2 \\sigma_d^2 / (\\pi f_c)}{1 + (f / f_c)^2}

    (the drift term is the continuous Ornstein-Uhlenbeck spectrum, exact for
    ``f_c << f_s``). Drawing in blocks of any size gives the same stream as one draw.
    """

    def __init__(self, fx: Effects, rng: np.random.Generator, fs: float, n_sensors: int) -> None:
        self.sw, self.sd = fx.noise_white_std, fx.noise_drift_std
        self.rho = math.exp(-2.0 * math.pi * fx.noise_drift_corner_hz / fs) if self.sd else 0.0
        self.rng, self.ns = rng, n_sensors
        self.state = rng.normal(0.0, self.sd, n_sensors) if self.sd else None

    def draw(self, n: int) -> np.ndarray:
        """The next ``n`` rows, shape (n, n_sensors), m."""
        z = self.rng.normal(0.0, 1.0, size=(n, 2 * self.ns))
        out = self.sw * z[:, :self.ns]
        if self.sd and n:
            from scipy.signal import lfilter

            # y[k] = rho y[k-1] + c v[k], y[-1] = the drift of this block's first row
            y, _ = lfilter([math.sqrt(1.0 - self.rho**2) * self.sd], [1.0, -self.rho], z[:, self.ns:], axis=0,
                           zi=(self.rho * self.state)[None, :])
            out += np.vstack([self.state[None, :], y[:-1]])
            self.state = y[-1]
        return out

    @staticmethod
    def psd(fx: Effects, f: np.ndarray, fs: float) -> np.ndarray:
        """The one-sided PSD of the stream (module formula), m^2/Hz."""
        f = np.asarray(f, dtype=float)
        s = np.full_like(f, 2.0 * fx.noise_white_std**2 / fs)
        if fx.noise_drift_std:
            fc = fx.noise_drift_corner_hz
            s = s + (2.0 * fx.noise_drift_std**2 / (math.pi * fc)) / (1.0 + (f / fc) ** 2)
        return s


class FloorStream:
    """Floor acceleration along y, one value per tick (held over the tick), m/s^2.

    White Gaussian noise through a 4th-order Butterworth band pass (``floor_band_hz``),
    scaled so that the floor *velocity* has the RMS ``floor_velocity_rms`` (computed from
    the filter's response: ``v_rms^2 = int |H(f)|^2 (2 / f_s) / (2 pi f)^2 df``). The
    filter is run for 8 s before the first tick, so the stream starts stationary.
    """

    WARMUP_S = 8.0

    def __init__(self, fx: Effects, rng: np.random.Generator, fs: float) -> None:
        from scipy.signal import butter, sosfilt, sosfilt_zi, sosfreqz

        self.sos = butter(2, fx.floor_band_hz, btype="bandpass", fs=fs, output="sos")
        f = np.linspace(0.01, fs / 2, 200_000)
        _, h = sosfreqz(self.sos, worN=f, fs=fs)
        v2 = np.trapezoid(np.abs(h) ** 2 * (2.0 / fs) / (2 * np.pi * f) ** 2, f)
        self.gain = fx.floor_velocity_rms / math.sqrt(v2)
        self.rng, self.fs = rng, fs
        self._sosfilt = sosfilt
        self.zi = sosfilt_zi(self.sos) * 0.0
        self.draw(int(self.WARMUP_S * fs))

    def psd(self, f: np.ndarray) -> np.ndarray:
        """One-sided PSD of the floor acceleration, ``gain^2 |H(f)|^2 2 / f_s``, (m/s^2)^2/Hz."""
        from scipy.signal import sosfreqz

        _, h = sosfreqz(self.sos, worN=np.asarray(f, dtype=float), fs=self.fs)
        return self.gain**2 * np.abs(h) ** 2 * 2.0 / self.fs

    def draw(self, n: int) -> np.ndarray:
        """The next ``n`` ticks' floor acceleration, m/s^2."""
        a, self.zi = self._sosfilt(self.sos, self.rng.normal(0.0, 1.0, n), zi=self.zi)
        return self.gain * a


# ---------------------------------------------------------------------- model change
def model_with_masses(xml: str, masses: tuple[tuple[float, float], ...]) -> Any:
    """Compile the beam MJCF with point masses merged into the segments that carry them.

    Parameters
    ----------
    xml : str
        The beam MJCF (:func:`hil.model.beam.generate_mjcf`).
    masses : tuple of (mass kg, x m)
        Each mass is added to the ``<inertial>`` of the segment body ``seg*`` whose box
        holds x (parallel-axis theorem; a point mass on the beam axis).

    Returns
    -------
    mujoco.MjModel
    """
    import mujoco

    base = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(base)
    mujoco.mj_forward(base, d)
    spec = mujoco.MjSpec.from_string(xml)
    for m_add, x in masses:
        best = None
        for b in range(1, base.nbody):
            name = mujoco.mj_id2name(base, mujoco.mjtObj.mjOBJ_BODY, b) or ""
            if not name.startswith("seg"):
                continue
            g = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_GEOM, name)
            cx, hl = d.geom_xpos[g, 0], base.geom_size[g, 0]
            if cx - hl - 1e-12 <= x <= cx + hl + 1e-12:
                best = (b, name)
                break
        if best is None:
            raise ValueError(f"added_masses x must lie on the beam; got x={x!r}")
        b, name = best
        body = spec.body(name)
        xl = x - d.xpos[b, 0]  # body frames are aligned with the world at rest
        m0, c0 = float(body.mass), np.array(body.ipos, dtype=float)
        i0 = np.array(body.inertia, dtype=float)
        m1 = m0 + m_add
        c1 = (m0 * c0 + m_add * np.array([xl, 0.0, 0.0])) / m1
        dx0, dx1 = c0[0] - c1[0], xl - c1[0]
        # point masses on the x axis: Iyy and Izz grow by m dx^2 about the new centre
        extra = m0 * dx0**2 + m_add * dx1**2
        body.mass = m1
        body.ipos = c1
        body.inertia = [i0[0], i0[1] + extra, i0[2] + extra]
    return spec.compile()
