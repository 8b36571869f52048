r"""Switch and event detection on ``N`` streams at once, in O(1) a sample over bounded rings.

Three detectors, one compiled entry point (:func:`detect_run`: samples, a matched filter's
start, a record's end) over the state arrays of ``N`` independent streams, owned by
:class:`StreamDetector`; the batch functions of this module run the same kernel over a
whole record (one stream), so online == batch == vector by construction.

**Matched filter** (thermostat, ball). With the coefficients known (the stage-1
estimate), the class-(8) model filtered by a B-spline kernel ``h`` **without**
modulating function (``alpha = 1``) leaves the residual

.. math::

    r(t) = \sum_\ell c_\ell \, (s^{n_\ell} h) * g_\ell(u, y) = \sum_k b_k \, h(t - t_k),

zero on windows without a switch and a copy of the kernel, scaled by the impulse weight,
wherever a switch lies in the window (eq. 14 with ``alpha = 1``). A matched filter,
``m(tau) = sum_i r_i h(t_i - tau)``, peaks at each switch (the kernel's autocorrelation
is symmetric); its noise std follows from the noise std of ``y`` and the composite
kernel (the residual's linear response ``K`` to one sample of ``y``, measured at the
start on a sample whose box increments are all of the steady 4-point rule,
correlated with ``h``). A switch is declared where ``|m| / std(m)`` exceeds the
threshold and is the largest within half a support ``w`` (the kernel's
autocorrelation has no side lobes, so two switches half a support apart are still
told apart) and a peak: ``|m|`` falls by :data:`PEAK_DROP` of itself within ``w`` on
each side (a coefficient slightly off leaves a constant residual on noise-free data, a
score of thousands of floor stds whose rounding wiggles are no switches); the instant
is timed to sub-sample precision by a parabola through the three samples around the
peak. Windows reading a sample before the first (the boxes' samples and the 3 each
increment reads before its own) are left out, and at the end of a record
(:meth:`StreamDetector.finish`) the matched filter uses the part of ``h`` inside the
record, so switches close to either end are still seen: such a cut template's score is
divided by the noise std of its own taps (the residual's noise is correlated: the white
noise scaling was off by a factor 0.5-1.15 there), so that the threshold means the same
at every position, and its peak is timed on the white-scaled score (:func:`_scores`).
Near the ends the cut template is a weak test, and :mod:`.missed` decides those spans
again by the stage-2 fit. On a stream an instant is
decided once its window has passed: positions are decided in blocks of ``w``, the block
``[j, j + w)`` once ``j + L + 2 w`` samples are in (``L`` the support in samples).

Because ``alpha = 1`` has no zeros, there is no blind spot: the seed's ``zeta(t) =
alpha_1(t_k) / alpha_2(t_k)`` (eq. 15) is undefined wherever ``alpha(t_k) = 0``; this
detector does not use ``zeta``.

**Events of the output** (rocking block: ``theta = 0``; friction pendulum: ``y' = 0``,
eq. 36). The local mean (``"zero"``) or the slope of a local line (``"extremum"``) over
``+-L`` samples, ``v_c = sum_m k_m y_{c - L + m}``, is classified at each centre ``c``
as significantly positive, negative (beyond ``threshold`` times its noise std
``sigma ||k||``) or neither; between two consecutive significant centres of opposite
signs lies an event, timed at a zero crossing of ``v`` (linear interpolation), the
middle one if noise makes it cross several times. Centres are decided in blocks of
``L // 2`` once their window is complete.

**Motion gate**: whether ``y`` has moved beyond its noise: a local slope over ``+-L``
beyond ``GATE_THRESHOLD`` of its noise stds, checked in blocks of ``L // 2`` from
``GATE_MIN_SAMPLES`` on.

**Noise std** of ``y``, from the data alone: the median absolute deviation of the
fourth differences (the smooth signal's fourth differences are negligible at these
rates, and the few windows holding a switch do not move a median),
``sigma = MAD / 0.6745 / sqrt(70)``: :func:`estimate_noise_std` over a whole record; on
a stream, ``median |d4| / 0.6745 / sqrt(70)`` of each block of :data:`NOISE_BLOCK`
fourth differences (not centred: one selection a block), ``sigma`` being the median of
the last :data:`NOISE_BLOCKS` blocks' values (4096 samples), or,
within the first block, the value of its differences so far (recomputed each time their
number doubles), floored at ``1e-9`` of the largest ``|y|`` of those blocks so that a
noise-free record keeps finite scores. With ``noise_std`` given, the instants are
exactly the batch functions' on the same samples.

Memory per stream, in float64 (``L``: the fits' half window in samples, ``w = L_m // 2``
with ``L_m`` the matched filter's support in samples), all fixed at construction:

* the ring of ``y`` behind the local fits, ``2 (2 L + L // 2 + 8)`` (mirrored, so a
  window is contiguous);
* the noise blocks, ``2 NOISE_BLOCK + 2 NOISE_BLOCKS`` (block, scratch, values, maxima);
* the crossing queue, :data:`CROSS_QUEUE` (exact while the crossings between two
  significant centres are at most twice as many; beyond, the reported one is later
  than the middle);
* the matched filter: the history it replays when it starts, :data:`REPLAY` samples of
  ``y`` and ``u`` (a start later than that sees only the last :data:`REPLAY` samples,
  as the batch detector would a record that begins there); its bank, ``(N_h + 1) C``
  rings of about one support; the residual, ``2 (L_m + 3 w + 4)``; scores and weights,
  ``2 (L_m + 4 w + 8)``; the noise stds of the templates cut by the record's ends,
  ``2 (L_m + 2)``.

Nothing grows with the stream: the pendulum's 1e6 samples run at the first samples'
cost (tested).

The kernels take a few flat arrays (their layout: the ``_``-prefixed column and offset
constants below) because a compiled call costs about 70 ns per argument, and the
per-sample work is written inline in :func:`detect_run` because a call per sample would
cost more than the work (numba's reference counting of the array arguments;
:func:`_residual_sample`, the same residual, serves the start's probe and
:func:`residual`).
The first call's compile time counts (a fresh install compiles every kernel): one entry
point, each kernel with one signature (run-time offsets, never literal ``0``/``True``
arguments, which numba would specialise on), no allocation or slice assignment inside.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import numpy as np
from numba import njit

from ._cache import configure
from ._kernels import (
    INCREMENT_REACH,
    bank_advance,
    bank_depth,
    bank_shape,
    bank_tap,
    g_value,
    median_of,
)
from .filters import BSplineFilter
from .model import ModelDescription

configure()  # a writable cache directory before the first @njit(cache=True) below

DEFAULT_THRESHOLD = 4.5  # |m| / std(m) at a switch (7e-6 two-sided Gaussian tail)
GATE_THRESHOLD = 6.0  # stds of the local slope that count as motion
GATE_MIN_SAMPLES = 200  # samples before the motion gate may open (its noise estimate)
NOISE_BLOCK = 128  # fourth differences per block of the streaming noise estimate
NOISE_BLOCKS = 32  # blocks behind it (4096 samples)
CROSS_QUEUE = 64  # zero crossings kept between two significant centres (exact up to 128)
REPLAY = 2048  # samples of y and u the matched filter replays when it starts
PEAK_DROP = 0.1  # a peak's |z| falls by this fraction of itself within w (else a level)
_MAD = 0.6744897501960817 * math.sqrt(70.0)  # median |4th difference - median| / sigma
_INF = np.iinfo(np.int64).max // 4  # "never" as a sample count

# Columns of the integer state ``iv`` (one row per stream).
(
    _N, _DUE, _G_OPEN, _G_NEXT, _E_NEXT, _E_LAST, _E_PREVS, _Q_HEAD, _Q_SIZE, _Q_LEN,
    _Z_BLOCKS, _Z_FILL, _M_ON, _M_BASE, _M_M, _M_NEXT, _M_SCORED, _OUT_N,
    _POS, _G_AT, _E_AT, _H_POS, _M_POS, _Z_PFILL, _NI,
) = range(25)  # fmt: skip
# Columns of the float state ``fv``.
(
    _LAST_Y, _LAST_U, _G_VMAX, _E_PREVV, _Z_SIG, _Z_MAX, _Z_BMAX, _Z_PSIG, _M_SIGMA, _M_CNORM,
    _NF,
) = range(11)  # fmt: skip
# The float parameters ``pf``.
_DT, _NOISE, _G_LEVEL, _E_LEVEL, _M_THR, _HALF_DT, _NPF = range(7)
# The integer parameters ``pi``: the detectors' sizes, then offsets into each stream's
# row of ``buf`` (its rings), into ``kv`` (the fit and template weights) and into ``pi``
# itself (the model's tables).
(
    _GATE, _GL, _G_EVERY, _G_FIRST, _KIND, _EL, _E_EVERY, _MF, _ML, _MW, _D, _LAG,
    _N_TERMS, _N_CH, _N_STAGES, _G_SLOPE, _E_SLOPE, _KT, _M0,
    _O_YR, _RY, _O_NZB, _B, _O_NZS, _K, _O_NZM, _O_CQ, _Q, _O_HY, _O_HU, _RH,
    _O_COEF, _O_GPAR, _O_RR, _RR, _O_ZR, _O_WR, _RZ, _O_V, _O_SEL, _O_VT,
    _O_GK, _O_EK, _O_H, _O_H2,
    _O_TLABEL, _O_TORDER, _O_GCODE, _NPI,
) = range(49)  # fmt: skip


# ----------------------------------------------------------------------- noise


@njit(cache=True)
def _d4(y0, y1, y2, y3, y4):
    """The fourth difference of five samples, as ``numpy.diff(y, 4)`` computes it."""
    a, b, c, d = y1 - y0, y2 - y1, y3 - y2, y4 - y3
    a, b, c = b - a, c - b, d - c
    a, b = b - a, c - b
    return b - a


@njit(cache=True)
def _mad_sigma(a, lo, n, wlo, med):
    """``median |d - med| / 0.6745 / sqrt(70)`` of the 4th differences ``d = a[lo : lo + n]``.

    The noise std behind them; ``a[wlo : wlo + n]`` is the scratch :func:`median_of`
    reorders. (Every caller passes run-time offsets, so that this and ``median_of`` each
    compile once: a literal ``0`` would be a second specialisation.)
    """
    for t in range(n):
        a[wlo + t] = abs(a[lo + t] - med)
    return median_of(a, wlo, n) / _MAD


@njit(cache=True)
def noise_sigma(y, a):
    """The noise std of the samples ``y`` (``(n,)``, ``n >= 5``) from their 4th differences.

    ``a``: ``(3 (n - 4),)`` scratch: the differences at ``[m, 2 m)``, the selections'
    copies at ``[2 m, 3 m)`` (``m = n - 4``).
    """
    m = y.shape[0] - 4
    for j in range(m):
        a[m + j] = a[2 * m + j] = _d4(y[j], y[j + 1], y[j + 2], y[j + 3], y[j + 4])
    return _mad_sigma(a, m, m, 2 * m, median_of(a, 2 * m, m))


def estimate_noise_std(y: np.ndarray) -> float:
    """Noise std of a sampled smooth signal from its median absolute 4th difference."""
    y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    if len(y) < 10:
        raise ValueError(f"need at least 10 samples to estimate the noise, got {len(y)}")
    return float(noise_sigma(y, np.empty(3 * (len(y) - 4))))


@njit(cache=True)
def _noise_now(i, pi, iv, fv, buf):
    """Stream ``i``'s noise std now: the blocks' median, or the first block's so far.

    Within the first block the value of its 4th differences is recomputed each time
    their number has doubled (8, 16, ... ``NOISE_BLOCK``), so it costs ``O(NOISE_BLOCK)``
    in all; inf before 6 of them (the 10 samples of :func:`estimate_noise_std`).
    """
    if iv[i, _Z_BLOCKS] > 0:
        return max(fv[i, _Z_SIG], 1e-9 * max(fv[i, _Z_MAX], fv[i, _Z_BMAX]))
    fill = iv[i, _Z_FILL]
    if fill < 6:
        return math.inf
    if fill >= 2 * iv[i, _Z_PFILL]:
        fv[i, _Z_PSIG] = _mad_sigma(buf[i], pi[_O_NZB], fill, pi[_O_SEL], 0.0)
        iv[i, _Z_PFILL] = fill
    return max(fv[i, _Z_PSIG], 1e-9 * fv[i, _Z_BMAX])


# ----------------------------------------------------------------------- local fits


@njit(cache=True)
def _fits(i, c_lo, c_hi, L, slope, ok, pi, kv, buf):
    """The local fits ``v_c`` for ``c_lo <= c <= c_hi`` into the scratch at ``_O_V``.

    ``v_c = sum_m k_m y_{c + m}``, ``m = -L .. L``: the mean (``slope`` 0, ``k_m =
    kv[ok]``) or the slope of a least-squares line (``slope`` 1, ``k_m = m kv[ok + L +
    1]``) of the window; ``y`` from the mirrored ring. The window's sums ``S0 = sum y``,
    ``S1 = sum m y`` are computed at ``c_lo`` and then moved one sample at a time,
    ``S1 <- S1 - S0 + (L + 1) y_{c - L} + L y_{c + L + 1}``, ``S0 <- S0 - y_{c - L} +
    y_{c + L + 1}`` (O(1) a centre; a block is a few of them, so rounding cannot build
    up).
    """
    o, R, ov = pi[_O_YR], pi[_RY], pi[_O_V]
    row = buf[i]
    s = o + (c_lo - L) % R  # the window's first sample
    s0 = s1 = 0.0
    for m in range(-L, L + 1):
        y = row[s + L + m]
        s0 += y
        s1 += m * y
    k = kv[ok + L + 1] if slope else kv[ok]
    for c in range(c_lo, c_hi + 1):
        row[ov + c - c_lo] = (s1 if slope else s0) * k
        old, new = row[s], row[s + 2 * L + 1]  # y_{c - L}, y_{c + L + 1}
        s1 += (L + 1) * old + L * new - s0
        s0 += new - old
        s += 1
        if s == o + R:
            s = o


@njit(cache=True)
def _emit(i, t, w, s, iv, out):
    """Append an instant (time [s], weight, score) to stream ``i``'s outputs."""
    k = iv[i, _OUT_N]
    if k < out.shape[2]:
        out[i, 0, k] = t
        out[i, 1, k] = w
        out[i, 2, k] = s
    iv[i, _OUT_N] = k + 1


