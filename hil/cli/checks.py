"""Pre-flight checks of the ``hil`` command line and its one error-handling wrapper.

Every check here runs before anything is computed or written, and turns a user's
mistake into one line on stderr with the exit code of :mod:`sdff.cli.usererrors`
(2 bad input, 3 safety abort / divergence, 4 run-folder problem, 5 plant unreachable,
130 interrupted). :class:`HilGroup` is the ``hil`` group: it maps the library's own
exceptions (:class:`~hil.campaign.scenario.ScenarioError`, :class:`~hil.campaign.runfolder.RunFolderCorrupt`,
:class:`~hil.campaign.runfolder.RunFolderLocked`, :class:`~hil.campaign.learn.CampaignError`, a plant
that stops answering) to the same codes when they surface later.

Heavy modules (numpy, MuJoCo) are imported inside the functions, so ``hil --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

import click

from sdff.cli.usererrors import (EXIT_PLANT, BadInput, LazyChoice, LazyHelpOption, OneLineErrorGroup,
                                PlantUnreachable, RunFolderProblem, UserError, check_out_dir, check_out_file,
                                registered_choice)
from sdff.registry import describe

from hil.campaign.scenario import KEYS, Key, Scenario

__all__ = ["HilGroup", "translate", "PROFILE_CHOICE", "reference_options", "reference_overrides", "scenario_options", "scenario_overrides", "scenario_from",
           "check_campaign_out",
           "check_resume_dir", "check_plant", "trust_option", "check_trial_plant", "check_rerun_save", "read_run_summary", "RUN_FOLDER_ENTRIES"]

#: Names a run folder may hold (anything else means the folder is someone else's).
RUN_FOLDER_ENTRIES: frozenset[str] = frozenset({
    "run.json", "run.lock", "scenario.json", "trials", "trials.jsonl", "summary.json", "figures", "campaign.rrd",
})


def _loaded(module: str, name: str) -> type | None:
    """The class ``module.name`` if the module is already imported (an exception of a module
    that was never imported cannot have been raised)."""
    mod = sys.modules.get(module)
    return getattr(mod, name, None) if mod is not None else None


def translate(exc: Exception) -> UserError | None:
    """Map a library exception raised by a ``hil`` command to a one-line :class:`UserError`.

    Parameters
    ----------
    exc : Exception
        The exception.

    Returns
    -------
    UserError or None
        ``None`` for anything that is not a user's mistake (a bug keeps its traceback).
    """
    classes = [(_loaded("hil.campaign.scenario", "ScenarioError"), BadInput),
               (_loaded("hil.model.machine", "MachineError"), BadInput),
               (_loaded("hil.plant.effects", "EffectsError"), BadInput),
               (_loaded("hil.campaign.runfolder", "RunFolderCorrupt"), RunFolderProblem),
               (_loaded("hil.campaign.runfolder", "RunFolderLocked"), RunFolderProblem),
               (_loaded("hil.campaign.safefs", "UnsafePathError"), RunFolderProblem),
               (_loaded("hil.campaign.learn", "CampaignError"), RunFolderProblem)]
    for cls, user in classes:
        if cls is not None and isinstance(exc, cls):
            return user(str(exc))
    if isinstance(exc, (ConnectionError, TimeoutError)) and "hil.net.client" in sys.modules:
        ctx = click.get_current_context(silent=True)
        if ctx is not None and ctx.invoked_subcommand == "trial":  # a trial keeps no run folder
            return PlantUnreachable(f"the served plant must keep answering; {exc} (hil trial writes no run "
                                    "folder: run it again once the plant answers)")
        return PlantUnreachable(f"the served plant must keep answering; {exc} (the completed trials are in "
                                "the run folder: continue with hil campaign --resume RUN_DIR)")
    return None


class HilGroup(OneLineErrorGroup):
    """The ``hil`` command group: one-line errors, documented exit codes (:func:`translate`)."""

    def translate(self, exc: Exception) -> UserError | None:
        return translate(exc)


def _set_trust(ctx: click.Context, param: click.Parameter, value: bool) -> bool:
    from hil.model.trust import set_trust_machine_code

    set_trust_machine_code(value)
    return value


def trust_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--trust-machine-code``: run the Python of machine folders reached through data (:mod:`hil.model.trust`)."""
    return click.option("--trust-machine-code", is_flag=True, expose_value=False, is_eager=True,
                        callback=_set_trust,
                        help="Run the Python (builder, linear_model) of a machine folder named by data: a run "
                             "folder's scenario.json, a sweep SPEC, an FMU or the machine.toml next to it. "
                             "Off: such a folder is refused (docs: guide/machines, What runs when).")(f)


