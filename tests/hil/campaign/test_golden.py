"""The golden references: the pinned campaigns' trial arrays, stored as reduced values, within a tolerance.

Each pinned campaign (``scripts/golden.py``: ``PINNED``) is run here and reduced per trial and
array (RMS, largest magnitude and 32 block means per column); the result must equal the stored
reference in ``tests/hil/campaign/golden/<name>.npz`` within the normwise relative tolerance
``RTOL``, which ``python scripts/golden.py spread`` justifies by measurement (the same campaigns
under every OpenBLAS, numpy and libm kernel this CPU runs: docs/architecture.md, "Determinism
contract"). The time grids, the references and the abort status are compared exactly. Bit for
bit equality is asked only of two runs on the machine that runs the test (ports, resume,
cache: their own tests), never of a stored hash.

A change of physics or numerics that is meant to change the arrays (an integrator, a model
parameter) regenerates the references with one command, and says so in its commit::

    .venv/bin/python scripts/golden.py write

and ``.venv/bin/python scripts/golden.py check`` prints how far this machine's runs are from them.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from support import ROOT

_spec = importlib.util.spec_from_file_location("golden", ROOT / "scripts" / "golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)

REGENERATE = ".venv/bin/python scripts/golden.py write"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each pinned campaign run once on this machine: name -> its trial arrays."""
    base = tmp_path_factory.mktemp("golden")
    return {name: golden.run_pinned(name, base / name) for name in golden.PINNED}


@pytest.mark.parametrize("name", sorted(golden.PINNED))
def test_campaign_trial_arrays_equal_the_golden_reference(runs, name):
    meta, ref = golden.load_reference(golden.GOLDEN_DIR / f"{name}.npz")
    assert meta["overrides"] == golden.PINNED[name], f"{name}: the reference was written for other overrides"
    problems = golden.compare(ref, golden.reduce_trials(runs[name]))
    assert not problems, (f"{name} differs from its golden reference (written with {meta['versions']}, this is "
                          f"{golden.versions()}): " + "; ".join(problems)
                          + f". If the change is meant, regenerate with `{REGENERATE}` and say so in the commit.")


def test_a_run_is_within_the_tolerance_of_itself_and_rtol_is_below_the_detection_requirement(runs):
    ref = golden.reduce_trials(runs["experiment3"])
    assert golden.compare(ref, ref) == []
    assert set(golden.deviations(ref, ref).values()) == {0.0}
    assert golden.RTOL <= 1e-6 / 100  # a 1e-6 change must exceed the tolerance by far, not by rounding


def _columns(a):
    return a.reshape(a.shape[0], -1)  # a view: writing it writes the array


@pytest.mark.parametrize("how", ["scaled", "one_sample"])
@pytest.mark.parametrize("key", golden.KEYS)
def test_a_change_of_1e_6_relative_in_any_pinned_array_fails(runs, key, how):
    """An array in the last trial where its last non-zero column is not zero (learning has made
    the error small by then) scaled by 1 + 1e-6, or one tick of that column moved by 1e-6 of the
    column's largest magnitude in the trial: the comparison fails and names the array."""
    trials = [dict(d) for d in runs["default20"]]
    ref = golden.reduce_trials(trials)
    c = max(c for d in trials for c in np.flatnonzero(np.any(_columns(np.asarray(d[key])), axis=0)))
    j = max(i for i, d in enumerate(trials) if np.any(_columns(np.asarray(d[key]))[:, c]))
    a = np.array(trials[j][key], dtype=float)
    if how == "scaled":
        a *= 1 + 1e-6
    else:
        col = _columns(a)[:, c]
        col[len(col) // 3] += 1e-6 * np.max(np.abs(col))
    trials[j][key] = a
    problems = golden.compare(ref, golden.reduce_trials(trials))
    assert any(p.startswith(f"{key}:") for p in problems), problems


def test_the_trial_count_and_the_abort_status_are_exact(runs):
    trials = runs["experiment3"]
    ref = golden.reduce_trials(trials)
    assert golden.compare(ref, golden.reduce_trials(trials[:2]))[0].startswith("trial count")
    changed = [dict(d) for d in trials]
    changed[2]["aborted"], changed[2]["abort_reason"] = np.bool_(True), np.str_("stroke exceeded")
    assert any(p.startswith("abort status") for p in golden.compare(ref, golden.reduce_trials(changed)))


def test_the_script_writes_and_checks_references_in_a_small_mode(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, str(ROOT / "scripts" / "golden.py"), *args], capture_output=True,
                              text=True, cwd=ROOT, timeout=600)

    out = run("write", "--names", "experiment3", "--trials", "2", "--dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    meta, ref = golden.load_reference(tmp_path / "experiment3.npz")
    assert ref["aborted"].shape == (2,) and meta["versions"] == golden.versions()
    out = run("check", "--names", "experiment3", "--trials", "2", "--dir", str(tmp_path))
    assert out.returncode == 0 and "equal within" in out.stdout, out.stdout + out.stderr
    out = run("check", "--names", "nope", "--dir", str(tmp_path))
    assert out.returncode == 2 and "unknown campaign" in out.stderr
