"""Stage 2: the segment models, the output-error fit, detection, the baselines and the CRLB."""

import math

import numpy as np
import pytest

from impulsive_gym.envs.rollout import rollout
from impulsive_gym.estimators import identify, segments
from impulsive_gym.estimators.identify import SUPPORT_LADDER
from impulsive_gym.estimators.presets import (
    DESIGN,
    SWITCH_GATE,
    design,
    make_estimator,
    model_description,
)
from impulsive_gym.estimators.refine import (
    RefineError,
    crlb,
    fit_segments,
    naive_fit,
    oracle_fit,
    switch_time_crlb,
)
from impulsive_gym.estimators.segments import pack, reduced, segment_model, simulate
from impulsive_gym.estimators.switching import (
    OnlineSwitchDetector,
    detect_switches,
    estimate_noise_std,
    velocity_reversals,
)

TRUTH = {"thermostat": 1.3, "bouncing-ball": 9.81, "rocking-block": 4.0, "friction-pendulum": 0.2}
NAME = {"thermostat": "a", "bouncing-ball": "g", "rocking-block": "p2", "friction-pendulum": "a0"}
ENV = {
    "thermostat": ("impulsive/Thermostat-v0", None),
    "bouncing-ball": ("impulsive/BouncingBall-v0", {"y0": 10.0}),
    "rocking-block": ("impulsive/RockingBlock-v0", {"theta0": 0.15}),
    "friction-pendulum": ("impulsive/FrictionPendulum-v0", {"y0": 0.5}),
}
DWELL = {"thermostat": 1.0, "bouncing-ball": 0.9, "rocking-block": 0.8, "friction-pendulum": 5.5}


def seed_input(t):
    """The seed's pendulum excitation [rad/s^2]."""
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


def record(model, dt, duration, seed=0):
    """Noise-free samples of an env and its true switch instants."""
    env_id, options = ENV[model]
    fn = seed_input if model == "friction-pendulum" else None
    rec = rollout(env_id, duration, seed=seed, options=options, input_fn=fn, dt=dt)
    return rec.t, rec.y_true, rec.u, rec.switch_times


# ----------------------------------------------------------------------- segments

CASES = [
    ("thermostat", [1.3], [1.0, 2.0], [-6.5, 6.5], [2.013, 5.507], [1, 1, 1]),
    ("bouncing-ball", [9.81], [10.0, 0.0], [25.0, 20.0], [1.43, 3.71], [1, 1, 1]),
    ("rocking-block", [4.0], [0.15, 0.0], [0.6, -0.5], [0.781, 1.983], [1, -1, 1]),
    ("friction-pendulum", [0.2], [0.5, 0.0, 0.01], [-0.02, 0.01], [4.99, 7.77], [1, 1, 1]),
    # a segment of one sample (its basis unresolved: rows dropped) and a switch past the end
    ("thermostat", [1.3], [1.0, 2.0], [-6.5, 6.5, -6.5], [2.013, 2.03, 9.0], [1, 1, 1, 1]),
]
segment_cases = pytest.mark.parametrize(
    ("name", "th", "x0", "eta", "taus", "signs"),
    CASES,
    ids=[c[0] for c in CASES[:4]] + ["thermostat-short-segment"],
)


@segment_cases
def test_the_jacobian_is_the_derivative_of_the_sampled_output(name, th, x0, eta, taus, signs):
    model = segment_model(name)
    dt, n = 0.02, 400
    u = 0.01 * np.sin(np.arange(n) * dt)
    tr = simulate(model, th, x0, eta, taus, signs, dt, u, n, jac=True, time_columns=True)
    p = pack(th, x0, eta, taus)
    nth, ns, nk = len(th), model.n_state, len(taus)

    def f(q):
        return simulate(
            model,
            q[:nth],
            q[nth : nth + ns],
            q[nth + ns : nth + ns + nk],
            q[nth + ns + nk :],
            signs,
            dt,
            u,
            n,
        ).y

    for j in range(len(p)):
        h = 1e-6 * max(1.0, abs(p[j]))
        e = np.zeros_like(p)
        e[j] = h
        numeric = (f(p + e) - f(p - e)) / (2 * h)
        scale = np.max(np.abs(numeric))
        assert np.max(np.abs(numeric - tr.jac[:, j])) <= 1e-5 * scale, (name, j)


