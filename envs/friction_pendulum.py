"""The pendulum with asymmetric dry friction of the seed's Sec. 5.2, with exact stick-slip."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from ._taylor import event_buffer, pendulum_events, pendulum_period
from .base import ForcedPlantEnv, PlantParams, real_value


@dataclasses.dataclass(frozen=True)
class FrictionPendulumParams(PlantParams):
    """Physical parameters of the friction pendulum, all per unit moment of inertia.

    Attributes:
        a0: Gravity term ``g / l`` [1/s^2], > 0: ``y'' = -a0 sin y + ...``.
        c1: Coulomb friction level [rad/s^2], >= 0, opposing positive motion
            (``F = -c1`` while ``y' > 0``); also the static limit against positive slip.
        c2: Coulomb friction level [rad/s^2], >= 0, opposing negative motion
            (``F = +c2`` while ``y' < 0``); also the static limit against negative slip.
    """

    a0: float = 0.2  # [1/s^2]
    c1: float = 0.02  # [rad/s^2]
    c2: float = 0.01  # [rad/s^2]

    def _validate(self) -> None:
        self._require_positive("a0")
        self._require_in("c1", 0.0, math.inf)
        self._require_in("c2", 0.0, math.inf)


def kinetic_friction(params: FrictionPendulumParams, mode: int) -> float:
    """Kinetic friction force per unit inertia [rad/s^2] in a slip mode (``+1`` or ``-1``)."""
    return -params.c1 if mode > 0 else params.c2


def slip_mode(params: FrictionPendulumParams, tau: float, exclude: int = 0) -> int:
    """Friction mode of a pendulum at rest (``y' = 0``) under the net drive ``tau``.

    The stick-slip rule: with ``tau = u - a0 sin y`` [rad/s^2], the pendulum slips positive
    if ``tau - c1 > 0``, negative if ``tau + c2 < 0``, and sticks otherwise. A slip start
    with zero acceleration is stuck, so a mode is never entered that would not move.

    Args:
        params: The plant parameters.
        tau: Net drive at rest, input minus gravity [rad/s^2].
        exclude: A slip direction that is not allowed (the one that just came to rest: its
            acceleration there is ``<= 0`` in exact arithmetic, so re-entering it could only
            be a rounding artefact); ``0`` allows both.

    Returns:
        ``+1`` (slip positive), ``-1`` (slip negative) or ``0`` (stuck).
    """
    if tau - params.c1 > 0.0 and exclude != 1:
        return 1
    if tau + params.c2 < 0.0 and exclude != -1:
        return -1
    return 0


class FrictionPendulumEnv(ForcedPlantEnv):
    r"""A pendulum with asymmetric Coulomb (dry) friction and stick-slip, driven by a torque.

    ## Description
    The pendulum of the seed's Sec. 5.2, eq. (36)-(37): an angle ``y`` [rad] measured from
    the downward vertical, positive counter-clockwise, obeying (per unit inertia)

    ``y'' + a0 sin y = F + u``,

    with a dry friction force ``F`` that takes a different level in each direction of motion
    and holds the pendulum still while the drive is too weak to overcome it (see
    *Switching law*). Between friction-mode changes the motion is a smooth pendulum ODE
    integrated by its order-12 Taylor series (:mod:`~impulsive_gym.envs._taylor`, a
    truncation error below 1e-16 rad per sub-step, one sub-step per sample period at the
    defaults); every zero of ``y'`` is located by Newton's method on the series (to a few
    ulps) and applied at its own instant, so any number of reversals, sticks and
    breakaways inside one sample period are resolved. In the seed's
    class (8), differentiating once gives eq. (37),
    ``y''' + (a0 sin y - u)' = sum_j sigma_j delta(t - t_j)``: the friction jumps are the
    impulsive terms, and the estimators recover ``a0`` without knowing ``c1``, ``c2`` or
    the switching instants ``t_j``.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: the normalised torque; the plant applies
    ``u = u_max a`` [rad/s^2 per unit inertia, positive counter-clockwise], held constant
    over the sample period (``info["input"]`` is ``u``). A scalar is accepted too. Finite
    values outside ``[-1, 1]`` are clipped (the actuator saturates at ``u_max``); NaN, inf
    or another shape raise ``ValueError``.

    | Num | Name              | Min | Max | Unit                                    |
    |-----|-------------------|-----|-----|-----------------------------------------|
    | 0   | normalised torque | -1  | 1   | -, torque ``u = u_max a`` in rad/s^2    |

    ## Observation Space
    ``Box(3,)`` float32:

    | Num | Name         | Min    | Max   | Unit                                              |
    |-----|--------------|--------|-------|---------------------------------------------------|
    | 0   | y (measured) | -inf   | inf   | rad, from the downward vertical, positive CCW     |
    | 1   | u_last       | -u_max | u_max | rad/s^2, torque applied over the last period      |
    | 2   | t            | 0      | inf   | s                                                 |

    The angular velocity is *not* observed; the true state (``y``, ``y_dot``, ``friction``,
    ``mode``) is in ``info["state"]``.

    ## Rewards
    Track a reference angle ``y_ref`` [rad] with little torque: with the true angle at the
    end of the step, ``reward = -((y - y_ref)^2 + 0.1 u^2) dt``.

    ## Starting State
    At rest: ``y_0 ~ U(-1, 1)`` rad, ``y'_0 = 0``, the friction mode then given by the
    stick-slip rule with ``u = 0``. ``reset(options={"y0": ..., "y_dot0": ...})`` sets them
    ([rad], [rad/s]); with ``y_dot0 != 0`` the mode is the direction of motion.

    With the default parameters and ``y0 = 0.5``, ``u = 0`` the free pendulum swings down to
    ``y = -0.397`` (reversal at ``t = 7.12`` s), up to ``y = 0.193`` (reversal at
    ``t = 14.20`` s) and down to ``y = -0.0929``, where at ``t = 21.24`` s it sticks for good
    (the drive ``-a0 sin y = 0.0185`` lies inside ``[-c2, c1] = [-0.01, 0.02]``).

    ## Episode End
    The episode never terminates; the registered time limit is 1200 steps (60 s at the
    default ``dt = 0.05`` s).

    ## Switching law
    Coulomb friction with stick-slip, opposing the motion (per unit inertia, [rad/s^2]):

    * ``F = -c1`` while ``y' > 0`` and ``F = +c2`` while ``y' < 0``;
    * at ``y' = 0``, with the net drive ``tau = u - a0 sin y``: the pendulum slips positive
      if ``tau > c1`` (acceleration ``tau - c1``), slips negative if ``tau < -c2``
      (acceleration ``tau + c2``) and otherwise sticks, the static friction ``F = -tau``
      balancing the drive.

    Within a sample period ``u`` is constant, so a stuck pendulum keeps a constant ``tau``
    and can break away only at a step start; a slip that reaches ``y' = 0`` mid-step
    reverses or sticks by the same rule. The friction-mode changes ``"reversal"``,
    ``"stick"`` and ``"breakaway"`` are the switching instants ``t_j`` of eq. (37) (the
    friction force jumps there; a reversal jumps by ``sigma_j = +-(c1 + c2)``) and are
    reported in ``info["switch_times"]``; ``env.unwrapped.events`` holds them with the
    state (``y``, ``y_dot``, ``friction``) before and after.

    Sign note: the seed's eq. (36) writes the friction as ``b1 H(y') - b2 H(-y')``, which
    with positive ``b1``, ``b2`` would push *with* the motion. This env is the seed's form
    with ``b1 = -c1``, ``b2 = -c2``, so that friction opposes motion for ``c1, c2 >= 0``.

    ## Backends
    ``backend="analytic"`` (default) is the exact simulation above. ``backend="pymunk"``
    simulates a 1 kg disc on a ``PivotJoint`` 1 m below the pivot in pymunk, with
    ``substeps`` physics steps per sample period (default ``ceil(dt / 2e-3 s)``, 25 at
    ``dt = 0.05`` s). Gravity and the input torque are scaled by the moment of inertia so
    that ``a0`` and ``u`` keep their per-unit-inertia meaning; the dry friction is a
    ``SimpleMotor`` of rate 0 whose torque limit is the Coulomb level of the current
    direction (``c1`` turning positively, ``c2`` negatively, the drive's direction at
    rest), so stick-slip is the solver's. Reversals, sticks and breakaways in
    ``info["switch_times"]`` come from the bob's angular velocity after each substep,
    classified by the switching law above. See
    :class:`~impulsive_gym.envs.pymunk_sims.PendulumSim`.

    ## Arguments
    ```python
    import gymnasium as gym
    import impulsive_gym.envs  # registers the ids

    env = gym.make("impulsive/FrictionPendulum-v0", a0=0.2, c1=0.02, c2=0.01, dt=0.05,
                   u_max=0.5, y_ref=0.0, noise="uniform", noise_std=0.01,
                   randomize={"a0": (0.15, 0.25)}, render_mode="rgb_array")
    ```
    ``a0``, ``c1``, ``c2``: the physical parameters (:class:`FrictionPendulumParams`);
    ``u_max`` [rad/s^2]: torque bound; ``y_ref`` [rad]: reference angle of the reward;
    ``dt``, ``noise``, ``noise_std``, ``randomize``, ``backend``, ``render_mode``: see
    :class:`~impulsive_gym.envs.base.ImpulsiveEnv`.

    ## Version History
    * v0: Initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    params_class = FrictionPendulumParams
    params: FrictionPendulumParams
    backends = ("analytic", "pymunk")
    default_dt = 0.05  # [s]
    max_substep = 2e-3  # [s], pymunk backend
    default_u_max = 0.5  # [rad/s^2]
    screen_size = (400, 400)

    def __init__(self, *, y_ref: float = 0.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.y_ref = real_value("y_ref", y_ref, unit="rad")
        self.y = 0.0  # angle [rad]
        self.y_dot = 0.0  # angular velocity [rad/s]
        self.mode = 0  # +1 slip positive, 0 stuck, -1 slip negative
        self.friction = 0.0  # friction force per unit inertia [rad/s^2]
        self._event_buffer = event_buffer()  # the mode changes of a step, from its kernel

    # ------------------------------------------------------------------ simulation

    def _reset_state(self, options: dict[str, Any]) -> None:
        y0 = options.pop("y0", None)
        y_dot0 = options.pop("y_dot0", 0.0)
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; known: y0, y_dot0, params"
            )
        if y0 is None:
            y0 = float(self.np_random.uniform(-1.0, 1.0))
        self.y = real_value("options['y0']", y0, unit="rad")
        self.y_dot = real_value("options['y_dot0']", y_dot0, unit="rad/s")
        if self.y_dot > 0.0:
            self.mode = 1
        elif self.y_dot < 0.0:
            self.mode = -1
        else:
            self.mode = slip_mode(self.params, self._tau(0.0))
        self.friction = self._friction(self.mode, 0.0)

    def _tau(self, u: float) -> float:
        """Net drive ``u - a0 sin y`` at the current angle [rad/s^2]."""
        return u - self.params.a0 * math.sin(self.y)

    def _friction(self, mode: int, u: float) -> float:
        """Friction force in ``mode`` at the current state under input ``u`` [rad/s^2]."""
        if mode == 0:
            return -self._tau(u)  # static friction balancing the drive
        return kinetic_friction(self.params, mode)

    model_name = "friction-pendulum"

    def estimands(self) -> dict[str, float]:
        """True values of the estimator's parameters (see :meth:`ImpulsiveEnv.estimands`)."""
        return {"a0": self.params.a0}

    def _state_dict(self) -> dict[str, float]:
        return {
            "y": self.y,
            "y_dot": self.y_dot,
            "friction": self.friction,
            "mode": float(self.mode),
        }

    def _true_output(self) -> float:
        return self.y

    def _advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate exactly over ``[t0, t1]`` with the input ``u`` held.

        One call of :func:`~impulsive_gym.envs._taylor.pendulum_period` (the kernel that
        the vector env runs on each copy): the stick-slip rule at the start, the Taylor
        flow of each slip and every mode change at its own instant.
        """
        p = self.params
        while True:
            y, y_dot, mode, friction, n = pendulum_period(
                self.y,
                self.y_dot,
                self.mode,
                self.friction,
                p.a0,
                p.c1,
                p.c2,
                u,
                t0,
                t1,
                self._event_buffer,
            )
            if n <= len(self._event_buffer):
                break
            self._event_buffer = event_buffer(n)  # more changes than it held: run again
        if n:
            for event in pendulum_events(self._event_buffer, n):
                self._record(*event)
        self.y, self.y_dot, self.mode, self.friction = y, y_dot, mode, friction
        return self._reward(u), False

    def _reward(self, u: float) -> float:
        """The reward of a step with input ``u`` [rad/s^2] ending in the current state."""
        cost = (self.y - self.y_ref) ** 2 + 0.1 * u * u
        return -cost * self.dt

    def _make_pymunk_sim(self) -> Any:
        from .pymunk_sims import PendulumSim

        return PendulumSim(self)

    # ------------------------------------------------------------------ rendering

    def _draw(self, surf: Any, pygame: Any) -> None:
        width, height = self.screen_size
        cx, cy = width // 2, height // 2
        length = 0.38 * min(width, height)  # rod [px]: the bob stays on screen upright too
        # Downward = 0, counter-clockwise as seen positive (screen y points down).
        bx = cx + length * math.sin(self.y)
        by = cy + length * math.cos(self.y)
        ref_x = cx + length * math.sin(self.y_ref)
        ref_y = cy + length * math.cos(self.y_ref)
        for i in range(0, 16, 2):  # dashed reference rod
            a, b = i / 16, (i + 1) / 16
            pygame.draw.line(
                surf,
                (120, 170, 120),
                (cx + a * (ref_x - cx), cy + a * (ref_y - cy)),
                (cx + b * (ref_x - cx), cy + b * (ref_y - cy)),
                1,
            )
        colour = (204, 77, 77) if self.mode != 0 else (90, 90, 160)  # blue while stuck
        pygame.draw.line(surf, (60, 60, 60), (cx, cy), (int(bx), int(by)), 4)
        pygame.draw.circle(surf, colour, (int(bx), int(by)), 14)
        pygame.draw.circle(surf, (30, 30, 30), (cx, cy), 6)
        u = 0.0 if self.last_action is None else float(self.last_action)
        if u != 0.0:
            # Torque arc around the pivot: span proportional to u, drawn counter-clockwise
            # as seen for u > 0, with an arrow head at its end.
            radius = 40
            span = 0.75 * math.pi * u / self.u_max
            n = max(2, int(abs(span) * 20))
            angles = [i * span / (n - 1) for i in range(n)]
            points = [(cx + radius * math.sin(a), cy + radius * math.cos(a)) for a in angles]
            pygame.draw.lines(surf, (50, 90, 200), False, points, 3)
            end = angles[-1]
            tx, ty = math.cos(end), -math.sin(end)  # d/da of (sin a, cos a): the CCW tangent
            sgn = 1.0 if span > 0 else -1.0
            ex, ey = points[-1]
            nx, ny = math.sin(end), math.cos(end)
            head = [
                (ex + sgn * 10 * tx, ey + sgn * 10 * ty),
                (ex + 6 * nx, ey + 6 * ny),
                (ex - 6 * nx, ey - 6 * ny),
            ]
            pygame.draw.polygon(surf, (50, 90, 200), head)
