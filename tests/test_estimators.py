"""The annihilation estimator: noise-free exactness, online == batch, chunks, diagnostics."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import impulsive_gym.envs  # noqa: F401
from impulsive_gym.estimators import (
    BSplineFilter,
    EstimatorConfig,
    EstimatorInputError,
    FilterDesignError,
    ModulatingFunction,
    bspline_bank,
    make_estimator,
)
from impulsive_gym.estimators.annihilation import AnnihilationEstimator
from impulsive_gym.estimators.presets import MODELS, check_support, design


def env_samples(env_id, dt, duration, options, action=None):
    env = gym.make(env_id, dt=dt, max_episode_steps=None)
    _, info = env.reset(seed=0, options=options)
    t, y, u = [0.0], [info["y_true"]], []
    for k in range(round(duration / dt)):
        a = 0 if action is None else action(k * dt, env.unwrapped)
        _, _, _, _, info = env.step(a)
        t.append(info["t"])
        y.append(info["y_true"])
        u.append(info["input"])
    u.append(u[-1])
    return np.array(t), np.array(y), np.array(u, dtype=float), env.unwrapped


def pendulum_samples(dt, duration, a0=0.2, c1=0.02, c2=0.01, y0=0.5):
    """The friction pendulum under the seed's continuous input, sampled from one ODE solve."""

    def u_of(t):
        return 0.12 * np.sin(0.2 * t) * np.cos(0.1 * t)

    t_grid = np.arange(round(duration / dt) + 1) * dt
    y = np.empty_like(t_grid)
    t0, x0 = 0.0, np.array([y0, 0.0])
    mode = -1 if a0 * math.sin(y0) > c2 else 1
    while True:
        fric = -c1 if mode > 0 else c2

        def rhs(t, x, fric=fric):
            return [x[1], -a0 * np.sin(x[0]) + fric + u_of(t)]

        def ev(t, x):
            return x[1]

        ev.terminal, ev.direction = True, -mode
        sol = solve_ivp(
            rhs,
            (t0, duration),
            x0,
            method="DOP853",
            rtol=1e-12,
            atol=1e-13,
            events=ev,
            dense_output=True,
        )
        t_end = sol.t_events[0][0] if sol.status == 1 else duration
        sel = (t_grid >= t0) & (t_grid <= t_end)
        y[sel] = sol.sol(t_grid[sel])[0]
        if sol.status != 1:
            return t_grid, y, u_of(t_grid)
        tau = u_of(t_end) - a0 * math.sin(sol.y_events[0][0][0])
        assert not (-c2 <= tau <= c1), "the record must not stick"
        t0, x0, mode = t_end, np.array([sol.y_events[0][0][0], 0.0]), -mode


def thermostat_1khz():
    return env_samples("impulsive/Thermostat-v0", 0.001, 20.0, {"y0": 2.5, "q0": 1})


def ball_1khz():
    return env_samples("impulsive/BouncingBall-v0", 0.001, 3.5, {"y0": 2.0})


def block_1khz():
    return env_samples("impulsive/RockingBlock-v0", 0.001, 3.0, {"theta0": 0.15})


@pytest.mark.parametrize(
    ("model", "make_data", "name", "truth"),
    [
        ("thermostat", thermostat_1khz, "a", 1.3),
        ("bouncing-ball", ball_1khz, "g", 9.81),
        ("rocking-block", block_1khz, "p2", 4.0),
        ("friction-pendulum", lambda: (*pendulum_samples(0.001, 60.0), None), "a0", 0.2),
    ],
)
def test_noise_free_data_at_1_khz_gives_the_parameter_to_1e_4(model, make_data, name, truth):
    t, y, u, env = make_data()
    if env is not None:
        assert len(env.switch_times) >= 3  # the record holds switches the estimator ignores
    est = make_estimator(model, 0.001)
    result = est.run(t, y, u if est.model.uses_input else None, every=1000)
    assert abs(result.final.params[name] / truth - 1) <= 1e-4
    assert result.final.identifiable


def test_ball_with_a_force_gives_g_and_m():
    def force(t, env):
        return np.array([3.0 * math.sin(2.0 * t) / env.u_max])

    t, y, u, _env = env_samples("impulsive/BouncingBall-v0", 0.001, 3.5, {"y0": 2.0}, force)
    est = make_estimator("bouncing-ball", 0.001, with_input=True)
    final = est.run(t, y, u, every=1000).final
    assert final.params["g"] == pytest.approx(9.81, rel=1e-3)
    assert final.params["m"] == pytest.approx(1.0, rel=1e-3)


