#!/usr/bin/env python3
"""Benchmark the FMU of the beam: trials per second against the in-process plant, and where the time goes.

The default paper-like trial (2 s, 256 controller samples, 2048 I/O ticks, PD + notch feedback,
rigid-body feedforward) run, interleaved, ``--repeats`` times each. Everything runs in this one
process and thread (FMPy loads the FMU, whose Python slave runs in this interpreter), so the times
are the process's CPU time (``time.process_time``): on a shared, loaded machine the wall clock
mostly measures the other processes. Medians; the ratios are the result; the 1-min load is
printed before and after:

* ``inprocess``: :class:`hil.loop.EmulatorRunner` on the plant core;
* ``plant_fmi``: the same runner on ``--plant fmi://beam.fmu`` (:class:`hil.fmi.port.FmiPort`: per
  controller period one ``fmi2SetReal``, one ``fmi2DoStep`` of 8 ticks and one ``fmi2GetReal`` of the
  FMU's ``*_ticks[j]`` locals, so every tick's reading is recorded); ``plant_fmi_tick``: the port
  stepping one tick at a time (``per_tick``, the path of a foreign FMU); their trials are checked to
  equal the in-process ones bit for bit;
* ``fmpy_tick``: the FMU driven by FMPy's own API (``setReal`` / ``doStep`` / ``getReal``) at 1024 Hz with
  the project's controller block at 128 Hz (an external tool that records every tick);
* ``fmpy_period``: the same with one ``doStep`` of 8 ticks per controller sample (a tool stepping at the
  controller's rate: it sees the sample ticks only);
* ``simulate_fmu``: FMPy's ``simulate_fmu`` of the trial, open loop, with its currents as input table and
  an output every tick.

The breakdown per tick, for steps of 1 and of 8 ticks (medians of 2048-tick runs, CPU time): the
plant core alone (``PlantCore.advance`` and ``measured_now``), the FMU's Python slave called directly
(``do_step`` + ``get_real`` of what the port reads, no FMI), and the port through FMI (pythonfmu's
wrapper, ctypes and the port on top of the slave).

Usage: ``python scripts/bench_fmi.py [--repeats 5] [--json] [--small] [--write-docs | --docs-dir DIR]``

``--write-docs`` writes the ratios and the breakdown into ``docs/generated/bench-fmi.md``
(``--docs-dir DIR``: into DIR); ``--small`` is ``--repeats 1`` (the tests).

Each FMU ratio is printed next to issue 34's target for the FMU at the controller rate (at least
:data:`TARGET_FMU` of the in-process trials per second; the ways that step the FMU once per controller
period: ``plant_fmi`` and ``fmpy_period``). ``--write-docs`` writes ``docs/generated/fmi-speed.md``
(``--docs-dir DIR``: into DIR).

"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import add_docs_options, docs_target, markdown_table, write_fragment  # noqa: E402


def _setup():
    from hil.campaign.setup import TrialSetup, nominal_theta

    setup = TrialSetup.build()
    return setup, setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))


def _fmpy_trial(fmu_path: Path, md, unzip: str, setup, u_ff, period: bool) -> float:
    """One closed-loop trial driven through FMPy's FMU2Slave API; wall seconds."""
    from fmpy.fmi2 import FMU2Slave

    from hil.loop.controller import ControllerBlock

    mach = setup.emulator.machine
    ctrl = ControllerBlock(setup.feedback.K, mach, tick=mach.tick, Ts=setup.emulator.Ts)
    r, _ = ctrl.reference_samples(setup.reference, setup.n_samples)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    u_vr, s_vr = [vr[a] for a in mach.actuator_names], [vr[s] for s in mach.sensor_names]
    F, tick = ctrl.ticks_per_sample, mach.tick
    t0 = time.process_time()
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0, stopTime=setup.n_samples * F * tick)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    ctrl.start(r, u_ff)
    meas, i = fmu.getReal(s_vr), 0
    for k in range(setup.n_samples):
        fmu.setReal(u_vr, [float(c) for c in ctrl.sample(k, meas)])
        if period:
            fmu.doStep(i * tick, F * tick)
            i += F
            meas = fmu.getReal(s_vr)
        else:
            for _ in range(F):  # every tick's reading, as the record of a trial needs
                fmu.doStep(i * tick, tick)
                i += 1
                meas = fmu.getReal(s_vr)
    fmu.terminate()
    fmu.freeInstance()
    return time.process_time() - t0