@njit(cache=True)
def _events(i, c_hi, sigma, pf, pi, kv, iv, fv, buf, out):
    """Centres ``iv[i, _E_NEXT] .. c_hi`` of the event detector, at noise std ``sigma``.

    The streaming form of the significant sign changes of ``v``: each crossing of
    ``v`` through zero after the last significant centre is kept in a queue that holds
    the middle one of those seen so far and the later ones (``ceil(len / 2)`` entries;
    a full queue drops its oldest); a significant centre of the opposite sign emits the
    queue's front, the middle crossing.
    """
    dt, eL = pf[_DT], pi[_EL]
    oq, Q, ov = pi[_O_CQ], pi[_Q], pi[_O_V]
    c_lo = max(iv[i, _E_NEXT], eL)
    if c_hi < c_lo:
        return
    _fits(i, c_lo, c_hi, eL, pi[_E_SLOPE], pi[_O_EK], pi, kv, buf)
    level = pf[_E_LEVEL] * sigma
    row, irow = buf[i], iv[i]
    last, prev_s, prev_v = irow[_E_LAST], irow[_E_PREVS], fv[i, _E_PREVV]
    head, size, length = irow[_Q_HEAD], irow[_Q_SIZE], irow[_Q_LEN]
    for c in range(c_lo, c_hi + 1):
        v = row[ov + c - c_lo]
        s = 1 if v > 0 else (-1 if v < 0 else 0)
        if last != 0 and s != prev_s:  # a crossing between c - 1 and c
            frac = prev_v / (prev_v - v) if prev_v != v else 0.5
            if size == Q:  # full: drop the oldest (the middle is then approximate)
                head = (head + 1) % Q
                size -= 1
            row[oq + (head + size) % Q] = (c - 1 + frac) * dt
            size += 1
            length += 1
            if length % 2 == 0 and size > 1:  # the middle moves on every second one
                head = (head + 1) % Q
                size -= 1
        state = 1 if v > level else (-1 if v < -level else 0)
        if state != 0:
            if last != 0 and state != last:
                _emit(i, row[oq + head], 0.0, abs(v) / level, iv, out)
            last = state
            head = size = length = 0
        prev_v, prev_s = v, s
    irow[_E_LAST], irow[_E_PREVS], fv[i, _E_PREVV] = last, prev_s, prev_v
    irow[_Q_HEAD], irow[_Q_SIZE], irow[_Q_LEN] = head, size, length
    irow[_E_NEXT] = c_hi + 1


