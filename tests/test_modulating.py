"""Modulating functions: exact derivatives and the annihilation condition (eq. 6)."""

import math

import numpy as np
import pytest

from impulsive_gym.estimators.modulating import ModulatingFunction, SmoothStep


def numeric_derivative(f, t, m, h=1e-3):
    """m-th derivative by a centred 8th-order stencil applied m times."""
    if m == 0:
        return f(t)
    c = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    offsets = np.arange(-4, 5) * h
    return (
        sum(ci * numeric_derivative(f, t + o, m - 1, h) for ci, o in zip(c, offsets, strict=True))
        / h
    )


@pytest.mark.parametrize("m", [0, 1, 2, 3])
def test_sin_power_derivatives_are_exact(m):
    alpha = ModulatingFunction.sin_power(1.7, 3, cos_power=1)
    t = np.linspace(0.1, 4.0, 9)
    closed = {
        0: np.sin(1.7 * t) ** 3 * np.cos(1.7 * t),
    }[0]
    np.testing.assert_allclose(alpha(t), closed, rtol=0, atol=1e-14)
    np.testing.assert_allclose(alpha(t, m), numeric_derivative(alpha, t, m), rtol=0, atol=1e-6)


def test_products_and_the_seeds_choices():
    s2 = ModulatingFunction.sin_power(1.0, 2)
    s3 = s2 * ModulatingFunction.sin_power(1.0, 1)  # the seed's alpha_2 = alpha_1 sin(t)
    t = np.linspace(0, 5, 11)
    np.testing.assert_allclose(s3(t), np.sin(t) ** 3, atol=1e-15)
    np.testing.assert_allclose(s3(t, 1), 3 * np.sin(t) ** 2 * np.cos(t), atol=1e-14)
    one = ModulatingFunction.constant()
    np.testing.assert_array_equal(one(t), 1.0)
    assert one.vanishing_order() == 0


@pytest.mark.parametrize(("power", "expected"), [(0, 0), (1, 1), (2, 2), (3, 3)])
def test_vanishing_order_of_sin_powers(power, expected):
    assert ModulatingFunction.sin_power(2.0, power).vanishing_order() == expected


def test_check_annihilates_names_the_failing_derivative():
    alpha = ModulatingFunction.sin_power(2.0, 1)  # the seed's Sec. 4.1 sin(2t): alpha'(0) = 2
    alpha.check_annihilates(1)
    with pytest.raises(ValueError, match=r"order 1 is 2\.0"):
        alpha.check_annihilates(2)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_smooth_step_is_cn_flat_at_both_ends_and_one_after(n):
    step = SmoothStep(0.8, n)
    assert step.vanishing_order() == n + 1
    step.check_annihilates(n + 1)
    for m in range(1, n + 1):
        assert abs(float(step(0.8 - 1e-12, m))) < 1e-6
        assert float(step(0.8 + 1e-9, m)) == 0.0
    assert float(step(2.0)) == 1.0 and float(step(0.4)) == pytest.approx(0.5)
    t = np.linspace(0.05, 0.75, 7)
    for m in range(n + 1):
        np.testing.assert_allclose(step(t, m), numeric_derivative(step, t, m, h=1e-3), atol=1e-5)


def test_smooth_step_times_a_sine_uses_leibniz():
    sine = ModulatingFunction.sin_power(3.0, 1)
    prod = SmoothStep(1.0, 2, sine)
    t = np.linspace(0.1, 2.0, 9)
    for m in range(4):
        np.testing.assert_allclose(prod(t, m), numeric_derivative(prod, t, m), atol=1e-5)
    assert prod.vanishing_order() == 4  # step: 3 vanishing derivatives, sine: 1


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, np.array([1.0])), "omega"),
        ((1.0, np.array([1.0, 0.0])), "odd"),
        ((1.0, np.array([1j, 0.0, 1j])), "conjugate"),
    ],
)
def test_bad_modulating_functions(args, match):
    with pytest.raises(ValueError, match=match):
        ModulatingFunction(*args)
    with pytest.raises(ValueError, match="rise"):
        SmoothStep(-1.0, 2)
    assert math.isfinite(ModulatingFunction.sin_power(1.0, 2)(0.3))
