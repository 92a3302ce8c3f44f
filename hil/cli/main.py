"""Command line of the emulator: ``hil demo | campaign | compare | sweep | trial | validate | serve``.

``--json`` prints exactly one JSON object on stdout; messages go to stderr. A user's
mistake is one line on stderr and a documented exit code (:mod:`sdff.cli.usererrors`: 2 bad
input, 3 safety abort / divergence, 4 run-folder problem, 5 plant unreachable, 130
interrupted), checked before anything is computed or written (:mod:`hil.cli.checks`).
Trials are numbered from 0 everywhere.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from sdff.cli.usererrors import (EXIT_ABORT, EXIT_INTERRUPTED, BadInput, FiniteFloat, RunFolderProblem,
                                check_out_file, out_dir_callback, registry_option)

from hil.campaign.scenario import DEFAULT_SCENARIO as _DEFAULT
from hil.cli import checks
from hil.cli.plant_options import (client_realtime_options, cpu_list_option, plant_secret, secret_file_option,
                                   served_or_local)
from hil.cli.cache import cache as _cache_command

__all__ = ["main"]


def emit_json(obj) -> None:
    """Print exactly one JSON object on stdout (numpy scalars as floats; NaN refused).

    Kept here rather than imported from sdff.cli.commands so that ``hil`` (e.g. ``hil serve``)
    starts without importing the control stack.
    """
    click.echo(json.dumps(obj, indent=2, allow_nan=False, default=float))



_PARAM_HELP = ("A [plant] parameter of the machine's builder, e.g. --param x_c=0.05 on h_gantry (repeatable; "
               "scenario key plant.KEY).")


def _sensor(quantization: float | None, noise: float, delay: int, seed: int, machine: Any = None):
    """The sensor model of the options; ``--quantization`` omitted: the machine's encoder resolution
    (its ``machine.toml``, as a scenario's default), else the paper's 1 um."""
    from hil.plant.io import SensorModel

    if quantization is None:
        from hil.model.machine import Machine, load_machine

        mach = machine if isinstance(machine, Machine) else load_machine(machine)
        res = [x.resolution for x in mach.sensors if x.resolution is not None]
        quantization = float(min(res)) if res else float(_DEFAULT["sensor"]["quantization"])
    return SensorModel(resolution=quantization, noise_std=noise, delay_ticks=delay, seed=seed)


sensor_options = [
    click.option("--quantization", type=FiniteFloat(0, 1e-4), default=None,
                 show_default="the machine's encoder resolution, else 1e-06",
                 help="Sensor quantization step in m (0 = off)."),
    click.option("--noise", type=FiniteFloat(0, 1e-4), default=0.0, show_default=True,
                 help="Sensor noise standard deviation in m."),
    click.option("--delay", type=click.IntRange(0, 1024), default=0, show_default=True,
                 help="Sensor delay in the machine's I/O ticks."),
    click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True, help="Noise seed."),
]


def with_sensor_options(f):
    for opt in reversed(sensor_options):
        f = opt(f)
    return f


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sdff-hil")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


@click.group(cls=checks.HilGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(_version(), "--version", prog_name="hil", message="%(prog)s (sdff-hil) %(version)s")
def main() -> None:
    """MuJoCo HIL emulator of the flexible-beam setup (Mae et al. 2025, section 6).

    Exit status: 0 success, 2 bad input, 3 safety abort or divergence, 4 run-folder
    problem, 5 plant unreachable, 130 interrupted. Trials are numbered from 0.
    """


def _default_trial(feedforward, structure, differentiator, sensor, profile, plant, secret, machine, mparams) -> dict:
    """``hil trial`` without --theta-from: the default trial of the machine (the beam's, or another's)."""
    from hil.campaign.setup import run_default_trial
    from hil.model.machine import MachineError

    try:
        summary, _, _ = served_or_local(run_default_trial, plant, secret, feedforward=feedforward, structure=structure,
                                        differentiator=differentiator, sensor=sensor, profile=profile or "ideal",
                                        **({} if machine is None and not mparams else
                                           {"machine": machine, "machine_params": mparams}))
    except MachineError as exc:
        raise BadInput(f"--machine: {exc}") from None
    except (TypeError, ValueError) as exc:  # the builder refused a parameter
        if not mparams:
            raise
        raise BadInput(f"--param: {exc}") from None
    return summary


def _print_trial(summary: dict, with_theta: bool, units: dict[str, str] | None = None) -> None:
    """The human-readable output of ``hil trial``: RMS per axis with the machine's units (``units``:
    axis -> unit, in the machine's axis order), where theta came from, an abort."""
    from hil.campaign.records import format_rms

    axes = list(units) if units else list(summary["rms_ek"])
    for key, what in (("rms_ek", "RMS e[k]"), ("rms_et", "RMS e(t) measured"), ("rms_et_true", "RMS e(t) true")):
        vals = summary.get(key) or {}
        if any(vals.get(a) is not None for a in axes):
            click.echo(f"{what}: " + ", ".join(f"{a} = {format_rms(vals.get(a), (units or {}).get(a, ''))}"
                                               for a in axes))
    if with_theta:
        src = summary["theta_from"]
        click.echo(f"theta from {src['run_dir']} (trial {src['trial']}, learner {src['learner']}): "
                   f"{src['transfer']}")
        click.echo(f"run folder: {summary['run_dir']}")
    if summary["aborted"]:
        click.echo(f"ABORTED: {summary['abort_reason']}")


def _trial_units(machine: str | None, mparams: dict, theta_from: Path | None) -> dict[str, str]:
    """Axis -> unit of the machine a trial ran on (the campaign's for --theta-from), in axis order."""
    from hil.model.machine import MachineError, load_machine

    if theta_from is not None:
        from hil.campaign.records import RecordError, read_run

        try:
            return read_run(theta_from).units
        except (RecordError, FileNotFoundError):
            return {}
    try:
        m = load_machine(machine, mparams or None)
    except (MachineError, TypeError, ValueError):
        return {}
    return dict(zip(m.axis_names, m.axis_units))


@main.command(short_help="Run one paper-like trial and report its RMS errors.")
@checks.trust_option
@click.option("--feedforward", type=click.Choice(["model", "none"]), default="model", show_default=True,
              help="Rigid-body feedforward from the nominal model, or none.")
@registry_option("--structure", "structure", _DEFAULT["structure"])
@registry_option("--differentiator", "differentiator", _DEFAULT["differentiator"])
@with_sensor_options
@click.option("--theta-from", "theta_from", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Use the final theta (or f) a campaign learned, from its run folder, on the reference "
                   "given by the options below; the trial's run folder records where it came from.")
@checks.reference_options
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="With --theta-from: run folder of the trial [runs/<time>_<random>_trial].")
@click.option("--profile", type=checks.PROFILE_CHOICE, default=None,
              help="Realism profile of the plant (hil.plant.effects): ideal twin or the experiment's effects "
                   "[ideal; with --theta-from: the campaign's].")
