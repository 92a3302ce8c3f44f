"""Learning campaigns on the machines of the library: RMS of e[k] falls at least 10x in 10 trials (ideal profile)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.campaign.learn import run_campaign
from hil.campaign.scenario import resolve_scenario
from hil.model.machine import load_machine


def _scenario(name: str, **extra):
    """10 trials of the machine's default move, its encoders' 1 nm resolution (machine.toml, README)."""
    m = load_machine(name)
    return resolve_scenario(overrides={"trials": 10, "machine": name, "reference": dict(m.reference),
                                       "sensor": {"quantization": 1e-9}, **extra})


@pytest.mark.parametrize("name", ["mass_damper_spring", "two_mass"])
def test_campaign_learns_tenfold(tmp_path, name):
    out = run_campaign(_scenario(name), tmp_path / "run", figures=False)
    assert out["status"] == "completed" and len(out["trials"]) == 10
    rms = np.array([t["rms_ek"]["x"] for t in out["trials"]])
    assert rms[-1] < rms[0] / 10, rms
    assert not any(t["aborted"] for t in out["trials"])
