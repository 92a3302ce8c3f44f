"""Realism effects of the emulated machine, their sourced ranges, and the profiles that group them.

The paper (Mae et al. 2025, sections 6.4-6.5) measured smaller gains on the real set-up
than in its simulation (interaction compensation: about 10x on R_z instead of 100x; the
multirate ZOH differentiator: "a little" on y instead of 5x) and errors about 10x (y) and
4-20x (R_z) larger, which it puts down to "dynamics not included in the simulation model,
measurement noise, quantization of the sensors and actuators, and communication delay".
:class:`Effects` holds those phenomena for the emulator; :class:`hil.plant.core.PlantCore`
applies them, once, so every runner (in process, batched, served over UDP) gets them.

Every effect has a range (low, nominal, high) with its source in :data:`RANGES` (the table
of ``docs/realism.md``); :data:`NOMINAL` holds every effect at its nominal value.

Profiles (:func:`profile_effects`):

``ideal``
    No effect on (the scenario's ``[sensor]`` table still sets the 1 um quantisation).
    Bit-identical to the emulator before the profiles existed.
``experiment``
    The effects of the paper's list at their nominal values: communication delay,
    measurement noise (the D64-NQ's "~1 um" resolution as its noise, see below), the
    quantisation of the sensors (the EtherCAT ADC, replacing the ``[sensor]`` table's
    quantiser) and of the actuators (the DAC), and dynamics not in the simulation model
    (current amplifier, coil-to-coil force-constant spread, parts that make the bending
    modes asymmetric). Effects the paper does not name (the floor vibration, the
    voice coils' force-stroke curve) are off; each has its own switch and source.
``paper-sim``
    The paper's simulation (its Fig. 9 model G_c "with the higher-order dynamics"): see
    :data:`PAPER_SIM` for the build and where each value comes from.

The sensor's resolution is its noise, not a quantiser: the Philtec D64 is an analog
reflectance sensor (a fibre bundle, a photodiode and an analog voltage output), so its
resolution is the noise-equivalent displacement of that output; the only quantiser in the
measurement chain is the ADC that samples the voltage (``adc``). The two are never both
set from the same "~1 um".

Each effect is switched on or off on its own (:data:`EFFECT_NAMES`); a switch turns the
effect on at its nominal value (:data:`NOMINAL`) or off. A number overrides one value
(:data:`OVERRIDES`: a field of :class:`Effects`, or ``coupling_masses``), which is how a
sweep draws an effect from its range. Random effects are seeded per trial like the sensor
noise: ``default_rng([seed, trial_index, effect_id])`` with :data:`EFFECT_IDS`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from sdff._validation import check_int, check_nonnegative

__all__ = ["Effects", "EffectRange", "EffectsError", "PhysicalLimit", "PHYSICAL_LIMITS", "check_physical",
           "is_assumption", "EFFECT_NAMES", "EFFECT_IDS", "PAPER_NAMED", "RANGES", "OVERRIDES", "PROFILES", "NOMINAL",
           "EXPERIMENT", "profile_effects", "machine_effects", "machine_nominal", "range_table", "NoiseStream",
           "FloorStream", "model_with_masses", "machine_model_with_masses", "floor_direction", "DAC_BITS",
           "REALISM_VALUES"]

#: Names of the effects, in the order of :data:`RANGES`.
EFFECT_NAMES: tuple[str, ...] = ("delay", "amplifier", "dac", "adc", "sensor_noise", "floor", "force_constant",
                                 "mismatch", "coupling")
#: The effects the paper's list names (section 6.4: "dynamics not included in the simulation
#: model, measurement noise, quantization of the sensors and actuators, and communication
#: delay"): on in the ``experiment`` profile. The others are off there, each with its switch.
PAPER_NAMED: frozenset[str] = frozenset({"delay", "amplifier", "dac", "adc", "sensor_noise", "mismatch",
                                         "coupling"})
#: Third entry of the seed of the random effects: ``default_rng([seed, trial_index, id])``.
EFFECT_IDS: dict[str, int] = {"sensor_noise": 1, "floor": 2}
#: Names of the realism profiles.
PROFILES: tuple[str, ...] = ("ideal", "experiment")
#: Positions of the beam's two coupling masses of ``coupling_masses``, m: the sensor target at the
#: +x tip and the cable clamp at x = -0.12 m (the beam's ``[realism]`` table gives the same).
COUPLING_X: tuple[float, float] = (0.24, -0.12)
#: Resolution of the DAC of the nominal build, bits over the amplifier's +-current_limit range.
DAC_BITS: int = 16


class EffectsError(ValueError):
    """A realism profile (or an effect) the machine cannot take: one line naming what is missing."""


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
    sensor_quantization : float or None
        The quantisation step of the sensor readings, m: the ADC that samples the analog
        sensors; it *replaces* the sensor model's step (the ``[sensor]`` table). None keeps
        the sensor model's step.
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
    kf_gain : tuple of float
        Per-actuator force-constant factors (1 = nominal), one per actuator of the machine;
        empty = all 1.
    added_masses : tuple of (mass kg, x m) pairs
        Point masses at x of the machine's mass placement (the ``[realism]`` table's
        ``mass_placement`` hook; the beam's welds them to the segment that holds x).
    """

    actuation_delay_ticks: int = 0
    measurement_delay_ticks: int = 0
    amplifier_bandwidth_hz: float = 0.0
    dac_resolution: float = 0.0
    sensor_quantization: float | None = None
    noise_white_std: float = 0.0
    noise_drift_std: float = 0.0
    noise_drift_corner_hz: float = 0.5
    floor_velocity_rms: float = 0.0
    floor_band_hz: tuple[float, float] = (2.0, 40.0)
    kf_curvature: float = 0.0
    kf_gain: tuple[float, ...] = ()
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
        if not (math.isfinite(hi) and 0 < lo < hi):  # below the machine's Nyquist frequency: check_physical
            raise ValueError(f"floor_band_hz must be (lo, hi) with 0 < lo < hi Hz; "
                             f"got floor_band_hz={self.floor_band_hz!r}")
        set_(self, "floor_band_hz", (lo, hi))
        if self.sensor_quantization is not None:
            set_(self, "sensor_quantization", check_nonnegative("sensor_quantization", self.sensor_quantization))
        g = tuple(float(v) for v in self.kf_gain)
        if not all(0.5 <= v <= 1.5 for v in g):
            raise ValueError(f"kf_gain must be factors in [0.5, 1.5], one per actuator; got kf_gain={self.kf_gain!r}")
        set_(self, "kf_gain", () if all(v == 1.0 for v in g) else g)
        masses = tuple((float(m), float(x)) for m, x in self.added_masses)
        for m, x in masses:
            if not (m >= 0 and math.isfinite(x)):
                raise ValueError(f"added_masses must be (mass >= 0 kg, finite x m) pairs; "
                                 f"got added_masses={self.added_masses!r}")
        set_(self, "added_masses", masses)
        check_physical(self)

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
            "adc": self.sensor_quantization is not None,
            "sensor_noise": self.noisy,
            "floor": bool(self.floor_velocity_rms),
            "force_constant": bool(self.kf_curvature),
            "mismatch": any(v != 1.0 for v in self.kf_gain),
            "coupling": bool(self.added_masses),
        }

    def describe(self) -> dict[str, Any]:
        """JSON-friendly values and on/off switches."""
        d = dataclasses.asdict(self)
        d["enabled"] = self.enabled()
        return d


