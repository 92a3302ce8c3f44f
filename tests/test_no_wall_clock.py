"""No test depends on the wall clock (issue 28).

A test waits for an event (``support.wait_for`` / ``support.wait_readable``: a file, a line, a
datagram, a count; their timeouts bound a hang only) or runs the code's time rules on a clock
it injects. So no test module calls ``time.sleep``, reads a wall or CPU clock to compare a
duration, or times itself; ``tests/support.py`` is the one place that reads the clock, inside
those two helpers. The check reads the source, code and the child programs in strings alike.
"""

from __future__ import annotations

import ast
import re

from support import ROOT

#: Clock readers and sleepers of the standard library.
CLOCKS = ("sleep", "monotonic", "monotonic_ns", "perf_counter", "perf_counter_ns", "time", "time_ns", "process_time",
          "process_time_ns", "thread_time", "thread_time_ns")
TEXT = re.compile(r"(?<![\w.])time\.(?:" + "|".join(CLOCKS) + r")\b|\bdatetime\.(?:now|utcnow|today)\b|\bimport timeit\b")
ALLOWED = {"tests/support.py", "tests/test_no_wall_clock.py"}  # the helpers; this check (its examples)


def _offences(rel: str, text: str) -> list[str]:
    out = [f"{rel}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}" for m in TEXT.finditer(text)]
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.module in ("time", "timeit"):
            names = [a.name for a in node.names if node.module == "timeit" or a.name in CLOCKS]
            if names:
                out.append(f"{rel}:{node.lineno}: from {node.module} import {', '.join(names)}")
    return out


def test_no_test_sleeps_or_reads_the_wall_clock():
    bad = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel not in ALLOWED:
            bad += _offences(rel, path.read_text())
    assert not bad, ("tests must wait on an event (support.wait_for) or inject a clock, never sleep or time "
                     "themselves:\n" + "\n".join(bad))


def test_the_check_finds_what_it_forbids():
    src = ('import time\nfrom time import perf_counter\nCHILD = "time.sleep(600)"\n'
           't0 = time.monotonic()\nclock = FakeClock()\nhr.time.sleep\nself.time.time\n')
    found = _offences("x.py", src)
    assert found == ["x.py:3: time.sleep", "x.py:4: time.monotonic", "x.py:2: from time import perf_counter"], found
    assert _offences("y.py", "from datetime import datetime\nnow = datetime.now()\n") == ["y.py:2: datetime.now"]
