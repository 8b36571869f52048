"""One open-loop episode of a registered env as arrays, for estimators and benchmarks."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np


@dataclasses.dataclass
class Record:
    """The samples of one episode.

    Attributes:
        t: Sample times [s], from 0.
        y: Measured output (noise included).
        y_true: Noise-free output.
        u: Input [physical units] held from ``t[i]`` over the next sample period (the
            last value repeated); for the thermostat the request code.
        switch_times: Every true switching or impact instant inside the record [s].
        params: The true parameters.
    """

    t: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    u: np.ndarray
    switch_times: np.ndarray
    params: dict[str, float]


def rollout(
    env_id: str,
    duration: float,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    input_fn: Callable[[float], float] | None = None,
    **env_kwargs: Any,
) -> Record:
    """Run ``env_id`` open loop for ``duration`` seconds (or until it terminates).

    Args:
        env_id: A registered id (``impulsive/...``).
        duration: Length of the record [s].
        seed: Reset seed.
        options: Reset options (e.g. ``{"y0": 10.0}``).
        input_fn: Input [physical units] as a function of time [s]; None: no input (the
            thermostat: no request, its automaton switches at its drawn thresholds).
        **env_kwargs: Passed to :func:`gymnasium.make` (``dt``, ``noise_std``, ...).

    Returns:
        The record.
    """
    if not (0 < duration < math.inf):
        raise ValueError(f"duration must be finite and > 0 [s], actual value: {duration!r}")
    env = gym.make(env_id, max_episode_steps=None, **env_kwargs)
    base = env.unwrapped
    u_max = getattr(base, "u_max", None)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    if input_fn is not None and (u_max is None or discrete):
        raise ValueError(f"{env_id} takes no continuous input; input_fn must be None")
    _, info = env.reset(seed=seed, options=options)
    t, y, y_true, u = [0.0], [info["y_measured"]], [info["y_true"]], []
    for k in range(round(duration / base.dt)):
        if discrete:
            action: Any = 0
        else:
            value = 0.0 if input_fn is None else input_fn(k * base.dt) / u_max
            action = np.array([value], dtype=env.action_space.dtype)
        _, _, terminated, _, info = env.step(action)
        u.append(info["input"])
        t.append(info["t"])
        y.append(info["y_measured"])
        y_true.append(info["y_true"])
        if terminated:
            break
    u.append(u[-1])
    t_arr = np.array(t)
    times = np.array([e.t for e in base.events if 0 < e.t < t_arr[-1]])
    params = base.params.as_dict()
    env.close()
    return Record(t_arr, np.array(y), np.array(y_true), np.array(u, float), times, params)


def relative_noise(rng: np.random.Generator, y: np.ndarray, level: float, kind: str) -> np.ndarray:
    """Measurement noise at the seed paper's levels, relative to the record's ``max|y|``.

    Args:
        rng: The generator to draw from.
        y: The noise-free record.
        level: ``s = level * max|y|`` is the std (Gaussian) or the half-width (uniform, the
            seed's "+/- 4 % max(y)").
        kind: ``"gaussian"`` or ``"uniform"``.

    Returns:
        The noise samples, shape of ``y``.
    """
    scale = level * np.max(np.abs(y))
    if kind == "gaussian":
        return rng.normal(0.0, scale, len(y))
    if kind == "uniform":
        return rng.uniform(-scale, scale, len(y))
    raise ValueError(f"kind must be 'gaussian' or 'uniform', actual value: {kind!r}")


def relative_noise_std(y: np.ndarray, level: float, kind: str) -> float:
    """The std of :func:`relative_noise` (a uniform half-width ``s`` has std ``s / sqrt 3``)."""
    scale = float(level * np.max(np.abs(y)))
    if kind == "gaussian":
        return scale
    if kind == "uniform":
        return scale / math.sqrt(3.0)
    raise ValueError(f"kind must be 'gaussian' or 'uniform', actual value: {kind!r}")
