"""The served plant's shared secret from a file (``--secret-file`` / ``HIL_SECRET_FILE``).

One reader for the server and every client command: the file must be a regular file of
at least :data:`hil.net.protocol.MIN_SECRET` bytes (a final newline is ignored) that no
other user can read or write (POSIX mode without group / other bits, as ssh requires of
a private key).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from hil.net.protocol import MIN_SECRET

__all__ = ["read_secret_file", "SecretFileError"]


class SecretFileError(ValueError):
    """A secret file that cannot be used; the message names the option, the path and why."""


def read_secret_file(path: str | os.PathLike, option: str = "--secret-file") -> bytes:
    """Read and check the secret in ``path`` (module docstring).

    Raises
    ------
    SecretFileError
        Missing or unreadable, not a regular file, readable or writable by others, or too short.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise SecretFileError(f"{option} must name a readable file; got {str(p)!r} ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise SecretFileError(f"{option} must name a regular file; got {str(p)!r}")
    if os.name == "posix" and st.st_mode & 0o077:
        raise SecretFileError(f"{option} must not be accessible by group or others (chmod 600 {p}); got mode "
                              f"{stat.S_IMODE(st.st_mode):04o} for {str(p)!r}")
    try:
        secret = p.read_bytes().rstrip(b"\r\n")
    except OSError as exc:
        raise SecretFileError(f"{option} must name a readable file; got {str(p)!r} ({exc.strerror})") from None
    if len(secret) < MIN_SECRET:
        raise SecretFileError(f"{option} must hold a secret of at least {MIN_SECRET} bytes; got {len(secret)} bytes "
                              f"in {str(p)!r}")
    return secret
