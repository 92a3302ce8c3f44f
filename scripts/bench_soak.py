#!/usr/bin/env python3
"""Soak benchmark: the served plant in real time for minutes, next to the kernel's own latency floor.

For each configuration (``--config rt``: the server and its client under ``SCHED_FIFO``
``--rt-priority`` with locked memory; ``plain``: the ordinary class; ``both``: one then the
other), in one run:

* ``hil serve`` (this tree's, realtime, the beam at 1024 Hz, ``--port 0``) in its own process;
* a client process (this script with ``--client``) that answers every SENSOR packet with a
  COMMAND for ``--seconds``, with the same real-time requests as the server;
* ``cyclictest`` (Debian's rt-tests; installed with ``apt-get install -y rt-tests`` when it is
  missing and apt can) at the same period, policy and priority, for the same time, at the same
  moment: the machine's own wake-up latency under the same load, the floor any deadline sits on.

Reported per configuration: the server's tick lateness (jitter) p50 / p99 / max and its
histogram, missed deadlines (ticks whose physics ended after the next deadline), commands
late (arrived after their tick's window) and missing (the window closed without one),
cyclictest's p50 / p99 / max, the ratios server p99 / cyclictest p99 and server max /
cyclictest max, and the load of the machine (1-min load average before and after, the CPU
busy fraction of the whole machine during the run). Then the network's share of a tick: the
round trip of a SENSOR-sized datagram answered by a COMMAND-sized one between two processes
over loopback, paced at the tick. Targets (issue 35, an idle machine with the real-time class):
0 missed deadlines in 10 minutes at 1024 Hz, commands missing <= 0.01 %, p99 jitter within 2x
cyclictest's; this script reports them, it asserts nothing. ``--busy-loops N`` adds N busy-loop
processes for the length of each soak (the issue's "under two busy loops").

Writes the jitter histogram figure (``--figure``, default ``docs/img/soak_jitter.png``) and two
doc fragments (scripts/_docgen.py): ``soak`` (the table) and ``soak-network`` (the loopback
round trip), into ``--docs-dir`` (default docs/generated). ``--smoke`` runs a few seconds (the
suite runs it into a temporary folder, with ``--no-install``: scripts/test's set-up installs
rt-tests); a missing cyclictest is reported as "cyclictest unavailable", never an error.

Usage: ``python scripts/bench_soak.py [--seconds 600] [--config both|rt|plain] [--rt-priority 50]
[--server-cpu N] [--client-cpu N] [--busy-loops N] [--smoke] [--docs-dir DIR] [--figure PNG] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this tree's hil, not an installed one
sys.path.insert(0, str(ROOT / "scripts"))

TICK_HZ = 1024  # the beam's tick (the served default machine)
SENSOR_BYTES, COMMAND_BYTES = 96, 48  # the beam's SENSOR and COMMAND datagrams (protocol 3: 32 + 8 (5 + 3), 24 + 8 x 3)


# ---------------------------------------------------------------------- helpers
def percentile_from_hist(counts: dict[int, int], q: float) -> float | None:
    """The q-quantile (0..1) of a histogram {bin_us: n} of 1 us bins, as the bin's centre, us."""
    n = sum(counts.values())
    if not n:
        return None
    need = max(1, math.ceil(q * n))
    acc = 0
    for b in sorted(counts):
        acc += counts[b]
        if acc >= need:
            return b + 0.5
    return max(counts) + 0.5  # pragma: no cover


def cpu_busy() -> tuple[int, int, int]:
    """(busy, steal, total) jiffies of the whole machine (/proc/stat; steal: time the
    hypervisor gave another guest while this one had work)."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return 0, 0, 0
    idle = f[3] + (f[4] if len(f) > 4 else 0)
    return sum(f) - idle, f[7] if len(f) > 7 else 0, sum(f)


def ensure_cyclictest(install: bool = True) -> str | None:
    """The path of cyclictest, installing Debian's rt-tests if ``install`` and apt can; None if unavailable."""
    path = shutil.which("cyclictest")
    if path or not install or not shutil.which("apt-get"):
        return path
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for cmd in (["apt-get", "install", "-y", "-q", "rt-tests"], ["apt-get", "update", "-q"],
                ["apt-get", "install", "-y", "-q", "rt-tests"]):
        try:
            subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300,
                           check=False)
        except (OSError, subprocess.TimeoutExpired):
            return None
        if (path := shutil.which("cyclictest")):
            return path
    return None


