"""The architecture, checked: layers, names, function sizes, where click, MuJoCo and Rerun live."""

from __future__ import annotations

import ast
import re
from collections import Counter
from pathlib import Path

import pytest

from support import ROOT

PACKAGES = ("hil", "sdff")
#: The only functions allowed above the size limit (the MJCF generator writes one long document).
LONG_OK = {("hil/models/flexible_beam/beam_mjcf.py", "generate_mjcf")}
#: Functions still above the limit, each to be split (this list only shrinks).
LONG_TODO: set[tuple[str, str]] = set()
MAX_LINES = 80


def _modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _functions():
    for path in _modules():
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield rel, node.name, node.end_lineno - node.lineno + 1


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module.split(".")[0])
    return out


def test_no_function_is_longer_than_the_limit():
    long = {(f, n): k for f, n, k in _functions() if k > MAX_LINES}
    new = {key: k for key, k in long.items() if key not in LONG_OK | LONG_TODO}
    assert not new, f"functions above {MAX_LINES} lines: {new}"
    fixed = LONG_TODO - set(long)
    assert not fixed, f"remove these from LONG_TODO, they are short now: {sorted(fixed)}"


def test_no_two_modules_share_a_name():
    names = Counter(p.name for p in _modules() if p.name not in ("__init__.py", "__main__.py"))
    assert [n for n, c in names.items() if c > 1] == []


@pytest.mark.parametrize("lib, allowed", [
    ("click", ("hil/cli/", "sdff/cli/")),
    ("mujoco", ("hil/",)),
    ("rerun", ("hil/sinks/rerun.py",)),
])
def test_libraries_live_in_their_layer(lib, allowed):
    users = [p.relative_to(ROOT).as_posix() for p in _modules() if lib in _imports(p)]
    assert [u for u in users if not u.startswith(allowed)] == []


def test_sdff_never_imports_hil():
    assert [p.name for p in (ROOT / "sdff").rglob("*.py") if "hil" in _imports(p)] == []


def test_hil_has_only_packages_at_its_top_level():
    """Packages, and the one module of the stable surface (hil/api.py, re-exported by hil/__init__.py)."""
    mods = sorted(p.name for p in (ROOT / "hil").glob("*.py"))
    assert mods == ["__init__.py", "api.py"]


#: Code that may name the beam's channel counts: its own parameters and MJCF generator, its linear model
#: (the UDP wire format's rows are the served machine's, hil.net.protocol.Layout).
BEAM_FOLDER = ("hil/models/flexible_beam/",)
COUNT_LITERALS = re.compile(r"n_actuators\s*[=!]=?\s*3\b|n_sensors\s*[=!]=?\s*5\b|range\(5\)|\(5,\)|, 5\)\)"
                            r"|np\.full\(\([^)]*, 5\)|\[0(\.0)?, 0(\.0)?, 0(\.0)?\]|WIRE_SENSORS: int = 5")


def test_no_literal_channel_counts_outside_the_beams_own_code():
    """Channel counts come from the machine description: no 3 actuators / 5 sensors written elsewhere."""
    hits = []
    for path in sorted((ROOT / "hil").rglob("*.py")):  # sdff knows no machine
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith(BEAM_FOLDER):
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if COUNT_LITERALS.search(line):
                hits.append(f"{rel}:{k}: {line.strip()}")
    assert hits == []


def _hits(pattern: re.Pattern, allowed: tuple[str, ...]) -> list[str]:
    """Lines of hil/ matching ``pattern`` outside the machine folders (a machine's own code names its
    axes, rates and parameters) and the files of ``allowed``."""
    out = []
    for path in sorted((ROOT / "hil").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("hil/models/") or rel in allowed:
            continue
        out += [f"{rel}:{k}: {line.strip()}" for k, line in enumerate(path.read_text().splitlines(), 1)
                if pattern.search(line)]
    return out


#: Beam-only code outside the beam's folder, still to move or to generalise (this list only shrinks).
BEAM_PARAMETERS_TODO: tuple[str, ...] = ()


def test_the_beams_parameters_live_in_its_machine_folder():
    """No BeamParameters outside hil/models/flexible_beam/ (the public re-export of ``hil`` aside): the rest
    of hil/ reads the beam through its machine description like any machine."""
    hits = _hits(re.compile(r"\bBeamParameters\b"), BEAM_PARAMETERS_TODO + ("hil/__init__.py",))
    assert hits == []


#: Modules that still name the beam's axes (the run records, figures, sweep outputs and the CLI's tables:
#: issue 29's typed run records, another branch); this list only shrinks.
AXIS_NAMES_TODO = ("hil/campaign/figures.py", "hil/sweep/worker.py", "hil/sweep/findings.py", "hil/sweep/table.py",
                   "hil/cli/main.py", "hil/cli/trial_progress.py", "hil/cli/checks.py")
AXIS_LITERALS = re.compile(r"""["'](rz|yaw)["']|\(\s*["']y["']\s*,\s*["']rz["']\s*\)""")


def test_hil_names_no_axis_of_any_machine():
    """Axis names come from the machine description (``decoupling.axes`` of machine.toml), never a literal."""
    assert _hits(AXIS_LITERALS, AXIS_NAMES_TODO) == []


#: Modules that still write one machine's rate (the served plant's options, the sweep's cache warm-up and
#: figure units, the beam's validation); this list only shrinks.
RATES_TODO = ("hil/cli/main.py", "hil/sweep/worker.py")
RATE_LITERALS = re.compile(r"\b1(\.0)?\s*/\s*(128|1024|4096)(\.0)?\b(?!\s*s\b)|=\s*CONTROL_TS\b"
                           r"|\bTs: float = [0-9]|\btick: float = [0-9]")


def test_hil_names_no_rate_of_any_machine():
    """Ticks and control periods come from the machine (``tick_hz`` / ``control_hz`` of machine.toml): no
    literal 1/128 or 1/1024 in code, and no default argument set to the paper's control period (prose that
    describes the paper's beam, "1/128 s", is allowed)."""
    assert _hits(RATE_LITERALS, RATES_TODO) == []
