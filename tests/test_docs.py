"""The README stays a front page: short, and every relative link it has points at a file."""

from __future__ import annotations

import re

from support import ROOT


def test_readme_links_resolve_and_it_stays_short():
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [u for u in links if not re.match(r"[a-z]+://", u)]
    assert local, "the README links to the docs"
    missing = [u for u in local if not (ROOT / u).exists()]
    assert not missing, f"README links to missing files: {missing}"
    assert len(text) < 8000, f"the README is a front page (what, two commands, a tour, links); {len(text)} chars"


def test_every_docs_page_has_one_title():
    for page in sorted((ROOT / "docs").rglob("*.md")):
        if "generated" in page.relative_to(ROOT / "docs").parts or page.name == "SUMMARY.md":
            continue  # fragments included by pages (scripts/_docgen.py), not pages
        lines = page.read_text().splitlines()
        assert lines and lines[0].startswith("# "), f"{page} must start with a '# ' title"