# ----------------------------------------------------------------------- matched filter


@njit(cache=True)
def _residual_sample(ring, m, y, u, pf, pi, row, x):
    """The filtered residual ``sum_l c_l (s^{n_l} h) * g_l(u, y)`` at sample ``m`` (eq. 14).

    Advances the bank ``ring`` (one channel per label; ``x`` scratch) by ``(y, u)``; the
    model's tables from ``pi``, its coefficients and ``g`` parameters from the stream's
    ``row`` of ``buf``.
    """
    og, oc, ot, oo, ogc = pi[_O_GPAR], pi[_O_COEF], pi[_O_TLABEL], pi[_O_TORDER], pi[_O_GCODE]
    d, lag = pi[_D], pi[_LAG]
    for c in range(pi[_N_CH]):
        x[c] = g_value(pi[ogc + c], u, y, row[og + 2 * c], row[og + 2 * c + 1])
    bank_advance(ring, m, x, d, pf[_HALF_DT])
    r = 0.0
    for t in range(pi[_N_TERMS]):
        r += row[oc + t] * bank_tap(ring, m, pi[oo + t], lag, pi[ot + t], d)
    return r


@njit(cache=True)
def residual_run(y, u, pf, pi, row, ring, x, out):
    """The residual of :func:`_residual_sample` at every sample of a record (``out``).

    ``ring`` starts at zero.
    """
    for m in range(y.shape[0]):
        out[m] = _residual_sample(ring, m, y[m], u[m], pf, pi, row, x)


@njit(cache=True)
def _scores(i, j_lo, j_hi, m_end, pi, kv, iv, fv, buf, zall):
    """Scores ``z_j`` and impulse weights of positions ``j_lo .. j_hi`` (local indices).

    ``m_end``: the record's length so far; a template reaching past it is truncated (the
    end of a record), as one reaching before the first full window (the start). The ring
    keeps the shape score, ``m`` over the std white noise would have through the taps,
    whose peak :func:`_peaks` times; ``zall`` the significance ``m / std(m)``, a cut
    template's own noise std (:func:`_cut`) in place of that, so that the threshold
    means the same at every position (the residual's noise is correlated: divided by
    its own std, a template cut at the record's end scores higher the later it starts,
    and its peak runs late, measured: 2.3 samples median, 31 at the 90th percentile,
    against 0.45 and 8). Where nothing is cut they are one.
    """
    mL, oh, oh2, ovt, full = pi[_ML], pi[_O_H], pi[_O_H2], pi[_O_VT], pi[_M0]
    orr, Rr, oz, ow, Rz = pi[_O_RR], pi[_RR], pi[_O_ZR], pi[_O_WR], pi[_RZ]
    e_full = kv[oh2 + mL + 1]
    scale = fv[i, _M_SIGMA] * fv[i, _M_CNORM]
    inv_scale, inv_e = 1.0 / scale, 1.0 / e_full
    base = iv[i, _M_BASE]
    row = buf[i]
    for j in range(j_lo, j_hi + 1):
        hi = min(mL + 1, m_end - j)
        s = orr + j % Rr
        m0 = m1 = m2 = m3 = 0.0  # four partial sums, as in _fits
        quads = hi - hi % 4
        for tap in range(0, quads, 4):
            m0 += row[s + tap] * kv[oh + tap]
            m1 += row[s + tap + 1] * kv[oh + tap + 1]
            m2 += row[s + tap + 2] * kv[oh + tap + 2]
            m3 += row[s + tap + 3] * kv[oh + tap + 3]
        for tap in range(quads, hi):
            m0 += row[s + tap] * kv[oh + tap]
        m = (m0 + m1) + (m2 + m3)
        lo = min(max(full - j, 0), mL + 1)
        if lo == 0 and hi == mL + 1:  # the whole template: std = sigma c_norm
            z, wgt = m * inv_scale, m * inv_e
            sig = z
        else:  # the part of h inside the record
            energy, white, rel = _cut(lo, hi, row, ovt, mL, kv, oh2)
            z = m * inv_scale / white if white > 0 else 0.0
            sig = z * white / rel if rel > 0 else 0.0
            wgt = m / energy if energy > 0 else 0.0
        k = j % Rz
        row[oz + k] = z
        row[ow + k] = wgt
        if base + j < zall.shape[0]:
            zall[base + j] = sig
    iv[i, _M_SCORED] = j_hi + 1


@njit(cache=True)
def _cut(lo, hi, row, ovt, mL, kv, oh2):
    """A template cut to its taps ``lo .. hi - 1``: ``(energy, white, own)``.

    ``energy``: ``sum h^2`` over them; ``white``: the std white noise would have
    through them and ``own`` the residual's, both relative to the whole template's
    (:func:`_cut_stds`; cut at both ends, a record shorter than two supports, the
    white one). Both 0 where the taps hold less than 1e-9 of the energy.
    """
    e_full = kv[oh2 + mL + 1]
    energy = max(kv[oh2 + hi] - kv[oh2 + min(lo, hi)], 0.0)
    if not energy > 1e-9 * e_full:
        return energy, 0.0, 0.0
    white = math.sqrt(energy / e_full)
    if lo == 0:
        own = row[ovt + hi]
    elif hi == mL + 1:
        own = row[ovt + mL + 2 + lo]
    else:
        own = white
    return energy, white, own


@njit(cache=True)
def _cut_stds(row, ok, kt, o_r, ovt, mL, kv, oh, total):
    """The noise std of the matched filter's template cut by an end of the record.

    A score sums ``h_tap r_{j + tap}`` over a set of taps: all ``L + 1`` inside the
    record, the first ``hi`` at its end, those from ``lo`` on at its start (the windows
    reaching before the first sample are left out). The residual's noise is correlated,
    ``cov(r_a, r_b) = sigma^2 R_{|a - b|}`` with ``R`` the autocorrelation of its response
    ``K`` to one sample of ``y`` (``row[ok : ok + kt]``, from the start's probe), so a
    set's variance is ``sigma^2 sum_{a, b} h_a h_b R_{|a - b|}``; built one tap at a time
    (``O(L^2)`` in all). Written relative to the whole template's (``total = c_norm^2``):
    ``row[ovt + hi]`` for ``hi = 0 .. L + 1``, ``row[ovt + L + 2 + lo]`` for ``lo = 0 ..
    L + 1``; ``R`` goes to the scratch ``row[o_r : o_r + L + 1]``.
    """
    for k in range(mL + 1):
        acc = 0.0
        for s in range(kt - k):
            acc += row[ok + s] * row[ok + s + k]
        row[o_r + k] = acc
    inv = 1.0 / total if total > 0 else 0.0
    v = 0.0
    row[ovt] = 0.0
    for hi in range(mL + 1):  # taps 0 .. hi - 1, then tap hi
        h = kv[oh + hi]
        cross = 0.0
        for tap in range(hi):
            cross += kv[oh + tap] * row[o_r + hi - tap]
        v += (2.0 * cross + h * row[o_r]) * h
        row[ovt + hi + 1] = math.sqrt(max(v * inv, 0.0))
    o_s = ovt + mL + 2
    v = 0.0
    row[o_s + mL + 1] = 0.0
    for lo in range(mL, -1, -1):  # taps lo + 1 .. L, then tap lo
        h = kv[oh + lo]
        cross = 0.0
        for tap in range(lo + 1, mL + 1):
            cross += kv[oh + tap] * row[o_r + tap - lo]
        v += (2.0 * cross + h * row[o_r]) * h
        row[o_s + lo] = math.sqrt(max(v * inv, 0.0))


