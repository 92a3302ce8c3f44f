"""Table 1 of the paper with the outputs stepped by MuJoCo: G2 and G4 as physics.

The plug-in behind ``sdff table1 --plant mujoco`` (entry point ``mujoco`` of the group
``sdff.table1_plants``, :mod:`sdff.plugins`): a :class:`sdff.paper.siso.Table1Plant` whose
open-loop outputs come from the machines ``mass_damper_spring`` (G2, eq. 26) and ``two_mass``
(G4, eq. 29), run by the plant core (:class:`hil.plant.core.PlantCore`, the only code that
steps MuJoCo) instead of the exact ZOH discretisation.

What is compared (section 4.2: open loop, Ts = 5 ms, e(t) every 0.5 ms):

* the input u[k] of Table 1 is held for one controller period by the amplifier (ZOH at the
  machine's 2 kHz I/O tick, 10 ticks per Ts), ``current = force / force_constant``;
* the output is the *true* displacement of the machine's sensor at every tick (the physics,
  without the sensor's quantisation: Table 1 compares the integrator with the exact solution),
  read before the command of the tick acts, as the exact solution's y(t_i);
* Table 1's reference moves 1 (m), and the tuning's basis responses move further (the
  response of G4 to the acceleration basis is r / (m1 + m2)), while the machines' stroke is
  millimetres: every run is scaled so that the machine's linear model (``linear_model`` of its
  folder, the closed form) peaks at half the stroke, and the output is divided by the same
  factor. The MJCF is linear (slide joints, linear springs and dampers, no limits, no
  contacts) and RK4 is a linear map of the state and the input, so the scaling changes
  nothing but the rounding; the machine's limits (stroke, current) stay active, and a run
  that trips or saturates is an error.

The integrator settings are the machines' own (their MJCF: RK4, the step of
``scripts/accuracy_study.py``'s choice); :attr:`MujocoTable1Plant.description` states them.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sdff._validation import check_int, check_positive
from sdff.simulate import simulate_sampled_data

from hil.model.machine import Machine, load_machine
from hil.plant.core import PlantCore

__all__ = ["TABLE1_MACHINES", "MujocoTable1Plant", "table1_plant"]

#: The machine of each Table 1 case.
TABLE1_MACHINES: dict[str, str] = {"G2": "mass_damper_spring", "G4": "two_mass"}

_INTEGRATORS = {int(v): k for k, v in mujoco.mjtIntegrator.__members__.items()}


def _integrator_text(core: PlantCore) -> str:
    opt = core.model.opt
    name = _INTEGRATORS.get(int(opt.integrator), str(opt.integrator)).removeprefix("mjINT_")
    return f"{name}, timestep {opt.timestep:g} s ({core.substeps} per {core.tick_s:g} s tick)"


class MujocoTable1Plant:
    """Open-loop outputs of G2 / G4 stepped by MuJoCo (module docstring).

    Parameters
    ----------
    machines : mapping, optional
        Case name -> machine (name, folder or :class:`Machine`); default :data:`TABLE1_MACHINES`.

    Attributes
    ----------
    description : str
        The machines and their integrator settings.
    """

    def __init__(self, machines: dict[str, str | Machine] | None = None) -> None:
        spec = dict(TABLE1_MACHINES if machines is None else machines)
        self._cores = {case: PlantCore(machine=load_machine(m)) for case, m in spec.items()}
        self._linear = {case: core.machine.linear() for case, core in self._cores.items()}
        self.description = "MuJoCo via hil.plant.core: " + "; ".join(
            f"{case} = {core.machine.name} ({_integrator_text(core)})" for case, core in self._cores.items())

    def core(self, case: str) -> PlantCore:
        """The plant core of a case."""
        if case not in self._cores:
            raise ValueError(f"case must be one of {sorted(self._cores)}; got {case!r}")
        return self._cores[case]

    def __call__(self, case: str, u: np.ndarray, Ts: float, fine: int) -> np.ndarray:
        """The true output at ``t_i = i Ts / fine`` (i < N fine) for the input ``u`` held per Ts, from rest."""
        core = self.core(case)
        mach = core.machine
        Ts = check_positive("Ts", Ts)
        fine = check_int("fine", fine, minimum=1)
        if abs(Ts - mach.control_ts) > 1e-12 * Ts:
            raise ValueError(f"Ts must be the machine {mach.name!r}'s control period {mach.control_ts}; got {Ts}")
        F = mach.ticks_per_sample
        if F % fine:
            raise ValueError(f"fine must divide the {F} ticks per sample of machine {mach.name!r}; got {fine}")
        u = np.asarray(u, dtype=float)
        if u.ndim != 1 or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be a finite 1-D array; got shape {u.shape}")
        N = u.size
        peak = float(np.max(np.abs(simulate_sampled_data(self._linear[case], Ts, N, u_ff=u, fine=F).y_fine)))
        scale = 0.5 * mach.stroke / peak if peak > 0 else 1.0
        kf = mach.force_constants[0]
        core.start(0, capacity=N * F)
        for k in range(N):
            blk = core.hold([u[k] * scale / kf], F)
            if blk.fault is not None or blk.saturated:
                raise ValueError(f"the Table 1 input of {case} does not fit machine {mach.name!r} (fault "
                                 f"{blk.fault}, saturated {blk.saturated}) at sample {k}")
        y = core.tape.raw[:N * F, 0] / scale
        return y[::F // fine].copy()


def table1_plant() -> Any:
    """The factory of the ``mujoco`` entry point (:mod:`sdff.plugins`): a :class:`MujocoTable1Plant`."""
    return MujocoTable1Plant()
