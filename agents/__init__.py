"""Agents: excitation policies, and identifiability evaluation under them.

:mod:`.policies` holds the energy-matched excitation inputs, :mod:`.evaluation` the
episodes with the estimator in the loop, :mod:`.training` the stable-baselines3 agents
that excite the plants or control them with or without the estimates.
"""

from .policies import (
    BANDS,
    DEFAULT_INPUT_RMS,
    POLICIES,
    ChirpPolicy,
    Policy,
    PRBSPolicy,
    RandomPolicy,
    SampledPolicy,
    SinePolicy,
    ZeroPolicy,
    make_policy,
)

__all__ = [
    "BANDS",
    "DEFAULT_INPUT_RMS",
    "POLICIES",
    "ChirpPolicy",
    "PRBSPolicy",
    "Policy",
    "RandomPolicy",
    "SampledPolicy",
    "SinePolicy",
    "ZeroPolicy",
    "make_policy",
]
