"""The sweep folder: the SPEC, the results table, one campaign run folder per point, a lock.

Layout::

    SWEEP_DIR/
      sweep.json        manifest: format, the normalised SPEC and its sha256, points, columns, created
      spec.toml         the SPEC file as given (when the sweep came from a file)
      results.csv       one row per finished point (:mod:`hil.sweep.table`)
      status.json       the last session: status, counts, timing (written at its end)
      sweep.png         the summary figure (:mod:`hil.sweep.figure`)
      sweep.lock        exclusive lock of the sweep client using the folder (fcntl.flock; removed at the end)
      points/p00000/    point 0's campaign run folder (:mod:`hil.campaign.runfolder`), ...

The sweep folder itself is made by :func:`hil.campaign.runfolder.unique_run_dir` (unless ``--out``
names it), so two sweeps started in the same microsecond get two folders. Inside it the
point folders have fixed names (``points/p{index:05d}``): the folder is locked by one sweep
client, and a point that runs again (its worker died, or the sweep is resumed) must find
its own campaign to resume it.

A sweep folder given to ``--resume`` is untrusted input (:mod:`hil.campaign.safefs`): no
symbolic link inside it is followed for anything written, created, locked or deleted;
:meth:`SweepFolder.check_layout` refuses, in one line naming the entry, a ``sweep.lock``,
``results.csv``, ... or ``points/`` (or a point folder) that is a link, before anything is written.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import socket
import sys
from pathlib import Path
from typing import Any

from hil.campaign import safefs
from hil.campaign.runfolder import atomic_write_bytes, atomic_write_json, unique_run_dir
from hil.sweep.spec import SweepSpec

__all__ = ["SweepFolder", "SweepFolderError", "SWEEP_FORMAT_VERSION"]

SWEEP_FORMAT_VERSION = 1


class SweepFolderError(RuntimeError):
    """The sweep folder cannot be used (locked, holds another sweep, or not a sweep)."""


class SweepFolder:
    """A sweep folder (see the module docstring).

    Parameters
    ----------
    path : path
        The folder.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock_fd: int | None = None

    @classmethod
    def new(cls, root: str | Path, label: str) -> "SweepFolder":
        """A fresh, unique ``ROOT/<UTC time>_<random>_<label>`` (:func:`unique_run_dir`)."""
        return cls(unique_run_dir(root, label))

    @property
    def manifest_path(self) -> Path:
        """``sweep.json``."""
        return self.path / "sweep.json"

    @property
    def results_path(self) -> Path:
        """``results.csv``."""
        return self.path / "results.csv"

    @property
    def status_path(self) -> Path:
        """``status.json``."""
        return self.path / "status.json"

    @property
    def figure_path(self) -> Path:
        """``sweep.png``."""
        return self.path / "sweep.png"

    def point_dir(self, index: int) -> Path:
        """The run folder of point ``index``: ``points/p{index:05d}`` (refused if it or ``points/`` is a link)."""
        p = self.path / "points" / f"p{index:05d}"
        safefs.check_path(self.path, p, kind="dir")
        return p

    #: The files of a sweep folder (each must be a regular file when present).
    FILES = ("sweep.json", "spec.toml", "results.csv", "status.json", "sweep.png", "sweep.lock")

    def check_layout(self) -> None:
        """Refuse links (or entries of the wrong kind) among the folder's files, ``points/`` and the point folders.

        Raises
        ------
        hil.campaign.safefs.UnsafePathError
            One line naming the entry.
        """
        for name in self.FILES:
            safefs.check_path(self.path, self.path / name, kind="file")
        points = self.path / "points"
        safefs.check_path(self.path, points, kind="dir")
        if points.is_dir():
            for p in points.iterdir():
                safefs.check_path(self.path, p, kind="dir")

    def exists(self) -> bool:
        """Whether the folder holds a sweep (``sweep.json``)."""
        return self.manifest_path.is_file()

    def lock(self) -> None:
        """Take the folder's exclusive lock (non-blocking); :class:`SweepFolderError` if held."""
        self.path.mkdir(parents=True, exist_ok=True)
        try:
            self.check_layout()
        except safefs.UnsafePathError as exc:
            raise SweepFolderError(str(exc)) from None
        path = self.path / "sweep.lock"
        while True:
            fd = safefs.open_file(self.path, path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise SweepFolderError(f"sweep folder {str(self.path)!r} must be used by one sweep at a time; "
                                           "another sweep holds its lock (sweep.lock)") from None
                raise
            try:  # the holder before us may have removed the file (unlock): lock the one on disk
                if os.lstat(path).st_ino == os.fstat(fd).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "argv": sys.argv}).encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        """Release the lock and remove ``sweep.lock`` (idempotent).

        The file is removed while still locked; a sweep that opened it just before checks,
        once it holds the lock, that its file is still the one on disk (:meth:`lock`).
        """
        if self._lock_fd is not None:
            try:
                safefs.unlink(self.path, self.path / "sweep.lock")
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None

    def create(self, spec: SweepSpec, columns: list[str], spec_text: str | None) -> None:
        """Record a new sweep (needs the lock; the folder must hold no sweep)."""
        if self.exists():
            raise SweepFolderError(f"sweep folder {str(self.path)!r} must not hold a sweep to start one; it holds "
                                   "sweep.json (pass --resume to continue it, or choose another --out)")
        if spec_text is not None:
            atomic_write_bytes(self.path / "spec.toml", spec_text.encode(), root=self.path)
        atomic_write_json(self.manifest_path, root=self.path, obj={
            "format": "sdff-hil sweep folder", "format_version": SWEEP_FORMAT_VERSION, "spec": spec.as_dict(),
            "spec_sha256": spec.digest(), "points": len(spec), "columns": columns,
            "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")})

    def read_manifest(self) -> dict[str, Any]:
        """``sweep.json`` (:class:`SweepFolderError` if the folder holds no sweep)."""
        try:
            m = json.loads(safefs.read_bytes(self.manifest_path, root=self.path))
        except FileNotFoundError:
            raise SweepFolderError(f"sweep folder to resume must hold sweep.json; got {str(self.path)!r}") from None
        except safefs.UnsafePathError as exc:
            raise SweepFolderError(str(exc)) from None
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise SweepFolderError(f"{self.manifest_path} must be JSON; it is not ({type(exc).__name__}: "
                                   f"{exc})") from None
        if not isinstance(m, dict):
            raise SweepFolderError(f"{self.manifest_path} must hold a JSON object; got a {type(m).__name__}")
        return m

    def check_spec(self, spec: SweepSpec) -> dict[str, Any]:
        """The manifest, after checking that ``spec`` is the sweep's own."""
        m = self.read_manifest()
        if m.get("spec_sha256") != spec.digest():
            raise SweepFolderError(f"SPEC must be the one the sweep in {str(self.path)!r} was started with "
                                   f"(sha256 {m.get('spec_sha256')}); got one with {spec.digest()}")
        return m

    def write_status(self, status: dict[str, Any]) -> None:
        """Write ``status.json`` atomically."""
        atomic_write_json(self.status_path, status, root=self.path)
