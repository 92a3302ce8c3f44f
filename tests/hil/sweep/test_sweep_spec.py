"""Sweep SPECs, the [plant] scenario table, the results table and the worker's set-up cache (no cluster)."""

import csv
import io

import numpy as np
import pytest

from hil.models.flexible_beam.beam_mjcf import BeamParameters
from hil.campaign.setup import build
from hil.campaign.scenario import ScenarioError, resolve_scenario, validate_scenario
from hil.sweep import SweepSpecError, load_spec, parse_spec
from hil.sweep.progress import SweepProgress, format_duration
from hil.sweep.table import ResultsTable, format_cell, table_columns

SPEC = {
    "sweep": {"name": "t", "seed": 5, "samples": 4},
    "base": {"trials": 3, "sensor": {"noise": 1e-7}},
    "grid": {"structure": ["diagonal", "full"], "weights": {"W_e": [1.0, [1.0, 0.5]]}},
    "random": {
        "plant": {"suspension_stiffness_y": {"dist": "normal", "mean": 70.0, "std": 30.0, "low": 60.0, "high": 80.0},
                  "coil_mass": {"dist": "uniform", "low": [0.010, 0.012, 0.011], "high": 0.016},
                  "youngs_modulus": {"dist": "lognormal", "median": 210e9, "sigma": 0.1}},
        "seed": {"dist": "integers", "low": 0, "high": 3},
    },
}


def test_points_are_the_grid_product_times_shared_reproducible_draws():
    spec = parse_spec(SPEC)
    pts = spec.points()
    assert len(spec) == len(pts) == 2 * 2 * 4 and spec.n_variants == 4
    assert [p.index for p in pts] == list(range(16))
    assert [(p.variant, p.sample) for p in pts[:5]] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0)]
    assert pts[4].params["weights.W_e"] == [1.0, 0.5] and pts[4].scenario["weights"]["W_e"] == [1.0, 0.5]
    assert pts[8].scenario["structure"] == "full" and pts[8].scenario["sensor"]["noise"] == 1e-7
    for p in pts:  # the same draw s in every variant (common random numbers)
        same = pts[p.sample]
        assert {k: p.params[k] for k in spec.random} == {k: same.params[k] for k in spec.random}
        k = p.scenario["plant"]["suspension_stiffness_y"]
        assert 60.0 <= k <= 80.0  # truncated by rejection
        m = p.scenario["plant"]["coil_mass"]
        assert len(m) == 3 and all(lo <= x <= 0.016 for x, lo in zip(m, (0.010, 0.012, 0.011)))
        assert p.scenario["seed"] in (0, 1, 2, 3)
    draws = [p.params["plant.youngs_modulus"] for p in pts[:4]]
    assert len(set(draws)) == 4
    assert [p.params for p in parse_spec(SPEC).points()] == [p.params for p in pts]  # reproducible
    more = parse_spec({**SPEC, "sweep": {**SPEC["sweep"], "samples": 6}}).points()
    assert [p.params for p in more[:4]] == [p.params for p in pts[:4]]  # more samples keep the first draws
    other = parse_spec({**SPEC, "sweep": {**SPEC["sweep"], "seed": 6}}).points()
    assert other[0].params["plant.youngs_modulus"] != pts[0].params["plant.youngs_modulus"]
    fewer = {**SPEC, "random": {"seed": SPEC["random"]["seed"]}}
    assert [p.params["seed"] for p in parse_spec(fewer).points()[:4]] == [p.params["seed"] for p in pts[:4]]
    cols = [c for c, _, _ in spec.iter_columns(pts)]
    assert cols == ["structure", "weights.W_e[0]", "weights.W_e[1]", "plant.suspension_stiffness_y",
                    "plant.coil_mass[0]", "plant.coil_mass[1]", "plant.coil_mass[2]", "plant.youngs_modulus", "seed"]
    assert spec.variant_label(1) == 'structure="diagonal", W_e=[1.0, 0.5]'