def test_minors_solve_reaches_the_quartics_minimum_on_noisy_data():
    """Several unknowns: the solve ends at a minimum of phi^T G phi (eq. 41-42).

    On noisy data the residual G phi is not zero, so the test uses the full Hessian
    (Gauss-Newton's matrix alone would call a point of slow progress converged).
    """
    from impulsive_gym.estimators import _kernels as K

    rng = np.random.default_rng(0)
    force = rng.uniform(-1, 1, 300).repeat(10)

    def action(t, env):
        return np.array([force[round(t / env.dt)]])

    t, y, u, _env = env_samples("impulsive/BouncingBall-v0", 0.01, 29.99, {"y0": 5.0}, action)
    y = y + 0.03 * rng.standard_normal(len(y))
    est = make_estimator("bouncing-ball", 0.01, with_input=True, switch_gate=False)
    est.run(t, y, u, every=len(t))
    G = est.accumulator()
    monos = est._iv["monos"].reshape(-1)
    theta, se = np.zeros(2), np.zeros(2)
    w = np.zeros(K.workspace_size(3))
    K.minors_solve(est._G[0].copy(), monos, est._iv["lin_index"].copy(), 100.0, theta, se, w)
    pairs = monos.reshape(-1, 2)
    tt = np.r_[1.0, theta]
    phi = np.array([tt[p] * tt[q] for p, q in pairs])
    jac = np.zeros((len(pairs), 2))
    for b, (p, q) in enumerate(pairs):
        if p:
            jac[b, p - 1] += tt[q]
        if q:
            jac[b, q - 1] += tt[p]
    g = G / np.abs(G).max()
    residual = g @ phi
    gradient = jac.T @ residual  # half the gradient of phi^T g phi, and its Hessian:
    hessian = jac.T @ g @ jac
    for b, (p, q) in enumerate(pairs):
        if p and q:
            hessian[p - 1, q - 1] += residual[b]
            hessian[q - 1, p - 1] += residual[b]
    assert np.all(np.isfinite(theta)) and np.all(np.isfinite(se))
    assert np.linalg.eigvalsh(hessian).min() > 0  # a minimum
    # Newton's step to it is below 1e-9 of theta
    assert np.abs(np.linalg.solve(hessian, gradient)).max() < 1e-9 * np.abs(theta).max()


