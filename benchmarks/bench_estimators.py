"""Accuracy and speed of the preset annihilation estimators on the envs' plants.

For each plant: noise-free data from the exact simulator, then 20 noise seeds at the
seed paper's noise levels; prints the median and 90th-percentile relative error of the
final estimate, the median time after which the running estimate stays within 2 % of
the truth, the batch throughput (one core, running estimate off; the fastest of three
runs), the online cost per
sample and its ratio when the window is 10x longer; the ``minors`` columns give the
median error, the throughput and the online cost of the estimator without its switch
gate (``switch_gate=False``, the seed's minors alone), measured in the same run. The
noise-free column is the error at the benchmark's own sample period. The last rows are
model-mismatch data: the same
records from the pymunk backends (soft contacts, impacts known to a physics substep),
noise off, with the stage-1 error, the two-stage (refined) error of
:func:`~impulsive_gym.estimators.identify` and the time to 2 %.
Run: ``python benchmarks/bench_estimators.py``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from impulsive_gym.agents.evaluation import settle_time
from impulsive_gym.envs.rollout import relative_noise, rollout
from impulsive_gym.estimators import identify, make_estimator


class Case(NamedTuple):
    """One benchmark record: a plant, its truth, sampling, noise and excitation."""

    env_id: str
    name: str  # the estimated unknown
    truth: float
    dt: float  # [s]
    duration: float  # [s]
    noise: str  # "gaussian" or "uniform" (the seed's "+/- x % max(y)")
    level: float  # noise std (gaussian) or half-width (uniform) as a fraction of max|y|
    options: dict | None  # reset options (None: the env's random start)
    policy: Callable[[float], float] | None  # input [physical units] as a function of t


def seed_input(t: float) -> float:
    """The seed's pendulum excitation 0.12 sin(0.2 t) cos(0.1 t) [rad/s^2]."""
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


# The thermostat starts where the env's reset puts it (the seed draws the thresholds too);
# the ball is dropped from 10 m so that its flights stay longer than the dwell bound for
# 9 s; the block is released at 0.15 rad; the pendulum follows the seed's Sec. 5.2.
CASES = {
    "thermostat": Case(
        "impulsive/Thermostat-v0", "a", 1.3, 0.02, 60.0, "gaussian", 0.03, None, None
    ),
    "bouncing-ball": Case(
        "impulsive/BouncingBall-v0", "g", 9.81, 0.02, 9.0, "gaussian", 0.03, {"y0": 10.0}, None
    ),
    "rocking-block": Case(
        "impulsive/RockingBlock-v0", "p2", 4.0, 0.005, 3.0, "gaussian", 0.03, {"theta0": 0.15}, None
    ),
    "friction-pendulum": Case(
        "impulsive/FrictionPendulum-v0",
        "a0",
        0.2,
        0.02,
        60.0,
        "uniform",
        0.04,
        {"y0": 0.5},
        seed_input,
    ),
}


