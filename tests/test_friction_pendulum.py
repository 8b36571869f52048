"""Tests of the friction pendulum: stick-slip law, exactness, energy, input checks."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from impulsive_gym.envs.friction_pendulum import FrictionPendulumEnv, FrictionPendulumParams

A0, C1, C2 = 0.2, 0.02, 0.01  # the defaults [1/s^2], [rad/s^2], [rad/s^2]


def seed_input(t: float) -> float:
    """The seed's excitation of Sec. 5.2 [rad/s^2]."""
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


def run(env, u_of_t, n_steps, **reset_options):
    """Run an episode; return the inputs (u[k] held over [t_k, t_k+1)) and the states."""
    _, info = env.reset(seed=0, options=reset_options)
    us, states = [], [info["state"]]
    for k in range(n_steps):
        u = u_of_t(k * env.dt)
        _, _, terminated, truncated, info = env.step(u / env.u_max)
        assert not terminated and not truncated
        us.append(info["input"])
        states.append(info["state"])
    return us, states


def mode_of(friction: float, params: FrictionPendulumParams) -> int:
    """Friction mode from the friction force after an event (the defaults have c1 != c2)."""
    if friction == -params.c1:
        return 1
    if friction == params.c2:
        return -1
    return 0


# ----------------------------------------------------------------------------- law


@pytest.mark.parametrize("drive", ["seed", "free"])
def test_velocity_is_zero_at_each_reversal_and_stick(drive):
    env = FrictionPendulumEnv()
    u_of_t = seed_input if drive == "seed" else (lambda t: 0.0)
    run(env, u_of_t, 1200, y0=0.5)
    located = [e for e in env.events if e.kind in ("reversal", "stick")]
    assert len(located) >= 3
    worst = max(abs(e.before["y_dot"]) for e in located)
    assert worst < 1e-8
    assert all(e.after["y_dot"] == 0.0 for e in located)
    assert all(e.impulsive for e in env.events)
    assert env.switch_times == [e.t for e in env.events]


