"""Native vector envs: N copies of one impulsive plant advanced together with numpy.

``gymnasium.make_vec(id, num_envs, vectorization_mode="vector_entry_point")`` returns
one of these. Each copy is the plant of its single env, simulated just as exactly: the
flows are evaluated in closed form for all copies at once with numpy (the block and the
pendulum: each copy runs its single env's numba kernel of :mod:`._taylor`), and every
impact, switch or stick inside a sample period is applied at its own instant for the
copies it concerns, so the trajectory of copy ``i`` is the single env's for the same
seed (tested, across autoresets).

Conventions (those of Gymnasium 1.x vector envs):

* ``reset(seed=s)`` seeds copy ``i`` with ``s + i`` (as ``SyncVectorEnv``), a list seeds
  each copy; ``options["reset_mask"]`` resets only the masked copies; every other option
  goes to each copy's reset (see the single env's *Starting State*).
* Autoreset ``NEXT_STEP``: the step after a copy terminates or is truncated resets it and
  returns its first sample, with reward 0 and both flags False; its action is ignored.
* The time limit (``max_episode_steps``, from the registration) truncates each copy.
* ``info`` holds arrays of shape ``(num_envs,)``: ``t`` [s], ``y_true``,
  ``y_measured``, ``input`` (the physical input held over the step, 0 after a reset)
  and ``n_switches`` (impulsive events in the step); ``switch_times`` is an object array
  of tuples [s], ``None`` where ``n_switches`` is 0.

The per-copy bookkeeping of a reset (parameter draws, initial state, the noise
generator) is the single env's own code, run on a single env kept for each copy.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._taylor import advance_block, advance_pendulum
from .base import NOISE_BLOCK, ImpulsiveEnv
from .bouncing_ball import MAX_IMPACTS_PER_STEP, BouncingBallEnv
from .friction_pendulum import FrictionPendulumEnv
from .rocking_block import RockingBlockEnv
from .thermostat import MAX_SWITCHES_PER_STEP, REQUEST_OFF, REQUEST_ON, ThermostatEnv


class ImpulsiveVectorEnv(VectorEnv):
    """Base of the native vector envs (see the module docstring for the conventions).

    Subclasses set :attr:`env_class` and :attr:`state_attrs` and implement
    :meth:`_advance` (all copies over one sample period) and :meth:`_true_output`.

    Args:
        num_envs: Number of copies (an int >= 1).
        max_episode_steps: Steps after which a copy is truncated; None: never.
        render_mode: None or ``"rgb_array"``: :meth:`render` then returns a tuple of each
            copy's frame, drawn by its single env.
        **kwargs: The single env's arguments (parameters, ``dt``, ``noise``,
            ``noise_std``, ``randomize``, ...), the same for every copy; only the
            ``"analytic"`` backend is vectorised.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    env_class: ClassVar[type[ImpulsiveEnv]]
    state_attrs: ClassVar[tuple[str, ...]]  # the single env's per-copy state, as arrays

    def __init__(
        self,
        num_envs: int = 1,
        *,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        name = type(self).__name__
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, actual value: {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int | np.integer)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or an integer >= 1, "
                f"actual value: {max_episode_steps!r}"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"{name} renders with render_mode None or 'rgb_array' (a tuple of the copies' "
                f"frames; for a window, render a single env), actual value: {render_mode!r}"
            )
        if kwargs.get("backend", "analytic") != "analytic":
            raise ValueError(
                f"{name} vectorises the 'analytic' backend only, "
                f"actual value: {kwargs['backend']!r}"
            )
        self.num_envs = int(num_envs)
        self.envs = [
            self.env_class(render_mode=render_mode, **kwargs) for _ in range(self.num_envs)
        ]
        env = self.envs[0]
        self.dt = env.dt
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = render_mode
        self.single_observation_space = env.observation_space
        self.single_action_space = env.action_space
        self.observation_space = batch_space(env.observation_space, self.num_envs)
        self.action_space = batch_space(env.action_space, self.num_envs)
        n = self.num_envs
        self.params = {f: np.zeros(n) for f in env.params_class.field_names()}
        for attr in self.state_attrs:
            setattr(self, attr, np.zeros(n))
        self.k = np.zeros(n, dtype=np.int64)  # samples since each copy's reset
        self.t = np.zeros(n)
        self.u_last = np.zeros(n)
        self.y_true = np.zeros(n)
        self.y_measured = np.zeros(n)
        self.noise_std = env.noise_std
        self._noise = np.zeros((n, NOISE_BLOCK))
        self._noise_pos = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)
        self._autoreset = np.zeros(n, dtype=bool)
        self._switch_times: dict[int, list[float]] = {}  # copy -> its events in this step

    # ------------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every copy (or those of ``options["reset_mask"]``); return their samples."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, list | tuple) and len(seed) == n:
            seeds = list(seed)
        else:
            raise ValueError(
                f"seed must be None, an int or a list of {n} seeds, actual value: {seed!r}"
            )
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            which = range(n)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({n},), "
                    f"actual value: {mask!r}"
                )
            which = np.flatnonzero(mask).tolist()
        for i in which:
            self._reset_one(i, seeds[i], options)
        self._autoreset[list(which)] = False
        return self._obs(), self._info(np.zeros(n, dtype=np.int64))

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every copy one sample period (autoresetting those that ended)."""
        u = self._check_actions(actions)
        resetting = self._autoreset
        active = ~resetting if resetting.any() else None
        k1 = self.k + 1
        t1 = k1 * self.dt
        self._switch_times = {}
        reward, terminated = self._advance(u, self.t, t1, active)
        if active is None:
            self.k, self.t, self.u_last = k1, t1, u
        else:
            self.k = np.where(active, k1, self.k)
            self.t = np.where(active, t1, self.t)
            self.u_last = np.where(active, u, self.u_last)
        self.y_true = self._true_output()
        self.y_measured = self.y_true + self._draw_noise() if self.noise_std > 0 else self.y_true
        n_switches = self._n_switches()
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self.k >= self.max_episode_steps
        terminated = np.asarray(terminated, dtype=bool)
        reward = np.asarray(reward, dtype=np.float64)
        if active is not None:
            reward, terminated, truncated = reward.copy(), terminated.copy(), truncated.copy()
            for i in np.flatnonzero(resetting).tolist():
                self._reset_one(i, None, {})
            reward[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
        self._autoreset = terminated | truncated
        return self._obs(), reward, terminated, truncated, self._info(n_switches)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each copy's frame (``render_mode="rgb_array"``), as its single env draws it.

        The copy's state, time and last input are written into the single env kept for
        its resets (which reset overwrites), so the frame is the single env's for the
        same trajectory.
        """
        if self.render_mode is None:
            gym.logger.warn(
                "render() without a render_mode; make the vector env with render_mode='rgb_array'"
            )
            return None
        forced = not isinstance(self.single_action_space, spaces.Discrete)
        frames = []
        for i, env in enumerate(self.envs):
            for attr in self.state_attrs:
                kind = type(getattr(env, attr))
                setattr(env, attr, kind(getattr(self, attr)[i]))
            env.t = float(self.t[i])
            if forced:
                env.last_action = float(self.u_last[i])
            frames.append(env.render())
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        """Close the single envs kept for the resets."""
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ per copy

    def _reset_one(self, i: int, seed: int | None, options: dict[str, Any]) -> None:
        """Reset copy ``i`` by its single env and load its state into the arrays."""
        env = self.envs[i]
        env.reset(seed=seed, options=dict(options))
        for f, arr in self.params.items():
            arr[i] = getattr(env.params, f)
        for attr in self.state_attrs:
            getattr(self, attr)[i] = getattr(env, attr)
        self._load(i, env)
        self.k[i] = 0
        self.t[i] = 0.0
        self.u_last[i] = 0.0
        self.y_true[i] = env._y_true
        self.y_measured[i] = env._y_measured
        if env._noise is not None:  # continue the copy's noise where its reset left it
            self._noise[i] = env._noise.values
            self._noise_pos[i] = env._noise.pos

    def _load(self, i: int, env: ImpulsiveEnv) -> None:
        """Load what else copy ``i`` needs after its reset (subclasses)."""

    def _draw_noise(self) -> np.ndarray:
        """One noise sample per copy from its :class:`~.base.NoiseStream`'s blocks."""
        pos = self._noise_pos
        full = pos == NOISE_BLOCK
        if full.any():
            for i in np.flatnonzero(full).tolist():
                self._noise[i] = self.envs[i]._noise.draw()
            pos = np.where(full, 0, pos)
        noise = self._noise[self._rows, pos]
        self._noise_pos = pos + 1
        return noise

    def _switch(self, i: int, t: float) -> None:
        """Note an impulsive event of copy ``i`` at ``t`` [s]."""
        self._switch_times.setdefault(i, []).append(float(t))

    def _n_switches(self) -> np.ndarray:
        """The number of impulsive events of each copy in this step so far."""
        count = np.zeros(self.num_envs, dtype=np.int64)
        for i, times in self._switch_times.items():
            count[i] = len(times)
        return count

    # ------------------------------------------------------------------ helpers

    def _check_actions(self, actions: Any) -> np.ndarray:
        """Validate a batch of actions; the physical inputs, shape ``(num_envs,)``."""
        n = self.num_envs
        space = self.single_action_space
        if isinstance(space, spaces.Discrete):
            arr = np.asarray(actions)
            if arr.shape not in ((n,), (n, 1)) or not (
                np.issubdtype(arr.dtype, np.integer)
                or (np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr)))
            ):
                raise ValueError(
                    f"actions must be {n} integers in [0, {space.n - 1}], "
                    f"actual value: {actions!r} (shape {arr.shape})"
                )
            arr = arr.reshape(n)
            bad = (arr < 0) | (arr >= space.n)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(
                    f"actions must be integers in [0, {space.n - 1}], actual value at env "
                    f"{i}: {int(arr[i])!r}"
                )
            return arr.astype(np.int64)
        try:
            arr = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be a real array, actual value: {actions!r}") from None
        if arr.shape not in ((n,), (n, 1)):
            raise ValueError(
                f"actions must have shape ({n}, 1) or ({n},), actual value: {actions!r} "
                f"(shape {arr.shape})"
            )
        arr = arr.reshape(n)
        finite = np.isfinite(arr)
        if not finite.all():
            i = int(np.argmin(finite))
            raise ValueError(f"actions must be finite, actual value at env {i}: {float(arr[i])!r}")
        # out-of-bounds actions saturate, as in the single env
        return self._u_max * np.clip(arr, float(space.low[0]), float(space.high[0]))

    @property
    def _u_max(self) -> float:
        return self.envs[0].u_max

    def _obs(self) -> np.ndarray:
        """The batch of observations: ``[y_measured, u_last, t]`` (forced plants)."""
        return np.stack([self.y_measured, self.u_last, self.t], axis=1).astype(np.float32)

    def _info(self, n_switches: np.ndarray) -> dict[str, Any]:
        times = np.empty(self.num_envs, dtype=object)
        for i, values in self._switch_times.items():
            times[i] = tuple(values)
        return {  # copies: the state arrays change in place at the next step
            "t": self.t.copy(),
            "y_true": self.y_true.copy(),
            "y_measured": self.y_measured.copy(),
            "input": self.u_last.copy(),
            "n_switches": n_switches,
            "switch_times": times,
        }

    # ------------------------------------------------------------------ to implement

    def _advance(
        self, u: np.ndarray, t0: np.ndarray, t1: np.ndarray, active: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the copies of ``active`` (all if None) over ``[t0, t1]`` with input ``u``.

        Returns the reward and the termination flag of every copy (those of inactive
        copies are discarded); impulsive events go to :meth:`_switch`.
        """
        raise NotImplementedError

    def _true_output(self) -> np.ndarray:
        """The noise-free output of every copy."""
        raise NotImplementedError


# ----------------------------------------------------------------------- the plants


class ThermostatVectorEnv(ImpulsiveVectorEnv):
    """``num_envs`` thermostats (:class:`~.thermostat.ThermostatEnv`) advanced together.

    Each copy's segments are the closed-form exponentials of the single env and its
    switch instants the closed-form threshold crossings; a copy that switches draws its
    next threshold from its own ``np_random``, as the single env does. Actions: an int
    array of shape ``(num_envs,)`` (the single env's requests 0, 1, 2). Arguments: see
    :class:`ImpulsiveVectorEnv` and the single env.
    """

    env_class = ThermostatEnv
    state_attrs = ("y", "q", "threshold", "seg_t", "seg_y")

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        env = self.envs[0]
        self.y_ref, self.switch_cost = env.y_ref, env.switch_cost

    def _obs(self) -> np.ndarray:
        return np.stack([self.y_measured, self.t], axis=1).astype(np.float32)

    def _true_output(self) -> np.ndarray:
        return self.y

    def _flip(self, i: int, t: float, y: float) -> None:
        """Switch copy ``i`` at ``t`` [s] with temperature ``y`` [K]; draw its threshold."""
        env = self.envs[i]
        env.q = 1 - int(self.q[i])
        self.q[i] = env.q
        self.seg_t[i], self.seg_y[i], self.y[i] = t, y, y
        env._draw_threshold()
        self.threshold[i] = env.threshold
        self._switch(i, t)

    def _advance(self, u, t0, t1, active):
        p = self.params
        a = p["a"]
        y_on = p["b"] / a
        y = self.y
        req = ((u == REQUEST_ON) & (self.q == 0) & (p["min1"] <= y) & (y <= p["min2"])) | (
            (u == REQUEST_OFF) & (self.q == 1) & (p["max1"] <= y) & (y <= p["max2"])
        )
        if active is not None:
            req &= active
        for i in np.flatnonzero(req).tolist():
            self._flip(i, float(t0[i]), float(y[i]))
        for _ in range(MAX_SWITCHES_PER_STEP):
            y_eq = np.where(self.q == 1, y_on, 0.0)
            gap_now, gap_thr = self.seg_y - y_eq, self.threshold - y_eq
            with np.errstate(divide="ignore", invalid="ignore"):
                t_switch = self.seg_t + np.log(gap_now / gap_thr) / a
            past = (gap_now * gap_thr <= 0.0) | (np.abs(gap_thr) >= np.abs(gap_now))
            t_switch = np.where(past, np.where(gap_thr != 0.0, self.seg_t, np.inf), t_switch)
            hit = t_switch < t1
            if active is not None:
                hit &= active
            if not hit.any():
                break
            for i in np.flatnonzero(hit).tolist():
                self._flip(i, float(t_switch[i]), float(self.threshold[i]))
        else:  # pragma: no cover - the band gap bounds the dwell time from below
            raise RuntimeError(f"more than {MAX_SWITCHES_PER_STEP} switches in one step")
        y_new = y_eq + (self.seg_y - y_eq) * np.exp(-a * (t1 - self.seg_t))
        self.y = y_new if active is None else np.where(active, y_new, self.y)
        n_sw = self._n_switches()
        reward = -self.dt * (self.y - self.y_ref) ** 2 - self.switch_cost * n_sw
        return reward, np.zeros(self.num_envs, dtype=bool)


def time_to_floor(y: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """:func:`~.bouncing_ball.time_to_floor` for arrays: ``inf`` where it returns None."""
    inf = np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        # in flight (y > 0, a != 0); a negative discriminant gives NaN roots, hence inf
        q = -0.5 * (v + np.copysign(np.sqrt(v * v - 2.0 * a * y), v))
        r1 = q / (0.5 * a)
        r2 = y / q
        tau = np.minimum(np.where(r1 >= 0.0, r1, inf), np.where(r2 >= 0.0, r2, inf))
        special = (y <= 0.0) | (a == 0.0)
        if special.any():
            on_floor = np.where(v < 0.0, 0.0, np.where((v > 0.0) & (a < 0.0), -2.0 * v / a, inf))
            no_accel = np.where(v < 0.0, -y / v, inf)
            tau = np.where(y <= 0.0, on_floor, np.where(a == 0.0, no_accel, tau))
    return tau


class BouncingBallVectorEnv(ImpulsiveVectorEnv):
    """``num_envs`` bouncing balls (:class:`~.bouncing_ball.BouncingBallEnv`) together.

    The flights are the closed-form parabolas of the single env and the impacts its
    closed-form roots; a copy with an impact in the period is carried to it, reflected
    and flown on, while the others are done, until every copy has reached the end of
    the period. Actions: shape ``(num_envs, 1)`` (or ``(num_envs,)``) in ``[-1, 1]``.
    Arguments: see :class:`ImpulsiveVectorEnv` and the single env.
    """

    env_class = BouncingBallEnv
    state_attrs = ("y", "v", "resting")

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        self.h_target = self.envs[0].h_target

    def _true_output(self) -> np.ndarray:
        return self.y

    def _advance(self, u, t0, t1, active):
        p = self.params
        g = p["g"]
        a = -g + u / p["m"]  # constant acceleration in flight over this period [m/s^2]
        resting = self.resting != 0.0
        held = resting & (a <= 0.0)  # the floor holds the ball
        move = ~held if active is None else active & ~held
        tau = time_to_floor(self.y, self.v, a)
        impact = move & (t0 + tau < t1)
        # the copies without impact fly to the end of the period (the usual case)
        h = t1 - t0
        fly = move & ~impact
        self.y = np.where(fly, np.maximum(self.y + h * (self.v + 0.5 * a * h), 0.0), self.y)
        self.v = np.where(fly, self.v + a * h, self.v)
        self.resting = np.where(move, 0.0, self.resting)  # those at rest lift off
        if impact.any():  # the others, on their own (few) rows, impact by impact
            self._impacts(np.flatnonzero(impact), a, t0, t1, tau)
        y, v = self.y, self.v
        apex = y + v * v / (2.0 * g)
        h_t = self.h_target
        cost = ((apex - h_t) / h_t) ** 2 + 0.01 * (u / (p["m"] * g)) ** 2
        return -self.dt * cost, np.zeros(self.num_envs, dtype=bool)

    def _impacts(self, idx: np.ndarray, a_all, t0, t1, tau) -> None:
        """Carry the copies ``idx`` through their impacts to the end of the period."""
        p = self.params
        e, rest_speed, a = p["e"][idx], p["rest_speed"][idx], a_all[idx]
        y, v, t, t1 = self.y[idx], self.v[idx], t0[idx], t1[idx]
        resting = np.zeros(len(idx), dtype=bool)
        tau = tau[idx]
        for _ in range(MAX_IMPACTS_PER_STEP):
            v_before = v + a * tau
            t = t + tau
            rebound = -e * v_before
            rests = (rebound < rest_speed) & (a <= 0.0)
            y = np.zeros_like(y)
            v = np.where(rests, 0.0, rebound)
            resting = rests
            for i, ti in zip(idx.tolist(), t.tolist(), strict=True):
                self._switch(i, ti)
            # the next flight: to the end of the period or to the next impact
            tau = time_to_floor(y, v, a)
            end = resting | ~(t + tau < t1)
            h = t1 - t
            fly = end & ~resting
            y = np.where(fly, np.maximum(y + h * (v + 0.5 * a * h), 0.0), y)
            v = np.where(fly, v + a * h, v)
            if end.all():
                break
            keep = ~end
            self.y[idx[end]], self.v[idx[end]] = y[end], v[end]
            self.resting[idx[end]] = resting[end]
            idx, e, rest_speed, a = idx[keep], e[keep], rest_speed[keep], a[keep]
            y, v, t, t1, tau = y[keep], v[keep], t[keep], t1[keep], tau[keep]
            resting = resting[keep]
        else:  # pragma: no cover - unreachable with rest_speed > 0
            raise RuntimeError(f"more than {MAX_IMPACTS_PER_STEP} impacts in one step")
        self.y[idx], self.v[idx], self.resting[idx] = y, v, resting


class RockingBlockVectorEnv(ImpulsiveVectorEnv):
    """``num_envs`` rocking blocks (:class:`~.rocking_block.RockingBlockEnv`) together.

    Every copy runs the single env's kernel of a sample period
    (:func:`~._taylor.block_period`, by :func:`~._taylor.advance_block`): the Taylor
    series of its rocking, impacts, rests, uplifts and tip-overs at their own instants; a
    copy that tips over terminates (and is reset at the next step).
    Actions: shape ``(num_envs, 1)`` (or ``(num_envs,)``) in ``[-1, 1]``. Arguments: see
    :class:`ImpulsiveVectorEnv` and the single env.
    """

    env_class = RockingBlockEnv
    state_attrs = ("theta", "theta_dot", "tipped")

    def _true_output(self) -> np.ndarray:
        return self.theta

    def _advance(self, u, t0, t1, active):
        p = self.params
        alpha = p["alpha"]
        theta, theta_dot, tipped, events = advance_block(
            self.theta,
            self.theta_dot,
            self.tipped != 0.0,
            alpha,
            p["p"],
            p["r"],
            p["g"],
            p["rest_speed"],
            u,
            t0,
            t1,
            active,
        )
        self.theta, self.theta_dot, self.tipped = theta, theta_dot, tipped.astype(np.float64)
        for i, event in events:
            if event.impulsive:
                self._switch(i, event.t)
        reward = np.where(tipped, 0.0, 1.0 - (theta / alpha) ** 2)
        return reward, tipped


class FrictionPendulumVectorEnv(ImpulsiveVectorEnv):
    """``num_envs`` friction pendulums (:class:`~.friction_pendulum.FrictionPendulumEnv`).

    Every copy runs the single env's kernel of a sample period
    (:func:`~._taylor.pendulum_period`, by :func:`~._taylor.advance_pendulum`): the
    Taylor series of its swings, each stick, breakaway and reversal applied at its own
    instant by the stick-slip rule. Actions: shape
    ``(num_envs, 1)`` (or ``(num_envs,)``) in ``[-1, 1]``. Arguments: see
    :class:`ImpulsiveVectorEnv` and the single env.
    """

    env_class = FrictionPendulumEnv
    state_attrs = ("y", "y_dot", "mode", "friction")

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        super().__init__(num_envs, **kwargs)
        self.y_ref = self.envs[0].y_ref

    def _true_output(self) -> np.ndarray:
        return self.y

    def _advance(self, u, t0, t1, active):
        p = self.params
        y, y_dot, mode, friction, events = advance_pendulum(
            self.y,
            self.y_dot,
            self.mode.astype(np.int64),
            self.friction,
            p["a0"],
            p["c1"],
            p["c2"],
            u,
            t0,
            t1,
            active,
        )
        self.y, self.y_dot, self.mode, self.friction = y, y_dot, mode.astype(np.float64), friction
        for i, event in events:
            self._switch(i, event.t)
        reward = -((y - self.y_ref) ** 2 + 0.1 * u * u) * self.dt
        return reward, np.zeros(self.num_envs, dtype=bool)


VECTOR_ENVS: dict[str, type[ImpulsiveVectorEnv]] = {
    "impulsive/Thermostat-v0": ThermostatVectorEnv,
    "impulsive/BouncingBall-v0": BouncingBallVectorEnv,
    "impulsive/RockingBlock-v0": RockingBlockVectorEnv,
    "impulsive/FrictionPendulum-v0": FrictionPendulumVectorEnv,
}
"""The native vector env of each registered id."""

__all__ = [
    "VECTOR_ENVS",
    "BouncingBallVectorEnv",
    "FrictionPendulumVectorEnv",
    "ImpulsiveVectorEnv",
    "RockingBlockVectorEnv",
    "ThermostatVectorEnv",
    "time_to_floor",
]
