"""One trial of the machine under the controller block, and its record (:class:`EmulatorTrial`).

:func:`run_trial` is the in-process loop: per controller sample, one
:meth:`ControllerBlock.sample` and one :meth:`PlantCore.advance` (the hold of ``F`` ticks,
without its :class:`Block`) with :meth:`PlantCore.measured_now`. The batched
runner runs the same function on several cores at once; the UDP client runs the same
controller block against a served plant and assembles its record with the same
:func:`assemble_trial`.

After a fault the trial ends: its tick is ``abort_tick``; readings after it are NaN, and
so are the samples from ``k_abort = ceil(abort_tick / F)`` on (the samples the controller
did not complete before the fault).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdff.runner import TrialResult

from hil.loop.ports import CorePort, PlantPort
from hil.plant.core import PlantCore
from hil.plant.safety import Fault
from hil.loop.controller import ControllerBlock

__all__ = ["EmulatorTrial", "run_trial", "as_port", "assemble_trial", "to_trial_result", "abort_sample"]


@dataclass
class EmulatorTrial:
    """Everything one trial measured (decoupled axes ``(y, rz)``).

    Arrays at the controller rate have ``N`` rows, arrays at the I/O rate ``N F`` rows
    (ticks 0 .. N F - 1). After an abort the rows from the abort on are NaN.

    Attributes
    ----------
    y, e : ndarray (N, 2)
        Measured output and error at the samples (what the controller saw).
    y_fine, e_fine : ndarray (N F, 2)
        Measured output and error at every tick (the sensors' view, with their noise and
        quantisation): the paper's e(t) as a rig would record it.
    y_fine_true, e_fine_true : ndarray (N F, 2)
        The same from the true (noise-free, unquantised, undelayed) positions; NaN when
        the plant does not expose them.
    sensors_fine, sensors_true_fine : ndarray (N F, 5)
        Measured and true displacements of s1..s5.
    currents : ndarray (N, n_act)
        Currents the amplifier drove at each sample tick, A.
    beam_points : ndarray (N, P, 3) or None
        World coordinates of the beam's points at each sample (when recorded).
    """

    Ts: float
    tick: float
    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    e: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    u: np.ndarray
    currents: np.ndarray
    t_fine: np.ndarray
    r_fine: np.ndarray
    y_fine: np.ndarray
    e_fine: np.ndarray
    y_fine_true: np.ndarray
    e_fine_true: np.ndarray
    sensors_fine: np.ndarray
    sensors_true_fine: np.ndarray
    aborted: bool = False
    abort_reason: str | None = None
    abort_tick: int | None = None
    abort_kind: str | None = None
    info: dict[str, Any] = field(default_factory=dict)
    beam_points: np.ndarray | None = None

    @property
    def abort_time(self) -> float | None:
        """Time of the abort in seconds within the trial."""
        return None if self.abort_tick is None else self.abort_tick * self.tick


def abort_sample(abort_tick: int | None, F: int, N: int) -> int:
    """The first sample the controller did not complete before a fault at ``abort_tick``."""
    return N if abort_tick is None else min(N, -(-abort_tick // F))


def assemble_trial(ctrl: ControllerBlock, r: np.ndarray, r_fine: np.ndarray, u_ff: np.ndarray,
                   measured: np.ndarray, raw: np.ndarray | None, applied: np.ndarray,
                   fault: Fault | None) -> EmulatorTrial:
    """Build the :class:`EmulatorTrial` of a finished trial (vectorised post-processing).

    Parameters
    ----------
    ctrl : ControllerBlock
        The controller that ran the trial (its sample log gives u_fb).
    r, r_fine : ndarray
        Reference at the samples (N, 2) and ticks (N F, 2).
    u_ff : ndarray (N, 2)
    measured, raw : ndarray (N F, 5)
        Measured and true readings of ticks 0 .. N F - 1 (``raw`` None when not
        observable, e.g. over the network).
    applied : ndarray (N F, n_act)
        Currents driven on each tick.
    fault : Fault or None
        The fault that ended the trial (ticks at or beyond N F are ignored).
    """
    N, F = r.shape[0], ctrl.ticks_per_sample
    n_ticks = N * F
    if fault is not None and fault.tick >= n_ticks:
        fault = None
    abort_tick = None if fault is None else fault.tick
    k_ab = abort_sample(abort_tick, F, N)
    meas = measured[:n_ticks].copy()
    true = np.full_like(meas, np.nan) if raw is None else raw[:n_ticks].copy()
    if abort_tick is not None:
        meas[abort_tick + 1:] = np.nan
        true[abort_tick + 1:] = np.nan
    ms = list(ctrl.mimo_sensors)
    T_y = ctrl.T_y
    y_fine = meas[:, ms] @ T_y.T
    y_fine_true = true[:, ms] @ T_y.T
    y = y_fine[::F].copy()
    uff = u_ff.copy()
    y[k_ab:] = np.nan
    uff[k_ab:] = np.nan
    sig = ctrl.signals(k_ab)
    u = uff + sig["u_fb"]
    currents = np.full((N, applied.shape[1]), np.nan)
    currents[:k_ab] = applied[:n_ticks:F][:k_ab]
    return EmulatorTrial(
        Ts=ctrl.Ts, tick=ctrl.tick, t=np.arange(N) * ctrl.Ts, r=r, y=y, e=r - y, u_ff=uff,
        u_fb=sig["u_fb"], u=u, currents=currents, t_fine=np.arange(n_ticks) * ctrl.tick,
        r_fine=r_fine, y_fine=y_fine, e_fine=r_fine - y_fine, y_fine_true=y_fine_true,
        e_fine_true=r_fine - y_fine_true, sensors_fine=meas, sensors_true_fine=true,
        aborted=fault is not None, abort_reason=None if fault is None else fault.reason,
        abort_tick=abort_tick, abort_kind=None if fault is None else fault.kind,
    )


def as_port(plant: Any) -> PlantPort:
    """The port of ``plant``: a :class:`PlantPort` as it is, a PlantCore (or an object with
    ``.core``, e.g. :class:`hil.loop.emulator.BeamEmulator`) as its :class:`CorePort`."""
    if isinstance(plant, PlantCore):
        return CorePort(plant)
    core = getattr(plant, "core", None)
    if isinstance(core, PlantCore) and not hasattr(plant, "hold"):
        return CorePort(core)
    if isinstance(plant, PlantPort):
        return plant
    raise TypeError(f"plant must be a PlantPort, a PlantCore or a BeamEmulator; got {type(plant).__name__}")


def run_trial(port: Any, ctrl: ControllerBlock, r: np.ndarray, r_fine: np.ndarray, u_ff: np.ndarray, *,
              trial_index: int = 0, record_points: bool = False) -> EmulatorTrial:
    """Run one trial from rest through a plant port: the one trial loop of every transport.

    Per controller sample k: the controller block reads the measured sensors of tick ``k F``
    and computes the currents, the port holds them for the ``F`` ticks of the period and
    returns the reading of tick ``(k + 1) F``. The trial ends at its last sample or at the
    first fault; its record is assembled from the port's :meth:`PlantPort.record`.

    Parameters
    ----------
    port : PlantPort or PlantCore
        The plant (:mod:`hil.loop.ports`); a PlantCore runs in process (:class:`CorePort`).
    ctrl : ControllerBlock
        With the same tick as the port's machine.
    r, r_fine : ndarray
        Reference at the samples (N, n_axes) and ticks (N F, n_axes)
        (:meth:`ControllerBlock.reference_samples`).
    u_ff : ndarray (N, n_axes)
        Feedforward in the decoupled inputs (the beam's F_y [N], T_z [N m]), finite.
    trial_index : int
        Selects the trial's sensor noise stream.
    record_points : bool
        Record the machine's points at every sample (``EmulatorTrial.beam_points``); the port's
        ``points()`` must observe them (the in-process one does; a ValueError otherwise).
    """
    port = as_port(port)
    N, F = r.shape[0], ctrl.ticks_per_sample
    meas, fault = port.start(trial_index, capacity=N * F)
    ctrl.start(r, u_ff)
    P = None
    if record_points:
        try:
            P = np.full((N,) + port.points().shape, np.nan)
        except NotImplementedError:
            raise ValueError(f"record_points needs a port that observes the machine's points; "
                             f"{type(port).__name__} does not (record_points=False)") from None
    hold, sample = port.hold, ctrl.sample
    if fault is None:
        for k in range(N):
            if P is not None:
                P[k] = port.points()
            meas, fault = hold(sample(k, meas), F)
            if fault is not None:
                break
    rec = port.record()
    n_ticks = N * F
    raw = None if rec.raw is None else rec.raw[:n_ticks]
    tr = assemble_trial(ctrl, r, r_fine, u_ff, rec.measured[:n_ticks], raw, rec.applied[:n_ticks], fault)
    if P is not None and tr.abort_tick is not None:
        P[abort_sample(tr.abort_tick, F, N):] = np.nan
    tr.beam_points = P
    desc = port.describe()
    tr.info = {"substeps": desc.get("substeps"), "ticks_per_sample": F, "trial_index": trial_index,
               **{k: v for k, v in desc.items() if k in ("sensor", "actuator")}}
    return tr


def to_trial_result(tr: EmulatorTrial) -> TrialResult:
    """Convert an :class:`EmulatorTrial` into sdff's :class:`TrialResult`.

    The sdff fields are the measured ones (what the learning sees); ``info`` carries the
    rest (true errors, currents, reference, beam points, abort tick).
    """
    info = {
        "abort_tick": tr.abort_tick, "abort_time": tr.abort_time, "abort_kind": tr.abort_kind,
        "u_fb": tr.u_fb, "currents": tr.currents, "r": tr.r, "r_fine": tr.r_fine,
        "sensors_fine": tr.sensors_fine, "e_fine_true": tr.e_fine_true, "y_fine_true": tr.y_fine_true,
        "beam_points": tr.beam_points, **tr.info,
    }
    return TrialResult(
        e=tr.e, u_ff=tr.u_ff, y=tr.y, u=tr.u, t=tr.t, e_fine=tr.e_fine, y_fine=tr.y_fine,
        t_fine=tr.t_fine, aborted=tr.aborted, abort_reason=tr.abort_reason, info=info,
    )