@dataclass(frozen=True)
class EffectRange:
    """One value of an effect: its range and where the range comes from.

    Parameters
    ----------
    effect : str
        The effect (:data:`EFFECT_NAMES`).
    key : str
        The value's override key (:data:`OVERRIDES`): a field of :class:`Effects` or
        ``coupling_masses``.
    low, nominal, high : float or tuple of float
        The range and the value of :data:`NOMINAL`, in ``unit``.
    unit : str
    source : str
        Datasheet class, standard, or the paper's text; "assumption" where none gives a number
        (:func:`is_assumption`).
    """

    effect: str
    key: str
    low: Any
    nominal: Any
    high: Any
    unit: str
    source: str


@dataclass(frozen=True)
class PhysicalLimit:
    """The physical range of one :class:`Effects` value (not a draw's range: :data:`RANGES`).

    A value outside it describes no machine of the kind (an amplifier that is not a current
    loop, a delay of many controller samples, a DAC of a few levels), so it is refused before
    anything runs. ``low`` and ``high`` bound every non-zero value; zero (the effect off) is
    always accepted.
    """

    field: str
    low: float
    high: float
    unit: str
    why: str


#: DAC resolution bound: at least an 8-bit converter over the amplifier's +-current limit.
MIN_DAC_BITS: int = 8
#: The physical range of every scalar :class:`Effects` value (:func:`check_physical`).
PHYSICAL_LIMITS: tuple[PhysicalLimit, ...] = (
    PhysicalLimit("actuation_delay_ticks", 0, 16, "ticks",
                  "a real-time fieldbus loop delays a command by a few cycles"),
    PhysicalLimit("measurement_delay_ticks", 0, 16, "ticks",
                  "a real-time fieldbus loop delays a reading by a few cycles"),
    PhysicalLimit("amplifier_bandwidth_hz", 100.0, 1e5, "Hz",
                  "a current loop is at least 100 Hz (else it is not a current amplifier) and below its "
                  "PWM frequency (at most ~100 kHz)"),
    PhysicalLimit("dac_resolution", 0.0, 2 * 10.0 / 2**MIN_DAC_BITS, "A",
                  f"a DAC has at least {MIN_DAC_BITS} bits over the amplifier's current range (here +-10 A; "
                  "the machine's own limit when known)"),
    PhysicalLimit("sensor_quantization", 0.0, 1e-5, "m",
                  "an ADC step above 10 um would be a coarser sensor than any of these machines' (0.1-1 um)"),
    PhysicalLimit("noise_white_std", 0.0, 1e-5, "m", "sensor noise above 10 um RMS is a broken sensor"),
    PhysicalLimit("noise_drift_std", 0.0, 1e-5, "m", "sensor drift above 10 um RMS is a broken sensor"),
    PhysicalLimit("noise_drift_corner_hz", 1e-3, 100.0, "Hz", "a drift is slow: its corner below 100 Hz"),
    PhysicalLimit("floor_velocity_rms", 0.0, 8e-4, "m/s",
                  "ISO 2631-2 / ISO 10137's workshop curve (800 um/s) bounds the floors of buildings"),
    PhysicalLimit("kf_curvature", 0.0, 1e5, "1/m^2", "a force-stroke loss above 10 % at 1 mm stroke"),
)


