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
                                          ("reference.duration", "s"), ("structure", "")])
def test_units_of_sweep_keys(column, unit):
    assert key_unit(column) == unit


def test_identifiers():
    assert is_identifier("seed") and is_identifier("sensor.seed") and not is_identifier("sensor.noise")
