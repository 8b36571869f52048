r"""The switch gate: the pencil's entrywise equations in the windows without a switch.

By eq. (14) the pencil ``P(theta, t) = Q_0(t) + sum_p theta_p Q_p(t)`` is a sum of one
rank-one term ``b_k h_r(t - t_k) alpha_j(t_k)`` per switch in the window: where the
window holds none, *every entry* vanishes at the true ``theta``,

.. math::

    Q_0(t) + \sum_p \theta_p Q_p(t) = 0 \quad \text{(entrywise, no switch in the window)},

``R J`` equations linear in ``theta``, where the ``2 x 2`` minors of eq. (28) are
quadratic in the error of ``theta`` and their squares quartic: a window without a
switch informs the minors' least squares only to fourth order. Where the unknowns'
matrices ``Q_p`` are data-free (the ball's ``g``: the filtered modulating functions),
these equations have no error in the variables either. The gate finds the windows
without a switch from the data and accumulates their normal equations:

1. every support (``S`` samples, at multiples of ``S``) the gate refreshes ``sigma``,
   the noise std of ``y``: the median, over the last :data:`NOISE_SUPPORTS` supports,
   of each support's median absolute 4th difference, over ``sqrt(70)`` times the
   Gaussian 0.6745 (as :func:`~.switching.estimate_noise_std`; a switch spoils only the
   few differences around it), and the ``theta`` that its test reads: the minors'
   running estimate (not the gate's own, so that the batch path vectorises);
2. the window at sample ``i`` is *flagged* when ``gamma^2 = ||P(theta, t_i)||_F^2``
   (the square rows, eq. 25) exceeds ``(c sigma)^2 theta~^T N theta~``, ``N`` the
   expected Gram matrix of the groups' noise part per unit noise variance (measured once
   at construction on a fixed white-noise record, :data:`~.annihilation.NOISE_CALIBRATION`
   supports; a term nonlinear in ``y``, the block's ``f``, saturates there, but the
   second-derivative filter of ``y`` dominates: 0.017 against < 1e-6 for the block) and
   ``c`` the threshold (3 by default);
3. a switch's term spans the windows ``(t_k, t_k + S dt)`` and is small at both ends,
   so a window counts as switch-free only when no window within ``spread S`` samples of
   it (0.3 by default) is flagged: it is decided ``spread S`` samples later, so the
   running estimate lags the data by that much.

The accepted windows' Gram matrices of ``(Q_0, Q_1, ...)`` are summed in ``A`` and the
estimate is the linear least squares ``A_{pq} theta_q = -A_{p0}`` (``p, q >= 1``), used
once :data:`MIN_ACCEPTED` supports of windows are accepted (half a support: a whole one
left the 3 s block record at the minors' 3.2 %, half gives 2.4 %, the ball and the
thermostat the same). All of it is O(1) a sample
(two medians each support, of ``S`` and of :data:`NOISE_SUPPORTS` values). Noise-free
data gives ``sigma`` at the rounding level: every window is flagged and the minors'
estimate stays. Measured at the seed's noise over 20 seeds
(``benchmarks/bench_estimators.py``), median error of the ball 2.7 % against 12.6 % for
the minors alone (the known impact times, an oracle, give 1.4 %), thermostat 1.8 %
against 2.4 %.
"""

from __future__ import annotations

import collections
import math

import numpy as np

NOISE_SUPPORTS = 16  # supports of samples behind the noise estimate
MIN_ACCEPTED = 0.5  # supports of accepted windows before the gate's estimate is used
MAD = 0.6744897501960817 * math.sqrt(70.0)  # median |4th difference| / sigma, Gaussian
FAR = -(1 << 62)  # the index of "no flagged window yet"


def _median(values: list[float]) -> float:
    """The median of a non-empty list (numpy's: the mean of the middle two when even)."""
    v = sorted(values)
    h = len(v) // 2
    return v[h] if len(v) % 2 else (v[h - 1] + v[h]) / 2.0


