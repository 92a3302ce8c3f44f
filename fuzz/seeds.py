"""The seed corpus of the fuzzers (``scripts/fuzz.py --make-seeds`` writes ``fuzz/corpus/TARGET/``).

Seeds are small valid (and a few nearly valid) inputs, taken from the project's own files and
encoders, so that the fuzzers start from inputs that reach deep into each decoder.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="stage" guid="{00000000-0000-0000-0000-000000000001}"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="stage" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment stepSize="0.0009765625"/>
  <ModelVariables>
    <ScalarVariable name="F" valueReference="0" causality="input" variability="continuous"><Real start="0"/>
    </ScalarVariable>
    <ScalarVariable name="enc" valueReference="1" causality="output" variability="continuous"><Real/>
    </ScalarVariable>
    <ScalarVariable name="trial" valueReference="2" causality="parameter" variability="fixed"><Integer start="0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def _zip(entries: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, d in entries.items():
            zf.writestr(n, d)
    return buf.getvalue()


def _machine_seeds() -> dict[str, bytes]:
    out = {p.parent.name: p.read_bytes() for p in sorted((ROOT / "hil" / "models").glob("*/machine.toml"))}
    out["one_axis_stage"] = (ROOT / "tests" / "machines" / "one_axis_stage" / "machine.toml").read_bytes()
    return out


def _scenario_seeds() -> dict[str, bytes]:
    return {
        "defaults": b"trials = 3\nstructure = \"full\"\ndifferentiator = \"multirate\"\n",
        "tables": b"seed = 1\n[sensor]\nnoise = 1e-7\nquantization = 1e-6\n[weights]\nW_e = 1.0\n"
                  b"[reference]\ndistance = 0.001\n[plant]\ncoil_mass = [0.01, 0.01, 0.01]\n",
        "machine": b"machine = \"two_mass\"\ntrials = 2\nprofile = \"experiment\"\n",
    }


def _spec_seeds() -> dict[str, bytes]:
    return {
        "grid": b"[sweep]\nname = \"g\"\nseed = 1\n[base]\ntrials = 2\n[grid]\nseed = [0, 1]\n"
                b"sensor.noise = {linspace = [0.0, 1e-7, 3]}\n",
        "random": b"[sweep]\nname = \"r\"\nsamples = 3\n[base]\ntrials = 1\n[random]\n"
                  b"sensor.noise = {dist = \"uniform\", low = 0.0, high = 1e-7}\n"
                  b"seed = {dist = \"integers\", low = 0, high = 9}\n",
        "machines": b"[sweep]\nname = \"m\"\n[grid]\nmachine = [\"flexible_beam\", \"two_mass\"]\n"
                    b"structure = [\"full\", \"diagonal\"]\n",
    }


def _run_seeds() -> dict[str, dict[str, bytes]]:
    from hil.campaign.learn import run_campaign
    from hil.campaign.scenario import resolve_scenario

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        run_campaign(resolve_scenario(None, {"trials": 1}), run, figures=False)
        files = {n: (run / n).read_bytes() for n in ("summary.json", "scenario.json", "run.json", "trials.jsonl")}
    from harnesses import _RUN_FILES

    jsons = {n.replace(".", "_"): bytes([_RUN_FILES.index(n)]) + d for n, d in files.items()}
    return {"run_json": jsons, "trial_npz": _small_npz()}  # a real trial file is 270 kB: too big a seed


def _small_npz() -> dict[str, bytes]:
    import numpy as np

    buf = io.BytesIO()
    np.savez(buf, trial=np.int64(0), theta=np.zeros(3), theta_next=np.ones(3), aborted=np.bool_(False),
             abort_reason=np.str_(""), e=np.zeros((4, 2)), e_fine=np.zeros((32, 2)), t=np.arange(4) / 128,
             t_fine=np.arange(32) / 1024)
    return {"small": buf.getvalue()}


def _fmu_seeds() -> dict[str, dict[str, bytes]]:
    md = MODEL_DESCRIPTION.encode()
    stage = ROOT / "tests" / "machines" / "one_axis_stage"
    machine = {f"resources/hil_machine/{p.name}": p.read_bytes() for p in sorted(stage.iterdir()) if p.is_file()}
    return {
        "fmu_zip": {"description_only": _zip({"modelDescription.xml": md}),
                    "with_machine": _zip({"modelDescription.xml": md, **machine}),
                    "with_binary_dir": _zip({"modelDescription.xml": md, "binaries/linux64/stage.so": b"\x7fELF",
                                             "documentation/index.html": b"<html/>"})},
        "model_description": {"stage": md},
    }


def _udp_seeds() -> dict[str, dict[str, bytes]]:
    from hil.net import protocol as P

    v1 = {"sensor": P.pack_sensor(0, 1, 2, 3, 0.25, [0.0] * 5, [0.0] * 3),
          "command": P.pack_command(1, 3, [0.1, 0.2, 0.3]), "hold": P.pack_hold(1, 3, 8, [0.1, 0.2, 0.3]),
          "reset": P.pack_reset(2, 5), "release": P.pack_release(1, 5), "stats_request": P.pack_stats_request(4),
          "stats_reply": P.pack_stats_reply(0, 1, 4, {"trials": 2, "ticks": 10}),
          "block": P.pack_sensor_block(1, 2, 3, [(0, 0.0, [0.0] * 5, [0.0] * 3), (0, 0.001, [1e-6] * 5, [0.1] * 3)]),
          "busy": P.pack_busy(9, 1.5, 0.5)}
    v2 = {f"sealed_{k}": b"\x00" + v for k, v in v1.items()}
    v2["hello"] = b"\x02" + P.pack_hello(b"n" * 16)
    v2["challenge"] = b"\x03" + P.pack_challenge(7, b"n" * 16, b"m" * 16, "127.0.0.1:5555", b"k" * 32)
    return {"udp_v1": v1, "udp_v2": v2}


def write_all(corpus: Path) -> None:
    """Write every target's seeds into ``corpus/TARGET/NAME`` (replacing the folder's files)."""
    groups = {"machine_toml": _machine_seeds(), "scenario": _scenario_seeds(), "sweep_spec": _spec_seeds(),
              **_run_seeds(), **_fmu_seeds(), **_udp_seeds()}
    for target, seeds in groups.items():
        d = corpus / target
        d.mkdir(parents=True, exist_ok=True)
        for old in d.iterdir():
            old.unlink()
        for name, data in seeds.items():
            (d / name).write_bytes(data)
    (corpus / "README.md").write_text(json.dumps({t: sorted(s) for t, s in groups.items()}, indent=1) + "\n")
