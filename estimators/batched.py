r"""The online annihilation estimator vectorised over ``N`` independent streams.

:class:`BatchAnnihilationEstimator` runs ``N`` copies of
:meth:`AnnihilationEstimator.update <.annihilation.AnnihilationEstimator.update>`
(one per env of a vector env) in one set of numpy calls per sample, each stream with
its own sample index ``n`` (streams reset independently) and its own known constants. The
arithmetic is the per-sample path's, operation by operation, on ``(N,)`` arrays:

* the filter banks (seed eq. 22-24) keep their rings as arrays ``(depth, C, N)``, all
  channels ``C`` of a stage updated by one numpy call, indexed by a ring position shared
  by all streams; a reset zeroes a stream's columns, which is the signal being zero
  before ``t = 0`` (a stream skipping samples: see :class:`BatchAnnihilationEstimator`).
  The trapezoid's exceptions (the first sample, the first knot) are per-stream factors
  ``dt/2`` or 0. The basis bank runs for every stream; the full bank of the rise
  (before ``n_switch``, :meth:`~.annihilation.AnnihilationCore.step`) runs on a pool of
  slots held by the streams in their rise only;
* the pencil ``Q`` (eq. 14, 26-27), its ``2 x 2`` minors (eq. 28) and the accumulator
  ``G`` of the redundant least squares (eq. 41-42) by gathers over index tables built
  from the core's combinations, summed in the per-sample code's order;
* one unknown: the quartic's minimiser by both root formulas, chosen per stream, with
  the same Newton polishing (:func:`~.annihilation._quartic_argmin_scalar`); several:
  :func:`~.annihilation.solve_accumulator` on the stack, a singular matrix failing only
  its own stream.

The numbers equal the single-stream ones to the bit (the filters, ``Q``, ``G``, the
several-unknown solve: measured) but for the last bits that ``numpy``'s ``cbrt``,
``arccos``, ``cos`` and powers (``x**3``) give against ``math``'s in the one-unknown root
formulas (relative differences of the estimates measured <= 1e-11; the Newton steps
polish most of them away), ``numpy``'s ``sin`` in a model's ``g`` (the pendulum's
``sin y``, the block's ``f``; equal to ``math``'s on common builds) and the sign of a zero.
The modulating functions and the basis' sines are tabulated with ``math``, so they are
exact. Shapes: ``N`` streams, every per-stream quantity an array ``(N,)``.
"""

from __future__ import annotations

import dataclasses
import heapq
import inspect
import math
import types
from collections.abc import Mapping, Sequence

import numpy as np

from .annihilation import (
    AnnihilationEstimator,
    Estimate,
    EstimatorInputError,
    quartic_argmin,
    solve_accumulator,
    standard_errors,
)
from .filters import BSplineBank
from .modulating import ModulatingFunction, SmoothStep, scalar_derivatives

_count = np.count_nonzero  # the cheapest test of a whole array (NaN counts as nonzero)
TRIG_START = 4096  # samples first tabulated of the basis' sines (the table then doubles)
TRIG_CAP = 1 << 20  # samples of the basis' sine tables at most (8 MiB each); numpy's beyond


@dataclasses.dataclass
class BatchEstimate:
    """The running estimates of ``N`` streams after their last samples.

    Attributes:
        params: Estimated unknowns ``{reported name: (N,)}`` (NaN before information).
        rel_stderr: Relative standard error of each unknown, ``{name: (N,)}``.
        identifiable: Whether each stream's estimate counts as identifiable, ``(N,)``.
        gamma: ``||P(theta_hat, t)||_F`` at each stream's last sample, ``(N,)``.
        zeta: ``alpha_1(t_k) / alpha_2(t_k)`` of the switch in the window, ``(N,)``.
        n_samples: Samples since each stream's reset, ``(N,)``.
        n_missing: NaN samples held at the previous value, ``(N,)``.
    """

    params: dict[str, np.ndarray]
    rel_stderr: dict[str, np.ndarray]
    identifiable: np.ndarray
    gamma: np.ndarray
    zeta: np.ndarray
    n_samples: np.ndarray
    n_missing: np.ndarray

    def stream(self, i: int) -> Estimate:
        """Stream ``i``'s estimate as the single estimator's :class:`Estimate`."""
        return Estimate(
            {k: float(v[i]) for k, v in self.params.items()},
            bool(self.identifiable[i]),
            {k: float(v[i]) for k, v in self.rel_stderr.items()},
            float(self.gamma[i]),
            float(self.zeta[i]),
            int(self.n_samples[i]),
            int(self.n_missing[i]),
        )


# ---------------------------------------------------------------------- the banks


