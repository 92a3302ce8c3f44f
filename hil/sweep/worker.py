"""What a sweep's Dask workers run: one point = one campaign in process, into its run folder.

:func:`run_point` is the task. It runs :func:`hil.campaign.learn.run_campaign` in the worker
process (no figures, no import cost after the first task: :class:`WarmUp` imports the
campaign stack when the worker starts), into the point's run folder, whose writes are
atomic. When the folder already holds the point's campaign (the task runs again after its
worker died, or the sweep is resumed) the campaign is *resumed* from its last completed
trial, so a worker killed mid-campaign loses at most the trial in progress. Any exception
becomes a ``failed`` row with its reason; nothing is raised to the scheduler.

Per worker process, the design of a plant (feedback and learning model, the costliest
part of the set-up, a pure function of the beam parameters and Ts) is cached in memory and
on disk (:mod:`hil.linear.design_cache`), so points that share a plant share it and a
worker whose design is cached never imports python-control; :class:`WarmUp` loads the
nominal machine's design when the worker starts. No point draws figures.

Without a shared file system (``ship=True``) the campaign runs in a scratch folder of the
worker and its files go back to the client in the result (:mod:`hil.sweep.shipping`).

The stop flag: the sweep client sets a :class:`distributed.Event`; a watcher thread of the
point asks for it once a second and a campaign reads the watcher's flag after each trial
(:class:`StopSink`: no round trip to the scheduler in the campaign's thread), and ends as
``interrupted`` (resumable); a task that has not started returns at once.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from distributed import WorkerPlugin

__all__ = ["run_point", "WarmUp", "StopSink", "LOCK_WAIT_S"]

#: How long a point waits for its run folder's lock (held by a campaign of an earlier,
#: cancelled task of the same point on a cluster that outlives the client) before failing.
LOCK_WAIT_S: float = 300.0

class WarmUp(WorkerPlugin):
    """Worker plugin: import the campaign stack and install the set-up cache at worker start.

    Registered by the sweep with ``client.register_plugin``; it runs on every worker that
    is or will be connected (a worker restarted after a death too).
    """

    name = "hil-sweep-warmup"
    idempotent = True

    def setup(self, worker: Any = None) -> None:
        """Import :mod:`hil.campaign.learn` and load the nominal machine's design (:mod:`hil.linear.design_cache`)."""
        import hil.campaign.learn  # noqa: F401  (numpy, mujoco, the emulator)
        from hil.linear.design_cache import campaign_design
        from hil.model.conditions import CONTROL_TS

        campaign_design(None, CONTROL_TS)

    def teardown(self, worker: Any = None) -> None:
        """Nothing to release."""


class _Stopped(KeyboardInterrupt):
    """Raised by :class:`StopSink`: the campaign ends as ``interrupted`` after the trial."""


class StopSink:
    """Campaign sink that ends the campaign after a trial once the sweep's stop event is set.

    The campaign's thread never waits for the scheduler after the first question: a
    watcher thread (:meth:`watch`) asks every ``every_s`` and raises a local flag, which
    :meth:`trial` reads.

    Parameters
    ----------
    event_name : str or None
        Name of the :class:`distributed.Event`; None never stops.
    every_s : float
        How often the watcher asks the scheduler (a stop takes effect within ``every_s``
        plus a trial).
    """

    def __init__(self, event_name: str | None, every_s: float = 1.0) -> None:
        self.event = None
        self.every_s = every_s
        self._stopped = threading.Event()  # the sweep asked to stop (seen by the watcher)
        self._done = threading.Event()  # the campaign ended: the watcher returns
        self._watcher: threading.Thread | None = None
        if event_name is not None:
            from distributed import Event

            self.event = Event(event_name)

    def is_set(self, *, throttled: bool = False) -> bool:
        """Whether the sweep asked to stop (False when the scheduler cannot be asked).

        With ``throttled``, only what the watcher has seen (no round trip to the
        scheduler in the campaign's thread); without, the scheduler is asked now.
        """
        if self.event is None:
            return False
        if throttled or self._stopped.is_set():
            return self._stopped.is_set()
        try:
            stop = bool(self.event.is_set())
        except Exception:  # noqa: BLE001 - a lost scheduler must not fail the campaign
            return False
        if stop:
            self._stopped.set()
        return stop

    def watch(self) -> None:
        """Start the watcher thread (once; nothing without an event)."""
        if self.event is None or self._watcher is not None:
            return
        self._watcher = threading.Thread(target=self._watch, name="hil-sweep-stop-watch", daemon=True)
        self._watcher.start()

    def _watch(self) -> None:
        # is_set, not a long-polling Event.wait: a wait still pending on the scheduler when the
        # cluster closes is cancelled there and logged as an error
        while not self._done.wait(self.every_s):
            try:
                if self.event.is_set():
                    self._stopped.set()
                    return
            except Exception:  # noqa: BLE001 - a lost scheduler: ask again after a while, never fail
                pass

    def stop_watching(self) -> None:
        """End the watcher (at once, unless it is asking the scheduler; it is a daemon thread)."""
        self._done.set()

    def start(self, info: Any) -> None:
        """Nothing to do."""

    def trial(self, rec: Any) -> None:
        """After each trial (already on disk: the run-folder sink comes first): stop if asked."""
        if not rec.replayed and self.is_set(throttled=True):
            raise _Stopped("sweep stopped")

    def close(self, status: str, reason: str | None) -> str | None:
        """End the watcher; nothing to report."""
        self.stop_watching()
        return None