@njit(cache=True)
def _peaks(i, j_lo, j_hi, last, m_end, pf, pi, kv, iv, buf, out):
    """Positions ``j_lo .. j_hi`` (local): peaks of the score above the threshold.

    A candidate's significance (its shape score ``z`` of :func:`_scores` with a cut
    template's own std; ``m_end`` the record's length so far) must exceed the
    threshold, and ``|z|`` be the first maximum of ``|z|`` within ``+-w`` (clipped to
    ``[0, last]``, ``last`` the last position scored) and a peak: on each side that holds
    at least ``w / 2`` positions, ``|z|`` must fall below ``1 - PEAK_DROP`` of it (the
    kernel's autocorrelation falls to 13 % at ``w``; a level does not fall: the plateau
    a coefficient off leaves on noise-free data, the top of a ramp). Its instant is
    refined by a parabola through its neighbours.
    """
    dt, mw, thr = pf[_DT], pi[_MW], pf[_M_THR]
    oz, ow, Rz = pi[_O_ZR], pi[_O_WR], pi[_RZ]
    mL, oh2, ovt, m0 = pi[_ML], pi[_O_H2], pi[_O_VT], pi[_M0]
    base = iv[i, _M_BASE]
    need = (mw + 1) // 2
    row = buf[i]
    for j in range(j_lo, j_hi + 1):
        a = abs(row[oz + j % Rz])
        lo, hi = min(max(m0 - j, 0), mL + 1), min(mL + 1, m_end - j)
        sig = a
        if not (lo == 0 and hi == mL + 1):
            _, white, rel = _cut(lo, hi, row, ovt, mL, kv, oh2)
            sig = a * white / rel if rel > 0 else 0.0
        if not sig > thr:
            continue
        ok = True
        k_lo, k_hi, low = max(0, j - mw), min(last, j + mw), a
        for k in range(k_lo, j):
            v = abs(buf[i, oz + k % Rz])
            if v >= a:
                ok = False
                break
            low = min(low, v)
        ok = ok and not (j - k_lo >= need and a - low < PEAK_DROP * a)
        if ok:
            low = a
            for k in range(j + 1, k_hi + 1):
                v = abs(buf[i, oz + k % Rz])
                if v > a:
                    ok = False
                    break
                low = min(low, v)
            ok = ok and not (k_hi - j >= need and a - low < PEAK_DROP * a)
        if not ok:
            continue
        delta = 0.0
        if 0 < j < last:
            zm, zp = abs(buf[i, oz + (j - 1) % Rz]), abs(buf[i, oz + (j + 1) % Rz])
            den = zm - 2 * a + zp
            if den < 0:
                delta = min(max(0.5 * (zm - zp) / den, -0.5), 0.5)
        _emit(i, (base + j + delta) * dt, buf[i, ow + j % Rz], sig, iv, out)


# ----------------------------------------------------------------------- driver