def test_grid_forms_and_spec_file(tmp_path):
    (tmp_path / "base.toml").write_text("trials = 4\n[sensor]\nnoise = 1e-8\n")
    f = tmp_path / "study.toml"
    f.write_text('[sweep]\nscenario = "base.toml"\n[base]\nsensor.quantization = 0.0\n'
                 '[grid]\nseed = { range = [0, 3] }\nsensor.noise = { logspace = [1e-8, 1e-6, 3] }\n'
                 'reference.distance = { linspace = [5e-4, 1e-3, 2] }\n')
    spec = load_spec(f)
    assert spec.name == "study" and len(spec) == 3 * 3 * 2
    assert spec.grid["seed"] == [0, 1, 2] and spec.grid["reference.distance"] == [5e-4, 1e-3]
    assert np.allclose(spec.grid["sensor.noise"], [1e-8, 1e-7, 1e-6])
    p = spec.points()[0]
    assert p.scenario["trials"] == 4 and p.scenario["sensor"]["quantization"] == 0.0


@pytest.mark.parametrize("change, needle", [
    ({"sweeep": {}}, "unknown SPEC table 'sweeep'"),
    ({"sweep": {"samples": 0}}, "sweep.samples must be an integer in [1, 1000000]; got sweep.samples=0"),
    ({"sweep": {"nmae": "x"}}, "unknown SPEC key sweep.nmae"),
    ({"base": {"trails": 3}}, "base: unknown scenario key 'trails'"),
    ({"grid": {"sensor": {"noise": 3}}}, "grid.sensor.noise must be a list of values or a table"),
    ({"grid": {"seed": {"range": [3, 3]}}}, "grid.seed.range must give at least one value"),
    ({"grid": {"sensor": {"noise": [0.0, 1.0]}}}, "sensor.noise must be a finite number >= 0 and <= 0.0001; "
                                                  "got sensor.noise=1.0"),
    ({"grid": {"plant": {"coil_mass": [[0.01, 0.01]]}}}, "plant.coil_mass must be a list of 3 numbers"),
    ({"grid": {"plant": {"stiffness": [1.0]}}}, "unknown scenario key 'plant.stiffness'"),
    ({"random": {"seed": {"dist": "poisson"}}}, "random.seed.dist must be one of"),
    ({"random": {"seed": {"dist": "normal", "mean": 1.0}}}, "random.seed with dist = 'normal' needs random.seed.std"),
    ({"random": {"seed": {"dist": "uniform", "low": 0, "high": 1, "mu": 2}}}, "unknown key random.seed.mu"),
    ({"random": {"plant": {"youngs_modulus": {"dist": "lognormal", "median": 210e9, "sigma": -1}}}},
     "random.plant.youngs_modulus.sigma must be > 0"),
    ({"random": {"plant": {"youngs_modulus": {"dist": "normal", "mean": 210e9, "std": 1e12}}}},
     "plant.youngs_modulus must be a finite number >= 5e+10 and <= 4e+11"),
    ({"random": {"plant": {"suspension_stiffness_y": {"dist": "normal", "mean": 70.0, "std": 1.0, "low": 500.0,
                                                      "high": 600.0}}}}, "the bounds rejected 10000 draws"),
    ({"grid": {"seed": [1, 2]}, "random": {"seed": {"dist": "integers", "low": 0, "high": 3}}},
     "seed must be varied in [grid] or in [random], not both"),
    ({"sweep": {"samples": 3}}, "sweep.samples > 1 needs [random] keys"),
])
def test_spec_errors_are_one_line_and_name_the_key(change, needle):
    raw = {"base": {"trials": 2}}
    for k, v in change.items():
        raw[k] = v
    with pytest.raises(SweepSpecError) as ei:
        parse_spec(raw)
    msg = str(ei.value)
    assert needle in msg and "\n" not in msg


