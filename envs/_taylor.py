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
``x_{k+2} = (A [k = 0] + B s_k + C c_k) / ((k + 1)(k + 2))``. They are unrolled into
straight-line code for the fixed order :data:`ORDER` (generated once at import), which
uses only ``+ - * /`` and therefore runs unchanged on Python floats and on numpy arrays
of shape ``(N,)``: both do IEEE double arithmetic operation by operation (no fused
multiply-add), so the scalar and the vectorised integrations agree to the bit wherever
``math.sin``/``math.cos`` and ``np.sin``/``np.cos`` agree. At import a probe checks that
they agree (they use the same libm on the platforms tried); where they do not, the
vectorised path evaluates ``math.sin``/``math.cos`` element by element.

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
iterations); the vectorised version freezes each element at its own stop, so both give
the same bits. Two roots inside
one sub-step without a sign change at its end (a touch-and-go) are ruled out for the
velocity: ``v = x'`` obeys ``v'' = f'(x) v`` with ``|f'| <= R``, so by Sturm's comparison
theorem its zeros are at least ``pi / sqrt(R) > h`` apart. For the block's ``theta`` they
are not (a ground acceleration can turn the block back just below 0), so when the velocity
changes sign inside a sub-step its zero ``tau_v`` (unique, by the same argument) is found
and ``G(tau_v)`` tested: ``theta`` has its only extremum of the sub-step there.

:func:`pendulum_flow` and :func:`block_flow` are the scalar integrators that the single
envs call; :func:`advance_pendulum` and :func:`advance_block` advance ``N`` envs over a
sample period at once with numpy, applying every event at its own instant, and give the
same results to the bit as ``N`` single envs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .base import Event

ORDER = 12  # order K of the Taylor polynomial of x
THETA = 0.1  # sub-step in units of 1/lambda (see the module docstring for the bound)
NEWTON_ITERATIONS = 60  # cap of the safeguarded Newton iteration of an event root
ROOT_TOLERANCE = 1e-15  # Newton stops at a step below this fraction of the bracket
MAX_SUBSTEPS = 10_000_000  # safety net of one integration call
_MIN_SCALE = 1e-150  # floor of lambda [1/s]: keeps h finite for A = B = C = 0

Array = np.ndarray


# --------------------------------------------------------------------- generated core


def _source(order: int, with_c: bool) -> str:
    """Python source of the coefficient and step functions of ``order`` (``C`` or not)."""
    args = "x0, v0, s0, c0, A, B, C" if with_c else "x0, v0, s0, c0, A, B"
    body = []
    body.append("    x1 = v0")
    body.append("    x2 = (A + B * s0 + C * c0) / 2.0" if with_c else "    x2 = (A + B * s0) / 2.0")
    body.append("    y1 = v0")
    body.append("    y2 = 2.0 * x2")
    for k in range(1, order - 1):
        ts = " + ".join(f"y{j} * c{k - j}" for j in range(1, k + 1))
        tc = " + ".join(f"y{j} * s{k - j}" for j in range(1, k + 1))
        if k == 1:
            body.append(f"    s1 = {ts}")
            body.append(f"    c1 = -({tc})")
        else:
            body.append(f"    s{k} = ({ts}) / {float(k)!r}")
            body.append(f"    c{k} = -({tc}) / {float(k)!r}")
        denominator = float((k + 1) * (k + 2))
        if with_c:
            body.append(f"    x{k + 2} = (B * s{k} + C * c{k}) / {denominator!r}")
        else:
            body.append(f"    x{k + 2} = B * s{k} / {denominator!r}")
        body.append(f"    y{k + 2} = {float(k + 2)!r} * x{k + 2}")
    xs = ", ".join(f"x{k}" for k in range(order + 1))
    coefficients = [f"def coefficients({args}):", *body, f"    return [{xs}]"]
    x_h = f"x{order}"
    for k in range(order - 1, -1, -1):
        x_h = f"({x_h}) * h + x{k}"
    v_h = f"y{order}"
    for k in range(order - 1, 0, -1):
        v_h = f"({v_h}) * h + y{k}"
    step = [f"def step({args}, h):", *body, f"    return {x_h}, {v_h}"]
    return "\n".join(coefficients) + "\n\n\n" + "\n".join(step) + "\n"


