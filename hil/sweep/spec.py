"""Sweep specifications: parse and validate a SPEC, expand it into points (campaign scenarios).

A SPEC is TOML with four tables (format: :mod:`hil.sweep`)::

    [sweep]    name, seed (of the random draws), samples (draws per grid variant), scenario (a base file)
    [base]     a scenario (any ``hil campaign --scenario`` key); the defaults fill the rest
    [grid]     KEY = [values] (or {range | linspace | logspace}): the full factorial of the listed keys
    [random]   KEY = {dist = ..., ...}: each draw takes every key from its distribution

KEY is a scenario key, dotted for a key of a table (``sensor.noise``, ``plant.coil_mass``);
TOML's dotted keys make ``[grid] sensor.noise = [0, 1e-7]`` work unquoted. Points are
numbered variant-major: point ``p = g * samples + s`` is grid variant ``g`` with draw
``s``; draw ``s`` is the same for every variant (common random numbers: variants are
compared on the same plants and noise seeds). Every random key has its own stream,
``numpy.random.default_rng([seed, crc32(KEY)])``, consumed draw by draw, so adding a key
leaves the draws of the others unchanged and raising ``samples`` keeps the first draws.

Every error is a one-line :class:`SweepSpecError` naming the SPEC key, the expectation
and the value; every point's scenario is validated (:func:`hil.campaign.scenario.validate_scenario`)
before anything runs.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import stat
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from hil.campaign.runfolder import scenario_hash
from hil.campaign.scenario import ScenarioError, load_scenario, merge_overrides, validate_scenario

__all__ = ["SweepSpecError", "SweepSpec", "Point", "DISTRIBUTIONS", "MAX_POINTS", "MAX_SPEC_BYTES", "load_spec", "parse_spec"]

#: Distributions of ``[random]`` keys and their parameters (required, optional).
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ("size",)),
    "normal": (("mean", "std"), ("low", "high", "size")),
    "lognormal": (("median", "sigma"), ("low", "high", "size")),
    "integers": (("low", "high"), ("size",)),
    "choice": (("values",), ()),
}

_GRID_FORMS = ("range", "linspace", "logspace")
_SECTIONS = {"sweep", "base", "grid", "random"}
_SWEEP_KEYS = {"name", "seed", "samples", "scenario"}
_MAX_REJECTIONS = 10_000
#: Most points a sweep may have (grid combinations x samples), checked before any point is made:
#: at about 2 s of computing and 200 kB of run folder per 10-trial campaign, 100000 points are
#: days of work and 20 GB; split a larger study into several sweeps.
MAX_POINTS = 100_000


class SweepSpecError(ValueError):
    """A SPEC key is unknown, malformed or gives an invalid scenario (one line, naming the key)."""


@dataclass(frozen=True)
class Point:
    """One point of a sweep: a campaign.

    Attributes
    ----------
    index : int
        Point number ``variant * samples + sample``.
    variant : int
        Index of the grid combination.
    sample : int
        Index of the random draw.
    params : dict
        The varied values, by dotted key (grid keys first, then random keys).
    scenario : dict
        The resolved campaign scenario.
    """

    index: int
    variant: int
    sample: int
    params: dict[str, Any]
    scenario: dict[str, Any]


def _flatten(section: str, table: dict[str, Any], is_leaf) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if is_leaf(node) or not isinstance(node, dict):
            out[prefix] = node
            return
        if not node:
            raise SweepSpecError(f"{section}.{prefix} must hold values to vary; got an empty table")
        for k, v in node.items():
            walk(f"{prefix}.{k}" if prefix else k, v)

    for k, v in table.items():
        walk(k, v)
    return out


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SweepSpecError(f"{where} must be a finite number; got {where}={v!r}")
    return float(v)


def _grid_values(key: str, v: Any) -> list[Any]:
    where = f"grid.{key}"
    if isinstance(v, list):
        if not v:
            raise SweepSpecError(f"{where} must list at least one value; got {where}=[]")
        return list(v)
    if isinstance(v, dict) and len(v) == 1 and next(iter(v)) in _GRID_FORMS:
        form, args = next(iter(v.items()))
        if form == "range":
            if (not isinstance(args, list) or not 2 <= len(args) <= 3
                    or any(isinstance(a, bool) or not isinstance(a, int) for a in args)):
                raise SweepSpecError(f"{where}.range must be [start, stop] or [start, stop, step] integers "
                                     f"(stop excluded); got {where}.range={args!r}")
            if len(range(*args)) > MAX_POINTS:
                raise SweepSpecError(f"{where}.range must give at most {MAX_POINTS} values (MAX_POINTS); got "
                                     f"{len(range(*args))} from {where}.range={args!r}")
            vals = list(range(*args))
            if not vals:
                raise SweepSpecError(f"{where}.range must give at least one value; got {where}.range={args!r}")
            return vals
        if (not isinstance(args, list) or len(args) != 3 or isinstance(args[2], bool)
                or not isinstance(args[2], int) or args[2] < 1):
            raise SweepSpecError(f"{where}.{form} must be [first, last, n] with an integer n >= 1; "
                                 f"got {where}.{form}={args!r}")
        if args[2] > MAX_POINTS:
            raise SweepSpecError(f"{where}.{form} must give at most {MAX_POINTS} values (MAX_POINTS); got n={args[2]}")
        a, b = _number(f"{where}.{form}[0]", args[0]), _number(f"{where}.{form}[1]", args[1])
        if form == "logspace":
            if a <= 0 or b <= 0:
                raise SweepSpecError(f"{where}.logspace must have first, last > 0; got {where}.logspace={args!r}")
            return [float(x) for x in np.geomspace(a, b, args[2])]
        return [float(x) for x in np.linspace(a, b, args[2])]
    raise SweepSpecError(f"{where} must be a list of values or a table with one of {list(_GRID_FORMS)}; "
                         f"got {where}={v!r}")


def _dist_table(where: str, v: Any) -> tuple[str, dict[str, Any]]:
    """The ``dist`` of a ``[random]`` table and its arguments, their names checked."""
    if not isinstance(v, dict) or "dist" not in v:
        raise SweepSpecError(f"{where} must be a table with dist = one of {list(DISTRIBUTIONS)}; "
                             f"got {where}={v!r}")
    dist = v["dist"]
    if dist not in DISTRIBUTIONS:
        raise SweepSpecError(f"{where}.dist must be one of {list(DISTRIBUTIONS)}; got {where}.dist={dist!r}")
    required, optional = DISTRIBUTIONS[dist]
    args = {k: x for k, x in v.items() if k != "dist"}
    for k in args:
        if k not in required + optional:
            raise SweepSpecError(f"unknown key {where}.{k} for dist = {dist!r}; expected "
                                 f"{list(required + optional)}")
    for k in required:
        if k not in args:
            raise SweepSpecError(f"{where} with dist = {dist!r} needs {where}.{k}; got only {sorted(args)}")
    return dist, args


def _swept_machines(base: Mapping[str, Any], grid: Mapping[str, Any], random: Mapping[str, Any]) -> list[Any]:
    """The machines a sweep's points can run on: the base's, every ``grid.machine`` and ``random.machine`` value."""
    out = [base.get("machine")] if "machine" not in grid and "machine" not in random else []
    out += list(grid.get("machine", []))
    if isinstance(random.get("machine"), dict):
        out += list(random["machine"].get("values", []) or [])
    return list(dict.fromkeys(m if m is None or isinstance(m, str) else str(m) for m in out))


def plant_lengths(base: Mapping[str, Any], grid: Mapping[str, Any], random: Mapping[str, Any]
                  ) -> dict[str, dict[str, int]]:
    """Per vector key of the swept machines (:func:`_swept_machines`), ``{machine: length}`` (0: a scalar): every
    ``plant.*`` key of a machine's ``[parameters]`` table, ``effects.kf_gain`` (one factor per actuator) and
    ``effects.coupling_masses`` (one mass per place of its ``[realism]`` coupling_x); a machine without the
    key is left out."""
    from hil.campaign.scenario import plant_ranges
    from hil.model.machine import MachineError, load_machine

    out: dict[str, dict[str, int]] = {}
    for m in _swept_machines(base, grid, random):
        name = str(m or "the default machine")
        try:
            ranges, mach = plant_ranges(m), load_machine(m)
        except (MachineError, TypeError, ValueError):  # the point's validation names a machine it cannot load
            continue
        for k, (_, _, n) in ranges.items():
            out.setdefault(f"plant.{k}", {})[name] = int(n)
        out.setdefault("effects.kf_gain", {})[name] = mach.n_actuators
        where = mach.realism.get("coupling_x")
        if isinstance(where, list) and where:
            out.setdefault("effects.coupling_masses", {})[name] = len(where)
    return out


def _dist_size(key: str, where: str, args: dict[str, Any],
               plant: Mapping[str, Mapping[str, int]] | None = None) -> int | None:
    """Pop ``size``: given, else the length of list arguments, else a vector plant key's length on the swept
    machines (``plant``: :func:`plant_lengths`; refused if they differ) (None: scalar)."""
    size = args.pop("size", None)
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise SweepSpecError(f"{where}.size must be an integer >= 1; got {where}.size={size!r}")
    lengths = {len(x) for x in args.values() if isinstance(x, list)}
    if size is None and lengths:
        size = lengths.pop() if len(lengths) == 1 else -1
    per = (plant or {}).get(key, {})
    if size is None and any(per.values()):
        if len(set(per.values())) > 1:
            raise SweepSpecError(f"{where}: the length of {key} differs between the swept machines "
                                 f"({', '.join(f'{m}: {n or 1}' for m, n in per.items())}); give {where}.size")
        size = next(iter(per.values()))
    for k, x in args.items():
        for i, e in enumerate(x if isinstance(x, list) else [x]):
            _number(f"{where}.{k}" + (f"[{i}]" if isinstance(x, list) else ""), e)
        if isinstance(x, list) and len(x) != size:
            raise SweepSpecError(f"{where}.{k} must be a number or a list of {size}; got {where}.{k}={x!r}")
    return size


def _check_dist_values(where: str, dist: str, args: dict[str, Any]) -> None:
    """Integer bounds of ``integers``, positive spreads and medians, low <= high."""
    arr = {k: np.asarray(x, dtype=float) for k, x in args.items()}
    if dist == "integers" and not all(float(a).is_integer() for k in ("low", "high") for a in np.ravel(arr[k])):
        raise SweepSpecError(f"{where}.low and .high must be integers; got low={args['low']!r}, high={args['high']!r}")
    for k in ("std", "sigma"):
        if k in arr and np.any(arr[k] <= 0):
            raise SweepSpecError(f"{where}.{k} must be > 0; got {where}.{k}={args[k]!r}")
    if dist == "lognormal" and np.any(arr["median"] <= 0):
        raise SweepSpecError(f"{where}.median must be > 0; got {where}.median={args['median']!r}")
    if "low" in arr and "high" in arr and np.any(arr["low"] > arr["high"]):
        raise SweepSpecError(f"{where}.low must be <= {where}.high; got low={args['low']!r}, high={args['high']!r}")


@dataclass(frozen=True)
class _Distribution:
    key: str
    dist: str
    args: dict[str, Any]
    size: int | None  # None: a scalar

    @classmethod
    def parse(cls, key: str, v: Any, lengths: Mapping[str, Mapping[str, int]] | None = None) -> "_Distribution":
        """``lengths``: the vector lengths of the swept machines' ``[plant]`` keys (:func:`plant_lengths`)."""
        where = f"random.{key}"
        dist, args = _dist_table(where, v)
        if dist == "choice":
            if not isinstance(args["values"], list) or not args["values"]:
                raise SweepSpecError(f"{where}.values must be a non-empty list; got {where}.values={args['values']!r}")
            return cls(key, dist, args, None)
        size = _dist_size(key, where, args, lengths)
        _check_dist_values(where, dist, args)
        return cls(key, dist, args, size)

    def draw(self, rng: np.random.Generator) -> Any:
        """One value (scalar or list) from the distribution; bounds by rejection."""
        if self.dist == "choice":
            return copy.deepcopy(self.args["values"][int(rng.integers(len(self.args["values"])))])
        shape = () if self.size is None else (self.size,)
        a = {k: np.asarray(v, dtype=float) for k, v in self.args.items()}
        for _ in range(_MAX_REJECTIONS):
            if self.dist == "uniform":
                x = rng.uniform(a["low"], a["high"], size=shape)
            elif self.dist == "integers":
                x = rng.integers(a["low"].astype(np.int64), a["high"].astype(np.int64), size=shape, endpoint=True)
            elif self.dist == "normal":
                x = rng.normal(a["mean"], a["std"], size=shape)
            else:  # lognormal
                x = a["median"] * np.exp(rng.normal(0.0, a["sigma"], size=shape))
            if (("low" not in a or np.all(x >= a["low"])) and ("high" not in a or np.all(x <= a["high"]))):
                cast = int if self.dist == "integers" else float
                return cast(x) if self.size is None else [cast(e) for e in x]
        raise SweepSpecError(f"random.{self.key}: the bounds rejected {_MAX_REJECTIONS} draws in a row; "
                             f"widen low/high or move the distribution inside them (got {self.args!r})")


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification (see the module docstring).

    Attributes
    ----------
    name : str
        Label of the sweep folder.
    seed : int
        Seed of the random draws.
    samples : int
        Random draws per grid variant.
    base : dict
        The base scenario (as given, unresolved; merged with the defaults per point).
    grid : dict
        Dotted key -> list of values.
    random : dict
        Dotted key -> distribution table (as given).
    """

    name: str
    seed: int
    samples: int
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    random: dict[str, dict[str, Any]]

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied keys: grid keys, then random keys."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def n_variants(self) -> int:
        """Number of grid combinations."""
        return math.prod(len(v) for v in self.grid.values())

    def __len__(self) -> int:
        return self.n_variants * self.samples

    def as_dict(self) -> dict[str, Any]:
        """The normalised SPEC (JSON-friendly): what the sweep folder records and hashes."""
        return {"sweep": {"name": self.name, "seed": self.seed, "samples": self.samples}, "base": self.base,
                "grid": self.grid, "random": self.random}

    def digest(self) -> str:
        """SHA-256 of :meth:`as_dict` (a resumed sweep must have the same)."""
        return scenario_hash(self.as_dict())

    def variant_label(self, variant: int) -> str:
        """``key=value, ...`` of the grid values of a variant (``"base"`` without a grid)."""
        if not self.grid:
            return "base"
        combo = list(itertools.product(*self.grid.values()))[variant]
        from hil.campaign.records import format_value

        return ", ".join(f"{k.split('.')[-1]}={format_value(v) if isinstance(v, float) else json.dumps(v)}"
                         for k, v in zip(self.grid, combo))

    def points(self) -> list[Point]:
        """Every point, validated (raises :class:`SweepSpecError` naming the key and value)."""
        lengths = plant_lengths(self.base, self.grid, self.random) if any(
            k.startswith(("plant.", "effects.")) for k in self.random) else {}
        dists = [_Distribution.parse(k, v, lengths) for k, v in self.random.items()]
        rngs = [np.random.default_rng([self.seed, zlib.crc32(d.key.encode())]) for d in dists]
        draws = [{d.key: d.draw(rng) for d, rng in zip(dists, rngs)} for _ in range(self.samples)]
        out = []
        for g, combo in enumerate(itertools.product(*self.grid.values())):
            gvals = dict(zip(self.grid, combo))
            for s, dvals in enumerate(draws):
                params = {**gvals, **dvals}
                try:  # the path of the command line's flags: dotted keys over the base, checked once
                    resolved = validate_scenario(merge_overrides(self.base, params))
                except ScenarioError as exc:
                    src = ", ".join(f"{'grid' if k in self.grid else 'random'}.{k}={v!r}" for k, v in params.items())
                    raise SweepSpecError(f"point {g * self.samples + s} ({src or 'base'}) is not a valid "
                                         f"scenario: {exc}") from None
                out.append(Point(index=g * self.samples + s, variant=g, sample=s, params=params, scenario=resolved))
        return out

    def iter_columns(self, points: list[Point]) -> Iterator[tuple[str, str, int | None]]:
        """Table columns of the varied keys: ``(column, key, element index or None)``.

        A key whose values are all numbers or strings is one column; one whose values are
        lists of one length n (or numbers, broadcast) gives n columns ``KEY[i]``; anything
        else is one column holding JSON.
        """
        for key in self.varied:
            vals = [p.params[key] for p in points]
            lens = {len(v) for v in vals if isinstance(v, list)}
            if len(lens) == 1 and all(_is_num(v) or (isinstance(v, list) and all(map(_is_num, v))) for v in vals):
                n = lens.pop()
                for i in range(n):
                    yield f"{key}[{i}]", key, i
            else:
                yield key, key, None


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _sweep_table(sw: dict[str, Any]) -> tuple[str, int, int]:
    """``name``, ``seed`` and ``samples`` of the ``[sweep]`` table, checked."""
    for k in sw:
        if k not in _SWEEP_KEYS:
            raise SweepSpecError(f"unknown SPEC key sweep.{k}; expected some of {sorted(_SWEEP_KEYS)}")
    name = sw.get("name", "sweep")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\\0") or name in (".", ".."):
        raise SweepSpecError(f"sweep.name must be a non-empty file-name-safe string; got sweep.name={name!r}")
    seed = sw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise SweepSpecError(f"sweep.seed must be an integer >= 0; got sweep.seed={seed!r}")
    samples = sw.get("samples", 1)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= 1_000_000:
        raise SweepSpecError(f"sweep.samples must be an integer in [1, 1000000]; got sweep.samples={samples!r}")
    return name, seed, samples


def _base_scenario(sw: dict[str, Any], table: dict[str, Any], base_dir: str | Path) -> dict[str, Any]:
    """The base scenario: ``sweep.scenario`` (a file) overridden key by key by ``[base]``, validated."""
    base: dict[str, Any] = {}
    if "scenario" in sw:
        f = sw["scenario"]
        if not isinstance(f, str):
            raise SweepSpecError(f"sweep.scenario must be a path to a scenario TOML file; got sweep.scenario={f!r}")
        try:
            base = load_scenario(Path(base_dir) / f)
        except ScenarioError as exc:
            raise SweepSpecError(f"sweep.scenario: {exc}") from None
    for k, v in table.items():  # the [base] table overrides the file, key by key
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
    _check_machine_code(base.get("machine"), "base.machine")
    _check_controller_code(base.get("controller"), "base.controller")
    try:
        validate_scenario(base)
    except ScenarioError as exc:
        raise SweepSpecError(f"base: {exc}") from None
    return base


def _check_controller_code(spec: Any, where: str) -> None:
    """A controller hook named by a SPEC runs only with ``--trust-machine-code`` (a .npz always loads)."""
    from hil.loop.controller import check_controller_code
    from hil.model.trust import UntrustedMachineCode

    try:
        check_controller_code(spec, origin=f"the SPEC's {where}")
    except UntrustedMachineCode as exc:
        raise SweepSpecError(str(exc)) from None


def _check_machine_code(machine: Any, where: str) -> None:
    """A machine folder named by a SPEC runs its Python only with ``--trust-machine-code`` (:mod:`hil.model.trust`)."""
    from hil.model.trust import UntrustedMachineCode, check_machine_code

    try:
        check_machine_code(machine, origin=f"the SPEC's {where}")
    except UntrustedMachineCode as exc:
        raise SweepSpecError(str(exc)) from None


def parse_spec(raw: dict[str, Any], *, base_dir: str | Path = ".") -> SweepSpec:
    """Validate a SPEC read from TOML (see the module docstring) and return it.

    Parameters
    ----------
    raw : dict
        The SPEC tables.
    base_dir : path
        Folder against which ``sweep.scenario`` (a base scenario file) is resolved.

    Returns
    -------
    SweepSpec
        Its :meth:`SweepSpec.points` are validated too.
    """
    for k in raw:
        if k not in _SECTIONS:
            raise SweepSpecError(f"unknown SPEC table {k!r}; expected some of {sorted(_SECTIONS)}")
        if not isinstance(raw[k], dict):
            raise SweepSpecError(f"{k} must be a table; got {k}={raw[k]!r}")
    sw = raw.get("sweep", {})
    name, seed, samples = _sweep_table(sw)
    base = _base_scenario(sw, raw.get("base", {}), base_dir)
    grid = {k: _grid_values(k, v) for k, v in
            _flatten("grid", raw.get("grid", {}),
                     lambda n: isinstance(n, list) or (isinstance(n, dict) and len(n) == 1
                                                       and next(iter(n)) in _GRID_FORMS)).items()}
    random = _flatten("random", raw.get("random", {}), lambda n: isinstance(n, dict) and "dist" in n)
    for v in grid.get("machine", []):  # before any machine is loaded (the sizes of its [plant] keys)
        _check_machine_code(v, "grid.machine")
    for v in grid.get("controller", []):
        _check_controller_code(v, "grid.controller")
    if isinstance(random.get("machine"), dict):
        for v in random["machine"].get("values", []) or []:
            _check_machine_code(v, "random.machine")
    lengths = plant_lengths(base, grid, random) if any(k.startswith(("plant.", "effects.")) for k in random) else {}
    for k, v in random.items():
        _Distribution.parse(k, v, lengths)
        if k in grid:
            raise SweepSpecError(f"{k} must be varied in [grid] or in [random], not both")
    if samples > 1 and not random:
        raise SweepSpecError(f"sweep.samples > 1 needs [random] keys (the draws would be identical); "
                             f"got sweep.samples={samples} and no [random] table")
    spec = SweepSpec(name=name, seed=seed, samples=samples, base=base, grid=grid, random=random)
    if len(spec) > MAX_POINTS:  # counted, not made
        sizes = " x ".join(f"{len(v)} ({k})" for k, v in grid.items()) or "1"
        raise SweepSpecError(f"a sweep must have at most {MAX_POINTS} points (MAX_POINTS); got {len(spec)} = "
                             f"{sizes} grid variants x {samples} samples: split it into several sweeps")
    spec.points()  # validates every point's scenario
    return spec


#: Largest SPEC file read (checked before reading): a SPEC is a few hundred bytes.
MAX_SPEC_BYTES = 1 << 20


def _read_spec_text(p: Path) -> str:
    """The SPEC file's text: a regular UTF-8 file of at most :data:`MAX_SPEC_BYTES` (one-line errors)."""
    what = f"SPEC file {str(p)!r}"
    try:
        fd = os.open(p, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)  # a FIFO must not block the open
    except FileNotFoundError:
        raise SweepSpecError(f"SPEC file must exist; got {str(p)!r} (no such file)") from None
    except OSError as exc:
        raise SweepSpecError(f"{what} must be readable; got {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a FIFO, device or socket)"
            raise SweepSpecError(f"SPEC file must be a regular file; got {str(p)!r}, which is {kind}")
        if st.st_size > MAX_SPEC_BYTES:
            raise SweepSpecError(f"{what} must be at most {MAX_SPEC_BYTES} bytes (1 MiB; a SPEC is a few hundred); "
                                 f"got {st.st_size} bytes")
        os.set_blocking(fd, True)
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(MAX_SPEC_BYTES + 1)
    except OSError as exc:
        raise SweepSpecError(f"{what} must be readable; got {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_SPEC_BYTES:
        raise SweepSpecError(f"{what} must be at most {MAX_SPEC_BYTES} bytes (1 MiB); it grew while read")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise SweepSpecError(f"{what} must be UTF-8 text; got byte 0x{data[exc.start]:02x} at offset {exc.start} "
                             f"(line {line})") from None


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a SPEC TOML file (``sweep.scenario`` is relative to its folder).

    Raises
    ------
    SweepSpecError
        One line naming the file or the key: missing, not a regular file, larger than
        :data:`MAX_SPEC_BYTES`, not UTF-8, not TOML, nested too deeply, or an invalid SPEC.
    """
    p = Path(path)
    text = _read_spec_text(p)
    deep = (f"SPEC file {str(p)!r} must be a flat TOML SPEC (keys at most a few tables deep); its arrays, "
            "tables or inline tables are nested too deeply to read")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(f"SPEC file {str(p)!r} is not valid TOML: {exc}") from None
    except RecursionError:
        raise SweepSpecError(deep) from None
    if isinstance(raw.get("sweep", {}), dict) and "name" not in raw.get("sweep", {}):
        raw.setdefault("sweep", {})["name"] = p.stem  # the folder label defaults to the file's name
    try:
        return parse_spec(raw, base_dir=p.parent)
    except RecursionError:
        raise SweepSpecError(deep) from None
    except SweepSpecError as exc:  # the key is named; the file too
        raise SweepSpecError(f"SPEC file {str(p)!r}: {exc}") from None