def _profiles() -> tuple[str, ...]:
    from hil.plant.effects import PROFILES

    return PROFILES


#: The realism profiles (:data:`hil.plant.effects.PROFILES`).
PROFILE_CHOICE = LazyChoice(_profiles)


def _default_text(k: Key) -> str:
    return f"{k.default:g}" if isinstance(k.default, float) else str(k.default)


def _option(k: Key) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The ``hil campaign`` option of scenario key ``k``: no default (the scenario's applies), the
    value checked by the scenario (:func:`scenario_from` names the flag)."""
    if k.kind.startswith("choice:"):
        kind = k.kind.split(":", 1)[1]
        return click.option(k.flag, k.name, type=registered_choice(kind), default=None, cls=LazyHelpOption,
                            help_fn=lambda: f"{describe(kind, campaign=True)} [{k.default}]")
    if k.kind == "profile":
        return click.option(k.flag, k.name, type=PROFILE_CHOICE, default=None, help=f"{k.help} [{k.default}].")
    typ = {"float": float, "int": int, "str": str}[k.kind]
    return click.option(k.flag, k.name, type=typ, default=None, help=f"{k.help} [{_default_text(k)}].")


#: The scenario keys ``hil campaign`` has a flag for (:data:`hil.campaign.scenario.KEYS`).
FLAGGED: tuple[Key, ...] = tuple(k for k in KEYS if k.flag)


def scenario_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a command with one option per flagged scenario key, generated from the one table."""
    for k in reversed(FLAGGED):
        f = _option(k)(f)
    return f


#: The ``[reference]`` keys, options of ``hil trial --theta-from`` (``--rz-distance`` for ``reference.rz_distance``).
REFERENCE_KEYS: tuple[Key, ...] = tuple(k for k in KEYS if k.key.startswith("reference."))


def reference_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate ``hil trial`` with one option per ``[reference]`` key of the table (parameter ``ref_<name>``)."""
    for k in reversed(REFERENCE_KEYS):
        sub = k.key.split(".", 1)[1]
        opt = f"--{sub.replace('_', '-')}" if not sub.startswith("file") else f"--reference-{sub.replace('_', '-')}"
        f = click.option(opt, f"ref_{sub}", type={"float": float, "int": int, "str": str}[k.kind],
                         default=None, help=f"With --theta-from: {k.help}.")(f)
    return f


def reference_overrides(params: dict[str, Any]) -> dict[str, Any]:
    """Pop the reference options from a command's ``params``; return the ``[reference]`` keys given."""
    got = {k.key.split(".", 1)[1]: params.pop(f"ref_{k.key.split('.', 1)[1]}", None) for k in REFERENCE_KEYS}
    return {k: v for k, v in got.items() if v is not None}


def scenario_overrides(params: dict[str, Any]) -> dict[str, Any]:
    """Pop the scenario options from a command's ``params``; return dotted key -> value (``None``: not given)."""
    return {k.key: params.pop(k.name, None) for k in FLAGGED}


def scenario_from(scenario_file: Path | None, overrides: dict[str, Any]) -> Scenario:
    """Resolve a scenario, naming the flag when a command-line value is at fault.

    Parameters
    ----------
    scenario_file : Path or None
        ``--scenario``.
    overrides : dict
        Dotted scenario keys -> flag values (``None`` = not given).

    Returns
    -------
    Scenario
        The resolved scenario.

    Raises
    ------
    BadInput
        Exit 2, with the flag (``--duration``) or ``--scenario FILE`` named.
    """
    from hil.campaign.scenario import ScenarioError, resolve

    try:
        return resolve(scenario_file, overrides)
    except ScenarioError as exc:
        key = (exc.key or "").split("[")[0]
        flag = next((k.flag for k in FLAGGED if k.key == key), None)
        if flag is not None and overrides.get(key) is not None:
            raise BadInput(f"{flag}: {exc}") from None
        if scenario_file is not None:
            raise BadInput(f"--scenario: {exc}") from None
        raise BadInput(str(exc)) from None


def _foreign_entries(p: Path) -> list[str]:
    return sorted(e.name for e in p.iterdir() if e.name not in RUN_FOLDER_ENTRIES
                  and not (e.name.startswith(".") and e.name.endswith(".tmp")))


def check_campaign_out(out_dir: Path | None, *, resume_hint: bool = True) -> str:
    """Check ``--out`` of a new campaign: writable, and new, empty or an unused run folder.

    Parameters
    ----------
    out_dir : Path or None
        ``--out``; ``None`` checks that ``runs/`` can be created here.
    resume_hint : bool
        Mention ``--resume`` in the message about a folder holding a campaign.

    Returns
    -------
    str
        ``"new"`` (nothing there, or an empty folder / a run folder without trials) -- the
        only value returned; anything else raises.

    Raises
    ------
    BadInput
        Exit 2: a file, a folder on the way is a file, or not writable.
    RunFolderProblem
        Exit 4: the folder holds a campaign's trials, or files that are not a run folder's.
    """
    if out_dir is None:
        check_out_dir(Path("runs"), "--out (default runs/)")
        return "new"
    check_out_dir(out_dir, "--out")
    if not out_dir.is_dir():
        return "new"
    from hil.campaign.runfolder import RunFolder

    rf = RunFolder(out_dir)
    n = len(rf.completed_trials())
    if n or ((out_dir / "trials").is_dir() and any((out_dir / "trials").glob("trial_*.npz"))):
        hint = (f"continue or extend it with hil campaign --resume {out_dir} [--trials N], or "
                if resume_hint else "")
        raise RunFolderProblem(f"--out must be a new or empty folder; {str(out_dir)!r} already holds a campaign "
                               f"({n} completed trials): {hint}choose another --out")
    foreign = _foreign_entries(out_dir)
    if foreign:
        raise RunFolderProblem(f"--out must be a new or empty folder, or a run folder; {str(out_dir)!r} holds "
                               f"other files ({', '.join(foreign[:3])}{' ...' if len(foreign) > 3 else ''}): "
                               "choose another --out")
    return "new"


def check_resume_dir(resume_dir: Path, trials: int | None) -> Scenario:
    """Check ``--resume RUN_DIR`` read-only (as the campaign will) and return its scenario.

    Parameters
    ----------
    resume_dir : Path
        The run folder.
    trials : int or None
        ``--trials N`` to extend to; must be >= the completed trials (and valid).

    Returns
    -------
    Scenario
        The folder's scenario, with ``trials`` replaced when extending.

    Raises
    ------
    RunFolderProblem
        Exit 4: missing, not a run folder, a corrupt / truncated file (the message names it
        and says how to recover), not writable.
    BadInput
        Exit 2: ``--trials`` below the completed trials or out of range.
    """
    if not resume_dir.exists():
        raise RunFolderProblem(f"--resume must name an existing run folder; got {str(resume_dir)!r} (no such folder)")
    if not resume_dir.is_dir():
        raise RunFolderProblem(f"--resume must name a run folder; got {str(resume_dir)!r}, which is a file")
    from hil.campaign.runfolder import RunFolder, RunFolderCorrupt
    from hil.campaign.scenario import ReferenceFileChanged, ScenarioError, parse_scenario

    rf = RunFolder(resume_dir)
    if not rf.exists():
        raise RunFolderProblem(f"--resume must name a campaign's run folder (with scenario.json); got "
                               f"{str(resume_dir)!r}, which has none")
    from hil.campaign.safefs import UnsafePathError
    from hil.model.trust import UntrustedMachineCode, check_machine_code

    try:
        rf.check_layout()  # no link inside the folder may lead a write, lock or delete outside it
        done = rf.verify()
        raw = rf.read_scenario()
        check_machine_code(raw.get("machine"), origin=f"--resume {str(resume_dir)!r} (its scenario.json)")
        from hil.loop.controller import check_controller_code

        check_controller_code(raw.get("controller"), origin=f"--resume {str(resume_dir)!r} (its scenario.json)")
        scenario = parse_scenario(raw)
    except (RunFolderCorrupt, UnsafePathError, UntrustedMachineCode) as exc:
        raise RunFolderProblem(str(exc)) from None
    except ReferenceFileChanged as exc:  # the user's file, not the folder: exit 2
        raise BadInput(f"--resume {str(resume_dir)!r}: {exc}") from None
    except ScenarioError as exc:
        raise RunFolderProblem(f"{rf.scenario_path} must hold a valid scenario; {exc}: restore it (summary.json "
                               "holds a copy under 'scenario') or start a new run folder") from None
    try:
        check_out_dir(resume_dir, "--resume")
    except BadInput as exc:
        raise RunFolderProblem(str(exc)) from None
    if trials is not None:
        if trials < len(done):
            raise BadInput(f"--trials must be >= the {len(done)} trials already completed in {str(resume_dir)!r} "
                           f"(a campaign is extended, never shortened); got --trials={trials}")
        try:
            scenario = scenario.replace({"trials": trials})
        except ScenarioError as exc:
            raise BadInput(f"--trials: {exc}") from None
    return scenario


def check_plant(address: str | None, scenario: Scenario, secret: bytes | None = None) -> None:
    """Check ``--plant`` before anything is written: its transport (:data:`hil.loop.transports.TRANSPORTS`)
    reaches a plant that serves the scenario's machine with its plant settings.

    Parameters
    ----------
    address : str or None
        ``udp://HOST:PORT``, ``fmi://PATH.fmu`` or another registered scheme; ``None`` (the
        in-process emulator) passes.
    scenario : Scenario
        The resolved scenario (its machine, profile, effects and sensor model must be the plant's).
    secret : bytes, optional
        The served plant's secret.

    Raises
    ------
    BadInput
        Exit 2: a malformed address, or a plant that serves another machine, other effects or
        another sensor model (the machine named first: it is the likelier mistake).
    PlantUnreachable
        Exit 5: no answer within a few seconds, or a busy plant.
    """
    if address is None:
        return
    from hil.loop.transports import transport
    from hil.model.machine import MachineError, load_machine

    try:
        t = transport(address)
        machine = load_machine(scenario.machine)
    except (ValueError, LookupError) as exc:
        raise BadInput(f"--plant: {exc}") from None
    try:
        t.check(address, machine=machine, scenario=scenario, secret=secret)
    except MachineError as exc:
        raise BadInput(str(exc)) from None
    except (ConnectionError, TimeoutError, OSError) as exc:
        if type(exc).__name__ == "PlantBusy":
            raise PlantUnreachable(f"--plant {address} must be free: {exc}", EXIT_PLANT) from None
        raise PlantUnreachable(f"--plant must name a running plant (hil serve, for udp://); got --plant={address!r}, "
                               f"which does not answer ({exc})", EXIT_PLANT) from None
    except ValueError as exc:
        raise BadInput(f"--plant {address}: {exc}") from None


def check_trial_plant(address: str, profile: str, sensor: Any, machine: str | None = None,
                      params: dict | None = None, secret: bytes | None = None) -> None:
    """Check ``hil trial --plant ADDRESS`` before the trial: the plant serves the trial's machine
    and can take its settings (exit 2 otherwise, 5 if it does not answer)."""
    from hil.campaign.scenario import ScenarioError, parse_scenario

    doc: dict[str, Any] = {"profile": profile, "seed": sensor.seed or 0, "sensor": {
        "quantization": sensor.resolution, "noise": sensor.noise_std, "delay_ticks": sensor.delay_ticks}}
    if machine is not None:
        doc["machine"] = machine
    if params:
        doc["plant"] = dict(params)
    try:
        scenario = parse_scenario(doc)
    except ScenarioError as exc:
        raise BadInput(str(exc)) from None
    check_plant(address, scenario, secret)


def plugin_sinks(names: tuple[str, ...]) -> list[Any]:
    """The ``--sink`` plug-ins built (:func:`hil.sinks.base.plugin_sinks`), or a BadParameter before any write."""
    if not names:
        return []
    from hil.sinks.base import plugin_sinks as _build

    try:
        return _build(names)
    except (ValueError, LookupError) as exc:
        raise click.BadParameter(str(exc), param_hint="--sink") from None


def check_rerun_save(rerun_mode: str) -> None:
    """Check the file of ``--rerun save=PATH.rrd`` (a file path in a writable place)."""
    if rerun_mode.startswith("save="):
        check_out_file(rerun_mode[len("save="):], "--rerun save=PATH")


def read_run_summary(run_dir: Path, name: str = "RUN_DIR") -> Any:
    """A run folder's typed summary for ``hil compare`` (:func:`hil.campaign.records.read_run`).

    Parameters
    ----------
    run_dir : Path
        The run folder.
    name : str
        The argument's name, for the message.

    Returns
    -------
    RunRecord
        The summary with its machine, layout, parameters and trials (a summary of record
        version 1 migrated).

    Raises
    ------
    RunFolderProblem
        Exit 4: missing, not a run folder, or ``summary.json`` corrupt, truncated, malformed or
        unreadable here (the message names the file and how to recover).
    """
    from hil.campaign.records import RecordError, read_run

    if not run_dir.is_dir():
        raise RunFolderProblem(f"{name} must be a campaign run folder; got {str(run_dir)!r} "
                               f"({'a file' if run_dir.exists() else 'no such folder'})")
    try:
        return read_run(run_dir)
    except FileNotFoundError:
        raise RunFolderProblem(f"{name} must be a campaign run folder with summary.json; got {str(run_dir)!r}, "
                               "which has none") from None
    except RecordError as exc:
        raise RunFolderProblem(str(exc)) from None


def _number(where: str, v: Any) -> float:
    """``v`` if it is a JSON number (not a string, a boolean or null), else TypeError naming ``where``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"{where} is not a number: {v!r}"[:200])
    return float(v)


#: Seconds ``hil sweep --scheduler`` waits for the scheduler to accept a connection.
SCHEDULER_CONNECT_S = 5.0


def check_scheduler(scheduler: str | None, timeout_s: float = SCHEDULER_CONNECT_S) -> None:
    """``--scheduler tcp://HOST:PORT``: well formed (else exit 2) and accepting connections within
    ``timeout_s`` (else exit 5, like a served plant that does not answer), before anything is written."""
    if scheduler is None:
        return
    import socket
    import urllib.parse

    u = urllib.parse.urlsplit(scheduler)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "tcp" or not u.hostname or port is None or u.path not in ("", "/"):
        raise BadInput(f"--scheduler must be a Dask scheduler address tcp://HOST:PORT; got {scheduler!r}")
    try:
        socket.create_connection((u.hostname, port), timeout=timeout_s).close()
    except OSError as exc:
        raise PlantUnreachable(f"--scheduler {scheduler} must accept connections within {timeout_s:g} s (start it "
                               f"with: dask scheduler --port {port}); got {type(exc).__name__}: {exc}") from None


def check_udp_port_free(host: str, port: int) -> None:
    """``hil serve --port``: the UDP port must be free on ``host`` (exit 2 otherwise), checked before the
    emulator is built (port 0: the system picks one)."""
    import errno
    import socket

    if not port:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise BadInput(f"--port must be a free UDP port on {host}; got --port {port}, which is in use "
                               "(another hil serve?): choose another --port or stop that process") from None
            raise BadInput(f"--bind {host} --port {port} must be an address this machine can serve on; got "
                           f"{type(exc).__name__}: {exc}") from None
