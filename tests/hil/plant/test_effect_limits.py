"""Physical ranges of the effect values (hil.plant.effects.PHYSICAL_LIMITS): refused in one line, early."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.campaign.scenario import ScenarioError, parse_scenario
from hil.plant.effects import NOMINAL, PHYSICAL_LIMITS, RANGES, Effects, check_physical, profile_effects
from support import ROOT

OUT_OF_RANGE = [("amplifier_bandwidth_hz", 1.0), ("actuation_delay_ticks", 500), ("dac_resolution", 1.0),
                ("measurement_delay_ticks", 17), ("amplifier_bandwidth_hz", 2e5), ("floor_velocity_rms", 1e-2),
                ("noise_white_std", 1e-3), ("kf_curvature", 1e6)]


@pytest.mark.parametrize(("key", "value"), OUT_OF_RANGE)
def test_values_out_of_physical_range_are_refused_naming_the_value(key, value):
    with pytest.raises(ValueError, match=rf"^{key} must be 0 \(off\) or in \[.*got {key}={value!r}$"):
        Effects(**{key: value})
    with pytest.raises(ScenarioError, match=key):
        parse_scenario({"effects": {key: value}})


def test_every_sourced_range_lies_inside_the_physical_one():
    """The draws of a sweep (RANGES low / nominal / high) are all physical, with the beam's 1.5 A."""
    for r in RANGES:
        for v in (r.low, r.nominal, r.high):
            if r.key == "coupling_masses" or isinstance(v, tuple):
                continue
            check_physical(dataclasses.replace(Effects(), **{r.key: v}), current_limit=1.5)
    check_physical(NOMINAL, current_limit=1.5)


def test_the_dac_bound_follows_the_machines_current_limit():
    fx = Effects(dac_resolution=0.02)  # an 8-bit step over +-2.56 A: fine for the H-gantry's 8 A, not the beam's 1.5 A
    check_physical(fx, current_limit=8.0)
    with pytest.raises(ValueError, match=r"dac_resolution must be .*1.5 A"):
        check_physical(fx, current_limit=1.5)
    with pytest.raises(ScenarioError, match="dac_resolution"):
        parse_scenario({"effects": {"dac_resolution": 0.02}})
    parse_scenario({"machine": "h_gantry", "effects": {"dac_resolution": 0.02}})


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(PHYSICAL_LIMITS), st.floats(0.0, 1.0))
def test_values_inside_the_physical_range_are_accepted(lim, u):
    v = lim.low + u * (lim.high - lim.low)
    if lim.field.endswith("_ticks"):
        v = int(round(v))
    kw = {lim.field: v}
    if lim.field == "noise_drift_corner_hz":
        kw["noise_drift_std"] = 1e-7
    fx = Effects(**kw)
    assert getattr(fx, lim.field) == v
    assert profile_effects("ideal", {lim.field: v} if lim.field != "noise_drift_corner_hz" else None) is not None


def test_cli_refuses_an_unphysical_effect_in_one_line_before_writing(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text("trials = 1\n[effects]\namplifier_bandwidth_hz = 1.0\n")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil.cli", "campaign", "--scenario", str(sc), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "amplifier_bandwidth_hz" in r.stderr
    assert not out.exists()
