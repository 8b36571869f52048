r"""The compiled per-sample kernels of the annihilation estimator (numba).

Every computation that runs once per sample is written here once, as a numba
``@njit(cache=True)`` function over the state arrays of ``N`` independent streams (one
env: ``N = 1``; a vector env: one stream per copy; a whole record: one stream, sample
after sample). :class:`~.annihilation.AnnihilationEstimator` owns the arrays, checks the
input and calls :func:`process` (one sample of every active stream, or many samples of
one stream, by its control words), so online, batch and vector give the same numbers
by construction.

Per sample and stream (seed notation, :mod:`.annihilation`):

1. the model functions ``g_l(u, y)`` (:func:`g_value`; NaN samples held);
2. the signals ``alpha_j^{(m)} g_l`` during the modulating rise (``alpha`` tabulated
   per sample index), and the basis ``g_l, g_l cos(w t), g_l sin(w t)`` throughout;
3. one sample of the B-spline filter banks (:func:`bank_advance`, eq. 22-24: running
   box sums of 4th-order increments, each followed by its comb at the read,
   :func:`bank_tap`);
4. the pencil ``Q_p[r, j]`` (eq. 14, 26-27) as weighted sums of taps (the reversed
   Leibniz rule's weights, per stream: its known constants enter them);
5. the ``2 x 2`` minors of the square pencil in the monomials ``theta_p theta_q``
   (eq. 28) and the accumulator ``G`` of their least squares (eq. 41-42);
6. the switch gate (:mod:`.gate`): the noise std of ``y`` (median absolute 4th
   difference per support, median of the last :data:`NOISE_SUPPORTS`), the flag test
   ``||P(theta, t)||^2 > (c sigma)^2 theta~^T N theta~`` and the Gram of the accepted
   windows' entrywise equations ``P(theta, t) = 0``;
7. the estimate: the gate's linear least squares once it is ready, else the minors'
   (one unknown: the exact minimiser of the quartic, :func:`quartic_argmin`; several:
   the linear least squares in the redundant monomials, then Gauss-Newton,
   :func:`minors_solve`), its standard errors (the larger of the least squares' and,
   for the gate and the quartic, the sandwich over blocks, :func:`_fold_blocks`),
   ``gamma = ||P(theta, t)||_F`` (eq. 25) and ``zeta = alpha_1(t_k) / alpha_2(t_k)``
   (eq. 15).

Layouts. ``Q`` of one sample is flat, index ``(p R + r) J + j`` (``P + 1`` groups,
``R`` rows, ``J`` columns); the square rows ``r < R_sq`` of group ``p`` are the
``E = R_sq J`` entries from ``p R J`` on. ``G`` is kept as its upper triangle, row by
row. Rings are indexed by ``n mod depth`` with each stream's own sample index ``n``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._cache import configure

configure()  # a writable cache directory before the first @njit(cache=True) below

# ------------------------------------------------------------------ model functions

G_Y = 0  # g = y
G_ONE = 1  # g = 1
G_NEG_U = 2  # g = -u
G_U = 3  # g = u
G_SIN_Y = 4  # g = sin y
G_HOUSNER = 5  # g = sin(p0 sgn y - y) + (u / p1) cos(p0 sgn y - y), p0 = alpha, p1 = g

NOISE_SUPPORTS = 16  # supports of samples behind the gate's noise estimate
MAD = 0.6744897501960817 * math.sqrt(70.0)  # median |4th difference| / sigma, Gaussian
FAR = -(1 << 62)  # the index of "no flagged window yet"


@njit(cache=True)
def g_value(code, u, y, p0, p1):
    """The model function ``g(u, y)`` of a term, by its integer code (see the constants).

    ``p0``, ``p1``: the function's parameters (the rocking block's ``alpha`` [rad] and
    ``g`` [m/s^2] of Housner's ``f``; unused otherwise).
    """
    if code == G_Y:
        return y
    if code == G_ONE:
        return 1.0
    if code == G_NEG_U:
        return -u
    if code == G_U:
        return u
    if code == G_SIN_Y:
        return math.sin(y)
    if code == G_HOUSNER:
        s = 1.0 if y > 0 else (-1.0 if y < 0 else 0.0)
        phase = p0 * s - y
        return math.sin(phase) + (u / p1) * math.cos(phase)
    return math.nan


@njit(cache=True)
def g_array(code, u, y, p0, p1):
    """:func:`g_value` on arrays ``u``, ``y`` of one shape ``(n,)``."""
    out = np.empty(y.shape[0])
    for i in range(y.shape[0]):
        out[i] = g_value(code, u[i], y[i], p0, p1)
    return out


# ------------------------------------------------------------------ filter bank


# (-1)^m C(k, m), the comb's weights, k < 16
_COMB = np.array(
    [[(-1) ** m * math.comb(k, m) for m in range(16)] for k in range(16)], dtype=np.float64
)


INCREMENT_REACH = 3  # samples before its own that an increment reads (bank_advance)


def bank_depth(order: int, d: int, max_offset: int) -> int:
    """Ring depth of a bank of ``order`` boxes of ``d`` samples read ``max_offset`` back.

    A power of two, so that the ring index ``n mod depth`` is ``n & (depth - 1)``.
    """
    need = max(max_offset + order * d, d + INCREMENT_REACH + 1) + 1
    return 1 << (need - 1).bit_length()


def bank_shape(order: int, n_channels: int, depth: int) -> tuple[int, int, int]:
    """The shape of one stream's rings of a bank: ``(2 order + 1, depth, n_channels)``.

    Rows ``0 .. order``: the stages' values; rows ``order + 1 .. 2 order``: the
    increments of stages ``0 .. order - 1`` (:func:`bank_advance`). The channels are the
    innermost axis, so that one sample of every channel is one contiguous loop.
    """
    return (2 * order + 1, depth, n_channels)


@njit(cache=True, inline="always")
def bank_advance(ring, n, x, d, half_dt):
    r"""One sample ``n`` of every channel of a B-spline bank (:mod:`.filters`, eq. 22-24).

    Stage 0 holds the input ``x``, stage ``s + 1`` the running integral of stage ``s``
    over the last ``d`` samples: ``b_n = b_{n-1} + (inc_n - inc_{n-d})``, ``inc_m`` the
    integral over ``[t_{m-1}, t_m]``: 0 for ``m <= 0`` (the signal is zero before
    ``t = 0`` and may jump there), the trapezoid for ``m = 1, 2``, then the 4th-order
    Adams-Moulton rule ``dt / 24 (9 z_m + 19 z_{m-1} - 5 z_{m-2} + z_{m-3})`` (the cubic
    through the last 4 samples, exact for cubics). Each increment is kept in the ring
    and read back ``d`` samples later.

    Args:
        ring: One stream's rings, :func:`bank_shape`, index ``n mod depth`` (``depth`` a
            power of two, :func:`bank_depth`).
        n: The sample index.
        x: The channels' values at sample ``n``, ``(C,)``.
        d: Knot [samples].
        half_dt: ``dt / 2`` [s].
    """
    n_rows, depth, _ = ring.shape
    order = n_rows // 2
    mask = depth - 1
    i0, i1, i2, i3 = n & mask, (n - 1) & mask, (n - 2) & mask, (n - 3) & mask
    iold = (n - d) & mask  # inc_{n-d}: 0 until written (depth > d)
    n_ch = ring.shape[2]
    for c in range(n_ch):
        ring[0, i0, c] = x[c]
    w = half_dt / 12.0
    for j in range(order):
        ji = order + 1 + j
        for c in range(n_ch):  # the rule's choice is the same for every channel
            if n >= 3:
                inc = (
                    9.0 * ring[j, i0, c] + 19.0 * ring[j, i1, c] - 5.0 * ring[j, i2, c]
                    + ring[j, i3, c]
                ) * w  # fmt: skip
            elif n >= 1:
                inc = (ring[j, i0, c] + ring[j, i1, c]) * half_dt
            else:
                inc = 0.0
            ring[j + 1, i0, c] = ring[j + 1, i1, c] + (inc - ring[ji, iold, c])
            ring[ji, i0, c] = inc


@njit(cache=True, inline="always")
def bank_tap(ring, n, k, offset, c, d):
    """``((s^k h) * x_c)`` at sample ``n - offset``: the ``k``-fold comb of stage ``N - k``.

    ``s^k h = (1 - e^{-sT})^k ((1 - e^{-sT}) / s)^{N - k}`` (:mod:`.filters`): the comb
    ``sum_m (-1)^m C(k, m) b_{n - offset - m d}`` of the box sums of stage ``N - k``.
    Requires ``offset + k d < depth``.
    """
    n_rows, depth, _ = ring.shape
    mask = depth - 1
    s = n_rows // 2 - k
    total = 0.0
    j = n - offset
    for m in range(k + 1):
        total += _COMB[k, m] * ring[s, j & mask, c]
        j -= d
    return total


@njit(cache=True)
def bank_run(ring, n0, x, d, half_dt, taps, out):
    """Filter a chunk ``x`` ``(C, n)`` from sample ``n0``; ``out[t]`` ``(T, n)`` the taps.

    ``taps`` ``(T, 3)``: ``(k, offset, channel)`` of each output row.
    """
    n = x.shape[1]
    col = np.empty(x.shape[0])
    for s in range(n):
        for c in range(x.shape[0]):
            col[c] = x[c, s]
        bank_advance(ring, n0 + s, col, d, half_dt)
        for t in range(taps.shape[0]):
            out[t, s] = bank_tap(ring, n0 + s, taps[t, 0], taps[t, 1], taps[t, 2], d)


# ------------------------------------------------------------------ medians


@njit(cache=True)
def select_kth(a, lo, n, k):
    """The ``k``-th smallest of ``a[lo : lo + n]``, partitioning it in place (Wirth)."""
    left, right, k = lo, lo + n - 1, lo + k
    while left < right:
        x = a[k]
        i, j = left, right
        while i <= j:
            while a[i] < x:
                i += 1
            while x < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if j < k:
            left = i
        if k < i:
            right = j
    return a[k]


@njit(cache=True)
def median_of(a, lo, n):
    """The median of ``a[lo : lo + n]`` (``n >= 1``; reorders it), as ``numpy.median``."""
    hi = select_kth(a, lo, n, n // 2)
    if n % 2:
        return hi
    below = a[lo]  # the largest of the lower half, which the partition left below
    for t in range(lo + 1, lo + n // 2):
        below = max(below, a[t])
    return 0.5 * (below + hi)


# ------------------------------------------------------------------ small solvers


@njit(cache=True)
def quartic_argmin(g00, g01, g02, g11, g12, g22):
    """The global minimiser of ``phi^T G phi``, ``phi = (1, a, a^2)`` (one unknown).

    The real roots of the monic cubic ``f'/4`` by the trigonometric or Cardano formula,
    polished by three Newton steps each; the root of the smallest quartic. The upper
    triangle ``(g00, g01, g02, g11, g12, g22)`` is scaled by its largest entry first.
    NaN while ``G`` carries no information.
    """
    scale = max(abs(g00), abs(g01), abs(g02), abs(g11), abs(g12), abs(g22))
    if not (math.isfinite(scale) and scale > 0):
        return math.nan
    g00, g01, g02 = g00 / scale, g01 / scale, g02 / scale
    g11, g12, g22 = g11 / scale, g12 / scale, g22 / scale
    if not g22 > 1e-300:
        return math.nan
    c2 = 1.5 * g12 / g22
    c1 = 0.5 * (2 * g02 + g11) / g22
    c0 = 0.5 * g01 / g22
    p = c1 - c2 * c2 / 3.0
    q = 2.0 * c2 * c2 * c2 / 27.0 - c2 * c1 / 3.0 + c0
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    if disc > 0:
        sq = math.sqrt(disc)
        r0 = np.cbrt(-q / 2.0 + sq) + np.cbrt(-q / 2.0 - sq) - c2 / 3.0
        r1 = r2 = math.nan
        count = 1
    else:
        r = math.sqrt(max(-p / 3.0, 0.0))
        arg = 0.0 if r == 0 else max(-1.0, min(1.0, -q / (2.0 * r * r * r)))
        phi = math.acos(arg)
        r0 = 2 * r * math.cos(phi / 3.0) - c2 / 3.0
        r1 = 2 * r * math.cos((phi - 2 * math.pi) / 3.0) - c2 / 3.0
        r2 = 2 * r * math.cos((phi - 4 * math.pi) / 3.0) - c2 / 3.0
        count = 3
    best, f_best = math.nan, math.inf
    for k in range(count):
        x = r0 if k == 0 else (r1 if k == 1 else r2)
        for _ in range(3):
            d = 3 * x * x + 2 * c2 * x + c1
            if d == 0:
                break
            x -= (((x + c2) * x + c1) * x + c0) / d
        f = g00 + x * (2 * g01 + x * ((2 * g02 + g11) + x * (2 * g12 + x * g22)))
        if f < f_best or best != best:
            best, f_best = x, f
    return best


@njit(cache=True)
def solve_small(w, oa, ob, ox, k):
    """Solve ``A x = b`` (``k x k``, small) by Gaussian elimination with partial pivoting.

    The small solvers work in one flat workspace ``w`` (no allocation a sample): ``A`` is
    ``w[oa : oa + k k]`` row-major, ``b`` ``w[ob : ob + k]``, ``x`` goes to ``w[ox:]``.
    ``A`` and ``b`` are overwritten. Returns False (``x`` untouched) when ``A`` is
    singular (a zero or non-finite pivot).
    """
    for c in range(k):
        piv = c
        big = abs(w[oa + c * k + c])
        for r in range(c + 1, k):
            if abs(w[oa + r * k + c]) > big:
                big = abs(w[oa + r * k + c])
                piv = r
        if not (big > 0 and math.isfinite(big)):
            return False
        if piv != c:
            for j in range(k):
                w[oa + c * k + j], w[oa + piv * k + j] = w[oa + piv * k + j], w[oa + c * k + j]
            w[ob + c], w[ob + piv] = w[ob + piv], w[ob + c]
        for r in range(c + 1, k):
            f = w[oa + r * k + c] / w[oa + c * k + c]
            if f != 0.0:
                for j in range(c, k):
                    w[oa + r * k + j] -= f * w[oa + c * k + j]
                w[ob + r] -= f * w[ob + c]
    for c in range(k - 1, -1, -1):
        s = w[ob + c]
        for j in range(c + 1, k):
            s -= w[oa + c * k + j] * w[ox + j]
        w[ox + c] = s / w[oa + c * k + c]
    return True


def workspace_size(n_groups: int) -> int:
    """Floats of the small solvers' workspace for ``P = n_groups - 1`` unknowns."""
    P = n_groups - 1
    M = n_groups * (n_groups + 1) // 2
    return 3 * M * M + 2 * M * P + 5 * P * P + 4 * M + 8 * P + n_groups * n_groups + 8


