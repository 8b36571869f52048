"""Stage 2 on records it was not tuned on (issue 25): the block forced, the pendulum slipping.

Each record is one that stage 2 got wrong without a word before the fixes: the block's
fit with a ground acceleration returned stage 1 unchanged (its instants fixed, the
unstable rocking made the sensitivities grow as ``e^{p t}``, to 1e26 over 30 s); the
pendulum's fit from a stage 1 a few percent off diverged on 100 s records (to a0 =
-0.45 for a truth of 0.42), and a diverged fit or a failed one was reported as a result.
"""

import math

import numpy as np
import pytest

from impulsive_gym.envs.rollout import rollout
from impulsive_gym.estimators import identify, refine
from impulsive_gym.estimators.refine import RefineError, crlb, fit_segments
from impulsive_gym.estimators.segments import segment_model


def note(res):
    """Why stage 2 kept stage 1's values ("" where it did not)."""
    return getattr(res, "refine_note", "")


# ------------------------------------------------------------------------ the block


def test_the_forced_block_is_refined_to_its_bound():
    # The reproduction of issue 25: 22 impacts in 30 s; stage 2 returned stage 1
    # exactly (p2 4.80 for 4.84) with a standard error of 5e-34.
    p2 = 2.2**2
    rec = rollout(
        "impulsive/RockingBlock-v0",
        30.0,
        seed=0,
        options={"theta0": 0.1},
        input_fn=lambda t: -1.0 * math.sin(7.0 * t),
        p=2.2,
        alpha=0.2,
        dt=0.005,
        noise_std=0.003,
    )
    res = identify("rocking-block", rec.t, rec.y, rec.u, dwell=0.6, alpha=0.2)
    model = segment_model("rocking-block", alpha=0.2)
    bound = crlb(model, rec.t, rec.y_true, rec.u, rec.switch_times, [p2], 0.003)["p2"]
    assert 1e-4 * p2 < bound < 1e-2 * p2  # a bound of the record, not of its rounding
    assert res.params["p2"] != res.params_stage1["p2"]
    assert abs(res.params["p2"] - p2) < 3 * bound
    assert 0.5 * bound < res.stderr["p2"] < 2 * bound
    assert not note(res)
    assert len(res.switch_times) == len(rec.switch_times)
    assert np.max(np.abs(res.switch_times - rec.switch_times)) < 0.005  # a sample period


# --------------------------------------------------------------------- the pendulum


def pendulum(a0, c1, c2, amp, w, ph, y0, level, seed, duration=100.0, dt=0.02):
    """A slipping pendulum under ``amp sin(w t) sin(w t / 2 + ph)``, with noise.

    Gaussian noise of ``level`` x the output's range; the dwell bound is 0.9 x the least
    gap between reversals (the record's start counted).

    Returns:
        ``(t, y, y_true, u, reversal instants, dwell bound)``.
    """
    rec = rollout(
        "impulsive/FrictionPendulum-v0",
        duration,
        seed=seed,
        options={"y0": y0},
        input_fn=lambda t: amp * math.sin(w * t) * math.sin(0.5 * w * t + ph),
        a0=a0,
        c1=c1,
        c2=c2,
        dt=dt,
    )
    std = level * np.ptp(rec.y_true)
    y = rec.y_true + np.random.default_rng(seed).normal(0, std, len(rec.t))
    dwell = 0.9 * np.min(np.diff(np.concatenate([[0.0], rec.switch_times])))
    return rec.t, y, rec.y_true, rec.u, rec.switch_times, dwell


