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
        self._cache: dict[int, tuple[float, list[tuple[int, float, float]]]] = {}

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

    def real_coefficients(self, m: int) -> tuple[float, list[tuple[int, float, float]]]:
        """``alpha^{(m)} = const + sum_j (cos_j cos(j w t) + sin_j sin(j w t))`` (cached).

        Returns:
            ``(const, [(j, cos_j, sin_j), ...])``: the real form, pairing ``k`` and ``-k``.
        """
        if m not in self._cache:
            c = self.derivative_coeffs(m)[self.degree :]
            self._cache[m] = (
                float(c[0].real),
                [
                    (j, float(2 * c[j].real), float(-2 * c[j].imag))
                    for j in range(1, self.degree + 1)
                ],
            )
        return self._cache[m]

    def __call__(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """``alpha^{(m)}(t)``, exact, for ``t`` of any shape [s]."""
        return self.evaluate(t, [m])[m]

    def evaluate(
        self, t: np.ndarray, orders: range | list[int], trig: dict | None = None
    ) -> dict[int, np.ndarray]:
        """``{m: alpha^{(m)}(t)}`` for several orders, sharing the sines and cosines.

        Args:
            t: Times [s].
            orders: Derivative orders.
            trig: A cache ``{angular frequency: (cos, sin)}`` shared by several functions
                evaluated on the same ``t`` (filled here).
        """
        t = np.asarray(t, dtype=np.float64)
        trig = {} if trig is None else trig
        for j in range(1, self.degree + 1):
            w = j * self.omega
            if w not in trig:
                trig[w] = (np.cos(w * t), np.sin(w * t))
        out = {}
        for m in orders:
            const, harmonics = self.real_coefficients(m)
            val = np.full(t.shape, const)
            for j, cos_c, sin_c in harmonics:
                cos_t, sin_t = trig[j * self.omega]
                if cos_c:
                    val = val + cos_c * cos_t
                if sin_c:
                    val = val + sin_c * sin_t
            out[m] = val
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


class SmoothStep:
    r"""A smooth step from 0 to 1 over ``[0, rise]``, then ``1``: no blind spot after it.

    ``alpha(t) = S(t / rise)`` with the polynomial smoothstep of order ``n``,

    .. math::

        S(x) = x^{n+1} \sum_{k=0}^{n} \binom{n+k}{k} \binom{2n+1}{n-k} (-x)^k ,

    whose derivatives of orders ``1..n`` vanish at both ends and of orders ``0..n`` at
    ``x = 0``: ``alpha`` is ``C^n``, annihilates initial conditions of order ``<= n``
    (eq. 6), and equals 1 after ``rise`` so no switch is hidden by a zero of ``alpha``.

    Args:
        rise: Rise time [s] > 0.
        n: Smoothness order >= 0.
        times: Optional factor, a :class:`ModulatingFunction` multiplying the step.
    """

    def __init__(self, rise: float, n: int, times: ModulatingFunction | None = None) -> None:
        if not (0 < rise < math.inf):
            raise ValueError(f"rise must be finite and > 0 [s], actual value: {rise!r}")
        if n < 0:
            raise ValueError(f"n must be >= 0, actual value: {n!r}")
        self.rise = float(rise)
        self.n = int(n)
        self.times = times
        coeffs = np.zeros(2 * n + 2)
        for k in range(n + 1):
            coeffs[n + 1 + k] = math.comb(n + k, k) * math.comb(2 * n + 1, n - k) * (-1) ** k
        self.poly = np.polynomial.Polynomial(coeffs)
        self._cache: dict[int, np.ndarray] = {}
        self.name = f"step_{n}({rise:g} s)" + (f" * {times.name}" if times else "")

    def _coeffs(self, m: int) -> np.ndarray:
        """Ascending coefficients of ``d^m/dt^m S(t / rise)`` in powers of ``t / rise``."""
        if m not in self._cache:
            self._cache[m] = self.poly.deriv(m).coef / self.rise**m if m else self.poly.coef
        return self._cache[m]

    def _step(self, t: np.ndarray, m: int) -> np.ndarray:
        # Right-continuous: at t = 0 the derivatives are the limits from the right.
        x = t / self.rise
        c = self._coeffs(m)
        xc = np.clip(x, 0.0, 1.0)
        val = np.full(x.shape, c[-1])
        for ci in c[-2::-1]:  # Horner
            val = val * xc + ci
        if m == 0:
            return np.where(x >= 1, 1.0, np.where(x <= 0, 0.0, val))
        return np.where((x >= 0) & (x < 1), val, 0.0)

    def __call__(self, t: np.ndarray | float, m: int = 0) -> np.ndarray:
        """``alpha^{(m)}(t)``, exact (Leibniz rule for the product with ``times``)."""
        return self.evaluate(t, [m])[m]

    def evaluate(
        self, t: np.ndarray, orders: range | list[int], trig: dict | None = None
    ) -> dict[int, np.ndarray]:
        """``{m: alpha^{(m)}(t)}`` for several orders (Leibniz rule with ``times``).

        ``trig`` is passed to the factor's :meth:`ModulatingFunction.evaluate`.
        """
        t = np.asarray(t, dtype=np.float64)
        orders = list(orders)
        top = max(orders)
        if t.size and t.min() >= self.rise:  # after the rise: the step is 1, its derivatives 0
            steps = {i: (np.ones(t.shape) if i == 0 else None) for i in range(top + 1)}
        else:
            steps = {i: self._step(t, i) for i in range(top + 1)}
        if self.times is None:
            return {m: steps[m] if steps[m] is not None else np.zeros(t.shape) for m in orders}
        factors = self.times.evaluate(t, range(top + 1), trig)
        out = {}
        for m in orders:
            val = np.zeros(t.shape)
            for i in range(m + 1):
                if steps[i] is not None:
                    val = val + math.comb(m, i) * steps[i] * factors[m - i]
            out[m] = val
        return out

    def vanishing_order(self, tol: float = 1e-12) -> int:
        """The number of leading derivatives that vanish at ``t = 0``."""
        i = 0
        while i < 64 and abs(float(self(0.0, i))) <= tol:
            i += 1
        return i

    check_annihilates = ModulatingFunction.check_annihilates

    def __repr__(self) -> str:
        return f"SmoothStep({self.name})"
