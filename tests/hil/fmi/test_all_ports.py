"""One trial, every port: the in-process core, the batched workers, the served plant (UDP) and the
FMU, all driven by the one ``run_trial``, give the same arrays bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from hil.loop import BatchedRunner, ControllerBlock, TrialJob, run_trial
from hil.loop.ports import PlantPort, open_port
from hil.plant import PlantCore
from hil.plant.io import SensorModel
from support import TRIAL_KEYS, served

pytest.importorskip("fmpy")

N = 96  # samples: the move has started and the feedback is acting
SENSOR = SensorModel(resolution=1e-6, noise_std=5e-8, seed=3)


def test_the_same_trial_through_each_port_gives_the_same_arrays(tmp_path, paper, beam_fmu):
    s, u_ff = paper
    cb = ControllerBlock(s.feedback.K)
    r, rf = cb.reference_samples(s.reference, N)
    u = u_ff[:N]
    trials = {"in-process": run_trial(PlantCore(sensor=SENSOR), cb, r, rf, u, trial_index=5)}
    with BatchedRunner(1, backend="process") as batch:
        trials["batched"] = batch.run([TrialJob(PlantCore(sensor=SENSOR), ControllerBlock(s.feedback.K), r, rf, u,
                                                trial_index=5)])[0]
    with served(tmp_path, "--mode", "lockstep", "--quantization", "1e-6", "--noise", "5e-8", "--seed", "3") as srv:
        port = open_port(srv.address, timeout=2.0, sensor=SENSOR)
        try:
            assert isinstance(port, PlantPort)
            trials["udp"] = run_trial(port, cb, r, rf, u, trial_index=5)
        finally:
            port.close()
        srv.stop()
    from hil.fmi.port import FmiPort

    with FmiPort(beam_fmu, parameters={"noise": 5e-8, "seed": 3}) as port:
        assert isinstance(port, PlantPort)
        trials["fmi"] = run_trial(port, cb, r, rf, u, trial_index=5)
    ref = trials["in-process"]
    assert np.isfinite(ref.e_fine).all() and not ref.aborted
    for name, tr in trials.items():
        for key in TRIAL_KEYS:
            np.testing.assert_array_equal(getattr(tr, key), getattr(ref, key), err_msg=f"{name}: {key}")
