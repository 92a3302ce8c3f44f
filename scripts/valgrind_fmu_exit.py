#!/usr/bin/env python
"""pythonfmu's exit-time double release, under valgrind: with and without the release (report).

Exports the smallest library machine as an FMU, then runs a minimal FMPy session on it (load,
one step, terminate, free) under ``valgrind --tool=memcheck`` twice: as it ships (the FMU's
``terminate`` empties the wrapper's static state, :mod:`hil.fmi.wrapper_exit`), and with that
release disabled. Prints, per run, valgrind's invalid reads inside ``finalizePythonInterpreter``
(the wrapper's library destructor, PythonFMU issues 228 and 229) and the other invalid reads
(the dynamic loader's ``strncmp``, which valgrind reports for every Python program here).

    .venv/bin/python scripts/valgrind_fmu_exit.py [--machine mass_damper_spring]

Needs valgrind (apt: valgrind); each run takes a minute or two under memcheck. Nothing is asserted:
``tests/hil/fmi/test_wrapper_exit.py`` checks the release is made.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
if sys.argv[2] == "off":
    import hil.fmi.slave as S
    S.release_static_state = lambda lib: False
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier=md.coSimulation.modelIdentifier)
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.doStep(0.0, md.defaultExperiment.stepSize and float(md.defaultExperiment.stepSize) or 1e-3)
fmu.terminate()
fmu.freeInstance()
print("session done")
"""


def count(log: str) -> tuple[int, int]:
    """(invalid accesses in finalizePythonInterpreter, other invalid accesses) of a memcheck log."""
    blocks = re.split(r"(?m)^==\d+== (?=Invalid )", log)[1:]
    inside = sum(1 for b in blocks if "finalizePythonInterpreter" in b.split("Address", 1)[0])
    return inside, len(blocks) - inside


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machine", default="mass_damper_spring")
    a = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("scripts/valgrind_fmu_exit.py needs valgrind (apt-get install valgrind)", file=sys.stderr)
        return 2
    from hil.fmi.build import build_fmu
    from hil.model.machine import load_machine

    with tempfile.TemporaryDirectory() as tmp:
        fmu = build_fmu(Path(tmp) / "m.fmu", machine=load_machine(a.machine))
        for mode in ("on", "off"):
            out = subprocess.run(["valgrind", "--error-limit=no", sys.executable, "-c", CHILD, str(fmu), mode],
                                 capture_output=True, text=True, cwd=tmp, env={**os.environ, "MPLBACKEND": "Agg"})
            inside, other = count(out.stderr)
            print(f"release {mode:3s}: exit {out.returncode}, invalid accesses in finalizePythonInterpreter {inside}, "
                  f"elsewhere {other}, {'session done' if 'session done' in out.stdout else 'no session'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
