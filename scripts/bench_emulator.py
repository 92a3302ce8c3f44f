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
  too; ratio = loop / user loop.
* ``batched``: ``--batch`` such trials (different noise seeds) one after the other in
  process against the same trials through :class:`hil.loop.BatchedRunner` with
  ``--workers`` threads, alternating; speed-up = sequential / batched wall time. The
  trials are checked to be bit-identical.

Usage: ``python scripts/bench_emulator.py [--repeats 7] [--batch 8] [--workers 2] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import mujoco
import numpy as np


def _setup(noise: float = 0.0):
    from hil.plant.io import SensorModel
    from hil.campaign.setup import TrialSetup, nominal_theta

    setup = TrialSetup.build(sensor=SensorModel(resolution=1e-6, noise_std=noise))
    u_ff = setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))
    return setup, u_ff


def _user_loop(model, K, r: np.ndarray, u_ff: np.ndarray, fine: int, substeps: int, Tu: np.ndarray,
               Ty: np.ndarray, sensors: np.ndarray) -> np.ndarray:
    """The loop a user would write around MuJoCo: 128 Hz numpy controller, ZOH over ``fine`` 1024 Hz ticks."""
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
    loop, raw, user = [], [], []
    runner.run_emulator_trial(u_ff)  # warm-up
    for _ in range(repeats):
        t0 = time.perf_counter()
        runner.run_emulator_trial(u_ff)
        loop.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        _user_loop(core.model, K, r, u_ff, runner.fine, core.substeps, Tu, Ty, core.sensor_index)
        user.append(time.perf_counter() - t0)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=["overhead", "batched"], default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res: dict = {"load_average_1min_start": os.getloadavg()[0]}
    if args.only in (None, "batched"):
        res["batched"] = bench_batched(max(3, args.repeats // 2), args.batch, args.workers)
    if args.only in (None, "overhead"):
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
        res["overhead"] = bench_overhead(args.repeats)
    res["load_average_1min_end"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(res, indent=2))
        return
    if "overhead" in res:
        o = res["overhead"]
        print(f"in-process trial: {o['real_time_factor']:.1f}x real time; loop overhead over raw mj_step "
              f"{100 * o['loop_overhead_median']:.1f} % (median of {o['repeats']} interleaved pairs; "
              f"{o['us_per_physics_step_raw']:.2f} us per raw physics step)")
        print(f"in-process trial / the loop a user would write (same model, numpy controller at 128 Hz, ZOH): "
              f"{o['loop_over_user_loop_median']:.2f}x (median of {o['repeats']} interleaved pairs)")
    if "batched" in res:
        b = res["batched"]
        print(f"batched runner: {b['speedup_median']:.2f}x the trials per second of in-process "
              f"({b['batch']} trials, {b['workers']} workers; {b['batched_trials_per_s']:.1f} vs "
              f"{b['sequential_trials_per_s']:.1f} trials/s); bit-identical: {b['bit_identical']}")
    print(f"(1-min load average {res['load_average_1min_start']:.2f} -> {res['load_average_1min_end']:.2f}: "
          "the machine is shared; quote the ratios)")


if __name__ == "__main__":
    main()