@click.option("--plant", default=None, help="Served plant udp://HOST:PORT, or an FMU fmi://PATH.fmu "
                                             "(docs/guide/fmi.md), instead of the in-process emulator (the default "
                                             "trial only).")
@secret_file_option
@client_realtime_options
@click.option("--machine", default=None, metavar="NAME|DIR",
              help="Machine description: a name under models/ or a machine folder [flexible_beam]; another machine "
                   "runs its own default trial (not with --theta-from: the campaign's machine).")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE",
              help=_PARAM_HELP + " With --theta-from: parameters learned at one carriage position tried at another.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def trial(feedforward, structure, differentiator, quantization, noise, delay, seed, theta_from, out_dir, profile,
          plant, secret_file, machine, params, as_json, **reference) -> None:
    """Run one paper-like trial and report RMS e[k] and e(t) per axis.

    The default: the 4th-order y reference, R_z = 0, with the nominal rigid-body
    feedforward. With --theta-from RUN_DIR: the feedforward a campaign learned, on the
    reference of that campaign changed by the reference options.
    """
    ref_opts = checks.reference_overrides(reference)
    mparams = _key_values(params, "--param")
    if theta_from is None:
        if ref_opts or out_dir is not None:
            raise click.UsageError("the reference options and --out go with --theta-from RUN_DIR")
        secret = plant_secret(secret_file, plant)
        if plant is not None:
            checks.check_trial_plant(plant, profile or "ideal", _sensor(quantization, noise, delay, seed, machine),
                                     machine, mparams, secret)
        summary = _default_trial(feedforward, structure, differentiator,
                                 _sensor(quantization, noise, delay, seed, machine), profile, plant, secret, machine,
                                 mparams)
    else:
        if plant is not None or secret_file is not None:
            raise click.UsageError("--plant / --secret-file run the default trial; with --theta-from the trial runs "
                                   "in process")
        from hil.campaign.reuse import run_with_theta
        from hil.campaign.runfolder import RunFolderCorrupt
        from hil.campaign.scenario import ScenarioError

        if machine is not None:
            raise click.UsageError("--theta-from runs on the campaign's machine; drop --machine (--param changes "
                                   "its parameters)")
        try:
            res = run_with_theta(theta_from, ref_opts, out=out_dir, profile=profile, plant=mparams)
        except (RunFolderCorrupt, FileNotFoundError, FileExistsError) as exc:
            raise RunFolderProblem(str(exc)) from None
        except (ScenarioError, ValueError) as exc:
            raise BadInput(str(exc)) from None
        rec = res["trials"][0]
        summary = {k: rec[k] for k in ("rms_ek", "rms_et", "rms_et_true", "aborted", "abort_reason")}
        summary.update(theta_from=res["theta_from"], run_dir=res["run_dir"], reference=res["scenario"]["reference"])
    if as_json:
        emit_json(summary)
    else:
        _print_trial(summary, theta_from is not None, _trial_units(machine, mparams, theta_from))
    if summary["aborted"]:
        sys.exit(EXIT_ABORT)


@main.command(short_help="Validate the emulator against two linear models (Fig. 9).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              callback=out_dir_callback("--out"),
              help="Write validate_bode.png and the measured FRF validate_frf.npz here "
                   "(read it with hil.linear.validate.load_frf).")
@click.option("--period", "period_s", type=FiniteFloat(1.0, 60.0), default=None,
              help="Multisine period in s (frequency resolution 1/period) [the machine's: 8 s for the beam, "
                   "400 controller samples for a machine without its own validation].")
@click.option("--periods", type=click.IntRange(2, 20), default=3, show_default=True,
              help="Periods per experiment; the first is discarded as transient.")
@click.option("--profile", type=checks.PROFILE_CHOICE, default="ideal", show_default=True,
              help="Realism profile of the plant (hil.plant.effects): ideal twin or the experiment's effects (the FRF gets those that belong in it).")
@click.option("--machine", default=None, metavar="NAME|DIR",
              help="The machine to validate: its own validation hook (machine.toml's validation, the beam's "
                   "Fig. 9) or modes, multisine FRF and measured resonances against its linear model "
                   "[flexible_beam].")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.pass_context
