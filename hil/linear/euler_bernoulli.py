"""Compatibility: the flexible beam's Euler-Bernoulli model moved to its machine folder.

They live in :mod:`hil.models.flexible_beam.beam_linear` (its linear model, as the
H-gantry's is in its folder); this module forwards every name there, so that
``from hil.linear.euler_bernoulli import ...`` of older code keeps working. New code imports the folder's module.
"""

from __future__ import annotations

import importlib
from typing import Any

_TARGET = "hil.models.flexible_beam.beam_linear"


def __getattr__(name: str) -> Any:
    return getattr(importlib.import_module(_TARGET), name)


def __dir__() -> list[str]:
    return sorted(importlib.import_module(_TARGET).__all__)
