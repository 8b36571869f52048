"""Closed-form checks of the thermostat automaton."""

import itertools
import math

import numpy as np
import pytest

from impulsive_gym.envs.thermostat import (
    NO_REQUEST,
    REQUEST_OFF,
    REQUEST_ON,
    ThermostatEnv,
    ThermostatParams,
)


def run(env, steps, action=NO_REQUEST):
    samples = []
    for _ in range(steps):
        _, _, _, _, info = env.step(action)
        samples.append((info["t"], info["y_true"]))
    return np.array(samples)


def closed_form(t, segments, a, y_on):
    """y(t) = y_eq + (y_s - y_eq) exp(-a (t - t_s)) on the segment that holds t."""
    t_s, y_s, q = max((s for s in segments if s[0] <= t), key=lambda s: s[0])
    y_eq = y_on if q else 0.0
    return y_eq + (y_s - y_eq) * math.exp(-a * (t - t_s))


def test_samples_equal_the_exponential_solution_and_switches_lie_in_their_bands():
    p = ThermostatParams()
    env = ThermostatEnv()
    env.reset(seed=3, options={"y0": 2.0, "q0": 1})
    samples = run(env, 1500)
    assert len(env.events) >= 8
    segments = [(0.0, 2.0, 1)] + [(ev.t, ev.after["y"], int(ev.after["q"])) for ev in env.events]
    for t, y in samples:
        assert y == pytest.approx(closed_form(t, segments, p.a, p.y_on), abs=1e-12)
    for ev, prev in zip(env.events, segments[:-1], strict=True):
        # The switch value is where the previous exponential segment is at the switch.
        assert ev.before["y"] == pytest.approx(closed_form(ev.t, [prev], p.a, p.y_on), abs=1e-12)
        if ev.kind == "switch_on":
            assert p.min1 <= ev.before["y"] <= p.min2
        else:
            assert ev.kind == "switch_off"
            assert p.max1 <= ev.before["y"] <= p.max2
    kinds = [ev.kind for ev in env.events]
    assert all(k1 != k2 for k1, k2 in itertools.pairwise(kinds))  # on/off alternate


def test_thresholds_are_drawn_across_the_band():
    env = ThermostatEnv(dt=0.5)
    env.reset(seed=0)
    run(env, 2000)
    on = np.array([ev.before["y"] for ev in env.events if ev.kind == "switch_on"])
    off = np.array([ev.before["y"] for ev in env.events if ev.kind == "switch_off"])
    assert len(on) > 100 and len(off) > 100
    # Uniform on [0, 1] and [4, 5]: both halves of each band are used.
    assert on.min() < 0.2 and on.max() > 0.8
    assert off.min() < 4.2 and off.max() > 4.8


def test_several_switches_inside_one_sample_period_equal_the_fine_run():
    fine = ThermostatEnv(dt=0.01)
    fine.reset(seed=5, options={"y0": 2.0, "q0": 0})
    run(fine, 3000)
    coarse = ThermostatEnv(dt=10.0)
    coarse.reset(seed=5, options={"y0": 2.0, "q0": 0})
    _, _, _, _, info = coarse.step(NO_REQUEST)
    assert len(info["switch_times"]) >= 3
    coarse.step(NO_REQUEST)
    coarse.step(NO_REQUEST)
    n = len(fine.switch_times)
    # Each instant is computed from its segment's start alone: the grid cannot matter.
    assert coarse.switch_times[:n] == fine.switch_times


def test_requests_are_honoured_only_inside_their_band():
    env = ThermostatEnv()
    env.reset(seed=0, options={"y0": 2.0, "q0": 0})
    env.step(REQUEST_ON)  # y = 2 is outside [0, 1]: ignored
    assert env.q == 0 and not env.events
    env.reset(seed=0, options={"y0": 1.0, "q0": 0})
    env.step(REQUEST_OFF)  # already off: ignored
    assert not env.events
    _, _, _, _, info = env.step(REQUEST_ON)
    assert env.q == 1 and info["switch_times"] == [pytest.approx(env.dt)]
    assert env.events[0].after["requested"] == 1.0
    env.reset(seed=0, options={"y0": 4.5, "q0": 1})
    _, _, _, _, info = env.step(REQUEST_OFF)
    assert env.q == 0 and info["switch_times"] == [0.0]


def test_reward_penalises_error_and_switches():
    env = ThermostatEnv(y_ref=2.5, switch_cost=0.25)
    env.reset(seed=0, options={"y0": 4.5, "q0": 1})
    _, reward, _, _, info = env.step(REQUEST_OFF)
    assert reward == pytest.approx(-env.dt * (info["y_true"] - 2.5) ** 2 - 0.25)


def test_seed_value_of_b_is_rejected_with_the_reason():
    with pytest.raises(ValueError, match=r"ThermostatParams\.b .*never reaches.*value: 5\.0"):
        ThermostatParams(a=1.3, b=5.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"a": 0.0}, "a"),
        ({"a": -1.3}, "a"),
        ({"min2": 4.5}, "max1"),
        ({"min1": 2.0}, "min1"),
        ({"max2": 3.9}, "max2"),
        ({"b": float("nan")}, "b"),
        ({"min2": 0.0}, "min2"),
    ],
)
def test_invalid_parameters_name_the_field_and_value(kwargs, field):
    value = next(iter(kwargs.values()))
    with pytest.raises(ValueError, match=rf"{field}.*{value}"):
        ThermostatParams(**kwargs)


@pytest.mark.parametrize("action", [3, -1, 1.5, float("nan"), [0, 1], "on", True])
def test_invalid_actions_raise(action):
    env = ThermostatEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("options", [{"q0": 2}, {"y0": float("nan")}, {"heater": 1}])
def test_invalid_reset_options(options):
    with pytest.raises(ValueError, match=r"q0|y0|heater"):
        ThermostatEnv().reset(seed=0, options=options)
