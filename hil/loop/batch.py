"""Plant runners on the plant core: in-process (:class:`EmulatorRunner`) and batched
(:class:`BatchedRunner`). Both implement sdff's :class:`~sdff.runner.PlantRunner`
contract (u_ff in, measured trial out) with the same :func:`hil.loop.trial.run_trial`,
so they give bit-identical trials for the same inputs and seeds.

The UDP runner (:class:`hil.net.client.UdpPlantRunner`) runs the same controller block
against a served plant.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from sdff._validation import check_int
from sdff.runner import TrialResult, check_u_ff

from hil.plant.core import PlantCore
from hil.loop.controller import ControllerBlock
from hil.loop.trial import EmulatorTrial, run_trial, to_trial_result

__all__ = ["EmulatorRunner", "BatchedRunner", "TrialJob", "as_core"]


def as_core(plant: Any) -> PlantCore:
    """The :class:`PlantCore` of ``plant`` (a PlantCore or a :class:`hil.loop.emulator.BeamEmulator`)."""
    if isinstance(plant, PlantCore):
        return plant
    core = getattr(plant, "core", None)
    if isinstance(core, PlantCore):
        return core
    raise TypeError(f"plant must be a PlantCore or a BeamEmulator; got {type(plant).__name__}")


class EmulatorRunner:
    """Run trials of the emulated machine in process, for the ILC loop.

    Parameters
    ----------
    plant : PlantCore, BeamEmulator or PlantPort
        The in-process machine, or the port of a transport (:mod:`hil.loop.ports`; closed by
        :meth:`close`).
    reference : Reference
        The trial-invariant two-axis reference ``(y, R_z)``.
    n_samples : int
        Samples per trial.
    controller : control.StateSpace, optional
        Discrete feedback (dt = Ts), e.g. ``design_feedback().K``.
    Ts : float, optional
        Controller sampling time (default: the plant machine's control period).
    first_trial_index : int
        Index of the next trial (selects its sensor noise stream); a resumed campaign continues
        from where it stopped.
    record_points : bool
        Record the beam's points at the samples (``info["beam_points"]``), e.g. for the
        3D view in Rerun.
    """

    def __init__(self, plant: Any, reference: Any, n_samples: int, *, controller: Any = None,
                 Ts: float | None = None, first_trial_index: int = 0, record_points: bool = False) -> None:
        if not isinstance(plant, PlantCore) and hasattr(plant, "hold") and hasattr(plant, "machine"):
            self.core, self.port = None, plant  # a transport's port (e.g. an FMU): the runner closes it
            machine, tick = plant.machine, plant.machine.tick
        else:
            self.core = self.port = as_core(plant)
            machine, tick = self.core.machine, self.core.tick_s
        Ts = getattr(plant, "Ts", None) if Ts is None else Ts
        kw = {} if Ts is None else {"Ts": Ts}
        self.controller_block = ControllerBlock(controller, machine, tick=tick, **kw)
        self.Ts = self.controller_block.Ts
        self.fine = self.controller_block.ticks_per_sample
        self.n_samples = check_int("n_samples", n_samples, minimum=1)
        self.reference = reference
        self.controller = controller
        self._r, self._r_fine = self.controller_block.reference_samples(reference, self.n_samples)
        self.trial_index = check_int("first_trial_index", first_trial_index, minimum=0)
        self.record_points = bool(record_points)
        self.last_trial: EmulatorTrial | None = None

    def run_emulator_trial(self, u_ff: np.ndarray) -> EmulatorTrial:
        """Run one trial with ``u_ff`` (n_samples, 2) in (F_y, T_z); the full record."""
        u = check_u_ff(u_ff, self.n_samples, self.controller_block.n_axes)
        tr = run_trial(self.port, self.controller_block, self._r, self._r_fine, u,
                       trial_index=self.trial_index, record_points=self.record_points)
        self.trial_index += 1
        self.last_trial = tr
        return tr

    def run_trial(self, u_ff: np.ndarray) -> TrialResult:
        """Run one trial with ``u_ff`` (n_samples, 2) in (F_y, T_z)."""
        return to_trial_result(self.run_emulator_trial(u_ff))

    def close(self) -> None:
        """Close the port of a transport (the in-process core stays usable)."""
        if self.core is None:
            self.port.close()


@dataclass
class TrialJob:
    """One trial for :class:`BatchedRunner`: its plant, controller, reference and inputs.

    Each job needs a plant (and controller block) of its own: the batched runner advances
    jobs at the same time (the process backend runs an equal machine built from
    ``core.spec`` in a worker; the thread backend the job's own).
    """

    core: PlantCore
    controller: ControllerBlock
    r: np.ndarray
    r_fine: np.ndarray
    u_ff: np.ndarray
    trial_index: int = 0
    record_points: bool = False


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_WORKER_CORES: dict[bytes, PlantCore] = {}


def _run_in_worker(spec: dict[str, Any], ctrl: tuple, r: np.ndarray, r_fine: np.ndarray, u_ff: np.ndarray,
                   trial_index: int, record_points: bool) -> EmulatorTrial:
    """A batched job in a worker process: the same machine (cached per spec), the same trial."""
    key = pickle.dumps(spec)
    core = _WORKER_CORES.get(key)
    if core is None:
        core = _WORKER_CORES[key] = PlantCore(**spec)
    mats, machine, Ts, tick = ctrl
    cb = ControllerBlock(mats, machine, Ts=Ts, tick=tick)
    return run_trial(core, cb, r, r_fine, u_ff, trial_index=trial_index, record_points=record_points)


class BatchedRunner:
    """Advance B independent trials together on several cores.

    Each trial runs :func:`hil.loop.trial.run_trial` (the in-process loop: plant core and
    controller block) on a machine of its own, so a trial is bit-identical to the same trial
    run in process. Two backends:

    ``"process"`` (default)
        A pool of ``workers`` processes (spawned once, then reused); each rebuilds the
        job's machine from ``PlantCore.spec`` (cached per spec) and its controller from
        the controller block's matrices, and sends the trial back. The trials run truly in
        parallel.
    ``"thread"``
        A pool of threads on the jobs' own :class:`PlantCore` objects. MuJoCo releases the
        GIL while it integrates, but the per-sample Python of the loop holds it, so the
        threads overlap only the physics.

    Parameters
    ----------
    workers : int, optional
        Processes or threads (default: the cores this process may use).
    backend : {"process", "thread"}
    """

    def __init__(self, workers: int | None = None, *, backend: str = "process") -> None:
        self.workers = _default_workers() if workers is None else check_int("workers", workers, minimum=1)
        if backend not in ("process", "thread"):
            raise ValueError(f"backend must be 'process' or 'thread'; got backend={backend!r}")
        self.backend = backend
        if backend == "process":
            self._pool: Any = ProcessPoolExecutor(max_workers=self.workers,
                                                  mp_context=multiprocessing.get_context("spawn"))
        else:
            self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="hil-batch")

    def run(self, jobs: Sequence[TrialJob]) -> list[EmulatorTrial]:
        """Run the jobs; returns their trials in the order of ``jobs``."""
        jobs = list(jobs)
        cores = [id(j.core) for j in jobs]
        if len(set(cores)) != len(cores):
            raise ValueError("jobs must each have a PlantCore of their own (they run at the same time); "
                             f"got {len(cores) - len(set(cores))} shared")
        if self.backend == "process":
            futures = [self._pool.submit(_run_in_worker, j.core.spec,
                                         (j.controller.mats, j.controller.machine, j.controller.Ts,
                                          j.controller.tick),
                                         j.r, j.r_fine, check_u_ff(j.u_ff, j.r.shape[0], j.controller.n_axes),
                                         j.trial_index,
                                         j.record_points) for j in jobs]
        else:
            futures = [self._pool.submit(run_trial, j.core, j.controller, j.r, j.r_fine,
                                         check_u_ff(j.u_ff, j.r.shape[0], j.controller.n_axes),
                                         trial_index=j.trial_index,
                                         record_points=j.record_points) for j in jobs]
        return [f.result() for f in futures]

    def run_same(self, cores: Sequence[PlantCore], controller: Any, reference: Any, n_samples: int,
                 u_ffs: Sequence[np.ndarray], trial_indices: Sequence[int]) -> list[EmulatorTrial]:
        """B trials of one set-up (one reference, one feedback) with their own u_ff and seeds."""
        if not (len(cores) == len(u_ffs) == len(trial_indices)):
            raise ValueError(f"cores, u_ffs and trial_indices must have the same length; got "
                             f"{len(cores)}, {len(u_ffs)}, {len(trial_indices)}")
        jobs = []
        for core, u, ti in zip(cores, u_ffs, trial_indices):
            cb = ControllerBlock(controller, core.machine, tick=core.tick_s)
            r, rf = cb.reference_samples(reference, n_samples)
            jobs.append(TrialJob(core, cb, r, rf, u, int(ti)))
        return self.run(jobs)

    def close(self) -> None:
        """Stop the worker threads."""
        self._pool.shutdown(wait=True)

    def __enter__(self) -> "BatchedRunner":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