def _simulate(fmu_path: Path, commands: list, n_ticks: int, tick: float) -> float:
    from fmpy import simulate_fmu

    table = np.zeros(len(commands), dtype=[("time", float), ("u1", float), ("u2", float), ("u3", float)])
    table["time"] = [i * tick for i, _ in commands]
    for j in range(3):
        table[f"u{j + 1}"] = [c[j] for _, c in commands]
    t0 = time.process_time()
    simulate_fmu(str(fmu_path), stop_time=n_ticks * tick, output_interval=tick, input=table,
                 output=[f"s{i}" for i in range(1, 6)])
    return time.process_time() - t0


def bench_trials(fmu_path: Path, repeats: int) -> dict:
    """Trials per second of each way (module docstring) and the equality of the FMU's trials."""
    from fmpy import extract, read_model_description

    from hil.fmi.plant import open_fmi_plant
    from hil.loop import EmulatorRunner
    from hil.loop.ports import CorePort

    setup, u_ff = _setup()
    emu = setup.emulator
    inproc = EmulatorRunner(emu, setup.reference, setup.n_samples, controller=setup.feedback.K)
    port = open_fmi_plant(f"fmi://{fmu_path}", {}, emu.machine)
    on_fmu = EmulatorRunner(port, setup.reference, setup.n_samples, controller=setup.feedback.K, Ts=emu.Ts)
    port1 = open_fmi_plant(f"fmi://{fmu_path}", {}, emu.machine)
    port1.per_tick = True
    on_fmu1 = EmulatorRunner(port1, setup.reference, setup.n_samples, controller=setup.feedback.K, Ts=emu.Ts)
    md = read_model_description(str(fmu_path))
    unzip = extract(str(fmu_path))

    commands: list = []

    class _Rec(CorePort):
        def __init__(self, core):
            super().__init__(core)
            self.hold = lambda c, n: (commands.append((core.tick_index, list(c))), self._hold(c, n))[1]

    emu.run(setup.reference, setup.n_samples, u_ff=u_ff, controller=setup.feedback.K, port=_Rec(emu.core))
    n_ticks = setup.n_samples * emu.ticks_per_sample

    def timed(f):
        t0 = time.process_time()
        out = f()
        return time.process_time() - t0, out

    ways = {
        "inprocess": lambda: timed(lambda: inproc.run_emulator_trial(u_ff)),
        "plant_fmi": lambda: timed(lambda: on_fmu.run_emulator_trial(u_ff)),
        "plant_fmi_tick": lambda: timed(lambda: on_fmu1.run_emulator_trial(u_ff)),
        "fmpy_tick": lambda: (_fmpy_trial(fmu_path, md, unzip, setup, u_ff, period=False), None),
        "fmpy_period": lambda: (_fmpy_trial(fmu_path, md, unzip, setup, u_ff, period=True), None),
        "simulate_fmu": lambda: (_simulate(fmu_path, commands, n_ticks, emu.tick), None),
    }
    for f in ways.values():  # warm-up (imports, the FMU's first instantiation)
        f()
    times: dict[str, list[float]] = {k: [] for k in ways}
    equal = True
    for _ in range(repeats):
        last = {}
        for name, f in ways.items():
            dt, tr = f()
            times[name].append(dt)
            last[name] = tr
        a = last["inprocess"]
        equal &= all(np.array_equal(getattr(a, k), getattr(last[b], k), equal_nan=True)
                     for k in ("e", "e_fine", "sensors_fine", "sensors_true_fine", "currents", "u")
                     for b in ("plant_fmi", "plant_fmi_tick"))
    on_fmu.close()
    on_fmu1.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"median_s": med, "trials_per_s": {k: 1.0 / v for k, v in med.items()},
            "ratio_to_inprocess": {k: med["inprocess"] / v for k, v in med.items() if k != "inprocess"},
            "plant_fmi_equals_inprocess": bool(equal), "repeats": repeats}


