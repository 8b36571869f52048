r"""The switch-agnostic annihilation estimator (seed Sec. 2-4), online and batch.

Notation (seed eq. 8, 13, 14, 22-27). For a model with terms ``c_l g_l^{(n_l)}``,
``J >= 2`` modulating functions ``alpha_j`` (the seed uses two) whose derivatives of
order ``< n`` vanish at 0 and ``R`` filter rows
``h_r = s^{e_r} e^{-s tau_r} ((1 - e^{-sT})/s)^N`` whose support is shorter than the
smallest dwell time, the reversed Leibniz rule (eq. 4, 22-23)

.. math::

    h_r * (\alpha_j g^{(n_l)}) = \sum_{m=0}^{n_l} (-1)^m \binom{n_l}{m}
        h_r^{(n_l - m)} * (\alpha_j^{(m)} g)

builds, from the data alone and without differentiating it, the ``R x J`` matrices
``E_l(t)``; grouping the terms by coefficient gives ``Q_0`` (the known terms) and ``Q_p``
(the terms of unknown ``theta_p``). By eq. (14) the pencil

.. math::

    P(\theta, t) = Q_0(t) + \sum_p \theta_p Q_p(t)
        = \sum_k b_k h_r(t - t_k) \, [\alpha_1(t_k), \dots, \alpha_J(t_k)]

vanishes when no impulse lies in the window and has rank one when one does (eq. 26-27;
``xi = (alpha_2(t_k), -alpha_1(t_k))`` spans its kernel, ``zeta = alpha_1(t_k) /
alpha_2(t_k)`` of eq. 15 is the ratio of its first two columns). Hence every ``2 x 2``
minor of ``P`` (a pair of the square pencil's rows times a pair of columns) vanishes at
the true ``theta`` *whether or not* a switch is in the window (eq. 28):

.. math::

    \det P_{r_1 r_2}(\theta, t) = \sum_{p \le q} \tilde\theta_p \tilde\theta_q
        D^{r_1 r_2}_{pq}(t) = 0, \qquad \tilde\theta = (1, \theta_1, \dots),

linear in the redundant vector of monomials ``tilde theta_p tilde theta_q`` (eq. 41-42).
The running estimate minimises ``sum_t sum_minors det^2``, i.e. ``phi^T G phi`` with
``phi`` the monomials and ``G = sum v v^T`` accumulated in O(1) per sample. One unknown:
the exact minimiser of the quartic (a cubic's real roots). Several: the linear least
squares in the redundant vector, then Gauss-Newton on the quartic. The pointwise
generalized eigenvalues of the square pencil (eq. 26; rows ``e = 0``), chosen by the
smallest singular value of the rectangular one (rows ``e = 0, 1``; end of Sec. 4.4),
and ``zeta``, ``gamma`` are kept as diagnostics. With a :class:`~.gate.SwitchGate`
(``switch_gate``), the entrywise equations ``P(theta, t) = 0`` of the windows it finds
switch-free replace the minors' estimate once it has half a support of them.

Shapes: a chunk of ``n`` samples gives ``Q`` of shape ``(P + 1, R, J, n)`` and ``G`` of
shape ``(M, M)`` with ``M = (P + 1)(P + 2) / 2`` monomials. Times are ``t_n = t_0 + n dt``
with ``t_0 = 0`` (the origin the modulating functions refer to).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping

import numpy as np

from .filters import (
    BSplineBank,
    BSplineFilter,
    FilterDesignError,
    StepCode,
    grid_samples,
)
from .gate import SwitchGate
from .model import ModelDescription
from .modulating import ModulatingFunction, SmoothStep, scalar_derivatives

CHUNK = 16384  # samples per block of the batch path (bounds its memory)
NOISE_CALIBRATION = 16  # supports of white noise behind the gate's noise Gram


class EstimatorInputError(ValueError):
    """Bad data given to an estimator (non-uniform time, wrong shapes, ...)."""


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Filters and modulating functions of one estimator.

    Attributes:
        filt: The base kernel ``((1 - e^{-sT})/s)^N`` (its own delay is ignored).
        row_delays: Delays ``tau_r`` [s] of the filter rows (two for the square pencil).
        extra: Extra derivative orders ``e`` of the rows; rows are all pairs
            ``(e, tau)``, the ``e = 0`` ones forming the square pencil.
        alphas: The modulating functions (at least two; ``zeta`` is the ratio of the
            first two).
    """

    filt: BSplineFilter
    row_delays: tuple[float, ...]
    extra: tuple[int, ...]
    alphas: tuple[ModulatingFunction | SmoothStep, ...]

    @property
    def support(self) -> float:
        """Longest row support, ``max(tau) + N T`` [s]."""
        return max(self.row_delays) + self.filt.order * self.filt.knot

    @property
    def rows(self) -> tuple[tuple[int, float], ...]:
        """The filter rows ``(e, tau)``, the square pencil's (``e = 0``) first."""
        return tuple((e, tau) for e in sorted(self.extra) for tau in self.row_delays)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The running estimate after some samples.

    Attributes:
        params: Estimated unknowns ``{name: value}`` (NaN before any information).
        identifiable: Whether the accumulated equations pin the unknowns down (relative
            standard error below ``identifiable_rtol``).
        rel_stderr: Relative standard error of each unknown from the least squares.
        gamma: ``||P(theta_hat, t)||_F`` over the square pencil's rows at the last
            sample: zero when no switch lies in the window (the loss of identifiability
            of ``zeta``, cf. eq. 25).
        zeta: ``alpha_1(t_k) / alpha_2(t_k)`` of the switch in the window (eq. 15), NaN
            when ``gamma`` is zero.
        n_samples: Samples processed.
        n_missing: NaN samples replaced by the previous value.
        gated: Whether ``params`` are the switch gate's (:mod:`.gate`) rather than the
            minors'.
    """

    params: dict[str, float]
    identifiable: bool
    rel_stderr: dict[str, float]
    gamma: float
    zeta: float
    n_samples: int
    n_missing: int = 0
    gated: bool = False


@dataclasses.dataclass
class RunResult:
    """What :meth:`AnnihilationEstimator.run` returns.

    Attributes:
        t: Sample times [s], shape ``(n,)``.
        params: Running estimate of each unknown, shape ``(n,)`` each.
        pointwise: Pointwise generalized eigenvalue (one unknown only), shape ``(n,)``.
        gamma: ``||P(theta_final, t)||_F``, shape ``(n,)``.
        zeta: Switching function estimate, shape ``(n,)``.
        final: The estimate after the last sample.
    """

    t: np.ndarray
    params: dict[str, np.ndarray]
    pointwise: np.ndarray | None
    gamma: np.ndarray
    zeta: np.ndarray
    final: Estimate


# ----------------------------------------------------------------------- the core


class AnnihilationCore:
    """Chunked evaluation of the pencil and of the least-squares accumulator.

    The state carried between chunks (box sums, delay lines, ``G``) makes processing in
    chunks give the same numbers as one call. :meth:`process` evaluates a chunk with
    numpy; :meth:`step` evaluates one sample with the same recursions, in the same order,
    on plain floats (numpy's per-call overhead would dominate a one-sample chunk). The
    state moves between the two representations when the caller alternates.

    Args:
        model: The class-(8) model.
        config: Filters and modulating functions.
        dt: Sample period [s].
        known: Values of some of the model's unknowns, which then count as known.
    """

    def __init__(
        self,
        model: ModelDescription,
        config: EstimatorConfig,
        dt: float,
        known: Mapping[str, float] | None = None,
    ) -> None:
        known = dict(known or {})
        for name in known:
            if name not in model.unknowns:
                raise ValueError(
                    f"known names an unknown the model does not have: {name!r}; "
                    f"its unknowns are {list(model.unknowns)}"
                )
        self.model = model
        self.config = config
        self.dt = float(dt)
        self.known = known
        self.unknowns = tuple(n for n in model.unknowns if n not in known)
        if not self.unknowns:
            raise ValueError("every unknown was given as known: nothing to estimate")
        n = model.order
        filt = config.filt
        if filt.order < n + max(config.extra):
            raise FilterDesignError(
                f"filter order N must be >= model order + extra derivative = "
                f"{n + max(config.extra)} for a causal realisation (eq. 24), "
                f"actual value: {filt.order}"
            )
        if len(config.alphas) < 2:
            raise ValueError(
                f"at least two modulating functions are needed, actual count: {len(config.alphas)}"
            )
        for alpha in config.alphas:
            alpha.check_annihilates(n)
        self.n_cols = len(config.alphas)
        self.knot_samples, self.own_lag = filt.samples(self.dt)  # on the sampling grid
        self.lags = [grid_samples("row delay", tau, self.dt) for tau in config.row_delays]
        # Signals: alpha_j^{(m)} g_label for every label, j, and m <= its max order.
        self.signals = [
            (label, j, m)
            for label in model.labels
            for j in range(self.n_cols)
            for m in range(model.max_order(label) + 1)
        ]
        self.sig_index = {s: i for i, s in enumerate(self.signals)}
        self.kmax = n + max(config.extra)
        # Combination weights: Q[p, r, j] = sum of w * lagged bank[k][signal].
        groups = ["__known__", *self.unknowns]
        self.n_groups = len(groups)
        if 0 not in config.extra:
            raise ValueError(
                f"extra must contain 0 (the square pencil), actual value: {config.extra!r}"
            )
        self.rows = config.rows
        self.n_square = len(config.row_delays)  # rows 0 .. n_square - 1 have e = 0
        self.combos = self._term_combos(known)
        # Monomials tilde_theta_p tilde_theta_q, p <= q, and the minors (r1, r2).
        self.monomials = [(p, q) for p in range(self.n_groups) for q in range(p, self.n_groups)]
        # The least squares uses the minors of the square pencil's rows (e = 0): the
        # derivative rows amplify the noise (measured: 5x the error at 3 % noise); they
        # serve the choice of the pointwise eigenvalue (rectangular pencil) only.
        self.minors = [
            (r1, r2, c1, c2)
            for r1, r2 in itertools.combinations(range(self.n_square), 2)
            for c1, c2 in itertools.combinations(range(self.n_cols), 2)
        ]
        # The square rows' combinations (all that the least squares and gamma read), and
        # their flat indices for the per-sample path (step).
        self.square_combos = [c for c in self.combos if c[1] < self.n_square]
        self._flat_combos = self._flat(self.square_combos)
        self._g_fns = [(label, model.g_of(label)) for label in model.labels]
        self._scalar_g_fns = [(label, model.scalar_g_of(label)) for label in model.labels]
        self._top = max(m for _, _, m in self.signals)
        self._triu = np.triu_indices(len(self.monomials))
        self._post_rise_basis()
        taps = tuple(range(self.kmax + 1))
        self.full = BSplineBank(len(self.signals), self.dt, filt, taps, lags=self.lags)
        self.basis = BSplineBank(len(self.basis_signals), self.dt, filt, taps, lags=self.lags)
        self._fast_step = self._compile_basis_step()
        self._rise_step = self._compile_rise_step()
        self.reset()

    def _post_rise_basis(self) -> None:
        """Once every modulating step has risen, filter a smaller basis of signals.

        After its rise a :class:`SmoothStep` is 1, so ``alpha_j^{(m)}`` is a fixed
        combination of ``1, cos(w t), sin(w t)`` over the frequencies of its factor; every
        signal ``alpha_j^{(m)} g`` is then the same combination of the basis signals
        ``g, g cos(w t), g sin(w t)``, and so is its filtered value (the filters are linear
        and their support has left the rise). From sample ``n_switch`` on only the basis
        is filtered (it is filtered from the start, so its state is ready): 3 channels per
        ``g`` instead of ``J (n + 1)``.
        """
        self.basis_signals: list[tuple[str, tuple]] = []
        self.n_switch: int | None = None
        rise = 0.0
        coeffs: dict[tuple[int, int], dict[tuple, float]] = {}
        for j, alpha in enumerate(self.config.alphas):
            times = alpha
            if isinstance(alpha, SmoothStep):
                rise = max(rise, alpha.rise)
                times = alpha.times
            for m in range(self._top + 1):
                c: dict[tuple, float] = {}
                if times is None:
                    if m == 0:
                        c[("1",)] = 1.0
                elif isinstance(times, ModulatingFunction):
                    const, harmonics = times.real_coefficients(m)
                    if const:
                        c[("1",)] = const
                    for h, cos_c, sin_c in harmonics:
                        if cos_c:
                            c[("cos", h * times.omega)] = cos_c
                        if sin_c:
                            c[("sin", h * times.omega)] = sin_c
                else:  # pragma: no cover - no other kind of factor exists
                    return
                coeffs[(j, m)] = c
        funcs = sorted({b for c in coeffs.values() for b in c}, key=repr)
        self.basis_signals = [(label, b) for label in self.model.labels for b in funcs]
        self._basis_coeffs = coeffs
        self.basis_combos = self._basis_combos_of(self.combos)
        self.basis_square_combos = [c for c in self.basis_combos if c[1] < self.n_square]
        self._flat_basis_combos = self._flat(self.basis_square_combos)
        window = self.config.filt.order * self.knot_samples + self.own_lag + max(self.lags)
        self.n_switch = math.ceil(rise / self.dt) + window + 2

    def _term_combos(self, known: Mapping[str, float]) -> list[tuple]:
        """The combinations ``(p, r, j, k, lag_i, s, w)`` of every row (eq. 22-23).

        ``Q[p, r, j] = sum w * (s^k h)(t - lags[lag_i]) * signal_s``: the reversed Leibniz
        rule of each term, its coefficient's group ``p`` (0: known) and scale in ``w``.
        """
        groups = ["__known__", *self.unknowns]
        combos: list[tuple[int, int, int, int, int, int, float]] = []
        for term in self.model.terms:
            if isinstance(term.coef, str) and term.coef not in known:
                p, scale = groups.index(term.coef), 1.0
            else:
                p = 0
                scale = known[term.coef] if isinstance(term.coef, str) else float(term.coef)
            for r, (e, tau) in enumerate(self.rows):
                lag_i = self.config.row_delays.index(tau)
                for j in range(self.n_cols):
                    for m in range(term.order + 1):
                        w = scale * (-1) ** m * math.comb(term.order, m)
                        k = e + term.order - m
                        s = self.sig_index[(term.label, j, m)]
                        combos.append((p, r, j, k, lag_i, s, w))
        return combos

    def _basis_combos_of(self, combos: list[tuple]) -> list[tuple]:
        """The combinations of the basis signals equal to ``combos`` after the rise."""
        index = {sb: i for i, sb in enumerate(self.basis_signals)}
        merged: dict[tuple, float] = {}
        for p, r, j, k, lag_i, s, w in combos:
            label, jj, m = self.signals[s]
            for b, c in self._basis_coeffs[(jj, m)].items():
                key = (p, r, j, k, lag_i, index[(label, b)])
                merged[key] = merged.get(key, 0.0) + w * c
        return [(*key, w) for key, w in merged.items() if w != 0.0]

    def _flat(self, combos: list[tuple]) -> list[tuple]:
        """Square-row combinations as ``(flat index (p R + r) J + j, (k, lag), s, w)``."""
        return [
            ((p * self.n_square + r) * self.n_cols + j, (k, self.lags[lag_i]), s, w)
            for p, r, j, k, lag_i, s, w in combos
        ]

    def square_weights(self, known: Mapping[str, float]) -> tuple[list[tuple], list[tuple]]:
        """The square rows' combinations for other values of the known unknowns.

        The tables the per-sample path reads (:meth:`_compile_rise_step`,
        :meth:`_compile_basis_step`), computed by the same expressions as this core's
        own; the structure is this core's, only the weights ``w`` change.

        Args:
            known: A value for each name of :attr:`known` (no other names).

        Returns:
            ``(full, basis)``: lists of ``(flat index, (k, lag [samples]), signal, w)``
            for the full signals (before :attr:`n_switch`) and the basis (after).

        Raises:
            ValueError: If ``known`` names other unknowns than :attr:`known`.
        """
        known = dict(known)
        if set(known) != set(self.known):
            raise ValueError(
                f"known must name the same unknowns as the core's, {sorted(self.known)}, "
                f"actual names: {sorted(known)}"
            )
        combos = self._term_combos(known)
        square = [c for c in combos if c[1] < self.n_square]
        basis = [c for c in self._basis_combos_of(combos) if c[1] < self.n_square]
        return self._flat(square), self._flat(basis)

    def reset(self) -> None:
        """Back to ``t = 0``, no samples."""
        self.n = 0
        self.full.reset()
        self.basis.reset()
        m = len(self.monomials)
        self.G = np.zeros((m, m))
        self._G_list: list[list[float]] | None = None  # G while step() owns the state
        self.last_y = math.nan
        self.last_u = 0.0
        self.n_missing = 0

    # ------------------------------------------------------------------ pieces

    def _signals(self, t: np.ndarray, u: np.ndarray, y: np.ndarray, basis: bool) -> np.ndarray:
        g = {label: np.asarray(fn(u, y), dtype=np.float64) for label, fn in self._g_fns}
        if basis:
            out = np.empty((len(self.basis_signals), len(t)))
            for i, (label, b) in enumerate(self.basis_signals):
                if b[0] == "1":
                    out[i] = g[label]
                else:
                    trig = np.cos(b[1] * t) if b[0] == "cos" else np.sin(b[1] * t)
                    np.multiply(trig, g[label], out=out[i])
            return out
        trig: dict = {}  # the sines and cosines, shared by the modulating functions
        alpha = [a.evaluate(t, range(self._top + 1), trig) for a in self.config.alphas]
        out = np.empty((len(self.signals), len(t)))
        for i, (label, j, m) in enumerate(self.signals):
            np.multiply(alpha[j][m], g[label], out=out[i])
        return out

    def _hold(self, y: np.ndarray, u: np.ndarray) -> None:
        """Replace NaN samples by the previous good one (0 before the first); count ``y``'s."""
        for arr, last, name in ((y, "last_y", "y"), (u, "last_u", "u")):
            bad = ~np.isfinite(arr)
            if bad.any():
                if name == "y":
                    self.n_missing += int(bad.sum())
                idx = np.where(~bad, np.arange(len(arr)), -1)
                np.maximum.accumulate(idx, out=idx)
                prev = getattr(self, last)
                arr[:] = np.where(
                    idx >= 0, arr[np.maximum(idx, 0)], 0.0 if math.isnan(prev) else prev
                )
            setattr(self, last, float(arr[-1]))

    def process(
        self, t: np.ndarray, y: np.ndarray, u: np.ndarray, all_rows: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance over one chunk.

        Args:
            t: Sample times [s], shape ``(n,)``, continuing the grid.
            y: Measured output, shape ``(n,)`` (NaN: replaced by the previous value).
            u: Input, shape ``(n,)``.
            all_rows: Build ``Q`` for every row; otherwise for the square pencil's rows
                only (all that ``G`` and ``gamma`` need; the state is the same).

        Returns:
            ``Q`` of shape ``(P + 1, R, J, n)`` and the running upper triangle of ``G``,
            shape ``(n, M (M + 1) / 2)`` (:meth:`expand` makes it whole).
        """
        if self._G_list is not None:
            self.G = np.array(self._G_list)
            self._G_list = None
        y = np.array(y, dtype=np.float64)
        u = np.array(u, dtype=np.float64)
        self._hold(y, u)
        n = len(t)
        n_rows = len(self.rows) if all_rows else self.n_square
        Q = np.zeros((self.n_groups, n_rows, self.n_cols, n))
        cut = min(max(self.n_switch - self.n, 0), n)  # samples before the switch
        basis = self.basis.process(self._signals(t, u, y, basis=True))
        if cut:
            full = self.full.process(self._signals(t[:cut], u[:cut], y[:cut], basis=False))
            for p, r, j, k, lag_i, s, w in self.combos if all_rows else self.square_combos:
                Q[p, r, j, :cut] += w * full[(k, self.lags[lag_i])][s]
        if cut < n:
            combos = self.basis_combos if all_rows else self.basis_square_combos
            for p, r, j, k, lag_i, s, w in combos:
                Q[p, r, j, cut:] += w * basis[(k, self.lags[lag_i])][s, cut:]
        V = self._minor_coeffs(Q)  # (n_minors, M, n)
        # G is symmetric: accumulate its upper triangle only, expand where it is read.
        iu, ju = self._triu
        inc = np.sum(V[:, iu] * V[:, ju], axis=0).T  # (n, M (M + 1) / 2)
        inc[0] += self.G[iu, ju]
        Gu = np.cumsum(inc, axis=0)
        self.G = self.expand(Gu[-1:])[0]
        self.n += n
        return Q, Gu

    def accumulator(self) -> np.ndarray:
        """A copy of ``G`` now, whichever path (:meth:`step` or :meth:`process`) holds it."""
        return np.array(self._G_list) if self._G_list is not None else self.G.copy()

    def expand(self, Gu: np.ndarray) -> np.ndarray:
        """Full symmetric accumulators ``(k, M, M)`` from upper triangles ``(k, M(M+1)/2)``."""
        m = len(self.monomials)
        iu, ju = self._triu
        G = np.empty((len(Gu), m, m))
        G[:, iu, ju] = Gu
        G[:, ju, iu] = Gu
        return G

    # ------------------------------------------------------------------ per sample

    def step(self, t: float, y: float, u: float) -> tuple[list[float], list[list[float]]]:
        """:meth:`process` for one sample, in plain floats (the same arithmetic).

        From sample :attr:`n_switch` on, one function generated for this core
        (:meth:`_compile_basis_step`) does the whole sample in straight-line code; before
        it, the modulating functions are evaluated here and the full signal set goes
        through another (:meth:`_compile_rise_step`).

        Returns:
            The pencil ``Q`` of the square rows at this sample as a flat list (index
            ``(p R + r) J + j``) and the accumulator ``G`` as nested lists.
        """
        if self._G_list is None:
            self._G_list = self.G.tolist()
        if not math.isfinite(y):
            self.n_missing += 1
            y = 0.0 if math.isnan(self.last_y) else self.last_y
        if not math.isfinite(u):
            u = self.last_u
        self.last_y, self.last_u = y, u
        G = self._G_list
        if self.n >= self.n_switch:
            Q = self.basis.run(self._fast_step, t, y, u, G)
            self.n += 1
            return Q, G
        g = {label: fn(u, y) for label, fn in self._scalar_g_fns}
        zb = []
        for label, b in self.basis_signals:
            if b[0] == "1":
                zb.append(g[label])
            else:
                trig = math.cos(b[1] * t) if b[0] == "cos" else math.sin(b[1] * t)
                zb.append(trig * g[label])
        self.basis.advance(zb)
        alpha = [scalar_derivatives(a, t, self._top) for a in self.config.alphas]
        x = [alpha[j][m] * g[label] for label, j, m in self.signals]
        Q = self.full.run(self._rise_step, x, G)
        self.n += 1
        return Q, G

    def _compile_basis_step(self):
        """Generate ``step(n, t, y, u, G) -> Q``: sample ``n`` after the rise.

        The same arithmetic as :meth:`step`'s general path, unrolled for this core
        (:class:`~.filters.StepCode`): the scalar ``g`` functions, the basis signals, one
        sample of the basis bank, only the taps that the square pencil reads, its minors
        and the update of ``G`` (upper triangle, mirrored).
        """
        code = StepCode(self.basis, "step", "n, t, y, u, G")
        ns: dict = {"cos": math.cos, "sin": math.sin}
        labels = [label for label, _ in self._scalar_g_fns]
        for li, (_label, fn) in enumerate(self._scalar_g_fns):
            ns[f"g_fn{li}"] = fn
            code.add(f"g{li} = g_fn{li}(u, y)")
        trig_names: dict[tuple, str] = {}
        for c, (label, b) in enumerate(self.basis_signals):
            g = f"g{labels.index(label)}"
            if b[0] == "1":
                code.add(f"x{c} = {g}")
                continue
            if b not in trig_names:
                trig_names[b] = f"tr{len(trig_names)}"
                code.add(f"{trig_names[b]} = {b[0]}({b[1]!r} * t)")
            code.add(f"x{c} = {trig_names[b]} * {g}")
        code.advance([f"x{c}" for c in range(self.basis.n_channels)], steady=True)
        return self._compile_pencil(code, self._flat_basis_combos, ns)

    def _compile_rise_step(self):
        """Generate ``step(n, x, G) -> Q`` for the rise.

        Before :attr:`n_switch`: the full signal set ``x`` (every ``alpha_j^(m) g`` at
        this sample, computed by the caller) through the full bank, then the pencil as
        in :meth:`_compile_basis_step`.
        """
        code = StepCode(self.full, "step", "n, x, G")
        code.advance([f"x[{c}]" for c in range(self.full.n_channels)])
        return self._compile_pencil(code, self._flat_combos, {})

    def _compile_pencil(self, code: StepCode, combos: list, ns: dict):
        """Finish a generated step: the square pencil's taps, ``Q``, its minors, ``G``."""
        q_names: dict[int, str] = {}
        for idx, (k, lag), s, w in combos:
            v = code.tap(k, s, lag)
            if idx not in q_names:
                q_names[idx] = f"q{idx}"
                code.add(f"q{idx} = 0.0")
            code.add(f"q{idx} = q{idx} + {w!r} * {v}")
        n_rows, n_cols = self.n_square, self.n_cols

        def q(p: int, r: int, j: int) -> str:
            return q_names.get((p * n_rows + r) * n_cols + j, "0.0")

        for mi, (r1, r2, c1, c2) in enumerate(self.minors):
            for a, (p, qq) in enumerate(self.monomials):
                if p == qq:
                    expr = f"{q(p, r1, c1)} * {q(p, r2, c2)} - {q(p, r1, c2)} * {q(p, r2, c1)}"
                else:
                    expr = (
                        f"{q(p, r1, c1)} * {q(qq, r2, c2)} + {q(qq, r1, c1)} * {q(p, r2, c2)}"
                        f" - {q(p, r1, c2)} * {q(qq, r2, c1)} - {q(qq, r1, c2)} * {q(p, r2, c1)}"
                    )
                code.add(f"V{mi}_{a} = {expr}")
        m = len(self.monomials)
        for a in range(m):
            code.add(f"Ga = G[{a}]")
            for b in range(a, m):
                inc = " + ".join(f"V{mi}_{a} * V{mi}_{b}" for mi in range(len(self.minors)))
                code.add(f"Ga[{b}] = Ga[{b}] + ({inc})")
                if b != a:
                    code.add(f"G[{b}][{a}] = Ga[{b}]")
        size = self.n_groups * n_rows * n_cols
        flat = ", ".join(q_names.get(x, "0.0") for x in range(size))
        return code.compile(f"[{flat}]", ns)

    def _minor_coeffs(self, Q: np.ndarray) -> np.ndarray:
        """Coefficients ``D_pq`` of every minor's determinant in the monomials."""
        out = np.empty((len(self.minors), len(self.monomials), Q.shape[-1]))
        for a, (r1, r2, c1, c2) in enumerate(self.minors):
            for b, (p, q) in enumerate(self.monomials):
                if p == q:
                    out[a, b] = Q[p, r1, c1] * Q[p, r2, c2] - Q[p, r1, c2] * Q[p, r2, c1]
                else:
                    out[a, b] = (
                        Q[p, r1, c1] * Q[q, r2, c2]
                        + Q[q, r1, c1] * Q[p, r2, c2]
                        - Q[p, r1, c2] * Q[q, r2, c1]
                        - Q[q, r1, c2] * Q[p, r2, c1]
                    )
        return out


# ----------------------------------------------------------------------- solvers


def _monomial_jacobian(
    theta: np.ndarray, monomials: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """``phi(theta)`` and ``d phi / d theta`` for a stack ``theta`` of shape ``(n, P)``."""
    n, n_p = theta.shape
    tt = np.concatenate([np.ones((n, 1)), theta], axis=1)
    phi = np.stack([tt[:, p] * tt[:, q] for p, q in monomials], axis=1)
    jac = np.zeros((n, len(monomials), n_p))
    for b, (p, q) in enumerate(monomials):
        if p > 0:
            jac[:, b, p - 1] += tt[:, q]
        if q > 0:
            jac[:, b, q - 1] += tt[:, p]
    return phi, jac


def solve_rows(fn, a: np.ndarray, *rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``fn(a, *rest)`` (``np.linalg.solve`` or ``inv``) on a stack, failing row by row.

    numpy raises ``LinAlgError`` for the whole stack when one matrix is singular; here
    only that row fails (NaN, flagged), the others get the numbers of the stack call
    (each matrix goes through the same LAPACK call either way). The singular rows are
    found by ``slogdet`` (one more stack call) and each tried alone, and all rows are
    tried alone if the stack of the others still fails.

    Args:
        fn: A stacked ``numpy.linalg`` function of ``(a, *rest)``.
        a: Square matrices, shape ``(n, k, k)``.
        rest: Further stacked arguments, first axis ``n``.

    Returns:
        The result, first axis ``n`` (NaN in failed rows), and the failed rows ``(n,)``.
    """
    failed = np.zeros(len(a), dtype=bool)
    try:
        return fn(a, *rest), failed
    except np.linalg.LinAlgError:
        pass
    suspect = np.linalg.slogdet(a)[0] == 0
    out = None
    if (~suspect).any():
        try:
            good = fn(a[~suspect], *(r[~suspect] for r in rest))
            out = np.full((len(a), *good.shape[1:]), np.nan)
            out[~suspect] = good
        except np.linalg.LinAlgError:
            suspect[:] = True
    for i in np.flatnonzero(suspect):
        try:
            value = fn(a[i], *(r[i] for r in rest))
        except np.linalg.LinAlgError:
            failed[i] = True
            continue
        if out is None:
            out = np.full((len(a), *value.shape), np.nan)
        out[i] = value
    if out is None:  # every row failed: the shape of a result from a regular matrix
        out = np.full((len(a), *fn(np.eye(a.shape[-1]), *(r[0] for r in rest)).shape), np.nan)
    return out, failed


def solve_accumulator(
    G: np.ndarray,
    monomials: list[tuple[int, int]],
    n_unknowns: int,
    iterations: int = 8,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise ``phi(theta)^T G phi(theta)`` for a stack of accumulators.

    One unknown: the exact global minimiser of the quartic (the real roots of its
    derivative, a cubic, by :func:`quartic_argmin`, the per-sample path's formulas).
    Several: the linear least squares in the redundant vector of monomials (eq. 42),
    then Gauss-Newton on the quartic.

    Args:
        G: Accumulators, shape ``(n, M, M)``.
        monomials: The monomial index pairs, ``(0, 0)`` first.
        n_unknowns: ``P``.
        iterations: Gauss-Newton iterations (several unknowns). A singular matrix (of
            the linear least squares, of a Gauss-Newton step) falls back (to ``lstsq``,
            to stopping) in its own row only (:func:`solve_rows`), so each row gets the
            numbers of a stack of one: the batch ``run`` equals the per-sample ``update``
            also where some accumulators of a chunk are singular.

    Returns:
        ``theta`` ``(n, P)`` (NaN where ``G`` holds no information), the objective ``f``
        ``(n,)`` and the Gauss-Newton normal matrix ``J^T G J`` ``(n, P, P)``.
    """
    n = G.shape[0]
    theta = np.full((n, n_unknowns), np.nan)
    scale = np.abs(G).max(axis=(1, 2))
    ok = np.isfinite(scale) & (scale > 0)
    if n_unknowns == 1 and ok.any():
        # the per-sample path's formulas (Cardano / trigonometric roots of f'/4, Newton);
        # quartic_argmin scales the upper triangle by its own largest entry
        upper = G[ok][:, np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2])].T
        with np.errstate(invalid="ignore", divide="ignore"):  # NaN where G is empty
            theta[ok, 0] = quartic_argmin(upper)
    elif ok.any():
        g = G[ok] / scale[ok, None, None]
        # Linear least squares with phi_00 = 1 fixed (the redundant vector of eq. 42).
        rest = np.arange(1, g.shape[1])
        g_rr = g[:, rest][:, :, rest]
        g_r0 = g[:, rest, 0]
        x, singular = solve_rows(np.linalg.solve, g_rr, -g_r0[..., None])
        x = x[..., 0]
        for i in np.flatnonzero(singular):
            x[i] = np.linalg.lstsq(g_rr[i], -g_r0[i], rcond=None)[0]
        idx = [monomials.index((0, p + 1)) - 1 for p in range(n_unknowns)]
        th = x[:, idx]
        active = np.ones(len(th), dtype=bool)  # the rows still iterating
        for _ in range(iterations):
            phi, jac = _monomial_jacobian(th, monomials)
            # J^T g phi and J^T g J by stacked matmuls (einsum's path was 7-10x slower)
            jac_t = jac.transpose(0, 2, 1)
            grad = (jac_t @ (g @ phi[..., None]))[..., 0]
            hess = jac_t @ (g @ jac)
            step, singular = solve_rows(np.linalg.solve, hess, grad[..., None])
            active &= ~singular
            th = np.where(active[:, None], th - step[..., 0], th)
        theta[ok] = th
    phi, jac = _monomial_jacobian(np.nan_to_num(theta), monomials)
    f = (phi[:, None, :] @ (G @ phi[..., None]))[:, 0, 0]
    normal = jac.transpose(0, 2, 1) @ (G @ jac)
    return theta, f, normal


def standard_errors(normal: np.ndarray, f: np.ndarray, n_eq: np.ndarray) -> np.ndarray:
    """Standard errors of the minimisers of :func:`solve_accumulator`, a stack of rows.

    ``sqrt(diag((J^T G J)^-1) f / n_eq)``: the Gauss-Newton covariance scaled by the
    residual variance, ``inf`` in a row whose normal matrix is singular.

    Args:
        normal: ``J^T G J``, shape ``(n, P, P)``.
        f: The objective at the minimiser, ``(n,)``.
        n_eq: Equations less unknowns behind each row, ``(n,)``.

    Returns:
        Shape ``(n, P)``.
    """
    inv, failed = solve_rows(np.linalg.inv, normal)
    diag = np.diagonal(inv, axis1=1, axis2=2)
    se = np.sqrt(np.maximum(diag * (f / n_eq)[:, None], 0.0))
    se[failed] = np.inf
    return se


def _quartic_argmin_scalar(G: list[list[float]]) -> float:
    """The one-unknown case of :func:`solve_accumulator` for one accumulator, in floats.

    The real roots of the monic cubic ``f'/4`` by the trigonometric or Cardano formula,
    polished by Newton steps; NaN while ``G`` carries no information.
    """
    (g00, g01, g02), (_, g11, g12), (_, _, g22) = G
    scale = max(abs(g00), abs(g01), abs(g02), abs(g11), abs(g12), abs(g22))  # G symmetric
    if not (math.isfinite(scale) and scale > 0):
        return math.nan
    g00, g01, g02 = g00 / scale, g01 / scale, g02 / scale
    g11, g12, g22 = g11 / scale, g12 / scale, g22 / scale
    if not g22 > 1e-300:
        return math.nan
    c2, c1, c0 = 1.5 * g12 / g22, 0.5 * (2 * g02 + g11) / g22, 0.5 * g01 / g22
    p = c1 - c2 * c2 / 3.0
    q = 2.0 * c2**3 / 27.0 - c2 * c1 / 3.0 + c0
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    if disc > 0:
        sq = math.sqrt(disc)
        roots = [math.cbrt(-q / 2.0 + sq) + math.cbrt(-q / 2.0 - sq) - c2 / 3.0]
    else:
        r = math.sqrt(max(-p / 3.0, 0.0))
        arg = 0.0 if r == 0 else max(-1.0, min(1.0, -q / (2.0 * r**3)))
        phi = math.acos(arg)
        roots = [2 * r * math.cos((phi - 2 * math.pi * k) / 3.0) - c2 / 3.0 for k in range(3)]
    best, f_best = math.nan, math.inf
    for x in roots:
        for _ in range(3):
            d = 3 * x * x + 2 * c2 * x + c1
            if d == 0:
                break
            x -= (((x + c2) * x + c1) * x + c0) / d
        f = g00 + x * (2 * g01 + x * ((2 * g02 + g11) + x * (2 * g12 + x * g22)))
        if f < f_best or best != best:
            best, f_best = x, f
    return best


def quartic_argmin(G: np.ndarray) -> np.ndarray:
    """:func:`_quartic_argmin_scalar` for a stack of accumulators.

    The same expressions on arrays: the Cardano root for every stream, the three
    trigonometric roots for the streams whose discriminant is <= 0 (on that subset), the
    same Newton steps (stopping per root where the derivative vanishes) and the same
    choice of the smallest quartic. ``x**3`` is ``x*x*x`` here (numpy's power is slow and
    differs from Python's in the last bit anyway, as its ``cbrt``, ``arccos``, ``cos``).

    Args:
        G: Upper triangles ``(g00, g01, g02, g11, g12, g22)``, shape ``(6, N)``.

    Returns:
        The minimiser of ``phi^T G phi``, ``phi = (1, a, a^2)``, shape ``(N,)`` (NaN while
        ``G`` carries no information).
    """
    scale = np.abs(G).max(axis=0)
    g = G / scale
    _, g01, g02, g11, g12, g22 = g
    ok = g22 > 1e-300  # False too where scale is 0, inf or NaN (g is NaN or 0 there)
    s = 2 * g02 + g11
    c2, c1, c0 = 1.5 * g12 / g22, 0.5 * s / g22, 0.5 * g01 / g22
    c2c2 = c2 * c2
    p = c1 - c2c2 / 3.0
    q = 2.0 * (c2c2 * c2) / 27.0 - c2 * c1 / 3.0 + c0
    qh, p3 = q / 2.0, p / 3.0
    disc = qh * qh + p3 * p3 * p3
    c2_3 = c2 / 3.0
    sq = np.sqrt(disc)
    mqh = -qh
    x = np.cbrt(mqh + sq) + np.cbrt(mqh - sq) - c2_3  # Cardano (disc > 0)
    cardano = disc > 0
    trig = np.flatnonzero(~cardano & ok) if np.count_nonzero(cardano) < len(cardano) else ()
    if len(trig):  # the trigonometric roots, where disc <= 0 (or NaN) and G informs
        p3t, qt = p3[trig], q[trig]
        r = np.sqrt(np.maximum(-p3t, 0.0))
        arg = np.fmax(np.fmin(-qt / (2.0 * (r * r * r)), 1.0), -1.0)  # Python's min, max
        phi = np.arccos(np.where(r == 0, 0.0, arg))
        roots = 2 * r * np.cos((phi - _TWO_PI_K) / 3.0) - c2_3[trig]
        x[trig] = roots[0]
        # one Newton pass over the first roots of all and the two others of these
        both = np.concatenate([trig, trig])
        x = np.concatenate([x, roots[1], roots[2]])
        c2, c1, c0 = (np.concatenate([c, c[both]]) for c in (c2, c1, c0))
    x = _newton(x, c2, c1, c0)
    if len(trig):  # the best of the three roots by the quartic (the first one on ties)
        n, k = len(ok), len(trig)
        roots = np.stack([x[trig], x[n : n + k], x[n + k :]])
        x = x[:n]
        gt = g[:, trig]
        st = s[trig]
        f = gt[0] + roots * (2 * gt[1] + roots * (st + roots * (2 * gt[4] + roots * gt[5])))
        best, f_best = roots[0], f[0]
        for k in (1, 2):
            take = (f[k] < f_best) | np.isnan(best)
            best = np.where(take, roots[k], best)
            f_best = np.where(take, f[k], f_best)
        x[trig] = best
    return np.where(ok, x, np.nan)


def _newton(x: np.ndarray, c2: np.ndarray, c1: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Three Newton steps on ``x^3 + c2 x^2 + c1 x + c0``, a root staying where ``d = 0``.

    ``d = 3 x x + 2 c2 x + c1`` and ``((x + c2) x + c1) x + c0`` as the scalar loop, in
    place (the same operations in the same order).
    """
    c2x2 = 2 * c2
    for _ in range(3):
        d = 3.0 * x
        d *= x
        d += c2x2 * x
        d += c1
        step = x + c2
        step *= x
        step += c1
        step *= x
        step += c0
        step /= d
        # d == 0: the scalar loop's break, the root stays (d stays 0)
        if np.count_nonzero(d) < len(d):
            step[d == 0] = 0.0
        x = x - step
    return x


_TWO_PI_K = np.array([0.0, 2 * math.pi * 1, 2 * math.pi * 2])[:, None]


def pointwise_eigenvalues(Q: np.ndarray, n_square: int = 2) -> np.ndarray:
    """Pointwise generalized eigenvalue of the square pencil ``Q_0 + a Q_1`` (eq. 26).

    Of the two roots of ``det(Q_0 + a Q_1) = 0`` on the first ``n_square`` (= 2) rows, the
    one giving the smallest singular value of the rectangular pencil (all rows) is kept
    (end of Sec. 4.4); a complex pair (noise splits the double root of a window without
    switch) gives its real part.

    Args:
        Q: Pencil matrices, shape ``(2, R, J, n)`` (one unknown); columns 0 and 1 form
            the pencil.
        n_square: Rows of the square pencil.

    Returns:
        The eigenvalue at each sample, shape ``(n,)`` (NaN where undefined).
    """
    Q = Q[:, :, :2]
    A, B = Q[0, :n_square], Q[1, :n_square]
    c2 = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
    c0 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    c1 = A[0, 0] * B[1, 1] + B[0, 0] * A[1, 1] - A[0, 1] * B[1, 0] - B[0, 1] * A[1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4 * c2 * c0
        sq = np.sqrt(np.maximum(disc, 0.0))
        cand = np.stack([(-c1 + sq) / (2 * c2), (-c1 - sq) / (2 * c2)])
        best = np.full(Q.shape[-1], np.nan)
        best_s = np.full(Q.shape[-1], np.inf)
        for a in cand:
            P = Q[0] + a * Q[1]  # (R, 2, n)
            gram = np.einsum("rin,rjn->ijn", P, P)
            tr = gram[0, 0] + gram[1, 1]
            det = gram[0, 0] * gram[1, 1] - gram[0, 1] ** 2
            smin = 0.5 * (tr - np.sqrt(np.maximum(tr * tr - 4 * det, 0.0)))
            better = np.isfinite(a) & (smin < best_s)
            best = np.where(better, a, best)
            best_s = np.where(better, smin, best_s)
    return best


class AnnihilationEstimator:
    """Online and batch switch-agnostic estimator of a class-(8) model.

    ``update`` (one sample, :meth:`AnnihilationCore.step`) and ``run`` (blocks,
    :meth:`AnnihilationCore.process`) share one core, its tables and its state, and give
    the same numbers (tested to 1e-10, also when alternated); the cost per sample is
    constant, whatever the window length. With several unknowns ``update`` filters in the
    same per-sample code and solves the accumulator with numpy.

    Args:
        model: The class-(8) model.
        config: Filters and modulating functions.
        dt: Sample period [s].
        known: Values of unknowns to hold fixed.
        report: Maps the estimated unknowns to the reported parameters (e.g. ``m_inv`` to
            ``m``); identity by default.
        identifiable_rtol: Relative standard error below which the estimate counts as
            identifiable.
        switch_gate: Threshold (in noise standard deviations) of the :class:`~.gate.SwitchGate`,
            whose entrywise equations of the windows without a switch replace the
            minors' estimate once it has accepted half a support of windows; None: the
            minors alone.
    """

    def __init__(
        self,
        model: ModelDescription,
        config: EstimatorConfig,
        dt: float,
        known: Mapping[str, float] | None = None,
        report: dict[str, tuple[str, float]] | None = None,
        identifiable_rtol: float = 0.02,
        switch_gate: float | None = None,
    ) -> None:
        if not (0 < dt < math.inf):
            raise EstimatorInputError(f"dt must be finite and > 0 [s], actual value: {dt!r}")
        self.core = AnnihilationCore(model, config, dt, known)
        self.model = model
        self.config = config
        self.dt = float(dt)
        self.unknowns = self.core.unknowns
        self.report = dict(report or {})
        self.identifiable_rtol = float(identifiable_rtol)
        self.min_samples = math.ceil(config.support / self.dt) + 1
        self.switch_gate = None if switch_gate is None else self._make_gate(float(switch_gate))

    def _make_gate(self, threshold: float) -> SwitchGate:
        """The gate, its noise Gram measured on a fixed white-noise record (then reset)."""
        core = self.core
        support = math.ceil(self.config.support / self.dt)
        start = core.n_switch + support  # windows wholly after the modulating rise
        n = start + NOISE_CALIBRATION * support
        t = np.arange(n) * self.dt
        zero = np.zeros(n)
        noise = np.random.default_rng(0).standard_normal(n)
        parts = []
        for y in (noise, zero):
            core.reset()
            Q, _ = core.process(t, y, zero, all_rows=False)
            parts.append(Q.reshape(core.n_groups, -1, n)[..., start:])
        core.reset()
        D = parts[0] - parts[1]  # the groups' noise part, (P + 1, R J, samples)
        gram = np.einsum("pen,qen->pq", D, D) / D.shape[-1]
        E = core.n_square * core.n_cols
        return SwitchGate(core.n_groups, E, support, gram, threshold=threshold)

    def _gated(self) -> bool:
        return self.switch_gate is not None and self.switch_gate.ready

    def _minors_theta(self) -> list[float]:
        """The minors' running estimate after the latest sample (the gate's fallback)."""
        G = self.core.accumulator()
        if len(self.unknowns) == 1:
            return [_quartic_argmin_scalar(G.tolist())]
        theta = solve_accumulator(G[None], self.core.monomials, len(self.unknowns))[0]
        return theta[0].tolist()

    @property
    def n_samples(self) -> int:
        """Samples processed since the last reset."""
        return self.core.n

    def reset(self) -> None:
        """Forget every sample."""
        self.core.reset()
        if self.switch_gate is not None:
            self.switch_gate.reset()

    # ------------------------------------------------------------------ helpers

    def _check(self, t: np.ndarray, y: np.ndarray, u: np.ndarray | None) -> tuple[np.ndarray, ...]:
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if u is None:
            if self.model.uses_input:
                raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
            u = np.zeros_like(y)
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        if not (len(t) == len(y) == len(u)):
            raise EstimatorInputError(
                f"t, y and u must have one length, actual lengths: {len(t)}, {len(y)}, {len(u)}"
            )
        expected = (self.core.n + np.arange(len(t))) * self.dt
        bad = self._off_grid(t, expected)
        if bad.any():
            i = int(np.argmax(bad))
            raise self._grid_error(self.core.n + i, t[i], expected[i])
        return expected, y, u

    def _off_grid(self, t: np.ndarray | float, expected: np.ndarray | float) -> np.ndarray | bool:
        """Whether sample times miss the grid ``n dt`` (arrays or plain floats; NaN misses)."""
        on_grid = abs(t - expected) <= 1e-6 * self.dt + 1e-9 * abs(expected)
        return ~on_grid if isinstance(on_grid, np.ndarray) else not on_grid

    def _grid_error(self, index: int, t: float, expected: float) -> EstimatorInputError:
        return EstimatorInputError(
            f"samples must be uniform with dt = {self.dt!r} s from t = 0: sample "
            f"{index} has t = {float(t)!r}, expected {float(expected)!r}"
        )

    def _reported(self, name: str, value: np.ndarray | float) -> tuple[str, np.ndarray | float]:
        """An unknown's reported name and value (e.g. ``m = m_inv ** -1``)."""
        if name not in self.report:
            return name, value
        new, power = self.report[name]
        if isinstance(value, np.ndarray):
            with np.errstate(divide="ignore", invalid="ignore"):
                return new, value**power
        return new, (value**power if value else math.inf)

    def _params(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        return dict(self._reported(name, theta[:, i]) for i, name in enumerate(self.unknowns))

    def _estimate(self, G: np.ndarray, Q_last: np.ndarray) -> Estimate:
        gated = self._gated()
        if gated:  # the gate's estimate: the minors' solve is not needed
            th, se = self.switch_gate.solve()
            th = np.array(th)
        else:
            theta, f, normal = solve_accumulator(G[None], self.core.monomials, len(self.unknowns))
            th = theta[0]
            se = standard_errors(normal, f, np.array([float(self._n_eq())]))[0].tolist()
        gamma, zeta = self._gamma_zeta(
            Q_last, np.nan_to_num(th)[None, :].repeat(Q_last.shape[-1], 0)
        )
        return self._finish(th.tolist(), se, float(gamma[-1]), float(zeta[-1]), gated)

    def _n_eq(self) -> int:
        """Equations behind the least squares, less the unknowns (for the residual variance)."""
        return max(self.core.n * len(self.core.minors) - len(self.unknowns), 1)

    def _finish(
        self, th: list[float], se: list[float], gamma: float, zeta: float, gated: bool = False
    ) -> Estimate:
        """The :class:`Estimate` from the minimiser and its standard errors (plain floats)."""
        params, rel = {}, {}
        identifiable = self.core.n >= self.min_samples
        for name, value, err in zip(self.unknowns, th, se, strict=True):
            r = err / abs(value) if value else math.inf
            if name in self.report:  # first order: rel(theta^p) = |p| rel(theta)
                r *= abs(self.report[name][1])
            new, shown = self._reported(name, value)
            params[new], rel[new] = float(shown), r
            identifiable = identifiable and math.isfinite(value) and r < self.identifiable_rtol
        return Estimate(
            params, identifiable, rel, gamma, zeta, self.core.n, self.core.n_missing, gated
        )

    def _estimate_scalar(self, G: list[list[float]], Q: list[float]) -> Estimate:
        """:meth:`_estimate` for one unknown, in plain floats (the online path)."""
        gate = self.switch_gate
        gated = gate is not None and gate.ready
        if gated:  # the gate's estimate: the minors' quartic is not needed
            (a,), (se,) = gate.solve()
            a0 = a if a == a else 0.0
        else:
            a, se = _quartic_argmin_scalar(G), None
            (g00, g01, g02), (_, g11, g12), (_, _, g22) = G
            if a == a:  # not NaN: f = phi^T G phi, the normal dphi^T G dphi, phi = (1, a, a^2)
                f = g00 + a * (2 * g01 + a * ((2 * g02 + g11) + a * (2 * g12 + a * g22)))
                normal = g11 + a * (4 * g12 + 4 * a * g22)
                a0 = a
            else:
                f = normal = math.nan
                a0 = 0.0
        # gamma and zeta of P(theta, t) = Q_0 + theta Q_1 at this sample (index r J + j)
        n_cols = self.core.n_cols
        half = self.core.n_square * n_cols
        sq = den = cross = 0.0
        for r0 in range(0, half, n_cols):
            p0 = Q[r0] + a0 * Q[half + r0]
            p1 = Q[r0 + 1] + a0 * Q[half + r0 + 1]
            sq += p0 * p0 + p1 * p1
            den += p1 * p1
            cross += p0 * p1
            for x in range(r0 + 2, r0 + n_cols):
                p = Q[x] + a0 * Q[half + x]
                sq += p * p
        gamma = math.sqrt(sq)
        zeta = cross / den if gamma > 0 and den else math.nan
        if se is None:
            try:
                se = math.sqrt(max((f / self._n_eq()) / normal, 0.0))
            except (ZeroDivisionError, ValueError):
                se = math.inf
        return self._finish([a], [se], gamma, zeta, gated)

    def _gate_chunk(self, Q, y, Gu, G_before, pick, theta) -> np.ndarray:
        """Run the gate over a chunk; its estimate fills ``theta[pick]`` where it is ready.

        Returns:
            The samples of ``pick`` where it is not, left to the minors.
        """
        core, n_p = self.core, len(self.unknowns)

        def fallback(ks: np.ndarray) -> np.ndarray:
            G = core.expand(Gu[np.maximum(ks - 1, 0)])
            if len(ks) and ks[0] == 0:
                G[0] = G_before
            return solve_accumulator(G, core.monomials, n_p)[0]

        E = core.n_square * core.n_cols
        Qsq = Q[:, : core.n_square].reshape(core.n_groups, E, Q.shape[-1])
        acc, count = self.switch_gate.process(Qsq, y, fallback)
        ready = count[pick] >= self.switch_gate.min_accepted
        if ready.any():
            theta[pick[ready]] = self.switch_gate.solve_stack(acc[pick[ready]])
        return pick[~ready]

    def _gamma_zeta(self, Q: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q = Q[:, : self.core.n_square]
        P = Q[0] + np.einsum("pn,prjn->rjn", theta.T, Q[1:])
        gamma = np.sqrt(np.sum(P * P, axis=(0, 1)))
        with np.errstate(divide="ignore", invalid="ignore"):
            zeta = np.sum(P[:, 0] * P[:, 1], axis=0) / np.sum(P[:, 1] * P[:, 1], axis=0)
        return gamma, np.where(gamma > 0, zeta, np.nan)

    # ------------------------------------------------------------------ API

    def update(self, t: float, y: float, u: float | None = None) -> Estimate:
        """Process one sample at time ``t`` [s] (``t = n dt``); return the running estimate."""
        # the per-sample path: the same checks and arithmetic in plain floats
        if u is None and self.model.uses_input:
            raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
        expected = self.core.n * self.dt
        if self._off_grid(float(t), expected):
            raise self._grid_error(self.core.n, t, expected)
        gate = self.switch_gate
        fallback = self._minors_theta() if gate is not None and gate.due() else None
        Q, G = self.core.step(expected, float(y), 0.0 if u is None else float(u))
        if gate is not None:
            gate.step(Q, float(y), fallback)
        if len(self.unknowns) == 1:
            return self._estimate_scalar(G, Q)
        # several unknowns: the accumulator's least squares and Gauss-Newton in numpy
        core = self.core
        Q = np.array(Q).reshape(core.n_groups, core.n_square, core.n_cols, 1)
        return self._estimate(np.array(G), Q)

    def run(
        self,
        t: np.ndarray,
        y: np.ndarray,
        u: np.ndarray | None = None,
        every: int = 1,
        diagnostics: bool = True,
    ) -> RunResult:
        """Process whole arrays (continuing any earlier samples) in blocks.

        Args:
            t: Sample times [s], shape ``(n,)``, uniform with period ``dt``.
            y: Measured output, shape ``(n,)``.
            u: Input, shape ``(n,)`` (required when the model reads it).
            every: Compute the running estimate every ``every`` samples (1: each sample);
                the others hold the previous value. The final estimate is always exact.
            diagnostics: Also compute the pointwise eigenvalues, ``gamma`` and ``zeta``
                (NaN otherwise; they cost about a fifth of the time).

        Returns:
            The :class:`RunResult`.
        """
        if every < 1:
            raise ValueError(f"every must be >= 1, actual value: {every!r}")
        t, y, u = self._check(t, y, u)
        n = len(t)
        if n == 0:
            raise EstimatorInputError("no samples given")
        n_p = len(self.unknowns)
        theta_all = np.full((n, n_p), np.nan)
        point = np.full(n, np.nan) if n_p == 1 else None
        gamma = np.full(n, np.nan)
        zeta = np.full(n, np.nan)
        Q = None
        start0 = self.core.n
        for lo in range(0, n, CHUNK):
            hi = min(lo + CHUNK, n)
            G_before = self.core.accumulator()
            Q, Gu = self.core.process(t[lo:hi], y[lo:hi], u[lo:hi], all_rows=diagnostics)
            gidx = start0 + lo + np.arange(hi - lo)
            pick = np.flatnonzero(gidx % every == 0)
            if self.switch_gate is not None:  # the minors solve where the gate is not ready
                pick = self._gate_chunk(Q, y[lo:hi], Gu, G_before, pick, theta_all[lo:hi])
            if len(pick):
                G = self.core.expand(Gu[pick])
                theta, _, _ = solve_accumulator(G, self.core.monomials, n_p)
                theta_all[lo + pick] = theta
            if point is not None and diagnostics:
                point[lo:hi] = pointwise_eigenvalues(Q)
            # hold the last computed estimate between strided samples
            block = theta_all[lo:hi]
            if every > 1 and len(block):
                valid = ~np.isnan(block[:, 0])
                idx = np.where(valid, np.arange(len(block)), -1)
                np.maximum.accumulate(idx, out=idx)
                prev = theta_all[lo - 1] if lo else np.full(n_p, np.nan)
                block[:] = np.where(idx[:, None] >= 0, block[np.maximum(idx, 0)], prev)
            if diagnostics:
                gamma[lo:hi], zeta[lo:hi] = self._gamma_zeta(Q, np.nan_to_num(block))
        final = self._estimate(self.core.G, Q)
        return RunResult(t, self._params(theta_all), point, gamma, zeta, final)
