"""Run a sweep on Dask distributed: a LocalCluster of worker processes, or an existing cluster.

:func:`run_sweep` expands the SPEC into points, creates (or resumes) the sweep folder,
starts the cluster -- ``LocalCluster(n_workers=N, threads_per_worker=1, processes=True)``
by default, or connects to ``scheduler`` (``tcp://HOST:PORT``) -- warms the workers
(:class:`hil.sweep.worker.WarmUp`), submits one task per point not yet done
(:func:`hil.sweep.worker.run_point`) and appends each result to ``results.csv`` as it
arrives, with a progress bar on stderr.

* A failed point (an exception in its campaign, or its worker died more often than the
  scheduler's ``distributed.scheduler.allowed-failures``, default 3) is a ``failed`` row
  with the reason; the sweep goes on. A worker that dies mid-campaign is replaced (the
  LocalCluster's nanny restarts it) and the scheduler runs the task again, which resumes
  the point's run folder: only the trial in progress is lost.
* Ctrl-C / SIGTERM: the stop event is set (campaigns end after their trial in progress,
  queued points return at once), results that arrive within ``grace_s`` are recorded,
  the rest are cancelled, the client and the LocalCluster are closed; the sweep folder is
  resumable (``resume=True`` runs only the points without a row).
* Workers of an existing cluster must import this package (the same version). With
  ``transfer="shared"`` (the default) the workers write the point folders themselves, at
  the same path: on several machines, a shared file system. With ``transfer="dask"`` they
  need no access to the sweep folder: each runs its points in a scratch folder and sends
  every finished point's files back through Dask, compressed; this process writes them
  into the point's folder, synced, before the point's row (:mod:`hil.sweep.shipping`).
  Then a worker that dies mid-campaign costs its point's trials since the point was last
  sent (the point runs again from the files this process has), not only the trial in
  progress as with a shared folder.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import threading
import time
from pathlib import Path
from typing import Any

from hil.sweep.folder import SweepFolder, SweepFolderError
from hil.sweep.progress import SweepProgress
from hil.sweep.spec import Point, SweepSpec
from hil.sweep.table import ResultsTable, table_columns
from hil.sweep.worker import WarmUp, run_point

__all__ = ["SweepError", "run_sweep", "default_workers"]

class SweepError(RuntimeError):
    """The sweep cannot start (bad arguments, an unusable folder, no cluster)."""


def default_workers() -> int:
    """The CPUs this process may use (the LocalCluster's default number of workers)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _theta_names(points: list[Point]) -> list[str]:
    from hil.campaign.setup import make_structure

    names: list[str] = []
    for kind in dict.fromkeys(p.scenario["structure"] for p in points):
        names += [n for n in make_structure(kind).names if n not in names]
    return names


def _axis_names(points: list[Point]) -> list[str]:
    """The axes of the points' machines (the metric columns), in order of first appearance."""
    from hil.model.machine import load_machine

    names: list[str] = []
    for machine in dict.fromkeys(p.scenario.get("machine") for p in points):
        names += [a for a in load_machine(machine).axis_names if a not in names]
    return names


def _param_cells(cols: list[tuple[str, str, int | None]], p: Point) -> dict[str, Any]:
    out = {}
    for col, key, i in cols:
        v = p.params[key]
        out[col] = v if i is None else (v[i] if isinstance(v, list) else v)
    return out


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


class _Session:
    """One run of the sweep client: table, cluster, futures (internal)."""

    def __init__(self, spec: SweepSpec, folder: SweepFolder, table: ResultsTable, points: list[Point],
                 progress: SweepProgress) -> None:
        self.spec, self.folder, self.table, self.points = spec, folder, table, points
        self.cols = list(spec.iter_columns(points))
        self.progress = progress
        self.done = self.failed = 0
        self.ship = False  # the workers send the point folders back (hil.sweep.shipping)
        self.by_status: dict[str, int] = {}

    def record(self, p: Point, res: dict[str, Any]) -> None:
        if res["status"] == "interrupted":  # not a result: the point runs on resume
            return
        run_dir = self.folder.point_dir(p.index)
        trials_run = res.get("trials_run")
        if res["status"] == "failed" and not trials_run:
            from hil.campaign.runfolder import RunFolder

            trials_run = len(RunFolder(run_dir).completed_trials()) if run_dir.is_dir() else 0
        row = {"point": p.index, "variant": p.variant, "sample": p.sample, "status": res["status"],
               "reason": res.get("reason"), "trials_run": trials_run, "resumed_from": res.get("resumed_from"),
               **_param_cells(self.cols, p), **res.get("metrics", {}),
               **{f"theta_{k}": v for k, v in res.get("theta", {}).items() if f"theta_{k}" in self.table.columns},
               "wall_s": res.get("wall_s"), "physics_s": res.get("physics_s"), "worker": res.get("worker"),
               "run_dir": str(run_dir.relative_to(self.folder.path))}
        self.table.append(row)
        self.done += 1
        self.failed += res["status"] == "failed"
        self.by_status[res["status"]] = self.by_status.get(res["status"], 0) + 1


def _failure(p: Point, exc: BaseException) -> dict[str, Any]:
    name = type(exc).__name__
    why = "its worker died" if name == "KilledWorker" else "the task failed"
    return {"point": p.index, "status": "failed", "reason": f"{why}: {name}: {exc}"}


def run_sweep(spec: SweepSpec, out: str | Path | None = None, *, root: str | Path = "runs/sweeps",
              workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              retry_failed: bool = False, progress: bool = True, figure: bool = True,
              spec_text: str | None = None, grace_s: float = 10.0,
              connect_timeout_s: float = 60.0, transfer: str = "shared") -> dict[str, Any]:
    """Run (or resume) a sweep and return its session summary.

    Parameters
    ----------
    spec : SweepSpec
        The validated SPEC (:func:`hil.sweep.spec.load_spec`).
    out : path, optional
        The sweep folder; default a new ``ROOT/<UTC time>_<random>_<spec name>``. Required
        with ``resume``.
    root : path
        Parent of the default sweep folder.
    workers : int, optional
        Worker processes of the LocalCluster (default: the usable CPUs).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler (exclusive with ``workers``).
    resume : bool
        Continue the sweep in ``out``: run only the points without a row.
    retry_failed : bool
        With ``resume``: drop the ``failed`` rows first, so those points run again.
    progress, figure : bool
        Show the progress bar on stderr; write ``sweep.png`` at the end.
    spec_text : str, optional
        The SPEC file's text, kept as ``spec.toml``.
    grace_s : float
        On interruption: how long to wait for running campaigns to end their trial.
    connect_timeout_s : float
        How long to wait for the scheduler and its first worker.
    transfer : {"shared", "dask"}
        How the point folders reach the sweep folder (module docstring).

    Returns
    -------
    dict
        ``sweep_dir, status (completed | interrupted), points, rows, failed, by_status,
        session {points, wall_s, cluster_start_s, points_wall_s, workers}, table, figure``.
    """
    _check_run_args(workers, scheduler, resume, retry_failed, transfer)
    ship = transfer == "dask"
    points = spec.points()
    existed = out is not None and Path(out).exists()
    folder = _open_sweep_folder(spec, out, root, resume)
    table = ResultsTable(folder.results_path)
    forgotten = False
    try:
        rows = _open_table(spec, folder, table, points, resume, retry_failed, spec_text)
        done = {int(r["point"]) for r in rows}
        todo = [p for p in points if p.index not in done]
        bar = SweepProgress(len(points), len(done), enabled=progress)
        session = _Session(spec, folder, table, points, bar)
        session.ship = ship
        if todo:
            status, timing = _run(session, todo, workers, scheduler, grace_s, connect_timeout_s)
        else:  # nothing to run: no cluster
            status, timing = "completed", {"workers": 0, "cluster_start_s": None, "points_wall_s": None}
        bar.close()
        if status == "interrupted" and not resume and session.done == 0:  # e.g. Ctrl-C while the cluster starts
            table.close()
            forgotten = _forget_new_sweep(folder)
    except SweepFolderError as exc:
        raise SweepError(str(exc)) from None
    finally:
        table.close()
        try:
            rows = ResultsTable.read(folder.results_path) if folder.results_path.exists() else []
        finally:
            folder.unlock()
    if forgotten:
        return _forgotten_summary(folder, existed, len(points), timing)
    summary = _session_summary(spec, folder, rows, status, len(points), session.done, timing, figure)
    folder.write_status(summary)
    return summary


def _session_summary(spec: SweepSpec, folder: SweepFolder, rows: list[dict[str, Any]], status: str, n_points: int,
                     done: int, timing: dict[str, Any], figure: bool) -> dict[str, Any]:
    """The summary of a session (:func:`run_sweep`'s return), after the figure when one is due."""
    fig = None
    if figure and status == "completed" and rows:
        from hil.sweep.figure import sweep_figure

        fig = str(sweep_figure(folder.results_path, folder.figure_path, spec))
    by_status: dict[str, int] = {}
    for r in rows:
        by_status[r["status"]] = by_status.get(r["status"], 0) + 1
    return {"sweep_dir": str(folder.path), "status": status, "points": n_points, "rows": len(rows),
            "failed": by_status.get("failed", 0), "by_status": by_status,
            "session": {"points": done, **timing}, "table": str(folder.results_path), "figure": fig}


def _forgotten_summary(folder: SweepFolder, existed: bool, n_points: int, timing: dict[str, Any]) -> dict[str, Any]:
    """The summary of a sweep that kept nothing (:func:`_forget_new_sweep`); its folder removed if it made it."""
    if not existed:
        try:
            os.rmdir(folder.path)
        except OSError:  # not empty: someone else's file is there
            pass
    return {"sweep_dir": None, "status": "interrupted", "points": n_points, "rows": 0, "failed": 0, "by_status": {},
            "session": {"points": 0, **timing}, "table": None, "figure": None, "forgotten": str(folder.path)}


def _forget_new_sweep(folder: SweepFolder) -> bool:
    """Remove what a new sweep wrote when it was interrupted before any point ran (nothing is kept).

    Only the sweep's own files go (``sweep.json``, ``spec.toml``, ``results.csv`` with no row, an
    empty ``points/``); a point folder or a row keeps everything. Returns whether they went.
    """
    from hil.campaign import safefs

    points = folder.path / "points"
    if (points.is_dir() and any(points.iterdir())) or (
            folder.results_path.exists() and ResultsTable.read(folder.results_path)):
        return False
    for name in ("sweep.json", "spec.toml", "results.csv", "status.json", "sweep.png"):
        safefs.unlink(folder.path, folder.path / name)
    if points.is_dir():
        os.rmdir(points)
    return True


def _check_run_args(workers: Any, scheduler: Any, resume: bool, retry_failed: bool, transfer: Any) -> None:
    """The arguments of :func:`run_sweep` that do not depend on the SPEC (errors name them)."""
    if workers is not None and scheduler is not None:
        raise SweepError(f"workers and scheduler are exclusive (a LocalCluster or an existing cluster); got "
                         f"workers={workers!r}, scheduler={scheduler!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepError(f"workers must be an integer >= 1; got workers={workers!r}")
    if scheduler is not None and not (isinstance(scheduler, str) and "://" in scheduler):
        raise SweepError(f"scheduler must be an address like tcp://HOST:PORT; got scheduler={scheduler!r}")
    if retry_failed and not resume:
        raise SweepError("retry_failed needs resume=True (a new sweep has no failed points)")
    if transfer not in ("dask", "shared"):
        raise SweepError(f"transfer must be 'shared' or 'dask'; got transfer={transfer!r}")


def _open_sweep_folder(spec: SweepSpec, out: str | Path | None, root: str | Path, resume: bool) -> SweepFolder:
    """The sweep folder (the existing one to resume, or a new one), locked."""
    if resume:
        if out is None:
            raise SweepError("resume needs the sweep folder; got out=None")
        folder = SweepFolder(out)
        if not folder.exists():
            raise SweepError(f"sweep folder to resume must hold sweep.json; got {str(out)!r}")
    else:
        folder = SweepFolder(out) if out is not None else SweepFolder.new(root, spec.name)
    try:
        folder.lock()
    except SweepFolderError as exc:
        raise SweepError(str(exc)) from None
    return folder


def _open_table(spec: SweepSpec, folder: SweepFolder, table: ResultsTable, points: list[Point], resume: bool,
                retry_failed: bool, spec_text: str | None) -> list[dict[str, Any]]:
    """The results table's rows: the existing ones (failed ones dropped with ``retry_failed``), or a new table."""
    if resume:
        folder.check_spec(spec)
        rows = table.open()
        if retry_failed:
            rows = [r for r in rows if r.get("status") != "failed"]
            table.rewrite(rows)
        return rows
    columns = table_columns([c for c, _, _ in spec.iter_columns(points)], _theta_names(points),
                            _axis_names(points))
    folder.create(spec, columns, spec_text)
    table.create(columns)
    return table.open()


#: Dask settings of the LocalCluster's workers (see :func:`_run`).
_QUIET_WORKERS: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}


def _run(s: _Session, todo: list[Point], workers: int | None, scheduler: str | None, grace_s: float,
         connect_timeout_s: float) -> tuple[str, dict[str, Any]]:
    """Start / connect the cluster, run the points, always close what was started."""
    from distributed import Event, as_completed

    main = threading.current_thread() is threading.main_thread()
    old = signal.getsignal(signal.SIGTERM) if main else None
    if main:
        signal.signal(signal.SIGTERM, _interrupt)
    t0 = time.perf_counter()
    cluster = client = None
    futures: dict[Any, Point] = {}
    status = "completed"
    timing: dict[str, Any] = {"workers": None, "cluster_start_s": None, "points_wall_s": None}
    token = secrets.token_hex(4)
    try:
        cluster, client = _cluster(s, workers, scheduler, connect_timeout_s)
        client.register_plugin(WarmUp(), name=WarmUp.name)
        timing["workers"] = len(client.nthreads())
        timing["cluster_start_s"] = time.perf_counter() - t0
        s.progress.note(f"sweep: {timing['workers']} workers ready after {timing['cluster_start_s']:.1f} s; "
                        f"running {len(todo)} points")
        stop = Event(f"hil-sweep-stop-{token}", client=client)
        t1 = time.perf_counter()
        s.progress.start()
        for p in todo:
            fut = client.submit(run_point, p.index, str(s.folder.point_dir(p.index).resolve()), p.scenario,
                                stop.name, ship=s.ship, seed_files=_seed_files(s, p),
                                key=f"hil-sweep-{token}-p{p.index:05d}", pure=False)
            futures[fut] = p
        ac = as_completed(list(futures))
        try:
            _collect_all(s, client, ac, futures)
            timing["points_wall_s"] = time.perf_counter() - t1
        except KeyboardInterrupt:
            status = "interrupted"
            stop.set()  # campaigns end after their trial in progress; queued points return at once
            _drain(s, ac, futures, grace_s)
            client.cancel(list(futures))
    except KeyboardInterrupt:  # while starting the cluster or submitting
        status = "interrupted"
        if client is not None and futures:
            client.cancel(list(futures))
    finally:
        try:
            if client is not None:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()
            if main:
                signal.signal(signal.SIGTERM, old)
    return status, timing


def _cluster(s: _Session, workers: int | None, scheduler: str | None, connect_timeout_s: float) -> tuple[Any, Any]:
    """``(cluster, client)``: a client of the scheduler (cluster None), or a new quiet LocalCluster."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        s.progress.note(f"sweep: connecting to the Dask scheduler {scheduler} ...")
        try:
            client = Client(scheduler, timeout=connect_timeout_s)
            client.wait_for_workers(1, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"scheduler {scheduler} must be reachable and have a worker within "
                             f"{connect_timeout_s:g} s; got {type(exc).__name__}: {exc}") from None
        return None, client
    n = workers or default_workers()
    s.progress.note(f"sweep: starting a local Dask cluster of {n} worker processes (each imports the "
                    "emulator; this takes a while on a busy machine) ...")
    import dask

    # a worker's event loop takes the GIL from the campaign (between its physics calls)
    # whenever it wakes: the statistical profiler samples every thread's stack every
    # 10 ms, the blocked-loop watchdog ticks every 20 ms, the monitors every 0.1-0.5 s.
    # The sweep uses none of them at that rate.
    # An interrupt (Ctrl-C, SIGTERM) inside LocalCluster() would leave a half-started cluster that
    # Dask's atexit hook then fails to close (AssertionError: Status.init): while the cluster
    # starts, an interrupt is noted, and the cluster, once up, is closed before it is raised.
    interrupted: list[int] = []

    def note(signum: int, _frame: Any) -> None:
        if not interrupted:
            s.progress.note("sweep: interrupted; stopping as soon as the cluster has started ...")
        interrupted.append(signum)

    main = threading.current_thread() is threading.main_thread()
    old = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)} if main else {}
    cluster = client = None
    try:
        with dask.config.set(_QUIET_WORKERS):
            # dashboard_address=None still binds the scheduler's HTTP server to 8787 (and warns
            # when another cluster has it): ":0" takes a free port, silently
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                   silence_logs=logging.ERROR)
        client = Client(cluster)
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if interrupted:
        client.close()
        cluster.close()
        raise KeyboardInterrupt(signal.Signals(interrupted[0]).name)
    return cluster, client


def _collect_all(s: _Session, client: Any, ac: Any, futures: dict[Any, Point]) -> None:
    """Collect the points as they finish, updating the progress bar."""
    threads = sum(client.nthreads().values())
    last_poll = time.monotonic()
    while not ac.is_empty():
        for fut in ac.next_batch(block=False) if ac.has_ready() else ():
            _collect(s, futures.pop(fut), fut)
        if time.monotonic() - last_poll > 2.0:  # workers may die and come back
            threads, last_poll = sum(client.nthreads().values()), time.monotonic()
        s.progress.update(done=s.done, failed=s.failed, running=min(len(futures), threads))
        time.sleep(0.05)


def _drain(s: _Session, ac: Any, futures: dict[Any, Point], grace_s: float) -> None:
    """After an interrupt: collect what finishes within ``grace_s`` (a second Ctrl-C stops waiting)."""
    deadline = time.monotonic() + grace_s
    try:
        while futures and time.monotonic() < deadline:
            for fut in ac.next_batch(block=False) if ac.has_ready() else ():
                _collect(s, futures.pop(fut), fut)
            s.progress.update(done=s.done, failed=s.failed, running=0)
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass


def _seed_files(s: _Session, p: Point) -> dict[str, bytes] | None:
    """What the client has of a point it ships (a partial folder of an earlier session), or None."""
    if not s.ship:
        return None
    from hil.sweep.shipping import pack_folder

    return pack_folder(s.folder.point_dir(p.index)) or None


def _collect(s: _Session, p: Point, fut: Any) -> None:
    try:
        res = fut.result()
    except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost connection, ...
        res = _failure(p, exc)
    files = res.pop("folder", None)
    if files:  # shipped back: on disk (synced) before the row, also for an interrupted point (resumable)
        from hil.sweep.shipping import write_point_files

        try:
            write_point_files(files, s.folder.point_dir(p.index))
        except Exception as exc:  # noqa: BLE001 - a point whose files cannot be written is a failed point
            res = {**res, "status": "failed", "reason": f"writing the point's files failed: "
                                                        f"{type(exc).__name__}: {exc}"}
    s.record(p, res)
