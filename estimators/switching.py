r"""Switch detection from the filtered residual, with a threshold set by the data's own noise.

With the coefficients known (the stage-1 estimate), the class-(8) model filtered by a
B-spline kernel ``h`` **without** modulating function (``alpha = 1``) leaves the residual

.. math::

    r(t) = \sum_\ell c_\ell \, (s^{n_\ell} h) * g_\ell(u, y) = \sum_k b_k \, h(t - t_k),

zero on windows without a switch and a copy of the kernel, scaled by the impulse weight,
wherever a switch lies in the window (eq. 14 with ``alpha = 1``). A matched filter,
``m(tau) = sum_i r_i h(t_i - tau)``, peaks at each switch (the kernel's autocorrelation
is symmetric); its noise std follows from the noise std of ``y`` and the composite
kernel (the residual's linear response to one sample of ``y``, correlated with ``h``).
A switch is declared where ``|m| / std(m)`` exceeds the threshold and is the largest
within half a support (the kernel's autocorrelation has no side lobes, so two switches
half a support apart are still told apart); the instant is timed to sub-sample
precision by a parabola through the three samples around the peak. Windows reaching
before the first sample are left out, and near the ends the matched filter uses the
part of ``h`` inside the record, so switches close to either end are still seen.
:class:`OnlineSwitchDetector` gives the same instants on a stream, each as soon as its
window has passed.

Because ``alpha = 1`` has no zeros, there is no blind spot: the seed's ``zeta(t) =
alpha_1(t_k) / alpha_2(t_k)`` is undefined wherever ``alpha(t_k) = 0``; this detector
does not use ``zeta``.

The noise std of ``y`` is estimated from the data alone: the median absolute fourth
difference (the smooth signal's fourth differences are negligible at these rates, and
the few windows holding a switch do not move a median), ``sigma = MAD / 0.6745 /
sqrt(70)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from .filters import BSplineFilter, bspline_bank
from .model import ModelDescription

DEFAULT_THRESHOLD = 4.5  # |m| / std(m) at a switch (7e-6 two-sided Gaussian tail)


def estimate_noise_std(y: np.ndarray) -> float:
    """Noise std of a sampled smooth signal from its median absolute 4th difference."""
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(y) < 10:
        raise ValueError(f"need at least 10 samples to estimate the noise, got {len(y)}")
    d4 = np.diff(y, 4)
    return float(np.median(np.abs(d4 - np.median(d4))) / 0.6744897501960817 / math.sqrt(70.0))


@dataclasses.dataclass
class Detection:
    """Detected switches.

    Attributes:
        times: Instants [s], increasing, to sub-sample precision.
        weights: Estimated impulse weights ``b_k`` (units of the model's top derivative).
        scores: ``|m| / std(m)`` at each detection.
        threshold: The threshold used.
        noise_std: The noise std of ``y`` used.
        score: ``m / std(m)`` at every sample (for plots).
    """

    times: np.ndarray
    weights: np.ndarray
    scores: np.ndarray
    threshold: float
    noise_std: float
    score: np.ndarray


def residual(
    model: ModelDescription,
    coefs: Mapping[str, float],
    y: np.ndarray,
    u: np.ndarray,
    dt: float,
    filt: BSplineFilter,
) -> np.ndarray:
    """The filtered residual ``sum_l c_l (s^{n_l} h) * g_l(u, y)`` at every sample."""
    out = np.zeros(len(y))
    for label in model.labels:
        g = model.g_of(label)(u, y)
        orders = sorted({t.order for t in model.terms if t.label == label})
        bank = bspline_bank(g, dt, filt, orders)
        for term in model.terms:
            if term.label == label:
                c = coefs[term.coef] if isinstance(term.coef, str) else term.coef
                out += c * bank[term.order]
    return out


def detect_switches(
    model: ModelDescription,
    coefs: Mapping[str, float],
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None,
    filt: BSplineFilter,
    *,
    noise_std: float | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> Detection:
    """Detect and time the switches of a record (batch).

    Args:
        model: The class-(8) model.
        coefs: Values of its unknowns (e.g. the stage-1 estimate).
        t: Sample times [s], uniform.
        y: Measured output.
        u: Input samples or None.
        filt: The kernel (support shorter than the dwell time).
        noise_std: Noise std of ``y``; default: estimated from ``y``.
        threshold: Detection threshold on ``|m| / std(m)``.

    Returns:
        The detections.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    u = np.zeros_like(y) if u is None else np.asarray(u, dtype=np.float64).reshape(-1)
    n = len(y)
    dt = (t[-1] - t[0]) / (n - 1)
    sigma = estimate_noise_std(y) if noise_std is None else float(noise_std)
    det = OnlineSwitchDetector(model, coefs, dt, filt, sigma, threshold=threshold, y_scale=y)
    if n < 2 * det.L + 3:
        raise ValueError(
            f"the record ({n} samples) must be longer than two filter supports ({2 * det.L})"
        )
    r = residual(model, coefs, y, u, dt, filt)
    z, b = det.scores(r, 0, 0, n - 1, n)
    times, weights, scores = _peaks(z, b, det.w, threshold, dt, 0, n - 1)
    return Detection(times + t[0], weights, scores, float(threshold), det.sigma, z)


class OnlineSwitchDetector:
    """The detector of :func:`detect_switches` on a stream of samples.

    An instant is reported as soon as its window has passed: once the samples up to
    ``t_k + 1.5 S`` (one support ``S`` for the matched filter, half a support for the
    comparison with the neighbouring scores) are in, positions being decided in blocks
    of half a support (so at most ``2 S`` after the instant). The scores are those of the batch
    detector (the residual is recomputed over a buffer that starts one support before
    the first undecided position, which the FIR kernels make exact); :meth:`finish`
    decides the positions near the end of the record as the batch detector does.

    Args:
        model: The class-(8) model.
        coefs: Values of its unknowns.
        dt: Sample period [s].
        filt: The kernel.
        noise_std: Noise std of ``y`` (> 0; a floor of 1e-9 of ``y_scale`` applies).
        threshold: Detection threshold on ``|m| / std(m)``.
        y_scale: Signal scale for the noise floor (a number or samples; default 1).
    """

    def __init__(
        self, model, coefs, dt, filt, noise_std, *, threshold=DEFAULT_THRESHOLD, y_scale=1.0
    ):
        self.model, self.coefs, self.dt, self.filt = model, dict(coefs), float(dt), filt
        self.threshold = float(threshold)
        scale = float(np.max(np.abs(np.asarray(y_scale, dtype=np.float64))))
        # Noise-free records: a floor keeps the scores finite (rounding stays far below).
        self.sigma = max(float(noise_std), 1e-9 * scale)
        L = self.L = round(filt.support / dt)
        self.w = max(1, L // 2)
        # The residual's linear response to one sample of y (g linearised near y = 0).
        zero = np.full(2 * L + 2, 1e-3)  # off 0, where the block's sgn(theta) jumps
        probe = zero.copy()
        probe[1] += 1e-6
        K = (
            residual(model, coefs, probe, zero, dt, filt)
            - residual(model, coefs, zero, zero, dt, filt)
        )[1 : L + 2] / 1e-6
        self.H = filt.kernel(np.arange(L + 1) * dt, 0)
        C = np.correlate(np.concatenate([np.zeros(L), K, np.zeros(L)]), self.H, "valid")
        self.c_norm = float(np.sqrt(np.dot(C, C)))
        self.h2 = np.concatenate([[0.0], np.cumsum(self.H**2)])  # partial template energies
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.y: list[float] = []
        self.u: list[float] = []
        self.next_j = 0

    def scores(self, r, b, j_lo, j_hi, n):
        """``z_j`` and the impulse weight for ``j`` in ``[j_lo, j_hi]`` (record indices).

        ``r`` is the residual from record index ``b`` on; the record has ``n`` samples.
        """
        L, H = self.L, self.H
        j = np.arange(j_lo, j_hi + 1)
        seg = r[j_lo - b : min(n, j_hi + L + 1) - b].copy()
        seg[: max(0, L - j_lo)] = 0.0  # windows reaching before the first sample
        seg = np.concatenate([seg, np.zeros(j_hi + L + 1 - j_lo - len(seg))])
        m = np.correlate(seg, H, "valid")
        # Template energy inside [L, n - 1] for each j: H_l with L <= j + l <= n - 1.
        lo = np.clip(L - j, 0, L + 1)
        hi = np.clip(n - j, 0, L + 1)
        energy = np.maximum(self.h2[hi] - self.h2[np.minimum(lo, hi)], 0.0)
        e_full = self.h2[-1]
        std = self.sigma * self.c_norm * np.sqrt(energy / e_full)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(energy > 1e-9 * e_full, m / std, 0.0)
            weight = np.where(energy > 0, m / energy, 0.0)
        return z, weight

    def _decide(self, j_lo, j_hi, n, y_all=None, u_all=None):
        """Detections at positions ``[j_lo, j_hi]`` of a record of ``n`` samples so far.

        ``y_all`` and ``u_all``: the record (default: the samples added by :meth:`update`).
        """
        L, w = self.L, self.w
        b = max(0, j_lo - w - L)  # the residual is exact from b + L on (b = 0: the start)
        c_lo, c_hi = max(0, j_lo - w), min(n - 1, j_hi + w)
        y_all = self.y if y_all is None else y_all
        u_all = self.u if u_all is None else u_all
        y = np.asarray(y_all[b : min(n, c_hi + L + 1)])
        u = np.asarray(u_all[b : min(n, c_hi + L + 1)])
        r = residual(self.model, self.coefs, y, u, self.dt, self.filt)
        z, weight = self.scores(r, b, c_lo, c_hi, n)
        times, weights, scores = _peaks(
            z, weight, w, self.threshold, self.dt, c_lo, n - 1, keep=(j_lo, j_hi)
        )
        self.next_j = j_hi + 1
        return times, weights, scores

    def update(self, y, u=None) -> np.ndarray:
        """Add samples; return the instants [s, from the first sample] decided by them."""
        if isinstance(y, float) and (u is None or isinstance(u, float)):  # one sample
            self.y.append(y)
            self.u.append(0.0 if u is None else u)
        else:
            y = np.atleast_1d(np.asarray(y, dtype=np.float64))
            u = np.zeros_like(y) if u is None else np.atleast_1d(np.asarray(u, dtype=np.float64))
            self.y.extend(y.tolist())
            self.u.extend(u.tolist())
        n = len(self.y)
        if not self.due(n):
            return np.array([])
        return self._decide(self.next_j, n - 1 - self.L - self.w, n)[0]

    def due(self, n: int) -> bool:
        """Whether a record of ``n`` samples completes a block of positions to decide."""
        return n >= self.due_at

    @property
    def due_at(self) -> int:
        """The record length at which the next block is decided.

        Positions up to ``n - 1 - L - w`` have their scores and neighbours; a block is
        ``w`` (half a support) of them from ``next_j`` on.
        """
        return self.next_j + self.L + 2 * self.w

    def decide(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The instants [s] decided on the record ``y``, ``u`` (all samples so far), if due."""
        n = len(y)
        if not self.due(n):
            return np.array([])
        return self._decide(self.next_j, n - 1 - self.L - self.w, n, y, u)[0]

    def finish(self) -> np.ndarray:
        """Decide the positions left at the end of the record (truncated templates)."""
        n = len(self.y)
        if self.next_j > n - 1:
            return np.array([])
        return self._decide(self.next_j, n - 1, n)[0]


def _peaks(z, b, w, threshold, dt, offset, last, keep=None):
    """Local maxima of ``|z|`` above ``threshold``, the largest within ``w`` samples.

    ``z[i]`` is the score at record position ``offset + i``; ``last`` is the record's
    last position; only positions in ``keep`` (default: all) are returned.
    """
    a = np.abs(z)
    n = len(a)
    k_lo, k_hi = (offset, offset + n - 1) if keep is None else keep
    cand = np.flatnonzero(a > threshold)
    cand = cand[(cand + offset >= k_lo) & (cand + offset <= k_hi)]
    if len(cand):
        # keep the candidates that are the first maximum of |z| within +-w samples: the
        # window of i in the padded array starts at i, so i is that maximum iff argmax == w
        padded = np.concatenate([np.full(w, -np.inf), a, np.full(w, -np.inf)])
        windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)[cand]
        cand = cand[np.argmax(windows, axis=1) == w]
    times, weights, scores = [], [], []
    for i in cand.tolist():
        j = offset + i
        delta = 0.0
        if 0 < i < n - 1 and 0 < j < last:
            zm, z0, zp = a[i - 1], a[i], a[i + 1]
            den = zm - 2 * z0 + zp
            if den < 0:
                delta = float(np.clip(0.5 * (zm - zp) / den, -0.5, 0.5))
        times.append((j + delta) * dt)
        weights.append(float(b[i]))
        scores.append(float(a[i]))
    return np.array(times), np.array(weights), np.array(scores)


def velocity_reversals(
    t: np.ndarray,
    y: np.ndarray,
    half_window: float,
    *,
    noise_std: float | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> np.ndarray:
    """Instants where ``y'`` changes sign significantly (the pendulum's friction switches).

    A friction jump only bends ``y''``; at the seed's noise levels no window shorter
    than the dwell time sees it (measured: ``|m| / std(m)`` of 0.2-3 at the true
    instants). Its instants are, by the model (eq. 36), the zeros of ``y'``: the slope
    of a local quadratic over ``+-half_window`` (std ``sigma / sqrt(sum s^2)``) is
    followed, and a reversal declared where it goes from beyond ``threshold`` stds on
    one side to beyond it on the other; the instant is the slope's zero crossing
    (linear interpolation), the middle one if noise makes it cross several times.

    Args:
        t: Sample times [s], uniform.
        y: Measured output.
        half_window: Half-width of the local fit [s].
        noise_std: Noise std of ``y``; default: estimated from ``y``.
        threshold: Significance of the slope on each side, in stds.

    Returns:
        The instants [s].
    """
    return _crossings(t, y, half_window, noise_std, threshold, slope=True)


def level_crossings(
    t: np.ndarray,
    y: np.ndarray,
    half_window: float,
    *,
    noise_std: float | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> np.ndarray:
    """Instants where ``y`` changes sign significantly (the rocking block's impacts).

    As :func:`velocity_reversals`, with the local mean over ``+-half_window`` (std
    ``sigma / sqrt(2 L + 1)``) in place of the slope: the block's impacts are, by
    Housner's law, where ``theta = 0``, and a sign change of the angle is far easier to
    see than the small velocity jump.
    """
    return _crossings(t, y, half_window, noise_std, threshold, slope=False)


def _crossings(t, y, half_window, noise_std, threshold, slope, after=-math.inf):
    """Significant sign changes of the local slope (or mean) of ``y``, timed by its zero.

    ``after`` [s]: the crossings that cannot lie after it are not timed (they are left
    out; the online detector has reported them already).
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    sigma = estimate_noise_std(y) if noise_std is None else float(noise_std)
    L = max(2, round(half_window / dt))
    if len(y) < 2 * L + 1:
        return np.array([])
    if slope:
        s = np.arange(-L, L + 1) * dt
        k = s / np.dot(s, s)
    else:
        k = np.full(2 * L + 1, 1.0 / (2 * L + 1))
    v = np.correlate(y, k, "valid")  # at samples L .. n - L - 1
    level = threshold * sigma * math.sqrt(np.dot(k, k))
    state = np.where(v > level, 1, np.where(v < -level, -1, 0))
    # a crossing between each two consecutive significant positions of opposite signs
    significant = np.flatnonzero(state)
    signs = state[significant]
    flips = np.flatnonzero(signs[1:] != signs[:-1])
    times = []
    pairs = zip(significant[flips].tolist(), significant[flips + 1].tolist(), strict=True)
    for last_idx, i in pairs:
        if t[0] + (i + L + 1) * dt <= after:  # its zero is at t[0] + (i + L) dt at most
            continue
        seg = v[last_idx : i + 1]
        cross = np.flatnonzero(np.sign(seg[1:]) != np.sign(seg[:-1]))
        j = last_idx + int(cross[len(cross) // 2])
        frac = v[j] / (v[j] - v[j + 1]) if v[j] != v[j + 1] else 0.5
        times.append(t[0] + (j + L + frac) * dt)
    return np.array(times)
