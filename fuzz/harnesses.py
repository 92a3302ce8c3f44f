"""Coverage-guided fuzzing targets (atheris) for every decoder of files and packets from elsewhere.

Each target is ``TARGET(data: bytes) -> None``: it feeds ``data`` to one decoder the way the
project reads that input and returns when the decoder either accepts it or refuses it with the
decoder's documented one-line error. Any other exception (``UnicodeDecodeError``,
``RecursionError``, ``KeyError``, ``ZeroDivisionError``, a bare ``Exception``, ...) escapes:
atheris reports it as a crash and keeps the input. A refusal must also be one line.

Targets (``TARGETS``):

``machine_toml``   a machine folder's ``machine.toml`` (:func:`hil.model.machine.load_machine`)
``scenario``       a scenario TOML file (:func:`hil.campaign.scenario.load_scenario` + parse)
``sweep_spec``     a sweep SPEC file (:func:`hil.sweep.spec.load_spec`)
``run_json``       a run folder's ``summary.json`` / ``scenario.json`` / ``run.json`` / ``trials.jsonl``
                   (:class:`hil.campaign.runfolder.RunFolder` readers, ``hil compare``'s summary check)
``trial_npz``      a run folder's ``trials/trial_000.npz`` (:meth:`RunFolder.verify`)
``fmu_zip``        an FMU file (:class:`hil.fmi.port.FmiPort`: archive, extraction, description)
``model_description``  an FMU's ``modelDescription.xml`` inside a valid archive
``udp_v1``         a datagram, unauthenticated protocol, either direction (:func:`hil.net.protocol.decode`)
``udp_v2``         an authenticated datagram (sealed with the session's key, so the fuzzer reaches the
                   parsing behind the tag), HELLO and CHALLENGE, either direction

Run them with ``scripts/fuzz.py`` (``--seconds``), which keeps the crashes under
``fuzz/crashes/<target>/``; ``tests/fuzz`` replays the seed corpus and every kept crash, and runs each
target briefly.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from typing import Callable

#: Where the per-process scratch files live (a fresh folder per process).
_SCRATCH = Path(tempfile.mkdtemp(prefix="hil_fuzz_"))


def _one_line(exc: BaseException) -> None:
    text = str(exc)
    if "\n" in text.strip():
        raise AssertionError(f"a decoder's refusal must be one line; got {type(exc).__name__}: {text!r}")


def _file(name: str, data: bytes) -> Path:
    p = _SCRATCH / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return p


# ----------------------------------------------------------------------------- machine.toml


#: Exceptions of a decoder known to crash and not yet fixed, tolerated while fuzzing so that the fuzzer
#: looks further (target -> exception types); ``HIL_FUZZ_STRICT=1`` (the regression tests) tolerates
#: nothing. Empty: every crash found so far is fixed.
PENDING: dict[str, tuple[type[BaseException], ...]] = {}


def _pending(target: str) -> tuple[type[BaseException], ...]:
    return () if os.environ.get("HIL_FUZZ_STRICT") == "1" else PENDING.get(target, ())


def machine_toml(data: bytes) -> None:
    from hil.model import machine as M
    from hil.model.trust import UntrustedMachineCode, check_machine_code

    folder = _SCRATCH / "machine"
    _file("machine/machine.toml", data)
    M._CACHE.clear()  # the loader caches by folder: every input is read afresh
    try:
        check_machine_code(folder, origin="the fuzzer", trust=False)  # a hook would run code: refused first
        m = M.load_machine(folder)
        m.describe()
    except (M.MachineError, UntrustedMachineCode) as exc:
        _one_line(exc)
    except _pending("machine_toml"):
        pass


# ----------------------------------------------------------------------------- scenario


def scenario(data: bytes) -> None:
    from hil.campaign.scenario import ScenarioError, load_scenario, parse_scenario

    p = _file("scenario.toml", data)
    try:
        raw = load_scenario(p)
        _no_foreign_machine(raw)
        parse_scenario(raw)
    except ScenarioError as exc:
        _one_line(exc)


def _no_foreign_machine(raw: object) -> None:
    """Keep the fuzzer from naming a machine folder of the file system (it would load it)."""
    if isinstance(raw, dict) and isinstance(raw.get("machine"), str) and ("/" in raw["machine"] or
                                                                          raw["machine"].startswith(".")):
        raw["machine"] = "no such machine"


# ----------------------------------------------------------------------------- sweep SPEC


def sweep_spec(data: bytes) -> None:
    from hil.sweep import spec as S

    p = _file("spec/spec.toml", data)
    limit, S.MAX_POINTS = S.MAX_POINTS, 64  # each point is validated: keep one input fast (the limit
    try:                                     # itself is tested elsewhere); restored for the rest of the process
        S.load_spec(p)
    except S.SweepSpecError as exc:
        _one_line(exc)
    finally:
        S.MAX_POINTS = limit


# ----------------------------------------------------------------------------- run folder files


_RUN_FILES = ("summary.json", "scenario.json", "run.json", "trials.jsonl")


def run_json(data: bytes) -> None:
    from hil.campaign.runfolder import RunFolder, RunFolderCorrupt
    from sdff.cli.usererrors import UserError

    from hil.cli.checks import read_run_summary

    if not data:
        return
    name = _RUN_FILES[data[0] % len(_RUN_FILES)]
    folder = _SCRATCH / "run"
    if folder.exists():
        for f in folder.iterdir():
            if f.is_file():
                f.unlink()
    _file(f"run/{name}", data[1:])
    rf = RunFolder(folder)
    try:
        if name == "summary.json":
            _compare_table(read_run_summary(folder), folder)
        elif name == "scenario.json":
            rf.read_scenario()
        elif name == "run.json":
            rf.read_manifest()
        else:
            rf.read_records()
    except (RunFolderCorrupt, UserError) as exc:
        _one_line(exc)


def _compare_table(rec, folder: Path) -> None:
    """What ``hil compare`` does with a checked run record before its figures: rows, labels, the table's cells."""
    from hil.campaign.figures import compare_labels
    from hil.cli.main import _fmt

    sc = rec.scenario
    last = rec.last_completed()
    row = {"run_dir": str(folder), "structure": sc.get("structure"), "differentiator": sc.get("differentiator"),
           "quantization": (sc.get("sensor") or {}).get("quantization"), "scenario": sc}
    compare_labels([row, {**row, "run_dir": str(folder) + "2"}])
    f"{len(rec.trials):6d} {rec.status:>11}"
    for view in ("rms_ek", "rms_et", "rms_et_true"):
        for v in (last.rms(view) if last else ()):
            _fmt(v)


