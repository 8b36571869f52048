"""The switch gate: switch-free windows found from the data, online == batch, bad input."""

import math
import re

import numpy as np
import pytest

from impulsive_gym.envs.rollout import relative_noise, rollout
from impulsive_gym.estimators import make_estimator
from impulsive_gym.estimators.gate import SwitchGate

DT = 0.02


def noisy_ball(seed=0, level=0.03):
    """The benchmark's ball (dropped from 10 m, 9 s at 50 Hz) with Gaussian noise."""
    rec = rollout("impulsive/BouncingBall-v0", 9.0, seed=seed, options={"y0": 10.0}, dt=DT)
    noise = relative_noise(np.random.default_rng(seed), rec.y_true, level, "gaussian")
    return rec.t, rec.y_true + noise, rec.switch_times


def test_accepted_windows_hold_no_impact_and_give_the_estimate():
    t, y, impacts = noisy_ball()
    est = make_estimator("bouncing-ball", DT, dwell=0.9)
    gate = est.switch_gate
    accepted = []  # the running count of accepted windows, sample by sample
    for yi in y:
        est.step(yi)
        accepted.append(int(est._iv["g_nacc"][0]))
    final = est.estimates().stream(0)
    assert final.gated
    decided_at = np.flatnonzero(np.diff(np.r_[0, accepted]) > 0)
    window = decided_at - gate.lag  # the accepted windows (sample of their right end)
    assert len(window) > 0.1 * len(t)
    support = est.config.support
    for tk in impacts:  # a window (t - S, t] holding an impact is never accepted
        assert not np.any((t[window] > tk) & (t[window] - support < tk + DT))
    # the estimate is the entrywise least squares A + g B = 0 over exactly those windows
    Q = make_estimator("bouncing-ball", DT, dwell=0.9).pencil(t, y, all_rows=False)
    entries = Q.reshape(est.design.n_groups, -1, len(t))
    A, B = entries[0][:, window], entries[1][:, window]
    g = -np.sum(A * B) / np.sum(B * B)
    assert final.params["g"] == pytest.approx(g, rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_ball_at_the_seeds_noise_is_within_5_percent(seed):
    # the minors alone: 12.6 % median over the benchmark's 20 seeds
    t, y, _ = noisy_ball(seed)
    final = make_estimator("bouncing-ball", DT, dwell=0.9).run(t, y, every=50).final
    assert final.gated
    assert abs(final.params["g"] / 9.81 - 1) < 0.05


def test_noise_std_is_found_from_the_data():
    t, y, _ = noisy_ball(1, level=0.01)
    est = make_estimator("bouncing-ball", DT, dwell=0.9)
    est.run(t, y, every=len(t))
    true_std = 0.01 * np.max(np.abs(y))
    assert est.noise_std[0] == pytest.approx(true_std, rel=0.15)


@pytest.mark.parametrize("model", ["bouncing-ball", "thermostat", "rocking-block"])
def test_online_equals_batch_and_chunks_with_the_gate(model):
    rng = np.random.default_rng(7)
    dt, u = DT, None
    if model == "bouncing-ball":
        t, y, _ = noisy_ball(2)
    elif model == "thermostat":
        t = np.arange(3000) * DT
        y = 2.5 + np.abs(((t / 1.7) % 2.0) - 1.0) + rng.normal(0, 0.02, len(t))
    else:  # rocking for 6 s (the gate needs a support of windows without an impact)
        dt = 0.005
        rec = rollout("impulsive/RockingBlock-v0", 6.0, seed=0, options={"theta0": 0.2}, dt=dt)
        t, u = rec.t, rec.u
        y = rec.y_true + relative_noise(rng, rec.y_true, 0.03, "gaussian")
    y[[150, 151, 300]] = np.nan
    batch = make_estimator(model, dt).run(t, y, u)
    assert batch.final.gated
    name = next(iter(batch.params))
    online = make_estimator(model, dt)
    uu = [None] * len(t) if u is None else u
    running = [online.update(*s).params[name] for s in zip(t, y, uu, strict=True)]
    np.testing.assert_allclose(running, batch.params[name], rtol=1e-10, atol=0)
    chunked = make_estimator(model, dt)
    lo, out = 0, []
    for size in [1, 7, 44, 3, 100, 257] * 100:
        if lo >= len(t):
            break
        part = None if u is None else u[lo : lo + size]
        out.append(chunked.run(t[lo : lo + size], y[lo : lo + size], part).params[name])
        lo += size
    np.testing.assert_allclose(np.concatenate(out), batch.params[name], rtol=1e-10, atol=0)
    chunked.reset()
    again = chunked.run(t, y, u)
    np.testing.assert_array_equal(again.params[name], batch.params[name])


def test_noise_free_data_keeps_the_minors_estimate():
    rec = rollout("impulsive/BouncingBall-v0", 3.5, seed=0, options={"y0": 2.0}, dt=0.001)
    gated = make_estimator("bouncing-ball", 0.001).run(rec.t, rec.y_true, every=500).final
    plain = make_estimator("bouncing-ball", 0.001, switch_gate=False).run(
        rec.t, rec.y_true, every=500
    )
    assert not gated.gated
    assert gated.params == plain.final.params


@pytest.mark.parametrize("value", [0, -1.0, math.inf, math.nan, "3"])
def test_bad_gate_values_are_refused(value):
    with pytest.raises(ValueError, match=re.escape(f"actual value: {value!r}")):
        make_estimator("thermostat", DT, switch_gate=value)
    assert (
        make_estimator("thermostat", DT, switch_gate=None).switch_gate is None
    )  # None: off, as False


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"threshold": 0.0}, "threshold must be"), ({"spread": 1.5}, "spread must be in")],
)
def test_bad_gate_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SwitchGate(2, 6, 40, np.eye(2), **kwargs)