# the small solvers' helpers are called with constant offsets: their signatures, given,
# keep numba from compiling one version per constant (Literal[int] arguments)
_OFFSETS_4 = "void(float64[::1], int64, float64[::1], int64)"
_OFFSETS_7 = "void(float64[::1], int64, int64, int64, int64, int64, int64)"


@njit(_OFFSETS_4, cache=True)
def _expand(Gu, M, w, og):
    """The symmetric ``(M, M)`` matrix of an upper triangle ``Gu``, into ``w[og:]``."""
    a = 0
    for p in range(M):
        for q in range(p, M):
            w[og + p * M + q] = Gu[a]
            w[og + q * M + p] = Gu[a]
            a += 1


@njit(cache=True)
def _phi_jac(w, oth, monos, P, ophi, ojac):
    """``phi(theta)`` (the monomials ``theta~_p theta~_q``) and ``J``, ``theta`` at ``w[oth:]``.

    ``theta~ = (1, theta)``; ``phi`` to ``w[ophi:]``, ``J`` ``(M, P)`` to ``w[ojac:]``,
    ``J[b, c] = d phi_b / d theta_c``.
    """
    M = monos.shape[0] // 2
    for b in range(M):
        p, q = monos[2 * b], monos[2 * b + 1]
        tp = 1.0 if p == 0 else w[oth + p - 1]
        tq = 1.0 if q == 0 else w[oth + q - 1]
        w[ophi + b] = tp * tq
        for c in range(P):
            w[ojac + b * P + c] = 0.0
        if p > 0:
            w[ojac + b * P + p - 1] += tq
        if q > 0:
            w[ojac + b * P + q - 1] += tp


