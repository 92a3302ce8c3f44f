"""Reuse a campaign's learned feedforward on another reference (task flexibility, section 5).

:func:`final_theta` reads what a campaign learned: the parameters its next trial would
use (``theta_next`` of its last completed trial). :func:`run_with_theta` runs one trial
of the emulator with them on a reference of your choice and records it in a run folder
of its own, together with where theta came from.

For the basis learner (eq. 44) theta parameterises the feedforward controller F(theta)
(eq. 38), so ``u_ff = Psi(r_new) theta``: Psi is recomputed for the new reference. The
lifted learner's f[k] is a signal learned for its training reference only: it is reused
as is (and refused when the trial length differs), and the output says so.
"""

from __future__ import annotations

import copy
import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, scenario_hash, unique_run_dir
from hil.campaign.scenario import ScenarioError, validate_scenario

__all__ = ["final_theta", "run_with_theta"]


def final_theta(run_dir: str | Path) -> tuple[np.ndarray, dict[str, Any], dict[str, Any]]:
    """The parameters a campaign learned, its scenario and where they come from.

    Returns
    -------
    theta : ndarray
        ``theta_next`` of the last completed trial (theta (n_theta,) or f (N, 2)).
    scenario : dict
        The campaign's resolved scenario.
    source : dict
        ``run_dir``, ``trial`` (the trial whose update it is), ``scenario_sha256``,
        ``learner``, ``read_at`` (UTC).

    Raises
    ------
    FileNotFoundError, RunFolderCorrupt
        No campaign there, or a damaged one (the message names the file).
    """
    rf = RunFolder(run_dir)
    if not rf.exists():
        raise FileNotFoundError(f"--theta-from must be a campaign run folder with scenario.json; got {str(run_dir)!r}")
    done = rf.verify()  # every trial file checked against the scenario's shapes before it is read
    if not done:
        raise RunFolderCorrupt(rf.path, f"run folder {str(rf.path)!r} must hold at least one completed trial; "
                                        "got none (run the campaign first)")
    raw = rf.read_scenario()
    from hil.model.trust import UntrustedMachineCode, check_machine_code

    try:
        check_machine_code(raw.get("machine"), origin=f"--theta-from {str(run_dir)!r} (its scenario.json)")
    except UntrustedMachineCode as exc:
        raise RunFolderCorrupt(rf.path, str(exc)) from None
    scenario = validate_scenario(raw)
    j = done[-1]
    data = rf.read_trial(j)
    theta = np.asarray(data["theta_next"], dtype=float)
    source = {"run_dir": str(rf.path.resolve()), "trial": int(j), "scenario_sha256": scenario_hash(scenario),
              "learner": scenario.get("learner", "basis"),
              "read_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    return theta, scenario, source


def _feedforward(built: Any, theta: np.ndarray, source: dict[str, Any], sc: dict[str, Any]
                 ) -> tuple[np.ndarray, str]:
    """The trial's u_ff from a campaign's theta on the new set-up, and how it was transferred (module docstring)."""
    setup = built.trial
    if built.learner.reference_specific:
        m = built.machine.n_axes
        if theta.shape != (setup.n_samples, m):
            raise ScenarioError(f"the lifted learner's f has {theta.shape[0]} samples and applies to its own "
                                f"reference only; the new trial must keep reference.duration (N={theta.shape[0]}, "
                                f"{m} axes); got N={setup.n_samples}")
        return theta, "f reused as is (learned for its training reference only)"
    if theta.shape != (setup.structure.n_theta,):
        raise ScenarioError(f"theta from {source['run_dir']} has shape {theta.shape}; the structure "
                            f"{sc['structure']!r} needs ({setup.structure.n_theta},)")
    return setup.structure.feedforward(setup.Psi, theta), "theta reused, Psi recomputed for the new reference"


def run_with_theta(run_dir: str | Path, reference: dict[str, Any] | None = None, *,
                   out: str | Path | None = None, sensor: dict[str, Any] | None = None,
                   profile: str | None = None, plant: dict[str, Any] | None = None) -> dict[str, Any]:
    """One emulator trial with a campaign's learned feedforward on a (new) reference.

    Parameters
    ----------
    run_dir : path
        The campaign whose final theta to use.
    reference : dict, optional
        Reference keys to change (those of a scenario's ``[reference]`` table:
        ``distance``, ``v_max``, ..., ``order``, ``rz_distance``, ``t_start``,
        ``duration``); the rest are the campaign's.
    out : path, optional
        Run folder for the trial (default a new ``runs/<time>_<random>_trial``).
    sensor : dict, optional
        Sensor keys to change (``quantization``, ``noise``, ``delay_ticks``).
    profile : str, optional
        Realism profile of the plant (default: the campaign's).
    plant : dict, optional
        ``[plant]`` keys to change: the machine's parameters for this trial (e.g. the H-gantry's
        carriage position ``{"x_c": -0.05}``: parameters learned at one x_c tried at another).

    Returns
    -------
    dict
        The trial's summary (RMS per axis, measured and true), ``theta_from`` and
        ``run_dir``.
    """
    from hil.campaign.learn import trial_arrays, trial_summary_record
    from hil.campaign.setup import build

    theta, scenario, source = final_theta(run_dir)
    sc = copy.deepcopy(scenario)
    for key, val in (reference or {}).items():
        if key not in sc["reference"]:
            raise ScenarioError(f"unknown reference key {key!r}; expected one of {sorted(sc['reference'])}")
        sc["reference"][key] = val
    for key, val in (sensor or {}).items():
        if key not in sc["sensor"]:
            raise ScenarioError(f"unknown sensor key {key!r}; expected one of {sorted(sc['sensor'])}")
        sc["sensor"][key] = val
    if profile is not None:
        sc["profile"] = profile
    sc["plant"] = {**sc.get("plant", {}), **(plant or {})}
    sc["trials"] = 1
    built = build(sc)
    sc = built.scenario.to_dict()
    setup, learner = built.trial, built.learner
    lifted = bool(learner.reference_specific)
    u_ff, transfer = _feedforward(built, theta, source, sc)
    from hil.campaign.records import layout_from_setup, record_header

    rf = RunFolder(out if out is not None else unique_run_dir("runs", "trial"))
    rf.layout = layout_from_setup(built)
    rf.lock()
    try:
        rf.create(sc)
        res = built.runner().run_trial(u_ff)
        arrays = trial_arrays(0, res, theta, theta)
        names = tuple(learner.names or ())
        rec = trial_summary_record(0, arrays, names, setup.emulator.machine.axis_names)
        rf.write_trial(0, arrays)
        rf.append_record(rec)
        summary = {**record_header(built, rf.layout), "run_dir": str(rf.path),
                   "status": "aborted" if res.aborted else "completed",
                   "scenario": sc, "theta_from": {**source, "transfer": transfer}, "trials": [rec],
                   "learner": {"name": sc["learner"], "reference_specific": lifted}}
        rf.write_summary(summary)
    finally:
        rf.unlock()
    return summary
