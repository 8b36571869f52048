"""Tests of the Taylor-series kernels: accuracy against solve_ivp, single env = vector rows."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from impulsive_gym.envs import _taylor as T
from impulsive_gym.envs._ode import integrate_segment
from impulsive_gym.envs.friction_pendulum import FrictionPendulumEnv
from impulsive_gym.envs.rocking_block import RockingBlockEnv

# --------------------------------------------------------------------- references


def ivp_pendulum(y, v, mode, accel, a0, t0, t1):
    """The pendulum segment as the env integrated it before: DOP853 at rtol 1e-12."""

    def rhs(_t, x):
        return np.array([x[1], accel - a0 * math.sin(x[0])])

    def velocity(_t, x):
        return x[1]

    seg = integrate_segment(rhs, t0, np.array([y, v]), t1, events=[(velocity, -mode)])
    return seg.t, float(seg.x[0]), float(seg.x[1]), seg.event is not None


def ivp_block(theta, theta_dot, side, alpha, p2, ug, t0, t1):
    """The block segment as the env integrated it before (phi = pivot - theta form)."""
    pivot = side * alpha

    def rhs(_t, x):
        phi = pivot - x[0]
        return np.array([x[1], -p2 * (math.sin(phi) + ug * math.cos(phi))])

    if theta == 0.0:

        def back_to_zero(t, x):
            return side * theta_dot if t <= t0 else side * x[0] / (t - t0)
    else:

        def back_to_zero(_t, x):
            return side * x[0]

    def tip(_t, x):
        return side * x[0] - alpha

    x0 = np.array([theta, theta_dot])
    seg = integrate_segment(rhs, t0, x0, t1, events=((back_to_zero, -1), (tip, 1)))
    event = T.EVENT_NONE if seg.event is None else (T.EVENT_IMPACT, T.EVENT_TIP)[seg.event]
    return seg.t, float(seg.x[0]), float(seg.x[1]), event


def block_bc(side, alpha, p2, ug):
    pivot = side * alpha
    s_p, c_p = math.sin(pivot), math.cos(pivot)
    return p2 * (c_p - ug * s_p), -p2 * (s_p + ug * c_p)


def random_pendulum_segment(rng, dt):
    a0 = rng.uniform(0.1, 1.0)
    c1, c2 = rng.uniform(0.0, 0.05, 2)
    u = rng.uniform(-0.6, 0.6)
    y = rng.uniform(-3.0, 3.0)
    case = rng.random()
    if case < 0.3:  # a slip from rest, the mode given by the stick-slip rule
        tau = u - a0 * math.sin(y)
        mode = 1 if tau - c1 > 0 else -1 if tau + c2 < 0 else 0
        return None if mode == 0 else (y, 0.0, mode, u + (-c1 if mode > 0 else c2), a0)
    mode = int(rng.choice([-1, 1]))
    accel = u + (-c1 if mode > 0 else c2)
    decel = -mode * (accel - a0 * math.sin(y))
    if case < 0.65 and decel > 0.0:  # slow and braked: comes to rest about within dt
        v = mode * decel * dt * rng.uniform(0.0, 2.0)
    else:
        v = mode * rng.uniform(0.0, 2.0)
    return (y, v, mode, accel, a0) if v != 0.0 else None


def random_block_segment(rng, dt):
    p = rng.uniform(1.0, 5.0)
    alpha = rng.uniform(0.1, 0.4)
    ug = rng.uniform(-0.5, 0.5)
    case = rng.random()
    if case < 0.2:  # leaving theta = 0 after an impact
        theta_dot = rng.uniform(-0.3, 0.3) * p
        return 0.0, theta_dot, math.copysign(1.0, theta_dot), alpha, p * p, ug
    side = float(rng.choice([-1.0, 1.0]))
    speed = rng.uniform(0.0, 0.3) * p
    if case < 0.45:  # falling to theta = 0 about within the period
        d, theta_dot = speed * dt * rng.uniform(0.0, 2.0), -side * speed
    elif case < 0.7:  # rising to |theta| = alpha about within the period
        d, theta_dot = alpha - speed * dt * rng.uniform(0.0, 2.0), side * speed
    else:
        d, theta_dot = rng.uniform(0.05, 0.95) * alpha, rng.uniform(-0.2, 0.2) * p
    d = min(max(d, 1e-9), 0.999 * alpha)
    return side * d, theta_dot, side, alpha, p * p, ug


# --------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("dt", [0.05, 0.25])
def test_pendulum_flow_matches_solve_ivp(dt):
    rng = np.random.default_rng(1)
    worst = Counter()
    n_events = n_segments = 0
    for _ in range(300):
        seg = random_pendulum_segment(rng, dt)
        if seg is None:
            continue
        y, v, mode, accel, a0 = seg
        t0 = float(rng.integers(0, 400)) * 0.05
        t_r, y_r, v_r, hit_r = ivp_pendulum(y, v, mode, accel, a0, t0, t0 + dt)
        t_m, y_m, v_m, hit_m = T.pendulum_flow(y, v, mode, accel, a0, t0, t0 + dt)
        assert hit_m == hit_r
        n_segments += 1
        n_events += hit_m
        if hit_m:
            worst["t_event"] = max(worst["t_event"], abs(t_m - t_r))
            worst["y_event"] = max(worst["y_event"], abs(y_m - y_r))
            assert abs(v_m) < 1e-13
        else:
            assert t_m == t0 + dt
            worst["y"] = max(worst["y"], abs(y_m - y_r))
            worst["y_dot"] = max(worst["y_dot"], abs(v_m - v_r))
    print(dict(worst), n_events, n_segments)
    assert n_events >= 10 and n_segments - n_events >= 100
    assert worst["y"] < 1e-11 and worst["y_dot"] < 1e-11 and worst["y_event"] < 1e-11
    assert worst["t_event"] < 1e-10


@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_block_flow_matches_solve_ivp(dt):
    rng = np.random.default_rng(2)
    worst = Counter()
    kinds = Counter()
    for _ in range(300):
        theta, theta_dot, side, alpha, p2, ug = random_block_segment(rng, dt)
        t0 = float(rng.integers(0, 1000)) * 0.01
        ref = ivp_block(theta, theta_dot, side, alpha, p2, ug, t0, t0 + dt)
        b, c = block_bc(side, alpha, p2, ug)
        got = T.block_flow(theta, theta_dot, side, alpha, b, c, t0, t0 + dt)
        assert got[3] == ref[3]
        kinds[got[3]] += 1
        if got[3] == T.EVENT_NONE:
            assert got[0] == t0 + dt
            worst["theta"] = max(worst["theta"], abs(got[1] - ref[1]))
            worst["theta_dot"] = max(worst["theta_dot"], abs(got[2] - ref[2]))
        else:
            worst["t_event"] = max(worst["t_event"], abs(got[0] - ref[0]))
            worst["theta_event"] = max(worst["theta_event"], abs(got[1] - ref[1]))
            # The rate at the event differs by the acceleration times the instants' gap.
            worst["theta_dot_event"] = max(worst["theta_dot_event"], abs(got[2] - ref[2]))
    print(dict(worst), dict(kinds))
    assert kinds[T.EVENT_NONE] >= 50
    assert kinds[T.EVENT_IMPACT] >= 10 and kinds[T.EVENT_TIP] >= 10
    assert worst["theta"] < 1e-11 and worst["theta_dot"] < 1e-11
    assert worst["theta_event"] < 1e-11 and worst["theta_dot_event"] < 1e-9
    assert worst["t_event"] < 1e-10


def test_long_segments_against_a_high_precision_reference():
    # Over 5 s DOP853 at rtol 1e-12 drifts by ~1e-11 (and at its floor rtol 2.3e-14 by
    # ~1e-12); the series stays within ~1e-14 of a 20-digit mpmath solution.
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 20
    for y, v, accel, a0 in [(1.0, 2.0, 0.3, 0.5), (-2.5, 1.8, 0.1, 0.7)]:
        sol = mp.odefun(
            lambda _t, z, accel=accel, a0=a0: [z[1], accel - a0 * mp.sin(z[0])],
            0,
            [mp.mpf(y), mp.mpf(v)],
            tol=mp.mpf(10) ** -18,
        )
        exact = [float(q) for q in sol(5)]
        t_m, y_m, v_m, hit = T.pendulum_flow(y, v, 1, accel, a0, 0.0, 5.0)
        assert not hit and t_m == 5.0
        _, y_r, v_r, _ = ivp_pendulum(y, v, 1, accel, a0, 0.0, 5.0)
        error_taylor = max(abs(y_m - exact[0]), abs(v_m - exact[1]))
        error_ivp = max(abs(y_r - exact[0]), abs(v_r - exact[1]))
        print(error_taylor, error_ivp)
        assert error_taylor < 1e-13 < error_ivp


def majorant_coefficients(n):
    """Taylor coefficients of Y = -ln(1 - sin s), the solution of Y'' = e^Y, Y(0)=0, Y'(0)=1."""
    y = [0.0, 1.0]
    e = [1.0]  # e^Y
    for k in range(n):
        if k:
            e.append(sum(j * y[j] * e[k - j] for j in range(1, k + 1)) / k)
        y.append(e[k] / ((k + 1) * (k + 2)))
    return y


