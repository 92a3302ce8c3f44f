"""The campaign set-up: ``build(scenario) -> Setup``, and the default paper-like trial (section 6.2).

:func:`build` turns a typed :class:`~hil.campaign.scenario.Scenario` into everything a
campaign needs, once: the machine, the plant (emulator and the port it is driven through),
the feedback controller, the reference, the fixed structure with its basis Psi (eq. 43) and
the learner (a factory of :data:`sdff.registry.LEARNERS`, eq. 44) with its initial
parameters. Nothing below it reads the scenario's dict.

The default trial:
y follows a 4th-order point-to-point profile (the bounds of
:data:`hil.model.conditions.REFERENCE_BOUNDS`, those of the linear section-6 demo), R_z = 0; Ts = 1/128 s, I/O at
1024 Hz; diagonal PD + notch feedback with 5 Hz bandwidth; the feedforward is either
zero or the rigid-body feedforward from the nominal model (theta_a11 = m,
theta_a22 = J, theta_p = suspension stiffness, theta_v = suspension damping) with the
multirate ZOH differentiator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from sdff._validation import check_positive
from sdff.differentiators import make_differentiator
from sdff.learning import Learner, LearningProblem
from sdff.registry import LEARNERS
from sdff.metrics import rms_per_axis
from sdff.structure import FeedforwardStructure
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

from hil.model.beam import BeamParameters
from hil.linear.control_design import machine_feedback, nominal_mass_inertia, rigid_body_data
from hil.model.machine import Machine, load_machine
from hil.model.conditions import AXES, MOTION_START, REFERENCE_BOUNDS, TRIAL_DURATION
from hil.loop.emulator import BeamEmulator
from hil.loop.trial import EmulatorTrial
from hil.plant.io import SensorModel
from hil.campaign.scenario import Scenario, parse_scenario

__all__ = ["Setup", "build", "TrialSetup", "default_reference", "nominal_theta", "make_structure", "trial_summary",
           "run_default_trial", "TRIAL_DURATION", "MOTION_START"]



_BOUND_ORDER = {"v_max": 1, "a_max": 2, "j_max": 3, "s_max": 4}


def default_reference(bounds: dict | None = None, *, t_start: float = MOTION_START, order: int = 4,
                      rz_distance: float = 0.0, axes: tuple[str, ...] = AXES) -> Reference:
    """The paper-like reference: an ``order``-th order point-to-point profile on y (4th by
    default), and R_z = 0 or an R_z move of ``rz_distance`` rad with the same timing.

    Parameters
    ----------
    bounds : dict, optional
        ``distance`` (m) and the bounds ``v_max``, ``a_max``, ``j_max``, ``s_max`` (SI);
        bounds above ``order`` are not used.
    t_start : float
        Start of the move, s.
    order : int
        Order of the profile, 1..4.
    rz_distance : float
        Move of the second axis (the beam's R_z, rad); its bounds are the first axis's scaled
        by ``rz_distance / distance``, so that both moves have the same timing.
    axes : tuple of str
        The machine's axes: the first follows the profile, the second ``rz_distance``, any
        others stay at zero.
    """
    b = dict(REFERENCE_BOUNDS if bounds is None else bounds)
    b.pop("order", None)
    b.pop("rz_distance", None)
    d = b.pop("distance")
    use = {k: v for k, v in b.items() if _BOUND_ORDER.get(k, 0) <= order}
    ry = plan_point_to_point(d, order, t_start=t_start, **use)
    if rz_distance:
        if d == 0:
            raise ValueError(f"rz_distance needs a y move to take its timing from; got distance=0, "
                             f"rz_distance={rz_distance!r}")
        s = abs(rz_distance / d)
        rz = plan_point_to_point(rz_distance, order, t_start=t_start, **{k: v * s for k, v in use.items()})
    else:
        rz = ZeroTrajectory()
    if len(axes) == 1:
        if rz_distance:
            raise ValueError(f"rz_distance needs a second axis; the machine has only {axes}")
        return Reference([ry], names=tuple(axes))
    return Reference([ry, rz] + [ZeroTrajectory() for _ in axes[2:]], names=tuple(axes))


def make_structure(kind: str = "full", machine: Any = None) -> FeedforwardStructure:
    """Fixed structure (57) or (58) on the machine's decoupled inputs and axes.

    The beam's (default): orders (0, 1, 2, 4) on (F_y, T_z) -> (y, R_z); any machine: the
    orders of its ``[feedforward]`` table (default the same).
    """
    if machine is None:
        return FeedforwardStructure(kind, (0, 1, 2, 4), input_names=("F_y", "T_z"), output_names=AXES,
                                    input_units=("N", "N m"), output_units=("m", "rad"))
    orders = tuple(int(m) for m in machine.feedforward.get("orders", (0, 1, 2, 4)))
    return FeedforwardStructure(kind, orders, n_axes=machine.n_axes, input_names=machine.input_names,
                                output_names=machine.axis_names, input_units=machine.input_units,
                                output_units=machine.axis_units)


def nominal_theta(structure: FeedforwardStructure, params: Any = None) -> np.ndarray:
    """Rigid-body feedforward parameters of the nominal model (diagonal entries only).

    ``params``: the beam's :class:`BeamParameters` (default the nominal beam) or a machine
    description, whose rigid-body design data (:func:`hil.linear.control_design.rigid_body_data`)
    give the stiffness, damping and mass terms.
    """
    if isinstance(params, Machine):
        if not isinstance(params.params, BeamParameters):  # any machine but the beam: its [feedback] data
            mass, damping, stiffness = rigid_body_data(params)
            mats = {0: np.diag(stiffness), 1: np.diag(damping), 2: np.diag(mass)}
            return structure.theta(matrices={k: v for k, v in mats.items() if k in structure.orders})
        params = params.params
    p = BeamParameters() if params is None else params
    m, J = nominal_mass_inertia(p)
    return structure.theta(matrices={
        0: np.diag([p.suspension_stiffness_y, p.suspension_stiffness_rz]),
        1: np.diag([p.suspension_damping_y, p.suspension_damping_rz]),
        2: np.diag([m, J]),
    })


@dataclass
class TrialSetup:
    """Emulator, reference, feedback and feedforward basis of a trial / campaign."""

    emulator: BeamEmulator
    reference: Reference
    n_samples: int
    feedback: Any
    structure: FeedforwardStructure
    differentiator: Any
    Psi: np.ndarray
    design: Any = None  # hil.linear.design_cache.CampaignDesign when built with design_cache=True

    @classmethod
    def build(cls, *, structure: str = "full", differentiator: str = "multirate",
              sensor: SensorModel | None = None, params: BeamParameters | None = None,
              bounds: dict | None = None, duration: float = TRIAL_DURATION,
              t_start: float = MOTION_START, order: int = 4, rz_distance: float = 0.0,
              profile: str = "ideal", effects: dict[str, bool] | None = None,
              machine: Any = None, design_cache: bool = False) -> "TrialSetup":
        """Assemble the default set-up (see module docstring).

        ``profile`` (``"ideal"`` or ``"experiment"``) and ``effects`` (switches of single
        effects, e.g. ``{"floor": False}``) select the plant's realism effects
        (:func:`hil.plant.effects.profile_effects`). ``machine`` (a name, a folder or a
        :class:`~hil.model.machine.Machine`; default the beam) is the emulated machine; its
        ``[reference]`` table gives the default bounds.
        ``design_cache``: take the feedback (and the learning model, ``design``) from
        :func:`hil.linear.design_cache.campaign_design`.
        """
        from hil.plant.effects import profile_effects

        duration = check_positive("duration", duration)
        mach = load_machine(machine, params)
        emu = BeamEmulator(machine=mach, sensor=sensor, effects=profile_effects(profile, effects))
        beam = isinstance(mach.params, BeamParameters)
        if bounds is None and not beam:
            bounds = {k: v for k, v in mach.reference.items() if k in REFERENCE_BOUNDS}
        ref = default_reference(bounds, t_start=t_start, order=order, rz_distance=rz_distance,
                                axes=mach.axis_names)
        N = int(round(duration / emu.Ts))
        if ref.t_end > N * emu.Ts:
            raise ValueError(f"duration must cover the motion (ends at {ref.t_end:.3f} s); got duration={duration}")
        design = None
        if design_cache:
            from hil.linear.design_cache import campaign_design

            design = campaign_design(mach, emu.Ts)
            fb = design.feedback
        else:
            fb = machine_feedback(mach, emu.Ts)
        st = make_structure(structure, None if beam else mach)
        diff = make_differentiator(differentiator, emu.Ts)
        return cls(emulator=emu, reference=ref, n_samples=N, feedback=fb, structure=st,
                   differentiator=diff, Psi=st.basis(ref, diff, N), design=design)


@dataclass
class Setup:
    """Everything a campaign runs with, built once from its scenario by :func:`build`.

    Attributes
    ----------
    scenario : Scenario
        The validated scenario it was built from.
    machine : Machine
        The machine description the plant emulates (:func:`hil.model.machine.load_machine` of the
        scenario's ``machine``).
    trial : TrialSetup
        Emulator, reference, samples per trial, feedback, structure, differentiator, basis Psi.
    learner : Learner
        The learning law (:class:`sdff.learning.Learner`), registered in :data:`sdff.registry.LEARNERS`.
    theta0 : ndarray
        The learner's initial parameters (theta, or the signal f of a lifted learner).
    plant : str or None
        The port's address: ``None`` for the in-process plant core, ``udp://HOST:PORT`` for a served plant,
        ``fmi://PATH.fmu`` for an FMU (:mod:`hil.fmi.plant`).
    plant_secret : bytes or None
        The served plant's shared secret (sealed sessions), if it has one.
    """

    scenario: Scenario
    machine: Machine
    trial: TrialSetup
    learner: Learner
    theta0: np.ndarray
    plant: str | None = None
    plant_secret: bytes | None = field(default=None, repr=False)

    @property
    def controller(self) -> Any:
        """The discrete feedback controller K (PD + notch)."""
        return self.trial.feedback.K

    @property
    def reference(self) -> Reference:
        """The reference of every trial."""
        return self.trial.reference

    @property
    def structure(self) -> FeedforwardStructure:
        """The fixed structure (57) / (58)."""
        return self.trial.structure

    def runner(self, first_trial: int = 0, *, record_points: bool = False) -> Any:
        """The plant runner of the port (:class:`sdff.runner.PlantRunner`), its first trial ``first_trial``."""
        t = self.trial
        if self.plant is None:
            from hil.loop.batch import EmulatorRunner

            return EmulatorRunner(t.emulator, t.reference, t.n_samples, controller=self.controller,
                                  first_trial_index=first_trial, record_points=record_points)
        from hil.loop.batch import EmulatorRunner
        from hil.loop.transports import open_plant

        # any transport of the registry (udp://, fmi://, a plug-in's scheme): the scenario's
        # plant settings go with it, the one loop runs on its port
        port = open_plant(self.plant, machine=t.emulator.machine, scenario=self.scenario, secret=self.plant_secret)
        try:
            return EmulatorRunner(port, t.reference, t.n_samples, controller=self.controller, Ts=t.emulator.Ts,
                                  first_trial_index=first_trial)
        except BaseException:
            port.close()
            raise


def _trial_setup(sc: Scenario) -> TrialSetup:
    ref, sen = sc.reference, sc.sensor
    sensor = SensorModel(resolution=sen.quantization, noise_std=sen.noise, delay_ticks=sen.delay_ticks, seed=sc.seed)
    if isinstance(load_machine(sc.machine).params, BeamParameters):
        params = BeamParameters().replace(**sc.plant_dict) if sc.plant else None  # None: the committed model files
    else:  # another machine's builder parameters (the H-gantry's x_c)
        params = dict(sc.plant_dict) or None
    return TrialSetup.build(structure=sc.structure, differentiator=sc.differentiator, sensor=sensor, params=params,
                            bounds=ref.bounds(), duration=ref.duration, t_start=ref.t_start, order=ref.order,
                            rz_distance=ref.rz_distance, profile=sc.profile, effects=sc.effects_dict,
                            machine=sc.machine, design_cache=True)


def build(scenario: Scenario | Mapping[str, Any], *, plant: str | None = None,
          plant_secret: bytes | None = None) -> Setup:
    """Build a campaign's set-up from its scenario (module docstring).

    The learner is built by its registered factory from the diagonal rigid-body model G_d in
    closed loop with the feedback (the paper's learning model ``S G_d``), the basis Psi and
    the weights of (39); initial parameters zero or the nominal model's (``initial``).

    Parameters
    ----------
    scenario : Scenario or mapping
        A scenario (a mapping is validated first, :func:`hil.campaign.scenario.parse_scenario`).
    plant : str, optional
        The port's address (``None``: the in-process plant core).
    plant_secret : bytes, optional
        The served plant's shared secret.
    """
    from hil.linear.control_design import machine_design_model

    sc = parse_scenario(scenario)
    trial = _trial_setup(sc)
    mach = trial.emulator.machine
    theta0 = nominal_theta(trial.structure, mach) if sc.initial == "model" else np.zeros(trial.structure.n_theta)
    w = sc.weights.lists()
    cached = trial.design  # the feedback and S G_d from the design cache (python-control not imported)
    problem = LearningProblem(Psi=trial.Psi, G_d=None if cached else machine_design_model(mach, trial.emulator.Ts),
                              K=trial.feedback.K, SG=cached.learning_model if cached else None, W_e=w["W_e"], W_ff=w["W_ff"], W_dff=w["W_dff"],
                              names=trial.structure.names, theta0=theta0, on_violation="raise")
    learner, x0 = LEARNERS.create(sc.learner, problem)
    return Setup(scenario=sc, machine=mach, trial=trial, learner=learner, theta0=x0, plant=plant,
                 plant_secret=plant_secret)


def trial_summary(tr: EmulatorTrial, axes: tuple[str, ...] = AXES) -> dict:
    """JSON-friendly summary: RMS of e[k] and e(t) per axis (the machine's ``axes``), abort status."""
    ok = ~np.isnan(tr.e).any(axis=1)
    okf = ~np.isnan(tr.e_fine).any(axis=1)
    out = {
        "rms_ek": rms_per_axis(tr.e[ok], axes) if ok.any() else {a: None for a in axes},
        "rms_et": rms_per_axis(tr.e_fine[okf], axes) if okf.any() else {a: None for a in axes},
        "rms_et_true": (rms_per_axis(tr.e_fine_true[okf], axes) if okf.any() and np.isfinite(tr.e_fine_true[okf]).all()
                        else {a: None for a in axes}),
        "max_abs_et": {a: float(np.max(np.abs(tr.e_fine[okf, i]))) if okf.any() else None
                       for i, a in enumerate(axes)},
        "aborted": bool(tr.aborted),
        "abort_reason": tr.abort_reason,
        "abort_time": tr.abort_time,
    }
    return out


def run_default_trial(*, feedforward: str = "model", sensor: SensorModel | None = None,
                      structure: str = "full", differentiator: str = "multirate",
                      profile: str = "ideal", plant: str | None = None,
                      plant_secret: bytes | None = None, machine: Any = None,
                      machine_params: dict | None = None) -> tuple[dict, EmulatorTrial, TrialSetup]:
    """Run the default trial on the plant of realism ``profile`` (or on the served plant at
    ``plant``, ``udp://HOST:PORT``, with its secret, or on the FMU ``fmi://PATH.fmu``); returns
    (summary, trial, setup).

    ``machine`` (default the beam) with its builder's parameters ``machine_params`` (e.g. the
    H-gantry's ``{"x_c": 0.05}``): a machine other than the beam runs its own default trial (the
    ``[reference]`` of its ``machine.toml``) with its nominal rigid-body feedforward.
    """
    if feedforward not in ("model", "none"):
        raise ValueError(f"feedforward must be 'model' or 'none'; got feedforward={feedforward!r}")
    mach = load_machine(machine, machine_params or None)
    kw: dict[str, Any] = {}
    ref = dict(REFERENCE_BOUNDS, t_start=MOTION_START)
    if not isinstance(mach.params, BeamParameters):
        ref = {k: float(v) for k, v in mach.reference.items()}
        kw = {"bounds": {k: v for k, v in ref.items() if k in REFERENCE_BOUNDS},
              "duration": ref.get("duration", TRIAL_DURATION), "t_start": ref.get("t_start", MOTION_START)}
    setup = TrialSetup.build(structure=structure, differentiator=differentiator, sensor=sensor, profile=profile,
                             machine=mach, **kw)
    theta = (nominal_theta(setup.structure, mach) if feedforward == "model"
             else np.zeros(setup.structure.n_theta))
    u_ff = setup.structure.feedforward(setup.Psi, theta)
    if plant is None:
        tr = setup.emulator.run(setup.reference, setup.n_samples, u_ff=u_ff, controller=setup.feedback.K)
    else:  # any transport of the registry, with the profile and the sensor model as its plant settings
        from hil.loop.transports import open_plant

        s = setup.emulator.sensor
        scen = {"profile": profile, "seed": s.seed or 0,
                "sensor": {"quantization": s.resolution, "noise": s.noise_std, "delay_ticks": s.delay_ticks}}
        port = open_plant(plant, machine=setup.emulator.machine, scenario=scen, secret=plant_secret)
        try:
            tr = setup.emulator.run(setup.reference, setup.n_samples, u_ff=u_ff, controller=setup.feedback.K,
                                    port=port)
        finally:
            port.close()
    summary = trial_summary(tr, mach.axis_names)
    summary["config"] = {
        "feedforward": feedforward, "structure": structure, "differentiator": differentiator, "profile": profile,
        "machine": mach.name, "plant": dict(machine_params or {}),
        "Ts": setup.emulator.Ts, "io_tick": setup.emulator.tick, "substeps": setup.emulator.substeps,
        "n_samples": setup.n_samples, "reference": ref,
        "sensor": {k: v for k, v in setup.emulator.sensor.__dict__.items()},
        "theta": setup.structure.as_dict(theta),
    }
    return summary, tr, setup
