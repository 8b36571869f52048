"""Closed-form checks of the exact bouncing-ball simulator."""

import math
import time

import numpy as np
import pytest

from impulsive_gym.envs.bouncing_ball import BouncingBallEnv, BouncingBallParams, time_to_floor


def exact_impacts(h0, g, e, rest_speed):
    """Impact instants and rebound speeds of a ball dropped from rest at h0, in closed form."""
    v = math.sqrt(2 * g * h0)
    t = math.sqrt(2 * h0 / g)
    times, speeds = [t], [e * v]
    while e * v >= rest_speed:
        v *= e
        t += 2 * v / g
        times.append(t)
        speeds.append(e * v)
    return np.array(times), np.array(speeds)


def run(env, steps, u=0.0):
    """Step with the physical force u [N] (the action is u / u_max)."""
    states = []
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([u / env.u_max]))
        states.append((info["t"], info["state"]["y"], info["state"]["v"]))
    return np.array(states)


def test_apex_ratio_and_flight_time_match_closed_form():
    g, e = 9.81, 0.8
    env = BouncingBallEnv(g=g, e=e)
    env.reset(seed=0, options={"y0": 1.0})
    states = run(env, 600)
    impacts = np.array([ev.t for ev in env.events if ev.kind == "impact"])
    assert len(impacts) >= 10
    # Flight time 2 v / g with v the rebound speed, v read from the sampled state
    # (v(t_s) + g (t_s - t_k) is the speed just after the impact at t_k).
    apexes = []
    for k in range(len(impacts) - 1):
        inside = states[(states[:, 0] > impacts[k]) & (states[:, 0] < impacts[k + 1])]
        if len(inside) == 0:
            break
        t_s, _y_s, v_s = inside[0]
        v_plus = v_s + g * (t_s - impacts[k])
        flight = impacts[k + 1] - impacts[k]
        assert flight == pytest.approx(2 * v_plus / g, rel=1e-9)
        # The apex of the flight, y + v^2 / (2 g), is invariant over the samples of a flight.
        h = inside[:, 1] + inside[:, 2] ** 2 / (2 * g)
        np.testing.assert_allclose(h, h[0], rtol=1e-12)
        apexes.append(h[0])
    apexes = np.array(apexes)
    assert len(apexes) >= 8
    np.testing.assert_allclose(apexes[1:] / apexes[:-1], e**2, rtol=1e-9)
    assert apexes[0] == pytest.approx(e**2 * 1.0, rel=1e-9)  # the first rebound reaches e^2 h0


def test_impact_instants_equal_the_closed_form_sequence():
    p = BouncingBallParams(e=0.7)
    env = BouncingBallEnv(e=0.7)
    env.reset(seed=0, options={"y0": 1.3})
    run(env, 400)
    times, _ = exact_impacts(1.3, p.g, p.e, p.rest_speed)
    np.testing.assert_allclose(env.switch_times, times, rtol=0, atol=1e-12)
    kinds = [ev.kind for ev in env.events]
    assert kinds[-1] == "rest" and env.resting


def test_samples_lie_on_the_parabolas():
    g = 9.81
    env = BouncingBallEnv(g=g)
    env.reset(seed=0, options={"y0": 1.0})
    states = run(env, 300)
    events = [ev for ev in env.events if ev.kind == "impact"]
    starts = [(0.0, 1.0, 0.0)] + [(ev.t, ev.after["y"], ev.after["v"]) for ev in events]
    for t, y, v in states:
        t_s, y_s, v_s = max((s for s in starts if s[0] <= t), key=lambda s: s[0])
        tau = t - t_s
        if env.resting and t >= env.events[-1].t:
            assert (y, v) == (0.0, 0.0)
            continue
        assert y == pytest.approx(y_s + v_s * tau - 0.5 * g * tau**2, abs=1e-12)
        assert v == pytest.approx(v_s - g * tau, abs=1e-12)