def _metrics(summary: dict[str, Any]) -> dict[str, float | None]:
    """Final and best RMS per view and axis, the axes in the machine's order (the run record's)."""
    from hil.campaign.records import run_from_dict

    run = run_from_dict(summary)
    good = [t for t in run.trials if not t.aborted]
    out: dict[str, float | None] = {}
    for m in ("rms_ek", "rms_et", "rms_et_true"):
        for i, a in enumerate(run.axes):
            vals = [t.rms(m)[i] for t in good if t.rms(m)[i] is not None]
            last = good[-1].rms(m)[i] if good else None
            out[f"final_{m}_{a}"] = last
            out[f"best_{m}_{a}"] = min(vals) if vals else None
    return out


def _run_with_lock_wait(fn: Any, wait_s: float) -> Any:
    from hil.campaign.learn import CampaignError

    deadline = time.monotonic() + wait_s
    while True:
        try:
            return fn()
        except CampaignError as exc:
            if "locked by" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def run_point(index: int, run_dir: str, scenario: dict[str, Any], stop_event: str | None = None,
              lock_wait_s: float = LOCK_WAIT_S, *, ship: bool = False,
              seed_files: dict[str, bytes] | None = None) -> dict[str, Any]:
    """Run (or resume) the campaign of one point; return its result (never raises).

    Parameters
    ----------
    index : int
        The point number (echoed in the result).
    run_dir : str
        The point's run folder (absolute, on a file system the worker can write).
    scenario : dict
        The point's resolved scenario.
    stop_event : str, optional
        Name of the sweep's stop :class:`distributed.Event`.
    lock_wait_s : float
        How long to wait for a run folder locked by an earlier task of this point.
    ship : bool
        No shared file system: run in a scratch folder of this worker (``run_dir`` only
        names the point) and return its files as ``folder`` (:func:`hil.sweep.shipping.pack_folder`).
    seed_files : dict, optional
        With ``ship``: the files the client already has for this point (a partial
        folder), to resume from.

    Returns
    -------
    dict
        ``point, status, reason, trials_run, resumed_from, metrics, theta, wall_s,
        physics_s, worker`` (and ``folder`` with ``ship``); ``status`` is the campaign's
        (``completed``, ``aborted``, ``diverged``, ``interrupted``) or ``failed`` (an
        exception: ``reason`` names it).
    """
    if not ship:
        return _run_point(index, run_dir, scenario, stop_event, lock_wait_s)
    from hil.sweep.shipping import pack_folder, unpack_folder

    scratch = Path(tempfile.mkdtemp(prefix=f"hil-point-{index:05d}-"))
    try:
        local = scratch / "run"
        if seed_files:
            unpack_folder(seed_files, local)
        res = _run_point(index, str(local), scenario, stop_event, lock_wait_s)
        if res["status"] != "failed" or local.is_dir():
            res["folder"] = pack_folder(local)
        return res
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _run_point(index: int, run_dir: str, scenario: dict[str, Any], stop_event: str | None,
               lock_wait_s: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    base = {"point": index, "worker": worker, "metrics": {}, "theta": {}, "trials_run": 0, "resumed_from": None,
            "physics_s": None}
    stop = StopSink(stop_event)
    if stop.is_set():
        return {**base, "status": "interrupted", "reason": "sweep stopped before the point started",
                "wall_s": 0.0}
    stop.watch()
    try:
        from hil.campaign.learn import run_campaign
        from hil.campaign.runfolder import RunFolder
        from hil.campaign.scenario import validate_scenario

        rf = RunFolder(run_dir)
        resume = rf.exists()
        if resume and validate_scenario(rf.read_scenario()) != scenario:
            raise ValueError(f"run folder {run_dir!r} must hold this point's scenario to be resumed; it holds "
                             "another (remove the folder to run the point afresh)")
        summary = _run_with_lock_wait(
            lambda: run_campaign(None if resume else scenario, Path(run_dir), resume=resume, figures=False,
                                 sinks=[stop], trust_machine_code=True),  # the client checked the SPEC's machines
            lock_wait_s)
        trials = summary["trials"]
        good = [t for t in trials if not t["aborted"]]
        theta = {}
        if good:
            last = RunFolder(run_dir).read_trial(good[-1]["trial"])["theta_next"]
            theta = {n: float(v) for n, v in zip(good[-1]["theta"], last)}
        timing = summary.get("timing", {})
        return {**base, "status": summary["status"], "reason": summary.get("stop_reason"),
                "trials_run": len(trials), "resumed_from": len(trials) - timing.get("trials_run", len(trials)),
                "metrics": _metrics(summary), "theta": theta, "physics_s": timing.get("physics_s"),
                "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # noqa: BLE001 - a failed point is a result, not a sweep failure
        return {**base, "status": "failed", "reason": f"{type(exc).__name__}: {exc}",
                "wall_s": time.perf_counter() - t0}
    finally:
        stop.stop_watching()