def _compile(order: int, with_c: bool) -> tuple[Callable[..., Any], Callable[..., Any], str]:
    source = _source(order, with_c)
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<taylor order {order}{' with C' if with_c else ''}>", "exec"), namespace)
    return namespace["coefficients"], namespace["step"], source


coefficients_abc, step_abc, _SOURCE_ABC = _compile(ORDER, True)
coefficients_ab, step_ab, _SOURCE_AB = _compile(ORDER, False)
coefficients_abc.__doc__ = """Coefficients ``[x_0, ..., x_K]`` of ``x'' = A + B sin x + C cos x``.

Args: ``x0`` [rad], ``v0`` [rad/s], ``s0 = sin x0``, ``c0 = cos x0``, ``A`` [rad/s^2],
``B``, ``C`` [1/s^2]; floats or arrays of one shape. ``x_k`` is in rad/s^k.
"""
step_abc.__doc__ = """``(x(h), x'(h))`` of the order-K Taylor polynomial (see ``coefficients_abc``).

The same arithmetic as ``horner(coefficients_abc(...), h)`` and
``horner(velocity_coefficients(...), h)``, fused for speed; ``h`` in s.
"""
coefficients_ab.__doc__ = "``coefficients_abc`` with ``C = 0`` (the pendulum)."
step_ab.__doc__ = "``step_abc`` with ``C = 0`` (the pendulum)."


def horner(coefficients: Sequence[Any], tau: Any) -> Any:
    """Value at ``tau`` of the polynomial ``sum_k coefficients[k] tau^k`` (Horner's scheme)."""
    r = coefficients[-1]
    for a in coefficients[-2::-1]:
        r = r * tau + a
    return r


def velocity_coefficients(xs: Sequence[Any]) -> list[Any]:
    """Coefficients ``[k x_k]`` (``k = 1..K``) of ``x'(tau)``, as the generated code forms them."""
    return [xs[1]] + [float(k) * xs[k] for k in range(2, len(xs))]


def _derivative(gs: Sequence[Any]) -> list[Any]:
    return [float(k) * gs[k] for k in range(1, len(gs))]


def step_scale(A: Any, B: Any, C: Any) -> Any:
    """The rate ``sqrt(|A| + sqrt(B^2 + C^2))`` [1/s] of the sub-step bound, floored."""
    if isinstance(B, float):
        return max(math.sqrt(abs(A) + math.sqrt(B * B + C * C)), _MIN_SCALE)
    return np.maximum(np.sqrt(abs(A) + np.sqrt(B * B + C * C)), _MIN_SCALE)


def _pendulum_scale(A: Any, B: Any) -> Any:
    """:func:`step_scale` with ``C = 0``: ``sqrt(|A| + |B|)``, floored."""
    if isinstance(B, float):
        return max(math.sqrt(abs(A) + abs(B)), _MIN_SCALE)
    return np.maximum(np.sqrt(abs(A) + abs(B)), _MIN_SCALE)


# --------------------------------------------------------------------- sine and cosine


def _probe_numpy_trig() -> bool:
    """Whether ``np.sin``/``np.cos`` agree with ``math.sin``/``math.cos`` on a probe set."""
    rng = np.random.default_rng(20240601)
    x = np.concatenate(
        [rng.uniform(-w, w, 512) for w in (1e-6, 1.0, 4.0, 100.0, 1e4)] + [np.zeros(1)]
    )
    values = x.tolist()
    return bool(
        np.array_equal(np.sin(x), np.array([math.sin(v) for v in values]))
        and np.array_equal(np.cos(x), np.array([math.cos(v) for v in values]))
    )


NUMPY_TRIG_IS_MATH = _probe_numpy_trig()


def vsin(x: Array) -> Array:
    """Element-wise sine that matches ``math.sin`` to the bit (``np.sin`` where it does)."""
    if NUMPY_TRIG_IS_MATH:
        return np.sin(x)
    return np.array([math.sin(v) for v in x.tolist()], dtype=np.float64)  # pragma: no cover


def vcos(x: Array) -> Array:
    """Element-wise cosine that matches ``math.cos`` to the bit (``np.cos`` where it does)."""
    if NUMPY_TRIG_IS_MATH:
        return np.cos(x)
    return np.array([math.cos(v) for v in x.tolist()], dtype=np.float64)  # pragma: no cover


