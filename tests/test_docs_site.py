"""The documentation site's own checks: scripts/check_site.py finds each defect a reader must
never see, and docs/griffe_rst.py turns the docstrings' reST roles and math into Markdown."""

from __future__ import annotations

import importlib.util

import pytest

from support import ROOT


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


check_site = _load("check_site", ROOT / "scripts" / "check_site.py")


def _page(body, title="A page"):
    return f"<html><head><title>{title} - sdff-hil</title></head><body>{body}</body></html>"


@pytest.mark.parametrize("body, what", [
    ("<p>see :class:<code>~hil.X</code></p>", "raw reST role"),
    ("<p>:math:`x^2`</p>", "raw reST role"),
    ("<p>.. math::</p>", "raw reST directive"),
    ("<td><code>Sentinel.UNSET</code></td>", "unrendered default"),
    ("<p><code>bash\n.venv/bin/hil compare a b</code></p>", "broken fence"),
    ("<p>```bash</p>", "code fence marker"),
])
def test_each_defect_is_found(body, what):
    problems = check_site.check_page("p.html", _page(body))
    assert problems and what in problems[0], problems


def test_code_blocks_and_clean_pages_pass():
    body = "<pre><code>```bash\n:class:`x` Sentinel\n```</code></pre><p>A <code>bash</code> word.</p>"
    assert check_site.check_page("p.html", _page(body)) == []
    assert "internal label" in check_site.check_page("p.html", _page("", title="Realism (issue 22)"))[0]


def test_empty_site_is_a_defect(tmp_path):
    assert check_site.check_site(tmp_path) and check_site.main([str(tmp_path)]) == 1


griffe = pytest.importorskip("griffe")
rst = _load("griffe_rst", ROOT / "docs" / "griffe_rst.py")


@pytest.fixture(scope="module")
def sdff_pkg():
    loader = griffe.GriffeLoader(search_paths=[str(ROOT)])
    pkg = loader.load("sdff")
    return pkg, loader.modules_collection


def test_roles_become_cross_references_or_code(sdff_pkg):
    pkg, coll = sdff_pkg
    scope = pkg["registry"]
    out = rst.convert("A :class:`Registry`, a :func:`~sdff.registry.names`, a :class:`numpy.ndarray`.", scope, coll)
    assert "[`Registry`][sdff.registry.Registry]" in out
    assert "[`names`][sdff.registry.names]" in out
    assert "`numpy.ndarray`" in out and "][numpy" not in out
    assert ":class:" not in out and ":func:" not in out


def test_math_becomes_arithmatex(sdff_pkg):
    pkg, coll = sdff_pkg
    text = "Inline :math:`x_r[i]`.\n\n.. math::\n    F(\\theta) = \\Theta_p\n\nAfter. Usage::\n\n    code\n"
    out = rst.convert(text, pkg, coll)
    assert "\\(x_r[i]\\)" in out
    assert "$$\nF(\\theta) = \\Theta_p\n$$" in out
    assert "Usage:\n" in out and "::" not in out
