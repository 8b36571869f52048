"""Two-stage identification against the oracle, the naive fit and the Cramér-Rao bound.

Per plant and sample rate (50 Hz and 1 kHz; the block 200 Hz and 1 kHz), over noise
seeds at the seed paper's noise levels (:data:`bench_estimators.CASES`), relative to the
truth: the RMSE of the stage-1 (annihilation) estimate, of the refined (stage-2)
estimate, of the oracle (told the true instants) and of the naive fit (no impulses);
the CRLB for Gaussian noise of the same std with the instants known, and the
refined/CRLB and oracle/CRLB ratios; the CRLB with the instants unknown too (CRLB_t,
the bound for an estimator that times the switches itself) and refined/CRLB_t; switch
detection recall, false alarms (per true instant), median and 90th-percentile timing
error in sample periods, and the least median timing error an unbiased estimator can
reach (0.674 x the Cramér-Rao bound of the instants, :func:`switch_time_crlb`; for the
plants whose instants are free in the model); the worst seed's excess of the refined
error over stage 1's, in CRLB units; the refined error on noise-free data. Runs on all
cores.

Run: ``python benchmarks/bench_identify.py [--seeds 20] [--rates low|high|both]``.

Stage 2's speed alone: ``python benchmarks/bench_identify.py --stage2-speed`` times
:func:`stage2_seconds` (stage 2 of :func:`~impulsive_gym.estimators.identify` after its
stage 1 and first detection, which are not timed) on the records of :data:`SPEED`:
5,000 samples of every plant and 100,000 samples of the pendulum at 1 kHz, with the
noise of :data:`bench_estimators.CASES`; it prints the first call (numba compilation,
or loading the cache) on its own line.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import bench_estimators as be

from impulsive_gym.envs.rollout import relative_noise, relative_noise_std, rollout
from impulsive_gym.estimators import identify
from impulsive_gym.estimators.identify import run_stage1, run_stage2
from impulsive_gym.estimators.online import EVENT_KINDS
from impulsive_gym.estimators.presets import DESIGN, design, model_description
from impulsive_gym.estimators.refine import crlb, naive_fit, oracle_fit, switch_time_crlb
from impulsive_gym.estimators.segments import segment_model
from impulsive_gym.scripts.report import one_thread_per_worker

RATES = {
    "thermostat": (0.02, 0.001),
    "bouncing-ball": (0.02, 0.001),
    "rocking-block": (0.005, 0.001),
    "friction-pendulum": (0.02, 0.001),
}


def record(model: str, dt: float, seed: int):
    """Noise-free ``(t, y, u, true instants)`` of a benchmark case at sample period dt."""
    case = be.CASES[model]
    rec = rollout(
        case.env_id, case.duration, seed=seed, options=case.options, input_fn=case.policy, dt=dt
    )
    return rec.t, rec.y_true, rec.u, rec.switch_times


# Stage-2 speed records: (plant, sample period [s], duration [s]) of 5,000 samples each,
# and the 1 kHz pendulum record of 100,000 samples.
SPEED = (
    ("thermostat", 0.02, 100.0),
    ("bouncing-ball", 0.0018, 9.0),
    ("rocking-block", 0.0006, 3.0),
    ("friction-pendulum", 0.02, 100.0),
    ("friction-pendulum", 0.001, 100.0),
)


def speed_record(model: str, dt: float, duration: float, seed: int = 0):
    """A noisy ``(t, y, u, true instants)`` of ``round(duration / dt)`` samples."""
    case = be.CASES[model]
    rec = rollout(
        case.env_id,
        duration - 0.5 * dt,
        seed=seed,
        options=case.options,
        input_fn=case.policy,
        dt=dt,
    )
    noise = relative_noise(np.random.default_rng(seed), rec.y_true, case.level, case.noise)
    return rec.t, rec.y_true + noise, rec.u, rec.switch_times


def stage2_seconds(model: str, t, y, u, dwell: float, repeat: int = 1):
    """Wall time [s] of stage 2 alone on one record (the fastest of ``repeat`` runs).

    Stage 1 and the first detection (:func:`run_stage1`) run once, untimed; each timed
    run is :func:`run_stage2` from them, which with it makes up :func:`identify`.

    Returns:
        ``(seconds, identification)``.
    """
    first = run_stage1(model, t, y, u, dwell)
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        res = run_stage2(first)
        best = min(best, time.perf_counter() - start)
    return best, res


def stage2_speed(repeat: int = 3) -> None:
    """Print stage 2's wall time on the :data:`SPEED` records (one process, one thread)."""
    t, y, u, _ = speed_record("bouncing-ball", 0.02, 9.0)
    start = time.perf_counter()
    identify("bouncing-ball", t, y, u, dwell=be.DWELL["bouncing-ball"])
    print(f"first call (compile or load the kernels' cache): {time.perf_counter() - start:.2f} s")
    print(f"{'plant':18s} {'rate':>6s} {'samples':>8s} {'switches':>8s} {'stage 2 [s]':>11s}")
    for model, dt, duration in SPEED:
        t, y, u, true = speed_record(model, dt, duration)
        seconds, _ = stage2_seconds(model, t, y, u, be.DWELL[model], repeat)
        print(f"{model:18s} {1 / dt:5.0f}H {len(t):8d} {len(true):8d} {seconds:11.2f}")


def match(true: np.ndarray, found: np.ndarray, tol: float):
    """Greedy nearest matching within ``tol``: (hits, false alarms, timing errors)."""
    used = np.zeros(len(found), bool)
    errors = []
    for tk in true:
        if not len(found):
            break
        d = np.abs(found - tk)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] < tol:
            used[j] = True
            errors.append(d[j])
    return len(errors), int((~used).sum()), errors


