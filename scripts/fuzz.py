#!/usr/bin/env python
"""Fuzz every decoder with atheris (coverage-guided) and report executions and crashes per target.

    .venv/bin/python scripts/fuzz.py --seconds 3600            # an hour per target, all targets
    .venv/bin/python scripts/fuzz.py --targets sweep_spec fmu_zip --seconds 60
    .venv/bin/python scripts/fuzz.py --make-seeds              # rewrite the seed corpus fuzz/corpus/

Each target (``fuzz/harnesses.py``) runs in its own process, from the committed seed corpus
``fuzz/corpus/TARGET/`` plus a working corpus (a temporary folder, or ``--work DIR`` to keep it).
A crash stops libFuzzer; the input is kept as ``fuzz/crashes/TARGET/crash-<sha1>`` and the target
is started again for the time left (at most ``--max-crashes`` times). ``tests/fuzz`` replays every
kept crash as a regression test: fix the decoder, keep the file.

Prints one line per target (executions, crashes, seconds) and, with ``--json``, one JSON object.
Executions are libFuzzer's ``stat::number_of_executed_units``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FUZZ = ROOT / "fuzz"
sys.path.insert(0, str(FUZZ))


def run_target(target: str, seconds: float, *, runs: int | None = None, work: Path | None = None,
               max_crashes: int = 5, rss_mb: int = 2048, timeout_s: int = 30) -> dict:
    """Fuzz ``target`` for ``seconds`` (or ``runs`` executions); its executions, crashes and wall time."""
    seeds = FUZZ / "corpus" / target
    crashes = FUZZ / "crashes" / target
    crashes.mkdir(parents=True, exist_ok=True)
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix=f"fuzz_{target}_")
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    execs, found, sessions, log_tail = 0, [], 0, ""
    try:
        while True:
            left = seconds - (time.monotonic() - t0)
            if left < 1 or len(found) >= max_crashes:
                break
            before = set(crashes.iterdir())
            cmd = [sys.executable, str(FUZZ / "harnesses.py"), target, f"-max_total_time={int(left)}",
                   f"-rss_limit_mb={rss_mb}", f"-timeout={timeout_s}", "-print_final_stats=1",
                   "-report_slow_units=3600",
                   f"-artifact_prefix={crashes}/", str(work), str(seeds)]
            if runs is not None:
                cmd.insert(3, f"-runs={runs}")
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                                  env={**os.environ, "MPLBACKEND": "Agg"})
            sessions += 1
            out = proc.stdout + proc.stderr
            log_tail = out[-3000:]
            m = re.findall(r"stat::number_of_executed_units:\s*(\d+)", out)
            execs += int(m[-1]) if m else 0
            for slow in crashes.glob("slow-unit-*"):  # a slow input (a loaded machine), not a crash
                slow.unlink()
            new = sorted(set(crashes.iterdir()) - before)
            written = re.findall(r"Test unit written to (\S+)", out)
            found += [str(p.relative_to(ROOT)) for p in new] or [w for w in written if w not in found]
            if proc.returncode == 0 or runs is not None:
                break
            if not new and not written:
                found.append(f"(exit {proc.returncode} without an artifact)")
                break
            if not new:  # the same crash again: more time would only find it again
                break
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {"target": target, "executions": execs, "crashes": found, "sessions": sessions,
            "seconds": round(time.monotonic() - t0, 1), "log_tail": log_tail if found else ""}


def make_seeds() -> None:
    """Write the seed corpus (small: one file per case, a few kB each) from the project's own files."""
    import seeds

    seeds.write_all(FUZZ / "corpus")


def main(argv: list[str] | None = None) -> int:
    import harnesses

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", nargs="*", default=sorted(harnesses.TARGETS), choices=sorted(harnesses.TARGETS))
    ap.add_argument("--seconds", type=float, default=60.0, help="wall time per target [60]")
    ap.add_argument("--runs", type=int, default=None, help="stop each target after this many executions")
    ap.add_argument("--work", type=Path, default=None, help="keep the working corpora in DIR/TARGET")
    ap.add_argument("--max-crashes", type=int, default=5)
    ap.add_argument("--make-seeds", action="store_true", help="rewrite fuzz/corpus/ and exit")
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    a = ap.parse_args(argv)
    if a.make_seeds:
        make_seeds()
        return 0
    try:
        import atheris  # noqa: F401
    except ImportError:
        print("scripts/fuzz.py needs atheris: pip install atheris (the 'test' extra has it)", file=sys.stderr)
        return 2
    load = os.getloadavg()[0]
    results = []
    for t in a.targets:
        r = run_target(t, a.seconds, runs=a.runs, work=None if a.work is None else a.work / t,
                       max_crashes=a.max_crashes)
        results.append(r)
        print(f"{t:18s} {r['executions']:>10d} executions  {len(r['crashes'])} crashes  {r['seconds']:7.1f} s"
              + (f"  {', '.join(r['crashes'])}" if r["crashes"] else ""), flush=True)
    print(f"load average at the start: {load:.2f} ({os.cpu_count()} CPUs)")
    if a.json:
        print(json.dumps({"load": load, "results": results}, indent=2))
    return 1 if any(r["crashes"] for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
