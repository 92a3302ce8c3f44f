"""A point's run folder as a message: what a worker without the sweep folder sends back.

On a cluster without a shared file system (Kubernetes, cloud Dask deployments) the workers
cannot write the sweep folder. Then a worker runs the point's campaign in a scratch folder
of its own, and returns the folder's files -- ``run.json``, ``scenario.json``,
``trials.jsonl``, ``summary.json`` and ``trials/trial_NNN.npz`` (never ``run.lock`` or the
temporaries of an interrupted write), each compressed with zlib -- in the task's result,
through Dask. The sweep client writes them into the point's folder with
:func:`write_point_files`: every file to a temporary, renamed into place, then one
``fsync`` of each file and of each folder, as a run folder's trial group
(:meth:`hil.campaign.runfolder.RunFolder.write_trial_group`) is synced; the point's row of
``results.csv`` is appended only after that. A client killed meanwhile leaves a point
without a row, which runs again on resume: the client then sends the files it has (a
partial folder, from a point the workers had started) with the task, the worker resumes
from them, and at most the trial in progress is lost.
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path

from hil.campaign.runfolder import RunFolder, _close_all, _write_renamed

__all__ = ["pack_folder", "unpack_folder", "write_point_files", "COMPRESSION_LEVEL"]

#: zlib level of the shipped files (1: fast; trial arrays compress little more at higher levels).
COMPRESSION_LEVEL: int = 1

_NAMES = re.compile(r"^(run\.json|scenario\.json|trials\.jsonl|summary\.json|trials/trial_\d{3,}\.npz)$")


def _files(path: Path) -> list[str]:
    names = [p.name for p in path.iterdir() if p.is_file()]
    if (path / "trials").is_dir():
        names += [f"trials/{p.name}" for p in (path / "trials").iterdir() if p.is_file()]
    return sorted(n for n in names if _NAMES.match(n))


def pack_folder(path: str | Path) -> dict[str, bytes]:
    """The run folder's files (relative name -> zlib-compressed bytes); ``{}`` for a missing folder."""
    path = Path(path)
    if not path.is_dir():
        return {}
    return {n: zlib.compress((path / n).read_bytes(), COMPRESSION_LEVEL) for n in _files(path)}


def _checked(files: dict[str, bytes]) -> dict[str, bytes]:
    if not isinstance(files, dict):
        raise TypeError(f"files must be a dict of name -> compressed bytes; got {type(files).__name__}")
    bad = [n for n in files if not (isinstance(n, str) and _NAMES.match(n))]
    if bad:
        raise ValueError(f"files must be run-folder files (run.json, scenario.json, trials.jsonl, summary.json, "
                         f"trials/trial_NNN.npz); got {bad[:3]}")
    return files


def unpack_folder(files: dict[str, bytes], path: str | Path) -> None:
    """Write shipped files into a scratch folder (a worker's copy: no sync)."""
    path = Path(path)
    for n, data in _checked(files).items():
        (path / n).parent.mkdir(parents=True, exist_ok=True)
        (path / n).write_bytes(zlib.decompress(data))


def write_point_files(files: dict[str, bytes], path: str | Path) -> int:
    """Write a shipped point folder into the sweep folder, durably (module docstring); return the bytes written.

    The point's folder is locked meanwhile (:meth:`RunFolder.lock`, which also removes the
    temporaries of a write that was killed). The manifest and scenario go first (as
    :meth:`RunFolder.create` writes them), then the trial files in order, the records and
    ``summary.json`` last, so that an interrupted write leaves a folder that
    :meth:`RunFolder.verify` accepts up to its last trial.
    """
    files = _checked(files)
    rank = {"run.json": 0, "scenario.json": 1, "trials.jsonl": 3, "summary.json": 4}
    order = sorted(files, key=lambda n: (rank.get(n, 2), n))
    total = 0
    with RunFolder(path).lock() as rf:
        fds: list[int] = []
        try:
            for n in order:
                data = zlib.decompress(files[n])
                fds.append(_write_renamed(rf.path / n, data, root=rf.path))
                total += len(data)
            for d in {(rf.path / n).parent for n in order}:
                fds.append(os.open(d, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW))
            for fd in fds:
                os.fsync(fd)
        finally:
            _close_all(fds)
    return total
