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
LONG_OK = {("hil/model/beam.py", "generate_mjcf")}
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
    mods = sorted(p.name for p in (ROOT / "hil").glob("*.py"))
    assert mods == ["__init__.py"]


#: Code that may name the beam's channel counts: its own parameters and MJCF generator, its linear model
#: (the UDP wire format's rows are the served machine's, hil.net.protocol.Layout).
BEAM_FOLDER = ("hil/model/beam.py", "hil/linear/euler_bernoulli.py", "hil/models/flexible_beam/")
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
