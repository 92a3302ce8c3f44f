"""Golden references of the pinned campaigns: write them, compare a run with them, measure their spread.

The pinned campaigns (:data:`PINNED`) are run in process and reduced to a small reference per
trial and array (:func:`reduce_trials`): for every column of every trial array, its RMS, its
largest magnitude and its means over :data:`SAMPLES` contiguous blocks of ticks. A run is
equal to a reference (:func:`compare`) when every stored value is within ``rtol`` times its
column's scale in its trial (the column's largest magnitude there): a normwise relative
tolerance, so zeros and small samples are judged on their array's own size. The trial count,
the abort flags and reasons, and the time grids are compared exactly.

Modes::

    python scripts/golden.py write                # regenerate tests/hil/campaign/golden/*.npz
    python scripts/golden.py check                # compare this machine's runs with them
    python scripts/golden.py spread               # cross-kernel deviation table -> docs/generated

``spread`` runs each pinned campaign in a subprocess under every run-time kernel this CPU
runs (OpenBLAS's ``OPENBLAS_CORETYPE``; numpy's dispatch turned off with
``NPY_DISABLE_CPU_FEATURES``; glibc's FMA/AVX2 variants of libm turned off with
``GLIBC_TUNABLES``) and reports, per array, the largest normwise relative deviation from the
run with the kernels this machine picks. The tolerance :data:`RTOL` is chosen from that table
(docs/architecture.md, "Determinism contract").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))

#: The campaigns whose trial arrays are pinned: name -> scenario overrides.
PINNED: dict[str, dict[str, Any]] = {
    "default20": {},
    # issue 22 changed the experiment profile's physics on purpose (docs/realism.md)
    "experiment3": {"trials": 3, "profile": "experiment"},
    # the old experiment profile through the new overrides (its floor since issue 31 the one-third-octave
    # spectrum at 50 um/s per band: that pin was rewritten then, the other effects are the old ones)
    "experiment3_before_issue22": {"trials": 3, "profile": "experiment",
                                   "effects": {"adc": False, "noise_white_std": 1e-6, "floor_velocity_rms": 50e-6,
                                               "kf_curvature": 1e4}},
}

#: The trial arrays that are pinned.
KEYS: tuple[str, ...] = ("t", "t_fine", "r", "r_fine", "y", "y_fine", "e", "e_fine", "e_fine_true", "u_ff", "u_fb",
                         "u", "currents", "sensors_fine", "theta", "theta_next")

#: Arrays compared bit for bit (grids that no kernel computes differently).
EXACT_KEYS: tuple[str, ...] = ("t", "t_fine", "r", "r_fine")

#: Contiguous blocks per array whose means are kept (a change of one sample by ``d`` moves its
#: block's mean by ``d / block length``, so a change of 1e-6 of the array's scale at a single
#: tick of a 2048-tick array moves a stored value by 1.6e-8 of the scale).
SAMPLES: int = 32

#: Normwise relative tolerance of :func:`compare` (chosen from ``spread``'s table: see
#: docs/architecture.md, "Determinism contract").
RTOL: float = 1e-8

#: Where the references live.
GOLDEN_DIR: Path = ROOT / "tests" / "hil" / "campaign" / "golden"

#: Candidate OpenBLAS kernels; ``spread`` keeps those this CPU runs (one per distinct core).
CORETYPES: tuple[str, ...] = ("Prescott", "Nehalem", "Sandybridge", "Haswell", "Zen", "SkylakeX", "Cooperlake",
                              "SapphireRapids")

STATS: tuple[str, ...] = ("blocks", "rms", "maxabs")


def _rows(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    return a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1)


def reduce_trials(trials: list[Mapping[str, Any]], samples: int = SAMPLES) -> dict[str, np.ndarray]:
    """The reference of a campaign from its trial arrays (one mapping per trial, as ``RunFolder.read_trial``).

    Returns a flat mapping ``"<key>/<stat>" -> array`` with a leading trial axis, plus
    ``"aborted"`` and ``"abort_reason"``.
    """
    out: dict[str, np.ndarray] = {}
    for k in KEYS:
        per = {s: [] for s in STATS}
        for d in trials:
            a = _rows(d[k])
            per["blocks"].append(np.stack([b.mean(axis=0) for b in np.array_split(a, min(samples, a.shape[0]))]))
            per["rms"].append(np.sqrt(np.mean(a * a, axis=0)))
            per["maxabs"].append(np.abs(a).max(axis=0))
        for s in STATS:
            out[f"{k}/{s}"] = np.stack(per[s])
    out["aborted"] = np.array([bool(d["aborted"]) for d in trials])
    out["abort_reason"] = np.array([str(d["abort_reason"]) for d in trials])
    return out


def read_run(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """Every completed trial's arrays of a run folder, in order."""
    from hil.campaign.runfolder import RunFolder

    rf = RunFolder(run_dir)
    return [{k: np.asarray(v) for k, v in rf.read_trial(j).items()} for j in rf.completed_trials()]


