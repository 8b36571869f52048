r"""The compiled per-sample kernels of the annihilation estimator (numba).

Every computation that runs once per sample is written here once, as a numba
``@njit(cache=True)`` function over the state arrays of ``N`` independent streams (one
env: ``N = 1``; a vector env: one stream per copy; a whole record: one stream, sample
after sample). :class:`~.annihilation.AnnihilationEstimator` owns the arrays, checks the
input and calls :func:`core_step` (one sample of every active stream) or
:func:`core_run` (many samples of one stream); both run :func:`_sample`, so online,
batch and vector give the same numbers by construction.

Per sample and stream (seed notation, :mod:`.annihilation`):

1. the model functions ``g_l(u, y)`` (:func:`g_value`; NaN samples held);
2. the signals ``alpha_j^{(m)} g_l`` during the modulating rise (``alpha`` tabulated
   per sample index), and the basis ``g_l, g_l cos(w t), g_l sin(w t)`` throughout;
3. one sample of the B-spline filter banks (:func:`bank_advance`, eq. 22-24: running
   trapezoid box sums, each followed by its comb at the read, :func:`bank_tap`);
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
   :func:`minors_solve`), its standard errors, ``gamma = ||P(theta, t)||_F`` (eq. 25)
   and ``zeta = alpha_1(t_k) / alpha_2(t_k)`` (eq. 15).

Layouts. ``Q`` of one sample is flat, index ``(p R + r) J + j`` (``P + 1`` groups,
``R`` rows, ``J`` columns); the square rows ``r < R_sq`` of group ``p`` are the
``E = R_sq J`` entries from ``p R J`` on. ``G`` is kept as its upper triangle, row by
row. Rings are indexed by ``n mod depth`` with each stream's own sample index ``n``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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


def bank_depth(order: int, d: int, max_offset: int) -> int:
    """Ring depth of a bank of ``order`` boxes of ``d`` samples read ``max_offset`` back.

    A power of two, so that the ring index ``n mod depth`` is ``n & (depth - 1)``.
    """
    need = max(max_offset + order * d, d + 1) + 1
    return 1 << (need - 1).bit_length()


@njit(cache=True)
def bank_advance(ring, n, x, d, half_dt):
    r"""One sample ``n`` of every channel of a B-spline bank (:mod:`.filters`, eq. 22-24).

    Stage 0 holds the input ``x``, stage ``s + 1`` the running trapezoid integral of
    stage ``s`` over the last ``d`` samples:
    ``b_n = b_{n-1} + (inc_n - inc_{n-d})``, ``inc_m = (z_m + z_{m-1}) dt / 2`` with
    ``inc_0 = 0`` (the signal is zero before ``t = 0`` and may jump there) and
    ``inc_{m < 0} = 0``.

    Args:
        ring: One stream's rings, ``(order + 1, C, depth)``, index ``n mod depth``
            (``depth`` a power of two, :func:`bank_depth`).
        n: The sample index.
        x: The channels' values at sample ``n``, ``(C,)``.
        d: Knot [samples].
        half_dt: ``dt / 2`` [s].
    """
    n_stages, n_ch, depth = ring.shape
    mask = depth - 1
    i = n & mask
    i1 = (n - 1) & mask
    idd = (n - d) & mask
    idd1 = (n - d - 1) & mask
    started = n > 0
    old_ok = n > d
    for c in range(n_ch):
        z = x[c]
        ring[0, c, i] = z
        for j in range(n_stages - 1):
            inc = (z + ring[j, c, i1]) * half_dt if started else 0.0
            old = (ring[j, c, idd] + ring[j, c, idd1]) * half_dt if old_ok else 0.0
            z = ring[j + 1, c, i1] + (inc - old)
            ring[j + 1, c, i] = z


@njit(cache=True)
def bank_tap(ring, n, k, offset, c, d):
    """``((s^k h) * x_c)`` at sample ``n - offset``: the ``k``-fold comb of stage ``N - k``.

    ``s^k h = (1 - e^{-sT})^k ((1 - e^{-sT}) / s)^{N - k}`` (:mod:`.filters`): the comb
    ``sum_m (-1)^m C(k, m) b_{n - offset - m d}`` of the box sums of stage ``N - k``.
    Requires ``offset + k d < depth``.
    """
    n_stages, _, depth = ring.shape
    mask = depth - 1
    s = n_stages - 1 - k
    total = 0.0
    coef = 1.0
    j = n - offset
    for m in range(k + 1):
        total += coef * ring[s, c, j & mask]
        coef = -coef * (k - m) / (m + 1)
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
    roots = np.empty(3)
    if disc > 0:
        sq = math.sqrt(disc)
        roots[0] = np.cbrt(-q / 2.0 + sq) + np.cbrt(-q / 2.0 - sq) - c2 / 3.0
        count = 1
    else:
        r = math.sqrt(max(-p / 3.0, 0.0))
        arg = 0.0 if r == 0 else max(-1.0, min(1.0, -q / (2.0 * r * r * r)))
        phi = math.acos(arg)
        for k in range(3):
            roots[k] = 2 * r * math.cos((phi - 2 * math.pi * k) / 3.0) - c2 / 3.0
        count = 3
    best, f_best = math.nan, math.inf
    for i in range(count):
        x = roots[i]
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
def solve_small(A, b, x):
    """Solve ``A x = b`` (``k x k``, small) by Gaussian elimination with partial pivoting.

    ``A`` and ``b`` are overwritten. Returns False (``x`` untouched) when ``A`` is
    singular (a zero or non-finite pivot).
    """
    k = A.shape[0]
    for c in range(k):
        piv = c
        big = abs(A[c, c])
        for r in range(c + 1, k):
            if abs(A[r, c]) > big:
                big = abs(A[r, c])
                piv = r
        if not (big > 0 and math.isfinite(big)):
            return False
        if piv != c:
            for j in range(k):
                A[c, j], A[piv, j] = A[piv, j], A[c, j]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, k):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for j in range(c, k):
                    A[r, j] -= f * A[c, j]
                b[r] -= f * b[c]
    for c in range(k - 1, -1, -1):
        s = b[c]
        for j in range(c + 1, k):
            s -= A[c, j] * x[j]
        x[c] = s / A[c, c]
    return True


@njit(cache=True)
def _expand(Gu, M, out):
    """The symmetric ``(M, M)`` matrix of an upper triangle ``Gu`` (row by row)."""
    a = 0
    for p in range(M):
        for q in range(p, M):
            out[p, q] = Gu[a]
            out[q, p] = Gu[a]
            a += 1


@njit(cache=True)
def _phi_jac(th, monos, phi, jac):
    """``phi(theta)`` (the monomials ``theta~_p theta~_q``, ``theta~ = (1, theta)``), ``J``."""
    M = monos.shape[0] // 2
    P = th.shape[0]
    for b in range(M):
        p, q = monos[2 * b], monos[2 * b + 1]
        tp = 1.0 if p == 0 else th[p - 1]
        tq = 1.0 if q == 0 else th[q - 1]
        phi[b] = tp * tq
        for c in range(P):
            jac[b, c] = 0.0
        if p > 0:
            jac[b, p - 1] += tq
        if q > 0:
            jac[b, q - 1] += tp


@njit(cache=True)
def minors_solve(Gu, monos, lin_index, n_eq, theta, se):
    """Minimise ``phi(theta)^T G phi(theta)`` over several unknowns (eq. 41-42).

    The linear least squares in the redundant vector of monomials (``phi_00 = 1``
    fixed), then 8 Gauss-Newton steps on the quartic (stopping at a singular step), on
    ``G`` scaled by its largest entry. Standard errors
    ``sqrt(diag((J^T G J)^-1) f / n_eq)`` (inf where the normal matrix is singular).

    Args:
        Gu: Upper triangle of ``G``.
        monos: ``(2 M,)`` the monomial index pairs ``(p, q)``, flat, ``(0, 0)`` first.
        lin_index: ``(P,)`` the index, among monomials ``1..M-1``, of ``(0, p + 1)``.
        n_eq: Equations less unknowns.
        theta: ``(P,)`` out (NaN where ``G`` holds no information).
        se: ``(P,)`` out.
    """
    M = monos.shape[0] // 2
    P = theta.shape[0]
    G = np.empty((M, M))
    _expand(Gu, M, G)
    scale = 0.0
    for v in Gu:
        scale = max(scale, abs(v))
    theta[:] = math.nan
    se[:] = math.inf
    if not (math.isfinite(scale) and scale > 0):
        return
    g = G / scale
    A = np.empty((M - 1, M - 1))
    b = np.empty(M - 1)
    for r in range(1, M):
        b[r - 1] = -g[r, 0]
        for c in range(1, M):
            A[r - 1, c - 1] = g[r, c]
    x = np.empty(M - 1)
    if not solve_small(A, b, x):
        return
    th = np.empty(P)
    for p in range(P):
        th[p] = x[lin_index[p]]
    phi = np.empty(M)
    jac = np.empty((M, P))
    gphi = np.empty(M)
    gj = np.empty((M, P))
    H = np.empty((P, P))
    grad = np.empty(P)
    step = np.empty(P)
    for _ in range(8):
        _phi_jac(th, monos, phi, jac)
        for r in range(M):
            s = 0.0
            for c in range(M):
                s += g[r, c] * phi[c]
            gphi[r] = s
            for c2 in range(P):
                s2 = 0.0
                for c in range(M):
                    s2 += g[r, c] * jac[c, c2]
                gj[r, c2] = s2
        for a in range(P):
            s = 0.0
            for r in range(M):
                s += jac[r, a] * gphi[r]
            grad[a] = s
            for c in range(P):
                s2 = 0.0
                for r in range(M):
                    s2 += jac[r, a] * gj[r, c]
                H[a, c] = s2
        if not solve_small(H, grad, step):
            break
        for a in range(P):
            th[a] -= step[a]
    theta[:] = th
    _phi_jac(th, monos, phi, jac)
    f = 0.0
    for r in range(M):
        for c in range(M):
            f += phi[r] * G[r, c] * phi[c]
    normal = np.empty((P, P))
    for a in range(P):
        for c in range(P):
            s = 0.0
            for r in range(M):
                for q in range(M):
                    s += jac[r, a] * G[r, q] * jac[q, c]
            normal[a, c] = s
    _diag_inverse(normal, f / n_eq, se)


@njit(cache=True)
def _diag_inverse(normal, var, se):
    """``se_a = sqrt(max((normal^-1)_aa var, 0))``; inf everywhere if ``normal`` is singular."""
    P = normal.shape[0]
    e = np.empty(P)
    col = np.empty(P)
    for a in range(P):
        A = normal.copy()
        for c in range(P):
            e[c] = 0.0
        e[a] = 1.0
        if not solve_small(A, e, col):
            se[:] = math.inf
            return
        se[a] = math.sqrt(max(col[a] * var, 0.0))


# ------------------------------------------------------------------ the state arenas
#
# A call from Python unboxes every argument (about 0.1 us per array) and a reshape in
# compiled code costs a library call, so the estimator's arrays (but the two filter
# rings) live in two flat arenas, one of int64 and one of float64, each array a 1-D
# slice at a known offset (the layout table); multi-dimensional arrays are indexed by
# hand, C order.

INT_ARRAYS = (
    "n", "n_missing", "g_nacc", "g_last", "g_ntail", "g_nblock", "g_nmed", "ident",
    "gated", "g_code", "f_label", "f_j", "f_m", "b_label", "b_trig", "f_taps", "b_taps",
    "f_cq", "f_ct", "b_cq", "b_ct", "minors", "monos", "lin_index", "scalars",
)  # fmt: skip
FLOAT_ARRAYS = (
    "last_y", "last_u", "G", "f_w", "b_w", "g_acc", "g_pend", "g_tail", "g_block",
    "g_med", "g_sigma", "g_theta", "g_limit", "theta", "se", "value", "rel", "gamma",
    "zeta", "g_par", "alpha_tab", "omega", "power", "noise_gram", "fscalars", "w_q",
    "w_gv", "w_xb", "w_xf", "w_tv", "w_th", "w_ss", "w_v", "w_thp", "w_trig",
)  # fmt: skip
# the int scalars, in order
INT_SCALARS = (
    "d", "n_switch", "min_samples", "f_nsq", "b_nsq", "f_csq", "b_csq", "n_groups",
    "n_rows", "n_sq", "n_cols", "gate_on", "gate_S", "gate_lag", "gate_min", "top1",
)  # fmt: skip
FLOAT_SCALARS = ("half_dt", "rtol", "dt", "c2")


def arena(arrays: dict, names: tuple[str, ...], dtype) -> tuple:
    """Pack ``arrays`` (every name of ``names``) into one flat arena.

    Returns:
        ``(arena, layout, views)``: the flat array, the ``(len(names), 2)`` layout
        (offset and size of each array) and ``{name: view}``, numpy views of the
        arrays' own shapes into the arena.
    """
    shapes = [np.shape(arrays[name]) for name in names]
    sizes = [int(np.prod(shape, dtype=np.int64)) for shape in shapes]
    flat = np.zeros(max(sum(sizes), 1), dtype=dtype)
    layout = np.zeros((len(names), 2), dtype=np.int64)
    views = {}
    off = 0
    for k, name in enumerate(names):
        layout[k] = off, sizes[k]
        view = flat[off : off + sizes[k]].reshape(shapes[k])
        view[...] = arrays[name]
        views[name] = view
        off += sizes[k]
    return flat, layout, views


@njit(inline="always")
def _v(a, lay, k):
    return a[lay[k, 0] : lay[k, 0] + lay[k, 1]]


@njit(inline="always")
def _views(ia, fa, il, fl):
    """Every array of the arenas as 1-D views (:data:`INT_ARRAYS`, :data:`FLOAT_ARRAYS`)."""
    iv = (
        _v(ia, il, 0), _v(ia, il, 1), _v(ia, il, 2), _v(ia, il, 3), _v(ia, il, 4),
        _v(ia, il, 5), _v(ia, il, 6), _v(ia, il, 7), _v(ia, il, 8), _v(ia, il, 9),
        _v(ia, il, 10), _v(ia, il, 11), _v(ia, il, 12), _v(ia, il, 13), _v(ia, il, 14),
        _v(ia, il, 15), _v(ia, il, 16), _v(ia, il, 17), _v(ia, il, 18), _v(ia, il, 19),
        _v(ia, il, 20), _v(ia, il, 21), _v(ia, il, 22), _v(ia, il, 23), _v(ia, il, 24),
    )  # fmt: skip
    fv = (
        _v(fa, fl, 0), _v(fa, fl, 1), _v(fa, fl, 2), _v(fa, fl, 3), _v(fa, fl, 4),
        _v(fa, fl, 5), _v(fa, fl, 6), _v(fa, fl, 7), _v(fa, fl, 8), _v(fa, fl, 9),
        _v(fa, fl, 10), _v(fa, fl, 11), _v(fa, fl, 12), _v(fa, fl, 13), _v(fa, fl, 14),
        _v(fa, fl, 15), _v(fa, fl, 16), _v(fa, fl, 17), _v(fa, fl, 18), _v(fa, fl, 19),
        _v(fa, fl, 20), _v(fa, fl, 21), _v(fa, fl, 22), _v(fa, fl, 23), _v(fa, fl, 24),
        _v(fa, fl, 25), _v(fa, fl, 26), _v(fa, fl, 27), _v(fa, fl, 28), _v(fa, fl, 29),
        _v(fa, fl, 30), _v(fa, fl, 31), _v(fa, fl, 32), _v(fa, fl, 33), _v(fa, fl, 34),
    )  # fmt: skip
    return iv, fv


# ------------------------------------------------------------------ one sample


@njit(inline="always")
def _sample(i, y, u, solve, diag, f_ring, b_ring, iv, fv):
    """One sample of stream ``i`` (steps 1-7 of the module doc).

    Args:
        i: The stream.
        y: Its output sample (NaN: held at the previous one, 0 before the first).
        u: Its input sample (NaN: held).
        solve: Compute the running estimate (otherwise the outputs keep their values).
        diag: Also build the rows of the rectangular pencil (``Q`` of every row) and
            ``gamma``, ``zeta`` (with the estimate in force).
        f_ring: The rings of the rise's bank, ``(N, N_filter + 1, C_full, depth)``.
        b_ring: The rings of the basis bank, ``(N, N_filter + 1, C_basis, depth)``.
        iv: The int arrays (:func:`_views`).
        fv: The float arrays; ``w_q``, ``(n_groups R J,)``, holds this sample's pencil
            on return.
    """
    (
        n_arr, n_missing, g_nacc, g_last, g_ntail, g_nblock, g_nmed, ident, gated,
        g_code, f_label, f_j, f_m, b_label, b_trig, f_taps, b_taps, f_cq, f_ct, b_cq,
        b_ct, minors, monos, lin_index, sc,
    ) = iv  # fmt: skip
    (
        last_y, last_u, Gu, f_w, b_w, g_acc, g_pend, g_tail, g_block, g_med, g_sigma,
        g_theta, g_limit, theta, se, value, rel, gamma, zeta, g_par, alpha_tab, omega,
        power, noise_gram, fsc, q, gv, xb, xf, tv, th, ss, v, th_prev, trig,
    ) = fv  # fmt: skip
    d, n_switch, min_samples = sc[0], sc[1], sc[2]
    f_nsq, b_nsq, f_csq, b_csq = sc[3], sc[4], sc[5], sc[6]
    n_groups, n_rows, n_sq, n_cols = sc[7], sc[8], sc[9], sc[10]
    gate_on, gate_S, gate_lag, gate_min, top1 = sc[11] != 0, sc[12], sc[13], sc[14], sc[15]
    half_dt, rtol, dt, c2 = fsc[0], fsc[1], fsc[2], fsc[3]
    P = n_groups - 1
    E = n_sq * n_cols
    RJ = n_rows * n_cols
    n_lab = g_code.shape[0]
    M = monos.shape[0] // 2
    mG = M * (M + 1) // 2
    n_pairs = n_groups * (n_groups + 1) // 2
    width = n_groups * E
    n = n_arr[i]
    # 1. the held samples and the model functions
    if not math.isfinite(y):
        n_missing[i] += 1
        y = 0.0 if math.isnan(last_y[i]) else last_y[i]
    if not math.isfinite(u):
        u = last_u[i]
    last_y[i] = y
    last_u[i] = u
    for lab in range(n_lab):
        o = 2 * (i * n_lab + lab)
        gv[lab] = g_value(g_code[lab], u, y, g_par[o], g_par[o + 1])
    t = n * dt
    # 2-4. the banks and the pencil (eq. 14, 22-27); trig[2 f], trig[2 f + 1]: the
    # cosine and sine of frequency f, trig[-1] = 1 (b_trig indexes them)
    n_freq = omega.shape[0]
    for f in range(n_freq):
        trig[2 * f] = math.cos(omega[f] * t)
        trig[2 * f + 1] = math.sin(omega[f] * t)
    trig[2 * n_freq] = 1.0
    for e in range(q.shape[0]):
        q[e] = 0.0
    for c in range(b_label.shape[0]):
        xb[c] = trig[b_trig[c]] * gv[b_label[c]]
    ring_b = b_ring[i]
    bank_advance(ring_b, n, xb, d, half_dt)
    if n < n_switch:
        n_cols_t = n_cols * top1
        for c in range(f_label.shape[0]):
            xf[c] = alpha_tab[n * n_cols_t + f_j[c] * top1 + f_m[c]] * gv[f_label[c]]
        ring_f = f_ring[i]
        bank_advance(ring_f, n, xf, d, half_dt)
        n_taps = f_taps.shape[0] // 3 if diag else f_nsq
        for k in range(n_taps):
            tv[k] = bank_tap(ring_f, n, f_taps[3 * k], f_taps[3 * k + 1], f_taps[3 * k + 2], d)
        n_comb = f_cq.shape[0] if diag else f_csq
        base = i * f_cq.shape[0]
        for k in range(n_comb):
            q[f_cq[k]] += f_w[base + k] * tv[f_ct[k]]
    else:
        n_taps = b_taps.shape[0] // 3 if diag else b_nsq
        for k in range(n_taps):
            tv[k] = bank_tap(ring_b, n, b_taps[3 * k], b_taps[3 * k + 1], b_taps[3 * k + 2], d)
        n_comb = b_cq.shape[0] if diag else b_csq
        base = i * b_cq.shape[0]
        for k in range(n_comb):
            q[b_cq[k]] += b_w[base + k] * tv[b_ct[k]]
    G = Gu[i * mG : (i + 1) * mG]
    # the minors' estimate before this sample, for the gate's refresh
    refresh = gate_on and n % gate_S == 0
    if refresh:
        _minors_theta(G, monos, lin_index, P, th_prev)
    # 5. the minors and G (eq. 28, 41-42)
    for mi in range(minors.shape[0] // 4):
        r1, r2, c1, c2_ = minors[4 * mi], minors[4 * mi + 1], minors[4 * mi + 2], minors[4 * mi + 3]
        a11, a22 = r1 * n_cols + c1, r2 * n_cols + c2_
        a12, a21 = r1 * n_cols + c2_, r2 * n_cols + c1
        for b in range(M):
            o1, o2 = monos[2 * b] * RJ, monos[2 * b + 1] * RJ
            if o1 == o2:
                v[b] = q[o1 + a11] * q[o1 + a22] - q[o1 + a12] * q[o1 + a21]
            else:
                v[b] = (
                    q[o1 + a11] * q[o2 + a22]
                    + q[o2 + a11] * q[o1 + a22]
                    - q[o1 + a12] * q[o2 + a21]
                    - q[o2 + a12] * q[o1 + a21]
                )
        a = 0
        for b1 in range(M):
            vb = v[b1]
            for b2 in range(b1, M):
                G[a] += vb * v[b2]
                a += 1
    # 6. the switch gate (:mod:`.gate`)
    if gate_on:
        if refresh:
            # close the support's block of |4th differences|; refresh sigma and theta
            nb = g_nblock[i]
            if nb > 0:
                g_med[i * NOISE_SUPPORTS + g_nmed[i] % NOISE_SUPPORTS] = np.median(
                    g_block[i * gate_S : i * gate_S + nb]
                )
                g_nmed[i] += 1
            g_nblock[i] = 0
            km = min(g_nmed[i], NOISE_SUPPORTS)
            if km > 0:
                sigma = np.median(g_med[i * NOISE_SUPPORTS : i * NOISE_SUPPORTS + km]) / MAD
            else:
                sigma = math.nan
            g_sigma[i] = sigma
            quad = 0.0
            for p in range(n_groups):
                tp = 1.0 if p == 0 else th_prev[p - 1]
                for r in range(n_groups):
                    tr = 1.0 if r == 0 else th_prev[r - 1]
                    quad += tp * noise_gram[p * n_groups + r] * tr
            for p in range(P):
                g_theta[i * P + p] = th_prev[p]
            g_limit[i] = c2 * sigma * sigma * quad
        # the flag test on ||P(theta, t)||^2
        g2 = 0.0
        for e in range(E):
            pv = q[e]
            for p in range(P):
                pv += g_theta[i * P + p] * q[(p + 1) * RJ + e]
            g2 += pv * pv
        if not g2 <= g_limit[i]:
            g_last[i] = n
        # the window decided now (lag samples old), then this one joins the pending ring
        slot = (i * gate_lag + n % gate_lag) * width
        pend = g_pend[slot : slot + width]
        if n >= gate_lag and g_last[i] < n - 2 * gate_lag:
            a = 0
            for p in range(n_groups):
                for r in range(p, n_groups):
                    acc = 0.0
                    for e in range(E):
                        acc += pend[p * E + e] * pend[r * E + e]
                    g_acc[i * n_pairs + a] += acc
                    a += 1
            g_nacc[i] += 1
        for p in range(n_groups):
            for e in range(E):
                pend[p * E + e] = q[p * RJ + e]
        # the 4th difference of the held samples
        nt = g_ntail[i]
        tail = g_tail[4 * i : 4 * i + 4]
        if nt >= 4:
            nb = g_nblock[i]
            if nb < gate_S:
                g_block[i * gate_S + nb] = abs(
                    y - 4.0 * tail[(nt - 1) % 4] + 6.0 * tail[(nt - 2) % 4]
                    - 4.0 * tail[(nt - 3) % 4] + tail[(nt - 4) % 4]
                )  # fmt: skip
                g_nblock[i] = nb + 1
        tail[nt % 4] = y
        g_ntail[i] = nt + 1
    n_arr[i] = n + 1
    # 7. the estimate
    if solve:
        ready = gate_on and g_nacc[i] >= gate_min
        gated[i] = 1 if ready else 0
        if ready:
            _gate_solve(g_acc[i * n_pairs : (i + 1) * n_pairs], g_nacc[i], n_groups, E, th, ss)
        elif P == 1:
            x = quartic_argmin(G[0], G[1], G[2], G[3], G[4], G[5])
            th[0] = x
            n_eq = max((n + 1) * (minors.shape[0] // 4) - 1, 1)
            ss[0] = math.inf
            if x == x:
                f = G[0] + x * (2 * G[1] + x * ((2 * G[2] + G[3]) + x * (2 * G[4] + x * G[5])))
                normal = G[3] + x * (4 * G[4] + 4 * x * G[5])
                if normal != 0:
                    var = (f / n_eq) / normal
                    if math.isfinite(var):
                        ss[0] = math.sqrt(max(var, 0.0))
        else:
            n_eq = max((n + 1) * (minors.shape[0] // 4) - P, 1)
            minors_solve(G, monos, lin_index, float(n_eq), th, ss)
        ok = n + 1 >= min_samples
        for p in range(P):
            x = th[p]
            theta[i * P + p] = x
            se[i * P + p] = ss[p]
            r = (ss[p] / abs(x) if x != 0 else math.inf) * abs(power[p])
            rel[i * P + p] = r
            if power[p] == 1.0:
                value[i * P + p] = x
            elif x == 0:
                value[i * P + p] = math.inf
            else:
                value[i * P + p] = x ** power[p]
            ok = ok and math.isfinite(x) and r < rtol
        ident[i] = 1 if ok else 0
    # gamma and zeta of P(theta, t) on the square rows (eq. 25, 15)
    if solve or diag:
        sq = 0.0
        den = 0.0
        cross = 0.0
        p0 = 0.0
        for r in range(n_sq):
            for j in range(n_cols):
                e = r * n_cols + j
                pv = q[e]
                for p in range(P):
                    x = theta[i * P + p]
                    if x == x:
                        pv += x * q[(p + 1) * RJ + e]
                sq += pv * pv
                if j == 0:
                    p0 = pv
                elif j == 1:
                    den += pv * pv
                    cross += p0 * pv
        gamma[i] = math.sqrt(sq)
        zeta[i] = cross / den if (sq > 0 and den != 0) else math.nan


@njit(cache=True)
def _minors_theta(G, monos, lin_index, P, out):
    """The minors' running estimate from ``G`` (finite, else 0), for the gate's test."""
    if P == 1:
        x = quartic_argmin(G[0], G[1], G[2], G[3], G[4], G[5])
        out[0] = x if math.isfinite(x) else 0.0
        return
    th = np.empty(P)
    ss = np.empty(P)
    minors_solve(G, monos, lin_index, 1.0, th, ss)
    for p in range(P):
        out[p] = th[p] if math.isfinite(th[p]) else 0.0


@njit(cache=True)
def _gate_solve(acc, n_acc, n_groups, E, th, ss):
    """The least squares of the accepted windows: ``A_pq theta_q = -A_p0`` (``p, q >= 1``)."""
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
        ss[0] = math.sqrt(rss / n_eq / a11)
        return
    A = np.empty((n_groups, n_groups))
    _expand(acc, n_groups, A)
    A11 = A[1:, 1:].copy()
    b = -A[1:, 0].copy()
    x = np.empty(P)
    if not solve_small(A11, b, x):
        th[:] = math.nan
        ss[:] = math.inf
        return
    th[:] = x
    rss = A[0, 0]
    for p in range(P):
        rss += 2.0 * x[p] * A[0, p + 1]
        for r in range(P):
            rss += x[p] * A[p + 1, r + 1] * x[r]
    _diag_inverse(A[1:, 1:].copy(), max(rss, 0.0) / n_eq, ss)


# ------------------------------------------------------------------ drivers


@njit(cache=True)
def core_step(y, u, active, f_ring, b_ring, ia, fa, il, fl):
    """One sample of every active stream ``i`` (``y[i]``, ``u[i]``): :func:`_sample`."""
    iv, fv = _views(ia, fa, il, fl)
    for i in range(y.shape[0]):
        if active[i]:
            _sample(i, y[i], u[i], True, False, f_ring, b_ring, iv, fv)


@njit(cache=True)
def core_run(y, u, every, diag, f_ring, b_ring, ia, fa, il, fl, theta_out, gamma_out, zeta_out,
             q_out):  # fmt: skip
    """Samples ``y[s]``, ``u[s]`` of stream 0, one after the other (:func:`_sample`).

    The running estimate is computed at the samples whose index ``n`` is a multiple of
    ``every`` and at the last one; ``theta_out`` ``(n, P)`` holds it at each sample
    (the previous one held in between; NaN before the first). With ``diag``, also
    ``gamma_out``, ``zeta_out`` ``(n,)`` and the pencil of every row, ``q_out``
    ``(n, n_groups R J)``.
    """
    iv, fv = _views(ia, fa, il, fl)
    n_arr = iv[0]
    theta, gamma, zeta, q = fv[13], fv[17], fv[18], fv[25]
    n_samples = y.shape[0]
    P = theta_out.shape[1]
    for s in range(n_samples):
        solve = (n_arr[0] % every == 0) or s == n_samples - 1
        _sample(0, y[s], u[s], solve, diag, f_ring, b_ring, iv, fv)
        for p in range(P):
            theta_out[s, p] = theta[p]
        if diag:
            gamma_out[s] = gamma[0]
            zeta_out[s] = zeta[0]
            for e in range(q.shape[0]):
                q_out[s, e] = q[e]
