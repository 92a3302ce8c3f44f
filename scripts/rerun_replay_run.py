#!/usr/bin/env python
"""Replay a run folder's trials into a Rerun recording through :class:`hil.sinks.rerun.RerunSink`.

    .venv/bin/python scripts/rerun_replay_run.py RUN [--rerun save=RUN/replayed.rrd]

For run folders written before the campaign called the sink protocol: the campaign info comes
from RUN/scenario.json and RUN/summary.json (units; parameters that stayed exactly zero in every
trial count as frozen), and the beam points from the recorded joint positions (``qpos``, written
when the campaign streamed to Rerun) by MuJoCo forward kinematics, here and not in the sink.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.model.machine import load_machine  # noqa: E402
from hil.sinks.base import CampaignInfo, TrialRecord  # noqa: E402
from hil.sinks.rerun import RerunSink  # noqa: E402



def mujoco_beam_points(model, qpos: np.ndarray) -> tuple[np.ndarray, dict[str, list[int]], tuple[str, ...]]:
    """World coordinates of the beam's points for each row of ``qpos`` (forward kinematics).

    Returns ``(points (N, P, 3), groups, names)``: the segment bodies and the sensor sites
    ``s1``..``s5`` sorted along x form the ``"beam"`` line; ``"sensors"`` are ``s1..s5`` and
    ``"actuators"`` the sites of the motors (``u1..u3``). Rows with non-finite ``qpos`` are NaN.
    """
    import mujoco

    d = mujoco.MjData(model)
    site = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
    bodies = list(range(1, model.nbody))
    sens = [site(f"s{i + 1}") for i in range(5)]
    acts = [int(model.actuator_trnid[a, 0]) for a in range(model.nu)]
    names = ([mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies]
             + [f"s{i + 1}" for i in range(5)]
             + [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(model.nu)])
    qpos = np.asarray(qpos, float)
    P = np.full((qpos.shape[0], len(names), 3), np.nan)
    for r, q in enumerate(qpos):
        if not np.all(np.isfinite(q)):
            continue
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        P[r] = np.concatenate([d.xpos[bodies], d.site_xpos[sens], d.site_xpos[acts]])
    nb = len(bodies)
    x0 = P[np.isfinite(P[:, 0, 0])][0, :, 0] if np.isfinite(P[:, 0, 0]).any() else np.arange(len(names))
    line = sorted(list(range(nb)) + list(range(nb, nb + 5)), key=lambda i: x0[i])
    groups = {"beam": line, "sensors": list(range(nb, nb + 5)), "actuators": list(range(nb + 5, len(names)))}
    return P, groups, tuple(names)

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--rerun", default=None, help="RerunSink spec [save=RUN/replayed.rrd]")
    args = ap.parse_args(argv)
    run = args.run
    scenario = json.loads((run / "scenario.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    trials = sorted(run.glob("trials/trial_*.npz"))
    units = summary.get("units", {})
    names = tuple(units) or tuple(summary["trials"][0]["theta"])
    frozen = tuple(n for n in names if all(t["theta"][n] == 0 for t in summary["trials"]))
    groups, point_names, model = {}, (), None
    if trials and "qpos" in np.load(trials[0]).files:
        from hil.models.flexible_beam.beam_mjcf import load_model

        model = load_model()
        _, groups, point_names = mujoco_beam_points(model, np.load(trials[0])["qpos"][:1])
    m = load_machine(scenario.get("machine"))
    info = CampaignInfo(run_dir=str(run), scenario=scenario, trials=int(scenario.get("trials", len(trials))),
                        axes=m.axis_names, axis_units=m.axis_units, inputs=m.input_names, input_units=m.input_units,
                        Ts=m.control_ts, tick=m.tick,
                        parameter_names=names, parameter_units=tuple(units.get(n, "") for n in names),
                        frozen=frozen, beam_groups=groups, beam_point_names=point_names)
    sink = RerunSink(args.rerun or f"save={run / 'replayed.rrd'}", recording_id=run.name)
    sink.start(info)
    by_index = {t["trial"]: t for t in summary["trials"]}
    for path in trials:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        j = int(arrays["trial"])
        if model is not None and "qpos" in arrays:
            arrays["beam_points"] = mujoco_beam_points(model, arrays["qpos"])[0]
        sink.trial(TrialRecord(index=j, arrays=arrays, summary=by_index.get(j, {"trial": j})))
    warning = sink.close(summary.get("status", "completed"), summary.get("stop_reason"))
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
