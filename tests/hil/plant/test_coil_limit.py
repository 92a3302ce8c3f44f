"""Issue 30, item 1: the coil's protection at exactly its current limit.

A coil carries the limit current whether its command was clipped to it or was exactly at it,
so the amplifier's saturation flag, the plant core's consecutive-saturation trip and the I^2t
account (:class:`hil.plant.safety.CoilHeat`) count a tick at the limit like a clipped one.
Before, ``ActuatorModel.drive`` marked a tick saturated only when ``|c| > limit``: a lockstep
client at exactly 1.5 A ran 20 s of plant time with no trip and a heat account of 0, while
``nextafter(1.5, inf)`` tripped at tick 102.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.plant import PlantCore, SafetyLimits, SensorModel
from hil.plant.io import ActuatorModel
from hil.plant.safety import CoilHeat

LIMIT = 1.5


def near(lim: float):
    """Currents at, just below and just above +-lim (one float step), and a few steps off."""
    up, down = math.nextafter(lim, math.inf), math.nextafter(lim, 0.0)
    return st.sampled_from([lim, up, down, math.nextafter(up, math.inf), math.nextafter(down, 0.0)]).flatmap(
        lambda c: st.sampled_from([c, -c]))


@settings(max_examples=300, deadline=None)
@given(lim=st.floats(1e-3, 1e3, allow_nan=False), data=st.data())
def test_drive_flags_every_current_at_or_beyond_the_limit_and_drives_at_most_the_limit(lim, data):
    act = ActuatorModel(current_limit=lim)
    cur = [data.draw(near(lim)) for _ in range(3)]
    applied, saturated = act.drive(cur)
    assert saturated == any(abs(c) >= lim for c in cur)
    for c, a in zip(cur, applied):
        assert a == (math.copysign(lim, c) if abs(c) >= lim else c)  # clipped to the limit, else as commanded
        assert abs(a) <= lim


@settings(max_examples=40, deadline=None)
@given(c=near(LIMIT), axis=st.integers(0, 2))
def test_the_core_trips_overcurrent_after_max_saturated_ticks_at_the_limit_included(c, axis):
    """One coil held at a current near the limit (the others at zero) for max + 8 ticks: a trip at
    tick ``max_saturated_ticks`` exactly when the coil carries the limit, none below it."""
    max_sat = 40
    core = PlantCore(sensor=SensorModel.ideal(), actuator=ActuatorModel(max_saturated_ticks=max_sat),
                     safety=SafetyLimits(stroke=1.0))
    core.start(0)
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = c
    faults = [f for f in (core.hold(cmd, 8).fault for _ in range(max_sat // 8 + 2)) if f is not None]
    if abs(c) >= LIMIT:
        assert [(f.kind, f.tick) for f in faults] == [("overcurrent", max_sat)]
    else:
        assert faults == []


@given(c=near(LIMIT))
def test_coil_heat_counts_a_tick_at_the_limit(c):
    heat = CoilHeat(10, 102, 976_562, None)  # the plant's time only
    sat = ActuatorModel().drive([c, 0.0, 0.0])[1]
    heat.add(int(sat), int(not sat))
    assert heat.value == (10.0 if abs(c) >= LIMIT else 0.0)
    heat.cool_wall(5)  # no wall clock: nothing but ticks cools it
    assert heat.value == (10.0 if abs(c) >= LIMIT else 0.0)


def test_bad_currents_are_still_refused():
    with pytest.raises(ValueError, match="currents must be finite"):
        ActuatorModel().drive([math.inf, 0.0, 0.0])
