"""Probes behind docs/realism.md sections 4 and 5: paper-sim candidates and convergence.

``candidates``
    The R_z gain (a) and y gain (b) of the ideal profile without sensor quantisation, plus
    one change per row (docs/realism.md, section 4): true e(t), final = mean of the last 3
    trials. Some rows change BeamParameters fields the scenario's ``[plant]`` table does
    not expose (actuator and sensor offsets, the MIMO sensor pair): this script lets them
    through for the probe only.
``convergence``
    Trials until the measured RMS e(t) stays within max(1.1 x, final + 3 std) of its final
    level (mean of trials 11-20), per profile and variant; with ``--model-gain g`` the
    learning model G_d is g x the nominal rigid-body model (an identification error).

Usage::

    python scripts/realism_probes.py candidates [--trials 6]
    python scripts/realism_probes.py convergence [--model-gain 1 1.5 2 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's hil

import hil.campaign.learn as learn  # noqa: E402
import hil.campaign.scenario as scen  # noqa: E402

Q0 = {"sensor": {"quantization": 0.0}}
SYM = {"suspension_x_offset": 0.0, "coil_mass": [0.0125] * 3}
CANDIDATES = {
    "as built": {},
    "+ coupling masses": {"effects": {"coupling": True}},
    "+ amplifier 2 kHz": {"effects": {"amplifier": True}},
    "+ k_f mismatch": {"effects": {"mismatch": True}},
    "+ amplifier, mismatch, coupling": {"effects": {"amplifier": True, "mismatch": True, "coupling": True}},
    "beam damping x3.75": {"plant": {"kelvin_voigt_time": 3e-4}},
    "E = 100 GPa": {"plant": {"youngs_modulus": 1e11}},
    "40 g coils": {"plant": {"coil_mass": [0.04, 0.042, 0.04]}},
    "symmetric suspension and coils": {"plant": SYM},
    "symmetric + coupling masses": {"plant": SYM, "effects": {"coupling": True}},
    "fully symmetric + coupling masses": {"plant": {**SYM, "actuator_x_offset": [0.0] * 3,
                                                    "sensor_x_offset": [0.0] * 5}, "effects": {"coupling": True}},
    "sensors s1 / s4": {"plant": {"mimo_sensors": [0, 3]}},
    "delay 1 + 1 tick": {"effects": {"delay": True}},
    "DAC 16 bit": {"effects": {"dac": True}},
}
VARIANTS = (("full", "multirate"), ("diagonal", "multirate"), ("full", "backward"))
_PROBE_FIELDS = ("actuator_x_offset", "sensor_x_offset", "mimo_sensors")


def _open_plant_table() -> None:
    """Let the probe's extra BeamParameters fields through the scenario's [plant] check (the beam's
    ``[parameters]`` table, opened in this process only)."""
    from hil.model.machine import load_machine

    table = load_machine(None).parameters  # the cached description's dict: every build shares it
    for k in _PROBE_FIELDS:
        table.setdefault(k, {"low": -0.01, "high": 0.01, "length": 0, "unit": ""})
    orig = scen._plant

    def _plant(flat: dict, ranges: dict) -> tuple:
        extra = {k: v for k, v in flat.items() if k[len("plant."):] in _PROBE_FIELDS}
        out = orig({k: v for k, v in flat.items() if k not in extra}, ranges)
        more = []
        for k, v in extra.items():
            name = k[len("plant."):]
            v = [int(i) for i in v] if name == "mimo_sensors" else v
            more.append((name, tuple(v) if isinstance(v, list) else v))
        return tuple(out) + tuple(more)

    scen._plant = _plant


def _campaign(overrides: dict, root: Path, tag: str) -> list[dict]:
    sc = scen.resolve_scenario(None, overrides)
    return learn.run_campaign(sc, root / tag, figures=False)["trials"]


def candidates(trials: int) -> None:
    _open_plant_table()
    root = Path(tempfile.mkdtemp(prefix="paper_sim_"))
    print(f"{'build (ideal, no quantiser)':36s}{'R_z gain':>10s}{'y gain':>8s}{'full-mr y nm':>14s}"
          f"{'full-mr rz nrad':>17s}{'diag rz nrad':>14s}")
    for i, (name, ov) in enumerate(CANDIDATES.items()):
        fin = {}
        for st, df in VARIANTS:
            tr = [t for t in _campaign({**Q0, **ov, "structure": st, "differentiator": df, "trials": trials},
                                       root, f"{i}_{st}_{df}") if not t["aborted"]]
            fin[st, df] = {a: float(np.mean([t["rms_et_true"][a] for t in tr[-3:]])) for a in ("y", "rz")}
        fm = fin["full", "multirate"]
        print(f"{name:36s}{fin['diagonal', 'multirate']['rz'] / fm['rz']:10.3g}"
              f"{fin['full', 'backward']['y'] / fm['y']:8.3g}{fm['y'] * 1e9:14.3g}{fm['rz'] * 1e9:17.3g}"
              f"{fin['diagonal', 'multirate']['rz'] * 1e9:14.3g}", flush=True)


def _converged_at(v: np.ndarray) -> int:
    fin = v[10:]
    thr = max(1.1 * fin.mean(), fin.mean() + 3 * fin.std())
    return next(i for i in range(len(v)) if (v[i:] <= thr).all()) + 1


def convergence(gains: list[float]) -> None:
    root = Path(tempfile.mkdtemp(prefix="convergence_"))
    orig = learn.nominal_rigid_body_model
    profiles = {"ideal": {}, "ideal, no quantiser": Q0, "experiment": {"profile": "experiment"}}
    for g in gains:
        learn.nominal_rigid_body_model = lambda p, Ts, g=g: orig(p, Ts) * g
        for name, ov in profiles.items():
            for st, df in VARIANTS:
                tr = _campaign({**ov, "structure": st, "differentiator": df, "trials": 20}, root,
                               f"{g}_{name}_{st}_{df}".replace(" ", "_").replace(",", ""))
                n = {a: _converged_at(np.array([t["rms_et"][a] for t in tr])) for a in ("y", "rz")}
                print(f"model gain {g:4.2g}  {name:20s} {st:8s} {df:9s} converged at trial y {n['y']:2d}, "
                      f"R_z {n['rz']:2d}", flush=True)
    learn.nominal_rigid_body_model = orig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("candidates", help="paper-sim candidate builds (section 4)")
    c.add_argument("--trials", type=int, default=6)
    v = sub.add_parser("convergence", help="trials to converge per profile (section 5)")
    v.add_argument("--model-gain", type=float, nargs="+", default=[1.0])
    args = ap.parse_args(argv)
    if args.cmd == "candidates":
        if args.trials < 4:
            ap.error(f"--trials must be >= 4 (final = mean of the last 3); got --trials {args.trials}")
        candidates(args.trials)
    else:
        if not all(g > 0 for g in args.model_gain):
            ap.error(f"--model-gain values must be > 0; got {args.model_gain}")
        convergence(args.model_gain)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
