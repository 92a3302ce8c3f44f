"""On-disk cache of a campaign's design: the discrete feedback and the learning model's matrices.

A campaign needs two linear objects before its first trial (:mod:`hil.campaign.learn`):

* the discrete PD + notch feedback ``K`` (:func:`hil.linear.control_design.machine_feedback`,
  designed on the machine's diagonal rigid-body model G_d, section 6.2), and
* the learning model, the process sensitivity :math:`S G_d = (I + G_d K)^{-1} G_d`
  (:func:`sdff.ilc.process_sensitivity` of :func:`hil.linear.control_design.machine_design_model`)
  that eqs. (45)-(46) are built on.

Both are computed with python-control (its import alone pulls scipy.signal and, through
``control.timeplot``, matplotlib). The trial loop and the learner only need their
state-space matrices, so this module computes them once with python-control and stores the
matrices (and the feedback's JSON report) in a cache entry; a campaign whose design is
cached never imports python-control.

Key
    SHA-256 of the canonical JSON of everything the design depends on: the machine
    description (every field of :class:`hil.model.machine.Machine`: its ``machine.toml``
    tables, the MJCF, the builder's parameters such as the beam's
    its builder's parameters) and the files of its folder (``machine.toml``,
    the MJCF, a design hook), the design parameters (Ts; the bandwidth, notch and margin are in the
    machine's ``[feedback]`` table), the versions of sdff-hil, python-control, numpy and
    scipy, a hash of the source files that compute the design, and :data:`CACHE_FORMAT`.
    Any change gives another key, hence another entry.
Entry
    ``<key>.npz`` (numpy, no pickle) with the matrices and ``meta`` (JSON bytes: the key
    document, the feedback report, created, the SHA-256 of every stored array). It is
    written atomically (temporary file, fsync, rename). On read the key document and
    every checksum are verified and every matrix must be finite with consistent shapes;
    an entry that fails any check (corrupt, truncated, written for another key: *stale*)
    is never used: the design is recomputed and the entry rewritten.
Folder
    ``$HIL_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/sdff-hil/design``, else
    ``~/.cache/sdff-hil/design``. ``HIL_CACHE_DIR=off`` disables the cache (every call
    designs afresh, as without a cache). ``hil cache info|clear`` inspects / empties it.

Within one process the designs are also kept in memory (a sweep worker designs or reads
each machine once).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import io
import json
import os
import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdff._validation import check_positive


__all__ = ["CACHE_FORMAT", "CACHE_ENV", "DiscreteMatrices", "CachedFeedback", "CampaignDesign",
           "cache_dir", "design_key", "campaign_design", "cache_entries", "clear_cache"]

#: Version of the entry layout; part of the key.
CACHE_FORMAT: int = 1

#: Environment variable naming the cache folder (``off`` disables the cache).
CACHE_ENV: str = "HIL_CACHE_DIR"

#: The source files whose code computes the design (their bytes are part of the key).
_SOURCES: tuple[str, ...] = ("sdff/feedback.py", "sdff/plants.py", "sdff/ilc.py", "hil/linear/control_design.py",
                             "hil/models/flexible_beam/beam_linear.py", "hil/linear/design_cache.py",
                             "hil/models/flexible_beam/beam_mjcf.py", "hil/models/flexible_beam/beam_feedback.py",
                             "hil/model/machine.py")
_MATS = ("A", "B", "C", "D")
_memory: dict[str, "CampaignDesign"] = {}
_memory_lock = threading.Lock()


class DiscreteMatrices(tuple):
    """The realisation ``(A, B, C, D)`` of a discrete LTI system with sampling time ``dt``.

    A 4-tuple (so :func:`hil.loop.controller.controller_matrices` takes it as it is) with
    the attributes ``A, B, C, D, dt, ninputs, noutputs``; :meth:`to_control` gives the
    python-control system (importing python-control).
    """

    dt: float

    def __new__(cls, A: Any, B: Any, C: Any, D: Any, dt: float) -> "DiscreteMatrices":
        obj = super().__new__(cls, tuple(np.asarray(M, dtype=float) for M in (A, B, C, D)))
        obj.dt = float(dt)
        return obj

    @classmethod
    def of(cls, sys: Any) -> "DiscreteMatrices":
        """The matrices of a discrete python-control ``StateSpace`` (the same arrays' values)."""
        return cls(sys.A, sys.B, sys.C, sys.D, float(sys.dt))

    A = property(lambda self: self[0], doc="State matrix.")
    B = property(lambda self: self[1], doc="Input matrix.")
    C = property(lambda self: self[2], doc="Output matrix.")
    D = property(lambda self: self[3], doc="Feedthrough matrix.")
    ninputs = property(lambda self: self[1].shape[1], doc="Number of inputs.")
    noutputs = property(lambda self: self[2].shape[0], doc="Number of outputs.")

    def to_control(self) -> Any:
        """The python-control ``StateSpace`` with these matrices and ``dt``."""
        import control

        return control.ss(*self, self.dt)


class CachedFeedback:
    """The feedback design read from the cache: ``K`` (matrices), ``Ts`` and its report.

    Stands for :class:`sdff.feedback.FeedbackDesign` where a campaign uses it: ``K`` for
    the loop, :meth:`as_dict` for the summary, :attr:`ok`.
    """

    def __init__(self, K: DiscreteMatrices, report: dict[str, Any]) -> None:
        self.K, self.Ts, self._report = K, float(report["Ts"]), report

    @property
    def ok(self) -> bool:
        """Whether the design met its requirements (the report's ``ok``)."""
        return bool(self._report["ok"])

    def as_dict(self) -> dict[str, Any]:
        """The JSON report :meth:`sdff.feedback.FeedbackDesign.as_dict` gave when it was designed."""
        return json.loads(json.dumps(self._report))


@dataclass(frozen=True)
class CampaignDesign:
    """What a campaign needs from the linear design (see the module docstring).

    Attributes
    ----------
    feedback : FeedbackDesign or CachedFeedback
        The PD + notch feedback; ``feedback.K`` drives the loop.
    K : DiscreteMatrices
        Its realisation.
    learning_model : DiscreteMatrices
        The process sensitivity :math:`S G_d` (dt = Ts) of the norm-optimal ILC.
    source : str
        ``"designed"`` (computed now with python-control), ``"disk"`` (read from the cache
        folder) or ``"memory"`` (this process had it already).
    key : str
        The cache key (64 hex digits).
    """

    feedback: Any
    K: DiscreteMatrices
    learning_model: DiscreteMatrices
    source: str
    key: str


# --------------------------------------------------------------------------- key and folder


def cache_dir() -> Path | None:
    """The cache folder (see the module docstring), or ``None`` when ``HIL_CACHE_DIR=off``."""
    env = os.environ.get(CACHE_ENV)
    if env is not None and env.strip().lower() in ("off", "0", "none", "false"):
        return None
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "sdff-hil" / "design"


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


_static_doc: dict[str, Any] = {}


def _static_key_parts() -> dict[str, Any]:
    """Versions and source hash (computed once per process)."""
    if not _static_doc:
        root = Path(__file__).resolve().parents[2]
        h = hashlib.sha256()
        for rel in _SOURCES:
            h.update(rel.encode() + b"\0" + (root / rel).read_bytes() + b"\0")
        _static_doc.update({
            "versions": {d: _version(d) for d in ("sdff-hil", "control", "numpy", "scipy")},
            "sources_sha256": h.hexdigest(),
        })
    return dict(_static_doc)


def _jsonable(obj: Any) -> Any:
    """A JSON image of a machine description (dataclasses, mappings, sequences, paths, arrays)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return f"{type(obj).__name__}:{obj}"  # e.g. a Path


def _as_machine(machine: Any) -> Any:
    """A :class:`hil.model.machine.Machine` from a Machine, or the default machine built with these builder
    parameters (None: its nominal build)."""
    from hil.model.machine import Machine, load_machine

    if isinstance(machine, Machine):
        return machine
    try:
        return load_machine(None, machine)
    except TypeError:
        raise TypeError(f"machine must be a hil.model.machine.Machine, parameters of the default machine's builder "
                        f"or None; got {type(machine).__name__}") from None


def _key_document(machine: Any, Ts: float) -> dict[str, Any]:
    files = {}
    if machine.folder is not None and Path(machine.folder).is_dir():  # machine.toml, the MJCF, a design hook
        files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(machine.folder).iterdir())
                 if p.is_file() and p.suffix in (".toml", ".xml", ".py")}
    desc = json.loads(json.dumps(_jsonable(machine), allow_nan=False))
    return {"format": CACHE_FORMAT, "what": "campaign design: PD + notch feedback and S G_d",
            "machine": desc, "machine_files": files,
            "design": {"Ts": float(Ts), "feedback": "machine_feedback(machine, Ts)",
                       "learning_model": "process_sensitivity(machine_design_model(machine, Ts), K)"},
            **_static_key_parts()}


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def design_key(machine: Any, Ts: float) -> str:
    """The cache key of the design of ``machine`` at ``Ts``.

    ``machine`` is a :class:`hil.model.machine.Machine`, or builder parameters / None for the
    beam built with them (None: the nominal beam).

    Returns
    -------
    str
        64 hex digits: SHA-256 of the key document (module docstring).
    """
    Ts = check_positive("Ts", Ts)
    return hashlib.sha256(_canonical(_key_document(_as_machine(machine), Ts))).hexdigest()


# --------------------------------------------------------------------------- entries


def _array_sha(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()


def _encode(doc: dict[str, Any], K: DiscreteMatrices, SG: DiscreteMatrices, report: dict[str, Any]) -> bytes:
    arrays = {f"K_{n}": M for n, M in zip(_MATS, K)} | {f"SG_{n}": M for n, M in zip(_MATS, SG)}
    meta = {"key": doc, "feedback": report, "K_dt": K.dt, "SG_dt": SG.dt,
            "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            "sha256": {k: _array_sha(v) for k, v in arrays.items()}}
    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(_canonical(meta), dtype=np.uint8), **arrays)
    return buf.getvalue()


class _BadEntry(ValueError):
    """A cache entry that must not be used (the message says why)."""


def _read_meta(z: Any) -> dict[str, Any]:
    if "meta" not in z.files:
        raise _BadEntry("no meta")
    meta = json.loads(z["meta"].tobytes())
    if not isinstance(meta, dict):
        raise _BadEntry("meta is not a JSON object")
    return meta


def _decode(path: Path, doc: dict[str, Any]) -> tuple[DiscreteMatrices, DiscreteMatrices, dict[str, Any]]:
    """Read and verify an entry; :class:`_BadEntry` on anything unexpected."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = _read_meta(z)
            if meta.get("key") != doc:
                raise _BadEntry("stale: it was written for another key document")
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except _BadEntry:
        raise
    except Exception as exc:  # BadZipFile, zlib.error, ValueError, EOFError, OSError, JSON errors, ...
        raise _BadEntry(f"unreadable ({type(exc).__name__}: {exc})") from None
    sums = meta.get("sha256")
    if not isinstance(sums, dict) or set(sums) != set(arrays) or len(arrays) != 8:
        raise _BadEntry("the stored arrays do not match the recorded checksums")
    for k, a in arrays.items():
        if a.dtype != np.float64 or _array_sha(a) != sums[k] or not np.isfinite(a).all():
            raise _BadEntry(f"array {k} fails its checksum or is not finite float64")
    try:
        K = DiscreteMatrices(*(arrays[f"K_{n}"] for n in _MATS), meta["K_dt"])
        SG = DiscreteMatrices(*(arrays[f"SG_{n}"] for n in _MATS), meta["SG_dt"])
        report = meta["feedback"]
        _check_shapes(K, SG, doc["design"]["Ts"], report)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise _BadEntry(f"inconsistent ({type(exc).__name__}: {exc})") from None
    return K, SG, report


def _check_shapes(K: DiscreteMatrices, SG: DiscreteMatrices, Ts: float, report: Any) -> None:
    for name, S in (("K", K), ("SG", SG)):
        n = S.A.shape[0]
        if (S.A.shape != (n, n) or S.B.shape[0] != n or S.C.shape[1] != n
                or S.D.shape != (S.C.shape[0], S.B.shape[1]) or S.dt != Ts):
            raise ValueError(f"{name} has inconsistent shapes or dt")
    if K.ninputs != SG.noutputs or K.noutputs != SG.ninputs or not isinstance(report, dict) or "ok" not in report:
        raise ValueError("K and S G_d do not fit together, or the report lacks 'ok'")


def _write_entry(path: Path, data: bytes) -> None:
    """Atomic write (temporary file in the folder, fsync, rename); failures leave no entry."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
    try:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _design_now(machine: Any, Ts: float) -> tuple[Any, DiscreteMatrices, DiscreteMatrices]:
    """What happens without a cache: python-control designs K and forms S G_d."""
    from sdff.ilc import process_sensitivity

    from hil.linear.control_design import machine_design_model, machine_feedback

    fb = machine_feedback(machine, Ts)
    SG = process_sensitivity(machine_design_model(machine, Ts), fb.K)
    return fb, DiscreteMatrices.of(fb.K), DiscreteMatrices.of(SG)


def campaign_design(machine: Any, Ts: float, *, use_cache: bool = True) -> CampaignDesign:
    """The design of ``machine`` at ``Ts``, cached.

    Parameters
    ----------
    machine : hil.model.machine.Machine, builder parameters or None
        The machine (parameters: the default machine built with them; None its nominal build).
    Ts : float
        Controller sampling time, s.
    use_cache : bool
        False: design afresh and touch no cache (memory or disk).

    Returns
    -------
    CampaignDesign
        From memory, from a verified disk entry, or designed now (then stored). A disk
        entry that fails verification is replaced by a fresh design.
    """
    Ts = check_positive("Ts", Ts)
    machine = _as_machine(machine)
    if not use_cache:
        fb, K, SG = _design_now(machine, Ts)
        return CampaignDesign(fb, K, SG, "designed", "")
    doc = _key_document(machine, Ts)
    key = hashlib.sha256(_canonical(doc)).hexdigest()
    with _memory_lock:
        hit = _memory.get(key)
    if hit is not None:
        return dataclasses.replace(hit, source="memory")
    folder = cache_dir()
    path = None if folder is None else folder / f"{key}.npz"
    design = None
    if path is not None and path.is_file():
        try:
            K, SG, report = _decode(path, doc)
            design = CampaignDesign(CachedFeedback(K, report), K, SG, "disk", key)
        except _BadEntry:
            design = None  # never used: recomputed and rewritten below
    if design is None:
        fb, K, SG = _design_now(machine, Ts)
        design = CampaignDesign(fb, K, SG, "designed", key)
        if path is not None:
            try:
                _write_entry(path, _encode(doc, K, SG, fb.as_dict()))
            except OSError:
                pass  # a read-only or full cache folder costs a design per campaign, nothing else
    with _memory_lock:
        _memory[key] = design
    return design


def cache_entries(folder: Path | None = None) -> list[dict[str, Any]]:
    """Describe every entry of the cache folder.

    Returns
    -------
    list of dict
        Per entry: ``path``, ``bytes``, ``created``, ``versions`` and ``state``: ``"ok"``
        (readable, its versions and sources are this installation's), ``"stale"``
        (readable, written by other versions or sources: never matched again) or
        ``"corrupt"`` (unreadable; it would be recomputed).
    """
    folder = cache_dir() if folder is None else Path(folder)
    if folder is None or not folder.is_dir():
        return []
    now = _static_key_parts()
    out = []
    for p in sorted(folder.glob("*.npz")):
        row: dict[str, Any] = {"path": str(p), "bytes": p.stat().st_size, "created": None, "versions": None}
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = _read_meta(z)
            key = meta["key"]
            fresh = (key.get("versions") == now["versions"] and key.get("sources_sha256") == now["sources_sha256"]
                     and key.get("format") == CACHE_FORMAT and p.stem == hashlib.sha256(_canonical(key)).hexdigest())
            row.update(created=meta.get("created"), versions=key.get("versions"), state="ok" if fresh else "stale")
        except Exception:  # noqa: BLE001 - any failure to read is a corrupt entry
            row["state"] = "corrupt"
        out.append(row)
    return out


def clear_cache(folder: Path | None = None, *, stale_only: bool = False) -> int:
    """Remove the cache entries (only the stale and corrupt ones with ``stale_only``); return how many."""
    n = 0
    for row in cache_entries(folder):
        if stale_only and row["state"] == "ok":
            continue
        Path(row["path"]).unlink(missing_ok=True)
        n += 1
    with _memory_lock:
        _memory.clear()
    return n