@njit(cache=True)
def detect_run(task, y, u, count, pf, pi, kv, iv, fv, buf, hist, bank, xs, out, zall):
    """The one entry point of the detectors: samples, a matched filter's start, an end.

    ``task``: -1: the samples ``y[i, :count[i]]``, ``u[i, :count[i]]`` of every stream
    ``i``, in order; ``i >= 0``: start stream ``i``'s matched filter (its coefficients,
    ``g`` parameters and noise std, < 0 for its own estimate, written into its state,
    its bank zeroed) and replay the history it holds; ``-2 - i``: decide stream ``i``'s
    positions left at the end of its record (events: the centres whose window is
    complete; matched filter: every position, the templates truncated at the record's
    end). One entry point compiles once (a first call compiles every kernel anew).

    The per-sample work is written here, inline (a call per sample would cost more than
    the work); the blocks' decisions are calls. The instants each stream
    decides (with their weights and scores) go to ``out[i, :, :iv[i, _OUT_N]]``
    (cleared first); ``iv[i, _DUE]`` says when its next output may change.

    Args:
        task: What to do (above).
        y: ``(N, M)`` outputs (unused unless ``task`` is -1).
        u: ``(N, M)`` inputs (as ``y``).
        count: ``(N,)`` the samples of each stream (0 for a stream that skips).
        pf: Float parameters.
        pi: Integer parameters and the model's tables (:class:`StreamDetector`).
        kv: The fits' and the matched filter's weights.
        iv: ``(N, _NI)`` integer state.
        fv: ``(N, _NF)`` float state.
        buf: ``(N, width)`` each stream's rings.
        hist: ``(N, 2 REPLAY)`` the samples ``y``, ``u`` the matched filter replays.
        bank: ``(N, *bank_shape(N_filter, C, depth))`` the matched filter's banks.
        xs: ``(C,)`` scratch (the model functions' values).
        out: ``(N, 3, cap)`` times [s], weights, scores.
        zall: ``(n,)`` every matched-filter score of a record (length 0: none kept).

    Returns:
        The largest number of instants a stream decided.
    """
    o, R = pi[_O_YR], pi[_RY]
    ob, B, K, nzs, nzm, sel = pi[_O_NZB], pi[_B], pi[_K], pi[_O_NZS], pi[_O_NZM], pi[_O_SEL]
    gL, ov = pi[_GL], pi[_O_V]
    gate_on, g_every, kind, eL, e_every = (
        pi[_GATE], pi[_G_EVERY], pi[_KIND], pi[_EL], pi[_E_EVERY])  # fmt: skip
    mf_on, mL, mw, Rh, ohy, ohu = pi[_MF], pi[_ML], pi[_MW], pi[_RH], pi[_O_HY], pi[_O_HU]
    orr, Rr, m0 = pi[_O_RR], pi[_RR], pi[_M0]
    d, lag, n_terms, n_ch = pi[_D], pi[_LAG], pi[_N_TERMS], pi[_N_CH]
    oc, og, ot, oo, ogc = pi[_O_COEF], pi[_O_GPAR], pi[_O_TLABEL], pi[_O_TORDER], pi[_O_GCODE]
    half_dt = pf[_HALF_DT]
    noise_fixed = pf[_NOISE]
    most = 0
    for k in range(iv.shape[0]):
        iv[k, _OUT_N] = 0
    if task <= -2:  # the end of stream i's record
        i = -2 - task
        n = iv[i, _N]
        if kind > 0 and n >= 2 * eL + 1:
            sigma = noise_fixed if noise_fixed >= 0 else _noise_now(i, pi, iv, fv, buf)
            _events(i, n - 1 - eL, sigma, pf, pi, kv, iv, fv, buf, out)
        if iv[i, _M_ON] != 0:
            m = iv[i, _M_M]
            if iv[i, _M_SCORED] <= m - 1:
                _scores(i, iv[i, _M_SCORED], m - 1, m, pi, kv, iv, fv, buf, zall)
            if iv[i, _M_NEXT] <= m - 1:
                _peaks(i, iv[i, _M_NEXT], m - 1, m - 1, m, pf, pi, kv, iv, buf, out)
            iv[i, _M_NEXT] = m
        iv[i, _DUE] = _INF
        return iv[i, _OUT_N]
    replay = task
    if replay >= 0:  # start stream i's matched filter
        if fv[replay, _M_SIGMA] < 0:
            fv[replay, _M_SIGMA] = _noise_now(replay, pi, iv, fv, buf)
        # std(m) / sigma: the residual's response K to one sample of y (its KT taps),
        # through h, with g linearised near y = u = 1e-3 (off 0, where the block's sgn
        # jumps); the sample perturbed is the probe's P0th, whose increments are all of
        # the boxes' steady rule (the first INCREMENT_REACH are trapezoids). On the
        # stream's bank (left at zero) and, as scratch, the rings the filter writes
        # before it reads: the base run in the score ring, K in the residual ring (L
        # zeros, K, L zeros), its autocorrelation in the weight ring
        ring, row = bank[replay], buf[replay]
        kt, p0, ozr = pi[_KT], INCREMENT_REACH + 1, pi[_O_ZR]
        for k in range(2 * mL + kt):
            row[orr + k] = 0.0
        for rep in range(3):  # the base run, the probe's, and the bank back to zero
            for a in range(ring.shape[0]):
                for c in range(ring.shape[1]):
                    for k in range(ring.shape[2]):
                        ring[a, c, k] = 0.0
            if rep == 2:
                break
            for m in range(p0 + kt):
                ys = 1e-3 + 1e-6 if rep == 1 and m == p0 else 1e-3
                r = _residual_sample(ring, m, ys, 1e-3, pf, pi, row, xs)
                if rep == 0:
                    row[ozr + m] = r
                elif m >= p0:
                    row[orr + mL + m - p0] = (r - row[ozr + m]) / 1e-6
        total = 0.0
        oh = pi[_O_H]
        for c in range(mL + kt):
            v = 0.0
            for tap in range(mL + 1):
                v += row[orr + c + tap] * kv[oh + tap]
            total += v * v
        fv[replay, _M_CNORM] = math.sqrt(total)
        _cut_stds(row, orr + mL, kt, pi[_O_WR], pi[_O_VT], mL, kv, oh, total)
        iv[replay, _M_ON] = 1
        iv[replay, _M_BASE] = max(0, iv[replay, _N] - Rh)
        iv[replay, _M_M] = iv[replay, _M_NEXT] = iv[replay, _M_SCORED] = iv[replay, _M_POS] = 0
    first, stop = (replay, replay + 1) if replay >= 0 else (0, count.shape[0])
    for i in range(first, stop):
        k = iv[i, _N] - iv[i, _M_BASE] if replay >= 0 else count[i]
        if k <= 0:
            continue
        for s in range(k):
            if replay >= 0:  # the history the matched filter replays
                g = iv[i, _M_BASE] + s
                ys, us = hist[i, ohy + g % Rh], hist[i, ohu + g % Rh]
            else:
                ys, us = y[i, s], u[i, s]
                if not math.isfinite(ys):  # held at the last sample
                    ys = fv[i, _LAST_Y]
                if not math.isfinite(us):
                    us = fv[i, _LAST_U]
                fv[i, _LAST_Y] = ys
                fv[i, _LAST_U] = us
                n = iv[i, _N]
                pos = iv[i, _POS]  # = n mod R: the ring's slot of this sample
                gate = gate_on != 0 and iv[i, _G_OPEN] == 0
                mf_wait = mf_on != 0 and iv[i, _M_ON] == 0
                if gate or (kind > 0 and noise_fixed < 0) or mf_wait:
                    # the noise estimate's 4th difference (the mirrored ring holds the
                    # samples n - 4 .. n - 1 at pos + R - 4 .. pos + R - 1)
                    fv[i, _Z_BMAX] = max(fv[i, _Z_BMAX], abs(ys))
                    if n >= 4:
                        fill = iv[i, _Z_FILL]
                        p = o + pos + R
                        buf[i, ob + fill] = _d4(
                            buf[i, p - 4], buf[i, p - 3], buf[i, p - 2], buf[i, p - 1], ys
                        )
                        iv[i, _Z_FILL] = fill + 1
                        if fill + 1 == B:  # a full block: the window's new noise std
                            b = iv[i, _Z_BLOCKS]
                            buf[i, nzs + b % K] = _mad_sigma(buf[i], ob, B, sel, 0.0)
                            buf[i, nzm + b % K] = fv[i, _Z_BMAX]
                            b += 1
                            big = 0.0
                            for t in range(min(b, K)):
                                buf[i, sel + t] = buf[i, nzs + t]
                                big = max(big, buf[i, nzm + t])
                            fv[i, _Z_SIG] = median_of(buf[i], sel, min(b, K))
                            fv[i, _Z_MAX] = big
                            fv[i, _Z_BMAX] = 0.0
                            iv[i, _Z_BLOCKS] = b
                            iv[i, _Z_FILL] = 0
                buf[i, o + pos] = ys
                buf[i, o + pos + R] = ys
                iv[i, _POS] = pos + 1 if pos + 1 < R else 0
                n += 1
                iv[i, _N] = n
                if gate and n == iv[i, _G_AT]:  # the gate's block: new slopes, the check
                    iv[i, _G_AT] = n + g_every
                    c_lo = max(iv[i, _G_NEXT], gL)
                    _fits(i, c_lo, n - 1 - gL, gL, pi[_G_SLOPE], pi[_O_GK], pi, kv, buf)
                    vmax = fv[i, _G_VMAX]
                    for c in range(c_lo, n - gL):
                        vmax = max(vmax, abs(buf[i, ov + c - c_lo]))
                    iv[i, _G_NEXT] = n - gL
                    if n >= pi[_G_FIRST]:
                        if vmax > pf[_G_LEVEL] * _noise_now(i, pi, iv, fv, buf):
                            iv[i, _G_OPEN] = 1
                        vmax = 0.0
                    fv[i, _G_VMAX] = vmax
                if kind > 0 and n == iv[i, _E_AT]:
                    iv[i, _E_AT] = n + e_every
                    sigma = noise_fixed if noise_fixed >= 0 else _noise_now(i, pi, iv, fv, buf)
                    _events(i, n - 1 - eL, sigma, pf, pi, kv, iv, fv, buf, out)
                if mf_wait and Rh > 0:
                    hp = iv[i, _H_POS]  # = (n - 1) mod Rh
                    hist[i, ohy + hp] = ys
                    hist[i, ohu + hp] = us
                    iv[i, _H_POS] = hp + 1 if hp + 1 < Rh else 0
            if iv[i, _M_ON] != 0:
                # the matched filter: the residual of eq. (14), alpha = 1; windows
                # reaching before the first sample are left out
                m = iv[i, _M_M]
                for c in range(n_ch):
                    xs[c] = g_value(pi[ogc + c], us, ys, buf[i, og + 2 * c],
                                    buf[i, og + 2 * c + 1])  # fmt: skip
                ring = bank[i]
                bank_advance(ring, m, xs, d, half_dt)
                r = 0.0
                if m >= m0:  # a window whose every box read the record
                    for t in range(n_terms):
                        r += buf[i, oc + t] * bank_tap(ring, m, pi[oo + t], lag, pi[ot + t], d)
                mp = iv[i, _M_POS]  # = m mod Rr
                buf[i, orr + mp] = r
                buf[i, orr + mp + Rr] = r
                iv[i, _M_POS] = mp + 1 if mp + 1 < Rr else 0
                m += 1
                iv[i, _M_M] = m
                nxt = iv[i, _M_NEXT]
                if m == nxt + mL + 2 * mw:  # a block: scores, then peaks
                    _scores(i, iv[i, _M_SCORED], m - 1 - mL, m, pi, kv, iv, fv, buf, zall)
                    _peaks(i, nxt, nxt + mw - 1, m - 1 - mL, m, pf, pi, kv, iv, buf, out)
                    iv[i, _M_NEXT] = nxt + mw
        # when the stream's next output may change (a block of the gate, which checks
        # from G_FIRST on, of the events or of the matched filter)
        due = _INF
        if gate_on != 0 and iv[i, _G_OPEN] == 0:
            due = iv[i, _G_AT]
        if kind > 0:
            due = min(due, iv[i, _E_AT])
        if iv[i, _M_ON] != 0:
            due = min(due, iv[i, _M_BASE] + iv[i, _M_NEXT] + mL + 2 * mw)
        iv[i, _DUE] = due
        most = max(most, iv[i, _OUT_N])
    return most


