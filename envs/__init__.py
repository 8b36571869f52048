"""Gymnasium environments of impulsive plants, simulated exactly (event-driven).

Importing this package registers the ids ``impulsive/Thermostat-v0``,
``impulsive/BouncingBall-v0``, ``impulsive/RockingBlock-v0`` and
``impulsive/FrictionPendulum-v0``. The env classes load on first use. The three
mechanical plants also run on pymunk physics with ``backend="pymunk"``
(:mod:`.pymunk_sims`, imported only then). Every id also has a native vector env
(``gymnasium.make_vec(id, n, vectorization_mode="vector_entry_point")``, :mod:`.vector`)
and its estimator wrapper (:mod:`.vector_wrappers`).
"""

from __future__ import annotations

import importlib
from typing import Any

from .base import Event, ImpulsiveEnv, PlantParams
from .registration import ENV_IDS, ENVS, register_envs
from .wrappers import EstimatorWrapper, ExcitationReward

_LAZY = {
    "ThermostatEnv": "thermostat",
    "ThermostatParams": "thermostat",
    "BouncingBallEnv": "bouncing_ball",
    "BouncingBallParams": "bouncing_ball",
    "RockingBlockEnv": "rocking_block",
    "RockingBlockParams": "rocking_block",
    "FrictionPendulumEnv": "friction_pendulum",
    "FrictionPendulumParams": "friction_pendulum",
}

__all__ = [
    "ENVS",
    "ENV_IDS",
    "EstimatorWrapper",
    "Event",
    "ExcitationReward",
    "ImpulsiveEnv",
    "PlantParams",
    "register_envs",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


register_envs()