def simulate(
    model: str, seed: int = 0, backend: str = "analytic"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free samples ``(t, y, u)`` of a plant (``u[k]`` held over ``[t_k, t_k+1)``).

    The seed draws the thermostat's switching thresholds (the mechanical plants start
    from the fixed state of ``CASES``); ``backend="pymunk"`` takes the mechanical plants'
    pymunk simulation (model-mismatch data: soft contacts, substep timing).
    """
    case = CASES[model]
    rec = rollout(
        case.env_id,
        case.duration,
        seed=seed,
        options=case.options,
        input_fn=case.policy,
        dt=case.dt,
        backend=backend,
    )
    return rec.t, rec.y_true, rec.u


def time_to_2pct(t: np.ndarray, est: np.ndarray, truth: float) -> float:
    """First time after which the running estimate stays within 2 % of the truth [s]."""
    return settle_time(t, np.abs(est / truth - 1))


# The a-priori lower bound on the dwell time given to the estimator [s], from the records:
# the thermostat's bands keep switches >= 1.07 s apart; the ball dropped from 10 m flies
# >= 0.93 s during the first 9 s; the block released at 0.15 rad rocks >= 0.99 s
# between impacts during 3 s; the pendulum's reversals are >= 5.77 s apart.
DWELL = {"thermostat": 1.0, "bouncing-ball": 0.9, "rocking-block": 0.8, "friction-pendulum": 5.5}


def online_cost(
    model: str, dt: float, dwell: float, y: np.ndarray, u: np.ndarray, blocks: int = 10
) -> dict[tuple[bool, int], float]:
    """Online cost per sample [us], ``{(gate, window multiple): us}``.

    The preset (with its switch gate) with its window and with one 10x longer, and the
    minors alone (``switch_gate=False``). Steady state: blocks of 400 samples after the
    modulating steps have risen and the filters have left the rise (the estimator then
    filters its smaller basis; the gate's noise estimate has formed a support before).
    On the noise-free record the gate runs but never becomes
    ready, the dearer path: a ready gate's estimate replaces the minors' quartic (the
    measured noisy records cost 0-3 us a sample less). The estimators take turns block
    by block, so all see the same machine; the fastest block of each is its cost (the
    others carry the machine's noise).
    """
    streams = {}
    for key in ((True, 1), (True, 10), (False, 1)):
        gate, mult = key
        est = make_estimator(model, dt, dwell=dwell * mult, switch_gate=gate)
        warm = est.n_switch
        n_on = warm + blocks * 400
        y_on, u_on = np.resize(y, n_on), np.resize(u, n_on)
        uses_input = est.model.uses_input
        for k in range(warm):
            est.update(k * dt, y_on[k], u_on[k] if uses_input else None)
        streams[key] = (est, warm, y_on, u_on if uses_input else [None] * n_on, [])
    for b in range(blocks):
        for est, warm, y_on, u_on, times in streams.values():
            lo = warm + 400 * b
            start = time.perf_counter()
            for k in range(lo, lo + 400):
                est.update(k * dt, y_on[k], u_on[k])
            times.append((time.perf_counter() - start) / 400)
    return {key: 1e6 * min(s[-1]) for key, s in streams.items()}


def main() -> None:
    """Print the accuracy table and the throughput."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    print(
        f"{'plant':18s} {'dwell [s]':>9s} {'noise':>14s} {'noise-free':>11s} "
        f"{'median':>8s} {'p90':>8s} {'minors':>8s} "
        f"{'t->2% [s]':>10s} {'batch [samples/s]':>18s} {'minors':>8s} {'online [us]':>12s} "
        f"{'minors':>7s} {'10x window':>10s}"
    )
    for model, (_, name, truth, dt, _, kind, level, _, _) in CASES.items():
        t, y, u = simulate(model)
        dwell = DWELL[model]
        clean = make_estimator(model, dt, dwell=dwell).run(t, y, u).final.params[name] / truth - 1
        errors, times, minors = [], [], []
        for seed in range(args.seeds):
            t, y, u = simulate(model, seed)
            noise = relative_noise(np.random.default_rng(seed), y, level, kind)
            r = make_estimator(model, dt, dwell=dwell).run(t, y + noise, u, every=5)
            errors.append(abs(r.final.params[name] / truth - 1))
            times.append(time_to_2pct(t, r.params[name], truth))
            plain = make_estimator(model, dt, dwell=dwell, switch_gate=False)
            minors.append(
                abs(plain.run(t, y + noise, u, every=len(t)).final.params[name] / truth - 1)
            )
        reps = max(1, int(2e6 // len(t)))
        tt = np.arange(len(t) * reps) * dt
        yy, uu = np.tile(y, reps), np.tile(u, reps)
        rate = {True: 0.0, False: 0.0}
        for _ in range(3):  # taking turns on the same machine; the fastest run of each
            for gate in rate:
                est = make_estimator(model, dt, dwell=dwell, switch_gate=gate)
                start = time.perf_counter()
                est.run(tt, yy, uu, every=len(tt), diagnostics=False)
                rate[gate] = max(rate[gate], len(tt) / (time.perf_counter() - start))
        online_us = online_cost(model, dt, dwell, y, u)
        label = f"{kind} {100 * level:g}%"
        print(
            f"{model:18s} {dwell:9g} {label:>14s} {clean:11.2e} {100 * np.median(errors):7.2f}% "
            f"{100 * np.percentile(errors, 90):7.2f}% {100 * np.median(minors):7.2f}% "
            f"{np.median(times):10.2f} {rate[True]:18.3g} {rate[False]:8.3g} "
            f"{online_us[True, 1]:12.0f} {online_us[False, 1]:7.0f} "
            f"{online_us[True, 10] / online_us[True, 1]:10.2f}"
        )
    print()
    print("model-mismatch data: the same records from backend='pymunk', noise off")
    print(f"{'plant':26s} {'stage 1':>11s} {'refined':>11s} {'t->2% [s]':>10s} {'switches':>9s}")
    for model, case in CASES.items():
        if model == "thermostat":
            continue  # no pymunk backend: nothing mechanical to simulate
        t, y, u = simulate(model, backend="pymunk")
        dwell = DWELL[model]
        r = make_estimator(model, case.dt, dwell=dwell).run(t, y, u)
        stage1 = r.final.params[case.name] / case.truth - 1
        two = identify(model, t, y, u, dwell=dwell)
        refined = two.params[case.name] / case.truth - 1
        settle = time_to_2pct(t, r.params[case.name], case.truth)
        print(
            f"{model + ' (pymunk)':26s} {stage1:11.2e} {refined:11.2e} {settle:10.2f} "
            f"{len(two.switch_times):9d}"
        )


if __name__ == "__main__":
    main()
