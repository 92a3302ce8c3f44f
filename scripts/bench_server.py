#!/usr/bin/env python3
"""Benchmark: the served plant (``hil serve``) against the in-process emulator.

* lockstep throughput: ticks per second of the default paper-like trial (2 s, PD + notch
  feedback, rigid-body feedforward, 1 um quantisation) run through a lockstep server with
  :class:`hil.net.client.UdpPlantRunner`, one COMMAND per tick and one HOLD per controller
  period (8 ticks), vs the same trial in-process (``BeamEmulator.run``); medians over
  ``--repeats`` and the speed-up of the period lockstep;
* realtime: a client answering every 1024 Hz SENSOR packet for ``--rt-seconds`` (a zero
  command), then the server's tick jitter p50 / p99 / max (lateness of each tick's sensor
  read against its wall-clock deadline), the missed-deadline fraction (ticks whose physics
  finished after the next deadline) and the fraction of ticks whose command came too
  late; medians over ``--rt-repeats`` runs. Optionally (``--rt-trial``) one default trial
  through the realtime server, compared with the in-process result.

* attack (``--attack``): a well-behaved 1024 Hz client (zero command) for
  ``--attack-seconds`` while another process sends ``--attack-packets`` hostile datagrams
  at the fastest rate it can (junk, foreign RESET / CLEAR / COMMAND, STATS requests), each
  round preceded by the same run with the same flood aimed at a socket nobody reads (the
  baseline: the machine's own jitter under the attacker's CPU load); trials aborted (a trip, or a lost session), jitter p99 and commands missing,
  packets sent / counted / dropped by the kernel; ``--attack-rounds`` rounds, with and
  without ``--spin-us``; ``--before REV`` runs the same against the server of git
  revision REV (exported to a temporary directory) for the before / after comparison.

Server and client are separate processes on loopback (the machine is shared: quote the
medians and the load average printed with them).

The lockstep ratio (HOLD per period over in process) is printed next to issue 34's target (at most
:data:`TARGET_LOCKSTEP`); ``--write-docs`` writes ``docs/generated/served-speed.md`` (``--docs-dir DIR``:
into DIR) with the lockstep figures and the load.

Usage: ``python scripts/bench_server.py [--write-docs | --docs-dir DIR] [--repeats 5] [--rt-seconds 5] [--rt-repeats 1]
[--spin-us 0] [--rt-trial] [--attack [--attack-rounds 3] [--before REV]] [--skip-lockstep]
[--skip-realtime] [--json] [--small] [--write-docs | --docs-dir DIR]``

``--write-docs`` writes what ran (lockstep, realtime) into ``docs/generated/bench-server.md``
(``--docs-dir DIR``: into DIR); ``--small`` is ``--repeats 1 --skip-realtime`` (the tests).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this tree's hil, not an installed one
sys.path.insert(0, str(ROOT / "scripts"))
from _docgen import add_docs_options, docs_target, markdown_table, write_fragment  # noqa: E402


FLOOD = ROOT / "scripts" / "udp_flood.py"  # the attacker process


@contextmanager
def served(*args: str, root: Path = ROOT):
    """Start ``hil serve --port 0 ARGS`` (the package of ``root``); yield its address; stop it
    (SIGTERM) and clean up."""
    with tempfile.TemporaryDirectory() as tmp:
        out, err = Path(tmp) / "out", Path(tmp) / "err"
        env = {**os.environ, "PYTHONPATH": str(root)}
        with open(out, "w") as fo, open(err, "w") as fe:
            proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "serve", "--port", "0", *args],
                                    stdout=fo, stderr=fe, cwd=root, env=env)
        try:
            deadline = time.monotonic() + 120
            while not (m := re.search(r"listening on (udp://\S+)", err.read_text())):
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"hil serve did not start: {err.read_text()}")
                time.sleep(0.05)
            yield m.group(1)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)


def realtime_run(address: str, seconds: float, flood: tuple, at_server: bool) -> dict:
    """A 1024 Hz client (zero command) for ``seconds`` while another process sends
    ``flood=(count, max_s)`` datagrams from tick 100 on (the client runs until it is done) to
    the server's port (``at_server``) or to a socket nobody reads (the control run: the same
    CPU and kernel load, no packet for the server)."""
    from hil.net import protocol as P
    from hil.net.client import PlantClient

    proc = None
    sink = None
    if flood is not None:
        host, port = address[len("udp://"):].rsplit(":", 1)
        if not at_server:
            sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sink.bind(("127.0.0.1", 0))
            port = str(sink.getsockname()[1])
        proc = subprocess.Popen([sys.executable, str(FLOOD), host, port, str(flood[0]), str(flood[1])],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()
    c = PlantClient(address)
    lost = None
    try:
        pkt = c.reset()
        t0 = time.perf_counter()
        flooding = proc is not None
        while (time.perf_counter() - t0 < seconds or flooding) and not pkt.status & P.TRIP_MASK:
            try:
                pkt = c.exchange([0.0, 0.0, 0.0])
            except TimeoutError as exc:  # e.g. the session was taken over
                lost = str(exc)
                break
            if proc is not None and pkt.tick == 100:
                proc.stdin.write("go\n")
                proc.stdin.flush()
            if flooding and not pkt.tick % 64 and pkt.tick > 100:
                flooding = proc.poll() is None
        wall = time.perf_counter() - t0
        st = c.stats()  # as the owner (the old server: of whoever owns it now)
    finally:
        c.close()  # releases the session
        sent = flood_s = None
        if proc is not None:
            out, _ = proc.communicate("go\n", timeout=120)
            sent, flood_s = int(out.split()[0]), float(out.split()[1])
        if sink is not None:
            sink.close()
    rt = st["realtime"]["since_reset"] or {}
    return {"aborted": bool(pkt.status & P.TRIP_MASK) or lost is not None,
            "why": lost or (P.status_names(pkt.status & P.TRIP_MASK) or None), "ticks": pkt.tick, "wall_s": wall,
            "sent": sent, "pps": sent / flood_s if sent and flood_s else None, "drops_counted": st["drops_total"], "kernel_drops": (st.get("kernel_drops") or {}).get("total"),
            "jitter_p99_us": (rt.get("jitter") or {}).get("p99_us"),
            "command_missing_fraction": rt.get("command_missing_fraction"), "epoch_at_end": st["epoch"]}


def attack_bench(rounds: int, seconds: float, packets: int, spins: list[float], before: str | None) -> dict:
    """Baseline and attacked real-time runs against this tree's server (and ``before``'s)."""
    roots = [("after", ROOT)]
    tmp = None
    if before:
        tmp = tempfile.TemporaryDirectory()
        subprocess.run(f"git -C {ROOT} archive {before} | tar -x -C {tmp.name}", shell=True, check=True)
        roots.insert(0, (f"before ({before})", Path(tmp.name)))
    out = {}
    try:
        for label, root in roots:
            for spin in spins:
                base, hit = [], []
                with served("--spin-us", str(spin), root=root) as address:
                    for _ in range(rounds):
                        base.append(realtime_run(address, seconds, (packets, 10.0), at_server=False))
                        hit.append(realtime_run(address, seconds, (packets, 10.0), at_server=True))
                out[f"{label}, spin {spin:g} us"] = {
                    "baseline_aborted": sum(r["aborted"] for r in base), "attacked_aborted": sum(r["aborted"] for r in hit),
                    "rounds": rounds,
                    "baseline_jitter_p99_us_median": _median([r["jitter_p99_us"] for r in base]),
                    "attacked_jitter_p99_us_median": _median([r["jitter_p99_us"] for r in hit]),
                    "attacked_command_missing_median": _median([r["command_missing_fraction"] for r in hit]),
                    "packets_sent_median": _median([r["sent"] for r in hit]),
                    "attack_pps_median": _median([r["pps"] for r in hit]),
                    "baseline": base, "attacked": hit}
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


def _median(vals: list) -> float | None:
    vals = [v for v in vals if v is not None]
    return float(statistics.median(vals)) if vals else None


#: Issue 34's target: a lockstep campaign (one HOLD per controller period) within this factor of in process.
TARGET_LOCKSTEP = 1.3


def _lockstep_verdict(lk: dict) -> str:
    r = lk["slowdown_per_period_vs_in_process"]
    return f"target <= {TARGET_LOCKSTEP:g}x: {'met' if r <= TARGET_LOCKSTEP else 'not met'}"


def docs_fragment(out: dict) -> str:
    """``served-speed.md``: the lockstep trial's wall time per way, the ratios and the target, with the load."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _docgen import markdown_table

    lk = out["lockstep"]
    rows = [["in process (`BeamEmulator.run`)", f"{lk['in_process_wall_s_median']:.3f}", "1.00x", ""],
            ["UDP lockstep, COMMAND per tick", f"{lk['per_tick_wall_s_median']:.3f}",
             f"{lk['slowdown_per_tick_vs_in_process']:.2f}x", ""],
            ["UDP lockstep, HOLD per controller period", f"{lk['per_period_wall_s_median']:.3f}",
             f"{lk['slowdown_per_period_vs_in_process']:.2f}x", _lockstep_verdict(lk)]]
    return (f"The default 2 s trial ({out['trial']['n_ticks']} ticks), server and client in two processes on "
            f"loopback, wall time, medians of {lk['repeats']}; 1-min load {out['load_average_1min']:.1f} on "
            f"{out['cpus']} CPUs.\n\n" + markdown_table(["way", "wall per trial [s]", "over in process", "issue 34"],
                                                        rows))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="lockstep / in-process trials (median)")
    ap.add_argument("--rt-seconds", type=float, default=5.0, help="length of each realtime run, s")
    ap.add_argument("--rt-repeats", type=int, default=1, help="realtime runs (median)")
    ap.add_argument("--spin-us", type=float, default=0.0, help="server busy-wait before each tick, us")
    ap.add_argument("--rt-trial", action="store_true", help="also run one default trial in realtime")
    ap.add_argument("--attack", action="store_true", help="also measure a packet flood during real-time runs")
    ap.add_argument("--attack-rounds", type=int, default=3, help="baseline + attacked runs per configuration")
    ap.add_argument("--attack-seconds", type=float, default=2.5, help="length of each attack run, s")
    ap.add_argument("--attack-packets", type=int, default=100_000, help="hostile datagrams per attacked run")
    ap.add_argument("--before", default=None, help="git revision whose server to attack too (before / after)")
    ap.add_argument("--secret", action="store_true",
                    help="lockstep through an authenticated session (sealed packets; a temporary secret file)")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    ap.add_argument("--small", action="store_true", help="--repeats 1 --skip-realtime (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args()
    if args.small:
        args.repeats, args.skip_realtime = 1, True
    write, docs_dir = docs_target(ap, args)
    load0 = os.getloadavg()[0]
    for name in ("attack_rounds", "attack_packets"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be an integer >= 1; got {getattr(args, name)}")
    if not 0 < args.attack_seconds < 1e4 or not 0 <= args.spin_us < 1e6:
        ap.error(f"--attack-seconds must be in (0, 1e4) and --spin-us in [0, 1e6); got "
                 f"{args.attack_seconds}, {args.spin_us}")
    for name in ("repeats", "rt_repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be an integer >= 1; got {getattr(args, name)}")
    if not args.rt_seconds > 0:
        ap.error(f"--rt-seconds must be > 0; got {args.rt_seconds}")
    if (args.write_docs or args.docs_dir) and args.skip_lockstep:
        ap.error("--write-docs / --docs-dir write the lockstep figures: drop --skip-lockstep")

    from hil.net.client import PlantClient, UdpPlantRunner
    from hil.campaign.setup import TrialSetup, nominal_theta

    setup = TrialSetup.build()
    emu, N, K = setup.emulator, setup.n_samples, setup.feedback.K
    u_ff = setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))
    n_ticks = N * emu.ticks_per_sample
    out: dict = {"trial": {"n_samples": N, "n_ticks": n_ticks, "simulated_s": N * emu.Ts}}
    local = emu.run(setup.reference, N, u_ff=u_ff, controller=K)  # warm-up, and the reference

    # ---------------------------------------------------------------- lockstep vs in-process
    if not args.skip_lockstep:
        local_t = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            local = emu.run(setup.reference, N, u_ff=u_ff, controller=K)
            local_t.append(time.perf_counter() - t0)
        udp_t: dict = {False: [], True: []}
        diff = {}
        secret, sargs = None, ()
        if args.secret:
            secret = os.urandom(32).hex().encode()
            sfile = Path(tempfile.mkdtemp()) / "secret"
            sfile.write_bytes(secret)
            sfile.chmod(0o600)
            sargs = ("--secret-file", str(sfile))
        with served("--mode", "lockstep", *sargs) as address:
            for period in (False, True):
                with UdpPlantRunner(address, setup.reference, N, controller=K, period_lockstep=period,
                                    secret=secret) as runner:
                    res = runner.run_trial(u_ff)  # warm-up
                    for _ in range(args.repeats):
                        t0 = time.perf_counter()
                        res = runner.run_trial(u_ff)
                        udp_t[period].append(time.perf_counter() - t0)
                diff[period] = float(np.max(np.abs(res.e_fine - local.e_fine)))
        if args.secret:
            sfile.unlink()
            sfile.parent.rmdir()
        t_local = statistics.median(local_t)
        t_tick, t_period = statistics.median(udp_t[False]), statistics.median(udp_t[True])
        out["lockstep"] = {
            "in_process_wall_s_median": t_local,
            "in_process_ticks_per_s": n_ticks / t_local,
            "per_tick_wall_s_median": t_tick,
            "per_tick_ticks_per_s": n_ticks / t_tick,
            "per_tick_trials_per_s": 1 / t_tick,
            "per_period_wall_s_median": t_period,
            "per_period_ticks_per_s": n_ticks / t_period,
            "per_period_trials_per_s": 1 / t_period,
            "speedup_per_period_vs_per_tick": t_tick / t_period,
            "slowdown_per_tick_vs_in_process": t_tick / t_local,
            "slowdown_per_period_vs_in_process": t_period / t_local,
            "max_abs_diff_e_fine_vs_in_process": {"per_tick": diff[False], "per_period": diff[True]},
            "wall_s": {"in_process": local_t, "per_tick": udp_t[False], "per_period": udp_t[True]},
            "repeats": args.repeats,
            "protocol_version": 3, "sealed": bool(args.secret),
        }

    # ---------------------------------------------------------------- realtime
    if not args.skip_realtime:
        runs = []
        rt_trial = None
        for _ in range(args.rt_repeats):
            with served("--spin-us", str(args.spin_us)) as address:
                with PlantClient(address) as c:
                    c.connect()
                    time.sleep(0.3)
                    pkt = c.reset()
                    t0 = time.perf_counter()
                    while time.perf_counter() - t0 < args.rt_seconds:
                        pkt = c.exchange([0.0, 0.0, 0.0])
                    wall = time.perf_counter() - t0
                    st = c.stats()["realtime"]["since_reset"]
                st["wall_s"] = wall
                st["ticks_per_wall_s"] = pkt.tick / wall
                runs.append(st)
                if args.rt_trial and rt_trial is None:
                    with UdpPlantRunner(address, setup.reference, N, controller=K) as runner:
                        tr = runner.run_trial(u_ff)
                        st2 = runner.client.stats()["realtime"]["since_reset"]
                    rt_trial = {"aborted": tr.aborted, "abort_reason": tr.abort_reason,
                                "max_abs_diff_e_fine_vs_in_process": None if tr.aborted else
                                float(np.max(np.abs(tr.e_fine - local.e_fine))),
                                "commands_missing": st2["commands_missing"],
                                "missed_deadlines": st2["missed_deadlines"]}

        def med(key: str, sub: str | None = None) -> float:
            vals = [(r[key] if sub is None else r[key][sub]) for r in runs]
            return float(statistics.median(vals))

        out["realtime"] = {
            "seconds": args.rt_seconds,
            "spin_us": args.spin_us,
            "jitter_p50_us": med("jitter", "p50_us"),
            "jitter_p99_us": med("jitter", "p99_us"),
            "jitter_max_us": med("jitter", "max_us"),
            "missed_deadline_fraction": med("missed_deadline_fraction"),
            "command_missing_fraction": med("command_missing_fraction"),
            "ticks_per_wall_s": med("ticks_per_wall_s"),
            "repeats": args.rt_repeats,
            "runs": runs,
            "trial": rt_trial,
        }

    # ---------------------------------------------------------------- attack
    if args.attack:
        spins = sorted({0.0, args.spin_us if args.spin_us else 100.0})
        out["attack"] = attack_bench(args.attack_rounds, args.attack_seconds, args.attack_packets, spins,
                                     args.before)
    out["load_average_1min"] = os.getloadavg()[0]
    out["cpus"] = os.cpu_count()
    if (args.write_docs or args.docs_dir) and "lockstep" in out:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _docgen import write_fragment

        write_fragment("served-speed", docs_fragment(out), docs_dir=args.docs_dir)
    if not args.json:
        if "lockstep" in out:
            lk = out["lockstep"]
            print(f"{'lockstep, default 2 s trial':40s} {'ticks/s':>10} {'trials/s':>10}")
            print(f"{'in-process BeamEmulator.run':40s} {lk['in_process_ticks_per_s']:10.0f} "
                  f"{1 / lk['in_process_wall_s_median']:10.2f}")
            print(f"{'UDP lockstep, COMMAND per tick':40s} {lk['per_tick_ticks_per_s']:10.0f} "
                  f"{lk['per_tick_trials_per_s']:10.2f}")
            print(f"{'UDP lockstep, HOLD per period (8 ticks)':40s} {lk['per_period_ticks_per_s']:10.0f} "
                  f"{lk['per_period_trials_per_s']:10.2f}")
            print(f"  per period vs in process: {lk['slowdown_per_period_vs_in_process']:.2f}x ({_lockstep_verdict(lk)})")
            print(f"  per period vs per tick: {lk['speedup_per_period_vs_per_tick']:.2f}x; "
                  f"max |e(t) udp - in-process| = {lk['max_abs_diff_e_fine_vs_in_process']}")
        if "realtime" in out:
            rt = out["realtime"]
            print(f"\nrealtime, {args.rt_seconds:g} s at 1024 Hz (median of {args.rt_repeats}, spin {args.spin_us:g} us)")
            print(f"{'tick jitter p50 / p99 / max':40s} {rt['jitter_p50_us']:.1f} / {rt['jitter_p99_us']:.1f} / "
                  f"{rt['jitter_max_us']:.1f} us")
            print(f"{'missed deadlines':40s} {100 * rt['missed_deadline_fraction']:.3f} %")
            print(f"{'commands too late (held)':40s} {100 * rt['command_missing_fraction']:.3f} %")
            print(f"{'ticks per wall second':40s} {rt['ticks_per_wall_s']:.1f}")
            if rt["trial"]:
                print(f"{'realtime trial':40s} aborted={rt['trial']['aborted']} "
                      f"max|de(t)|={rt['trial']['max_abs_diff_e_fine_vs_in_process']}")
        if "attack" in out:
            print(f"\nattack: {args.attack_packets} hostile datagrams per run, {args.attack_rounds} rounds")
            print(f"{'server':32s} {'aborted base/attack':>20} {'p99 base/attack us':>20} {'pps':>8}")
            for k, v in out["attack"].items():
                print(f"{k:32s} {v['baseline_aborted']:>9}/{v['attacked_aborted']:<10} "
                      f"{v['baseline_jitter_p99_us_median'] or float('nan'):>9.0f}/"
                      f"{v['attacked_jitter_p99_us_median'] or float('nan'):<10.0f} {v['attack_pps_median'] or 0:8.0f}")
        print(f"(1-min load average {out['load_average_1min']:.2f} on {out['cpus']} CPUs: the machine is shared)\n")
    print(json.dumps(out, indent=2))
    if write:
        _fragment(out, load0, docs_dir)