class _StackedBank:
    """A :class:`~.filters.BSplineBank`'s recursions on ``N`` streams, channels stacked.

    The rings of stage ``s`` are one array ``(depth_s, C, N)``; each step is the one of
    :meth:`~.filters.StepCode.advance` (trapezoid increment, running sum less the
    increment ``D`` samples back) for all channels and streams at once. The increments
    are kept ``D + 1`` samples (the one ``D`` back is the same expression of the same
    values: it is read, not recomputed; it is 0 up to sample ``D`` after a reset, as the
    per-sample code's exception, but for a zero's sign at sample ``D``). The taps are
    :meth:`~.filters.StepCode.tap`'s combs ``c(k, o) = c(k - 1, o) - c(k - 1, o + D)``,
    evaluated level by level for all the lags of one order ``k`` at once (the same
    differences), into :attr:`taps` ``(T C + 1, N)``: tap ``t``'s channel ``c`` in row
    ``t C + c``, the last row zero.

    The steps run on the first :attr:`cols` columns (:meth:`set_columns`; all ``N`` by
    default): the full bank of the rise serves a pool of slots, not every stream.

    All the rings and increments are row blocks of one array :attr:`state`
    ``(rows, C, N)`` (views), so that a stream's whole history is one column. Every
    block is indexed by the shared position: a step at position ``p`` writes the rows
    ``p mod size`` of the blocks and nothing else (:meth:`save_written` keeps them for
    columns that skip the step), and a column that skipped ``m`` steps is brought back
    in line by :meth:`align` (row ``j`` of each block gets row ``j - m mod size``).

    Args:
        bank: The single-stream bank (its geometry).
        n_streams: ``N`` (columns).
        taps: The outputs ``(k, lag [samples])`` to read, sorted.
    """

    def __init__(self, bank: BSplineBank, n_streams: int, taps: list[tuple[int, int]]) -> None:
        self.d, self.depth, self.n_box = bank.d, bank.depth, bank.n_box
        self.channels = c = bank.n_channels
        sizes = np.array([*self.depth, *[self.d + 1] * self.n_box])
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self.state = np.zeros((int(sizes.sum()), c, n_streams))
        blocks = [self.state[o : o + size] for o, size in zip(offsets, sizes, strict=True)]
        self.rings, self.incs = blocks[: len(self.depth)], blocks[len(self.depth) :]
        self._flat = self.state.reshape(-1)
        self._sizes, self._offsets = sizes, offsets
        block = np.repeat(np.arange(len(sizes)), sizes)  # of each row
        self._row_size, self._row_offset = sizes[block][:, None], offsets[block][:, None]
        self._row_rel = np.arange(len(block))[:, None] - self._row_offset
        self._ch = np.arange(c)[None, :, None]
        self.tap_keys = list(taps)
        if self.tap_keys != sorted(self.tap_keys):
            raise ValueError(f"taps must be sorted, actual value: {taps!r}")
        # per order k: its stage, the offsets of the ring rows that its combs read
        # (m D + bank lag + lag, m = 0..k, for each lag) and its rows of taps
        self._reads: list[tuple[int, int, np.ndarray, slice, int]] = []
        for k in sorted({k for k, _ in self.tap_keys}):
            lags = [lag for kk, lag in self.tap_keys if kk == k]
            first = self.tap_keys.index((k, lags[0]))
            offsets = np.array([m * self.d + bank.lag + lag for m in range(k + 1) for lag in lags])
            depth = self.depth[bank.order - k]
            rows = (np.arange(depth)[:, None] - offsets) % depth  # by position mod depth
            out = slice(first * c, (first + len(lags)) * c)
            self._reads.append((k, bank.order - k, rows, out, len(lags)))
        self.set_columns(n_streams)

    def set_columns(self, cols: int) -> None:
        """Run the steps on the first ``cols`` columns only (views of the rings)."""
        self.cols = cols
        self._rings = [ring[:, :, :cols] for ring in self.rings]
        self._incs = [inc[:, :, :cols] for inc in self.incs]
        self.taps = np.zeros((len(self.tap_keys) * self.channels + 1, cols))
        self.reads = [
            (k, s, rows, self.taps[out].reshape(n_lags, self.channels, cols))
            for k, s, rows, out, n_lags in self._reads
        ]

    def reset(self, cols: np.ndarray) -> None:
        """Zero the histories of some columns (a mask or indices; the signal before 0)."""
        self.state[:, :, cols] = 0.0

    def _at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Flat indices into :attr:`state` of ``rows`` ``(R, 1 or k)`` x channels x ``cols``."""
        return (rows[:, None, :] * self.channels + self._ch) * self.state.shape[2] + cols

    def save_written(self, pos: int, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the step at ``pos`` will overwrite in the columns ``cols`` (indices)."""
        at = self._at((self._offsets + pos % self._sizes)[:, None], cols)
        return at, self._flat.take(at)

    def put_back(self, saved: tuple[np.ndarray, np.ndarray]) -> None:
        """Undo the step in the columns of :meth:`save_written` (after the step)."""
        self._flat[saved[0]] = saved[1]

    def align(self, cols: np.ndarray, lag: np.ndarray) -> None:
        """Move the histories of the columns ``cols`` ``lag`` ``(k,)`` positions later."""
        src = (self._row_rel - lag) % self._row_size + self._row_offset
        values = self._flat.take(self._at(src, cols))
        self._flat[self._at(self._row_rel + self._row_offset, cols)] = values

    def inputs(self, pos: int) -> np.ndarray:
        """The ``(C, cols)`` slot of the sample at ring position ``pos`` (write it first)."""
        return self._rings[0][pos % self.depth[0]]

    def advance(self, pos: int, half_first) -> None:
        """Run the boxes on the sample written at ``pos``.

        Args:
            pos: The shared ring position of this sample.
            half_first: ``dt/2`` where the stream is past its first sample, else 0
                (``(N,)``, or a float when it is ``dt/2`` everywhere).
        """
        k, k_old = pos % (self.d + 1), (pos - self.d) % (self.d + 1)
        for j in range(self.n_box):
            ring, nxt, incs = self._rings[j], self._rings[j + 1], self._incs[j]
            i, i1 = pos % self.depth[j], pos % self.depth[j + 1]
            inc = np.add(ring[i], ring[i - 1], out=incs[k])
            inc *= half_first
            np.add(nxt[i1 - 1], inc - incs[k_old], out=nxt[i1])

    def read(self, pos: int) -> np.ndarray:
        """Every tap at the sample of ``pos``, into :attr:`taps`."""
        for k, s, rows_of, out in self.reads:
            ring = self._rings[s]
            rows = rows_of[pos % len(rows_of)]
            if k == 0:
                np.take(ring, rows, axis=0, out=out)
                continue
            v = ring[rows].reshape(k + 1, *out.shape)
            for _ in range(k - 1):
                v = v[:-1] - v[1:]
            np.subtract(v[0], v[1], out=out)
        return self.taps


