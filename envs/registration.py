"""Registration of the impulsive plants with Gymnasium (safe to call more than once)."""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym


class EnvInfo(NamedTuple):
    """What ``impulsive-gym list`` shows about one registered env."""

    id: str
    entry_point: str
    max_episode_steps: int
    backends: tuple[str, ...]
    description: str
    vector_entry_point: str | None = None


ENVS: tuple[EnvInfo, ...] = (
    EnvInfo(
        "impulsive/Thermostat-v0",
        "impulsive_gym.envs.thermostat:ThermostatEnv",
        1000,
        ("analytic",),
        "Room heated through a hysteresis thermostat known only by its switching bands.",
        "impulsive_gym.envs.vector:ThermostatVectorEnv",
    ),
    EnvInfo(
        "impulsive/BouncingBall-v0",
        "impulsive_gym.envs.bouncing_ball:BouncingBallEnv",
        1000,
        ("analytic", "pymunk"),
        "Ball under gravity and a vertical force, inelastic impacts on the floor.",
        "impulsive_gym.envs.vector:BouncingBallVectorEnv",
    ),
    EnvInfo(
        "impulsive/RockingBlock-v0",
        "impulsive_gym.envs.rocking_block:RockingBlockEnv",
        1000,
        ("analytic", "pymunk"),
        "Housner rocking block on an accelerated ground, impacts at each pivot change.",
        "impulsive_gym.envs.vector:RockingBlockVectorEnv",
    ),
    EnvInfo(
        "impulsive/FrictionPendulum-v0",
        "impulsive_gym.envs.friction_pendulum:FrictionPendulumEnv",
        1200,
        ("analytic", "pymunk"),
        "Pendulum with asymmetric Coulomb friction and stick-slip, driven by a torque.",
        "impulsive_gym.envs.vector:FrictionPendulumVectorEnv",
    ),
)

ENV_IDS: tuple[str, ...] = tuple(info.id for info in ENVS)


def register_envs() -> None:
    """Register every impulsive env with Gymnasium; ids already registered are left alone."""
    for info in ENVS:
        if info.id not in gym.registry:
            gym.register(
                id=info.id,
                entry_point=info.entry_point,
                vector_entry_point=info.vector_entry_point,
                max_episode_steps=info.max_episode_steps,
            )
