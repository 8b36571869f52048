"""Tests of the rocking block against Housner's closed forms and independent integrations."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from impulsive_gym.envs.rocking_block import RockingBlockEnv, RockingBlockParams

ALPHA = 0.25  # default slenderness [rad]
P = 2.0  # default frequency parameter [rad/s]
R = 1.0 - 1.5 * math.sin(ALPHA) ** 2  # Housner's restitution for ALPHA
G_TAN = 9.81 * math.tan(ALPHA)  # uplift threshold [m/s^2]


def free_rocking(theta0: float, n_steps: int, **kwargs) -> RockingBlockEnv:
    """Release the block from rest at theta0 and let it rock with u = 0."""
    env = RockingBlockEnv(**kwargs)
    env.reset(seed=0, options={"theta0": theta0})
    for _ in range(n_steps):
        env.step(0.0)
    return env


def impacts(env: RockingBlockEnv):
    return [e for e in env.unwrapped.events if e.kind == "impact"]


def half_time(amplitude: float, alpha: float = ALPHA, p: float = P) -> float:
    """Closed-form (quadrature) time from |theta| = amplitude at rest to theta = 0, u = 0.

    t = int_0^A dtheta / sqrt(2 p^2 (cos(alpha - A) - cos(alpha - theta))); with
    theta = A - w^2 and cos(a) - cos(a + w^2) = 2 sin(a + w^2/2) sin(w^2/2) the integrand
    becomes the regular 2 / sqrt(2 p^2 sin(alpha - A + w^2/2) sinc(w^2 / (2 pi))).
    """

    def integrand(w: float) -> float:
        return 2.0 / math.sqrt(
            2 * p * p * math.sin(alpha - amplitude + w * w / 2) * np.sinc(w * w / (2 * math.pi))
        )

    value, err = quad(integrand, 0.0, math.sqrt(amplitude), epsabs=1e-14, epsrel=1e-13)
    assert err < 1e-12
    return value


def amplitude_from_speed(v: float, alpha: float = ALPHA, p: float = P) -> float:
    """Amplitude reached from theta = 0 with speed |v| (energy: cos(a - A) - cos a = v^2/2p^2)."""

    def f(a: float) -> float:
        return 2 * math.sin(alpha - a / 2) * math.sin(a / 2) - v * v / (2 * p * p)

    return brentq(f, 0.0, alpha, xtol=1e-17, rtol=4 * np.finfo(float).eps)


# ----------------------------------------------------------------------- impact law


def test_velocity_ratio_across_every_impact_is_r():
    env = free_rocking(0.6 * ALPHA, 1200)
    hits = impacts(env)
    assert len(hits) > 50  # rocks down to rest: ~90 impacts
    errors = []
    for e in hits:
        assert abs(e.before["theta"]) < 1e-9 and e.after["theta"] == 0.0
        assert e.impulsive
        errors.append(abs(e.after["theta_dot"] / e.before["theta_dot"] - R))
    print(f"max impact ratio error {max(errors):.2e}")
    assert max(errors) < 1e-9
    # The rebound keeps the sign of the approach: the block rocks on to the other side.
    for e1, e2 in itertools.pairwise(hits):
        assert np.sign(e1.before["theta_dot"]) == -np.sign(e2.before["theta_dot"])
    assert env.unwrapped.switch_times == [e.t for e in hits]


def test_explicit_r_is_used():
    env = free_rocking(0.5 * ALPHA, 300, r=0.5)
    hits = impacts(env)
    assert hits
    for e in hits:
        assert e.after["theta_dot"] / e.before["theta_dot"] == pytest.approx(0.5, abs=1e-12)


def test_successive_amplitudes_follow_energy_and_restitution():
    """cos(alpha - A_{n+1}) - cos(alpha) = r^2 (cos(alpha - A_n) - cos(alpha)), u = 0.

    The amplitudes A_n are not read off the samples. A_0 = |theta_0| (released from rest);
    A_{n+1} is found by integrating the Housner equation independently (own right-hand
    side, DOP853 at rtol 1e-13, atol 1e-16) from the env's post-impact state (theta = 0,
    theta_dot = env rebound) to the zero of theta_dot, located by solve_ivp's event
    root finding (accurate to ~1e-13 rad). The relation then checks that the env conserves
    energy between impacts (its approach speed matches the previous amplitude) and applies
    r. The error is relative, |lhs - rhs| / |rhs|, on amplitudes above 1e-4 rad.
    """
    theta0 = 0.6 * ALPHA
    env = free_rocking(theta0, 1200)
    amplitudes = [theta0]
    for e in impacts(env):
        v = e.after["theta_dot"]
        if abs(v) < 1e-2:
            break
        s = math.copysign(1.0, v)

        def rhs(t, x, s=s):
            return [x[1], -P * P * math.sin(s * ALPHA - x[0])]

        def turn(t, x):
            return x[1]

        turn.terminal = True
        sol = solve_ivp(
            rhs, (0.0, 10.0), [0.0, v], method="DOP853", rtol=1e-13, atol=1e-16, events=turn
        )
        amplitudes.append(abs(sol.y_events[0][0][0]))
    assert len(amplitudes) > 20
    a = np.array(amplitudes)
    lhs = np.cos(ALPHA - a[1:]) - math.cos(ALPHA)
    rhs_ = R**2 * (np.cos(ALPHA - a[:-1]) - math.cos(ALPHA))
    rel = np.abs(lhs - rhs_) / np.abs(rhs_)
    print(f"max relative amplitude-relation error {rel.max():.2e}")
    assert rel.max() < 1e-6
    # The tolerance is discriminating: r off by one part in 1e6 would already fail it.
    rhs_off = (R * (1 + 1e-6)) ** 2 * (np.cos(ALPHA - a[:-1]) - math.cos(ALPHA))
    assert (np.abs(lhs - rhs_off) / np.abs(rhs_off)).min() > 1e-6


def test_impact_instants_match_closed_form_quadrature():
    """The impact instants of free rocking from rest, against a solver-free closed form.

    t_1 = T(A_0) and t_{k+1} = t_k + 2 T(A_k), where T is the quadrature time from an
    amplitude down to 0 (see ``half_time``) and A_k is the amplitude that the rebound speed
    v_k = r^k v_1 reaches (energy, solved with brentq): no ODE solver is involved.
    """
    theta0 = 0.55 * ALPHA
    env = free_rocking(theta0, 1200)
    hits = impacts(env)
    v = math.sqrt(2 * P * P * (math.cos(ALPHA - theta0) - math.cos(ALPHA)))
    t_expected = half_time(theta0)
    errors = []
    for k, e in enumerate(hits[:40]):
        errors.append(abs(e.t - t_expected))
        assert abs(e.before["theta_dot"]) == pytest.approx(v * R**k, rel=1e-9)
        v_after = v * R ** (k + 1)
        t_expected += 2 * half_time(amplitude_from_speed(v_after))
    assert len(errors) == 40
    print(f"max impact-time error {max(errors):.2e} s")
    assert max(errors) < 1e-9


def test_quick_return_from_flat_is_not_missed():
    # A stiff block (p = 20 rad/s) leaving theta = 0 slowly comes back after ~3e-6 s,
    # inside the solver's first steps; the impact must still be found (rock-through).
    env = RockingBlockEnv(p=20.0)
    env.reset(seed=0, options={"theta0": 0.0, "theta_dot0": 3e-4})
    env.step(0.0)
    hits = impacts(env)
    assert len(hits) >= 1
    excursion = 2 * 3e-4 / (20.0**2 * math.sin(ALPHA))
    assert hits[0].t == pytest.approx(excursion, rel=1e-6)
    assert hits[0].before["theta_dot"] == pytest.approx(-3e-4, rel=1e-9)


def test_dip_below_zero_inside_one_period_is_an_impact():
    # Falling slowly to theta = 0 while the ground pushes the block back to the right:
    # theta would dip below 0 at ~5e-4 s and be positive again before the period ends,
    # with no sign change of theta between the samples. The dip is an impact.
    env = RockingBlockEnv()
    env.reset(seed=0, options={"theta0": 1e-6, "theta_dot0": -2e-3})
    u = -1.5 * G_TAN  # theta'' = p^2 sin(alpha) / 2 > 0 near theta = 0+
    env.step(u / env.u_max)
    hits = impacts(env)
    assert hits, [e.kind for e in env.events]
    c = 0.5 * P * P * math.sin(ALPHA)
    t_quadratic = (2e-3 - math.sqrt(4e-6 - 2 * c * 1e-6)) / c  # root of 1e-6 - 2e-3 t + c t^2/2
    assert hits[0].t == pytest.approx(t_quadratic, rel=1e-3)
    assert hits[0].before["theta_dot"] == pytest.approx(-2e-3 + c * t_quadratic, rel=1e-3)


# ----------------------------------------------------------------------- tipping


@pytest.mark.parametrize("a, side", [(-1.0, 1.0), (1.0, -1.0)])
def test_ground_pulse_tips_the_block(a, side):
    # Full ground acceleration u = -+5 m/s^2, twice the uplift threshold, held.
    env = RockingBlockEnv()
    env.reset(seed=0, options={"theta0": 0.0, "theta_dot0": 0.0})
    terminated = False
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(a)
        if terminated:
            break
    assert terminated and not truncated
    assert reward == 0.0
    assert env.events[-1].kind == "tip" and not env.events[-1].impulsive
    assert info["state"]["theta"] == side * ALPHA
    assert [e.kind for e in env.events] == ["uplift", "tip"]
    frozen = dict(info["state"])
    _, reward, terminated, _, info = env.step(0.0)
    assert terminated and reward == 0.0 and info["state"] == frozen


@pytest.mark.parametrize("factor, tips", [(1.01, True), (0.99, False)])
def test_initial_speed_tips_iff_energy_suffices(factor, tips):
    # From theta = 0 the block reaches |theta| = alpha iff theta_dot0^2 > 2 p^2 (1 - cos a).
    v = factor * math.sqrt(2 * P * P * (1 - math.cos(ALPHA)))
    env = RockingBlockEnv()
    env.reset(seed=0, options={"theta0": 0.0, "theta_dot0": v})
    terminated = False
    for _ in range(300):
        _, _, terminated, _, _ = env.step(0.0)
        if terminated:
            break
    assert terminated is tips
    kinds = [e.kind for e in env.events]
    assert ("tip" in kinds) is tips
    if not tips:
        assert "impact" in kinds


# ----------------------------------------------------------------------- rest and uplift


def test_rest_below_threshold_does_not_move():
    # u_max = g tan(alpha): every action gives |u| <= threshold, a = +-1 exactly on it.
    env = RockingBlockEnv(u_max=G_TAN)
    env.reset(seed=1, options={"theta0": 0.0})
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, 1000)
    actions[:2] = [1.0, -1.0]  # exactly at the threshold: still at rest
    for a in actions:
        _, reward, terminated, _, info = env.step(a)
        assert reward == 1.0 and not terminated
        assert abs(info["input"]) <= G_TAN
    assert {env.step(1.0)[4]["input"], env.step(-1.0)[4]["input"]} == {G_TAN, -G_TAN}
    assert info["state"] == {"theta": 0.0, "theta_dot": 0.0}
    assert env.events == []


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_uplift_above_threshold_on_documented_side(sign):
    env = RockingBlockEnv()
    env.reset(seed=1, options={"theta0": 0.0})
    u = sign * G_TAN * (1 + 1e-3)
    for _ in range(5):
        _, _, _, _, info = env.step(u / env.u_max)
    assert info["input"] == pytest.approx(u, rel=1e-15)
    theta = info["state"]["theta"]
    # u > g tan(alpha) lifts to theta < 0, u < -g tan(alpha) to theta > 0.
    assert np.sign(theta) == -sign and abs(theta) > 0
    assert [e.kind for e in env.events] == ["uplift"]
    assert env.events[0].t == 0.0


@pytest.mark.parametrize("a", [1.0, -1.0])
def test_one_ulp_above_threshold_is_consistent(a):
    # |u| > g tan(alpha) by one ulp: whether the block lifts is decided by the sign of the
    # flow's own acceleration at theta = 0, so it either stays flat or lifts to the
    # documented side; it never enters the wrong side (an endless impact/rest/uplift loop).
    # For this alpha, -p^2 (sin(alpha) + (u/g) cos(alpha)) rounds to the wrong sign on both
    # sides (found by a scan; about 1 alpha in 6 does this for u one ulp above g tan(alpha)).
    alpha = 0.2005025125628141
    u_max = math.nextafter(9.81 * math.tan(alpha), math.inf)
    env = RockingBlockEnv(alpha=alpha, u_max=u_max)
    env.reset(seed=0, options={"theta0": 0.0})
    start = time.perf_counter()
    for _ in range(20):
        _, _, _, _, info = env.step(a)
    assert time.perf_counter() - start < 1.0
    assert info["state"]["theta"] * a <= 0.0
    assert not [e for e in env.events if e.kind == "impact"]


def test_free_rocking_comes_to_rest_and_stays():
    env = RockingBlockEnv()
    env.reset(seed=2)
    start = time.perf_counter()
    rest_step = None
    for k in range(10_000):
        _, _, terminated, _, info = env.step(0.0)
        assert not terminated
        if rest_step is None and env.events and env.events[-1].kind == "rest":
            rest_step = k
    elapsed = time.perf_counter() - start
    assert rest_step is not None and rest_step < 3000
    assert info["state"] == {"theta": 0.0, "theta_dot": 0.0}
    rest = [e for e in env.events if e.kind == "rest"]
    assert len(rest) == 1
    assert abs(rest[0].before["theta_dot"]) < 1e-4 and not rest[0].impulsive
    assert env.events[-1] is rest[0]
    assert elapsed < 5.0


# ----------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, name, shown",
    [
        ({"alpha": 0.0}, "alpha", "0.0"),
        ({"alpha": -0.1}, "alpha", "-0.1"),
        ({"alpha": math.pi / 2}, "alpha", repr(math.pi / 2)),
        ({"r": 1.5}, "r", "1.5"),
        ({"r": -0.1}, "r", "-0.1"),
        ({"p": float("nan")}, "p", "nan"),
        ({"p": 0.0}, "p", "0.0"),
        ({"g": -9.81}, "g", "-9.81"),
        ({"rest_speed": 0.0}, "rest_speed", "0.0"),
        ({"alpha": 1.2}, "alpha", "1.2"),  # Housner's r < 0: r must be given
    ],
)
def test_invalid_params_raise(kwargs, name, shown):
    with pytest.raises(ValueError, match=name) as excinfo:
        RockingBlockParams(**kwargs)
    assert shown in str(excinfo.value)
    with pytest.raises(ValueError, match=name):
        RockingBlockEnv(**kwargs)


def test_housner_r_and_explicit_r_for_wide_block():
    assert RockingBlockParams().r == pytest.approx(R, abs=1e-15)
    assert isinstance(RockingBlockParams().r, float)
    with pytest.raises(ValueError, match=r"alpha = 1\.2.*r = 1 - 1\.5"):
        RockingBlockParams(alpha=1.2)
    assert RockingBlockParams(alpha=1.2, r=0.1).r == 0.1
    # r derived from alpha follows a change of alpha; an explicit r is kept.
    assert RockingBlockParams().replace(alpha=0.3).r == pytest.approx(1 - 1.5 * math.sin(0.3) ** 2)
    assert RockingBlockParams(r=0.7).replace(alpha=0.3).r == 0.7


def test_randomized_alpha_keeps_housner_law():
    env = RockingBlockEnv(randomize={"alpha": (0.2, 0.3)})
    for seed in range(3):
        _, info = env.reset(seed=seed)
        par = info["params"]
        assert 0.2 <= par["alpha"] <= 0.3
        assert par["r"] == pytest.approx(1 - 1.5 * math.sin(par["alpha"]) ** 2, abs=1e-15)
        assert 0.3 * par["alpha"] <= abs(info["state"]["theta"]) <= 0.6 * par["alpha"]


@pytest.mark.parametrize(
    "options, shown",
    [
        ({"theta0": 0.25}, "0.25"),
        ({"theta0": -0.3}, "-0.3"),
        ({"theta0": float("nan")}, "nan"),
        ({"theta_dot0": float("inf")}, "inf"),
        ({"theta0": "0.1"}, "'0.1'"),
        ({"theta": 0.1}, "theta"),
    ],
)
def test_bad_reset_options_raise(options, shown):
    env = RockingBlockEnv()
    with pytest.raises(ValueError) as excinfo:
        env.reset(seed=0, options=options)
    assert shown in str(excinfo.value)


@pytest.mark.parametrize("action", [float("nan"), float("inf"), [1.0, 2.0], np.zeros((1, 1))])
def test_bad_actions_raise(action):
    env = RockingBlockEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_out_of_range_action_is_clipped():
    env = RockingBlockEnv()
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.array([100.0], dtype=np.float32))
    assert info["input"] == 5.0 == env.u_max
    assert obs[1] == np.float32(5.0)
    _, _, _, _, info = env.step(-1e9)
    assert info["input"] == -5.0
    _, _, _, _, info = env.step([0.25])  # normalised: u = u_max a
    assert info["input"] == 1.25


# ----------------------------------------------------------------------- API


def test_same_seed_same_observations():
    def run() -> bytes:
        env = RockingBlockEnv(noise_std=1e-3)
        env.action_space.seed(7)
        obs, _ = env.reset(seed=123)
        chunks = [obs.tobytes()]
        for _ in range(200):
            obs, _, terminated, _, _ = env.step(env.action_space.sample())
            chunks.append(obs.tobytes())
            if terminated:
                obs, _ = env.reset()
                chunks.append(obs.tobytes())
        return b"".join(chunks)

    first, second = run(), run()
    assert first == second
    env = RockingBlockEnv(noise_std=1e-3)
    other, _ = env.reset(seed=124)
    assert other.tobytes() != first[: other.nbytes]


def test_starting_state_distribution():
    env = RockingBlockEnv()
    thetas = [env.reset(seed=s)[1]["state"]["theta"] for s in range(40)]
    assert all(0.3 * ALPHA <= abs(t) <= 0.6 * ALPHA for t in thetas)
    assert any(t > 0 for t in thetas) and any(t < 0 for t in thetas)
    _, info = env.reset(seed=0, options={"theta0": 0.1})
    assert info["state"] == {"theta": 0.1, "theta_dot": 0.0}


def test_reward_and_observation():
    env = RockingBlockEnv()
    env.reset(seed=0, options={"theta0": 0.1})
    obs, reward, _, _, info = env.step(0.25)
    theta = info["state"]["theta"]
    assert reward == pytest.approx(1 - (theta / ALPHA) ** 2, abs=1e-15)
    assert obs.dtype == np.float32 and obs.shape == (3,)
    assert obs[0] == np.float32(theta) and obs[1] == np.float32(1.25)
    assert obs[2] == np.float32(0.01) and info["y_true"] == theta


def test_render_draws_the_tilted_block():
    pytest.importorskip("pygame")
    env = RockingBlockEnv(render_mode="rgb_array")
    env.reset(seed=0, options={"theta0": 0.2})
    env.step(-0.6)
    frame = env.render()
    assert frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    assert (frame != 255).any()
    env.close()
    assert RockingBlockEnv.metadata["render_fps"] == 100
