"""The sweep figure's ranking: identifiers are not parameters, units are named, p-values come along."""

from __future__ import annotations

import numpy as np
import pytest

from hil.sweep.figure import influence, is_identifier, key_unit


def test_the_seed_is_never_ranked_even_when_it_correlates():
    rows = [{"seed": str(i), "plant.coil_mass[0]": str(0.01 + 1e-4 * ((i * 7) % 13))} for i in range(20)]
    metric = np.arange(20.0)  # monotone in the seed: rho(seed) = 1
    rho = influence(rows, ["seed", "plant.coil_mass[0]"], metric, with_p=True)
    assert "seed" not in rho and set(rho) == {"plant.coil_mass[0]"}
    r, p = rho["plant.coil_mass[0]"]
    assert 0 <= r <= 1 and 0 <= p <= 1


def test_a_perfect_rank_correlation_is_one_and_significant():
    rows = [{"sensor.noise": str(1e-8 * i)} for i in range(12)]
    (r, p), = influence(rows, ["sensor.noise"], np.exp(np.arange(12.0)), with_p=True).values()
    assert r == pytest.approx(1.0) and p < 1e-6


@pytest.mark.parametrize("column, unit", [("plant.coil_mass[1]", "kg"), ("plant.suspension_stiffness_y", "N/m"),
                                          ("plant.youngs_modulus", "Pa"), ("sensor.noise", "m"),
                                          ("reference.duration", "s"), ("structure", ""),
                                          ("reference.v_max", ""), ("reference.distance[1]", "rad"),
                                          ("reference.a_max[0]", "m/s^2"), ("sensor.delay_ticks", "ticks of 0.000976562 s")])
def test_units_of_sweep_keys(column, unit):
    from hil.model.machine import load_machine

    assert key_unit(column, load_machine("flexible_beam")) == unit


def test_units_come_from_the_swept_machines_own_folder(tmp_path):
    """The [parameters] unit of the machine's machine.toml, its axes' units, its tick: nothing of the beam's."""
    import shutil

    from hil.model.machine import load_machine
    from support import ROOT

    folder = tmp_path / "m"
    shutil.copytree(ROOT / "tests" / "machines" / "uvw_stage", folder)
    toml = folder / "machine.toml"
    toml.write_text(toml.read_text().replace('axes = [{ name = "u", unit = "m" }', 'axes = [{ name = "u", unit = "mm" }')
                    .replace('{ name = "w", unit = "m" }', '{ name = "w", unit = "mm" }')
                    .replace('{ name = "v", unit = "m" }', '{ name = "v", unit = "mm" }'))
    m = load_machine(folder)
    assert key_unit("reference.distance", m) == "mm" and key_unit("reference.j_max[2]", m) == "mm/s^3"
    assert key_unit("sensor.delay_ticks", m) == "ticks of 0.0002 s"
    assert key_unit("plant.coil_mass[1]", m) == "" and key_unit("plant.coil_mass[1]") == ""


def test_identifiers():
    assert is_identifier("seed") and is_identifier("sensor.seed") and not is_identifier("sensor.noise")


def test_a_machine_axis_at_exactly_zero_and_a_numeric_grid_key(tmp_path, monkeypatch):
    """Before: ValueError: Data cannot be log-scaled (an axis that never moves), labels x_c=0.024999999999999994,
    and "no numeric parameter varied" although x_c varies (a grid key). Now: the zero axis says so, the labels are
    short, and the final RMS is drawn against x_c."""
    import matplotlib.axes

    from hil.sweep.figure import sweep_figure
    from hil.sweep.spec import parse_spec
    from hil.sweep.table import ResultsTable, table_columns

    spec = parse_spec({"sweep": {"name": "xc", "samples": 1}, "base": {"trials": 2, "machine": "h_gantry"},
                       "grid": {"plant": {"x_c": [0.0, 0.024999999999999994, 0.05]}}})
    assert spec.variant_label(1) == "x_c=0.025"
    cols = table_columns(["plant.x_c"], [], ("x", "z"))
    table = ResultsTable(tmp_path / "results.csv")
    table.create(cols)
    table.open()
    for v, xc in enumerate((0.0, 0.024999999999999994, 0.05)):
        table.append({"point": v, "variant": v, "sample": 0, "status": "completed", "plant.x_c": xc,
                      "final_rms_et_true_x": 1e-7 * (1 + 10 * xc), "final_rms_ek_x": 1e-7, "final_rms_et_x": 1e-7,
                      "final_rms_et_true_z": 0.0, "final_rms_ek_z": 0.0, "final_rms_et_z": 0.0})
    table.close()
    texts, xlabels = [], []
    orig_text, orig_xl = matplotlib.axes.Axes.text, matplotlib.axes.Axes.set_xlabel
    monkeypatch.setattr(matplotlib.axes.Axes, "text", lambda self, *a, **k: texts.append(a[2]) or orig_text(self, *a, **k))
    monkeypatch.setattr(matplotlib.axes.Axes, "set_xlabel",
                        lambda self, s, *a, **k: xlabels.append(s) or orig_xl(self, s, *a, **k))
    out = sweep_figure(tmp_path / "results.csv", tmp_path / "sweep.png", spec)
    assert out.stat().st_size > 10_000
    assert "final RMS exactly 0 at every point" in texts
    assert "plant.x_c" in xlabels[-1]  # the scatter panel: the final RMS against x_c


def test_every_library_machine_names_the_unit_of_each_of_its_plant_keys():
    """The sweep figure's units of plant.* come from each machine's [parameters] table (the H-gantry's: units
    only, its builder checks the values), one entry per field of its builder's parameters."""
    from dataclasses import fields

    from hil.model.machine import load_machine
    from hil.models.h_gantry.h_gantry_mjcf import GantryParameters

    g = load_machine("h_gantry")
    assert set(g.parameters) == {f.name for f in fields(GantryParameters)}
    assert key_unit("plant.x_c", g) == "m" and key_unit("plant.connection_stiffness", g) == "N/m"
    for name in ("flexible_beam", "h_gantry"):
        m = load_machine(name)
        assert all(v["unit"] or k == "n_segments" for k, v in m.parameters.items()), name
