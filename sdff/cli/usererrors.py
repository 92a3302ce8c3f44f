"""User mistakes on the command lines of ``sdff`` and ``hil``: exit codes, one-line errors, checks.

Every mistake a user can make on the command line ends with one line on stderr,
``Error: <what was expected>; got <what was received>``, and a documented exit code,
before anything is computed or written. Programming errors (bugs) keep their traceback.

Exit codes (the same for both commands; listed in the README):

=====  =====================================================================
code   meaning
=====  =====================================================================
0      success
2      bad command line or input: unknown option, value out of range, a
       scenario file that is missing or invalid, an output path that cannot
       be written, an output that exists (without ``--force``)
3      the machine tripped (safety abort) or learning diverged; the trials up
       to it are saved
4      run-folder problem: missing, not a run folder, a corrupt / truncated
       file, locked by another campaign, or already holding a campaign
5      the served plant (``--plant udp://HOST:PORT``) does not answer
130    interrupted (Ctrl-C / SIGTERM); a campaign continues with ``--resume``
1      an unexpected internal error (a bug: the traceback is shown)
=====  =====================================================================

Only :mod:`click` and the standard library are imported here, so that ``--help`` stays fast.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable

import click

__all__ = [
    "EXIT_OK", "EXIT_USAGE", "EXIT_ABORT", "EXIT_RUN_FOLDER", "EXIT_PLANT", "EXIT_INTERRUPTED", "EXIT_CODES",
    "UserError", "BadInput", "RunFolderProblem", "PlantUnreachable", "OneLineErrorGroup", "FiniteFloat",
    "check_out_dir", "check_out_file", "short_repr", "LazyChoice", "LazyHelpOption", "registered_choice",
    "registry_option",
]

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_ABORT = 3
EXIT_RUN_FOLDER = 4
EXIT_PLANT = 5
EXIT_INTERRUPTED = 130

#: Exit code -> meaning (the README's table).
EXIT_CODES: dict[int, str] = {
    EXIT_OK: "success",
    EXIT_USAGE: "bad command line or input (option value, scenario file, output path, existing output)",
    EXIT_ABORT: "safety abort or divergence (the trials up to it are saved)",
    EXIT_RUN_FOLDER: "run-folder problem (missing, not a run folder, corrupt, locked, already holds a campaign)",
    EXIT_PLANT: "the served plant (or hil sweep's Dask scheduler) does not answer",
    EXIT_INTERRUPTED: "interrupted (continue a campaign with --resume)",
    1: "unexpected internal error (a bug; the traceback is shown)",
}


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters (for error messages about untrusted input).

    Parameters
    ----------
    value : object
        Anything.
    limit : int
        Longest result; longer reprs end with ``...`` and their full length.

    Returns
    -------
    str
    """
    try:
        r = repr(value)
    except RecursionError:
        return f"<{type(value).__name__} nested too deeply to show>"
    if len(r) <= limit:
        return r
    return f"{r[:limit]}... ({len(r)} characters)"


class UserError(click.ClickException):
    """A mistake of the user: one line on stderr and :attr:`exit_code` (no traceback).

    Parameters
    ----------
    message : str
        What was expected and what was received (newlines are folded into one line).
    exit_code : int, optional
        Overrides the class's exit code.
    """

    exit_code = EXIT_USAGE

    def __init__(self, message: str, exit_code: int | None = None) -> None:
        super().__init__(" ".join(str(message).split("\n")))
        if exit_code is not None:
            self.exit_code = exit_code


class BadInput(UserError):
    """Bad command line or input (exit 2)."""

    exit_code = EXIT_USAGE


class RunFolderProblem(UserError):
    """A run folder that is missing, not a run folder, corrupt, locked or already used (exit 4)."""

    exit_code = EXIT_RUN_FOLDER


class PlantUnreachable(UserError):
    """The served plant does not answer (exit 5)."""

    exit_code = EXIT_PLANT


