"""An FMU as the campaign's or the trial's plant (``--plant fmi://PATH.fmu``): checks and set-up.

The learning loop's set-up (reference, feedback, feedforward basis) comes from the scenario's
machine, as in process; the FMU replaces the plant only. So that the FMU's trials equal the
in-process ones, the scenario's plant settings are set as FMU parameters before every trial
(:data:`SETTINGS`): an FMU that lacks one of them is accepted only where the scenario keeps
the default. What an FMU cannot be given is refused: ``[plant]`` overrides of the beam's
physics and ``[effects]`` switches (the FMU runs its own build of the machine).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hil.fmi.port import FmiError, FmiPort, fmu_path

__all__ = ["SETTINGS", "scenario_settings", "open_fmi_plant", "check_fmi_plant", "check_machines"]

#: FMU parameter <- (scenario key, default): the plant settings a scenario gives the FMU.
SETTINGS: dict[str, tuple[str, Any]] = {
    "profile": ("profile", "ideal"),
    "seed": ("seed", 0),
    "quantization": ("sensor.quantization", 1e-6),
    "noise": ("sensor.noise", 0.0),
    "delay": ("sensor.delay_ticks", 0),
}


def _as_dict(scenario: Any) -> dict[str, Any]:
    """A scenario as its dict (a typed :class:`hil.campaign.scenario.Scenario`, or a dict of its keys)."""
    return scenario.to_dict() if hasattr(scenario, "to_dict") else dict(scenario)


def scenario_settings(scenario: Any) -> dict[str, tuple[str, Any]]:
    """FMU parameter -> (scenario key, value) of a resolved scenario (:data:`SETTINGS`).

    Raises
    ------
    FmiError
        The scenario has ``[plant]`` overrides or ``[effects]`` switches.
    """
    scenario = _as_dict(scenario)
    if scenario.get("plant"):
        raise FmiError(f"--plant fmi:// runs the FMU's own build of the machine: [plant] overrides cannot be "
                       f"applied to it; got plant={scenario['plant']!r} (drop them, or export an FMU of that build)")
    if scenario.get("effects"):
        raise FmiError(f"--plant fmi:// takes the realism profile, not single [effects] switches; got "
                       f"effects={scenario['effects']!r}")
    out = {}
    for name, (key, _default) in SETTINGS.items():
        where = scenario
        for part in key.split("."):
            where = where.get(part, {}) if isinstance(where, dict) else {}
        out[name] = (key, where if where != {} else _default)
    return out


def check_machines(fmu_machine: Any, machine: Any, path: str) -> None:
    """The FMU's machine must be the scenario's: channel names, I/O tick and decoupled channels.

    Raises
    ------
    FmiError
        Naming the first field that differs.
    """
    pairs = (("actuators", fmu_machine.actuator_names, machine.actuator_names),
             ("sensors", fmu_machine.sensor_names, machine.sensor_names),
             ("axes", fmu_machine.axis_names, machine.axis_names),
             ("decoupling.actuators", fmu_machine.mimo_actuators, machine.mimo_actuators),
             ("decoupling.sensors", fmu_machine.mimo_sensors, machine.mimo_sensors))
    for field, got, want in pairs:
        if tuple(got) != tuple(want):
            raise FmiError(f"plant {path!r} must serve the scenario's machine {machine.name!r}: its {field} are "
                           f"{list(got)}, the scenario's {list(want)}")
    if not np.isclose(fmu_machine.tick, machine.tick, rtol=1e-12, atol=0):
        raise FmiError(f"plant {path!r} must run at the machine's I/O tick {machine.tick!r} s; its machine "
                       f"description says tick={fmu_machine.tick!r} s")


def open_fmi_plant(address: str, scenario: Any, machine: Any) -> FmiPort:
    """The port of ``address`` for ``scenario`` on ``machine``: checked, its parameters set.

    Raises
    ------
    FmiError
        A bad address or FMU (:class:`FmiPort`), another machine, or a setting the FMU
        cannot take.
    """
    settings = scenario_settings(scenario)
    path = fmu_path(address)
    port = FmiPort(path)
    try:
        check_machines(port.machine, machine, str(path))
        params = {}
        for name, (key, value) in settings.items():
            if name in port.parameter_names:
                params[name] = value
            elif value != SETTINGS[name][1]:
                raise FmiError(f"plant {str(path)!r} has no parameter {name!r} to set {key}={value!r} (only the "
                               f"default {SETTINGS[name][1]!r} can be run on it)")
        port.set_parameters(params)
    except BaseException:
        port.close()
        raise
    return port


def check_fmi_plant(address: str, scenario: Any, machine: Any) -> None:
    """Check ``--plant fmi://PATH.fmu`` before anything is written: open it and run one controller
    period from rest with zero currents (a step the FMU refuses, e.g. another tick, shows here).

    Raises
    ------
    FmiError
    """
    port = open_fmi_plant(address, scenario, machine)
    try:
        F = machine.ticks_per_sample
        _, fault = port.start(0, capacity=F)
        if fault is None:
            port.hold([0.0] * machine.n_actuators, F)
    finally:
        port.close()
