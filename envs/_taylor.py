r"""Taylor-series integration of ``x'' = A + B sin x + C cos x`` with event location.

Both smooth plants with a trigonometric restoring term obey this scalar second-order ODE
between two events, with ``A``, ``B``, ``C`` constant over a segment:

* the friction pendulum in slip mode ``m``: ``y'' = (u + F_m) - a0 sin y``, so ``x = y``,
  ``A = u + F_m`` [rad/s^2], ``B = -a0`` [1/s^2], ``C = 0``;
* the rocking block on the corner of side ``s`` (pivot ``P = s alpha``):
  ``theta'' = -p^2 [sin(P - theta) + (u/g) cos(P - theta)]``; expanding the sine and
  cosine of the difference, ``x = theta``, ``A = 0``, ``B = p^2 (cos P - (u/g) sin P)``,
  ``C = -p^2 (sin P + (u/g) cos P)`` [1/s^2]. Integrating ``theta`` itself (rather than
  ``phi = P - theta``) keeps the impact condition ``theta = 0`` free of cancellation and
  makes ``theta = 0`` give ``sin = 0``, ``cos = 1`` exactly, so the acceleration there is
  ``C`` to the bit, the same number the uplift rule tests.

**Series.** With ``x(t0 + tau) = sum_k x_k tau^k``, ``s = sin x = sum s_k tau^k`` and
``c = cos x = sum c_k tau^k`` the standard recurrences are ``s_0 = sin x_0``,
``c_0 = cos x_0``, ``k s_k = sum_{j=1..k} j x_j c_{k-j}``,
``k c_k = -sum_{j=1..k} j x_j s_{k-j}`` and
``x_{k+2} = (A [k = 0] + B s_k + C c_k) / ((k + 1)(k + 2))``, evaluated by
:func:`_series` for the fixed order :data:`ORDER` (the pendulum with ``C = 0``).

**Kernels.** The series, the sub-step rule, the event-root search and the whole advance
of one plant over one sample period (its events and switching rules included) are
numba ``@njit(cache=True)`` functions, written once. A single env calls the period
kernel (:func:`pendulum_period`, :func:`block_period`) once per step; the vector
helpers (:func:`advance_pendulum`, :func:`advance_block`) call the row kernels
(:func:`pendulum_rows`, :func:`block_rows`), which run the same period kernel on each
of ``N`` rows. A vector env's copy is therefore the single env to the bit by
construction (sine and cosine included: they are the same compiled calls); numba
compiles without fast-math, so no multiply-add is fused and the arithmetic is IEEE
double, operation by operation. The events of a period come back in a fixed-size
float buffer (:data:`EVENT_WIDTH` numbers a row) that :func:`pendulum_events` and
:func:`block_events` turn into :class:`~impulsive_gym.envs.base.Event` objects; a
period with more events than the buffer holds is run again, from the same state, with
a larger one. Numba caches the compiled kernels in ``__pycache__`` (or, where that is
not writable, in its user-wide cache directory; ``NUMBA_CACHE_DIR`` overrides both).

**Sub-step and error bound.** A segment is cut into sub-steps
``h = THETA / lambda`` with ``lambda = max(sqrt(|A| + sqrt(B^2 + C^2)), |x'_0|)``
[1/s], ``x'_0`` the velocity at the sub-step start (the last sub-step ends on the end of
the interval). Since every derivative of ``B sin x + C cos x`` is bounded by
``R = sqrt(B^2 + C^2)``, the right-hand side is majorised coefficientwise by
``(|A| + R) e^xi <= lambda^2 e^xi`` (``xi = x - x_0``); in the scaled time
``sigma = lambda tau`` the Taylor coefficients of ``x`` are therefore bounded by those of
the solution of ``Y'' = e^Y``, ``Y(0) = 0``, ``Y'(0) = 1``, which is
``Y(sigma) = -ln(1 - sin sigma)`` (singular at ``sigma = pi/2``). The truncation error of
one sub-step of order ``K`` is thus at most the tail ``sum_{k>K} Y_k THETA^k`` in ``x``
[rad] and ``lambda sum_{k>K} k Y_k THETA^(k-1)`` in ``x'`` [rad/s]: for ``K = 12``,
``THETA = 0.1`` these are ``4.6e-17`` rad and ``6.0e-15 lambda`` rad/s (measured: at the
rounding level), so a sample period is limited by rounding (~1e-16 relative per
sub-step): it matches DOP853 at ``rtol = 1e-12`` to ~1e-15 over the default periods,
and over 5 s it stays within ~1e-15 of a 20-digit solution where DOP853 drifts by
~5e-12 (``tests/test_taylor.py``). With the default plants one sample period is one
sub-step (pendulum: ``lambda <= 2`` 1/s at ``dt = 0.05`` s; block: ``p`` up to ~9 rad/s
at ``dt = 0.01`` s).

**Events.** Each sub-step looks for the first root in ``(0, h]`` of an event polynomial
``G(tau)`` that is ``> 0`` at ``tau = 0``: the pendulum's ``m x'(tau)`` (its velocity
returning to zero), the block's ``s x(tau)`` (``theta`` back to 0, an impact) and
``alpha - s x(tau)`` (tip-over). Where ``G(0) = 0`` because the segment starts on the
event surface (a slip from rest, a block leaving ``theta = 0``), ``G`` is divided by
``tau`` (or ``tau^2``) exactly by shifting its coefficients, so that the root at 0 is not
found again. A root is bracketed by ``G(h) <= 0``; the root itself is found by Newton's
method from the secant point, safeguarded by bisection, until a step is shorter than
:data:`ROOT_TOLERANCE` times the bracket (a few ulps; at most :data:`NEWTON_ITERATIONS`
iterations; :func:`_root`). Two roots inside
one sub-step without a sign change at its end (a touch-and-go) are ruled out for the
velocity: ``v = x'`` obeys ``v'' = f'(x) v`` with ``|f'| <= R``, so by Sturm's comparison
theorem its zeros are at least ``pi / sqrt(R) > h`` apart. For the block's ``theta`` they
are not (a ground acceleration can turn the block back just below 0), so when the velocity
changes sign inside a sub-step its zero ``tau_v`` (unique, by the same argument) is found
and ``G(tau_v)`` tested: ``theta`` has its only extremum of the sub-step there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit

from impulsive_gym.estimators._cache import configure

from .base import Event

configure()  # a writable numba cache directory before the first @njit(cache=True) below

ORDER = 12  # order K of the Taylor polynomial of x
THETA = 0.1  # sub-step in units of 1/lambda (see the module docstring for the bound)
NEWTON_ITERATIONS = 60  # cap of the safeguarded Newton iteration of an event root
ROOT_TOLERANCE = 1e-15  # Newton stops at a step below this fraction of the bracket
MAX_SUBSTEPS = 10_000_000  # safety net of one flow
MAX_EVENTS = 100_000  # safety net of one period (a period holds a handful at most)
_MIN_SCALE = 1e-150  # floor of lambda [1/s]: keeps h finite for A = B = C = 0

EVENT_NONE, EVENT_IMPACT, EVENT_TIP = 0, 1, 2  # what ended a block flow

# A row of an event buffer: (t [s], kind code, then four numbers of the kind's states):
# pendulum (y, y_dot before, friction before, friction after), y_dot after being 0;
# block (theta before, theta_dot before, theta after, theta_dot after).
EVENT_WIDTH = 6
EVENT_CAPACITY = 8  # rows of the buffers made by :func:`event_buffer` by default
PENDULUM_KINDS = ("breakaway", "reversal", "stick")  # kind code -> Event.kind
BLOCK_KINDS = ("impact", "rest", "uplift", "tip")
_BREAKAWAY, _REVERSAL, _STICK = 0.0, 1.0, 2.0
_IMPACT, _REST, _UPLIFT, _TIP = 0.0, 1.0, 2.0, 3.0

Array = np.ndarray


# --------------------------------------------------------------------- series and steps


@njit(cache=True, error_model="numpy")
def _series(x0, v0, a, b, c, xs, vs, sn, cs):
    """The Taylor coefficients of ``x'' = a + b sin x + c cos x`` (module docstring's *Series*).

    The flow between events of the seed's pendulum, eq. (36), and of its rocking block
    (Sec. 5.1, Housner's form).

    Writes ``xs[k] = x_k`` (``k = 0..K``, rad/s^k) and ``vs[k] = (k + 1) x_{k+1}``
    (``k = 0..K-1``: the coefficients of ``x'``); ``sn``, ``cs`` (``K - 1`` long) receive
    ``s_k``, ``c_k``. ``x0`` [rad], ``v0`` [rad/s], ``a`` [rad/s^2], ``b``, ``c`` [1/s^2].
    """
    sn[0] = math.sin(x0)
    cs[0] = math.cos(x0)
    xs[0] = x0
    xs[1] = v0
    xs[2] = (a + b * sn[0] + c * cs[0]) / 2.0
    vs[0] = v0
    vs[1] = 2.0 * xs[2]
    for k in range(1, ORDER - 1):
        ts = vs[0] * cs[k - 1]
        tc = vs[0] * sn[k - 1]
        for j in range(2, k + 1):
            ts = ts + vs[j - 1] * cs[k - j]
            tc = tc + vs[j - 1] * sn[k - j]
        sn[k] = ts / k
        cs[k] = -tc / k
        xs[k + 2] = (b * sn[k] + c * cs[k]) / ((k + 1) * (k + 2))
        vs[k + 1] = (k + 2) * xs[k + 2]


@njit(cache=True, error_model="numpy")
def _horner(p, n, tau):
    """``sum_{k<n} p[k] tau^k`` by Horner's scheme."""
    r = p[n - 1]
    for k in range(n - 2, -1, -1):
        r = r * tau + p[k]
    return r


@njit(cache=True, error_model="numpy")
def _work():
    """Scratch of one flow: rows ``x_k``, ``k x_k``, ``s_k``, ``c_k`` and two event polynomials."""
    return np.empty((6, ORDER + 1))


@njit(cache=True, error_model="numpy")
def step(x0, v0, a, b, c, h):
    """``(x(h), x'(h))`` of the order-:data:`ORDER` Taylor polynomial from ``(x0, v0)``.

    The series of :func:`_series` summed at ``h`` [s] by Horner's scheme, as the flows do.
    """
    w = _work()
    _series(x0, v0, a, b, c, w[0], w[1], w[2], w[3])
    return _horner(w[0], ORDER + 1, h), _horner(w[1], ORDER, h)


@njit(cache=True, error_model="numpy")
def _substep(t, t1, scale, speed):
    """The next sub-step ``h = THETA / max(lambda, |x'|)`` [s] from ``t``, and its end.

    The last sub-step of an interval ends on ``t1`` exactly.
    """
    h = THETA / (scale if scale > speed else speed)
    end = t + h
    if end >= t1:
        return t1 - t, t1
    return h, end


@njit(cache=True, error_model="numpy")
def _scale(a, b, c):
    """The rate ``lambda_0 = sqrt(|a| + sqrt(b^2 + c^2))`` [1/s] of the sub-step bound, floored."""
    scale = math.sqrt(abs(a) + math.hypot(b, c))
    return scale if scale > _MIN_SCALE else _MIN_SCALE


@njit(cache=True, error_model="numpy")
def _root(g, n, lo, hi, g_lo, g_hi):
    """A root in ``[lo, hi]`` of the polynomial ``g[:n]`` with ``G(lo) > 0 >= G(hi)``.

    Newton's method from the secant point, a step that leaves the bracket (or a zero
    derivative) replaced by bisection; the bracket shrinks to each iterate by the sign of
    ``G`` there. It stops at the first step shorter than :data:`ROOT_TOLERANCE` times the
    initial bracket (the iterate after that step is returned) or after
    :data:`NEWTON_ITERATIONS` iterations. ``G`` and ``G'`` are summed together by Horner's
    scheme (``G'`` from the coefficients ``k g_k``).
    """
    tol = ROOT_TOLERANCE * (hi - lo)
    tau = lo + (hi - lo) * (g_lo / (g_lo - g_hi))
    for _ in range(NEWTON_ITERATIONS):
        val = g[n - 1]
        der = (n - 1) * g[n - 1]
        for k in range(n - 2, 0, -1):
            val = val * tau + g[k]
            der = der * tau + k * g[k]
        val = val * tau + g[0]
        if val > 0.0:
            lo = tau
        else:
            hi = tau
        new = tau - val / der if der != 0.0 else math.nan
        if not (lo <= new and new <= hi):
            new = 0.5 * (lo + hi)
        if abs(new - tau) <= tol:
            return new
        tau = new
    return tau


# --------------------------------------------------------------------- flows


@njit(cache=True, error_model="numpy")
def pendulum_flow(y, y_dot, mode, accel, a0, t, t1):
    """Integrate the pendulum in slip mode ``mode`` from ``t`` to ``t1`` or to ``y' = 0``.

    ``y'' = accel - a0 sin y`` while ``mode y' > 0``; the event is the return of ``y'`` to
    zero (the slip direction's velocity leaves zero at a slip start, ``y' = 0`` then does
    not count: ``m y'(tau) / tau`` is the event polynomial there).

    Args:
        y: Angle at ``t`` [rad].
        y_dot: Angular velocity at ``t`` [rad/s], ``mode y_dot >= 0``.
        mode: Slip direction, ``+1`` or ``-1`` (an integer).
        accel: Input plus kinetic friction ``u + F`` [rad/s^2].
        a0: Gravity term [1/s^2].
        t: Start time [s].
        t1: End of the interval [s], ``t1 > t``.

    Returns:
        ``(t, y, y_dot, event)``: the time reached [s] (``t1``, or the event instant), the
        state there, and whether ``y'`` returned to zero.
    """
    w = _work()
    xs, vs, g = w[0], w[1], w[4]
    m = float(mode)
    b = -a0
    scale = _scale(accel, b, 0.0)
    for _ in range(MAX_SUBSTEPS):
        h, end = _substep(t, t1, scale, abs(y_dot))
        _series(y, y_dot, accel, b, 0.0, xs, vs, w[2], w[3])
        shift = 0 if y_dot != 0.0 else 1  # m y'(tau) [/ tau]
        n = ORDER - shift
        for k in range(n):
            g[k] = m * vs[k + shift]
        g_lo = g[0]
        g_hi = _horner(g, n, h)
        if g_lo > 0.0 and g_hi > 0.0:
            y, y_dot, t = _horner(xs, ORDER + 1, h), _horner(vs, ORDER, h), end
            if end == t1:
                return t, y, y_dot, False
            continue
        tau = 0.0 if g_lo <= 0.0 else _root(g, n, 0.0, h, g_lo, g_hi)
        t_event = t + tau
        t_event = t_event if t_event < end else end
        return t_event, _horner(xs, ORDER + 1, tau), _horner(vs, ORDER, tau), True
    raise RuntimeError("more than MAX_SUBSTEPS sub-steps in one pendulum flow")


@njit(cache=True, error_model="numpy")
def block_flow(theta, theta_dot, side, alpha, b, c, t, t1):
    """Integrate the block rocking on the corner of ``side`` from ``t`` to ``t1`` or an event.

    ``theta'' = b sin theta + c cos theta`` (see the module docstring for ``b``, ``c``);
    the events are ``side theta`` falling to 0 (an impact; a start on ``theta = 0`` does not
    count) and ``side theta`` rising to ``alpha`` (tip-over), the earlier one first.

    Args:
        theta: Tilt at ``t`` [rad], ``side theta >= 0``.
        theta_dot: Tilt rate at ``t`` [rad/s]; ``side theta_dot > 0`` where ``theta = 0``
            unless the block lifts off from rest (``theta_dot = 0``, ``side c > 0``).
        side: ``+1.0`` (right corner) or ``-1.0``.
        alpha: Slenderness angle [rad].
        b: ``p^2 (cos P - (u/g) sin P)`` [1/s^2], ``P = side alpha``.
        c: ``-p^2 (sin P + (u/g) cos P)`` [1/s^2].
        t: Start time [s].
        t1: End of the interval [s], ``t1 > t``.

    Returns:
        ``(t, theta, theta_dot, event)``: the time reached [s], the state there and
        :data:`EVENT_NONE`, :data:`EVENT_IMPACT` or :data:`EVENT_TIP`.
    """
    w = _work()
    xs, vs, g = w[0], w[1], w[4]
    s = side
    scale = _scale(0.0, b, c)
    for _ in range(MAX_SUBSTEPS):
        h, end = _substep(t, t1, scale, abs(theta_dot))
        _series(theta, theta_dot, 0.0, b, c, xs, vs, w[2], w[3])
        x_h = _horner(xs, ORDER + 1, h)
        v_h = _horner(vs, ORDER, h)
        # Impact polynomial s theta(tau), divided by tau (by tau^2 from rest) when the
        # flow leaves theta = 0; it is kept in g until the tip-over one needs g.
        shift = 0 if theta != 0.0 else (1 if theta_dot != 0.0 else 2)
        n_i = ORDER + 1 - shift
        for k in range(n_i):
            g[k] = s * xs[k + shift]
        gi_h = s * x_h if shift == 0 else _horner(g, n_i, h)
        gt_h = alpha - s * x_h
        hi_impact = h if gi_h <= 0.0 else -1.0
        hi_tip = h if gt_h <= 0.0 else -1.0
        gi_hi, gt_hi = gi_h, gt_h
        sv0 = s * theta_dot
        sv_h = s * v_h
        if (sv0 < 0.0 and sv_h > 0.0) or (sv0 > 0.0 and sv_h < 0.0):
            # The velocity changes sign: theta's extremum in the sub-step is its zero.
            q = -s if sv0 < 0.0 else s  # q theta' falls from > 0 to < 0
            gv = w[5]
            for k in range(ORDER):
                gv[k] = q * vs[k]
            tau_v = _root(gv, ORDER, 0.0, h, gv[0], q * v_h)
            sx_v = s * _horner(xs, ORDER + 1, tau_v)
            if sv0 < 0.0 and hi_impact < 0.0 and sx_v <= 0.0:
                hi_impact, gi_hi = tau_v, sx_v
            if sv0 > 0.0 and hi_tip < 0.0 and alpha - sx_v <= 0.0:
                hi_tip, gt_hi = tau_v, alpha - sx_v
        if hi_impact < 0.0 and hi_tip < 0.0:
            theta, theta_dot, t = x_h, v_h, end
            if end == t1:
                return t, theta, theta_dot, EVENT_NONE
            continue
        event, tau = EVENT_NONE, math.inf
        if hi_impact >= 0.0:
            event, tau = EVENT_IMPACT, _root(g, n_i, 0.0, hi_impact, g[0], gi_hi)
        if hi_tip >= 0.0:
            g[0] = alpha - s * xs[0]
            for k in range(1, ORDER + 1):
                g[k] = -(s * xs[k])
            tau_tip = _root(g, ORDER + 1, 0.0, hi_tip, g[0], gt_hi)
            if tau_tip < tau:
                event, tau = EVENT_TIP, tau_tip
        t_event = t + tau
        t_event = t_event if t_event < end else end
        return t_event, _horner(xs, ORDER + 1, tau), _horner(vs, ORDER, tau), event
    raise RuntimeError("more than MAX_SUBSTEPS sub-steps in one block flow")


# --------------------------------------------------------------------- sample periods


@njit(cache=True, error_model="numpy")
def _push(events, count, t, kind, a, b, c, d):
    """Write event ``count`` into ``events`` where it has room; the new count."""
    if count < events.shape[0]:
        row = events[count]
        row[0] = t
        row[1] = kind
        row[2] = a
        row[3] = b
        row[4] = c
        row[5] = d
    return count + 1


@njit(cache=True, error_model="numpy")
def _slip(drive, c1, c2, exclude):
    """Friction mode and force [rad/s^2] at rest under the net drive ``drive``.

    The stick-slip rule of :func:`~impulsive_gym.envs.friction_pendulum.slip_mode`
    (``exclude``: a slip direction not allowed, 0 none), with the static friction
    ``-drive`` when stuck and the kinetic one ``-c1`` / ``+c2`` when slipping.
    """
    if drive - c1 > 0.0 and exclude != 1:
        return 1, -c1
    if drive + c2 < 0.0 and exclude != -1:
        return -1, c2
    return 0, -drive


@njit(cache=True, error_model="numpy")
def pendulum_period(y, y_dot, mode, friction, a0, c1, c2, u, t0, t1, events):
    """Advance one friction pendulum over a sample period ``[t0, t1]`` (the seed's eq. 36).

    A pendulum at rest at ``t0`` takes the mode the input ``u`` gives it by the stick-slip
    rule; while it slips it follows :func:`pendulum_flow`, and at each return of ``y'`` to
    zero the rule (excluding the direction that just ended) picks the next mode.

    Args:
        y: Angle [rad].
        y_dot: Angular velocity [rad/s].
        mode: Friction mode ``+1`` / ``0`` / ``-1`` (an integer).
        friction: Friction force per unit inertia [rad/s^2].
        a0: Gravity term [1/s^2].
        c1: Friction level against positive motion [rad/s^2].
        c2: Friction level against negative motion [rad/s^2].
        u: Input held over the period [rad/s^2].
        t0: Start of the period [s].
        t1: End of the period [s].
        events: Float buffer ``(capacity, EVENT_WIDTH)`` for the mode changes (see
            :func:`pendulum_events`); those beyond its capacity are counted, not written.

    Returns:
        ``(y, y_dot, mode, friction, count)``: the state at ``t1`` and the number of mode
        changes in the period.
    """
    count = 0
    if y_dot == 0.0:  # at rest at the period start (stuck, or just reset): u decides
        drive = u - a0 * math.sin(y)
        new, f_new = _slip(drive, c1, c2, 0)
        if new != mode:
            kind = _BREAKAWAY if mode == 0 else (_STICK if new == 0 else _REVERSAL)
            count = _push(events, count, t0, kind, y, 0.0, friction, f_new)
            y_dot = 0.0
        mode, friction = new, f_new
    t = t0
    for _ in range(MAX_EVENTS):
        if mode == 0 or t >= t1:
            return y, y_dot, mode, friction, count  # stuck: the drive is constant
        accel = u + (-c1 if mode > 0 else c2)
        t, y, v, hit = pendulum_flow(y, y_dot, mode, accel, a0, t, t1)
        if not hit:
            return y, v, mode, friction, count
        # The slip direction that just ended has acceleration <= 0 here: exclude it.
        new, f_new = _slip(u - a0 * math.sin(y), c1, c2, mode)
        kind = _STICK if new == 0 else _REVERSAL
        count = _push(events, count, t, kind, y, v, friction, f_new)
        y_dot, mode, friction = 0.0, new, f_new
    raise RuntimeError("more than MAX_EVENTS friction-mode changes in one sample period")


@njit(cache=True, error_model="numpy")
def block_period(theta, theta_dot, alpha, p, r, g, rest_speed, u, t0, t1, events):
    """Advance one rocking block over a sample period ``[t0, t1]`` (seed Sec. 5.1, Housner's form).

    The flow on one side ``s`` of ``theta = 0`` follows :func:`block_flow` to the first of
    its events; an impact scales ``theta'`` by ``r`` (and leaves the block at rest when the
    rebound is below ``rest_speed``), a block at rest uplifts when
    ``|u| > g tan(alpha)`` and the equation at ``theta = 0`` accelerates it away, and a
    tip-over ends the period (the state frozen at ``|theta| = alpha``).

    Args:
        theta: Tilt [rad].
        theta_dot: Tilt rate [rad/s].
        alpha: Slenderness angle [rad].
        p: Frequency parameter [rad/s].
        r: Coefficient of restitution [-].
        g: Gravitational acceleration [m/s^2].
        rest_speed: Rest threshold [rad/s].
        u: Ground acceleration held over the period [m/s^2].
        t0: Start of the period [s].
        t1: End of the period [s].
        events: Float buffer ``(capacity, EVENT_WIDTH)`` for the events (see
            :func:`block_events`); those beyond its capacity are counted, not written.

    Returns:
        ``(theta, theta_dot, tipped, count)``: the state at ``t1`` (at the tip-over
        instant for a block that tips), whether it tipped and the number of events.
    """
    p2 = p * p
    ug = u / g
    count = 0
    t = t0
    for _ in range(MAX_EVENTS):
        if t >= t1:
            return theta, theta_dot, False, count
        if theta == 0.0 and theta_dot == 0.0:
            # At rest, flat: the equation at theta = 0+ (0-) gives
            # theta'' = -p^2 cos(alpha) (tan(alpha) + u/g)  (resp. (u/g - tan(alpha))),
            # so the block lifts to theta > 0 iff u < -g tan(alpha) and to theta < 0
            # iff u > g tan(alpha); otherwise it stays down for the whole period.
            if abs(u) <= g * math.tan(alpha):
                return theta, theta_dot, False, count
            side = 1.0 if u < 0.0 else -1.0
            pivot = side * alpha
            if side * -p2 * (math.sin(pivot) + ug * math.cos(pivot)) <= 0.0:
                return theta, theta_dot, False, count  # above the threshold by rounding only
            count = _push(events, count, t, _UPLIFT, theta, theta_dot, theta, theta_dot)
        else:
            side = math.copysign(1.0, theta if theta != 0.0 else theta_dot)
        pivot = side * alpha
        s_p, c_p = math.sin(pivot), math.cos(pivot)
        b = p2 * (c_p - ug * s_p)
        c = -p2 * (s_p + ug * c_p)
        t, x, v, event = block_flow(theta, theta_dot, side, alpha, b, c, t, t1)
        if event == EVENT_NONE:
            theta, theta_dot = x, v
        elif event == EVENT_IMPACT:  # theta back to 0: switch pivot corner
            rebound = r * v
            count = _push(events, count, t, _IMPACT, x, v, 0.0, rebound)
            theta, theta_dot = 0.0, rebound
            if abs(rebound) < rest_speed:
                theta_dot = 0.0
                count = _push(events, count, t, _REST, 0.0, rebound, 0.0, 0.0)
        else:  # tip-over: |theta| reached alpha
            theta, theta_dot = side * alpha, v
            count = _push(events, count, t, _TIP, theta, v, theta, v)
            return theta, theta_dot, True, count
    raise RuntimeError("more than MAX_EVENTS events in one sample period")


@njit(cache=True, error_model="numpy")
def pendulum_rows(y, y_dot, mode, friction, a0, c1, c2, u, t0, t1, active, events, counts):
    """:func:`pendulum_period` on each ``active`` row of ``(N,)`` arrays, in place.

    ``events`` is ``(N, capacity, EVENT_WIDTH)``; ``counts[i]`` receives row ``i``'s count
    (0 for an inactive row, whose state is left as it is).
    """
    for i in range(y.shape[0]):
        if active[i]:
            y[i], y_dot[i], mode[i], friction[i], counts[i] = pendulum_period(
                y[i], y_dot[i], mode[i], friction[i], a0[i], c1[i], c2[i], u[i], t0[i], t1[i],
                events[i],
            )  # fmt: skip
        else:
            counts[i] = 0


@njit(cache=True, error_model="numpy")
def block_rows(
    theta, theta_dot, tipped, alpha, p, r, g, rest_speed, u, t0, t1, active, events, counts
):
    """:func:`block_period` on each ``active`` row not ``tipped`` of ``(N,)`` arrays, in place.

    ``events`` is ``(N, capacity, EVENT_WIDTH)``; ``counts[i]`` receives row ``i``'s count
    (0 for a row left as it is: inactive, or tipped over before the period).
    """
    for i in range(theta.shape[0]):
        if active[i] and not tipped[i]:
            theta[i], theta_dot[i], tipped[i], counts[i] = block_period(
                theta[i], theta_dot[i], alpha[i], p[i], r[i], g[i], rest_speed[i], u[i], t0[i],
                t1[i], events[i],
            )  # fmt: skip
        else:
            counts[i] = 0


# --------------------------------------------------------------------- events


def event_buffer(capacity: int = EVENT_CAPACITY, n: int | None = None) -> Array:
    """An event buffer for :func:`pendulum_period` / :func:`block_period` (``n``: per row).

    Args:
        capacity: Events it holds (per row).
        n: ``None`` for one env, else the number of rows of the row kernels' buffer.

    Returns:
        A float array of shape ``(capacity, EVENT_WIDTH)`` or ``(n, capacity, EVENT_WIDTH)``.
    """
    shape = (capacity, EVENT_WIDTH) if n is None else (n, capacity, EVENT_WIDTH)
    return np.zeros(shape)


def pendulum_events(events: Array, count: int) -> list[Event]:
    """The first ``count`` rows of a pendulum event buffer as ``Event`` objects.

    Kinds ``"breakaway"``, ``"reversal"`` and ``"stick"`` (all impulsive), with the states
    ``{"y", "y_dot", "friction"}`` before and after (``y_dot`` 0 after).
    """
    return [
        Event(
            t,
            PENDULUM_KINDS[int(kind)],
            {"y": y, "y_dot": y_dot, "friction": f_before},
            {"y": y, "y_dot": 0.0, "friction": f_after},
            True,
        )
        for t, kind, y, y_dot, f_before, f_after in events[:count].tolist()
    ]


def block_events(events: Array, count: int) -> list[Event]:
    """The first ``count`` rows of a block event buffer as ``Event`` objects.

    Kinds ``"impact"`` (impulsive), ``"rest"``, ``"uplift"`` and ``"tip"`` (not), with the
    states ``{"theta", "theta_dot"}`` before and after.
    """
    return [
        Event(
            t,
            BLOCK_KINDS[int(kind)],
            {"theta": a, "theta_dot": b},
            {"theta": c, "theta_dot": d},
            kind == _IMPACT,
        )
        for t, kind, a, b, c, d in events[:count].tolist()
    ]


# --------------------------------------------------------------------- vector helpers


def _state(value: Any, n: int, dtype: type = np.float64) -> Array:
    """``value`` as a fresh array of shape ``(n,)`` (a state the advance updates)."""
    a = np.array(value, dtype=dtype)
    return a if a.shape == (n,) else np.array(np.broadcast_to(a, (n,)))


def _param(value: Any, n: int) -> Array:
    """``value`` as a float array of shape ``(n,)``, not copied where it already is one."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (n,):
        return a
    return np.full(n, float(a)) if a.ndim == 0 else np.array(np.broadcast_to(a, (n,)))


def _active(active: Any, n: int) -> Array:
    """The ``(n,)`` bool mask of the rows to advance (``None``: all)."""
    if active is None:
        return np.ones(n, dtype=np.bool_)
    return _state(active, n, np.bool_)


def _run_rows(
    kernel: Any, states: Callable[[], tuple[Array, ...]], params: tuple, active: Array
) -> tuple[tuple[Array, ...], Array, Array]:
    """Run a row kernel on fresh ``states()``; ``(states, events, counts)`` after it.

    Where a row's events overflow the buffer, all rows are run again from fresh states
    with a buffer that holds them (the kernels are deterministic: the same bits).
    """
    n = active.shape[0]
    capacity = EVENT_CAPACITY
    while True:
        fresh = states()
        events = event_buffer(capacity, n)
        counts = np.zeros(n, dtype=np.int64)
        kernel(*fresh, *params, active, events, counts)
        most = int(counts.max()) if n else 0
        if most <= capacity:
            return fresh, events, counts
        capacity = most


def advance_pendulum(
    y: Any,
    y_dot: Any,
    mode: Any,
    friction: Any,
    a0: Any,
    c1: Any,
    c2: Any,
    u: Any,
    t0: Any,
    t1: Any,
    active: Any = None,
) -> tuple[Array, Array, Array, Array, list[tuple[int, Event]]]:
    """Advance ``N`` friction pendulums over one sample period, each exactly as the single env.

    Each row runs :func:`pendulum_period`, the kernel the single env
    (:class:`~impulsive_gym.envs.friction_pendulum.FrictionPendulumEnv`) calls, so every
    row is the single env to the bit.

    Args:
        y: Angles [rad], shape ``(N,)``.
        y_dot: Angular velocities [rad/s], ``(N,)``.
        mode: Friction modes ``+1`` / ``0`` / ``-1``, ``(N,)`` integers.
        friction: Friction forces per unit inertia [rad/s^2], ``(N,)``.
        a0: Gravity terms [1/s^2], ``(N,)`` or a scalar.
        c1: Friction levels against positive motion [rad/s^2], ``(N,)`` or a scalar.
        c2: Friction levels against negative motion [rad/s^2], ``(N,)`` or a scalar.
        u: Inputs held over the period [rad/s^2], ``(N,)`` or a scalar.
        t0: Start of the period [s], ``(N,)`` or a scalar.
        t1: End of the period [s], ``(N,)`` or a scalar, ``t1 > t0``.
        active: Optional ``(N,)`` bool mask: only these envs are advanced, the others are
            returned unchanged (``None``: all).

    Returns:
        ``(y, y_dot, mode, friction, events)``: new arrays (the inputs are not modified) of
        the state at ``t1``, and the mode changes of the period as ``(env index, Event)``
        pairs (kinds ``"breakaway"``, ``"reversal"``, ``"stick"``, all impulsive, with the
        before/after dicts ``{"y", "y_dot", "friction"}`` of the single env), in time order
        for each env.
    """
    n = np.shape(y)[0]

    def states() -> tuple[Array, ...]:
        return _state(y, n), _state(y_dot, n), _state(mode, n, np.int64), _state(friction, n)

    params = tuple(_param(v, n) for v in (a0, c1, c2, u, t0, t1))
    out, events, counts = _run_rows(pendulum_rows, states, params, _active(active, n))
    pairs = [
        (i, e)
        for i in np.flatnonzero(counts).tolist()
        for e in pendulum_events(events[i], counts[i])
    ]
    return (*out, pairs)


def advance_block(
    theta: Any,
    theta_dot: Any,
    tipped: Any,
    alpha: Any,
    p: Any,
    r: Any,
    g: Any,
    rest_speed: Any,
    u: Any,
    t0: Any,
    t1: Any,
    active: Any = None,
) -> tuple[Array, Array, Array, list[tuple[int, Event]]]:
    """Advance ``N`` rocking blocks over one sample period, each exactly as the single env.

    Each row runs :func:`block_period`, the kernel the single env
    (:class:`~impulsive_gym.envs.rocking_block.RockingBlockEnv`) calls, so every row is
    the single env to the bit.

    Args:
        theta: Tilts [rad], shape ``(N,)``.
        theta_dot: Tilt rates [rad/s], ``(N,)``.
        tipped: Whether each block has tipped over (it is then frozen), ``(N,)`` bools.
        alpha: Slenderness angles [rad], ``(N,)`` or a scalar.
        p: Frequency parameters [rad/s], ``(N,)`` or a scalar.
        r: Coefficients of restitution [-], ``(N,)`` or a scalar.
        g: Gravitational accelerations [m/s^2], ``(N,)`` or a scalar.
        rest_speed: Rest thresholds [rad/s], ``(N,)`` or a scalar.
        u: Ground accelerations held over the period [m/s^2], ``(N,)`` or a scalar.
        t0: Start of the period [s], ``(N,)`` or a scalar.
        t1: End of the period [s], ``(N,)`` or a scalar, ``t1 > t0``.
        active: Optional ``(N,)`` bool mask: only these envs are advanced, the others are
            returned unchanged (``None``: all).

    Returns:
        ``(theta, theta_dot, tipped, events)``: new arrays of the state at ``t1`` (frozen
        at the tip-over instant for a block that tips; ``tipped`` is then the env's
        ``terminated``), and the events of the period as ``(env index, Event)`` pairs with
        the single env's kinds (``"impact"``, impulsive; ``"rest"``, ``"uplift"``,
        ``"tip"``, not impulsive) and ``{"theta", "theta_dot"}`` dicts, in time order for
        each env.
    """
    n = np.shape(theta)[0]

    def states() -> tuple[Array, ...]:
        return _state(theta, n), _state(theta_dot, n), _state(tipped, n, np.bool_)

    params = tuple(_param(v, n) for v in (alpha, p, r, g, rest_speed, u, t0, t1))
    out, events, counts = _run_rows(block_rows, states, params, _active(active, n))
    pairs = [
        (i, e) for i in np.flatnonzero(counts).tolist() for e in block_events(events[i], counts[i])
    ]
    return (*out, pairs)
