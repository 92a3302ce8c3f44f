"""Gymnasium environments of every machine (``pip install sdff-hil[gym]``; docs/guide/gym.md).

One episode is one trial of the machine at its control rate (:class:`~hil.gym.env.HilEnv`:
action the feedforward, observation the measured sensors); :class:`~hil.gym.vector.HilVectorEnv`
is its vectorised version. Importing this module registers, for each machine of the library,
``sdff_hil/<Name>-v0`` (``FlexibleBeam``, ``HGantry``, ``MassDamperSpring``, ``TwoMass``) and
``sdff_hil/Machine-v0`` (any machine folder: ``gymnasium.make("sdff_hil/Machine-v0",
machine="path/to/folder")``)::

    import gymnasium as gym
    import hil.gym  # noqa: F401  (registers the environments)

    env = gym.make("sdff_hil/TwoMass-v0")

or, without the import, ``gym.make("hil.gym:sdff_hil/TwoMass-v0")``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hil.gym.env import HilEnv
from hil.gym.vector import HilVectorEnv

__all__ = ["HilEnv", "HilVectorEnv", "ENV_IDS", "env_id", "register_envs"]

#: Machine of the library -> its environment id.
ENV_IDS: dict[str, str] = {}


def env_id(machine: str) -> str:
    """``sdff_hil/<CamelCase name>-v0`` of a library machine (``two_mass`` -> ``sdff_hil/TwoMass-v0``)."""
    camel = "".join(part[:1].upper() + part[1:] for part in machine.split("_"))
    return f"sdff_hil/{camel}-v0"


def register_envs() -> None:
    """Register the environments of the library's machines and the generic ``sdff_hil/Machine-v0``."""
    from hil.model.machine import MODELS_DIR

    def spec(**kwargs: Any) -> dict[str, Any]:
        return {"entry_point": "hil.gym.env:HilEnv", "vector_entry_point": "hil.gym.vector:HilVectorEnv",
                "kwargs": kwargs, "disable_env_checker": False}

    names = sorted(d.name for d in MODELS_DIR.iterdir() if (d / "machine.toml").is_file())
    for name in names:
        ENV_IDS[name] = env_id(name)
        if ENV_IDS[name] not in gym.registry:
            gym.register(id=ENV_IDS[name], **spec(machine=name))
    if "sdff_hil/Machine-v0" not in gym.registry:
        gym.register(id="sdff_hil/Machine-v0", **spec())


register_envs()
