"""Identifiability of a plant under an excitation policy: one episode, its metrics, a summary.

An episode runs the env inside :class:`~impulsive_gym.envs.EstimatorWrapper` (the online
stage-1 estimate and switch detection in the loop), driven by a policy of
:mod:`.policies` or a stable-baselines3 agent, then refits the whole record (stage 2,
:func:`~impulsive_gym.estimators.identify`) and fits the naive model that ignores the
impulses. Its metrics (:class:`EpisodeResult`):

* ``error_stage1``, ``error_refined``, ``error_naive``: final relative error, the worst
  over the estimated parameters, ``max_p |theta_hat_p / theta_p - 1|`` (NaN where the
  estimate does not exist);
* ``time_to_2pct`` [s]: the first time after which the online estimate stays within 2 %
  of the truth (NaN if it ends outside);
* ``frac_identifiable``: fraction of the steps with the identifiability indicator on;
* ``recall``, ``false_alarms``, ``timing_median`` [sample periods]: the online detected
  switches against the true ones, matched greedily within half a filter support (the
  last two supports of the record, where the online detector has not yet decided, are
  not scored);
* ``input_energy``: ``sum u^2 dt`` [input units^2 s] (thermostat: seconds with a
  request); ``input_rms`` [input units].

:data:`SCENARIOS` fixes, per plant, the sampling, length, start and the two noise levels
that ``impulsive-gym bench`` and ``impulsive-gym evaluate`` use by default.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import re
import time
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

import impulsive_gym.envs  # noqa: F401  (registers the ids)
from impulsive_gym.envs import EstimatorWrapper
from impulsive_gym.estimators import identify, naive_fit, segment_model
from impulsive_gym.estimators.presets import model_values, reported_values
from impulsive_gym.estimators.refine import RefineError

from .policies import make_policy


class Scenario(NamedTuple):
    """Default episode of a plant for evaluation.

    Attributes:
        dt: Sample period [s].
        duration: Episode length [s].
        options: Reset options (the start).
        noise: ``"gaussian"`` or ``"uniform"``.
        noise_levels: The two noise stds of the benchmark, in the output's units.
        dwell: Lower bound on the dwell time [s] given to the estimators.
    """

    dt: float
    duration: float
    options: dict[str, float] | None
    noise: str
    noise_levels: tuple[float, float]
    dwell: float


# The thermostat starts where its reset draws it and cycles by itself; the ball is
# dropped from 10 m (its flights stay above 0.9 s for 9 s without input); the block and
# the pendulum start at rest, so that only the input can make them identifiable. Noise:
# none, and about the seed's 3 % of the output's range (pendulum: uniform, as the seed's
# +-4 %). The rates are those of the estimator benchmark, except the pendulum's 10 Hz
# (140 samples a period): stage 2 costs about its number of samples.
SCENARIOS: dict[str, Scenario] = {
    "impulsive/Thermostat-v0": Scenario(0.02, 15.0, None, "gaussian", (0.0, 0.15), 1.0),
    "impulsive/BouncingBall-v0": Scenario(0.02, 9.0, {"y0": 10.0}, "gaussian", (0.0, 0.3), 0.9),
    "impulsive/RockingBlock-v0": Scenario(
        0.01, 4.0, {"theta0": 0.0, "theta_dot0": 0.0}, "gaussian", (0.0, 0.003), 0.4
    ),
    "impulsive/FrictionPendulum-v0": Scenario(
        0.1, 60.0, {"y0": 0.0, "y_dot0": 0.0}, "uniform", (0.0, 0.01), 5.0
    ),
}
STAY_WITHIN = 0.02  # the relative error band of time_to_2pct
# The naive model is the wrong one: its fit is stopped after this many evaluations
# (measured: it is then within a few % of its own optimum, which is far from the truth).
NAIVE_NFEV = 8


@dataclasses.dataclass
class EpisodeResult:
    """Metrics of one episode (see the module docstring) and its traces for plots.

    Attributes:
        env_id: The env.
        policy: The policy's name.
        seed: Reset (and policy) seed.
        noise_std: Measurement noise std [output units].
        input_rms: Measured input RMS [input units] (NaN for the thermostat).
        input_energy: ``sum u^2 dt`` (thermostat: seconds with a request).
        error_stage1: Final relative error of the online estimate.
        error_refined: Final relative error of the refined estimate (stage 2).
        error_naive: Relative error of the naive fit.
        time_to_2pct: Time after which the online estimate stays within 2 % [s].
        frac_identifiable: Fraction of steps with the indicator on.
        n_true: True switches scored (those at least two supports before the end).
        recall: Detected fraction of the true switches (NaN without any).
        false_alarms: Detections matching no true switch.
        timing_median: Median timing error of the matched ones [sample periods].
        seconds: Wall time of the episode [s].
        truth: True parameters (estimator names).
        stage1: Final online estimate.
        refined: Refined estimate (NaN where it failed).
        t: Sample times of the trace [s].
        trace: Online estimate of each parameter at each sample.
        true_switches: True switch instants [s].
        detected: Detected switch instants [s].
    """

    env_id: str
    policy: str
    seed: int
    noise_std: float
    input_rms: float
    input_energy: float
    error_stage1: float
    error_refined: float
    error_naive: float
    time_to_2pct: float
    frac_identifiable: float
    n_true: int
    recall: float
    false_alarms: int
    timing_median: float
    seconds: float
    truth: dict[str, float]
    stage1: dict[str, float]
    refined: dict[str, float]
    t: np.ndarray = dataclasses.field(repr=False)
    trace: dict[str, np.ndarray] = dataclasses.field(repr=False)
    true_switches: np.ndarray = dataclasses.field(repr=False)
    detected: np.ndarray = dataclasses.field(repr=False)

    ROW_FIELDS = (
        "env_id",
        "policy",
        "seed",
        "noise_std",
        "input_rms",
        "input_energy",
        "error_stage1",
        "error_refined",
        "error_naive",
        "time_to_2pct",
        "frac_identifiable",
        "n_true",
        "recall",
        "false_alarms",
        "timing_median",
    )

    def row(self) -> dict[str, Any]:
        """The scalar metrics, one CSV row (the estimates as ``stage1_<name>`` etc.).

        The wall time is left out, so that the same seeds give the same bytes.
        """
        out = {k: getattr(self, k) for k in self.ROW_FIELDS}
        for prefix, values in (("true", self.truth), ("stage1", self.stage1)):
            out.update({f"{prefix}_{k}": v for k, v in values.items()})
        out.update({f"refined_{k}": v for k, v in self.refined.items()})
        return out


def write_json(path: Path, data: Any) -> None:
    """JSON with NaN/inf written as null."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    Path(path).write_text(json.dumps(clean(data), indent=2) + "\n")