# ----------------------------------------------------------------------- the state


def _half_samples(half_window: float, dt: float) -> int:
    return max(2, round(half_window / dt))


def _fit_kernel(L: int, dt: float, slope: bool) -> np.ndarray:
    """Weights of the local slope (least-squares line) or mean over ``+-L`` samples."""
    if slope:
        s = np.arange(-L, L + 1) * dt
        return s / np.dot(s, s)
    return np.full(2 * L + 1, 1.0 / (2 * L + 1))


def _kernel_model(model: ModelDescription, coefs: Mapping[str, float]):
    """The model's tables for the kernels: labels and orders of the terms, ``g`` codes."""
    labels = model.labels
    t_label = np.array([labels.index(t.label) for t in model.terms], dtype=np.int64)
    t_order = np.array([t.order for t in model.terms], dtype=np.int64)
    gcode = np.array([model.g_code_of(lab) for lab in labels], dtype=np.int64)
    gpar = np.array([model.g_params_of(lab) for lab in labels], dtype=np.float64).reshape(-1)
    coef = np.array(
        [float(coefs[t.coef]) if isinstance(t.coef, str) else float(t.coef) for t in model.terms]
    )
    return t_label, t_order, gcode, gpar, coef


@dataclasses.dataclass(frozen=True)
class MatchedSpec:
    """What the matched filter needs to know of the model: its terms and filter.

    Attributes:
        model: The class-(8) model.
        filt: The kernel ``h`` (support shorter than the dwell time).
    """

    model: ModelDescription
    filt: BSplineFilter