def rt_args(cfg: dict, child: bool = False) -> list[str]:
    """The real-time options of ``hil serve`` (``child``: of this script's client / echo
    process, where ``--rt-priority 0`` means the ordinary class) for a configuration."""
    a = []
    if cfg["rt_priority"] is not None:
        a += ["--rt-priority", str(cfg["rt_priority"])]
    elif child:
        a += ["--rt-priority", "0"]
    if cfg["mlock"]:
        a += ["--mlock"]
    return a


@contextmanager
def served(cfg: dict, seconds: float):
    """``hil serve --port 0`` (realtime) with the configuration's options; yields (address, proc, out)."""
    with tempfile.TemporaryDirectory() as tmp:
        out, err = Path(tmp) / "out", Path(tmp) / "err"
        args = [sys.executable, "-m", "hil.cli", "serve", "--port", "0", "--duration", f"{seconds + 120:g}",
                *rt_args(cfg)]
        if cfg["server_cpu"] is not None:
            args += ["--cpu", str(cfg["server_cpu"])]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        with open(out, "w") as fo, open(err, "w") as fe:
            proc = subprocess.Popen(args, stdout=fo, stderr=fe, cwd=ROOT, env=env)
        try:
            deadline = time.monotonic() + 120
            while not (m := re.search(r"listening on (udp://\S+)", err.read_text())):
                if proc.poll() is not None:
                    raise Refused(err.read_text().strip().splitlines()[-1] if err.read_text().strip()
                                  else f"hil serve exited with {proc.returncode}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"hil serve did not start: {err.read_text().strip()}")
                time.sleep(0.05)
            yield m.group(1), proc, out, err
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)


def run_cyclictest(exe: str | None, cfg: dict, seconds: float) -> tuple[subprocess.Popen | None, Path | None]:
    """Start cyclictest at the tick's period with the configuration's class; (process, histogram file)."""
    if exe is None:
        return None, None
    hist = Path(tempfile.mkstemp(prefix="cyclictest-", suffix=".txt")[1])
    loops = max(1, round(seconds * TICK_HZ))
    args = [exe, "-q", "-i", str(round(1e6 / TICK_HZ)), "-l", str(loops), "-h", "20000", f"--histfile={hist}"]
    if cfg["rt_priority"] is not None:
        args += ["-p", str(cfg["rt_priority"]), "--policy=fifo"]
    else:
        args += ["--policy=other"]
    if cfg["mlock"]:
        args += ["-m"]
    if cfg["server_cpu"] is not None:
        args += ["-a", str(cfg["server_cpu"])]
    try:
        return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True), hist
    except OSError:
        hist.unlink(missing_ok=True)
        return None, None


