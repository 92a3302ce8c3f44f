"""The results table of a sweep: one CSV row per finished point, appended as points finish.

``results.csv`` is plain RFC 4180 CSV with a header (``pandas.read_csv`` and
``polars.read_csv`` read it directly). The header is written atomically when the sweep
folder is created; each row is one ``write`` of a whole line + ``fsync``, so a crash
leaves at most a torn last line, which :meth:`ResultsTable.open` cuts off. Floats are
written with ``repr`` (the shortest text that reads back to the same double), so the table
is bit-exact; a missing value is an empty cell. No cell holds a newline.

Columns, in order:

* ``point, variant, sample, status, reason, trials_run, resumed_from``: the point, its
  outcome (``completed``, ``aborted``, ``diverged``, ``failed``), why it stopped, the
  trials in its run folder and the first trial of its last session (> 0: it was resumed);
* the varied keys (``plant.coil_mass[0]`` ... for list values), as the point used them;
* ``{final,best}_{rms_ek,rms_et,rms_et_true}_{AXIS}``: the RMS of e[k], of the measured
  e(t) and of the true e(t) (without sensor noise and quantisation) per axis of the machine
  (the beam's ``y``, ``rz``; the H-gantry's ``y``, ``yaw``), of the last trial that was not
  aborted and the smallest over those trials;
* ``theta_<name>``: the learned parameters (``theta_next`` of that last trial; empty for
  names the point's structure does not have);
* ``wall_s, physics_s, worker, run_dir``: the campaign's wall and physics time on the
  worker, the worker (``host:pid``) and the run folder relative to the sweep folder.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

from hil.campaign.runfolder import atomic_write_bytes

__all__ = ["HEAD_COLUMNS", "TAIL_COLUMNS", "ResultsTable", "format_cell", "table_columns",
           "metric_columns"]

HEAD_COLUMNS: tuple[str, ...] = ("point", "variant", "sample", "status", "reason", "trials_run", "resumed_from")
def metric_columns(axes: Sequence[str]) -> tuple[str, ...]:
    """The metric columns of a machine with these axes (``Machine.axis_names``, in its order)."""
    if isinstance(axes, str) or not axes:
        raise ValueError(f"axes must be the machine's axis names (a non-empty sequence); got axes={axes!r}")
    return tuple(f"{which}_{m}_{a}" for which in ("final", "best") for m in ("rms_ek", "rms_et", "rms_et_true")
                 for a in axes)


TAIL_COLUMNS: tuple[str, ...] = ("wall_s", "physics_s", "worker", "run_dir")


def table_columns(param_columns: Sequence[str], theta_names: Sequence[str],
                  axes: Sequence[str]) -> list[str]:
    """The full header: head, varied keys, the metrics of the machine's ``axes``, ``theta_<name>``, tail."""
    return [*HEAD_COLUMNS, *param_columns, *metric_columns(axes), *(f"theta_{n}" for n in theta_names),
            *TAIL_COLUMNS]


def format_cell(v: Any) -> str:
    """A value as CSV text: floats by ``repr`` (exact), None / NaN empty, lists as JSON."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return " ".join(v.splitlines())
    return json.dumps(v)


def _line(cells: Iterable[str]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(list(cells))
    return buf.getvalue().encode("utf-8")


class ResultsTable:
    """``results.csv`` of a sweep folder.

    Parameters
    ----------
    path : path
        The CSV file.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.columns: list[str] = []
        self._fd: int | None = None

    def create(self, columns: Sequence[str]) -> None:
        """Write the header (atomically); the table must not exist."""
        if self.path.exists():
            raise FileExistsError(f"results table {str(self.path)!r} must not exist to be created")
        atomic_write_bytes(self.path, _line(columns))
        self.columns = list(columns)

    def open(self) -> list[dict[str, str]]:
        """Open for appending: cut a torn last line, read the header and the rows so far."""
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):  # a row torn by a crash: drop it (that point runs again)
            fd = os.open(self.path, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)  # a link is refused (ELOOP)
            try:
                os.ftruncate(fd, end)
                os.fsync(fd)
            finally:
                os.close(fd)
            data = data[:end]
        rows = list(csv.reader(io.StringIO(data.decode("utf-8"))))
        if not rows:
            raise ValueError(f"results table {str(self.path)!r} must start with its header line; it is empty")
        self.columns = rows[0]
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC)
        return [dict(zip(self.columns, r)) for r in rows[1:]]

    def rewrite(self, rows: Sequence[dict[str, str]]) -> None:
        """Replace the rows (atomically), e.g. to drop failed points that run again."""
        self.close()
        body = _line(self.columns) + b"".join(_line(r.get(c, "") for c in self.columns) for r in rows)
        atomic_write_bytes(self.path, body)
        self.open()

    def append(self, row: dict[str, Any]) -> None:
        """Append one row (``column -> value``; unknown columns refused) and fsync it."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"row columns must be table columns; got unknown {sorted(unknown)}")
        if self._fd is None:
            raise RuntimeError("results table must be opened before appending")
        data = _line(format_cell(row.get(c)) for c in self.columns)
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]
        os.fsync(self._fd)

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @staticmethod
    def read(path: str | Path) -> list[dict[str, str]]:
        """The complete rows of a table (a torn last line is ignored), as text."""
        data = Path(path).read_bytes()
        data = data[: data.rfind(b"\n") + 1]
        rows = list(csv.reader(io.StringIO(data.decode("utf-8"))))
        return [dict(zip(rows[0], r)) for r in rows[1:]] if rows else []
