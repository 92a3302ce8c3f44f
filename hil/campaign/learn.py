"""ILC campaigns on the emulator: trials, learning, persistence, resume, sinks.

One campaign = ``trials`` trials of the emulated machine with the fixed-structure
feedforward ``u_ff = Psi theta_j`` (eqs. 38, 43, 57/58), learning
``theta_{j+1} = Q theta_j + L e_j`` (eq. 44) with the norm-optimal ILC of
:mod:`sdff.ilc` on the *diagonal rigid-body* model G_d in closed loop with the PD + notch
feedback, as in the paper. The loop is sdff's (:func:`sdff.learning.learn`), with the
campaign's stop rule (RMS e[k] of an axis growing 10x over the first trial's) and one
observer that hands every trial to the sinks (:mod:`hil.sinks`: run folder, Rerun,
progress), which receive arrays only.

Persistence: the run folder is locked for the campaign's life; every completed trial is
written atomically before the next starts; ``resume`` verifies the folder (scenario hash,
trial indices, the theta chain) and continues from the last completed trial with the
parameters that trial produced, and with the trial index seeding the sensor noise, so a
resumed campaign equals an uninterrupted one. An aborted trial is recorded and ends the
campaign; nothing is learned from it. SIGINT / SIGTERM end it cleanly after the trial in
progress is dropped (status ``interrupted``, resumable).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from sdff.ilc import NormOptimalILC
from sdff.learning import RmsGrowth, learn
from sdff.metrics import rms_per_axis
from sdff.runner import TrialResult

from hil.model.beam import BeamParameters
from hil.linear.control_design import machine_design_model
from hil.model.machine import load_machine
from hil.model.conditions import AXES
from hil.plant.io import SensorModel
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, RunFolderLocked, unique_run_dir
from hil.campaign.scenario import resolve_scenario, validate_scenario
from hil.sinks.base import CampaignInfo, CampaignSink, TrialRecord
from hil.sinks.callback import ProgressSink
from hil.sinks.persist import RunFolderSink
from hil.loop.batch import EmulatorRunner
from hil.campaign.setup import TrialSetup, nominal_theta

__all__ = ["CampaignError", "run_campaign", "build_campaign", "default_run_dir", "trial_arrays",
           "trial_summary_record"]


class CampaignError(RuntimeError):
    """The campaign cannot start or continue (e.g. an existing run folder without --resume)."""


def default_run_dir(scenario: dict[str, Any], root: str | Path = "runs") -> Path:
    """A new, unique ``runs/<UTC time to the us>_<random>_<structure>_<differentiator>`` (created)."""
    return unique_run_dir(root, f"{scenario['structure']}_{scenario['differentiator']}")


def build_campaign(scenario: dict[str, Any]) -> tuple[TrialSetup, Any, np.ndarray]:
    """Emulator set-up, learning law and initial parameters for a resolved scenario.

    ``learner = "basis"``: :class:`sdff.ilc.NormOptimalILC` on theta (eq. 44), initial
    theta zero or the nominal model's. ``learner = "lifted"``: :class:`sdff.lifted_ilc.LiftedILC`
    on the free signal f[k] (N, 2), initial f zero or the nominal model's feedforward
    ``Psi theta_model``; its result applies only to the reference it learned on.
    """
    ref = dict(scenario["reference"])
    duration = ref.pop("duration")
    t_start = ref.pop("t_start")
    order = ref.pop("order", 4)
    rz_distance = ref.pop("rz_distance", 0.0)
    sen = scenario["sensor"]
    sensor = SensorModel(resolution=sen["quantization"], noise_std=sen["noise"],
                         delay_ticks=sen["delay_ticks"], seed=scenario["seed"])
    plant = scenario.get("plant") or {}  # None: the nominal machine from the committed model files
    if isinstance(load_machine(scenario.get("machine")).params, BeamParameters):
        params = BeamParameters().replace(**plant) if plant else None
    else:  # another machine's builder parameters (the H-gantry's x_c)
        params = dict(plant) or None
    setup = TrialSetup.build(structure=scenario["structure"], differentiator=scenario["differentiator"],
                             sensor=sensor, params=params, bounds=ref, duration=duration, t_start=t_start, order=order,
                             rz_distance=rz_distance, profile=scenario.get("profile", "ideal"),
                             effects=scenario.get("effects"), machine=scenario.get("machine"))
    w = scenario["weights"]
    G_d = machine_design_model(setup.emulator.machine, setup.emulator.Ts)
    if scenario["initial"] == "model":
        theta0 = nominal_theta(setup.structure, setup.emulator.machine)
    else:
        theta0 = np.zeros(setup.structure.n_theta)
    if scenario.get("learner", "basis") == "lifted":
        from sdff.ilc import process_sensitivity
        from sdff.lifted_ilc import LiftedILC

        ilc = LiftedILC(process_sensitivity(G_d, setup.feedback.K), setup.n_samples, W_e=w["W_e"],
                        W_ff=w["W_ff"], W_dff=w["W_dff"], on_violation="raise")
        return setup, ilc, setup.structure.feedforward(setup.Psi, theta0)
    ilc = NormOptimalILC.from_loop(setup.Psi, G_d, setup.feedback.K, W_e=w["W_e"], W_ff=w["W_ff"],
                                   W_dff=w["W_dff"], names=setup.structure.names, on_violation="raise")
    return setup, ilc, theta0


def trial_arrays(j: int, res: TrialResult, theta: np.ndarray, theta_next: np.ndarray) -> dict[str, Any]:
    """The arrays of trial ``j`` as the run folder stores them (keys: :class:`hil.sinks.TrialRecord`)."""
    info = res.info
    arrays = {
        "trial": np.int64(j), "t": res.t, "t_fine": res.t_fine, "r": info["r"], "r_fine": info["r_fine"],
        "y": res.y, "y_fine": res.y_fine, "e": res.e, "e_fine": res.e_fine,
        "e_fine_true": info["e_fine_true"], "u_ff": res.u_ff, "u_fb": info["u_fb"], "u": res.u,
        "currents": info["currents"], "sensors_fine": info["sensors_fine"], "theta": theta,
        "theta_next": theta_next, "aborted": np.bool_(res.aborted),
        "abort_reason": np.str_(res.abort_reason or ""),
    }
    if info.get("beam_points") is not None:
        arrays["beam_points"] = info["beam_points"]
    return arrays


def _rms(x: np.ndarray | None, axes: Sequence[str]) -> dict[str, float | None]:
    if x is None:
        return {a: None for a in axes}
    ok = ~np.isnan(x).any(axis=1)
    return rms_per_axis(x[ok], tuple(axes)) if ok.any() else {a: None for a in axes}


def trial_summary_record(j: int, data: dict[str, Any], names: Sequence[str],
                         axes: Sequence[str] = AXES) -> dict[str, Any]:
    """JSON-friendly summary of one trial (a line of ``trials.jsonl``); ``axes``: the machine's."""
    return {
        "trial": j,
        "rms_ek": _rms(data["e"], axes),
        "rms_et": _rms(data["e_fine"], axes),
        "rms_et_true": _rms(data.get("e_fine_true"), axes),
        "theta": {n: float(v) for n, v in zip(names, data["theta"])} if names else {},
        "aborted": bool(data["aborted"]),
        "abort_reason": str(data["abort_reason"]) or None,
    }


