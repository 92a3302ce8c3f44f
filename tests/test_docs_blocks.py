"""Every shell and Python block of the docs runs: the pages cannot drift from the code.

Each page's ``bash`` and ``python`` blocks run in order in one scratch folder (so a later block
sees the run folders and files an earlier one made), with this project's ``.venv/bin`` first on
``PATH`` and ``scripts/``, ``docs/``, ``models/`` and ``pyproject.toml`` linked in. ``toml`` blocks
are parsed. An HTML comment right above a fence (invisible on the site) says how to run it:

``<!-- docs-test: skip REASON -->``
    not run; the reason is shown in the test report (e.g. it serves until Ctrl-C, or needs a
    Dask cluster on other machines).
``<!-- docs-test: replace "OLD" "NEW" -->``
    the block runs with OLD replaced by NEW: the small mode of a long command (fewer trials),
    or a scratch path where the page writes into ``docs/``.
``<!-- docs-test: file NAME -->``
    the block is written to NAME in the scratch folder (a TOML file a later command reads).
``<!-- docs-test: expect "TEXT" -->``
    the block's output (stdout and stderr) must contain TEXT.
``<!-- docs-test: background -->``
    a bash block started in the background (a server) and stopped when the page ends.
``<!-- docs-test: timeout SECONDS -->``
    the block's time limit (default 300 s); it only bounds a hang.

A block that is neither run nor skipped with a reason fails the test, so a new block is run
from the day it is written.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from support import ROOT

DOCS = ROOT / "docs"
_FENCE = re.compile(r"^(?P<indent> *)```(?P<lang>[A-Za-z]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.S | re.M)
_MARK = re.compile(r"<!--\s*docs-test:\s*(?P<what>[a-z]+)\s*(?P<arg>.*?)\s*-->")


@dataclass
class Block:
    page: str
    line: int
    lang: str
    body: str
    marks: list[tuple[str, str]] = field(default_factory=list)

    def mark(self, what: str) -> list[str]:
        return [arg for w, arg in self.marks if w == what]


def blocks_of(page: Path) -> list[Block]:
    """The fenced blocks of ``page`` with the docs-test marks written right above each."""
    text = page.read_text()
    out = []
    for m in _FENCE.finditer(text):
        indent = len(m.group("indent"))
        body = "\n".join(line[indent:] for line in m.group("body").splitlines())
        before = text[:m.start()].rstrip("\n").splitlines()
        marks = []
        while before and _MARK.fullmatch(before[-1].strip()):
            mm = _MARK.fullmatch(before.pop().strip())
            marks.insert(0, (mm.group("what"), mm.group("arg")))
        out.append(Block(str(page.relative_to(ROOT)), text[:m.start()].count("\n") + 1, m.group("lang"), body, marks))
    return out


def _pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if "generated" not in p.relative_to(DOCS).parts
                  and p.name != "SUMMARY.md")


def _quoted(arg: str) -> list[str]:
    return shlex.split(arg)


def _scratch(tmp: Path) -> dict[str, str]:
    for name in ("scripts", "docs", "models", "pyproject.toml", "examples", "tests"):
        if (ROOT / name).exists():
            (tmp / name).symlink_to(ROOT / name)
    venv = Path(sys.prefix)
    (tmp / ".venv").symlink_to(venv)
    env = {**os.environ, "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}", "MPLBACKEND": "Agg",
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("HIL_SECRET_FILE", None)
    return env


def _run(block: Block, cwd: Path, env: dict[str, str], background: list[subprocess.Popen]) -> None:
    body = block.body
    for arg in block.mark("replace"):
        old, new = _quoted(arg)
        assert old in body, f"{block.page}:{block.line}: replace mark {old!r} not in the block"
        body = body.replace(old, new)
    if block.mark("file"):
        target = cwd / block.mark("file")[0]
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(body + "\n")
        return
    # scripts/demo and scripts/test set up .venv from the folder they run in: from the scratch
    # folder they would reinstall the project there. The page's set-up is what runs this suite;
    # a block runs their job (`hil demo`) through a replace mark instead.
    assert not re.search(r"(^|[\s;&|(])(\./)?scripts/(demo|test)\b", body), (
        f"{block.page}:{block.line}: a block that runs scripts/demo or scripts/test needs "
        f'<!-- docs-test: replace "scripts/demo" "hil demo" --> (or a skip with its reason)')
    timeout = float(block.mark("timeout")[0]) if block.mark("timeout") else 300.0
    cmd = ["bash", "-euo", "pipefail", "-c", body] if block.lang in ("bash", "sh", "console") else [
        sys.executable, "-c", body]
    if block.mark("background"):
        background.append(subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL, start_new_session=True))
        return
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    text = out.stdout + out.stderr
    assert out.returncode == 0, (f"{block.page}:{block.line}: the {block.lang} block exits {out.returncode}:\n"
                                 f"{body}\n--- output (last 3000 chars) ---\n{text[-3000:]}")
    for want in block.mark("expect"):
        want = _quoted(want)[0]
        assert want in text, f"{block.page}:{block.line}: the output lacks {want!r}:\n{text[-3000:]}"


PAGES = [p for p in _pages() if any(b.lang in ("bash", "python", "toml") for b in blocks_of(p))]


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(DOCS)) for p in PAGES])
def test_every_block_of_the_page_runs(page, tmp_path):
    env = _scratch(tmp_path)
    background: list[subprocess.Popen] = []
    skipped = []
    try:
        for block in blocks_of(page):
            if block.lang == "toml":
                tomllib.loads(block.body)  # every TOML block parses
                if block.mark("file"):
                    _run(block, tmp_path, env, background)
                continue
            if block.lang not in ("bash", "python"):
                if block.mark("file"):  # an MJCF, a README: written for the blocks after it
                    _run(block, tmp_path, env, background)
                continue
            if block.mark("skip"):
                reason = block.mark("skip")[0]
                assert reason.strip(), f"{block.page}:{block.line}: a skipped block needs its reason"
                skipped.append(f"{block.page}:{block.line}: {reason}")
                continue
            _run(block, tmp_path, env, background)
    finally:
        for proc in background:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            proc.wait(timeout=30)
    for s in skipped:
        print("not run:", s)


def test_marks_are_known_and_skips_have_reasons():
    known = {"skip", "replace", "file", "expect", "background", "timeout"}
    for page in _pages():
        for block in blocks_of(page):
            for what, arg in block.marks:
                assert what in known, f"{block.page}:{block.line}: unknown docs-test mark {what!r}"
                if what == "skip":
                    assert arg.strip(), f"{block.page}:{block.line}: docs-test: skip needs a reason"