class StreamDetector:
    """Motion gate, event detector and matched filter of ``N`` streams (numpy state).

    Each stream has its own sample count; :meth:`push` feeds one sample of each active
    stream (one compiled call for all), :meth:`push_chunk` several of each. The
    instants decided by a call are in :attr:`times` ``[i, :counts[i]]`` (s from the
    stream's first sample), with :attr:`weights` (the matched filter's impulse weights
    ``b_k``) and :attr:`scores`. See the module doc for what each detector computes and
    the memory it keeps (:attr:`nbytes` per stream).

    Args:
        n_streams: ``N``.
        dt: Sample period [s].
        gate: Half-width [s] of the motion gate's local slope, or None (no gate).
        events: ``(kind, half_window [s])`` with kind ``"zero"`` or ``"extremum"``, or
            None.
        matched: The model and filter of the matched filter, or None; it runs on a
            stream once :meth:`start` gives it coefficients.
        noise_std: Noise std of ``y`` for the event detector and the matched filter;
            None: estimated on each stream (see the module doc).
        threshold: Significance of events and switches (stds).
        gate_threshold: Significance of the gate's slope (stds).
        replay: Samples of ``y``, ``u`` the matched filter replays at its start.
        capacity: Most instants one call reports per stream (default: enough for a
            block, a start's replay or a finish).
        queue: Zero crossings kept between two significant centres.
    """

    def __init__(
        self,
        n_streams: int,
        dt: float,
        *,
        gate: float | None = None,
        events: tuple[str, float] | None = None,
        matched: MatchedSpec | None = None,
        noise_std: float | None = None,
        threshold: float = DEFAULT_THRESHOLD,
        gate_threshold: float = GATE_THRESHOLD,
        replay: int = REPLAY,
        capacity: int | None = None,
        queue: int = CROSS_QUEUE,
    ) -> None:
        if events is not None and events[0] not in ("zero", "extremum"):
            raise ValueError(f"kind must be 'zero' or 'extremum', actual value: {events[0]!r}")
        if not (0 < dt < math.inf):
            raise ValueError(f"dt must be finite and > 0 [s], actual value: {dt!r}")
        N = self.n_streams = int(n_streams)
        self.dt = float(dt)
        self.threshold = float(threshold)
        self.noise_std = None if noise_std is None else float(noise_std)
        self.kind = None if events is None else events[0]
        gL = _half_samples(gate, dt) if gate is not None else 2
        gk = _fit_kernel(gL, dt, True)
        kind = 0 if events is None else (1 if events[0] == "zero" else 2)
        eL = _half_samples(events[1], dt) if events is not None else 2
        ek = _fit_kernel(eL, dt, kind == 2)
        g_every, e_every = max(1, gL // 2), max(1, eL // 2)
        self._g_at = -(-(2 * gL + 1) // g_every) * g_every  # the gate's first block
        self.gate_L, self.event_L, self.event_every = gL, eL, e_every
        if matched is not None:
            model, filt = matched.model, matched.filt
            d, lag = filt.samples(dt)
            mL = round(filt.support / dt)
            t_label, t_order, gcode, _, _ = _kernel_model(model, {n: 0.0 for n in model.unknowns})
            n_stages, depth = filt.order + 1, bank_depth(filt.order, d, lag)
            H = filt.kernel(np.arange(mL + 1) * dt, 0)
            self.model, self.filt = model, filt
        else:
            d, lag, mL, n_stages, depth = 1, 0, 2, 2, 3
            t_label = t_order = gcode = np.zeros(1, dtype=np.int64)
            H = np.zeros(3)
            self.model = self.filt = None
            replay = 0
        mw = max(1, mL // 2)
        # what a residual reads back: the boxes' samples, each box's increments reading
        # INCREMENT_REACH before theirs, the delay; the first window read whole (m0)
        kt = (n_stages - 1) * (d + INCREMENT_REACH - 1) + lag + 1 if matched is not None else 3
        m0 = max(mL, kt) if matched is not None else mL
        self.L, self.w = mL, mw
        n_ch, n_terms = len(gcode), len(t_label)
        ry = 2 * max(gL, eL) + max(g_every, e_every) + 8
        # residuals: the positions a block (or the finish) scores; scores: a block's, their
        # +-w neighbours, the finish's (both hold the start's probe: 2 L + KT and P0 + KT)
        rr = max(mL + 3 * mw + 4, mL + (kt + 1) // 2)
        rz = max(mL + 4 * mw + 8, kt + INCREMENT_REACH + 2)
        layout = [  # each stream's rings, in its row of buf
            ("yr", 2 * ry), ("nzb", NOISE_BLOCK), ("nzs", NOISE_BLOCKS), ("nzm", NOISE_BLOCKS),
            ("cq", int(queue) if kind else 1),
            ("coef", n_terms), ("gpar", 2 * n_ch), ("rr", 2 * rr), ("zr", rz), ("wr", rz),
            ("v", max(g_every, e_every) + 2), ("sel", NOISE_BLOCK),
            ("vt", 2 * (mL + 2) if matched is not None else 1),
        ]  # fmt: skip
        offs, width = {}, 0
        for name, size in layout:
            offs[name] = width
            width += size
        kv_parts = [gk, ek, H, np.concatenate([[0.0], np.cumsum(H**2)])]
        k_offs = np.cumsum([0] + [len(p) for p in kv_parts])
        params = {
            _GATE: int(gate is not None), _GL: gL, _G_EVERY: g_every,
            _G_FIRST: max(2 * gL + 1, GATE_MIN_SAMPLES), _KIND: kind, _EL: eL,
            _E_EVERY: e_every, _MF: int(matched is not None), _ML: mL, _MW: mw, _D: d,
            _LAG: lag, _N_TERMS: n_terms, _N_CH: n_ch, _N_STAGES: n_stages, _G_SLOPE: 1,
            _E_SLOPE: int(kind == 2), _KT: kt, _M0: m0,
            _O_YR: offs["yr"], _RY: ry, _O_NZB: offs["nzb"], _B: NOISE_BLOCK,
            _O_NZS: offs["nzs"], _K: NOISE_BLOCKS, _O_NZM: offs["nzm"], _O_CQ: offs["cq"],
            _Q: int(queue) if kind else 1, _O_HY: 0, _O_HU: int(replay),
            _RH: int(replay), _O_COEF: offs["coef"], _O_GPAR: offs["gpar"],
            _O_RR: offs["rr"], _RR: rr, _O_ZR: offs["zr"], _O_WR: offs["wr"], _RZ: rz,
            _O_V: offs["v"], _O_SEL: offs["sel"], _O_VT: offs["vt"],
            _O_GK: k_offs[0], _O_EK: k_offs[1],
            _O_H: k_offs[2], _O_H2: k_offs[3], _O_TLABEL: _NPI, _O_TORDER: _NPI + n_terms,
            _O_GCODE: _NPI + 2 * n_terms,
        }  # fmt: skip
        pi = np.zeros(_NPI, dtype=np.int64)
        for key, value in params.items():
            pi[key] = value
        self._pi = np.concatenate([pi, t_label, t_order, gcode])
        self._pf = np.zeros(_NPF)
        self._pf[_DT], self._pf[_HALF_DT] = self.dt, 0.5 * self.dt
        self._pf[_NOISE] = -1.0 if noise_std is None else float(noise_std)
        self._pf[_M_THR] = float(threshold)
        self._pf[_G_LEVEL] = float(gate_threshold) * math.sqrt(float(np.dot(gk, gk)))
        self._pf[_E_LEVEL] = float(threshold) * math.sqrt(float(np.dot(ek, ek)))
        self._kv = np.concatenate(kv_parts)
        self._iv = np.zeros((N, _NI), dtype=np.int64)
        self._fv = np.zeros((N, _NF))
        self._buf = np.zeros((N, width))
        shape = bank_shape(n_stages - 1, n_ch, depth)
        self._bank = np.zeros((N if matched is not None else 1, *shape))
        if capacity is None:
            capacity = max(e_every, mw) + 2
            if matched is not None:
                capacity += (int(replay) + mL + 2 * mw) // (mw + 1) + 2
        self._cap = int(capacity)
        self._out = np.zeros((N, 3, self._cap))
        self.times, self.weights, self.scores = (self._out[:, k] for k in range(3))
        self._none = np.zeros(0)
        self._ones = np.ones(N, dtype=np.int64)
        self._zeros = np.zeros((N, 1))
        self._xs = np.zeros(n_ch)
        # the matched filter's history, apart: written only until it starts (its rows
        # would otherwise spread the rings' hot rows over many pages)
        self._hist = np.zeros((N, 2 * int(replay)))
        self._args = (
            self._pf, self._pi, self._kv, self._iv, self._fv, self._buf, self._hist, self._bank,
        )  # fmt: skip
        self._tail = (self._xs, self._out)
        self.reset()

    # ------------------------------------------------------------------ views

    @property
    def nbytes(self) -> int:
        """Bytes of state per stream (every ring included)."""
        per = sum(a.nbytes for a in (self._iv, self._fv, self._buf, self._hist, self._out))
        if self.model is not None:
            per += self._bank.nbytes
        return per // self.n_streams

    @property
    def counts(self) -> np.ndarray:
        """The number of instants each stream decided in the last call."""
        return self._iv[:, _OUT_N]

    @property
    def n_samples(self) -> np.ndarray:
        """Samples of each stream since its reset."""
        return self._iv[:, _N]

    @property
    def due(self) -> np.ndarray:
        """The sample count at which each stream's next output may change."""
        return self._iv[:, _DUE]

    @property
    def moved(self) -> np.ndarray:
        """Whether each stream's motion gate is open (bool)."""
        return self._iv[:, _G_OPEN] != 0

    @property
    def started(self) -> np.ndarray:
        """Whether each stream's matched filter runs (bool)."""
        return self._iv[:, _M_ON] != 0

    def status(self, i: int) -> tuple[int, int, bool, int]:
        """Stream ``i``'s samples, :attr:`due`, motion gate and :attr:`counts`, as numbers.

        One stream's entries of those views, read without making an array of each
        (four views cost 5 us, a sample's work several times over).
        """
        iv = self._iv
        return iv.item(i, _N), iv.item(i, _DUE), iv.item(i, _G_OPEN) != 0, iv.item(i, _OUT_N)

    def new(self, i: int) -> np.ndarray:
        """The instants [s] stream ``i`` decided in the last call (a copy)."""
        return self._out[i, 0, : min(int(self._iv[i, _OUT_N]), self._out.shape[2])].copy()

    def noise(self, i: int) -> float:
        """Stream ``i``'s current noise estimate (inf before 10 samples)."""
        return float(_noise_now(int(i), self._pi, self._iv, self._fv, self._buf))

    # ------------------------------------------------------------------ calls

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the samples of the streams ``mask`` (bool; all if None)."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self._iv[rows] = 0
        self._fv[rows] = 0.0
        self._iv[rows, _DUE] = 1
        self._iv[rows, _G_AT] = self._g_at
        self._iv[rows, _E_AT] = 2 * self.event_L + 1

    def _check(self, most: int) -> None:
        if most > self._out.shape[2]:
            raise RuntimeError(
                f"{most} instants in one call, more than the outputs hold ({self._out.shape[2]})"
            )

    def push(self, y: np.ndarray, u: np.ndarray | None = None, active=None) -> np.ndarray:
        """One sample of each stream (``(N,)`` arrays; ``active``: bool mask, None: all).

        Returns:
            The number of instants each stream decided (:attr:`counts`).
        """
        y = np.asarray(y, dtype=np.float64).reshape(-1, 1)
        u = self._zeros if u is None else np.asarray(u, dtype=np.float64).reshape(-1, 1)
        count = self._ones if active is None else np.asarray(active, dtype=np.int64)
        most = detect_run(-1, y, u, count, *self._args, *self._tail, self._none)
        if most > self._cap:
            self._check(most)
        return self.counts

    def push_chunk(self, y: np.ndarray, u: np.ndarray, count: np.ndarray, zall=None):
        """Samples ``y[i, :count[i]]``, ``u[i, :count[i]]`` of each stream; see :meth:`push`."""
        zall = self._none if zall is None else zall
        y, u = np.ascontiguousarray(y), np.ascontiguousarray(u)
        most = detect_run(-1, y, u, count, *self._args, *self._tail, zall)
        if most > self._cap:
            self._check(most)
        return self.counts

    def feeder(self, y: np.ndarray, u: np.ndarray, count: np.ndarray) -> Callable[[], None]:
        """:meth:`push_chunk` of fixed buffers, as a call without arguments (the fast path).

        The buffers are filled in place between calls; the call's arguments are bound
        once (building them and unboxing the views cost as much as the call's work on a
        block of a few samples).

        Args:
            y: ``(N, M)`` C-contiguous float64 outputs.
            u: ``(N, M)`` C-contiguous float64 inputs.
            count: ``(N,)`` int64, the samples of each stream in the buffers.

        Raises:
            ValueError: If a buffer has another shape, dtype or layout.
        """
        N = self.n_streams
        for name, a, dtype, ndim in (("y", y, np.float64, 2), ("u", u, np.float64, 2),
                                     ("count", count, np.int64, 1)):  # fmt: skip
            if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == ndim
                    and a.shape[0] == N and a.flags.c_contiguous):  # fmt: skip
                raise ValueError(
                    f"{name} must be a C-contiguous {np.dtype(dtype).name} array of "
                    f"{ndim} dimension(s) and {N} rows, actual value: {a!r}"
                )
        args = (-1, y, u, count, *self._args, *self._tail, self._none)
        cap = self._cap

        def push() -> None:
            most = detect_run(*args)
            if most > cap:
                self._check(most)

        return push

    def start(
        self,
        i: int,
        coefs: Mapping[str, float],
        sigma: float | None = None,
        model: ModelDescription | None = None,
        zall=None,
    ) -> np.ndarray:
        """Start stream ``i``'s matched filter with these coefficient values; replay.

        Args:
            i: The stream.
            coefs: The value of every unknown coefficient of the model.
            sigma: Noise std of ``y`` (default: the detector's ``noise_std``, else the
                stream's own estimate).
            model: The stream's model if its ``g`` parameters differ from the one given
                at construction (same terms).
            zall: As in :meth:`push_chunk`.

        Returns:
            The instants [s] the replayed history decided.
        """
        if self.model is None:
            raise ValueError("this detector has no matched filter")
        *_, gpar, coef = _kernel_model(self.model if model is None else model, coefs)
        if sigma is None:
            sigma = -1.0 if self.noise_std is None else self.noise_std
        self._set_model(int(i), coef, gpar)
        self._fv[i, _M_SIGMA] = float(sigma)
        self._bank[i] = 0.0
        self._call(int(i), zall)
        return self.new(i)

    def finish(self, i: int = 0, zall=None) -> np.ndarray:
        """Decide stream ``i``'s last positions (the end of its record); the instants [s]."""
        self._call(-2 - int(i), zall)
        return self.new(i)

    def _set_model(self, i: int, coef: np.ndarray, gpar: np.ndarray) -> None:
        """Stream ``i``'s coefficients and ``g`` parameters, into its row of ``buf``."""
        oc, og = self._pi[_O_COEF], self._pi[_O_GPAR]
        self._buf[i, oc : oc + len(coef)] = coef
        self._buf[i, og : og + len(gpar)] = gpar

    def _call(self, task: int, zall) -> None:
        """One stream's start (``task = i``) or end (``-2 - i``): see :func:`detect_run`."""
        zall = self._none if zall is None else zall
        z = self._zeros
        self._check(detect_run(task, z, z, self._ones, *self._args, *self._tail, zall))


class OnlineSwitchDetector:
    """The matched filter of :func:`detect_switches` on one stream of samples.

    One :class:`StreamDetector` stream started with the given coefficients: an instant
    is reported as soon as its window has passed, positions being decided in blocks of
    half a support ``w`` (the block from ``j`` on once ``j + L + 2 w`` samples are in,
    so at most ``2 S`` after the instant); :meth:`finish` decides the positions near the
    end of the record as the batch detector does.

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
        self.coefs = dict(coefs)
        scale = float(np.max(np.abs(np.asarray(y_scale, dtype=np.float64))))
        # Noise-free records: a floor keeps the scores finite (rounding stays far below).
        self.sigma = max(float(noise_std), 1e-9 * scale)
        self.core = StreamDetector(
            1, dt, matched=MatchedSpec(model, filt), threshold=threshold, replay=0
        )
        self.L, self.w = self.core.L, self.core.w
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.core.reset()
        self.core.start(0, self.coefs, sigma=self.sigma)

    def update(self, y, u=None) -> np.ndarray:
        """Add samples; return the instants [s, from the first sample] decided by them."""
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        u = np.zeros_like(y) if u is None else np.atleast_1d(np.asarray(u, dtype=np.float64))
        self.core.push_chunk(
            np.ascontiguousarray(y[None]), np.ascontiguousarray(u[None]), np.array([len(y)])
        )
        return self.core.new(0)

    def finish(self) -> np.ndarray:
        """Decide the positions left at the end of the record (truncated templates)."""
        return self.core.finish(0)


# ----------------------------------------------------------------------- batch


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
    """The filtered residual ``sum_l c_l (s^{n_l} h) * g_l(u, y)`` at every sample (eq. 14)."""
    y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    u = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=np.float64), y.shape))
    *_, gpar, coef = _kernel_model(model, coefs)
    det = StreamDetector(1, dt, matched=MatchedSpec(model, filt), replay=0)
    det._set_model(0, coef, gpar)
    out = np.empty(len(y))
    residual_run(y, u, det._pf, det._pi, det._buf[0], det._bank[0], det._xs, out)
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
    """Detect and time the switches of a record (batch: the stream kernels on one stream).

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
    y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    u = np.zeros_like(y) if u is None else np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
    n = len(y)
    dt = (t[-1] - t[0]) / (n - 1)
    sigma = estimate_noise_std(y) if noise_std is None else float(noise_std)
    # Noise-free records: a floor keeps the scores finite (rounding stays far below).
    sigma = max(sigma, 1e-9 * float(np.max(np.abs(y))))
    det = StreamDetector(1, dt, matched=MatchedSpec(model, filt), threshold=threshold,
                         replay=0, capacity=n)  # fmt: skip
    if n < 2 * det.L + 3:
        raise ValueError(
            f"the record ({n} samples) must be longer than two filter supports ({2 * det.L})"
        )
    z = np.zeros(n)
    det.start(0, coefs, sigma=sigma, zall=z)
    det.push_chunk(y[None], u[None], np.array([n], dtype=np.int64), z)
    k = int(det.counts[0])
    # copies: finish() below writes its instants over the same outputs
    times, weights, scores = (a[0, :k].copy() for a in (det.times, det.weights, det.scores))
    det.finish(0, z)
    k2 = int(det.counts[0])
    times = np.concatenate([times, det.times[0, :k2]])
    weights = np.concatenate([weights, det.weights[0, :k2]])
    scores = np.concatenate([scores, det.scores[0, :k2]])
    return Detection(times + t[0], weights, scores, float(threshold), sigma, z)


def _event_function(kind: str, name: str, doc: str):
    """A batch event detector of ``kind`` over a whole record (:func:`_crossings`).

    The public functions below are made by it, so their one signature is written once.
    """

    def detect(
        t: np.ndarray,
        y: np.ndarray,
        half_window: float,
        *,
        noise_std: float | None = None,
        threshold: float = DEFAULT_THRESHOLD,
    ) -> np.ndarray:
        return _crossings(t, y, half_window, noise_std, threshold, kind)

    detect.__name__ = detect.__qualname__ = name
    detect.__doc__ = doc
    return detect


velocity_reversals = _event_function(
    "extremum",
    "velocity_reversals",
    r"""Instants where ``y'`` changes sign significantly (the pendulum's friction switches).

A friction jump only bends ``y''``; at the seed's noise levels no window shorter
than the dwell time sees it (measured: ``|m| / std(m)`` of 0.2-3 at the true
instants). Its instants are, by the model (eq. 36), the zeros of ``y'``: the slope
of a local line over ``+-half_window`` (std ``sigma / sqrt(sum s^2)``) is followed,
and a reversal declared where it goes from beyond ``threshold`` stds on one side to
beyond it on the other; the instant is the slope's zero crossing (linear
interpolation), the middle one if noise makes it cross several times.

Args:
    t: Sample times [s], uniform.
    y: Measured output.
    half_window: Half-width of the local fit [s].
    noise_std: Noise std of ``y``; default: estimated from ``y``.
    threshold: Significance of the slope on each side, in stds.

Returns:
    The instants [s].
""",
)

level_crossings = _event_function(
    "zero",
    "level_crossings",
    r"""Instants where ``y`` changes sign significantly (the rocking block's impacts).

As :func:`velocity_reversals`, with the local mean over ``+-half_window`` (std
``sigma / sqrt(2 L + 1)``) in place of the slope: the block's impacts are, by
Housner's law, where ``theta = 0``, and a sign change of the angle is far easier to
see than the small velocity jump.
""",
)


def _crossings(t, y, half_window, noise_std, threshold, kind):
    """The event detector over a whole record (one stream, every crossing kept)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    n = len(y)
    dt = (t[-1] - t[0]) / (n - 1)
    sigma = estimate_noise_std(y) if noise_std is None else float(noise_std)
    if n < 2 * _half_samples(half_window, dt) + 1:
        return np.array([])
    det = StreamDetector(
        1, dt, events=(kind, half_window), noise_std=sigma, threshold=threshold,
        capacity=n, queue=n // 2 + 2,
    )  # fmt: skip
    det.push_chunk(y[None], np.zeros((1, n)), np.array([n], dtype=np.int64))
    found = det.new(0)
    return np.concatenate([found, det.finish(0)]) + t[0]
