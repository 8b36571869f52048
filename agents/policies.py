"""Open-loop excitation policies with one small protocol.

Protocol:
    A policy is called as ``policy(obs, t) -> action`` with the observation and the time
    [s]; ``predict`` has the stable-baselines3 signature so that hand-made and learned
    policies drop into the same evaluation loop, and reads the time from
    ``observation[..., time_index]`` (the impulsive envs put it last, ``time_index=-1``;
    :func:`make_policy` takes the index from a wrapper that exposes ``time_index``).
    :meth:`Policy.signal` is the input in physical units; the action is ``signal / u_max``
    (the envs apply ``u = u_max * a``), clipped to the action space.

Energy matching:
    ``make_policy(name, env, input_rms=..., horizon=...)`` scales every excitation so that
    the input the env delivers has the requested RMS over the horizon, on the env's own
    sample grid: ``u_k`` held on ``[t_k, t_{k+1})``, ``t_k = k dt``, ``k = 0 .. n-1``,
    ``n = round(horizon / dt)``, ``RMS = sqrt(mean(u_k^2))``. The unscaled signal is
    computed on that grid and then scaled, so the match is exact (to rounding; the float32
    action adds a relative error of about 1e-8). A request whose scaled peak would exceed
    ``u_max`` (the actuator would clip and the RMS would be lower) is refused with the
    largest feasible RMS. The defaults are :data:`DEFAULT_INPUT_RMS`; ``"sine"`` without
    ``input_rms`` keeps the seed's amplitude (:data:`SINE_SPECS`).

Sampled policies:
    ``"chirp"``, ``"prbs"`` and ``"random"`` are sequences precomputed on the grid and
    indexed by ``k = floor(t / dt + 1e-9)``, so a loop that calls ``policy(obs, info["t"])``
    delivers exactly the grid sequence. Their frequency content is set per env by
    :data:`BANDS`. Past the horizon they go on: the chirp at its final frequency, the PRBS
    with the period of its shift register, the random levels with further draws from the
    same generator.

Discrete inputs:
    On the ``Discrete(3)`` thermostat every policy sends the sign of its signal: 1 (request
    the heater on) when positive, 2 (request it off) when negative, 0 (no request) when
    zero. ``input_rms`` does not apply there.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from impulsive_gym.envs.base import real_value


class SineSpec(NamedTuple):
    """The product-of-sines input ``amplitude * sin(w1 t) * cos(w2 t)``.

    Attributes:
        amplitude: Amplitude, in the input's units.
        w1: First angular frequency [rad/s].
        w2: Second angular frequency [rad/s].
    """

    amplitude: float
    w1: float
    w2: float


# The seed's pendulum input (Sec. 5.2) is 0.12 sin(0.2 t) cos(0.1 t) [rad/s^2]. The other
# plants get analogues of the same shape, sized to excite them: for the ball a force of
# about its weight [N], for the block a ground acceleration above its uplift threshold
# g tan(alpha) = 2.5 m/s^2 [m/s^2], for the thermostat the sign of the product decides
# between requesting the heater on (> 0) and off (< 0).
SINE_SPECS: dict[str, SineSpec] = {
    "impulsive/FrictionPendulum-v0": SineSpec(0.12, 0.2, 0.1),
    "impulsive/BouncingBall-v0": SineSpec(10.0, 3.0, 1.0),
    "impulsive/RockingBlock-v0": SineSpec(3.0, 6.0, 1.0),
    "impulsive/Thermostat-v0": SineSpec(1.0, 1.0, 0.5),
}

# Default RMS of the delivered input over the horizon, in the input's units. The pendulum's
# is that of the seed's sine 0.12 sin(0.2 t) cos(0.1 t) [rad/s^2] (about 0.06 over its
# 60 s episode); the ball's a force of half its weight [N]; the block's a ground
# acceleration [m/s^2] whose peaks (about 1.4x to 2x the RMS) cross its uplift threshold
# 2.5 m/s^2 while staying inside u_max = 5 m/s^2.
DEFAULT_INPUT_RMS: dict[str, float] = {
    "impulsive/FrictionPendulum-v0": 0.06,
    "impulsive/BouncingBall-v0": 5.0,
    "impulsive/RockingBlock-v0": 2.0,
}

# Excitation bands (w_lo, w_hi) [rad/s], each spanning the plant's own time scales:
# the pendulum's natural frequency is sqrt(0.2) = 0.45 rad/s (period 14 s), the band
# brackets it; the ball's bounces last a few tenths of a second to a second; the block's
# frequency parameter is p = 2 rad/s and its rocking speeds up as its amplitude decays;
# the thermostat's heating cycles last about 2 s (3 rad/s). The chirp sweeps the band, the
# PRBS and the random levels hold each value for pi / w_hi, which puts w_hi at half the
# first null of their spectrum (3.9 dB below its low-frequency level).
BANDS: dict[str, tuple[float, float]] = {
    "impulsive/FrictionPendulum-v0": (0.1, 1.0),
    "impulsive/BouncingBall-v0": (1.0, 6.0),
    "impulsive/RockingBlock-v0": (2.0, 12.0),
    "impulsive/Thermostat-v0": (1.0, 6.0),
}

DEFAULT_HORIZON = 60.0  # [s], when the env's spec gives no episode length

# Feedback taps of maximal-length Fibonacci LFSRs (Xilinx XAPP052), by degree; each was
# checked to give the period 2^m - 1. The smallest degree whose period covers the
# horizon's bits is used, but at least _MIN_DEGREE so that seeds pick among 1023 phases.
_LFSR_TAPS: dict[int, tuple[int, ...]] = {
    10: (10, 7),
    11: (11, 9),
    12: (12, 6, 4, 1),
    13: (13, 4, 3, 1),
    14: (14, 5, 3, 1),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
    19: (19, 6, 2, 1),
    20: (20, 17),
}
_MIN_DEGREE = min(_LFSR_TAPS)
_RANDOM_BLOCK = 1024  # levels drawn per call of the generator


class Policy:
    """Base of the open-loop policies.

    Args:
        action_space: The env's action space (a ``Box`` of shape ``(1,)`` or a
            ``Discrete``).
        u_max: Physical input [input units] that the action 1 stands for (the impulsive
            envs' ``u_max``): :meth:`signal` is in physical units, the action is
            ``signal / u_max``, clipped to the space.
        time_index: Where :meth:`predict` finds the time [s] in the observation; None
            where the observation holds no time at a fixed index (e.g. a ``Dict``), and
            :meth:`predict` refuses (call the policy with the time instead).
    """

    def __init__(
        self, action_space: spaces.Space, u_max: float = 1.0, *, time_index: int | None = -1
    ) -> None:
        if not isinstance(action_space, spaces.Box | spaces.Discrete):
            raise ValueError(
                f"policies need a Box or Discrete action space, actual value: {action_space!r}"
            )
        if not (0 < u_max < math.inf):
            raise ValueError(f"u_max must be finite and > 0, actual value: {u_max!r}")
        if time_index is not None and (
            isinstance(time_index, bool) or not isinstance(time_index, int | np.integer)
        ):
            raise ValueError(f"time_index must be an integer or None, actual value: {time_index!r}")
        self.action_space = action_space
        self.u_max = float(u_max)
        self.time_index = None if time_index is None else int(time_index)

    def __call__(self, obs: Any, t: float) -> Any:
        """The action at time ``t`` [s]."""
        return self._action(self.signal(t))

    def signal(self, t: float) -> float:
        """The scalar input the policy asks for at time ``t`` [s]."""
        raise NotImplementedError

    def _action(self, value: float) -> Any:
        if isinstance(self.action_space, spaces.Discrete):
            return self._discrete(value)
        low, high = self.action_space.low, self.action_space.high
        return np.clip(np.full(self.action_space.shape, value / self.u_max), low, high).astype(
            self.action_space.dtype
        )

    def _discrete(self, value: float) -> int:
        """Thermostat request from the sign: 1 (heater on), 2 (off), 0 (no request)."""
        return 1 if value > 0 else 2 if value < 0 else 0

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]:
        """stable-baselines3-style prediction; the time is ``observation[..., time_index]``."""
        i = self.time_index
        if i is None:
            raise ValueError(
                "predict needs the time at a fixed index of the observation, but this "
                "policy's time_index is None (e.g. a Dict observation); call "
                "policy(obs, t) with the time instead, actual value: time_index=None"
            )
        obs = np.asarray(observation)
        if obs.ndim == 1:
            return self(obs, self._obs_time(obs[i])), state
        return np.stack([self(o, self._obs_time(o[i])) for o in obs]), state

    def _obs_time(self, value: Any) -> float:
        """The time [s] that an observation's entry stands for."""
        return float(value)


class ZeroPolicy(Policy):
    """No input: zero force/acceleration/torque, or no request to the thermostat."""

    def signal(self, t: float) -> float:
        """Always 0."""
        return 0.0


class SinePolicy(Policy):
    """The seed's product-of-sines input ``A sin(w1 t) cos(w2 t)`` (see ``SINE_SPECS``).

    It is evaluated at the time it is called with (on the sample grid it is the grid
    sequence); :func:`make_policy` rescales ``A`` to a requested RMS. On a ``Discrete(3)``
    thermostat the sign of the product picks the request: 1 (heater on) when positive, 2
    (heater off) when negative, 0 (no request) when zero.

    Args:
        action_space: The env's action space.
        spec: Amplitude [input units] and frequencies [rad/s].
        u_max: See :class:`Policy`.
        time_index: See :class:`Policy`.
    """

    def __init__(
        self,
        action_space: spaces.Space,
        spec: SineSpec,
        u_max: float = 1.0,
        *,
        time_index: int | None = -1,
    ) -> None:
        super().__init__(action_space, u_max, time_index=time_index)
        if not all(math.isfinite(x) for x in spec):
            raise ValueError(f"sine parameters must be finite, actual value: {spec!r}")
        self.spec = SineSpec(*(float(x) for x in spec))

    def signal(self, t: float) -> float:
        """``A sin(w1 t) cos(w2 t)``."""
        a, w1, w2 = self.spec
        return a * math.sin(w1 * t) * math.cos(w2 * t)


def _check_band(band: Any, dt: float) -> tuple[float, float]:
    """``(w_lo, w_hi)`` [rad/s] with ``0 <= w_lo < w_hi <= pi / dt``, else ``ValueError``."""
    try:
        w_lo, w_hi = (float(w) for w in band)
    except (TypeError, ValueError):
        raise ValueError(
            f"band must be a pair (w_lo, w_hi) [rad/s], actual value: {band!r}"
        ) from None
    if not (0 <= w_lo < w_hi <= math.pi / dt):
        raise ValueError(
            f"band must satisfy 0 <= w_lo < w_hi <= pi/dt = {math.pi / dt:g} rad/s, "
            f"actual value: {band!r}"
        )
    return w_lo, w_hi


def _scale_to_rms(unscaled: np.ndarray, input_rms: float, u_max: float | None, name: str) -> float:
    """The factor that gives ``unscaled`` (a grid sequence) the RMS ``input_rms``.

    Args:
        unscaled: The signal on the grid over the horizon.
        input_rms: Requested RMS [input units].
        u_max: Input bound; the scaled peak must not exceed it (None: no bound).
        name: The policy's name, for the messages.

    Returns:
        The scale factor.
    """
    rms0 = float(np.sqrt(np.mean(np.square(unscaled))))
    if not rms0 > 0:
        raise ValueError(f"the {name} signal is zero on the sample grid, it cannot be scaled")
    peak0 = float(np.max(np.abs(unscaled)))
    if u_max is not None and input_rms * peak0 / rms0 > u_max:
        raise ValueError(
            f"input_rms is infeasible for the {name} policy: its peak would be "
            f"{input_rms * peak0 / rms0:g} > u_max = {u_max:g}, so the actuator would clip; "
            f"the largest feasible input_rms is {u_max * rms0 / peak0:.6g}, "
            f"actual value: {input_rms!r}"
        )
    return input_rms / rms0


class SampledPolicy(Policy):
    """Base of the policies that play a sequence computed on the sample grid.

    Subclasses implement :meth:`_unscaled`, the signal at grid indices ``k`` (any
    ``k >= 0``). The sequence over the horizon, ``k = 0 .. n-1`` with
    ``n = round(horizon / dt)``, is computed once and scaled so that its RMS is
    ``input_rms`` exactly; :meth:`signal` plays it (and continues it past the horizon).

    Args:
        action_space: The env's action space.
        dt: The env's sample period [s].
        horizon: Length [s] over which the RMS is matched.
        input_rms: RMS [input units] of the input over the horizon. On a ``Discrete``
            space only the sign is used and the bound ``u_max`` is not checked.
        u_max: See :class:`Policy`; a scaled peak above it raises ``ValueError``.
        time_index: See :class:`Policy`.
    """

    name = "sampled"

    def __init__(
        self,
        action_space: spaces.Space,
        dt: float,
        horizon: float,
        input_rms: float = 1.0,
        u_max: float = 1.0,
        *,
        time_index: int | None = -1,
    ) -> None:
        super().__init__(action_space, u_max, time_index=time_index)
        self.dt = real_value("dt", dt, low=0.0, low_open=True, unit="s")
        self.horizon = real_value("horizon", horizon, low=0.0, low_open=True, unit="s")
        self.input_rms = real_value("input_rms", input_rms, low=0.0, low_open=True)
        self.n = round(self.horizon / self.dt)
        if self.n < 1:
            raise ValueError(
                f"horizon must hold at least one sample period dt = {self.dt:g} s, "
                f"actual value: {horizon!r}"
            )

    def _finish(self) -> None:
        """Compute and scale the horizon's sequence (subclasses call it when set up)."""
        unscaled = self._unscaled(np.arange(self.n))
        bound = None if isinstance(self.action_space, spaces.Discrete) else self.u_max
        self.scale = _scale_to_rms(unscaled, self.input_rms, bound, self.name)
        self._values = self.scale * unscaled

    def _unscaled(self, k: np.ndarray) -> np.ndarray:
        """The unscaled signal at the grid indices ``k``."""
        raise NotImplementedError

    def index(self, t: float) -> int:
        """The grid index ``k = floor(t / dt + 1e-9)`` of time ``t`` [s] (``t >= 0``).

        A NumPy float of lower precision (the float32 time of an observation) is allowed
        4 of its own ulps more, so that ``obs[-1]`` lands on its sample.
        """
        if not (isinstance(t, int | float | np.integer | np.floating) and 0 <= t < math.inf):
            raise ValueError(f"t must be a finite time >= 0 [s], actual value: {t!r}")
        x = float(t) / self.dt
        slack = 1e-9
        if isinstance(t, np.floating) and np.finfo(t.dtype).eps > np.finfo(np.float64).eps:
            slack += 4 * float(np.finfo(t.dtype).eps) * x
        return math.floor(x + slack)

    def _obs_time(self, value: Any) -> float:
        """The sample time ``k dt`` [s] of an observation's (float32) time entry."""
        return self.index(value) * self.dt

    def sequence(self, n: int | None = None) -> np.ndarray:
        """The input [input units] at ``t_k = k dt``, ``k = 0 .. n-1`` (default: the horizon)."""
        n = self.n if n is None else n
        if n <= self.n:
            return self._values[:n].copy()
        return np.concatenate([self._values, self.scale * self._unscaled(np.arange(self.n, n))])

    def signal(self, t: float) -> float:
        """The grid sequence's value at ``k = floor(t / dt + 1e-9)``."""
        k = self.index(t)
        if k < self.n:
            return float(self._values[k])
        return float(self.scale * self._unscaled(np.array([k]))[0])


class ChirpPolicy(SampledPolicy):
    """Linear-frequency sweep ``A sin(phi(t))`` from ``w_lo`` to ``w_hi`` over the horizon.

    The instantaneous angular frequency ``phi'(t) = w_lo + (w_hi - w_lo) t / T`` rises
    linearly over the horizon ``T``; past it the sine goes on at ``w_hi`` with a continuous
    phase. ``A`` [input units] is set so that the grid RMS over the horizon is
    ``input_rms``.

    Args:
        action_space: The env's action space.
        dt: Sample period [s].
        horizon: Sweep length ``T`` [s], also the span of the RMS.
        band: ``(w_lo, w_hi)`` [rad/s], ``0 <= w_lo < w_hi <= pi / dt``.
        input_rms: RMS [input units] over the horizon.
        u_max: See :class:`Policy`.
        time_index: See :class:`Policy`.
    """

    name = "chirp"

    def __init__(
        self,
        action_space: spaces.Space,
        dt: float,
        horizon: float,
        band: tuple[float, float],
        input_rms: float = 1.0,
        u_max: float = 1.0,
        *,
        time_index: int | None = -1,
    ) -> None:
        super().__init__(action_space, dt, horizon, input_rms, u_max, time_index=time_index)
        self.band = _check_band(band, self.dt)
        self._finish()

    def phase(self, t: np.ndarray) -> np.ndarray:
        """The phase ``phi(t)`` [rad] at the times ``t`` [s]."""
        w_lo, w_hi = self.band
        t = np.asarray(t, dtype=float)
        tt = np.minimum(t, self.horizon)
        sweep = w_lo * tt + 0.5 * (w_hi - w_lo) * tt**2 / self.horizon
        return sweep + w_hi * (t - tt)

    def _unscaled(self, k: np.ndarray) -> np.ndarray:
        return np.sin(self.phase(k * self.dt))


class _HeldLevelsPolicy(SampledPolicy):
    """Levels held for a bit period ``pi / w_hi``; bit ``j = floor(k dt / T_bit)``.

    Args:
        action_space: The env's action space.
        dt: Sample period [s].
        horizon: Span of the RMS [s].
        band: ``(w_lo, w_hi)`` [rad/s]; the bit (hold) period is ``pi / w_hi`` [s].
        input_rms: RMS [input units] over the horizon.
        u_max: See :class:`Policy`.
        seed: Seed of the sequence (see the subclass).
        time_index: See :class:`Policy`.
    """

    def __init__(
        self,
        action_space: spaces.Space,
        dt: float,
        horizon: float,
        band: tuple[float, float],
        input_rms: float = 1.0,
        u_max: float = 1.0,
        *,
        seed: int | None = None,
        time_index: int | None = -1,
    ) -> None:
        super().__init__(action_space, dt, horizon, input_rms, u_max, time_index=time_index)
        self._setup_bits(band)
        self._draw(np.random.default_rng(seed))
        self._finish()

    def _draw(self, rng: np.random.Generator) -> None:
        """Set up the sequence from the seeded generator."""
        raise NotImplementedError

    def _setup_bits(self, band: tuple[float, float]) -> None:
        self.band = _check_band(band, self.dt)
        self.bit_period = math.pi / self.band[1]
        self.n_bits = int(self._bit_index(np.array([self.n - 1]))[0]) + 1

    def _bit_index(self, k: np.ndarray) -> np.ndarray:
        return np.floor(k * self.dt / self.bit_period).astype(np.int64)


class PRBSPolicy(_HeldLevelsPolicy):
    """Maximal-length pseudo-random binary sequence ``+A / -A``, one bit per ``pi / w_hi``.

    The bits come from a Fibonacci LFSR of the smallest degree ``m >= 10`` whose period
    ``2^m - 1`` covers the horizon's bits (so no bit pattern repeats inside the horizon);
    its nonzero initial register is drawn from ``np.random.default_rng(seed)``. Past the
    horizon the register runs on, i.e. the sequence repeats with the period ``2^m - 1``
    bits. A binary sequence has ``A = input_rms`` (computed on the grid all the same).

    Arguments as :class:`_HeldLevelsPolicy`; ``seed`` seeds the initial register.
    """

    name = "prbs"

    def _draw(self, rng: np.random.Generator) -> None:
        fitting = [m for m in _LFSR_TAPS if 2**m - 1 >= self.n_bits]
        if not fitting:
            raise ValueError(
                f"the horizon holds {self.n_bits} PRBS bits, more than the longest LFSR "
                f"period 2^{max(_LFSR_TAPS)} - 1; actual value: horizon={self.horizon!r}"
            )
        self.degree = min(fitting)
        self.register = int(rng.integers(1, 2**self.degree))
        self._bits = self._lfsr(self.degree, self.register)

    @staticmethod
    def _lfsr(m: int, register: int) -> np.ndarray:
        """One full period (``2^m - 1`` values) of the LFSR's output as +1/-1."""
        shifts = [m - tap for tap in _LFSR_TAPS[m]]
        out = np.empty(2**m - 1, dtype=np.int8)
        state = register
        for j in range(out.size):
            out[j] = state & 1
            bit = 0
            for s in shifts:
                bit ^= (state >> s) & 1
            state = (state >> 1) | (bit << (m - 1))
        return 2 * out.astype(float) - 1

    def _unscaled(self, k: np.ndarray) -> np.ndarray:
        return self._bits[self._bit_index(k) % self._bits.size]


class RandomPolicy(_HeldLevelsPolicy):
    """I.i.d. uniform levels on ``[-A, A]``, each held for ``pi / w_hi``.

    The levels are drawn from ``np.random.default_rng(seed)`` in blocks of 1024, in order,
    so the sequence depends only on the seed; past the horizon further blocks are drawn
    from the same generator when first needed. ``A`` [input units] is set so that the grid
    RMS over the horizon is exactly ``input_rms``.

    Arguments as :class:`_HeldLevelsPolicy`; ``seed`` seeds the levels.
    """

    name = "random"

    def _draw(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._levels = np.empty(0)

    def _unscaled(self, k: np.ndarray) -> np.ndarray:
        j = self._bit_index(k)
        needed = int(j.max()) + 1 if j.size else 0
        if needed > self._levels.size:
            blocks = -(-(needed - self._levels.size) // _RANDOM_BLOCK)
            new = [self._rng.uniform(-1.0, 1.0, _RANDOM_BLOCK) for _ in range(blocks)]
            self._levels = np.concatenate([self._levels, *new])
        return self._levels[j]


POLICIES = ("zero", "sine", "chirp", "prbs", "random")


def _env_id(env: gym.Env) -> tuple[str, Any]:
    spec = env.spec if env.spec is not None else env.unwrapped.spec
    return (spec.id if spec is not None else type(env.unwrapped).__name__), spec


def make_policy(
    name: str,
    env: gym.Env,
    *,
    input_rms: float | None = None,
    horizon: float | None = None,
    seed: int | None = None,
) -> Policy:
    """Build a named policy for a registered impulsive env.

    Args:
        name: One of :data:`POLICIES`.
        env: The env, possibly wrapped (its spec id picks the sine analogue, the band and
            the default RMS; the base env's ``dt`` and ``u_max`` the grid and the scaling
            of physical inputs to actions; a wrapper's ``time_index`` where ``predict``
            finds the time).
        input_rms: RMS [input units] of the delivered input over the horizon, on the
            sample grid. None: :data:`DEFAULT_INPUT_RMS` (``"sine"``: the seed's
            amplitude). ``"zero"`` accepts only None or 0; a ``Discrete`` env only None.
        horizon: Span [s] of the RMS (and the chirp's sweep). None: the env's episode,
            ``max_episode_steps * dt``, else 60 s.
        seed: Seed of the ``"prbs"`` and ``"random"`` sequences (ignored by the others).

    Returns:
        The policy.
    """
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, actual value: {name!r}")
    base = env.unwrapped
    env_id, spec = _env_id(env)
    space = env.action_space
    discrete = isinstance(space, spaces.Discrete)
    u_max = float(getattr(base, "u_max", 1.0))
    try:
        time_index = env.get_wrapper_attr("time_index")
    except AttributeError:
        time_index = -1
    if input_rms is not None:
        input_rms = real_value("input_rms", input_rms, low=0.0)
    if name == "zero":
        if input_rms not in (None, 0.0):
            raise ValueError(
                f"the zero policy has no input, input_rms must be None or 0, "
                f"actual value: {input_rms!r}"
            )
        return ZeroPolicy(space, u_max, time_index=time_index)
    if discrete and input_rms is not None:
        raise ValueError(
            f"input_rms applies to continuous inputs; {env_id} takes the discrete requests "
            f"{space!r}, actual value: {input_rms!r}"
        )
    if input_rms == 0.0:
        raise ValueError(f"input_rms must be > 0 for the {name} policy, actual value: 0.0")
    dt = float(base.dt)
    if horizon is None:
        steps = getattr(spec, "max_episode_steps", None)
        horizon = steps * dt if steps else DEFAULT_HORIZON
    horizon = real_value("horizon", horizon, low=0.0, low_open=True, unit="s")
    if name == "sine":
        if env_id not in SINE_SPECS:
            raise ValueError(
                f"no sine input is defined for env {env_id!r}; known: {sorted(SINE_SPECS)}"
            )
        sine = SINE_SPECS[env_id]
        if input_rms is not None:
            n = round(horizon / dt)
            if n < 1:
                raise ValueError(
                    f"horizon must hold at least one sample period dt = {dt:g} s, "
                    f"actual value: {horizon!r}"
                )
            shape = SinePolicy(space, sine._replace(amplitude=1.0), u_max)
            unscaled = np.array([shape.signal(k * dt) for k in range(n)])
            scale = _scale_to_rms(unscaled, input_rms, u_max, "sine")
            sine = sine._replace(amplitude=scale)
        return SinePolicy(space, sine, u_max, time_index=time_index)
    if env_id not in BANDS:
        raise ValueError(f"no band is defined for env {env_id!r}; known: {sorted(BANDS)}")
    if input_rms is None:
        if discrete:
            input_rms = 1.0  # only the sign is sent
        elif env_id in DEFAULT_INPUT_RMS:
            input_rms = DEFAULT_INPUT_RMS[env_id]
        else:
            raise ValueError(
                f"no default input_rms is defined for env {env_id!r}; pass input_rms "
                f"(known: {sorted(DEFAULT_INPUT_RMS)})"
            )
    args = (space, dt, horizon, BANDS[env_id], input_rms, u_max)
    if name == "chirp":
        return ChirpPolicy(*args, time_index=time_index)
    if name == "prbs":
        return PRBSPolicy(*args, seed=seed, time_index=time_index)
    return RandomPolicy(*args, seed=seed, time_index=time_index)