def bench_breakdown(fmu_path: Path, repeats: int) -> dict:
    """CPU microseconds per tick for steps of 1 and 8 ticks: the plant core alone, the FMU's slave
    in Python (no FMI), the port through FMI (module docstring)."""
    from hil.fmi.port import FmiPort
    from hil.fmi.slave import MachineSlave
    from hil.fmi.variables import tick_name
    from hil.plant.core import PlantCore

    res = Path(tempfile.mkdtemp(prefix="bench_fmi_")) / "fmu"
    zipfile.ZipFile(fmu_path).extractall(res)
    sys.path.insert(0, str(res / "resources"))
    cur, n = [0.01, -0.01, 0.0], 2048
    core = PlantCore()
    ports = {1: FmiPort(fmu_path, per_tick=True), 8: FmiPort(fmu_path)}
    slave0 = MachineSlave(instance_name="b", resources=str(res / "resources"))
    vr = {v.name: i for i, v in enumerate(slave0.table)}
    outs = [vr[f"s{k}{x}"] for x in ("", "_true") for k in range(1, 6)] + [vr[f"u{k}_applied"] for k in (1, 2, 3)]
    block = [vr[tick_name(f"s{k}{x}", j)] for j in range(1, 9) for x in ("", "_true") for k in range(1, 6)]

    def physics(m):
        core.start(0, capacity=n)
        t0 = time.process_time()
        for _ in range(n // m):
            core.advance(cur, m)
            core.measured_now()
        return time.process_time() - t0

    def slave(m):
        s = MachineSlave(instance_name="b", resources=str(res / "resources"))
        s.setup_experiment(0.0, n * core.tick_s, None)
        s.exit_initialization_mode()
        s.set_real([0, 1, 2], cur)
        vrs = outs if m == 1 else block
        t0 = time.process_time()
        for i in range(n // m):
            s.do_step(i * m * core.tick_s, m * core.tick_s)
            s.get_real(vrs)
        return time.process_time() - t0

    def fmi(m):
        port = ports[m]
        port.start(0, capacity=n)
        t0 = time.process_time()
        for _ in range(n // m):
            port.hold(cur, m)
        return time.process_time() - t0

    keys = [(name, m) for m in (1, 8) for name in ("core", "slave_python", "port_fmi")]
    fns = {"core": physics, "slave_python": slave, "port_fmi": fmi}
    out: dict[tuple, list[float]] = {k: [] for k in keys}
    for name, m in keys:
        fns[name](m)
    for _ in range(repeats):
        for name, m in keys:
            out[(name, m)].append(fns[name](m) / n * 1e6)
    for p in ports.values():
        p.close()
    return {f"{name}_step{m}": statistics.median(v) for (name, m), v in out.items()}


#: Issue 34's target: the FMU stepped at the controller rate at least this share of in-process trials per second.
TARGET_FMU = 0.8
#: The ways that step the FMU once per controller period (the target's ways).
AT_CONTROLLER_RATE = ("plant_fmi", "fmpy_period")


def _target(k: str, ratio: float) -> str:
    if k not in AT_CONTROLLER_RATE:
        return ""
    return f"target >= {TARGET_FMU:g}x: {'met' if ratio >= TARGET_FMU else 'not met'}"


def docs_fragment(out: dict) -> str:
    """``fmi-speed.md``: each way's CPU per trial, its ratio and the target, with the load."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _docgen import markdown_table

    t = out["trials"]
    rows = [[k, f"{v * 1e3:.1f}", f"{1 / v:.2f}", "" if k == "inprocess" else f"{t['ratio_to_inprocess'][k]:.2f}x",
             "" if k == "inprocess" else _target(k, t["ratio_to_inprocess"][k])] for k, v in t["median_s"].items()]
    return (f"The default 2 s trial, medians of {t['repeats']} interleaved runs, CPU time of the one process; "
            f"1-min load {out['load_1min_before']:.1f} before, {out['load_1min_after']:.1f} after. The "
            f"`--plant fmi://` trials equal the in-process ones bit for bit: {t['plant_fmi_equals_inprocess']}.\n\n"
            + markdown_table(["way", "CPU per trial [ms]", "trials/s", "over in process", "issue 34"], rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="interleaved runs of each way (>= 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--small", action="store_true", help="--repeats 1 (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args(argv)
    if args.small:
        args.repeats = 1
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1; got {args.repeats}")
    write, docs_dir = docs_target(ap, args)
    from hil.fmi.build import build_fmu

    load0 = os.getloadavg()[0]
    fmu_path = build_fmu(Path(tempfile.mkdtemp(prefix="bench_fmi_")) / "beam.fmu")
    out = {"load_1min_before": load0, "trials": bench_trials(fmu_path, args.repeats),
           "breakdown": bench_breakdown(fmu_path, args.repeats), "load_1min_after": os.getloadavg()[0]}
    if write:
        _fragment(out, args.repeats, docs_dir)
    if write:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _docgen import write_fragment

        write_fragment("fmi-speed", docs_fragment(out), docs_dir=args.docs_dir)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    t = out["trials"]
    print(f"1-min load {out['load_1min_before']:.2f} before, {out['load_1min_after']:.2f} after; "
          f"medians of {args.repeats} interleaved 2 s trials, CPU time")
    for k, v in t["median_s"].items():
        ratio = "" if k == "inprocess" else f"   {t['ratio_to_inprocess'][k]:.2f} x in-process"
        if k in AT_CONTROLLER_RATE:
            ratio += f" ({_target(k, t['ratio_to_inprocess'][k])})"
        print(f"{k:14s} {v * 1e3:8.1f} ms CPU/trial  {1 / v:6.2f} trials/s{ratio}")
    print(f"--plant fmi:// trials (both paths) equal the in-process ones: {t['plant_fmi_equals_inprocess']}")
    b = out["breakdown"]
    for m in (1, 8):
        c, sl, pf = b[f"core_step{m}"], b[f"slave_python_step{m}"], b[f"port_fmi_step{m}"]
        print(f"CPU per tick, steps of {m} tick{'s' if m > 1 else ''}: plant core {c:.1f} us; FMU slave in Python "
              f"{sl:.1f} us (+{sl - c:.1f}: its outputs); through FMI {pf:.1f} us (+{pf - sl:.1f}: pythonfmu's "
              "wrapper, ctypes, the port)")
    return 0


_WAYS = {"plant_fmi": "`--plant fmi://` (one `fmi2DoStep` of 8 ticks per period)",
         "plant_fmi_tick": "`--plant fmi://`, one tick per `fmi2DoStep` (a foreign FMU's path)",
         "fmpy_tick": "FMPy's API, `doStep` per tick, the controller at 128 Hz",
         "fmpy_period": "FMPy's API, one `doStep` of 8 ticks per controller sample",
         "simulate_fmu": "FMPy's `simulate_fmu`, open loop, an output every tick"}


def _fragment(out: dict, repeats: int, docs_dir: str | None) -> None:
    """The fragment ``bench-fmi``: trials per second against in-process, and CPU per tick."""
    t, b = out["trials"], out["breakdown"]
    rows = [["in process (`hil.loop.EmulatorRunner`)", f"{1e3 * t['median_s']['inprocess']:.0f}", "1"]]
    rows += [[_WAYS.get(k, k), f"{1e3 * t['median_s'][k]:.0f}", f"{t['ratio_to_inprocess'][k]:.2f}"]
             for k in t["median_s"] if k != "inprocess"]
    br = [[f"{m}", f"{b[f'core_step{m}']:.1f}", f"{b[f'slave_python_step{m}']:.1f}", f"{b[f'port_fmi_step{m}']:.1f}"]
          for m in (1, 8)]
    body = (f"The beam's FMU against the in-process plant: the default 2 s trial, CPU time (one process and thread), "
            f"medians of {repeats} interleaved runs; 1-min load {out['load_1min_before']:.1f} before, "
            f"{out['load_1min_after']:.1f} after:\n\n"
            + markdown_table(["way", "CPU ms per trial", "trials / s, x in process"], rows)
            + f"\n\n`--plant fmi://` trials equal the in-process ones bit for bit: {t['plant_fmi_equals_inprocess']}. "
            "CPU per tick (us), medians of 2048-tick runs:\n\n"
            + markdown_table(["ticks per step", "plant core", "FMU slave in Python (no FMI)", "through FMI (the port)"],
                             br))
    write_fragment("bench-fmi", body, docs_dir=docs_dir)


if __name__ == "__main__":
    sys.exit(main())