def check_physical(fx: "Effects", *, current_limit: float | None = None, tick: float | None = None) -> None:
    """Refuse a value of ``fx`` outside its physical range (:data:`PHYSICAL_LIMITS`).

    Parameters
    ----------
    fx : Effects
    current_limit : float, optional
        The machine's amplifier limit, A: the DAC's step must then be at most
        ``2 current_limit / 2**MIN_DAC_BITS``.
    tick : float, optional
        The machine's I/O tick, s: a floor vibration's band must then lie below its Nyquist
        frequency ``1 / (2 tick)`` (the floor input is held per tick).

    Raises
    ------
    ValueError
        One line naming the value, its physical range and the value received.
    """
    for lim in PHYSICAL_LIMITS:
        v = getattr(fx, lim.field)
        if v is None or v == 0 or (lim.field == "noise_drift_corner_hz" and not fx.noise_drift_std):
            continue
        high = lim.high
        why = lim.why
        if lim.field == "dac_resolution" and current_limit is not None:
            high = 2 * float(current_limit) / 2**MIN_DAC_BITS
            why = f"a DAC has at least {MIN_DAC_BITS} bits over the amplifier's +-{float(current_limit):g} A"
        if not lim.low <= v <= high:
            raise ValueError(f"{lim.field} must be 0 (off) or in [{lim.low:g}, {high:g}] {lim.unit} ({why}); "
                             f"got {lim.field}={v!r}")
    if tick is not None and fx.floor_velocity_rms and not fx.floor_band_hz[1] < 0.5 / float(tick):
        raise ValueError(f"floor_band_hz must lie below the machine's Nyquist frequency {0.5 / float(tick):g} Hz "
                         f"(its I/O tick {float(tick):g} s holds the floor input); got floor_band_hz="
                         f"{fx.floor_band_hz!r}")


