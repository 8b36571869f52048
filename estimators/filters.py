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
running trapezoid integral over the last ``D`` samples, realised as a running sum
interleaved with its own comb:

.. math::

    d_n = \tfrac{dt}{2} (x_n + x_{n-1}),\ d_0 = 0, \qquad
    b_n = b_{n-1} + (d_n - d_{n-D}),

so that ``b_n = \int_{t_n - T}^{t_n} x`` by the trapezoid rule, the first sample
weighted 1/2 (the signal jumps at ``t = 0``): the error is ``O(dt^2)``. The combs
``c_n = x_n - x_{n-D}`` come after the boxes, where the signal is continuous, so they are
exact; the delay is a shift by ``L`` samples. (Cascading ``N`` pure integrators first and
the combs after, the classic CIC order, drifts in float64; the interleaved running sum
does not.) The batch realisation (:meth:`BSplineBank.process`, :func:`bspline_bank`)
evaluates the recursions with ``numpy.cumsum``; the online one (:meth:`BSplineBank.step`)
evaluates the same recursions, in the same order, one sample at a time, and gives the
same bits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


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


# ------------------------------------------------------------------------- batch


class DelayLine:
    """The last ``length`` columns of a ``(channels, n)`` stream: delays across chunks."""

    def __init__(self, channels: int, length: int) -> None:
        self.buf = np.zeros((channels, length))

    def delayed(self, x: np.ndarray) -> np.ndarray:
        """``x`` delayed by ``length`` samples (zeros before the start); update the buffer."""
        length = self.buf.shape[1]
        if length == 0:
            return x
        n = x.shape[1]
        out = np.empty_like(x)
        if n >= length:
            out[:, :length] = self.buf
            out[:, length:] = x[:, : n - length]
            self.buf = x[:, n - length :].copy()
        else:
            full = np.concatenate([self.buf, x], axis=1)
            out[:] = full[:, :n]
            self.buf = full[:, n:].copy()
        return out

    def to_ring(self) -> list:
        """The buffer as a ring ``[slots, index]`` for :func:`push`.

        Each slot is the list of all channels' values at one sample, the oldest at the
        index, so a push moves one object whatever the number of channels.
        """
        return [self.buf.T.tolist(), 0]

    def from_ring(self, ring: list) -> None:
        """Take the buffer back from a ring made by :meth:`to_ring`."""
        slots, i = ring
        channels = self.buf.shape[0]
        if slots:
            self.buf = np.array(slots[i:] + slots[:i]).reshape(len(slots), channels).T.copy()


def push(ring: list, values: list[float]) -> list[float]:
    """Push one sample (all channels) into a ring; return the one it held (delayed)."""
    slots, i = ring
    if not slots:
        return values
    old = slots[i]
    slots[i] = values
    ring[1] = i + 1 if i + 1 < len(slots) else 0
    return old


