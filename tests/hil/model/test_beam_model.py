"""Tests of hil.model.beam: parameters, MJCF generation, committed model files, smoke stepping."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from support import ROOT

from hil.model.beam import (
    IO_TICK,
    BeamParameters,
    decoupling_matrices,
    default_model_path,
    generate_mjcf,
    generate_scene_mjcf,
    load_model,
    sensor_y_indices,
    suspension_frequencies,
    write_model_files,
)

MODEL_DIR = ROOT / "hil" / "models" / "flexible_beam"


# ---------------------------------------------------------------- parameters
def test_default_parameters_are_the_papers_beam() -> None:
    p = BeamParameters()
    assert (p.length, p.width, p.thickness) == (0.5, 0.02, 0.002)
    assert p.youngs_modulus == 210e9 and p.density == 7850.0
    assert p.second_moment_of_area == pytest.approx(0.02 * 0.002**3 / 12, rel=1e-12)
    assert p.bending_stiffness == pytest.approx(2.8, rel=1e-12)
    assert p.mass_per_length == pytest.approx(0.314, rel=1e-12)
    assert p.beam_mass == pytest.approx(0.157, rel=1e-12)
    assert p.segment_length == pytest.approx(0.5 / p.n_segments, rel=1e-12)
    assert p.joint_stiffness == pytest.approx(2.8 / p.segment_length, rel=1e-12)
    assert p.joint_damping == pytest.approx(p.kelvin_voigt_time * p.joint_stiffness, rel=1e-12)
    assert p.force_limit == pytest.approx(p.force_constant * p.current_limit, rel=1e-12)
    assert 3.0 <= p.force_constant <= 10.0 and 1.0 <= p.current_limit <= 2.0
    assert p.substeps_per_tick == 2 and p.timestep * 2 == IO_TICK and p.integrator == "RK4"


def test_suspension_modes_are_a_few_hz_and_stroke_needs_little_force() -> None:
    p = BeamParameters()
    f = suspension_frequencies(p) / (2 * math.pi)
    assert 2.5 < f[0] < 3.5 and 4.0 < f[1] < 6.0
    # +-1 mm of stroke costs far less than the actuator force limit
    assert p.suspension_stiffness_y * 1e-3 < 0.05 * p.force_limit


def test_symmetric_closed_form_suspension_frequencies() -> None:
    p = BeamParameters.symmetric()
    w = suspension_frequencies(p)
    expected = sorted([math.sqrt(p.suspension_stiffness_y / p.total_mass),
                       math.sqrt(p.suspension_stiffness_rz / p.inertia_about(0.0))])
    np.testing.assert_allclose(w, expected, rtol=1e-12)


def test_symmetric_variant_is_symmetric_and_default_is_not() -> None:
    s = BeamParameters.symmetric()
    assert s.suspension_x == 0.0 and s.centre_of_mass_x == pytest.approx(0.0, abs=1e-15)
    assert len(set(s.coil_mass)) == 1
    a = s.actuator_x
    assert a[0] == -a[1]
    x = s.sensor_x
    assert x[0] == -x[4] and x[1] == -x[3]
    d = BeamParameters()
    # residual asymmetry of the as-built machine: documented, a few mm and grams
    assert 1e-3 < abs(d.centre_of_mass_x - d.suspension_x) < 1e-2
    assert d.coil_mass[0] != d.coil_mass[1]


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"n_segments": 2}, r"n_segments must be an integer >= 4; got n_segments=2"),
        ({"n_segments": 7.5}, r"n_segments must be an integer; got n_segments=7.5"),
        ({"length": -0.5}, r"length must be a finite number > 0; got length=-0.5"),
        ({"timestep": 1e-4}, r"IO_TICK must be an integer multiple of timestep"),
        ({"integrator": "magic"}, r"integrator must be one of .*got integrator='magic'"),
        ({"sensor_x_offset": (-0.02, 0, 0, 0, 0)}, r"sensor_x\[0\] .* must lie on the beam"),
        ({"coil_mass": (0.01, 0.01)}, r"coil_mass must hold exactly 3 values"),
        ({"coil_mass": (0.01, -0.01, 0.01)}, r"coil_mass\[1\] must be a finite number >= 0"),
        ({"mimo_sensors": (1, 1)}, r"mimo_sensors must be two distinct integer indices"),
        ({"suspension_stiffness_y": float("nan")}, r"suspension_stiffness_y must be a finite"),
    ],
)
def test_bad_parameters_name_argument_expectation_and_value(changes: dict, match: str) -> None:
    with pytest.raises((ValueError, TypeError), match=match):
        BeamParameters(**changes)


# ---------------------------------------------------------------- decoupling
def test_decoupling_matrices_invert_the_rigid_geometry() -> None:
    p = BeamParameters()
    T_u, T_y = decoupling_matrices(p)
    a = np.array([p.actuator_x_nominal[i] for i in p.mimo_actuators])
    s = np.array([p.sensor_x_nominal[i] for i in p.mimo_sensors])
    F, T = 0.7, -0.03
    u = T_u @ [F, T]
    assert u.sum() == pytest.approx(F, rel=1e-12)
    assert a @ u == pytest.approx(T, rel=1e-12)
    y, rz = 2e-4, -1e-3
    np.testing.assert_allclose(T_y @ (y + s * rz), [y, rz], rtol=1e-12)
    with pytest.raises(TypeError, match="params must be a BeamParameters"):
        decoupling_matrices("beam")  # type: ignore[arg-type]


# ---------------------------------------------------------------- MJCF
def test_committed_model_files_are_current() -> None:
    assert (MODEL_DIR / "beam.xml").read_text() == generate_mjcf(BeamParameters())
    assert (MODEL_DIR / "scene.xml").read_text() == generate_scene_mjcf("beam.xml")
    assert default_model_path() == MODEL_DIR / "scene.xml"


def test_write_model_files_roundtrip(tmp_path: Path) -> None:
    p = BeamParameters.symmetric(n_segments=5)
    beam, scene = write_model_files(p, tmp_path / "m")
    assert beam.read_text() == generate_mjcf(p)
    model = mujoco.MjModel.from_xml_path(str(scene))
    assert model.nbody == 1 + 5 and model.nu == 3 and model.nsensor == 5


def test_model_structure_and_mass_distribution() -> None:
    p = BeamParameters()
    m = load_model(p, scene=False)
    assert m.nbody == 1 + p.n_segments  # coils are welded into the segment inertials
    assert m.nv == 2 + (p.n_segments - 1)
    assert m.opt.timestep == p.timestep
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert float(m.body_mass.sum()) == pytest.approx(p.total_mass, rel=1e-12)
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-p.force_limit, p.force_limit]] * 3)
    # joint-space inertia of the two suspension coordinates = rigid-body closed form
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    mt, dx = p.total_mass, p.centre_of_mass_x - p.suspension_x
    np.testing.assert_allclose(
        M[:2, :2], [[mt, mt * dx], [mt * dx, p.inertia_about(p.suspension_x)]], rtol=1e-10
    )


def test_actuators_push_along_world_y_at_their_positions() -> None:
    p = BeamParameters()
    m = load_model(p, scene=False)
    d = mujoco.MjData(m)
    for j in range(3):
        d.ctrl[:] = 0.0
        d.ctrl[j] = 1.0
        mujoco.mj_forward(m, d)
        assert d.qfrc_actuator[0] == pytest.approx(1.0, rel=1e-12)  # suspension_y
        assert d.qfrc_actuator[1] == pytest.approx(p.actuator_x[j] - p.suspension_x, rel=1e-9)


def test_sensors_read_the_y_displacement() -> None:
    p = BeamParameters()
    m = load_model(p, scene=False)
    d = mujoco.MjData(m)
    idx = sensor_y_indices(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_array_equal(d.sensordata, 0.0)
    d.qpos[0], d.qpos[1] = 2e-4, 1e-3  # translate, then rotate about the suspension centre
    mujoco.mj_forward(m, d)
    expected = 2e-4 + np.sin(1e-3) * (np.array(p.sensor_x) - p.suspension_x)
    np.testing.assert_allclose(d.sensordata[idx], expected, rtol=1e-9, atol=1e-15)


def _warnings(d: mujoco.MjData) -> dict[str, int]:
    return {
        mujoco.mjtWarning(i).name: int(d.warning[i].number)
        for i in range(int(mujoco.mjtWarning.mjNWARNING))
    }


@pytest.mark.parametrize(
    "load",
    [
        pytest.param(lambda: mujoco.MjModel.from_xml_path(str(default_model_path())),
                     id="committed-scene"),
        pytest.param(lambda: load_model(BeamParameters.symmetric()), id="symmetric-scene"),
    ],
)
def test_scene_steps_one_second_without_warnings(load) -> None:
    m = load()
    d = mujoco.MjData(m)
    n = round(1.0 / m.opt.timestep)
    t = np.arange(n) * m.opt.timestep
    # a few mN at the suspension and first bending resonances: excites suspension and bending modes, stays in stroke
    u = 0.005 * (np.sin(2 * np.pi * 3.0 * t) + np.sin(2 * np.pi * 38.0 * t))
    peak = 0.0
    for k in range(n):
        d.ctrl[0] = u[k]
        d.ctrl[1] = -0.5 * u[k]
        mujoco.mj_step(m, d)
        peak = max(peak, abs(d.qpos[0]))
    assert all(v == 0 for v in _warnings(d).values()), _warnings(d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert np.all(np.isfinite(d.sensordata))
    assert d.time == pytest.approx(1.0, abs=1e-9)
    assert 1e-6 < peak < 1e-3  # it moved, and stayed within the +-1 mm stroke