_V16 = 3.0 / 2**16  # 16 bit over the amplifier's +-1.5 A input range
#: The sourced range of every effect value; the table of ``docs/realism.md`` is this one.
RANGES: tuple[EffectRange, ...] = (
    EffectRange("delay", "actuation_delay_ticks", 0, 1, 2, "I/O tick of the machine",
                "paper 6.1: 1024 Hz Raspberry Pi controller on EtherCAT; the outputs computed in cycle k leave "
                "with the frame of cycle k+1 (nominal), in the same frame (low), or one cycle late when the "
                "computation overruns (high, assumption)"),
    EffectRange("delay", "measurement_delay_ticks", 1, 1, 1, "I/O tick of the machine",
                "paper 6.1: EtherCAT inputs are latched at the start of the cycle that uses them (one cycle)"),
    EffectRange("amplifier", "amplifier_bandwidth_hz", 1000.0, 2000.0, 5000.0, "Hz",
                "assumption (a class range, no datasheet read): the paper names no amplifier (the AVM19-5 is the "
                "voice coil); servo current amplifiers for low-inductance voice coils close their current loop "
                "at 1-5 kHz; first order"),
    EffectRange("dac", "dac_resolution", _V16, _V16, 3.0 / 2**12, "A",
                "datasheet class: EtherCAT analog output terminals have 12 or 16 bit over +-10 V; assumption: "
                "+-10 V commands +-1.5 A (the project's own current limit; the paper names neither), 16 bit "
                "nominal; a sweep's weighting of 12 against 16 bit is its own choice"),
    EffectRange("adc", "sensor_quantization", 0.03e-6, 0.1e-6, 0.3e-6, "m",
                "datasheet class: a 16-bit +-10 V EtherCAT analog input (0.31 mV) over a fibre-optic sensor "
                "slope of 1-10 mV/um; the D64-NQ's slope is not in the paper (assumption)"),
    EffectRange("sensor_noise", "noise_white_std", 0.17e-6, 0.41e-6, 1.0e-6, "m RMS per 1024 Hz sample",
                "paper 6.1: D64-NQ resolution ~1 um, an analog sensor's noise-equivalent displacement: read as "
                "a +-3 sigma band (low, 0.17 um RMS) or as the RMS (high); nominal their geometric mean"),
    EffectRange("sensor_noise", "noise_drift_std", 0.0, 0.1e-6, 0.3e-6, "m RMS, 0.5 Hz corner",
                "assumption: slow drift of a reflectance sensor (source intensity, temperature)"),
    EffectRange("floor", "floor_velocity_rms", 3.12e-6, 12.5e-6, 50e-6, "m/s RMS, 2-40 Hz",
                "not named by the paper (off): vibration criteria VC-E / VC-C / VC-A (3.12 / 12.5 / 50 um/s) "
                "of precision laboratory floors (Ungar and Gordon; IEST-RP-CC012) are one-third-octave band "
                "limits; used here as the broadband 2-40 Hz RMS (assumption: a floor at the limit in every "
                "band would be about 3.7x more)"),
    EffectRange("force_constant", "kf_curvature", 0.0, 1.0e4, 4.0e4, "1/m^2",
                "not named by the paper (off): a voice coil's force-stroke curve, k_f(x) = k_f0 (1 - c x^2), "
                "-1 % (nominal) to -4 % (high) at the 1 mm stroke (assumption; AVM19-5 stroke 5 mm)"),
    EffectRange("mismatch", "kf_gain", (0.9, 0.9, 0.9), (1.02, 0.985, 1.01), (1.1, 1.1, 1.1), "factor per coil",
                "datasheet class: +-10 % force-constant tolerance of voice coils; the decoupling T_u uses the "
                "nominal k_f (nominal: one draw inside the tolerance)"),
    EffectRange("coupling", "coupling_masses", (0.0, 0.0), (0.004, 0.008), (0.008, 0.016), "kg at x = (+0.24, -0.12) m",
                "assumption: a sensor target at the tip and a cable clamp, with no net first moment at nominal; "
                "they make the bending modes asymmetric, so bending couples into R_z"),
)

