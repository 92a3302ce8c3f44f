#!/usr/bin/env python3
"""Where the in-process loop's overhead over raw ``mj_step`` goes (wall clock, interleaved).

On the default paper-like trial (plant core + controller block, PD + notch feedback,
rigid-body feedforward, 1 um quantisation), interleaved over ``--repeats`` rounds:

* ``raw``: one ``mujoco.mj_step(model, data, nstep)`` for the trial's physics steps;
* ``replay``: the trial's own controls (read off its tape) through the same per-tick
  sequence of ``mj_step2`` / ``mj_step(substeps)`` / ``mj_step1`` calls as
  :meth:`hil.plant.core.PlantCore._physics`, with no other Python in between: the cost of
  reading the sensors at every tick and switching the command at every sample;
* ``rollout``: the same controls through MuJoCo's own C loop, one ``mujoco.rollout``
  call per sample (``F * substeps`` steps from the sample's state, every step's sensors
  recorded): what a compiled per-tick loop would cost;
* ``loop``: the in-process trial (:meth:`hil.loop.EmulatorRunner.run_emulator_trial`).

and, separately, the per-sample Python of the loop with MuJoCo's step functions replaced by
no-ops (the controller sample, the hold's own Python, the stroke scan, ``measured_now``).

Usage: ``python scripts/bench_overhead_breakdown.py [--repeats 9] [--json] [--write-docs | --docs-dir DIR]``

``--write-docs`` writes the fragment ``docs/generated/bench-overhead-breakdown.md`` (``--docs-dir DIR``:
into DIR); ``--small`` is ``--repeats 1`` (the tests).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil

import argparse
import json
import statistics
import time
import types

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import add_docs_options, docs_target, load_text, markdown_table, write_fragment  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--small", action="store_true", help="--repeats 1 (a quick check)")
    add_docs_options(ap)
    args = ap.parse_args()
    if args.small:
        args.repeats = 1
    if args.repeats < 1:
        ap.error(f"--repeats must be an integer >= 1; got {args.repeats}")
    write, docs_dir = docs_target(ap, args)
    load0 = load_text()

    import hil.plant.core as core_module
    from hil.loop import EmulatorRunner
    from hil.plant.io import SensorModel
    from hil.campaign.setup import TrialSetup, nominal_theta

    setup = TrialSetup.build(sensor=SensorModel(resolution=1e-6))
    u_ff = setup.structure.feedforward(setup.Psi, nominal_theta(setup.structure))
    runner = EmulatorRunner(setup.emulator, setup.reference, setup.n_samples, controller=setup.feedback.K)
    core, ctrl = runner.core, runner.controller_block
    N, F, ss = setup.n_samples, runner.fine, core.substeps
    m, d = core.model, core.data
    step, step1, step2 = mujoco.mj_step, mujoco.mj_step1, core._step2  # the core's own second half (RK4)

    runner.run_emulator_trial(u_ff)  # warm-up, and the controls to replay
    forces = (core.tape.applied[:N * F:F] * core.actuator.force_constant).tolist()

    def raw() -> float:
        core.start(0)
        d.ctrl[:] = 0.01
        t0 = time.perf_counter()
        step(m, d, N * F * ss)
        return time.perf_counter() - t0

    def replay() -> float:
        core.start(0)
        c = d.ctrl
        t0 = time.perf_counter()
        for k in range(N):
            c[:] = forces[k]
            step2(m, d)
            for _ in range(F - 1):
                step(m, d, ss)
            step(m, d, ss - 1)
            step1(m, d)
        return time.perf_counter() - t0

    from mujoco.rollout import Rollout

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    x0 = np.empty((1, mujoco.mj_stateSize(m, spec)))
    warm = np.empty((1, m.nv))
    ctrl_in = np.empty((1, F * ss, m.nu))
    sens = np.empty((1, F * ss, m.nsensordata))
    roller = Rollout(nthread=0)

    def rollout() -> float:
        core.start(0)
        t0 = time.perf_counter()
        for k in range(N):
            mujoco.mj_getState(m, d, x0[0], spec)
            warm[0] = d.qacc_warmstart
            ctrl_in[0] = forces[k]
            roller.rollout([m], [d], x0, ctrl_in, control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
                           skip_checks=True, nstep=F * ss, initial_warmstart=warm, state=None, sensordata=sens)
        return time.perf_counter() - t0

    def loop() -> float:
        t0 = time.perf_counter()
        runner.run_emulator_trial(u_ff)
        return time.perf_counter() - t0

    walls: dict[str, list[float]] = {"raw": [], "replay": [], "rollout": [], "loop": []}
    for _ in range(args.repeats):
        for name, f in (("raw", raw), ("replay", replay), ("rollout", rollout), ("loop", loop)):
            walls[name].append(f())
    med = {k: statistics.median(v) for k, v in walls.items()}

    # the per-sample Python, with the physics replaced by no-ops
    noop = lambda *a: None  # noqa: E731
    fake = types.SimpleNamespace(mj_step=noop, mj_step1=noop, mj_step2=noop, mj_getState=noop, mj_setState=noop,
                                 mj_forwardSkip=noop, mj_checkAcc=noop, mj_RungeKutta=noop)
    r = runner._r

    def stub(part: str) -> float:
        core.start(0, capacity=N * F)
        ctrl.start(r, u_ff)
        core._tape.raw[:] = 0.0  # in-stroke readings for the scan
        meas = core.measured_now()
        cur = [0.01, 0.02, 0.0]
        real = core_module.mujoco
        core_module.mujoco = fake
        try:
            t0 = time.perf_counter()
            if part == "all":
                for k in range(N):
                    core.advance(ctrl.sample(k, meas), F)
                    meas = core.measured_now()
            elif part == "controller sample":
                for k in range(N):
                    ctrl.sample(k, meas)
            elif part == "advance (hold without Block)":
                for _ in range(N):
                    core.advance(cur, F)
            elif part == "of which the physics' Python":
                for _ in range(N):
                    core._physics(F, cur, F)
            elif part == "of which the stroke scan":
                for _ in range(N):
                    core._scan(1, F + 1)
            elif part == "measured_now":
                for _ in range(N):
                    core.measured_now()
            return time.perf_counter() - t0
        finally:
            core_module.mujoco = real

    parts = ["all", "controller sample", "advance (hold without Block)", "of which the physics' Python",
             "of which the stroke scan", "measured_now"]
    python_us = {p: 1e6 * min(stub(p) for _ in range(max(5, args.repeats))) / N for p in parts}
    res = {
        "n_samples": N, "ticks_per_sample": F, "substeps": ss, "repeats": args.repeats,
        "wall_ms_median": {k: 1e3 * v for k, v in med.items()},
        "overhead_over_raw": {k: med[k] / med["raw"] - 1.0 for k in ("replay", "rollout", "loop")},
        "raw_us_per_sample": 1e6 * med["raw"] / N,
        "python_us_per_sample_physics_stubbed": python_us,
    }
    if write:
        _fragment(res, load0, docs_dir)
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"raw mj_step {res['wall_ms_median']['raw']:.1f} ms ({res['raw_us_per_sample']:.0f} us per sample); "
          f"replay of the same controls per tick {res['overhead_over_raw']['replay']:+.1%}, through one "
          f"rollout per sample {res['overhead_over_raw']['rollout']:+.1%}; "
          f"in-process trial {res['overhead_over_raw']['loop']:+.1%}")
    print("per-sample Python with the physics stubbed out (min over runs):")
    for p, v in python_us.items():
        print(f"  {p:32s} {v:6.2f} us")


def _fragment(res: dict, load0: str, docs_dir: str | None) -> None:
    """The fragment ``bench-overhead-breakdown``: the wall-clock overheads and the per-sample Python."""
    o, w = res["overhead_over_raw"], res["wall_ms_median"]
    rows = [["raw `mj_step` for the trial's physics steps", f"{w['raw']:.1f} ms", "-"],
            ["the trial's controls replayed per tick (`mj_step2` / `mj_step` / `mj_step1`, no other Python)",
             f"{w['replay']:.1f} ms", f"{o['replay']:+.1%}"],
            ["the same controls through one `mujoco.rollout` per sample", f"{w['rollout']:.1f} ms",
             f"{o['rollout']:+.1%}"],
            ["the in-process trial (`EmulatorRunner.run_emulator_trial`)", f"{w['loop']:.1f} ms", f"{o['loop']:+.1%}"]]
    share = o["replay"] / o["loop"] if o["loop"] > 0 else float("nan")
    py = [[p, f"{v:.2f}"] for p, v in res["python_us_per_sample_physics_stubbed"].items()]
    body = (f"The default beam trial ({res['n_samples']} samples of {res['ticks_per_sample']} ticks, "
            f"{res['substeps']} physics steps per tick), wall clock, medians of {res['repeats']} interleaved rounds "
            f"(1-min load {load0} at the start, {load_text()} at the end):\n\n"
            + markdown_table(["run", "wall (median)", "over raw"], rows)
            + f"\n\nThe per-tick MuJoCo calls themselves are {share:.0%} of the in-process loop's overhead over raw "
            "`mj_step`; the rest is the per-sample Python. That Python with MuJoCo's step functions replaced by "
            "no-ops (min over the runs):\n\n" + markdown_table(["part", "us per sample"], py))
    write_fragment("bench-overhead-breakdown", body, docs_dir=docs_dir)


if __name__ == "__main__":
    main()
