#!/usr/bin/env python3
"""Benchmark the emulator: loop overhead over raw mj_step, and the batched runner's speed-up.

Two measurements, each as medians of interleaved runs (the machines are shared: the
ratios, not the seconds, are the result):

* ``overhead``: the default paper-like trial (2 s, PD + notch feedback, rigid-body
  feedforward, 1 um quantisation) in process (:class:`hil.loop.EmulatorRunner`) against
  one raw ``mujoco.mj_step(model, data, nstep)`` call for the same number of physics
  steps on the same model, alternating; overhead = loop / raw - 1 (pinned to one core);
  and against the loop a user would write (``user_loop``: the same MJCF model, 1024 Hz
  ticks of ``substeps`` physics steps each, a numpy state-space controller with the same
  K at 128 Hz held over 8 ticks, the sensor readings stored at every tick), alternating
  too; ratio = loop / user loop. That loop stores ``sensordata`` after each ``mj_step``: MuJoCo
  computes sensors in the forward pass that starts a step, so its readings are the state one physics
  step before the tick. ``user_loop_exact`` is the same loop with the reading of the tick itself
  (``mj_forward`` before each read: RK4 has no ``mj_step1`` / ``mj_step2`` split, whose second half
  integrates with Euler), what the emulator's readings are; ratio = loop / that loop.
* ``batched``: ``--batch`` such trials (different noise seeds) one after the other in
  process against the same trials through :class:`hil.loop.BatchedRunner` with
  ``--workers`` threads, alternating; speed-up = sequential / batched wall time. The
  trials are checked to be bit-identical.

* ``machines``: every machine folder's default trial (its ``[reference]``, rigid-body
  feedforward, its committed integrator and step) on one core: simulated time over the median
  wall time of ``emulator.run``, the real-time factor at the machine's tick.

Usage: ``python scripts/bench_emulator.py [--repeats 7] [--batch 8] [--workers 2] [--only ...] [--json]
[--write-docs | --docs-dir DIR] [--small]``; ``--write-docs`` writes ``docs/generated/bench-emulator.md``
(``--docs-dir``: into DIR), ``--small`` is a quick check (2 repeats, a batch of 2).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import markdown_table, write_fragment  # noqa: E402


def _setup(noise: float = 0.0):
    from hil.plant.io import SensorModel
    from hil.campaign.setup import TrialSetup, nominal_theta

    setup = TrialSetup.build(sensor=SensorModel(resolution=1e-6, noise_std=noise))
    u_ff = setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))
    return setup, u_ff


def _user_loop(model, K, r: np.ndarray, u_ff: np.ndarray, fine: int, substeps: int, Tu: np.ndarray,
               Ty: np.ndarray, sensors: np.ndarray, exact: bool = False) -> np.ndarray:
    """The loop a user would write around MuJoCo: 128 Hz numpy controller, ZOH over ``fine`` 1024 Hz ticks
    (``exact``: ``mj_forward`` before each reading, so that it is the state at the tick, not a step before)."""
    d = mujoco.MjData(model)
    Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in K)
    x = np.zeros(Ak.shape[0])
    N = r.shape[0]
    out = np.empty((N * fine, sensors.size))
    for k in range(N):
        e = r[k] - Ty @ d.sensordata[sensors[:2]]
        u = Ck @ x + Dk @ e + u_ff[k]
        x = Ak @ x + Bk @ e
        d.ctrl[:2] = Tu @ u
        for i in range(fine):
            mujoco.mj_step(model, d, substeps)
            if exact:
                mujoco.mj_forward(model, d)
            out[k * fine + i] = d.sensordata[sensors]
    return out


def bench_overhead(repeats: int) -> dict:
    from hil.loop import EmulatorRunner

    setup, u_ff = _setup()
    runner = EmulatorRunner(setup.emulator, setup.reference, setup.n_samples, controller=setup.feedback.K)
    core = runner.core
    n_steps = setup.n_samples * runner.fine * core.substeps
    from hil.loop.controller import controller_matrices
    from hil.models.flexible_beam.beam_mjcf import decoupling_matrices

    Tu, Ty = decoupling_matrices(setup.emulator.params)
    K = controller_matrices(setup.feedback.K, runner.Ts)
    r = setup.reference(np.arange(setup.n_samples) * runner.Ts)
    loop, raw, user, loop_cpu, user_cpu, exact_cpu = [], [], [], [], [], []
    runner.run_emulator_trial(u_ff)  # warm-up
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        runner.run_emulator_trial(u_ff)
        loop.append(time.perf_counter() - t0)
        loop_cpu.append(time.thread_time() - c0)
        t0, c0 = time.perf_counter(), time.thread_time()
        _user_loop(core.model, K, r, u_ff, runner.fine, core.substeps, Tu, Ty, core.sensor_index)
        user.append(time.perf_counter() - t0)
        user_cpu.append(time.thread_time() - c0)
        c0 = time.thread_time()
        _user_loop(core.model, K, r, u_ff, runner.fine, core.substeps, Tu, Ty, core.sensor_index, exact=True)
        exact_cpu.append(time.thread_time() - c0)
        core.start(0)
        core.data.ctrl[:] = 0.01
        t0 = time.perf_counter()
        mujoco.mj_step(core.model, core.data, n_steps)
        raw.append(time.perf_counter() - t0)
    ratios = [a / b - 1.0 for a, b in zip(loop, raw)]
    sim = setup.n_samples * runner.Ts
    return {
        "simulated_s": sim, "physics_steps": n_steps, "substeps_per_tick": core.substeps,
        "loop_wall_s_median": statistics.median(loop), "raw_mj_step_wall_s_median": statistics.median(raw),
        "loop_overhead_median": statistics.median(ratios),
        "loop_overhead_of_medians": statistics.median(loop) / statistics.median(raw) - 1.0,
        "user_loop_wall_s_median": statistics.median(user),
        "loop_over_user_loop_median": statistics.median(a / b for a, b in zip(loop, user)),
        "loop_over_user_loop_cpu_median": statistics.median(a / b for a, b in zip(loop_cpu, user_cpu)),
        "loop_over_exact_user_loop_cpu_median": statistics.median(a / b for a, b in zip(loop_cpu, exact_cpu)),
        "loop_cpu_s_median": statistics.median(loop_cpu), "user_loop_cpu_s_median": statistics.median(user_cpu),
        "real_time_factor": sim / statistics.median(loop),
        "us_per_physics_step_raw": 1e6 * statistics.median(raw) / n_steps, "repeats": repeats,
    }


def bench_batched(repeats: int, batch: int, workers: int) -> dict:
    from hil.loop import BatchedRunner, EmulatorRunner
    from hil.plant.core import PlantCore

    setup, u_ff = _setup(noise=1e-7)
    emu = setup.emulator
    cores = [PlantCore(sensor=emu.sensor) for _ in range(batch)]
    seq = EmulatorRunner(cores[0], setup.reference, setup.n_samples, controller=setup.feedback.K)
    seq_t, bat_t = [], []
    identical = True
    with BatchedRunner(workers) as br:
        br.run_same(cores, setup.feedback.K, setup.reference, setup.n_samples, [u_ff] * batch, range(batch))
        for _ in range(repeats):
            t0 = time.perf_counter()
            ref = []
            for j in range(batch):
                seq.trial_index = j
                ref.append(seq.run_emulator_trial(u_ff))
            seq_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            got = br.run_same(cores, setup.feedback.K, setup.reference, setup.n_samples, [u_ff] * batch,
                              range(batch))
            bat_t.append(time.perf_counter() - t0)
            identical &= all(np.array_equal(a.sensors_fine, b.sensors_fine, equal_nan=True)
                             and np.array_equal(a.e_fine, b.e_fine, equal_nan=True) for a, b in zip(ref, got))
    sp = [a / b for a, b in zip(seq_t, bat_t)]
    return {"batch": batch, "workers": workers, "sequential_wall_s_median": statistics.median(seq_t),
            "batched_wall_s_median": statistics.median(bat_t), "speedup_median": statistics.median(sp),
            "sequential_trials_per_s": batch / statistics.median(seq_t),
            "batched_trials_per_s": batch / statistics.median(bat_t), "bit_identical": bool(identical),
            "repeats": repeats}


def bench_machines(repeats: int) -> dict:
    """Each machine's default trial on one core: the real-time factor at its tick (module docstring)."""
    from hil.campaign.setup import TrialSetup, nominal_theta
    from hil.model.machine import load_machine

    root = Path(__file__).resolve().parents[1] / "hil" / "models"
    out = {}
    for folder in sorted(d for d in root.iterdir() if (d / "machine.toml").is_file()):
        mach = load_machine(folder.name)
        ref = {k: float(v) for k, v in mach.reference.items()}
        st = TrialSetup.build(machine=mach, bounds={k: ref[k] for k in ("distance", "v_max", "a_max", "j_max", "s_max")
                                                    if k in ref},
                              duration=ref.get("duration", 2.0), t_start=ref.get("t_start", 0.25))
        u_ff = st.structure.feedforward(st.Psi, nominal_theta(st.structure, mach))
        m = st.emulator.machine.load_mujoco()
        d = mujoco.MjData(m)
        n_steps = int(round(st.n_samples * st.emulator.Ts / m.opt.timestep))
        walls, raws, cpus = [], [], []
        for _ in range(repeats + 1):  # interleaved: the trial, then raw mj_step for its number of steps
            t0, c0 = time.perf_counter(), time.thread_time()
            st.emulator.run(st.reference, st.n_samples, u_ff=u_ff, controller=st.feedback.K)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.thread_time() - c0)
            mujoco.mj_resetData(m, d)
            c0 = time.thread_time()
            mujoco.mj_step(m, d, n_steps)
            raws.append(time.thread_time() - c0)
        sim = st.n_samples * st.emulator.Ts
        integ = {int(v): k for k, v in mujoco.mjtIntegrator.__members__.items()}[int(m.opt.integrator)]
        out[folder.name] = {"tick_hz": 1.0 / mach.tick, "integrator": integ.removeprefix("mjINT_"),
                            "timestep_s": float(m.opt.timestep), "simulated_s": sim,
                            "wall_s_median": statistics.median(walls[1:]),
                            "real_time_factor": sim / statistics.median(walls[1:]),
                            "cpu_real_time_factor": sim / statistics.median(cpus[1:]),
                            "raw_physics_share": statistics.median(r / c for r, c in zip(raws[1:], cpus[1:])),
                            "raw_real_time_factor": sim / statistics.median(raws[1:]), "nv": int(m.nv),
                            "repeats": repeats}
    return out