def _fragment(out: dict, load0: float, docs_dir: str | None) -> None:
    """The fragment ``bench-server``: lockstep throughput against in-process, and the realtime run if any."""
    parts = []
    if "lockstep" in out:
        lk = out["lockstep"]
        rows = [["in process (`BeamEmulator.run`)", f"{lk['in_process_ticks_per_s']:,.0f}",
                 f"{1 / lk['in_process_wall_s_median']:.2f}", "1"],
                ["UDP lockstep, one COMMAND per tick", f"{lk['per_tick_ticks_per_s']:,.0f}",
                 f"{lk['per_tick_trials_per_s']:.2f}", f"{1 / lk['slowdown_per_tick_vs_in_process']:.2f}"],
                ["UDP lockstep, one HOLD per controller period", f"{lk['per_period_ticks_per_s']:,.0f}",
                 f"{lk['per_period_trials_per_s']:.2f}", f"{1 / lk['slowdown_per_period_vs_in_process']:.2f}"]]
        d = lk["max_abs_diff_e_fine_vs_in_process"]
        parts.append(f"The default beam trial ({out['trial']['n_ticks']} ticks) through a lockstep server on "
                     f"loopback, medians of {lk['repeats']} trials each:\n\n"
                     + markdown_table(["run", "ticks / s", "trials / s", "x in process"], rows)
                     + f"\n\nOne HOLD per period is {lk['speedup_per_period_vs_per_tick']:.2f}x one COMMAND per "
                     f"tick; max |e(t) served - in process|: {d['per_tick']:.3g} (per tick), {d['per_period']:.3g} "
                     "(per period).")
    if "realtime" in out:
        rt = out["realtime"]
        parts.append(f"Realtime, {rt['seconds']:g} s at 1024 Hz against a zero-command client (median of "
                     f"{rt['repeats']}, spin {rt['spin_us']:g} us): tick jitter p50 / p99 / max "
                     f"{rt['jitter_p50_us']:.1f} / {rt['jitter_p99_us']:.1f} / {rt['jitter_max_us']:.1f} us, missed "
                     f"deadlines {100 * rt['missed_deadline_fraction']:.3f} %, commands too late "
                     f"{100 * rt['command_missing_fraction']:.3f} % (a loaded shared machine: read the jitter with "
                     "the load).")
    parts.append(f"1-min load {load0:.1f} at the start, {out['load_average_1min']:.1f} at the end.")
    write_fragment("bench-server", "\n\n".join(parts), docs_dir=docs_dir)


if __name__ == "__main__":
    main()
