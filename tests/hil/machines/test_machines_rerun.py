"""The Rerun recording of a campaign draws each machine from its description (its bodies, sensors, actuators)."""

from __future__ import annotations

import numpy as np
import pytest
import rerun.chunk as rrc

from hil.campaign.learn import run_campaign
from hil.campaign.runfolder import RunFolder
from hil.campaign.scenario import resolve_scenario
from hil.model.machine import load_machine
from hil.plant.core import PlantCore


def _positions(chunks, path):
    out = []
    for ch in chunks.get(path, []):
        rb = ch.to_record_batch()
        if "Points3D:positions" in rb.schema.names and "campaign_time" in rb.schema.names:
            out += [p for row in rb.column("Points3D:positions").to_pylist() for p in row]
    return out


def _labels(chunks, path):
    for ch in chunks.get(path, []):
        rb = ch.to_record_batch()
        if "Points3D:labels" in rb.schema.names:
            return rb.column("Points3D:labels").to_pylist()[0]
    return None


@pytest.mark.parametrize("name", ["two_mass", "mass_damper_spring"])
def test_recording_draws_the_machine_from_its_description(tmp_path, name):
    m = load_machine(name)
    sc = resolve_scenario(overrides={"trials": 1, "machine": name, "reference": dict(m.reference),
                                     "sensor": {"quantization": 1e-9}})
    rrd = tmp_path / "c.rrd"
    out = run_campaign(sc, tmp_path / "run", figures=False, rerun=f"save={rrd}")
    assert out["status"] == "completed" and out.get("stream_warning") is None
    chunks = {}
    for ch in rrc.RrdReader(rrd).store().stream():
        chunks.setdefault(ch.entity_path, []).append(ch)
    assert "/beam/shape" in chunks and "/beam/sensors" in chunks and "/beam/actuators" in chunks
    assert _labels(chunks, "/beam/sensors") == list(m.sensor_names)
    assert _labels(chunks, "/beam/actuators") == list(m.actuator_names)
    names, groups = PlantCore(machine=name).beam_point_groups()
    assert len(groups["sensors"]) == m.n_sensors and len(groups["actuators"]) == m.n_actuators
    # the sensor's point moves along x as the trial's output at the samples, the displacement from the rest
    # position magnified by the view's scale (the machine's stroke bounds it)
    from types import SimpleNamespace

    from hil.sinks.rerun import DISPLACEMENT_SCALE, _displacement_scale

    k = _displacement_scale(SimpleNamespace(scenario={"machine": name}), DISPLACEMENT_SCALE)
    assert 1.0 <= k <= DISPLACEMENT_SCALE
    sens = np.array(_positions(chunks, "/beam/sensors"), dtype=float).reshape(-1, 3)
    y = RunFolder(tmp_path / "run").read_trial(0)["y"][:, 0]
    assert sens.shape[0] == y.size
    np.testing.assert_allclose(sens[:, 0] - sens[0, 0], k * y, atol=k * 4e-9)  # float32 points, 1 nm quantisation
    assert np.ptp(y) > 0.3 * m.reference["distance"]