def test_spec_file_errors(tmp_path):
    with pytest.raises(SweepSpecError, match="SPEC file must exist"):
        load_spec(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[grid\n")
    with pytest.raises(SweepSpecError, match="is not valid TOML"):
        load_spec(tmp_path / "bad.toml")


def test_plant_table_validates_and_reaches_the_emulator():
    sc = resolve_scenario(None, {"plant.suspension_stiffness_y": 90.0, "plant.coil_mass": [0.01, 0.02, 0.015],
                                 "plant.kelvin_voigt_time": 1e-4})
    assert sc["plant"] == {"suspension_stiffness_y": 90.0, "coil_mass": [0.01, 0.02, 0.015],
                           "kelvin_voigt_time": 1e-4}
    setup = build(sc).trial
    p = setup.emulator.params
    assert p.suspension_stiffness_y == 90.0 and p.coil_mass == (0.01, 0.02, 0.015) and p.kelvin_voigt_time == 1e-4
    assert p.suspension_stiffness_rz == BeamParameters().suspension_stiffness_rz
    assert resolve_scenario()["plant"] == {}
    assert build(resolve_scenario()).trial.emulator.params == BeamParameters()
    for bad, needle in ((["plant.youngs_modulus", 1e9], "plant.youngs_modulus must be a finite number >= 5e+10"),
                        (["plant.coil_mass", [0.01, 0.2, 0.01]], "plant.coil_mass[1] must be a finite number"),
                        (["plant.coil_mass", 0.01], "plant.coil_mass must be a list of 3 numbers"),
                        (["plant.mass", 1.0], "unknown scenario key 'plant.mass'")):
        with pytest.raises(ScenarioError, match=needle.replace("[", r"\[").replace("+", r"\+")):
            validate_scenario({"plant": {bad[0].split(".")[1]: bad[1]}})


def test_results_table_is_exact_appends_and_cuts_a_torn_line(tmp_path):
    t = ResultsTable(tmp_path / "r.csv")
    cols = table_columns(["plant.coil_mass[0]"], ["a11"], ("y", "rz"))
    assert [c for c in table_columns([], [], ("u", "v", "w")) if c.startswith("final_rms_ek_")] == [
        "final_rms_ek_u", "final_rms_ek_v", "final_rms_ek_w"]
    with pytest.raises(ValueError, match="axes must be the machine's axis names"):
        table_columns([], [], "xy")
    t.create(cols)
    assert t.open() == []
    x = 0.1 + 0.2
    t.append({"point": 0, "status": "completed", "reason": "two\nlines, \"quoted\"", "plant.coil_mass[0]": x,
              "theta_a11": float("nan"), "final_rms_ek_y": 1e-300})
    with pytest.raises(KeyError, match="unknown"):
        t.append({"nope": 1})
    t.close()
    with (tmp_path / "r.csv").open("ab") as fh:
        fh.write(b"1,0,0,compl")  # a row torn by a crash
    rows = t.open()
    t.close()
    assert len(rows) == 1 and (tmp_path / "r.csv").read_bytes().endswith(b"\n")
    r = rows[0]
    assert float(r["plant.coil_mass[0]"]) == x and float(r["final_rms_ek_y"]) == 1e-300
    assert r["theta_a11"] == "" and r["reason"] == 'two lines, "quoted"'
    assert list(csv.reader(io.StringIO((tmp_path / "r.csv").read_text())))[0] == cols
    assert format_cell([1.0, 2]) == "[1.0, 2]" and format_cell(None) == "" and format_cell(True) == "true"
    with pytest.raises(FileExistsError):
        t.create(cols)


def test_a_worker_designs_each_plant_once_and_shares_it(tmp_path, monkeypatch):
    import hil.linear.design_cache as dc
    from hil.linear.control_design import machine_feedback
    from hil.model.machine import load_machine

    monkeypatch.setenv(dc.CACHE_ENV, str(tmp_path / "cache"))
    dc._memory.clear()
    p = BeamParameters().replace(suspension_stiffness_y=80.0)
    a = dc.campaign_design(p, 1 / 128)
    b = dc.campaign_design(BeamParameters().replace(suspension_stiffness_y=80.0), 1 / 128)
    assert a.source == "designed" and b.source == "memory" and b.feedback is a.feedback
    assert dc.campaign_design(None, 1 / 128).key != a.key  # another plant, another design
    ref = machine_feedback(load_machine(None, p), 1 / 128)
    assert np.array_equal(np.asarray(ref.K.A), a.K.A)
    dc._memory.clear()


def test_progress_line_and_eta():
    buf = io.StringIO()
    bar = SweepProgress(10, done_before=2, stream=buf)
    assert bar.eta() is None
    bar.update(done=2, failed=1, running=2, force=True)
    line = buf.getvalue()
    assert "4/10 done, 2 running, 1 failed" in line and "ETA" in line
    assert format_duration(3725) == "1h02m" and format_duration(187) == "3m07s" and format_duration(None) == "--"


def _stage_with_a_vector_parameter(tmp_path):
    """The XY stage with a no-op builder and one vector [plant] key of length 2 (the beam's coil_mass has 3)."""
    import shutil

    from support import ROOT

    folder = tmp_path / "stage"
    shutil.copytree(ROOT / "tests" / "machines" / "xy_stage", folder)
    (folder / "builder.py").write_text(
        "def build(base, params=None):\n"
        "    params = dict(params or {})\n"
        "    if set(params) - {'probe_mass'}:\n"
        "        raise ValueError(f'unknown parameters {sorted(set(params) - {\"probe_mass\"})}')\n"
        "    return base.with_changes(params=params)\n")
    toml = folder / "machine.toml"
    text = toml.read_text().replace('linear_model = "xy_linear.py:linear_model"',
                                    'linear_model = "xy_linear.py:linear_model"\nbuilder = "builder.py:build"')
    toml.write_text(text + '\n[parameters]\nprobe_mass = { low = 0.0, high = 0.1, length = 2, unit = "kg" }\n')
    return folder


def test_a_random_vector_plant_key_takes_its_length_from_the_swept_machine(tmp_path):
    """Before: sized by the default machine's ranges (the beam: coil_mass of 3, probe_mass unknown, a scalar)."""
    from hil.model.trust import set_trust_machine_code

    folder = _stage_with_a_vector_parameter(tmp_path)
    set_trust_machine_code(True)
    try:
        spec = parse_spec({"sweep": {"name": "v", "seed": 1, "samples": 3},
                           "base": {"machine": str(folder), "trials": 2},
                           "random": {"plant": {"probe_mass": {"dist": "uniform", "low": 0.0, "high": 0.1}}}})
        vals = [p.params["plant.probe_mass"] for p in spec.points()]
        assert all(isinstance(v, list) and len(v) == 2 and all(0.0 <= x <= 0.1 for x in v) for v in vals)
        with pytest.raises(SweepSpecError, match=r"random.plant.coil_mass: the length of plant.coil_mass differs "
                                                 r"between the swept machines \(flexible_beam: 3, .*: 1\); give "
                                                 r"random.plant.coil_mass.size"):
            toml = folder / "machine.toml"
            toml.write_text(toml.read_text().replace("probe_mass = { low = 0.0, high = 0.1, length = 2,",
                                                     "coil_mass = { low = 0.0, high = 0.1, length = 0,"))
            parse_spec({"sweep": {"name": "v", "seed": 1, "samples": 2}, "base": {"trials": 2},
                        "grid": {"machine": ["flexible_beam", str(folder)]},
                        "random": {"plant": {"coil_mass": {"dist": "uniform", "low": 0.0, "high": 0.01}}}})
    finally:
        set_trust_machine_code(False)