# --------------------------------------------------------------------- root finding


def root(gs: Sequence[float], lo: float, hi: float, g_lo: float, g_hi: float) -> float:
    """A root in ``[lo, hi]`` of the polynomial ``gs`` with ``G(lo) > 0 >= G(hi)``.

    Newton's method from the secant point, a step that leaves the bracket (or a zero
    derivative) replaced by bisection; the bracket shrinks to each iterate by the sign of
    ``G`` there. It stops at the first step shorter than :data:`ROOT_TOLERANCE` times the
    initial bracket (the iterate after that step is returned) or after
    :data:`NEWTON_ITERATIONS` iterations.

    Args:
        gs: Polynomial coefficients (floats), lowest order first.
        lo: Left end of the bracket, ``G(lo) > 0``.
        hi: Right end of the bracket, ``G(hi) <= 0``.
        g_lo: ``G(lo)``.
        g_hi: ``G(hi)``.

    Returns:
        The root ``tau`` (in the units of ``lo``, ``hi``).
    """
    ds = _derivative(gs)
    tol = ROOT_TOLERANCE * (hi - lo)
    tau = lo + (hi - lo) * (g_lo / (g_lo - g_hi))
    for _ in range(NEWTON_ITERATIONS):
        g = horner(gs, tau)
        d = horner(ds, tau)
        if g > 0.0:
            lo = tau
        else:
            hi = tau
        new = tau - g / d if d != 0.0 else math.nan
        if not (lo <= new and new <= hi):
            new = 0.5 * (lo + hi)
        if abs(new - tau) <= tol:
            return new
        tau = new
    return tau


def root_vector(gs: Sequence[Array], lo: Array, hi: Array, g_lo: Array, g_hi: Array) -> Array:
    """:func:`root` on arrays, element by element with the same arithmetic.

    An element that meets the stopping rule keeps its result while the others iterate on.
    """
    ds = [*_derivative(gs), np.zeros_like(lo)]
    both = np.array([[g, d] for g, d in zip(gs, ds, strict=True)])  # (K + 1, 2, n)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tol = ROOT_TOLERANCE * (hi - lo)
        tau = lo + (hi - lo) * (g_lo / (g_lo - g_hi))
        done = np.zeros(tau.shape, dtype=np.bool_)
        result = tau
        for _ in range(NEWTON_ITERATIONS):
            g, d = horner(both, tau)
            positive = g > 0.0
            lo = np.where(positive, tau, lo)
            hi = np.where(positive, hi, tau)
            new = tau - g / d
            inside = (lo <= new) & (new <= hi)
            new = np.where(inside, new, 0.5 * (lo + hi))
            finish = ~done & (abs(new - tau) <= tol)
            result = np.where(finish, new, result)
            done |= finish
            if done.all():
                return result
            tau = np.where(done, tau, new)
    return np.where(done, result, tau)


# --------------------------------------------------------------------- scalar flows


def _substep(t: float, t1: float, scale: float, speed: float) -> tuple[float, float]:
    """The next sub-step ``h = THETA / max(lambda, |x'|)`` [s] from ``t``, and its end.

    The last sub-step of an interval ends on ``t1`` exactly.
    """
    h = THETA / (scale if scale > speed else speed)
    end = t + h
    if end >= t1:
        return t1 - t, t1
    return h, end


def _substep_vector(t: Array, t1: Array, scale: Array, speed: Array) -> tuple[Array, Array]:
    """:func:`_substep` on arrays: the same arithmetic, elementwise."""
    h = THETA / np.where(scale > speed, scale, speed)
    end = t + h
    last = end >= t1
    return np.where(last, t1 - t, h), np.where(last, t1, end)