def random_blocks(seed: int, block: float, amplitude: float):
    """A piecewise-constant drive, new random level every ``block`` seconds."""
    levels = np.random.default_rng(seed).uniform(-amplitude, amplitude, 1000)
    return lambda t: float(levels[int(t // block)])


@pytest.mark.parametrize(
    ("drive", "kinds"),
    [(seed_input, {"reversal"}), (random_blocks(3, 2.0, 0.05), {"reversal", "stick", "breakaway"})],
    ids=["seed", "blocks"],
)
def test_friction_opposes_motion(drive, kinds):
    env = FrictionPendulumEnv(dt=0.01)
    us, states = run(env, drive, 2500, y0=0.3)
    assert {e.kind for e in env.events} == kinds
    n_moving = 0
    for k, s in enumerate(states):
        f, v, mode = s["friction"], s["y_dot"], s["mode"]
        assert f * v <= 0.0
        if v > 0.0:
            assert f == -C1 and mode == 1.0
            n_moving += 1
        elif v < 0.0:
            assert f == C2 and mode == -1.0
            n_moving += 1
        elif mode == 0.0:
            # Static friction balances the drive and stays within the limits.
            u = us[k - 1] if k else 0.0
            assert f == pytest.approx(-(u - A0 * math.sin(s["y"])), abs=1e-15)
            assert -C1 <= f <= C2
    assert n_moving > 1000
    for e in env.events:  # each switch: kinetic friction before a located zero of y'
        assert e.after["y_dot"] == 0.0
        if e.kind == "breakaway":
            assert e.before["y_dot"] == 0.0 and -C1 <= e.before["friction"] <= C2
            assert e.after["friction"] in (-C1, C2)
        else:
            assert e.before["friction"] in (-C1, C2) and abs(e.before["y_dot"]) < 1e-12


def test_documented_initial_state_sticks():
    env = FrictionPendulumEnv()
    _, states = run(env, lambda t: 0.0, 1200, y0=0.5)
    sticks = [i for i, e in enumerate(env.events) if e.kind == "stick"]
    assert sticks, [e.kind for e in env.events]
    i = sticks[0]
    stick = env.events[i]
    t_end = env.events[i + 1].t if i + 1 < len(env.events) else env.t
    assert t_end - stick.t > 0.0
    # The documented figures of the class docstring.
    assert [e.kind for e in env.events] == ["reversal", "reversal", "stick"]
    assert stick.t == pytest.approx(21.24, abs=0.005)
    assert stick.after["y"] == pytest.approx(-0.0929, abs=5e-5)
    stuck = [s for k, s in enumerate(states) if stick.t < k * env.dt <= t_end]
    assert len(stuck) > 100
    assert all(s["y"] == stick.after["y"] and s["y_dot"] == 0.0 for s in stuck)
    assert all(s["mode"] == 0.0 for s in stuck)


# ----------------------------------------------------------------------------- exactness


def rk45(mode: int, u: float, t0: float, x0, t1: float) -> np.ndarray:
    """The pendulum in a slip mode, by an independent solver (RK45, tight tolerances)."""
    f = -C1 if mode > 0 else C2

    def rhs(_t, x):
        return [x[1], u + f - A0 * math.sin(x[0])]

    sol = solve_ivp(rhs, (t0, t1), x0, method="RK45", rtol=1e-12, atol=1e-14)
    assert sol.success
    return sol.y[:, -1]


def test_matches_independent_integration_between_events():
    env = FrictionPendulumEnv()
    params = env.nominal_params
    us, states = run(env, seed_input, 1200, y0=0.5)
    assert len(env.events) >= 5
    x = np.array([states[0]["y"], states[0]["y_dot"]])
    mode = int(states[0]["mode"])
    dev_state = dev_event = 0.0
    n_slip = 0
    for k, u in enumerate(us):
        t, t1 = k * env.dt, (k + 1) * env.dt
        for e in (e for e in env.events if t <= e.t <= t1):
            if mode != 0:
                x = rk45(mode, u, t, x, e.t) if e.t > t else x
                dev_event = max(dev_event, abs(x[0] - e.before["y"]), abs(x[1]))
            else:
                assert x[0] == e.before["y"]
            x = np.array([x[0], 0.0])
            mode = mode_of(e.after["friction"], params)
            # The new mode obeys the stick-slip rule at the event's state.
            tau = u - A0 * math.sin(e.after["y"])
            assert {1: tau > C1, -1: tau < -C2, 0: -C2 - 1e-12 <= tau <= C1 + 1e-12}[mode]
            t = e.t
        if mode != 0:
            x = rk45(mode, u, t, x, t1)
            n_slip += 1
        s = states[k + 1]
        assert int(s["mode"]) == mode
        dev_state = max(dev_state, abs(x[0] - s["y"]), abs(x[1] - s["y_dot"]))
    assert n_slip > 1000
    assert dev_state < 1e-8
    assert dev_event < 1e-8


def test_many_mode_changes_in_one_sample_period():
    fine = FrictionPendulumEnv()
    run(fine, lambda t: 0.0, 1200, y0=0.5)
    coarse = FrictionPendulumEnv(dt=60.0)
    _, (_, s1) = run(coarse, lambda t: 0.0, 1, y0=0.5)
    assert [e.kind for e in coarse.events] == [e.kind for e in fine.events]
    np.testing.assert_allclose(
        [e.t for e in coarse.events], [e.t for e in fine.events], rtol=0, atol=1e-8
    )
    assert s1["y"] == pytest.approx(fine.y, abs=1e-8)
    assert s1["y_dot"] == 0.0 and s1["mode"] == 0.0


def test_energy_lost_to_friction_on_each_swing():
    env = FrictionPendulumEnv()
    params = env.nominal_params
    _, states = run(env, lambda t: 0.0, 1200, y0=1.0)
    # Swings from rest to rest: the reset (y' = 0) to the first event, then event to event.
    starts = [(states[0]["y"], int(states[0]["mode"]))]
    starts += [(e.after["y"], mode_of(e.after["friction"], params)) for e in env.events]
    ends = [e.before["y"] for e in env.events]
    n = 0
    worst = 0.0
    for (ya, mode), yb in zip(starts, ends, strict=False):
        if mode == 0:
            continue
        friction_work = (-C1 if mode > 0 else C2) * (yb - ya)
        potential_change = A0 * (1 - math.cos(yb)) - A0 * (1 - math.cos(ya))
        assert friction_work < 0.0
        worst = max(worst, abs(friction_work - potential_change))
        n += 1
    assert n >= 4
    assert worst < 1e-8


# ----------------------------------------------------------------------------- breakaway


@pytest.mark.parametrize("where", ["reset", "after_stick"])
def test_breakaway_threshold(where):
    env = FrictionPendulumEnv()
    if where == "reset":
        env.reset(seed=0, options={"y0": 0.0})
    else:
        run(env, lambda t: 0.0, 600, y0=0.5)  # sticks at t = 21.24 s
    assert env.mode == 0 and env.y_dot == 0.0
    y_stuck = env.y
    gravity = A0 * math.sin(y_stuck)
    n_events = len(env.events)
    below = gravity + C1 * (1 - 1e-9)  # tau = u - a0 sin y just below c1
    states = []
    for _ in range(1000):
        _, _, _, _, info = env.step(below / env.u_max)
        assert info["switch_times"] == []
        states.append(info["state"])
    assert all(s == states[0] for s in states)  # bit-exact: == on floats
    u = info["input"]  # below, as the actuator applies it (u_max * action)
    assert states[0] == {"y": y_stuck, "y_dot": 0.0, "friction": gravity - u, "mode": 0.0}
    assert len(env.events) == n_events
    above = gravity + C1 * (1 + 1e-6)
    _, _, _, _, info = env.step(above / env.u_max)
    e = env.events[-1]
    assert e.kind == "breakaway" and e.t == pytest.approx(env.t - env.dt, abs=1e-12)
    assert info["switch_times"] == [e.t]
    assert e.after["friction"] == -C1 and e.before["y_dot"] == 0.0
    assert info["state"]["mode"] == 1.0 and info["state"]["y_dot"] > 0.0
    assert info["state"]["y"] > y_stuck


def test_breakaway_negative():
    env = FrictionPendulumEnv()
    env.reset(seed=0, options={"y0": 0.0})
    _, _, _, _, info = env.step(-C2 * (1 - 1e-9) / env.u_max)
    assert info["state"]["mode"] == 0.0 and env.events == []
    _, _, _, _, info = env.step(-C2 * (1 + 1e-6) / env.u_max)
    assert env.events[-1].kind == "breakaway" and env.events[-1].after["friction"] == C2
    assert info["state"]["y_dot"] < 0.0 and info["state"]["y"] < 0.0


def test_frictionless_limit_is_conservative():
    env = FrictionPendulumEnv(c1=0.0, c2=0.0)
    _, states = run(env, lambda t: 0.0, 400, y0=0.5)
    energy = [0.5 * s["y_dot"] ** 2 + A0 * (1 - math.cos(s["y"])) for s in states]
    assert max(energy) - min(energy) < 1e-10
    assert {e.kind for e in env.events} == {"reversal"}


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("a0", 0.0),
        ("a0", -1.0),
        ("c1", -0.1),
        ("c2", -1e-3),
        ("a0", math.nan),
        ("c1", math.inf),
        ("c2", -math.inf),
    ],
)
def test_invalid_params_raise(field, value):
    pattern = rf"FrictionPendulumParams\.{field} .*actual value: {value!r}"
    with pytest.raises(ValueError, match=pattern):
        FrictionPendulumParams(**{field: value})
    with pytest.raises(ValueError, match=pattern):
        FrictionPendulumEnv(**{field: value})
    env = FrictionPendulumEnv()
    with pytest.raises(ValueError, match=pattern):
        env.reset(options={"params": {field: value}})


def test_zero_friction_is_valid():
    assert FrictionPendulumParams(c1=0.0, c2=0.0).as_dict() == {"a0": 0.2, "c1": 0.0, "c2": 0.0}


@pytest.mark.parametrize(
    ("options", "shown"),
    [
        ({"y0": math.nan}, "nan"),
        ({"y0": math.inf}, "inf"),
        ({"y_dot0": -math.inf}, "-inf"),
        ({"y0": "0.5"}, "'0.5'"),
        ({"y0": True}, "True"),
        ({"y_0": 0.1}, "y_0"),
    ],
)
def test_bad_reset_options_raise(options, shown):
    env = FrictionPendulumEnv()
    with pytest.raises(ValueError, match=re.escape(shown)):
        env.reset(options=options)


def test_bad_y_ref_raises():
    with pytest.raises(ValueError, match=r"y_ref .*nan"):
        FrictionPendulumEnv(y_ref=math.nan)


@pytest.mark.parametrize(
    "action",
    [math.nan, math.inf, [-math.inf], np.zeros(2), np.zeros((1, 1)), "a"],
    ids=["nan", "inf", "-inf", "shape2", "shape11", "str"],
)
def test_bad_actions_raise(action):
    env = FrictionPendulumEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_out_of_range_action_is_clipped():
    env = FrictionPendulumEnv()
    env.reset(seed=0, options={"y0": 0.0})
    obs, reward, _, _, info = env.step(10.0)
    assert info["input"] == env.u_max == 0.5
    assert obs[1] == np.float32(0.5)
    assert reward == pytest.approx(-(env.y**2 + 0.1 * 0.25) * env.dt, rel=1e-12)
    _, _, _, _, info = env.step(np.array([-3.0], dtype=np.float32))
    assert info["input"] == -0.5


# ----------------------------------------------------------------------------- API


def test_same_seed_same_observations():
    def episode(seed):
        env = FrictionPendulumEnv(noise_std=0.01, randomize={"a0": (0.15, 0.25)})
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs.tobytes()]
        for _ in range(200):
            obs, reward, *_ = env.step(env.action_space.sample())
            out.append(obs.tobytes() + np.float64(reward).tobytes())
        return out

    assert episode(11) == episode(11)
    assert episode(11) != episode(12)


def test_reward_tracks_reference():
    env = FrictionPendulumEnv(y_ref=0.3)
    env.reset(seed=0, options={"y0": 0.3, "y_dot0": 0.0})
    assert env.mode == -1  # a0 sin(0.3) = 0.059 > c2: slips back at u = 0
    _, reward, *_ = env.step(0.0)
    assert reward == pytest.approx(-((env.y - 0.3) ** 2) * env.dt, rel=1e-12)
    assert env.y < 0.3


def test_check_env_and_render():
    from gymnasium.utils.env_checker import check_env

    env = FrictionPendulumEnv(render_mode="rgb_array")
    check_env(env, skip_render_check=True)
    env.reset(seed=0, options={"y0": 0.5})
    env.step(0.6)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert (frame != 255).any()
    env.close()


def test_registered_id():
    import gymnasium as gym

    import impulsive_gym.envs  # noqa: F401  (registers the ids)

    env = gym.make("impulsive/FrictionPendulum-v0", c1=0.03)
    assert env.spec.max_episode_steps == 1200
    assert env.unwrapped.params.c1 == 0.03
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()
