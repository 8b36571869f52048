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
same bits. Both keep the same state, the last samples of every stage (``d_{n-D}`` is
recomputed from ``x``'s), so the per-sample code (:class:`StepCode`, straight-line
Python generated for each bank) reads only the taps it needs.
"""

from __future__ import annotations

import dataclasses
import functools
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

    The state is the recent history of every stage (the input and the output of each
    box), kept in rings indexed by ``n mod depth``, each as deep as its reads reach: a
    comb and a delay are reads of a history (``c_n = x_n - x_{n-D}``, evaluated where it
    is needed), and so is the trapezoid increment ``D`` samples back that each box
    subtracts (``(z_m + z_{m-1}) dt / 2``, 0 at ``m = 0``). There is no other state.
    :meth:`process` (a chunk, vectorised over samples) and :meth:`step` (one sample,
    plain floats, straight-line code generated for this bank) evaluate the same
    recursions in the same order and give the same bits; any chunking gives the bits of
    one call. The rings move between arrays (for :meth:`process`) and lists (for
    :meth:`step`) when the caller alternates.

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
        # Depth of each stage's ring: its taps reach k D + L + lag back; a box's input
        # is read D + 1 back (the old increment), its output 1 back (the running sum).
        self.depth = []
        for s in range(self.n_box + 1):
            reach = [1]
            if s < self.n_box:
                reach.append(self.d + 1)
            k = self.order - s
            reach += [k * self.d + self.lag + v for kk, v in self.taps if kk == k]
            self.depth.append(max(reach) + 1)
        # the rings as lists (step's state, filled when step() takes over); generated
        # code holds these very lists, so they only ever change in place
        self.lists = [
            [0.0] * self.depth[s] for s in range(self.n_box + 1) for _ in range(self.n_channels)
        ]
        self._advance = self._read_all = None  # per-sample code, generated on first use
        self.tap_keys: list = []
        self.reset()

    def reset(self) -> None:
        """Forget all samples (back to ``t = 0``)."""
        self.n = 0
        self.rings = [np.zeros((self.n_channels, depth)) for depth in self.depth]
        self.owner = "array"

    def _take_lists(self) -> None:
        """Hand the rings to :meth:`step` (in place: compiled code holds the lists)."""
        if self.owner != "lists":
            values = [row for ring in self.rings for row in ring.tolist()]
            for ring, row in zip(self.lists, values, strict=True):
                ring[:] = row
            self.owner = "lists"

    def _take_array(self) -> None:
        if self.owner != "array":
            c = self.n_channels
            self.rings = [np.array(self.lists[s * c : (s + 1) * c]) for s in range(self.n_box + 1)]
            self.owner = "array"

    def advance(self, x) -> None:
        """One sample of every channel (a sequence of floats), written into the rings."""
        if self._advance is None:  # batch users (process) never pay for the generation
            self._advance = _compile_advance(self)
        self.run(self._advance, x)

    def run(self, fn, *args):
        """Call ``fn(n, *args)``, code generated for this bank, on sample ``n``; advance.

        ``fn`` is a :class:`StepCode` function over this bank's rings (which it then owns,
        as lists) that writes one sample into them.
        """
        self._take_lists()
        out = fn(self.n, *args)
        self.n += 1
        return out

    def step(self, x) -> dict:
        """One sample of every channel; return ``{key: outputs}`` at this sample."""
        self.advance(x)
        if self._read_all is None:
            self._read_all, self.tap_keys = _compile_reads(self, self.taps)
        values = self._read_all(self.n - 1)
        out = {}
        for (key, c), v in zip(self.tap_keys, values, strict=True):
            out.setdefault(key, [0.0] * self.n_channels)[c] = v
        return out

    def process(self, x: np.ndarray) -> dict:
        """Filter one chunk ``(n_channels, n)``; return ``{key: (s^k h) * x}`` on it."""
        self._take_array()
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.n_channels or x.shape[1] == 0:
            raise ValueError(
                f"x must have shape ({self.n_channels}, n >= 1), actual shape: {x.shape}"
            )
        n, d, n0 = x.shape[1], self.d, self.n
        half_dt = 0.5 * self.dt
        # each stage's history (oldest first) followed by the chunk
        hist = [
            ring[:, (n0 - L + np.arange(L)) % L]
            for ring, L in zip(self.rings, self.depth, strict=True)
        ]
        ext = [np.concatenate([hist[0], x], axis=1)]
        for j in range(self.n_box):
            L = self.depth[j]
            z = ext[j]
            inc = np.empty((self.n_channels, n))
            np.add(z[:, L + 1 :], z[:, L:-1], out=inc[:, 1:])
            inc[:, 1:] *= half_dt
            inc[:, 0] = (z[:, L] + z[:, L - 1]) * half_dt if n0 else 0.0
            # the increments D samples back, at samples m = n0 - D + (0 .. n - 1)
            old = np.empty_like(inc)
            np.add(z[:, L - d : L - d + n], z[:, L - d - 1 : L - d - 1 + n], out=old)
            old *= half_dt
            m0 = n0 - d
            if m0 <= 0:  # inc_0 = 0 (the first sample), and nothing before it
                old[:, : min(n, 1 - m0)] = 0.0
            diff = inc - old
            diff[:, 0] += hist[j + 1][:, -1]
            np.cumsum(diff, axis=1, out=diff)
            ext.append(np.concatenate([hist[j + 1], diff], axis=1))
        out = {}
        for k in self.derivatives:
            s = self.order - k
            v = ext[s]
            for _ in range(k):
                v = v[:, d:] - v[:, :-d]
            for lag in self.lags:
                lo = self.depth[s] - k * d - self.lag - lag
                out[(k, lag) if self.keyed_by_lag else k] = v[:, lo : lo + n]
        # keep the last depth samples of every history, at their ring positions
        for ring, e, L in zip(self.rings, ext, self.depth, strict=True):
            ring[:, (n0 + n - L + np.arange(L)) % L] = e[:, -L:]
        self.n += n
        return out


# Straight-line code for one sample of a bank. Each ring is a list of ``depth`` floats
# (index ``n mod depth``; a negative index wraps, so ``r[i - m]`` is the sample ``m``
# before) bound once as a closure variable; the generated function is built for the
# bank's lists, which therefore change in place only.


class StepCode:
    """The source of one per-sample function over a bank's rings, and its compilation.

    Args:
        bank: The bank whose rings (:attr:`BSplineBank.lists`) the code reads and writes.
        name: The function's name.
        args: Its arguments; they must include ``n`` (the index of the current sample).
    """

    def __init__(self, bank: BSplineBank, name: str, args: str) -> None:
        self.bank, self.name, self.args = bank, name, args
        self.lines: list[str] = []
        self.rings: set[int] = set()
        self.offsets: set[tuple[int, int]] = set()
        self.taps: dict[tuple[int, int, int, int], str] = {}

    def ring(self, s: int, c: int) -> str:
        """The local name of the ring of stage ``s``, channel ``c``."""
        index = s * self.bank.n_channels + c
        self.rings.add(index)
        return f"r{index}"

    def at(self, s: int, offset: int) -> str:
        """The index, in stage ``s``'s rings, of the sample ``offset`` before the current."""
        depth = self.bank.depth[s]
        if not 0 <= offset < depth:
            raise ValueError(f"offset {offset} outside the ring of depth {depth}")
        self.offsets.add((depth, offset))
        return f"i{depth}" if offset == 0 else f"i{depth}_{offset}"

    def read(self, s: int, c: int, offset: int) -> str:
        """The expression of stage ``s``'s channel ``c`` at ``offset`` samples before."""
        return f"{self.ring(s, c)}[{self.at(s, offset)}]"

    def add(self, line: str) -> None:
        """Append a line of the function's body."""
        self.lines.append(line)

    def advance(self, inputs: list[str], steady: bool = False) -> None:
        """Write one sample (channel ``c``'s value: the expression ``inputs[c]``).

        The same recursion as :meth:`BSplineBank.process`: the trapezoid increment (0 at
        the first sample), then the running sum less the increment ``D`` samples back (0
        up to sample ``D``), both decided from ``n``; ``steady``: for code that only runs
        past sample ``D``, where neither exception applies.
        """
        bank, d = self.bank, self.bank.d
        half_dt = repr(0.5 * bank.dt)
        started = "" if steady else " if started else 0.0"
        old_ok = "" if steady else " if old_ok else 0.0"
        if not steady:
            self.add("started = n > 0")
            self.add(f"old_ok = n > {d}")
        for c in range(bank.n_channels):
            self.add(f"z = {inputs[c]}")
            self.add(f"{self.read(0, c, 0)} = z")
            for j in range(bank.n_box):
                prev, back, back1 = (self.read(j, c, o) for o in (1, d, d + 1))
                self.add(f"inc = (z + {prev}) * {half_dt}{started}")
                self.add(f"old = ({back} + {back1}) * {half_dt}{old_ok}")
                self.add(f"z = {self.read(j + 1, c, 1)} + (inc - old)")
                self.add(f"{self.read(j + 1, c, 0)} = z")

    def tap(self, k: int, c: int, lag: int) -> str:
        """A local holding ``(s^k h) * x_c`` delayed by ``lag`` samples (computed once)."""
        return self._comb(self.bank.order - k, c, k, self.bank.lag + lag)

    def _comb(self, s: int, c: int, k: int, offset: int) -> str:
        key = (s, c, k, offset)
        if key not in self.taps:
            if k == 0:
                expr = self.read(s, c, offset)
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
        depths = sorted({depth for depth, _ in self.offsets})
        text = "\n".join(
            [
                "def _make(R):",
                *(f"    r{k} = R[{k}]" for k in sorted(self.rings)),
                f"    def {self.name}({self.args}):",
                *(f"        i{depth} = n % {depth}" for depth in depths),
                *(
                    f"        i{depth}_{o} = i{depth} - {o}"
                    for depth, o in sorted(self.offsets)
                    if o
                ),
                *(f"        {line}" for line in self.lines),
                f"        return {returns}",
                f"    return {self.name}",
            ]
        )
        scope = dict(namespace or {})
        exec(compile(text, f"<impulsive_gym generated {self.name}>", "exec"), scope)
        return scope["_make"](self.bank.lists)


def _compile_advance(bank: BSplineBank):
    """``advance(n, x)``: write sample ``n`` into every ring."""
    code = StepCode(bank, "advance", "n, x")
    code.advance([f"x[{c}]" for c in range(bank.n_channels)])
    return code.compile("None")


def _compile_reads(bank: BSplineBank, taps):
    """``read(n)``: every tap of every channel at sample ``n``; their ``(key, channel)``."""
    code = StepCode(bank, "read", "n")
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
