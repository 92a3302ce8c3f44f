"""pythonfmu's wrapper releases its static interpreter state twice at exit; the FMU empties it first.

The defect (PythonFMU issues 228, 229) shows under valgrind as "Invalid read ... in
finalizePythonInterpreter" at exit, and as a rare glibc abort ("corrupted double-linked list")
of a Python host after its output; ``scripts/valgrind_fmu_exit.py`` reproduces it with and
without the release. These tests check the release is made where it must be: by the FMU's own
``terminate`` (any Python host, FMPy included) and by :class:`hil.fmi.port.FmiPort` before it
unloads the binary.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys

import pytest

from hil.fmi import wrapper_exit as W

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the ELF destructor order")

CHILD = r"""
import ctypes, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
import hil.fmi.wrapper_exit as W

calls = []
real = W.release_static_state
W.release_static_state = lambda lib: calls.append(str(lib)) or real(lib)
import hil.fmi.slave as S
S.release_static_state = W.release_static_state

md = read_model_description(sys.argv[1])
d = extract(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(0.0, 1 / 1024)
assert not calls, calls
fmu.terminate()
print("released by terminate:", len(calls), os.path.basename(calls[0]) if calls else "-")
assert W.release_static_state(fmu.dll) is True  # a second release is harmless
fmu.freeInstance()
print("ok")
"""


def test_the_fmus_terminate_releases_the_wrappers_static_state_in_a_python_host(beam_fmu, tmp_path):
    out = subprocess.run([sys.executable, "-c", CHILD, str(beam_fmu)], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "released by terminate: 1 flexible_beam.so" in out.stdout, out.stdout
    assert out.stdout.strip().endswith("ok")


def test_the_port_releases_it_before_unloading_the_binary(beam_fmu, monkeypatch):
    import hil.fmi.port as P

    seen = []
    real = W.release_static_state
    monkeypatch.setattr(P, "release_static_state", lambda lib: seen.append(lib) or real(lib))
    port = P.FmiPort(str(beam_fmu))
    try:
        dll = port._fmu.dll
    finally:
        port.close()
    assert seen == [dll]


def test_nothing_is_released_outside_a_python_host_or_for_a_library_that_is_not_loaded(tmp_path, monkeypatch):
    assert W.release_static_state(tmp_path / "absent.so") is False  # never loads a library
    libm = ctypes.CDLL("libm.so.6")
    assert W.release_static_state(libm) is False  # no such symbol: not pythonfmu's wrapper
    monkeypatch.setattr(sys, "orig_argv", [])  # an interpreter a native host started
    assert W.python_is_the_host() is False
    assert W.release_static_state(libm) is False
    assert W.binaries_of(tmp_path / "resources") == []