def pendulum_flow(
    y: float, y_dot: float, mode: int, accel: float, a0: float, t: float, t1: float
) -> tuple[float, float, float, bool]:
    """Integrate the pendulum in slip mode ``mode`` from ``t`` to ``t1`` or to ``y' = 0``.

    ``y'' = accel - a0 sin y`` while ``mode y' > 0``; the event is the return of ``y'`` to
    zero (the slip direction's velocity leaves zero at a slip start, ``y' = 0`` then does
    not count).

    Args:
        y: Angle at ``t`` [rad].
        y_dot: Angular velocity at ``t`` [rad/s], ``mode y_dot >= 0``.
        mode: Slip direction, ``+1`` or ``-1``.
        accel: Input plus kinetic friction ``u + F`` [rad/s^2].
        a0: Gravity term [1/s^2].
        t: Start time [s].
        t1: End of the interval [s], ``t1 > t``.

    Returns:
        ``(t, y, y_dot, event)``: the time reached [s] (``t1``, or the event instant), the
        state there, and whether ``y'`` returned to zero.
    """
    sin, cos = math.sin, math.cos
    b = -a0
    scale = math.sqrt(abs(accel) + abs(b))  # _pendulum_scale, inlined
    if scale < _MIN_SCALE:
        scale = _MIN_SCALE
    m = float(mode)
    for _ in range(MAX_SUBSTEPS):
        h, end = _substep(t, t1, scale, abs(y_dot))
        s0 = sin(y)
        c0 = cos(y)
        if m * y_dot > 0.0:
            y_h, v_h = step_ab(y, y_dot, s0, c0, accel, b, h)
            if m * v_h > 0.0:
                y, y_dot, t = y_h, v_h, end
                if end == t1:
                    return t, y, y_dot, False
                continue
        xs = coefficients_ab(y, y_dot, s0, c0, accel, b)
        vs = velocity_coefficients(xs)
        gs = [m * c for c in (vs if y_dot != 0.0 else vs[1:])]  # m y'(tau) [/ tau]
        g_lo = gs[0]
        g_hi = horner(gs, h)
        if g_lo > 0.0 and g_hi > 0.0:  # a slip start that goes on
            y, y_dot, t = horner(xs, h), horner(vs, h), end
            if end == t1:
                return t, y, y_dot, False
            continue
        tau = 0.0 if g_lo <= 0.0 else root(gs, 0.0, h, g_lo, g_hi)
        t_event = t + tau
        return (t_event if t_event < end else end), horner(xs, tau), horner(vs, tau), True
    raise RuntimeError(f"more than {MAX_SUBSTEPS} sub-steps in one integration")  # pragma: no cover


EVENT_NONE, EVENT_IMPACT, EVENT_TIP = 0, 1, 2