class _SinkObserver:
    """The learning loop's observer: trial -> arrays + summary -> every sink."""

    def __init__(self, sinks: list[CampaignSink], names: Sequence[str], axes: Sequence[str] = AXES) -> None:
        self.sinks, self.names, self.axes = sinks, tuple(names), tuple(axes)
        self.trials: list[dict] = []
        self.physics_s = 0.0
        self.sink_s = 0.0
        self.last_aborted = False

    def emit(self, j: int, arrays: dict[str, Any], replayed: bool) -> None:
        t0 = time.perf_counter()
        summary = trial_summary_record(j, arrays, self.names, self.axes)
        self.trials.append(summary)
        rec = TrialRecord(index=j, arrays=arrays, summary=summary, replayed=replayed)
        for s in self.sinks:
            s.trial(rec)
        self.last_aborted = summary["aborted"]
        self.sink_s += time.perf_counter() - t0

    def on_trial(self, j: int, theta: np.ndarray, theta_next: np.ndarray, trial: TrialResult) -> None:
        self.emit(j, trial_arrays(j, trial, theta, theta_next), replayed=False)


class _Timed:
    """A PlantRunner wrapper that measures the physics time of the trials."""

    def __init__(self, runner: Any, obs: _SinkObserver) -> None:
        self.runner, self.obs = runner, obs
        self.Ts, self.n_samples = runner.Ts, runner.n_samples

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        t0 = time.perf_counter()
        try:
            return self.runner.run_trial(u_ff)
        finally:
            self.obs.physics_s += time.perf_counter() - t0


