"""The open-loop excitation policies."""

import math

import gymnasium as gym
import numpy as np
import pytest

import impulsive_gym.envs  # noqa: F401  (registers the ids)
from impulsive_gym.agents import (
    BANDS,
    DEFAULT_INPUT_RMS,
    ChirpPolicy,
    PRBSPolicy,
    RandomPolicy,
    SinePolicy,
    ZeroPolicy,
    make_policy,
)
from impulsive_gym.agents.policies import SINE_SPECS, SineSpec

BALL = "impulsive/BouncingBall-v0"
BLOCK = "impulsive/RockingBlock-v0"
PENDULUM = "impulsive/FrictionPendulum-v0"
THERMOSTAT = "impulsive/Thermostat-v0"
# (requested RMS [input units], horizon [s]) per continuous env; the block's steps are slow.
CASES = {BALL: (4.0, 10.0), BLOCK: (1.5, 3.0), PENDULUM: (0.08, 20.0)}


def test_seed_sine_input_of_the_pendulum():
    env = gym.make(PENDULUM)
    policy = make_policy("sine", env)
    u_max = env.unwrapped.u_max
    for t in (0.0, 1.3, 7.7, 30.0):
        expected = 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)
        assert policy.signal(t) == pytest.approx(expected, abs=1e-15)
        action = policy(None, t)
        assert action.shape == (1,) and action.dtype == np.float32
        assert action[0] == pytest.approx(expected / u_max, rel=1e-6)


def test_sine_drives_the_env_with_the_physical_input():
    env = gym.make(BALL)
    policy = make_policy("sine", env)
    obs, info = env.reset(seed=0)
    for _ in range(20):
        t = info["t"]
        obs, *_, info = env.step(policy(obs, t))
        assert info["input"] == pytest.approx(policy.signal(t), rel=1e-6)


def test_thermostat_sine_requests_on_and_off():
    env = gym.make(THERMOSTAT)
    policy = make_policy("sine", env)
    actions = [policy(None, t) for t in np.linspace(0, 10, 101)]
    # The product is exactly 0 at t = 0 only: no request there, on/off elsewhere.
    assert actions[0] == 0 and set(actions[1:]) == {1, 2}
    assert make_policy("zero", env)(None, 3.0) == 0


def test_predict_reads_the_time_from_the_observation():
    env = gym.make(BLOCK)
    policy = make_policy("sine", env)
    obs = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5]], dtype=np.float32)
    actions, state = policy.predict(obs)
    assert state is None and actions.shape == (2, 1)
    np.testing.assert_allclose(actions[:, 0], [policy(None, 0.5)[0], policy(None, 1.5)[0]])
    assert isinstance(ZeroPolicy(env.action_space), ZeroPolicy)


class _TimeFirst(gym.ObservationWrapper):
    """Puts the time first, and says so through ``time_index``."""

    time_index = 0

    def observation(self, observation):
        return np.roll(observation, 1)


def test_predict_uses_the_time_index_of_a_wrapper():
    env = _TimeFirst(gym.make(BALL))
    policy = make_policy("chirp", env, input_rms=4.0, horizon=10.0)
    assert policy.time_index == 0
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, *_, info = env.step(env.action_space.sample())
    action, _ = policy.predict(obs)
    # The float32 time 0.03 is rounded down, below its sample; it still lands on k = 3.
    assert obs.dtype == np.float32 and float(obs[0]) < info["t"] == 0.03
    assert policy(None, info["t"]) != policy(None, 0.02)
    np.testing.assert_array_equal(action, policy(None, info["t"]))
    np.testing.assert_array_equal(policy(None, obs[0]), policy(None, info["t"]))
    batch, _ = policy.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 1)
    assert make_policy("chirp", gym.make(BALL)).time_index == -1
    env.time_index = None  # a wrapper whose observation has no fixed time slot (Dict)
    policy = make_policy("prbs", env, input_rms=4.0, horizon=10.0)
    assert policy.time_index is None and policy(None, 0.5) == policy(None, 0.5)
    with pytest.raises(ValueError, match="time_index=None"):
        policy.predict(obs)