@njit(_OFFSETS_7, cache=True)
def _at_b(w, oa, rows, ca, ob, cb, oo):
    """``O = A^T B`` in the workspace: ``A`` ``(rows, ca)``, ``B`` ``(rows, cb)``, row-major."""
    for a in range(ca):
        for c in range(cb):
            s = 0.0
            for r in range(rows):
                s += w[oa + r * ca + a] * w[ob + r * cb + c]
            w[oo + a * cb + c] = s


@njit(cache=True)
def _newton_matrix(w, monos, P, ogphi, oH, oN):
    """Newton's matrix of ``phi^T g phi`` (halved) into ``w[oN:]``; whether it is positive definite.

    ``J^T g J`` (at ``w[oH:]``) plus the second-order term ``sum_b (g phi)_b d2 phi_b``:
    ``phi_b = theta~_p theta~_q`` has the constant second derivatives 1 at ``(p, q)`` and
    ``(q, p)`` (2 at ``(p, p)``). Gauss-Newton alone converges linearly where the
    residual ``g phi`` is not zero (noisy data); Newton's step quadratically. Tested by
    the pivots of its elimination (a copy, ``w[oN + P P:]``).
    """
    for e in range(P * P):
        w[oN + e] = w[oH + e]
    for b in range(monos.shape[0] // 2):
        p, q = monos[2 * b], monos[2 * b + 1]
        if p > 0 and q > 0:
            w[oN + (p - 1) * P + q - 1] += w[ogphi + b]
            w[oN + (q - 1) * P + p - 1] += w[ogphi + b]
    oc = oN + P * P
    for e in range(P * P):
        w[oc + e] = w[oN + e]
    return _pivots_above(w, oc, P, 0.0)


@njit("boolean(float64[::1], int64, int64, float64)", cache=True)
def _pivots_above(w, oa, P, tol):
    """Whether every pivot of ``w[oa:]``'s elimination (``(P, P)``, in place) exceeds ``tol``.

    No pivoting: with ``tol = 0`` this is the test of positive definiteness.
    """
    for c in range(P):
        piv = w[oa + c * P + c]
        if not piv > tol:
            return False
        for r in range(c + 1, P):
            f = w[oa + r * P + c] / piv
            for j in range(c, P):
                w[oa + r * P + j] -= f * w[oa + c * P + j]
    return True


@njit(cache=True)
def minors_solve(Gu, monos, lin_index, n_eq, theta, se, w):
    """Minimise ``phi(theta)^T G phi(theta)`` over several unknowns (eq. 41-42).

    The linear least squares in the redundant vector of monomials (``phi_00 = 1``
    fixed), then up to 8 Newton steps on the quartic (Gauss-Newton's where the Hessian
    is not positive definite; stopping at a singular step or at a step below rounding),
    on ``G`` scaled by its largest entry. Standard errors
    ``sqrt(diag((J^T G J)^-1) f / n_eq)`` (inf where the normal matrix is singular).

    Args:
        Gu: Upper triangle of ``G``.
        monos: ``(2 M,)`` the monomial index pairs ``(p, q)``, flat, ``(0, 0)`` first.
        lin_index: ``(P,)`` the index, among monomials ``1..M-1``, of ``(0, p + 1)``.
        n_eq: Equations less unknowns.
        theta: ``(P,)`` out (NaN where ``G`` holds no information).
        se: ``(P,)`` out.
        w: The workspace (:func:`workspace_size` floats).
    """
    M = monos.shape[0] // 2
    P = theta.shape[0]
    m1 = M - 1
    # the workspace: G, g (M, M); A (M-1, M-1), b, x; theta; phi, g phi; J, g J (M, P);
    # H, the normal matrix (P, P); the gradient, the step; the inverse's scratch
    oG = 0
    og = oG + M * M
    oA = og + M * M
    ob = oA + m1 * m1
    ox = ob + m1
    oth = ox + m1
    ophi = oth + P
    ogphi = ophi + M
    ojac = ogphi + M
    ogj = ojac + M * P
    oH = ogj + M * P
    ogr = oH + P * P
    ost = ogr + P
    oN = ost + P  # Newton's matrix, then its factor (P, P) twice
    otail = oN + 2 * P * P
    _expand(Gu, M, w, oG)
    scale = 0.0
    for v in Gu:
        scale = max(scale, abs(v))
    for p in range(P):
        theta[p] = math.nan
        se[p] = math.inf
    if not (math.isfinite(scale) and scale > 0):
        return
    for e in range(M * M):
        w[og + e] = w[oG + e] / scale
    for r in range(1, M):
        w[ob + r - 1] = -w[og + r * M]
        for c in range(1, M):
            w[oA + (r - 1) * m1 + c - 1] = w[og + r * M + c]
    if not solve_small(w, oA, ob, ox, m1):
        return
    for p in range(P):
        w[oth + p] = w[ox + lin_index[p]]
    for _ in range(8):
        _phi_jac(w, oth, monos, P, ophi, ojac)
        _at_b(w, og, M, M, ophi, 1, ogphi)  # g is symmetric: g^T phi = g phi
        _at_b(w, og, M, M, ojac, P, ogj)
        _at_b(w, ojac, M, P, ogphi, 1, ogr)
        _at_b(w, ojac, M, P, ogj, P, oH)
        # Newton's step where its matrix is positive definite, else Gauss-Newton's
        oS = oN if _newton_matrix(w, monos, P, ogphi, oH, oN) else oH
        if not solve_small(w, oS, ogr, ost, P):
            break
        small = True
        for a in range(P):
            w[oth + a] -= w[ost + a]
            small = small and abs(w[ost + a]) <= 1e-15 * max(1.0, abs(w[oth + a]))
        if small:  # converged to rounding: further steps change nothing
            break
    for p in range(P):
        theta[p] = w[oth + p]
    _phi_jac(w, oth, monos, P, ophi, ojac)
    _at_b(w, oG, M, M, ophi, 1, ogphi)
    f = 0.0
    for r in range(M):
        f += w[ophi + r] * w[ogphi + r]
    _at_b(w, oG, M, M, ojac, P, ogj)
    _at_b(w, ojac, M, P, ogj, P, oH)  # the normal matrix J^T G J
    _diag_inverse(w, oH, P, f / n_eq, se, otail, -1)


RANK_TOL = 1e-9  # least pivot of a unit-diagonal normal matrix that is not singular


@njit("void(float64[::1], int64, int64, float64, float64[::1], int64, int64)", cache=True)
def _diag_inverse(w, on, P, var, se, ow, ob):
    """``se_a = sqrt(max((N^-1)_aa var, 0))``, ``N`` ``(P, P)`` at ``w[on:]``; inf if singular.

    With ``ob >= 0`` (-1: none) the larger of that and the sandwich ``(N^-1 B N^-1)_aa``, ``B``
    ``(P, P)`` at ``w[ob:]``. ``w[ow : ow + P P + 2 P]`` is scratch.
    """
    oA, oe, ocol = ow, ow + P * P, ow + P * P + P
    # N scaled to a unit diagonal: a pivot of its elimination below RANK_TOL is a rank
    # deficiency (e.g. the ball's input constant over every window used: g and 1/m
    # enter alike), which rounding would otherwise turn into a zero standard error
    for r in range(P):
        for c in range(P):
            den = math.sqrt(abs(w[on + r * P + r] * w[on + c * P + c]))
            w[oA + r * P + c] = w[on + r * P + c] / den if den > 0 else 0.0
    if not _pivots_above(w, oA, P, RANK_TOL):
        for k in range(P):
            se[k] = math.inf
        return
    for a in range(P):
        for r in range(P):
            w[oe + r] = 0.0
            for c in range(P):
                w[oA + r * P + c] = w[on + r * P + c]
        w[oe + a] = 1.0
        if not solve_small(w, oA, oe, ocol, P):
            for c in range(P):
                se[c] = math.inf
            return
        v = w[ocol + a] * var
        if ob >= 0:
            sw = 0.0
            for r in range(P):
                for c in range(P):
                    sw += w[ocol + r] * w[ob + r * P + c] * w[ocol + c]
            v = max(v, sw)
        se[a] = math.sqrt(max(v, 0.0))


# ------------------------------------------------------------------ the state arenas
#
# A call from Python unboxes every argument (about 0.1 us per array) and a reshape in
# compiled code costs a library call, so the estimator's arrays (but the two filter
# rings) live in two flat arenas, one of int64 and one of float64, each array a 1-D
# slice at a known offset (the layout, in the int arena's header: :func:`arenas`);
# multi-dimensional arrays are indexed by hand, C order.

INT_ARRAYS = (
    "n", "n_missing", "g_nacc", "g_last", "g_ntail", "g_nblock", "g_nmed", "ident",
    "gated", "g_code", "f_label", "f_j", "f_m", "b_label", "b_trig", "f_taps", "b_taps",
    "f_cq", "f_ct", "b_cq", "b_ct", "minors", "monos", "lin_index", "scalars", "in_active",
)  # fmt: skip
FLOAT_ARRAYS = (
    "last_y", "last_u", "G", "f_w", "b_w", "g_acc", "g_pend", "g_tail", "g_block",
    "g_med", "g_sigma", "g_theta", "g_limit", "theta", "se", "value", "rel", "gamma",
    "zeta", "g_par", "alpha_tab", "omega", "power", "noise_gram", "fscalars", "w_q",
    "w_gv", "w_xb", "w_xf", "w_tv", "w_th", "w_ss", "w_v", "w_thp", "w_trig", "w_med",
    "w_solve", "out", "blk_G", "T_G", "blk_gate", "T_gate", "w_blk", "in_y", "in_u",
)  # fmt: skip
# the int scalars, in order
INT_SCALARS = (
    "d", "n_switch", "min_samples", "f_nsq", "b_nsq", "f_csq", "b_csq", "n_groups",
    "n_rows", "n_sq", "n_cols", "gate_on", "gate_S", "gate_lag", "gate_min", "top1",
    "blk_L", "positive",
)  # fmt: skip
FLOAT_SCALARS = ("half_dt", "rtol", "dt", "c2")


_FL = 2 * len(INT_ARRAYS)  # the int arena's header: the int layout, then the float one
_CTL = _FL + 2 * len(FLOAT_ARRAYS)  # then the control words
CONTROL = ("mode", "every", "diag")  # what :func:`process` does (its doc)
HEADER = _CTL + len(CONTROL)  # ints before the first int array


def arenas(ints: dict, floats: dict) -> tuple:
    """Pack the estimator's arrays into the two flat arenas of :func:`process`.

    Args:
        ints: Every name of :data:`INT_ARRAYS`, its array (int64).
        floats: Every name of :data:`FLOAT_ARRAYS`, its array (float64).

    Returns:
        ``(ia, fa, int_views, float_views)``: the arenas and ``{name: view}``, numpy
        views of the arrays' own shapes into them. ``ia`` starts with the header: the
        offset and size of each int array, of each float array, then the control words
        (:data:`CONTROL`, set to one sample of each stream: 0, 1, 0).
    """
    shapes_i = [np.shape(ints[name]) for name in INT_ARRAYS]
    shapes_f = [np.shape(floats[name]) for name in FLOAT_ARRAYS]
    sizes_i = [int(np.prod(shape, dtype=np.int64)) for shape in shapes_i]
    sizes_f = [int(np.prod(shape, dtype=np.int64)) for shape in shapes_f]
    ia = np.zeros(HEADER + sum(sizes_i), dtype=np.int64)
    fa = np.zeros(max(sum(sizes_f), 1), dtype=np.float64)
    ia[_CTL : _CTL + 3] = 0, 1, 0
    views: list[dict] = [{}, {}]
    for k, (names, shapes, sizes, flat, base, start) in enumerate(
        (
            (INT_ARRAYS, shapes_i, sizes_i, ia, 0, HEADER),
            (FLOAT_ARRAYS, shapes_f, sizes_f, fa, _FL, 0),
        )
    ):
        source = ints if k == 0 else floats
        off = start
        for j, name in enumerate(names):
            ia[base + 2 * j : base + 2 * j + 2] = off, sizes[j]
            view = flat[off : off + sizes[j]].reshape(shapes[j])
            view[...] = source[name]
            views[k][name] = view
            off += sizes[j]
    return ia, fa, views[0], views[1]


def control(ia: np.ndarray) -> np.ndarray:
    """The control words of an int arena (:data:`CONTROL`), a writable view."""
    return ia[_CTL:HEADER]


# ------------------------------------------------------------------ one sample


@njit(inline="always")
def _add_taps(ring, n, d, ia, fa, o_taps, n_taps, o_cq, o_ct, n_comb, o_w, o_tv, o_q):
    """``Q[cq] += w (s^k h)(t - offset) * x_c`` (eq. 22-24): a bank's taps, then their sums.

    ``ia[o_taps:]``: ``(k, offset, channel)`` of each tap; ``ia[o_cq:]``, ``ia[o_ct:]``,
    ``fa[o_w:]``: each combination's entry of ``Q``, tap and weight.
    """
    for k in range(n_taps):
        t = o_taps + 3 * k
        fa[o_tv + k] = bank_tap(ring, n, ia[t], ia[t + 1], ia[t + 2], d)
    for k in range(n_comb):
        fa[o_q + ia[o_cq + k]] += fa[o_w + k] * fa[o_tv + ia[o_ct + k]]


@njit(cache=True)
def process(ia, fa, f_ring, b_ring, rec):
    """Samples through the steps 1-7 of the module doc, one after the other.

    The one compiled entry of the estimator (the single, vector and batch paths call it
    from Python: a compiled wrapper around it would be optimised and compiled again with
    all of it inside). The arrays are read and written in the arenas at their offsets
    (:func:`arenas`): a view or an unpacked array costs a reference count increment and
    decrement each (measured: 3 us for the estimator's ~60 arrays, the cost of several
    samples), and each argument of a call from Python about 0.1 us to unbox, so the
    one-sample inputs are in the arenas too. The header's control words
    (:data:`CONTROL`) say what to do:

    * ``mode`` 0: one sample of each stream ``k`` that ``in_active[k]`` marks
      (``in_y[k]``, ``in_u[k]``; the estimate after each);
    * ``mode`` 1: the samples of stream 0 in the rows of ``rec``, in order (the estimate
      at the sample indices that ``every`` divides and at the last, written to ``rec``);
    * ``diag`` (``mode`` 1): also build the rows of the rectangular pencil and
      ``gamma``, ``zeta`` at every sample.

    Samples: the output (NaN: held at the previous one, 0 before the first) and the
    input (NaN: held).

    Args:
        ia: The int arena: its header (the layouts of both arenas, the control words),
            then :data:`INT_ARRAYS`.
        fa: The float arena (:data:`FLOAT_ARRAYS`).
        f_ring: The rings of the rise's bank, ``(N, *bank_shape(N_filter, C_full, depth))``.
        b_ring: The rings of the basis bank, ``(N, *bank_shape(N_filter, C_basis, depth))``
            (apart from the rise's: it alone is read after the rise, and 256 streams'
            rings of both in one array cost a third more a sample, measured).
        rec: ``mode`` 1: ``(n, 2 + P + 2 (+ n_groups R J with diag))``, per sample ``y``,
            ``u`` (read), then ``theta``, ``gamma``, ``zeta`` (and the pencil ``Q``)
            (written); ``mode`` 0: unused.
    """
    # offsets and sizes of the arrays in the arenas (no views: no reference counting)
    o_n_arr = ia[0]
    o_n_missing = ia[2]
    o_g_nacc = ia[4]
    o_g_last = ia[6]
    o_g_ntail = ia[8]
    o_g_nblock = ia[10]
    o_g_nmed = ia[12]
    o_ident = ia[14]
    o_gated = ia[16]
    o_g_code = ia[18]
    s_g_code = ia[19]
    o_f_label = ia[20]
    s_f_label = ia[21]
    o_f_j = ia[22]
    o_f_m = ia[24]
    o_b_label = ia[26]
    s_b_label = ia[27]
    o_b_trig = ia[28]
    o_f_taps = ia[30]
    s_f_taps = ia[31]
    o_b_taps = ia[32]
    s_b_taps = ia[33]
    o_f_cq = ia[34]
    s_f_cq = ia[35]
    o_f_ct = ia[36]
    o_b_cq = ia[38]
    s_b_cq = ia[39]
    o_b_ct = ia[40]
    o_minors = ia[42]
    s_minors = ia[43]
    o_monos = ia[44]
    s_monos = ia[45]
    o_lin_index = ia[46]
    s_lin_index = ia[47]
    o_sc = ia[48]
    o_last_y = ia[_FL + 0]
    o_last_u = ia[_FL + 2]
    o_Gu = ia[_FL + 4]
    o_f_w = ia[_FL + 6]
    o_b_w = ia[_FL + 8]
    o_g_acc = ia[_FL + 10]
    o_g_pend = ia[_FL + 12]
    o_g_tail = ia[_FL + 14]
    o_g_block = ia[_FL + 16]
    o_g_med = ia[_FL + 18]
    o_g_sigma = ia[_FL + 20]
    o_g_theta = ia[_FL + 22]
    o_g_limit = ia[_FL + 24]
    o_theta = ia[_FL + 26]
    o_se = ia[_FL + 28]
    o_value = ia[_FL + 30]
    o_rel = ia[_FL + 32]
    o_gamma = ia[_FL + 34]
    o_zeta = ia[_FL + 36]
    o_g_par = ia[_FL + 38]
    o_alpha_tab = ia[_FL + 40]
    o_omega = ia[_FL + 42]
    s_omega = ia[_FL + 43]
    o_power = ia[_FL + 44]
    o_noise_gram = ia[_FL + 46]
    o_fsc = ia[_FL + 48]
    o_q = ia[_FL + 50]
    s_q = ia[_FL + 51]
    o_gv = ia[_FL + 52]
    o_xb = ia[_FL + 54]
    s_xb = ia[_FL + 55]
    o_xf = ia[_FL + 56]
    s_xf = ia[_FL + 57]
    o_tv = ia[_FL + 58]
    o_th = ia[_FL + 60]
    o_ss = ia[_FL + 62]
    o_v = ia[_FL + 64]
    o_th_prev = ia[_FL + 66]
    o_trig = ia[_FL + 68]
    o_w_med = ia[_FL + 70]
    o_w_solve = ia[_FL + 72]
    o_out = ia[_FL + 74]
    s_w_solve = ia[_FL + 73]
    o_blk_G = ia[_FL + 76]
    o_T_G = ia[_FL + 78]
    o_blk_gate = ia[_FL + 80]
    o_T_gate = ia[_FL + 82]
    o_w_blk = ia[_FL + 84]
    o_in_active = ia[50]
    o_in_y = ia[_FL + 86]
    s_in_y = ia[_FL + 87]
    o_in_u = ia[_FL + 88]
    mode, every, diag = ia[_CTL], ia[_CTL + 1], ia[_CTL + 2] != 0
    xb = fa[o_xb : o_xb + s_xb]
    xf = fa[o_xf : o_xf + s_xf]
    d, n_switch, min_samples = ia[o_sc + 0], ia[o_sc + 1], ia[o_sc + 2]
    f_nsq, b_nsq, f_csq, b_csq = ia[o_sc + 3], ia[o_sc + 4], ia[o_sc + 5], ia[o_sc + 6]
    n_groups, n_rows, n_sq, n_cols = ia[o_sc + 7], ia[o_sc + 8], ia[o_sc + 9], ia[o_sc + 10]
    gate_on, gate_S, gate_lag, gate_min, top1 = (
        ia[o_sc + 11] != 0,
        ia[o_sc + 12],
        ia[o_sc + 13],
        ia[o_sc + 14],
        ia[o_sc + 15],
    )
    blk_L = ia[o_sc + 16]
    positive = ia[o_sc + 17] != 0  # every unknown a positive constant
    half_dt, rtol, dt, c2 = fa[o_fsc + 0], fa[o_fsc + 1], fa[o_fsc + 2], fa[o_fsc + 3]
    P = n_groups - 1
    E = n_sq * n_cols
    RJ = n_rows * n_cols
    n_lab = s_g_code
    M = s_monos // 2
    mG = M * (M + 1) // 2
    n_pairs = n_groups * (n_groups + 1) // 2
    width = n_groups * E
    mc = P * n_groups  # the entries (p >= 1, q) of a block's gate Gram (its score's)
    mTc = mc * (mc + 1) // 2
    mTG = mG * (mG + 1) // 2
    n_steps = s_in_y if mode == 0 else rec.shape[0]
    for kk in range(n_steps):
        if mode == 0:
            if ia[o_in_active + kk] == 0:
                continue
            i = kk
            solve = True
            y = fa[o_in_y + kk]
            u = fa[o_in_u + kk]
        else:
            i = 0
            solve = (ia[o_n_arr + 0] % every == 0) or kk == n_steps - 1
            y = rec[kk, 0]
            u = rec[kk, 1]
        n = ia[o_n_arr + i]
        if n > 0 and n % blk_L == 0:  # a block of the standard errors' scores ends
            _fold_blocks(fa, i, P, n_groups, mG, mc, o_Gu, o_blk_G, o_T_G, o_g_acc, o_blk_gate,
                         o_T_gate, gate_on)  # fmt: skip
        # 1. the held samples and the model functions
        if not math.isfinite(y):
            ia[o_n_missing + i] += 1
            y = 0.0 if math.isnan(fa[o_last_y + i]) else fa[o_last_y + i]
        if not math.isfinite(u):
            u = fa[o_last_u + i]
        fa[o_last_y + i] = y
        fa[o_last_u + i] = u
        for lab in range(n_lab):
            o = 2 * (i * n_lab + lab)
            fa[o_gv + lab] = g_value(ia[o_g_code + lab], u, y, fa[o_g_par + o], fa[o_g_par + o + 1])
        t = n * dt
        # 2-4. the banks and the pencil (eq. 14, 22-27); trig[2 f], trig[2 f + 1]: the
        # cosine and sine of frequency f, trig[-1] = 1 (b_trig indexes them)
        n_freq = s_omega
        for f in range(n_freq):
            fa[o_trig + 2 * f] = math.cos(fa[o_omega + f] * t)
            fa[o_trig + 2 * f + 1] = math.sin(fa[o_omega + f] * t)
        fa[o_trig + 2 * n_freq] = 1.0
        for e in range(s_q):
            fa[o_q + e] = 0.0
        for c in range(s_b_label):
            xb[c] = fa[o_trig + ia[o_b_trig + c]] * fa[o_gv + ia[o_b_label + c]]
        ring_b = b_ring[i]
        bank_advance(ring_b, n, xb, d, half_dt)
        if n < n_switch:
            n_cols_t = n_cols * top1
            for c in range(s_f_label):
                xf[c] = (
                    fa[o_alpha_tab + n * n_cols_t + ia[o_f_j + c] * top1 + ia[o_f_m + c]]
                    * fa[o_gv + ia[o_f_label + c]]
                )
            ring_f = f_ring[i]
            bank_advance(ring_f, n, xf, d, half_dt)
            n_taps = s_f_taps // 3 if diag else f_nsq
            n_comb = s_f_cq if diag else f_csq
            ow = o_f_w + i * s_f_cq
            _add_taps(ring_f, n, d, ia, fa, o_f_taps, n_taps, o_f_cq, o_f_ct, n_comb, ow, o_tv, o_q)
        else:
            n_taps = s_b_taps // 3 if diag else b_nsq
            n_comb = s_b_cq if diag else b_csq
            ow = o_b_w + i * s_b_cq
            _add_taps(ring_b, n, d, ia, fa, o_b_taps, n_taps, o_b_cq, o_b_ct, n_comb, ow, o_tv, o_q)
        oG = o_Gu + i * mG
        # the minors' estimate before this sample, for the gate's refresh
        refresh = gate_on and n % gate_S == 0
        if refresh:
            # the minors' estimate before this sample (finite, else 0), the gate's test
            if P == 1:
                x = quartic_argmin(
                    fa[oG], fa[oG + 1], fa[oG + 2], fa[oG + 3], fa[oG + 4], fa[oG + 5]
                )
                fa[o_th_prev] = x
            else:
                minors_solve(
                    fa[oG : oG + mG],
                    ia[o_monos : o_monos + s_monos],
                    ia[o_lin_index : o_lin_index + s_lin_index],
                    1.0,
                    fa[o_th_prev : o_th_prev + P],
                    fa[o_ss : o_ss + P],
                    fa[o_w_solve : o_w_solve + s_w_solve],
                )
            for p in range(P):
                if not math.isfinite(fa[o_th_prev + p]):
                    fa[o_th_prev + p] = 0.0
        # 5. the minors and G (eq. 28, 41-42)
        for mi in range(s_minors // 4):
            r1, r2, c1, c2_ = (
                ia[o_minors + 4 * mi],
                ia[o_minors + 4 * mi + 1],
                ia[o_minors + 4 * mi + 2],
                ia[o_minors + 4 * mi + 3],
            )
            a11, a22 = r1 * n_cols + c1, r2 * n_cols + c2_
            a12, a21 = r1 * n_cols + c2_, r2 * n_cols + c1
            for b in range(M):
                o1, o2 = ia[o_monos + 2 * b] * RJ, ia[o_monos + 2 * b + 1] * RJ
                if o1 == o2:
                    fa[o_v + b] = (
                        fa[o_q + o1 + a11] * fa[o_q + o1 + a22]
                        - fa[o_q + o1 + a12] * fa[o_q + o1 + a21]
                    )
                else:
                    fa[o_v + b] = (
                        fa[o_q + o1 + a11] * fa[o_q + o2 + a22]
                        + fa[o_q + o2 + a11] * fa[o_q + o1 + a22]
                        - fa[o_q + o1 + a12] * fa[o_q + o2 + a21]
                        - fa[o_q + o2 + a12] * fa[o_q + o1 + a21]
                    )
            a = 0
            for b1 in range(M):
                vb = fa[o_v + b1]
                for b2 in range(b1, M):
                    fa[oG + a] += vb * fa[o_v + b2]
                    a += 1
        # 6. the switch gate (:mod:`.gate`)
        if gate_on:
            if refresh:
                # close the support's block of |4th differences|; refresh sigma and theta
                nb = ia[o_g_nblock + i]
                if nb > 0:
                    ob = o_g_block + i * gate_S
                    # the block is emptied below: its median may reorder it
                    fa[o_g_med + i * NOISE_SUPPORTS + ia[o_g_nmed + i] % NOISE_SUPPORTS] = (
                        median_of(fa, ob, nb)
                    )
                    ia[o_g_nmed + i] += 1
                ia[o_g_nblock + i] = 0
                km = min(ia[o_g_nmed + i], NOISE_SUPPORTS)
                if km > 0:
                    om = o_g_med + i * NOISE_SUPPORTS
                    for r in range(km):  # a copy: the ring keeps its order
                        fa[o_w_med + r] = fa[om + r]
                    sigma = median_of(fa, o_w_med, km) / MAD
                else:
                    sigma = math.nan
                fa[o_g_sigma + i] = sigma
                quad = 0.0
                for p in range(n_groups):
                    tp = 1.0 if p == 0 else fa[o_th_prev + p - 1]
                    for r in range(n_groups):
                        tr = 1.0 if r == 0 else fa[o_th_prev + r - 1]
                        quad += tp * fa[o_noise_gram + p * n_groups + r] * tr
                for p in range(P):
                    fa[o_g_theta + i * P + p] = fa[o_th_prev + p]
                fa[o_g_limit + i] = c2 * sigma * sigma * quad
            # the flag test on ||P(theta, t)||^2
            g2 = 0.0
            for e in range(E):
                pv = fa[o_q + e]
                for p in range(P):
                    pv += fa[o_g_theta + i * P + p] * fa[o_q + (p + 1) * RJ + e]
                g2 += pv * pv
            if not g2 <= fa[o_g_limit + i]:
                ia[o_g_last + i] = n
            # the window decided now (lag samples old), then this one joins the pending ring
            po = o_g_pend + (i * gate_lag + n % gate_lag) * width
            if n >= gate_lag and ia[o_g_last + i] < n - 2 * gate_lag:
                a = 0
                for p in range(n_groups):
                    for r in range(p, n_groups):
                        acc = 0.0
                        for e in range(E):
                            acc += fa[po + p * E + e] * fa[po + r * E + e]
                        fa[o_g_acc + i * n_pairs + a] += acc
                        a += 1
                ia[o_g_nacc + i] += 1
            for p in range(n_groups):
                for e in range(E):
                    fa[po + p * E + e] = fa[o_q + p * RJ + e]
            # the 4th difference of the held samples
            nt = ia[o_g_ntail + i]
            ot = o_g_tail + 4 * i
            if nt >= 4:
                nb = ia[o_g_nblock + i]
                if nb < gate_S:
                    fa[o_g_block + i * gate_S + nb] = abs(
                        y - 4.0 * fa[ot + (nt - 1) % 4] + 6.0 * fa[ot + (nt - 2) % 4]
                        - 4.0 * fa[ot + (nt - 3) % 4] + fa[ot + (nt - 4) % 4]
                    )  # fmt: skip
                    ia[o_g_nblock + i] = nb + 1
            fa[ot + nt % 4] = y
            ia[o_g_ntail + i] = nt + 1
        ia[o_n_arr + i] = n + 1
        # 7. the estimate
        if solve:
            ready = gate_on and ia[o_g_nacc + i] >= gate_min
            ia[o_gated + i] = 1 if ready else 0
            if ready:
                oa = o_g_acc + i * n_pairs
                ob = o_blk_gate + i * n_pairs
                ot = o_T_gate + i * mTc
                for a in range(n_pairs):  # the current block's Gram: acc less its start
                    fa[o_w_blk + a] = fa[oa + a] - fa[ob + a]
                _gate_solve(
                    fa[oa : oa + n_pairs],
                    ia[o_g_nacc + i],
                    n_groups,
                    E,
                    fa[o_th : o_th + P],
                    fa[o_ss : o_ss + P],
                    fa[o_w_solve : o_w_solve + s_w_solve],
                    fa[o_w_blk : o_w_blk + n_pairs],
                    fa[ot : ot + mTc],
                )
            elif P == 1:
                g0, g1, g2, g3, g4, g5 = (
                    fa[oG],
                    fa[oG + 1],
                    fa[oG + 2],
                    fa[oG + 3],
                    fa[oG + 4],
                    fa[oG + 5],
                )
                x = quartic_argmin(g0, g1, g2, g3, g4, g5)
                fa[o_th + 0] = x
                n_eq = max((n + 1) * (s_minors // 4) - 1, 1)
                fa[o_ss + 0] = math.inf
                if x == x:
                    f = g0 + x * (2 * g1 + x * ((2 * g2 + g3) + x * (2 * g4 + x * g5)))
                    normal = g3 + x * (4 * g4 + 4 * x * g5)
                    if normal != 0:
                        var = (f / n_eq) / normal
                        # the blocks' scores m'^T G_b m (m = (1, x, x^2)), their sum of
                        # squares over the normal squared: the sandwich variance
                        w1, w2, w3, w4, w5 = 1.0, 2.0 * x, x, 3.0 * x * x, 2.0 * x * x * x
                        ob = o_blk_G + i * mG  # G at the current block's start
                        s_cur = (w1 * (g1 - fa[ob + 1]) + w2 * (g2 - fa[ob + 2])
                                 + w3 * (g3 - fa[ob + 3]) + w4 * (g4 - fa[ob + 4])
                                 + w5 * (g5 - fa[ob + 5]))  # fmt: skip
                        ot = o_T_G + i * mTG
                        wv = (0.0, w1, w2, w3, w4, w5)
                        bsum = s_cur * s_cur
                        a = 0
                        for e1 in range(6):
                            for e2 in range(e1, 6):
                                term = wv[e1] * wv[e2] * fa[ot + a]
                                bsum += term if e1 == e2 else 2.0 * term
                                a += 1
                        var = max(var, bsum / (normal * normal))
                        if math.isfinite(var):
                            fa[o_ss + 0] = math.sqrt(max(var, 0.0))
            else:
                n_eq = max((n + 1) * (s_minors // 4) - P, 1)
                minors_solve(
                    fa[oG : oG + mG],
                    ia[o_monos : o_monos + s_monos],
                    ia[o_lin_index : o_lin_index + s_lin_index],
                    float(n_eq),
                    fa[o_th : o_th + P],
                    fa[o_ss : o_ss + P],
                    fa[o_w_solve : o_w_solve + s_w_solve],
                )
            ok = n + 1 >= min_samples
            for p in range(P):
                x = fa[o_th + p]
                fa[o_theta + i * P + p] = x
                fa[o_se + i * P + p] = fa[o_ss + p]
                r = (fa[o_ss + p] / abs(x) if x != 0 else math.inf) * abs(fa[o_power + p])
                fa[o_rel + i * P + p] = r
                if fa[o_power + p] == 1.0:
                    fa[o_value + i * P + p] = x
                elif x == 0:
                    fa[o_value + i * P + p] = math.inf
                else:
                    fa[o_value + i * P + p] = x ** fa[o_power + p]
                ok = ok and math.isfinite(x) and r < rtol and (x > 0 or not positive)
            ia[o_ident + i] = 1 if ok else 0
        # gamma and zeta of P(theta, t) on the square rows (eq. 25, 15)
        if solve or diag:
            sq = 0.0
            den = 0.0
            cross = 0.0
            p0 = 0.0
            for r in range(n_sq):
                for j in range(n_cols):
                    e = r * n_cols + j
                    pv = fa[o_q + e]
                    for p in range(P):
                        x = fa[o_theta + i * P + p]
                        if x == x:
                            pv += x * fa[o_q + (p + 1) * RJ + e]
                    sq += pv * pv
                    if j == 0:
                        p0 = pv
                    elif j == 1:
                        den += pv * pv
                        cross += p0 * pv
            fa[o_gamma + i] = math.sqrt(sq)
            fa[o_zeta + i] = cross / den if (sq > 0 and den != 0) else math.nan
        # the stream's estimate as one row (what a single stream's caller reads at once):
        # values, rel. standard errors, gamma, zeta, identifiable, gated, n, n_missing
        orow = o_out + i * (2 * P + 6)
        for p in range(P):
            fa[orow + p] = fa[o_value + i * P + p]
            fa[orow + P + p] = fa[o_rel + i * P + p]
        fa[orow + 2 * P] = fa[o_gamma + i]
        fa[orow + 2 * P + 1] = fa[o_zeta + i]
        fa[orow + 2 * P + 2] = ia[o_ident + i]
        fa[orow + 2 * P + 3] = ia[o_gated + i]
        fa[orow + 2 * P + 4] = ia[o_n_arr + i]
        fa[orow + 2 * P + 5] = ia[o_n_missing + i]
        if mode == 1:
            for p in range(P):
                rec[kk, 2 + p] = fa[o_theta + p]
            if diag:
                rec[kk, P + 2] = fa[o_gamma + 0]
                rec[kk, P + 3] = fa[o_zeta + 0]
                for e in range(s_q):
                    rec[kk, P + 4 + e] = fa[o_q + e]


@njit(cache=True)
def _fold_blocks(fa, i, P, ng, mG, mc, o_G, o_blk_G, o_T_G, o_acc, o_blk_gate, o_T_gate,
                 gate_on):  # fmt: skip
    """Close stream ``i``'s block (``blk_L`` samples) for the sandwich standard errors.

    The equations of nearby samples share noise (each filters a whole support), so the
    least squares' standard errors, which take them as independent, are too small.
    Sums over blocks much longer than a support are nearly independent: the sum over
    blocks of the products of the blocks' scores estimates the scores' covariance
    (batch means). A score is linear (the gate: ``C_b[p, :] (1, theta)``) or cubic (one
    unknown's quartic: ``m'^T G_b m``) in the block's Gram, so the products of the
    Gram's entries are summed here and the score is formed at the solve, at the final
    ``theta``: ``T_G += G_b G_b^T`` (``P = 1``), ``T_gate += c c^T`` with
    ``c = (C_b[p, q])_{p >= 1, q}``. A block's Gram is the running one less its value at
    the block's start (``blk_G``, ``blk_gate``: no cost a sample), which then moves on.
    """
    if P == 1:
        og = o_G + i * mG
        ob = o_blk_G + i * mG
        ot = o_T_G + i * (mG * (mG + 1) // 2)
        a = 0
        for e1 in range(mG):
            d1 = fa[og + e1] - fa[ob + e1]
            for e2 in range(e1, mG):
                fa[ot + a] += d1 * (fa[og + e2] - fa[ob + e2])
                a += 1
        for e in range(mG):
            fa[ob + e] = fa[og + e]
    if gate_on:
        n_pairs = ng * (ng + 1) // 2
        oa = o_acc + i * n_pairs
        ob = o_blk_gate + i * n_pairs
        ot = o_T_gate + i * (mc * (mc + 1) // 2)
        a = 0
        for e1 in range(mc):
            k1 = _upper(ng, e1 // ng + 1, e1 % ng)
            d1 = fa[oa + k1] - fa[ob + k1]
            for e2 in range(e1, mc):
                k2 = _upper(ng, e2 // ng + 1, e2 % ng)
                fa[ot + a] += d1 * (fa[oa + k2] - fa[ob + k2])
                a += 1
        for e in range(n_pairs):
            fa[ob + e] = fa[oa + e]


@njit(cache=True, inline="always")
def _upper(m, p, q):
    """The index of entry ``(p, q)`` of a symmetric ``(m, m)`` matrix's upper triangle."""
    if p > q:
        p, q = q, p
    return p * m - p * (p - 1) // 2 + q - p


@njit(cache=True)
def _gate_solve(acc, n_acc, n_groups, E, th, ss, w, blk, T):
    """The least squares of the accepted windows: ``A_pq theta_q = -A_p0`` (``p, q >= 1``).

    The standard errors: the larger of the least squares' (the equations independent)
    and the sandwich ``A_11^-1 B A_11^-1`` (:func:`_fold_blocks`: ``B`` the sum of the
    blocks' score products, the current block ``blk`` (an upper triangle like ``acc``)
    included). ``w``: the small solvers' workspace.
    """
    P = n_groups - 1
    n_eq = max(n_acc * E - P, 1)
    if P == 1:
        a00, a01, a11 = acc[0], acc[1], acc[2]
        if not a11 > 0:
            th[0] = math.nan
            ss[0] = math.inf
            return
        x = -a01 / a11
        rss = max(a00 + x * (2.0 * a01 + x * a11), 0.0)
        th[0] = x
        s_cur = blk[1] + x * blk[2]  # the current block's score (A_10 + A_11 x)
        b = s_cur * s_cur + T[0] + x * (2.0 * T[1] + x * T[2])
        ss[0] = math.sqrt(max(rss / n_eq / a11, b / (a11 * a11)))
        return
    # the workspace: A (n_groups, n_groups); A_11 twice (solved, inverted); b; x; scratch
    ng = n_groups
    oA = 0
    o11 = oA + ng * ng
    o11c = o11 + P * P
    ob = o11c + P * P
    ox = ob + P
    otail = ox + P
    _expand(acc, ng, w, oA)
    for p in range(P):
        w[ob + p] = -w[oA + (p + 1) * ng]
        for r in range(P):
            w[o11 + p * P + r] = w[oA + (p + 1) * ng + r + 1]
            w[o11c + p * P + r] = w[oA + (p + 1) * ng + r + 1]
    if not solve_small(w, o11, ob, ox, P):
        for p in range(P):
            th[p] = math.nan
            ss[p] = math.inf
        return
    rss = w[oA]
    for p in range(P):
        x = w[ox + p]
        th[p] = x
        rss += 2.0 * x * w[oA + p + 1]
        for r in range(P):
            rss += x * w[oA + (p + 1) * ng + r + 1] * w[ox + r]
    # B = sum over blocks of s_b s_b^T, s_b[p] = sum_q C_b[p, q] (1, theta)_q
    mc = P * ng
    oB = otail
    oc = oB + P * P
    oscr = oc + ng * ng
    _expand(blk, ng, w, oc)  # the current block's Gram, (ng, ng)
    for p in range(P):
        sp = w[oc + (p + 1) * ng]
        for q in range(P):
            sp += w[oc + (p + 1) * ng + q + 1] * w[ox + q]
        w[oscr + p] = sp
    for p in range(P):
        for r in range(P):
            w[oB + p * P + r] = w[oscr + p] * w[oscr + r]
    # e = p ng + q counted on as (p, q): no integer division in the loops
    a = 0
    p1, q1 = 0, 0
    for e1 in range(mc):
        t1 = 1.0 if q1 == 0 else w[ox + q1 - 1]
        p2, q2 = p1, q1
        for e2 in range(e1, mc):
            t2 = 1.0 if q2 == 0 else w[ox + q2 - 1]
            v = t1 * t2 * T[a]
            w[oB + p1 * P + p2] += v
            if e1 != e2:
                w[oB + p2 * P + p1] += v
            a += 1
            q2 += 1
            if q2 == ng:
                p2, q2 = p2 + 1, 0
        q1 += 1
        if q1 == ng:
            p1, q1 = p1 + 1, 0
    _diag_inverse(w, o11c, P, max(rss, 0.0) / n_eq, ss, oscr, oB)
