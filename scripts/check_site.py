"""Check a built documentation site for what a reader must never see.

Run by ``scripts/test`` on the site ``mkdocs build --strict`` has just built::

    python scripts/check_site.py SITE_DIR

Fails (exit 1, one line per defect: page and what) on

* a raw reST role (``:class:`...```, ``:math:`...``` and the like) or directive (``.. math::``)
  left in the text: the API reference renders them (docs/griffe_rst.py);
* an unrendered default (click's ``Sentinel.UNSET``) in the CLI reference;
* a broken code fence: a fence marker (three backticks or tildes) in the text, or an inline
  code span that starts with a language name and a line break (a fence Markdown did not see,
  e.g. inside a list item);
* an internal label in a page title (``(issue 22)``).
"""

from __future__ import annotations

import html
import re
import sys
from pathlib import Path

_ROLE = re.compile(r":(?:math|class|func|meth|mod|data|attr|obj|exc|const|ref|doc):(?=\s*\S)")
_DIRECTIVE = re.compile(r"(?:^|\s)\.\. [a-z]+::")
_LANGS = r"(?:bash|console|sh|shell|python|py|pycon|toml|text|json|yaml|ini)"


def _text_outside_pre(page: str) -> str:
    page = re.sub(r"<script\b.*?</script>", " ", page, flags=re.S)
    page = re.sub(r"<pre\b.*?</pre>", " ", page, flags=re.S)
    return page


def check_page(name: str, page: str) -> list[str]:
    """The defects of one HTML page, each as ``"NAME: what"``."""
    problems = []
    body = _text_outside_pre(page)
    text = html.unescape(re.sub(r"<[^>]+>", " ", body))
    for m in _ROLE.finditer(text):
        problems.append(f"{name}: raw reST role {text[m.start():m.start() + 40]!r}")
    if _DIRECTIVE.search(text):
        problems.append(f"{name}: raw reST directive {_DIRECTIVE.search(text).group(0).strip()!r}")
    if "Sentinel" in text:
        problems.append(f"{name}: an unrendered default ('Sentinel...') is shown")
    if "```" in text or "~~~" in text:
        problems.append(f"{name}: a code fence marker is shown as text (a fence Markdown did not parse)")
    for m in re.finditer(r"<code>" + _LANGS + r"\s*\n", body):
        problems.append(f"{name}: an inline code span starts with {m.group(0)[6:].strip()!r} and a line break "
                        f"(a broken fence)")
    title = re.search(r"<title>(.*?)</title>", page, flags=re.S)
    if title and re.search(r"\(issue \d+\)", title.group(1)):
        problems.append(f"{name}: the title carries an internal label: {html.unescape(title.group(1)).strip()!r}")
    return problems


def check_site(site: Path) -> list[str]:
    """The defects of every page under ``site``."""
    pages = sorted(site.rglob("*.html"))
    if not pages:
        return [f"{site}: no HTML pages (build the site first)"]
    out: list[str] = []
    for p in pages:
        out += check_page(str(p.relative_to(site)), p.read_text(errors="replace"))
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python scripts/check_site.py SITE_DIR", file=sys.stderr)
        return 2
    problems = check_site(Path(argv[0]))
    for line in problems:
        print(line, file=sys.stderr)
    if problems:
        print(f"check_site: {len(problems)} defect(s) in the built site", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
