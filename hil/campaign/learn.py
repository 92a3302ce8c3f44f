"""ILC campaigns on the emulator: ``learn(setup, stop, sinks)``, persistence, resume.

One campaign = ``trials`` trials of the emulated machine with the fixed-structure
feedforward ``u_ff = Psi theta_j`` (eqs. 38, 43, 57/58), learning
``theta_{j+1} = Q theta_j + L e_j`` (eq. 44) with the norm-optimal ILC of
:mod:`sdff.ilc` on the *diagonal rigid-body* model G_d in closed loop with the PD + notch
feedback, as in the paper. The loop is sdff's (:func:`sdff.learning.learn`), with the
campaign's stop rule (RMS e[k] of an axis growing 10x over the first trial's) and one
observer that hands every trial to the sinks (:mod:`hil.sinks`: run folder, Rerun,
progress), which receive arrays only. :func:`run_campaign` is the whole campaign: the run
folder, :func:`hil.campaign.setup.build` (the set-up from the typed scenario), :func:`learn`
(the trials), the summary and the figures.

Persistence: the run folder is locked for the campaign's life; every completed trial is
written atomically before the next starts; ``resume`` verifies the folder (scenario hash,
trial indices, the theta chain) and continues from the last completed trial with the
parameters that trial produced, and with the trial index seeding the sensor noise, so a
resumed campaign equals an uninterrupted one. An aborted trial is recorded and ends the
campaign; nothing is learned from it. SIGINT / SIGTERM end it cleanly after the trial in
progress is dropped (status ``interrupted``, resumable).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from sdff.learning import RmsGrowth, StopRule
from sdff.learning import learn as learn_trials
from sdff.runner import TrialResult

from hil.model.conditions import AXES
from hil.model.trust import UntrustedMachineCode, check_machine_code
from hil.loop.controller import check_controller_code
from hil.campaign.records import layout_from_setup, record_header, trial_entry
from hil.campaign.runfolder import RunFolder, RunFolderCorrupt, RunFolderLocked, UnsafePathError, unique_run_dir
from hil.campaign.scenario import Scenario, parse_scenario
from hil.campaign.setup import Setup, build, preflight
from hil.sinks.base import CampaignInfo, CampaignSink, TrialRecord, make_sink

__all__ = ["CampaignError", "CampaignOutcome", "run_campaign", "learn", "default_run_dir", "trial_arrays",
           "trial_summary_record"]


class CampaignError(RuntimeError):
    """The campaign cannot start or continue (e.g. an existing run folder without --resume)."""


def default_run_dir(scenario: Scenario | Mapping[str, Any], root: str | Path = "runs") -> Path:
    """A new, unique ``runs/<UTC time to the us>_<random>_<structure>_<differentiator>`` (created)."""
    sc = parse_scenario(scenario)
    return unique_run_dir(root, f"{sc.structure}_{sc.differentiator}")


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


def trial_summary_record(j: int, data: dict[str, Any], names: Sequence[str],
                         axes: Sequence[str] = AXES) -> dict[str, Any]:
    """JSON-friendly summary of one trial (a line of ``trials.jsonl``, :func:`hil.campaign.records.trial_entry`);
    ``axes``: the machine's."""
    return trial_entry(j, data, axes, names)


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


@contextlib.contextmanager
def _clean_stop() -> Iterator[None]:
    """SIGINT / SIGTERM raise KeyboardInterrupt (a clean, resumable stop), whatever the process
    inherited; only the main thread may set handlers (a campaign in a sweep's worker thread leaves them)."""
    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    try:
        for s in old:
            signal.signal(s, _interrupt_handler)
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class CampaignOutcome:
    """How :func:`learn` ended: ``status`` (``completed``, ``aborted``, ``diverged``, ``interrupted``),
    the reason, the per-trial records and the time spent in physics and in the sinks."""

    status: str
    stop_reason: str | None
    trials: list[dict] = field(default_factory=list)
    physics_s: float = 0.0
    sinks_s: float = 0.0
    trials_run: int = 0
    failure: OSError | None = None  # a served-plant or run-folder error that ended the run

    @property
    def timing(self) -> dict[str, Any]:
        """``physics_s``, ``sinks_s``, ``trials_run`` as the summary records them."""
        return {"physics_s": self.physics_s, "sinks_s": self.sinks_s, "trials_run": self.trials_run}