@segment_cases
def test_the_reduced_fit_problem_is_the_full_one(name, th, x0, eta, taus, signs):
    # What least_squares sees (a few rows per segment) has the residual norm, the
    # normal equations and the Gauss-Newton model of the n-row problem.
    model = segment_model(name)
    dt, n = 0.02, 400
    u = 0.01 * np.sin(np.arange(n) * dt)
    rng = np.random.default_rng(0)
    y_obs = simulate(model, th, x0, eta, taus, signs, dt, u, n).y + rng.normal(0, 0.01, n)
    y_obs[[5, 300]] = np.nan  # left out of both
    full = simulate(model, th, x0, eta, taus, signs, dt, u, n, jac=True, time_columns=True)
    ok = np.isfinite(y_obs)
    J, r = full.jac[ok], (full.y - y_obs)[ok]
    red = reduced(model, th, x0, eta, taus, signs, dt, u, y_obs, time_columns=True)
    assert red.jac.shape == (model.n_basis * (len(taus) + 1) + 1, J.shape[1])
    assert red.rss == pytest.approx(r @ r, rel=1e-12)
    assert red.residual @ red.residual == pytest.approx(r @ r, rel=1e-12)
    JtJ = J.T @ J
    np.testing.assert_allclose(red.jac.T @ red.jac, JtJ, rtol=0, atol=1e-11 * np.abs(JtJ).max())
    Jtr = J.T @ r
    np.testing.assert_allclose(red.jac.T @ red.residual, Jtr, rtol=0, atol=1e-9 * np.abs(Jtr).max())
    step = 1e-3 * rng.normal(size=J.shape[1])
    model_full = np.sum((r + J @ step) ** 2)
    assert np.sum((red.residual + red.jac @ step) ** 2) == pytest.approx(model_full, rel=1e-10)


def test_the_kernels_are_compiled_once_whatever_the_argument_types():
    model = segment_model("thermostat")
    for x0, taus, u in (
        ([1, 2], [2], np.zeros(50, int)),
        ((1.0, 2.0), np.array([2.0]), [0.0] * 50),
    ):
        simulate(model, [1], x0, [3], taus, [1, 1], 0.1, u, 50, jac=True)
        reduced(model, [1], x0, [3], taus, [1, 1], 0.1, u, np.zeros(50))
    assert len(segments.integrate.signatures) == 1
    assert len(segments.segment_grams.signatures) == 1


def test_segments_follow_the_closed_forms():
    dt, n = 0.01, 500
    t = np.arange(n) * dt
    # Thermostat: y' = -a y + b q, switched off at 1.234 s (y' jumps by -b).
    a, b, y0 = 1.3, 6.5, 1.0
    therm = simulate(
        segment_model("thermostat"),
        [a],
        [y0, -a * y0 + b],
        [-b],
        [1.234],
        [1, 1],
        dt,
        np.zeros(n),
        n,
    )
    c = b / a
    y_on = c + (y0 - c) * np.exp(-a * t)
    y_switch = c + (y0 - c) * math.exp(-a * 1.234)
    y_off = y_switch * np.exp(-a * (t - 1.234))
    expected = np.where(t < 1.234, y_on, y_off)
    assert np.max(np.abs(therm.y - expected)) < 1e-9
    # Ball: parabolas, the velocity reversed (times e) at the floor.
    g, h0, e = 9.81, 2.0, 0.8
    t1 = math.sqrt(2 * h0 / g)
    v1 = g * t1
    ball = simulate(
        segment_model("bouncing-ball"),
        [g],
        [h0, 0.0],
        [(1 + e) * v1],
        [t1],
        [1, 1],
        dt,
        np.zeros(n),
        n,
    )
    after = e * v1 * (t - t1) - 0.5 * g * (t - t1) ** 2
    expected = np.where(t < t1, h0 - 0.5 * g * t**2, after)
    assert np.max(np.abs(ball.y - expected)) < 1e-12


