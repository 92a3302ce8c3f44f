"""The served plant's client options, in one place: ``--secret-file`` (env ``HIL_SECRET_FILE``).

:func:`secret_file_option` adds the option to a command; :func:`plant_secret` reads and
checks the file (:func:`hil.net.secret.read_secret_file`) as a one-line usage error (exit 2)
before anything is computed or written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import click

__all__ = ["secret_file_option", "plant_secret", "served_or_local", "client_realtime_options", "cpu_list_option"]


def secret_file_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator: the ``--secret-file`` option (env ``HIL_SECRET_FILE``) of a client command."""
    return click.option(
        "--secret-file", "secret_file", type=click.Path(path_type=Path), default=None, envvar="HIL_SECRET_FILE",
        callback=_remember_source,
        help="File holding the served plant's shared secret (>= 16 bytes, mode 600): the client then opens an "
             "authenticated session. Env HIL_SECRET_FILE (used only with a --plant that takes a secret).")(f)


def _remember_source(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """Remember whether ``--secret-file`` came from the environment (an exported
    ``HIL_SECRET_FILE`` applies only where a plant takes a secret)."""
    src = ctx.get_parameter_source(param.name) if param.name else None
    ctx.meta["hil.secret_file_from_env"] = src == click.core.ParameterSource.ENVIRONMENT
    return value


def plant_secret(secret_file: Path | None, plant: str | None) -> bytes | None:
    """Check ``--plant`` (an address of a registered transport, :data:`hil.loop.transports.TRANSPORTS`)
    and read ``--secret-file`` (None without one); a bad address or file is exit 2 naming it.

    A secret file named by the environment (``HIL_SECRET_FILE``) is ignored where no plant
    takes a secret (the in-process plant, an FMU); given on the command line it is refused there.
    """
    from sdff.cli.usererrors import BadInput

    ctx = click.get_current_context(silent=True)
    from_env = bool(ctx is not None and ctx.meta.get("hil.secret_file_from_env"))
    takes = False
    if plant is not None:
        from hil.loop.transports import transport

        try:
            t = transport(plant)
            t.check_address(plant)
        except (ValueError, LookupError) as exc:
            raise BadInput(f"--plant: {exc}") from None
        takes = t.takes_secret
    if secret_file is None:
        return None
    if not takes:
        if from_env:
            return None
        where = "the in-process plant" if plant is None else f"--plant {plant}"
        raise click.UsageError(f"--secret-file goes with a --plant that takes the served plant's secret "
                               f"(udp://HOST:PORT); {where} takes none")
    from hil.net.secret import SecretFileError, read_secret_file

    try:
        return read_secret_file(secret_file, "env HIL_SECRET_FILE" if from_env else "--secret-file")
    except SecretFileError as exc:
        raise click.BadParameter(str(exc), param_hint="'--secret-file'") from None


def served_or_local(run: Callable[..., Any], plant: str | None, secret: bytes | None, **kwargs: Any) -> Any:
    """``run(**kwargs)`` in process, or with ``plant=`` / ``plant_secret=`` on a served plant, where
    a mismatch with the server (a ValueError) is exit 2 naming ``--plant``."""
    if plant is None:
        return run(**kwargs)
    from sdff.cli.usererrors import BadInput

    try:
        return run(plant=plant, plant_secret=secret, **kwargs)
    except ValueError as exc:
        raise BadInput(f"--plant {plant}: {exc}") from None


def cpu_list_option(ctx: Any, param: Any, value: Any) -> Any:
    """Click callback of ``--cpu LIST``: a tuple of CPU numbers (None if not given)."""
    if value is None:
        return None
    from hil.net.realtime import parse_cpus

    try:
        return parse_cpus(value, option="--cpu")
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param=param) from None


def client_realtime_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator: the client's real-time options (``--rt-priority``, ``--rt-policy``, ``--mlock``,
    ``--cpu``; :mod:`hil.net.realtime`) for a command with ``--plant``.

    The command itself never sees them: before it runs they are asked of the kernel for this
    process (the client's loop runs in it), refused in one line naming the missing permission
    (exit 2), stated on stderr (``real time: ...``) and given back when the command ends. They
    go with ``--plant udp://HOST:PORT`` only (exit 2 otherwise).
    """
    import functools

    @functools.wraps(f)
    def wrapper(*args: Any, rt_priority: int | None, rt_policy: str, mlock: bool, cpus: Any, **kwargs: Any) -> Any:
        if rt_priority is not None or mlock or cpus is not None:
            from hil.net.realtime import RealtimeOptions, RealtimeRefused, apply_realtime
            from sdff.cli.usererrors import BadInput

            plant = kwargs.get("plant")
            if plant is None or plant.startswith("fmi://"):
                raise click.UsageError("--rt-priority, --mlock and --cpu go with --plant udp://HOST:PORT "
                                       "(the client's loop of a served plant)")
            try:
                granted = apply_realtime(RealtimeOptions(rt_priority=rt_priority, rt_policy=rt_policy, mlock=mlock,
                                                         cpus=cpus, gc_freeze=False))
            except RealtimeRefused as exc:
                raise BadInput(str(exc)) from None
            click.get_current_context().call_on_close(granted.restore)
            click.echo(f"real time (client): {granted.summary()}", err=True)
        return f(*args, **kwargs)

    for opt in reversed((
        click.option("--rt-priority", type=click.IntRange(1, 99), default=None,
                     help="With --plant udp://: run the client's loop under a real-time scheduling class at this "
                          "priority (needs CAP_SYS_NICE or ulimit -r of at least it)."),
        click.option("--rt-policy", type=click.Choice(["fifo", "rr"]), default="fifo", show_default=True,
                     help="The real-time class of --rt-priority: SCHED_FIFO or SCHED_RR."),
        click.option("--mlock", is_flag=True, help="With --plant udp://: lock the client's memory (mlockall)."),
        click.option("--cpu", "cpus", default=None, metavar="LIST", callback=cpu_list_option,
                     help="With --plant udp://: run the client only on these CPUs, e.g. 2 or 2-3."),
    )):
        wrapper = opt(wrapper)
    return wrapper