#: Keys that override one value of an effect (the ``key`` of :data:`RANGES`).
OVERRIDES: tuple[str, ...] = tuple(dict.fromkeys(r.key for r in RANGES))

_FIELDS: dict[str, tuple[str, ...]] = {
    "delay": ("actuation_delay_ticks", "measurement_delay_ticks"),
    "amplifier": ("amplifier_bandwidth_hz",),
    "dac": ("dac_resolution",),
    "adc": ("sensor_quantization",),
    "sensor_noise": ("noise_white_std", "noise_drift_std", "noise_drift_corner_hz"),
    "floor": ("floor_velocity_rms", "floor_band_hz"),
    "force_constant": ("kf_curvature",),
    "mismatch": ("kf_gain",),
    "coupling": ("added_masses",),
}


def _masses(v: Any, where: Sequence[float] = COUPLING_X) -> tuple[tuple[float, float], ...]:
    m = tuple(float(x) for x in v)
    if len(m) != len(where):
        raise ValueError(f"coupling_masses must be {len(where)} masses in kg (at x = {tuple(where)} m); "
                         f"got coupling_masses={v!r}")
    return tuple((mi, float(xi)) for mi, xi in zip(m, where))


def _field_values(key: str, value: Any, where: Sequence[float] = COUPLING_X) -> dict[str, Any]:
    """The :class:`Effects` fields that override key ``key`` sets (coupling masses sit at ``where``)."""
    if key == "coupling_masses":
        return {"added_masses": _masses(value, where)}
    return {key: tuple(value) if isinstance(value, (list, tuple)) else value}


#: Every effect at its nominal value (:data:`RANGES`).
NOMINAL: Effects = Effects(**{k: v for r in RANGES for k, v in _field_values(r.key, r.nominal).items()})
#: The ``experiment`` profile: the effects of the paper's list (:data:`PAPER_NAMED`) at their
#: nominal values, the others off.
EXPERIMENT: Effects = dataclasses.replace(
    NOMINAL, **{f: getattr(Effects(), f) for e in EFFECT_NAMES if e not in PAPER_NAMED for f in _FIELDS[e]})
_PROFILE_EFFECTS: dict[str, Effects] = {"ideal": Effects(), "experiment": EXPERIMENT}


def is_assumption(r: EffectRange) -> bool:
    """Whether a range rests, at least in part, on an assumption (its source says so) rather than a source."""
    return "assumption" in r.source


def _profile_base(profile: str, nominal: Effects) -> Effects:
    """The effects of a profile built on the ``nominal`` values (a machine's, :func:`machine_nominal`)."""
    if nominal is NOMINAL:
        return _PROFILE_EFFECTS[profile]
    if profile == "ideal":
        return Effects()
    return dataclasses.replace(
        nominal, **{f: getattr(Effects(), f) for e in EFFECT_NAMES if e not in PAPER_NAMED for f in _FIELDS[e]})


