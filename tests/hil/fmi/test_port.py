"""Import: FmiPort, the plant port of an FMU, against the in-process port and a foreign FMU's closed form."""

from __future__ import annotations

import re
import shutil
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.fmi.port import FmiError, FmiPort
from hil.loop.ports import CorePort, PlantPort, open_port, transport_scheme
from hil.models.flexible_beam.beam_mjcf import IO_TICK
from hil.plant.core import PlantCore


def _drive(port, holds, capacity):
    """Start a trial and hold each (currents, n); the readings, the first fault, the record."""
    reading, fault = port.start(0, capacity=capacity)
    readings = [reading]
    for cur, n in holds:
        if fault is not None:
            break
        reading, fault = port.hold(cur, n)
        readings.append(reading)
    return readings, fault, port.record()


def _same(a, b):
    (ra, fa, reca), (rb, fb, recb) = a, b
    assert ra == rb and fa == fb
    assert np.array_equal(reca.measured, recb.measured, equal_nan=True)
    assert np.array_equal(reca.raw, recb.raw, equal_nan=True)
    assert np.array_equal(reca.applied, recb.applied, equal_nan=True)


@pytest.fixture(scope="module", params=[False, True], ids=["blocks", "per_tick"])
def beam_port(beam_fmu, request):
    """The beam's FMU as a port: steps of up to 8 ticks read from its *_ticks locals, or one tick a step."""
    port = FmiPort(beam_fmu, per_tick=request.param)
    assert port.block_ticks == 8
    yield port
    port.close()


def test_the_fmu_is_a_plant_port_by_address(beam_fmu):
    assert transport_scheme(f"fmi://{beam_fmu}") == "fmi"
    with open_port(f"fmi://{beam_fmu}") as port:
        assert isinstance(port, FmiPort) and isinstance(port, PlantPort)
        assert port.machine.name == "flexible_beam" and port.machine.tick == IO_TICK
        assert port.has_true and port.has_applied and port.has_fault


holds = st.lists(st.tuples(st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3), st.integers(1, 9)),
                 min_size=1, max_size=12)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(holds=holds)
def test_holds_of_any_length_equal_the_in_process_port_bit_for_bit(beam_port, holds):
    cap = sum(n for _, n in holds)
    _same(_drive(beam_port, holds, cap), _drive(CorePort(PlantCore()), holds, cap))


@pytest.mark.parametrize("holds", [
    [([1.5, 1.5, 1.5], 8)] * 8,                  # a stroke trip inside a hold
    [([5.0, -5.0, 0.0], 8)] * 20,                # clipped: the overcurrent (I2t-like) trip
])
def test_faults_equal_the_in_process_ones(beam_port, holds):
    cap = sum(n for _, n in holds)
    a, b = _drive(beam_port, holds, cap), _drive(CorePort(PlantCore()), holds, cap)
    _same(a, b)
    assert a[1] is not None and a[1].kind in ("stroke", "overcurrent")


def test_parameters_reach_the_plant(beam_fmu):
    from hil.plant.io import SensorModel

    holds = [([0.02, -0.01, 0.0], 8)] * 16
    with FmiPort(beam_fmu, parameters={"noise": 5e-8, "seed": 7, "delay": 2, "profile": "experiment"}) as port:
        got = _drive(port, holds, 128)
    from hil.plant.effects import profile_effects

    core = PlantCore(sensor=SensorModel(noise_std=5e-8, seed=7, delay_ticks=2), effects=profile_effects("experiment"))
    _same(got, _drive(CorePort(core), holds, 128))


def test_a_non_finite_current_is_refused_in_one_line_and_the_port_recovers(beam_fmu):
    with FmiPort(beam_fmu) as port:
        port.start(0, capacity=16)
        with pytest.raises(FmiError, match=r"refused the currents \[nan, 0.0, 0.0\] A: u1 must be finite") as ei:
            port.hold([float("nan"), 0.0, 0.0], 8)
        assert "\n" not in str(ei.value)
        _same(_drive(port, [([0.01, 0.0, 0.0], 8)], 8), _drive(CorePort(PlantCore()), [([0.01, 0.0, 0.0], 8)], 8))


