"""A Griffe extension for the API reference: the docstrings' reST roles and math as Markdown.

The docstrings are numpydoc with reST inline roles (``:class:`~pkg.Name```, ``:func:``,
``:meth:``, ``:mod:``, ``:data:``, ``:attr:``) and math (``:math:`x``` and ``.. math::``
blocks), which mkdocstrings would show raw. Once a whole package is loaded, this extension
rewrites every docstring:

* a role whose target resolves to an object of the reference becomes a cross-reference
  ``[`Name`][pkg.mod.Name]`` (mkdocs-autorefs); a target outside the reference (numpy,
  python-control, a private name) becomes plain code;
* ``:math:`x``` becomes ``\\(x\\)`` and a ``.. math::`` block a ``$$ ... $$`` display, which
  ``pymdownx.arithmatex`` hands to MathJax;
* a reST literal-block marker (a paragraph ending in ``::``) becomes a colon.

The source docstrings stay reST/numpydoc (what ``help()`` and IDEs show); only the built
site changes.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(class|func|meth|mod|data|attr|obj|exc|const):`(~?)([^`]+)`")
_MATH = re.compile(r":math:`([^`]+)`")
_SKIP_TOP = ("hil.cli", "sdff.cli", "hil.models")


def _documented(obj: Any) -> bool:
    """Whether ``obj`` is rendered in the reference (so that an anchor exists for it)."""
    try:
        path = obj.path
    except Exception:
        return False
    if any(part.startswith("_") for part in path.split(".")) or path.startswith(_SKIP_TOP):
        return False
    node = obj
    while node is not None:
        if not node.is_module and not node.docstring:
            return False
        node = node.parent
    return True


def _target(name: str, scope: Any, collection: Any) -> Any | None:
    """The object ``name`` names, seen from ``scope`` (absolute first, then outwards)."""
    name = name.lstrip(".").strip()
    if name.endswith("()"):
        name = name[:-2]
    candidates = [name]
    node = scope
    while node is not None:
        candidates.append(f"{node.path}.{name}")
        node = node.parent
    for cand in candidates:
        try:
            obj = collection.get_member(cand) if hasattr(collection, "get_member") else collection[cand]
        except Exception:
            try:
                obj = collection[cand]
            except Exception:
                continue
        try:
            while obj.is_alias:
                obj = obj.final_target
        except Exception:
            continue
        return obj
    return None


def _math_blocks(text: str) -> str:
    """``.. math::`` directives (same-line or indented body) -> ``$$`` display blocks."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = re.match(r"^(\s*)\.\. math::\s*(.*)$", lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        indent, rest = m.group(1), m.group(2)
        body = [rest] if rest else []
        i += 1
        while i < len(lines) and (not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) > len(indent)):
            if lines[i].strip() or body:
                body.append(lines[i].strip())
            i += 1
        while body and not body[-1]:
            body.pop()
        out += [f"{indent}$$", *[f"{indent}{b}" for b in body], f"{indent}$$", ""]
    return "\n".join(out)


def convert(text: str, scope: Any, collection: Any) -> str:
    """Rewrite one docstring's reST roles and math as Markdown (see the module docstring)."""
    text = _math_blocks(text)
    text = _MATH.sub(lambda m: "\\(" + m.group(1) + "\\)", text)

    def role(m: re.Match[str]) -> str:
        tilde, name = m.group(2), m.group(3)
        shown = name.lstrip(".").split(".")[-1] if tilde else name.lstrip(".")
        obj = _target(name, scope, collection)
        if obj is not None and _documented(obj):
            return f"[`{shown}`][{obj.path}]"
        return f"`{shown}`"

    text = _ROLE.sub(role, text)
    text = re.sub(r"(\S)::[ \t]*$", r"\1:", text, flags=re.M)
    text = re.sub(r"^(\s*)::[ \t]*$", r"\1", text, flags=re.M)
    return text


def _walk(obj: Any):
    yield obj
    for member in list(obj.members.values()):
        if member.is_alias:
            continue
        yield from _walk(member)


class RstToMarkdown(griffe.Extension):
    """Rewrite the reST roles and math of every docstring of a loaded package (see the module)."""

    def on_package(self, *, pkg: Any, loader: Any, **kwargs: Any) -> None:
        collection = loader.modules_collection
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj, collection)