def block_flow(
    theta: float,
    theta_dot: float,
    side: float,
    alpha: float,
    b: float,
    c: float,
    t: float,
    t1: float,
) -> tuple[float, float, float, int]:
    """Integrate the block rocking on the corner of ``side`` from ``t`` to ``t1`` or an event.

    ``theta'' = b sin theta + c cos theta`` (see the module docstring for ``b``, ``c``);
    the events are ``side theta`` falling to 0 (an impact; a start on ``theta = 0`` does not
    count) and ``side theta`` rising to ``alpha`` (tip-over), the earlier one first.

    Args:
        theta: Tilt at ``t`` [rad], ``side theta >= 0``.
        theta_dot: Tilt rate at ``t`` [rad/s]; ``side theta_dot > 0`` where ``theta = 0``
            unless the block lifts off from rest (``theta_dot = 0``, ``side c > 0``).
        side: ``+1`` (right corner) or ``-1``.
        alpha: Slenderness angle [rad].
        b: ``p^2 (cos P - (u/g) sin P)`` [1/s^2], ``P = side alpha``.
        c: ``-p^2 (sin P + (u/g) cos P)`` [1/s^2].
        t: Start time [s].
        t1: End of the interval [s], ``t1 > t``.

    Returns:
        ``(t, theta, theta_dot, event)``: the time reached [s], the state there and
        :data:`EVENT_NONE`, :data:`EVENT_IMPACT` or :data:`EVENT_TIP`.
    """
    sin, cos = math.sin, math.cos
    scale = step_scale(0.0, b, c)
    s = side
    for _ in range(MAX_SUBSTEPS):
        h, end = _substep(t, t1, scale, abs(theta_dot))
        s0 = sin(theta)
        c0 = cos(theta)
        if theta != 0.0:
            x_h, v_h = step_abc(theta, theta_dot, s0, c0, 0.0, b, c, h)
            sx_h = s * x_h
            sv0 = s * theta_dot
            sv_h = s * v_h
            if (
                sx_h > 0.0
                and alpha - sx_h > 0.0
                and not (sv0 < 0.0 and sv_h > 0.0)
                and not (sv0 > 0.0 and sv_h < 0.0)
            ):
                theta, theta_dot, t = x_h, v_h, end
                if end == t1:
                    return t, theta, theta_dot, EVENT_NONE
                continue
        xs = coefficients_abc(theta, theta_dot, s0, c0, 0.0, b, c)
        vs = velocity_coefficients(xs)
        x_h = horner(xs, h)
        v_h = horner(vs, h)
        sxs = [s * a for a in xs]
        if theta != 0.0:
            gi = sxs
            gi_h = s * x_h
        else:  # leaving theta = 0: s theta / tau (or / tau^2 from rest) instead
            gi = sxs[1:] if theta_dot != 0.0 else sxs[2:]
            gi_h = horner(gi, h)
        gt_h = alpha - s * x_h
        hi_impact = h if gi_h <= 0.0 else -1.0
        hi_tip = h if gt_h <= 0.0 else -1.0
        gi_hi, gt_hi = gi_h, gt_h
        sv0 = s * theta_dot
        sv_h = s * v_h
        if (sv0 < 0.0 and sv_h > 0.0) or (sv0 > 0.0 and sv_h < 0.0):
            # The velocity changes sign: theta's extremum in the sub-step is its zero.
            q = -s if sv0 < 0.0 else s  # q theta' falls from > 0 to < 0
            gv = [q * a for a in vs]
            tau_v = root(gv, 0.0, h, gv[0], q * v_h)
            x_v = horner(xs, tau_v)
            if sv0 < 0.0 and hi_impact < 0.0 and s * x_v <= 0.0:
                hi_impact, gi_hi = tau_v, s * x_v
            if sv0 > 0.0 and hi_tip < 0.0 and alpha - s * x_v <= 0.0:
                hi_tip, gt_hi = tau_v, alpha - s * x_v
        if hi_impact < 0.0 and hi_tip < 0.0:
            theta, theta_dot, t = x_h, v_h, end
            if end == t1:
                return t, theta, theta_dot, EVENT_NONE
            continue
        event, tau = EVENT_NONE, math.inf
        if hi_impact >= 0.0:
            event, tau = EVENT_IMPACT, root(gi, 0.0, hi_impact, gi[0], gi_hi)
        if hi_tip >= 0.0:
            gt = [alpha - sxs[0]] + [-a for a in sxs[1:]]
            tau_tip = root(gt, 0.0, hi_tip, gt[0], gt_hi)
            if tau_tip < tau:
                event, tau = EVENT_TIP, tau_tip
        t_event = t + tau
        return (t_event if t_event < end else end), horner(xs, tau), horner(vs, tau), event
    raise RuntimeError(f"more than {MAX_SUBSTEPS} sub-steps in one integration")  # pragma: no cover


# --------------------------------------------------------------------- vectorised advance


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


def _rows(value: Any, rows: Array) -> Any:
    """``value[rows]`` for an array of shape ``(N,)``, ``value`` itself for a scalar."""
    a = np.asarray(value)
    return a if a.ndim == 0 else a[rows]


def _on_rows(advance: Callable[..., tuple], active: Array, states: tuple, params: tuple) -> tuple:
    """``advance`` on the ``active`` rows only; the other rows' states come back unchanged.

    ``states`` are the ``(N,)`` state arrays (copies, written in place), ``params`` the
    parameters (arrays or scalars); ``advance`` returns the new states and the events
    ``(row, Event)`` of its rows, renumbered here to the full arrays'.
    """
    rows = np.flatnonzero(active)
    sub = advance(*(x[rows] for x in states), *(_rows(v, rows) for v in params))
    for full, part in zip(states, sub[:-1], strict=True):
        full[rows] = part
    return (*states, [(int(rows[j]), e) for j, e in sub[-1]])


def _slip_mode_vector(tau: Array, c1: Array, c2: Array, exclude: Any) -> Array:
    """:func:`~impulsive_gym.envs.friction_pendulum.slip_mode` on arrays (``-1``/``0``/``+1``)."""
    positive = (tau - c1 > 0.0) & (exclude != 1)
    negative = (tau + c2 < 0.0) & (exclude != -1)
    return np.where(positive, 1, np.where(negative, -1, 0))