def test_any_number_of_impacts_inside_one_sample_period():
    fine = BouncingBallEnv(dt=0.001)
    fine.reset(seed=0, options={"y0": 0.2})
    run(fine, 3000)
    coarse = BouncingBallEnv(dt=3.0)
    coarse.reset(seed=0, options={"y0": 0.2})
    _, _, _, _, info = coarse.step([0.0])
    assert len(info["switch_times"]) > 20  # the whole cascade inside one step
    assert coarse.resting
    np.testing.assert_allclose(coarse.switch_times, fine.switch_times, rtol=0, atol=1e-12)


def test_force_lifts_a_resting_ball_only_above_its_weight():
    m, g = 2.0, 9.81
    env = BouncingBallEnv(m=m, g=g, u_max=2 * m * g)
    env.reset(seed=0, options={"y0": 0.0, "v0": 0.0})
    states = run(env, 100, u=m * g)  # exactly its weight (action 0.5): stays
    assert np.all(states[:, 1:] == 0.0)
    u = 1.5 * m * g
    _, _, _, _, info = env.step([u / env.u_max])
    a = -g + u / m
    assert info["state"]["y"] == pytest.approx(0.5 * a * env.dt**2, rel=1e-12)
    assert [ev.kind for ev in env.events] == ["liftoff"]
    assert env.events[0].t == pytest.approx(100 * env.dt, abs=1e-12)


def test_force_changes_the_flight_parabola():
    m, g, u = 0.5, 9.81, 2.0
    env = BouncingBallEnv(m=m, g=g)
    env.reset(seed=0, options={"y0": 1.0, "v0": 0.5})
    a = -g + u / m
    t_hit = time_to_floor(1.0, 0.5, a)
    assert 1.0 + 0.5 * t_hit + 0.5 * a * t_hit**2 == pytest.approx(0.0, abs=1e-14)
    run(env, 100, u=u)
    assert env.switch_times[0] == pytest.approx(t_hit, abs=1e-12)


def test_resting_ball_stepped_1e5_times_finishes():
    env = BouncingBallEnv()
    env.reset(seed=0, options={"y0": 0.5})
    start = time.perf_counter()
    for _ in range(100_000):
        env.step([0.0])
    assert env.resting and env.y == 0.0 and env.v == 0.0
    assert time.perf_counter() - start < 120  # a hang would never get here


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("e", 1.0),
        ("e", -0.1),
        ("g", 0.0),
        ("m", -1.0),
        ("m", float("nan")),
        ("rest_speed", 0.0),
        ("g", float("inf")),
    ],
)
def test_invalid_parameters_name_the_field_and_value(field, value):
    with pytest.raises(ValueError, match=rf"{field}.*{value}"):
        BouncingBallParams(**{field: value})
    with pytest.raises(ValueError, match=field):
        BouncingBallEnv(**{field: value})


@pytest.mark.parametrize(
    "options", [{"y0": -0.1}, {"y0": float("nan")}, {"v0": float("inf")}, {"height": 1.0}]
)
def test_invalid_reset_options(options):
    env = BouncingBallEnv()
    with pytest.raises(ValueError, match=r"y0|v0|height"):
        env.reset(seed=0, options=options)


def test_time_to_floor_edge_cases():
    assert time_to_floor(0.0, -1.0, -9.81) == 0.0  # on the floor moving down: impact now
    assert time_to_floor(0.0, 2.0, -9.81) == pytest.approx(2 * 2.0 / 9.81, rel=1e-15)
    assert time_to_floor(0.0, 0.0, 1.0) is None
    assert time_to_floor(1.0, 1.0, 5.0) is None  # pushed up harder than gravity
    assert time_to_floor(1.0, -10.0, 5.0) == pytest.approx((10 - math.sqrt(90)) / 5, rel=1e-14)
    assert time_to_floor(2.0, -1.0, 0.0) == 2.0
