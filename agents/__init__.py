"""Agents: excitation policies and (in later releases) stable-baselines3 training."""

from .policies import POLICIES, Policy, SinePolicy, ZeroPolicy, make_policy

__all__ = ["POLICIES", "Policy", "SinePolicy", "ZeroPolicy", "make_policy"]
