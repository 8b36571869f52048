"""``impulsive-gym bench --speed``: steps per second of every plant, as ratios to Gymnasium's.

Everything is measured in one run on the machine at hand (timings on a shared machine
vary run to run; the ratios measured together are what compare). References:
Gymnasium's ``Pendulum-v1`` through ``gymnasium.make`` (steps/s) and its numpy
``CartPoleVectorEnv`` at 64 and 256 copies (env-steps/s). For each plant: the analytic
single env (``gymnasium.make``), the same with :class:`~impulsive_gym.envs.EstimatorWrapper`,
the native vector env at ``num_envs`` copies with and without
:class:`~impulsive_gym.envs.vector_wrappers.VectorEstimatorWrapper`, the pymunk single
env, and the batch estimator (``AnnihilationEstimator.run`` over a record of
:data:`BATCH_SAMPLES` samples, the estimate solved at its end as in
``benchmarks/bench_estimators.py``; samples/s). Every env runs a fixed random input (zero
input lets the ball and the block come to rest, which is not the work a training run
sees).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from impulsive_gym.envs import ENVS, EstimatorWrapper
from impulsive_gym.envs.vector_wrappers import VectorEstimatorWrapper
from impulsive_gym.estimators import make_estimator

NOISE = 0.03  # noise std of the measured output (output units) in every measurement
BATCH_SAMPLES = 20_000  # samples of the record behind the batch estimator's rate


def _rate(step: Callable[[int], Any], seconds: float) -> float:
    """Calls of ``step(k)`` per second, over at least ``seconds`` after a warm-up call."""
    start = time.perf_counter()
    step(0)
    first = time.perf_counter() - start
    chunk = max(1, min(100, int(0.01 / max(first, 1e-9))))  # check the clock every ~10 ms
    k, start = 1, time.perf_counter()
    while True:
        for _ in range(chunk):
            step(k)
            k += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return (k - 1) / elapsed


def _actions(space: gym.Space, n: int, seed: int = 0) -> list[Any]:
    """``n`` reproducible random actions of ``space``, held 10 steps each."""
    space.seed(seed)
    held = [space.sample() for _ in range(n // 10 + 1)]
    return [held[k // 10] for k in range(n)]


def single_env_rate(env: gym.Env, seconds: float) -> float:
    """Steps per second of one env under random input (reset when an episode ends)."""
    actions = _actions(env.action_space, 1000)
    env.reset(seed=0)

    def step(k: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()

    rate = _rate(step, seconds)
    env.close()
    return rate


def vector_env_rate(env: gym.vector.VectorEnv, seconds: float) -> float:
    """Env-steps per second of a vector env (its own autoreset) under random input."""
    actions = _actions(env.action_space, 1000)
    env.reset(seed=0)
    rate = _rate(lambda k: env.step(actions[k % 1000]), seconds) * env.num_envs
    env.close()
    return rate


def batch_estimator_rate(env_id: str, seconds: float) -> float:
    """Samples per second of the batch estimator on a record of ``BATCH_SAMPLES`` samples."""
    env = gym.make(env_id, noise_std=NOISE, max_episode_steps=None)
    base = env.unwrapped
    actions = _actions(env.action_space, BATCH_SAMPLES)
    _, info = env.reset(seed=0)
    y, u = [info["y_measured"]], []
    for k in range(BATCH_SAMPLES - 1):
        _, _, terminated, _, info = env.step(actions[k])
        u.append(float(info["input"]))
        if terminated:  # a tipped block: go on from a new episode (the cost is the same)
            _, info = env.reset()
        y.append(info["y_measured"])
    u.append(0.0)
    y, u = np.asarray(y), np.asarray(u)
    t = np.arange(len(y)) * base.dt
    est = make_estimator(base.model_name, base.dt, **base.estimator_kwargs())
    uses_input = est.model.uses_input

    def run(_: int) -> None:
        est.reset()
        est.run(t, y, u if uses_input else None, every=len(t), diagnostics=False)

    env.close()
    return _rate(run, seconds) * len(y)


def speed_rows(seconds: float = 1.0, num_envs: int = 256) -> list[dict[str, Any]]:
    """Every measurement: ``{"what", "rate", "unit", "reference", "ratio"}`` rows."""
    pendulum = single_env_rate(gym.make("Pendulum-v1"), seconds)
    cartpole = {
        n: vector_env_rate(
            gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point"),
            seconds,
        )
        for n in (64, 256)
    }
    ref_vec = cartpole[256] if num_envs >= 256 else cartpole[64]
    ref_vec_name = f"CartPoleVectorEnv x{256 if num_envs >= 256 else 64}"
    rows = [
        {"what": "Pendulum-v1 (gymnasium.make)", "rate": pendulum, "unit": "steps/s"},
        {"what": "CartPoleVectorEnv x64", "rate": cartpole[64], "unit": "env-steps/s"},
        {"what": "CartPoleVectorEnv x256", "rate": cartpole[256], "unit": "env-steps/s"},
    ]

    def row(what: str, rate: float, unit: str, ref: str, ref_rate: float) -> None:
        rows.append(
            {"what": what, "rate": rate, "unit": unit, "reference": ref, "ratio": rate / ref_rate}
        )

    for info in ENVS:
        name = info.id.split("/")[1]
        row(
            f"{name} analytic",
            single_env_rate(gym.make(info.id, noise_std=NOISE), seconds),
            "steps/s",
            "Pendulum-v1",
            pendulum,
        )
        row(
            f"{name} analytic + estimator",
            single_env_rate(EstimatorWrapper(gym.make(info.id, noise_std=NOISE)), seconds),
            "steps/s",
            "Pendulum-v1",
            pendulum,
        )
        if info.vector_entry_point:

            def vec(info=info) -> gym.vector.VectorEnv:
                return gym.make_vec(
                    info.id,
                    num_envs=num_envs,
                    vectorization_mode="vector_entry_point",
                    noise_std=NOISE,
                )

            row(
                f"{name} vector x{num_envs}",
                vector_env_rate(vec(), seconds),
                "env-steps/s",
                ref_vec_name,
                ref_vec,
            )
            row(
                f"{name} vector x{num_envs} + estimator",
                vector_env_rate(VectorEstimatorWrapper(vec()), seconds),
                "env-steps/s",
                ref_vec_name,
                ref_vec,
            )
        if "pymunk" in info.backends:
            row(
                f"{name} pymunk",
                single_env_rate(gym.make(info.id, backend="pymunk", noise_std=NOISE), seconds),
                "steps/s",
                "Pendulum-v1",
                pendulum,
            )
        row(
            f"{name} batch estimator",
            batch_estimator_rate(info.id, seconds),
            "samples/s",
            "Pendulum-v1",
            pendulum,
        )
    return rows


def speed_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a markdown table."""
    lines = [
        "| measurement | rate | unit | ratio | reference |",
        "|---|---:|---|---:|---|",
    ]
    for r in rows:
        ratio = f"{r['ratio']:.3g}x" if "ratio" in r else "-"
        ref = r.get("reference", "-")
        lines.append(f"| {r['what']} | {r['rate']:,.0f} | {r['unit']} | {ratio} | {ref} |")
    return "\n".join(lines)
