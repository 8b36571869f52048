"""Event-located integration of smooth segments (for plants without a closed-form flow).

Between two events a plant's state obeys a smooth ODE ``x' = f(t, x)``. This module
integrates it with ``scipy.integrate.solve_ivp`` (DOP853, tight tolerances) until the end
of the interval or the first zero of one of the event functions, whichever comes first.
solve_ivp locates the event instant by Brent's method on the solver's dense output (to a
few ulps of the dense output), so with these tolerances it is good to about 1e-12 s, well
inside the 1e-9 s the plants promise.

The friction pendulum and the rocking block used it until they moved to the Taylor series
of :mod:`._taylor` (20x faster, and vectorisable); it stays as the independent reference
against which ``tests/test_taylor.py`` checks that series.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp

RTOL = 1e-12  # relative tolerance of the segment integration
ATOL = 1e-13  # absolute tolerance of the segment integration [state units]


class Segment(NamedTuple):
    """Result of :func:`integrate_segment`.

    Attributes:
        t: Time reached [s]: the end of the interval or the event instant.
        x: State at ``t``, shape ``(n,)``.
        event: Index of the event function that fired, or ``None``.
    """

    t: float
    x: np.ndarray
    event: int | None


EventFn = Callable[[float, np.ndarray], float]


def integrate_segment(
    fun: Callable[[float, np.ndarray], np.ndarray],
    t0: float,
    x0: np.ndarray,
    t1: float,
    events: Sequence[tuple[EventFn, int]] = (),
) -> Segment:
    """Integrate ``x' = fun(t, x)`` from ``t0`` to ``t1`` or to the first event.

    Args:
        fun: Right-hand side, returning an array of shape ``(n,)``.
        t0: Start time [s].
        x0: State at ``t0``, shape ``(n,)``.
        t1: End of the interval [s], ``t1 > t0``.
        events: Pairs ``(g, direction)``: an event fires where ``g(t, x)`` crosses zero in
            the given direction (+1 upward, -1 downward, 0 both). A zero of ``g`` at ``t0``
            itself does not fire when ``g`` then moves away from zero against the
            event's direction (e.g. ``direction=-1`` and ``g`` growing).

    Returns:
        The :class:`Segment` reached.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if t1 <= t0:
        return Segment(t0, x0.copy(), None)
    wrapped = []
    for g, direction in events:

        def ev(t: float, x: np.ndarray, g: EventFn = g) -> float:
            return g(t, x)

        ev.terminal = True  # type: ignore[attr-defined]
        ev.direction = direction  # type: ignore[attr-defined]
        wrapped.append(ev)
    sol = solve_ivp(
        fun,
        (t0, t1),
        x0,
        method="DOP853",
        rtol=RTOL,
        atol=ATOL,
        events=wrapped or None,
    )
    if not sol.success:  # pragma: no cover - DOP853 on these smooth fields does not fail
        raise RuntimeError(f"segment integration failed on [{t0}, {t1}]: {sol.message}")
    if wrapped and sol.status == 1:
        fired = [i for i, te in enumerate(sol.t_events) if len(te)]
        i = min(fired, key=lambda j: sol.t_events[j][0])
        return Segment(float(sol.t_events[i][0]), np.asarray(sol.y_events[i][0], float), i)
    return Segment(float(sol.t[-1]), np.asarray(sol.y[:, -1], dtype=np.float64), None)
