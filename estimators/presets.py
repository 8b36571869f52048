r"""Estimator presets for the four plants of the seed (Sec. 3.1, 5).

Each preset is a :class:`~.model.ModelDescription` derived here, and a filter design
chosen from the sample period ``dt`` and a lower bound ``dwell`` on the time between two
switches:

* thermostat (eq. 10-11): ``y' = -a y + b q`` with ``q`` piecewise constant, so
  ``y'' + a y' = sum_j +-b delta(t - t_j)``: terms ``(y, 2, 1)``, ``(y, 1, a)``.
* bouncing ball (eq. 30-32): ``y'' = -g + u/m`` between impacts, velocity jumps at the
  impacts: ``y'' + g * 1 + m_inv * (-u) = sum_k sigma_k delta(t - t_k)``: terms
  ``(y, 2, 1)``, ``(1, 0, g)`` and, with a force input, ``(-u, 0, m_inv)``, ``m = 1 / m_inv``.
* rocking block (Housner; the seed's eq. 30 is garbled):
  ``theta'' + p^2 f(theta, u) = sum_k sigma_k delta(t - t_k)`` with
  ``f = sin(alpha sgn(theta) - theta) + (u / g) cos(alpha sgn(theta) - theta)``, ``alpha``
  and ``g`` known: terms ``(theta, 2, 1)``, ``(f, 0, p2)``. ``f`` jumps with ``sgn(theta)``
  at the impacts; it is never differentiated, so that is allowed.
* friction pendulum (eq. 36-37, corrected): ``y'' + a0 sin y = F + u`` with the Coulomb
  force ``F`` piecewise constant between velocity reversals; one more derivative turns
  its jumps into impulses: ``y''' + a0 (sin y)' - u' = sum_j sigma_j delta(t - t_j)``,
  terms ``(y, 3, 1)``, ``(sin y, 1, a0)``, ``(u, 1, -1)``. Eq. (38) as printed,
  ``M_1 = s^3 h w_0 - 3 s^2 h w_1 + 3 s h w_2 + s h z_0 - h z_1``, drops the last
  Leibniz term ``- h w_3`` of ``h * (alpha y''')`` and flips the sign of the input's
  ``h * (alpha u')``; the reversed Leibniz rule of :mod:`.annihilation` builds both
  correctly. While the pendulum *sticks* under a varying input, ``F = a0 sin y - u``
  varies too and the model does not hold: windows over such phases are inconsistent.

Filter design (all rows inside the dwell bound): ``N = n + 1`` boxes (the rows ``s h``
of the rectangular pencil need ``N >= n + 1``), a second row
delayed by a fraction (:data:`DESIGN`) of the support ``S`` (just under the dwell bound),
knots filling the rest, rounded down to whole samples; ``alpha_1`` a ``C^n`` smooth step
rising over one support (it annihilates the initial conditions, eq. 6, and is 1
afterwards, so no switch falls on a zero of it) and
``alpha_2``, ``alpha_3`` the same step times ``sin(omega t)`` and ``cos(omega t)`` with
a period of 3 supports (1.5 for the pendulum; the third column adds the minors of every
column pair and fills the zeros of the sine: measured, 1.3-1.7x lower errors than two
columns). These were chosen by measurement at the seed's noise levels
(``benchmarks/bench_estimators.py``): the
seed's ``sin^p`` pairs and longer delays gave 2-5x larger errors.

The thermostat, ball and block presets add the :class:`~.gate.SwitchGate` (the
entrywise equations of the windows found switch-free, :data:`GATE`); the pendulum's
minors alone are better in the median. ``switch_gate=False`` gives the seed's method.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from .annihilation import AnnihilationEstimator, EstimatorConfig
from .filters import BSplineFilter, FilterDesignError
from .model import ModelDescription, Term
from .modulating import ModulatingFunction, SmoothStep

# Per model: (filter order N - model order n, delay of the second row as a fraction of
# the support, period of alpha_2's sine in supports), chosen by measurement at the
# seed's noise levels (benchmarks/bench_estimators.py). The pendulum wants a longer
# delay and a faster alpha: measured over 3 starts (y0 = 0.4, 0.5, 0.6) and 2 dwell
# bounds (5, 5.5 s), 20 noise seeds each, N = n + 1 with period 1.5 gave a median error
# 0.73-2.4 %, against 1.4-2.8 % for the earlier N = n + 2 with period 3 (lower in all 6).
DESIGN = {
    "thermostat": (1, 0.12, 3.0),
    "bouncing-ball": (1, 0.12, 3.0),
    "rocking-block": (1, 0.12, 3.0),
    "friction-pendulum": (1, 0.25, 1.5),
}

MODELS = ("thermostat", "bouncing-ball", "rocking-block", "friction-pendulum")

# The switch gate's threshold per model, in noise standard deviations (absent: off).
# Measured at the seed's noise over 20 seeds (benchmarks/bench_estimators.py), median
# (p90) error without and with the gate: thermostat 2.4 (11) % and 1.8 (4.1) %, ball
# 12.6 (21) % and 2.7 (5.8) %, block 3.2 (6.6) % and 2.4 (6.6) % on the 3 s record
# (2.4 % and 0.7 % over 6 s). The pendulum's minors are better in the median, 0.75 %
# against 0.81 % (p90 3.3 % against 1.1 %), and cost 2-4 us a sample less: its gate is
# off (``switch_gate=3.0`` turns it on).
SWITCH_GATE = 3.0
GATE = dict.fromkeys(("thermostat", "bouncing-ball", "rocking-block"), SWITCH_GATE)

# Default lower bounds on the dwell time [s] for the envs' default parameters.
DEFAULT_DWELL = {
    "thermostat": 1.0,  # the bands' inner edges are 1.07 s apart at a = 1.3, b = 6.5
    "bouncing-ball": 0.5,  # flights shorten geometrically; valid for the first bounces
    "rocking-block": 0.4,
    "friction-pendulum": 5.0,  # half a period of sqrt(a0) = 0.45 rad/s is 7 s
}


def model_description(
    name: str, *, with_input: bool = False, alpha: float = 0.25, g: float = 9.81
) -> ModelDescription:
    """The class-(8) model of a plant.

    Args:
        name: One of :data:`MODELS`.
        with_input: Ball only: include the force term (estimates ``m`` too).
        alpha: Block only: slenderness angle [rad], known.
        g: Block only: gravitational acceleration [m/s^2], known.

    Returns:
        The model description.
    """
    if name == "thermostat":
        return ModelDescription(name, (Term("y", "y", 2, 1.0), Term("y", "y", 1, "a")))
    if name == "bouncing-ball":
        terms = [Term("y", "y", 2, 1.0), Term("1", "1", 0, "g")]
        if with_input:
            terms.append(Term("-u", "-u", 0, "m_inv"))
        return ModelDescription(name, tuple(terms), uses_input=with_input)
    if name == "rocking-block":
        if not (0 < alpha < math.pi / 2):
            raise ValueError(f"alpha must be in (0, pi/2) [rad], actual value: {alpha!r}")
        if not (0 < g < math.inf):
            raise ValueError(f"g must be finite and > 0 [m/s^2], actual value: {g!r}")
        housner = Term("f", "housner", 0, "p2", (("alpha", float(alpha)), ("g", float(g))))
        return ModelDescription(name, (Term("theta", "y", 2, 1.0), housner), uses_input=True)
    if name == "friction-pendulum":
        return ModelDescription(
            name,
            (Term("y", "y", 3, 1.0), Term("sin y", "sin y", 1, "a0"), Term("u", "u", 1, -1.0)),
            uses_input=True,
        )
    raise ValueError(f"model must be one of {MODELS}, actual value: {name!r}")


def design(
    order: int,
    dt: float,
    dwell: float,
    extra_order: int = 1,
    delay_fraction: float = 0.12,
    alpha_period: float = 3.0,
) -> EstimatorConfig:
    """Filters and modulating functions for a model of order ``n`` (see module doc).

    Args:
        order: Model order ``n``.
        dt: Sample period [s].
        dwell: Lower bound on the dwell time [s]; the support ends just before it.
        extra_order: ``N - n`` >= 1 (the rectangular pencil's ``s h`` rows need 1).
        delay_fraction: Delay of the second row as a fraction of the support.
        alpha_period: Period of ``alpha_2``'s sine, in supports (> 0).

    Raises:
        FilterDesignError: If the sampling is too coarse for the dwell bound.
    """
    if not (0 < dwell < math.inf):
        raise FilterDesignError(f"dwell must be finite and > 0 [s], actual value: {dwell!r}")
    if not (0 < dt < math.inf):
        raise FilterDesignError(f"dt must be finite and > 0 [s], actual value: {dt!r}")
    if extra_order < 1 or not (0 < delay_fraction < 1) or not (0 < alpha_period < math.inf):
        raise FilterDesignError(
            f"extra_order must be >= 1, delay_fraction in (0, 1) and alpha_period > 0, "
            f"actual values: {extra_order!r}, {delay_fraction!r}, {alpha_period!r}"
        )
    n_box = order + extra_order
    support = dwell * (1 - 1e-9)
    lag = math.floor(delay_fraction * support / dt + 1e-9)
    d = math.floor((support - lag * dt) / (n_box * dt) + 1e-9)
    if d < 2 or lag < 1:
        raise FilterDesignError(
            f"dt = {dt!r} s is too coarse for a dwell bound of {dwell!r} s: a knot needs "
            f"at least 2 samples ({n_box} knots and a delay must fit in the dwell time)"
        )
    filt = BSplineFilter(n_box, d * dt)
    s = n_box * d * dt + lag * dt
    omega = 2 * math.pi / (alpha_period * s)
    alphas = (
        SmoothStep(s, order),
        SmoothStep(s, order, ModulatingFunction.sin_power(omega, 1)),
        SmoothStep(s, order, ModulatingFunction.sin_power(omega, 0, cos_power=1)),
    )
    return EstimatorConfig(filt, (0.0, lag * dt), (0, 1), alphas)


def check_support(config: EstimatorConfig, dwell: float) -> None:
    """Raise ``FilterDesignError`` unless the filters' support is shorter than ``dwell``.

    The seed's own Sec. 4.1 filter ``((1 - e^{-1.5 s})/s)^4`` has support 6 s for a dwell
    time of 2 s: several switches then share a window and eq. (14) no longer isolates one.
    """
    if not config.support < dwell:
        raise FilterDesignError(
            f"the filter support N T + tau = {config.support!r} s must be shorter than the "
            f"dwell bound {dwell!r} s (at most one switch in each window)"
        )


# How a model unknown is reported: the ball's force term is linear in m_inv = 1 / m, and
# m is what is reported (name, power).
REPORTED = {"m_inv": ("m", -1.0)}


def _renamed(values: Mapping[str, float], table: Mapping[str, tuple[str, float]]):
    """``values`` with each name in ``table`` renamed and raised to its power (0 -> inf)."""
    out = {}
    for name, value in values.items():
        new, power = table.get(name, (name, 1.0))
        out[new] = value if power == 1.0 else (value**power if value else math.inf)
    return out


def reported_values(values: Mapping[str, float]) -> dict[str, float]:
    """Model unknowns to reported parameters (``m_inv`` to ``m = 1 / m_inv``, inf at 0)."""
    return _renamed(values, REPORTED)


def model_values(values: Mapping[str, float]) -> dict[str, float]:
    """Reported parameters to model unknowns (``m`` to ``m_inv = 1 / m``, inf at 0)."""
    return _renamed(values, {new: (name, 1.0 / p) for name, (new, p) in REPORTED.items()})


def make_estimator(
    name: str,
    dt: float,
    *,
    dwell: float | None = None,
    known: Mapping[str, float] | None = None,
    with_input: bool = False,
    alpha: float = 0.25,
    g: float = 9.81,
    config: EstimatorConfig | None = None,
    switch_gate: bool | float | None = True,
) -> AnnihilationEstimator:
    """The preset estimator of a plant.

    Args:
        name: One of :data:`MODELS`.
        dt: Sample period [s].
        dwell: Lower bound on the dwell time [s] (default: :data:`DEFAULT_DWELL`).
        known: Unknowns to hold at given values.
        with_input: Ball only: estimate ``m`` from the force input too.
        alpha: Block only: slenderness angle [rad].
        g: Block only: gravity [m/s^2].
        config: A hand-made filter design instead of the preset's (checked against the
            dwell bound).
        switch_gate: The :class:`~.gate.SwitchGate`: True, the preset's (:data:`GATE`);
            False or None, off (the minors alone); a number, on with that threshold.

    Returns:
        The estimator; its unknowns are ``a`` (thermostat), ``g`` and ``m`` (ball),
        ``p2`` (block), ``a0`` (pendulum).
    """
    model = model_description(name, with_input=with_input, alpha=alpha, g=g)
    known = dict(known or {})
    if with_input and "m" in known:  # the model's unknown is m_inv = 1 / m
        m = known["m"]
        if not (0 < m < math.inf):
            raise ValueError(f"known m must be finite and > 0 [kg], actual value: {m!r}")
        known = model_values(known)
    dwell = DEFAULT_DWELL[name] if dwell is None else float(dwell)
    config = design(model.order, dt, dwell, *DESIGN[name]) if config is None else config
    check_support(config, dwell)
    report = dict(REPORTED) if with_input else None
    gate = switch_gate
    if gate is True:
        gate = GATE.get(name)
    elif gate is False or gate is None:
        gate = None
    elif not (isinstance(gate, (int, float)) and 0 < gate < math.inf):
        raise ValueError(
            f"switch_gate must be a bool or a finite number > 0, actual value: {gate!r}"
        )
    # every preset's unknown is a positive constant: a, g, 1 / m, p^2, a0
    return AnnihilationEstimator(
        model, config, dt, known=known or None, report=report, switch_gate=gate, positive=True
    )