def _one_line(text: str) -> str:
    return " ".join(line.strip() for line in str(text).splitlines() if line.strip())


class OneLineErrorGroup(click.Group):
    """A :class:`click.Group` whose errors are one line on stderr with the documented exit code.

    * click's own usage errors (unknown option, bad value) -> ``Error: ... (see 'CMD --help')``, exit 2;
    * :class:`UserError` and any :class:`click.ClickException` -> ``Error: ...``, its exit code;
    * library exceptions that :meth:`translate` maps to a :class:`UserError` -> the same;
    * Ctrl-C (:class:`click.Abort`, :class:`KeyboardInterrupt`) -> ``interrupted``, exit 130.

    Anything else (a bug) propagates with its traceback. Subclasses override
    :meth:`translate` to map their library's exceptions.
    """

    def translate(self, exc: Exception) -> UserError | None:
        """The user-facing error for a library exception, or ``None`` to let it propagate.

        Parameters
        ----------
        exc : Exception
            Raised by a command.

        Returns
        -------
        UserError or None
        """
        return None

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except Exception as exc:
            err = self.translate(exc)
            if err is None:
                raise
            raise err from None

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            click.echo(f"Error: {_one_line(exc.format_message())}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            click.echo(f"Error: {_one_line(exc.format_message())}", err=True)
            sys.exit(exc.exit_code)
        except (click.Abort, KeyboardInterrupt):
            click.echo("Error: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(rv if isinstance(rv, int) else EXIT_OK)


class FiniteFloat(click.FloatRange):
    """A float option that must be finite (NaN and infinities refused) and within a range.

    Parameters are those of :class:`click.FloatRange` (``min``, ``max``, ``min_open``,
    ``max_open``); ``why`` is added to the message of a value out of range.
    """

    name = "finite float"

    def __init__(self, min: float | None = None, max: float | None = None, *, min_open: bool = False,
                 max_open: bool = False, why: str | None = None) -> None:
        super().__init__(min=min, max=max, min_open=min_open, max_open=max_open)
        self.why = why

    def _range_text(self) -> str:
        parts = []
        if self.min is not None:
            parts.append(f"{'>' if self.min_open else '>='} {self.min:g}")
        if self.max is not None:
            parts.append(f"{'<' if self.max_open else '<='} {self.max:g}")
        return " and ".join(parts)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        x = click.types.FloatParamType.convert(self, value, param, ctx)
        lo_bad = self.min is not None and (x <= self.min if self.min_open else x < self.min)
        hi_bad = self.max is not None and (x >= self.max if self.max_open else x > self.max)
        if not math.isfinite(x) or lo_bad or hi_bad:
            rng = self._range_text()
            why = f" ({self.why})" if self.why and (lo_bad or hi_bad) else ""
            self.fail(f"must be a finite number{' ' + rng if rng else ''}{why}; got {value!r}", param, ctx)
        return x

    def __repr__(self) -> str:
        return f"FiniteFloat({self._range_text()})"


def _nearest_existing(p: Path) -> Path:
    a = p
    while not a.exists() and not a.is_symlink():
        if a.parent == a:
            break
        a = a.parent
    return a


def _check_writable_dir(a: Path, name: str, value: Path) -> None:
    """``a`` (existing) must be a folder where we can create entries; raise BadInput otherwise."""
    if not a.is_dir():
        raise BadInput(f"{name} must be a path whose folders can be created; got {name}={str(value)!r}, "
                       f"but {str(a)!r} is a file")
    if not os.access(a, os.W_OK | os.X_OK):
        raise BadInput(f"{name} must be in a writable place; got {name}={str(value)!r}, but {str(a)!r} "
                       "is not writable by this user")
    try:  # os.access is not the whole truth (root, read-only mounts, /proc, /sys): try it
        probe = tempfile.mkdtemp(prefix=".write-probe-", dir=a)
    except OSError as exc:
        raise BadInput(f"{name} must be in a writable place; got {name}={str(value)!r}, but nothing can be "
                       f"created in {str(a)!r} ({exc.strerror or exc})") from None
    os.rmdir(probe)


def check_out_dir(value: str | os.PathLike | None, name: str = "--out") -> Path | None:
    """Check an output folder before anything is computed: a folder (existing or to be created)
    in a writable place. Nothing is created.

    Parameters
    ----------
    value : path or None
        The option's value; ``None`` passes through.
    name : str
        The option's name, for the message.

    Returns
    -------
    Path or None

    Raises
    ------
    BadInput
        The path is a file, a folder on the way is a file, or the place is not writable.
    """
    if value is None:
        return None
    p = Path(value)
    if p.exists() and not p.is_dir():
        raise BadInput(f"{name} must be a folder (new or existing); got {name}={str(p)!r}, which is a file")
    _check_writable_dir(_nearest_existing(p), name, p)
    return p


def check_out_file(value: str | os.PathLike, name: str = "--out", *, force: bool = True,
                   force_flag: str = "--force") -> Path:
    """Check an output file before anything is computed: not a folder, in a writable place,
    and (unless ``force``) not already there. Nothing is created.

    Parameters
    ----------
    value : path
        The file to write.
    name : str
        The option's name, for the message.
    force : bool
        Whether an existing file may be replaced.
    force_flag : str
        The flag that allows it (named in the message).

    Returns
    -------
    Path

    Raises
    ------
    BadInput
        The path is a folder, its place is not writable, or it exists and ``force`` is false.
    """
    p = Path(value)
    if p.is_dir():
        raise BadInput(f"{name} must be a file path; got {name}={str(p)!r}, which is a folder")
    if p.exists() and not force:
        raise BadInput(f"{name} must not overwrite an existing file; {str(p)!r} exists: pass {force_flag} "
                       "to replace it or choose another path")
    _check_writable_dir(_nearest_existing(p.parent if str(p.parent) else Path(".")), name, p)
    return p


def out_dir_callback(name: str = "--out") -> Callable[[click.Context, click.Parameter, Any], Path | None]:
    """A click callback applying :func:`check_out_dir` to an option."""

    def cb(ctx: click.Context, param: click.Parameter, value: Any) -> Path | None:
        return check_out_dir(value, name)

    return cb


class LazyChoice(click.Choice):
    """A choice whose names are looked up on first use (so that ``--help`` of the group imports
    nothing heavy, e.g. the implementations behind a registry).

    Parameters
    ----------
    source : callable
        Returns the allowed names.
    """

    def __init__(self, source: Callable[[], Any]) -> None:
        self.source, self.case_sensitive = source, True

    @property
    def choices(self) -> tuple[str, ...]:  # type: ignore[override]
        """The allowed names, from ``source`` (looked up each time: a registry may grow)."""
        return tuple(self.source())


class LazyHelpOption(click.Option):
    """An option whose help text is computed when ``--help`` shows it (``help_fn``)."""

    def __init__(self, *args: Any, help_fn: Callable[[], str] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._help_fn = help_fn

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        """Compute the help text (once), then click's help record of the option."""
        if self._help_fn is not None:
            self.help, self._help_fn = self._help_fn(), None
        return super().get_help_record(ctx)


def registered_choice(kind: str, *, campaign: bool = True) -> LazyChoice:
    """The registered names of ``kind`` (:mod:`sdff.registry`), campaign-capable ones only by default."""
    from sdff.registry import registry

    return LazyChoice(lambda: registry(kind).names(campaign=campaign))


def registry_option(flag: str, kind: str, default: str, *, campaign: bool = True
                    ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """An option choosing a registered ``kind``, its help listing the registry's summaries (computed lazily)."""
    from sdff.registry import describe

    return click.option(flag, type=registered_choice(kind, campaign=campaign), default=default, show_default=True,
                        cls=LazyHelpOption, help_fn=lambda: describe(kind, campaign=campaign))