def range_table() -> list[dict[str, Any]]:
    """:data:`RANGES` as rows (effect, key, low, nominal, high, unit, named by the paper, assumption, source)."""
    return [{**dataclasses.asdict(r), "named_by_paper": r.effect in PAPER_NAMED, "assumption": is_assumption(r)}
            for r in RANGES]


def profile_effects(profile: str = "ideal", switches: Mapping[str, Any] | None = None, *,
                    nominal: Effects | None = None, coupling_x: Sequence[float] = COUPLING_X) -> Effects:
    """The :class:`Effects` of a profile, with single effects switched or single values set.

    Parameters
    ----------
    profile : str
        One of :data:`PROFILES`.
    switches : mapping, optional
        Effect name -> bool: ``{"floor": True}`` turns the floor vibration on at its nominal
        value (:data:`NOMINAL`), ``{"delay": False}`` turns the delay off. Override key
        (:data:`OVERRIDES`) -> value: ``{"amplifier_bandwidth_hz": 1500.0}`` sets that
        value (turning its effect on), ``{"coupling_masses": [0.002, 0.01]}`` the two
        coupling masses. Overrides apply after the switches.
    nominal : Effects, optional
        The nominal values the profile and the switches use (default :data:`NOMINAL`, the
        beam's; a machine's are :func:`machine_nominal`, through :func:`machine_effects`).
    coupling_x : sequence of float
        Where the coupling masses of a ``coupling_masses`` override sit.

    Returns
    -------
    Effects

    Raises
    ------
    ValueError
        Unknown profile, effect or key, a switch that is not a bool, or a value out of range.
    """
    if profile not in _PROFILE_EFFECTS:
        raise ValueError(f"profile must be one of {list(_PROFILE_EFFECTS)}; got profile={profile!r}")
    nominal = NOMINAL if nominal is None else nominal
    changes: dict[str, Any] = {}
    values: dict[str, Any] = {}
    off = Effects()
    for name, on in (switches or {}).items():
        if name in OVERRIDES:
            if isinstance(on, (bool, np.bool_)) or not isinstance(on, (int, float, list, tuple)):
                raise ValueError(f"effects.{name} must be a number (or a list of numbers); got {name}={on!r}")
            values.update(_field_values(name, on, coupling_x))
            continue
        if name not in _FIELDS:
            raise ValueError(f"effect names must be in {list(EFFECT_NAMES)} (or a value in {list(OVERRIDES)}); "
                             f"got {name!r}")
        if not isinstance(on, (bool, np.bool_)):
            raise ValueError(f"effects.{name} must be true or false; got {name}={on!r}")
        src = nominal if on else off
        for f in _FIELDS[name]:
            changes[f] = getattr(src, f)
    changes.update(values)
    base = _profile_base(profile, nominal)
    return dataclasses.replace(base, **changes) if changes else base


# ---------------------------------------------------------------------- per machine
#: What each machine-specific effect needs from the machine's ``[realism]`` table.
_NEEDS: dict[str, str] = {
    "mismatch": "kf_gain (one factor per actuator, the nominal force-constant draw)",
    "coupling": "coupling_masses, coupling_x and mass_placement (the masses, where they sit, and the hook that "
                "puts them in the MJCF)",
    "floor": "floor_direction (the floor vibration's direction in the world frame)",
}


def _realism_numbers(machine: Any, key: str, n: int | None = None) -> tuple[float, ...] | None:
    v = machine.realism.get(key)
    if v is None:
        return None
    items = list(v) if isinstance(v, (list, tuple)) else None
    where = f"machine {machine.name!r}: realism.{key}"
    if items is None or not items or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                                         for x in items):
        raise EffectsError(f"{where} must be a list of finite numbers; got {v!r}")
    if n is not None and len(items) != n:
        raise EffectsError(f"{where} must hold {n} values; got {len(items)} ({v!r})")
    return tuple(float(x) for x in items)


