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
squares in the redundant vector, then Newton steps on the quartic. The pointwise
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
from typing import NamedTuple

import numpy as np

from . import _kernels as K
from .filters import BSplineFilter, FilterDesignError, grid_samples
from .gate import SwitchGate
from .model import ModelDescription
from .modulating import ModulatingFunction, SmoothStep

NOISE_CALIBRATION = 16  # supports of white noise behind the gate's noise Gram
# Supports per block of the standard errors' batch means (_kernels._fold_blocks): the
# equations of samples a support apart share no noise, so blocks of several supports
# are nearly independent.
BLOCK_SUPPORTS = 2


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


class Estimate(NamedTuple):
    """The running estimate after some samples (a named tuple: made at every sample).

    Attributes:
        params: Estimated unknowns ``{name: value}`` (NaN before any information).
        identifiable: Whether the accumulated equations pin the unknowns down (relative
            standard error below ``identifiable_rtol``).
        rel_stderr: Relative standard error of each unknown: the larger of the least
            squares' (equations taken as independent) and the sandwich over blocks of
            :data:`BLOCK_SUPPORTS` supports (nearby equations share noise).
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
        gated: Whether each stream's estimate is the switch gate's, ``(N,)``.
    """

    params: dict[str, np.ndarray]
    rel_stderr: dict[str, np.ndarray]
    identifiable: np.ndarray
    gamma: np.ndarray
    zeta: np.ndarray
    n_samples: np.ndarray
    n_missing: np.ndarray
    gated: np.ndarray

    def stream(self, i: int) -> Estimate:
        """Stream ``i``'s estimate as an :class:`Estimate`."""
        return Estimate(
            {k: float(v[i]) for k, v in self.params.items()},
            bool(self.identifiable[i]),
            {k: float(v[i]) for k, v in self.rel_stderr.items()},
            float(self.gamma[i]),
            float(self.zeta[i]),
            int(self.n_samples[i]),
            int(self.n_missing[i]),
            bool(self.gated[i]),
        )


# ----------------------------------------------------------------------- the design


