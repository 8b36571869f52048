"""The B-spline filters: exact convolutions, online == batch, chunks, long-run drift."""

import itertools
import math

import numpy as np
import pytest

from impulsive_gym.estimators.filters import (
    BSplineBank,
    BSplineFilter,
    FilterDesignError,
    bspline_bank,
)


def laplace(filt, s, k):
    """s^k h(s) for h = e^{-s tau} ((1 - e^{-sT}) / s)^N."""
    return s**k * np.exp(-s * filt.delay) * ((1 - np.exp(-s * filt.knot)) / s) ** filt.order


@pytest.mark.parametrize("order", [2, 3, 4])
def test_batch_matches_the_exact_convolution_of_a_sinusoid_to_order_dt4(order):
    omega, c = 2.3, 0.7
    filt = BSplineFilter(order, 0.25, delay=0.1)
    errors = []
    for dt in (0.01, 0.005):
        t = np.arange(round(4.0 / dt) + 1) * dt
        x = np.cos(omega * t) + c
        out = bspline_bank(x, dt, filt, list(range(order + 1)))
        late = t >= filt.support + 0.05
        err = 0.0
        for k in range(order + 1):
            exact = np.real(np.exp(1j * omega * t) * laplace(filt, 1j * omega, k))
            exact = exact + (c * filt.knot**order if k == 0 else 0.0)
            scale = np.max(np.abs(exact[late]))
            err = max(err, np.max(np.abs(out[k][late] - exact[late])) / scale)
        errors.append(err)
    assert errors[0] < 1e-6
    assert 12.0 < errors[0] / errors[1] < 20.0  # fourth order in dt


def test_first_sample_weight_one_half_gives_second_order_after_a_jump():
    # x = 1 for t >= 0 (a jump at t = 0): one box gives min(t, T) exactly.
    filt = BSplineFilter(1, 0.3)
    dt = 0.01
    t = np.arange(100) * dt
    out = bspline_bank(np.ones_like(t), dt, filt, [0])[0]
    np.testing.assert_allclose(out, np.minimum(t, 0.3), rtol=0, atol=1e-14)


def test_online_equals_batch_bit_for_bit_and_chunks_equal_one_call():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 2000)).cumsum(axis=1)
    filt = BSplineFilter(3, 0.07, delay=0.03)
    ks = [0, 1, 2, 3]
    batch = bspline_bank(x, 0.01, filt, ks)
    bank = BSplineBank(3, 0.01, filt, ks)
    online = {k: np.empty_like(x) for k in ks}
    for n in range(x.shape[1]):
        out = bank.step(list(x[:, n]))
        for k in ks:
            online[k][:, n] = out[k]
    for k in ks:
        np.testing.assert_array_equal(online[k], batch[k])
    # alternating blocks and single samples on one bank: the same bits again
    mixed = BSplineBank(3, 0.01, filt, ks)
    parts = []
    for i, (lo, hi) in enumerate(((0, 500), (500, 700), (700, 1500), (1500, 2000))):
        if i % 2:
            steps = [mixed.step(list(x[:, n])) for n in range(lo, hi)]
            parts.append({k: np.stack([out[k] for out in steps], axis=1) for k in ks})
        else:
            parts.append(mixed.process(x[:, lo:hi]))
    for k in ks:
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts], axis=1), batch[k])


def test_alternating_within_the_first_knot_gives_the_bits_of_one_call():
    # the boundaries fall where the first increment (0) and the first one subtracted
    # D samples later (also 0) are special: samples 0, 1, D - 1, D, D + 1 (D = 7)
    rng = np.random.default_rng(2)
    x = rng.normal(size=(2, 60))
    filt = BSplineFilter(3, 0.07, delay=0.02)
    ks = [0, 1, 2, 3]
    batch = bspline_bank(x, 0.01, filt, ks)
    bank = BSplineBank(2, 0.01, filt, ks)
    cuts = [0, 1, 2, 7, 8, 9, 15, 60]  # steps take samples 1, D and D + 2 .. 14
    parts = []
    for i, (lo, hi) in enumerate(itertools.pairwise(cuts)):
        if i % 2:
            steps = [bank.step(list(x[:, n])) for n in range(lo, hi)]
            parts.append({k: np.stack([out[k] for out in steps], axis=1) for k in ks})
        else:
            parts.append(bank.process(x[:, lo:hi]))
    for k in ks:
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts], axis=1), batch[k])


def test_ten_million_samples_do_not_drift_from_the_discrete_convolution():
    dt, n = 1e-3, 10_000_000
    filt = BSplineFilter(3, 0.05)
    d = 50
    t = np.arange(n) * dt
    x = np.sin(2 * math.pi * 0.37 * t) + 0.3 * np.cos(2 * math.pi * 1.9 * t)
    out = bspline_bank(x, dt, filt, [0, 2])
    # a box: d increments, each the 4th-order Adams-Moulton rule of the last 4 samples
    box = np.convolve(np.ones(d), dt / 24 * np.array([9.0, 19.0, -5.0, 1.0]))
    taps0 = np.convolve(np.convolve(box, box), box)
    comb = np.r_[1.0, np.zeros(d - 1), -1.0]
    taps2 = np.convolve(np.convolve(box, comb), comb)
    for k, taps in ((0, taps0), (2, taps2)):
        idx = np.arange(n - 1000, n)
        exact = np.array([np.dot(taps, x[i - len(taps) + 1 : i + 1][::-1]) for i in idx])
        scale = np.max(np.abs(exact))
        assert np.max(np.abs(out[k][idx] - exact)) / scale < 1e-9


def test_kernel_values_are_the_b_spline():
    filt = BSplineFilter(2, 1.0)  # triangle on [0, 2]
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
    np.testing.assert_allclose(filt.kernel(t), [0.0, 0.5, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(filt.kernel(t, 1), [0.5, 1.0, 0.0, -1.0, -0.5, 0.0])
    assert filt.support == 2.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"order": 0, "knot": 1.0}, "order"),
        ({"order": 2, "knot": 0.0}, "knot"),
        ({"order": 2, "knot": 1.0, "delay": -1.0}, "delay"),
        ({"order": 2.5, "knot": 1.0}, "order"),
    ],
)
def test_bad_filters_are_rejected(kwargs, match):
    with pytest.raises(FilterDesignError, match=match):
        BSplineFilter(**kwargs)


def test_knots_must_lie_on_the_sampling_grid():
    with pytest.raises(FilterDesignError, match=r"knot must be a whole number.*0\.105"):
        BSplineFilter(3, 0.105).samples(0.01)
    with pytest.raises(FilterDesignError, match="derivative order"):
        bspline_bank(np.zeros(10), 0.01, BSplineFilter(2, 0.05), [3])
