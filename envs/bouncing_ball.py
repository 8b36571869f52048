"""The bouncing ball of the seed's Sec. 5.1, simulated exactly between and at its impacts."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from .base import ForcedPlantEnv, PlantParams, real_value

MAX_IMPACTS_PER_STEP = 1_000_000  # safety net; the rest threshold bounds the count far lower


@dataclasses.dataclass(frozen=True)
class BouncingBallParams(PlantParams):
    """Physical parameters of the bouncing ball.

    Attributes:
        g: Gravitational acceleration [m/s^2], > 0.
        m: Mass of the ball [kg], > 0 (matters once a force acts on it).
        e: Coefficient of restitution [-], in [0, 1): ``y'(t+) = -e y'(t-)``.
        rest_speed: Rebound speed [m/s] below which the ball stays on the floor (> 0): the
            end of the impact cascade, which would otherwise accumulate (Zeno) after a
            finite time ``2 v_0 / (g (1 - e))``.
    """

    g: float = 9.81  # [m/s^2]
    m: float = 1.0  # [kg]
    e: float = 0.8  # [-]
    rest_speed: float = 1e-3  # [m/s]

    def _validate(self) -> None:
        self._require_positive("g", "m", "rest_speed")
        self._require_in("e", 0.0, 1.0, high_open=True)


def time_to_floor(y: float, v: float, a: float) -> float | None:
    """Earliest ``tau >= 0`` with ``y + v tau + a tau^2 / 2 = 0`` reached moving down.

    The quadratic is solved in the cancellation-free form (``q = -(v + sgn(v) sqrt(D)) / 2``,
    roots ``q / (a/2)`` and ``y / q``); on the floor (``y = 0``) the flight time is the
    exact ``-2 v / a``.

    Args:
        y: Height above the floor [m], >= 0.
        v: Vertical velocity [m/s], positive up.
        a: Constant vertical acceleration [m/s^2] over the flight.

    Returns:
        The time to the next impact [s], or ``None`` if the ball never reaches the floor.
    """
    if y <= 0.0:
        if v < 0.0:
            return 0.0
        if v > 0.0 and a < 0.0:
            return -2.0 * v / a
        return None
    if a == 0.0:
        return -y / v if v < 0.0 else None
    disc = v * v - 2.0 * a * y
    if disc < 0.0:
        return None
    q = -0.5 * (v + math.copysign(math.sqrt(disc), v))
    roots = [r for r in (q / (0.5 * a), y / q if q != 0.0 else -1.0) if r >= 0.0]
    return min(roots) if roots else None


class BouncingBallEnv(ForcedPlantEnv):
    r"""A ball bouncing on a floor, driven by a vertical force.

    ## Description
    The bouncing ball of the seed's Sec. 5.1, eq. (30)-(32): a point mass in vertical
    flight under gravity and a vertical force ``u``, with an inelastic impact law on the
    floor ``y = 0``. Between impacts the motion is the exact parabola; every impact
    instant is the exact root of the flight quadratic, so any number of impacts inside one
    sample period is resolved at its own instant. In the seed's class (8) the plant reads
    ``y'' + g - u/m = psi_0 + sum_k sigma_k delta(t - t_k)`` with the velocity jumps
    ``sigma_k = y'(t_k+) - y'(t_k-)`` unknown: the estimators recover ``g`` (and ``m`` when
    the force excites it) without knowing the impact instants.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: the normalised force; the plant applies ``u = u_max a``
    [N], positive upward, held constant over the sample period (``info["input"]`` is
    ``u``). A scalar is accepted too. Finite values outside ``[-1, 1]`` are clipped (the
    actuator saturates at ``u_max``); NaN, inf or another shape raise ``ValueError``.

    | Num | Name             | Min | Max | Unit                          |
    |-----|------------------|-----|-----|-------------------------------|
    | 0   | normalised force | -1  | 1   | -, force ``u = u_max a`` in N |

    ## Observation Space
    ``Box(3,)`` float32:

    | Num | Name         | Min    | Max   | Unit                                   |
    |-----|--------------|--------|-------|----------------------------------------|
    | 0   | y (measured) | -inf   | inf   | m, height of the ball above the floor  |
    | 1   | u_last       | -u_max | u_max | N, force applied over the last period  |
    | 2   | t            | 0      | inf   | s                                      |

    The velocity is *not* observed: the estimators work from the measured height alone.

    ## Rewards
    Bounce to a target apex height ``h_target`` [m] with little force: with the apex of
    the current flight ``h = y + y'^2 / (2 g)`` (true state at the end of the step),
    ``reward = -dt [((h - h_target) / h_target)^2 + 0.01 (u / (m g))^2]``.

    ## Starting State
    At rest in the air: ``y_0 ~ U(0.5, 1.5)`` m, ``y'_0 = 0``; ``reset(options={"y0": ...,
    "v0": ...})`` sets them (``y0 >= 0`` [m], ``v0`` [m/s]).

    ## Episode End
    The episode never terminates; the registered time limit is 1000 steps (10 s at the
    default ``dt = 0.01`` s).

    ## Impact law
    Flight: ``y'' = -g + u/m``. At ``y = 0`` moving down: ``y'(t+) = -e y'(t-)``,
    ``0 <= e < 1``. A rebound slower than ``rest_speed`` [m/s] leaves the ball resting on
    the floor (``y = y' = 0``, the floor's reaction balancing gravity) instead of starting
    the accumulating cascade of ever shorter flights; the ball lifts off again as soon as
    the force exceeds its weight (``u > m g``). Impacts are the switching instants
    (``info["switch_times"]``); coming to rest and lifting off are recorded in
    ``env.unwrapped.events`` as non-impulsive events.

    ## Backends
    ``backend="analytic"`` (default) is the exact simulation above. ``backend="pymunk"``
    simulates a circle of radius 0.05 m (``y`` is its lowest point) falling on a static
    floor segment in pymunk, with ``substeps`` physics steps per sample period (default
    ``ceil(dt / 2e-4 s)``, 50 at ``dt = 0.01`` s); the restitution is the product of the
    elasticities (``e`` on the ball, 1 on the floor), the force is applied to the body,
    and the impacts in ``info["switch_times"]`` come from ``space.on_collision`` callbacks,
    dated by the flight parabola inside their substep. Its contacts are soft (they last a
    substep, the ball overlaps the floor by up to ``|v| dt / substeps``), so its data are
    the impulsive model only up to that: the estimators' model-mismatch test. See
    :class:`~impulsive_gym.envs.pymunk_sims.BallSim`.

    ## Arguments
    ```python
    import gymnasium as gym
    import impulsive_gym.envs  # registers the ids

    env = gym.make("impulsive/BouncingBall-v0", g=9.81, m=1.0, e=0.8, dt=0.01,
                   noise_std=0.01, u_max=20.0, h_target=1.0,
                   randomize={"e": (0.6, 0.9)}, render_mode="rgb_array")
    ```
    ``g``, ``m``, ``e``, ``rest_speed``: the physical parameters (:class:`BouncingBallParams`);
    ``u_max`` [N]: force bound; ``h_target`` [m]: target apex; ``dt``, ``noise``,
    ``noise_std``, ``randomize``, ``backend``, ``render_mode``: see
    :class:`~impulsive_gym.envs.base.ImpulsiveEnv`.

    ## Version History
    * v0: Initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}
    params_class = BouncingBallParams
    params: BouncingBallParams
    backends = ("analytic", "pymunk")
    default_dt = 0.01
    default_u_max = 20.0
    max_substep = 2e-4  # [s], pymunk backend

    def __init__(self, *, h_target: float = 1.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.h_target = real_value("h_target", h_target, low=0.0, low_open=True, unit="m")
        self.y = 0.0
        self.v = 0.0
        self.resting = False

    # ------------------------------------------------------------------ simulation

    def _reset_state(self, options: dict[str, Any]) -> None:
        y0 = options.pop("y0", None)
        v0 = options.pop("v0", 0.0)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; known: y0, v0, params")
        if y0 is None:
            y0 = float(self.np_random.uniform(0.5, 1.5))
        self.y = real_value("options['y0']", y0, low=0.0, unit="m")
        self.v = real_value("options['v0']", v0, unit="m/s")
        self.resting = self.y == 0.0 and self.v == 0.0

    model_name = "bouncing-ball"

    def estimator_kwargs(self) -> dict[str, Any]:
        """The preset's known constants (see :meth:`ImpulsiveEnv.estimator_kwargs`)."""
        return {"with_input": True}

    def estimands(self) -> dict[str, float]:
        """True values of the estimator's parameters (see :meth:`ImpulsiveEnv.estimands`)."""
        return {"g": self.params.g, "m": self.params.m}

    def _state_dict(self) -> dict[str, float]:
        return {"y": self.y, "v": self.v, "resting": float(self.resting)}

    def _true_output(self) -> float:
        return self.y

    def _advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        p = self.params
        a = -p.g + u / p.m  # constant acceleration in flight over this period [m/s^2]
        t = t0
        for _ in range(MAX_IMPACTS_PER_STEP):
            if self.resting:
                if a <= 0.0:
                    break  # the floor holds the ball
                self._record(t, "liftoff", self._state_dict(), self._state_dict(), impulsive=False)
                self.resting = False
            tau = time_to_floor(self.y, self.v, a)
            if tau is None or t + tau >= t1:
                h = t1 - t
                self.y, self.v = max(self.y + h * (self.v + 0.5 * a * h), 0.0), self.v + a * h
                break
            before = {"y": 0.0, "v": self.v + a * tau, "resting": 0.0}
            t += tau
            self.y, self.v = 0.0, -p.e * before["v"]
            if self.v < p.rest_speed and a <= 0.0:
                self.v = 0.0
                self.resting = True
            self._record(t, "impact", before, self._state_dict())
            if self.resting:
                self._record(t, "rest", self._state_dict(), self._state_dict(), impulsive=False)
        else:  # pragma: no cover - unreachable with rest_speed > 0
            raise RuntimeError(f"more than {MAX_IMPACTS_PER_STEP} impacts in one step at t={t0}")
        return self._reward(u), False

    def _reward(self, u: float) -> float:
        """The reward of a step with input ``u`` [N] ending in the current state."""
        p = self.params
        apex = self.y + self.v * self.v / (2.0 * p.g)
        cost = ((apex - self.h_target) / self.h_target) ** 2 + 0.01 * (u / (p.m * p.g)) ** 2
        return -self.dt * cost

    def _make_pymunk_sim(self) -> Any:
        from .pymunk_sims import BallSim

        return BallSim(self)

    # ------------------------------------------------------------------ rendering

    def _view(self) -> tuple[float, int]:
        """The frame's scale [px/m] and the floor's row [px] (the apex and target fit)."""
        floor_px = self.screen_size[1] - 40
        top_m = max(2.0 * self.h_target, self.y + 0.2, 2.0)
        return (floor_px - 20) / top_m, floor_px

    def _draw_ground(self, surf: Any, pygame: Any) -> None:
        """The floor and the dashed target height (both backends draw them)."""
        width = self.screen_size[0]
        scale, floor_px = self._view()
        pygame.draw.line(surf, (60, 60, 60), (0, floor_px), (width, floor_px), 3)
        target_px = int(floor_px - self.h_target * scale)
        for x in range(0, width, 16):
            pygame.draw.line(surf, (120, 170, 120), (x, target_px), (x + 8, target_px), 1)

    def _draw(self, surf: Any, pygame: Any) -> None:
        width, _ = self.screen_size
        scale, floor_px = self._view()
        radius = 12
        self._draw_ground(surf, pygame)
        cx, cy = width // 2, int(floor_px - self.y * scale - radius)
        pygame.draw.circle(surf, (204, 77, 77), (cx, cy), radius)
        u = 0.0 if self.last_action is None else float(self.last_action)
        if u != 0.0:
            length = int(60 * u / self.u_max)
            pygame.draw.line(surf, (50, 90, 200), (cx + 30, cy), (cx + 30, cy - length), 4)
