r"""Compactly supported B-spline filters and their derivatives, batch and online.

One time/shape convention for the whole estimator layer: a signal is sampled at
``t_n = n dt``, ``n = 0, 1, ...``, as an array of shape ``(n_samples,)`` (or
``(n_channels, n_samples)`` for a bank); the signal is zero before ``t = 0`` and may jump
there.

The filter is the seed's kernel

.. math::

    h(s) = e^{-s \tau} \left( \frac{1 - e^{-sT}}{s} \right)^N ,

an ``N``-fold box of width ``T`` (a B-spline of degree ``N - 1``) delayed by ``\tau``,
supported on ``[\tau, \tau + N T]``. Its derivatives are

.. math::

    s^k h(s) = e^{-s \tau} (1 - e^{-sT})^k \left( \frac{1 - e^{-sT}}{s} \right)^{N-k},

``N - k`` boxes followed by ``k`` combs: a piecewise polynomial kernel for ``k < N`` and
the exact comb ``sum_m (-1)^m C(N, m) delta(t - tau - m T)`` for ``k = N``.

Discretisation (``T = D dt``, ``tau = L dt`` with integers ``D, L``). Each box is a
running integral over the last ``D`` samples, realised as a running sum interleaved
with its own comb:

.. math::

    d_n = \tfrac{dt}{24} (9 x_n + 19 x_{n-1} - 5 x_{n-2} + x_{n-3}),\ d_0 = 0, \qquad
    b_n = b_{n-1} + (d_n - d_{n-D}),

so that ``b_n = \int_{t_n - T}^{t_n} x`` by the 4th-order Adams-Moulton rule (the
cubic through the last four samples; the trapezoid ``dt (x_n + x_{n-1}) / 2`` for
``n = 1, 2``, the first sample weighted 1/2 since the signal jumps at ``t = 0``): the
error is ``O(dt^4)`` where ``x`` is smooth (the trapezoid's ``O(dt^2)`` biases the
estimates where a knot spans few samples), and each box reads 2 samples before its
``D``. The combs
``c_n = x_n - x_{n-D}`` come after the boxes, where the signal is continuous, so they are
exact; the delay is a shift by ``L`` samples. (Cascading ``N`` pure integrators first and
the combs after, the classic CIC order, drifts in float64; the interleaved running sum
does not.) The recursion is one compiled kernel (:func:`~._kernels.bank_advance`), run
sample after sample by the batch (:meth:`BSplineBank.process`, :func:`bspline_bank`),
the online (:meth:`BSplineBank.step`) and the estimator's paths alike; the state is the
last samples of every stage (``d_{n-D}`` is recomputed from ``x``'s).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ._kernels import bank_depth, bank_run, bank_shape


class FilterDesignError(ValueError):
    """A filter that cannot be realised on the sampling grid or violates the dwell bound."""


def grid_samples(name: str, value: float, dt: float) -> int:
    """A duration [s] as a whole number of samples of ``dt`` (to 1e-9), or the error."""
    if not (0 < dt < math.inf):
        raise FilterDesignError(f"dt must be finite and > 0 [s], actual value: {dt!r}")
    n = round(value / dt)
    if abs(n * dt - value) > 1e-9 * max(value, dt):
        raise FilterDesignError(
            f"{name} must be a whole number of samples of dt = {dt!r} s, "
            f"actual value: {value!r} s ({value / dt!r} samples)"
        )
    return int(n)


@dataclasses.dataclass(frozen=True)
class BSplineFilter:
    """The kernel ``h(s) = e^{-s tau} ((1 - e^{-sT}) / s)^N``.

    Attributes:
        order: ``N`` >= 1, the number of boxes (the filter's relative degree).
        knot: ``T`` [s] > 0, the width of each box.
        delay: ``tau`` [s] >= 0.
    """

    order: int
    knot: float
    delay: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.order, bool) or not isinstance(self.order, int) or self.order < 1:
            raise FilterDesignError(f"order must be an integer >= 1, actual value: {self.order!r}")
        if not (0 < self.knot < math.inf):
            raise FilterDesignError(f"knot must be finite and > 0 [s], actual value: {self.knot!r}")
        if not (0 <= self.delay < math.inf):
            raise FilterDesignError(
                f"delay must be finite and >= 0 [s], actual value: {self.delay!r}"
            )

    @property
    def support(self) -> float:
        """End of the support, ``tau + N T`` [s]."""
        return self.delay + self.order * self.knot

    def samples(self, dt: float) -> tuple[int, int]:
        """The knot and delay in samples, ``(D, L)``, checked to lie on the grid.

        Raises:
            FilterDesignError: If ``T / dt`` or ``tau / dt`` is not an integer (to 1e-9).
        """
        d = grid_samples("knot", self.knot, dt)
        if d < 1:
            raise FilterDesignError(
                f"knot must span at least one sample, actual value: {self.knot!r}"
            )
        return d, grid_samples("delay", self.delay, dt)

    def kernel(self, t: np.ndarray, k: int = 0) -> np.ndarray:
        """Exact values of the kernel ``s^k h`` at times ``t`` [s], for ``k < N``.

        The B-spline of degree ``N - 1 - k`` built by ``k`` combs; at a knot the average
        of the one-sided limits (for plots and tests; the filtering never samples it).
        """
        if not 0 <= k < self.order:
            raise ValueError(f"k must be in [0, {self.order - 1}], actual value: {k!r}")
        t = np.asarray(t, dtype=np.float64) - self.delay
        n_box = self.order - k
        out = np.zeros_like(t)
        for m in range(k + 1):
            out += (-1) ** m * math.comb(k, m) * _box_power(t - m * self.knot, n_box, self.knot)
        return out


def _box_power(t: np.ndarray, n: int, width: float) -> np.ndarray:
    """Kernel of ``((1 - e^{-s w}) / s)^n``: the cardinal B-spline, by its truncated powers."""
    out = np.zeros_like(t)
    for m in range(n + 1):
        shifted = t - m * width
        if n == 1:
            # a box: average value 1/2 at its two edges
            pos = np.where(shifted > 0, 1.0, np.where(shifted == 0, 0.5, 0.0))
        else:
            pos = np.where(shifted > 0, shifted, 0.0) ** (n - 1) / math.factorial(n - 1)
        out += (-1) ** m * math.comb(n, m) * pos
    return out


# ------------------------------------------------------------------- the filter bank


class BSplineBank:
    """The filters ``s^k h``, each also delayed by extra lags, on a stream of signals.

    The state is the recent history of every stage (the input and the running box sums),
    in rings indexed by ``n mod depth``; :meth:`process` (a chunk) and :meth:`step` (one
    sample) run the same compiled recursion (:func:`~._kernels.bank_advance`, read by
    :func:`~._kernels.bank_tap`), so any chunking gives the bits of one call.

    Args:
        n_channels: Number of signals filtered in parallel.
        dt: Sample period [s].
        filt: The kernel.
        derivatives: The orders ``k`` to output, each in ``[0, N]``.
        lags: Extra delays [samples] of the outputs; None: no extra delay, and the
            outputs are keyed by ``k`` alone (otherwise by ``(k, lag)``).
    """

    def __init__(
        self,
        n_channels: int,
        dt: float,
        filt: BSplineFilter,
        derivatives: list[int] | tuple[int, ...],
        lags: list[int] | tuple[int, ...] | None = None,
    ) -> None:
        self.d, self.lag = filt.samples(dt)
        self.dt = float(dt)
        self.order = filt.order
        self.derivatives = tuple(derivatives)
        for k in self.derivatives:
            if not 0 <= k <= self.order:
                raise FilterDesignError(
                    f"derivative order must be in [0, {self.order}], actual value: {k!r}"
                )
        self.keyed_by_lag = lags is not None
        self.lags = tuple(int(v) for v in (lags if lags is not None else (0,)))
        if any(v < 0 for v in self.lags):
            raise ValueError(f"lags must be >= 0 [samples], actual value: {lags!r}")
        self.n_channels = int(n_channels)
        self.keys = [
            (k, v) if self.keyed_by_lag else k for k in self.derivatives for v in self.lags
        ]
        self.taps = np.array(
            [(k, self.lag + v, c) for k in self.derivatives for v in self.lags
             for c in range(self.n_channels)],
            dtype=np.int64,
        ).reshape(-1, 3)  # fmt: skip
        depth = bank_depth(self.order, self.d, self.lag + max(self.lags))
        self.ring = np.zeros(bank_shape(self.order, self.n_channels, depth))
        self.reset()

    def reset(self) -> None:
        """Forget all samples (back to ``t = 0``)."""
        self.n = 0
        self.ring[:] = 0.0

    def process(self, x: np.ndarray) -> dict:
        """Filter one chunk ``(n_channels, n)``; return ``{key: (s^k h) * x}`` on it."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.n_channels or x.shape[1] == 0:
            raise ValueError(
                f"x must have shape ({self.n_channels}, n >= 1), actual shape: {x.shape}"
            )
        n = x.shape[1]
        out = np.empty((len(self.taps), n))
        bank_run(self.ring, self.n, x, self.d, 0.5 * self.dt, self.taps, out)
        self.n += n
        c = self.n_channels
        return {key: out[i * c : (i + 1) * c] for i, key in enumerate(self.keys)}

    def step(self, x) -> dict:
        """One sample of every channel; return ``{key: outputs}`` at this sample."""
        out = self.process(np.asarray(x, dtype=np.float64).reshape(self.n_channels, 1))
        return {key: v[:, 0].tolist() for key, v in out.items()}


def bspline_bank(
    x: np.ndarray, dt: float, filt: BSplineFilter, derivatives: list[int] | tuple[int, ...]
) -> dict[int, np.ndarray]:
    """Filter whole signals by ``s^k h`` for each requested ``k`` (batch).

    Args:
        x: Signals, shape ``(n_samples,)`` or ``(n_channels, n_samples)``.
        dt: Sample period [s].
        filt: The kernel.
        derivatives: The orders ``k``, each in ``[0, N]``.

    Returns:
        ``{k: (s^k h) * x}``, each of the shape of ``x``.
    """
    x = np.asarray(x, dtype=np.float64)
    flat = x.ndim == 1
    x2 = x[None] if flat else x
    bank = _cached_bank(x2.shape[0], float(dt), filt, tuple(derivatives))
    bank.reset()
    out = bank.process(x2)
    return {k: v[0] if flat else v for k, v in out.items()}


@functools.lru_cache(maxsize=64)
def _cached_bank(
    n_channels: int, dt: float, filt: BSplineFilter, derivatives: tuple
) -> BSplineBank:
    """One bank per design for :func:`bspline_bank` (reset before each use)."""
    return BSplineBank(n_channels, dt, filt, derivatives)