def test_bad_policy_arguments():
    env = gym.make(BALL)
    with pytest.raises(ValueError, match="sawtooth"):
        make_policy("sawtooth", env)
    with pytest.raises(ValueError, match="finite"):
        SinePolicy(env.action_space, SineSpec(float("nan"), 1.0, 1.0))
    with pytest.raises(ValueError, match="Box or Discrete"):
        ZeroPolicy(gym.spaces.MultiBinary(2))
    with pytest.raises(ValueError, match="time_index"):
        ZeroPolicy(env.action_space, time_index=1.5)
    with pytest.raises(ValueError, match=r"horizon.*-1"):
        make_policy("chirp", env, horizon=-1.0)
    with pytest.raises(ValueError, match=r"horizon.*inf"):
        make_policy("prbs", env, horizon=math.inf)
    with pytest.raises(ValueError, match=r"input_rms.*nan"):
        make_policy("random", env, input_rms=float("nan"))
    with pytest.raises(ValueError, match="band"):
        ChirpPolicy(env.action_space, 0.01, 10.0, (5.0, 1.0))
    with pytest.raises(ValueError, match="t must be"):
        make_policy("prbs", env)(None, -1.0)
    assert set(SINE_SPECS) == set(gym.registry) & set(SINE_SPECS)
    assert set(BANDS) == set(SINE_SPECS) and set(DEFAULT_INPUT_RMS) < set(BANDS)


@pytest.mark.parametrize("env_id", list(CASES))
@pytest.mark.parametrize("name", ["sine", "chirp", "prbs", "random"])
def test_delivered_input_has_the_requested_rms(env_id, name):
    input_rms, horizon = CASES[env_id]
    env = gym.make(env_id, max_episode_steps=None)
    policy = make_policy(name, env, input_rms=input_rms, horizon=horizon, seed=3)
    n = round(horizon / env.unwrapped.dt)
    obs, info = env.reset(seed=0)
    delivered = []
    for _ in range(n):
        obs, *_, info = env.step(policy(obs, info["t"]))
        delivered.append(info["input"])
    rms = math.sqrt(np.mean(np.square(delivered)))
    assert rms == pytest.approx(input_rms, rel=1e-6)  # the issue asks for 2 %
    if name != "sine":
        planned = policy.sequence()
        assert planned.shape == (n,)
        assert math.sqrt(np.mean(planned**2)) == pytest.approx(input_rms, rel=1e-12)
        np.testing.assert_allclose(delivered, planned, rtol=1e-6, atol=1e-7 * input_rms)


@pytest.mark.parametrize("name", ["chirp", "prbs", "random"])
def test_default_rms_and_horizon(name):
    env = gym.make(PENDULUM)
    policy = make_policy(name, env, seed=0)
    assert policy.horizon == pytest.approx(1200 * 0.05) and policy.n == 1200
    u = policy.sequence()
    assert math.sqrt(np.mean(u**2)) == pytest.approx(DEFAULT_INPUT_RMS[PENDULUM], rel=1e-12)
    sine = make_policy("sine", env, input_rms=0.06)
    rms = math.sqrt(np.mean([sine.signal(k * 0.05) ** 2 for k in range(1200)]))
    assert rms == pytest.approx(0.06, rel=1e-12)
    assert sine.spec[1:] == SINE_SPECS[PENDULUM][1:]


@pytest.mark.parametrize("name", ["sine", "chirp", "prbs", "random"])
def test_infeasible_rms_names_the_request_and_the_largest_feasible(name):
    env = gym.make(BLOCK)  # u_max = 5 m/s^2
    with pytest.raises(ValueError, match=r"largest feasible input_rms is [0-9.]+.*: 5\.5") as exc:
        make_policy(name, env, input_rms=5.5, horizon=3.0, seed=1)
    largest = float(str(exc.value).split("largest feasible input_rms is ")[1].split(",")[0])
    assert 0 < largest <= 5.0
    policy = make_policy(name, env, input_rms=largest * (1 - 1e-5), horizon=3.0, seed=1)
    u = np.array([policy.signal(k * 0.01) for k in range(300)])
    assert np.max(np.abs(u)) <= 5.0