def _pendulum_input(t):
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


CALIBRATION = {
    # model: (env id, reset options, input, duration [s], truth, unknown)
    "thermostat": ("impulsive/Thermostat-v0", None, None, 60.0, 1.3, "a"),
    "friction-pendulum": (
        "impulsive/FrictionPendulum-v0", {"y0": 0.5}, _pendulum_input, 60.0, 0.2, "a0",
    ),
}  # fmt: skip


@pytest.mark.parametrize("model", list(CALIBRATION))
def test_standard_errors_match_the_spread_over_noise_draws(model):
    """rms(error / stderr) near 1: the sandwich over blocks (the least squares alone,
    taking the overlapping windows' equations as independent, gave 4.1 and 3.4)."""
    env_id, options, fn, duration, truth, name = CALIBRATION[model]
    rec = rollout(env_id, duration, seed=0, options=options, input_fn=fn, dt=DT)
    est = make_estimator(model, DT)
    z = []
    for seed in range(24):
        noise = relative_noise(np.random.default_rng(100 + seed), rec.y_true, 0.03, "gaussian")
        est.reset()
        u = rec.u if est.model.uses_input else None
        final = est.run(rec.t, rec.y_true + noise, u, every=len(rec.t)).final
        z.append((final.params[name] / truth - 1) / final.rel_stderr[name])
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.6 < rms < 1.6, rms


def test_a_constant_force_leaves_g_and_m_unidentifiable_not_exact():
    """Reproduction: a PRBS force constant over every accepted window made the gate's
    normal matrix singular; rounding gave g = 13.6, m = 0.6 with zero standard errors."""
    rec = rollout("impulsive/BouncingBall-v0", 9.0, seed=0, options={"y0": 10.0}, dt=DT,
                  input_fn=lambda t: 1.5)  # fmt: skip
    noise = relative_noise(np.random.default_rng(0), rec.y_true, 0.01, "gaussian")
    est = make_estimator("bouncing-ball", DT, with_input=True)
    final = est.run(rec.t, rec.y_true + noise, rec.u).final
    assert final.gated
    assert not final.identifiable
    assert all(r == math.inf for r in final.rel_stderr.values())