# ------------------------------------------------------------------------ fitting


@pytest.mark.parametrize("model", list(TRUTH))
def test_the_oracle_fit_recovers_noise_free_parameters(model):
    dt = 0.005 if model == "rocking-block" else 0.02
    duration = {
        "thermostat": 20.0,
        "bouncing-ball": 5.0,
        "rocking-block": 2.5,
        "friction-pendulum": 30.0,
    }[model]
    t, y, u, times = record(model, dt, duration)
    fit = oracle_fit(segment_model(model), t, y, u, times, [TRUTH[model] * 1.05])
    assert abs(fit.theta[NAME[model]] / TRUTH[model] - 1) < 1e-7
    assert fit.noise_std < 1e-6 * np.max(np.abs(y))


EXACT = [
    ("thermostat", 0.001, 8.0),
    ("bouncing-ball", 0.001, 5.0),
    ("rocking-block", 0.001, 2.5),
    ("friction-pendulum", 0.005, 20.0),  # 1 kHz: the slow test below
    pytest.param("friction-pendulum", 0.001, 20.0, marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("model", "dt", "duration"), EXACT)
def test_two_stage_identification_is_exact_on_noise_free_data(model, dt, duration):
    t, y, u, times = record(model, dt, duration)
    res = identify(model, t, y, u, dwell=DWELL[model])
    assert abs(res.params[NAME[model]] / TRUTH[model] - 1) <= 1e-6
    assert len(res.switch_times) == len(times)
    assert np.max(np.abs(res.switch_times - times)) < 1e-6
    assert set(res.params_stage1) == {NAME[model]}


def test_refinement_beats_stage_one_on_noisy_data_and_reports_both():
    t, y, u, times = record("bouncing-ball", 0.02, 9.0)
    rng = np.random.default_rng(3)
    std = 0.03 * np.max(np.abs(y))
    res = identify("bouncing-ball", t, y + rng.normal(0, std, len(y)), u, dwell=0.9)
    bound = crlb(segment_model("bouncing-ball"), t, y, u, times, [9.81], std)["g"]
    assert abs(res.params["g"] - 9.81) < 4 * bound
    assert abs(res.params["g"] - 9.81) < abs(res.params_stage1["g"] - 9.81) + 2 * bound
    assert res.noise_std == pytest.approx(std, rel=0.1)
    assert res.noise_std_data == pytest.approx(std, rel=0.15)
    assert len(res.switch_times) == len(times)
    assert np.max(np.abs(res.switch_times - times)) < 0.02  # one sample period


def test_stage_one_only():
    t, y, u, _ = record("thermostat", 0.02, 20.0)
    res = identify("thermostat", t, y, u, stage=1)
    assert res.params == res.params_stage1
    assert res.fit is None
    with pytest.raises(ValueError, match="stage must be 1 or 2"):
        identify("thermostat", t, y, u, stage=3)


def test_the_naive_fit_is_biased_by_the_impulses():
    t, y, u, times = record("bouncing-ball", 0.02, 5.0)
    model = segment_model("bouncing-ball")
    naive = naive_fit(model, t, y, u, [9.81])
    assert abs(naive.theta["g"] / 9.81 - 1) > 0.1
    oracle = oracle_fit(model, t, y, u, times, [9.0])
    assert abs(oracle.theta["g"] / 9.81 - 1) < 1e-9


def test_crlb_equals_the_linear_regression_covariance_of_a_parabola():
    dt, n, std = 0.01, 300, 0.05
    t = np.arange(n) * dt
    y = 10.0 - 0.5 * 9.81 * t**2
    bound = crlb(segment_model("bouncing-ball"), t, y, None, [], [9.81], std)["g"]
    A = np.stack([np.ones(n), t, -0.5 * t**2], axis=1)
    expected = std * math.sqrt(np.linalg.inv(A.T @ A)[2, 2])
    assert bound == pytest.approx(expected, rel=1e-9)


def test_the_crlb_of_what_the_record_cannot_separate_is_infinite():
    """A constant force: ``g`` and ``1 / m`` enter ``y`` alike, no bound is finite.

    Reproduction: a forced ball's family record whose PRBS input stayed at one level got
    bounds of 7e-6 relative from a pseudo-inverse, its error 441,934 of them.
    """
    dt, n, std = 0.01, 300, 0.05
    t = np.arange(n) * dt
    u = np.full(n, 3.0)
    y = 10.0 + 0.5 * (-9.81 + 3.0 / 2.0) * t**2
    seg = segment_model("bouncing-ball", with_input=True)
    bound = crlb(seg, t, y, u, [], [9.81, 0.5], std)
    assert bound == {"g": math.inf, "m_inv": math.inf}
    # an input that varies separates them: a parabola with a sine-driven term
    u = 3.0 * np.sin(2.0 * t)
    y = simulate(seg, [9.81, 0.5], [10.0, 0.0], [], [], [1.0], dt, u, n).y
    bound = crlb(seg, t, y, u, [], [9.81, 0.5], std)
    assert 0 < bound["g"] < math.inf and 0 < bound["m_inv"] < math.inf


def test_the_oracle_attains_the_crlb_over_noise_seeds():
    t, y, u, times = record("bouncing-ball", 0.02, 5.0)
    model = segment_model("bouncing-ball")
    std = 0.3
    bound = crlb(model, t, y, u, times, [9.81], std)["g"]
    rng = np.random.default_rng(0)
    errors = [
        oracle_fit(model, t, y + rng.normal(0, std, len(y)), u, times, [9.81]).theta["g"] - 9.81
        for _ in range(40)
    ]
    rmse = math.sqrt(np.mean(np.square(errors)))
    assert 0.7 * bound < rmse < 1.35 * bound


def test_switch_time_crlb_is_the_spread_of_fitted_instants():
    t, y, u, times = record("bouncing-ball", 0.02, 5.0)
    model = segment_model("bouncing-ball")
    std = 0.3
    bound = switch_time_crlb(model, t, y, u, times, [9.81], std)
    assert bound.shape == (len(times),) and np.all(bound > 0)
    # linear in the noise std
    np.testing.assert_allclose(
        switch_time_crlb(model, t, y, u, times, [9.81], 2 * std), 2 * bound, rtol=1e-9
    )
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(40):
        fit = fit_segments(model, t, y + rng.normal(0, std, len(y)), u, times, [9.81])
        errors.append(fit.switch_times - times)
    spread = np.sqrt(np.mean(np.square(errors), axis=0))
    assert np.all((0.6 * bound < spread) & (spread < 1.5 * bound)), (spread, bound)
    with pytest.raises(RefineError, match="noise_std"):
        switch_time_crlb(model, t, y, u, times, [9.81], 0.0)


def test_fit_rejects_bad_input():
    model = segment_model("bouncing-ball")
    t = np.arange(100) * 0.01
    y = np.ones(100)
    with pytest.raises(RefineError, match="switch_times"):
        fit_segments(model, t, y, None, [0.5, 0.3], [9.81])
    with pytest.raises(RefineError, match="switch_times"):
        fit_segments(model, t, y, None, [2.0], [9.81])
    with pytest.raises(RefineError, match="theta0"):
        fit_segments(model, t, y, None, [], [math.nan])
    with pytest.raises(RefineError, match="length"):
        fit_segments(model, t, y[:50], None, [], [9.81])
    with pytest.raises(RefineError, match="needs the input"):
        fit_segments(segment_model("friction-pendulum"), t, y, None, [], [0.2])
    with pytest.raises(RefineError, match="noise_std"):
        crlb(model, t, y, None, [], [9.81], 0.0)
    with pytest.raises(RefineError, match="fix_theta"):
        fit_segments(model, t, y, None, [], [9.81], fix_theta=["m"])


def test_nan_samples_are_left_out_of_the_fit():
    t, y, u, times = record("bouncing-ball", 0.02, 5.0)
    y = y.copy()
    y[[10, 50, 51, 120]] = np.nan
    fit = oracle_fit(segment_model("bouncing-ball"), t, y, u, times, [9.0])
    assert abs(fit.theta["g"] / 9.81 - 1) < 1e-9


# ---------------------------------------------------------------------- detection


def test_noise_std_is_estimated_from_the_data():
    t = np.arange(5000) * 0.01
    rng = np.random.default_rng(1)
    y = 3 * np.sin(0.5 * t) + rng.normal(0, 0.07, len(t))
    assert estimate_noise_std(y) == pytest.approx(0.07, rel=0.05)
    with pytest.raises(ValueError, match="at least 10"):
        estimate_noise_std(np.ones(5))


def _thermostat_with_switches(taus, dt=0.02, duration=30.0, std=0.0, seed=0):
    """Closed-form thermostat output (a = 1.3, b = 6.5) switching at ``taus``."""
    n = round(duration / dt) + 1
    eta = [(-6.5 if k % 2 == 0 else 6.5) for k in range(len(taus))]
    tr = simulate(
        segment_model("thermostat"),
        [1.3],
        [1.0, -1.3 + 6.5],
        eta,
        taus,
        np.ones(len(taus) + 1),
        dt,
        np.zeros(n),
        n,
    )
    rng = np.random.default_rng(seed)
    return np.arange(n) * dt, tr.y + rng.normal(0, std, n)


def test_a_switch_where_the_seeds_modulating_function_vanishes_is_detected():
    # The seed's zeta(t_k) = alpha_1(t_k) / alpha_2(t_k) is blind where sin 2t = 0:
    # the detector uses alpha = 1, which has no zeros.
    taus = [4.1, 9.3, 14.15, 7 * math.pi, 26.4]  # sin(2 * 7 pi) = 0
    assert abs(math.sin(2 * taus[3])) < 1e-12
    t, y = _thermostat_with_switches(taus, std=0.1)
    model = model_description("thermostat")
    filt = design(2, 0.02, 1.0, *DESIGN["thermostat"]).filt
    det = detect_switches(model, {"a": 1.3}, t, y, None, filt)
    assert len(det.times) == len(taus)
    assert np.max(np.abs(det.times - taus)) < 0.5 * 0.02 * 3
    assert det.noise_std == pytest.approx(0.1, rel=0.1)


def test_no_false_alarm_on_a_smooth_noisy_record():
    t, y = _thermostat_with_switches([], std=0.15, duration=60.0, seed=2)
    filt = design(2, 0.02, 1.0, *DESIGN["thermostat"]).filt
    det = detect_switches(model_description("thermostat"), {"a": 1.3}, t, y, None, filt)
    assert len(det.times) == 0


def test_online_detection_reports_the_batch_instants_once_their_window_has_passed():
    taus = [0.6, 4.1, 9.3, 14.15, 22.0, 29.7]
    t, y = _thermostat_with_switches(taus, std=0.1)
    model = model_description("thermostat")
    filt = design(2, 0.02, 1.0, *DESIGN["thermostat"]).filt
    batch = detect_switches(model, {"a": 1.3}, t, y, None, filt, noise_std=0.1)
    online = OnlineSwitchDetector(model, {"a": 1.3}, 0.02, filt, 0.1, y_scale=y)
    found, when = [], []
    for k in range(0, len(y), 5):
        new = online.update(y[k : k + 5])
        found += list(new)
        when += [t[min(len(t) - 1, k + 4)]] * len(new)
    found += list(online.finish())
    assert len(found) == len(batch.times) == len(taus)
    assert np.max(np.abs(np.array(found) - batch.times)) < 1e-9
    lag = np.array(when) - np.array(found[: len(when)])
    # Decided once the window has passed (1.5 supports), in blocks of half a support.
    assert np.all(lag <= 2 * filt.support + 6 * 0.02)
    with pytest.raises(ValueError, match="longer than two filter supports"):
        detect_switches(model, {"a": 1.3}, t[:60], y[:60], None, filt)


def test_velocity_reversals_of_a_noisy_swing():
    t = np.arange(3000) * 0.02
    rng = np.random.default_rng(4)
    y = 0.5 * np.cos(0.45 * t) + rng.uniform(-0.02, 0.02, len(t))
    found = velocity_reversals(t, y, 1.4)
    expected = np.arange(1, 20) * math.pi / 0.45
    expected = expected[expected < t[-1] - 1.4]
    assert len(found) == len(expected)
    assert np.max(np.abs(found - expected)) < 0.1


def test_the_matched_filters_coefficients_refit_exactly_on_noise_free_windows():
    """Off the detected instants' windows the filtered residual is affine in (g, 1/m).

    Free flight: exact. With a force, the env holds it over each sample period while the
    filter integrates the samples as a smooth input: 1e-3, as stage 1 (test_estimators).
    """
    from impulsive_gym.estimators.identify import refit_coefficients

    free = rollout("impulsive/BouncingBall-v0", 6.0, seed=0, options={"y0": 3.0}, dt=0.002)
    model = model_description("bouncing-ball")
    filt = design(model.order, 0.002, 0.9 * np.diff(free.switch_times).min(),
                  *DESIGN["bouncing-ball"]).filt  # fmt: skip
    out = refit_coefficients(model, {"g": 4.0}, {}, free.t, free.y_true, free.u, filt,
                             free.switch_times)  # fmt: skip
    assert out["g"] == pytest.approx(9.81, rel=1e-9)
    rec = rollout("impulsive/BouncingBall-v0", 6.0, seed=0, options={"y0": 3.0},
                  input_fn=lambda t: 2.0 * math.sin(3.0 * t), dt=0.002)  # fmt: skip
    model = model_description("bouncing-ball", with_input=True)
    filt = design(model.order, 0.002, 0.9 * np.diff(rec.switch_times).min(),
                  *DESIGN["bouncing-ball"]).filt  # fmt: skip
    bad = {"g": 4.0, "m_inv": 3.0}  # a stage 1 far off: the refit does not start from it
    refit = refit_coefficients(model, bad, {}, rec.t, rec.y_true, rec.u, filt, rec.switch_times)
    assert refit["g"] == pytest.approx(9.81, rel=1e-3)
    assert refit["m_inv"] == pytest.approx(1.0, rel=1e-3)
    held = refit_coefficients(
        model, bad, {"m_inv": 3.0}, rec.t, rec.y_true, rec.u, filt, rec.switch_times
    )
    assert held["m_inv"] == 3.0  # held unknowns keep their values
    # too few samples without a switch in their window: nothing to refit
    dense = np.arange(rec.t[0], rec.t[-1], 0.5 * filt.support)
    assert refit_coefficients(model, bad, {}, rec.t, rec.y_true, rec.u, filt, dense) is None


def test_stage1_keeps_the_preset_where_every_gap_is_shorter_than_a_longer_support():
    """Switches 2.1 s apart, dwell 2 s: each window of a rung (>= 3 s) holds a switch."""
    t, y = _thermostat_with_switches(list(np.arange(1.0, 30.0, 2.1)), std=0.1, seed=1)
    res = identify("thermostat", t, y, dwell=2.0, stage=1)
    preset = make_estimator("thermostat", 0.02, dwell=2.0).run(t, y, diagnostics=False).final
    assert res.params_stage1 == preset.params
    for factor in SUPPORT_LADDER[1:]:
        est = make_estimator("thermostat", 0.02, dwell=factor * 2.0, switch_gate=SWITCH_GATE)
        assert not est.run(t, y, diagnostics=False).final.gated
