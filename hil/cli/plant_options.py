"""The served plant's client options, in one place: ``--secret-file`` (env ``HIL_SECRET_FILE``).

:func:`secret_file_option` adds the option to a command; :func:`plant_secret` reads and
checks the file (:func:`hil.net.secret.read_secret_file`) as a one-line usage error (exit 2)
before anything is computed or written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import click

__all__ = ["secret_file_option", "plant_secret", "served_or_local"]


def secret_file_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator: the ``--secret-file`` option (env ``HIL_SECRET_FILE``) of a client command."""
    return click.option(
        "--secret-file", "secret_file", type=click.Path(path_type=Path), default=None, envvar="HIL_SECRET_FILE",
        help="File holding the served plant's shared secret (>= 16 bytes, mode 600): the client then opens an "
             "authenticated session (protocol v2). Env HIL_SECRET_FILE.")(f)


def plant_secret(secret_file: Path | None, plant: str | None) -> bytes | None:
    """Check ``--plant`` (an address) and read ``--secret-file`` (None without one); a bad
    address or file is exit 2 naming it."""
    if plant is not None:
        from hil.net.protocol import parse_address
        from sdff.cli.usererrors import BadInput

        try:
            parse_address(plant, "--plant")
        except ValueError as exc:
            raise BadInput(str(exc)) from None
    if secret_file is None:
        return None
    from hil.net.secret import SecretFileError, read_secret_file

    if plant is None:
        raise click.UsageError("--secret-file goes with --plant udp://HOST:PORT (the served plant's secret)")
    try:
        return read_secret_file(secret_file)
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
