"""The open-loop excitation policies."""

import math

import gymnasium as gym
import numpy as np
import pytest

from impulsive_gym.agents import SinePolicy, ZeroPolicy, make_policy
from impulsive_gym.agents.policies import SINE_SPECS, SineSpec


def test_seed_sine_input_of_the_pendulum():
    env = gym.make("impulsive/FrictionPendulum-v0")
    policy = make_policy("sine", env)
    u_max = env.unwrapped.u_max
    for t in (0.0, 1.3, 7.7, 30.0):
        expected = 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)
        assert policy.signal(t) == pytest.approx(expected, abs=1e-15)
        action = policy(None, t)
        assert action.shape == (1,) and action.dtype == np.float32
        assert action[0] == pytest.approx(expected / u_max, rel=1e-6)


def test_sine_drives_the_env_with_the_physical_input():
    env = gym.make("impulsive/BouncingBall-v0")
    policy = make_policy("sine", env)
    obs, info = env.reset(seed=0)
    for _ in range(20):
        t = info["t"]
        obs, *_, info = env.step(policy(obs, t))
        assert info["input"] == pytest.approx(policy.signal(t), rel=1e-6)


def test_thermostat_sine_requests_on_and_off():
    env = gym.make("impulsive/Thermostat-v0")
    policy = make_policy("sine", env)
    actions = {policy(None, t) for t in np.linspace(0, 10, 101)}
    assert actions == {1, 2}
    assert make_policy("zero", env)(None, 3.0) == 0


def test_predict_reads_the_time_from_the_observation():
    env = gym.make("impulsive/RockingBlock-v0")
    policy = make_policy("sine", env)
    obs = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5]], dtype=np.float32)
    actions, state = policy.predict(obs)
    assert state is None and actions.shape == (2, 1)
    np.testing.assert_allclose(actions[:, 0], [policy(None, 0.5)[0], policy(None, 1.5)[0]])
    assert isinstance(ZeroPolicy(env.action_space), ZeroPolicy)


def test_bad_policy_arguments():
    env = gym.make("impulsive/BouncingBall-v0")
    with pytest.raises(ValueError, match="chirp"):
        make_policy("chirp", env)
    with pytest.raises(ValueError, match="finite"):
        SinePolicy(env.action_space, SineSpec(float("nan"), 1.0, 1.0))
    with pytest.raises(ValueError, match="Box or Discrete"):
        ZeroPolicy(gym.spaces.MultiBinary(2))
    assert set(SINE_SPECS) == set(gym.registry) & set(SINE_SPECS)
