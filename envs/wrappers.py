"""Wrappers that put the online estimator inside the env loop.

* :class:`EstimatorWrapper` runs the plant's stage-1 estimator
  (:class:`~impulsive_gym.estimators.online.OnlineIdentifier`: the annihilation estimate
  of seed Sec. 2-4 and switch detection) on the measured output and appends its running
  estimate to the observation.
* :class:`ExcitationReward` turns any impulsive env into an identification task: the
  reward is the gain in identifiability per step minus an input-energy penalty.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from impulsive_gym.estimators import AnnihilationEstimator
from impulsive_gym.estimators.online import OnlineIdentifier

_F32_MAX = float(np.finfo(np.float32).max)


def _finite32(x: float) -> float:
    """A float that fits a float32 observation: NaN -> 0, +-inf -> +-float32 max."""
    if math.isnan(x):
        return 0.0
    return -_F32_MAX if x < -_F32_MAX else _F32_MAX if x > _F32_MAX else float(x)


def _same(a: Any, b: Any) -> bool:
    """Equality that counts NaN equal to NaN (nested dicts, tuples and floats)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, z) for x, z in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


@dataclasses.dataclass(eq=False, slots=True)
class EstimateInfo:
    """The running estimate put in ``info["estimate"]`` by :class:`EstimatorWrapper`.

    Made afresh at every step (not frozen: a frozen dataclass's init cost twice as much;
    not a tuple: Gymnasium's checker compares tuples entry by entry). Equality counts
    NaN equal to NaN, so that two runs with the same seed compare equal
    (Gymnasium's ``check_env`` compares infos).

    Attributes:
        params: Running estimate of each parameter (NaN before any information).
        rel_stderr: Their relative standard errors (inf before any information).
        identifiable: Whether every relative standard error is below 2 % and the output
            has moved beyond its noise
            (:class:`~impulsive_gym.estimators.online.MotionGate`).
        gamma: ``||P(theta_hat, t)||_F`` at the last sample (cf. eq. 25).
        zeta: The switching function ``alpha_1(t_k)/alpha_2(t_k)`` (eq. 15), or NaN.
        n_samples: Samples processed.
        n_missing: NaN samples held.
        switch_times: Every switch instant detected so far [s] (the last 4096 on a longer
            episode: :data:`~impulsive_gym.estimators.online.MAX_SWITCHES`).
        new_switches: The instants decided at this step [s].
        time_since_switch: Time since the last detected instant (or ``t = 0``) [s].
    """

    params: dict[str, float]
    rel_stderr: dict[str, float]
    identifiable: bool
    gamma: float
    zeta: float
    n_samples: int
    n_missing: int
    switch_times: tuple[float, ...]
    new_switches: tuple[float, ...]
    time_since_switch: float

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EstimateInfo):
            return NotImplemented
        return all(
            _same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self)
        )

    __hash__ = None  # type: ignore[assignment]


def preset_kwargs(base: Any, known: tuple[str, ...] = ()) -> dict[str, Any]:
    """The keyword arguments of a plant's estimator preset in its current episode.

    Args:
        base: The unwrapped impulsive env (after its ``reset``).
        known: Parameters given to the preset at their true values
            (:meth:`~.base.ImpulsiveEnv.estimands`).

    Returns:
        The plant's known constants (:meth:`~.base.ImpulsiveEnv.estimator_kwargs`) and,
        if ``known`` names any, ``{"known": {name: true value}}``.
    """
    kwargs = dict(base.estimator_kwargs())
    if known:
        truth = base.estimands()
        kwargs["known"] = {name: float(truth[name]) for name in known}
    return kwargs


def check_known(base: Any, known: tuple[str, ...]) -> None:
    """Raise ``ValueError`` unless each of ``known`` is a parameter of the env's preset."""
    bad = [k for k in known if k not in base.estimands()]
    if bad:
        raise ValueError(
            f"known must name parameters of the preset {sorted(base.estimands())}, "
            f"actual value: {known!r}"
        )


def features_box(space: spaces.Box, n_p: int) -> spaces.Box:
    """A 1-D Box observation followed by the estimator features (float32).

    The features: ``n_p`` parameters, the time since the last switch [s] and the
    identifiability indicator (0/1).
    """
    low = np.array([-np.inf] * n_p + [0.0, 0.0], dtype=np.float32)
    high = np.array([np.inf] * n_p + [np.inf, 1.0], dtype=np.float32)
    return spaces.Box(
        np.concatenate([space.low.astype(np.float32), low]),
        np.concatenate([space.high.astype(np.float32), high]),
        dtype=np.float32,
    )


class EstimatorWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Append the running parameter estimate to the observation of an impulsive env.

    At every sample the wrapper feeds the measured output (``info["y_measured"]``,
    float64) and the input (``info["input"]``) to an online estimator and appends to
    the observation, as float32:

    | index (after the env's own) | feature                        | unit            |
    |-----------------------------|--------------------------------|-----------------|
    | ``0 .. P-1``                | estimate of each parameter     | the parameter's |
    | ``P``                       | time since the last switch     | s               |
    | ``P + 1``                   | identifiability indicator      | -               |

    The parameters are those of :attr:`param_names` (0 before any information); the
    time runs from the last detected switch (from ``t = 0`` before the first); the
    indicator is 1 while every relative standard error is below 2 % and the output has
    moved beyond its noise since ``reset``, else 0.

    Infinite estimates are clipped to the float32 range. If the env's observation space
    is a ``Dict``, the keys ``"estimate"``, ``"time_since_switch"`` and
    ``"identifiable"`` are added instead. ``info["estimate"]`` holds the whole estimate,
    an :class:`EstimateInfo` (``params``, ``rel_stderr``, ``identifiable``, ``gamma``,
    ``zeta``, ``n_samples``, ``switch_times`` (all detected so far), ``new_switches``,
    ``time_since_switch``).

    Causality: the plant holds the action over ``[t_{k-1}, t_k)`` and the estimator reads
    the input held from each sample over the next period, so for a model that reads the
    input (block, pendulum, ball with force) the sample ``t_k`` is processed when the
    next step reveals its input: the estimate seen after step ``k`` covers the samples up
    to ``t_{k-1}``. The numbers are those of the batch estimator on the same record
    (``AnnihilationEstimator.run``; tested).

    Freezing (as Gymnasium's ``NormalizeObservation.update_running_mean``): with
    ``update_estimator = False`` the estimator takes no samples and is not reset, so the
    observation carries the estimate held at the moment of freezing (for evaluating an
    agent trained on estimates with the estimate fixed); setting it back to True takes
    effect at the next ``reset``.

    Args:
        env: An impulsive env (``impulsive/...``), possibly wrapped.
        estimator: None for the env's preset (:meth:`ImpulsiveEnv.estimator_kwargs`),
            an :class:`~impulsive_gym.estimators.AnnihilationEstimator` with the env's
            ``dt``, or an :class:`~impulsive_gym.estimators.online.OnlineIdentifier`.
        dwell: Lower bound on the dwell time [s] for the preset (default: the preset's).
        known: Parameters of the preset given to it at their true values in each
            episode (:meth:`ImpulsiveEnv.estimands`; e.g. ``("m",)``: the ball's mass
            weighed, only ``g`` estimated); they leave the observation.
        hold: If True, each parameter feature is the estimate at the last sample where
            the indicator was 1 (0 before the first): an agent then never sees the swings
            of an estimate that is not yet identifiable (the ball's ``m`` spans -10..40
            in its first samples). ``info["estimate"]`` is the running estimate either
            way.
    """

    def __init__(
        self,
        env: gym.Env,
        estimator: AnnihilationEstimator | OnlineIdentifier | None = None,
        *,
        dwell: float | None = None,
        known: tuple[str, ...] | list[str] = (),
        hold: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, estimator=estimator, dwell=dwell, known=tuple(known), hold=bool(hold)
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        name = getattr(base, "model_name", None)
        if estimator is None and name is None:
            raise ValueError(
                f"{type(base).__name__} has no estimator preset; pass estimator=, "
                f"actual value: {estimator!r}"
            )
        self._preset = estimator is None
        self._hold = bool(hold)
        self._dwell = dwell
        self._known = tuple(known)
        if self._known:
            if not self._preset:
                raise ValueError(f"known applies to the preset only, actual value: {known!r}")
            check_known(base, self._known)
        # the preset's known constants (the block's alpha, g), rebuilt if a reset redraws them
        self._kwargs = self._preset_kwargs(base) if self._preset else {}
        if isinstance(estimator, OnlineIdentifier):
            ident = estimator
        elif isinstance(estimator, AnnihilationEstimator):
            ident = OnlineIdentifier(
                name if estimator.model.name == name else None,
                base.dt,
                estimator=estimator,
                dwell=dwell,
            )
        elif estimator is None:
            ident = OnlineIdentifier(name, base.dt, dwell=dwell, **self._kwargs)
        else:
            raise TypeError(
                "estimator must be None, an AnnihilationEstimator or an OnlineIdentifier, "
                f"actual value: {estimator!r}"
            )
        if not math.isclose(ident.dt, base.dt, rel_tol=1e-12):
            raise ValueError(
                f"the estimator's dt ({ident.dt!r} s) differs from the env's dt = {base.dt!r} s"
            )
        self.identifier = ident
        self.param_names = ident.param_names
        self.update_estimator = True
        self._frozen_at_reset = False
        self._pending: tuple[float, float] | None = None
        self._features = [0.0] * (len(self.param_names) + 2)
        self._estimate: EstimateInfo | None = None
        n_p = len(self.param_names)
        space = env.observation_space
        if isinstance(space, spaces.Dict):
            self.observation_space = spaces.Dict(
                {
                    **space.spaces,
                    "estimate": spaces.Box(-np.inf, np.inf, (n_p,), dtype=np.float32),
                    "time_since_switch": spaces.Box(0.0, np.inf, (1,), dtype=np.float32),
                    "identifiable": spaces.Box(0.0, 1.0, (1,), dtype=np.float32),
                }
            )
            self.time_index = None
        elif isinstance(space, spaces.Box) and len(space.shape) == 1:
            self.observation_space = features_box(space, n_p)
            # the impulsive envs put the time last in their own observation
            self.time_index = space.shape[0] - 1
        else:
            raise ValueError(
                "EstimatorWrapper needs a 1-D Box or a Dict observation space, "
                f"actual value: {space!r}"
            )

    # ------------------------------------------------------------------ helpers

    def _preset_kwargs(self, base: Any) -> dict[str, Any]:
        return preset_kwargs(base, self._known)

    def _feed(self, t: float, y: float, u: float, t_now: float) -> None:
        # the identifier's fast path and one read of the estimator's row: the running
        # estimate's objects (Estimate, OnlineEstimate) would cost a fifth of a step
        ident = self.identifier
        est = ident.estimator
        est.check_time(t)
        fresh = ident.push(y, u if ident.uses_input else 0.0)
        params, ident_ok, rel, gamma, zeta, n, n_missing, _ = est.read_row(est.out_row())
        ok = ident_ok and ident.moved
        since = ident.time_since_switch(t_now)
        self._estimate = EstimateInfo(
            params, rel, ok, gamma, zeta, n, n_missing, ident.switch_tuple, fresh, since
        )
        if self._hold and not ok:
            feats = self._features[: len(params)]  # the value held since the last 1
        else:
            feats = [_finite32(v) for v in params.values()]
        # the features as plain floats (building a numpy array of them cost 0.45 us more)
        self._features = [*feats, _finite32(since), 1.0 if ok else 0.0]

    def _set_empty(self) -> None:
        """The estimate before any sample (an input-driven plant's first step)."""
        names = self.param_names
        self._estimate = EstimateInfo(
            dict.fromkeys(names, math.nan), dict.fromkeys(names, math.inf), False, math.nan,
            math.nan, 0, 0, (), (), 0.0,
        )  # fmt: skip
        self._features = [0.0] * (len(names) + 2)

    def _observation(self, obs: Any) -> Any:
        n_p = len(self.param_names)
        if isinstance(obs, dict):
            f = np.array(self._features, dtype=np.float32)
            return {
                **obs,
                "estimate": f[:n_p],
                "time_since_switch": f[n_p : n_p + 1],
                "identifiable": f[n_p + 1 :],
            }
        # one array from one list of floats: a third of the cost of filling an empty one
        values = obs.tolist() if isinstance(obs, np.ndarray) else list(obs)
        return np.array([*values, *self._features], dtype=np.float32)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        info = dict(info)
        info["estimate"] = self._estimate
        return info

    # ------------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and (unless frozen) the estimator; the first sample is fed."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._frozen_at_reset = not self.update_estimator
        if self._frozen_at_reset:
            return self._observation(obs), self._info(info)
        base = self.env.unwrapped
        kwargs = self._preset_kwargs(base) if self._preset else self._kwargs
        if kwargs != self._kwargs:
            self._kwargs = kwargs
            self.identifier = OnlineIdentifier(
                base.model_name, base.dt, dwell=self._dwell, **self._kwargs
            )
        self.identifier.reset()
        self._pending = None
        self._set_empty()
        if self.identifier.uses_input:
            self._pending = (float(info["t"]), float(info["y_measured"]))
        else:
            t = float(info["t"])
            self._feed(t, float(info["y_measured"]), 0.0, t)
        return self._observation(obs), self._info(info)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and feed the sample (or, with an input, the previous one)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._frozen_at_reset:
            return self._observation(obs), reward, terminated, truncated, self._info(info)
        t, y, u = float(info["t"]), float(info["y_measured"]), float(info["input"])
        if self.identifier.uses_input:
            t_prev, y_prev = self._pending
            self._feed(t_prev, y_prev, u, t)
            self._pending = (t, y)
        else:
            self._feed(t, y, 0.0, t)
        return self._observation(obs), reward, terminated, truncated, self._info(info)


# ----------------------------------------------------------------------- the reward

REL_FLOOR = 1e-6  # relative errors below this count as exact (the score saturates)


def identifiability(rel: dict[str, float]) -> float:
    """The identifiability score ``I = sum_p -log10(clip(rel_p, 1e-6, 1))`` [decades].

    0 while any parameter is unknown to within 100 %, 6 per parameter known to 1e-6.
    """
    score = 0.0
    for r in rel.values():
        r = 1.0 if not math.isfinite(r) else min(max(abs(r), REL_FLOOR), 1.0)
        score -= math.log10(r)
    return score


class ExcitationReward(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Reward the gain in identifiability per step, less an input-energy penalty.

    ``r_k = I_k - I_{k-1} - energy_weight * e_k``, with the identifiability score ``I``
    of :func:`identifiability` (decades of relative accuracy, summed over the
    parameters) and the normalised input energy of the step ``e_k = (u / u_max)^2 dt``
    [s] (for a discrete input, ``dt`` per step with a request). The return of an episode
    telescopes to ``I_final - I_0 - energy_weight * E``.

    Two variants of the relative accuracy:

    * ``"truth-free"``: the estimator's own relative standard errors (usable on a real
      plant);
    * ``"privileged"``: the relative error ``|theta_hat - theta| / |theta|`` against the
      true parameters (``env.unwrapped.estimands()``; for simulation only).

    The env's own reward is kept in ``info["task_reward"]``, the score in
    ``info["identifiability"]``.

    Args:
        env: An impulsive env; it is wrapped in :class:`EstimatorWrapper` unless it
            already is.
        variant: ``"truth-free"`` or ``"privileged"``.
        energy_weight: Weight of the input energy [decades per s of full-scale input],
            >= 0.
    """

    VARIANTS = ("truth-free", "privileged")

    def __init__(
        self, env: gym.Env, variant: str = "truth-free", energy_weight: float = 0.1
    ) -> None:
        if variant not in self.VARIANTS:
            raise ValueError(f"variant must be one of {self.VARIANTS}, actual value: {variant!r}")
        if not (0 <= energy_weight < math.inf):
            raise ValueError(
                f"energy_weight must be finite and >= 0, actual value: {energy_weight!r}"
            )
        gym.utils.RecordConstructorArgs.__init__(self, variant=variant, energy_weight=energy_weight)
        try:
            env.get_wrapper_attr("identifier")
        except AttributeError:
            env = EstimatorWrapper(env)
        gym.Wrapper.__init__(self, env)
        self.variant = variant
        self.energy_weight = float(energy_weight)
        self._score = 0.0

    def _score_of(self, info: dict[str, Any]) -> float:
        est = info["estimate"]
        if self.variant == "truth-free":
            return identifiability(est.rel_stderr)
        truth = self.env.unwrapped.estimands()
        rel = {}
        for name, value in est.params.items():
            true = truth[name]
            rel[name] = abs(value - true) / abs(true) if math.isfinite(value) else math.inf
        return identifiability(rel)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset; the score starts from the first sample's."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._score = self._score_of(info)
        info["identifiability"] = self._score
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step; reward the score's gain less the input energy."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        base = self.env.unwrapped
        score = self._score_of(info)
        u = info["input"]
        if isinstance(base.action_space, spaces.Discrete):
            energy = base.dt * float(u != 0)
        else:
            energy = (float(u) / base.u_max) ** 2 * base.dt
        gain = score - self._score
        self._score = score
        info["task_reward"] = float(reward)
        info["identifiability"] = score
        return obs, gain - self.energy_weight * energy, terminated, truncated, info