def validate(ctx, out_dir, period_s, periods, profile, machine, as_json) -> None:
    """Validate the emulator: modes and FRF vs MuJoCo linearization vs the machine's linear model."""
    import time

    from hil.model.machine import MachineError, _load_callable, load_machine

    t0 = time.monotonic()
    try:
        mach = load_machine(machine)
    except MachineError as exc:
        raise click.BadParameter(str(exc), param_hint="--machine") from None
    say = lambda text: click.echo(f"hil validate [{time.monotonic() - t0:5.1f} s]: {text}", err=True)  # noqa: E731
    if mach.validation:  # the machine's own validation (the beam's Fig. 9)
        try:
            hook = _load_callable(mach, mach.validation)
        except MachineError as exc:
            raise click.BadParameter(str(exc), param_hint="--machine") from None
        res = hook(mach, out_dir=out_dir, period_s=period_s, periods=periods,
                   profile=profile, progress=say)
        text = res.pop("text", None)
    else:
        from hil.linear.validate_machine import validate_machine

        if profile != "ideal":
            raise click.UsageError(f"hil validate of machine {mach.name!r} validates the ideal twin; drop --profile")
        res = validate_machine(mach, period_s=period_s, periods=periods, out_dir=out_dir,
                               progress=say)
        text = _validate_machine_table(res)
    say("done")
    if as_json:
        emit_json(res)
        return
    click.echo(text if text is not None else _validate_machine_table(res))
    if out_dir is not None:
        click.echo(f"wrote {res['figure']} and {res['frf_file']} (load it with hil.linear.validate.load_frf)", err=True)


def _validate_machine_table(res: dict) -> str:
    """Human-readable ``hil validate --machine`` result: modes, measured resonances, FRF errors."""
    mj, lm = res["modes"]["mujoco"], res["modes"]["linear_model"]
    lines = [f"machine {res['machine']}: flexible modes (Hz / damping ratio)",
             f"{'mode':>4}  {'MuJoCo':>16}  {'linear model':>16}  difference"]
    for i, (a, za, b, zb) in enumerate(zip(mj["hz"], mj["zeta"], lm["hz"], lm["zeta"]), start=1):
        za, zb = (z if abs(z) > 1e-9 else 0.0 for z in (za, zb))  # round-off of an undamped mode
        lines.append(f"{i:>4}  {a:9.3f} / {za:5.3f}  {b:9.3f} / {zb:5.3f}  {a / b - 1:+9.3%}")
    if not lm["hz"]:
        lines.append("   (none: no lightly damped mode)")
    for r in res["resonances"]:
        got = "no peak in the band" if r["measured_hz"] is None else f"{r['measured_hz']:.3f} Hz ({r['rel_diff']:+.3%})"
        lines.append(f"measured FRF near {r['mode_hz']:.3f} Hz (axis {r['axis']}): {got}")
    frf = res["frf"]
    lines += ["", f"{'largest relative FRF error ||Ga - Gb|| / ||Gb||':50s} {'below 0.8 f1':>13} {'all':>10}"]
    for key, label in (("frf_vs_mujoco_linearization", "FRF data vs MuJoCo linearization"),
                       ("frf_vs_linear_model", "FRF data vs linear model"),
                       ("mujoco_linearization_vs_linear_model", "MuJoCo linearization vs linear model"),
                       ("frf_vs_integrator_step", "FRF data vs the integrator's step, lifted to Ts"),
                       ("integrator_step_vs_linear_model", "integrator's step vs linear model (its time step)")):
        if key not in frf["max_rel_error"]:
            continue
        b = frf["max_rel_error_below_0.8_first_mode"][key]
        lines.append(f"{label:50s} {'-' if b is None else f'{b:.3g}':>13} {frf['max_rel_error'][key]:10.3g}")
    lines.append(f"{frf['n_lines']} lines from {frf['f_range_hz'][0]:.3g} to {frf['f_range_hz'][1]:.3g} Hz, "
                 f"{frf['periods']} periods of {frf['period_s']:g} s; peak displacement "
                 f"{frf['peak_displacement_m']:.3g} m")
    return "\n".join(lines)


def _fmt(v) -> str:
    return "   -     " if v is None else f"{v:9.3e}"