def test_zero_policy_and_discrete_inputs_refuse_an_rms():
    ball, thermostat = gym.make(BALL), gym.make(THERMOSTAT)
    assert make_policy("zero", ball, input_rms=0.0).signal(1.0) == 0.0
    with pytest.raises(ValueError, match=r"zero policy.*0\.5"):
        make_policy("zero", ball, input_rms=0.5)
    with pytest.raises(ValueError, match=r"input_rms applies to continuous inputs.*2\.0"):
        make_policy("chirp", thermostat, input_rms=2.0)
    with pytest.raises(ValueError, match=r"> 0.*0\.0"):
        make_policy("prbs", ball, input_rms=0.0)


@pytest.mark.parametrize("name", ["sine", "chirp", "prbs", "random"])
def test_thermostat_requests_follow_the_sign(name):
    env = gym.make(THERMOSTAT)
    policy = make_policy(name, env, horizon=20.0, seed=2)
    obs, info = env.reset(seed=0)
    codes = []
    for _ in range(600):
        t = info["t"]
        action = policy(obs, t)
        value = policy.signal(t)
        assert action == (1 if value > 0 else 2 if value < 0 else 0)
        obs, *_, info = env.step(action)
        codes.append(info["input"])
    assert set(codes) <= {0, 1, 2} and {1, 2} <= set(codes)


@pytest.mark.parametrize("name", ["prbs", "random"])
def test_same_seed_same_sequence_other_seed_another(name):
    env = gym.make(BALL)
    a = make_policy(name, env, horizon=10.0, seed=7).sequence()
    b = make_policy(name, env, horizon=10.0, seed=7).sequence()
    c = make_policy(name, env, horizon=10.0, seed=8).sequence()
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    assert make_policy("chirp", env, seed=7).sequence().tobytes() == (
        make_policy("chirp", env, seed=8).sequence().tobytes()
    )


def test_prbs_takes_two_levels_held_for_the_bit_period():
    env = gym.make(BALL)
    policy = make_policy("prbs", env, input_rms=3.0, horizon=10.0, seed=0)
    assert isinstance(policy, PRBSPolicy)
    u = policy.sequence()
    assert set(np.unique(u)) == {-3.0, 3.0}
    assert policy.bit_period == pytest.approx(math.pi / BANDS[BALL][1])
    runs = np.diff(np.flatnonzero(np.diff(u)))
    assert runs.min() >= math.floor(policy.bit_period / 0.01)
    # A maximal-length register: the period is 2^m - 1 bits, and it covers the horizon.
    assert 2**policy.degree - 1 >= policy.n_bits
    bits = policy._bits
    assert bits.size == 2**policy.degree - 1 and abs(bits.sum()) == 1


def test_chirp_sweeps_up_its_band():
    env = gym.make(BALL)
    policy = make_policy("chirp", env, input_rms=4.0, horizon=10.0)
    u = policy.sequence()
    crossings = np.flatnonzero(np.sign(u[1:]) != np.sign(u[:-1])) * 0.01
    gaps = np.diff(crossings)
    # Half periods pi / w(t): they shrink all along the sweep (to the grid's resolution).
    assert np.all(np.diff(gaps) <= 0.01 + 1e-9) and gaps[0] > 3 * gaps[-1]
    assert gaps[-1] == pytest.approx(math.pi / BANDS[BALL][1], rel=0.1)


@pytest.mark.parametrize("name", ["chirp", "prbs", "random"])
def test_sequences_go_on_past_the_horizon(name):
    env = gym.make(BALL)
    policy = make_policy(name, env, input_rms=4.0, horizon=5.0, seed=4)
    long = policy.sequence(2000)
    np.testing.assert_array_equal(long[:500], policy.sequence())
    assert np.all(np.isfinite(long)) and np.std(long[500:]) > 0
    for k in (0, 499, 500, 1234, 1999):
        # Times as the env computes them (k * dt), and slightly below the grid point.
        assert policy.signal(k * 0.01) == long[k]
        assert policy.signal(k * 0.01 * (1 - 1e-15)) == long[k]
    again = make_policy(name, env, input_rms=4.0, horizon=5.0, seed=4)
    assert again.signal(19.99) == long[1999]  # past the horizon, without the cache
    if name == "random":
        assert isinstance(policy, RandomPolicy)
        assert np.max(np.abs(long[500:])) <= policy.scale