def read_cyclictest(proc: subprocess.Popen | None, hist: Path | None) -> dict | None:
    """Wait for cyclictest and read its histogram: p50 / p99 / max, us, and the counts."""
    if proc is None or hist is None:
        return None
    try:
        _, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        err = "timed out"
    text = hist.read_text() if hist.exists() else ""
    hist.unlink(missing_ok=True)
    counts: dict[int, int] = {}
    mx = None
    for line in text.splitlines():
        if line.startswith("#"):
            if "Max Latencies" in line:
                mx = int(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit() and int(parts[1]):
            counts[int(parts[0])] = int(parts[1])
    if not counts:
        return {"error": (err or "no histogram").strip().splitlines()[-1:] or ["no histogram"]}
    return {"p50_us": percentile_from_hist(counts, 0.5), "p99_us": percentile_from_hist(counts, 0.99),
            "max_us": float(mx if mx is not None else max(counts)), "n": sum(counts.values()),
            "counts": sorted(counts.items())}


# ---------------------------------------------------------------------- the client process
def client_main(args: argparse.Namespace) -> int:
    """``--client ADDRESS``: answer every SENSOR packet for ``--seconds``; one JSON line on stdout."""
    from hil.net import protocol as P
    from hil.net.client import PlantClient
    from hil.net.realtime import RealtimeOptions, apply_realtime, quiet_gc

    opts = RealtimeOptions(rt_priority=args.rt_priority or None, mlock=args.mlock,
                           cpus=None if args.client_cpu is None else (args.client_cpu,))
    granted = apply_realtime(opts)
    c = PlantClient(args.client, timeout=1.0)
    gaps = lost = timeouts = answered = 0
    trips: list[str] = []
    try:
        with quiet_gc(True):  # collected and frozen before the first RESET: never inside the loop
            pkt = c.reset()
            zero = [0.0] * c.layout.n_currents  # the served machine's actuators (the session's layout)
            t_end = time.perf_counter() + args.seconds
            while time.perf_counter() < t_end:
                prev = pkt.tick
                try:
                    pkt = c.exchange(zero)
                except TimeoutError:
                    timeouts += 1
                    answered += prev
                    pkt = c.reset()
                    continue
                if pkt.tick != prev + 1:
                    gaps += 1
                    lost += pkt.tick - prev - 1
                if pkt.status & P.TRIP_MASK:  # e.g. the watchdog: counted, and a new trial from rest
                    trips.append(",".join(P.status_names(pkt.status & P.TRIP_MASK)))
                    answered += pkt.tick
                    pkt = c.reset()
        answered += pkt.tick
        st = c.stats()
    finally:
        c.close()
        granted.restore()
    print(json.dumps({"last_tick": pkt.tick, "session_ticks": answered, "gaps": gaps, "sensor_packets_skipped": lost, "timeouts": timeouts,
                      "trips": len(trips), "trip_kinds": sorted(set(trips)),
                      "client_setup": granted.report["scheduler"], "server_stats": st}))
    return 0


def echo_main(args: argparse.Namespace) -> int:
    """``--echo PORT_FILE``: answer every datagram with a COMMAND-sized one (the network probe's far end)."""
    from hil.net.realtime import RealtimeOptions, apply_realtime

    granted = apply_realtime(RealtimeOptions(rt_priority=args.rt_priority or None, mlock=args.mlock,
                                             cpus=None if args.server_cpu is None else (args.server_cpu,)))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    Path(args.echo).write_text(str(s.getsockname()[1]))
    reply = bytes(COMMAND_BYTES)
    try:
        while True:
            data, addr = s.recvfrom(2048)
            if data == b"stop":
                break
            s.sendto(reply, addr)
    finally:
        s.close()
        granted.restore()
    return 0


def network_probe(cfg: dict, seconds: float) -> dict:
    """Round trips of a SENSOR-sized datagram answered by a COMMAND-sized one over loopback,
    one per tick, between this process and an echo process (both with the configuration's class)."""
    from hil.net.realtime import RealtimeOptions, apply_realtime

    with tempfile.TemporaryDirectory() as tmp:
        pf = Path(tmp) / "port"
        cmd = [sys.executable, __file__, "--echo", str(pf), *rt_args(cfg, child=True)]
        if cfg["server_cpu"] is not None:
            cmd += ["--server-cpu", str(cfg["server_cpu"])]
        proc = subprocess.Popen(cmd, cwd=ROOT)
        granted = None
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            deadline = time.monotonic() + 60
            while not pf.exists() or not pf.read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the echo process did not start")
                time.sleep(0.02)
            addr = ("127.0.0.1", int(pf.read_text()))
            try:
                granted = apply_realtime(RealtimeOptions(
                    rt_priority=cfg["rt_priority"], mlock=cfg["mlock"],
                    cpus=None if cfg["client_cpu"] is None else (cfg["client_cpu"],)))
            except PermissionError as exc:
                print(f"bench_soak: network probe without the real-time class: {exc}", file=sys.stderr)
            s.settimeout(1.0)
            msg = bytes(SENSOR_BYTES)
            n = max(16, round(seconds * TICK_HZ))
            rtt = []
            period = 1.0 / TICK_HZ
            t_next = time.perf_counter()
            for _ in range(n):
                t_next += period
                while (rem := t_next - time.perf_counter()) > 0:
                    time.sleep(rem)
                t0 = time.perf_counter_ns()
                s.sendto(msg, addr)
                try:
                    s.recvfrom(2048)
                except TimeoutError:
                    continue
                rtt.append((time.perf_counter_ns() - t0) * 1e-3)
            s.sendto(b"stop", addr)
        finally:
            s.close()
            if granted is not None:
                granted.restore()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
    rtt.sort()
    q = (lambda p: rtt[min(len(rtt) - 1, max(0, math.ceil(p * len(rtt)) - 1))]) if rtt else (lambda p: None)
    return {"n": len(rtt), "lost": n - len(rtt), "rtt_p50_us": q(0.5), "rtt_p99_us": q(0.99),
            "rtt_max_us": rtt[-1] if rtt else None, "bytes": [SENSOR_BYTES, COMMAND_BYTES]}


# ---------------------------------------------------------------------- one soak
class Refused(RuntimeError):
    """hil serve refused the configuration (e.g. no permission for the real-time class)."""


def soak(cfg: dict, seconds: float, cyclictest: str | None) -> dict:
    """One configuration: server, client and cyclictest at the same time; the numbers (or,
    when ``hil serve`` refuses the configuration, its one line as ``refused``)."""
    try:
        return _soak(cfg, seconds, cyclictest)
    except Refused as exc:
        return {"config": cfg, "seconds": seconds, "refused": str(exc), "load_before": os.getloadavg()[0]}


def _soak(cfg: dict, seconds: float, cyclictest: str | None) -> dict:
    load0 = os.getloadavg()[0]
    busy0 = cpu_busy()
    with served(cfg, seconds) as (address, proc, out, err):
        cproc = subprocess.Popen(
            [sys.executable, __file__, "--client", address, "--seconds", f"{seconds:g}", *rt_args(cfg, child=True)]
            + ([] if cfg["client_cpu"] is None else ["--client-cpu", str(cfg["client_cpu"])]),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        ct_proc, ct_hist = run_cyclictest(cyclictest, cfg, seconds)
        busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(cfg.get("busy_loops", 0))]
        try:
            cout, cerr = cproc.communicate(timeout=seconds + 300)
        except subprocess.TimeoutExpired:
            cproc.kill()
            cout, cerr = cproc.communicate()
        ct = read_cyclictest(ct_proc, ct_hist)
        for b in busy:  # the busy loops end with the soak
            b.kill()
            b.wait(10)
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        stats = json.loads(out.read_text())
        start_line = next((ln for ln in err.read_text().splitlines() if "real time:" in ln), "")
    busy1 = cpu_busy()
    load1 = os.getloadavg()[0]
    try:
        client = json.loads(cout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        raise RuntimeError(f"the soak client failed: {cerr.strip()[-2000:]}") from None
    rt = stats["realtime"]
    since = rt  # the whole run (every tick of the server, the client's trials one after the other)
    j = since.get("jitter") or {}
    ticks = since.get("ticks") or 0
    late = stats["drops"]["late"]
    hist = {int(b): int(n) for b, n in rt["histogram"]["counts"]}
    res = {
        "config": cfg, "seconds": seconds, "address": address, "server_line": start_line,
        "setup": stats["realtime_setup"], "ticks": ticks,
        "jitter_p50_us": j.get("p50_us"), "jitter_p99_us": j.get("p99_us"), "jitter_max_us": j.get("max_us"),
        "jitter_n": j.get("n"), "histogram_range_us": rt["histogram"]["overflow_us"],
        "missed_deadlines": since.get("missed_deadlines"),
        "commands_missing": since.get("commands_missing"),
        # of the ticks of the client's trials (the server counts a missing command only with a session)
        "commands_missing_fraction": (since.get("commands_missing") or 0) / max(1, client["session_ticks"]),
        "commands_late": late, "commands_late_fraction": late / max(1, client["session_ticks"]),
        "resyncs": rt["resyncs"], "client": {k: v for k, v in client.items() if k != "server_stats"},
        "histogram": sorted(hist.items()), "cyclictest": ct,
        "load_before": load0, "load_after": load1,
        "cpu_busy_fraction": ((busy1[0] - busy0[0]) / (busy1[2] - busy0[2]) if busy1[2] > busy0[2] else None),
        "cpu_steal_fraction": ((busy1[1] - busy0[1]) / (busy1[2] - busy0[2]) if busy1[2] > busy0[2] else None),
    }
    if ct and "p99_us" in ct and ct["p99_us"] and res["jitter_p99_us"] is not None:
        res["ratio_p99"] = res["jitter_p99_us"] / ct["p99_us"]
        res["ratio_max"] = res["jitter_max_us"] / ct["max_us"] if ct["max_us"] else None
    return res


# ---------------------------------------------------------------------- output
def _f(v, fmt="{:.1f}"):
    return "n/a" if v is None else fmt.format(v)


def _default_range_us() -> float:
    """The server's default histogram range, us (for results written before they carried it)."""
    from hil.net.server import ServerConfig

    return ServerConfig().jitter_range * 1e6


def _label(cfg: dict) -> str:
    busy = cfg.get("busy_loops", 0)
    return ((f"SCHED_FIFO {cfg['rt_priority']}, mlock" if cfg["rt_priority"] is not None
             else "ordinary class (SCHED_OTHER)") + (f", {busy} busy loops" if busy else ""))


def table(results: list[dict], command: str) -> str:
    from _docgen import markdown_table

    rows = []
    for r in results:
        if "refused" in r:
            rows.append([_label(r["config"]), f"refused: {r['refused']}"] + [""] * 6)
            continue
        ct = r["cyclictest"]
        ct_txt = ("cyclictest unavailable" if ct is None else
                  f"cyclictest failed: {ct['error'][0]}" if "error" in ct else
                  f"{_f(ct['p50_us'])} / {_f(ct['p99_us'])} / {_f(ct['max_us'])} us")
        rng = r.get("histogram_range_us") or _default_range_us()

        def lat(v: float | None) -> str:  # a percentile at the histogram's range reads "beyond it"
            return f">= {rng:g}" if v is not None and v >= rng else _f(v)

        rows.append([
            _label(r["config"]), f"{r['seconds']:g} s ({r['ticks']} ticks)",
            f"{lat(r['jitter_p50_us'])} / {lat(r['jitter_p99_us'])} / {_f(r['jitter_max_us'])} us",
            f"{r['missed_deadlines']} ({_f(100 * r['missed_deadlines'] / r['ticks'] if r['ticks'] else None, '{:.3f}')} %)",
            f"{r['commands_late']} late, {r['commands_missing']} missing "
            f"({_f(100 * (r['commands_missing_fraction'] or 0), '{:.3f}')} %)"
            + (f"; {r['client']['trips']} trips ({', '.join(r['client']['trip_kinds'])})" if r["client"]["trips"]
               else ""),
            ct_txt,
            ((">= " if r["jitter_p99_us"] is not None and r["jitter_p99_us"] >= rng else "")
             + f"{_f(r.get('ratio_p99'), '{:.2f}')}x / {_f(r.get('ratio_max'), '{:.2f}')}x"),
            f"{r['load_before']:.1f} -> {r['load_after']:.1f}; CPU busy {_f(100 * (r['cpu_busy_fraction'] or 0), '{:.0f}')} %"
            + (f", steal {100 * r['cpu_steal_fraction']:.1f} %" if r.get("cpu_steal_fraction") else ""),
        ])
    body = markdown_table(["server", "run", "tick jitter p50 / p99 / max", "missed deadlines", "commands",
                           "cyclictest p50 / p99 / max", "server / cyclictest p99, max", "load (1 min), machine"],
                          rows)
    return (body + "\n\nTargets on an idle machine with the real-time class: 0 missed deadlines in 10 minutes at "
            "1024 Hz, commands missing <= 0.01 %, p99 jitter within 2x cyclictest's. Command: `" + command + "`.")


#: Bytes an Ethernet link carries per UDP datagram beyond its payload: UDP 8 + IPv4 20 + Ethernet
#: header 14 + FCS 4, plus preamble / start delimiter 8 and the inter-frame gap 12.
WIRE_OVERHEAD = 8 + 20 + 14 + 4 + 8 + 12


def wire_time_us(payload: int, bits_per_s: float) -> float:
    """Serialization time of one UDP datagram of ``payload`` bytes on an Ethernet link, us."""
    return (max(payload + 28, 46) - 28 + WIRE_OVERHEAD) * 8 / bits_per_s * 1e6


def network_table(net: dict, cfg: dict) -> str:
    from _docgen import markdown_table

    cls = f"SCHED_FIFO {cfg['rt_priority']}" if cfg["rt_priority"] is not None else "SCHED_OTHER"
    measured = markdown_table(
        ["probe", "round trips", "RTT p50 / p99 / max", "one way (RTT / 2), p50"],
        [[f"{net['bytes'][0]}-byte datagram answered by a {net['bytes'][1]}-byte one over loopback, "
          f"one per 1/{TICK_HZ} s, both processes {cls}",
          f"{net['n']} ({net['lost']} lost)",
          f"{_f(net['rtt_p50_us'])} / {_f(net['rtt_p99_us'])} / {_f(net['rtt_max_us'])} us",
          f"{_f(None if net['rtt_p50_us'] is None else net['rtt_p50_us'] / 2)} us"]])
    from hil.net import protocol as P

    rows = []
    for name, extra in (("v1", 0), ("v2 (authenticated)", P.TRAILER_SIZE)):
        sb, cb = SENSOR_BYTES + extra, COMMAND_BYTES + extra
        rows.append([f"{name}: SENSOR {sb} B + COMMAND {cb} B"]
                    + [f"{wire_time_us(sb, r) + wire_time_us(cb, r):.2f} us" for r in (1e8, 1e9, 1e10)])
    wire = markdown_table(["one tick's two datagrams", "100 Mbit/s", "1 Gbit/s", "10 Gbit/s"], rows)
    return (measured + "\n\nOn a wire, the time the two datagrams of a tick spend being serialized "
            f"(computed: payload + {WIRE_OVERHEAD} bytes of UDP, IPv4 and Ethernet framing, preamble and gap):\n\n"
            + wire)


def _rebinned(counts: list, edges: Any) -> Any:
    """Fractions of the ticks per display bin [edges[k], edges[k + 1]) from 1 us bins [[bin, n], ...]."""
    import numpy as np

    b = np.array([c[0] for c in counts], dtype=float)
    n = np.array([c[1] for c in counts], dtype=float)
    h, _ = np.histogram(b, bins=edges, weights=n)
    return h / max(1.0, n.sum())


def figure(results: list[dict], path: Path) -> None:
    """Tick lateness of the server and cyclictest's wake-up latency, per configuration (log bins)."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [r for r in results if "refused" not in r]
    if not results:
        return
    fig, axes = plt.subplots(1, len(results), figsize=(6.5 * len(results), 4.2), squeeze=False)
    for ax, r in zip(axes[0], results):
        rng = r.get("histogram_range_us") or _default_range_us()
        edges = np.concatenate([np.arange(0.0, 10.0), np.geomspace(10.0, rng, 60), [rng + 1.0]])
        p99 = r["jitter_p99_us"]
        p99_txt = f">= {rng:g}" if p99 is not None and p99 >= rng else _f(p99)
        if r["histogram"]:
            ax.stairs(_rebinned(r["histogram"], edges), edges, label=f"hil serve: tick lateness (p99 {p99_txt} us; "
                      f"the last bin: >= {rng / 1000:g} ms)", linewidth=1.5)
        ct = r["cyclictest"]
        if ct and "counts" in ct:
            ax.stairs(_rebinned(ct["counts"], edges), edges, label=f"cyclictest wake-up latency (p99 "
                      f"{_f(ct['p99_us'])} us)", linewidth=1.5, alpha=0.85)
        ax.set_xscale("symlog", linthresh=10)
        ax.set_yscale("log")
        ax.set_xlabel("lateness after the deadline [us]")
        ax.set_ylabel("fraction of ticks per bin")
        cfg = r["config"]
        cls = f"SCHED_FIFO {cfg['rt_priority']} + mlock" if cfg["rt_priority"] is not None else "SCHED_OTHER"
        ax.set_title(f"{cls}: {r['seconds']:g} s at {TICK_HZ} Hz, 1-min load {r['load_before']:.1f}-"
                     f"{r['load_after']:.1f}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _check_args(ap: argparse.ArgumentParser, args: argparse.Namespace) -> float:
    """Check the soak's arguments (one line and exit 2 on a mistake); the network probe's length, s."""
    if args.smoke:
        args.seconds = 3.0
    if not (math.isfinite(args.seconds) and 0 < args.seconds <= 86400):
        ap.error(f"--seconds must be in (0, 86400]; got {args.seconds}")
    if not 0 <= args.busy_loops <= 64:
        ap.error(f"--busy-loops must be in 0..64; got {args.busy_loops}")
    if not 1 <= args.rt_priority <= 99:
        ap.error(f"--rt-priority must be in 1..99; got {args.rt_priority}")
    for name in ("server_cpu", "client_cpu"):
        v = getattr(args, name)
        if v is not None and v not in os.sched_getaffinity(0):
            ap.error(f"--{name.replace('_', '-')} must be a CPU this process may use "
                     f"({sorted(os.sched_getaffinity(0))}); got {v}")
    net_s = args.network_seconds if args.network_seconds is not None else min(30.0, args.seconds)
    if not (math.isfinite(net_s) and 0 < net_s <= 3600):
        ap.error(f"--network-seconds must be in (0, 3600]; got {net_s}")
    return net_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of each soak, s [600]")
    ap.add_argument("--smoke", action="store_true", help="a few seconds per configuration (the suite's mode)")
    ap.add_argument("--config", choices=["both", "rt", "plain"], default="both")
    ap.add_argument("--rt-priority", type=int, default=50, help="the rt configuration's SCHED_FIFO priority [50]")
    ap.add_argument("--mlock", action="store_true", help=argparse.SUPPRESS)  # (client / echo processes)
    ap.add_argument("--server-cpu", type=int, default=None, help="pin the server (and cyclictest) to this CPU")
    ap.add_argument("--client-cpu", type=int, default=None, help="pin the client to this CPU")
    ap.add_argument("--busy-loops", type=int, default=0,
                    help="run this many busy-loop processes (the ordinary class) during each soak [0]")
    ap.add_argument("--network-seconds", type=float, default=None,
                    help="length of the loopback probe, s [min(30, --seconds)]")
    ap.add_argument("--no-cyclictest", action="store_true", help="skip cyclictest")
    ap.add_argument("--no-install", action="store_true",
                    help="never run apt-get for a missing cyclictest (the suite: scripts/test's set-up installs it)")
    ap.add_argument("--network-only", action="store_true",
                    help="only the loopback probe (with --config's first class): the soak-network fragment")
    ap.add_argument("--docs-dir", default=None, help="where the fragments go [docs/generated]")
    ap.add_argument("--figure", default=None, help="the histogram figure [docs/img/soak_jitter.png, or in --docs-dir]")
    ap.add_argument("--json", default=None, help="write every number here")
    ap.add_argument("--from-json", default=None,
                    help="write the fragments and the figure again from a --json file of an earlier run")
    ap.add_argument("--client", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--echo", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client:
        return client_main(args)
    if args.echo:
        return echo_main(args)
    if args.from_json:
        from _docgen import write_fragment

        d = json.loads(Path(args.from_json).read_text())
        res, net = d["results"], d["network"]
        sec = res[0]["seconds"]
        cmd = "python scripts/bench_soak.py" + ("" if sec == 600 else f" --seconds {sec:g}") + \
            ("" if len(res) == 2 else f" --config {'rt' if res[0]['config']['rt_priority'] else 'plain'}")
        write_fragment("soak", table(res, cmd), docs_dir=args.docs_dir)
        write_fragment("soak-network", network_table(net, res[0]["config"]), docs_dir=args.docs_dir)
        fig = Path(args.figure) if args.figure else (Path(args.docs_dir) / "soak_jitter.png" if args.docs_dir
                                                     else ROOT / "docs" / "img" / "soak_jitter.png")
        figure(res, fig)
        return 0
    net_s = _check_args(ap, args)
    from _docgen import write_fragment

    base = {"server_cpu": args.server_cpu, "client_cpu": args.client_cpu, "busy_loops": args.busy_loops}
    cfgs = {"rt": {**base, "rt_priority": args.rt_priority, "mlock": True},
            "plain": {**base, "rt_priority": None, "mlock": False}}
    order = ["rt", "plain"] if args.config == "both" else [args.config]
    if args.network_only:
        net = network_probe(cfgs[order[0]], net_s)
        write_fragment("soak-network", network_table(net, cfgs[order[0]]), docs_dir=args.docs_dir)
        return 0
    cyclictest = None if args.no_cyclictest else ensure_cyclictest(not args.no_install)
    if cyclictest is None:
        why = (" (--no-cyclictest)" if args.no_cyclictest else " (--no-install)" if args.no_install
               else " (apt-get install -y rt-tests failed)")
        print(f"bench_soak: cyclictest unavailable{why}", file=sys.stderr)
    results = []
    for name in order:
        print(f"bench_soak: {name}: {args.seconds:g} s ...", file=sys.stderr, flush=True)
        r = soak(cfgs[name], args.seconds, cyclictest)
        results.append(r)
        if "refused" in r:
            print(f"bench_soak: {name}: refused: {r['refused']}", file=sys.stderr, flush=True)
            continue
        ct = r["cyclictest"]
        print(f"bench_soak: {name}: jitter p50 {_f(r['jitter_p50_us'])} p99 {_f(r['jitter_p99_us'])} max "
              f"{_f(r['jitter_max_us'])} us; missed deadlines {r['missed_deadlines']} / {r['ticks']}; commands "
              f"late {r['commands_late']}, missing {r['commands_missing']}; cyclictest "
              + ("unavailable" if ct is None else f"p99 {_f(ct.get('p99_us'))} max {_f(ct.get('max_us'))} us")
              + f"; ratios p99 {_f(r.get('ratio_p99'), '{:.2f}')}x max {_f(r.get('ratio_max'), '{:.2f}')}x; "
              f"load {r['load_before']:.1f} -> {r['load_after']:.1f}", file=sys.stderr, flush=True)
    net = network_probe(cfgs[order[0]], net_s)
    print(f"bench_soak: loopback round trip p50 {_f(net['rtt_p50_us'])} p99 {_f(net['rtt_p99_us'])} max "
          f"{_f(net['rtt_max_us'])} us ({net['n']} round trips)", file=sys.stderr)
    command = "python scripts/bench_soak.py" + ("" if args.seconds == 600 else f" --seconds {args.seconds:g}") + \
        ("" if args.config == "both" else f" --config {args.config}") + \
        (f" --busy-loops {args.busy_loops}" if args.busy_loops else "")
    write_fragment("soak", table(results, command), docs_dir=args.docs_dir)
    write_fragment("soak-network", network_table(net, cfgs[order[0]]), docs_dir=args.docs_dir)
    fig = Path(args.figure) if args.figure else (Path(args.docs_dir) / "soak_jitter.png" if args.docs_dir
                                                 else ROOT / "docs" / "img" / "soak_jitter.png")
    figure(results, fig)
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "network": net}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
