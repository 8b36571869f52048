"""Open-loop excitation policies with one small protocol.

A policy is called as ``policy(obs, t) -> action`` with the observation and the time
[s]; ``predict`` has the stable-baselines3 signature so that hand-made and learned
policies drop into the same evaluation loop. The impulsive envs put the time last in
their observation, which is what ``predict`` reads.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces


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
# between requesting the heater on (> 0) and off (<= 0).
SINE_SPECS: dict[str, SineSpec] = {
    "impulsive/FrictionPendulum-v0": SineSpec(0.12, 0.2, 0.1),
    "impulsive/BouncingBall-v0": SineSpec(10.0, 3.0, 1.0),
    "impulsive/RockingBlock-v0": SineSpec(3.0, 6.0, 1.0),
    "impulsive/Thermostat-v0": SineSpec(1.0, 1.0, 0.5),
}


class Policy:
    """Base of the open-loop policies.

    Args:
        action_space: The env's action space (a ``Box`` of shape ``(1,)`` or a
            ``Discrete``).
        u_max: Physical input [input units] that the action 1 stands for (the impulsive
            envs' ``u_max``): :meth:`signal` is in physical units, the action is
            ``signal / u_max``, clipped to the space.
    """

    def __init__(self, action_space: spaces.Space, u_max: float = 1.0) -> None:
        if not isinstance(action_space, spaces.Box | spaces.Discrete):
            raise ValueError(
                f"policies need a Box or Discrete action space, actual value: {action_space!r}"
            )
        if not (0 < u_max < math.inf):
            raise ValueError(f"u_max must be finite and > 0, actual value: {u_max!r}")
        self.action_space = action_space
        self.u_max = float(u_max)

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
        return 0

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]:
        """stable-baselines3-style prediction; the time is read from ``observation[..., -1]``."""
        obs = np.asarray(observation)
        if obs.ndim == 1:
            return self(obs, float(obs[-1])), state
        return np.stack([self(o, float(o[-1])) for o in obs]), state


class ZeroPolicy(Policy):
    """No input: zero force/acceleration/torque, or no request to the thermostat."""

    def signal(self, t: float) -> float:
        """Always 0."""
        return 0.0


class SinePolicy(Policy):
    """The seed's product-of-sines input ``A sin(w1 t) cos(w2 t)`` (see ``SINE_SPECS``).

    On a ``Discrete(3)`` thermostat the sign of the product picks the request: 1 (heater
    on) when positive, 2 (heater off) otherwise.

    Args:
        action_space: The env's action space.
        spec: Amplitude [input units] and frequencies [rad/s].
        u_max: See :class:`Policy`.
    """

    def __init__(self, action_space: spaces.Space, spec: SineSpec, u_max: float = 1.0) -> None:
        super().__init__(action_space, u_max)
        if not all(math.isfinite(x) for x in spec):
            raise ValueError(f"sine parameters must be finite, actual value: {spec!r}")
        self.spec = spec

    def signal(self, t: float) -> float:
        """``A sin(w1 t) cos(w2 t)``."""
        a, w1, w2 = self.spec
        return a * math.sin(w1 * t) * math.cos(w2 * t)

    def _discrete(self, value: float) -> int:
        return 1 if value > 0 else 2


POLICIES = ("zero", "sine")


def make_policy(name: str, env: gym.Env) -> Policy:
    """Build a named policy for a registered impulsive env.

    Args:
        name: One of :data:`POLICIES`.
        env: The env, possibly wrapped (its spec id picks the sine analogue, its
            ``u_max`` the scaling of physical inputs to actions).

    Returns:
        The policy.
    """
    env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    u_max = float(getattr(env.unwrapped, "u_max", 1.0))
    if name == "zero":
        return ZeroPolicy(env.action_space, u_max)
    if name == "sine":
        if env_id not in SINE_SPECS:
            raise ValueError(
                f"no sine input is defined for env {env_id!r}; known: {sorted(SINE_SPECS)}"
            )
        return SinePolicy(env.action_space, SINE_SPECS[env_id], u_max)
    raise ValueError(f"policy must be one of {POLICIES}, actual value: {name!r}")
