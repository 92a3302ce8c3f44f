"""Every python block of the pages below runs, in order, in one namespace, in an empty folder.

A block that must not run (it needs a display, a second machine, a package from the network)
is preceded by an HTML comment ``<!-- not run: REASON -->`` with its reason; the test checks
that each such comment gives one. Each page runs in a subprocess of its own (a page may
register a plug-in), with ``examples/`` linked into its folder so that the pages' relative
paths (``examples/machines/my_stage``) work as they do from a checkout.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ("docs/tutorials/python.md", "docs/guide/controller.md", "docs/guide/plugins.md", "docs/guide/gym.md",
         "docs/guide/examples.md")
BLOCK = re.compile(r"(?:<!--\s*not run:(?P<reason>[^>]*)-->\s*\n)?```python\n(?P<code>.*?)```", re.S)

RUNNER = r"""
import re, sys, traceback
text = open(sys.argv[1]).read()
blocks = [(m.group("reason"), m.group("code")) for m in re.compile(sys.argv[2], re.S).finditer(text)]
ns = {"__name__": "__doc_page__"}
for i, (reason, code) in enumerate(blocks):
    if reason is not None:
        continue
    try:
        exec(compile(code, f"{sys.argv[1]} block {i + 1}", "exec"), ns)
    except Exception:
        traceback.print_exc()
        print(f"FAILED: block {i + 1} of {sys.argv[1]}:\n{code}", file=sys.stderr)
        sys.exit(1)
print(f"ran {sum(r is None for r, _ in blocks)} of {len(blocks)} blocks")
"""


def blocks(page: str) -> list[tuple[str | None, str]]:
    return [(m.group("reason"), m.group("code")) for m in BLOCK.finditer((ROOT / page).read_text())]


@pytest.mark.parametrize("page", PAGES)
def test_every_not_run_block_says_why(page):
    found = blocks(page)
    assert found, f"{page} has no python block"
    for reason, code in found:
        assert reason is None or reason.strip(), f"{page}: a block is marked not run without a reason:\n{code}"


@pytest.mark.parametrize("page", PAGES)
def test_the_python_blocks_of_the_page_run(page, tmp_path):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    env = dict(os.environ, MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, "-c", RUNNER, str(ROOT / page), BLOCK.pattern], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]
    n_run = sum(r is None for r, _ in blocks(page))
    assert f"ran {n_run} of" in res.stdout