def _interrupt_handler(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def run_campaign(
    scenario: dict[str, Any] | None = None,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    rerun: str | None = "off",
    plant: str | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
    figures: bool = True,
    sinks: Sequence[CampaignSink] = (),
    trials: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) an ILC campaign and return its summary.

    Parameters
    ----------
    scenario : dict, optional
        A resolved scenario (:func:`hil.campaign.scenario.resolve_scenario`); ignored when resuming
        (the run folder's own scenario is used). Default: the paper's section 6.2.
    run_dir : path, optional
        The run folder; default a new ``runs/<time>_<random>_<structure>_<differentiator>``.
    resume : bool
        Continue the campaign in ``run_dir`` from its last completed trial.
    rerun : str
        ``off``, ``spawn``, ``connect[=ADDR]``, ``serve[=PORT]`` or ``save=PATH.rrd``.
    plant : str, optional
        ``None`` for the in-process emulator, or ``udp://HOST:PORT`` for a served plant.
    progress : callable, optional
        ``progress(j, trials, trial_summary)`` after each computed trial.
    figures : bool
        Write the figures at the end.
    sinks : sequence of CampaignSink
        More sinks (they receive every trial, see :mod:`hil.sinks.base`).
    trials : int, optional
        Resume only: extend the campaign to this many trials (the scenario's ``trials``
        is updated).
    """
    if resume:
        if run_dir is None:
            raise CampaignError("resume needs the run folder; got run_dir=None")
        rf = RunFolder(run_dir)
        if not rf.exists():
            raise CampaignError(f"run folder to resume must contain scenario.json; got {str(run_dir)!r}")
    else:
        scenario = resolve_scenario() if scenario is None else validate_scenario(scenario)
        rf = RunFolder(run_dir if run_dir is not None else default_run_dir(scenario))
    try:
        rf.lock()
    except RunFolderLocked as exc:
        raise CampaignError(str(exc)) from None
    try:
        return _run_locked(rf, scenario, resume, rerun, plant, progress, figures, list(sinks), trials)
    finally:
        rf.unlock()


def _run_locked(rf: RunFolder, scenario: dict | None, resume: bool, rerun: str | None, plant: str | None,
                progress: Callable | None, figures: bool, extra_sinks: list, trials: int | None) -> dict[str, Any]:
    try:
        if resume:
            done = rf.verify()
            scenario = validate_scenario(rf.read_scenario())
            if trials is not None and trials != scenario["trials"]:
                scenario = validate_scenario({**scenario, "trials": trials})
                rf.write_scenario(scenario)
                rf.write_manifest(scenario)
            elif rf.read_manifest() is None:  # a folder made before run.json
                rf.write_manifest(scenario)
        else:
            done = rf.create(scenario)
    except (RunFolderCorrupt, FileExistsError) as exc:
        raise CampaignError(str(exc)) from None
    setup, ilc, theta = build_campaign(scenario)
    names = tuple(ilc.names or ())  # none for the lifted learner (it learns a signal, not parameters)
    want_points = rerun not in (None, "off")
    sinks: list[CampaignSink] = [RunFolderSink(rf)]
    rerun_sink = None
    if want_points:
        from hil.sinks.rerun import RerunSink  # rerun is imported only when a campaign streams

        rerun_sink = RerunSink(rerun, recording_id=rf.path.name)
        sinks.append(rerun_sink)
    if progress is not None:
        sinks.append(ProgressSink(progress))
    sinks.extend(extra_sinks)
    core = setup.emulator.core
    mach = core.machine
    point_names, groups = core.beam_point_groups()
    info = CampaignInfo(
        run_dir=str(rf.path), scenario=scenario, trials=scenario["trials"], axes=mach.axis_names,
        axis_units=mach.axis_units, inputs=mach.input_names, input_units=mach.input_units,
        parameter_names=tuple(names),
        parameter_units=tuple(p.unit for p in setup.structure.parameters) if names else (),
        frozen=tuple(getattr(ilc.report, "inactive", ()) or ()), Ts=setup.emulator.Ts, tick=setup.emulator.tick,
        beam_groups=groups, beam_point_names=tuple(point_names), first_trial=len(done))
    obs = _SinkObserver(sinks, names, mach.axis_names)
    history = []
    # SIGINT / SIGTERM: a clean, resumable stop, whatever the process inherited
    # (only the main thread may set handlers: a campaign in a worker thread, e.g. of a sweep, leaves them alone)
    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    status, stop_reason = "running", None
    try:
        for s in old:
            signal.signal(s, _interrupt_handler)
        for s in sinks:
            s.start(info)
        rf.write_summary(_summary(rf, scenario, setup, ilc, [], "running", {}))
        if resume:
            rf.reset_records(())
        for j in done:  # a resumed campaign: replay what is already there
            data = rf.read_trial(j)
            obs.emit(j, data, replayed=True)
            if resume:
                rf.append_record(obs.trials[-1])
            history.append(data["e"])
            theta = data["theta_next"]
            if obs.last_aborted:
                break
        start = len(obs.trials)
        if obs.trials and obs.last_aborted:
            status, stop_reason = "aborted", obs.trials[-1]["abort_reason"]
        elif start >= scenario["trials"]:
            status = "completed"
        else:
            runner = _make_runner(setup, plant, start, want_points)
            try:
                out = learn(_Timed(runner, obs), ilc, theta, scenario["trials"], first_trial=start,
                            stop=RmsGrowth(10.0, axis_names=setup.emulator.machine.axis_names), observers=[obs],
                            history=history)
            finally:
                close = getattr(runner, "close", None)
                if close is not None:
                    close()
            status = {"non_finite": "diverged"}.get(out.status, out.status)
            stop_reason = out.stop_reason
    except KeyboardInterrupt:  # the trial in progress is lost; the completed ones are on disk
        for j in rf.completed_trials()[len(obs.trials):]:  # written just before the interrupt
            obs.trials.append(trial_summary_record(j, rf.read_trial(j), names, mach.axis_names))
            rf.append_record(obs.trials[-1])
        status = "interrupted"
        stop_reason = (f"interrupted after {len(obs.trials)} completed trials; continue with "
                       f"hil campaign --resume {rf.path}")
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    start = info.first_trial
    # the outcome is on disk before the sinks close (a served Rerun stream lingers there)
    rf.write_summary(_summary(rf, scenario, setup, ilc, obs.trials, status,
                              {"stop_reason": stop_reason, "stream_warning": None,
                               "timing": {"physics_s": obs.physics_s, "sinks_s": obs.sink_s,
                                          "trials_run": len(obs.trials) - start}}))
    warnings = [w for w in (s.close(status, stop_reason) for s in sinks) if w]
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    start = info.first_trial
    extra = {"stop_reason": stop_reason, "stream_warning": "; ".join(warnings) or None,
             "timing": {"physics_s": obs.physics_s, "sinks_s": obs.sink_s,
                        "trials_run": len(obs.trials) - start}}
    summary = _summary(rf, scenario, setup, ilc, obs.trials, status, extra)
    if figures:
        from hil.campaign.figures import campaign_figures

        rf.write_summary(summary)
        summary["figures"] = [str(p) for p in campaign_figures(rf.path)]
    rf.write_summary(summary)
    return summary


def _make_runner(setup: TrialSetup, plant: str | None, start: int, points: bool) -> Any:
    if plant is None:
        return EmulatorRunner(setup.emulator, setup.reference, setup.n_samples, controller=setup.feedback.K,
                              first_trial_index=start, record_points=points)
    from hil.net.client import UdpPlantRunner

    return UdpPlantRunner(plant, setup.reference, setup.n_samples, controller=setup.feedback.K,
                          params=setup.emulator.machine, first_trial_index=start, sensor=setup.emulator.sensor)


def _summary(rf: RunFolder, scenario: dict, setup: TrialSetup, ilc: NormOptimalILC, trials: list[dict],
             status: str, extra: dict[str, Any]) -> dict[str, Any]:
    st = setup.structure
    lifted = bool(getattr(ilc, "reference_specific", False))
    return {
        "run_dir": str(rf.path),
        "status": status,
        "scenario": scenario,
        "learner": {"name": scenario.get("learner", "basis"), "reference_specific": lifted,
                    "note": ("the learned feedforward f[k] applies only to the reference it was learned on"
                             if lifted else "theta applies to any reference (Psi is recomputed for it)")},
        "units": {p.name: p.unit for p in st.parameters} if not lifted else {},
        "convergence": ilc.report.as_dict(),
        "feedback": setup.feedback.as_dict(),
        "trials": trials,
        **extra,
    }
