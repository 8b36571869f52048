"""The estimator wrapper of the native vector envs: one batched estimator for all copies.

:class:`VectorEstimatorWrapper` is :class:`~.wrappers.EstimatorWrapper` for an
:class:`~.vector.ImpulsiveVectorEnv`: the same features appended to every copy's
observation, with the same numbers as a single wrapped env on the same seed (tested).
The annihilation estimate of all copies is one
:class:`~impulsive_gym.estimators.batched.BatchAnnihilationEstimator` update per step,
and their detection (the motion gate and the switch detector,
:class:`~impulsive_gym.estimators.switching.StreamDetector`, one stream per copy) one
compiled call per step; the only per-copy Python is the matched filter's start (once per
copy and episode) and the instants a step decided.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from impulsive_gym.estimators.batched import BatchAnnihilationEstimator, BatchEstimate
from impulsive_gym.estimators.online import (
    DETECT_RTOL,
    detector_for,
    matched_coefficients,
    may_start_matched_filter,
)
from impulsive_gym.estimators.presets import DEFAULT_DWELL, make_estimator, model_values
from impulsive_gym.estimators.switching import DEFAULT_THRESHOLD

from .vector import ImpulsiveVectorEnv
from .wrappers import check_known, features_box, preset_kwargs

_F32_MAX = float(np.finfo(np.float32).max)


class VectorEstimatorWrapper(gym.vector.VectorWrapper):
    """Append each copy's running parameter estimate to its observation.

    The features (see :class:`~.wrappers.EstimatorWrapper`): the estimate of each
    parameter of :attr:`param_names` (0 before any information), the time since the
    copy's last detected switch [s] and the identifiability indicator (0/1), as float32
    after the env's own observation. The causality is the single wrapper's: for a model
    that reads the input, the sample ``t_k`` is processed when the next step reveals
    its input. A copy's estimator restarts with its episode (autoreset or
    ``reset_mask``). ``info["estimate"]`` holds arrays: ``params`` and ``rel_stderr``
    (dicts of ``(num_envs,)``), ``identifiable``, ``time_since_switch``,
    ``n_samples``, and ``new_switches`` (object array of tuples [s], None where none).

    Args:
        env: A native vector env (``gymnasium.make_vec(id, n,
            vectorization_mode="vector_entry_point")``).
        dwell: Lower bound on the dwell time [s] for the preset (default: the preset's).
        known: Parameters of the preset given to it at their true values in each
            episode (e.g. ``("m",)`` for the ball); they leave the observation.
        threshold: Detection threshold of the switch detectors (stds).
        hold: Each copy's parameter features held at their last identifiable value, as
            :class:`~.wrappers.EstimatorWrapper`'s ``hold``.
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        *,
        dwell: float | None = None,
        known: tuple[str, ...] | list[str] = (),
        threshold: float = DEFAULT_THRESHOLD,
        hold: bool = False,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, ImpulsiveVectorEnv):
            raise ValueError(
                "VectorEstimatorWrapper needs a native impulsive vector env, "
                f"actual value: {base!r}"
            )
        self.base = base
        single = base.envs[0]
        self.name = single.model_name
        self.dt = base.dt
        self.known = tuple(known)
        check_known(single, self.known)
        self.dwell = float(DEFAULT_DWELL[self.name] if dwell is None else dwell)
        self.threshold = float(threshold)
        self.hold = bool(hold)
        n = base.num_envs
        kwargs = [self._preset_kwargs(e) for e in base.envs]
        self._common = {k: v for k, v in kwargs[0].items() if k == "with_input"}
        self.estimator = BatchAnnihilationEstimator.from_preset(
            self.name,
            self.dt,
            n,
            dwell=self.dwell,
            known_per_env=[self._known_of(kw) for kw in kwargs],
            **self._common,
        )
        self._kwargs = kwargs
        single_est = make_estimator(self.name, self.dt, dwell=self.dwell, **kwargs[0])
        self._single = single_est  # the model, unknowns and report of every copy
        self.uses_input = single_est.model.uses_input
        self.param_names = tuple(
            single_est.report.get(name, (name, 1.0))[0] for name in single_est.unknowns
        )
        n_p = len(self.param_names)
        self.single_observation_space = features_box(base.single_observation_space, n_p)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n)
        self.detector = detector_for(self.name, n, self.dt, self.dwell, single_est, self.threshold)
        self._matched = self.detector.model is not None  # the matched filter, not events
        self._last_switch = np.zeros(n)
        self._pending_y = np.zeros(n)
        self._fresh = np.ones(n, dtype=bool)  # nothing processed since the reset
        self._autoreset = np.zeros(n, dtype=bool)
        self._features = np.zeros((n, n_p + 2))
        self._last: BatchEstimate | None = None
        self._new_switches = np.empty(n, dtype=object)

    # ------------------------------------------------------------------ per copy

    def _preset_kwargs(self, env: Any) -> dict[str, Any]:
        return preset_kwargs(env, self.known)

    @staticmethod
    def _known_of(kwargs: dict[str, Any]) -> dict[str, float]:
        """The per-copy constants of the batched preset (known unknowns, model constants)."""
        out = dict(kwargs.get("known", {}))
        out.update({k: float(v) for k, v in kwargs.items() if k not in ("known", "with_input")})
        return out

    def _restart(self, which: np.ndarray) -> None:
        """Forget the samples of the copies ``which`` (bool mask); load their constants."""
        if not which.any():
            return
        for i in np.flatnonzero(which).tolist():
            kwargs = self._preset_kwargs(self.base.envs[i])
            if kwargs != self._kwargs[i]:
                self._kwargs[i] = kwargs
                self.estimator.set_known(i, self._known_of(kwargs))
        self.estimator.reset(which)
        self.detector.reset(which)
        self._last_switch[which] = 0.0
        self._fresh[which] = True

    def _feed(self, y: np.ndarray, u: np.ndarray, t: np.ndarray, active: np.ndarray | None) -> None:
        """One sample of the ``active`` copies (all if None); their features at time ``t``."""
        est = self.estimator.update(y, u, active)
        on = np.ones(self.num_envs, dtype=bool) if active is None else active
        det = self.detector
        counts = det.push(y, u, active)
        moved = det.moved
        new_switches = np.empty(self.num_envs, dtype=object)
        if counts.any():
            for i in np.flatnonzero(counts).tolist():
                self._note(i, det.new(i), new_switches)
        if self._matched:
            ready = on & moved & ~det.started
            for name in self.param_names:  # the start rule, vectorised (a prefilter)
                v = est.params[name]
                ready &= (est.rel_stderr[name] < DETECT_RTOL) & np.isfinite(v) & (v != 0)
            for i in np.flatnonzero(ready).tolist():
                stream = est.stream(i)
                if may_start_matched_filter(True, stream):
                    known = model_values(self._kwargs[i].get("known", {}))
                    coefs = matched_coefficients(self._single, stream.params, known)
                    self._note(i, det.start(i, coefs), new_switches)
        self._last = est
        self._new_switches = new_switches
        feats = np.empty_like(self._features)
        for c, name in enumerate(self.param_names):
            feats[:, c] = est.params[name]
        feats[:, -2] = np.maximum(t - self._last_switch, 0.0)
        feats[:, -1] = est.identifiable & moved
        # NaN -> 0, +-inf and beyond -> +-float32 max (nan_to_num then clip took 14 us)
        np.copyto(feats, 0.0, where=np.isnan(feats))
        np.clip(feats, -_F32_MAX, _F32_MAX, out=feats)
        if self.hold:  # not identifiable: the parameters held since the copy's last 1
            held = feats[:, -1] == 0.0
            feats[held, :-2] = self._features[held, :-2]
        self._features = feats if active is None else np.where(on[:, None], feats, self._features)

    def _note(self, i: int, new: np.ndarray, out: np.ndarray) -> None:
        """Copy ``i``'s instants decided at this step (after those already noted)."""
        if len(new):
            out[i] = (out[i] or ()) + tuple(new.tolist())
            self._last_switch[i] = float(new[-1])

    def _clear(self, which: np.ndarray) -> None:
        """The features of copies that have processed nothing yet (as the single wrapper's)."""
        self._features = np.where(which[:, None], 0.0, self._features)
        self._fresh |= which

    def _observation(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self._features.astype(np.float32)], axis=1)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        info = dict(info)
        n, est, fresh = self.num_envs, self._last, self._fresh
        nan, inf = np.full(n, np.nan), np.full(n, np.inf)
        info["estimate"] = {
            "params": {
                k: nan.copy() if est is None else np.where(fresh, np.nan, est.params[k])
                for k in self.param_names
            },
            "rel_stderr": {
                k: inf.copy() if est is None else np.where(fresh, np.inf, est.rel_stderr[k])
                for k in self.param_names
            },
            "identifiable": self._features[:, -1] == 1.0,
            "time_since_switch": self._features[:, -2].copy(),
            "n_samples": np.zeros(n, np.int64)
            if est is None
            else np.where(fresh, 0, est.n_samples),
            "new_switches": self._new_switches,
        }
        return info

    # ------------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the copies (all, or ``options["reset_mask"]``'s) and their estimators."""
        obs, info = self.env.reset(seed=seed, options=options)
        mask = None if options is None else options.get("reset_mask")
        which = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask)
        self._autoreset[which] = False
        self._restart(which)
        y = np.asarray(info["y_measured"], dtype=np.float64)
        if self.uses_input:  # the first sample waits for the input held from it
            self._pending_y = np.where(which, y, self._pending_y)
            self._clear(which)
        else:
            active = None if mask is None else which
            self._feed(y, np.zeros(self.num_envs), np.asarray(info["t"]), active)
            self._fresh[which] = False
        return self._observation(obs), self._info(info)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step the copies and feed their samples (or, with an input, the previous ones)."""
        obs, reward, terminated, truncated, info = self.env.step(actions)
        resetting = self._autoreset  # the copies this step reset (NEXT_STEP autoreset)
        any_reset = bool(resetting.any())
        y = np.asarray(info["y_measured"], dtype=np.float64)
        t = np.asarray(info["t"], dtype=np.float64)
        if self.uses_input:
            u = np.asarray(info["input"], dtype=np.float64)
            self._feed(self._pending_y, u, t, ~resetting if any_reset else None)
            self._fresh &= resetting
            if any_reset:
                self._restart(resetting)
                self._clear(resetting)
            self._pending_y = y
        else:
            if any_reset:
                self._restart(resetting)
                self._fresh[resetting] = False
            self._feed(y, np.zeros(self.num_envs), t, None)
        self._autoreset = np.logical_or(terminated, truncated)
        return self._observation(obs), reward, terminated, truncated, self._info(info)
