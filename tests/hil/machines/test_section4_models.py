"""The section-4 machines (G2 ``mass_damper_spring``, G4 ``two_mass``): model files against closed forms.

These tests read the machine folders directly (MJCF, machine.toml, the linear model of the
folder) and step MuJoCo themselves (``mj_step`` is allowed in tests of the model files; library
code steps physics only through ``hil.plant.core``).
"""

from __future__ import annotations

import importlib.util
import tomllib

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sdff.plants import g2, g4
from sdff.sampling import zoh_discretize

from hil.linear.mujoco_model import damping_matrix, mass_matrix, stiffness_matrix, undamped_modes
from support import ROOT

MODELS = ROOT / "hil" / "models"
NAMES = ("mass_damper_spring", "two_mass")


def _toml(name: str) -> dict:
    return tomllib.loads((MODELS / name / "machine.toml").read_text())


def _model(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(MODELS / name / _toml(name)["mjcf"]))


def _linear(name: str):
    spec = _toml(name)["linear_model"]
    file, func = spec.split(":")
    s = importlib.util.spec_from_file_location(f"_machine_{name}_linear", MODELS / name / file)
    mod = importlib.util.module_from_spec(s)
    s.loader.exec_module(mod)
    return mod, getattr(mod, func)()


def _zoh_ticks(G, forces: np.ndarray, tick: float) -> np.ndarray:
    """The exact ZOH solution of a continuous model at the ticks 0..n, force held per tick."""
    Ad, Bd = zoh_discretize(np.asarray(G.A), np.asarray(G.B), tick)
    C = np.asarray(G.C)[0]
    x = np.zeros(Ad.shape[0])
    y = np.empty(forces.size + 1)
    y[0] = 0.0
    for i, f in enumerate(forces):
        x = Ad @ x + Bd[:, 0] * f
        y[i + 1] = C @ x
    return y


def _step_ticks(model: mujoco.MjModel, forces: np.ndarray, substeps: int) -> np.ndarray:
    """Readings at the ticks 0..n (read before the force of a tick acts), force held per tick."""
    d = mujoco.MjData(model)
    adr = int(model.sensor_adr[0])  # the machine's one sensor, component 0 (x)
    out = np.empty(forces.size + 1)
    mujoco.mj_forward(model, d)
    out[0] = d.sensordata[adr]
    for i, f in enumerate(forces):
        d.ctrl[0] = f
        mujoco.mj_step(model, d, substeps)
        mujoco.mj_forward(model, d)
        out[i + 1] = d.sensordata[adr]
    return out


@pytest.mark.parametrize("name", NAMES)
def test_model_steps_without_warnings(name):
    """Smoke test: the MJCF loads, and 2 s of a 10 mN force step leave no MuJoCo warning and no NaN."""
    m = _model(name)
    d = mujoco.MjData(m)
    d.ctrl[0] = 1e-2
    mujoco.mj_step(m, d, int(round(2.0 / m.opt.timestep)))
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.sensordata))
    assert [int(w.number) for w in d.warning] == [0] * len(d.warning)


@pytest.mark.parametrize("name", NAMES)
def test_description_matches_the_mjcf(name):
    """machine.toml names MJCF actuators and sensors that exist; the rates divide."""
    desc, m = _toml(name), _model(name)
    assert [a["mjcf"] for a in desc["actuators"]] == [m.actuator(i).name for i in range(m.nu)]
    for s in desc["sensors"]:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, s["mjcf"]) >= 0, s
    tick = 1.0 / desc["tick_hz"]
    assert abs(tick / m.opt.timestep - round(tick / m.opt.timestep)) < 1e-9
    assert desc["tick_hz"] % desc["control_hz"] == 0
    assert desc["control_hz"] == 200 and desc["tick_hz"] >= 2000  # Ts = 5 ms, e(t) every 0.5 ms or finer
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_g2_mass_damping_stiffness():
    """M, D, K of the MJCF are m, b, k of eq. (26); the linear model of the folder is G2 (26)."""
    m = _model("mass_damper_spring")
    np.testing.assert_allclose(mass_matrix(m), [[4e-4]], rtol=1e-12)
    np.testing.assert_allclose(damping_matrix(m), [[8e-2]], rtol=1e-9)
    np.testing.assert_allclose(stiffness_matrix(m), [[4.0]], rtol=1e-9)
    mod, G = _linear("mass_damper_spring")
    f = np.array([0.3, 3.0, 15.9, 60.0])
    np.testing.assert_allclose(G(2j * np.pi * f).ravel(), g2()(2j * np.pi * f).ravel(), rtol=1e-12)
    assert mod.natural_frequency_hz() == pytest.approx(np.sqrt(4.0 / 4e-4) / (2 * np.pi), rel=1e-14)
    assert mod.damping_ratio() == pytest.approx(1.0, rel=1e-12)  # b = 2 sqrt(k m): critically damped


