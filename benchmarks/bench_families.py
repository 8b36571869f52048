"""Two-stage identification on seeded random scenario families (issue 25, item 1).

``bench_estimators.py`` and ``bench_identify.py`` measure each estimator on one fixed
record per plant. Here every record is drawn from a *family*: per plant,
:func:`draw` (``draw(model, rng) -> Scenario``) draws the physical parameters over wide
ranges, the initial state, the input (none, sine, chirp or PRBS of random amplitude
and frequency, for the plants that have one), the sample period (20 Hz - 1 kHz,
log-uniform), the noise (Gaussian or uniform, std 0.3-5 % of the noise-free output's
range, log-uniform) and the record's length (3-30 switches, log-uniform), and
sometimes starts or cuts the record shortly before the first or after the last switch.
The ranges are the module constants (:data:`DT_RANGE`, :data:`NOISE_RANGE`, ...) and
the ``_plan_*`` functions.

A record uses only the part of its simulation where the model holds: it ends before
a ball or block comes to rest, a block uplifts from rest or tips over, the pendulum
sticks or goes over the top; and before the gaps between switches fall below
:data:`MIN_GAP` or :data:`GAP_RATIO` of the longest (impact cascades). Its dwell bound
is :data:`MARGIN` x the least gap between its consecutive true switches (the record's
start and end are no switches). Where the preset's filter does not fit that bound at
the drawn sample period, the period is drawn again below ``dwell / 12`` (so the
sample periods are log-uniform only where the plant allows); a draw with fewer than
:data:`MIN_SWITCHES` usable switches, or shorter than two filter supports (what
``identify``'s detector needs), is drawn again, and :data:`MAX_ATTEMPTS` failed draws
make the record "skipped". The page lists why draws were redrawn.

A record is reproducible from ``(family seed, index)``: its generator is
``numpy.random.default_rng([seed, plant number in MODELS, index])``, which draws the
scenario, the env's reset seed (the thermostat's thresholds, a new one inside its band
at every switch) and the noise, added here to the env's noise-free output.

Per record :func:`~impulsive_gym.estimators.identify` runs at stage 2 (it keeps stage
1's estimate in ``params_stage1``) with the scenario's dwell bound, the block's known
``alpha`` and ``with_input=True`` for a forced ball; every exception is caught and
reported. Per plant the table gives: the stage-1 and stage-2 relative errors (median
and 90th percentile over records of the worst parameter of each record; per
parameter in the second table); the stage-2 error in units of the Cramér-Rao bound
with the instants unknown (:func:`~impulsive_gym.estimators.refine.crlb`,
``free_times=True``, Gaussian noise of the record's std; for uniform noise a
reference, not a bound): the RMS over records of ``|error| / CRLB_t`` and its median,
and the RMS in units of the bound with the instants known (the pendulum's reversals
and the block's impacts are events of the state, ``y' = 0`` and ``theta = 0``, which
stage 2 imposes: it need not pay for timing them freely, and may beat ``CRLB_t``);
the same over the records whose ``status`` is ``ok``; detection recall, false alarms
(per true instant) and the median ``|timing error|`` in sample periods (greedy
matching within half the filter support, as ``bench_identify.py``), and the recall
of the evident switches: those whose noise-free evidence (:func:`evidence`) is below
the detection threshold squared are left out and counted (a switch a few samples
before the end shows in those samples only, the block's last impacts rock at the
noise level: no detector at that threshold finds them but by chance); the calibration
``rms(error / stderr)`` of stage 2's standard errors (and of stage 1's relative
standard errors); the run time of ``identify`` per record (median, max; the numba
kernels are loaded before the first record); the failures, the records whose stage 2
equals stage 1 exactly, the records with a negative or non-finite stage-2 parameter
(each with how many of them had status ``ok``), the statuses where ``identify``
reports one, and how many records with a status other than ``ok`` have a stage-2
error within :data:`FINE` bounds all the same. The ball's mass is normalised in
``m_inv = 1 / m`` (the model's unknown, that of the bound and of the fit's standard
error).

Seeds: **1 is the tuning seed** (look at its records while changing the estimators);
the report uses another, :data:`REPORT_SEED` (2), so that the page is not measured on
the records the estimators were tuned on.

Run: ``python benchmarks/bench_families.py [--records 200] [--seed 2] [--workers 2]
[--models thermostat ...] [--quick] [--out PATH | --no-page]``; writes
``docs/benchmarks/families.md``. ``--index 17 --models rocking-block --seed 1`` runs
that one record and prints its scenario and identification.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_identify import match

import impulsive_gym.envs  # noqa: F401  (registers the env ids)
from impulsive_gym.estimators import identify
from impulsive_gym.estimators.filters import FilterDesignError
from impulsive_gym.estimators.presets import (
    DESIGN,
    MODELS,
    design,
    model_description,
    model_values,
)
from impulsive_gym.estimators.refine import crlb, fit_segments
from impulsive_gym.estimators.segments import segment_model
from impulsive_gym.estimators.switching import DEFAULT_THRESHOLD
from impulsive_gym.scripts.report import one_thread_per_worker
from impulsive_gym.scripts.speed import page_header

REPORT_SEED = 2  # the family seed of the report; 1 is the tuning seed
ENV_IDS = {
    "thermostat": "impulsive/Thermostat-v0",
    "bouncing-ball": "impulsive/BouncingBall-v0",
    "rocking-block": "impulsive/RockingBlock-v0",
    "friction-pendulum": "impulsive/FrictionPendulum-v0",
}
DT_RANGE = (1e-3, 5e-2)  # sample period [s], log-uniform (1 kHz - 20 Hz)
NOISE_RANGE = (0.003, 0.05)  # noise std / range of the noise-free output, log-uniform
SWITCH_RANGE = (3, 30)  # switches a record is drawn to hold, log-uniform
MIN_SWITCHES = 2  # fewer usable switches: the scenario is drawn again
MARGIN = 0.9  # dwell bound = MARGIN x the least gap between the record's true switches
# The record is cut before its gaps fall below 15 ms or a tenth of its longest gap
# (the ball's and the free block's impact cascades): a dwell bound far below the
# longest gap makes the filters far shorter than the record's slow phases.
MIN_GAP = 0.015  # [s]
GAP_RATIO = 0.1
NEAR_END = 0.25  # probability that the record starts (ends) shortly before (after) a switch
MAX_SAMPLES = 100_000  # the simulation stops there (it bounds a record's length)
MAX_ATTEMPTS = 10  # redraws before a scenario counts as skipped
FINE = 3.0  # a stage-2 error within FINE x CRLB_t: a status other than ok was too cautious
NOISE_KINDS = ("gaussian", "uniform")
INPUT_KINDS = ("none", "sine", "chirp", "prbs")
PRBS_BITS = 256
# Impulsive event kinds that end the part of a simulation a record may use, as every
# non-impulsive one does (a ball or block at rest, an uplift, a tip-over): the
# pendulum's stick phases, where a varying input breaks the level model.
BAD_KINDS = {"friction-pendulum": ("stick", "breakaway")}


class ScenarioSkipped(Exception):
    """No valid scenario in :data:`MAX_ATTEMPTS` draws (the message says why)."""


class _Redraw(Exception):
    """One attempt of :func:`draw` failed (the message says why)."""


@dataclasses.dataclass(frozen=True)
class Excitation:
    """An open-loop input ``u(t)`` in the plant's input units (N, m/s^2, rad/s^2).

    Attributes:
        kind: ``"none"``, ``"sine"``, ``"chirp"`` or ``"prbs"``.
        amplitude: Peak value (the PRBS switches between ``+-amplitude``).
        frequency: [Hz] the sine's frequency, the chirp's start, the PRBS bit rate.
        frequency_end: [Hz] the chirp's frequency at ``sweep`` and after.
        sweep: [s] duration of the chirp's linear sweep.
        phase: [rad] phase of the sine and the chirp.
        bits: The PRBS bits (0 or 1), repeated with period ``len(bits) / frequency``.
    """

    kind: str = "none"
    amplitude: float = 0.0
    frequency: float = 0.0
    frequency_end: float = 0.0
    sweep: float = 1.0
    phase: float = 0.0
    bits: tuple[int, ...] = ()

    def __call__(self, t: float) -> float:
        """The input at time ``t`` [s]."""
        if self.kind == "none":
            return 0.0
        if self.kind == "sine":
            return self.amplitude * math.sin(2 * math.pi * self.frequency * t + self.phase)
        if self.kind == "chirp":
            ts = min(t, self.sweep)
            f0, f1 = self.frequency, self.frequency_end
            cycles = f0 * ts + 0.5 * (f1 - f0) * ts * ts / self.sweep + f1 * max(0.0, t - ts)
            return self.amplitude * math.sin(2 * math.pi * cycles + self.phase)
        if self.kind == "prbs":
            bit = self.bits[math.floor(t * self.frequency) % len(self.bits)]
            return self.amplitude * (2 * bit - 1)
        raise ValueError(f"kind must be one of {INPUT_KINDS}, actual value: {self.kind!r}")


@dataclasses.dataclass
class Scenario:
    """One drawn record and the truth about it.

    Attributes:
        model: The plant (:data:`~impulsive_gym.estimators.presets.MODELS`).
        env_id: Its env.
        env_kwargs: Passed to ``gymnasium.make``: the physical parameters, ``dt``, ``u_max``.
        options: Reset options (initial state).
        reset_seed: The env's reset seed (the thermostat's switching thresholds).
        excitation: The input.
        dt: Sample period [s].
        start: Time of the record's first sample in the simulation [s].
        duration: Length of the record [s].
        noise: ``"gaussian"`` or ``"uniform"``.
        noise_level: Noise std over the range of the noise-free output [-].
        noise_std: Noise std [output units].
        truth: The true unknowns, reported names (``a``, ``g``, ``m``, ``p2``, ``a0``).
        identify_kwargs: Known constants for ``identify`` (``alpha``, ``with_input``).
        switch_times: The true switch instants inside the record [s].
        dwell: The dwell bound [s]: :data:`MARGIN` x the least gap between consecutive
            true switches (the record's start and end are no switches).
        redraws: Why the earlier draws of this scenario were not valid.
        t: Sample times [s] (from ``start``).
        y: Measured output (noise added).
        y_clean: Noise-free output.
        u: Input samples, held over each period (zeros for the thermostat).
    """

    model: str
    env_id: str
    env_kwargs: dict[str, float]
    options: dict[str, float]
    reset_seed: int
    excitation: Excitation
    dt: float
    start: float
    duration: float
    noise: str
    noise_level: float
    noise_std: float
    truth: dict[str, float]
    identify_kwargs: dict[str, Any]
    switch_times: np.ndarray
    dwell: float
    redraws: tuple[str, ...]
    t: np.ndarray = dataclasses.field(repr=False)
    y: np.ndarray = dataclasses.field(repr=False)
    y_clean: np.ndarray = dataclasses.field(repr=False)
    u: np.ndarray = dataclasses.field(repr=False)

    @property
    def uses_input(self) -> bool:
        """Whether the record has an input that ``identify`` is given."""
        return self.excitation.kind != "none"


def family_rng(model: str, seed: int, index: int) -> np.random.Generator:
    """The generator of record ``index`` of ``model``'s family with seed ``seed``."""
    return np.random.default_rng([seed, MODELS.index(model), index])


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def _excitation(
    rng: np.random.Generator, amplitude: float, omega: tuple[float, float], sweep: float
) -> Excitation:
    """A random input kind of peak ``amplitude``, angular frequencies in ``omega`` [rad/s]."""
    kind = INPUT_KINDS[int(rng.integers(len(INPUT_KINDS)))]
    if kind == "none":
        return Excitation()
    f = [_log_uniform(rng, *omega) / (2 * math.pi) for _ in range(2)]
    phase = float(rng.uniform(0, 2 * math.pi))
    if kind == "sine":
        return Excitation(kind, amplitude, f[0], phase=phase)
    if kind == "chirp":
        return Excitation(kind, amplitude, min(f), max(f), sweep, phase)
    bits = tuple(int(b) for b in rng.integers(2, size=PRBS_BITS))
    return Excitation(kind, amplitude, 2 * f[0], bits=bits)  # two bits a period


@dataclasses.dataclass
class _Plan:
    """What a plant's draw fixes before the sample period: all but the record itself."""

    env_kwargs: dict[str, float]
    options: dict[str, float]
    excitation: Excitation
    truth: dict[str, float]
    identify_kwargs: dict[str, Any]
    y_limit: float = math.inf  # the usable part ends where |y| exceeds it


def _plan_thermostat(rng: np.random.Generator, n_target: int) -> _Plan:
    """``a`` 0.3-3 1/s; the bands ``[min1, min2]``, ``[max1, max2]`` and ``b / a`` above them."""
    a = _log_uniform(rng, 0.3, 3.0)
    min2 = float(rng.uniform(0.5, 2.0))
    min1 = float(rng.uniform(0.0, 0.7)) * min2
    max1 = min2 + float(rng.uniform(1.0, 4.0))
    max2 = max1 + float(rng.uniform(0.2, 1.0)) * (max1 - min2)
    b = a * max2 * float(rng.uniform(1.1, 2.5))  # the heater's equilibrium above the band
    options = {"y0": float(rng.uniform(min2, max1)), "q0": int(rng.integers(2))}
    kwargs = {"a": a, "b": b, "min1": min1, "min2": min2, "max1": max1, "max2": max2}
    return _Plan(kwargs, options, Excitation(), {"a": a}, {})


def _plan_ball(rng: np.random.Generator, n_target: int) -> _Plan:
    """``g`` 3-25 m/s^2, ``e`` 0.5-0.9, ``m`` 0.2-5 kg, dropped from 0.3-10 m; force < 0.6 m g."""
    g = float(rng.uniform(3.0, 25.0))
    e = float(rng.uniform(0.5, 0.9))
    m = _log_uniform(rng, 0.2, 5.0)
    y0 = _log_uniform(rng, 0.3, 10.0)
    v0 = float(rng.uniform(-0.5, 0.5)) * math.sqrt(g * y0)
    flight = 2 * math.sqrt(2 * y0 / g)  # [s] the first flight from rest at y0
    amplitude = float(rng.uniform(0.05, 0.6)) * m * g  # below m g: the ball keeps falling
    omega = (0.5 * 2 * math.pi / flight, 6 * 2 * math.pi / flight)
    exc = _excitation(rng, amplitude, omega, n_target * flight)
    forced = exc.kind != "none"
    kwargs = {"g": g, "e": e, "m": m, "u_max": amplitude if forced else 1.0}
    truth = {"g": g, "m": m} if forced else {"g": g}
    return _Plan(kwargs, {"y0": y0, "v0": v0}, exc, truth, {"with_input": forced})


def _plan_block(rng: np.random.Generator, n_target: int) -> _Plan:
    """``p`` 1-4 rad/s, ``alpha`` 0.1-0.4 rad, tilted 0.1-0.6 alpha; ground 0.05-0.5 g tan alpha."""
    p = _log_uniform(rng, 1.0, 4.0)
    alpha = float(rng.uniform(0.1, 0.4))
    theta0 = float(rng.uniform(0.1, 0.6)) * alpha * (1 if rng.integers(2) else -1)
    amplitude = float(rng.uniform(0.05, 0.5)) * 9.81 * math.tan(alpha)
    exc = _excitation(rng, amplitude, (0.5 * p, 2.5 * p), n_target * 2 / p)
    kwargs = {"p": p, "alpha": alpha, "u_max": amplitude if exc.kind != "none" else 1.0}
    return _Plan(kwargs, {"theta0": theta0}, exc, {"p2": p * p}, {"alpha": alpha})


def _plan_pendulum(rng: np.random.Generator, n_target: int) -> _Plan:
    """``a0`` 0.15-0.5 1/s^2, ``c1``, ``c2`` 1-10 % of it, from 0.2-1.2 rad; torque 0.1-0.7 a0."""
    a0 = float(rng.uniform(0.15, 0.5))
    c1, c2 = (a0 * _log_uniform(rng, 0.01, 0.1) for _ in range(2))
    y0 = float(rng.uniform(0.2, 1.2)) * (1 if rng.integers(2) else -1)
    w0 = math.sqrt(a0)
    amplitude = float(rng.uniform(0.1, 0.7)) * a0
    exc = _excitation(rng, amplitude, (0.2 * w0, 1.5 * w0), n_target * math.pi / w0)
    kwargs = {"a0": a0, "c1": c1, "c2": c2, "u_max": amplitude if exc.kind != "none" else 1.0}
    return _Plan(kwargs, {"y0": y0}, exc, {"a0": a0}, {}, y_limit=math.pi)  # not over the top


PLANS = {
    "thermostat": _plan_thermostat,
    "bouncing-ball": _plan_ball,
    "rocking-block": _plan_block,
    "friction-pendulum": _plan_pendulum,
}


def simulate(
    model: str, plan: _Plan, dt: float, reset_seed: int, max_switches: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Noise-free samples of a plan, open loop, as :func:`~impulsive_gym.envs.rollout.rollout`.

    The simulation stops after ``max_switches`` switches, at an event that ends the
    usable part (a non-impulsive event, :data:`BAD_KINDS`, a tip-over, the pendulum
    over the top) or after
    :data:`MAX_SAMPLES` samples.

    Returns:
        ``(y, u, switch_times, t_valid)``: the output and the input held over each
        period from ``t = 0`` at ``dt``, the switch instants [s] and the end of the
        usable part [s].
    """
    env = gym.make(ENV_IDS[model], max_episode_steps=None, dt=dt, **plan.env_kwargs)
    base = env.unwrapped
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    _, info = env.reset(seed=reset_seed, options=dict(plan.options))
    y, u, switches = [info["y_true"]], [], []
    t_valid, seen = math.inf, 0
    bad = BAD_KINDS.get(model, ())
    for k in range(MAX_SAMPLES - 1):
        if discrete:
            action: Any = 0
        else:
            value = plan.excitation(k * dt) / base.u_max
            action = np.array([value], dtype=env.action_space.dtype)
        _, _, terminated, _, info = env.step(action)
        u.append(info["input"])
        y.append(info["y_true"])
        for event in base.events[seen:]:
            if not event.impulsive or event.kind in bad:
                t_valid = min(t_valid, event.t)
            elif event.t < t_valid:
                switches.append(event.t)
        seen = len(base.events)
        if terminated or abs(info["y_true"]) > plan.y_limit:
            t_valid = min(t_valid, info["t"])
        if t_valid < math.inf or len(switches) > max_switches:
            break
    u.append(u[-1] if u else 0.0)
    env.close()
    t_valid = min(t_valid, (len(y) - 1) * dt)
    return np.array(y), np.array(u, float), np.array(switches), t_valid


def _window(
    switches: np.ndarray, t_valid: float, n_target: int, dt: float, cuts: np.ndarray
) -> tuple[int, int]:
    """The record's first and last sample indices in a simulation (see module doc).

    The longest run of at most ``n_target`` first switches whose gaps stay above
    :data:`MIN_GAP` and :data:`GAP_RATIO` of the longest; the record starts at 0 or,
    with probability :data:`NEAR_END` (``cuts[0]``), 2 samples to a quarter of the least
    gap before the first switch; it ends 30-90 % of the way to the next switch (or the
    end of the usable part, at most the longest gap on) or, with probability
    :data:`NEAR_END` (``cuts[2]``), 2 samples to a quarter of the least gap after the
    last one.

    Args:
        switches: True switch instants of the simulation [s].
        t_valid: End of its usable part [s].
        n_target: Switches wanted.
        dt: Sample period [s].
        cuts: Four uniform draws in [0, 1): start near?, how near, end near?, how near.

    Raises:
        _Redraw: Fewer than :data:`MIN_SWITCHES` usable switches.
    """
    s = switches[switches < t_valid - dt]
    n = min(n_target, len(s))
    while n >= MIN_SWITCHES:
        gaps = np.diff(s[:n])
        if gaps.min() >= MIN_GAP and gaps.min() >= GAP_RATIO * gaps.max():
            break
        n -= 1
    if n < MIN_SWITCHES:
        raise _Redraw(f"fewer than {MIN_SWITCHES} usable switches")
    least, longest = float(np.diff(s[:n]).min()), float(np.diff(s[:n]).max())
    near = 2 * dt + cuts[1] * max(0.0, 0.25 * least - 2 * dt)
    start = max(0.0, s[0] - near) if cuts[0] < NEAR_END else 0.0
    after = min(s[n] if len(s) > n else t_valid, s[n - 1] + longest)
    if cuts[2] < NEAR_END:
        end = s[n - 1] + 2 * dt + cuts[3] * max(0.0, 0.25 * least - 2 * dt)
    else:
        end = s[n - 1] + (0.3 + 0.6 * cuts[3]) * (after - s[n - 1])
    end = min(end, t_valid)
    first = math.floor(start / dt + 1e-9)
    last = max(math.floor(end / dt + 1e-9), math.floor(s[n - 1] / dt) + 1)
    return first, last


def filter_support(model: str, dt: float, dwell: float) -> float:
    """The support [s] of the preset's filters for ``dt`` and ``dwell``; NaN if none fits."""
    try:
        return design(model_description(model).order, dt, dwell, *DESIGN[model]).support
    except FilterDesignError:
        return math.nan


def _attempt(model: str, rng: np.random.Generator) -> Scenario:
    """One draw of a scenario; raises :class:`_Redraw` where it is not valid."""
    n_target = round(_log_uniform(rng, SWITCH_RANGE[0], SWITCH_RANGE[1] + 0.5) - 0.5)
    plan = PLANS[model](rng, n_target)
    reset_seed = int(rng.integers(2**31))
    dt = _log_uniform(rng, *DT_RANGE)
    cuts = rng.uniform(size=4)
    redraw_dt = float(rng.uniform())
    for tries in range(2):
        y, u, switches, t_valid = simulate(model, plan, dt, reset_seed, n_target)
        first, last = _window(switches, t_valid, n_target, dt, cuts)
        t = np.arange(first, last + 1) * dt
        inside = switches[(switches > t[0]) & (switches < t[-1])]
        if len(inside) < MIN_SWITCHES:
            raise _Redraw(f"fewer than {MIN_SWITCHES} switches in the record")
        dwell = MARGIN * float(np.diff(inside).min())
        support = filter_support(model, dt, dwell)
        if math.isfinite(support):
            break
        # The filter needs ~11 samples in the dwell bound: a finer rate, log-uniform.
        high = min(DT_RANGE[1], dwell / 12)
        if tries or high <= DT_RANGE[0]:
            raise _Redraw("the preset's filter does not fit the dwell bound")
        dt = math.exp(math.log(DT_RANGE[0]) + redraw_dt * math.log(high / DT_RANGE[0]))
    if len(t) < 2 * math.ceil(support / dt) + 8:  # identify's detector needs that
        raise _Redraw("the record is shorter than two filter supports")
    y_clean = y[first : last + 1]
    level = _log_uniform(rng, *NOISE_RANGE)
    std = level * float(np.ptp(y_clean))
    kind = NOISE_KINDS[int(rng.integers(2))]
    if kind == "gaussian":
        noise = rng.normal(0.0, std, len(y_clean))
    else:
        noise = rng.uniform(-math.sqrt(3) * std, math.sqrt(3) * std, len(y_clean))
    return Scenario(
        model,
        ENV_IDS[model],
        {**plan.env_kwargs, "dt": dt},
        plan.options,
        reset_seed,
        plan.excitation,
        dt,
        float(t[0]),
        float(t[-1] - t[0]),
        kind,
        level,
        std,
        plan.truth,
        plan.identify_kwargs,
        inside,
        dwell,
        (),
        t,
        y_clean + noise,
        y_clean,
        u[first : last + 1],
    )


def draw(model: str, rng: np.random.Generator) -> Scenario:
    """A scenario of ``model``'s family (see the module doc for the ranges).

    Args:
        model: One of :data:`~impulsive_gym.estimators.presets.MODELS`.
        rng: The generator (:func:`family_rng`); the same state gives the same scenario.

    Returns:
        The scenario: at least :data:`MIN_SWITCHES` true switches, its dwell bound at
        most the least gap between them, the preset's filter fits it at its ``dt``.

    Raises:
        ScenarioSkipped: If :data:`MAX_ATTEMPTS` draws gave no valid scenario.
    """
    reasons = []
    for _ in range(MAX_ATTEMPTS):
        try:
            scenario = _attempt(model, rng)
        except _Redraw as why:
            reasons.append(str(why))
            continue
        scenario.redraws = tuple(reasons)
        return scenario
    raise ScenarioSkipped(collections.Counter(reasons).most_common(1)[0][0])


# ------------------------------------------------------------------------ metrics


def rms(values) -> float:
    """Root mean square of the finite values (NaN if none)."""
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    return float(np.sqrt(np.mean(v**2))) if len(v) else math.nan


def _median(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def _p90(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.percentile(v, 90)) if v else math.nan


def normalised(estimate: float, truth: float, scale: float) -> float:
    """``(estimate - truth) / scale``: an error in units of a bound or a standard error.

    NaN where the scale is not finite and positive.
    """
    if not (0 < scale < math.inf):
        return math.nan
    return (estimate - truth) / scale


def _model_name(name: str) -> str:
    return next(iter(model_values({name: 1.0})))


def evaluate(task: tuple[str, int, int]) -> dict[str, Any]:
    """Draw record ``(model, seed, index)``, identify it and measure the result.

    Returns:
        The record's metrics: ``skipped`` (the reason) or ``failure`` (the exception's
        message), else per parameter the relative errors ``stage1``, ``stage2``, the
        CRLB-normalised errors ``norm`` (instants unknown) and ``norm_known`` (known),
        and the calibrations ``cal2`` (``error / stderr``) and ``cal1`` (``relative
        error / rel_stderr``); the detection counts, the timing errors in sample
        periods, the run time [s] of ``identify`` (``time``) and of the whole record
        (``total``: draw, identify, bounds), ``same`` (stage 2 equals stage 1), ``bad``
        (non-positive or non-finite stage-2 parameters) and ``status``.
    """
    began = time.perf_counter()
    out = _evaluate(task)
    out["total"] = time.perf_counter() - began
    return out


def _evaluate(task: tuple[str, int, int]) -> dict[str, Any]:
    model, seed, index = task
    out: dict[str, Any] = {"model": model, "seed": seed, "index": index}
    try:
        sc = draw(model, family_rng(model, seed, index))
    except ScenarioSkipped as why:
        out["skipped"] = str(why)
        return out
    out.update(n_true=len(sc.switch_times), n_samples=len(sc.t), dt=sc.dt)
    out["redraws"] = list(sc.redraws)
    out.update(input=sc.excitation.kind, noise=sc.noise)
    u = sc.u if sc.uses_input else None
    start = time.perf_counter()
    try:
        res = identify(sc.model, sc.t, sc.y, u, dwell=sc.dwell, **sc.identify_kwargs)
    except Exception as exc:
        out["time"] = time.perf_counter() - start
        out["failure"] = f"{type(exc).__name__}: {exc}"
        return out
    out["time"] = time.perf_counter() - start
    seg = segment_model(sc.model, **sc.identify_kwargs)
    truth_m = model_values(sc.truth)
    u_seg = (sc.u if sc.uses_input else np.zeros_like(sc.y)) if seg.uses_input else None
    theta = [truth_m[k] for k in seg.theta]
    bounds = {}
    for free in (True, False):  # the instants unknown (CRLB_t), and known
        try:
            bounds[free] = crlb(
                seg, sc.t, sc.y_clean, u_seg, sc.switch_times, theta, sc.noise_std, free_times=free
            )
        except Exception as exc:  # the reference failed, not the estimator
            bounds[free] = {}
            out["crlb_failure"] = f"{type(exc).__name__}: {exc}"
    est_m = model_values(res.params)
    s1 = res.stage1
    for key in ("stage1", "stage2", "norm", "norm_known", "cal1", "cal2"):
        out[key] = {}
    for name, value in sc.truth.items():
        mname = _model_name(name)
        rel1 = res.params_stage1[name] / value - 1
        out["stage1"][name] = rel1
        out["stage2"][name] = res.params[name] / value - 1
        for key, free in (("norm", True), ("norm_known", False)):
            scale = bounds[free].get(mname, math.nan)
            out[key][name] = normalised(est_m[mname], truth_m[mname], scale)
        se = res.stderr.get(mname, res.stderr.get(name, math.nan))
        out["cal2"][name] = normalised(est_m[mname], truth_m[mname], se)
        rse = s1.rel_stderr.get(name, math.nan) if s1 is not None else math.nan
        out["cal1"][name] = normalised(rel1, 0.0, rse)
    config = design(model_description(sc.model).order, sc.dt, sc.dwell, *DESIGN[sc.model])
    found = np.asarray(res.switch_times)
    tol = 0.5 * config.filt.support
    hits, false, errs = match(sc.switch_times, found, tol)
    out.update(hits=hits, false=false, timing=[e / sc.dt for e in errs])
    weak = weak_switches(sc, seg, theta, u_seg)
    evident = np.delete(sc.switch_times, weak)
    out.update(n_weak=len(weak), n_evident=len(evident), hits_evident=match(evident, found, tol)[0])
    out["same"] = res.params == res.params_stage1
    out["bad"] = sorted(k for k, v in res.params.items() if not (0 < v < math.inf))
    out["status"] = getattr(res, "status", None)
    out["reason"] = getattr(res, "reason", "")
    return out


def evidence(sc: Scenario, seg, theta: list[float], u_seg, index: int) -> float:
    """The noise-free evidence of true switch ``index``, in squared noise stds.

    The residual sum of squares of the best fit of the noise-free output without that
    switch (the true unknowns held, the other instants fixed, the initial state and the
    jumps fitted), over the noise variance: the log-likelihood ratio (times 2) that the
    record's noise-free part holds for it. Below the detection threshold squared, no
    detector at that threshold finds it but by chance: one a few samples from the
    record's end, whose jump only the last samples see, or the block's last impacts,
    rocking at the noise level. NaN where the fit fails.
    """
    times = np.delete(sc.switch_times, index)
    try:
        fit = fit_segments(seg, sc.t, sc.y_clean, u_seg, times, theta, free_times=False,
                           spread=(1.0,), fix_theta=True)  # fmt: skip
    except Exception:  # the reference failed, not the estimator
        return math.nan
    return float(fit.rss) / sc.noise_std**2


def weak_switches(sc: Scenario, seg, theta: list[float], u_seg) -> list[int]:
    """The true switches whose :func:`evidence` is below the detection threshold squared."""
    limit = DEFAULT_THRESHOLD**2
    return [k for k in range(len(sc.switch_times)) if evidence(sc, seg, theta, u_seg, k) < limit]


# ------------------------------------------------------------------------ report


def _worst(record: dict[str, Any], key: str) -> float:
    """The largest ``|value|`` over a record's parameters (NaN if any is not finite)."""
    values = [abs(v) for v in record[key].values()]
    return max(values) if all(math.isfinite(v) for v in values) else math.nan


def _label(r: dict[str, Any]) -> str:
    return f"{r['model']} seed {r['seed']} index {r['index']}"


def summarise(results: list[dict[str, Any]], model: str) -> dict[str, Any]:
    """One plant's figures from the records of :func:`evaluate` (see the module doc).

    Relative errors in %, CRLB-normalised errors and calibrations in units of the bound
    and of the standard errors, timing errors in sample periods, run times in seconds.
    """
    rs = [r for r in results if r["model"] == model]
    done = [r for r in rs if "stage2" in r]
    names = list(done[0]["stage2"]) if done else []
    names += sorted({n for r in done for n in r["stage2"]} - set(names))
    n_true = sum(r["n_true"] for r in done)
    n_evident = sum(r["n_evident"] for r in done)
    timing = [e for r in done for e in r["timing"]]
    norm = [_worst(r, "norm") for r in done]
    ok = [r for r in done if r["status"] in (None, "ok")]
    status = collections.Counter(str(r["status"]) for r in done if r["status"] is not None)
    same = [r for r in done if r["same"]]
    bad = [r for r in done if r["bad"]]
    out = {
        "records": len(rs),
        "skipped": sum("skipped" in r for r in rs),
        "failed": sum("failure" in r for r in rs),
        "s1_p50": 100 * _median(_worst(r, "stage1") for r in done),
        "s1_p90": 100 * _p90(_worst(r, "stage1") for r in done),
        "s2_p50": 100 * _median(_worst(r, "stage2") for r in done),
        "s2_p90": 100 * _p90(_worst(r, "stage2") for r in done),
        "crlb_rms": rms(norm),
        "crlb_p50": _median(norm),
        "ok_s2_p90": 100 * _p90(_worst(r, "stage2") for r in ok),
        "ok_crlb_rms": rms(_worst(r, "norm") for r in ok),
        "recall": 100 * sum(r["hits"] for r in done) / n_true if n_true else math.nan,
        "recall_evident": 100 * sum(r["hits_evident"] for r in done) / n_evident
        if n_evident
        else math.nan,
        "weak": sum(r["n_weak"] for r in done),
        "false": 100 * sum(r["false"] for r in done) / n_true if n_true else math.nan,
        "timing_p50": _median(timing),
        "cal2": rms(v for r in done for v in r["cal2"].values()),
        "cal1": rms(v for r in done for v in r["cal1"].values()),
        "time_p50": _median(r["time"] for r in rs if "time" in r),
        "time_max": max((r["time"] for r in rs if "time" in r), default=math.nan),
        "same": len(same),
        "same_ok": sum(r["status"] in (None, "ok") for r in same),
        "bad": len(bad),
        "bad_ok": sum(r["status"] in (None, "ok") for r in bad),
        "flagged_fine": sum(
            r["status"] not in (None, "ok") and not r["same"] and _worst(r, "norm") <= FINE
            for r in done
        ),
        "status": ", ".join(f"{k} {v}" for k, v in status.most_common()) or "-",
        "params": {},
    }
    for name in names:
        have = [r for r in done if name in r["stage2"]]
        nrm = [abs(r["norm"][name]) for r in have]
        known = [abs(r["norm_known"][name]) for r in have]
        out["params"][name] = {
            "n": len(have),
            "s1_p50": 100 * _median(abs(r["stage1"][name]) for r in have),
            "s1_p90": 100 * _p90(abs(r["stage1"][name]) for r in have),
            "s2_p50": 100 * _median(abs(r["stage2"][name]) for r in have),
            "s2_p90": 100 * _p90(abs(r["stage2"][name]) for r in have),
            "crlb_rms": rms(nrm),
            "crlb_p50": _median(nrm),
            "crlb_known_rms": rms(known),
            "cal2": rms(r["cal2"][name] for r in have),
            "cal2_n": sum(math.isfinite(r["cal2"][name]) for r in have),
            "cal1": rms(r["cal1"][name] for r in have),
            "cal1_n": sum(math.isfinite(r["cal1"][name]) for r in have),
        }
    return out


def _fmt(x: float, digits: int = 3) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 10**digits else f"{x:.0f}"


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    align = ["---"] + ["---:"] * (len(header) - 1)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


ERROR_COLUMNS = [  # the errors, in both tables
    "stage 1 err p50 [%]",
    "stage 1 err p90 [%]",
    "stage 2 err p50 [%]",
    "stage 2 err p90 [%]",
    "RMSE / CRLB_t",
    "median err / CRLB_t",
]
PLANT_COLUMNS = [
    "plant",
    "records",
    "skipped",
    "failed",
    *ERROR_COLUMNS,
    "stage 2 err p90, status ok [%]",
    "RMSE / CRLB_t, status ok",
    "recall [%]",
    "recall, evident switches [%] (weak ones)",
    "false alarms [%]",
    "timing p50 [dt]",
    "rms(err/se) stage 2",
    "rms(err/se) stage 1",
    "time p50 [s]",
    "time max [s]",
    "stage 2 == stage 1 (status ok)",
    "bad params (status ok)",
    "status",
    f"status not ok, err <= {FINE:g} CRLB_t",
]
PARAM_COLUMNS = [
    "plant",
    "param",
    "records",
    *ERROR_COLUMNS,
    "RMSE / CRLB (instants known)",
    "rms(err/se) stage 2 (n)",
    "rms(err/se) stage 1 (n)",
]


def tables(results: list[dict[str, Any]], models: list[str]) -> str:
    """The plant table, the parameter table and the list of misbehaving records."""
    plant_rows, param_rows = [], []
    for model in models:
        s = summarise(results, model)
        keys = ("s1_p50", "s1_p90", "s2_p50", "s2_p90", "crlb_rms", "crlb_p50")
        plant_rows.append(
            [model, str(s["records"]), str(s["skipped"]), str(s["failed"])]
            + [_fmt(s[k]) for k in (*keys, "ok_s2_p90", "ok_crlb_rms")]
            + [_fmt(s["recall"], 4), f"{_fmt(s['recall_evident'], 4)} ({s['weak']})"]
            + [_fmt(s["false"]), _fmt(s["timing_p50"])]
            + [_fmt(s[k]) for k in ("cal2", "cal1", "time_p50", "time_max")]
            + [f"{s['same']} ({s['same_ok']})", f"{s['bad']} ({s['bad_ok']})", s["status"]]
            + [str(s["flagged_fine"])]
        )
        for name, p in s["params"].items():
            param_rows.append(
                [model, name, str(p["n"])]
                + [_fmt(p[k]) for k in (*keys, "crlb_known_rms")]
                + [f"{_fmt(p['cal2'])} ({p['cal2_n']})", f"{_fmt(p['cal1'])} ({p['cal1_n']})"]
            )
    parts = [_markdown(PLANT_COLUMNS, plant_rows), _markdown(PARAM_COLUMNS, param_rows)]
    notes = _listing(results, models)
    return "\n\n".join(parts + ([notes] if notes else []))


def _listing(results: list[dict[str, Any]], models: list[str]) -> str:
    """Markdown lists of the skipped, failed and misbehaving records, with their keys."""
    sections = []
    rs = [r for m in models for r in results if r["model"] == m]

    def section(title, rows):
        if rows:
            sections.append(f"**{title}** ({len(rows)})\n\n" + "\n".join(f"- {x}" for x in rows))

    section("Failures", [f"{_label(r)}: {r['failure']}" for r in rs if "failure" in r])
    section(
        "Stage 2 equal to stage 1",
        [f"{_label(r)}: status {r['status']}" for r in rs if r.get("same")],
    )
    section(
        "Negative or non-finite stage-2 parameters",
        [f"{_label(r)}: {', '.join(r['bad'])}, status {r['status']}" for r in rs if r.get("bad")],
    )
    section("Skipped", [f"{_label(r)}: {r['skipped']}" for r in rs if "skipped" in r])
    redraws = []
    for model in models:
        why = collections.Counter(
            x for r in rs if r["model"] == model for x in r.get("redraws", ())
        )
        redraws += [f"{model}: {k} ({v})" for k, v in why.most_common()]
    section("Draws redrawn (why, how often; the families' conditions)", redraws)
    section(
        "CRLB not computed",
        [f"{_label(r)}: {r['crlb_failure']}" for r in rs if "crlb_failure" in r],
    )
    return "\n\n".join(sections)


PAGE_NOTE = (
    "Records drawn from the seeded scenario families of `benchmarks/bench_families.py` "
    "(its module doc gives the ranges: parameters, initial states, inputs, 20 Hz - 1 kHz, "
    "noise 0.3-5 % of the output's range, 3-30 switches, records cut near a switch). "
    "Errors: the worst parameter of each record (per parameter in the second table; "
    "`status ok`: over the records that `identify` reported as `ok` only); "
    "`CRLB_t`: the Cramér-Rao bound with the instants unknown, for Gaussian noise of the "
    "record's std (the pendulum's and the block's instants are events of their state, which "
    "stage 2 imposes: they may beat it; the parameter table adds the bound with the "
    "instants known); `rms(err/se)`: the calibration of the standard errors (1 when "
    "calibrated); `timing` in sample periods; `time`: `identify` on one record, one "
    "thread; `(status ok)`: those of them that `identify` reported as `ok`. A record "
    "reproduces with `python benchmarks/bench_families.py --models PLANT "
    "--seed SEED --index INDEX`. Seed 1 is the tuning seed; the report uses another."
)


def page_head(command: str) -> str:
    """The page's title, the run's facts (``scripts/speed.py``'s header lines) and a note."""
    facts = [line for line in page_header(command).splitlines() if line.startswith("- ")]
    return (
        "# Identification on scenario families (`benchmarks/bench_families.py`)\n\n"
        + "\n".join(facts)
        + "\n\n"
        + PAGE_NOTE
        + "\n\n"
    )


def write_page(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file beside it, then renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _warm_up(models: list[str]) -> None:
    """Load (or compile) the numba kernels on a small record of each plant, untimed."""
    for model in models:
        for index in range(20):
            try:
                sc = draw(model, family_rng(model, 0, index))
            except ScenarioSkipped:
                continue
            if len(sc.t) <= 3000:
                evaluate((model, 0, index))
                break


def _init_worker(models: list[str]) -> None:
    one_thread_per_worker()
    _warm_up(models)


def run(models: list[str], records: int, seed: int, workers: int) -> list[dict[str, Any]]:
    """Evaluate ``records`` records of each plant's family on ``workers`` processes."""
    tasks = [(m, seed, i) for i in range(records) for m in models]
    start = time.perf_counter()
    results = []

    def progress(k, r):
        print(
            f"[{k}/{len(tasks)}] {_label(r)} ({time.perf_counter() - start:.0f} s)",
            file=sys.stderr,
            flush=True,
        )

    if workers <= 1:  # in this process (its BLAS threads are the caller's to limit)
        _warm_up(models)
        for k, task in enumerate(tasks, start=1):
            results.append(evaluate(task))
            progress(k, results[-1])
        return results
    with multiprocessing.Pool(workers, initializer=_init_worker, initargs=(models,)) as pool:
        for k, r in enumerate(pool.imap_unordered(evaluate, tasks, chunksize=1), start=1):
            results.append(r)
            progress(k, r)
    results.sort(key=lambda r: (MODELS.index(r["model"]), r["index"]))
    return results


def _show(model: str, seed: int, index: int) -> None:
    """Print one record's scenario and its metrics (the reproduction of a listed record)."""
    try:
        sc = draw(model, family_rng(model, seed, index))
    except ScenarioSkipped as why:
        print(f"{model} seed {seed} index {index}: skipped ({why})")
        return
    print(sc)
    print(json.dumps(evaluate((model, seed, index)), default=str, indent=1))


def main() -> None:
    """Run the families, print the tables and write the page."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=200, help="records per plant")
    parser.add_argument("--seed", type=int, default=REPORT_SEED, help="family seed (1: tuning)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--quick", action="store_true", help="10 records per plant")
    parser.add_argument("--index", type=int, nargs="+", help="show these records only")
    root = Path(__file__).resolve().parents[1]
    parser.add_argument("--out", type=Path, default=root / "docs" / "benchmarks" / "families.md")
    parser.add_argument("--no-page", action="store_true", help="print only")
    args = parser.parse_args()
    if args.index:
        _init_worker([])
        for model in args.models:
            for index in args.index:
                _show(model, args.seed, index)
        return
    records = 10 if args.quick else args.records
    if args.workers <= 1:
        one_thread_per_worker()
    start = time.perf_counter()
    results = run(args.models, records, args.seed, args.workers)
    wall = time.perf_counter() - start
    text = tables(results, args.models)
    busy = ", ".join(
        f"{m} {sum(r['total'] for r in results if r['model'] == m):.0f} s" for m in args.models
    )
    footer = (
        f"{records} records per plant, seed {args.seed}: {wall:.0f} s wall on "
        f"{args.workers} workers; per plant, the records' summed time (draw, identify, "
        f"bounds): {busy}."
    )
    print(text)
    print(f"\n{footer}")
    if not args.no_page:
        command = "python benchmarks/bench_families.py " + " ".join(sys.argv[1:])
        write_page(args.out, page_head(command.strip()) + text + "\n\n" + footer + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
