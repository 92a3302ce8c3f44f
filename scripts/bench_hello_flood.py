#!/usr/bin/env python3
"""Connecting to the served plant under a HELLO flood (issue 30, item 5): attempts that succeed.

For each flood rate a real-time ``hil serve`` with a secret runs on loopback while
``scripts/udp_flood.py ... hello RATE SOURCES`` sends HELLOs (no secret needed); meanwhile a client
connects ATTEMPTS times (handshake, STATS, a RESET that makes it the owner, RELEASE), each with the
client's default retries (timeout 1 s, 3 retries). Reported per rate: the attempts that succeeded,
the median connect time, the HELLO rate the flooder reached, the handshakes the server answered and
the datagrams the kernel dropped (its receive buffer full). The numbers depend on the machine and
its load (printed with them); nothing is asserted.

Usage::

    python scripts/bench_hello_flood.py [--rates 200,2000,20000] [--sources 1,64] [--attempts 5]
                                        [--docs-dir DIR] [--small]

Every rate is measured with every number of source addresses (``--sources``).

``--docs-dir`` writes the table as ``hello_flood.md`` there (default: print only);
``--small`` is the suite's quick mode (one rate, two attempts).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
FLOOD = ROOT / "scripts" / "udp_flood.py"
READY = re.compile(r"hil serve: listening on (udp://\S+) \((\w+)\)")


def _serve(tmp: Path, secret_file: Path) -> tuple[subprocess.Popen, str, Path, Path]:
    out, err = tmp / "serve.out", tmp / "serve.err"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "serve", "--port", "0", "--secret-file",
                                 str(secret_file)], stdout=fo, stderr=fe, cwd=ROOT)
    deadline = time.monotonic() + 120
    while True:
        m = READY.search(err.read_text())
        if m:
            return proc, m.group(1), out, err
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"hil serve did not start: {err.read_text()}")
        time.sleep(0.05)


def one_rate(rate: float, attempts: int, sources: int, secret: bytes, tmp: Path) -> dict:
    """The attempts under a flood of ``rate`` HELLO/s (module docstring)."""
    from hil.net.client import PlantClient

    sf = tmp / "secret"
    sf.write_bytes(secret)
    sf.chmod(0o600)
    proc, address, out, _ = _serve(tmp, sf)
    host, port = address[len("udp://"):].rsplit(":", 1)
    seconds = 12.0 * attempts
    flood = subprocess.Popen([sys.executable, str(FLOOD), host, port, str(10**9), str(seconds), "hello", str(rate),
                              str(sources)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ok, times = 0, []
    try:
        assert flood.stdout.readline().strip() == "ready"
        flood.stdin.write("go\n")
        flood.stdin.flush()
        time.sleep(0.5)  # the flood is on before the first attempt
        for _ in range(attempts):
            t0 = time.perf_counter()
            try:
                with PlantClient(address, secret=secret, timeout=1.0, retries=3) as c:
                    c.connect()
                    c.reset(0)
                ok += 1
                times.append(time.perf_counter() - t0)
            except (ConnectionError, TimeoutError) as exc:
                print(f"  attempt failed at {rate:g} HELLO/s: {exc}", file=sys.stderr)
            time.sleep(0.2)
    finally:
        flood.send_signal(signal.SIGTERM)
        try:
            flood.wait(10)
        except subprocess.TimeoutExpired:
            flood.kill()
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
    stats = json.loads(out.read_text())
    up = stats["uptime_s"]
    return {"rate": rate, "sources": sources, "ok": ok, "attempts": attempts,
            "connect_ms_median": 1e3 * statistics.median(times) if times else None,
            "handshakes_per_s": stats["packets"]["handshakes"] / up if up else None,
            "kernel_drops": (stats["kernel_drops"] or {}).get("total"),
            "evicted_pending": stats["session"]["evicted_pending"]}


def table(rows: list[dict]) -> str:
    """The Markdown table of the measured rows."""
    lines = ["| HELLO flood (per s, sources) | connected | median connect | handshakes answered per s | "
             "pending evicted | kernel drops |", "|---|---|---|---|---|---|"]
    for r in rows:
        med = "-" if r["connect_ms_median"] is None else f"{r['connect_ms_median']:.0f} ms"
        hs = "-" if r["handshakes_per_s"] is None else f"{r['handshakes_per_s']:.0f}"
        lines.append(f"| {r['rate']:g} ({r['sources']}) | {r['ok']}/{r['attempts']} | {med} | {hs} | "
                     f"{r['evicted_pending']} | {r['kernel_drops'] if r['kernel_drops'] is not None else '-'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="200,2000,20000", help="HELLO rates, per second, comma-separated")
    ap.add_argument("--attempts", type=int, default=5)
    ap.add_argument("--sources", default="1", help="source addresses (sockets) of the flood, comma-separated")
    ap.add_argument("--docs-dir", default=None, help="write hello_flood.md here")
    ap.add_argument("--small", action="store_true", help="one rate (2000/s), two attempts (the suite's mode)")
    args = ap.parse_args(argv)
    try:
        rates = [float(x) for x in args.rates.split(",")]
    except ValueError:
        ap.error(f"--rates must be numbers separated by commas; got {args.rates!r}")
    try:
        sources = [int(x) for x in args.sources.split(",")]
    except ValueError:
        ap.error(f"--sources must be integers separated by commas; got {args.sources!r}")
    if (any(not 0 < r <= 1e6 for r in rates) or not 1 <= args.attempts <= 100
            or any(not 1 <= n <= 4096 for n in sources)):
        ap.error("--rates in (0, 1e6], --attempts in 1..100, --sources in 1..4096")
    if args.small:
        rates, sources, args.attempts = [2000.0], [1], 2
    secret = os.urandom(32).hex().encode()
    rows = []
    for n in sources:
        for rate in rates:
            with tempfile.TemporaryDirectory() as d:
                rows.append(one_rate(rate, args.attempts, n, secret, Path(d)))
            print(json.dumps(rows[-1]), flush=True)
    body = table(rows)
    print(body)
    if args.docs_dir is not None:
        from _docgen import write_fragment

        write_fragment("hello_flood", body, docs_dir=args.docs_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