class _Design:
    """The structure of one estimator's pencil: signals, taps, combinations (eq. 22-27).

    Built once from the model and the filters; only the weights depend on the known
    constants (:meth:`weights`).
    """

    def __init__(
        self,
        model: ModelDescription,
        config: EstimatorConfig,
        dt: float,
        unknowns: tuple[str, ...],
        known_names: tuple[str, ...],
    ) -> None:
        self.model, self.config, self.dt = model, config, dt
        self.unknowns, self.known_names = unknowns, known_names
        self.n_cols = len(config.alphas)
        self._order: dict[str, list[int]] = {}
        self._build()

    def _build(self) -> None:
        """Every table of the kernels."""
        model, config, dt = self.model, self.config, self.dt
        d, own_lag = config.filt.samples(dt)
        lags = [grid_samples("row delay", tau, dt) for tau in config.row_delays]
        self.d = d
        self.offsets = [own_lag + lag for lag in lags]
        self.rows = config.rows
        self.n_square = len(config.row_delays)
        self.n_groups = 1 + len(self.unknowns)
        labels = list(model.labels)
        self.labels = labels
        top = max(model.max_order(label) for label in labels)
        self.top = top
        # full signals alpha_j^(m) g_label (the rise), and the basis after it
        signals = [
            (label, j, m)
            for label in labels
            for j in range(self.n_cols)
            for m in range(model.max_order(label) + 1)
        ]
        self.signals = signals
        rise, coeffs = 0.0, {}
        for j, alpha in enumerate(config.alphas):
            times = alpha
            if isinstance(alpha, SmoothStep):
                rise = max(rise, alpha.rise)
                times = alpha.times
            for m in range(top + 1):
                c: dict[tuple, float] = {}
                if times is None:
                    if m == 0:
                        c[("1",)] = 1.0
                else:
                    const, harmonics = times.real_coefficients(m)
                    if const:
                        c[("1",)] = const
                    for h, cos_c, sin_c in harmonics:
                        if cos_c:
                            c[("cos", h * times.omega)] = cos_c
                        if sin_c:
                            c[("sin", h * times.omega)] = sin_c
                coeffs[(j, m)] = c
        funcs = sorted({b for c in coeffs.values() for b in c}, key=repr)
        self.basis = [(label, b) for label in labels for b in funcs]
        self.basis_coeffs = coeffs
        # what a tap reads back: the boxes' samples, each box's increments reading
        # K.INCREMENT_REACH samples before theirs (_kernels.bank_advance), the rows' delays
        reach = config.filt.order * (d + K.INCREMENT_REACH - 1) + max(self.offsets)
        self.n_switch = math.ceil(rise / dt) + reach + 2
        # the structure of the combinations (weights of a reference known set)
        full = self._term_combos({name: 1.0 for name in self.known_names})
        f_struct, f_taps, f_nsq, f_csq = self._tables(full, "full")
        basis = self._basis_combos(full)
        b_struct, b_taps, b_nsq, b_csq = self._tables(basis, "basis")
        self.f_tables = (f_struct, f_taps, f_nsq, f_csq)
        self.b_tables = (b_struct, b_taps, b_nsq, b_csq)
        max_off = max(self.offsets)
        self.depth = K.bank_depth(config.filt.order, d, max_off)
        # the alpha table of the rise, (n_switch, J, top + 1)
        t = np.arange(self.n_switch) * dt
        tab = np.zeros((self.n_switch, self.n_cols, top + 1))
        trig: dict = {}
        for j, alpha in enumerate(config.alphas):
            vals = alpha.evaluate(t, range(top + 1), trig)
            for m in range(top + 1):
                tab[:, j, m] = vals[m]
        self.alpha_tab = tab
        # minors (r1, r2, c1, c2) of the square rows, monomials (p, q)
        minors = [
            (r1, r2, c1, c2)
            for r1, r2 in itertools.combinations(range(self.n_square), 2)
            for c1, c2 in itertools.combinations(range(self.n_cols), 2)
        ]
        monos = [(p, q) for p in range(self.n_groups) for q in range(p, self.n_groups)]
        self.minors = np.array(minors, dtype=np.int64).reshape(-1, 4)
        self.monomials = monos
        self.monos = np.array(monos, dtype=np.int64)
        lin = [monos.index((0, p + 1)) - 1 for p in range(len(self.unknowns))]
        self.lin_index = np.array(lin, dtype=np.int64)

    def _term_combos(self, known: Mapping[str, float]) -> list[tuple]:
        """The combinations ``(p, r, j, k, offset, signal, w)`` of every row (eq. 22-23).

        ``Q[p, r, j] = sum w * (s^k h)(t - offset) * signal``: the reversed Leibniz rule
        of each term, its coefficient's group ``p`` (0: known) and scale in ``w``.
        """
        groups = ["__known__", *self.unknowns]
        index = {s: i for i, s in enumerate(self.signals)}
        combos = []
        for term in self.model.terms:
            if isinstance(term.coef, str) and term.coef not in known:
                p, scale = groups.index(term.coef), 1.0
            else:
                p = 0
                scale = known[term.coef] if isinstance(term.coef, str) else float(term.coef)
            for r, (e, tau) in enumerate(self.rows):
                off = self.offsets[self.config.row_delays.index(tau)]
                for j in range(self.n_cols):
                    for m in range(term.order + 1):
                        w = scale * (-1) ** m * math.comb(term.order, m)
                        k = e + term.order - m
                        combos.append((p, r, j, k, off, index[(term.label, j, m)], w))
        return combos

    def _basis_combos(self, combos: list[tuple]) -> list[tuple]:
        """The combinations of the basis signals equal to ``combos`` after the rise."""
        index = {sb: i for i, sb in enumerate(self.basis)}
        merged: dict[tuple, float] = {}
        for p, r, j, k, off, s, w in combos:
            label, jj, m = self.signals[s]
            for b, c in self.basis_coeffs[(jj, m)].items():
                key = (p, r, j, k, off, index[(label, b)])
                merged[key] = merged.get(key, 0.0) + w * c
        return [(*key, w) for key, w in merged.items()]

    def _tables(self, combos: list[tuple], which: str):
        """Kernel tables of combinations: square rows first, then the others.

        Returns:
            ``(q index, tap index)`` ``(K, 2)``, taps ``(T, 3)`` (``k, offset, channel``),
            the taps and the combinations the square rows need (counts).
        """
        n_rows = len(self.rows)
        order = sorted(range(len(combos)), key=lambda c: combos[c][1] >= self.n_square)
        taps: dict[tuple, int] = {}
        struct = []
        n_sq_taps = n_sq_comb = 0
        for c in order:
            p, r, j, k, off, s, _ = combos[c]
            key = (k, off, s)
            if key not in taps:
                taps[key] = len(taps)
            struct.append(((p * n_rows + r) * self.n_cols + j, taps[key]))
            if r < self.n_square:
                n_sq_comb = len(struct)
                n_sq_taps = len(taps)
        self._order[which] = order
        return (
            np.array(struct, dtype=np.int64).reshape(-1, 2),
            np.array(list(taps), dtype=np.int64).reshape(-1, 3),
            n_sq_taps,
            n_sq_comb,
        )

    def weights(self, known: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """The combinations' weights for these known values, full and basis (kernel order)."""
        full = self._term_combos(known)
        basis = self._basis_combos(full)
        f_order, b_order = self._order["full"], self._order["basis"]
        # the structure is fixed: the same keys in the same order for any known values
        fw = np.array([full[c][-1] for c in f_order])
        bw = np.array([basis[c][-1] for c in b_order])
        return fw, bw


# ----------------------------------------------------------------------- the estimator


class AnnihilationEstimator:
    """The switch-agnostic estimator of a class-(8) model on ``N`` independent streams.

    One set of state arrays, one compiled kernel (:mod:`._kernels`) for every way of
    feeding it: :meth:`update` (one sample of a single stream, as an env wrapper does),
    :meth:`update_streams` (one sample of each of ``N`` streams, as a vector env
    wrapper does; streams may skip samples and reset on their own), :meth:`run` (whole
    arrays of a single stream, continuing its samples). Each stream counts its own
    samples, ``t_n = n dt`` from its reset. Online, batch and vector give the same
    numbers by construction (tested to 1e-12), and the cost per sample does not depend
    on the number of samples so far.

    Args:
        model: The class-(8) model.
        config: Filters and modulating functions.
        dt: Sample period [s].
        known: Values of unknowns to hold fixed (every stream; :meth:`set_known` changes
            one stream's).
        report: Maps the estimated unknowns to the reported parameters (e.g. ``m_inv`` to
            ``("m", -1.0)``: ``m = m_inv ** -1``); identity by default.
        identifiable_rtol: Relative standard error below which the estimate counts as
            identifiable.
        positive: Every unknown is a positive physical constant (a rate, gravity,
            ``1 / m``): an estimate ``<= 0`` is not identifiable, whatever its error.
        switch_gate: Threshold (in noise standard deviations) of the
            :class:`~.gate.SwitchGate`, whose entrywise equations of the windows without
            a switch replace the minors' estimate once it has accepted half a support of
            windows; None: the minors alone.
        n_streams: ``N``, the number of independent streams.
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
        n_streams: int = 1,
        positive: bool = False,
    ) -> None:
        if not (0 < dt < math.inf):
            raise EstimatorInputError(f"dt must be finite and > 0 [s], actual value: {dt!r}")
        if isinstance(n_streams, bool) or not isinstance(n_streams, int | np.integer):
            raise ValueError(f"n_streams must be an integer >= 1, actual value: {n_streams!r}")
        if n_streams < 1:
            raise ValueError(f"n_streams must be an integer >= 1, actual value: {n_streams!r}")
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
        order = model.order
        if config.filt.order < order + max(config.extra):
            raise FilterDesignError(
                f"filter order N must be >= model order + extra derivative = "
                f"{order + max(config.extra)} for a causal realisation (eq. 24), "
                f"actual value: {config.filt.order}"
            )
        if len(config.alphas) < 2:
            raise ValueError(
                f"at least two modulating functions are needed, actual count: {len(config.alphas)}"
            )
        if 0 not in config.extra:
            raise ValueError(
                f"extra must contain 0 (the square pencil), actual value: {config.extra!r}"
            )
        for alpha in config.alphas:
            alpha.check_annihilates(order)
        self.report = dict(report or {})
        self.identifiable_rtol = float(identifiable_rtol)
        self.positive = bool(positive)
        self.min_samples = math.ceil(config.support / self.dt) + 1
        self.num = int(n_streams)
        self.design = _Design(model, config, self.dt, self.unknowns, tuple(known))
        self.n_switch = self.design.n_switch
        self.power = np.array(
            [float(self.report.get(name, (name, 1.0))[1]) for name in self.unknowns]
        )
        self.param_names = tuple(self.report.get(n, (n, 1.0))[0] for n in self.unknowns)
        self.switch_gate = None
        if switch_gate is not None:
            self.switch_gate = self._make_gate(float(switch_gate))
        self._alloc(known)
        self._known = [dict(known) for _ in range(self.num)]
        self.reset()

    # ------------------------------------------------------------------ building

    def _make_gate(self, threshold: float) -> SwitchGate:
        """The gate, its noise Gram measured on a fixed white-noise record."""
        design = self.design
        support = math.ceil(self.config.support / self.dt)
        start = design.n_switch + support  # windows wholly after the modulating rise
        n = start + NOISE_CALIBRATION * support
        noise = np.random.default_rng(0).standard_normal(n)
        probe = AnnihilationEstimator(self.model, self.config, self.dt, known=self.known or None)
        parts = []
        for y in (noise, np.zeros(n)):
            probe.reset()
            Q = probe.pencil(np.arange(n) * self.dt, y, np.zeros(n), all_rows=False)
            parts.append(Q.reshape(design.n_groups, -1, n)[..., start:])
        D = parts[0] - parts[1]  # the groups' noise part, (P + 1, R J, samples)
        gram = np.einsum("pen,qen->pq", D, D) / D.shape[-1]
        E = design.n_square * design.n_cols
        return SwitchGate(design.n_groups, E, support, gram, threshold=threshold)

    def _alloc(self, known: Mapping[str, float]) -> None:
        """The state, tables, outputs and scratch of ``N`` streams, in two arenas."""
        d, N = self.design, self.num
        stages = self.config.filt.order + 1
        m = len(d.monomials)
        mG = m * (m + 1) // 2  # G's upper triangle
        P = len(self.unknowns)
        gate = self.switch_gate
        width = d.n_groups * len(d.rows) * d.n_cols
        E = d.n_square * d.n_cols
        ng = d.n_groups
        S = gate.support if gate else 1
        lag = gate.lag if gate else 1
        f_struct, f_taps, f_nsq, f_csq = d.f_tables
        b_struct, b_taps, b_nsq, b_csq = d.b_tables
        blabel = [d.labels.index(label) for label, _ in d.basis]
        omegas = sorted({b[1] for _, b in d.basis if b[0] != "1"})
        # the basis' trigonometric factor: trig[2 f] cos, trig[2 f + 1] sin, trig[-1] 1
        btrig = [
            2 * len(omegas) if b[0] == "1" else 2 * omegas.index(b[1]) + (b[0] == "sin")
            for _, b in d.basis
        ]
        fw, bw = d.weights(known)
        g_par = np.zeros((N, len(d.labels), 2))
        for li, label in enumerate(d.labels):
            g_par[:, li] = self.model.g_params_of(label)
        zn = np.zeros(N, dtype=np.int64)
        scalars = {
            "d": d.d, "n_switch": d.n_switch, "min_samples": self.min_samples,
            "f_nsq": f_nsq, "b_nsq": b_nsq, "f_csq": f_csq, "b_csq": b_csq,
            "n_groups": ng, "n_rows": len(d.rows), "n_sq": d.n_square, "n_cols": d.n_cols,
            "gate_on": int(gate is not None), "gate_S": S, "gate_lag": lag,
            "gate_min": gate.min_accepted if gate else 1, "top1": d.top + 1,
            "blk_L": BLOCK_SUPPORTS * math.ceil(self.config.support / self.dt - 1e-9),
            "positive": int(self.positive),
        }  # fmt: skip
        ints = {
            "n": zn, "n_missing": zn, "g_nacc": zn, "g_last": zn, "g_ntail": zn,
            "g_nblock": zn, "g_nmed": zn, "ident": zn, "gated": zn,
            "g_code": [self.model.g_code_of(label) for label in d.labels],
            "f_label": [d.labels.index(sg[0]) for sg in d.signals],
            "f_j": [sg[1] for sg in d.signals], "f_m": [sg[2] for sg in d.signals],
            "b_label": blabel, "b_trig": btrig, "f_taps": f_taps, "b_taps": b_taps,
            "f_cq": f_struct[:, 0], "f_ct": f_struct[:, 1],
            "b_cq": b_struct[:, 0], "b_ct": b_struct[:, 1],
            "minors": d.minors, "monos": d.monos, "lin_index": d.lin_index,
            "scalars": [scalars[k] for k in K.INT_SCALARS],
            "in_active": np.ones(N, dtype=np.int64),
        }  # fmt: skip
        fscalars = {
            "half_dt": 0.5 * self.dt, "rtol": self.identifiable_rtol, "dt": self.dt,
            "c2": gate.threshold**2 if gate else 0.0,
        }  # fmt: skip
        n_taps = max(len(f_taps), len(b_taps), 1)
        floats = {
            "last_y": np.zeros(N), "last_u": np.zeros(N),
            "G": np.zeros((N, mG)),
            "f_w": np.tile(fw, (N, 1)), "b_w": np.tile(bw, (N, 1)),
            "g_acc": np.zeros((N, ng * (ng + 1) // 2)), "g_pend": np.zeros((N, lag, ng * E)),
            "g_tail": np.zeros((N, 4)), "g_block": np.zeros((N, S)),
            "g_med": np.zeros((N, K.NOISE_SUPPORTS)), "g_sigma": np.zeros(N),
            "g_theta": np.zeros((N, P)), "g_limit": np.zeros(N),
            "theta": np.zeros((N, P)), "se": np.zeros((N, P)), "value": np.zeros((N, P)),
            "rel": np.zeros((N, P)), "gamma": np.zeros(N), "zeta": np.zeros(N),
            "g_par": g_par, "alpha_tab": d.alpha_tab, "omega": omegas,
            "power": self.power,
            "noise_gram": gate.noise_gram if gate else np.zeros((ng, ng)),
            "fscalars": [fscalars[k] for k in K.FLOAT_SCALARS],
            "w_q": np.zeros(width), "w_gv": np.zeros(len(d.labels)),
            "w_xb": np.zeros(len(d.basis)), "w_xf": np.zeros(len(d.signals)),
            "w_tv": np.zeros(n_taps), "w_th": np.zeros(P), "w_ss": np.zeros(P),
            "w_v": np.zeros(m), "w_thp": np.zeros(P), "w_trig": np.zeros(2 * len(omegas) + 1),
            "w_med": np.zeros(K.NOISE_SUPPORTS), "w_solve": np.zeros(K.workspace_size(ng)),
            "out": np.zeros((N, 2 * P + 6)),
            "blk_G": np.zeros((N, mG)),
            "T_G": np.zeros((N, mG * (mG + 1) // 2 if P == 1 else 1)),  # the quartic's
            "blk_gate": np.zeros((N, ng * (ng + 1) // 2)),
            "T_gate": np.zeros((N, P * ng * (P * ng + 1) // 2)),
            "w_blk": np.zeros(ng * (ng + 1) // 2),
            "in_y": np.zeros(N), "in_u": np.zeros(N),
        }  # fmt: skip
        self._I, self._F, self._iv, self._fv = K.arenas(ints, floats)
        self._ctl = K.control(self._I)
        iv, fv = self._iv, self._fv
        self._n, self._n_missing = iv["n"], iv["n_missing"]
        self._fw, self._bw, self._g_par, self._G = fv["f_w"], fv["b_w"], fv["g_par"], fv["G"]
        self.theta, self.se, self.values, self.rel = fv["theta"], fv["se"], fv["value"], fv["rel"]
        self.gamma, self.zeta = fv["gamma"], fv["zeta"]
        self.ident, self.gated = iv["ident"], iv["gated"]
        self._q = fv["w_q"]
        self._out = fv["out"]  # each stream's estimate as one row (the kernel writes it)
        self._all = np.ones(N, dtype=np.bool_)
        # one sample of each stream: its inputs in the arenas (fewer arguments to unbox)
        self._in_y, self._in_u, self._in_active = fv["in_y"], fv["in_u"], iv["in_active"]
        self._masked = False  # whether in_active holds a mask (else every stream is on)
        order = stages - 1
        self._f_ring = np.zeros((N, *K.bank_shape(order, len(d.signals), d.depth)))
        self._b_ring = np.zeros((N, *K.bank_shape(order, len(d.basis), d.depth)))
        self._args = (self._I, self._F, self._f_ring, self._b_ring)
        self._no_rec = np.empty((0, 1))

    # ------------------------------------------------------------------ state

    @property
    def n_samples(self) -> int:
        """Samples processed since the last reset (stream 0)."""
        return int(self._n[0])

    @property
    def stream_samples(self) -> np.ndarray:
        """Samples processed by each stream since its reset, ``(N,)`` (a copy)."""
        return self._n.copy()

    def _mask(self, mask, what: str = "mask") -> np.ndarray:
        if mask is None:
            return self._all
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num,):
            raise ValueError(
                f"{what} must be a bool array of shape ({self.num},), actual dtype and "
                f"shape: {mask.dtype}, {mask.shape}"
            )
        return mask

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget every sample of the streams in ``mask`` (bool ``(N,)``; None: all)."""
        m = self._mask(mask)
        iv, fv = self._iv, self._fv
        for name in ("n", "n_missing", "g_nacc", "g_ntail", "g_nblock", "g_nmed", "ident",
                     "gated"):  # fmt: skip
            iv[name][m] = 0
        iv["g_last"][m] = K.FAR
        for name in ("last_u", "G", "g_acc", "g_pend", "g_tail", "g_block", "g_med",
                     "g_theta", "blk_G", "T_G", "blk_gate", "T_gate"):  # fmt: skip
            fv[name][m] = 0.0
        self._f_ring[m] = 0.0
        self._b_ring[m] = 0.0
        for name in ("last_y", "g_sigma", "g_limit", "theta", "value", "zeta", "gamma"):
            fv[name][m] = math.nan
        for name in ("se", "rel"):
            fv[name][m] = math.inf
        P = len(self.param_names)
        out = self._out
        out[m] = 0.0  # the blank estimate: no sample, nothing identifiable
        out[m, :P] = math.nan
        out[m, P : 2 * P] = math.inf
        out[m, 2 * P : 2 * P + 2] = math.nan

    def known_of(self, i: int) -> dict[str, float]:
        """Stream ``i``'s known constants: unknowns held fixed and parameters of ``g``."""
        i = self._index(i)
        out = dict(self._known[i])
        for li, label in enumerate(self.design.labels):
            for name, col in zip(self.model.g_param_names_of(label), (0, 1), strict=False):
                out[name] = float(self._g_par[i, li, col])
        return out

    def _index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < self.num:
            raise ValueError(f"stream index must be an integer in [0, {self.num}), actual: {i!r}")
        return int(i)

    def set_known(self, i: int, known: Mapping[str, float]) -> None:
        """Replace some known constants of stream ``i`` and reset it.

        Args:
            i: The stream.
            known: New values: of unknowns held fixed (the model's name, e.g. ``m_inv``,
                or the reported one, e.g. ``m``), or parameters of the model's ``g`` (the
                rocking block's ``alpha`` [rad] and ``g`` [m/s^2]). Names not given keep
                their values.

        Raises:
            ValueError: For a name that is neither, or a non-finite value.
        """
        i = self._index(i)
        coefs = dict(self._known[i])
        aliases = {new: (old, power) for old, (new, power) in self.report.items()}
        params: dict[tuple[int, int], float] = {}
        g_names = {}
        for li, label in enumerate(self.design.labels):
            for col, name in enumerate(self.model.g_param_names_of(label)):
                g_names.setdefault(name, []).append((li, col))
        for name, value in dict(known).items():
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"known {name!r} must be finite, actual value: {value!r}")
            if name in coefs:
                coefs[name] = value
            elif name in aliases and aliases[name][0] in coefs:
                old, power = aliases[name]
                if value == 0 and power < 0:
                    raise ValueError(f"known {name!r} must be nonzero, actual value: {value!r}")
                coefs[old] = 1.0 / value if power == -1 else value ** (1.0 / power)
            elif name in g_names:
                for key in g_names[name]:
                    params[key] = value
            else:
                allowed = sorted(
                    [*coefs, *(a for a, (o, _) in aliases.items() if o in coefs), *g_names]
                )
                raise ValueError(
                    f"{name!r} is not a known constant of this estimator; it has {allowed}"
                )
        if coefs != self._known[i]:
            self._fw[i], self._bw[i] = self.design.weights(coefs)
            self._known[i] = coefs
        for (li, col), value in params.items():
            self._g_par[i, li, col] = value
        mask = np.zeros(self.num, dtype=bool)
        mask[i] = True
        self.reset(mask)

    def accumulator(self, i: int = 0) -> np.ndarray:
        """A copy of stream ``i``'s accumulator ``G``, ``(M, M)``."""
        m = len(self.design.monomials)
        G = np.empty((m, m))
        iu, ju = np.triu_indices(m)
        G[iu, ju] = self._G[i]
        G[ju, iu] = self._G[i]
        return G

    @property
    def noise_std(self) -> np.ndarray:
        """The switch gate's noise std of ``y`` in force per stream, ``(N,)`` (NaN: none)."""
        return self._fv["g_sigma"].copy()

    # ------------------------------------------------------------------ input checks

    def _off_grid(self, t, expected):
        """Whether sample times miss the grid ``n dt`` (arrays or plain floats; NaN misses)."""
        on_grid = abs(t - expected) <= 1e-6 * self.dt + 1e-9 * abs(expected)
        return ~on_grid if isinstance(on_grid, np.ndarray) else not on_grid

    def _grid_error(self, index: int, t: float, expected: float) -> EstimatorInputError:
        return EstimatorInputError(
            f"samples must be uniform with dt = {self.dt!r} s from t = 0: sample "
            f"{index} has t = {float(t)!r}, expected {float(expected)!r}"
        )

    def _check(self, t, y, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.num != 1:
            raise ValueError(
                f"run() and update() feed a single stream; this estimator has {self.num}: "
                "use update_streams()"
            )
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
        if u is None:
            if self.model.uses_input:
                raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
            u = np.zeros_like(y)
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
        if not (len(t) == len(y) == len(u)):
            raise EstimatorInputError(
                f"t, y and u must have one length, actual lengths: {len(t)}, {len(y)}, {len(u)}"
            )
        n0 = int(self._n[0])
        expected = (n0 + np.arange(len(t))) * self.dt
        bad = self._off_grid(t, expected)
        if bad.any():
            i = int(np.argmax(bad))
            raise self._grid_error(n0 + i, t[i], expected[i])
        return expected, y, u

    # ------------------------------------------------------------------ results

    def _params_of(self, values: np.ndarray) -> dict[str, np.ndarray]:
        return {name: values[..., p] for p, name in enumerate(self.param_names)}

    def out_row(self, i: int = 0) -> list[float]:
        """Stream ``i``'s running estimate as one list of floats (the fast path's read).

        ``P`` reported values, their ``P`` relative standard errors, then ``gamma``,
        ``zeta``, identifiable (1/0), gated (1/0), samples processed, NaN samples held:
        the fields of :class:`Estimate`, read from the estimator's state in one call.
        """
        return self._out[i].tolist()

    def row_params(self, row: list[float]) -> tuple[dict[str, float], dict[str, float]]:
        """The ``params`` and ``rel_stderr`` dicts of an :meth:`out_row`."""
        names = self.param_names
        # dict literals where they can be (measured: dict(zip(..., strict=True)) twice
        # cost 1.9 us a sample, the literals 0.4 us, a comprehension in between)
        if len(names) == 1:
            return {names[0]: row[0]}, {names[0]: row[1]}
        if len(names) == 2:
            n0, n1 = names
            return {n0: row[0], n1: row[1]}, {n0: row[2], n1: row[3]}
        P = len(names)
        return (
            {name: row[p] for p, name in enumerate(names)},
            {name: row[P + p] for p, name in enumerate(names)},
        )

    def read_row(self, row: list[float]) -> tuple:
        """The fields of :class:`Estimate`, in its order, from an :meth:`out_row`."""
        k = 2 * len(self.param_names)
        params, rel = self.row_params(row)
        return (params, row[k + 2] != 0, rel, row[k], row[k + 1], int(row[k + 4]),
                int(row[k + 5]), row[k + 3] != 0)  # fmt: skip

    def estimate(self, i: int = 0) -> Estimate:
        """Stream ``i``'s running estimate."""
        return Estimate(*self.read_row(self.out_row(i)))

    def estimates(self) -> BatchEstimate:
        """Every stream's running estimate (copies)."""
        return BatchEstimate(
            {k: v.copy() for k, v in self._params_of(self.values).items()},
            {k: v.copy() for k, v in self._params_of(self.rel).items()},
            self.ident.astype(bool),
            self.gamma.copy(),
            self.zeta.copy(),
            self._n.copy(),
            self._n_missing.copy(),
            self.gated.astype(bool),
        )

    # ------------------------------------------------------------------ API

    def update(self, t: float, y: float, u: float | None = None) -> Estimate:
        """One sample of the single stream at ``t = n dt`` [s]; its running estimate."""
        if u is None and self.model.uses_input:
            raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
        if self.num != 1:
            raise ValueError(
                f"update() feeds a single stream; this estimator has {self.num}: "
                "use update_streams()"
            )
        self.check_time(t)
        self.step(y, 0.0 if u is None else u)
        return self.estimate(0)

    def check_time(self, t: float) -> None:
        """Raise :class:`EstimatorInputError` unless ``t`` is the next sample's ``n dt``."""
        n = self._n.item(0)
        expected = n * self.dt
        if self._off_grid(t, expected):
            raise self._grid_error(n, t, expected)

    def step(self, y: float, u: float = 0.0) -> None:
        """:meth:`update` without the time check and the result object (the fast path).

        One stream only (``n_streams = 1``, as :meth:`update` checks). The running
        estimate is then in the arrays :attr:`values` (reported parameters), :attr:`rel`,
        :attr:`ident`, :attr:`gamma`, :attr:`zeta` (row 0).
        """
        if self._masked:
            self._unmask()
        self._in_y[0] = y
        self._in_u[0] = u
        K.process(*self._args, self._no_rec)

    def update_streams(
        self, y: np.ndarray, u: np.ndarray | None = None, active: np.ndarray | None = None
    ) -> BatchEstimate:
        """One sample of every stream (of the ``active`` ones), each at its own ``t = n dt``.

        Args:
            y: Measured outputs, shape ``(N,)`` (NaN: held at the previous value).
            u: Inputs, shape ``(N,)`` (required when the model reads it).
            active: Bool mask ``(N,)`` of the streams that take this sample (None: all).
                The others take none: their state and estimate stay as they were.

        Returns:
            Every stream's running estimate (copies).

        Raises:
            EstimatorInputError: For ``y`` or ``u`` of the wrong shape, or no ``u`` for a
                model that reads it.
            ValueError: If ``active`` is not a bool array of shape ``(N,)``.
        """
        self.advance(y, u, active)
        return self.estimates()

    def advance(
        self, y: np.ndarray, u: np.ndarray | None = None, active: np.ndarray | None = None
    ) -> None:
        """:meth:`update_streams` without the result copies (read the output arrays)."""
        active = self._mask(active, "active")
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (self.num,):
            raise EstimatorInputError(f"y must have shape ({self.num},), actual shape: {y.shape}")
        if u is None:
            if self.model.uses_input:
                raise EstimatorInputError(f"model {self.model.name!r} needs the input u")
            u = 0.0
        else:
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (self.num,):
                raise EstimatorInputError(
                    f"u must have shape ({self.num},), actual shape: {u.shape}"
                )
        self._in_y[:] = y
        self._in_u[:] = u
        if active is not self._all:
            self._in_active[:] = active
            self._masked = True
        elif self._masked:
            self._unmask()
        K.process(*self._args, self._no_rec)

    def _unmask(self) -> None:
        """Every stream takes the next sample again (after an ``active`` mask)."""
        self._in_active[:] = 1
        self._masked = False

    def run(
        self,
        t: np.ndarray,
        y: np.ndarray,
        u: np.ndarray | None = None,
        every: int = 1,
        diagnostics: bool = True,
    ) -> RunResult:
        """Process whole arrays of the single stream (continuing any earlier samples).

        Args:
            t: Sample times [s], shape ``(n,)``, uniform with period ``dt``.
            y: Measured output, shape ``(n,)`` (NaN: held at the previous value).
            u: Input, shape ``(n,)`` (required when the model reads it).
            every: Compute the running estimate at the samples whose index is a multiple
                of ``every`` (1: each sample); the others hold the previous value. The
                final estimate is always exact.
            diagnostics: Also compute the pointwise eigenvalues, ``gamma`` and ``zeta``
                at every sample (NaN otherwise).

        Returns:
            The :class:`RunResult`.
        """
        if isinstance(every, bool) or not isinstance(every, int | np.integer) or every < 1:
            raise ValueError(f"every must be an integer >= 1, actual value: {every!r}")
        t, y, u = self._check(t, y, u)
        n = len(t)
        if n == 0:
            raise EstimatorInputError("no samples given")
        P = len(self.unknowns)
        rows = self._run_rows(y, u, int(every), bool(diagnostics))
        theta = rows[:, :P]
        gamma = np.ascontiguousarray(rows[:, P])
        zeta = np.ascontiguousarray(rows[:, P + 1])
        point = None
        if P == 1:
            point = np.full(n, np.nan)
            if diagnostics:
                d = self.design
                Q = rows[:, P + 2 :].T.reshape(d.n_groups, len(d.rows), d.n_cols, n)
                point = pointwise_eigenvalues(Q, d.n_square)
        values = self._reported(theta)
        return RunResult(t, self._params_of(values), point, gamma, zeta, self.estimate(0))

    def _run_rows(self, y: np.ndarray, u: np.ndarray, every: int, diag: bool) -> np.ndarray:
        """The samples of stream 0 through the kernel (:func:`~._kernels.process`).

        Per sample ``theta``, ``gamma``, ``zeta`` and (``diag``) the pencil, a row each.
        """
        P = len(self.unknowns)
        rec = np.full((len(y), 2 + P + 2 + (len(self._q) if diag else 0)), np.nan)
        rec[:, 0] = y
        rec[:, 1] = u
        self._ctl[:] = 1, every, int(diag)
        try:
            K.process(*self._args, rec)
        finally:
            self._ctl[:] = 0, 1, 0  # back to one sample of each stream
        return rec[:, 2:]

    def _reported(self, theta: np.ndarray) -> np.ndarray:
        out = theta.copy()
        for p, power in enumerate(self.power):
            if power != 1.0:
                with np.errstate(divide="ignore", invalid="ignore"):
                    out[:, p] = np.where(theta[:, p] == 0, np.inf, theta[:, p] ** power)
        return out

    def pencil(
        self, t: np.ndarray, y: np.ndarray, u: np.ndarray | None = None, all_rows: bool = True
    ) -> np.ndarray:
        """The pencil ``Q`` at every sample, ``(P + 1, R, J, n)`` (continuing the stream).

        ``all_rows=False``: the square pencil's rows only, ``(P + 1, R_sq, J, n)``.
        """
        t, y, u = self._check(t, y, u)
        n = len(t)
        P = len(self.unknowns)
        every = n + int(self._n[0]) + 1  # no estimate but the last
        q = self._run_rows(y, u, every, True)[:, P + 2 :]
        d = self.design
        Q = q.T.reshape(d.n_groups, len(d.rows), d.n_cols, n)
        return Q if all_rows else Q[:, : d.n_square]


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
