"""Symlink-safe file operations inside a folder that may come from elsewhere (a run or sweep folder).

A run folder given to ``hil campaign --resume`` or ``hil compare``, or a sweep folder given to
``hil sweep --resume``, is untrusted input: it may have been made by someone else, unpacked
from an archive, or prepared by an attacker. Such a folder must not make sdff-hil write,
create, truncate, lock or delete a file *outside* it, e.g. through ``run.lock`` as a symbolic
link to a file of the user's, or ``trials/`` as a link to another folder.

The rule this module implements: the folder the user names (its *root*) may itself be a
link (the user named it), but below the root no symbolic link is followed for anything that
is written, created, locked or deleted. Every such path is checked component by component
with :func:`os.lstat` (each existing component below the root is a real directory, or for the
last one a regular file), its real path must lie inside the root's real path, and files are
opened with ``O_NOFOLLOW`` (so a link swapped in after the check fails the open with
``ELOOP`` instead of being followed). Reads of the folder's small files use
:func:`read_bytes`, which also refuses links, non-regular files (a FIFO would block, a
device would never end) and files above a size limit, before reading.

Every refusal is an :class:`UnsafePathError` whose message is one line naming the file.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

__all__ = ["UnsafePathError", "check_path", "makedirs", "open_file", "read_bytes", "unlink",
           "MAX_SMALL_FILE_BYTES"]

#: Largest JSON / JSON-lines file of a run or sweep folder that is read (``read_bytes`` default):
#: a 10,000-trial campaign's summary of six-parameter trials is a few MB.
MAX_SMALL_FILE_BYTES: int = 64 * 1024 * 1024


class UnsafePathError(OSError):
    """A path inside an untrusted folder is a symbolic link, not the expected kind, too large or outside it.

    Attributes
    ----------
    path : Path
        The offending path.
    """

    def __init__(self, path: str | Path, message: str, err: int = errno.ELOOP) -> None:
        self.path = Path(path)
        super().__init__(err, message)
        self.filename = str(path)

    def __str__(self) -> str:  # one line, without OSError's "[Errno 40]" prefix
        return self.strerror


def _describe(p: Path) -> str:
    try:
        return f"a symbolic link to {os.readlink(p)!r}"
    except OSError:
        return "a symbolic link"


def _parts(root: Path, path: Path) -> tuple[str, ...]:
    """The components of ``path`` below ``root`` (lexically); refuses a path outside the root."""
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
    parts = Path(rel).parts
    if rel == ".":
        return ()
    if ".." in parts or Path(rel).is_absolute():
        raise UnsafePathError(path, f"{str(path)!r} must lie inside the folder {str(root)!r}; it does not",
                              errno.EXDEV)
    return parts


def _refuse_link(p: Path, root: Path) -> UnsafePathError:
    return UnsafePathError(p, f"{str(p)!r} must not be a symbolic link ({_describe(p)}): sdff-hil follows no "
                              f"link inside the folder {str(root)!r}; remove the link or use another folder")


def check_path(root: str | Path, path: str | Path, *, kind: str = "file", must_exist: bool = False) -> Path:
    """Check that ``path`` lies inside ``root`` with no symbolic link below the root.

    Parameters
    ----------
    root : path
        The folder the user named (it may itself be a link).
    path : path
        A path built from ``root`` (``root / "trials" / "trial_000.npz"``).
    kind : {"file", "dir"}
        What the last component must be when it exists (a regular file, a directory).
    must_exist : bool
        Refuse a missing last component (:class:`FileNotFoundError`).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    UnsafePathError
        A component below the root is a link, an intermediate one is not a directory, the
        last one is not of ``kind``, or the real path leaves the root's real path.
    """
    if kind not in ("file", "dir"):
        raise ValueError(f"kind must be 'file' or 'dir'; got {kind!r}")
    root, path = Path(root), Path(path)
    parts = _parts(root, path)
    cur = root
    for i, name in enumerate(parts):
        cur = cur / name
        last = i == len(parts) - 1
        try:
            st = os.lstat(cur)
        except FileNotFoundError:
            if must_exist and last:
                raise FileNotFoundError(errno.ENOENT, f"{str(cur)!r} must exist; it does not", str(cur)) from None
            return path  # nothing below a missing component can be a link yet
        if stat.S_ISLNK(st.st_mode):
            raise _refuse_link(cur, root)
        want_dir = not last or kind == "dir"
        if want_dir and not stat.S_ISDIR(st.st_mode):
            raise UnsafePathError(cur, f"{str(cur)!r} must be a directory; it is not", errno.ENOTDIR)
        if not want_dir and not stat.S_ISREG(st.st_mode):
            raise UnsafePathError(cur, f"{str(cur)!r} must be a regular file; it is not (a directory, FIFO, "
                                       "device or socket)", errno.EINVAL)
    real_root = os.path.realpath(root)
    real = os.path.realpath(path)
    if os.path.commonpath([real_root, real]) != real_root:  # pragma: no cover - excluded by the lstat walk
        raise UnsafePathError(path, f"{str(path)!r} must lie inside {real_root!r}; it resolves to {real!r}",
                              errno.EXDEV)
    return path


def makedirs(root: str | Path, path: str | Path, mode: int = 0o777) -> Path:
    """Create ``path`` and its missing parents below ``root`` (``mode`` minus the umask), following no link.

    The root itself is created with its parents (the user named it) if missing.

    Raises
    ------
    UnsafePathError
        An existing component below the root is a link or not a directory.
    """
    root, path = Path(root), Path(path)
    root.mkdir(parents=True, exist_ok=True)
    cur = root
    for name in _parts(root, path):
        cur = cur / name
        try:
            os.mkdir(cur, mode)
        except FileExistsError:
            pass
        check_path(root, cur, kind="dir", must_exist=True)
    return path


def open_file(root: str | Path, path: str | Path, flags: int, mode: int = 0o666) -> int:
    """``os.open(path, flags | O_NOFOLLOW | O_CLOEXEC | O_NONBLOCK)`` after :func:`check_path`; a regular file only.

    ``O_NONBLOCK`` keeps a FIFO from blocking the open; it is cleared again once the file is
    known to be a regular file.

    Returns
    -------
    int
        The open descriptor (the caller closes it).

    Raises
    ------
    UnsafePathError
        The path is a link (also one swapped in after the check: ``ELOOP``), or not a regular file.
    """
    root, path = Path(root), Path(path)
    check_path(root, path, kind="file")
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _refuse_link(path, root) from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UnsafePathError(path, f"{str(path)!r} must be a regular file; it is not", errno.EINVAL)
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_bytes(path: str | Path, *, root: str | Path | None = None, limit: int = MAX_SMALL_FILE_BYTES) -> bytes:
    """The content of a regular file of at most ``limit`` bytes, opened with ``O_NOFOLLOW``.

    Parameters
    ----------
    path : path
        The file.
    root : path, optional
        The folder it must lie in, with no link below it (:func:`check_path`); default the
        file's own folder (only the file itself must not be a link).
    limit : int
        Largest size accepted, checked on the open file before reading.

    Raises
    ------
    FileNotFoundError
        No such file.
    UnsafePathError
        A link, not a regular file, or larger than ``limit`` (names the file and both sizes).
    """
    path = Path(path)
    fd = open_file(path.parent if root is None else root, path, os.O_RDONLY)
    try:
        size = os.fstat(fd).st_size
        if size > limit:
            raise UnsafePathError(path, f"{str(path)!r} must be at most {limit} bytes; it has {size}", errno.EFBIG)
        chunks = []
        left = limit + 1
        while left > 0:
            b = os.read(fd, min(left, 1 << 20))
            if not b:
                break
            chunks.append(b)
            left -= len(b)
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:  # grew while being read
        raise UnsafePathError(path, f"{str(path)!r} must be at most {limit} bytes; it has more", errno.EFBIG)
    return data


def unlink(root: str | Path, path: str | Path, *, missing_ok: bool = True) -> bool:
    """Remove the file ``path`` below ``root`` (a link below the root is refused, the file itself never followed).

    Returns
    -------
    bool
        Whether a file was removed.
    """
    root, path = Path(root), Path(path)
    check_path(root, path, kind="file")
    try:
        os.unlink(path)
    except FileNotFoundError:
        if not missing_ok:
            raise
        return False
    return True
