"""Agents: excitation policies, and identifiability evaluation under them.

:mod:`.policies` holds the energy-matched excitation inputs, :mod:`.evaluation` the
episodes with the estimator in the loop; stable-baselines3 training comes later.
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