def trial_npz(data: bytes) -> None:
    from hil.campaign.runfolder import RunFolder, RunFolderCorrupt

    folder = _SCRATCH / "trialrun"
    _file("trialrun/trials/trial_000.npz", data)
    rf = RunFolder(folder)
    try:
        rf.read_trial(0)
    except RunFolderCorrupt as exc:
        _one_line(exc)


# ----------------------------------------------------------------------------- FMU


def fmu_zip(data: bytes) -> None:
    from hil.fmi.port import FmiError, FmiPort
    from hil.model.trust import set_trust_machine_code

    set_trust_machine_code(False)
    p = _file("fmu/x.fmu", data)
    try:
        FmiPort(p).close()
    except FmiError as exc:
        _one_line(exc)


_MD_ZIP: dict[str, bytes] = {}


def model_description(data: bytes) -> None:
    import zipfile

    from hil.fmi.port import FmiError, FmiPort

    p = _SCRATCH / "md" / "x.fmu"
    p.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("modelDescription.xml", data)
    try:
        FmiPort(p).close()
    except FmiError as exc:
        _one_line(exc)


# ----------------------------------------------------------------------------- UDP


def udp_v1(data: bytes) -> None:
    from hil.net import protocol as P

    try:
        pkt = P.decode(data)
    except P.ProtocolError as exc:
        _one_line(exc)
        return
    if isinstance(pkt, P.SensorBlock):
        pkt.arrays()
        pkt.packets  # noqa: B018 - a property that unpacks every row


_KEYS = (b"k" * 32, b"s" * 32)


def udp_v2(data: bytes) -> None:
    from hil.net import protocol as P
    from hil.net.session import Channel

    if not data:
        return
    mode, body = data[0] % 4, data[1:]
    try:
        if mode == 0:  # a packet from the peer holding the key: sealed, then decoded by the receiver
            tx, rx = Channel(7, _KEYS[0], _KEYS[1]), Channel(7, _KEYS[1], _KEYS[0])
            pkt = P.decode(P.seal(body, tx), rx) if len(body) >= 6 else P.decode(body, rx)
            if isinstance(pkt, P.SensorBlock):
                pkt.arrays()
                pkt.packets  # noqa: B018
        elif mode == 1:  # raw bytes against a session (forgery, truncation, replay of nothing)
            P.decode(body, Channel(7, _KEYS[1], _KEYS[0]))
        elif mode == 2:
            P.decode_hello(body)
            P.sealed_sid(body)
        else:
            P.decode_challenge(body, _KEYS[0])
    except P.ProtocolError as exc:
        _one_line(exc)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "machine_toml": machine_toml, "scenario": scenario, "sweep_spec": sweep_spec, "run_json": run_json,
    "trial_npz": trial_npz, "fmu_zip": fmu_zip, "model_description": model_description,
    "udp_v1": udp_v1, "udp_v2": udp_v2,
}

#: Modules whose coverage guides each target (instrumented by atheris; the rest runs uninstrumented).
INSTRUMENT: dict[str, tuple[str, ...]] = {
    "machine_toml": ("hil.model", "tomllib"),
    "scenario": ("hil.campaign.scenario", "tomllib"),
    "sweep_spec": ("hil.sweep.spec", "hil.campaign.scenario", "tomllib"),
    "run_json": ("hil.campaign.runfolder", "hil.campaign.safefs", "hil.cli.checks", "json"),
    "trial_npz": ("hil.campaign.runfolder", "zipfile", "numpy.lib.format", "numpy.lib._npyio_impl",
                  "numpy.lib.npyio"),
    "fmu_zip": ("hil.fmi", "zipfile"),
    "model_description": ("hil.fmi", "fmpy.model_description"),
    "udp_v1": ("hil.net.protocol",),
    "udp_v2": ("hil.net.protocol", "hil.net.session"),
}


def main() -> None:
    """``python fuzz/harnesses.py TARGET [libFuzzer flags] [CORPUS_DIR ...]``: fuzz one target."""
    import atheris

    target = sys.argv[1]
    if target not in TARGETS:
        raise SystemExit(f"target must be one of {sorted(TARGETS)}; got {target!r}")
    import importlib

    with atheris.instrument_imports(include=list(INSTRUMENT[target])):
        for mod in INSTRUMENT[target]:
            importlib.import_module(mod)
    atheris.Setup([sys.argv[0], *sys.argv[2:]], TARGETS[target])
    atheris.Fuzz()


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    main()