def test_a_foreign_fmu_follows_its_closed_form(toy_fmu):
    """pos(i + 1) = pos(i) + gain F tick per tick, the inputs held over each hold; no true readings."""
    with FmiPort(toy_fmu, parameters={"gain": 0.25}) as port:
        assert port.machine.name == "toy_stage" and not port.has_true and not port.has_fault
        holds = [([0.5, -1.0], 8), ([1.5, 0.25], 3), ([0.0, 2.0], 5)]
        readings, fault, rec = _drive(port, holds, 16)
    want, pos = [[0.0, 0.0]], [0.0, 0.0]
    for cur, n in holds:
        for _ in range(n):
            pos = [p + 0.25 * c * IO_TICK for p, c in zip(pos, cur)]
            want.append(pos)
    assert fault is None and rec.raw is None
    assert np.array_equal(rec.measured, np.array(want))
    assert readings == [want[0], want[8], want[11], want[16]]
    cmd = [c for c, n in holds for _ in range(n)]
    assert np.array_equal(rec.applied[:-1], np.array(cmd)) and np.isnan(rec.applied[-1]).all()


def test_a_foreign_fmu_gets_the_machines_stroke_and_non_finite_checks(toy_fmu):
    with FmiPort(toy_fmu, parameters={"gain": 0.1}) as port:  # 1 A -> 0.1 m/s: beyond 10 mm at tick 103
        _, fault, _ = _drive(port, [([1.0, 0.0], 8)] * 20, 160)
        assert fault.kind == "stroke" and fault.tick == 103 and "limit +-10.000 mm" in fault.reason
    with FmiPort(toy_fmu, parameters={"nan_after": 20 * IO_TICK}) as port:
        _, fault, _ = _drive(port, [([0.1, 0.0], 8)] * 4, 32)
        assert fault.kind == "non_finite" and fault.tick == 20


def _fmu_like(tmp_path, name, members):
    p = tmp_path / name
    with zipfile.ZipFile(p, "w") as zf:
        for arc, data in members.items():
            zf.writestr(arc, data)
    return p


def test_bad_fmus_are_refused_in_one_line(tmp_path, toy_fmu):
    (tmp_path / "folder.fmu").mkdir()
    (tmp_path / "text.fmu").write_text("not a zip")
    no_md = _fmu_like(tmp_path, "nomd.fmu", {"resources/x.txt": "x"})
    bad_md = _fmu_like(tmp_path, "badmd.fmu", {"modelDescription.xml": "<fmiModelDescription"})
    lonely = tmp_path / "lonely"
    lonely.mkdir()
    shutil.copy(toy_fmu, lonely / "ToyStage.fmu")  # no machine description next to it
    renamed = tmp_path / "renamed"
    renamed.mkdir()
    shutil.copy(toy_fmu, renamed / "ToyStage.fmu")
    text = (toy_fmu.parent / "machine.toml").read_text().replace('x2 = "pos_right"', 'x2 = "pos_middle"')
    (renamed / "machine.toml").write_text(text)
    cases = [(tmp_path / "missing.fmu", "does not exist"), (tmp_path / "folder.fmu", "which is a folder"),
             (tmp_path / "text.fmu", "not a zip archive"), (no_md, "has no modelDescription.xml"),
             (bad_md, "cannot read the modelDescription.xml"), (lonely / "ToyStage.fmu", "needs a machine description"),
             (renamed / "ToyStage.fmu", "missing or of another kind: pos_middle (output, sensor x2)")]
    for path, text in cases:
        with pytest.raises(FmiError, match=re.escape(text)) as ei:
            FmiPort(path)
        assert "\n" not in str(ei.value)
    with pytest.raises(FmiError, match="parameters must name parameters"):
        FmiPort(toy_fmu, parameters={"stiffness": 1.0})