def docs_body(res: dict) -> str:
    """The Markdown of ``docs/generated/bench-emulator.md`` from a result (:func:`main`)."""
    rows = []
    if "overhead" in res:
        o = res["overhead"]
        rows.append(["in-process default beam trial over one raw `mj_step` call (same steps)",
                     f"+{100 * o['loop_overhead_median']:.1f} % wall; {o['real_time_factor']:.1f}x real time; "
                     f"{o['us_per_physics_step_raw']:.2f} us per raw step", "`--only overhead`"])
        rows.append(["in-process trial / the loop a user would write (same model, integrator and step)",
                     f"{o['loop_over_user_loop_median']:.2f}x the wall time, {o['loop_over_user_loop_cpu_median']:.2f}x "
                     "the CPU time (below 1: faster); that loop's readings are one physics step before the tick",
                     "`--only overhead`"])
        rows.append(["in-process trial / the same user loop with the reading of the tick (`mj_forward` before each read)",
                     f"{o['loop_over_exact_user_loop_cpu_median']:.2f}x the CPU time", "`--only overhead`"])
    if "batched" in res:
        b = res["batched"]
        rows.append([f"batched runner, {b['batch']} trials, {b['workers']} workers, over in-process",
                     f"{b['speedup_median']:.2f}x the trials per second; bit-identical: {b['bit_identical']}",
                     "`--only batched`"])
    for name, m in res.get("machines", {}).items():
        rows.append([f"`{name}` default trial on one core ({m['integrator']} at {m['timestep_s']:.4g} s, "
                     f"tick {m['tick_hz']:g} Hz, {m['nv']} dof)",
                     f"{m['real_time_factor']:.1f}x real time (wall), {m['cpu_real_time_factor']:.1f}x in CPU time; "
                     f"the raw physics (mj_step alone) is {100 * m['raw_physics_share']:.0f} % of the CPU time "
                     f"({m['raw_real_time_factor']:.1f}x real time alone)",
                     "`--only machines`"])
    return (markdown_table(["what", "measured (medians of interleaved runs)", "`python scripts/bench_emulator.py`"],
                           rows)
            + f"\n\n1-min load {res['load_average_1min_start']:.1f} at the start, "
              f"{res['load_average_1min_end']:.1f} at the end (a shared machine: quote the ratios).")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=["overhead", "batched", "machines"], default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-docs", action="store_true", help="write docs/generated/bench-emulator.md")
    ap.add_argument("--docs-dir", default=None, help="write the fragment into this folder")
    ap.add_argument("--small", action="store_true", help="a quick check: 2 repeats, a batch of 2")
    args = ap.parse_args()
    for flag, v in (("--repeats", args.repeats), ("--batch", args.batch), ("--workers", args.workers)):
        if v < 1:
            ap.error(f"{flag} must be >= 1; got {flag} {v}")
    if args.small:
        args.repeats, args.batch = min(args.repeats, 2), min(args.batch, 2)
    res: dict = {"load_average_1min_start": os.getloadavg()[0]}
    if args.only in (None, "batched"):
        res["batched"] = bench_batched(max(3, args.repeats // 2), args.batch, args.workers)
    if args.only in (None, "overhead"):
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
        res["overhead"] = bench_overhead(args.repeats)
    if args.only in (None, "machines"):
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
        res["machines"] = bench_machines(args.repeats)
    res["load_average_1min_end"] = os.getloadavg()[0]
    if args.write_docs or args.docs_dir:
        write_fragment("bench-emulator", docs_body(res), docs_dir=args.docs_dir)
    if args.json:
        print(json.dumps(res, indent=2))
        return
    for name, m in res.get("machines", {}).items():
        print(f"{name}: {m['real_time_factor']:.1f}x real time (wall; {m['cpu_real_time_factor']:.1f}x in CPU time) "
              f"at its {m['tick_hz']:g} Hz tick, one core "
              f"({m['integrator']} at {m['timestep_s']:.4g} s)")
    if "overhead" in res:
        o = res["overhead"]
        print(f"in-process trial: {o['real_time_factor']:.1f}x real time; loop overhead over raw mj_step "
              f"{100 * o['loop_overhead_median']:.1f} % (median of {o['repeats']} interleaved pairs; "
              f"{o['us_per_physics_step_raw']:.2f} us per raw physics step)")
        print(f"in-process trial / the loop a user would write (same model, numpy controller at 128 Hz, ZOH): "
              f"{o['loop_over_user_loop_median']:.2f}x wall, {o['loop_over_user_loop_cpu_median']:.2f}x CPU time "
              f"(median of {o['repeats']} interleaved pairs)")
        print(f"in-process trial / the user loop with the reading of the tick (mj_forward before each read): "
              f"{o['loop_over_exact_user_loop_cpu_median']:.2f}x CPU time")
    if "batched" in res:
        b = res["batched"]
        print(f"batched runner: {b['speedup_median']:.2f}x the trials per second of in-process "
              f"({b['batch']} trials, {b['workers']} workers; {b['batched_trials_per_s']:.1f} vs "
              f"{b['sequential_trials_per_s']:.1f} trials/s); bit-identical: {b['bit_identical']}")
    print(f"(1-min load average {res['load_average_1min_start']:.2f} -> {res['load_average_1min_end']:.2f}: "
          "the machine is shared; quote the ratios)")


if __name__ == "__main__":
    main()
