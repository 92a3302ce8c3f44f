"""Run folders: the resolved scenario, per-trial arrays, records, a summary and figures.

Layout::

    RUN_DIR/
      run.json                manifest: format version, sha256 of the scenario, created, tool version
      run.lock                exclusive lock of the campaign using the folder (holder: pid, host, start)
      scenario.json           the resolved scenario (defaults <- file <- flags)
      trials/trial_000.npz    one file per completed trial (open format: numpy .npz)
      trials.jsonl            one JSON line per completed trial (appended, O(1) per trial)
      summary.json            per-trial RMS, parameters, abort status; campaign status (at the end)
      figures/*.png           errors, RMS per trial, parameters per trial (Figs. 11-16)
      campaign.rrd            the Rerun recording, when saved

Every whole-file write is atomic: data go to a temporary file ``.NAME.<random>.tmp`` in the
same folder, are flushed to disk, then renamed over the target (``os.replace``), so a
crash never leaves a half-written file; the temporaries of a killed write are removed
the next time the folder is locked. Files are created like :func:`open` creates them
(mode ``0o666`` minus the umask: 0644 under the usual umask 022), folders 0755.

The trial files are the source of truth. ``trials.jsonl`` holds one line per trial; a line
torn by a crash is ignored when read and cut off when the folder is next locked.
``summary.json`` is written whole at the start and the end (or interruption) of a
campaign, never per trial.

A campaign writes each trial as one *group* (:meth:`RunFolder.write_trial_group`): the
trial file (temporary, then renamed: never half there) and its ``trials.jsonl`` line are
written, then synced once -- one ``fsync`` of the trial file, of ``trials/`` and of
``trials.jsonl`` -- by a background thread (one per locked folder) while the next trial runs. The next group
waits for that sync before it writes, and :meth:`RunFolder.sync_pending` (called by
:meth:`RunFolder.write_summary` and :meth:`RunFolder.unlock`) waits for the last one. So a
process killed at any moment (``kill -9``) loses at most the trial in progress: what was
written is in the kernel, whatever the sync was doing; a machine that loses power loses
at most the trial in progress and the group whose sync was under way (its trial file
then fails :meth:`RunFolder.verify`, which names it: delete it and resume).

A campaign holds :meth:`RunFolder.lock` (``fcntl.flock`` on ``run.lock``) for its whole
life; the kernel drops the lock when the process ends, however it ends, so a lock left
by a killed campaign is recovered by the next opener. :meth:`RunFolder.verify` checks a
folder before ``--resume``: the scenario against the hash recorded at creation, the index
stored in each trial file, the chain ``theta_j == theta_next_{j-1}`` and the
readability of every trial file, of the records and of the summary.

A run folder may come from elsewhere (``--resume``, ``hil compare``): it is untrusted input.
No symbolic link below the folder is followed for anything written, created, locked or
deleted, and its files are read only when they are regular files (:mod:`hil.campaign.safefs`;
:meth:`RunFolder.check_layout` refuses a linked entry in one line before anything is written).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import fnmatch
import hashlib
import io
import json
import os
import queue
import re
import secrets
import socket
import sys
import threading
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from hil.campaign import safefs
from hil.campaign.safefs import UnsafePathError

__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_TRIAL_KEYS",
    "RunFolder",
    "RunFolderCorrupt",
    "RunFolderLocked",
    "UnsafePathError",
    "atomic_write_bytes",
    "atomic_write_json",
    "read_checked_npz",
    "MAX_ENTRY_BYTES",
    "scenario_hash",
    "unique_run_dir",
]

#: Version of the run-folder layout recorded in ``run.json``.
FORMAT_VERSION: int = 1

#: Entries every trial file must hold (the campaign resumes and summarises from them).
REQUIRED_TRIAL_KEYS: tuple[str, ...] = ("trial", "theta", "theta_next", "aborted", "abort_reason", "e", "e_fine")

_TRIAL_RE = re.compile(r"^trial_(\d{3,})\.npz$")
_TMP_GLOB = ".*.tmp"  # the temporaries of atomic_write_bytes: .NAME.<random>.tmp


class RunFolderLocked(RuntimeError):
    """The run folder is locked by another live process (another campaign uses it).

    Attributes
    ----------
    path : Path
        The run folder.
    holder : dict or None
        What the holder recorded in the lock file (``pid``, ``host``, ``started``,
        ``argv``), or ``None`` when it has not recorded it yet.
    """

    def __init__(self, path: Path, holder: dict[str, Any] | None) -> None:
        self.path = Path(path)
        self.holder = holder
        if holder:
            who = (f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')!r} since "
                   f"{holder.get('started', '?')}")
            argv = holder.get("argv")
            if argv:
                who += f" ({' '.join(str(a) for a in argv)})"
        else:
            who = "a process that has not recorded itself yet (it is starting)"
        super().__init__(f"run folder {str(self.path)!r} must be used by one campaign at a time; it is "
                         f"locked by {who}; wait for that campaign to end or choose another folder")


class RunFolderCorrupt(ValueError):
    """A run folder's files are inconsistent or unreadable (message: file, expectation, finding, recovery).

    Attributes
    ----------
    path : Path
        The offending file.
    """

    def __init__(self, path: Path, message: str) -> None:
        self.path = Path(path)
        super().__init__(message)


# --------------------------------------------------------------------------- helpers


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _tool_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("sdff-hil")
    except metadata.PackageNotFoundError:
        return "unknown"


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (best effort: not every filesystem allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _canonical_json(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def scenario_hash(scenario: dict[str, Any]) -> str:
    """SHA-256 of a scenario's canonical JSON (sorted keys, no whitespace, UTF-8).

    Parameters
    ----------
    scenario : dict
        A JSON-serialisable scenario (NaN and infinities are refused).

    Returns
    -------
    str
        ``"sha256:<64 hex digits>"``; independent of key order and of the indentation of
        ``scenario.json``, sensitive to every value.
    """
    if not isinstance(scenario, dict):
        raise TypeError(f"scenario must be a dict; got {type(scenario).__name__}")
    return "sha256:" + hashlib.sha256(_canonical_json(scenario)).hexdigest()


def atomic_write_bytes(path: str | Path, data: bytes, *, root: str | Path | None = None) -> None:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename).

    The temporary ``.NAME.<random>.tmp`` is created in the target's folder with mode
    ``0o666`` minus the umask, as :func:`open` would create the file (so the result is
    0644 under umask 022, not the 0600 of :func:`tempfile.mkstemp`).

    Parameters
    ----------
    path : str or Path
        Target file; its folder is created (0777 minus the umask) if needed.
    data : bytes
        The full new content.
    root : path, optional
        An untrusted folder the target lies in (a run folder): its folders are created and
        checked with :func:`hil.campaign.safefs.makedirs`, so no symbolic link below ``root``
        is followed (:class:`~hil.campaign.safefs.UnsafePathError` otherwise).
    """
    path = Path(path)
    _make_parent(path, root)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 32 random bits
        raise FileExistsError(f"could not create a temporary file for {str(path)!r} in 100 attempts")
    try:
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _close_all(fds: list[int]) -> None:
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass


