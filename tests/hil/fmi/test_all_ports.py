"""The port contract's conformance check (``check_port``): the batched runner's worker loop passes it, a port that
breaks one rule is named by it, and the served plant of a machine folder from the command line. The same trial
through every port of every machine (in process, batched, served, FMU: the same arrays bit for bit, each port
passing ``check_port``) is in the matrix of every user path, ``tests/test_every_path.py``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.loop import ControllerBlock, run_trial
from hil.loop.conformance import PortConformanceError, check_port
from hil.loop.ports import CorePort
from hil.loop.transports import open_port
from hil.model.machine import load_machine
from hil.plant import PlantCore
from hil.plant.io import SensorModel
from support import ROOT, TRIAL_KEYS, served

pytest.importorskip("fmpy")

N = 48  # samples: the move has started and the feedback is acting
SENSOR = SensorModel(resolution=1e-6, noise_std=5e-8, seed=3)
MACHINES = sorted(p.name for p in (ROOT / "hil" / "models").iterdir() if (p / "machine.toml").is_file()) + [
    str(ROOT / "tests" / "machines" / "one_axis_stage")]


def _id(m: str) -> str:
    return Path(m).name


@pytest.fixture(autouse=True)
def trusted_machine_code(monkeypatch):
    """An FMU carries its machine folder; the test stage's names Python (its linear model), which an
    FMU import runs only with --trust-machine-code (hil.model.trust): these tests export it themselves."""
    import hil.model.trust as trust

    monkeypatch.setattr(trust, "_TRUST", {**trust._TRUST, "all": True})


def _setup(machine: str):
    from hil.campaign.setup import TrialSetup, nominal_theta

    mach = load_machine(machine)
    ref = {k: float(v) for k, v in mach.reference.items()}
    kw = {k: ref[k] for k in ("duration", "t_start") if k in ref}
    s = TrialSetup.build(machine=mach, **kw)
    cb = ControllerBlock(s.feedback.K, mach)
    n = min(N, s.n_samples)
    r, rf = cb.reference_samples(s.reference, n)
    u = s.structure.feedforward(s.Psi, nominal_theta(s.structure, mach))[:n]
    return mach, s, cb, r, rf, u


def test_the_batched_runner_s_worker_loop_passes_check_port():
    """The batched runner runs ``run_trial`` on a ``CorePort`` of a worker's own core: the same
    port as in process (its check is the in-process one); here the core rebuilt from ``spec``."""
    core = PlantCore(machine="h_gantry", sensor=SENSOR)
    check_port(CorePort(PlantCore(**core.spec)))


class _Broken(CorePort):
    """A port that breaks one rule at a time."""

    def __init__(self, core, rule):
        super().__init__(core)
        self.rule = rule
        if rule == "hold":
            self.hold = lambda c, n: (tuple(self._hold(c, n)[0]), None)

    def record(self):
        rec = super().record()
        if self.rule == "record":
            return type(rec)(rec.measured[:-1], rec.raw, rec.applied)
        return rec

    def start(self, trial_index, *, capacity):
        self._n = getattr(self, "_n", 0) + 1
        if self.rule == "from rest" and self._n > 3:  # a fourth start does not start the same trial again
            trial_index += 1
        return super().start(trial_index, capacity=capacity)

    def describe(self):
        return {"bad": object()} if self.rule == "describe" else super().describe()


@pytest.mark.parametrize("rule, needle", [
    ("hold", "must return the reading as a list"),
    ("record", "record().measured must be an array of shape (17, 5)"),
    ("from rest", "[from rest]"),
    ("describe", "describe() must be JSON-friendly"),
])
def test_check_port_names_the_rule_a_port_breaks(rule, needle):
    port = _Broken(PlantCore(sensor=SENSOR), rule)
    with pytest.raises(PortConformanceError, match=f"check_port .*{__import__('re').escape(needle)}"):
        check_port(port)
    check_port(CorePort(PlantCore(sensor=SENSOR)))  # the same core, honest: passes


def test_the_served_plant_of_any_machine_from_the_command_line(tmp_path):
    """``hil serve --machine DIR`` serves a machine folder: its layout (1 actuator, 2 sensors) on the
    wire, its names in the configuration, a trial equal to the in-process one."""
    stage = MACHINES[-1]
    mach, s, cb, r, rf, u = _setup(stage)
    local = run_trial(PlantCore(machine=mach, sensor=SENSOR), cb, r, rf, u, trial_index=2)
    with served(tmp_path, "--mode", "lockstep", "--machine", stage, "--noise", "5e-8", "--seed", "3") as srv:
        port = open_port(srv.address, timeout=2.0, machine=mach, sensor=SENSOR)
        try:
            cfg = port.info["config"]
            assert (cfg["machine"], cfg["sensor_names"], cfg["actuator_names"]) == ("one_axis_stage", ["enc", "tip"],
                                                                                   ["F"])
            assert cfg["n_sensors"] == 2 and cfg["n_actuators"] == 1 and cfg["ticks_per_sample"] == 8
            tr = run_trial(port, cb, r, rf, u, trial_index=2)
        finally:
            port.close()
        with pytest.raises(ValueError, match="serves the machine 'one_axis_stage'.*start hil serve --machine"):
            open_port(srv.address, timeout=2.0, machine=load_machine("h_gantry"))
        with pytest.raises(ValueError, match="not one of the library's: give the machine it serves"):
            open_port(srv.address, timeout=2.0)
        srv.stop()
    for key in TRIAL_KEYS:
        np.testing.assert_array_equal(getattr(tr, key), getattr(local, key), err_msg=key)
