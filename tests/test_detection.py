"""Switch and event detection on N streams: online == batch == vector == numpy reference."""

import itertools
import math
import time
import tracemalloc

import numpy as np
import pytest

from impulsive_gym.estimators.filters import bspline_bank
from impulsive_gym.estimators.presets import DESIGN, design, model_description
from impulsive_gym.estimators.switching import (
    REPLAY,
    MatchedSpec,
    OnlineSwitchDetector,
    StreamDetector,
    detect_switches,
    estimate_noise_std,
    level_crossings,
    residual,
    velocity_reversals,
)

# ----------------------------------------------------------------------- references
# The numpy formulation the kernels replaced (np.correlate over the whole record), kept
# here as an independent reference.


def ref_crossings(t, y, half_window, sigma, threshold, slope):
    dt = (t[-1] - t[0]) / (len(t) - 1)
    L = max(2, round(half_window / dt))
    if slope:
        s = np.arange(-L, L + 1) * dt
        k = s / np.dot(s, s)
    else:
        k = np.full(2 * L + 1, 1.0 / (2 * L + 1))
    v = np.correlate(y, k, "valid")
    level = threshold * sigma * math.sqrt(np.dot(k, k))
    state = np.where(v > level, 1, np.where(v < -level, -1, 0))
    significant = np.flatnonzero(state)
    signs = state[significant]
    flips = np.flatnonzero(signs[1:] != signs[:-1])
    times = []
    for last_idx, i in zip(significant[flips], significant[flips + 1], strict=True):
        seg = v[last_idx : i + 1]
        cross = np.flatnonzero(np.sign(seg[1:]) != np.sign(seg[:-1]))
        j = last_idx + int(cross[len(cross) // 2])
        frac = v[j] / (v[j] - v[j + 1]) if v[j] != v[j + 1] else 0.5
        times.append(t[0] + (j + L + frac) * dt)
    return np.array(times)


def ref_residual(model, coefs, y, u, dt, filt):
    out = np.zeros(len(y))
    for label in model.labels:
        g = model.g_of(label)(u, y)
        orders = sorted({t.order for t in model.terms if t.label == label})
        bank = bspline_bank(g, dt, filt, orders)
        for term in model.terms:
            if term.label == label:
                c = coefs[term.coef] if isinstance(term.coef, str) else term.coef
                out += c * bank[term.order]
    return out


def ref_switches(model, coefs, y, u, dt, filt, sigma, threshold=4.5, drop=0.1):
    """The batch matched filter: scores by np.correlate, peaks by sliding windows.

    The significance ``z`` divides a template cut by an end of the record by the noise
    std of its own taps (the y-response ``K`` correlated with them); the shape ``a``
    (whose peaks are timed) by the std white noise would have through them.
    """
    n = len(y)
    L = round(filt.support / dt)
    w = max(1, L // 2)
    # a residual reads back the boxes' samples and each increment's 3 before it: the
    # windows reading before the first sample are left out (m < m0); K, the response to
    # one sample of y, from a sample whose increments are all the 4-point rule
    d, lag = filt.samples(dt)
    m0 = max(L, filt.order * (d + 2) + lag + 1)
    zero = np.full(3 * L + 20, 1e-3)
    probe = zero.copy()
    probe[10] += 1e-6
    K = (ref_residual(model, coefs, probe, zero, dt, filt) - ref_residual(
        model, coefs, zero, zero, dt, filt))[10:] / 1e-6  # fmt: skip
    H = filt.kernel(np.arange(L + 1) * dt, 0)
    padded_k = np.concatenate([np.zeros(L), K, np.zeros(L)])
    c_norm = float(np.linalg.norm(np.correlate(padded_k, H, "valid")))
    h2 = np.concatenate([[0.0], np.cumsum(H**2)])
    r = ref_residual(model, coefs, y, u, dt, filt)
    r[:m0] = 0.0
    m = np.correlate(np.concatenate([r, np.zeros(L)]), H, "valid")
    j = np.arange(n)
    lo, hi = np.clip(m0 - j, 0, L + 1), np.clip(n - j, 0, L + 1)
    energy = np.maximum(h2[hi] - h2[np.minimum(lo, hi)], 0.0)
    own = np.empty(n)  # the std of each position's taps, sigma = 1
    for key in set(zip(lo.tolist(), hi.tolist(), strict=True)):
        taps = np.where((np.arange(L + 1) >= key[0]) & (np.arange(L + 1) < key[1]), H, 0.0)
        own[(lo == key[0]) & (hi == key[1])] = np.linalg.norm(np.correlate(padded_k, taps, "valid"))
    some = energy > 1e-9 * h2[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(some, m / (sigma * own), 0.0)
        a = np.abs(np.where(some, m / (sigma * c_norm * np.sqrt(energy / h2[-1])), 0.0))
    cand = np.flatnonzero(np.abs(z) > threshold)
    padded = np.concatenate([np.full(w, -np.inf), a, np.full(w, -np.inf)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)[cand]
    # the first maximum within +-w, and a peak: |a| falls by `drop` of itself on each
    # side holding at least w / 2 positions
    first = np.array([np.argmax(row == row.max()) == w for row in windows], bool)
    peak = []
    for i in cand[first]:
        left, right = a[max(0, i - w) : i], a[i + 1 : i + w + 1]
        peak.append(all(len(s) < (w + 1) // 2 or a[i] - s.min() >= drop * a[i]
                        for s in (left, right)))  # fmt: skip
    times = []
    for i in cand[first][np.array(peak, bool)]:
        delta = 0.0
        if 0 < i < n - 1:
            den = a[i - 1] - 2 * a[i] + a[i + 1]
            if den < 0:
                delta = float(np.clip(0.5 * (a[i - 1] - a[i + 1]) / den, -0.5, 0.5))
        times.append((i + delta) * dt)
    return np.array(times), z


# ----------------------------------------------------------------------- signals


def swing(n=3000, dt=0.01, std=0.02, seed=0):
    t = np.arange(n) * dt
    rng = np.random.default_rng(seed)
    return t, np.sin(1.3 * t) * np.exp(-0.05 * t) + std * rng.standard_normal(n)


def thermostat(taus, dt=0.02, duration=30.0, std=0.1, seed=0, a=1.3, b=6.5):
    """The thermostat's exact output ``y' = -a y + b q`` switching at ``taus``."""
    n = round(duration / dt) + 1
    t = np.arange(n) * dt
    y = np.empty(n)
    y0, q, t0, k = 1.0, 1.0, 0.0, 0
    for i, ti in enumerate(t):
        while k < len(taus) and taus[k] <= ti:
            y0 = b * q / a + (y0 - b * q / a) * math.exp(-a * (taus[k] - t0))
            t0, q, k = taus[k], 1.0 - q, k + 1
        y[i] = b * q / a + (y0 - b * q / a) * math.exp(-a * (ti - t0))
    return t, y + np.random.default_rng(seed).normal(0, std, n)


def chunked(n, seed):
    """Random chunk lengths 1..40 covering ``n`` samples."""
    rng = np.random.default_rng(seed)
    edges = np.cumsum(rng.integers(1, 40, n))
    return np.concatenate([[0], edges[edges < n], [n]])


THERMO = model_description("thermostat")
FILT = design(2, 0.02, 1.0, *DESIGN["thermostat"]).filt
TAUS = [0.6, 4.1, 9.3, 14.15, 22.0, 29.7]


# ----------------------------------------------------------------------- events


@pytest.mark.parametrize(("kind", "batch"), [("zero", level_crossings),
                                            ("extremum", velocity_reversals)])  # fmt: skip
def test_events_online_equal_batch_and_the_numpy_reference(kind, batch):
    t, y = swing()
    found = batch(t, y, 0.3, noise_std=0.02)
    ref = ref_crossings(t, y, 0.3, 0.02, 4.5, kind == "extremum")
    assert len(found) == len(ref) > 5
    np.testing.assert_allclose(found, ref, rtol=0, atol=1e-9)
    det = StreamDetector(1, 0.01, events=(kind, 0.3), noise_std=0.02)
    online = []
    edges = chunked(len(y), 1)
    for lo, hi in itertools.pairwise(edges):
        det.push_chunk(y[None, lo:hi].copy(), np.zeros((1, hi - lo)), np.array([hi - lo]))
        online += list(det.new(0))
    online += list(det.finish(0))
    np.testing.assert_array_equal(online, found)


def test_many_noise_crossings_between_two_significant_centres():
    # a long stretch at rest (the slope crosses zero hundreds of times in noise)
    t = np.arange(6000) * 0.01
    rest = math.sin(20.0)  # the slope is + before the rest, - after it
    y = np.where(t < 20, np.sin(t), np.where(t < 40, rest, rest - np.sin(t - 40.0)))
    y = y + 0.01 * np.random.default_rng(3).standard_normal(len(t))
    found = velocity_reversals(t, y, 0.3, noise_std=0.01)
    np.testing.assert_allclose(found, ref_crossings(t, y, 0.3, 0.01, 4.5, True), atol=1e-9)
    # the online queue keeps CROSS_QUEUE crossings: within the stretch either way
    det = StreamDetector(1, 0.01, events=("extremum", 0.3), noise_std=0.01, queue=4)
    det.push_chunk(y[None].copy(), np.zeros((1, len(y))), np.array([len(y)]))
    online = np.concatenate([det.new(0), det.finish(0)])
    assert len(online) == len(found)
    differ = online != found
    assert differ.any() and np.all((online[differ] > 20) & (online[differ] < 40))


# ----------------------------------------------------------------------- matched filter


def test_residual_equals_the_filter_bank():
    _, y = thermostat(TAUS)
    u = np.zeros_like(y)
    r = residual(THERMO, {"a": 1.3}, y, u, 0.02, FILT)
    np.testing.assert_allclose(r, ref_residual(THERMO, {"a": 1.3}, y, u, 0.02, FILT),
                               rtol=0, atol=1e-9)  # fmt: skip


def test_matched_filter_batch_equals_the_numpy_reference_and_online():
    t, y = thermostat(TAUS)
    u = np.zeros_like(y)
    batch = detect_switches(THERMO, {"a": 1.3}, t, y, None, FILT, noise_std=0.1)
    ref, z = ref_switches(THERMO, {"a": 1.3}, y, u, 0.02, FILT, 0.1)
    assert len(batch.times) == len(ref) == len(TAUS)
    np.testing.assert_allclose(batch.times, ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batch.score, z, rtol=1e-9, atol=1e-9)
    online = OnlineSwitchDetector(THERMO, {"a": 1.3}, 0.02, FILT, 0.1, y_scale=y)
    found = []
    edges = chunked(len(y), 2)
    for lo, hi in itertools.pairwise(edges):
        found += list(online.update(y[lo:hi]))
    found += list(online.finish())
    np.testing.assert_array_equal(found, batch.times)


def test_a_late_start_replays_its_bounded_history():
    # 4000 samples before the start: the filter sees the last REPLAY of them, as the
    # batch detector sees that sub-record
    taus = [5.0 + 6.1 * k for k in range(19)]
    t, y = thermostat(taus, duration=120.0, seed=4)
    n0 = 4000
    det = StreamDetector(1, 0.02, gate=0.25, matched=MatchedSpec(THERMO, FILT))
    det.push_chunk(y[None, :n0].copy(), np.zeros((1, n0)), np.array([n0]))
    replayed = det.start(0, {"a": 1.3}, sigma=0.1)
    rest = y[n0:]
    det.push_chunk(rest[None].copy(), np.zeros((1, len(rest))), np.array([len(rest)]))
    after = det.new(0)
    found = np.concatenate([replayed, after, det.finish(0)])
    base = n0 - REPLAY
    sub = detect_switches(THERMO, {"a": 1.3}, t[base:], y[base:], None, FILT, noise_std=0.1)
    np.testing.assert_allclose(found, sub.times, rtol=0, atol=1e-9)
    kept = [tk for tk in taus if tk > base * 0.02 + 0.5]
    assert len(found) == len(kept)
    assert np.max(np.abs(found - kept)) < 0.03


def test_a_feeder_pushes_what_push_chunk_pushes_and_status_reads_the_views():
    taus = [5.0 + 6.1 * k for k in range(9)]
    _, y = thermostat(taus, duration=60.0, seed=2)
    chunk = 7
    a = StreamDetector(1, 0.02, gate=0.25, matched=MatchedSpec(THERMO, FILT))
    b = StreamDetector(1, 0.02, gate=0.25, matched=MatchedSpec(THERMO, FILT))
    yb, ub, count = np.zeros((1, chunk)), np.zeros((1, chunk)), np.zeros(1, dtype=np.int64)
    push = b.feeder(yb, ub, count)
    found_a, found_b = [], []
    for k0 in range(0, len(y), chunk):
        part = y[k0 : k0 + chunk]
        if k0 == 50 * chunk:
            found_a.append(a.start(0, {"a": 1.3}, sigma=0.1))
            found_b.append(b.start(0, {"a": 1.3}, sigma=0.1))
        a.push_chunk(part[None].copy(), np.zeros((1, len(part))), np.array([len(part)]))
        yb[0, : len(part)], count[0] = part, len(part)
        push()
        found_a.append(a.new(0))
        found_b.append(b.new(0))
        n, due, moved, k = b.status(0)
        assert (n, due, moved, k) == (
            int(b.n_samples[0]),
            int(b.due[0]),
            bool(b.moved[0]),
            int(b.counts[0]),
        )
    np.testing.assert_array_equal(np.concatenate(found_b), np.concatenate(found_a))
    assert len(np.concatenate(found_b)) >= 5


@pytest.mark.parametrize(
    ("y", "u", "count", "bad"),
    [
        (np.zeros((1, 4), np.float32), np.zeros((1, 4)), np.zeros(1, np.int64), "y"),
        (np.zeros((1, 4)), np.zeros((1, 8))[:, ::2], np.zeros(1, np.int64), "u"),
        (np.zeros((1, 4)), np.zeros((1, 4)), np.zeros(2, np.int64), "count"),
        (np.zeros((1, 4)), np.zeros((1, 4)), [0], "count"),
    ],
)
def test_a_feeder_refuses_buffers_it_cannot_fill_in_place(y, u, count, bad):
    det = StreamDetector(1, 0.02, gate=0.25)
    with pytest.raises(ValueError, match=f"^{bad} must be a C-contiguous"):
        det.feeder(y, u, count)


# ----------------------------------------------------------------------- a dropped ball

BALL = model_description("bouncing-ball")


def dropped_ball(dt):
    """The ball dropped from 18 m (g = 8.1, e = 0.7), cut at the apex after its 5th impact.

    Returns the noise-free record and its impact instants (0.35 s from the 5th to the end).
    """
    from impulsive_gym.envs.rollout import rollout

    g, e, v = 8.1, 0.7, math.sqrt(2 * 8.1 * 18.0)
    apex = v / g + sum(2 * e**k * v / g for k in range(1, 5)) + e**5 * v / g
    rec = rollout("impulsive/BouncingBall-v0", apex, options={"y0": 18.0}, dt=dt, g=g, e=e)
    assert len(rec.switch_times) == 5
    return rec.t, rec.y_true, rec.switch_times


def test_a_coefficient_slightly_off_leaves_a_level_not_switches_on_noise_free_data():
    # g off by 3e-5 (stage 1's error here) makes the residual a constant: its score a
    # plateau of 1e4 noise-floor stds, whose rounding wiggles were each a "peak" (an
    # extra switch at 3.63 s, mid-flight)
    t, y, taus = dropped_ball(0.001)
    filt = design(2, 0.001, 0.9, *DESIGN["bouncing-ball"]).filt
    g = 8.1 * (1 - 3e-5)
    det = detect_switches(BALL, {"g": g}, t, y, None, filt)
    assert np.min(np.abs(det.score[3000:4000])) > 1e3  # the level
    np.testing.assert_allclose(det.times, taus, atol=2e-3)
    online = OnlineSwitchDetector(BALL, {"g": g}, 0.001, filt, det.noise_std, y_scale=y)
    found = list(online.update(y)) + list(online.finish())
    np.testing.assert_array_equal(found, det.times)
    res = identify_ball(t, y, 0.9)
    np.testing.assert_allclose(res.switch_times, taus, rtol=0, atol=1e-9)
    # at 50 Hz the boxes' first increments (trapezoids) made the first windows' residual
    # a jump of 2e-6 of it: an extra switch at 0.07 s, the coefficient exact
    t, y, taus = dropped_ball(0.02)
    filt = design(2, 0.02, 0.9, *DESIGN["bouncing-ball"]).filt
    det = detect_switches(BALL, {"g": 8.1}, t, y, None, filt)
    np.testing.assert_allclose(det.times, taus, atol=0.02)


def identify_ball(t, y, dwell):
    from impulsive_gym.estimators import identify

    return identify("bouncing-ball", t, y, dwell=dwell)


def test_a_template_cut_by_the_record_is_scored_by_its_own_noise_std():
    # pure noise: the score is N(0, 1) at every position, those whose template the ends
    # cut included (their std was 0.48-1.15 with the white-noise scaling)
    dt, n = 0.02, 200
    filt = design(2, dt, 0.9, *DESIGN["bouncing-ball"]).filt
    L = round(filt.support / dt)
    t = np.arange(n) * dt
    rng = np.random.default_rng(5)
    z = np.array([
        detect_switches(BALL, {"g": 0.0}, t, rng.standard_normal(n), None, filt,
                        noise_std=1.0, threshold=1e9).score
        for _ in range(600)
    ])  # fmt: skip
    std = z.std(axis=0)
    j = np.arange(n)
    cut = ((j < 2 * L) | (j > n - L - 2)) & (std > 0)  # the first ones hold no tap: 0
    assert cut.sum() > 1.5 * L
    assert np.all(np.abs(std[cut] - 1) < 0.12), std[cut]


def test_the_scores_of_the_instants_are_their_own_after_the_finish():
    # the batch copies its instants' weights and scores before finish() writes its own
    t, y, _ = dropped_ball(0.02)
    y = y + np.random.default_rng(1).normal(0, 0.54, len(y))
    filt = design(2, 0.02, 0.9, *DESIGN["bouncing-ball"]).filt
    det = detect_switches(BALL, {"g": 8.1}, t, y, None, filt, noise_std=0.54)
    assert len(det.times) >= 4
    for tk, score in zip(det.times, det.scores, strict=True):
        at = np.abs(det.score[[math.floor(tk / 0.02), math.ceil(tk / 0.02)]])  # its peak's
        assert np.min(np.abs(at - score)) < 1e-9 * score


def test_a_jump_near_the_end_is_found_and_timed_by_the_fits_likelihood():
    # 50 Hz, noise 3 % of the drop: the filter's template holds 18 of its 40 taps at the
    # 5th impact, missed on most seeds, and the fit then pulled the 4th 2-3 samples late
    from impulsive_gym.estimators.missed import add_missed
    from impulsive_gym.estimators.refine import switch_time_crlb
    from impulsive_gym.estimators.segments import segment_model

    dt = 0.02
    t, y0, taus = dropped_ball(dt)
    seg = segment_model("bouncing-ball")
    filt = design(2, dt, 0.9, *DESIGN["bouncing-ball"]).filt
    bound = switch_time_crlb(seg, t, y0, None, taus, [8.1], 0.54) / dt  # [samples]
    errors = []
    for seed in range(8):
        y = y0 + np.random.default_rng(seed).normal(0, 0.54, len(y0))
        res = identify_ball(t, y, 0.9)
        fit = add_missed(seg, t, y, None, res.fit, 0.9, noise_std=res.noise_std_data,
                         time_window=0.25 * filt.support)  # fmt: skip
        assert len(fit.switch_times) == 5
        errors.append((fit.switch_times - taus) / dt)
    errors = np.abs(errors)
    assert np.all(errors < 3 * bound), errors  # the bound: 0.25, 0.36, 0.59, 0.99, 2.2
    assert np.median(errors) < 0.5


def test_the_start_is_decided_by_the_fit_too():
    # a forced ball, noise-free at 1 kHz: the boxes' smooth rule on the held input leaves
    # a residual drifting with u', whose cut score at the start was an extra switch
    # (0.38 s), with the coefficients exact
    from impulsive_gym.envs.rollout import rollout
    from impulsive_gym.estimators import identify
    from impulsive_gym.estimators.missed import add_missed
    from impulsive_gym.estimators.segments import segment_model

    rec = rollout("impulsive/BouncingBall-v0", 8.0, options={"y0": 10.0}, dt=0.001, g=9.81,
                  e=0.8, m=1.5, input_fn=lambda t: 4.0 * math.sin(1.3 * t))  # fmt: skip
    res = identify("bouncing-ball", rec.t, rec.y_true, rec.u, dwell=0.5, with_input=True)
    filt = design(2, 0.001, 0.5, *DESIGN["bouncing-ball"]).filt
    fit = add_missed(segment_model("bouncing-ball", with_input=True), rec.t, rec.y_true,
                     rec.u, res.fit, 0.5, noise_std=res.noise_std_data,
                     time_window=0.25 * filt.support)  # fmt: skip
    np.testing.assert_allclose(fit.switch_times, rec.switch_times, rtol=0, atol=1e-9)
    assert fit.theta["g"] == pytest.approx(9.81, rel=1e-9)


# ----------------------------------------------------------------------- N streams


def test_streams_with_skipped_samples_equal_single_streams():
    N, n = 5, 2500
    rng = np.random.default_rng(7)
    ys = np.stack([swing(n, seed=s, std=0.02 + 0.01 * s)[1] for s in range(N)])
    active = rng.random((2 * n, N)) < 0.8
    vec = StreamDetector(N, 0.01, gate=0.3, events=("extremum", 0.3))
    singles = [StreamDetector(1, 0.01, gate=0.3, events=("extremum", 0.3)) for _ in range(N)]
    fed = np.zeros(N, dtype=int)
    got = [[] for _ in range(N)]
    want = [[] for _ in range(N)]
    moved_at = np.full(N, -1)
    for k in range(2 * n):
        on = active[k] & (fed < n)
        y = ys[np.arange(N), np.minimum(fed, n - 1)]
        counts = vec.push(y, None, on)
        for i in np.flatnonzero(counts):
            got[i] += list(vec.new(i))
        for i in np.flatnonzero(on):
            s = singles[i]
            s.push(y[i : i + 1])
            want[i] += list(s.new(0))
            assert vec.moved[i] == s.moved[0]
            if s.moved[0] and moved_at[i] < 0:
                moved_at[i] = fed[i]
        fed += on
    assert np.all(fed == n)
    for i in range(N):
        assert len(want[i]) > 5
        np.testing.assert_array_equal(got[i], want[i])
    assert np.all(moved_at > 0)
    # the noise estimate of the stream (bounded blocks) is near the record's
    for i in range(N):
        assert vec.noise(i) == pytest.approx(estimate_noise_std(ys[i]), rel=0.15)


def test_matched_filter_streams_start_on_their_own_and_reset():
    N = 3
    t, y = thermostat(TAUS, seed=1)
    vec = StreamDetector(N, 0.02, gate=0.25, matched=MatchedSpec(THERMO, FILT))
    starts = [300, 500, 700]
    got = [[] for _ in range(N)]
    for k in range(len(y)):
        if k == 900:
            vec.reset(np.array([False, False, True]))
            got[2] = []
        counts = vec.push(np.full(N, y[k]), np.zeros(N))
        for i in np.flatnonzero(counts):
            got[i] += list(vec.new(i))
        for i in range(N):
            if k + 1 == starts[i] or (i == 2 and k + 1 == 1200):
                got[i] += list(vec.start(i, {"a": 1.3}, sigma=0.1))
    for i in range(N):
        got[i] += list(vec.finish(i))
    batch = detect_switches(THERMO, {"a": 1.3}, t, y, None, FILT, noise_std=0.1)
    np.testing.assert_allclose(got[0], batch.times, atol=1e-9)
    np.testing.assert_allclose(got[1], batch.times, atol=1e-9)
    later = detect_switches(THERMO, {"a": 1.3}, t[900:] - t[900], y[900:], None, FILT,
                            noise_std=0.1)  # fmt: skip
    np.testing.assert_allclose(got[2], later.times, atol=1e-9)


# ----------------------------------------------------------------------- flat cost


def test_a_million_samples_run_at_flat_cost_and_memory():
    """The pendulum's detection over 1e6 samples (14 h): state and per-block cost fixed."""
    det = StreamDetector(1, 0.05, gate=1.25, events=("extremum", 1.25))
    every = det.event_every
    n = 1_000_000
    t = np.arange(n) * 0.05
    y = 0.5 * np.cos(0.45 * t) + 0.01 * np.random.default_rng(0).standard_normal(n)
    blocks = y[: n - n % every].reshape(-1, 1, every)
    u = np.zeros((1, every))
    count = np.array([every])
    size = det.nbytes
    tracemalloc.start()
    times, found = [], 0
    for b, chunk in enumerate(blocks):
        if b % 10_000 == 0:
            times.append(time.perf_counter())
            mem = tracemalloc.get_traced_memory()[0]
            if b == 10_000:
                mem0 = mem
        det.push_chunk(chunk, u, count)
        found += int(det.counts[0])
    tracemalloc.stop()
    assert det.nbytes == size < 10_000
    assert mem - mem0 < 10_000
    lap = np.diff(times)
    assert np.median(lap[-3:]) < 2 * np.median(lap[:3]) + 0.01
    assert found == pytest.approx(n * 0.05 * 0.45 / math.pi, abs=2)  # every reversal


def test_the_identifiers_switch_history_is_bounded(monkeypatch):
    # an endless stream keeps the last MAX_SWITCHES instants (flat memory) and counts all
    from impulsive_gym.envs.rollout import rollout
    from impulsive_gym.estimators import online

    rec = rollout("impulsive/Thermostat-v0", 120.0, seed=0, dt=0.02)
    full = online.OnlineIdentifier("thermostat", 0.02)
    for k, yk in enumerate(rec.y_true):
        full.update(k * 0.02, float(yk))
    assert full.n_switches == len(full.switch_times) > 8
    monkeypatch.setattr(online, "MAX_SWITCHES", 5)
    kept = online.OnlineIdentifier("thermostat", 0.02)
    for k, yk in enumerate(rec.y_true):
        out = kept.update(k * 0.02, float(yk))
    assert kept.n_switches == full.n_switches
    assert out.switch_times == tuple(full.switch_times)[-5:]
