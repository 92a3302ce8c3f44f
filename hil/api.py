"""The stable Python surface of ``hil``: a machine, a scenario, one trial or a campaign, a port, a run.

Everything a study script needs, in the order it needs it (the names are re-exported by
``hil`` itself; docs/tutorials/python.md walks through them)::

    import hil

    machine = hil.load_machine("two_mass")             # a library machine or your machine folder
    sc = hil.scenario(machine="two_mass", trials=5)    # defaults + your keys, validated once
    trial = hil.run_trial(sc)                          # one trial: an EmulatorTrial (arrays)
    summary = hil.run_campaign(sc, "runs/mine")        # ILC trials into a run folder
    run = hil.read_run("runs/mine")                    # read it back: the typed record

* :func:`load_machine` -- :class:`Machine`, the description of a machine folder;
* :func:`scenario` -- a validated :class:`Scenario` from defaults, a TOML file or a mapping,
  and keyword overrides; :class:`ScenarioError` names the key at fault;
* :func:`build` -- the :class:`Setup` a campaign runs with (plant, feedback, reference,
  structure, learner);
* :func:`run_trial` -- one trial of a scenario with a given feedforward (``theta`` or
  ``u_ff``), optionally with your own feedback controller; :func:`run_campaign` -- an ILC
  campaign into a run folder;
* :func:`user_feedback` / :func:`save_controller` -- your own python-control controller,
  checked against the machine (:class:`ControllerRefused` says why not);
* :func:`open_port` -- a transport's plant port (``udp://``, ``fmi://``, a plug-in's scheme), and
  :func:`hil.loop.conformance.check_port` (``hil.check_port``) the contract check of a port;
* :func:`hil.campaign.records.read_run` (``hil.read_run``) -- a run folder's typed record (machine,
  axes, units, per-trial RMS and parameters); :func:`open_run` -- the folder itself (scenario,
  summary, trial arrays).

Which names are stable: those of ``hil.__all__``. Everything else (``hil.model.beam``,
``hil.plant``, ``hil.loop.batch``, ...) is importable from its module and documented in the
API reference, but may change between versions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hil.campaign.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from hil.model.machine import Machine, load_machine

__all__ = ["load_machine", "scenario", "build", "run_trial", "run_campaign", "open_port", "open_run",
           "save_controller", "Machine", "Scenario", "ScenarioError"]


def scenario(source: str | Path | Mapping[str, Any] | Scenario | None = None, /, **keys: Any) -> Scenario:
    """A validated scenario: the defaults, then ``source``, then ``keys``.

    Parameters
    ----------
    source : str, Path, mapping or Scenario, optional
        A TOML scenario file, a mapping of its keys and tables, or a scenario to start from.
    **keys
        Top-level keys (``trials=5``, ``machine="two_mass"``, ``controller="k.npz"``) and tables
        as dicts (``reference={"duration": 1.0}``, merged into the source's table).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        A key is unknown or a value out of range (the message names it), or the scenario's
        own controller is refused.

    Examples
    --------
    >>> sc = scenario(machine="two_mass", trials=3, weights={"W_ff": 0.0})
    >>> sc.trials, sc.machine
    (3, 'two_mass')
    """
    if source is None:
        base: dict[str, Any] = {}
    elif isinstance(source, Scenario):
        base = source.to_dict()
    elif isinstance(source, (str, Path)):
        base = load_scenario(source)
    elif isinstance(source, Mapping):
        base = {k: dict(v) if isinstance(v, Mapping) else v for k, v in source.items()}
    else:
        raise ScenarioError(f"source must be a TOML file, a mapping or a Scenario; got {type(source).__name__}")
    for k, v in keys.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), Mapping):
            base[k] = {**base[k], **v}
        else:
            base[k] = dict(v) if isinstance(v, Mapping) else v
    return parse_scenario(base)


def build(sc: Scenario | Mapping[str, Any] | None = None, *, plant: str | None = None,
          plant_secret: bytes | None = None, reference: Any = None) -> Any:
    """The :class:`~hil.campaign.setup.Setup` of a scenario (:func:`hil.campaign.setup.build`).

    ``reference``: your own reference on the machine's axes (arrays through
    :func:`hil.campaign.reference.sampled_reference`), checked against the stroke and the
    current limit before anything runs; default the scenario's (its moves or ``reference.file``).
    """
    from hil.campaign.setup import build as _build

    return _build(parse_scenario({} if sc is None else sc), plant=plant, plant_secret=plant_secret,
                  reference=reference)


def run_trial(sc: Scenario | Mapping[str, Any] | None = None, *, theta: Any = None, u_ff: Any = None,
              controller: Any = None, plant: str | None = None, plant_secret: bytes | None = None,
              trial_index: int = 0, reference: Any = None) -> Any:
    """Run one trial of a scenario's machine, reference and feedback; return its record.

    Parameters
    ----------
    sc : Scenario or mapping, optional
        Default the paper's section 6.2 scenario (the flexible beam).
    theta : array_like, optional
        Feedforward parameters of the scenario's fixed structure (eq. 43: ``u_ff = Psi theta``);
        default the scenario's initial parameters (``initial``: zero or the nominal model's).
    u_ff : array_like (N, n_axes), optional
        The feedforward signal itself, in the machine's decoupled inputs (instead of ``theta``).
    controller : control.StateSpace or control.TransferFunction, optional
        Your own feedback controller (:func:`hil.loop.controller.user_feedback` checks it
        before the trial); default the scenario's.
    plant : str, optional
        ``udp://HOST:PORT`` (a served plant) or ``fmi://PATH.fmu``; default in process.
    plant_secret : bytes, optional
        The served plant's shared secret.
    trial_index : int
        Selects the trial's sensor-noise stream (trial j of a campaign uses j).
    reference : sdff.trajectory.Reference, optional
        Your own reference (as :func:`build`).

    Returns
    -------
    hil.loop.trial.EmulatorTrial
        The trial's arrays: ``t``, ``r``, ``y``, ``e``, ``u_ff``, ``u_fb``, ``currents`` at the
        samples, ``y_fine``, ``e_fine``, ``sensors_fine`` at the I/O ticks, the abort status.
    """
    setup = build(sc, plant=plant, plant_secret=plant_secret, reference=reference)
    if controller is not None:
        from hil.loop.controller import user_feedback

        setup.trial.feedback = user_feedback(controller, setup.machine)
    if u_ff is not None and theta is not None:
        raise ValueError("give theta or u_ff, not both; got both")
    if u_ff is None:
        th = setup.theta0 if theta is None else np.asarray(theta, dtype=float)
        if th.shape != np.shape(setup.theta0):
            raise ValueError(f"theta must have shape {np.shape(setup.theta0)} (the learner's parameters); "
                             f"got shape {th.shape}")
        u_ff = setup.learner.feedforward(th)  # Psi theta (eq. 43), or a lifted learner's signal
    runner = setup.runner(trial_index)
    try:
        runner.run_trial(np.asarray(u_ff, dtype=float))
        return runner.last_trial
    finally:
        close = getattr(runner, "close", None)
        if close is not None:
            close()


def run_campaign(sc: Scenario | Mapping[str, Any] | None = None, run_dir: str | Path | None = None,
                 **options: Any) -> dict[str, Any]:
    """Run (or resume) an ILC campaign into a run folder; :func:`hil.campaign.learn.run_campaign`.

    ``options``: ``resume``, ``rerun``, ``plant``, ``progress``, ``figures``, ``sinks``, ``trials``,
    ``plant_secret``, ``trust_machine_code``, ``reference`` (your own reference, as :func:`build`;
    see there). Returns the run's summary (also ``RUN_DIR/summary.json``).
    """
    from hil.campaign.learn import run_campaign as _run

    return _run(sc, run_dir, **options)


def open_port(address: str, **options: Any) -> Any:
    """The plant port of a transport address (``udp://HOST:PORT``, ``fmi://PATH.fmu``, a plug-in's scheme).

    :func:`hil.loop.transports.open_port`; :func:`hil.check_port` holds a port to the contract.
    """
    from hil.loop.transports import open_port as _open

    return _open(address, **options)


def open_run(run_dir: str | Path) -> Any:
    """A finished (or interrupted) run folder to read: :class:`hil.campaign.runfolder.RunFolder`.

    ``read_scenario()``, ``read_summary()``, ``completed_trials()``, ``read_trial(j)`` (the arrays
    of :class:`hil.sinks.base.TrialRecord`).

    Raises
    ------
    FileNotFoundError
        ``run_dir`` holds no campaign (no ``scenario.json``).
    """
    from hil.campaign.runfolder import RunFolder

    rf = RunFolder(run_dir)
    if not rf.exists():
        raise FileNotFoundError(f"run_dir must be a run folder (with scenario.json); got {str(run_dir)!r}")
    return rf


def save_controller(controller: Any, path: str | Path, machine: Machine | str | None = None) -> Path:
    """Check a python-control controller against ``machine`` and save it for a scenario's ``controller`` key.

    The file holds the discrete ``A``, ``B``, ``C``, ``D`` at the machine's control rate and
    ``dt`` (:func:`hil.loop.controller.load_controller` reads it back).

    Raises
    ------
    hil.loop.controller.ControllerRefused
        The controller does not fit or does not stabilise the machine (nothing is written).
    """
    from hil.loop.controller import user_feedback

    fb = user_feedback(controller, load_machine(machine) if not isinstance(machine, Machine) else machine)
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path must end in .npz; got {str(path)!r}")
    K = fb.K
    np.savez(path, A=np.asarray(K.A, float), B=np.asarray(K.B, float), C=np.asarray(K.C, float),
             D=np.asarray(K.D, float), dt=float(K.dt))
    return path
