"""Docstrings, checked (as python-control's ``control/tests/docstrings_test.py`` does).

* every module, public function, public class and public method or property of ``sdff``
  has a docstring (a method may take it from the class it overrides, or from the
  ``Protocol`` of its package that documents a method of that name);
* in ``sdff`` and ``hil``, numpydoc section titles are underlined with dashes of their
  length, and every name a ``Parameters`` section documents is a parameter of the
  function (of ``__init__`` for a class): a renamed or removed argument cannot leave
  its description behind.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any, Iterator

import pytest

from support import ROOT

SECTIONS = ("Parameters", "Other Parameters", "Returns", "Yields", "Raises", "Warns", "Warnings",
            "Attributes", "Methods", "See Also", "Notes", "References", "Examples")
PARAMETER_SECTIONS = ("Parameters", "Other Parameters")
#: Public methods of sdff still without a docstring (this list only shrinks).
UNDOCUMENTED_TODO: set[str] = set()


def _module_names(pkg: str) -> list[str]:
    out = []
    for path in sorted((ROOT / pkg).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        out.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out


def _own_members(mod: Any) -> Iterator[tuple[str, Any]]:
    """Public functions and classes defined in ``mod`` (not imported into it)."""
    for name, obj in sorted(vars(mod).items()):
        if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield name, obj


def _methods(cls: type) -> Iterator[tuple[str, Any]]:
    """Public methods and properties defined in ``cls`` itself."""
    for name, attr in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(attr, (staticmethod, classmethod)):
            attr = attr.__func__
        if inspect.isfunction(attr) or isinstance(attr, property):
            yield name, attr


def _protocol_methods(mods: list[Any]) -> set[str]:
    """Names of the documented methods of every ``Protocol`` class in ``mods``."""
    out = set()
    for mod in mods:
        for _, cls in _own_members(mod):
            if inspect.isclass(cls) and getattr(cls, "_is_protocol", False):
                out |= {n for n, m in _methods(cls) if inspect.getdoc(m)}
    return out


def _sections(doc: str) -> list[tuple[str, list[str]]]:
    """(title, body lines) of each numpydoc section of a cleaned docstring."""
    lines = doc.splitlines()
    heads = [i for i in range(len(lines) - 1)
             if lines[i].strip() in SECTIONS and set(lines[i + 1].strip()) == {"-"}]
    out = []
    for k, i in enumerate(heads):
        end = heads[k + 1] if k + 1 < len(heads) else len(lines)
        out.append((lines[i].strip(), lines[i + 2:end]))
    return out


def _documented_parameters(doc: str) -> list[str]:
    """Names in the ``Parameters`` sections: the unindented ``name : type`` (or ``a, b``) lines."""
    names = []
    for title, body in _sections(doc):
        if title in PARAMETER_SECTIONS:
            for line in body:
                if line.strip() and not line.startswith((" ", "\t")):
                    head = line.split(" : ")[0]
                    names += [n.strip().lstrip("*") for n in head.split(",") if n.strip()]
    return names


def _underline_errors(doc: str) -> list[str]:
    lines = doc.splitlines()
    return [f"{lines[i].strip()!r} underlined with {len(lines[i + 1].strip())} dashes"
            for i in range(len(lines) - 1)
            if lines[i].strip() in SECTIONS and set(lines[i + 1].strip()) == {"-"}
            and len(lines[i + 1].strip()) != len(lines[i].strip())]


def _parameters(obj: Any) -> set[str] | None:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return None
    return set(sig.parameters)


def _documented_objects(pkg: str) -> Iterator[tuple[str, Any]]:
    for modname in _module_names(pkg):
        mod = importlib.import_module(modname)
        for name, obj in _own_members(mod):
            yield f"{modname}.{name}", obj
            if inspect.isclass(obj):
                for mname, m in _methods(obj):
                    if inspect.isfunction(m):
                        yield f"{modname}.{name}.{mname}", m


def test_every_public_name_of_sdff_has_a_docstring():
    mods = [importlib.import_module(m) for m in _module_names("sdff")]
    protocol = _protocol_methods(mods)
    missing = [m.__name__ for m in mods if not inspect.getdoc(m)]
    for mod in mods:
        for name, obj in _own_members(mod):
            if not inspect.getdoc(obj):
                missing.append(f"{mod.__name__}.{name}")
            if inspect.isclass(obj):
                for mname, m in _methods(obj):
                    key = f"{mod.__name__}.{name}.{mname}"
                    inherited = inspect.getdoc(getattr(obj, mname)) if not isinstance(m, property) else None
                    if not (inspect.getdoc(m) or inherited or mname in protocol):
                        missing.append(key)
    new = sorted(set(missing) - UNDOCUMENTED_TODO)
    assert not new, f"public names without a docstring: {new}"
    fixed = sorted(UNDOCUMENTED_TODO - set(missing))
    assert not fixed, f"remove these from UNDOCUMENTED_TODO, they have a docstring now: {fixed}"


@pytest.mark.parametrize("pkg", ["sdff", "hil"])
def test_numpydoc_sections_are_well_formed(pkg):
    bad = {}
    for key, obj in _documented_objects(pkg):
        doc = inspect.getdoc(obj) if obj.__doc__ else None
        if doc and _underline_errors(doc):
            bad[key] = _underline_errors(doc)
    assert bad == {}


@pytest.mark.parametrize("pkg", ["sdff", "hil"])
def test_documented_parameters_exist(pkg):
    stale = {}
    for key, obj in _documented_objects(pkg):
        if not obj.__doc__:
            continue
        documented = _documented_parameters(inspect.cleandoc(obj.__doc__))
        params = _parameters(obj) if documented else None
        if params is None:
            continue
        extra = [n for n in documented if n not in params]
        if extra:
            stale[key] = extra
    assert stale == {}, f"documented parameters the signature does not have: {stale}"


def test_the_parameter_reader_reads_numpydoc():
    """The checks above can fail: a stale name and a short underline are found."""
    doc = inspect.cleandoc("""Summary.

        Parameters
        ----------
        a, b : float
            Two.
        *args : int
        c : int, optional
            Gone.

        Returns
        ------
        int
        """)
    assert _documented_parameters(doc) == ["a", "b", "args", "c"]
    assert _underline_errors(doc) == ["'Returns' underlined with 6 dashes"]

    def f(a: float, b: float, *args: int) -> int:
        return 0

    assert [n for n in _documented_parameters(doc) if n not in _parameters(f)] == ["c"]