def test_documented_error_bound():
    y = majorant_coefficients(80)
    # Y(s) = -ln(1 - sin s): check the recurrence against the closed form.
    s = 0.3
    assert sum(c * s**k for k, c in enumerate(y)) == pytest.approx(-math.log(1 - math.sin(s)))
    k0 = T.ORDER + 1
    tail_x = sum(y[k] * T.THETA**k for k in range(k0, len(y)))
    tail_v = sum(k * y[k] * T.THETA ** (k - 1) for k in range(k0, len(y)))
    print(tail_x, tail_v)
    assert tail_x < 5e-17 and tail_v < 6.5e-15  # the module docstring's 4.6e-17, 6.0e-15


def test_one_substep_error_is_inside_the_bound():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40
    y_major = majorant_coefficients(80)
    k0 = T.ORDER + 1
    bound_x = sum(y_major[k] * T.THETA**k for k in range(k0, len(y_major)))
    bound_v = sum(k * y_major[k] * T.THETA ** (k - 1) for k in range(k0, len(y_major)))
    rng = np.random.default_rng(4)
    for _ in range(10):
        x0, v0 = rng.uniform(-3, 3), rng.uniform(-2, 2)
        a, b, c = rng.uniform(-0.6, 0.6), rng.uniform(-5, 5), rng.uniform(-5, 5)
        lam = max(math.sqrt(abs(a) + math.sqrt(b * b + c * c)), abs(v0))
        h = T.THETA / lam
        x_h, v_h = T.step(x0, v0, a, b, c, h)
        # The same recurrence in 40 digits to order 60: the exact value to ~1e-30.
        xs = [mp.mpf(x0), mp.mpf(v0)]
        sn, cs = [mp.sin(xs[0])], [mp.cos(xs[0])]
        xs.append((a + b * sn[0] + c * cs[0]) / 2)
        for k in range(1, 59):
            sn.append(sum(j * xs[j] * cs[k - j] for j in range(1, k + 1)) / k)
            cs.append(-sum(j * xs[j] * sn[k - j] for j in range(1, k + 1)) / k)
            xs.append((b * sn[k] + c * cs[k]) / ((k + 1) * (k + 2)))
        hh = mp.mpf(h)
        x_exact = sum(q * hh**k for k, q in enumerate(xs))
        v_exact = sum(k * q * hh ** (k - 1) for k, q in enumerate(xs) if k)
        rounding = 4e-16 * (1 + abs(x0))
        assert abs(x_h - float(x_exact)) <= bound_x + rounding
        assert abs(v_h - float(v_exact)) <= lam * bound_v + 4e-16 * (1 + lam)


