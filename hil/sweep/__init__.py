"""Sweeps: many ILC campaigns over noise realisations, plant variations and settings, on Dask.

``hil sweep SPEC.toml [--workers N | --scheduler tcp://HOST:PORT] [--out DIR] [--resume]``
runs one campaign (:func:`hil.campaign.learn.run_campaign`) per point of the SPEC, on a Dask
LocalCluster of N worker processes (default) or on an existing cluster, into a sweep
folder with one run folder per point, a results table with one row per point and a
summary figure.

The SPEC (TOML)::

    [sweep]
    name = "robustness"     # label of the sweep folder (default: the SPEC file's name)
    seed = 1                # seed of the random draws (default 0)
    samples = 16            # random draws per grid variant (default 1)
    # scenario = "base.toml"  # optional base scenario file, relative to the SPEC

    [base]                  # the base scenario: any `hil campaign --scenario` key
    trials = 10
    sensor.noise = 2e-7     # TOML dotted keys = the [sensor] table

    [grid]                  # the full factorial of these values
    structure = ["diagonal", "full"]
    # weights.W_e = [1.0, [1.0, 0.5]]          # a list of values, or
    # seed = { range = [0, 10] }               # range [start, stop(, step)] (stop excluded)
    # sensor.noise = { logspace = [1e-8, 1e-6, 5] }   # or linspace = [first, last, n]

    [random]                # each draw takes every key from its distribution
    plant.suspension_stiffness_y = { dist = "normal", mean = 70.0, std = 10.0, low = 40.0, high = 100.0 }
    plant.coil_mass = { dist = "uniform", low = 0.010, high = 0.016 }   # each of the 3 coils
    plant.youngs_modulus = { dist = "lognormal", median = 210e9, sigma = 0.1 }
    seed = { dist = "integers", low = 0, high = 1_000_000 }             # a noise realisation per draw

KEY is any scenario key (:mod:`hil.campaign.scenario`: ``structure``, ``differentiator``,
``initial``, ``seed``, ``trials``, ``weights.*``, ``reference.*``, ``sensor.*``,
``plant.*`` and keys added later); a point's scenario is ``[base]`` with the point's
values and must pass :func:`hil.campaign.scenario.validate_scenario`. Distributions:
``uniform(low, high)``, ``normal(mean, std)``, ``lognormal(median, sigma)`` (sigma of
ln x), ``integers(low, high)`` (both included), ``choice(values)``; ``normal`` and
``lognormal`` take optional ``low`` / ``high`` bounds (truncation by rejection). A
parameter may be a list (one value per element of a list-valued key, e.g. the 3 coil
masses); ``size`` sets the length explicitly. Point ``p = variant * samples + sample``;
draw ``sample`` is the same in every variant. Errors are one line naming the key:
``grid.sensor.noise must be a list of values or ...; got grid.sensor.noise=3``.

Modules: :mod:`~hil.sweep.spec` (SPEC -> points), :mod:`~hil.sweep.folder` (the sweep
folder), :mod:`~hil.sweep.table` (``results.csv``), :mod:`~hil.sweep.worker` (the task on
the workers), :mod:`~hil.sweep.engine` (the Dask client), :mod:`~hil.sweep.progress`,
:mod:`~hil.sweep.figure`.
"""

from __future__ import annotations

from hil.sweep.engine import SweepError, run_sweep
from hil.sweep.folder import SweepFolder, SweepFolderError
from hil.sweep.spec import Point, SweepSpec, SweepSpecError, load_spec, parse_spec
from hil.sweep.table import ResultsTable

__all__ = ["SweepError", "SweepFolder", "SweepFolderError", "SweepSpec", "SweepSpecError", "Point",
           "ResultsTable", "load_spec", "parse_spec", "run_sweep"]