def one(task):
    """One seed of one case."""
    model, dt, seed = task
    case = be.CASES[model]
    t, y, u, true = record(model, dt, seed)
    std = relative_noise_std(y, case.level, case.noise)
    noise = relative_noise(np.random.default_rng(seed), y, case.level, case.noise)
    dwell = be.DWELL[model]
    seg = segment_model(model)
    name = case.name
    truth = case.truth
    res = identify(model, t, y + noise, u, dwell=dwell)
    theta1 = [res.params_stage1[k] for k in seg.theta]
    oracle = oracle_fit(seg, t, y + noise, u, true, theta1).theta[name]
    naive = naive_fit(seg, t, y + noise, u, theta1).theta[name]
    bound = crlb(seg, t, y, u, true, [truth], std)[name]
    bound_t = crlb(seg, t, y, u, true, [truth], std, free_times=True)[name]
    support = design(model_description(model).order, dt, dwell, *DESIGN[model]).filt.support
    hits, false, errs = match(true, res.switch_times, 0.5 * support)
    out = {
        "stage1": res.params_stage1[name] / truth - 1,
        "refined": res.params[name] / truth - 1,
        "oracle": oracle / truth - 1,
        "naive": naive / truth - 1,
        "crlb": bound / truth,
        "crlb_t": bound_t / truth,
        "n_true": len(true),
        "hits": hits,
        "false": false,
        "timing": [e / dt for e in errs],
    }
    if model not in EVENT_KINDS:  # instants free in the model: their own bound
        out["timing_bound"] = (switch_time_crlb(seg, t, y, u, true, [truth], std) / dt).tolist()
    if seed == 0:
        clean = identify(model, t, y, u, dwell=dwell)
        out["clean"] = clean.params[name] / truth - 1
    return model, dt, out


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--models", nargs="*", default=list(RATES))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--rates", choices=("low", "high", "both"), default="both")
    parser.add_argument("--stage2-speed", action="store_true", help="time stage 2 alone")
    args = parser.parse_args()
    if args.stage2_speed:
        one_thread_per_worker()
        stage2_speed()
        return
    pick = {"low": slice(0, 1), "high": slice(1, 2), "both": slice(0, 2)}[args.rates]
    rates = {m: RATES[m][pick] for m in RATES}
    tasks = [(m, dt, s) for m in args.models for dt in rates[m] for s in range(args.seeds)]
    start = time.perf_counter()
    results = []
    with multiprocessing.Pool(args.workers, initializer=one_thread_per_worker) as pool:
        for k, res in enumerate(pool.imap(one, tasks, chunksize=1), start=1):
            results.append(res)
            print(
                f"[{k}/{len(tasks)}] {res[0]} {1 / res[1]:.0f} Hz done "
                f"({time.perf_counter() - start:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    wall = time.perf_counter() - start
    cols = ("stage1", "refined", "oracle", "naive")
    print(
        f"{'plant':18s} {'rate':>6s} {'noise':>13s} "
        + " ".join(f"{c + ' %':>10s}" for c in cols)
        + f" {'CRLB %':>8s} {'ref/CRLB':>8s} {'orc/CRLB':>8s} {'CRLB_t %':>8s} {'ref/CRLB_t':>10s}"
        f" {'recall':>7s} {'false':>6s}"
        f" {'t50 [dt]':>8s} {'t90 [dt]':>8s} {'t50 bound':>9s} {'worst':>6s} {'clean':>9s}"
    )
    for m in args.models:
        for dt in rates[m]:
            rs = [r for mm, d, r in results if mm == m and d == dt]
            rmse = {c: 100 * math.sqrt(np.mean([r[c] ** 2 for r in rs])) for c in cols}
            bound = 100 * math.sqrt(np.mean([r["crlb"] ** 2 for r in rs]))
            bound_t = 100 * math.sqrt(np.mean([r["crlb_t"] ** 2 for r in rs]))
            n_true = sum(r["n_true"] for r in rs)
            recall = 100 * sum(r["hits"] for r in rs) / max(1, n_true)
            false = 100 * sum(r["false"] for r in rs) / max(1, n_true)
            timing = [e for r in rs for e in r["timing"]]
            worst = max((abs(r["refined"]) - abs(r["stage1"])) / r["crlb"] for r in rs)
            clean = next((r["clean"] for r in rs if "clean" in r), math.nan)
            # median |timing error| of an unbiased estimator with Gaussian errors at the
            # bound: 0.674 x its std (median over the switches); "-" where the model
            # places the switches (theta = 0, y' = 0), which the bound does not describe
            bounds = [b for r in rs for b in r.get("timing_bound", [])]
            t_bound = f"{0.674 * np.median(bounds):9.2f}" if bounds else f"{'-':>9s}"
            case = be.CASES[m]
            label = f"{case.noise[:5]} {100 * case.level:g}%"
            print(
                f"{m:18s} {1 / dt:5.0f}H {label:>13s} "
                + " ".join(f"{rmse[c]:10.3f}" for c in cols)
                + f" {bound:8.3f} {rmse['refined'] / bound:8.2f} {rmse['oracle'] / bound:8.2f}"
                f" {bound_t:8.3f} {rmse['refined'] / bound_t:10.2f}"
                f" {recall:6.1f}% {false:5.1f}% {np.median(timing):8.2f}"
                f" {np.percentile(timing, 90):8.2f} {t_bound} {worst:6.2f} {clean:9.1e}"
            )
    print(f"({args.seeds} seeds, {wall:.0f} s wall on {args.workers} workers)")


if __name__ == "__main__":
    main()
