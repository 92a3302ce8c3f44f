"""The golden pin: the default campaign's trial arrays, hashed before the plant-port refactor.

The hashes were computed from the trial arrays of ``run_campaign`` on the code before the
layout change (commit e61bfec); every refactor since must keep them bit for bit. A change of
physics or numerics that is meant to change them must say so and update the pin.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.campaign.scenario import resolve_scenario

KEYS = ("t", "t_fine", "r", "r_fine", "y", "y_fine", "e", "e_fine", "e_fine_true", "u_ff", "u_fb", "u",
        "currents", "sensors_fine", "theta", "theta_next")

# issue 31 moved the beam from implicitfast at 1/4096 s to RK4 at 1/2048 s on purpose (scripts/accuracy_study.py:
# the Euler family's first-order error was several times the residual a campaign reaches), so every pin below
# changed: before it, default20 3c5a320b..., experiment3 b9cec2e0..., experiment3_before_issue22 96a7b21c...
GOLDEN = {
    "default20": ({}, 20, "a2ba5c68a15f9472c9eba9494717add9ee1452e7df2d436f41a806930357bd26"),
    # issue 22 changed the experiment profile's physics on purpose (docs/realism.md): the floor
    # and the force-stroke curve are off (not named by the paper), the sensor noise is 0.41 um
    # (was 1 um) and the ADC's 0.1 um step replaces the 1 um quantiser. Pin before: 96a7b21c...
    "experiment3": ({"trials": 3, "profile": "experiment"}, 3,
                    "7789c107e2e437c693af7207befa1ca19a0354c34426e694ef6b460b574ce54a"),
    # the old experiment profile through the new overrides (bit for bit with the old profile on this physics)
    "experiment3_before_issue22": ({"trials": 3, "profile": "experiment",
                                    "effects": {"adc": False, "noise_white_std": 1e-6, "floor_velocity_rms": 50e-6,
                                                "kf_curvature": 1e4}}, 3,
                                   "2384eb59a8906e1ead7fd2ad37ec97aa7390be5d58150f49d30fbafef52293fd"),
}


def campaign_hash(run_dir, trials: int) -> str:
    rf = RunFolder(run_dir)
    h = hashlib.sha256()
    for j in range(trials):
        data = rf.read_trial(j)
        for k in KEYS:
            h.update(k.encode())
            h.update(np.ascontiguousarray(np.asarray(data[k])).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_campaign_trial_arrays_equal_the_golden_pin(tmp_path, name):
    overrides, trials, digest = GOLDEN[name]
    run_campaign(resolve_scenario(overrides=overrides), tmp_path / "run", figures=False)
    assert campaign_hash(tmp_path / "run", trials) == digest