class SwitchGate:
    """Online and batch accumulation of the entrywise equations of switch-free windows.

    :meth:`step` (one sample, plain floats) and :meth:`process` (a chunk, numpy) share
    the state and give the same numbers. At each refresh (sample ``k S``, :meth:`due`)
    the caller passes the minors' running estimate after the previous sample.

    Args:
        n_groups: ``P + 1`` (the known group ``Q_0`` and one per unknown).
        n_entries: Entries of the square pencil, ``R J``.
        support: The filter support in samples.
        noise_gram: ``(P + 1, P + 1)`` expected Gram matrix of the groups' noise part
            per unit noise variance of ``y`` (summed over the entries).
        threshold: ``c`` of the flag test, in noise standard deviations.
        spread: Flag dilation as a fraction of the support.
    """

    def __init__(
        self,
        n_groups: int,
        n_entries: int,
        support: int,
        noise_gram: np.ndarray,
        threshold: float = 3.0,
        spread: float = 0.3,
    ) -> None:
        if not (0 < threshold < math.inf):
            raise ValueError(f"threshold must be finite and > 0, actual value: {threshold!r}")
        if not (0 <= spread <= 1):
            raise ValueError(f"spread must be in [0, 1], actual value: {spread!r}")
        self.n_groups = n_groups
        self.n_entries = n_entries
        self.support = max(int(support), 1)
        self.noise_gram = np.array(noise_gram, dtype=np.float64)
        self._noise_gram = self.noise_gram.tolist()
        self.threshold = float(threshold)
        self.spread = float(spread)
        self.lag = max(1, round(spread * self.support))  # samples from flag to decision
        self._lag2 = 2 * self.lag
        self._width = n_groups * n_entries
        self.min_accepted = max(1, round(MIN_ACCEPTED * self.support))
        self.pairs = [(p, q) for p in range(n_groups) for q in range(p, n_groups)]
        self._gamma2, self._add_gram = self._compile()
        self.reset()

    def _compile(self):
        """Straight-line ``gamma^2`` and Gram update of one sample (the batch's order)."""
        E, m = self.n_entries, self.n_groups
        names = ", ".join(f"t{p}" for p in range(1, m))
        lines = [f"def gamma2(q, {names}):"]
        for e in range(E):
            terms = "".join(f" + t{p} * q[{p * E + e}]" for p in range(1, m))
            lines.append(f"    v{e} = q[{e}]{terms}")
        lines.append("    return " + " + ".join(f"v{e} * v{e}" for e in range(E)))
        lines.append("def add_gram(q, acc):")
        for k, (p, r) in enumerate(self.pairs):
            terms = " + ".join(f"q[{p * E + e}] * q[{r * E + e}]" for e in range(E))
            lines.append(f"    acc[{k}] += {terms}")
        ns: dict = {}
        exec(compile("\n".join(lines), "<switch gate>", "exec"), ns)
        return ns["gamma2"], ns["add_gram"]

    def reset(self) -> None:
        """Forget every sample."""
        self.n = 0
        self.acc = [0.0] * len(self.pairs)  # accepted windows' Gram, upper triangle
        self.n_accepted = 0
        self.last_flag = FAR  # index of the latest flagged window
        self.pending: collections.deque = collections.deque()  # entries of undecided windows
        self.tail: list[float] = []  # last 4 held samples
        self.block: list[float] = []  # |4th differences| of the current support
        self.medians: collections.deque = collections.deque(maxlen=NOISE_SUPPORTS)
        self.last_y = math.nan
        self.sigma = math.nan  # the noise std of y in force [units of y]
        self.theta = [0.0] * (self.n_groups - 1)  # the theta that the flag test reads
        self.limit = math.nan  # flag when gamma^2 > limit (NaN: every window flagged)

    # ------------------------------------------------------------------ state

    @property
    def ready(self) -> bool:
        """Whether enough windows are accepted for the gate's estimate to be used."""
        return self.n_accepted >= self.min_accepted

    def due(self) -> bool:
        """Whether the next sample refreshes the noise std and the tested ``theta``."""
        return self.n % self.support == 0

    def matrices(self, acc: np.ndarray) -> np.ndarray:
        """Full Gram matrices ``(k, P + 1, P + 1)`` from upper triangles ``(k, pairs)``."""
        m = self.n_groups
        A = np.empty((len(acc), m, m))
        for i, (p, q) in enumerate(self.pairs):
            A[:, p, q] = A[:, q, p] = acc[:, i]
        return A

    def solve_stack(self, acc: np.ndarray) -> np.ndarray:
        """``theta`` ``(k, P)`` of a stack of accepted Grams ``(k, pairs)`` (NaN: singular)."""
        acc = np.asarray(acc, dtype=np.float64)
        if self.n_groups == 2:  # one unknown: the scalar formula of solve()
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(acc[:, 2] > 0, -acc[:, 1] / acc[:, 2], np.nan)[:, None]
        A = self.matrices(acc)
        theta = np.full((len(A), self.n_groups - 1), np.nan)
        ok = np.abs(np.linalg.det(A[:, 1:, 1:])) > 0
        if ok.any():
            theta[ok] = np.linalg.solve(A[ok, 1:, 1:], -A[ok, 1:, :1])[..., 0]
        return theta

    def solve(self) -> tuple[list[float], list[float]]:
        """The least squares of the accepted windows: ``theta`` and standard errors."""
        n_eq = max(self.n_accepted * self.n_entries - (self.n_groups - 1), 1)
        if self.n_groups == 2:  # one unknown, in plain floats (the per-sample path)
            a00, a01, a11 = self.acc
            if not a11 > 0:
                return [math.nan], [math.inf]
            theta = -a01 / a11
            rss = max(a00 + theta * (2.0 * a01 + theta * a11), 0.0)
            return [theta], [math.sqrt(rss / n_eq / a11)]
        A = self.matrices(np.array([self.acc]))[0]
        theta = self.solve_stack(np.array([self.acc]))[0]
        if not np.isfinite(theta).all():
            return theta.tolist(), [math.inf] * len(theta)
        t = np.r_[1.0, theta]
        rss = max(float(t @ A @ t), 0.0)
        se = np.sqrt(np.maximum(np.diag(np.linalg.inv(A[1:, 1:])) * rss / n_eq, 0.0))
        return theta.tolist(), se.tolist()

    def _quad(self, t: list) -> float:
        """``t~^T N t~`` in a fixed order (the batch's), ``t~ = (1, theta)``."""
        t = [1.0, *t]
        N = self._noise_gram
        quad = 0.0
        for p in range(self.n_groups):
            for r in range(self.n_groups):
                quad += t[p] * N[p][r] * t[r]
        return quad

    def _refresh(self, fallback: list[float]) -> None:
        """The noise std of the last supports' medians and the tested ``theta``."""
        sigma = _median(list(self.medians)) / MAD if self.medians else math.nan
        self.sigma = sigma
        self.theta = [v if math.isfinite(v) else 0.0 for v in fallback]
        self.limit = (self.threshold * sigma) ** 2 * self._quad(self.theta)

    def _close_block(self) -> None:
        """At the end of a support: its median |4th difference| joins the noise record."""
        if self.block:
            self.medians.append(_median(self.block))
        self.block = []

    # ------------------------------------------------------------------ per sample

    def step(self, q: list[float], y: float, fallback: list[float] | None = None) -> None:
        """Advance by one sample.

        Args:
            q: The square pencil's entries at this sample, flat, index ``p R J + e``.
            y: The sample (NaN: the previous one).
            fallback: The minors' ``theta`` after the previous sample; read (required)
                when :meth:`due`.
        """
        i = self.n
        if i % self.support == 0:  # due()
            self._close_block()
            self._refresh(fallback)
        if not self._gamma2(q, *self.theta) <= self.limit:
            self.last_flag = i
        pending = self.pending
        pending.append(q[: self._width])
        if i >= self.lag:  # the window i - lag is decided now
            old = pending.popleft()
            if self.last_flag < i - self._lag2:
                self._add_gram(old, self.acc)
                self.n_accepted += 1
        if not math.isfinite(y):
            y = 0.0 if math.isnan(self.last_y) else self.last_y
        self.last_y = y
        tail = self.tail
        if len(tail) == 4:
            self.block.append(abs(y - 4.0 * tail[3] + 6.0 * tail[2] - 4.0 * tail[1] + tail[0]))
            del tail[0]
        tail.append(y)
        self.n += 1

    # ------------------------------------------------------------------ batch

    def process(self, Q: np.ndarray, y: np.ndarray, fallback) -> tuple[np.ndarray, np.ndarray]:
        """Advance over a chunk (the per-sample arithmetic, vectorised).

        Args:
            Q: The square pencil's entries, shape ``(P + 1, R J, n)``.
            y: The samples, shape ``(n,)`` (NaN: the previous one).
            fallback: ``fallback(ks)`` gives the minors' ``theta``, shape
                ``(len(ks), P)``, after the chunk's samples ``ks - 1`` (``-1``: the last
                sample before the chunk); ``ks`` are the refreshes in the chunk.

        Returns:
            The running accepted Gram (upper triangles, ``(n, pairs)``) and the running
            accepted count ``(n,)``, after each sample.
        """
        n = Q.shape[-1]
        lag, n_p = self.lag, self.n_groups - 1
        idx = self.n + np.arange(n)
        held = self._held(np.asarray(y, dtype=np.float64))
        ext = np.r_[self.tail, held]
        d4 = np.abs(ext[4:] - 4.0 * ext[3:-1] + 6.0 * ext[2:-2] - 4.0 * ext[1:-3] + ext[:-4])
        off = n - len(d4)  # the chunk's first samples without a 4th difference

        def seg(a: int, b: int) -> np.ndarray:  # the 4th differences of samples [a, b)
            return d4[max(a - off, 0) : max(b - off, 0)]

        # refreshes at multiples of S: close the support's block, then the noise std and
        # the tested theta (the per-sample path's arithmetic, vectorised)
        S = self.support
        ks = np.flatnonzero(idx % S == 0)
        nk = len(ks)
        fb = np.asarray(fallback(ks), dtype=np.float64).reshape(nk, n_p)
        limit_of = np.array([self.limit])  # the values in force: before, then per refresh
        theta_of = np.array([self.theta], dtype=np.float64)
        if nk:
            meds = np.full(nk, np.nan)  # the median closed at each refresh (NaN: none)
            block = self.block + seg(0, int(ks[0])).tolist()
            if block:
                meds[0] = _median(block)
            b0 = 1  # the refreshes from b0 on close whole supports of 4th differences
            if nk > 1 and len(seg(int(ks[0]), int(ks[1]))) < S:  # the record's first
                part = seg(int(ks[0]), int(ks[1])).tolist()
                meds[1] = _median(part) if part else np.nan
                b0 = 2
            if nk > b0:
                lo = int(ks[b0 - 1])
                meds[b0:] = np.median(seg(lo, lo + S * (nk - b0)).reshape(-1, S), axis=1)
            closed = ~np.isnan(meds)
            series = np.r_[np.array(self.medians, dtype=np.float64), meds[closed]]
            ends = len(self.medians) + np.cumsum(closed)  # medians known at each refresh
            sigma = np.full(nk, np.nan)
            for b in range(nk):
                if 0 < ends[b] < NOISE_SUPPORTS:
                    sigma[b] = _median(series[: ends[b]].tolist()) / MAD
            big = ends >= NOISE_SUPPORTS
            if big.any():
                win = np.lib.stride_tricks.sliding_window_view(series, NOISE_SUPPORTS)
                sigma[big] = np.median(win[ends[big] - NOISE_SUPPORTS], axis=1) / MAD
            th = np.where(np.isfinite(fb), fb, 0.0)
            t = np.concatenate([np.ones((nk, 1)), th], axis=1)
            quad = np.zeros(nk)
            N = self._noise_gram
            for p in range(self.n_groups):
                for r in range(self.n_groups):
                    quad += t[:, p] * N[p][r] * t[:, r]
            lim = (self.threshold * sigma) ** 2 * quad
            self.sigma = float(sigma[-1])
            limit_of = np.r_[limit_of, lim]
            theta_of = np.concatenate([theta_of, th])
            # the state after the chunk
            self.medians.extend(meds[closed].tolist())
            self.theta, self.limit = th[-1].tolist(), float(lim[-1])
            self.block = seg(int(ks[-1]), n).tolist()
        else:
            self.block = self.block + seg(0, n).tolist()
        runs = np.diff(np.r_[0, ks, n])  # samples under each value
        limit = np.repeat(limit_of, runs)
        theta = np.repeat(theta_of, runs, axis=0)
        # flags, the latest flag at each sample, the decisions
        P = Q[0].copy()
        for p in range(n_p):
            P += theta[:, p] * Q[p + 1]
        gamma2 = np.einsum("en,en->n", P, P)
        flag_at = np.where(~(gamma2 <= limit), idx, FAR)
        last = np.maximum.accumulate(np.r_[self.last_flag, flag_at])[1:]
        first = self.n - len(self.pending)  # the oldest undecided window
        E, m = self.n_entries, self.n_groups
        pend = np.array(self.pending, dtype=np.float64).reshape(-1, m, E)
        # every window's Gram of the groups: the pending ones', then the chunk's
        grams = np.empty((len(self.pairs), len(pend) + n))
        for c, (p, r) in enumerate(self.pairs):
            grams[c, : len(pend)] = np.einsum("ke,ke->k", pend[:, p], pend[:, r])
            grams[c, len(pend) :] = np.einsum("en,en->n", Q[p], Q[r])
        j = idx - lag  # the windows decided at these samples
        decided = j >= 0
        take = decided & (last < j - lag)
        inc = np.zeros((len(self.pairs), n + 1))
        inc[:, 0] = self.acc
        k0 = int(np.argmax(decided)) if decided.any() else n  # the first decided sample
        pos = int(j[k0]) - first if k0 < n else 0
        inc[:, k0 + 1 :] = np.where(take[k0:], grams[:, pos : pos + n - k0], 0.0)
        running = np.cumsum(inc, axis=1)
        count = self.n_accepted + np.cumsum(take)
        # the state after the chunk: the sums, the undecided windows' entries
        self.acc = running[:, -1].tolist()
        if n:
            self.n_accepted = int(count[-1])
            self.last_flag = int(last[-1])
        undecided = min(lag, self.n + n)
        newest = Q.reshape(m * E, n)[:, n - min(undecided, n) :].T
        rest = np.concatenate([pend.reshape(-1, m * E), newest])
        rest = rest[len(rest) - undecided :]
        self.pending = collections.deque(rest.tolist())
        self.tail = ext[-4:].tolist()
        if n:
            self.last_y = float(held[-1])
        self.n += n
        return running[:, 1:].T, count

    def _held(self, y: np.ndarray) -> np.ndarray:
        """``y`` with each NaN replaced by the previous good sample (0 before the first)."""
        bad = ~np.isfinite(y)
        if not bad.any():
            return y
        idx = np.where(~bad, np.arange(len(y)), -1)
        np.maximum.accumulate(idx, out=idx)
        prev = 0.0 if math.isnan(self.last_y) else self.last_y
        return np.where(idx >= 0, y[np.maximum(idx, 0)], prev)