def settle_time(t: np.ndarray, rel_error: np.ndarray, band: float = STAY_WITHIN) -> float:
    """First time [s] after which ``rel_error`` stays within ``band`` for good.

    A NaN counts as outside the band; ``inf`` if the record ends outside it (or is empty).
    """
    bad = ~(np.asarray(rel_error) <= band)
    if not len(bad) or bad[-1]:
        return math.inf
    idx = np.flatnonzero(bad)
    return float(t[idx[-1] + 1]) if len(idx) else float(t[0])


def relative_error(estimate: dict[str, float], truth: dict[str, float]) -> float:
    """``max_p |estimate_p / truth_p - 1|`` (NaN if any estimate is missing or not finite)."""
    errs = []
    for name, true in truth.items():
        value = estimate.get(name, math.nan)
        if not math.isfinite(value):
            return math.nan
        errs.append(abs(value / true - 1.0))
    return max(errs)


def match_switches(true: np.ndarray, found: np.ndarray, tol: float) -> tuple[int, int, list]:
    """Greedy nearest matching within ``tol`` [s]: (hits, false alarms, timing errors [s])."""
    used = np.zeros(len(found), bool)
    errors = []
    for tk in true:
        if not len(found):
            break
        d = np.abs(np.asarray(found) - tk)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] < tol:
            used[j] = True
            errors.append(float(d[j]))
    return len(errors), int((~used).sum()), errors


def _refine(base, t, y, u, dwell) -> tuple[dict[str, float], dict[str, float]]:
    """Stage 2 and the naive fit of a record; NaN where the fit fails."""
    name = base.model_name
    kwargs = base.estimator_kwargs()
    truth = base.estimands()
    nan = dict.fromkeys(truth, math.nan)
    try:
        with np.errstate(all="ignore"):
            res = identify(name, t, y, u, dwell=dwell, **kwargs)
    except (RefineError, ValueError, ArithmeticError, np.linalg.LinAlgError):
        return nan, nan
    refined = {k: float(res.params.get(k, math.nan)) for k in truth}
    seg = segment_model(name, **kwargs)
    start = model_values(res.params_stage1)
    theta0 = [start.get(k, math.nan) for k in seg.theta]
    if not all(math.isfinite(v) for v in theta0):
        return refined, nan
    try:
        with np.errstate(all="ignore"):
            fit = naive_fit(seg, t, y, u, theta0, max_nfev=NAIVE_NFEV)
    except (RefineError, ValueError, ArithmeticError, np.linalg.LinAlgError):
        return refined, nan
    return refined, reported_values(fit.theta)


