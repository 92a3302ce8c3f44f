"""The FMU's variables: one table, read by the slave (export), the port (import) and the docs.

An exported machine FMU (:mod:`hil.fmi.slave`) has, in this order of value references:

* **inputs** (Real, ``discrete``: a sampled command the amplifier holds, zero-order hold):
  one per actuator, the commanded current [A], named as the actuator in the machine
  description (``u1``, ``u2``, ``u3`` for the beam);
* **outputs** (``discrete``: they change only at the ticks): per sensor the measured reading
  (named as the sensor, ``s1`` .. ``s5``) and the true one (``s1_true`` ..: no noise,
  quantisation or delay); per decoupled axis ``T_y`` times the measured MIMO sensors (named
  as the axis, or ``AXIS_axis`` where a channel already has the axis's name, :data:`AXIS_SUFFIX`);
  per actuator the current the amplifier drove on the last tick of the
  step (``u1_applied`` ..: clipped, zero after a fault); ``fault`` (Integer, 0 none, else
  :data:`FAULT_CODES`), ``fault_tick`` (Integer, -1 none) and ``fault_reason`` (String);
* **parameters** (``fixed``: set before initialisation): ``profile`` (String, ``ideal`` or
  ``experiment``), ``seed`` and ``trial`` (Integer, the noise streams
  ``default_rng([seed, trial])``), ``stroke`` [m] and ``current_limit`` [A] (the machine's
  limits), the sensor model's ``quantization`` [m], ``noise`` [m] and ``delay`` [ticks];
* **locals** with every tick of the last step (``s1_ticks[j]``, ``s1_true_ticks[j]``,
  ``u1_applied_ticks[j]``, ``j = 1 ..`` the controller period in ticks), tick-major: see
  :func:`_tick_block`.

A *foreign* FMU (one this project did not write) needs only the inputs and the measured
outputs, named as in its machine description; the others are used when present.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

from hil.plant.safety import FAULT_KINDS

__all__ = ["Variable", "FAULT_CODES", "FAULT_KINDS_BY_CODE", "TRUE_SUFFIX", "APPLIED_SUFFIX", "TICKS_SUFFIX",
           "AXIS_SUFFIX", "PARAMETERS", "variable_table", "parameter_defaults", "block_ticks", "tick_name", "BASE_UNITS"]

#: Fault kind -> the ``fault`` output's code (0: no fault).
FAULT_CODES: dict[str, int] = {kind: i + 1 for i, kind in enumerate(FAULT_KINDS)}
#: The ``fault`` output's code -> fault kind.
FAULT_KINDS_BY_CODE: dict[int, str] = {c: k for k, c in FAULT_CODES.items()}
#: Suffix of the outputs with the true sensor readings.
TRUE_SUFFIX = "_true"
#: Suffix of the outputs with the currents the amplifier drove.
APPLIED_SUFFIX = "_applied"
#: Suffix of a decoupled axis's output whose name a channel of the machine already has (a sensor ``x`` and an
#: axis ``x``: the axis's output is ``x_axis``); other axes' outputs are their names.
AXIS_SUFFIX = "_axis"
#: Suffix of the locals with every tick of the last step (``s1_ticks[3]``).
TICKS_SUFFIX = "_ticks"

#: Units with their SI base-unit exponents (FMI 2.0 ``UnitDefinitions``); other units are
#: declared by name only.
BASE_UNITS: dict[str, dict[str, str]] = {
    "m": {"m": "1"}, "rad": {"rad": "1"}, "A": {"A": "1"}, "s": {"s": "1"}, "N": {"kg": "1", "m": "1", "s": "-2"},
    "N m": {"kg": "1", "m": "2", "s": "-2"}, "kg": {"kg": "1"},
}

#: The parameters: name -> (type, unit, description). Defaults: :func:`parameter_defaults`.
PARAMETERS: dict[str, tuple[str, str, str]] = {
    "profile": ("String", "", "realism profile of the plant (hil.plant.effects): 'ideal' or 'experiment'"),
    "seed": ("Integer", "", "seed of the random streams (sensor noise, effects): default_rng([seed, trial])"),
    "trial": ("Integer", "", "trial index: selects the trial's noise streams with the seed"),
    "stroke": ("Real", "m", "safety limit on every true sensor reading: beyond it the amplifier trips"),
    "current_limit": ("Real", "A", "amplifier clip of every actuator current"),
    "quantization": ("Real", "m", "sensor quantisation step (0: off)"),
    "noise": ("Real", "m", "sensor noise standard deviation"),
    "delay": ("Integer", "", "sensor delay in I/O ticks"),
}


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    Attributes
    ----------
    name : str
    type : {"Real", "Integer", "String"}
    causality : {"input", "output", "parameter"}
    variability : {"discrete", "fixed"}
    unit : str
        ``""`` for none.
    description : str
    start : float, int, str or None
        The start value (inputs and parameters).
    role : str
        What the variable carries: ``actuator``, ``measured``, ``true``, ``axis``, ``applied``,
        ``fault``, ``fault_tick``, ``fault_reason``, ``parameter``, or a tick of the last step:
        ``measured_ticks``, ``true_ticks``, ``applied_ticks``.
    channel : int
        Index of the actuator, sensor or axis (-1 for the others).
    tick : int
        For the ``*_ticks`` roles: the tick of the last step, 1 .. :func:`block_ticks`.
    """

    name: str
    type: str
    causality: str
    variability: str
    unit: str
    description: str
    start: Any
    role: str
    channel: int = -1
    tick: int = 0