def _make_parent(path: Path, root: str | Path | None) -> None:
    if root is None:
        path.parent.mkdir(parents=True, exist_ok=True)
    else:
        safefs.makedirs(root, path.parent)
        safefs.check_path(root, path, kind="file")  # not a link nor a folder: replaced, never followed


def _write_renamed(path: Path, data: bytes, *, root: str | Path | None = None) -> int:
    """Write ``data`` to a temporary beside ``path`` and rename it over ``path`` (no sync); return its open descriptor."""
    _make_parent(path, root)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 32 random bits
        raise FileExistsError(f"could not create a temporary file for {str(path)!r} in 100 attempts")
    try:
        _write_all(fd, data)
        os.replace(tmp, path)
    except BaseException:
        os.close(fd)
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return fd


def atomic_write_json(path: str | Path, obj: Any, *, root: str | Path | None = None) -> None:
    """Atomically write ``obj`` as indented JSON (NaN/inf are refused); ``root`` as for :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode(), root=root)


def unique_run_dir(root: str | Path = "runs", label: str | None = None, *, attempts: int = 100) -> Path:
    """Create and return a fresh run folder ``ROOT/<UTC time to the µs>_<random>[_<label>]``.

    The folder is created with an exclusive :func:`os.mkdir` (mode 0777 minus the umask),
    so two callers -- threads or processes, started in the same microsecond -- never get
    the same folder: a collision fails the ``mkdir`` and is retried with a new name.

    Parameters
    ----------
    root : str or Path
        Parent folder, created if needed.
    label : str, optional
        Suffix, e.g. ``"full_multirate"``; must be a single path component.
    attempts : int
        Names to try before giving up.

    Returns
    -------
    Path
        The new, empty folder, e.g. ``runs/20250101T120000.123456Z_3fa9c2_full_multirate``.
    """
    if label is not None and (not label or "/" in label or os.sep in label or label in (".", "..")):
        raise ValueError(f"label must be a non-empty single path component; got {label!r}")
    if not isinstance(attempts, int) or attempts < 1:
        raise ValueError(f"attempts must be an int >= 1; got {attempts!r}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for _ in range(attempts):
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        name = f"{stamp}_{secrets.token_hex(3)}" + (f"_{label}" if label else "")
        path = root / name
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"could not create a unique run folder in {str(root)!r} after {attempts} attempts")


# --------------------------------------------------------------------------- checked trial files

#: The largest entry a trial file may hold when no layout is known (no scenario): 256 MiB.
MAX_ENTRY_BYTES: int = 256 << 20
#: The longest abort reason a trial file may hold, characters.
MAX_REASON_CHARS: int = 4096
_KINDS = {"f": (np.dtype("<f8"), "float64"), "i": (np.dtype("<i8"), "int64"), "b": (np.dtype("bool"), "bool")}


def _npy_header(f: Any) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """``(shape, fortran_order, dtype, header_bytes)`` of the ``.npy`` stream ``f`` (read from its start)."""
    fmt = np.lib.format
    major, minor = fmt.read_magic(f)
    if (major, minor) == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(f, max_header_size=10000)
    elif (major, minor) == (2, 0):
        shape, fortran, dtype = fmt.read_array_header_2_0(f, max_header_size=10000)
    else:
        raise ValueError(f"npy format version {major}.{minor} is not one numpy.savez writes (1.0 or 2.0)")
    return tuple(int(n) for n in shape), bool(fortran), dtype, int(f.tell())


def _shape_ok(shape: tuple[int, ...], want: tuple[int | None, ...], bound: int) -> bool:
    return len(shape) == len(want) and all(n == w if w is not None else 0 <= n <= bound
                                           for n, w in zip(shape, want))


def _check_entry(p: Path, key: str, shape: tuple[int, ...], dtype: np.dtype, layout: Any) -> int:
    """The byte size of entry ``key`` after checking its dtype and shape against ``layout``; raise if wrong."""
    recover = f"delete {p.name} and the trial files after it, then resume"
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
        raise RunFolderCorrupt(p, f"{p}: entry {key!r} must be a plain numeric or text array; it is {dtype} "
                                  f"(objects are never stored in a trial file): {recover}")
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize if shape else dtype.itemsize
    if any(n < 0 for n in shape) or nbytes < 0:
        raise RunFolderCorrupt(p, f"{p}: entry {key!r} has an invalid shape {shape}: {recover}")
    if layout is None:
        if nbytes > MAX_ENTRY_BYTES:
            raise RunFolderCorrupt(p, f"{p}: entry {key!r} must be at most {MAX_ENTRY_BYTES >> 20} MiB; it declares "
                                      f"shape {shape} of {dtype} ({_size(nbytes)}): {recover}")
        return nbytes
    expected = layout.expected()
    if key not in expected:
        raise RunFolderCorrupt(p, f"{p} must hold only the entries of a trial ({', '.join(expected)}); it holds "
                                  f"{key!r}: {recover}")
    want, kind = expected[key]
    from hil.campaign.records import MAX_POINTS

    bound = MAX_POINTS if key == "beam_points" else layout.max_theta
    if kind == "U":
        ok = dtype.kind == "U" and shape == () and dtype.itemsize <= 4 * MAX_REASON_CHARS
        need = f"a text scalar of at most {MAX_REASON_CHARS} characters"
    elif want is None:  # theta of a layout that does not know the learner: a vector or a signal (N, m)
        ok = dtype == _KINDS[kind][0] and (_shape_ok(shape, (None,), bound)
                                            or shape == (layout.n_samples, layout.n_axes))
        need = (f"float64 of shape (n,) with n <= {bound} or ({layout.n_samples}, {layout.n_axes})")
    else:
        ok = dtype == _KINDS[kind][0] and _shape_ok(shape, want, bound)
        need = f"{_KINDS[kind][1]} of shape ({', '.join('n' if w is None else str(w) for w in want)}{',' if len(want) == 1 else ''})"
    if not ok:
        raise RunFolderCorrupt(p, f"{p}: entry {key!r} must be {need} (the scenario's {layout.n_samples} samples, "
                                  f"{layout.n_axes} axes); it declares {dtype} of shape {shape} ({_size(nbytes)}): "
                                  f"{recover}")
    return nbytes


def _size(n: int) -> str:
    for unit, k in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << k:
            return f"{n / (1 << k):.1f} {unit}"
    return f"{n} B"


def read_checked_npz(path: str | Path, layout: Any = None, *, source: Any = None) -> dict[str, np.ndarray]:
    """The arrays of a trial file, each checked against ``layout`` before it is read into memory.

    For every entry of the zip: the name is ``KEY.npy`` and appears once; its ``.npy`` header is
    read (not the data); its dtype and shape are those of ``layout.expected()`` (or, without a
    layout, it is at most :data:`MAX_ENTRY_BYTES`); the zip's declared uncompressed size equals
    the header plus the shape's bytes. Only then is the entry read, from a stream that the zip
    bounds to that size (and whose CRC it checks). Nothing is allocated beyond what the layout
    allows.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    layout : TrialLayout, optional
        :class:`hil.campaign.records.TrialLayout`.
    source : binary file, optional
        An open handle of ``path`` to read instead (the run folder passes one opened without
        following links, :mod:`hil.campaign.safefs`); ``path`` then only names it in messages.

    Raises
    ------
    FileNotFoundError
        No such file.
    RunFolderCorrupt
        One line naming the file, the entry, what was expected and what it declares.
    """
    import zipfile

    p = Path(path)
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(source if source is not None else p) as zf:
            infos = zf.infolist()
            limit = 64 if layout is None else len(layout.expected())
            if len(infos) > limit:
                raise RunFolderCorrupt(p, f"{p} must hold at most {limit} entries; it holds {len(infos)}: delete "
                                          f"{p.name} and the trial files after it, then resume")
            plan = []
            for info in infos:
                key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                if not info.filename.endswith(".npy") or key in (k for k, _, _ in plan):
                    raise RunFolderCorrupt(p, f"{p} must hold each entry once as KEY.npy; it holds "
                                              f"{info.filename!r} {'twice' if info.filename.endswith('.npy') else ''}"
                                              f": delete {p.name} and the trial files after it, then resume")
                with zf.open(info) as f:
                    shape, fortran, dtype, head = _npy_header(f)
                nbytes = _check_entry(p, key, shape, dtype, layout)
                if info.file_size != head + nbytes:
                    raise RunFolderCorrupt(p, f"{p}: entry {key!r} must store {head + nbytes} bytes for its shape "
                                              f"{shape} of {dtype}; the zip declares {info.file_size}: delete "
                                              f"{p.name} and the trial files after it, then resume")
                plan.append((key, info, nbytes))
            for key, info, _ in plan:
                with zf.open(info) as f:
                    out[key] = np.lib.format.read_array(f, allow_pickle=False)
    except (FileNotFoundError, RunFolderCorrupt):
        raise
    except Exception as exc:  # BadZipFile, zlib.error, ValueError, EOFError, OSError, ...
        raise RunFolderCorrupt(p, f"{p} must be a complete numpy .npz file; reading it failed "
                                  f"({type(exc).__name__}: {exc}): delete {p.name} and the trial files after it, "
                                  "then resume") from None
    return out


# --------------------------------------------------------------------------- the run folder


class RunFolder:
    """A campaign's run folder (see the module docstring for the layout and guarantees).

    Parameters
    ----------
    path : str or Path
        The folder; nothing is created or read until a method needs it.

    Notes
    -----
    Typical use by a campaign::

        with RunFolder(run_dir).lock() as rf:      # RunFolderLocked if another campaign uses it
            done = rf.verify() if resume else rf.create(scenario)
            ...
            rf.write_trial(j, arrays); rf.append_record(trial_summary)
            ...
            rf.write_summary(summary)              # at the end and on interrupt

    The lock belongs to the open file description: it is held until :meth:`unlock`, the
    end of the ``with`` block or the end of the process. A ``fork`` child inherits it
    (``exec`` does not: the descriptor is close-on-exec). Never delete ``run.lock`` of a
    running campaign.
    """

    LOCK_NAME = "run.lock"
    MANIFEST_NAME = "run.json"
    RECORDS_NAME = "trials.jsonl"
    SCENARIO_NAME = "scenario.json"
    SUMMARY_NAME = "summary.json"

    def __init__(self, path: str | Path, layout: Any = None) -> None:
        self.path = Path(path)
        self.layout = layout  # hil.campaign.records.TrialLayout: the shapes of the trial arrays (trial_layout())
        self._lock_fd: int | None = None
        self._sync: threading.Thread | None = None  # the thread that syncs the groups (write_trial_group)
        self._sync_queue: queue.Queue | None = None  # its groups to sync, in order; None: ends it
        self._sync_error: BaseException | None = None

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r}{', locked' if self.locked else ''})"

    # ---- paths

    @property
    def trials_dir(self) -> Path:
        """``RUN_DIR/trials``: one ``trial_NNN.npz`` per completed trial."""
        return self.path / "trials"

    @property
    def figures_dir(self) -> Path:
        """``RUN_DIR/figures``."""
        return self.path / "figures"

    @property
    def scenario_path(self) -> Path:
        """``RUN_DIR/scenario.json``."""
        return self.path / self.SCENARIO_NAME

    @property
    def manifest_path(self) -> Path:
        """``RUN_DIR/run.json``: format version, scenario hash, created, tool version."""
        return self.path / self.MANIFEST_NAME

    @property
    def records_path(self) -> Path:
        """``RUN_DIR/trials.jsonl``: one JSON line per completed trial."""
        return self.path / self.RECORDS_NAME

    @property
    def summary_path(self) -> Path:
        """``RUN_DIR/summary.json``."""
        return self.path / self.SUMMARY_NAME

    @property
    def lock_path(self) -> Path:
        """``RUN_DIR/run.lock``: the flock target; holds the holder's pid, host and start."""
        return self.path / self.LOCK_NAME

    def trial_path(self, j: int) -> Path:
        """``RUN_DIR/trials/trial_{j:03d}.npz``."""
        return self.trials_dir / f"trial_{j:03d}.npz"

    def exists(self) -> bool:
        """Whether the folder holds a scenario (a campaign was created in it)."""
        return self.scenario_path.is_file()

    # ---- lock

    @property
    def locked(self) -> bool:
        """Whether this object holds the folder's lock."""
        return self._lock_fd is not None

    def lock(self, *, create: bool = True) -> RunFolder:
        """Take the folder's exclusive lock (non-blocking) and tidy the folder.

        Records the holder (pid, host, UTC start, argv) in ``run.lock``; then removes the
        temporaries of killed atomic writes (:meth:`clean_temporaries`) and cuts a torn
        last line off ``trials.jsonl`` (:meth:`repair_records`). Re-entrant on the same
        object; returns ``self`` so that ``with RunFolder(p).lock() as rf:`` works.

        Parameters
        ----------
        create : bool
            Create the folder if it does not exist (else :class:`FileNotFoundError`).

        Returns
        -------
        RunFolder
            ``self``.

        Raises
        ------
        RunFolderLocked
            Another open lock exists (another live process, or another ``RunFolder``
            object of this process); the message names the folder and the holder's pid.
        """
        if self._lock_fd is not None:
            return self
        if create:
            self.path.mkdir(parents=True, exist_ok=True)
        elif not self.path.is_dir():
            raise FileNotFoundError(f"run folder to lock must exist; got no folder {str(self.path)!r}")
        self.check_layout()
        for _ in range(10):
            fd = safefs.open_file(self.path, self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise RunFolderLocked(self.path, self.lock_holder()) from None
                raise
            try:  # the file we locked must still be the one at the path (not unlinked meanwhile)
                same = os.path.samestat(os.fstat(fd), os.lstat(self.lock_path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:  # pragma: no cover - someone keeps deleting run.lock
            raise RuntimeError(f"could not lock {str(self.lock_path)!r}: the file kept being replaced")
        try:
            holder = {"pid": os.getpid(), "host": socket.gethostname(), "started": _utc_now(),
                      "argv": list(sys.argv)}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(holder) + "\n").encode(), 0)
            self._lock_fd = fd
            self.clean_temporaries()
            self.repair_records()
        except BaseException:
            if self._lock_fd is None:
                os.close(fd)
            else:
                self.unlock()
            raise
        return self

    def unlock(self) -> None:
        """Wait for the last group's sync, then release the lock (no-op when not held); the holder record is cleared."""
        try:
            self.sync_pending()
        except OSError:
            pass  # reported by the sync_pending of the campaign's last summary already
        finally:
            self._stop_sync()
        fd, self._lock_fd = self._lock_fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        finally:
            os.close(fd)  # closing the last descriptor releases the flock

    def lock_holder(self) -> dict[str, Any] | None:
        """What the current (or last) holder wrote in ``run.lock``, or ``None``.

        Only meaningful while the lock is held by someone: the record is cleared on
        :meth:`unlock` but stays behind when the holder is killed.
        """
        try:
            text = safefs.read_bytes(self.lock_path, root=self.path, limit=1 << 20).decode()
        except (OSError, UnicodeDecodeError):
            return None
        try:
            obj = json.loads(text)
        except ValueError:
            return None
        return obj if isinstance(obj, dict) else None

    def __enter__(self) -> RunFolder:
        return self.lock()

    def __exit__(self, *exc: object) -> None:
        self.unlock()

    def _require_lock(self, what: str) -> None:
        if self._lock_fd is None:
            raise RuntimeError(f"RunFolder.{what} must hold the run folder's lock; call lock() on "
                               f"RunFolder({str(self.path)!r}) first")

    # ---- housekeeping

    def check_layout(self) -> None:
        """Refuse a folder whose known entries are symbolic links (or of the wrong kind).

        ``run.lock``, ``run.json``, ``scenario.json``, ``trials.jsonl``, ``summary.json``,
        ``campaign.rrd`` must be regular files when present, ``trials/`` and ``figures/`` real folders, and so must every
        ``trials/trial_NNN.npz``: nothing the folder is used for may lead outside it
        (:mod:`hil.campaign.safefs`). Called by :meth:`lock` before anything is written.

        Raises
        ------
        UnsafePathError
            One line naming the entry.
        """
        for name in (self.LOCK_NAME, self.MANIFEST_NAME, self.SCENARIO_NAME, self.RECORDS_NAME, self.SUMMARY_NAME,
                     "campaign.rrd"):  # the recording hil demo saves into the folder
            safefs.check_path(self.path, self.path / name, kind="file")
        for d in (self.trials_dir, self.figures_dir):
            safefs.check_path(self.path, d, kind="dir")
        if self.trials_dir.is_dir():
            for p in self.trials_dir.iterdir():
                if _TRIAL_RE.match(p.name):
                    safefs.check_path(self.path, p, kind="file")

    def make_dir(self, path: str | Path) -> Path:
        """Create a folder inside the run folder (e.g. :attr:`figures_dir`), following no link."""
        return safefs.makedirs(self.path, path)

    def clean_temporaries(self) -> list[Path]:
        """Remove the ``.NAME.*.tmp`` files left by killed atomic writes (needs the lock).

        Returns
        -------
        list of Path
            The files removed (in the folder, ``trials/`` and ``figures/``).
        """
        self._require_lock("clean_temporaries")
        removed = []
        for d in (self.path, self.trials_dir, self.figures_dir):
            safefs.check_path(self.path, d, kind="dir")
            if not d.is_dir():
                continue
            for p in d.iterdir():
                if fnmatch.fnmatchcase(p.name, _TMP_GLOB) and p.is_file() and not p.is_symlink():
                    try:
                        p.unlink()
                    except FileNotFoundError:
                        continue
                    removed.append(p)
        return removed

    # ---- creation, manifest, verification

    def create(self, scenario: dict[str, Any], *, tool_version: str | None = None) -> list[int]:
        """Start a new campaign in the folder: write ``run.json`` and ``scenario.json`` (needs the lock).

        Records and a summary left by a campaign that stopped before its first trial are
        removed. Returns ``[]`` (no completed trials) so that a campaign can write
        ``done = rf.verify() if resume else rf.create(scenario)``.

        Parameters
        ----------
        scenario : dict
            The resolved scenario (JSON-serialisable).
        tool_version : str, optional
            Recorded in the manifest; default the installed ``sdff-hil`` version.

        Raises
        ------
        FileExistsError
            The folder already holds trial files (resume it, or choose another folder).
        """
        self._require_lock("create")
        present = self._trial_files()
        if present:
            raise FileExistsError(
                f"run folder {str(self.path)!r} must hold no trials to start a campaign; it holds "
                f"{len(present)} trial file(s) (trials/{present[0][1].name} ...); pass --resume to continue "
                "it or choose another folder")
        self.write_manifest(scenario, tool_version=tool_version)  # first: a crash leaves no unhashed scenario
        self.write_scenario(scenario)
        for p in (self.records_path, self.summary_path):
            safefs.unlink(self.path, p)
        return []

    def write_manifest(self, scenario: dict[str, Any], *, tool_version: str | None = None) -> dict[str, Any]:
        """Write ``run.json`` for ``scenario`` (e.g. to adopt a folder made before format 1)."""
        manifest = {
            "format": "sdff-hil run folder",
            "format_version": FORMAT_VERSION,
            "scenario_sha256": scenario_hash(scenario),
            "created": _utc_now(),
            "tool_version": tool_version if tool_version is not None else _tool_version(),
        }
        atomic_write_json(self.manifest_path, manifest, root=self.path)
        return manifest

    def read_manifest(self) -> dict[str, Any] | None:
        """The manifest, or ``None`` for a folder made before format 1 (no ``run.json``)."""
        p = self.manifest_path
        if not os.path.lexists(p):
            return None
        obj = self._read_json(p, "delete it and recreate it with RunFolder.write_manifest(scenario) if "
                                 "scenario.json is the original, then resume")
        for key, typ in (("format_version", int), ("scenario_sha256", str)):
            if not isinstance(obj.get(key), typ):
                raise RunFolderCorrupt(p, f"{p} must hold {key!r} ({typ.__name__}); got {obj.get(key)!r}")
        if obj["format_version"] > FORMAT_VERSION:
            raise RunFolderCorrupt(p, f"{p} has format_version {obj['format_version']}; this sdff-hil "
                                      f"reads up to {FORMAT_VERSION}: resume it with a newer sdff-hil")
        return obj

    def verify(self, scenario: dict[str, Any] | None = None) -> list[int]:
        """Check the folder before resuming and return its completed trials.

        Checks, in order: ``scenario.json`` parses and matches the hash recorded in
        ``run.json`` at creation (and ``scenario``, when given); every trial file from
        ``trial_000.npz`` on has the entries of :meth:`trial_layout` (dtype, shape and size
        checked from each entry's header before it is read, :func:`read_checked_npz`), is
        readable in full, holds :data:`REQUIRED_TRIAL_KEYS`, and
        stores its own index; ``theta`` of trial j equals ``theta_next`` of trial j-1
        exactly; no trial file follows a gap; ``trials.jsonl`` and ``summary.json``, when
        present, parse. Nothing is modified. A folder without ``run.json`` (made before
        format 1) skips the hash check.

        Parameters
        ----------
        scenario : dict, optional
            The scenario the caller means to continue; must hash like the folder's.

        Returns
        -------
        list of int
            The completed trials, ``[0, 1, ..., n-1]``.

        Raises
        ------
        FileNotFoundError
            No ``scenario.json``: not a run folder.
        RunFolderCorrupt
            One line naming the file, what was expected, what was found and how to recover.
        """
        stored = self.read_scenario()
        manifest = self.read_manifest()
        if manifest is not None:
            found = scenario_hash(stored)
            if found != manifest["scenario_sha256"]:
                raise RunFolderCorrupt(
                    self.scenario_path,
                    f"{self.scenario_path} must match the scenario the campaign was created with "
                    f"({manifest['scenario_sha256']} in {self.MANIFEST_NAME}); it hashes to {found}: it was "
                    "edited. Restore the original (summary.json holds a copy under 'scenario') to resume, "
                    "or start a new run folder with the edited scenario")
        if scenario is not None and scenario_hash(scenario) != scenario_hash(stored):
            raise RunFolderCorrupt(
                self.scenario_path,
                f"the scenario to resume must equal {self.scenario_path}; got a different one "
                f"({scenario_hash(scenario)} vs {scenario_hash(stored)}): resume with the folder's own "
                "scenario or start a new run folder")
        files = self._trial_files()
        done: list[int] = []
        prev: dict[str, np.ndarray] | None = None
        for j, p in files:
            if j != len(done):
                missing = self.trial_path(len(done)).name
                raise RunFolderCorrupt(
                    p, f"{p} must follow {missing}, which is missing: delete {p.name} and the trial "
                       f"files after it (or restore {missing}), then resume")
            data = self._checked_trial(j, p)
            if prev is not None:
                a, b = np.asarray(data["theta"]), np.asarray(prev["theta_next"])
                if a.shape != b.shape or not np.array_equal(a, b):
                    what = (f"shape {a.shape} vs {b.shape}" if a.shape != b.shape
                            else f"max |difference| {float(np.max(np.abs(a - b))):.3g}")
                    raise RunFolderCorrupt(
                        p, f"{p}: theta must equal theta_next of {self.trial_path(j - 1).name} exactly; it "
                           f"differs ({what}): the files are not one campaign's chain; delete {p.name} and "
                           "the trial files after it, then resume")
            prev = {"theta_next": data["theta_next"]}
            done.append(j)
        self.read_records()
        if self.summary_path.is_file():
            self.read_summary()
        return done

    def _trial_files(self) -> list[tuple[int, Path]]:
        """``(index, path)`` of every ``trial_NNN.npz`` in ``trials/``, sorted by index."""
        if not self.trials_dir.is_dir():
            return []
        out = []
        for p in self.trials_dir.iterdir():
            m = _TRIAL_RE.match(p.name)
            if m and p.name == self.trial_path(int(m.group(1))).name:
                out.append((int(m.group(1)), p))
        return sorted(out)

    def _checked_trial(self, j: int, p: Path) -> dict[str, np.ndarray]:
        recover = f"delete {p.name} and the trial files after it, then resume"
        data = self.read_trial(j)  # every entry: header checked first, then zip CRCs and sizes
        missing = [k for k in REQUIRED_TRIAL_KEYS if k not in data]
        if missing:
            raise RunFolderCorrupt(p, f"{p} must hold {', '.join(REQUIRED_TRIAL_KEYS)}; it lacks "
                                      f"{', '.join(missing)}: {recover}")
        t = data["trial"]
        if t.shape != () or not np.issubdtype(t.dtype, np.integer):
            raise RunFolderCorrupt(p, f"{p} must store its index as an integer scalar 'trial'; got "
                                      f"{t.dtype} of shape {t.shape}: {recover}")
        if int(t) != j:
            raise RunFolderCorrupt(
                p, f"{p} must hold trial {j} (its file name); its 'trial' entry is {int(t)}: the trial files "
                   f"were renamed or swapped; give it back its name trial_{int(t):03d}.npz, or {recover}")
        return data

    # ---- scenario, trials, summary (the original API)

    def write_scenario(self, scenario: dict[str, Any]) -> None:
        """Atomically write ``scenario.json`` (prefer :meth:`create`, which also hashes it)."""
        atomic_write_json(self.scenario_path, scenario, root=self.path)

    def read_scenario(self) -> dict[str, Any]:
        """The stored scenario (:class:`FileNotFoundError` if none, :class:`RunFolderCorrupt` if unreadable)."""
        p = self.scenario_path
        if not os.path.lexists(p):
            raise FileNotFoundError(f"run folder must contain scenario.json; got none in {str(self.path)!r}")
        return self._read_json(p, "restore it (summary.json holds a copy under 'scenario') or start a "
                                  "new run folder")

    def _read_json(self, p: Path, recover: str) -> dict[str, Any]:
        try:
            obj = json.loads(safefs.read_bytes(p, root=self.path))
        except UnsafePathError as exc:
            raise RunFolderCorrupt(p, f"{exc}: {recover}") from None
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise RunFolderCorrupt(p, f"{p} must be a JSON object; it does not parse "
                                      f"({type(exc).__name__}: {exc}): {recover}") from None
        if not isinstance(obj, dict):
            raise RunFolderCorrupt(p, f"{p} must be a JSON object; got a {type(obj).__name__}: {recover}")
        return obj

    def write_trial(self, j: int, arrays: dict[str, Any]) -> Path:
        """Atomically write ``trials/trial_{j:03d}.npz`` and return its path."""
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
        path = self.trial_path(j)
        atomic_write_bytes(path, buf.getvalue(), root=self.path)
        return path

    def write_trial_group(self, j: int, arrays: dict[str, Any], record: dict[str, Any],
                          *, background: bool = True) -> Path:
        """Write trial ``j``'s file and its ``trials.jsonl`` line, then sync them once (see the module docstring).

        Waits for the previous group's sync first (:meth:`sync_pending`), so at most one
        group is ever not yet on disk. The trial file is written to a temporary and renamed
        (atomic), then the record line is appended; then one ``fsync`` each of the trial
        file, of ``trials/`` and of ``trials.jsonl`` -- in a background thread, or before
        returning with ``background=False``.

        Parameters
        ----------
        j : int
            Trial index.
        arrays : dict
            The trial's arrays (as for :meth:`write_trial`).
        record : dict
            Its JSON-serialisable summary line (as for :meth:`append_record`).
        background : bool
            Sync in a background thread (the caller goes on with the next trial).

        Returns
        -------
        Path
            The trial file.
        """
        self.sync_pending()
        line = (json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n").encode()
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
        path = self.trial_path(j)
        fds = [_write_renamed(path, buf.getvalue(), root=self.path)]
        try:
            fds.append(os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW))
            fds.append(self._append_line(line))
        except BaseException:
            _close_all(fds)
            raise
        if background:
            try:
                self._start_sync()
            finally:
                if self._sync_queue is not None:
                    self._sync_queue.put(fds)
                else:  # an interrupt inside the thread's start: synced here, nothing left to wait for
                    self._sync_group(fds)
        else:
            self._sync_group(fds)
            self.sync_pending()
        return path

    def _start_sync(self) -> None:
        """Start the sync thread unless it runs (started at the first group, it lives until :meth:`unlock`):
        a group is handed over with a queue put, which waits for nothing, where starting a thread per
        group waits for the new thread to be scheduled (a long wait on busy CPUs). An interrupt inside
        the start leaves no thread (and ``_sync_queue`` None)."""
        if self._sync is not None:
            return
        q: queue.Queue = queue.Queue()
        t = threading.Thread(target=self._sync_loop, args=(q,), name="runfolder-sync", daemon=True)
        try:
            t.start()
        finally:  # an interrupt inside start(): only a started thread is ever waited for
            if t.ident is not None:
                self._sync, self._sync_queue = t, q

    def _sync_loop(self, q: queue.Queue) -> None:
        """The sync thread: sync each group put on ``q`` in order (``None`` ends it)."""
        while True:
            fds = q.get()
            try:
                if fds is None:
                    return
                self._sync_group(fds)  # an OSError is kept for sync_pending
            except Exception as exc:  # noqa: BLE001 - anything else too: the thread must outlive it
                self._sync_error = OSError(errno.EIO, f"{type(exc).__name__}: {exc}")
            finally:
                q.task_done()

    def _stop_sync(self) -> None:
        """End the sync thread (after its last group) and wait for it."""
        t, q = self._sync, self._sync_queue
        self._sync = self._sync_queue = None
        if t is not None and q is not None:
            q.put(None)
            t.join()

    def _sync_group(self, fds: list[int]) -> None:
        try:
            for fd in fds:
                os.fsync(fd)
        except OSError as exc:
            self._sync_error = exc
        finally:
            _close_all(fds)

    def sync_pending(self) -> None:
        """Wait for the last group's sync (:meth:`write_trial_group`); raise its :class:`OSError`, if any."""
        if self._sync_queue is not None:
            self._sync_queue.join()
        err, self._sync_error = self._sync_error, None
        if err is not None:
            raise OSError(err.errno, f"syncing the last trial of run folder {str(self.path)!r} to disk failed: "
                                     f"{err.strerror}") from err

    def trial_layout(self) -> Any:
        """The :class:`~hil.campaign.records.TrialLayout` the trial files are checked against.

        :attr:`layout` if set (a campaign sets it from its built set-up), else the one the run's
        typed summary records (record version 2: no machine code runs), else the one derived
        from ``scenario.json`` (:func:`~hil.campaign.records.layout_from_scenario`: the machine's
        channel counts and the trial's samples; a machine folder whose ``machine.toml`` names
        Python needs the trust flag, :mod:`hil.model.trust`), else ``None`` (no scenario: every
        entry is then bounded by :data:`MAX_ENTRY_BYTES`).
        """
        if self.layout is not None:
            return self.layout
        from hil.campaign.records import RecordError, layout_from_scenario, run_from_dict

        try:
            summary = self.read_summary()
            if isinstance(summary, dict) and "record_version" in summary:
                self.layout = run_from_dict(summary, self.summary_path).layout
                return self.layout
        except (FileNotFoundError, RunFolderCorrupt, RecordError):
            pass
        try:
            scenario = self.read_scenario()
        except (FileNotFoundError, RunFolderCorrupt):
            return None
        try:
            self.layout = layout_from_scenario(scenario)
        except (ValueError, TypeError, OSError) as exc:
            raise RunFolderCorrupt(self.scenario_path, f"{self.scenario_path} must name a machine and a trial "
                                                       f"length the trial files can be checked against; {exc}") from None
        return self.layout

    def read_trial(self, j: int, layout: Any = None) -> dict[str, np.ndarray]:
        """All arrays of trial ``j``, each checked against the layout before it is read.

        Every entry's ``.npy`` header is read inside the zip first: its dtype and shape must be
        those of ``layout`` (default :meth:`trial_layout`), and its stored size must match
        them, so a file whose entry would inflate past what the scenario asks for is refused
        without allocating it (:func:`read_checked_npz`).

        Raises
        ------
        FileNotFoundError
            No such trial file.
        RunFolderCorrupt
            Unreadable, or an entry of another shape, dtype or size (one line naming the file).
        """
        p = self.trial_path(j)
        layout = layout if layout is not None else self.trial_layout()
        try:
            fd = safefs.open_file(self.path, p, os.O_RDONLY)  # no link inside the run folder is followed
        except UnsafePathError as exc:
            raise RunFolderCorrupt(p, str(exc)) from None
        with os.fdopen(fd, "rb") as fh:
            return read_checked_npz(p, layout, source=fh)

    def completed_trials(self) -> list[int]:
        """Indices of the trials whose files are complete, consecutive from 0."""
        if not self.trials_dir.is_dir():
            return []
        done = []
        j = 0
        while self.trial_path(j).is_file():
            done.append(j)
            j += 1
        return done

    def write_summary(self, summary: dict[str, Any]) -> None:
        """Atomically write ``summary.json`` (at a campaign's start and end), after the last group's sync."""
        self.sync_pending()
        atomic_write_json(self.summary_path, summary, root=self.path)

    def read_summary(self) -> dict[str, Any]:
        """The summary (:class:`FileNotFoundError` if none, :class:`RunFolderCorrupt` if unreadable)."""
        p = self.summary_path
        if not os.path.lexists(p):
            raise FileNotFoundError(f"run folder must contain summary.json; got none in {str(self.path)!r}")
        recover = "delete it: a resumed campaign rewrites it from the trial files"
        obj = self._read_json(p, recover)
        if not isinstance(obj.get("status"), str) or not isinstance(obj.get("trials"), list):
            raise RunFolderCorrupt(p, f"{p} must hold 'status' (str) and 'trials' (list); got status="
                                      f"{obj.get('status')!r}, trials of type {type(obj.get('trials')).__name__}: "
                                      f"{recover}")
        return obj

    # ---- per-trial records (append-only)

    def append_record(self, record: dict[str, Any]) -> None:
        """Append one JSON line to ``trials.jsonl``: one ``write``, then ``fsync`` (O(1) per trial).

        A torn last line (a crash mid-append) is cut off first, so the new record never
        merges with it.

        Parameters
        ----------
        record : dict
            JSON-serialisable (NaN/inf refused), e.g. the campaign's per-trial summary.
        """
        if not isinstance(record, dict):
            raise TypeError(f"record must be a dict; got {type(record).__name__}")
        line = (json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n").encode()
        fd = self._append_line(line)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _append_line(self, line: bytes) -> int:
        """Append ``line`` to ``trials.jsonl`` (a torn last line cut off first); return the open descriptor."""
        self.path.mkdir(parents=True, exist_ok=True)
        fd = safefs.open_file(self.path, self.records_path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666)
        try:
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                os.ftruncate(fd, self._records_end(fd, size))
            _write_all(fd, line)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def reset_records(self, records: Iterable[dict[str, Any]] = ()) -> None:
        """Atomically replace ``trials.jsonl`` with ``records`` (e.g. rebuilt from the trial files on resume)."""
        data = b"".join((json.dumps(r, separators=(",", ":"), allow_nan=False) + "\n").encode() for r in records)
        atomic_write_bytes(self.records_path, data, root=self.path)

    def read_records(self) -> list[dict[str, Any]]:
        """The records of ``trials.jsonl`` in order (``[]`` if none); a torn last line is ignored.

        Raises
        ------
        RunFolderCorrupt
            A complete line is not a JSON object (names the line; recovery: delete the file).
        """
        p = self.records_path
        try:
            data = safefs.read_bytes(p, root=self.path)
        except FileNotFoundError:
            return []
        except UnsafePathError as exc:
            raise RunFolderCorrupt(p, f"{exc}: delete {p.name}, a resumed campaign rebuilds it from the trial "
                                      "files") from None
        end = data.rfind(b"\n") + 1  # what follows the last newline is a torn append
        out = []
        for n, raw in enumerate(data[:end].split(b"\n")[:-1], start=1):
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
            except (ValueError, UnicodeDecodeError, RecursionError) as exc:
                obj = exc
            if not isinstance(obj, dict):
                found = f"{type(obj).__name__}: {obj}" if isinstance(obj, Exception) else type(obj).__name__
                raise RunFolderCorrupt(p, f"{p} line {n} must be a JSON object; got {found}: delete {p.name}, "
                                          "a resumed campaign rebuilds it from the trial files")
            out.append(obj)
        return out

    def repair_records(self) -> int:
        """Cut a torn last line off ``trials.jsonl`` (needs the lock); return the bytes removed."""
        self._require_lock("repair_records")
        try:
            fd = safefs.open_file(self.path, self.records_path, os.O_RDWR)
        except FileNotFoundError:
            return 0
        try:
            size = os.fstat(fd).st_size
            if not size or os.pread(fd, 1, size - 1) == b"\n":
                return 0
            end = self._records_end(fd, size)
            os.ftruncate(fd, end)
            os.fsync(fd)
            return size - end
        finally:
            os.close(fd)

    @staticmethod
    def _records_end(fd: int, size: int) -> int:
        """Offset just after the last newline of the file (0 if none), reading backwards."""
        pos = size
        while pos > 0:
            start = max(0, pos - 65536)
            chunk = os.pread(fd, pos - start, start)
            k = chunk.rfind(b"\n")
            if k >= 0:
                return start + k + 1
            pos = start
        return 0