def test_quick_return_and_touch_and_go_are_found():
    # A block on its right corner falling slowly to theta = 0 while the ground pushes it
    # back: theta dips below 0 (an impact at ~5e-4 s) and would be positive again at the
    # end of the 0.01 s sub-step, with the velocity changing sign inside it.
    alpha, p2 = 0.25, 4.0
    ug = -1.5 * math.tan(alpha)
    b, c = block_bc(1.0, alpha, p2, ug)
    theta0, theta_dot0 = 1e-6, -2e-3
    x_h, v_h = T.step(theta0, theta_dot0, 0.0, b, c, 0.01)
    assert x_h > 0.0 and v_h > 0.0  # no sign change of theta at the end
    t, theta, theta_dot, event = T.block_flow(theta0, theta_dot0, 1.0, alpha, b, c, 0.0, 0.01)
    assert event == T.EVENT_IMPACT
    # theta = theta0 + v0 t + c t^2 / 2 + O(t^3): the first root of the quadratic
    tq = (-theta_dot0 - math.sqrt(theta_dot0**2 - 2 * c * theta0)) / c
    assert t == pytest.approx(tq, rel=1e-3)
    assert abs(theta) < 1e-18 and theta_dot < 0.0
    ref = ivp_block(theta0, theta_dot0, 1.0, alpha, p2, ug, 0.0, 0.01)
    assert ref[3] == T.EVENT_IMPACT and abs(ref[0] - t) < 1e-12