def run_pinned(name: str, run_dir: str | os.PathLike, trials: int | None = None) -> list[dict[str, Any]]:
    """Run the pinned campaign ``name`` in process into ``run_dir`` and return its trial arrays."""
    from hil.campaign.learn import run_campaign
    from hil.campaign.scenario import resolve_scenario

    overrides = dict(PINNED[name])
    if trials is not None:
        overrides["trials"] = int(trials)
    run_campaign(resolve_scenario(overrides=overrides), Path(run_dir), figures=False)
    return read_run(run_dir)


def versions() -> dict[str, str]:
    """The versions of what computes the arrays (a reference holds within tolerance for these)."""
    import mujoco
    import scipy

    return {"numpy": np.__version__, "scipy": scipy.__version__, "mujoco": mujoco.__version__,
            "python": ".".join(map(str, sys.version_info[:3]))}


def save_reference(path: str | os.PathLike, name: str, ref: Mapping[str, np.ndarray]) -> Path:
    """Write a reference (:func:`reduce_trials`) with its metadata to ``path`` (.npz)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    meta = {"name": name, "overrides": PINNED.get(name), "versions": versions(), "samples": SAMPLES}
    tmp = p.with_name(p.name + ".tmp.npz")
    np.savez_compressed(tmp, __meta__=np.array(json.dumps(meta, sort_keys=True)), **ref)
    tmp.replace(p)
    return p


def load_reference(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a reference: ``(meta, arrays)``."""
    with np.load(Path(path), allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    return meta, arrays


def deviations(ref: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Per key: the largest |new - ref| over its stored values, each over its column's scale in its trial.

    The scale of a column in a trial is its largest magnitude there (the ``maxabs`` value), so an
    error that learning reduces by orders of magnitude is judged on its own trial's size, and
    columns of other units (m, rad) on their own. A column whose scale is 0 gives 0 if equal and
    ``inf`` otherwise.
    """
    out = {}
    for k in KEYS:
        scale = ref[f"{k}/maxabs"]  # (trials, columns)
        worst = 0.0
        for s in STATS:
            d = np.abs(new[f"{k}/{s}"] - ref[f"{k}/{s}"])
            sc = scale.reshape(scale.shape[0], *([1] * (d.ndim - 2)), scale.shape[1])
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(d == 0, 0.0, d / sc)
            worst = max(worst, float(np.max(rel, initial=0.0)))
        out[k] = worst
    return out


def compare(ref: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray], rtol: float = RTOL) -> list[str]:
    """What differs between a reference and a run beyond ``rtol`` (empty: equal within the contract).

    Exact: the trial count, the abort flags and reasons, the shapes, and :data:`EXACT_KEYS`.
    Within ``rtol`` (normwise, :func:`deviations`): every other array.
    """
    problems = []
    if ref["aborted"].shape != new["aborted"].shape:
        return [f"trial count: reference {ref['aborted'].shape[0]}, run {new['aborted'].shape[0]}"]
    if not np.array_equal(ref["aborted"], new["aborted"]) or not np.array_equal(ref["abort_reason"],
                                                                                 new["abort_reason"]):
        problems.append(f"abort status: reference {ref['abort_reason'].tolist()}, run {new['abort_reason'].tolist()}")
    for k in KEYS:
        for s in STATS:
            if ref[f"{k}/{s}"].shape != new[f"{k}/{s}"].shape:
                problems.append(f"{k}/{s}: shape {new[f'{k}/{s}'].shape}, reference {ref[f'{k}/{s}'].shape}")
    if problems:
        return problems
    for k, dev in deviations(ref, new).items():
        tol = 0.0 if k in EXACT_KEYS else rtol
        if not dev <= tol:
            problems.append(f"{k}: normwise relative deviation {dev:.3e} > {tol:.0e}")
    return problems


# ----------------------------------------------------------------------------------------------------------------
# spread: the same campaigns under other run-time kernels


def _probe(env: Mapping[str, str]) -> str | None:
    """The OpenBLAS core that a child process with ``env`` runs (None if it cannot run on this CPU)."""
    code = ("import ctypes, glob, os, numpy as np, scipy.linalg as sl\n"
            "a = np.random.default_rng(0).standard_normal((64, 64)); a @ a; np.linalg.solve(a, a[0]); sl.solve(a, a[0])\n"
            "libs = glob.glob(os.path.join(os.path.dirname(np.__file__) + '.libs', '*openblas*'))\n"
            "name = '?'\n"
            "for lib in libs:\n"
            "    l = ctypes.CDLL(lib)\n"
            "    for fn in ('scipy_openblas_get_corename64_', 'openblas_get_corename64_', 'openblas_get_corename'):\n"
            "        if hasattr(l, fn):\n"
            "            f = getattr(l, fn); f.restype = ctypes.c_char_p; name = f().decode()\n"
            "print(name)\n")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True,
                         timeout=120)
    return out.stdout.strip().splitlines()[-1] if out.returncode == 0 and out.stdout.strip() else None


def kernel_configs(coretypes: list[str] | None = None) -> list[tuple[str, dict[str, str]]]:
    """The run-time kernel configurations this CPU runs: ``(label, environment)``, the default first."""
    base = _probe({})
    configs: list[tuple[str, dict[str, str]]] = [(f"default (OpenBLAS {base})", {})]
    seen = {base}
    for c in coretypes if coretypes is not None else CORETYPES:
        core = _probe({"OPENBLAS_CORETYPE": c})
        if core is None or core in seen:
            continue
        seen.add(core)
        configs.append((f"OpenBLAS {core}", {"OPENBLAS_CORETYPE": c}))
    from numpy._core import _multiarray_umath as mu  # noqa: PLC2701 (numpy's dispatch table)

    dispatch = [f for f in getattr(mu, "__cpu_dispatch__", []) if mu.__cpu_features__.get(f)]
    if dispatch:
        configs.append(("numpy baseline (" + " ".join(dispatch) + " off)",
                        {"NPY_DISABLE_CPU_FEATURES": " ".join(dispatch)}))
    configs.append(("glibc libm without FMA/AVX2", {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"}))
    oldest = {"OPENBLAS_CORETYPE": "Prescott", "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"}
    if dispatch:
        oldest["NPY_DISABLE_CPU_FEATURES"] = " ".join(dispatch)
    if _probe(oldest) is not None:
        configs.append(("all of the above at once (Prescott)", oldest))
    return configs


def _run_child(name: str, trials: int | None, out: Path, env: Mapping[str, str]) -> list[dict[str, Any]]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "_run", name, "--out", str(out)]
    if trials is not None:
        cmd += ["--trials", str(trials)]
    res = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True, timeout=1800)
    if res.returncode != 0:
        raise RuntimeError(f"{name} under {dict(env)} failed: {res.stderr.strip()[-2000:]}")
    return read_run(out)


def full_deviation(a: list[Mapping[str, Any]], b: list[Mapping[str, Any]]) -> dict[str, float]:
    """Per key, over every sample: max |a - b| over the column's largest magnitude in its trial in ``a``."""
    out = {}
    for k in KEYS:
        worst = 0.0
        for x, y in zip(a, b):
            xa, ya = _rows(x[k]), _rows(y[k])
            d = np.abs(xa - ya)
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(d == 0, 0.0, d / np.abs(xa).max(axis=0))
            worst = max(worst, float(np.max(rel, initial=0.0)))
        out[k] = worst
    out["_bits"] = float(sum(not np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in KEYS))
    return out


def spread(names: list[str], trials: int | None, coretypes: list[str] | None, workdir: Path) -> dict[str, Any]:
    """Run every pinned campaign under every kernel configuration; the deviations from the default."""
    configs = kernel_configs(coretypes)
    result: dict[str, Any] = {"configs": [c for c, _ in configs], "campaigns": {}}
    for name in names:
        base = _run_child(name, trials, workdir / f"{name}-0", configs[0][1])
        per = {}
        for i, (label, env) in enumerate(configs[1:], start=1):
            per[label] = full_deviation(base, _run_child(name, trials, workdir / f"{name}-{i}", env))
        again = _run_child(name, trials, workdir / f"{name}-again", configs[0][1])
        per["default again (same kernels)"] = full_deviation(base, again)
        result["campaigns"][name] = per
    return result


def spread_table(result: Mapping[str, Any], rtol: float = RTOL) -> str:
    """Markdown: per campaign and array, the largest deviation over the kernel configurations, and which."""
    from _docgen import markdown_table

    lines = ["Kernel configurations, each compared with the default: "
             + "; ".join(f"`{c}`" for c in result["configs"][1:]) + ".", ""]
    for name, per in result["campaigns"].items():
        rows = []
        for k in KEYS:
            label, worst = max(((lbl, d[k]) for lbl, d in per.items()), key=lambda t: t[1])
            rows.append([f"`{k}`", f"{worst:.1e}", label if worst > 0 else "(all equal bit for bit)"])
        changed = sum(1 for d in per.values() if d["_bits"])
        lines += [f"**{name}** ({changed} of {len(per)} configurations change some bits)", "",
                  markdown_table(["array", "max normwise relative deviation (per trial and column)", "from"], rows), ""]
    worst = max(d[k] for per in result["campaigns"].values() for d in per.values() for k in KEYS)
    lines.append(f"Largest deviation of all: {worst:.1e}; the references' tolerance `RTOL` = {rtol:.0e} "
                 f"({rtol / worst if worst else float('inf'):.0f} times it), and a change of 1e-6 relative in any "
                 f"array is {1e-6 / rtol:.0f} times the tolerance.")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="mode", required=True)
    for mode in ("write", "check", "spread"):
        s = sub.add_parser(mode)
        s.add_argument("--names", default=",".join(PINNED), help="comma-separated pinned campaigns")
        s.add_argument("--trials", type=int, default=None, help="override the trial count (small modes)")
        s.add_argument("--dir", default=str(GOLDEN_DIR), help="where the references are")
    sub.choices["spread"].add_argument("--coretypes", default=None, help="comma-separated OPENBLAS_CORETYPE values")
    sub.choices["spread"].add_argument("--docs-dir", default=None, help="where the fragment goes (default docs/generated)")
    sub.choices["spread"].add_argument("--json", default=None, help="also write the raw result here")
    r = sub.add_parser("_run")
    r.add_argument("name")
    r.add_argument("--out", required=True)
    r.add_argument("--trials", type=int, default=None)
    a = p.parse_args(argv)

    if a.mode == "_run":
        run_pinned(a.name, a.out, a.trials)
        return 0
    names = [n for n in a.names.split(",") if n]
    unknown = [n for n in names if n not in PINNED]
    if unknown:
        p.error(f"--names: unknown campaign(s) {unknown}; pinned: {sorted(PINNED)}")
    if a.trials is not None and a.trials < 1:
        p.error(f"--trials must be >= 1; got {a.trials}")
    with tempfile.TemporaryDirectory(prefix="golden-") as tmp:
        if a.mode == "spread":
            coretypes = a.coretypes.split(",") if a.coretypes else None
            result = spread(names, a.trials, coretypes, Path(tmp))
            if a.json:
                Path(a.json).write_text(json.dumps(result, indent=1))
            from _docgen import write_fragment

            path = write_fragment("golden-spread", spread_table(result), docs_dir=a.docs_dir)
            print(f"wrote {path}")
            return 0
        bad = 0
        for name in names:
            ref = reduce_trials(run_pinned(name, Path(tmp) / name, a.trials))
            path = Path(a.dir) / f"{name}.npz"
            if a.mode == "write":
                print(f"wrote {save_reference(path, name, ref)}")
            else:
                _, stored = load_reference(path)
                problems = compare(stored, ref)
                worst = max(deviations(stored, ref).values()) if not problems else float("nan")
                print(f"{name}: {'equal within' if not problems else 'DIFFERS beyond'} rtol {RTOL:.0e}"
                      + (f" (largest deviation {worst:.1e})" if not problems else ": " + "; ".join(problems)))
                bad += bool(problems)
        return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
