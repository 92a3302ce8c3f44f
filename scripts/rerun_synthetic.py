#!/usr/bin/env python
"""A synthetic but realistic ILC campaign for the Rerun sink (no physics engine).

Trial j's error decays geometrically from ~6e-4 m (no feedforward) to ~1e-7 m, e(t) carries a
lightly damped intersample ripple that e[k] does not see, the measured e(t) is quantized to
1 um (the true one is not), 8 of the 16 parameters converge and 8 stay frozen at zero, and the
beam (7 centre-line points, s1..s5, u1..u3) moves 1 mm in y with a small bending mode.

As a library: ``info, records = synthetic_campaign(trials)``. As a script, it drives
:class:`hil.sinks.rerun.RerunSink` exactly as a campaign does::

    python scripts/rerun_synthetic.py --rerun save=/tmp/synth.rrd --trials 20
    python scripts/rerun_synthetic.py --rerun serve=PORT --trials 2 --linger 120

(``serve`` prints the web viewer's address on stderr, as ``hil campaign --rerun serve`` will).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hil.model.machine import default_description  # noqa: E402
from hil.sinks.base import CampaignInfo, TrialRecord  # noqa: E402

NAMES = ("p11", "v11", "a11", "s11", "p12", "v12", "a12", "s12",
         "p21", "v21", "a21", "s21", "p22", "v22", "a22", "s22")
UNITS = ("N/m", "N s/m", "kg", "kg s^2", "N", "N s", "kg m", "kg m s^2",
         "N", "N s", "kg m", "kg m s^2", "N m", "N m s", "kg m^2", "kg m^2 s^2")
FROZEN = ("p12", "v12", "a12", "s12", "p22", "v22", "a22", "s22")
FINAL = {"p11": 67.4, "v11": 0.396, "a11": 0.187, "s11": -3.33e-6,
         "p21": 0.273, "v21": 1.30e-3, "a21": 5.34e-4, "s21": 3.86e-8}
SCENARIO = {"trials": 20, "structure": "full", "differentiator": "multirate", "initial": "zero", "seed": 0,
            "weights": {"W_e": 1.0, "W_ff": 0.0, "W_dff": 0.0},
            "reference": {"distance": 1e-3, "v_max": 1.5e-3, "a_max": 1e-2, "j_max": 0.1, "s_max": 2.0,
                          "t_start": 0.25, "duration": 2.0},
            "sensor": {"quantization": 1e-6, "noise": 0.0, "delay_ticks": 0}}


def _info(trials: int, run_dir: str) -> CampaignInfo:
    beam = [f"c{i}" for i in range(7)]
    names = tuple(beam + [f"s{i + 1}" for i in range(5)] + [f"u{i + 1}" for i in range(3)])
    sc = dict(SCENARIO, trials=trials)
    m = default_description()  # the beam: the channels and rates the synthetic data are drawn for
    return CampaignInfo(run_dir=run_dir, scenario=sc, trials=trials, axes=m.axis_names, axis_units=m.axis_units,
                        inputs=m.input_names, input_units=m.input_units, Ts=m.control_ts, tick=m.tick, parameter_names=NAMES, parameter_units=UNITS,
                        frozen=FROZEN, beam_groups={"beam": list(range(7)), "sensors": list(range(7, 12)),
                                                    "actuators": list(range(12, 15))},
                        beam_point_names=names)


def _reference(t: np.ndarray) -> np.ndarray:
    """A smooth 1 mm move in y starting at 0.25 s and lasting 1 s; rz stays at 0."""
    s = np.clip((t - 0.25) / 1.0, 0.0, 1.0)
    y = 1e-3 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return np.stack([y, np.zeros_like(t)], axis=1)


def _accel(t: np.ndarray) -> np.ndarray:
    s = np.clip((t - 0.25) / 1.0, 0.0, 1.0)
    return 1e-3 * (60 * s - 180 * s**2 + 120 * s**3) * ((t >= 0.25) & (t <= 1.25))


def synthetic_trial(j: int, info: CampaignInfo, *, rate: float = 0.45) -> TrialRecord:
    T, Ts, tick = 2.0, info.Ts, info.tick
    N, F = int(round(T / Ts)), int(round(Ts / tick))
    t, tf = np.arange(N) * Ts, np.arange(N * F) * tick
    rng = np.random.default_rng(j)
    g = rate**j  # what the learning has not yet removed
    a = _accel(tf)
    ripple = np.exp(-3.0 * np.maximum(tf - 0.25, 0)) * np.sin(2 * np.pi * 37.0 * tf) * (tf > 0.25)
    ey = g * (-0.085 * a - 1.2e-6 * np.sin(2 * np.pi * 1.5 * tf)) + 4e-7 * ripple * (0.3 + g) + 6e-8 * rng.standard_normal(tf.size)
    erz = g * (-2.4e-3 * a) + 3e-7 * ripple * (0.3 + g) + 5e-8 * rng.standard_normal(tf.size)
    e_true = np.stack([ey, erz], axis=1)
    r_fine = _reference(tf)
    y_true = r_fine - e_true
    q = 1e-6
    y_fine = np.round(y_true / q) * q
    y_fine[:, 1] = np.round(y_true[:, 1] / (q / 0.48)) * (q / 0.48)  # rz from two sensors 0.48 m apart
    e_fine = r_fine - y_fine
    k = np.arange(N) * F
    r, y, e = r_fine[k], y_fine[k], e_fine[k]
    ak = _accel(t)
    u_ff = np.stack([(1 - g) * (0.187 * ak), (1 - g) * (5.34e-4 * ak)], axis=1)
    u_fb = np.stack([0.187 * ak * g + 67.4 * e[:, 0] * 0.1, 5.34e-4 * ak * g + 0.27 * e[:, 1]], axis=1)
    theta = np.array([FINAL.get(n, 0.0) * (1 - rate ** j) for n in NAMES])
    theta_next = np.array([FINAL.get(n, 0.0) * (1 - rate ** (j + 1)) for n in NAMES])
    # the beam: 7 centre-line points, 5 sensors, 3 actuators along x, at the controller samples
    xb = np.linspace(-0.25, 0.25, 7)
    xs = np.array([-0.241, -0.1245, 0.0, 0.1245, 0.2415])
    xu = np.array([-0.189, 0.0005, 0.1885])
    xall = np.concatenate([xb, xs, xu])
    bend = 2e-4 * g * np.sin(2 * np.pi * 37.0 * t)[:, None] * np.cos(np.pi * xall / 0.5)[None, :]
    yk = y_true[k]
    P = np.zeros((N, xall.size, 3))
    P[..., 0] = xall
    P[..., 1] = yk[:, [0]] + xall[None, :] * yk[:, [1]] + bend
    rms = lambda v: {ax: float(np.sqrt(np.mean(v[:, i] ** 2))) for i, ax in enumerate(info.axes)}  # noqa: E731
    arrays = {"trial": np.int64(j), "t": t, "t_fine": tf, "r": r, "r_fine": r_fine, "y": y, "y_fine": y_fine,
              "e": e, "e_fine": e_fine, "e_fine_true": e_true, "u_ff": u_ff, "u_fb": u_fb, "u": u_ff + u_fb,
              "currents": np.zeros((N, 3)), "sensors_fine": np.zeros((N * F, 5)), "theta": theta,
              "theta_next": theta_next, "beam_points": P, "aborted": np.bool_(False), "abort_reason": np.str_("")}
    summary = {"trial": j, "rms_ek": rms(e), "rms_et": rms(e_fine), "rms_et_true": rms(e_true),
               "theta": dict(zip(NAMES, theta.tolist())), "aborted": False, "abort_reason": None}
    return TrialRecord(index=j, arrays=arrays, summary=summary)


def synthetic_campaign(trials: int = 20, run_dir: str = "runs/synthetic") -> tuple[CampaignInfo, list[TrialRecord]]:
    info = _info(trials, run_dir)
    return info, [synthetic_trial(j, info) for j in range(trials)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rerun", required=True, help="RerunSink spec, e.g. save=PATH.rrd or serve=PORT")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--linger", type=float, default=60.0, help="serve: seconds to keep serving at the end")
    ap.add_argument("--pace", type=float, default=0.0, help="seconds between trials (a live campaign's pace)")
    ap.add_argument("--go-on-stdin", action="store_true",
                    help="after start() (the address is printed), wait for a line on stdin before the trials")
    args = ap.parse_args(argv)
    from hil.sinks.rerun import RerunSink

    info, records = synthetic_campaign(args.trials)
    sink = RerunSink(args.rerun, recording_id="synthetic", serve_linger_s=args.linger)
    sink.start(info)
    if args.go_on_stdin:
        print("waiting for a line on stdin", file=sys.stderr, flush=True)
        sys.stdin.readline()
    for rec in records:
        time.sleep(args.pace)
        sink.trial(rec)
        print(f"trial {rec.index} sent", file=sys.stderr, flush=True)
    warning = sink.close("completed", None)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