# --------------------------------------------------------------------- single = vector


def _events_of(events, i):
    return [e for j, e in events if j == i]


def _step_all(envs, actions):
    """Step each single env with its action: (its event count before, the inputs held)."""
    marks = [len(e.events) for e in envs]
    u = [e.step(np.array([a], np.float32))[4]["input"] for e, a in zip(envs, actions, strict=True)]
    return marks, np.array(u)


def _assert_same_events(envs, marks, events, kinds):
    """Each env's new events equal the vector call's for it; their kinds are counted."""
    for i, env in enumerate(envs):
        mine = _events_of(events, i)
        assert env.events[marks[i] :] == mine
        kinds.update(e.kind for e in mine)


def test_vector_pendulum_equals_single_envs():
    n, steps = 8, 1500
    rng = np.random.default_rng(7)
    envs = []
    for i in range(n):
        env = FrictionPendulumEnv(
            randomize={"a0": (0.1, 1.0), "c1": (0.0, 0.05), "c2": (0.0, 0.05)},
            u_max=float(rng.uniform(0.1, 0.6)),
        )
        options = {"y_dot0": float(rng.uniform(-1, 1))} if i % 3 == 0 else None
        env.reset(seed=int(rng.integers(1 << 30)), options=options)
        envs.append(env)

    def column(name):
        return np.array([getattr(e, name) for e in envs])

    y, y_dot, mode, friction = (column(a) for a in ("y", "y_dot", "mode", "friction"))
    a0, c1, c2 = (np.array([getattr(e.params, f) for e in envs]) for f in ("a0", "c1", "c2"))
    kinds = Counter()
    for k in range(steps):
        # Alternating strong and weak drives: slips, reversals, sticks and breakaways.
        actions = rng.uniform(-1, 1, n) * (0.1 if (k // 100) % 2 else 1.0)
        marks, u = _step_all(envs, actions)
        y, y_dot, mode, friction, events = T.advance_pendulum(
            y, y_dot, mode, friction, a0, c1, c2, u, k * envs[0].dt, (k + 1) * envs[0].dt
        )
        assert np.array_equal(y, column("y")) and np.array_equal(y_dot, column("y_dot"))
        assert np.array_equal(mode, column("mode"))
        assert np.array_equal(friction, column("friction"))
        _assert_same_events(envs, marks, events, kinds)
    print(dict(kinds))
    assert kinds["reversal"] >= 50 and kinds["stick"] >= 10 and kinds["breakaway"] >= 10


def test_vector_block_equals_single_envs():
    n, steps = 8, 1500
    rng = np.random.default_rng(8)
    envs = []
    for i in range(n):
        env = RockingBlockEnv(
            randomize={"p": (1.5, 5.0), "alpha": (0.15, 0.35)},
            u_max=float(rng.uniform(1.0, 6.0)),
        )
        options = {"theta0": 0.0} if i % 4 == 0 else None  # some start flat, at rest
        env.reset(seed=int(rng.integers(1 << 30)), options=options)
        envs.append(env)

    def column(name):
        return np.array([getattr(e, name) for e in envs])

    theta, theta_dot, tipped = column("theta"), column("theta_dot"), column("tipped")
    params = {
        f: np.array([getattr(e.params, f) for e in envs])
        for f in ("alpha", "p", "r", "g", "rest_speed")
    }
    kinds = Counter()
    for k in range(steps):
        # Calm stretches (the blocks rock down to rest) and strong pushes (uplift, tip).
        if k % 50 == 0:
            push = rng.choice([-1.0, 1.0], n)
        actions = push if (k // 50) % 5 == 4 else rng.uniform(-0.3, 0.3, n)
        marks, u = _step_all(envs, actions)
        theta, theta_dot, tipped, events = T.advance_block(
            theta, theta_dot, tipped, *params.values(), u, k * 0.01, (k + 1) * 0.01
        )
        assert np.array_equal(theta, column("theta"))
        assert np.array_equal(theta_dot, column("theta_dot"))
        assert np.array_equal(tipped, column("tipped"))
        _assert_same_events(envs, marks, events, kinds)
    print(dict(kinds))
    assert kinds["impact"] >= 100 and kinds["rest"] >= 1 and kinds["uplift"] >= 1
    assert kinds["tip"] >= 1


def test_vector_helpers_take_per_env_times_and_an_active_mask():
    rng = np.random.default_rng(9)
    n = 6
    t0 = rng.integers(0, 100, n) * 0.05
    y, y_dot = rng.uniform(-1, 1, n), rng.uniform(-0.5, 0.5, n)
    mode = np.sign(y_dot).astype(np.int64)
    friction = np.where(mode > 0, -0.02, 0.01)
    u = rng.uniform(-0.5, 0.5, n)
    active = np.array([True, False, True, True, False, True])
    out = T.advance_pendulum(y, y_dot, mode, friction, 0.2, 0.02, 0.01, u, t0, t0 + 0.05, active)
    for i in range(n):
        one = T.advance_pendulum(
            y[i : i + 1],
            y_dot[i : i + 1],
            mode[i : i + 1],
            friction[i : i + 1],
            0.2,
            0.02,
            0.01,
            u[i],
            t0[i],
            t0[i] + 0.05,
        )
        if active[i]:
            assert [a[0] for a in one[:4]] == [a[i] for a in out[:4]]
            assert [e for _, e in one[4]] == _events_of(out[4], i)
        else:
            assert (out[0][i], out[1][i], out[2][i], out[3][i]) == (
                y[i],
                y_dot[i],
                mode[i],
                friction[i],
            )
            assert not _events_of(out[4], i)
    theta = rng.uniform(-0.1, 0.1, n)
    out = T.advance_block(theta, 0.0, False, 0.25, 2.0, 0.9, 9.81, 1e-4, 0.0, t0, t0 + 0.01, active)
    assert np.array_equal(out[0][~active], theta[~active])
    assert np.all(out[0][active] != theta[active])
    assert out[1].shape == (n,) and out[2].dtype == bool


def test_periods_with_more_events_than_the_buffers_hold(monkeypatch):
    # 20 s periods of a stiff pendulum: a dozen reversals in one, more than the
    # single env's buffer and the vector helper's first buffer hold; both run the period
    # again with a larger buffer, to the same bits as with one large enough at once.
    def pendulum(capacity):
        env = FrictionPendulumEnv(a0=9.0, c1=0.01, c2=0.02, dt=20.0, u_max=0.1)
        env.reset(options={"y0": 2.5})
        env._event_buffer = T.event_buffer(capacity)
        return env

    small, large = pendulum(1), pendulum(1000)
    y, y_dot, mode, friction = np.array([small.y]), 0.0, small.mode, small.friction
    p = small.params
    most = 0
    for k in range(3):
        marks, u = _step_all([small, large], [0.5, 0.5])
        assert small.events == large.events
        assert (small.y, small.y_dot, small.mode) == (large.y, large.y_dot, large.mode)
        most = max(most, len(small.events) - marks[0])
        with monkeypatch.context() as m:
            m.setattr(T, "EVENT_CAPACITY", 1)
            y, y_dot, mode, friction, events = T.advance_pendulum(
                y, y_dot, mode, friction, p.a0, p.c1, p.c2, u[0], 20.0 * k, 20.0 * (k + 1)
            )
        assert (y[0], y_dot[0], mode[0], friction[0]) == (
            small.y,
            small.y_dot,
            small.mode,
            small.friction,
        )
        assert [e for _, e in events] == small.events[marks[0] :]
    print(most, len(small.events))
    assert most > T.EVENT_CAPACITY and len(small._event_buffer) >= most