class BSplineBank:
    """The filters ``s^k h`` applied to a stream of chunks, vectorised over samples.

    The state (box sums, last inputs, delay lines) is carried from chunk to chunk, so any
    chunking gives the same bits as one call. :meth:`step` runs the same recursions, in the
    same order, on one sample of plain floats (the online realisation: O(1) work per
    sample, no numpy call); the state moves between arrays and lists when the caller
    alternates.

    Args:
        n_channels: Number of signals filtered in parallel.
        dt: Sample period [s].
        filt: The kernel.
        derivatives: The orders ``k`` to output, each in ``[0, N]``.
    """

    def __init__(
        self,
        n_channels: int,
        dt: float,
        filt: BSplineFilter,
        derivatives: list[int] | tuple[int, ...],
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
        self.n_channels = n_channels
        self.n_box = self.order - min(self.derivatives)
        self.reset()

    def reset(self) -> None:
        """Forget all samples (back to ``t = 0``)."""
        c, d = self.n_channels, self.d
        self.started = False
        self.prev = [np.zeros(c) for _ in range(self.n_box)]
        self.acc = [np.zeros(c) for _ in range(self.n_box)]
        self.inc_lines = [DelayLine(c, d) for _ in range(self.n_box)]
        self.comb_lines = {k: [DelayLine(c, d) for _ in range(k)] for k in self.derivatives}
        self.lag_lines = {k: DelayLine(c, self.lag) for k in self.derivatives}
        self.ls: dict | None = None  # the state as lists while step() owns it

    def _to_lists(self) -> None:
        self.ls = {
            "prev": [p.tolist() for p in self.prev],
            "acc": [a.tolist() for a in self.acc],
            "inc": [line.to_ring() for line in self.inc_lines],
            "comb": {k: [line.to_ring() for line in lines] for k, lines in self.comb_lines.items()},
            "lag": {k: line.to_ring() for k, line in self.lag_lines.items()},
        }

    def _to_arrays(self) -> None:
        ls, self.ls = self.ls, None
        if ls is None:
            return
        self.prev = [np.array(p) for p in ls["prev"]]
        self.acc = [np.array(a) for a in ls["acc"]]
        for line, ring in zip(self.inc_lines, ls["inc"], strict=True):
            line.from_ring(ring)
        for k, lines in self.comb_lines.items():
            for line, ring in zip(lines, ls["comb"][k], strict=True):
                line.from_ring(ring)
        for k, line in self.lag_lines.items():
            line.from_ring(ls["lag"][k])

    def step(self, x: list[float]) -> dict[int, list[float]]:
        """One sample of every channel; return ``{k: outputs}`` at this sample."""
        if self.ls is None:
            self._to_lists()
        ls = self.ls
        half_dt = 0.5 * self.dt
        stages = [x]
        for j in range(self.n_box):
            z = stages[-1]
            prev, acc = ls["prev"][j], ls["acc"][j]
            if self.started:
                inc = [(zc + pc) * half_dt for zc, pc in zip(z, prev, strict=True)]
            else:
                inc = [0.0] * len(z)
            ls["prev"][j] = list(z)
            old = push(ls["inc"][j], inc)
            out = [a + (i - o) for a, i, o in zip(acc, inc, old, strict=True)]
            ls["acc"][j] = out
            stages.append(out)
        self.started = True
        outputs = {}
        for k in self.derivatives:
            v = stages[self.order - k]
            for ring in ls["comb"][k]:
                v = [a - b for a, b in zip(v, push(ring, v), strict=True)]
            outputs[k] = push(ls["lag"][k], v)
        return outputs

    def _box(self, j: int, x: np.ndarray) -> np.ndarray:
        inc = np.empty_like(x)
        np.add(x[:, 1:], x[:, :-1], out=inc[:, 1:])
        inc[:, 1:] *= 0.5 * self.dt
        inc[:, 0] = (x[:, 0] + self.prev[j]) * (0.5 * self.dt) if self.started else 0.0
        self.prev[j] = x[:, -1].copy()
        diff = inc - self.inc_lines[j].delayed(inc)
        diff[:, 0] += self.acc[j]
        np.cumsum(diff, axis=1, out=diff)
        self.acc[j] = diff[:, -1].copy()
        return diff

    def process(self, x: np.ndarray) -> dict[int, np.ndarray]:
        """Filter one chunk ``(n_channels, n)``; return ``{k: (s^k h) * x}`` on it."""
        self._to_arrays()
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.n_channels or x.shape[1] == 0:
            raise ValueError(
                f"x must have shape ({self.n_channels}, n >= 1), actual shape: {x.shape}"
            )
        stages = [x]
        for j in range(self.n_box):
            stages.append(self._box(j, stages[-1]))
        self.started = True
        out = {}
        for k in self.derivatives:
            y = stages[self.order - k]
            for line in self.comb_lines[k]:
                y = y - line.delayed(y)
            out[k] = self.lag_lines[k].delayed(y)
        return out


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
    out = BSplineBank(x2.shape[0], dt, filt, derivatives).process(x2)
    return {k: v[0] if flat else v for k, v in out.items()}
