"""Fixtures of the FMI tests: the beam's FMU, and a foreign FMU built by pythonfmu's own command line."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

#: A plant this project did not write: two integrators, pos_i(t + h) = pos_i(t) + gain F_i h.
TOY_SCRIPT = '''
import ctypes as _ctypes

# pythonfmu 0.7.0 releases one reference to this namespace per fmi2Instantiate that it does not own
# (see hil/fmi/build.py): balance it, or the second instantiation in one process crashes.
_ctypes.pythonapi.Py_IncRef(_ctypes.py_object(globals()))

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real  # noqa: E402


class ToyStage(Fmi2Slave):
    """Two decoupled integrators: pos_i(t + h) = pos_i(t) + gain F_i h; NaN from nan_after on."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.F_left = self.F_right = 0.0
        self.pos_left = self.pos_right = 0.0
        self.gain = 0.5
        self.nan_after = -1.0
        for name in ("F_left", "F_right"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("pos_left", "pos_right"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("gain", "nan_after"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        self.pos_left = self.pos_left + self.gain * self.F_left * step_size
        self.pos_right = self.pos_right + self.gain * self.F_right * step_size
        if self.nan_after >= 0 and current_time + step_size >= self.nan_after:
            self.pos_left = float("nan")
        return True
'''

TOY_MACHINE = '''
name = "toy_stage"
description = "two decoupled integrators (a test FMU)"
mjcf = "none.xml"        # no MuJoCo model: the physics is the FMU's
tick_hz = 1024
control_hz = 128
stroke = 0.01
current_limit = 2.0

[[actuators]]
name = "u1"
mjcf = "a1"
force_constant = 1.0

[[actuators]]
name = "u2"
mjcf = "a2"
force_constant = 1.0

[[sensors]]
name = "x1"
mjcf = "x1"

[[sensors]]
name = "x2"
mjcf = "x2"

[decoupling]
inputs = [{ name = "F1", unit = "N" }, { name = "F2", unit = "N" }]
axes = [{ name = "q1", unit = "m" }, { name = "q2", unit = "m" }]
actuators = ["u1", "u2"]
sensors = ["x1", "x2"]
T_u = [[1.0, 0.0], [0.0, 1.0]]
T_y = [[1.0, 0.0], [0.0, 1.0]]

[fmi]
variables = { u1 = "F_left", u2 = "F_right", x1 = "pos_left", x2 = "pos_right" }
'''


@pytest.fixture(scope="session")
def beam_fmu(tmp_path_factory):
    """The flexible beam exported as an FMU (ideal profile)."""
    from hil.fmi.build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu") / "beam.fmu")


@pytest.fixture(scope="session")
def toy_fmu(tmp_path_factory):
    """A foreign FMU (pythonfmu's ``build`` command, no hil inside) with its machine.toml next to it."""
    d = tmp_path_factory.mktemp("toy")
    script = d / "toystage.py"
    script.write_text(textwrap.dedent(TOY_SCRIPT))
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(d / "out")],
                   check=True, capture_output=True, cwd=d)
    fmu = d / "out" / "ToyStage.fmu"
    (d / "out" / "machine.toml").write_text(TOY_MACHINE)
    return fmu