def _friction_vector(mode: Array, tau: Array, c1: Array, c2: Array) -> Array:
    """Friction [rad/s^2] in ``mode`` under the net drive ``tau``: static ``-tau`` or kinetic."""
    return np.where(mode == 0, -tau, np.where(mode > 0, -c1, c2))


def _mode_change_kind(old: int, new: int) -> str:
    if old == 0:
        return "breakaway"
    if new == 0:
        return "stick"
    return "reversal"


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

    The same stick-slip law and the same arithmetic as the single env's ``_advance``
    (:class:`~impulsive_gym.envs.friction_pendulum.FrictionPendulumEnv`): a pendulum at
    rest at ``t0`` takes the mode the new input gives it; each slipping one is integrated
    sub-step by sub-step (one per pass of a loop that runs while any env has time left),
    and every return of ``y'`` to zero is applied at its own instant by the stick-slip
    rule, excluding the direction that just ended.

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
    y = np.array(y, dtype=np.float64)
    n = y.shape[0]
    y_dot = _state(y_dot, n)
    mode = _state(mode, n, np.int64)
    friction = _state(friction, n)
    if active is not None:
        return _on_rows(
            advance_pendulum, active, (y, y_dot, mode, friction), (a0, c1, c2, u, t0, t1)
        )
    a0, c1, c2, u = (_param(v, n) for v in (a0, c1, c2, u))
    t, t1 = _state(t0, n), _param(t1, n)
    events: list[tuple[int, Event]] = []

    # At rest at the period start (stuck, or just reset): the new input decides.
    i = np.flatnonzero(y_dot == 0.0)
    if i.size:
        drive = u[i] - a0[i] * vsin(y[i])
        new = _slip_mode_vector(drive, c1[i], c2[i], 0)
        f_new = _friction_vector(new, drive, c1[i], c2[i])
        for j in np.flatnonzero(new != mode[i]).tolist():
            k = int(i[j])
            before = {"y": float(y[k]), "y_dot": 0.0, "friction": float(friction[k])}
            after = {"y": float(y[k]), "y_dot": 0.0, "friction": float(f_new[j])}
            kind = _mode_change_kind(int(mode[k]), int(new[j]))
            events.append((k, Event(float(t[k]), kind, before, after, True)))
        mode[i] = new
        friction[i] = f_new

    for _ in range(MAX_SUBSTEPS):
        i = np.flatnonzero((mode != 0) & (t < t1))
        if not i.size:
            break
        x, v, m, ti, t1i = y[i], y_dot[i], mode[i].astype(np.float64), t[i], t1[i]
        accel = u[i] + np.where(m > 0.0, -c1[i], c2[i])
        b = -a0[i]
        h, end = _substep_vector(ti, t1i, _pendulum_scale(accel, b), abs(v))
        xs = coefficients_ab(x, v, vsin(x), vcos(x), accel, b)
        vs = velocity_coefficients(xs)
        x_h, v_h = horner(xs, h), horner(vs, h)
        # m y'(tau), divided by tau at a slip start (y' = 0 there).
        start = v == 0.0
        if start.any():
            shifted = [*vs[1:], np.zeros_like(v)]
            gs = [m * np.where(start, a, b_) for a, b_ in zip(shifted, vs, strict=True)]
            g_hi = np.where(start, horner(gs, h), m * v_h)
        else:
            gs = [m * a for a in vs]
            g_hi = m * v_h  # = horner(gs, h): a sign change commutes with rounding
        g_lo = gs[0]
        hit = (g_lo <= 0.0) | (g_hi <= 0.0)
        go = ~hit
        y[i[go]], y_dot[i[go]], t[i[go]] = x_h[go], v_h[go], end[go]
        if not hit.any():
            continue
        e = np.flatnonzero(hit)
        tau = np.zeros(e.size)
        need = g_lo[e] > 0.0
        if need.any():
            en = e[need]
            tau[need] = root_vector(
                [g[en] for g in gs], np.zeros(en.size), h[en], g_lo[en], g_hi[en]
            )
        x_e = horner([a[e] for a in xs], tau)
        v_e = horner([a[e] for a in vs], tau)
        t_e = ti[e] + tau
        t_e = np.where(t_e < end[e], t_e, end[e])
        k = i[e]
        drive = u[k] - a0[k] * vsin(x_e)
        new = _slip_mode_vector(drive, c1[k], c2[k], mode[k])
        f_new = _friction_vector(new, drive, c1[k], c2[k])
        for j, kk in enumerate(k.tolist()):
            before = {"y": float(x_e[j]), "y_dot": float(v_e[j]), "friction": float(friction[kk])}
            after = {"y": float(x_e[j]), "y_dot": 0.0, "friction": float(f_new[j])}
            kind = _mode_change_kind(int(mode[kk]), int(new[j]))
            events.append((kk, Event(float(t_e[j]), kind, before, after, True)))
        y[k], y_dot[k], t[k] = x_e, 0.0, t_e
        mode[k], friction[k] = new, f_new
    else:  # pragma: no cover - every pass advances each env by a sub-step or an event
        raise RuntimeError(f"more than {MAX_SUBSTEPS} passes in one sample period")
    return y, y_dot, mode, friction, events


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

    The same impact, rest, uplift and tip-over rules and the same arithmetic as the single
    env's ``_advance`` (:class:`~impulsive_gym.envs.rocking_block.RockingBlockEnv`), one
    sub-step per env per pass of a loop that runs while any env has time left, every
    event applied at its own instant.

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
    theta = np.array(theta, dtype=np.float64)
    n = theta.shape[0]
    theta_dot = _state(theta_dot, n)
    tipped = _state(tipped, n, np.bool_)
    if active is not None:
        params = (alpha, p, r, g, rest_speed, u, t0, t1)
        return _on_rows(advance_block, active, (theta, theta_dot, tipped), params)
    alpha, p, r, g, rest_speed, u = (_param(v, n) for v in (alpha, p, r, g, rest_speed, u))
    t, t1 = _state(t0, n), _param(t1, n)
    p2 = p * p
    ug = u / g
    parked = np.zeros(n, dtype=np.bool_)  # at rest and staying down for the period
    events: list[tuple[int, Event]] = []

    for _ in range(MAX_SUBSTEPS):
        i = np.flatnonzero(~tipped & ~parked & (t < t1))
        if not i.size:
            break
        th, v = theta[i], theta_dot[i]
        side = np.copysign(1.0, np.where(th != 0.0, th, v))
        rest = (th == 0.0) & (v == 0.0)
        if rest.any():
            j = np.flatnonzero(rest)
            k = i[j]
            threshold = g[k] * np.array([math.tan(a) for a in alpha[k].tolist()])
            s_up = np.where(u[k] < 0.0, 1.0, -1.0)
            pivot = s_up * alpha[k]
            lift = (abs(u[k]) > threshold) & (
                s_up * -p2[k] * (vsin(pivot) + ug[k] * vcos(pivot)) > 0.0
            )
            parked[k[~lift]] = True
            for kk in k[lift].tolist():
                state = {"theta": float(theta[kk]), "theta_dot": float(theta_dot[kk])}
                events.append((kk, Event(float(t[kk]), "uplift", state, dict(state), False)))
            side[j] = s_up
            keep = ~rest
            keep[j[lift]] = True
            i, th, v, side = i[keep], th[keep], v[keep], side[keep]
            if not i.size:
                continue
        ti, t1i, a = t[i], t1[i], alpha[i]
        pivot = side * a
        s_p, c_p = vsin(pivot), vcos(pivot)
        b = p2[i] * (c_p - ug[i] * s_p)
        c = -p2[i] * (s_p + ug[i] * c_p)
        h, end = _substep_vector(ti, t1i, step_scale(0.0, b, c), abs(v))
        xs = coefficients_abc(th, v, vsin(th), vcos(th), 0.0, b, c)
        vs = velocity_coefficients(xs)
        x_h, v_h = horner(xs, h), horner(vs, h)
        s = side
        sxs = [s * q for q in xs]
        leave = th == 0.0
        if leave.any():
            zero = np.zeros_like(th)
            from_rest = leave & (v == 0.0)
            once = [*sxs[1:], zero]
            twice = [*sxs[2:], zero, zero]
            gi = [
                np.where(from_rest, q2, np.where(leave, q1, q0))
                for q0, q1, q2 in zip(sxs, once, twice, strict=True)
            ]
            gi_h = np.where(leave, horner(gi, h), s * x_h)
        else:
            gi, gi_h = sxs, s * x_h
        gt_h = a - s * x_h
        hi_impact = np.where(gi_h <= 0.0, h, -1.0)
        hi_tip = np.where(gt_h <= 0.0, h, -1.0)
        gi_hi, gt_hi = gi_h, gt_h
        sv0, sv_h = s * v, s * v_h
        falling_min = (sv0 < 0.0) & (sv_h > 0.0)
        rising_max = (sv0 > 0.0) & (sv_h < 0.0)
        turn = np.flatnonzero(falling_min | rising_max)
        if turn.size:
            q = np.where(sv0[turn] < 0.0, -s[turn], s[turn])
            gv = [q * w[turn] for w in vs]
            tau_v = root_vector(gv, np.zeros(turn.size), h[turn], gv[0], q * v_h[turn])
            sx_v = s[turn] * horner([w[turn] for w in xs], tau_v)
            touch = falling_min[turn] & (hi_impact[turn] < 0.0) & (sx_v <= 0.0)
            hi_impact[turn[touch]], gi_hi[turn[touch]] = tau_v[touch], sx_v[touch]
            g_v = a[turn] - sx_v
            touch = rising_max[turn] & (hi_tip[turn] < 0.0) & (g_v <= 0.0)
            hi_tip[turn[touch]], gt_hi[turn[touch]] = tau_v[touch], g_v[touch]
        hit = (hi_impact >= 0.0) | (hi_tip >= 0.0)
        go = ~hit
        theta[i[go]], theta_dot[i[go]], t[i[go]] = x_h[go], v_h[go], end[go]
        if not hit.any():
            continue
        e = np.flatnonzero(hit)
        tau = np.full(e.size, np.inf)
        kind = np.zeros(e.size, dtype=np.int64)
        imp = np.flatnonzero(hi_impact[e] >= 0.0)
        if imp.size:
            w = e[imp]
            tau[imp] = root_vector(
                [q[w] for q in gi], np.zeros(w.size), hi_impact[w], gi[0][w], gi_hi[w]
            )
            kind[imp] = EVENT_IMPACT
        tip = np.flatnonzero(hi_tip[e] >= 0.0)
        if tip.size:
            w = e[tip]
            gt = [a[w] - sxs[0][w]] + [-q[w] for q in sxs[1:]]
            tau_tip = root_vector(gt, np.zeros(w.size), hi_tip[w], gt[0], gt_hi[w])
            earlier = tau_tip < tau[tip]
            tau[tip[earlier]] = tau_tip[earlier]
            kind[tip[earlier]] = EVENT_TIP
        x_e = horner([q[e] for q in xs], tau)
        v_e = horner([q[e] for q in vs], tau)
        t_e = ti[e] + tau
        t_e = np.where(t_e < end[e], t_e, end[e])
        k = i[e]
        t[k] = t_e
        for j, kk in enumerate(k.tolist()):
            te, xe, ve = float(t_e[j]), float(x_e[j]), float(v_e[j])
            if kind[j] == EVENT_IMPACT:
                rebound = float(r[kk]) * ve
                before = {"theta": xe, "theta_dot": ve}
                bounced = {"theta": 0.0, "theta_dot": rebound}
                events.append((kk, Event(te, "impact", before, bounced, True)))
                theta[kk], theta_dot[kk] = 0.0, rebound
                if abs(rebound) < rest_speed[kk]:
                    theta_dot[kk] = 0.0
                    flat = {"theta": 0.0, "theta_dot": 0.0}
                    events.append((kk, Event(te, "rest", dict(bounced), flat, False)))
            else:
                theta[kk], theta_dot[kk] = float(s[e[j]]) * float(a[e[j]]), ve
                state = {"theta": float(theta[kk]), "theta_dot": ve}
                events.append((kk, Event(te, "tip", state, dict(state), False)))
                tipped[kk] = True
    else:  # pragma: no cover - every pass advances each env by a sub-step or an event
        raise RuntimeError(f"more than {MAX_SUBSTEPS} passes in one sample period")
    return theta, theta_dot, tipped, events