def test_g4_modes_against_the_closed_form():
    """Undamped modes of the MJCF: the rigid-body mode (0) and sqrt(k (m1 + m2) / (m1 m2)) = 71.18 Hz."""
    m = _model("two_mass")
    w, phi = undamped_modes(m)
    closed = np.sqrt(20.0 * 4e-4 / (2e-4 * 2e-4))
    assert w[0] < 1e-3 * closed
    assert w[1] == pytest.approx(closed, rel=1e-9)
    assert w[1] / (2 * np.pi) == pytest.approx(71.176, abs=1e-3)
    np.testing.assert_allclose(damping_matrix(m), 0.0, atol=1e-15)  # undamped, as in eq. (29)
    mod, G = _linear("two_mass")
    assert mod.resonance_hz() == pytest.approx(closed / (2 * np.pi), rel=1e-14)
    f = np.array([0.3, 3.0, 50.0, 90.0])
    np.testing.assert_allclose(G(2j * np.pi * f).ravel(), g4()(2j * np.pi * f).ravel(), rtol=1e-10)
    poles = np.sort(np.abs(np.linalg.eigvals(G.A)))
    np.testing.assert_allclose(poles[2:], closed, rtol=1e-9)


def _rk4_rtol(name: str, t_end: float, dt: float) -> float:
    """A bound of RK4's global error relative to the peak displacement.

    RK4 is exact on the rigid-body part (a polynomial of degree 2 per step under a constant
    force); on a mode omega it makes a phase error of (omega dt)^5 / 120 per step, so
    t_end omega^5 dt^4 / 120 of the modal amplitude (at most the peak) after t_end; twice that.
    G2's mode (critically damped, omega = 100 rad/s) is bounded the same way.
    """
    omega = np.sqrt(20.0 * 4e-4 / 4e-8) if name == "two_mass" else 100.0
    return 2.0 * t_end * omega**5 * dt**4 / 120.0


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(NAMES))
def test_mujoco_steps_equal_the_exact_zoh_solution(seed, name):
    """Property: for any piecewise-constant force per 0.5 ms tick, the RK4 physics reads the
    exact ZOH solution of the folder's linear model at every tick (within :func:`_rk4_rtol`)."""
    m = _model(name)
    desc = _toml(name)
    tick = 1.0 / desc["tick_hz"]
    n = 800
    forces = np.random.default_rng(seed).normal(0.0, 1e-2, n)
    y_mj = _step_ticks(m, forces, int(round(tick / m.opt.timestep)))
    y = _zoh_ticks(_linear(name)[1], forces, tick)
    np.testing.assert_allclose(y_mj, y, rtol=0, atol=_rk4_rtol(name, n * tick, m.opt.timestep) * np.max(np.abs(y)))


def test_euler_would_not_do():
    """Why RK4: the same physics with MuJoCo's (semi-implicit) Euler at the same timestep reads a
    position that leads by about v dt / 2, orders of magnitude above the RK4 error."""
    m = _model("two_mass")
    forces = np.full(400, 1e-2)
    tick = 1.0 / _toml("two_mass")["tick_hz"]
    sub = int(round(tick / m.opt.timestep))
    y_rk4 = _step_ticks(m, forces, sub)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    y_eu = _step_ticks(m, forces, sub)
    y = _zoh_ticks(_linear("two_mass")[1], forces, tick)
    err_rk4 = np.max(np.abs(y_rk4 - y))
    err_eu = np.max(np.abs(y_eu - y))
    assert err_eu > 1e3 * err_rk4
