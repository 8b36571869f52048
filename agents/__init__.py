"""Agents: excitation policies and (in later releases) stable-baselines3 training."""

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
