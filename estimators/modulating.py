r"""Modulating functions ``alpha(t)`` with exact derivatives.

The seed multiplies the model (8) by smooth ``alpha_k`` whose derivatives of order
``< n`` vanish at ``t = 0``; by eq. (6) this annihilates the initial-condition term
``psi_0`` (of order ``n - 1``) and, by eq. (5), turns each impulse into
``b_j alpha(t_j) delta(t - t_j)`` (eq. 13).

Here a modulating function is a real trigonometric polynomial

.. math::

    \alpha(t) = \sum_{k=-K}^{K} c_k e^{i k \omega t}, \qquad c_{-k} = \overline{c_k},

which covers the seed's choices (``sin(2t)``, ``sin^2(t)``, ``sin^3(t)``, ``1``) and
whose derivatives are exact: ``alpha^{(m)}`` has coefficients ``(i k omega)^m c_k``.
Products are exact too (a convolution of the coefficients), and periodic functions keep
the modulated data bounded (Sec. 4.2).
"""

from __future__ import annotations

import math

import numpy as np


class ModulatingFunction:
    """A real trigonometric polynomial ``sum_k c_k exp(i k omega t)``.

    Args:
        omega: Fundamental angular frequency [rad/s] (> 0; any value for a constant).
        coeffs: Complex coefficients ``c_{-K}, ..., c_K``, shape ``(2K + 1,)``, conjugate
            symmetric.
        name: A label for reports, e.g. ``"sin^3(0.5 t)"``.
    """

    def __init__(self, omega: float, coeffs: np.ndarray, name: str = "alpha") -> None:
        coeffs = np.asarray(coeffs, dtype=np.complex128)
        if coeffs.ndim != 1 or len(coeffs) % 2 != 1:
            raise ValueError(f"coeffs must have odd length 2K + 1, actual shape: {coeffs.shape}")
        if not np.allclose(coeffs, np.conj(coeffs[::-1]), rtol=0, atol=1e-14):
            raise ValueError("coeffs must be conjugate symmetric (a real function)")
        if not (0 < omega < math.inf):
            raise ValueError(f"omega must be finite and > 0 [rad/s], actual value: {omega!r}")
        self.omega = float(omega)
        self.coeffs = coeffs
        self.name = name

    @property
    def degree(self) -> int:
        """``K``, the highest harmonic."""
        return (len(self.coeffs) - 1) // 2

    @classmethod
    def constant(cls, value: float = 1.0, omega: float = 1.0) -> ModulatingFunction:
        """``alpha(t) = value`` (it does not vanish at 0: for detection, not annihilation)."""
        return cls(omega, np.array([value], dtype=np.complex128), name=f"{value:g}")

    @classmethod
    def sin_power(cls, omega: float, power: int, cos_power: int = 0) -> ModulatingFunction:
        """``sin^p(omega t) cos^q(omega t)``: its derivatives of order ``< p`` vanish at 0."""
        if power < 0 or cos_power < 0:
            raise ValueError(f"powers must be >= 0, actual value: {(power, cos_power)!r}")
        sin1 = np.array([0.5j, 0.0, -0.5j])  # sin = (e^{i w t} - e^{-i w t}) / (2 i)
        cos1 = np.array([0.5, 0.0, 0.5])
        c = np.array([1.0 + 0j])
        for _ in range(power):
            c = np.convolve(c, sin1)
        for _ in range(cos_power):
            c = np.convolve(c, cos1)
        name = f"sin^{power}({omega:g} t)" + (f" cos^{cos_power}({omega:g} t)" if cos_power else "")
        return cls(omega, c, name=name)

    def __mul__(self, other: ModulatingFunction) -> ModulatingFunction:
        if self.degree and other.degree and not math.isclose(self.omega, other.omega):
            raise ValueError(
                f"can only multiply functions of one fundamental, actual values: "
                f"{self.omega!r} and {other.omega!r}"
            )
        omega = self.omega if self.degree else other.omega
        return ModulatingFunction(
            omega, np.convolve(self.coeffs, other.coeffs), name=f"{self.name} * {other.name}"
        )

    def derivative_coeffs(self, m: int) -> np.ndarray:
        """Coefficients of ``alpha^{(m)}``."""
        k = np.arange(-self.degree, self.degree + 1)
        return self.coeffs * (1j * k * self.omega) ** m

    def __call__(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """``alpha^{(m)}(t)``, exact, for ``t`` of any shape [s]."""
        t = np.asarray(t, dtype=np.float64)
        c = self.derivative_coeffs(m)
        k = np.arange(-self.degree, self.degree + 1)
        # Real part of sum_k c_k e^{i k w t}: pair k and -k.
        out = np.full(t.shape, c[self.degree].real)
        for j in range(1, self.degree + 1):
            ck = c[self.degree + j]
            phase = k[self.degree + j] * self.omega * t
            out = out + 2.0 * (ck.real * np.cos(phase) - ck.imag * np.sin(phase))
        return out

    def vanishing_order(self, tol: float = 1e-12) -> int:
        """The number of leading derivatives that vanish at ``t = 0`` (``alpha^{(i)}(0) = 0``)."""
        scale = np.sum(np.abs(self.coeffs))
        i = 0
        while i < 64:
            value = float(self(0.0, i))
            if abs(value) > tol * scale * max(1.0, (self.degree * self.omega) ** i):
                return i
            i += 1
        return i

    def check_annihilates(self, n: int) -> None:
        """Raise ``ValueError`` unless ``alpha^{(i)}(0) = 0`` for every ``i < n``.

        That is what annihilates an initial-condition term of order ``n - 1`` (eq. 6).
        """
        v = self.vanishing_order()
        if v < n:
            raise ValueError(
                f"the modulating function {self.name} must vanish at t = 0 with its first "
                f"{n - 1} derivatives to annihilate the initial conditions of an order-{n} "
                f"model; its derivative of order {v} is {float(self(0.0, v))!r} at t = 0"
            )

    def __repr__(self) -> str:
        return f"ModulatingFunction({self.name})"
