"""The Gymnasium environment (hil.gym): check_env on every machine, one episode = run_trial bit for bit, seeds."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import hil.gym  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from hil.api import build, scenario  # noqa: E402
from hil.loop.controller import ControllerBlock  # noqa: E402
from hil.loop.trial import run_trial  # noqa: E402
from hil.model.machine import MODELS_DIR  # noqa: E402
from support import ROOT  # noqa: E402

LIBRARY = sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())
FIELDS = ("y", "e", "u_ff", "u_fb", "u", "currents", "y_fine", "e_fine", "sensors_fine", "sensors_true_fine")


def test_every_library_machine_is_registered():
    assert set(hil.gym.ENV_IDS) == set(LIBRARY)
    assert hil.gym.env_id("two_mass") == "sdff_hil/TwoMass-v0"
    env = gym.make("hil.gym:sdff_hil/TwoMass-v0")  # the module:id form imports hil.gym itself
    assert env.unwrapped.machine.name == "two_mass"


@pytest.mark.parametrize("name", LIBRARY)
def test_check_env_passes(name):
    env = gym.make(hil.gym.ENV_IDS[name]).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # the one warning left: the action box is in the machine's units (N, N m), not normalised to [-1, 1]
    msgs = [str(w.message) for w in caught]
    assert all("symmetric and normalized" in m for m in msgs), msgs


def test_check_env_passes_for_a_machine_folder_outside_the_library():
    env = gym.make("sdff_hil/Machine-v0", machine=str(ROOT / "tests" / "machines" / "one_axis_stage")).unwrapped
    check_env(env)
    assert env.observation_space.shape == (env.machine.n_sensors,)


def _episode(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, rew, term, trunc, info = env.step(a)
        out.append(obs)
        if term or trunc:
            break
    return np.array(out), term, trunc, info


@pytest.mark.parametrize("name", ["two_mass", "flexible_beam"])
def test_an_episode_is_run_trial_bit_for_bit(name):
    sc = scenario(machine=name, initial="model", sensor={"noise": 1e-7})
    env = hil.gym.HilEnv(scenario=sc)
    setup = build(sc)
    u_ff = setup.learner.feedforward(setup.theta0)
    obs, term, trunc, info = _episode(env, u_ff, seed=3)
    assert trunc and not term and info["k"] == env.N
    ctrl = ControllerBlock(setup.controller, setup.machine, tick=setup.trial.emulator.tick)
    r, rf = ctrl.reference_samples(setup.reference, setup.trial.n_samples)
    ref = run_trial(setup.trial.emulator.core, ctrl, r, rf, u_ff, trial_index=3)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(env.last_trial, f), getattr(ref, f), err_msg=f)
    # the observations are the measured sensors at the sample ticks, the reward the squared error after each step
    F = env.F
    np.testing.assert_array_equal(obs[:-1], ref.sensors_fine[::F])
    assert info["e"] == pytest.approx(env._r_after[-1] - info["y"], abs=0)


def test_reset_with_a_seed_reproduces_an_episode_and_another_seed_does_not():
    env = hil.gym.HilEnv("two_mass", {"sensor": {"noise": 1e-7}})
    acts = np.random.default_rng(0).uniform(-0.01, 0.01, (40, 1))
    a1, *_ = _episode(env, acts, seed=7)
    a2, *_ = _episode(env, acts, seed=8)
    a3, *_ = _episode(env, acts, seed=7)
    np.testing.assert_array_equal(a1, a3)
    assert not np.array_equal(a1, a2)


def test_a_safety_abort_terminates_the_episode():
    env = hil.gym.HilEnv("two_mass", feedback=False)
    env.reset(seed=0)
    for _ in range(env.N):
        obs, rew, term, trunc, info = env.step(env.action_space.high)
        if term:
            break
    assert term and not trunc and "stroke" in info["fault"]
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.high)
    with pytest.raises(ValueError, match="action must be 1 finite numbers"):
        env.reset(seed=0)
        env.step([np.nan])


def test_vector_env_steps_in_lockstep_and_its_batched_episodes_matches():
    venv = gym.make_vec("sdff_hil/TwoMass-v0", num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = venv.reset(seed=[1, 2])
    assert obs.shape == (2, 1)
    acts = np.random.default_rng(1).uniform(-0.005, 0.005, (2, venv.unwrapped.envs[0].N, 1))
    single = hil.gym.HilEnv("two_mass")
    trials = venv.unwrapped.run_episodes(list(acts), [1, 2], backend="thread")
    for b, seed in enumerate((1, 2)):
        _episode(single, acts[b], seed)
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(trials[b], f), getattr(single.last_trial, f), err_msg=f)
    venv.close()