#: The nominal values a machine's ``[realism]`` table may set for itself (else :data:`NOMINAL`'s, the beam's
#: sourced values): its own delay, amplifier, sensor chain, floor and force-stroke curve.
REALISM_VALUES: tuple[str, ...] = ("actuation_delay_ticks", "measurement_delay_ticks", "amplifier_bandwidth_hz",
                                   "sensor_quantization", "noise_white_std", "noise_drift_std",
                                   "noise_drift_corner_hz", "floor_velocity_rms", "floor_band_hz", "kf_curvature")


def _realism_values(machine: Any) -> dict[str, Any]:
    """The nominal values of :data:`REALISM_VALUES` the machine sets (``[realism]``), and its sensors' ADC step:
    a machine whose every sensor names its ``resolution`` (a digital encoder: its count is the only quantiser)
    reads at that step, not at the beam's analog chain's ADC step."""
    out: dict[str, Any] = {}
    res = [s.resolution for s in machine.sensors]
    if res and all(r is not None for r in res):
        out["sensor_quantization"] = float(max(res))
    for key in REALISM_VALUES:
        if key not in machine.realism:
            continue
        v = machine.realism[key]
        if key == "floor_band_hz":
            ok = isinstance(v, (list, tuple)) and len(v) == 2 and all(
                not isinstance(x, bool) and isinstance(x, (int, float)) for x in v)
            v = tuple(float(x) for x in v) if ok else v
        else:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
        if not ok:
            raise EffectsError(f"machine {machine.name!r}: realism.{key} must be "
                               + ("a (low, high) pair in Hz" if key == "floor_band_hz" else "a finite number >= 0")
                               + f"; got {v!r}")
        out[key] = v
    return out


def machine_nominal(machine: Any) -> tuple[Effects, tuple[float, ...], dict[str, str]]:
    """The nominal effects of a machine, where its coupling masses sit, and what it lacks.

    The machine-independent values are :data:`NOMINAL`'s unless its ``[realism]`` table sets
    them (:data:`REALISM_VALUES`); the ADC step is its sensors' ``resolution`` when every sensor
    names one; the DAC's step is :data:`DAC_BITS` bits over the machine's ``+-current_limit``;
    the force-constant mismatch, the coupling masses and where they sit come from its
    ``[realism]`` table.

    Returns
    -------
    (Effects, tuple, dict)
        The nominal :class:`Effects`, the coupling positions, and per effect the machine cannot
        take the ``[realism]`` keys it needs.
    """
    r = machine.realism
    missing: dict[str, str] = {}
    kf = _realism_numbers(machine, "kf_gain", machine.n_actuators)
    if kf is None:
        missing["mismatch"] = _NEEDS["mismatch"]
    cm, cx = _realism_numbers(machine, "coupling_masses"), _realism_numbers(machine, "coupling_x")
    if cm is None or cx is None or not r.get("mass_placement"):
        missing["coupling"] = _NEEDS["coupling"]
        cx = cx or ()
    elif len(cm) != len(cx):
        raise EffectsError(f"machine {machine.name!r}: realism.coupling_masses and realism.coupling_x must have "
                           f"the same length; got {len(cm)} and {len(cx)}")
    if _realism_numbers(machine, "floor_direction", 3) is None:
        missing["floor"] = _NEEDS["floor"]
    try:
        fx = dataclasses.replace(NOMINAL, dac_resolution=2.0 * machine.current_limit / 2**DAC_BITS,
                                 kf_gain=kf or (), added_masses=tuple(zip(cm, cx)) if "coupling" not in missing else (),
                                 **_realism_values(machine))
        check_physical(fx, current_limit=machine.current_limit, tick=machine.tick)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, EffectsError):
            raise
        raise EffectsError(f"machine {machine.name!r}: its [realism] table gives a nominal value out of range: "
                           f"{exc}") from None
    return (NOMINAL if fx == NOMINAL and tuple(cx) == COUPLING_X else fx), tuple(cx), missing