def noisy_thermostat(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    t, y, _, _ = env_samples("impulsive/Thermostat-v0", 0.02, n * 0.02 - 0.02, {"y0": 2.5, "q0": 0})
    return t, y + rng.normal(0, 0.1, len(y))


def test_online_equals_batch_and_chunks_equal_one_call():
    t, y = noisy_thermostat(3000)
    batch = make_estimator("thermostat", 0.02).run(t, y)
    assert batch.final.gated  # the switch gate's path
    online = make_estimator("thermostat", 0.02)
    running = np.array([online.update(ti, yi).params["a"] for ti, yi in zip(t, y, strict=True)])
    np.testing.assert_allclose(running, batch.params["a"], rtol=1e-10, atol=0)
    chunked = make_estimator("thermostat", 0.02)
    for lo in range(0, len(t), 257):
        last = chunked.run(t[lo : lo + 257], y[lo : lo + 257])
    assert last.final.params == batch.final.params
    np.testing.assert_array_equal(last.params["a"], batch.params["a"][lo:])


@pytest.mark.parametrize("model", MODELS)
def test_mixing_update_and_run_equals_one_batch(model):
    rng = np.random.default_rng(3)
    n = 1500
    t = np.arange(n) * 0.02
    y = np.sin(0.7 * t) + 0.01 * rng.normal(size=n)
    u = np.cos(0.3 * t)
    whole = make_estimator(model, 0.02, dwell=2.0).run(t, y, u)
    mixed = make_estimator(model, 0.02, dwell=2.0)
    # the pencil switches from the modulating rise's signals to the basis in the first block
    assert mixed.n_switch < 300
    out = []
    for lo, hi, online in ((0, 300, True), (300, 800, False), (800, 1100, True), (1100, n, False)):
        if online:
            out += [mixed.update(t[i], y[i], u[i]).params for i in range(lo, hi)]
        else:
            run = mixed.run(t[lo:hi], y[lo:hi], u[lo:hi])
            out += [{k: v[i] for k, v in run.params.items()} for i in range(hi - lo)]
    for name, values in whole.params.items():
        np.testing.assert_allclose([o[name] for o in out], values, rtol=1e-10, atol=0)


@pytest.mark.parametrize("model", MODELS)
def test_the_pencil_is_the_reversed_leibniz_rule_of_the_filtered_signals(model):
    # eq. (22-24): Q_p[r, j] = sum over the terms of group p of
    # c sum_m (-1)^m C(n, m) (s^(e + n - m) h)(t - tau_r) * (alpha_j^(m) g), computed here
    # from the filter bank and the modulating functions on the whole record; the kernel
    # filters the signals alpha_j^(m) g during the rise and the basis g, g cos, g sin after
    # it: the same linear combination, to rounding, before and after the switch.
    rng = np.random.default_rng(4)
    n = 700
    t = np.arange(n) * 0.02
    y = np.sin(0.7 * t) + 0.01 * rng.normal(size=n)
    u = np.cos(0.3 * t)
    est = make_estimator(model, 0.02, dwell=2.0)
    assert est.n_switch < n - 100
    Q = est.pencil(t, y, u)
    cfg, filt = est.config, est.config.filt
    lag = [round(tau / 0.02) for tau in cfg.row_delays]
    groups = ["", *est.unknowns]
    ref = np.zeros_like(Q)
    for term in est.model.terms:
        p = groups.index(term.coef) if isinstance(term.coef, str) else 0
        c = 1.0 if isinstance(term.coef, str) else float(term.coef)
        g = term.evaluate(u, y)
        for j, alpha in enumerate(cfg.alphas):
            for m in range(term.order + 1):
                x = alpha(t, m) * g
                for r, (e, tau) in enumerate(cfg.rows):
                    k = e + term.order - m
                    f = bspline_bank(x, 0.02, filt, [k])[k]
                    shift = lag[cfg.row_delays.index(tau)]
                    f = np.r_[np.zeros(shift), f[: n - shift]]
                    ref[p, r, j] += c * (-1) ** m * math.comb(term.order, m) * f
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(Q, ref, rtol=0, atol=1e-9 * scale)


@pytest.mark.slow
def test_online_equals_batch_on_1e5_samples():
    rng = np.random.default_rng(1)
    t, y, _, _ = env_samples("impulsive/Thermostat-v0", 0.02, 2000.0, {"y0": 2.5, "q0": 0})
    y = y + rng.normal(0, 0.1, len(y))
    assert len(t) > 1e5
    batch = make_estimator("thermostat", 0.02).run(t, y)
    assert batch.final.gated  # the switch gate's path
    online = make_estimator("thermostat", 0.02)
    running = np.array([online.update(ti, yi).params["a"] for ti, yi in zip(t, y, strict=True)])
    np.testing.assert_allclose(running, batch.params["a"], rtol=1e-10, atol=0)


def test_gamma_flags_windows_with_a_switch_and_zeta_gives_its_alpha_ratio():
    t, y, _, env = env_samples("impulsive/Thermostat-v0", 0.001, 12.0, {"y0": 2.5, "q0": 1})
    est = make_estimator("thermostat", 0.001)
    result = est.run(t, y, every=500)
    support = est.config.support
    switches = np.array(env.switch_times)
    near = np.zeros(len(t), bool)
    for ts in switches:
        near |= (t > ts) & (t < ts + support)
    late = t > support
    g = result.gamma
    assert np.max(g[late & ~near]) < 1e-3 * np.max(g[near])
    a1, a2 = est.config.alphas[:2]
    for ts in switches[(switches > support) & (switches < t[-1] - support)]:
        i = np.searchsorted(t, ts + 0.5 * support)
        assert result.zeta[i] == pytest.approx(float(a1(ts) / a2(ts)), rel=1e-3)


def test_nan_samples_are_held_and_counted():
    t, y = noisy_thermostat(1000)
    y[[100, 101, 500]] = np.nan
    final = make_estimator("thermostat", 0.02).run(t, y).final
    assert final.n_missing == 3 and math.isfinite(final.params["a"])


def test_the_seeds_section_4_1_filter_is_longer_than_its_dwell_time():
    # h = ((1 - e^{-1.5 s}) / s)^4: support 6 s, for switches 2-3 s apart.
    config = EstimatorConfig(
        BSplineFilter(4, 1.5),
        (0.0, 0.3),
        (0,),
        (ModulatingFunction.sin_power(2.0, 2), ModulatingFunction.sin_power(2.0, 2)),
    )
    with pytest.raises(FilterDesignError, match=r"support N T \+ tau = 6\.3 s must be shorter"):
        check_support(config, 2.0)
    with pytest.raises(FilterDesignError, match="support"):
        make_estimator("thermostat", 0.02, dwell=2.0, config=config)


def test_preset_design_fits_the_dwell_bound_on_the_grid():
    for order, dt, dwell in ((2, 0.02, 1.0), (3, 0.02, 5.0), (2, 0.005, 0.4)):
        config = design(order, dt, dwell)
        assert config.support < dwell and config.filt.order == order + 1
        config.filt.samples(dt)
    with pytest.raises(FilterDesignError, match="too coarse"):
        design(2, 0.02, 0.1)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: make_estimator("boiler", 0.02), "boiler"),
        (lambda: make_estimator("thermostat", 0.02, known={"b": 1.0}), "'b'"),
        (lambda: make_estimator("thermostat", 0.02, known={"a": 1.3}), "nothing to estimate"),
        (lambda: make_estimator("thermostat", 0.0), "dt"),
        (lambda: make_estimator("rocking-block", 0.01, alpha=2.0), "alpha"),
    ],
)
def test_bad_estimator_arguments(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_data_is_rejected_and_loses_nothing():
    est = make_estimator("thermostat", 0.02)
    t = np.arange(100) * 0.02
    est.run(t, np.sin(t))
    before = est.accumulator()
    with pytest.raises(EstimatorInputError, match=r"uniform.*expected 2\.0"):
        est.run(t, np.sin(t))  # restarts at t = 0 instead of continuing at 2.0 s
    with pytest.raises(EstimatorInputError, match="one length"):
        est.run(t[:3] + 2.0, np.zeros(4))
    np.testing.assert_array_equal(est.accumulator(), before)
    assert est.n_samples == 100
    with pytest.raises(EstimatorInputError, match="needs the input"):
        make_estimator("friction-pendulum", 0.02).run(t, np.zeros(100))


def test_pointwise_eigenvalues_are_exact_on_noise_free_data():
    t, y, _, _ = thermostat_1khz()
    est = make_estimator("thermostat", 0.001)
    result = est.run(t, y, every=1000)
    late = t > est.config.support
    point = result.pointwise[late]
    assert np.isfinite(point).mean() > 0.99
    assert np.nanmedian(point) == pytest.approx(1.3, rel=1e-4)
    # 90 % of the samples give the parameter pointwise to 1e-3 (the rest sit where the
    # pencil degenerates, e.g. at the zeros of alpha_2)
    assert np.nanquantile(np.abs(point / 1.3 - 1), 0.9) < 1e-3


def test_run_equals_update_where_some_accumulators_are_singular():
    # The ball with a force input: while the force is 0, m_inv leaves the accumulator
    # (a singular linear least squares); the rows of one run chunk that are singular
    # must fall back on their own, as the per-sample path does, not the whole chunk.
    rng = np.random.default_rng(5)
    n = 1200
    t = np.arange(n) * 0.01
    y = np.abs(np.sin(2.0 * t)) + 0.01 * rng.normal(size=n)
    u = np.where(t < 5.0, 0.0, np.cos(3.0 * t))
    batch = make_estimator("bouncing-ball", 0.01, with_input=True).run(t, y, u)
    online = make_estimator("bouncing-ball", 0.01, with_input=True)
    running = [online.update(ti, yi, ui).params for ti, yi, ui in zip(t, y, u, strict=True)]
    for name, values in batch.params.items():
        np.testing.assert_allclose([r[name] for r in running], values, rtol=1e-9, atol=0)


def test_reported_and_model_values_are_inverse():
    from impulsive_gym.estimators.presets import model_values, reported_values

    assert reported_values({"g": 9.81, "m_inv": 0.5}) == {"g": 9.81, "m": 2.0}
    assert model_values({"g": 9.81, "m": 2.0}) == {"g": 9.81, "m_inv": 0.5}
    assert reported_values({"m_inv": 0.0}) == {"m": math.inf}
    assert model_values(reported_values({"m_inv": 0.25})) == {"m_inv": 0.25}


def test_a_preset_estimate_of_the_wrong_sign_is_not_identifiable():
    """A ball record that accelerates upwards: g = -1, known to 0.2 %, is not a plant's
    gravity (the presets' unknowns are positive constants)."""
    dt = 0.01
    t = np.arange(1500) * dt
    y = 1.0 + 0.5 * t**2  # y'' = +1: g = -1
    preset = make_estimator("bouncing-ball", dt, switch_gate=False)
    final = preset.run(t, y).final
    assert final.params["g"] == pytest.approx(-1.0, rel=1e-3)
    assert final.rel_stderr["g"] < 0.01
    assert preset.positive and not final.identifiable
    plain = AnnihilationEstimator(preset.model, preset.config, dt)  # no sign known
    assert plain.run(t, y).final.identifiable
