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


#: Modules that still name the beam's axes (this list only shrinks).
AXIS_NAMES_TODO: tuple[str, ...] = ()
AXIS_LITERALS = re.compile(r"""["'](rz|yaw)["']|\(\s*["']y["']\s*,\s*["']rz["']\s*\)""")


def test_hil_names_no_axis_of_any_machine():
    """Axis names come from the machine description (``decoupling.axes`` of machine.toml), never a literal."""
    assert _hits(AXIS_LITERALS, AXIS_NAMES_TODO) == []


#: Modules that still write one machine's rate; this list only shrinks.
RATES_TODO: tuple[str, ...] = ()
RATE_LITERALS = re.compile(r"\b1(\.0)?\s*/\s*(128|1024|4096)(\.0)?\b(?!\s*s\b)|=\s*CONTROL_TS\b"
                           r"|\bTs: float = [0-9]|\btick: float = [0-9]")


def test_hil_names_no_rate_of_any_machine():
    """Ticks and control periods come from the machine (``tick_hz`` / ``control_hz`` of machine.toml): no
    literal 1/128 or 1/1024 in code, and no default argument set to the paper's control period (prose that
    describes the paper's beam, "1/128 s", is allowed)."""
    assert _hits(RATE_LITERALS, RATES_TODO) == []


def _library_machines() -> dict[str, tuple[tuple[str, ...], tuple[float, ...]]]:
    """Per machine of the library (``hil/models/*/machine.toml``): its axis names and its rates in Hz."""
    import tomllib

    out = {}
    for toml in sorted((ROOT / "hil" / "models").glob("*/machine.toml")):
        doc = tomllib.loads(toml.read_text())
        out[doc["name"]] = (tuple(a["name"] for a in doc["decoupling"]["axes"]),
                            (float(doc["tick_hz"]), float(doc["control_hz"])))
    return out


#: Axis names that are also the paper's signal names (y: the output, x: a coordinate): a lone literal
#: of them is a signal, not an axis; as a machine's axis list or a metric's key they are caught.
SIGNAL_NAMES = {"x", "y"}
#: The per-axis tables of a trial record (``trial["rms_ek"]["y"]`` names an axis).
PER_AXIS_KEYS = {"rms_ek", "rms_et", "rms_et_true"}
#: Strings that state a source of the paper's beam (the realism ranges' sources, docs/realism.md's table).
RATE_PROSE_OK = ("hil/plant/effects.py",)


def _docstrings(tree: ast.AST) -> set[int]:
    return {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and n.body
            and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)
            and isinstance(n.body[0].value.value, str)}


def _str(node: ast.AST) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _machine_literals(tree: ast.AST, rel: str, machines: dict) -> list[str]:
    """The literals of ``tree`` that name a library machine's axis or rate (the test below)."""
    axes = {a for ax, _ in machines.values() for a in ax}
    rates = sorted({r for _, rs in machines.values() for r in rs})
    rate_text = re.compile(r"(?<![\d.])(%s)(\.0)?\s*Hz\b" % "|".join(f"{r:g}" for r in rates))
    docs, hits = _docstrings(tree), []
    for n in ast.walk(tree):
        text = _str(n)
        if text is not None and id(n) not in docs:
            if text in axes - SIGNAL_NAMES:
                hits.append(f"{rel}:{n.lineno}: axis name {text!r}")
            if rel not in RATE_PROSE_OK and rate_text.search(text):
                hits.append(f"{rel}:{n.lineno}: a machine's rate in {text[:60]!r}")
        if isinstance(n, (ast.Tuple, ast.List, ast.Set)):
            names = {_str(e) for e in n.elts}
            hits += [f"{rel}:{n.lineno}: the axes of {m} {ax}" for m, (ax, _) in machines.items()
                     if len(ax) > 1 and set(ax) <= names]
        if isinstance(n, ast.Subscript) and _str(n.slice) in axes and isinstance(n.value, ast.Subscript) \
                and _str(n.value.slice) in PER_AXIS_KEYS:
            hits.append(f"{rel}:{n.lineno}: axis {_str(n.slice)!r} of {_str(n.value.slice)!r}")
        if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Div) and isinstance(n.right, ast.Constant) \
                and isinstance(n.left, ast.Constant) and n.left.value == 1 and n.right.value in rates:
            hits.append(f"{rel}:{n.lineno}: the period 1/{n.right.value}")
        if isinstance(n, ast.Constant) and isinstance(n.value, float) and any(n.value == 1.0 / r for r in rates):
            hits.append(f"{rel}:{n.lineno}: the period {n.value!r}")
    return hits


def test_hil_writes_no_axis_name_or_rate_of_any_library_machine():
    """Read from every library machine's machine.toml: no code of hil/ outside hil/models/ names one of their
    axes (a lone "rz" or "yaw", a tuple of a machine's axes, ``rms_ek["y"]``) or rates (``1 / 2000``, 0.0078125,
    "1024 Hz" in a string that is not a docstring)."""
    machines = _library_machines()
    assert {"flexible_beam", "h_gantry"} <= set(machines)
    hits = []
    for path in sorted((ROOT / "hil").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if not rel.startswith("hil/models/"):
            hits += _machine_literals(ast.parse(path.read_text()), rel, machines)
    assert hits == []


@pytest.mark.parametrize("code, what", [
    ('AXES = ("y", "rz")', "the axes of flexible_beam"), ('AXES = ["yaw", "y"]', "the axes of h_gantry"), ('k = "yaw"', "axis name 'yaw'"),
    ('v = t["rms_ek"]["y"]', "axis 'y' of 'rms_ek'"), ("Ts = 1 / 2000", "the period 1/2000"),
    ("tick = 0.0009765625", "the period 0.0009765625"), ('label = f"e[k], 128 Hz"', "a machine's rate"),
])
def test_the_literal_check_catches_each_kind(code, what):
    hits = _machine_literals(ast.parse(code), "hil/x.py", _library_machines())
    assert any(what in h for h in hits), hits
    assert _machine_literals(ast.parse('"""At 1024 Hz (the beam tick): "rz"."""\nsig = ("r", "y", "e")'),
                             "hil/x.py", _library_machines()) == []