def _key_values(items: tuple[str, ...], flag: str) -> dict[str, float]:
    """``("x_c=0.05", ...)`` -> ``{"x_c": 0.05}`` (numbers; a bad item is a one-line error naming ``flag``)."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, val = item.partition("=")
        try:
            if not sep or not key.strip():
                raise ValueError
            out[key.strip()] = float(val)
        except ValueError:
            raise click.BadParameter(f"must be KEY=NUMBER (e.g. x_c=0.05); got {item!r}", param_hint=flag) from None
    return out


def _summary_table(summary: dict) -> str:
    """The RMS table (one header line, units in it) and the learned parameters (only when some are non-zero).

    Axes, units and parameters come from the run record (:mod:`hil.campaign.records`). An
    aborted trial's RMS covers only the samples before the abort: it is marked ``*`` and
    the abort reason follows the table.
    """
    from hil.campaign.records import run_from_dict

    run = run_from_dict(summary)
    axes, units = run.axes, run.units
    cols = tuple(f"{w} {a} [{units.get(a, '')}]" for a in axes for w in ("e[k]", "e(t)"))
    lines = ["RMS tracking error per trial (trials numbered from 0)",
             f"{'trial':>5} " + " ".join(f"{c:>13}" for c in cols)]
    notes = []
    for t in run.trials:
        mark = "*" if t.aborted else " "
        vals = tuple(v for i in range(len(axes)) for v in (t.rms_ek[i], t.rms_et[i]))
        lines.append(f"{t.trial:5d} " + " ".join(f"{_fmt(v) + mark:>13}" for v in vals))
        if t.aborted:
            notes.append(f"  * trial {t.trial} aborted ({t.abort_reason or 'no reason recorded'}): "
                         "RMS of the samples before the abort")
    lines += notes
    last = run.trials[-1].theta if run.trials else ()
    if any(v != 0.0 for v in last):
        lines.append("")
        lines.append(f"{'parameter':>10} {'value':>12}  unit   (used in the last trial)")
        for p, v in zip(run.parameters, last):
            if v != 0.0:
                lines.append(f"{'theta_' + p.name:>10} {v:12.5e}  {p.unit}")
    learner = summary.get("learner") or {}
    if learner.get("reference_specific"):
        lines.append(f"learner {learner['name']}: {learner['note']}")
    lines.append(f"status: {summary['status']}" + (f" ({summary['stop_reason']})" if summary.get("stop_reason") else ""))
    lines.append(f"run folder: {summary['run_dir']}")
    return "\n".join(lines)


@main.command(short_help="Run N ILC trials on the emulator into a run folder.")
@checks.trust_option
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TOML scenario file (flags override it).")
@checks.scenario_options
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run folder [runs/<time>_<structure>_<differentiator>].")
@click.option("--resume", "resume_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Continue the campaign in this run folder from its last completed trial "
                   "(with --trials N: extend it to N trials).")
@click.option("--rerun", "rerun_mode", default="off", show_default=True,
              help="Stream to Rerun: off | spawn | connect[=ADDR] | serve[=PORT] | save=PATH.rrd.")
@click.option("--plant", default=None, help="Served plant udp://HOST:PORT, or an FMU fmi://PATH.fmu "
                                           "(docs/guide/fmi.md), instead of the in-process emulator.")
@secret_file_option
@client_realtime_options
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE", help=_PARAM_HELP)
@click.option("--figures/--no-figures", default=True, show_default=True,
              help="Write the PNG figures into the run folder at the end.")
@click.option("--sink", "sink_names", multiple=True, metavar="NAME",
              help="A sink from another package (entry-point group hil.sinks, docs/guide/plugins.md); repeatable.")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
def campaign(scenario_file, out_dir, resume_dir, rerun_mode, plant, secret_file, params, figures, sink_names,
             as_json, **flags) -> None:
    """Run N ILC trials on the emulator (defaults: the paper's section 6.2).

    Trials are numbered from 0. Everything is checked before anything is computed or
    written. Exit status: 0 completed, 2 bad input, 3 stopped by a safety abort or
    divergence (the trials up to it are in the run folder), 4 run-folder problem (e.g.
    --out already holds a campaign: continue it with --resume), 5 --plant does not
    answer, 130 interrupted (continue with --resume RUN_DIR).
    """
    import signal

    # Ctrl-C must end the campaign cleanly (status interrupted, exit 130) even when the
    # shell that started us ignored SIGINT (a background job of a script does)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if rerun_mode != "off":
        from hil.sinks.rerun import has_display, parse_rerun_mode

        try:
            mode, _ = parse_rerun_mode(rerun_mode)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--rerun") from None
        if mode == "spawn" and not has_display():
            raise click.BadParameter("spawn needs a display for the native viewer (DISPLAY and WAYLAND_DISPLAY are "
                                     "unset here); use --rerun serve (Rerun's web viewer, prints the address to open) "
                                     "or --rerun save=PATH.rrd", param_hint="--rerun")
        checks.check_rerun_save(rerun_mode)
    overrides = checks.scenario_overrides(flags)
    overrides.update({f"plant.{k}": v for k, v in _key_values(params, "--param").items()})
    trials = overrides["trials"]
    if resume_dir is not None:
        if scenario_file is not None or out_dir is not None or any(
                v is not None for k, v in overrides.items() if k != "trials"):
            raise click.UsageError("--resume continues the run folder's own scenario in that folder; drop the other "
                                   "options (only --trials N, to extend it, is allowed)")
        scenario, run_dir = checks.check_resume_dir(resume_dir, trials), resume_dir
    else:
        scenario = checks.scenario_from(scenario_file, overrides)
        checks.check_campaign_out(out_dir)
        run_dir = out_dir
    secret = plant_secret(secret_file, plant)
    checks.check_plant(plant, scenario, secret)  # reached before the run folder is created
    sinks = checks.plugin_sinks(sink_names)
    from hil.api import run_campaign

    from hil.cli.trial_progress import TrialProgress

    progress = TrialProgress()
    try:
        summary = run_campaign(None if resume_dir is not None else scenario, run_dir,
                               resume=resume_dir is not None, rerun=rerun_mode,
                               plant=plant, progress=progress, figures=figures, sinks=sinks,
                               trials=trials if resume_dir is not None else None, plant_secret=secret)
    finally:
        progress.close()
    table = _summary_table(summary)
    if as_json:
        click.echo(table, err=True)
        emit_json({"run_dir": summary["run_dir"], "status": summary["status"],
                    "trials": [{k: t[k] for k in ("rms_ek", "rms_et", "theta", "aborted")} for t in summary["trials"]]})
    else:
        click.echo(table)
    _closing_lines(summary, rerun_mode)
    codes = {"completed": 0, "aborted": EXIT_ABORT, "diverged": EXIT_ABORT, "interrupted": EXIT_INTERRUPTED}
    if codes.get(summary["status"], 1):
        sys.exit(codes.get(summary["status"], 1))


def rerun_hint(path: str | Path) -> str:
    """How to open a saved recording here: the native viewer on a desktop, else the web viewer."""
    from hil.sinks.rerun import has_display

    if has_display():
        return f"open the recording: .venv/bin/rerun {path}"
    return (f"open the recording (no display here): .venv/bin/rerun --serve-web {path}, then browse "
            f"{WEB_VIEWER_URL} (from another machine: ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 HOST)")


#: The address that opens a recording served by ``rerun --serve-web FILE`` (the web viewer on
#: 9090 told where the data is: its gRPC proxy on 9876); the bare http://127.0.0.1:9090 shows
#: Rerun's welcome page without the data.
WEB_VIEWER_URL = "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"


def _closing_lines(summary: dict, rerun_mode: str) -> None:
    """What ran, where its figures are and how to open its recording (stderr, once)."""
    from sdff.registry import DIFFERENTIATORS, STRUCTURES

    sc = summary.get("scenario") or {}
    if not sc.get("structure") or not sc.get("differentiator"):
        return
    st, df = STRUCTURES.get(sc["structure"]), DIFFERENTIATORS.get(sc["differentiator"])
    click.echo(f"ran: {sc.get('structure')} structure{f' {st.equation}' if st and st.equation else ''}, "
               f"{sc.get('differentiator')} differentiator{f' {df.equation}' if df and df.equation else ''}", err=True)
    if summary.get("figures"):
        names = ", ".join(Path(p).name for p in summary["figures"])
        click.echo(f"figures: {Path(summary['figures'][0]).parent}/ {names}", err=True)
    if rerun_mode.startswith("save="):
        click.echo(rerun_hint(rerun_mode[5:]), err=True)


@main.command(short_help="Run the default 20-trial campaign with a Rerun recording.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run folder [runs/<time>_full_multirate]. If it already holds the demo campaign, "
                   "that campaign is continued (or, when complete, shown again).")
@click.pass_context
def demo(ctx, out_dir) -> None:
    """The newcomer's main job: the default 20-trial campaign, saved with a Rerun recording.

    Run twice with the same --out, the second run continues the demo campaign in that
    folder (an interrupted one resumes; a complete one is reported again, its figures and
    recording rewritten). A folder holding another campaign is refused (exit 4).
    """
    from hil.campaign.learn import default_run_dir
    from hil.campaign.runfolder import RunFolder

    default = checks.scenario_from(None, {})
    resume = out_dir is not None and RunFolder(out_dir).exists()
    if resume:
        if checks.check_resume_dir(out_dir, None) != default:
            raise RunFolderProblem(f"--out {str(out_dir)!r} holds a campaign that is not the demo's (its scenario "
                                   "differs from the defaults): continue it with hil campaign --resume, or choose "
                                   "another --out")
    else:
        checks.check_campaign_out(out_dir, resume_hint=False)
    run = out_dir or default_run_dir(default)
    rrd = Path(run) / "campaign.rrd"
    if resume:
        n = len(RunFolder(run).completed_trials())
        click.echo(f"{run} already holds the demo campaign ({n} of {default.trials} trials done): "
                   + ("continuing it" if n < default.trials else "showing it again"), err=True)
    else:
        click.echo(f"running the default campaign (20 ILC trials on the MuJoCo emulator) into {run}", err=True)
    ctx.invoke(campaign, out_dir=None if resume else Path(run), resume_dir=Path(run) if resume else None,
               rerun_mode=f"save={rrd}")


@main.command(short_help="Put several campaign runs side by side (table and figures).")
@checks.trust_option
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "out_file", type=click.Path(path_type=Path), default=None,
              help="RMS figure path [compare.png next to the first run]; FILE_errors.png and "
                   "FILE_parameters.png are written next to it.")
@click.option("--force", is_flag=True, help="Replace existing compare figures.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def compare(run_dirs, out_file, force, as_json) -> None:
    """Put several runs side by side: final RMS e[k] and e(t) per axis in one table, and
    three figures as the paper's comparisons: RMS per trial (cf. Figs. 12, 15, 18, 21), the
    errors of each run's last completed trial (cf. Figs. 11, 14, 17, 20) and the parameters per
    trial (cf. Figs. 13, 16, 19, 22).

    Each run gets a unique label (structure/differentiator and the scenario fields that differ
    between the runs, plus the run folder's name when two runs still share it). Existing figures are not replaced without --force (exit 2).
    Trials are numbered from 0.
    """
    from hil.campaign.figures import compare_figures, compare_labels, compare_paths
    from hil.campaign.records import same_machine

    records = [checks.read_run_summary(rd) for rd in run_dirs]
    mismatch = same_machine(records)
    if mismatch:
        raise BadInput(mismatch)
    out = out_file or Path(run_dirs[0]).parent / "compare.png"
    for p in (out, *compare_paths(out).values()):
        check_out_file(p, "--out", force=force)
    axes, units = records[0].axes, records[0].units
    rows = []
    for rd, rec in zip(run_dirs, records):
        sc = rec.scenario
        last = rec.last_completed()

        def named(view: str, last=last) -> dict | None:
            return dict(zip(axes, last.rms(view))) if last else None

        rows.append({"run_dir": str(rd), "machine": rec.machine.name, "axes": list(axes),
                     "units": [units[a] for a in axes], "structure": sc.get("structure"),
                     "differentiator": sc.get("differentiator"),
                     "quantization": (sc.get("sensor") or {}).get("quantization"), "trials": len(rec.trials),
                     "status": rec.status, "final_rms_ek": named("rms_ek"), "final_rms_et": named("rms_et"),
                     "final_rms_et_true": named("rms_et_true"), "scenario": sc})
    labels = compare_labels(rows)
    for r, lab in zip(rows, labels):
        r["label"] = lab
        del r["scenario"]
    figs = compare_figures(run_dirs, labels, out)
    if as_json:
        emit_json({"runs": rows, "figure": str(figs["rms"]), "figures": {k: str(v) for k, v in figs.items()}})
        return
    w = max(len(lab) for lab in labels)
    views = (("final_rms_ek", "e[k]"), ("final_rms_et", "e(t)"), ("final_rms_et_true", "true e(t)"))
    cols = tuple(f"{name} {a} [{units[a]}]" for a in axes for _, name in views)
    click.echo(f"{'run':{w}s} {'trials':>6} {'status':>11}  final RMS: " + " ".join(f"{c:>15}" for c in cols))
    for r in rows:
        vals = tuple((r[key] or {}).get(a) for a in axes for key, _ in views)
        click.echo(f"{r['label']:{w}s} {r['trials']:6d} {r['status']:>11}             "
                   + " ".join(f"{_fmt(v):>15}" for v in vals))
    for r in rows:
        click.echo(f"{r['label']}: {r['run_dir']}")
    click.echo("wrote " + ", ".join(str(p) for p in figs.values()), err=True)


#: Longest ``hil serve --duration``, s (30 days).
SERVE_MAX_DURATION = 30 * 86400.0


@main.command()
@checks.trust_option
@click.argument("spec_file", metavar="SPEC.toml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Worker processes of the local Dask cluster [the usable CPUs].")
@click.option("--scheduler", default=None, help="Use the existing Dask cluster at tcp://HOST:PORT instead.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Sweep folder [runs/sweeps/<time>_<random>_<name>]; with --resume, the one to continue.")
@click.option("--resume", is_flag=True, help="Continue the sweep in --out: run only the points not yet done.")
@click.option("--retry-failed", is_flag=True, help="With --resume: run the failed points again too.")
@click.option("--figure/--no-figure", default=True, show_default=True, help="Write sweep.png at the end.")
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr.")
@click.option("--transfer", type=click.Choice(["shared", "dask"]), default="shared", show_default=True,
              help="shared: the workers write --out themselves; dask: they send each finished point back "
                   "(a cluster without a shared file system).")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
def sweep(spec_file, workers, scheduler, out_dir, resume, retry_failed, figure, progress, transfer,
          as_json) -> None:
    """Run one ILC campaign per point of SPEC.toml on a Dask cluster (format: docs/tutorials/sweep.md).

    Exit status: 0 every point done, 3 some points failed (their reasons are in
    results.csv), 130 interrupted (continue with --resume --out SWEEP_DIR).
    """
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C stops cleanly, even in a background job
    from hil.sweep import SweepError, SweepSpecError, load_spec, run_sweep

    if workers is not None and scheduler is not None:
        raise click.UsageError("--workers and --scheduler are exclusive (a local cluster or an existing one)")
    if resume and out_dir is None:
        raise click.UsageError("--resume needs --out SWEEP_DIR (the sweep folder to continue)")
    if retry_failed and not resume:
        raise click.UsageError("--retry-failed needs --resume")
    checks.check_scheduler(scheduler)  # before the sweep folder is written
    try:
        spec = load_spec(spec_file)
        if progress or not as_json:
            click.echo(f"sweep {spec.name}: {len(spec)} points ({spec.n_variants} grid variants x {spec.samples} "
                       "samples)", err=True)
        summary = run_sweep(spec, out_dir, workers=workers, scheduler=scheduler, resume=resume,
                            retry_failed=retry_failed, figure=figure, progress=progress,
                            spec_text=spec_file.read_text(), transfer=transfer)
    except SweepSpecError as exc:  # the SPEC itself: bad input
        raise BadInput(str(exc)) from None
    except SweepError as exc:  # the sweep folder (exists, locked, another SPEC)
        raise RunFolderProblem(str(exc)) from None
    if summary.get("forgotten"):  # interrupted before its first point: nothing kept
        click.echo(f"sweep interrupted before its first point: nothing kept ({summary['forgotten']} removed)",
                   err=True)
        if as_json:
            emit_json(summary)
        sys.exit(130)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary["by_status"].items()))
    msg = (f"sweep {summary['status']}: {summary['rows']}/{summary['points']} points done ({counts or 'none'}); "
           f"table {summary['table']}" + (f"; figure {summary['figure']}" if summary["figure"] else ""))
    if summary["status"] == "interrupted":
        msg += f"; continue with: hil sweep {spec_file} --resume --out {summary['sweep_dir']}"
    click.echo(msg, err=True)
    if as_json:
        emit_json(summary)
    if summary["status"] == "interrupted":
        sys.exit(130)
    if summary["failed"]:
        sys.exit(3)


@main.command(short_help="The paper's findings (6.4, 6.5) as distributions over findings sweeps.")
@click.argument("sweep_dirs", metavar="SWEEP_DIR...", nargs=-1, required=True,
                type=click.Path(file_okay=False, path_type=Path))
@click.option("--simulation", "sim_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Sweep folder of the simulation (for the error scales experiment / simulation).")
@click.option("--last", type=click.IntRange(min=1), default=3, show_default=True,
              help="Final RMS = mean of the last N trials of a campaign.")
@click.option("--figure", "figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the findings figure (PNG) here.")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
def findings(sweep_dirs, sim_dir, last, figure, as_json) -> None:
    """Each finding's median and 5-95 % band next to the paper's numbers (hil.sweep.findings)."""
    from hil.sweep.findings import FindingsError, report

    try:
        text, obj = report(sweep_dirs, simulation=sim_dir, last=last, figure=figure)
    except FindingsError as exc:
        raise BadInput(str(exc)) from None
    emit_json(obj) if as_json else click.echo(text)


def realtime_options(f):
    """The real-time options of a loop (hil.net.realtime.RealtimeOptions): class, memory, CPUs, gc, margin."""
    from hil.net.realtime import DEFAULT_MIN_MARGIN

    for opt in reversed((
        click.option("--rt-priority", type=click.IntRange(1, 99), default=None,
                     help="Run under a real-time scheduling class at this priority (needs CAP_SYS_NICE or "
                          "ulimit -r of at least it) [the ordinary class]."),
        click.option("--rt-policy", type=click.Choice(["fifo", "rr"]), default="fifo", show_default=True,
                     help="The real-time class of --rt-priority: SCHED_FIFO or SCHED_RR."),
        click.option("--mlock", is_flag=True,
                     help="Lock the process's memory (mlockall; needs CAP_IPC_LOCK or a large ulimit -l)."),
        click.option("--cpu", "cpus", default=None, metavar="LIST", callback=cpu_list_option,
                     help="Run only on these CPUs, e.g. 1 or 2-3 (an isolated CPU is best) [any]."),
        click.option("--gc-freeze/--no-gc-freeze", default=True, show_default=True,
                     help="Keep Python's cyclic garbage collector out of the loop (collected and frozen "
                          "before it, off during it)."),
        click.option("--min-margin", type=FiniteFloat(0, 1e6), default=DEFAULT_MIN_MARGIN, show_default=True,
                     help="Realtime: refuse a machine whose physics runs less than this many times faster "
                          "than its tick (measured at start); 0 never refuses."),
    )):
        f = opt(f)
    return f


def _check_bind(ctx, param, value):
    from hil.net.protocol import resolve_host

    try:
        resolve_host("--bind", value)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None
    return value


def _bad(option: str, message: str):
    raise click.BadParameter(message, param_hint=f"'{option}'")


def _serve_machine(machine):
    """``hil serve --machine``: the machine description (exit 2 naming the option)."""
    from hil.model.machine import MachineError, load_machine

    try:
        return load_machine(machine)
    except MachineError as exc:
        _bad("--machine", str(exc))


def _serve_secret(secret_file):
    """``hil serve``'s secret: from ``--secret-file`` (env HIL_SECRET_FILE), else env HIL_SECRET (with a warning:
    a process's environment is readable by every process of its user), else None."""
    import os

    from hil.net.protocol import MIN_SECRET

    if secret_file is not None:
        from hil.net.secret import SecretFileError, read_secret_file

        try:
            return read_secret_file(secret_file)
        except SecretFileError as exc:
            _bad("--secret-file", str(exc))
    if not os.environ.get("HIL_SECRET"):
        return None
    secret = os.environ["HIL_SECRET"].encode()
    if len(secret) < MIN_SECRET:
        raise click.UsageError(f"env HIL_SECRET must hold a secret of at least {MIN_SECRET} bytes; "
                               f"got {len(secret)} bytes")
    click.echo("hil serve: warning: the secret comes from env HIL_SECRET, which every process of this user can "
               "read (/proc/PID/environ); prefer --secret-file PATH (mode 600)", err=True)
    return secret


def _serve_plant(mach, sensor, stroke, current_limit, max_saturated_ticks, profile):
    """``hil serve``'s plant core: the machine with the options' sensor, amplifier, stroke and profile
    (exit 2 naming ``--profile`` for effects the machine cannot take)."""
    from hil.loop.emulator import SafetyLimits
    from hil.plant.core import PlantCore
    from hil.plant.effects import machine_effects
    from hil.plant.io import ActuatorModel

    actuator = None  # the machine's amplifier (its own force constant per coil), as a campaign builds it
    if current_limit is not None or max_saturated_ticks is not None:
        actuator = ActuatorModel(force_constant=mach.force_constants[0],
                                 current_limit=mach.current_limit if current_limit is None else current_limit,
                                 **({} if max_saturated_ticks is None else {"max_saturated_ticks": max_saturated_ticks}))
    try:
        return PlantCore(machine=mach, sensor=sensor, actuator=actuator,
                         safety=None if stroke is None else SafetyLimits(stroke=stroke),
                         effects=machine_effects(mach, profile))
    except ValueError as exc:  # e.g. a profile whose effects do not fit this machine
        _bad("--profile", f"--profile {profile} cannot be served for machine {mach.name!r}: {exc}")


@main.command(short_help="Serve the emulated machine over UDP (hardware in the loop).")
@click.option("--machine", default=None, metavar="NAME|DIR",
              help="The machine to serve: a name under hil/models/ or a machine folder [flexible_beam]. Its "
                   "channel counts and names, tick and control rate set the protocol's row layout.")
@click.option("--mode", type=click.Choice(["realtime", "lockstep"]), default="realtime", show_default=True,
              help="realtime: ticks paced to the wall clock at the machine's I/O tick; lockstep: one tick per "
                   "command packet (or one controller period per HOLD packet).")
@click.option("--bind", default="127.0.0.1", show_default=True, callback=_check_bind,
              help="Bind address (IPv4/IPv6 literal or host name); loopback by default. Beyond loopback a "
                   "shared secret is required (or --insecure).")
@click.option("--port", type=click.IntRange(0, 65535), default=5555, show_default=True,
              help="UDP port; 0 picks a free one (printed in the ready line).")
@click.option("--secret-file", type=click.Path(path_type=Path), default=None, envvar="HIL_SECRET_FILE",
              help="File holding the shared secret (>= 16 bytes, mode 600; a final newline is ignored): clients "
                   "must then open authenticated sessions (sealed packets). Env HIL_SECRET_FILE. The secret "
                   "itself in env HIL_SECRET is accepted too, but any process of the same user can read a "
                   "process's environment (/proc/PID/environ): prefer the file.")
@click.option("--insecure", is_flag=True,
              help="Allow a non-loopback --bind without a secret (protocol v1, unauthenticated).")
@click.option("--lease-s", type=FiniteFloat(0, 3600, min_open=True), default=2.0, show_default=True,
              help="A session whose owner is silent this long may be taken over by another client's RESET.")
@click.option("--watchdog-ms", type=FiniteFloat(0, 60_000, min_open=True), default=10.0, show_default=True,
              help="Realtime: no valid command for longer than this trips the watchdog (actuators off).")
@click.option("--command-window-ms", type=FiniteFloat(0, min_open=True),
              default=None,
              help="Realtime: how long after each tick the server waits for that tick's command (less than the "
                   "machine's tick) [60 % of the tick].")
@click.option("--spin-us", type=FiniteFloat(0), default=0.0, show_default=True,
              help="Realtime: busy-wait this long before each tick (less jitter, more CPU; less than the tick).")
@click.option("--duration", type=FiniteFloat(0, SERVE_MAX_DURATION, min_open=True,
                                             why="30 days; omit --duration to serve until a signal"),
              default=None, help="Stop after this many seconds [until SIGINT/SIGTERM].")
@with_sensor_options
@click.option("--stroke", type=FiniteFloat(0, 1.0, min_open=True), default=None,
              help="Stroke limit in m: beyond it at any sensor trips the amplifier [the machine's].")
@click.option("--current-limit", type=FiniteFloat(0, 1000.0, min_open=True), default=None,
              help="Amplifier current limit in A [the machine's].")
@click.option("--max-saturated-ticks", type=click.IntRange(min=1), default=None,
              help="Clipped for more than this many consecutive ticks trips OVERCURRENT [102].")
@click.option("--profile", type=checks.PROFILE_CHOICE, default="ideal", show_default=True,
              help="Realism profile of the plant (hil.plant.effects): ideal twin or the experiment's effects.")
@realtime_options
def serve(machine, mode, bind, port, secret_file, insecure, lease_s, watchdog_ms, command_window_ms, spin_us,
          duration, quantization, noise, delay, seed, stroke, current_limit, max_saturated_ticks, profile, rt_priority,
          rt_policy, mlock, cpus, gc_freeze, min_margin) -> None:
    """Serve an emulated machine over UDP for an external controller (hardware in the loop).

    Prints 'hil serve: listening on udp://HOST:PORT (MODE)' on stderr when ready and, at
    exit (SIGINT / SIGTERM / --duration), the statistics as one JSON object on stdout.
    Every mistake in the options ends in one error line and exit code 2 before anything
    is bound or computed. Protocol: docs/guide/udp-protocol.md.

    Real time (docs/guide/real-time.md): a machine whose physics margin (tick / cost per
    tick, timed at start) is below --min-margin is refused; --rt-priority, --mlock and --cpu
    are each refused in one line naming the missing permission (exit 2); the line
    'hil serve: real time: ...' states what the server got.
    """
    import math

    from hil.net.protocol import is_loopback, resolve_host

    mach = _serve_machine(machine)
    tick_ms = mach.tick * 1e3
    if command_window_ms is None:
        command_window_ms = 0.6 * tick_ms
    elif not command_window_ms < tick_ms:
        _bad("--command-window-ms", f"--command-window-ms must be shorter than the machine's tick ({tick_ms:g} ms, "
                                    f"{mach.name}); got {command_window_ms!r}")
    if not spin_us < tick_ms * 1e3:
        _bad("--spin-us", f"--spin-us must be shorter than the machine's tick ({tick_ms * 1e3:g} us, {mach.name}); "
                          f"got {spin_us!r}")
    for option, value in (("--watchdog-ms", watchdog_ms), ("--command-window-ms", command_window_ms),
                          ("--spin-us", spin_us), ("--duration", duration), ("--quantization", quantization),
                          ("--noise", noise), ("--stroke", stroke), ("--current-limit", current_limit),
                          ("--lease-s", lease_s)):
        if value is not None and not math.isfinite(value):
            _bad(option, f"{option} must be a finite number; got {value!r}")
    if not lease_s > 0:
        _bad("--lease-s", f"--lease-s must be > 0; got {lease_s!r}")
    if duration is not None and duration > 1e7:
        _bad("--duration", f"--duration must be at most 1e7 s (omit it to run until a signal); got {duration!r}")
    secret = _serve_secret(secret_file)
    ip, _ = resolve_host("--bind", bind)
    if secret is None and not insecure and not is_loopback(ip):
        _bad("--bind", f"--bind {bind} ({ip}) is not a loopback address: give a shared secret "
                       "(--secret-file PATH) or allow unauthenticated packets with --insecure")

    from hil.net.server import ServerConfig
    from hil.net.server import serve as run_server

    try:
        config = ServerConfig(mode=mode, host=bind, port=port, watchdog=watchdog_ms * 1e-3,
                              command_window=command_window_ms * 1e-3, spin=spin_us * 1e-6,
                              duration=duration, secret=secret, insecure=insecure, lease=lease_s)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
    emu = _serve_plant(mach, _sensor(quantization, noise, delay, seed, mach), stroke, current_limit, max_saturated_ticks,
                       profile)
    checks.check_udp_port_free(ip, port)
    from hil.net.realtime import MarginRefused, RealtimeOptions, RealtimeRefused

    try:
        run_server(config, emu, realtime=RealtimeOptions(rt_priority=rt_priority, rt_policy=rt_policy, mlock=mlock,
                                                         cpus=cpus, gc_freeze=gc_freeze, min_margin=min_margin))
    except (RealtimeRefused, MarginRefused) as exc:
        raise BadInput(str(exc)) from None
    except OSError as exc:
        raise click.ClickException(str(exc)) from None


main.add_command(_cache_command, name="cache")  # the body lives in hil/cli/cache.py

from hil.cli.fmu import fmu as _fmu  # noqa: E402 - the fmu group lives in its own module

main.add_command(_fmu)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