def _campaign_info(setup: Setup, folder: RunFolder, first_trial: int) -> CampaignInfo:
    lrn, st, emu = setup.learner, setup.structure, setup.trial.emulator
    names = tuple(lrn.names or ())  # none for the lifted learner (it learns a signal, not parameters)
    mach = emu.core.machine
    point_names, groups = emu.core.beam_point_groups()
    return CampaignInfo(
        run_dir=str(folder.path), scenario=setup.scenario.to_dict(), trials=setup.scenario.trials,
        axes=mach.axis_names, axis_units=mach.axis_units, inputs=mach.input_names, input_units=mach.input_units,
        parameter_names=names,
        parameter_units=tuple(p.unit for p in st.parameters) if names else (), frozen=tuple(lrn.inactive),
        Ts=emu.Ts, tick=emu.tick, beam_groups=groups, beam_point_names=tuple(point_names), first_trial=first_trial)


def _replay(folder: RunFolder, done: Sequence[int], obs: _SinkObserver, resume: bool, theta: np.ndarray
            ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Re-send the trials already on disk (a resumed campaign); the theta to continue from, the errors."""
    if resume:
        folder.reset_records(())
    history = []
    for j in done:
        data = folder.read_trial(j)
        obs.emit(j, data, replayed=True)
        if resume:
            folder.append_record(obs.trials[-1])
        history.append(data["e"])
        theta = data["theta_next"]
        if obs.last_aborted:
            break
    return theta, history


def _run_trials(setup: Setup, stop: StopRule, obs: _SinkObserver, theta: np.ndarray, history: list,
                record_points: bool) -> tuple[str, str | None]:
    start, n = len(obs.trials), setup.scenario.trials
    if obs.trials and obs.last_aborted:
        return "aborted", obs.trials[-1]["abort_reason"]
    if start >= n:
        return "completed", None
    runner = setup.runner(start, record_points=record_points)
    try:
        out = learn_trials(_Timed(runner, obs), setup.learner, theta, n, first_trial=start, stop=stop,
                           observers=[obs], history=history)
    finally:
        close = getattr(runner, "close", None)
        if close is not None:
            close()
    return {"non_finite": "diverged"}.get(out.status, out.status), out.stop_reason


def learn(setup: Setup, stop: StopRule | None, sinks: Sequence[CampaignSink], *, folder: RunFolder,
          done: Sequence[int] = (), resume: bool = False, record_points: bool = False) -> CampaignOutcome:
    """Run a built campaign's trials into its sinks (module docstring); stop cleanly on SIGINT / SIGTERM.

    Parameters
    ----------
    setup : Setup
        From :func:`hil.campaign.setup.build`.
    stop : StopRule or None
        Default: RMS e[k] of an axis growing 10x over the first trial's (:class:`sdff.learning.RmsGrowth`).
    sinks : sequence of CampaignSink
        They receive every trial (replayed ones too, with ``replayed=True``).
    folder : RunFolder
        The locked run folder (its trials ``done`` are replayed; the interrupted trial is lost).
    done : sequence of int
        Trials already in the folder.
    resume : bool
        The folder's records are rewritten from its trials while replaying.
    record_points : bool
        Record the beam's points for a viewer.
    """
    stop = RmsGrowth(10.0, axis_names=setup.machine.axis_names) if stop is None else stop
    info = _campaign_info(setup, folder, len(done))
    obs = _SinkObserver(list(sinks), info.parameter_names, info.axes)
    status, reason, failure = "running", None, None
    try:
        with _clean_stop():
            for s in obs.sinks:
                s.start(info)
            folder.write_summary(_summary(folder, setup, [], "running", {}))
            theta, history = _replay(folder, done, obs, resume, setup.theta0)
            status, reason = _run_trials(setup, stop, obs, theta, history, record_points)
    except KeyboardInterrupt:  # the trial in progress is lost; the completed ones are on disk
        for j in folder.completed_trials()[len(obs.trials):]:  # written just before the interrupt
            obs.trials.append(trial_summary_record(j, folder.read_trial(j), obs.names, obs.axes))
            folder.append_record(obs.trials[-1])
        status = "interrupted"
        reason = (f"interrupted after {len(obs.trials)} completed trials; continue with "
                  f"hil campaign --resume {folder.path}")
    except (ConnectionError, TimeoutError) as exc:  # the served plant failed or misbehaved
        failure, status, reason = exc, "aborted", f"served plant: {exc}"
    except OSError as exc:  # the run folder became unwritable (exit 4 with the path)
        failure, status, reason = exc, "aborted", f"run folder: {exc}"
    return CampaignOutcome(status, reason, obs.trials, obs.physics_s, obs.sink_s, len(obs.trials) - len(done),
                           failure)


def _open_folder(rf: RunFolder, scenario: Scenario | None, resume: bool, trials: int | None,
                 trust_machine_code: bool | None = None) -> tuple[Scenario, list[int]]:
    """Create the campaign in ``rf``, or verify it and read its scenario (extended to ``trials``)."""
    try:
        if not resume:
            return scenario, rf.create(scenario.to_dict())
        done = rf.verify()
        raw = rf.read_scenario()
        check_machine_code(raw.get("machine"), origin=f"run folder {str(rf.path)!r} (scenario.json)",
                           trust=trust_machine_code)
        check_controller_code(raw.get("controller"), origin=f"run folder {str(rf.path)!r} (scenario.json)",
                              trust=trust_machine_code)
        scenario = parse_scenario(raw)
        if trials is not None and trials != scenario.trials:
            scenario = scenario.replace({"trials": trials})
            rf.write_scenario(scenario.to_dict())
            rf.write_manifest(scenario.to_dict())
        elif rf.read_manifest() is None:  # a folder made before run.json
            rf.write_manifest(scenario.to_dict())
        return scenario, done
    except (RunFolderCorrupt, FileExistsError, UntrustedMachineCode) as exc:
        raise CampaignError(str(exc)) from None


def _sinks(rf: RunFolder, rerun: str | None, progress: Callable | None, extra: Sequence[CampaignSink]
           ) -> list[CampaignSink]:
    sinks: list[CampaignSink] = [make_sink("runfolder", rf)]
    if rerun not in (None, "off"):  # rerun is imported only when a campaign streams
        sinks.append(make_sink("rerun", rerun, recording_id=rf.path.name))
    if progress is not None:
        sinks.append(make_sink("progress", progress))
    return [*sinks, *extra]


def run_campaign(
    scenario: Scenario | Mapping[str, Any] | None = None,
    run_dir: str | Path | None = None,
    *,
    resume: bool = False,
    rerun: str | None = "off",
    plant: str | None = None,
    progress: Callable[[int, int, dict], None] | None = None,
    figures: bool = True,
    sinks: Sequence[CampaignSink] = (),
    trials: int | None = None,
    plant_secret: bytes | None = None,
    trust_machine_code: bool | None = None,
    reference: Any = None,
) -> dict[str, Any]:
    """Run (or resume) an ILC campaign and return its summary.

    Parameters
    ----------
    scenario : Scenario or mapping, optional
        The scenario (a mapping is validated, :func:`hil.campaign.scenario.parse_scenario`);
        ignored when resuming (the run folder's own scenario is used). Default: the paper's section 6.2.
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
        Write the figures at the end (drawn in a figure process forked at the start, which loads
        matplotlib while the trials run, where :func:`hil.campaign.figworker.can_prefork` allows).
    sinks : sequence of CampaignSink
        More sinks (they receive every trial, see :mod:`hil.sinks.base`).
    trials : int, optional
        Resume only: extend the campaign to this many trials (the scenario's ``trials``
        is updated).
    plant_secret : bytes, optional
        The served plant's shared secret (:func:`hil.net.secret.read_secret_file`).
    trust_machine_code : bool, optional
        Resume only: run the Python of the machine folder the run folder's scenario names
        (:mod:`hil.model.trust`); default the process-wide setting (off: refused).
    reference : sdff.trajectory.Reference, optional
        A caller's own reference on the machine's axes (arrays through
        :func:`hil.campaign.reference.sampled_reference`), checked before anything is written; it is
        not stored in the run folder: a resume must pass it again (a file reference, the scenario's
        ``reference.file``, is resumed from the scenario).

    Raises
    ------
    ConnectionError, TimeoutError
        The served plant failed (no answer, busy, invalid answers); the summary says
        "aborted" with the reason first.
    CampaignError
        The run folder became unwritable during the run (the summary updated if it can be).
    """
    from hil.campaign.figworker import FigureWorker

    worker = FigureWorker.start() if figures else None  # matplotlib loads beside the trials
    try:
        rf, scenario, early = _locked_folder(scenario, run_dir, resume, plant, plant_secret, reference)
    except BaseException:
        if worker is not None:
            worker.close()
        raise
    try:
        sc, done = _open_folder(rf, scenario, resume, trials, trust_machine_code)
        setup = early if early is not None else build(sc, plant=plant, plant_secret=plant_secret, reference=reference)
        rf.layout = layout_from_setup(setup)  # the trial files are read against the built campaign's shapes
        all_sinks = _sinks(rf, rerun, progress, sinks) + ([worker.sink()] if worker is not None else [])
        out = learn(setup, None, all_sinks, folder=rf, done=done, resume=resume,
                    record_points=rerun not in (None, "off"))
        return _finish(rf, setup, out, all_sinks, figures, worker)
    finally:
        if worker is not None:
            worker.close()
        rf.unlock()


def _locked_folder(scenario: Any, run_dir: str | Path | None, resume: bool, plant: str | None,
                   plant_secret: bytes | None, reference: Any) -> tuple[RunFolder, Any, Setup | None]:
    """The run folder, locked, with the scenario checked and (new campaigns) built before anything is
    written: a scenario or learning problem it cannot take is refused with no folder created."""
    early: Setup | None = None
    if resume:
        if run_dir is None:
            raise CampaignError("resume needs the run folder; got run_dir=None")
        rf = RunFolder(run_dir)
        if not rf.exists():
            raise CampaignError(f"run folder to resume must contain scenario.json; got {str(run_dir)!r}")
    else:
        scenario = preflight({} if scenario is None else scenario, plant)
        early = build(scenario, plant=plant, plant_secret=plant_secret, reference=reference)
        rf = RunFolder(run_dir if run_dir is not None else default_run_dir(scenario))
    try:
        rf.lock()
    except (RunFolderLocked, UnsafePathError) as exc:
        raise CampaignError(str(exc)) from None
    return rf, scenario, early


def _finish(rf: RunFolder, setup: Setup, out: CampaignOutcome, sinks: Sequence[CampaignSink],
            figures: bool, worker: Any = None) -> dict[str, Any]:
    """The summary: on disk before the sinks close (a served Rerun stream lingers there), then with
    the sinks' warnings, then with the figures."""
    extra = {"stop_reason": out.stop_reason, "stream_warning": None, "timing": out.timing}
    if out.failure is not None:
        _fail(rf, _summary(rf, setup, out.trials, out.status, extra), out.failure, sinks, out.status, out.stop_reason)
    rf.write_summary(_summary(rf, setup, out.trials, out.status, extra))
    warnings = [w for w in (s.close(out.status, out.stop_reason) for s in sinks) if w]
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    extra["stream_warning"] = "; ".join(warnings) or None
    summary = _summary(rf, setup, out.trials, out.status, extra)
    if warnings:  # without warnings the summary on disk is already this one (no second synced write)
        rf.write_summary(summary)
    if figures:
        from hil.campaign.figures import campaign_figures

        paths = worker.figures(rf.path) if worker is not None else campaign_figures(rf.path)
        summary["figures"] = [str(p) for p in paths]
        rf.write_summary(summary)
    return summary


def _fail(rf: RunFolder, summary: dict, failure: OSError, sinks: Sequence[Any], status: str,
          stop_reason: str | None) -> None:
    """A run that ended on a plant or filesystem error: record "aborted" with the reason
    where the folder still allows it, close the sinks, and raise (exit 5 / exit 4)."""
    try:
        rf.write_summary(summary)
        written = ""
    except OSError as exc:
        written = f"; the summary could not be updated either ({exc})"
    for s in sinks:
        try:
            s.close(status, stop_reason)
        except Exception:  # noqa: BLE001 - the run's own error is the one to report
            pass
    if isinstance(failure, (ConnectionError, TimeoutError)):
        raise failure
    raise CampaignError(f"the run folder must stay writable during the run; {failure}{written} (the completed "
                        f"trials are in {rf.path}: restore access and continue with hil campaign --resume)") from None


def _summary(rf: RunFolder, setup: Setup, trials: list[dict], status: str, extra: dict[str, Any]) -> dict[str, Any]:
    lrn, sc = setup.learner, setup.scenario
    lifted = bool(lrn.reference_specific)
    return {
        **record_header(setup, rf.layout),
        "run_dir": str(rf.path),
        "status": status,
        "scenario": sc.to_dict(),
        "learner": {"name": sc.learner, "reference_specific": lifted,
                    "note": ("the learned feedforward f[k] applies only to the reference it was learned on"
                             if lifted else "theta applies to any reference (Psi is recomputed for it)")},
        "units": {p.name: p.unit for p in setup.structure.parameters} if not lifted else {},
        "convergence": lrn.report.as_dict(),
        "feedback": setup.trial.feedback.as_dict(),
        "trials": trials,
        **extra,
    }