class _Pencil:
    """The square pencil ``Q`` from a bank's taps: ``Q[idx] = 0 + w_1 v_1 + w_2 v_2 ...``.

    The terms of each flat index ``idx = (p R + r) J + j`` in the order of the core's
    combinations (:meth:`~.annihilation.AnnihilationCore._compile_pencil`), position by
    position (missing ones: weight 0 on the zero tap row), with per-stream weights.

    Args:
        combos: The core's flat combinations ``(idx, (k, lag), s, w)`` (the structure).
        size: Number of flat indices (rows of ``Q``).
        n_streams: ``N``.
    """

    def __init__(self, combos: list[tuple], size: int, n_streams: int) -> None:
        self.taps = sorted({tap for _, tap, _, _ in combos})
        self.size = size
        self.slot: dict[tuple, tuple[int, int]] = {}  # key -> (position, idx)
        count = [0] * size
        seen: dict[tuple, int] = {}
        for idx, tap, s, _ in combos:
            key = (idx, tap, s)
            seen[key] = seen.get(key, -1) + 1
            self.slot[(*key, seen[key])] = (count[idx], idx)
            count[idx] += 1
        self.n_pos = max(count)
        self.weights = np.zeros((self.n_pos * size, n_streams))

    def bind(self, channels: int) -> None:
        """Build the gather index for taps of ``channels`` channels (zero row last)."""
        zero = len(self.taps) * channels
        index = np.full((self.n_pos, self.size), zero)
        tap_row = {tap: t for t, tap in enumerate(self.taps)}
        for key, (pos, idx) in self.slot.items():
            index[pos, idx] = tap_row[key[1]] * channels + key[2]
        self.index = index.reshape(-1)

    def set_weights(self, i: int, combos: list[tuple]) -> None:
        """Stream ``i``'s weights from combinations of this structure."""
        w = np.zeros((self.n_pos, self.size))
        seen: dict[tuple, int] = {}
        for idx, tap, s, weight in combos:
            key = (idx, tap, s)
            seen[key] = seen.get(key, -1) + 1
            if (*key, seen[key]) not in self.slot:
                raise ValueError(
                    f"the combination (flat index {idx}, tap {tap}, signal {s}) is not in "
                    "the first estimator's pencil: the streams' pencils differ in structure"
                )
            pos, _ = self.slot[(*key, seen[key])]
            w[pos, idx] = weight
        self.weights.reshape(self.n_pos, self.size, -1)[:, :, i] = w

    def evaluate(self, taps: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """``Q`` ``(size, n)`` from the taps ``(T C + 1, n)`` (weights: :attr:`weights`)."""
        prod = taps[self.index]
        prod *= self.weights if weights is None else weights
        size = self.size
        if self.n_pos == 1:
            return prod
        # the per-sample code starts from 0.0: the same numbers but for a zero's sign
        q = prod[:size] + prod[size : 2 * size]
        for pos in range(2, self.n_pos):
            q += prod[pos * size : (pos + 1) * size]
        return q


# ---------------------------------------------------------------------- helpers


def _alpha_key(alpha: ModulatingFunction | SmoothStep | None) -> tuple:
    """A value fingerprint of a modulating function (they compare by identity)."""
    if alpha is None:
        return (None,)
    if isinstance(alpha, SmoothStep):
        return ("step", alpha.rise, alpha.n, _alpha_key(alpha.times))
    return ("trig", alpha.omega, alpha.coeffs.tobytes())


def _config_key(est: AnnihilationEstimator) -> dict[str, object]:
    c = est.config
    return {
        "dt": est.dt,
        "config.filt": c.filt,
        "config.row_delays": c.row_delays,
        "config.extra": c.extra,
        "config.alphas": tuple(_alpha_key(a) for a in c.alphas),
        "model.name": est.model.name,
        "model.uses_input": est.model.uses_input,
        "model terms (label, order, coef)": tuple(
            (t.label, t.order, t.coef) for t in est.model.terms
        ),
        "known unknowns": tuple(sorted(est.core.known)),
        "report": est.report,
        "identifiable_rtol": est.identifiable_rtol,
    }


def _same_cell(a: object, b: object) -> bool:
    if a is b:
        return True
    scalar = (int, str, bool, type(None))
    return type(a) is type(b) and isinstance(a, scalar) and a == b


def _stream_g(label: str, fns: list) -> tuple[object, dict[str, np.ndarray]]:
    """One vectorised ``g`` for all streams, its float constants per stream.

    The streams' functions must be one function, or closures of one code that differ
    only in captured floats (the rocking block's ``alpha``, ``g``): those become ``(N,)``
    arrays in the closure of a copy, so one call evaluates each stream with its own
    constants (``g`` is elementwise; checked by the caller).
    """
    f0 = fns[0]
    code = getattr(f0, "__code__", None)
    for i, f in enumerate(fns):
        if f is f0:
            continue
        if (
            code is None
            or getattr(f, "__code__", None) is not code
            or f.__globals__ is not f0.__globals__
            or f.__defaults__ != f0.__defaults__
        ):
            raise ValueError(
                f"estimator {i} has another function g of {label!r} than estimator 0 "
                f"({f!r} vs {f0!r}): the streams must share the model"
            )
    if code is None or not code.co_freevars:
        return f0, {}
    consts: dict[str, np.ndarray] = {}
    cells = []
    for c, name in enumerate(code.co_freevars):
        values = [f.__closure__[c].cell_contents for f in fns]
        if all(type(v) is float for v in values):
            consts[name] = np.array(values)
            cells.append(types.CellType(consts[name]))
        elif all(_same_cell(v, values[0]) for v in values):
            cells.append(f0.__closure__[c])
        else:
            i = next(i for i, v in enumerate(values) if not _same_cell(v, values[0]))
            raise ValueError(
                f"estimator {i}'s g of {label!r} captures another {name!r} than estimator "
                f"0's ({values[i]!r} vs {values[0]!r}) and it is not a float"
            )
    if not consts:
        return f0, {}
    fn = types.FunctionType(code, f0.__globals__, f0.__name__, f0.__defaults__, tuple(cells))
    return fn, consts


# ---------------------------------------------------------------------- the estimator


class BatchAnnihilationEstimator:
    """``N`` independent online annihilation estimators, one numpy pass per sample.

    Stream ``i`` gives the numbers of its own :class:`~.annihilation.AnnihilationEstimator`
    fed the same samples (see the module doc for the last-bit differences). The
    estimators given fix the model, the filter design and the sample period (shared) and
    each stream's known constants (the values of the unknowns held fixed, e.g. the ball's
    ``m``, which enter the pencil's weights; floats captured by the model's ``g``, e.g.
    the rocking block's ``alpha``, ``g``); their own state is not used (every stream
    starts at ``t = 0``) nor changed.

    Streams may skip a sample (:meth:`update`'s ``active``, e.g. the copies of a vector
    env that reset this step): a skipped stream's state stays exactly as it was, so that
    its later numbers are those of its single estimator never given that sample. The
    step runs on all ``N`` columns as usual (the same code and cost); around it the
    skipped streams' per-stream values (``n``, ``G``, the held ``y``, ``u``, the NaN
    count, ...) are copied and written back, and so are the only rows of their banks'
    columns that a step overwrites (the step at the shared ring position ``p`` writes
    row ``p mod depth`` of each ring and nothing else). The rings stay indexed by the
    position shared by all streams, as the plain step needs (slices, no gathers): a
    stream that skipped ``m`` samples is left ``m`` positions behind, its lag counted,
    and its columns are rolled into line (each ring's row ``j`` gets row ``j - m``: one
    gather and one scatter of its columns) only when it next takes a sample, once per
    run of skips; a reset zeroes them (a stream with no sample since its reset has a
    zero history, in line at any position, and takes no lag). Its rise ends ``m``
    positions later. A skipped stream returns its previous estimate (after its reset,
    the one before any sample: NaN, rel_stderr inf, not identifiable, 0 samples). The
    cost: nothing with ``active`` None or all True; a few small gathers and scatters per
    step with skips (``O(rings)`` values per skipped stream), plus the roll of a stream
    coming back (``O(history)``). A per-stream ring position (no roll) would make every
    read of every later step a gather.

    Args:
        estimators: One estimator per stream (the same object may repeat).

    Raises:
        ValueError: If there are none, or they differ in anything but those constants.
    """

    def __init__(self, estimators: Sequence[AnnihilationEstimator]) -> None:
        ests = list(estimators)
        if not ests:
            raise ValueError("at least one estimator is needed, actual count: 0")
        for i, e in enumerate(ests):
            if not isinstance(e, AnnihilationEstimator):
                raise ValueError(f"estimator {i} is not an AnnihilationEstimator: {e!r}")
            if e.switch_gate is not None:
                raise ValueError(
                    f"estimator {i} has a switch gate (threshold {e.switch_gate.threshold!r}), "
                    "which the batched estimator does not vectorise: make it with switch_gate=False"
                )
        key0 = _config_key(ests[0])
        for i, e in enumerate(ests[1:], 1):
            if e is ests[0]:
                continue
            for what, value in _config_key(e).items():
                if value != key0[what]:
                    raise ValueError(
                        f"estimator {i} differs from estimator 0 in {what}: "
                        f"{value!r} != {key0[what]!r}"
                    )
        first = ests[0]
        core = first.core
        self._first, self._core = first, core
        self.num = n = len(ests)
        self.dt = first.dt
        self.unknowns = first.unknowns
        self.model = first.model
        # the g functions, with per-stream float constants
        self._g_fns = []
        self._consts: dict[str, list[np.ndarray]] = {}
        for label in self.model.labels:
            fns = [e.model.g_of(label) for e in ests]
            fn, consts = _stream_g(label, fns)
            if consts:
                self._check_elementwise(label, fn, fns)
            self._g_fns.append(fn)
            for name, arr in consts.items():
                self._consts.setdefault(name, []).append(arr)
        self._aliases = {new: (old, power) for old, (new, power) in first.report.items()}
        for name in self._consts:
            if name in core.known or name in self._aliases:
                raise ValueError(
                    f"{name!r} is both a known unknown and a constant of g: ambiguous in set_known"
                )
        self._known = [dict(e.core.known) for e in ests]
        # the banks and their pencils
        size = core.n_groups * core.n_square * core.n_cols
        self._basis_pencil = _Pencil(core._flat_basis_combos, size, n)
        self._full_pencil = _Pencil(core._flat_combos, size, n)
        self._basis = _StackedBank(core.basis, n, self._basis_pencil.taps)
        self._full = _StackedBank(core.full, n, self._full_pencil.taps)
        self._basis_pencil.bind(self._basis.channels)
        self._full_pencil.bind(self._full.channels)
        cache: dict[int, tuple[list, list]] = {}
        for i, e in enumerate(ests):
            if id(e) not in cache:
                cache[id(e)] = (e.core._flat_combos, e.core._flat_basis_combos)
            full, basis = cache[id(e)]
            self._full_pencil.set_weights(i, full)
            self._basis_pencil.set_weights(i, basis)
        self._build_signals()
        self._build_minors()
        self.n_switch = core.n_switch
        self.min_samples = first.min_samples
        self._half_dt = 0.5 * self.dt
        self._pos = 0
        self.n = np.zeros(n, dtype=np.int64)
        self._n_min = self._n_max = 0  # of n, kept by update and reset
        # AnnihilationEstimator._n_eq after the next sample, as floats
        self._n_eq = np.zeros(n) + self._n_eq_at(1)
        m = len(core.monomials)
        self.G = np.zeros((m * (m + 1) // 2, n))  # upper triangle, row by row
        self.last_y = np.full(n, np.nan)
        self.last_u = np.zeros(n)
        self.n_missing = np.zeros(n, dtype=np.int64)
        # the rise's pool: the full bank's columns are slots, held by the streams in their
        # rise (n < n_switch) and given back after it, the lowest free one first; the
        # bank runs on the slots up to the highest held one
        self._slot_of = np.arange(n)  # stream -> slot (-1: none)
        self._slot_stream = np.arange(n)  # slot -> stream (-1: free)
        self._free: list[int] = []  # a heap
        self._leave_at = np.full(n, self.n_switch)  # ring position where the rise ends
        # (ring position, stream) of the rises' ends, a heap (a skipped sample moves an
        # end one later: the entry is pushed again, the old one no longer matches)
        self._leaving = [(self.n_switch, i) for i in range(n)]
        self._full_w = self._full_pencil.weights.copy()  # by slot
        self._hi = -1
        self._slots_changed()
        self._last = self._blank()  # the last estimate returned, per stream
        # samples skipped by each stream since its banks' columns were last in line with
        # the shared position (update's active; 0 while its history is zero)
        self._lag = np.zeros(n, dtype=np.int64)
        self._lagging = False

    # ------------------------------------------------------------------ building

    def _check_elementwise(self, label: str, fn, fns: list) -> None:
        """The closure copy must give each stream its own function's values."""
        n = self.num
        y = np.linspace(-0.9, 0.7, n) + 0.013
        u = np.linspace(-2.1, 3.3, n)
        try:
            got = np.asarray(fn(u, y), dtype=np.float64)
            want = np.array(
                [float(np.asarray(f(u[i : i + 1], y[i : i + 1]))[0]) for i, f in enumerate(fns)]
            )
            ok = got.shape == (n,) and np.array_equal(got, want, equal_nan=True)
        except (TypeError, ValueError, IndexError):
            ok = False
        if not ok:
            raise ValueError(
                f"the g of {label!r} with per-stream constants {fn.__code__.co_freevars} "
                "is not elementwise: the streams cannot share one evaluation"
            )

    def _build_signals(self) -> None:
        """Tables of the signals: the basis' sines (by ``math``) and the rise's ``alpha``."""
        core, n = self._core, self.num
        labels = list(self.model.labels)
        # basis: every label times the same functions (1, cos(w t), sin(w t), ...), so
        # the bank's input is the outer product funcs x g (AnnihilationCore._post_rise_basis)
        self._funcs = list(dict.fromkeys(b for _, b in core.basis_signals))
        if core.basis_signals != [(lab, b) for lab in labels for b in self._funcs]:
            raise ValueError("the core's basis signals are not labels x functions")
        self._trig_now = np.ones((len(self._funcs), n))
        self._trig_table = np.empty((len(self._funcs), 0))
        self._grow_trig(max(TRIG_START, 2 * core.n_switch))
        # the rise: alpha_j^(m)(n dt) for n < n_switch, by scalar_derivatives itself
        top = core._top
        table = np.empty((core.n_cols * (top + 1), core.n_switch))
        for k in range(core.n_switch):
            t = k * self.dt
            for j, alpha in enumerate(self._first.config.alphas):
                table[j * (top + 1) : (j + 1) * (top + 1), k] = scalar_derivatives(alpha, t, top)
        self._alpha_table = table
        self._full_alpha = np.array([j * (top + 1) + m for _, j, m in core.signals])
        self._full_label = np.array([labels.index(label) for label, _, _ in core.signals])

    def _grow_trig(self, length: int) -> None:
        """Extend the basis functions' table ``(F, length)`` (at most :data:`TRIG_CAP`)."""
        old = self._trig_table.shape[1]
        length = min(TRIG_CAP, length)
        if length <= old:
            return
        rows = []
        for b in self._funcs:
            if b[0] == "1":
                rows.append([1.0] * (length - old))
            else:  # as the per-sample path: math.cos(w * t), t = n dt
                fn, w = (math.cos if b[0] == "cos" else math.sin), b[1]
                rows.append([fn(w * (k * self.dt)) for k in range(old, length)])
        new = np.array(rows).reshape(len(self._funcs), length - old)
        self._trig_table = np.concatenate([self._trig_table, new], axis=1)

    def _build_minors(self) -> None:
        """Gather tables of the minors' coefficients ``D_pq`` (eq. 28) and ``G`` (eq. 42)."""
        core = self._core
        R, J = core.n_square, core.n_cols

        def q(p: int, r: int, j: int) -> int:
            return (p * R + r) * J + j

        diag, off, where = [], [], {}
        for mi, (r1, r2, c1, c2) in enumerate(core.minors):
            for a, (p, qq) in enumerate(core.monomials):
                if p == qq:
                    diag.append((mi, a, [q(p, r1, c1), q(p, r2, c2), q(p, r1, c2), q(p, r2, c1)]))
                else:
                    off.append(
                        (
                            mi,
                            a,
                            [
                                q(p, r1, c1),
                                q(qq, r2, c2),
                                q(qq, r1, c1),
                                q(p, r2, c2),
                                q(p, r1, c2),
                                q(qq, r2, c1),
                                q(qq, r1, c2),
                                q(p, r2, c1),
                            ],
                        )
                    )
        for row, (mi, a, _) in enumerate(diag + off):
            where[(mi, a)] = row
        self._n_diag, self._n_off = len(diag), len(off)
        # every product of the minors' expressions in one multiplication: the first
        # factors (diag: a, c of a b - c d; off: a, c, e, g of a b + c d - e f - g h),
        # then the second ones
        d = np.array([x[2] for x in diag], dtype=np.intp).reshape(-1, 4)
        o = np.array([x[2] for x in off], dtype=np.intp).reshape(-1, 8)
        first = [d[:, 0], d[:, 2], o[:, 0], o[:, 2], o[:, 4], o[:, 6]]
        second = [d[:, 1], d[:, 3], o[:, 1], o[:, 3], o[:, 5], o[:, 7]]
        self._minor_index = np.concatenate(first + second)
        m = len(core.monomials)
        pairs = [(a, b) for a in range(m) for b in range(a, m)]
        n_minors = len(core.minors)
        self._n_pairs = len(pairs)
        self._pair_a = np.array([[where[(mi, a)] for a, _ in pairs] for mi in range(n_minors)])
        self._pair_b = np.array([[where[(mi, b)] for _, b in pairs] for mi in range(n_minors)])
        self._pair_a = self._pair_a.reshape(-1)
        self._pair_b = self._pair_b.reshape(-1)
        self._triu = np.triu_indices(m)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_preset(
        cls,
        name: str,
        dt: float,
        num: int,
        dwell: float | None = None,
        known_per_env: Sequence[Mapping[str, float]] | None = None,
        **preset,
    ) -> BatchAnnihilationEstimator:
        """``num`` streams of a preset (:func:`~.presets.make_estimator`).

        Args:
            name: One of :data:`~.presets.MODELS`.
            dt: Sample period [s].
            num: Number of streams ``N`` >= 1.
            dwell: Lower bound on the dwell time [s] (default: the preset's).
            known_per_env: Per stream, the known constants (see :meth:`set_known`):
                values of unknowns held fixed (e.g. ``{"m": 1.2}`` for the ball with
                input; every stream must name the same ones) and the model's constants
                (e.g. ``{"alpha": 0.2, "g": 9.81}`` for the rocking block).
            **preset: Further arguments of :func:`~.presets.make_estimator` for all.

        Returns:
            The batch estimator.
        """
        from .presets import make_estimator, model_description

        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ValueError(f"num must be an integer >= 1, actual value: {num!r}")
        preset.setdefault("switch_gate", False)  # the minors alone (no vectorised gate)
        base = make_estimator(name, dt, dwell=dwell, **preset)
        if known_per_env is None:
            return cls([base] * num)
        known_per_env = list(known_per_env)
        if len(known_per_env) != num:
            raise ValueError(
                f"known_per_env must have one mapping per stream ({num}), actual length: "
                f"{len(known_per_env)}"
            )
        coef_names = set(base.model.unknowns) | {new for new, _ in base.report.values()}
        coefs = [{k: v for k, v in dict(d).items() if k in coef_names} for d in known_per_env]
        for i, c in enumerate(coefs):
            if set(c) != set(coefs[0]):
                raise ValueError(
                    f"known_per_env[{i}] holds the unknowns {sorted(c)} fixed, stream 0 "
                    f"{sorted(coefs[0])}: every stream must estimate the same unknowns"
                )
        known0 = {**(preset.pop("known", None) or {}), **coefs[0]}
        template = make_estimator(name, dt, dwell=dwell, known=known0 or None, **preset)
        batch = cls([template] * num)
        accepted = set(inspect.signature(model_description).parameters) - {"name", "with_input"}
        for i, d in enumerate(known_per_env):
            model_kw = {k: v for k, v in d.items() if k in accepted and k not in coef_names}
            if model_kw:  # the preset's own checks of its constants
                model_description(name, with_input=preset.get("with_input", False), **model_kw)
            batch.set_known(i, d)
        return batch

    # ------------------------------------------------------------------ state

    def _mask(self, mask: np.ndarray | None, what: str = "mask") -> np.ndarray:
        if mask is None:
            return np.ones(self.num, dtype=bool)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num,):
            raise ValueError(
                f"{what} must be a bool array of shape ({self.num},), actual dtype and "
                f"shape: {mask.dtype}, {mask.shape}"
            )
        return mask

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the samples of the streams where ``mask`` ``(N,)`` is True (all: None).

        Those streams restart at ``t = 0`` (sample 0); the others go on. Their previous
        estimate (what :meth:`update` returns for them while they skip samples) is the
        one before any sample.
        """
        mask = self._mask(mask)
        self._basis.reset(mask)
        leave = self._pos + self.n_switch
        for i in np.flatnonzero(mask).tolist():
            s = int(self._slot_of[i])
            if s < 0:  # a slot of the rise's pool
                s = heapq.heappop(self._free)
                self._slot_of[i], self._slot_stream[s] = s, i
            self._full_w[:, s] = self._full_pencil.weights[:, i]
            self._leave_at[i] = leave
            heapq.heappush(self._leaving, (leave, i))
        self._full.reset(self._slot_of[mask])
        self._slots_changed()
        self.G[:, mask] = 0.0
        self.n[mask] = 0
        self._n_eq[mask] = self._n_eq_at(1)
        self._n_min, self._n_max = int(self.n.min()), int(self.n.max())
        self.last_y[mask] = np.nan
        self.last_u[mask] = 0.0
        self.n_missing[mask] = 0
        if self._lagging:
            self._lag[mask] = 0
            self._lagging = bool(_count(self._lag))
        # their previous estimate is now the one before any sample (new arrays: those
        # returned before are not changed)
        last, blank = self._last, self._blank()
        self._last = BatchEstimate(
            *(
                {k: np.where(mask, b[k], v) for k, v in a.items()}
                if isinstance(a, dict)
                else np.where(mask, b, a)
                for a, b in zip(_fields(last), _fields(blank), strict=True)
            )
        )

    def _blank(self) -> BatchEstimate:
        """The estimate of streams before any sample (NaN, inf, not identifiable, 0)."""
        n, report = self.num, self._first.report
        names = [report[name][0] if name in report else name for name in self.unknowns]
        nan = np.full(n, np.nan)
        return BatchEstimate(
            {name: nan.copy() for name in names},
            {name: np.full(n, np.inf) for name in names},
            np.zeros(n, dtype=bool),
            nan.copy(),
            nan.copy(),
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
        )

    def _slots_changed(self) -> None:
        """After slots were taken or given back: the pool's columns and gather tables."""
        held = np.flatnonzero(self._slot_stream >= 0)
        hi = int(held[-1]) + 1 if len(held) else 0
        if hi != self._hi:
            self._hi = hi
            self._full.set_columns(hi)
        streams = self._slot_stream[:hi]
        self._rise_all = len(held) == hi  # every slot up to hi held
        self._rise_streams = np.maximum(streams, 0)  # (free slots: any stream)
        self._rise_held = held
        self._rise_targets = streams[held]

    def _end_rises(self) -> None:
        """Give back the slots of the streams whose rise ended before this sample."""
        changed = False
        while self._leaving and self._leaving[0][0] <= self._pos:
            at, i = heapq.heappop(self._leaving)
            s = int(self._slot_of[i])
            if at != self._leave_at[i] or s < 0:  # reset again since
                continue
            self._slot_of[i], self._slot_stream[s] = -1, -1
            heapq.heappush(self._free, s)
            changed = True
        if changed:
            self._slots_changed()

    def known_of(self, i: int) -> dict[str, float]:
        """Stream ``i``'s known constants: unknowns held fixed and constants of ``g``."""
        i = self._index(i)
        out = dict(self._known[i])
        out.update({name: float(arrs[0][i]) for name, arrs in self._consts.items()})
        return out

    def _index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < self.num:
            raise ValueError(f"stream index must be an integer in [0, {self.num}), actual: {i!r}")
        return int(i)

    def set_known(self, i: int, known: Mapping[str, float]) -> None:
        """Replace some known constants of stream ``i`` and reset it.

        Args:
            i: The stream.
            known: New values: of unknowns held fixed (the model's name, e.g. ``m_inv``, or
                the reported one, e.g. ``m``), or of floats of the model's ``g`` (the
                rocking block's ``alpha`` [rad] and ``g`` [m/s^2]). Names not given keep
                their values.

        Raises:
            ValueError: For a name that is neither, or a non-finite value (the preset's own
                ranges, e.g. ``0 < alpha < pi/2``, are checked by :meth:`from_preset` only).
        """
        i = self._index(i)
        coefs = dict(self._known[i])
        consts = {}
        for name, value in dict(known).items():
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"known {name!r} must be finite, actual value: {value!r}")
            if name in coefs:
                coefs[name] = value
            elif name in self._aliases and self._aliases[name][0] in coefs:
                old, power = self._aliases[name]
                if value == 0 and power < 0:
                    raise ValueError(f"known {name!r} must be nonzero, actual value: {value!r}")
                coefs[old] = 1.0 / value if power == -1 else value ** (1.0 / power)
            elif name in self._consts:
                consts[name] = value
            else:
                allowed = sorted(
                    [
                        *coefs,
                        *(a for a, (o, _) in self._aliases.items() if o in coefs),
                        *self._consts,
                    ]
                )
                raise ValueError(
                    f"{name!r} is not a known constant of these estimators; they have {allowed}"
                )
        if coefs != self._known[i]:  # (the reset below copies the full weights to the slot)
            full, basis = self._core.square_weights(coefs)
            self._full_pencil.set_weights(i, full)
            self._basis_pencil.set_weights(i, basis)
            self._known[i] = coefs
        for name, value in consts.items():
            for arr in self._consts[name]:
                arr[i] = value
        mask = np.zeros(self.num, dtype=bool)
        mask[i] = True
        self.reset(mask)

    # ------------------------------------------------------------------ per sample

    def _inputs(self, y, u) -> tuple[np.ndarray, np.ndarray]:
        """The step's ``y``, ``u`` (non-finite values held); checked before any change."""
        n = self.num
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (n,):
            raise EstimatorInputError(f"y must have shape ({n},), actual shape: {y.shape}")
        if u is None:
            if self.model.uses_input:
                raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
        else:
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (n,):
                raise EstimatorInputError(f"u must have shape ({n},), actual shape: {u.shape}")
        if _count(np.isfinite(y)) < n:  # held at the previous sample (0 before the first)
            bad = ~np.isfinite(y)
            self.n_missing += bad
            y = np.where(bad, np.where(np.isnan(self.last_y), 0.0, self.last_y), y)
        self.last_y[:] = y
        if u is None:
            return y, self.last_u  # zeros, as the single estimator's u = 0.0
        if _count(np.isfinite(u)) < n:
            u = np.where(np.isfinite(u), u, self.last_u)
        self.last_u[:] = u
        return y, u

    def _trig(self, n: np.ndarray, n_max: int) -> np.ndarray:
        """The basis functions at each stream's ``t = n dt``, ``(F, N)``."""
        length = self._trig_table.shape[1]
        if n_max >= length:
            self._grow_trig(max(2 * length, n_max + 1))
            length = self._trig_table.shape[1]
        if n_max < length:
            return np.take(self._trig_table, n, axis=1, out=self._trig_now)
        # past the table: numpy's sines (possibly an ulp off math's)
        np.take(self._trig_table, np.minimum(n, length - 1), axis=1, out=self._trig_now)
        far = n >= length
        t = n[far] * self.dt
        for r, b in enumerate(self._funcs):
            if b[0] != "1":
                self._trig_now[r, far] = (np.cos if b[0] == "cos" else np.sin)(b[1] * t)
        return self._trig_now

    def update(
        self, y: np.ndarray, u: np.ndarray | None = None, active: np.ndarray | None = None
    ) -> BatchEstimate:
        """One sample of every stream (of the ``active`` ones), at its own ``t = n dt``.

        Args:
            y: Measured outputs, shape ``(N,)`` (NaN: held at the previous value).
            u: Inputs, shape ``(N,)`` (required when the model reads it).
            active: Bool mask ``(N,)`` of the streams that take this sample (None: all).
                The others take none: their state is left exactly as it was (their
                ``y``, ``u`` are ignored) and their estimate is their previous one.

        Returns:
            Every stream's running estimate (the arrays are the batch's record of the
            last estimates, used for the streams a later update skips: do not change
            them in place).

        Raises:
            EstimatorInputError: For ``y`` or ``u`` of the wrong shape, or no ``u`` for a
                model that reads it.
            ValueError: If ``active`` is not a bool array of shape ``(N,)``.
        """
        if active is not None:
            active = self._mask(active, "active")
            if _count(active) < self.num:
                return self._update_some(y, u, active)
        if self._lagging:
            self._align(np.flatnonzero(self._lag))
        y, u = self._inputs(y, u)
        with np.errstate(all="ignore"):
            est = self._update(y, u)
        self._last = est
        return est

    def _align(self, streams: np.ndarray) -> None:
        """Bring the banks' columns of ``streams`` (indices, lagging) in line."""
        lag = self._lag[streams]
        self._basis.align(streams, lag)
        slots = self._slot_of[streams]
        rising = slots >= 0
        if _count(rising):
            self._full.align(slots[rising], lag[rising])
        self._lag[streams] = 0
        self._lagging = bool(_count(self._lag))

    def _update_some(self, y, u, active: np.ndarray) -> BatchEstimate:
        """:meth:`update` of the ``active`` streams: all run, the others' state put back."""
        off = ~active
        idle = np.flatnonzero(off)
        held = self.last_y[idle], self.last_u[idle], self.n_missing[idle]
        if len(idle) == self.num:  # nothing moves (the position neither)
            self._inputs(y, u)  # its checks
            self.last_y[idle], self.last_u[idle], self.n_missing[idle] = held
            return self._last
        if self._lagging:
            due = np.flatnonzero(active & (self._lag > 0))
            if len(due):
                self._align(due)
        if self._leaving and self._leaving[0][0] <= self._pos:
            self._end_rises()  # first: the streams still in their rise keep their slots
        slots = self._slot_of[idle]
        rising = slots >= 0
        slots = slots[rising]
        pos = self._pos
        basis = self._basis.save_written(pos, idle)
        full = self._full.save_written(pos, slots) if len(slots) else None
        G, n, n_eq = self.G[:, idle], self.n[idle], self._n_eq[idle]
        y, u = self._inputs(y, u)
        with np.errstate(all="ignore"):
            est = self._update(y, u)
        self.last_y[idle], self.last_u[idle], self.n_missing[idle] = held
        self._basis.put_back(basis)
        if full is not None:
            self._full.put_back(full)
        self.G[:, idle] = G
        self.n[idle] = n
        self._n_eq[idle] = n_eq
        self._n_min, self._n_max = int(self.n.min()), int(self.n.max())
        behind = idle[n > 0]  # (a zero history is in line at any position)
        if len(behind):
            self._lag[behind] += 1
            self._lagging = True
        for i in idle[rising].tolist():  # the rise ends one ring position later
            self._leave_at[i] += 1
            heapq.heappush(self._leaving, (int(self._leave_at[i]), i))
        for new, old in zip(_fields(est), _fields(self._last), strict=True):
            if isinstance(new, dict):
                for name, v in new.items():
                    np.copyto(v, old[name], where=off)
            else:
                np.copyto(new, old, where=off)
        self._last = est
        return est

    def _update(self, y: np.ndarray, u: np.ndarray) -> BatchEstimate:
        n, pos, N = self.n, self._pos, self.num
        if len(self._g_fns) == 1:
            g = np.asarray(self._g_fns[0](u, y))[None]
        else:
            g = np.stack([fn(u, y) for fn in self._g_fns])
        n_min, n_max = self._n_min, self._n_max
        # the trapezoid's first sample, per stream (a float when no stream is there)
        half_first = (n > 0) * self._half_dt if n_min == 0 else self._half_dt
        bank = self._basis
        slot = bank.inputs(pos).reshape(len(g), -1, N)
        np.multiply(self._trig(n, n_max), g[:, None], out=slot)
        bank.advance(pos, half_first)
        Q = self._basis_pencil.evaluate(bank.read(pos))
        if self._leaving and self._leaving[0][0] <= pos:
            self._end_rises()
        if self._hi:  # streams in their rise: the full signals, in the pool's slots
            hi, streams = self._hi, self._rise_streams
            n_s = n[streams]
            alpha = np.take(self._alpha_table, np.minimum(n_s, self.n_switch - 1), axis=1)
            g_s = g[:, streams]
            bank = self._full
            np.multiply(alpha[self._full_alpha], g_s[self._full_label], out=bank.inputs(pos))
            bank.advance(pos, (n_s > 0) * self._half_dt if n_min == 0 else self._half_dt)
            Q_full = self._full_pencil.evaluate(bank.read(pos), self._full_w[:, :hi])
            if self._rise_all:
                Q[:, streams] = Q_full
            else:
                Q[:, self._rise_targets] = Q_full[:, self._rise_held]
        # the minors' coefficients and G (upper triangle), in the per-sample code's order
        qg = Q[self._minor_index]
        half = len(qg) // 2
        prod = qg[:half] * qg[half:]  # a b, c d (diag), a b, c d, e f, g h (off)
        nd, no = self._n_diag, self._n_off
        V = np.empty((nd + no, N))
        np.subtract(prod[:nd], prod[nd : 2 * nd], out=V[:nd])  # a b - c d
        if no:
            ab, cd, ef, gh = prod[2 * nd :].reshape(4, no, N)
            v = ab + cd
            v -= ef
            np.subtract(v, gh, out=V[nd:])  # a b + c d - e f - g h
        prod = V[self._pair_a]
        prod *= V[self._pair_b]
        prod = prod.reshape(-1, self._n_pairs, N)
        inc = prod[0]
        for mi in range(1, prod.shape[0]):
            inc = inc + prod[mi]
        self.G += inc
        n += 1
        self._pos += 1
        self._n_min, self._n_max = n_min + 1, n_max + 1
        if len(self.unknowns) == 1:
            theta, se, gamma, zeta = self._estimate_one(Q)
        else:
            theta, se, gamma, zeta = self._estimate_several(Q)
        return self._finish(theta, se, gamma, zeta)

    # ------------------------------------------------------------------ estimates

    def _n_eq_at(self, n: int) -> float:
        """``AnnihilationEstimator._n_eq`` after ``n`` samples (equations less unknowns)."""
        return float(max(n * len(self._core.minors) - len(self.unknowns), 1))

    def _next_n_eq(self) -> np.ndarray:
        """``_n_eq`` of each stream at this sample; moved on to the next."""
        out = self._n_eq.copy()
        if len(self._core.minors) > len(self.unknowns):  # n m - P >= 1 from n = 1: linear
            self._n_eq += len(self._core.minors)
        else:
            self._n_eq = np.maximum((self.n + 1) * len(self._core.minors) - len(self.unknowns), 1.0)
        return out

    def _estimate_one(self, Q: np.ndarray) -> tuple:
        """``AnnihilationEstimator._estimate_scalar`` on arrays."""
        G = self.G
        a = quartic_argmin(G)
        g00, _, _, g11, g12, g22 = G
        G2 = 2 * G
        # f = phi^T G phi and the normal dphi^T G dphi at phi = (1, a, a^2) (NaN with a)
        f = g00 + a * (G2[1] + a * ((G2[2] + g11) + a * (G2[4] + a * g22)))
        normal = g11 + a * (4 * g12 + 4 * a * g22)
        nan = np.isnan(a)
        a0 = np.where(nan, 0.0, a) if _count(nan) else a
        # gamma and zeta of P = Q_0 + a Q_1, rows r of J columns (the scalar loop's sums)
        core = self._core
        R, J = core.n_square, core.n_cols
        P = (Q[: R * J] + a0 * Q[R * J : 2 * R * J]).reshape(R, J, -1)
        PP = P * P
        pair = PP[:, 0] + PP[:, 1]
        cross = P[:, 0] * P[:, 1]
        sq, den, cr = pair[0], PP[0, 1], cross[0]
        for x in range(2, J):
            sq = sq + PP[0, x]
        for r in range(1, R):
            sq = sq + pair[r]
            den = den + PP[r, 1]
            cr = cr + cross[r]
            for x in range(2, J):
                sq = sq + PP[r, x]
        gamma = np.sqrt(sq)
        # "cross / den if gamma > 0 and den": den (a part of sq) != 0 implies gamma > 0
        zeta = cr / den
        if _count(den) < len(den):
            zeta[den == 0] = np.nan
        # sqrt(max(f / n_eq / normal, 0)), inf where the division by normal would raise
        se = np.sqrt(np.maximum((f / self._next_n_eq()) / normal, 0.0))
        if _count(normal) < len(normal):
            se[normal == 0] = np.inf
        return a[:, None], se[:, None], gamma, zeta

    def _estimate_several(self, Q: np.ndarray) -> tuple:
        """``AnnihilationEstimator._estimate`` on the stack of streams."""
        core, first = self._core, self._first
        m = len(core.monomials)
        G = np.empty((self.num, m, m))
        iu, ju = self._triu
        G[:, iu, ju] = self.G.T
        G[:, ju, iu] = self.G.T
        n_p = len(self.unknowns)
        theta, f, normal = solve_accumulator(G, core.monomials, n_p)
        Q4 = Q.reshape(core.n_groups, core.n_square, core.n_cols, self.num)
        gamma, zeta = first._gamma_zeta(Q4, np.nan_to_num(theta))
        se = standard_errors(normal, f, self._next_n_eq())
        return theta, se, gamma, zeta

    def _finish(self, theta, se, gamma, zeta) -> BatchEstimate:
        """``AnnihilationEstimator._finish`` on arrays."""
        first = self._first
        params, rel = {}, {}
        identifiable = self.n >= self.min_samples
        for c, name in enumerate(self.unknowns):
            value, err = theta[:, c], se[:, c]
            r = err / np.abs(value)
            if _count(value) < len(value):  # NaN counts as nonzero, as in the single estimator
                r[value == 0] = np.inf
            if name in first.report:
                new, power = first.report[name]
                r = r * abs(power)
                # Python's pow, as the single estimator (numpy's differs in the last bit)
                shown = np.array([v**power if v else math.inf for v in value.tolist()])
            else:
                new, shown = name, value
            params[new], rel[new] = shown, r
            identifiable = identifiable & np.isfinite(value) & (r < first.identifiable_rtol)
        return BatchEstimate(
            params, rel, identifiable, gamma, zeta, self.n.copy(), self.n_missing.copy()
        )


_FIELDS = tuple(f.name for f in dataclasses.fields(BatchEstimate))


def _fields(est: BatchEstimate) -> list:
    """The fields of an estimate, in order (the arrays and the dicts of arrays)."""
    return [getattr(est, name) for name in _FIELDS]