def _requested(profile: str, switches: Mapping[str, Any]) -> set[str]:
    """The effects a profile with ``switches`` turns on (by profile, switch or a value override)."""
    on = set(PAPER_NAMED) if profile == "experiment" else set()
    by_key = {r.key: r.effect for r in RANGES}
    for name, v in switches.items():
        if name in _FIELDS:
            (on.add if v else on.discard)(name)
        elif name in by_key:
            on.add(by_key[name])
    return on


def machine_effects(machine: Any, profile: str = "ideal", switches: Mapping[str, Any] | None = None) -> Effects:
    """The :class:`Effects` of a profile on ``machine`` (per actuator and sensor of it), or a refusal.

    Parameters
    ----------
    machine : hil.model.machine.Machine
    profile, switches
        As :func:`profile_effects`.

    Raises
    ------
    EffectsError
        The profile or a switch turns on an effect the machine's ``[realism]`` table gives no data
        for (one line naming the effects, the keys they need and how to switch them off), or a
        value is sized for another machine (``kf_gain`` not one factor per actuator).
    ValueError
        As :func:`profile_effects`.
    """
    switches = dict(switches or {})
    nominal, where, missing = machine_nominal(machine)
    need = sorted(e for e in _requested(profile, switches) if e in missing
                  and not (e == "mismatch" and "kf_gain" in switches))
    if need:
        keys = "; ".join(f"{e}: {missing[e]}" for e in need)
        off = ", ".join(f"effects.{e} = false" for e in need)
        raise EffectsError(f"machine {machine.name!r} cannot take profile {profile!r} with effects {need}: its "
                           f"machine.toml's [realism] table lacks {keys}; switch them off ({off}) or add the keys")
    gains = switches.get("kf_gain")
    if isinstance(gains, (list, tuple)) and len(gains) != machine.n_actuators:
        raise ValueError(f"kf_gain must hold one factor per actuator of machine {machine.name!r} "
                         f"({machine.n_actuators}: {list(machine.actuator_names)}); got kf_gain={list(gains)}")
    fx = profile_effects(profile, switches, nominal=nominal, coupling_x=where)
    check_physical(fx, current_limit=machine.current_limit, tick=machine.tick)
    return fx


def floor_direction(machine: Any) -> np.ndarray:
    """The unit direction of the machine's floor vibration (``[realism] floor_direction``), world frame."""
    d = _realism_numbers(machine, "floor_direction", 3)
    if d is None:
        raise EffectsError(f"machine {machine.name!r} cannot take the floor vibration: its [realism] table lacks "
                           f"{_NEEDS['floor']}")
    v = np.array(d)
    n = float(np.linalg.norm(v))
    if not n > 0:
        raise EffectsError(f"machine {machine.name!r}: realism.floor_direction must not be zero; got {list(d)}")
    return v / n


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
def machine_model_with_masses(machine: Any, masses: tuple[tuple[float, float], ...]) -> Any:
    """Compile the machine's MJCF with point masses where its ``[realism] mass_placement`` hook puts them.

    The hook is ``"module:function"`` or ``"file.py:function"`` in the machine folder, called as
    ``function(xml, masses) -> mujoco.MjModel`` (the beam's,
    :func:`hil.models.flexible_beam.beam_mjcf.model_with_masses`, welds them to its segments).
    """
    from hil.model.machine import _load_callable

    hook = machine.realism.get("mass_placement")
    if not hook:
        raise EffectsError(f"machine {machine.name!r} cannot take added masses: its [realism] table lacks "
                           f"{_NEEDS['coupling']}")
    return _load_callable(machine, str(hook))(machine.xml(), masses)


def model_with_masses(xml: str, masses: tuple[tuple[float, float], ...]) -> Any:
    """The beam's mass placement (:func:`hil.models.flexible_beam.beam_mjcf.model_with_masses`), for older code."""
    from hil.models.flexible_beam.beam_mjcf import model_with_masses as place

    return place(xml, masses)