def _stamp(path: str | Path) -> int:
    """The file's modification time [ns] (-1 if missing): a cache key that a rewrite changes."""
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return -1


@functools.lru_cache(maxsize=4)
def _agent_at(path: str, stamp: int) -> Any:
    return load_agent(path)


def _cached_agent(path: str) -> Any:
    """:func:`load_agent`, loaded once per file version (a retrained model is reloaded)."""
    return _agent_at(path, _stamp(path))


def normalizer_path(model_path: str | Path) -> Path:
    """Where the observation statistics of an agent lie: ``<stem>_vecnormalize.pkl``.

    A checkpoint ``model_<n>_steps.zip`` of SB3's ``CheckpointCallback`` has its own
    ``model_vecnormalize_<n>_steps.pkl``.
    """
    path = Path(model_path)
    m = re.fullmatch(r"(.*)_(\d+)_steps", path.stem)
    if m:
        return path.with_name(f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl")
    return path.with_name(f"{path.stem}_vecnormalize.pkl")


def load_normalizer(model_path: str | Path) -> Callable[[np.ndarray], np.ndarray] | None:
    """The observation normalisation an agent was trained with, or None if it had none.

    Reads the ``VecNormalize`` statistics saved beside the model (:func:`normalizer_path`)
    and returns ``obs -> clip((obs - mean) / sqrt(var + eps))``, frozen (no updates).
    """
    import pickle

    path = normalizer_path(model_path)
    if not path.is_file():
        return None
    with path.open("rb") as fh:
        vec_normalize = pickle.load(fh)
    vec_normalize.training = False
    return vec_normalize.normalize_obs


@functools.lru_cache(maxsize=4)
def _normalizer_at(model_path: str, stamp: int) -> Callable[[np.ndarray], np.ndarray] | None:
    return load_normalizer(model_path)


def _cached_normalizer(model_path: str) -> Callable[[np.ndarray], np.ndarray] | None:
    """:func:`load_normalizer`, read once per version of the statistics file."""
    return _normalizer_at(model_path, _stamp(normalizer_path(model_path)))


@functools.lru_cache(maxsize=4)
def _rllib_at(path: str, stamp: int):
    from .rllib import load_rllib_policy

    return load_rllib_policy(path)


def _cached_rllib(path: str):
    """:func:`~.rllib.load_rllib_policy`, loaded once per version of the checkpoint."""
    return _rllib_at(path, _stamp(Path(path) / "rllib_checkpoint.json"))


def cached_policy(policy: str) -> tuple[Any, Callable[[np.ndarray], np.ndarray] | None]:
    """The model and observation normalisation of ``agent:PATH`` or ``rllib:PATH``."""
    kind, _, path = policy.partition(":")
    if kind == "rllib":
        return _cached_rllib(path), None
    return _cached_agent(path), _cached_normalizer(path)


def _policy(policy, env, input_rms, horizon, seed) -> Callable[[Any, float], Any]:
    """``(obs, t) -> action`` for a policy name, ``agent:PATH`` or a factory."""
    if isinstance(policy, str) and policy.startswith(("agent:", "rllib:")):
        if input_rms is not None:
            raise ValueError(
                f"input_rms applies to the named policies, actual value: {input_rms!r}"
            )
        agent, normalize = cached_policy(policy)
        n_agent = agent.observation_space.shape
        n_base = env.env.observation_space.shape

        def act(obs, t):
            # an agent trained on the plain env sees the env's own part of the observation
            o = obs[: n_base[0]] if n_agent == n_base else obs
            if normalize is not None:
                o = normalize(o)
            return agent.predict(o, deterministic=True)[0]

        return act
    if isinstance(policy, str):
        return make_policy(policy, env, input_rms=input_rms, horizon=horizon, seed=seed)
    made = policy(env)
    if callable(made) and not hasattr(made, "predict"):
        return made
    return lambda obs, t: made.predict(obs, deterministic=True)[0]


def _make_env(env_id, noise_std, duration, env_kwargs):
    """The wrapped env of an episode, its scenario, noise std and duration."""
    if env_id not in SCENARIOS:
        raise ValueError(f"env_id must be one of {sorted(SCENARIOS)}, actual value: {env_id!r}")
    sc = SCENARIOS[env_id]
    duration = sc.duration if duration is None else duration
    if not (isinstance(duration, int | float) and 0 < duration < math.inf):
        raise ValueError(f"duration must be finite and > 0 [s], actual value: {duration!r}")
    noise_std = sc.noise_levels[1] if noise_std is None else noise_std
    make_kwargs = {"dt": sc.dt, "noise": sc.noise, **env_kwargs}
    env = EstimatorWrapper(
        gym.make(env_id, max_episode_steps=None, noise_std=noise_std, **make_kwargs),
        dwell=sc.dwell,
    )
    return env, sc, float(noise_std), float(duration)


def check_episode(env_id: str, policy: str | Callable[[gym.Env], Any] = "zero", **kwargs) -> None:
    """Raise the ``ValueError`` that :func:`run_episode` would raise, without running it.

    Builds the env and the policy only (a bad env argument, an infeasible input RMS, a
    missing agent file), so that a batch of episodes can be checked before any runs.
    """
    run_episode(env_id, policy, **kwargs, _check_only=True)


def run_episode(
    env_id: str,
    policy: str | Callable[[gym.Env], Any] = "zero",
    *,
    seed: int = 0,
    noise_std: float | None = None,
    input_rms: float | None = None,
    duration: float | None = None,
    options: dict[str, float] | None = None,
    refine: bool = True,
    _check_only: bool = False,
    **env_kwargs: Any,
) -> EpisodeResult | None:
    """Run one episode of ``env_id`` under a policy with the estimator in the loop.

    Args:
        env_id: A registered impulsive env.
        policy: A name of :data:`~.policies.POLICIES`, ``"agent:PATH"`` (a saved
            stable-baselines3 model, see :func:`load_agent`; trained on the wrapped or
            the plain env's observations), ``"rllib:PATH"`` (an RLlib checkpoint,
            :func:`~.rllib.load_rllib_policy`), or a factory ``env -> policy`` (a callable
            ``policy(obs, t)`` or an object with SB3's ``predict``).
        seed: Reset seed, also the seed of the policy's random sequences.
        noise_std: Measurement noise std (default: the scenario's second level).
        input_rms: Input RMS for the named policies (default: the policy's).
        duration: Episode length [s] (default: the scenario's).
        options: Reset options (default: the scenario's start).
        refine: Also run stage 2 and the naive fit at the end (where stage 1 gives a
            start: the output moved beyond its noise and every estimate is finite).
        **env_kwargs: Passed to :func:`gymnasium.make` (they override the scenario's
            ``dt`` and ``noise``).

    Returns:
        The episode's metrics and traces.
    """
    start = time.perf_counter()
    env, sc, noise_std, duration = _make_env(env_id, noise_std, duration, env_kwargs)
    options = sc.options if options is None else options
    base = env.unwrapped
    dt = base.dt
    n_steps = round(duration / dt)
    act = _policy(policy, env, input_rms, n_steps * dt, seed)
    if _check_only:
        env.close()
        return None
    name = policy if isinstance(policy, str) else getattr(policy, "__name__", "custom")
    obs, info = env.reset(seed=seed, options=dict(options) if options else None)
    ys, us, est_trace, ident = [info["y_measured"]], [], [], []
    names = env.param_names
    for _ in range(n_steps):
        action = act(obs, info["t"])
        obs, _, terminated, truncated, info = env.step(action)
        ys.append(info["y_measured"])
        us.append(float(info["input"]))
        est = info["estimate"]
        est_trace.append([est.params[k] for k in names])
        ident.append(est.identifiable)
        if terminated or truncated:
            break
    env.close()
    n = len(ys)
    t = np.arange(n) * dt
    y = np.asarray(ys)
    u = np.asarray([*us, us[-1] if us else 0.0])
    truth = base.estimands()
    final = info["estimate"]
    stage1 = {k: float(final.params[k]) for k in names}
    detected = np.asarray(final.switch_times, dtype=float)
    support = env.identifier.estimator.config.support
    # Online, an instant is decided up to two supports after it: later ones are not scored.
    horizon = t[-1] - 2.0 * support
    true_sw = np.asarray([e.t for e in base.events if e.impulsive and 0 < e.t < t[-1]])
    scored = true_sw[true_sw < horizon]
    hits, _, errs = match_switches(scored, detected, 0.5 * support)
    _, false, _ = match_switches(true_sw, detected[detected < horizon], 0.5 * support)
    # Stage 2 starts from stage 1: it runs once the output has moved beyond its noise
    # and stage 1 has a finite value for every parameter.
    can_refine = env.identifier.gate.open and all(math.isfinite(v) for v in stage1.values())
    if refine and can_refine:
        refined, naive = _refine(base, t, y, u if env.identifier.uses_input else None, sc.dwell)
    else:
        refined = naive = dict.fromkeys(truth, math.nan)
    trace = np.asarray(est_trace, dtype=float).reshape(-1, len(names))
    # The trace's sample k is the estimate after step k + 1 (one sample behind with an input).
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.max(np.abs(trace / np.array([truth[k] for k in names]) - 1.0), axis=1, initial=0.0)
    t_trace = t[1 : len(trace) + 1]
    time_to = settle_time(t_trace, rel)
    if math.isinf(time_to):
        time_to = math.nan  # never: the summaries count these
    discrete = isinstance(base.action_space, gym.spaces.Discrete)
    uu = np.asarray(us)
    energy = float(dt * np.count_nonzero(uu)) if discrete else float(np.sum(uu**2) * dt)
    rms = math.nan if discrete else float(np.sqrt(np.mean(uu**2))) if len(uu) else 0.0
    return EpisodeResult(
        env_id=env_id,
        policy=name,
        seed=seed,
        noise_std=noise_std,
        input_rms=rms,
        input_energy=energy,
        error_stage1=relative_error(stage1, truth),
        error_refined=relative_error(refined, truth),
        error_naive=relative_error(naive, truth),
        time_to_2pct=time_to,
        frac_identifiable=float(np.mean(ident)) if ident else 0.0,
        n_true=len(scored),
        recall=hits / len(scored) if len(scored) else math.nan,
        false_alarms=false,
        timing_median=float(np.median(errs) / dt) if errs else math.nan,
        seconds=time.perf_counter() - start,
        truth=truth,
        stage1=stage1,
        refined=refined,
        t=t_trace,
        trace={k: trace[:, i] for i, k in enumerate(names)},
        true_switches=true_sw,
        detected=detected,
    )


SB3_ALGORITHMS = ("PPO", "A2C", "SAC", "TD3", "DDPG", "DQN")  # what load_agent reads


def load_agent(path: str | Path) -> Any:
    """Load a saved stable-baselines3 model (``.zip``), whatever its algorithm.

    The algorithm is read from the policy class recorded in the archive
    (``stable_baselines3.<algo>.policies``; the actor-critic policies of PPO and A2C are
    told apart by PPO's ``clip_range``). Only ``predict`` is used.

    Raises:
        ValueError: If the file is missing or not an SB3 archive of a known algorithm.
    """
    import stable_baselines3 as sb3  # deferred: torch is slow to import

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"agent file not found, actual value: {str(path)!r}")
    try:
        with zipfile.ZipFile(path) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"not a stable-baselines3 model archive ({exc}), actual value: {str(path)!r}"
        ) from None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ("SAC", "TD3", "DQN"):  # DDPG saves TD3's policy; predict is the same
        if f".{algo.lower()}." in f"{module}.":
            return getattr(sb3, algo).load(path, device="cpu")
    if module == "stable_baselines3.common.policies":  # the on-policy actor-critics
        return getattr(sb3, "PPO" if "clip_range" in data else "A2C").load(path, device="cpu")
    raise ValueError(
        f"the archive's policy module {module!r} is none of {SB3_ALGORITHMS}, "
        f"actual value: {str(path)!r}"
    )


def summarize(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """Median metrics per (env, policy, noise level), in the order first seen."""
    groups: dict[tuple, list[EpisodeResult]] = {}
    for r in results:
        groups.setdefault((r.env_id, r.policy, r.noise_std), []).append(r)
    out = []
    for (env_id, policy, noise), rs in groups.items():
        row: dict[str, Any] = {
            "env_id": env_id,
            "policy": policy,
            "noise_std": noise,
            "episodes": len(rs),
        }
        for key in (
            "input_rms",
            "error_stage1",
            "error_refined",
            "error_naive",
            "time_to_2pct",
            "frac_identifiable",
            "recall",
            "false_alarms",
            "timing_median",
        ):
            vals = np.array([getattr(r, key) for r in rs], dtype=float)
            row[key] = float(np.median(vals)) if np.isfinite(vals).any() else math.nan
            if key == "time_to_2pct":  # NaN means "never": count them instead of hiding them
                row["converged"] = int(np.isfinite(vals).sum())
        out.append(row)
    return out
