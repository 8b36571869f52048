"""``impulsive-gym bench --speed``: steps per second of every plant, as ratios to Gymnasium's.

Everything is measured in one run on the machine at hand (timings on a shared machine
vary run to run and drift within seconds; the ratios measured together are what
compare, and each is measured interleaved with its reference, :func:`paired`). References:
Gymnasium's ``Pendulum-v1`` through ``gymnasium.make`` (steps/s) and its numpy
``CartPoleVectorEnv`` at 64 and 256 copies (env-steps/s). For each plant: the analytic
single env (``gymnasium.make``), the same with :class:`~impulsive_gym.envs.EstimatorWrapper`,
the native vector env at ``num_envs`` copies with and without
:class:`~impulsive_gym.envs.vector_wrappers.VectorEstimatorWrapper`, the pymunk single
env, the batch estimator (``AnnihilationEstimator.run`` over a record of
:data:`BATCH_SAMPLES` samples, the estimate solved at its end as in
``benchmarks/bench_estimators.py``; samples/s), the online estimator's cost per sample
(one stream, and per stream at ``num_envs`` streams), and stage 2 of
:func:`~impulsive_gym.estimators.identify` on a :data:`STAGE2_SAMPLES`-sample record
(stage 1 and the first detection untimed). Then stage 2 on a 100,000-sample 1 kHz
pendulum record, and the first-call time of ``impulsive-gym estimate`` (numba compiles
every kernel into an empty cache) and the second (the cache loaded), each a fresh
process. Every env runs a fixed random input (zero input lets the ball and the block
come to rest, which is not the work a training run sees).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from impulsive_gym.envs import ENVS, EstimatorWrapper
from impulsive_gym.envs.vector_wrappers import VectorEstimatorWrapper
from impulsive_gym.estimators import make_estimator
from impulsive_gym.estimators.annihilation import AnnihilationEstimator
from impulsive_gym.estimators.identify import run_stage1, run_stage2
from impulsive_gym.estimators.presets import DEFAULT_DWELL

NOISE = 0.03  # noise std of the measured output (output units) in every measurement
BATCH_SAMPLES = 20_000  # samples of the record behind the batch estimator's rate
STAGE2_SAMPLES = 5_000  # samples of each plant's record behind the stage-2 row
STAGE2_LONG = (100_000, 0.001)  # samples and sample period [s] of the long pendulum record
PAIRED_BLOCKS = 10  # interleaved blocks behind each ratio (:func:`paired`)


class Meter:
    """Calls of ``step(k)`` per second, measured in blocks (``k`` counts on across blocks).

    ``per_call``: what one call counts (env-steps of a vector env, samples of a record);
    ``close``: what releases the measured thing (an env's ``close``), or None.
    """

    def __init__(
        self,
        step: Callable[[int], Any],
        per_call: float = 1.0,
        close: Callable[[], Any] | None = None,
    ) -> None:
        self.step, self.per_call, self.k, self.close = step, per_call, 0, close
        start = time.perf_counter()
        step(0)  # a warm-up call, which also sizes the clock checks
        first = time.perf_counter() - start
        self.k = 1
        self.chunk = max(1, min(100, int(0.005 / max(first, 1e-9))))  # a check every ~5 ms

    def rate(self, seconds: float) -> float:
        """The rate over one block of at least ``seconds``."""
        k0, start = self.k, time.perf_counter()
        while True:
            for _ in range(self.chunk):
                self.step(self.k)
                self.k += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                return (self.k - k0) * self.per_call / elapsed


def _rate(step: Callable[[int], Any], seconds: float) -> float:
    """Calls of ``step(k)`` per second, over at least ``seconds`` after a warm-up call."""
    return Meter(step).rate(seconds)


def paired(reference: Meter, meter: Meter, seconds: float) -> tuple[float, float]:
    """``meter``'s rate and its ratio to ``reference``'s, interleaved over ``seconds``.

    :data:`PAIRED_BLOCKS` blocks of each, alternating (reference, measured, reference):
    a shared machine's speed drifts by tens of percent within seconds, so each block's
    ratio is taken to the mean of the reference blocks beside it, and the medians over
    the blocks are returned.
    """
    block = seconds / PAIRED_BLOCKS
    rates, ratios = [], []
    before = reference.rate(0.5 * block)
    for _ in range(PAIRED_BLOCKS):
        rate = meter.rate(block)
        after = reference.rate(0.5 * block)
        rates.append(rate)
        ratios.append(rate / (0.5 * (before + after)))
        before = after
    return float(np.median(rates)), float(np.median(ratios))


def _actions(space: gym.Space, n: int, seed: int = 0) -> list[Any]:
    """``n`` reproducible random actions of ``space``, held 10 steps each."""
    space.seed(seed)
    held = [space.sample() for _ in range(n // 10 + 1)]
    return [held[k // 10] for k in range(n)]


def single_env_meter(env: gym.Env) -> Meter:
    """Steps of one env under random input (reset when an episode ends)."""
    actions = _actions(env.action_space, 1000)
    env.reset(seed=0)

    def step(k: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()

    return Meter(step, close=env.close)


def vector_env_meter(env: gym.vector.VectorEnv) -> Meter:
    """Env-steps of a vector env (its own autoreset) under random input."""
    actions = _actions(env.action_space, 1000)
    env.reset(seed=0)
    return Meter(lambda k: env.step(actions[k % 1000]), env.num_envs, env.close)


def _record(env_id: str, n: int, dt: float | None = None) -> tuple[Any, ...]:
    """``n`` samples ``(t, y, u, env)`` of a plant under the fixed random input."""
    kwargs = {"noise_std": NOISE, "max_episode_steps": None}
    if dt is not None:
        kwargs["dt"] = dt
    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    actions = _actions(env.action_space, n)
    _, info = env.reset(seed=0)
    y, u = [info["y_measured"]], []
    for k in range(n - 1):
        _, _, terminated, _, info = env.step(actions[k])
        u.append(float(info["input"]))
        if terminated:  # a tipped block: go on from a new episode (the cost is the same)
            _, info = env.reset()
        y.append(info["y_measured"])
    u.append(0.0)
    env.close()
    return np.arange(n) * base.dt, np.asarray(y), np.asarray(u), base


def batch_estimator_meter(env_id: str) -> Meter:
    """Samples of the batch estimator, a record of ``BATCH_SAMPLES`` samples a call."""
    t, y, u, base = _record(env_id, BATCH_SAMPLES)
    est = make_estimator(base.model_name, base.dt, **base.estimator_kwargs())
    uses_input = est.model.uses_input

    def run(_: int) -> None:
        est.reset()
        est.run(t, y, u if uses_input else None, every=len(t), diagnostics=False)

    return Meter(run, len(y))


def online_cost(env_id: str, seconds: float, num_envs: int) -> tuple[float, float]:
    """The online estimator's cost [us a sample]: one stream, and per stream of ``num_envs``.

    One stream: :meth:`~impulsive_gym.estimators.AnnihilationEstimator.update` (time
    check, one kernel call, the :class:`~impulsive_gym.estimators.Estimate`); ``num_envs``
    streams: one :meth:`~impulsive_gym.estimators.AnnihilationEstimator.advance` a step.
    Both on the plant's record past the modulating rise, with its preset (switch gate on).
    """
    t, y, u, base = _record(env_id, BATCH_SAMPLES)
    one = make_estimator(base.model_name, base.dt, **base.estimator_kwargs())
    rise = one.n_switch + 1
    one.run(t[:rise], y[:rise], u[:rise])
    n = len(t) - rise

    def single(k: int) -> None:
        if k >= n:  # the record is spent: start again (the same cost per sample)
            raise _Spent
        i = rise + k
        one.update(t[i], y[i], u[i])

    many = AnnihilationEstimator(
        one.model, one.config, one.dt, known=one.known or None, report=one.report or None,
        switch_gate=None if one.switch_gate is None else one.switch_gate.threshold,
        n_streams=num_envs, positive=one.positive,
    )  # fmt: skip
    shift = np.arange(num_envs) % 97  # the streams at other points of the record
    for k in range(rise):
        many.advance(y[(k + shift) % len(y)], u[(k + shift) % len(y)])

    def vector(k: int) -> None:
        i = (rise + k + shift) % len(y)
        many.advance(y[i], u[i])

    per_one = 1e6 / _rate_until_spent(single, seconds)
    per_many = 1e6 / (_rate(vector, seconds) * num_envs)
    return per_one, per_many


class _Spent(Exception):
    """The record behind a rate ran out."""


def _rate_until_spent(step: Callable[[int], Any], seconds: float) -> float:
    """:func:`_rate`, stopping early (with the rate so far) when ``step`` runs out."""
    start = time.perf_counter()
    k = 0
    try:
        while time.perf_counter() - start < seconds:
            for _ in range(100):
                step(k)
                k += 1
    except _Spent:
        pass
    return k / (time.perf_counter() - start)


def stage2_seconds(env_id: str, n: int, dt: float | None = None) -> float:
    """Wall time [s] of stage 2 on an ``n``-sample record (stage 1 and detection untimed)."""
    t, y, u, base = _record(env_id, n, dt)
    kwargs = base.estimator_kwargs()
    if not make_estimator(base.model_name, base.dt, **kwargs).model.uses_input:
        u = None
    dwell = DEFAULT_DWELL[base.model_name]
    first = run_stage1(base.model_name, t, y, u, dwell=dwell, **kwargs)
    start = time.perf_counter()
    run_stage2(first)
    return time.perf_counter() - start


def estimate_cli_seconds() -> tuple[float, float]:
    """Wall time [s] of ``impulsive-gym estimate`` into an empty numba cache, then again.

    Each a fresh process (a 2,000-sample pendulum record, stage 2); the first compiles
    every kernel the command runs, the second loads them from the cache.
    """
    t, y, u, _ = _record("impulsive/FrictionPendulum-v0", 2000)
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "record.csv"
        np.savetxt(csv, np.c_[t, y, u], delimiter=",", header="t,y,u", comments="")
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba")}
        cmd = [sys.executable, "-m", "impulsive_gym.scripts.main", "estimate",
               "friction-pendulum", str(csv)]  # fmt: skip
        times = []
        for _ in range(2):
            start = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, capture_output=True)
            times.append(time.perf_counter() - start)
    return times[0], times[1]


def speed_rows(seconds: float = 1.0, num_envs: int = 256) -> list[dict[str, Any]]:
    """Every measurement: ``{"what", "rate", "unit", "reference", "ratio"}`` rows.

    Each ratio is measured interleaved with its reference (:func:`paired`); the
    references' own rows are a block of ``seconds`` each.
    """
    pendulum = single_env_meter(gym.make("Pendulum-v1"))
    cartpoles = {
        n: vector_env_meter(
            gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        )
        for n in (64, 256)
    }
    ref_n = 256 if num_envs >= 256 else 64
    ref_vec, ref_vec_name = cartpoles[ref_n], f"CartPoleVectorEnv x{ref_n}"
    rows = [
        {"what": "Pendulum-v1 (gymnasium.make)", "rate": pendulum.rate(seconds),
         "unit": "steps/s"},
        {"what": "CartPoleVectorEnv x64", "rate": cartpoles[64].rate(seconds),
         "unit": "env-steps/s"},
        {"what": "CartPoleVectorEnv x256", "rate": cartpoles[256].rate(seconds),
         "unit": "env-steps/s"},
    ]  # fmt: skip

    def row(what: str, meter: Meter, unit: str, ref: str, reference: Meter) -> None:
        rate, ratio = paired(reference, meter, seconds)
        rows.append({"what": what, "rate": rate, "unit": unit, "reference": ref, "ratio": ratio})
        if meter.close is not None:
            meter.close()

    for info in ENVS:
        name = info.id.split("/")[1]
        row(f"{name} analytic", single_env_meter(gym.make(info.id, noise_std=NOISE)),
            "steps/s", "Pendulum-v1", pendulum)  # fmt: skip
        wrapped = EstimatorWrapper(gym.make(info.id, noise_std=NOISE))
        row(f"{name} analytic + estimator", single_env_meter(wrapped), "steps/s",
            "Pendulum-v1", pendulum)  # fmt: skip
        if info.vector_entry_point:

            def vec(info=info) -> gym.vector.VectorEnv:
                return gym.make_vec(
                    info.id,
                    num_envs=num_envs,
                    vectorization_mode="vector_entry_point",
                    noise_std=NOISE,
                )

            row(f"{name} vector x{num_envs}", vector_env_meter(vec()), "env-steps/s",
                ref_vec_name, ref_vec)  # fmt: skip
            row(f"{name} vector x{num_envs} + estimator",
                vector_env_meter(VectorEstimatorWrapper(vec())), "env-steps/s", ref_vec_name,
                ref_vec)  # fmt: skip
        if "pymunk" in info.backends:
            pym = gym.make(info.id, backend="pymunk", noise_std=NOISE)
            row(f"{name} pymunk", single_env_meter(pym), "steps/s", "Pendulum-v1", pendulum)
        row(f"{name} batch estimator", batch_estimator_meter(info.id), "samples/s",
            "Pendulum-v1", pendulum)  # fmt: skip
        per_one, per_many = online_cost(info.id, seconds, num_envs)
        rows.append({"what": f"{name} online estimator, 1 stream", "rate": per_one,
                     "unit": "us/sample"})  # fmt: skip
        rows.append({"what": f"{name} online estimator, per stream of {num_envs}",
                     "rate": per_many, "unit": "us/sample"})  # fmt: skip
        rows.append({"what": f"{name} stage 2, {STAGE2_SAMPLES:,} samples",
                     "rate": stage2_seconds(info.id, STAGE2_SAMPLES), "unit": "s"})  # fmt: skip
    for reference in (pendulum, *cartpoles.values()):
        reference.close()
    n_long, dt_long = STAGE2_LONG
    rows.append({"what": f"FrictionPendulum stage 2, {n_long:,} samples at {1 / dt_long:g} Hz",
                 "rate": stage2_seconds("impulsive/FrictionPendulum-v0", n_long, dt_long),
                 "unit": "s"})  # fmt: skip
    first, second = estimate_cli_seconds()
    rows.append({"what": "impulsive-gym estimate, first call (compiles)", "rate": first,
                 "unit": "s"})  # fmt: skip
    rows.append({"what": "impulsive-gym estimate, second call (cache)", "rate": second,
                 "unit": "s"})  # fmt: skip
    return rows


def page_header(command: str) -> str:
    """The benchmark page's head: what was run, when, on which commit and machine."""
    import datetime
    import platform

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown (not a git checkout)"
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    return (
        "# Speed (`impulsive-gym bench --speed`)\n\n"
        f"- command: `{command}`\n- date: {date}\n- commit: {commit}\n"
        f"- machine: {machine}\n\n"
        "Rates measured in one run; compare the ratios, each measured interleaved with "
        f"its reference ({PAIRED_BLOCKS} alternating blocks, the median of the blocks' "
        "ratios; the rate: the median block). Costs: `us/sample` a sample of one stream, "
        "`s` wall time.\n\n"
    )


def speed_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a markdown table."""
    lines = [
        "| measurement | rate | unit | ratio | reference |",
        "|---|---:|---|---:|---|",
    ]
    for r in rows:
        ratio = f"{r['ratio']:.3g}x" if "ratio" in r else "-"
        ref = r.get("reference", "-")
        rate = f"{r['rate']:,.0f}" if r["rate"] >= 100 else f"{r['rate']:.3g}"
        lines.append(f"| {r['what']} | {rate} | {r['unit']} | {ratio} | {ref} |")
    return "\n".join(lines)
