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


# ------------------------------------------------------------------- the filter bank


class BSplineBank:
    """The filters ``s^k h``, each also delayed by extra lags, on a stream of signals.

    The state is the recent history of every stage: the input, the output of each box
    and each box's trapezoid increments, ``H`` samples of each (the longest tap's reach,
    ``max(k D + L + l) + 1``), kept in rings indexed by ``n mod H``. A comb and a delay
    are then reads of a history (``c_n = x_n - x_{n-D}``, evaluated where it is needed),
    so there is no other state. :meth:`process` (a chunk, vectorised over samples) and
    :meth:`step` (one sample, plain floats, straight-line code generated for this bank)
    evaluate the same recursions in the same order and give the same bits; any chunking
    gives the bits of one call. The rings move between an array (for :meth:`process`) and
    lists (for :meth:`step`) when the caller alternates.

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
        self.taps = [(k, v) for k in self.derivatives for v in self.lags]
        self.n_channels = int(n_channels)
        self.n_box = self.order - min(self.derivatives)
        reach = max(k * self.d + self.lag + v for k, v in self.taps)
        self.H = max(reach + 1, self.d + 1, 2)  # samples of history per ring
        # ring rows: stages 0 .. n_box (0: the input), then the increments of each box
        self.n_rows = 2 * self.n_box + 1
        # the rings as lists (step's state, filled when step() takes over); generated
        # code holds these very lists, so they only ever change in place
        self.lists = [[0.0] * self.H for _ in range(self.n_rows * self.n_channels)]
        self._advance = _compile_advance(self)
        self._read_all, self.tap_keys = _compile_reads(self, self.taps)
        self.reset()

    def reset(self) -> None:
        """Forget all samples (back to ``t = 0``)."""
        self.n = 0
        self.ring = np.zeros((self.n_rows, self.n_channels, self.H))
        self.owner = "array"

    def stage(self, s: int) -> int:
        """Ring row of stage ``s`` (``s`` boxes applied)."""
        return s

    def inc_row(self, j: int) -> int:
        """Ring row of the increments of box ``j``."""
        return self.n_box + 1 + j

    def _take_lists(self) -> None:
        """Hand the rings to :meth:`step` (in place: compiled code holds the lists)."""
        if self.owner != "lists":
            for ring, values in zip(
                self.lists, self.ring.reshape(-1, self.H).tolist(), strict=True
            ):
                ring[:] = values
            self.owner = "lists"

    def _take_array(self) -> None:
        if self.owner != "array":
            self.ring = np.array(self.lists).reshape(self.n_rows, self.n_channels, self.H)
            self.owner = "array"

    def advance(self, x) -> int:
        """One sample of every channel (a sequence of floats); return its ring index.

        The outputs at this sample are then reads of the rings (see :meth:`step`).
        """
        self._take_lists()
        i = self.n % self.H
        self._advance(x, i, self.n > 0, 0.5 * self.dt)
        self.n += 1
        return i

    def step(self, x) -> dict:
        """One sample of every channel; return ``{key: outputs}`` at this sample."""
        i = self.advance(x)
        values = self._read_all(i)
        out = {}
        for (key, c), v in zip(self.tap_keys, values, strict=True):
            out.setdefault(key, [0.0] * self.n_channels)[c] = v
        return out

    def _linear(self) -> np.ndarray:
        """The rings in time order, oldest first: ``(rows, channels, H)``."""
        return self.ring[:, :, (self.n - self.H + np.arange(self.H)) % self.H]

    def process(self, x: np.ndarray) -> dict:
        """Filter one chunk ``(n_channels, n)``; return ``{key: (s^k h) * x}`` on it."""
        self._take_array()
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.n_channels or x.shape[1] == 0:
            raise ValueError(
                f"x must have shape ({self.n_channels}, n >= 1), actual shape: {x.shape}"
            )
        n, H, d = x.shape[1], self.H, self.d
        hist = self._linear()
        half_dt = 0.5 * self.dt
        ext = [np.concatenate([hist[0], x], axis=1)]  # stage histories and the chunk
        incs = []
        for j in range(self.n_box):
            z = ext[j][:, H:]
            inc = np.empty_like(z)
            np.add(z[:, 1:], z[:, :-1], out=inc[:, 1:])
            inc[:, 1:] *= half_dt
            inc[:, 0] = (z[:, 0] + ext[j][:, H - 1]) * half_dt if self.n else 0.0
            inc_ext = np.concatenate([hist[self.inc_row(j)], inc], axis=1)
            diff = inc - inc_ext[:, H - d : H - d + n]
            diff[:, 0] += hist[self.stage(j + 1)][:, -1]
            np.cumsum(diff, axis=1, out=diff)
            ext.append(np.concatenate([hist[self.stage(j + 1)], diff], axis=1))
            incs.append(inc_ext)
        out = {}
        for k in self.derivatives:
            v = ext[self.order - k]
            for _ in range(k):
                v = v[:, d:] - v[:, :-d]
            for lag in self.lags:
                lo = H - k * d - self.lag - lag
                out[(k, lag) if self.keyed_by_lag else k] = v[:, lo : lo + n]
        # keep the last H samples of every history, at their ring positions
        pos = (self.n + n - H + np.arange(H)) % H
        for s, e in enumerate(ext):
            self.ring[self.stage(s)][:, pos] = e[:, -H:]
        for j, e in enumerate(incs):
            self.ring[self.inc_row(j)][:, pos] = e[:, -H:]
        self.n += n
        return out


# Straight-line code for one sample of a bank. The rings are lists of H floats (index
# ``n mod H``; a negative index wraps, so ``r[i - m]`` is the sample ``m`` before) bound
# once as closure variables; the generated function is built for the bank's lists, which
# therefore change in place only.


class StepCode:
    """The source of one per-sample function over a bank's rings, and its compilation.

    Args:
        bank: The bank whose rings (:attr:`BSplineBank.lists`) the code reads and writes.
        name: The function's name.
        args: Its arguments; they must include ``i`` (the ring index of the sample).
    """

    def __init__(self, bank: BSplineBank, name: str, args: str) -> None:
        self.bank, self.name, self.args = bank, name, args
        self.lines: list[str] = []
        self.rings: set[int] = set()
        self.offsets: set[int] = set()
        self.taps: dict[tuple[int, int, int, int], str] = {}

    def ring(self, row: int, c: int) -> str:
        """The local name of the ring of a row (stage or increments) and channel."""
        index = row * self.bank.n_channels + c
        self.rings.add(index)
        return f"r{index}"

    def at(self, offset: int) -> str:
        """The ring index ``offset`` samples before the current one."""
        if offset == 0:
            return "i"
        self.offsets.add(offset)
        return f"i_{offset}"

    def add(self, line: str) -> None:
        """Append a line of the function's body."""
        self.lines.append(line)

    def advance(self, inputs: list[str], always_started: bool = False) -> None:
        """Write one sample (channel ``c``'s value: the expression ``inputs[c]``).

        The same recursion as :meth:`BSplineBank.process`: the trapezoid increment
        (0 at the first sample, unless ``always_started``), then the running sum less
        the increment ``D`` samples back.
        """
        bank = self.bank
        started = "" if always_started else " if started else 0.0"
        for c in range(bank.n_channels):
            self.add(f"z = {inputs[c]}")
            self.add(f"{self.ring(0, c)}[i] = z")
            for j in range(bank.n_box):
                zin, inc, out = (self.ring(r, c) for r in (j, bank.inc_row(j), j + 1))
                self.add(f"inc = (z + {zin}[{self.at(1)}]) * half_dt{started}")
                self.add(f"{inc}[i] = inc")
                self.add(f"z = {out}[{self.at(1)}] + (inc - {inc}[{self.at(bank.d)}])")
                self.add(f"{out}[i] = z")

    def tap(self, k: int, c: int, lag: int) -> str:
        """A local holding ``(s^k h) * x_c`` delayed by ``lag`` samples (computed once)."""
        return self._comb(self.bank.order - k, c, k, self.bank.lag + lag)

    def _comb(self, s: int, c: int, k: int, offset: int) -> str:
        key = (s, c, k, offset)
        if key not in self.taps:
            if k == 0:
                expr = f"{self.ring(s, c)}[{self.at(offset)}]"
            else:
                a = self._comb(s, c, k - 1, offset)
                b = self._comb(s, c, k - 1, offset + self.bank.d)
                expr = f"{a} - {b}"
            name = f"v{len(self.taps)}"
            self.add(f"{name} = {expr}")
            self.taps[key] = name
        return self.taps[key]

    def compile(self, returns: str, namespace: dict | None = None):
        """The function, bound to the bank's rings; it returns the expression ``returns``."""
        text = "\n".join(
            [
                "def _make(R):",
                *(f"    r{k} = R[{k}]" for k in sorted(self.rings)),
                f"    def {self.name}({self.args}):",
                *(f"        i_{m} = i - {m}" for m in sorted(self.offsets)),
                *(f"        {line}" for line in self.lines),
                f"        return {returns}",
                f"    return {self.name}",
            ]
        )
        scope = dict(namespace or {})
        exec(compile(text, f"<impulsive_gym generated {self.name}>", "exec"), scope)
        return scope["_make"](self.bank.lists)


def _compile_advance(bank: BSplineBank):
    """``advance(x, i, started, half_dt)``: write one sample into every ring."""
    code = StepCode(bank, "advance", "x, i, started, half_dt")
    code.advance([f"x[{c}]" for c in range(bank.n_channels)])
    return code.compile("None")


def _compile_reads(bank: BSplineBank, taps):
    """``read(i)``: every tap of every channel; and their ``(key, channel)`` order."""
    code = StepCode(bank, "read", "i")
    keys, names = [], []
    for k, lag in taps:
        for c in range(bank.n_channels):
            names.append(code.tap(k, c, lag))
            keys.append(((k, lag) if bank.keyed_by_lag else k, c))
    return code.compile(f"({', '.join(names)},)"), keys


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
