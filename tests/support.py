"""Helpers shared by several test modules (trial comparison, a served plant, waiting for an event).

No test depends on the wall clock: a test waits for an event (a file, a line, a datagram, a
count) with :func:`wait_for` or :func:`wait_readable`, whose timeout only bounds a hang and is
never a duration the test measures; time rules of the code are tested on a clock the test
controls. This module is the one place in ``tests/`` that reads the wall clock
(``tests/test_layout.py`` checks it).
"""

from __future__ import annotations

import json
import re
import select
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from hil.loop.controller import ControllerBlock
from hil.loop.trial import assemble_trial
from hil.plant.core import PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import SafetyLimits
from sdff.trajectory import Reference, ZeroTrajectory

#: The repository's root folder.
ROOT = Path(__file__).resolve().parents[1]

NOISY = SensorModel(resolution=1e-6, noise_std=5e-8, delay_ticks=2, seed=11)


def trip_actuator(max_sat: int = 43) -> ActuatorModel:
    return ActuatorModel(force_constant=4.0, current_limit=1.5, max_saturated_ticks=max_sat)


def per_tick_trial(core, ctrl, r, rf, u_ff, trial_index):
    """The trial driven one tick at a time (the served plant's interface), in process."""
    N, F = r.shape[0], ctrl.ticks_per_sample
    blk = core.start(trial_index, capacity=N * F)
    ctrl.start(r, u_ff)
    fault, meas, cur = blk.fault, blk.measured[-1], None
    if fault is None:
        for i in range(N * F):
            if i % F == 0:
                cur = ctrl.sample(i // F, meas)
            blk = core.tick(cur)
            meas = blk.measured[-1]
            if blk.fault is not None:
                fault = blk.fault
                break
    t = core.tape
    return assemble_trial(ctrl, r, rf, u_ff, t.meas[:N * F], t.raw[:N * F], t.applied[:N * F], fault)


TRIAL_KEYS = ("y", "e", "u_ff", "u_fb", "u", "currents", "y_fine", "e_fine", "sensors_fine")


def assert_same_trial(a, b, *, true_too: bool = True):
    keys = TRIAL_KEYS + (("sensors_true_fine", "e_fine_true") if true_too else ())
    for key in keys:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert (a.aborted, a.abort_tick, a.abort_reason, a.abort_kind) == (b.aborted, b.abort_tick, b.abort_reason,
                                                                        b.abort_kind)


CASES = {
    # name: (sensor, actuator, safety, u_ff scale)
    "normal": (NOISY, None, None, 1.0),
    "stroke": (NOISY, None, None, 60.0),
    "overcurrent": (SensorModel(resolution=1e-6), trip_actuator(43), SafetyLimits(stroke=1.0), 400.0),
}


def make_case(paper, name, n_cores=1):
    s, u_ff = paper
    sensor, act, safety, scale = CASES[name]
    cores = [PlantCore(sensor=sensor, actuator=act, safety=safety) for _ in range(n_cores)]
    ctrls = [ControllerBlock(s.feedback.K) for _ in range(n_cores)]
    r, rf = ctrls[0].reference_samples(s.reference, s.n_samples)
    return cores, ctrls, r, rf, u_ff * scale


ZERO_REF = Reference([ZeroTrajectory(), ZeroTrajectory()])
READY = re.compile(r"hil serve: listening on (udp://\S+) \((\w+)\)")



#: How long a wait for an event may take before it counts as a hang, s (generous: a loaded machine).
HANG = 300.0


def wait_for(condition, what: str, *, proc=None, timeout: float = HANG, poll: float = 0.01):
    """Wait until ``condition()`` returns a true value, and return that value.

    Parameters
    ----------
    condition : callable
        ``() -> value``; the event has happened when it is true.
    what : str
        The event, for the error (``"trial_003.npz written"``).
    proc : subprocess.Popen, optional
        A process that must stay alive while waiting (its exit fails the wait at once).
    timeout : float
        Bounds a hang only, s: the test does not depend on how long the event takes.
    poll : float
        The interval between two looks, s.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"waiting for {what}: the process ended first (exit {proc.returncode})")
        if time.monotonic() > deadline:
            raise AssertionError(f"waiting for {what}: no event within {timeout} s (a hang)")
        time.sleep(poll)


def wait_readable(sock, what: str, *, timeout: float = HANG) -> None:
    """Wait until a datagram is queued on ``sock`` (the timeout bounds a hang only)."""
    r, _, _ = select.select([sock], [], [], timeout)
    if not r:
        raise AssertionError(f"waiting for {what}: nothing arrived within {timeout} s (a hang)")

class Served:
    """A running ``hil serve`` subprocess."""

    def __init__(self, proc: subprocess.Popen, address: str, out: Path, err: Path) -> None:
        self.proc, self.address, self.out, self.err = proc, address, out, err

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> tuple[int, dict, str]:
        """Send ``sig``; return (exit code, the JSON statistics on stdout, stderr)."""
        self.proc.send_signal(sig)
        rc = self.proc.wait(timeout)
        return rc, json.loads(self.out.read_text()), self.err.read_text()


@contextmanager
def served(tmp_path: Path, *args: str, startup: float = HANG):
    """Start ``hil serve --port 0 ARGS`` and yield a :class:`Served`; always clean up."""
    out, err = tmp_path / "serve.out", tmp_path / "serve.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "serve", "--port", "0", *args],
                                stdout=fo, stderr=fe)
    try:
        def ready():
            if proc.poll() is not None:
                raise RuntimeError(f"hil serve exited with {proc.returncode}: {err.read_text()}")
            return READY.search(err.read_text())

        m = wait_for(ready, f"the ready line of hil serve {' '.join(args)}", timeout=startup, poll=0.05)
        yield Served(proc, m.group(1), out, err)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
