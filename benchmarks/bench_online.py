"""The online estimator's cost is O(1) a sample: window length, stream length, memory.

For every preset, on a synthetic record (a slow sine with a kink every few seconds and
1 % noise; its input a cosine), three measurements of
:class:`~impulsive_gym.estimators.online.OnlineIdentifier` (the annihilation estimate
and the switch detection, what the env wrappers run at every step):

* **window**: the cost a sample [us] past the modulating rise with the preset's dwell
  bound and with 10 times it (a filter support 10 times longer), and their ratio;
* **stream**: the cost of the first 10^4 samples after the rise and of the last 10^4 of a
  10^6-sample stream (each the fastest of three consecutive blocks: this machine's
  timings vary from block to block), and their ratio;
* **memory**: ``tracemalloc``'s traced memory after 10^4 samples and after 10^6 [KiB],
  and the switches detected: the identifier keeps the last
  :data:`~impulsive_gym.estimators.online.MAX_SWITCHES` instants, so its memory grows
  with them up to that bound and no further; everything else is allocated at reset.

Prints a markdown table. Usage: ``python benchmarks/bench_online.py [--samples N]``.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from impulsive_gym.estimators.online import OnlineIdentifier
from impulsive_gym.estimators.presets import DEFAULT_DWELL, MODELS

DT = {"thermostat": 0.02, "bouncing-ball": 0.01, "rocking-block": 0.005, "friction-pendulum": 0.05}
BLOCK = 10_000  # samples behind each cost


def record(n: int, dt: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``y``, ``u`` of ``n`` samples: a kinked slow sine with 1 % noise, a cosine input."""
    t = np.arange(n) * dt
    y = 0.2 * np.sin(0.3 * t) + 0.05 * np.abs(np.sin(0.37 * t))
    y += 0.01 * 0.25 * np.random.default_rng(seed).standard_normal(n)
    return y, 0.3 * np.cos(0.21 * t)


def cost(ident: OnlineIdentifier, y: np.ndarray, u: np.ndarray, start: int, n: int) -> float:
    """Wall time a sample [us] of ``ident.update`` over samples ``start .. start + n``."""
    dt = ident.dt
    uses_u = ident.uses_input
    begin = time.perf_counter()
    for k in range(start, start + n):
        ident.update(k * dt, float(y[k]), float(u[k]) if uses_u else None)
    return (time.perf_counter() - begin) / n * 1e6


def window_ratio(name: str, repeat: int = 5) -> tuple[float, float]:
    """Cost a sample [us] at the preset's dwell bound and at 10 times it (best of repeats)."""
    out = []
    for factor in (1.0, 10.0):
        ident = OnlineIdentifier(name, DT[name], dwell=DEFAULT_DWELL[name] * factor)
        rise = ident.estimator.n_switch + 2 * ident.estimator.min_samples
        y, u = record(rise + (repeat + 1) * BLOCK, DT[name])
        cost(ident, y, u, 0, rise + BLOCK)  # the rise and a first block (warm)
        out.append(min(cost(ident, y, u, rise + (r + 1) * BLOCK, BLOCK) for r in range(repeat)))
    return out[0], out[1]


def stream(name: str, n: int) -> tuple[float, float, float, float, int]:
    """First and last costs [us] of an ``n``-sample stream; memory [KiB]; switches found."""
    ident = OnlineIdentifier(name, DT[name])
    y, u = record(n, DT[name])
    rise = ident.estimator.n_switch + 2 * ident.estimator.min_samples
    cost(ident, y, u, 0, rise)
    first = min(cost(ident, y, u, rise + r * BLOCK, BLOCK) for r in range(3))
    tracemalloc.start()
    cost(ident, y, u, rise + 3 * BLOCK, BLOCK)
    early, _ = tracemalloc.get_traced_memory()
    cost(ident, y, u, rise + 4 * BLOCK, n - rise - 7 * BLOCK)
    late, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    last = min(cost(ident, y, u, n - (3 - r) * BLOCK, BLOCK) for r in range(3))
    return first, last, early / 1024, late / 1024, ident.n_switches


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000, help="stream length")
    args = parser.parse_args()
    print(
        "| preset | us/sample, dwell x1 | x10 | ratio | first 1e4 [us] | last 1e4 [us] | ratio "
        "| memory at 1e4 / end [KiB] | switches found |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in MODELS:
        w1, w10 = window_ratio(name)
        first, last, early, late, found = stream(name, args.samples)
        print(
            f"| {name} | {w1:.2f} | {w10:.2f} | {w10 / w1:.2f} | {first:.2f} | {last:.2f} "
            f"| {last / first:.2f} | {early:.1f} / {late:.1f} | {found} |"
        )


if __name__ == "__main__":
    main()
