#!/usr/bin/env python3
"""Loop overhead over raw mj_step in *instructions* (valgrind callgrind): load-independent.

Wall-clock ratios on a shared machine move with the load (the Python part suffers more
from cache contention than MuJoCo's inner loops); instruction counts do not. This script
runs, under ``valgrind --tool=callgrind``, a child process that does K in-process trials of
the default paper-like trial (plant core + controller block, PD + notch feedback,
rigid-body feedforward, 1 um quantisation), and one that does K raw
``mujoco.mj_step(model, data, nstep)`` calls for the same number of physics steps, for
K = 1 and K = 3; the difference between K = 3 and K = 1 is two trials without the start-up.

overhead = (instructions of 2 trials) / (instructions of 2 raw runs) - 1

Usage: ``python scripts/bench_overhead_instructions.py [--samples N] [--json] [--write-docs | --docs-dir DIR]``
(needs valgrind; a few minutes). ``--samples N`` cuts the trial to its first N controller
samples (``--small``: 16, the tests); ``--write-docs`` writes the fragment
``docs/generated/bench-overhead-instructions.md`` (``--docs-dir DIR``: into DIR).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docgen import add_docs_options, docs_target, load_text, markdown_table, write_fragment  # noqa: E402


def _prepare(path: Path, samples: int | None = None) -> None:
    """Everything that needs python-control, computed natively once (the first ``samples`` samples)."""
    from hil.campaign.setup import TrialSetup, nominal_theta

    s = TrialSetup.build()
    K = s.feedback.K
    r, rf = s.emulator.reference_samples(s.reference, s.n_samples)
    u_ff = s.structure.feedforward(s.Psi, nominal_theta(s.structure))
    n = r.shape[0] if samples is None else min(samples, r.shape[0])
    f = rf.shape[0] // r.shape[0]
    np.savez(path, A=K.A, B=K.B, C=K.C, D=K.D, r=r[:n], rf=rf[:n * f], u_ff=u_ff[:n])


def _child(kind: str, k: int, path: Path) -> None:
    import mujoco

    from hil.loop.controller import ControllerBlock
    from hil.loop.trial import run_trial
    from hil.plant.core import PlantCore

    z = np.load(path)
    core = PlantCore()
    ctrl = ControllerBlock((z["A"], z["B"], z["C"], z["D"]))
    n_steps = z["r"].shape[0] * ctrl.ticks_per_sample * core.substeps
    for _ in range(k):
        if kind == "loop":
            run_trial(core, ctrl, z["r"], z["rf"], z["u_ff"])
        else:
            core.start(0)
            core.data.ctrl[:] = 0.01
            mujoco.mj_step(core.model, core.data, n_steps)


def _count(kind: str, k: int, path: Path, tmp: Path, valgrind: str = "valgrind") -> int:
    out = tmp / f"cg.{kind}.{k}"
    cmd = [*valgrind.split(), "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, __file__,
           "--child", kind, str(k), str(path)]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": "0"})
    m = re.search(r"Collected : (\d+)", res.stderr)
    if res.returncode != 0 or m is None:
        raise RuntimeError(f"callgrind run failed ({kind}, K={k}): {res.stderr[-2000:]}")
    return int(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--samples", type=int, default=None, help="cut the trial to its first N controller samples")
    ap.add_argument("--small", action="store_true", help="--samples 16 (a quick check)")
    add_docs_options(ap)
    ap.add_argument("--valgrind", default="valgrind", help="the valgrind command (the tests pass a stand-in)")
    ap.add_argument("--child", nargs=3, metavar=("KIND", "K", "NPZ"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child[0], int(args.child[1]), Path(args.child[2]))
        return
    if args.small:
        args.samples = 16
    if args.samples is not None and args.samples < 1:
        ap.error(f"--samples must be >= 1; got --samples {args.samples}")
    write, docs_dir = docs_target(ap, args)
    load0 = load_text()
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        npz = tmp / "setup.npz"
        _prepare(npz, args.samples)
        n_samples = int(np.load(npz)["r"].shape[0])
        n = {(kind, k): _count(kind, k, npz, tmp, args.valgrind) for kind in ("loop", "raw") for k in (1, 3)}
    loop = n["loop", 3] - n["loop", 1]
    raw = n["raw", 3] - n["raw", 1]
    res = {"instructions_per_trial_loop": loop / 2, "instructions_per_trial_raw_mj_step": raw / 2,
           "loop_overhead_instructions": loop / raw - 1.0, "counts": {f"{a}_K{b}": v for (a, b), v in n.items()},
           "n_samples": n_samples}
    if write:
        rows = [["in-process trial (plant core + controller block)", f"{loop / 2:.4g}"],
                ["raw `mj_step` for the same physics steps", f"{raw / 2:.4g}"],
                ["loop overhead in instructions", f"{100 * res['loop_overhead_instructions']:+.1f} %"]]
        write_fragment("bench-overhead-instructions",
                       f"Instructions per trial of the default beam trial ({n_samples} controller samples), valgrind "
                       "callgrind, the difference of 3 and 1 trials per process (load-independent; 1-min load "
                       f"{load0} at the start, {load_text()} at the end):\n\n"
                       + markdown_table(["what", "instructions per trial"], rows), docs_dir=docs_dir)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"in-process trial: {loop / 2:.4g} instructions; raw mj_step for the same physics: {raw / 2:.4g}; "
              f"loop overhead {100 * res['loop_overhead_instructions']:.1f} % (callgrind, load-independent)")


if __name__ == "__main__":
    main()
