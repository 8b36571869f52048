"""Cost of the batched online estimator per update, against one single estimator per stream.

For each preset and ``N`` streams: the noisy record of the env's plant (the same as
``bench_estimators.py``), shifted and with its own noise per stream, through
:meth:`BatchAnnihilationEstimator.update <impulsive_gym.estimators.batched.
BatchAnnihilationEstimator.update>` in steady state (every stream past the rise), and
with a tenth of the streams (at least one) restarted, in their rise, as in a vector env
whose envs reset on their own (those streams filter the full signal set as well).
Blocks of updates; the fastest block is the cost (the others carry the machine's
noise). The single column is :meth:`AnnihilationEstimator.update` per sample, past the
rise, on the same record.
Run: ``python benchmarks/bench_batched.py [--streams 1 64 256]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from impulsive_gym.envs.rollout import relative_noise, rollout
from impulsive_gym.estimators import make_estimator
from impulsive_gym.estimators.batched import BatchAnnihilationEstimator

# preset name, preset kwargs, env id, dt [s], duration [s], reset options, input [phys.]
PRESETS = {
    "thermostat": ({}, "impulsive/Thermostat-v0", 0.02, 60.0, None, None),
    "bouncing-ball": ({}, "impulsive/BouncingBall-v0", 0.02, 9.0, {"y0": 10.0}, None),
    "bouncing-ball (g, m)": (
        {"with_input": True},
        "impulsive/BouncingBall-v0",
        0.02,
        9.0,
        {"y0": 10.0},
        lambda t: 3.0 * math.sin(2.0 * t),
    ),
    "rocking-block": ({}, "impulsive/RockingBlock-v0", 0.005, 3.0, {"theta0": 0.15}, None),
    "friction-pendulum": (
        {},
        "impulsive/FrictionPendulum-v0",
        0.02,
        60.0,
        {"y0": 0.5},
        lambda t: 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t),
    ),
}


def streams(label: str, n: int, length: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(y, u)`` of shape ``(length, n)``: the record shifted per stream, 3 % noise each."""
    _, env_id, dt, duration, options, input_fn = PRESETS[label]
    rec = rollout(env_id, duration, seed=seed, options=options, input_fn=input_fn, dt=dt)
    rng = np.random.default_rng(seed)
    y = np.empty((length, n))
    u = np.empty((length, n))
    for i in range(n):
        shift = int(rng.integers(len(rec.y_true)))
        y_i = np.resize(np.roll(rec.y_true, shift), length)
        y[:, i] = y_i + relative_noise(rng, y_i, 0.03, "gaussian")
        u[:, i] = np.resize(np.roll(rec.u, shift), length)
    return y, u


def batch_cost(label: str, n: int, blocks: int, size: int) -> tuple[float, float]:
    """Steady-state and tenth-in-the-rise cost per update [us] for ``n`` streams."""
    kw, _, dt, *_ = PRESETS[label]
    name = label.split(" ")[0]
    est = BatchAnnihilationEstimator.from_preset(name, dt, n, **kw)
    warm = est.n_switch + 1
    y, u = streams(label, n, warm + 2 * blocks * size)
    uses_input = est.model.uses_input
    for k in range(warm):
        est.update(y[k], u[k] if uses_input else None)
    out = []
    for restart in (False, True):
        times = []
        for b in range(blocks):
            lo = warm + (2 * b + restart) * size
            if restart:  # a tenth restarted: in their rise for the whole block
                mask = np.zeros(n, dtype=bool)
                mask[(b + np.arange(max(1, n // 10))) % n] = True
                est.reset(mask)
            start = time.perf_counter()
            for k in range(lo, lo + size):
                est.update(y[k], u[k] if uses_input else None)
            times.append((time.perf_counter() - start) / size)
            if restart:  # back past the rise
                for k in range(lo + size, lo + size + est.n_switch):
                    est.update(y[k % len(y)], u[k % len(y)] if uses_input else None)
        out.append(1e6 * min(times))
    return out[0], out[1]


def single_cost(label: str, blocks: int, size: int) -> float:
    """:meth:`AnnihilationEstimator.update` per sample [us], past the rise."""
    kw, _, dt, *_ = PRESETS[label]
    est = make_estimator(label.split(" ")[0], dt, **kw)
    warm = est.n_switch + 1
    y, u = streams(label, 1, warm + blocks * size)
    u_on = u[:, 0] if est.model.uses_input else [None] * len(y)
    for k in range(warm):
        est.update(k * dt, y[k, 0], u_on[k])
    times = []
    for b in range(blocks):
        lo = warm + b * size
        start = time.perf_counter()
        for k in range(lo, lo + size):
            est.update(k * dt, y[k, 0], u_on[k])
        times.append((time.perf_counter() - start) / size)
    return 1e6 * min(times)


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--blocks", type=int, default=10)
    parser.add_argument("--size", type=int, default=100, help="updates per block")
    args = parser.parse_args()
    print(
        f"{'preset':22s} {'N':>5s} {'us/update':>10s} {'10% rise':>9s} {'samples/s':>11s} "
        f"{'us/stream':>10s} {'single us':>10s} {'speedup':>8s}"
    )
    for label in PRESETS:
        single = single_cost(label, args.blocks, args.size)
        for n in args.streams:
            steady, rise = batch_cost(label, n, args.blocks, args.size)
            print(
                f"{label:22s} {n:5d} {steady:10.1f} {rise:9.1f} {n / steady * 1e6:11.3g} "
                f"{steady / n:10.2f} {single:10.1f} {single * n / steady:7.1f}x"
            )


if __name__ == "__main__":
    main()