def parameter_defaults(machine: Any, profile: str = "ideal") -> dict[str, Any]:
    """The parameters' start values: the machine's limits, the default sensor model, ``profile``.

    The sensor defaults are those of :class:`hil.plant.io.SensorModel` (1 um quantisation,
    no noise, no delay, seed 0), as in-process.
    """
    from hil.plant.io import SensorModel

    s = SensorModel()
    return {"profile": str(profile), "seed": int(s.seed or 0), "trial": 0, "stroke": float(machine.stroke),
            "current_limit": float(machine.current_limit), "quantization": float(s.resolution),
            "noise": float(s.noise_std), "delay": int(s.delay_ticks)}


def block_ticks(machine: Any) -> int:
    """Ticks of a step whose every reading the FMU keeps (``*_ticks[j]``): the controller period."""
    return int(machine.ticks_per_sample)


def tick_name(name: str, j: int) -> str:
    """The variable of channel variable ``name`` at tick ``j`` of the last step: ``name_ticks[j]``."""
    return f"{name}{TICKS_SUFFIX}[{j}]"


def _tick_block(machine: Any) -> list[Variable]:
    """Locals with every tick of the last step (steps of up to :func:`block_ticks` ticks).

    After a step of ``n`` ticks from tick ``i``, ``s_ticks[j]`` (``j = 1 .. n``) is the measured
    reading of tick ``i + j`` (``s_ticks[n]`` equals ``s``), ``s_true_ticks[j]`` the true one, and
    ``u_applied_ticks[j]`` the current driven on tick ``i + j - 1``; NaN for ``j > n`` and after a
    longer step. An importer that records every tick (the learning loop's e(t)) then needs one
    step and one read per controller period instead of one per tick. They are ``local``: read
    with ``fmi2GetReal``, not ports of the FMU.
    """
    out = []
    K = block_ticks(machine)
    groups = ((machine.sensors, "", "measured_ticks", "measured reading of sensor {n} at tick {j} of the last step"),
              (machine.sensors, TRUE_SUFFIX, "true_ticks", "true reading of sensor {n} at tick {j} of the last step"),
              (machine.actuators, APPLIED_SUFFIX, "applied_ticks",
               "current driven on actuator {n} on tick {j} of the last step"))
    for j in range(1, K + 1):  # tick-major: the block of a step of n ticks is one run of value references
        for chans, suffix, role, text in groups:
            for i, c in enumerate(chans):
                out.append(Variable(tick_name(c.name + suffix, j), "Real", "local", "discrete",
                                    getattr(c, "unit", "") or ("A" if role == "applied_ticks" else ""),
                                    text.format(n=c.name, j=j) + f" (steps of up to {K} ticks; NaN beyond)", None,
                                    role, i, j))
    return out


def variable_table(machine: Any, defaults: dict[str, Any]) -> list[Variable]:
    """The FMU's variables for ``machine`` (module docstring), in value-reference order.

    Raises
    ------
    ValueError
        Two variables would share a name (e.g. a sensor ``s`` and another named ``s_true``); an axis named
        like a channel is the output ``AXIS + AXIS_SUFFIX`` instead.
    """
    out: list[Variable] = []
    for i, a in enumerate(machine.actuators):
        out.append(Variable(a.name, "Real", "input", "discrete", a.unit or "A",
                            f"commanded current of actuator {a.name}, held over the step: {a.description}".rstrip(": "),
                            0.0, "actuator", i))
    for i, s in enumerate(machine.sensors):
        out.append(Variable(s.name, "Real", "output", "discrete", s.unit,
                            f"measured reading of sensor {s.name} (noise, quantisation, delay): "
                            f"{s.description}".rstrip(": "), None, "measured", i))
    for i, s in enumerate(machine.sensors):
        out.append(Variable(s.name + TRUE_SUFFIX, "Real", "output", "discrete", s.unit,
                            f"true reading of sensor {s.name} (no noise, quantisation or delay)", None, "true", i))
    mimo = ", ".join(machine.sensors[j].name for j in machine.mimo_sensors)
    taken = {v.name for v in out} | {a.name + APPLIED_SUFFIX for a in machine.actuators}
    for i, c in enumerate(machine.axes):
        out.append(Variable(c.name + AXIS_SUFFIX if c.name in taken else c.name, "Real", "output", "discrete", c.unit,
                            f"decoupled axis {c.name}: row {i} of T_y times the measured ({mimo})", None, "axis", i))
    for i, a in enumerate(machine.actuators):
        out.append(Variable(a.name + APPLIED_SUFFIX, "Real", "output", "discrete", a.unit or "A",
                            f"current the amplifier drove on actuator {a.name} on the last tick of the step "
                            "(clipped to current_limit, zero after a fault)", None, "applied", i))
    codes = ", ".join(f"{c} {k}" for k, c in FAULT_CODES.items())
    out.append(Variable("fault", "Integer", "output", "discrete", "",
                        f"latched fault of the machine: 0 none, {codes}", None, "fault"))
    out.append(Variable("fault_tick", "Integer", "output", "discrete", "",
                        "I/O tick of the latched fault (-1: none); from this tick on the amplifier drives zero",
                        None, "fault_tick"))
    out.append(Variable("fault_reason", "String", "output", "discrete", "", "the latched fault in one line ('' none)",
                        None, "fault_reason"))
    for name, (typ, unit, text) in PARAMETERS.items():
        out.append(Variable(name, typ, "parameter", "fixed", unit, text, defaults[name], "parameter"))
    out += _tick_block(machine)
    dup = sorted(n for n, k in Counter(v.name for v in out).items() if k > 1)
    if dup:
        raise ValueError(f"the machine's channel names must give distinct FMU variables; got {dup} twice in "
                         f"machine {machine.name!r}")
    return out