# a0, c1, c2, amplitude, w, phase, y0, noise level, seed: drawn as issue 25 describes
# (a0 in [0.15, 0.5], amplitude 0.08-0.15, w 0.15-0.3 x sqrt(a0 / 0.2), 1-3 % noise),
# swinging to 0.7-2.4 rad (never over the top), 18-20 reversals. Before the fixes
# stage 2 was 24 %, 2.7 % and 0.43 % (13 bounds) off at acf28a6, from a stage 1 6 %,
# 2 % and 4 % off (205 % - a negative a0 -, 20 % and 45 % off a few commits before).
RECORDS = {
    "seed-48": (
        0.42245264970000573,
        0.02709465474181439,
        0.024057756227088306,
        0.14751127280351872,
        0.42960208870248046,
        0.513902558943544,
        -0.7568051973029668,
        0.029456548120916373,
        48,
    ),
    "seed-55": (
        0.43197387085434524,
        0.011605782997145278,
        0.01802633395380424,
        0.14946469635250648,
        0.42617351672488674,
        5.969902535265963,
        0.5165033240752865,
        0.012389209487193395,
        55,
    ),
    "seed-25": (
        0.43300192845512064,
        0.02,
        0.01,
        0.0800631310212937,
        0.32897797741042256,
        math.pi / 2,
        -0.6785575335359844,
        0.012443943871828511,
        25,
    ),
}


@pytest.mark.parametrize("key", list(RECORDS))
def test_a_pendulum_record_it_was_not_tuned_on(key):
    a0 = RECORDS[key][0]
    t, y, y_true, u, times, dwell = pendulum(*RECORDS[key])
    res = identify("friction-pendulum", t, y, u, dwell=dwell)
    std = RECORDS[key][7] * np.ptp(y_true)
    bound = crlb(segment_model("friction-pendulum"), t, y_true, u, times, [a0], std)["a0"]
    assert abs(res.params["a0"] - a0) < 4 * bound, (res.params, res.params_stage1, note(res))
    assert abs(res.params["a0"] / a0 - 1) < 0.01
    assert not note(res)
    # no two instants of one reversal (an extra event next to a moved one)
    assert np.min(np.diff(res.switch_times)) > 0.5 * dwell


def test_a_diverged_pendulum_fit_keeps_stage_one_and_says_so():
    # Over the top (from 0 to -9.7 rad): stage 2 diverged to a0 = 0.497 (truth 0.338),
    # residuals 14x the noise, and reported it as its estimate.
    a0 = 0.3377
    args = (a0, 0.0091, 0.0115, 0.1024, 0.3445, 3.9816, -0.1794, 0.0204, 110)
    t, y, y_true, u, times, dwell = pendulum(*args)
    res = identify("friction-pendulum", t, y, u, dwell=dwell)
    std = args[7] * np.ptp(y_true)
    bound = crlb(segment_model("friction-pendulum"), t, y_true, u, times, [a0], std)["a0"]
    if abs(res.params["a0"] - a0) >= 4 * bound:  # not refined: then stage 1, and why
        assert "diverged" in note(res), (res.params, note(res))
        assert res.params == res.params_stage1
        assert res.fit is None


@pytest.mark.parametrize(("dt", "seed", "forced"), [(0.02, 4, False), (0.01, 11, True)])
def test_pure_noise_does_not_raise(dt, seed, forced):
    # Stage 1's a0 on noise is anything; the fits from it overflowed scipy's arithmetic
    # ("overflow encountered in power": an error under this suite's RuntimeWarning
    # filter) and the standard errors' J^T J.
    t = np.arange(round(100.0 / dt) + 1) * dt
    y = np.random.default_rng(seed).normal(0.0, 0.05, len(t))
    u = 0.1 * np.sin(0.3 * t) * np.sin(0.15 * t) if forced else np.zeros_like(t)
    res = identify("friction-pendulum", t, y, u)
    assert set(res.params) == {"a0"}


def test_a_failing_least_squares_is_a_refine_error_and_stage_one_is_kept(monkeypatch):
    # scipy.linalg's finite check raised out of identify ("array must not contain infs
    # or NaNs"): it is a failed fit, and stage 1's values are kept, with why.
    t, y, _, u, times, dwell = pendulum(*RECORDS["seed-55"], duration=40.0)

    def nan_in_svd(*args, **kwargs):
        raise ValueError("array must not contain infs or NaNs")

    monkeypatch.setattr(refine, "least_squares", nan_in_svd)
    with pytest.raises(RefineError, match="infs or NaNs"):
        fit_segments(segment_model("friction-pendulum"), t, y, u, times, [0.43])
    res = identify("friction-pendulum", t, y, u, dwell=dwell)
    assert res.params == res.params_stage1
    assert res.fit is None
    assert "failed" in note(res) and "infs or NaNs" in note(res)
