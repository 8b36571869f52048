"""Rocking rigid block on a horizontally accelerated ground (Housner's model).

The block rocks on its two bottom corners; every return to the upright position is an
impact at which the rocking switches pivot corner and the angular velocity is scaled by a
coefficient of restitution. See :class:`RockingBlockEnv` for the documentation page and
``envs/base.py`` for the time convention shared by all plants.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from ._taylor import block_events, block_period, event_buffer
from .base import ForcedPlantEnv, PlantParams, real_value


def housner_restitution(alpha: float) -> float:
    """Housner's coefficient of restitution ``1 - 1.5 sin^2(alpha)`` of a rectangular block.

    It follows from conservation of the angular momentum about the new pivot corner at
    the impact, for a rectangular block of slenderness angle ``alpha`` [rad].

    Args:
        alpha: Slenderness angle [rad], ``atan(half-width / half-height)``.

    Returns:
        The ratio of the angular velocities after and before the impact (negative for
        ``alpha > asin(sqrt(2/3))``, where the formula no longer describes rocking).
    """
    return 1.0 - 1.5 * math.sin(alpha) ** 2


@dataclasses.dataclass(frozen=True)
class RockingBlockParams(PlantParams):
    """Physical parameters of the rocking block.

    Attributes:
        p: Frequency parameter [rad/s]; ``p^2 = 3 g / (4 R)`` for a rectangular block whose
            half-diagonal is ``R`` [m].
        alpha: Slenderness angle [rad], ``atan(half-width / half-height)``, in
            ``(0, pi/2)``.
        r: Coefficient of restitution of the angular velocity at an impact, in ``[0, 1]``.
            ``None`` (the default) takes Housner's ``1 - 1.5 sin^2(alpha)``; after
            construction ``r`` is always a float. Housner's value is negative for
            ``alpha > asin(sqrt(2/3))`` (about 0.955 rad): give ``r`` explicitly there.
        g: Gravitational acceleration [m/s^2]; it scales the ground acceleration in the
            equation of motion (``u / g``).
        rest_speed: Rest threshold [rad/s], ``> 0``: an impact whose rebound
            ``|theta_dot|`` would be below it leaves the block at rest, flat on the ground
            (this cuts the Zeno accumulation of impacts of free rocking).
    """

    p: float = 2.0  # [rad/s]
    alpha: float = 0.25  # [rad]
    r: float | None = None  # [-], None -> Housner's 1 - 1.5 sin^2(alpha)
    g: float = 9.81  # [m/s^2]
    rest_speed: float = 1e-4  # [rad/s]

    def _validate(self) -> None:
        self._require_positive("p")
        self._require_in("alpha", 0.0, math.pi / 2, low_open=True, high_open=True)
        auto = self.r is None
        object.__setattr__(self, "_r_from_housner", auto)
        if auto:
            r = housner_restitution(self.alpha)
            if r < 0.0:
                raise ValueError(
                    f"{type(self).__name__}.r must be given explicitly for alpha = "
                    f"{self.alpha!r} [rad]: Housner's r = 1 - 1.5 sin^2(alpha) = {r!r} is "
                    "negative for alpha > asin(sqrt(2/3)) ~ 0.9553 rad; "
                    "actual value: r=None"
                )
            object.__setattr__(self, "r", r)
        self._require_in("r", 0.0, 1.0)
        self._require_positive("g", "rest_speed")

    def replace(self, **changes: float) -> RockingBlockParams:
        """A copy with some fields changed, validated again.

        A restitution ``r`` that was derived from ``alpha`` (given as ``None``) is derived
        again from the new ``alpha`` unless ``r`` itself is among the changes, so that
        randomising ``alpha`` keeps Housner's law.
        """
        if getattr(self, "_r_from_housner", False) and "r" not in changes:
            changes = {**changes, "r": None}
        return dataclasses.replace(self, **changes)


class RockingBlockEnv(ForcedPlantEnv):
    r"""Rocking rigid block on a horizontally accelerated ground.

    ## Description

    A rigid rectangular block stands free on a rigid floor that is accelerated
    horizontally. If the ground acceleration is large enough the block uplifts and rocks
    on one bottom corner, then the other; it never slides. Each return to the upright
    position ``theta = 0`` is an impact: the rocking switches to the other corner and the
    angular velocity drops by the coefficient of restitution ``r``. The block tips over
    when its tilt reaches the slenderness angle ``alpha`` (the centre of mass is then
    above the pivot). This is the rocking block of the seed paper's Sec. 5.1 with an added
    ground-acceleration input; the seed's eq. (30) for the block is garbled, and this env
    uses the standard Housner form instead:

    ``theta'' = -p^2 [sin(alpha sgn(theta) - theta) + (u / g) cos(alpha sgn(theta) - theta)]``

    with ``theta`` the tilt angle [rad], ``p`` the frequency parameter [rad/s]
    (``p^2 = 3 g / (4 R)``, ``R`` the half-diagonal), ``u`` the ground acceleration
    [m/s^2] and ``g`` gravity [m/s^2].

    Sign convention (screen: ``x`` to the right, up is up): ``theta > 0`` is a clockwise
    tilt, the block rotating about its **right** bottom corner (its top moves right);
    ``theta < 0`` rotates it about its left corner. ``u > 0`` accelerates the ground to
    the right, which throws the block back to the left (``theta < 0``).

    Measured output: ``y = theta`` [rad] plus measurement noise.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the normalised ground acceleration ``a``; the plant
    applies ``u = u_max a`` [m/s^2] (default ``u_max = 5`` m/s^2, about twice the uplift
    threshold ``g tan(alpha) = 2.50`` m/s^2 of the default block), held constant over the
    sample period (``info["input"]`` is ``u``). A scalar is accepted too. Finite values
    outside ``[-1, 1]`` are clipped (the shaker saturates at ``u_max``); NaN, inf or
    another shape raise ``ValueError``.

    | Num | Name                           | Min | Max | Unit                                |
    |-----|--------------------------------|-----|-----|-------------------------------------|
    | 0   | normalised ground acceleration | -1  | 1   | -, ``u = u_max a`` in m/s^2, + right |

    ## Observation Space

    ``Box(3,)`` float32:

    | Num | Name             | Min    | Max   | Unit                                        |
    |-----|------------------|--------|-------|---------------------------------------------|
    | 0   | theta (measured) | -inf   | inf   | rad, tilt ``y = theta + noise``, + clockwise |
    | 1   | u_last           | -u_max | u_max | m/s^2, ground acceleration of last period   |
    | 2   | t                | 0      | inf   | s                                           |

    The true tilt stays in ``[-alpha, alpha]``. ``info`` holds the true state
    ``{"theta": rad, "theta_dot": rad/s}``, the true output, the parameters and the
    impact instants of the step (``info["switch_times"]``); ``env.unwrapped.events``
    lists every ``Event`` since the reset: ``"impact"`` (impulsive), ``"uplift"``,
    ``"rest"`` and ``"tip"`` (not impulsive).

    ## Rewards

    "Stay upright and calm": ``reward = 1 - (theta / alpha)^2`` with ``theta`` the true
    tilt at the end of the step, so 1 when flat and 0 on the step that tips the block
    (and on any step after it).

    ## Starting State

    ``theta_0`` uniform with ``|theta_0|`` in ``[0.3 alpha, 0.6 alpha]`` and a random sign,
    ``theta_dot_0 = 0``: the block is released from rest, tilted. ``reset(options=...)``
    overrides with ``{"theta0": rad, "theta_dot0": rad/s}`` (each optional; a missing
    ``theta0`` is drawn, a missing ``theta_dot0`` is 0); ``|theta0| < alpha`` is required.
    ``theta0 = theta_dot0 = 0`` starts the block at rest, flat.

    ## Episode End

    * Termination: the block tips over, ``|theta|`` reaches ``alpha`` (an ``Event`` of
      kind ``"tip"``). The state then stays frozen at its value at that instant.
    * Truncation: the time limit of the registration, ``max_episode_steps=1000`` (10 s
      at the default ``dt = 0.01`` s).

    ## Impact law

    At an impact instant ``t_k`` (``theta(t_k) = 0`` reached from either side, located
    by Newton's method on the order-12 Taylor series of the flow to well under 1e-12 s,
    see :mod:`~impulsive_gym.envs._taylor`), the block switches
    pivot corner and rocks on through to the other side:

    ``theta_dot(t_k^+) = r theta_dot(t_k^-)``,  ``theta(t_k^+) = theta(t_k^-) = 0``

    with ``r`` in ``[0, 1]`` (dimensionless; default Housner's ``1 - 1.5 sin^2(alpha)``,
    0.908 for ``alpha = 0.25`` rad). Any number of impacts may fall in one sample period.
    If the rebound ``|r theta_dot(t_k^-)|`` is below ``rest_speed`` [rad/s], the block
    comes to rest flat at ``t_k`` (an ``"impact"`` event with the rebound ``r
    theta_dot(t_k^-)`` as its ``after`` state, followed at the same instant by a ``"rest"``
    event to ``theta_dot = 0``). At rest the block stays flat while
    ``|u| <= g tan(alpha)``; it uplifts (event ``"uplift"``) to ``theta > 0`` when
    ``u < -g tan(alpha)`` and to ``theta < 0`` when ``u > g tan(alpha)``, the sides on
    which the equation of motion at ``theta = 0+`` / ``0-`` accelerates it away from 0.

    ## Backends

    ``backend="analytic"`` (default) is the exact simulation above. ``backend="pymunk"``
    simulates a box ``2 R sin(alpha)`` by ``2 R cos(alpha)`` (``R = 3 g / (4 p^2)``) on a
    static floor in pymunk, with ``substeps`` physics steps per sample period (default
    ``ceil(dt / 5e-4 s)``, 20 at ``dt = 0.01`` s). Both shapes have elasticity 0 and the
    corners do not slide, so the solver's plastic corner impact gives Housner's
    restitution by itself: an explicit ``r`` raises ``ValueError`` with this backend. The
    ground acceleration is the d'Alembert pseudo-force ``-m u`` on the block (the floor
    does not move). Impacts are the sign changes of ``theta`` between substeps (the
    contact persists while the block rocks, so a ``begin`` callback would miss them),
    dated by interpolation; tip-over freezes the state at ``|theta| = alpha`` as above. See
    :class:`~impulsive_gym.envs.pymunk_sims.BlockSim`.

    ## Arguments

    ```python
    import gymnasium
    import impulsive_gym.envs  # registers the "impulsive/" ids

    env = gymnasium.make(
        "impulsive/RockingBlock-v0",
        p=2.0,  # frequency parameter [rad/s]
        alpha=0.25,  # slenderness angle [rad]
        r=None,  # restitution [-], None: Housner's 1 - 1.5 sin^2(alpha)
        g=9.81,  # gravity [m/s^2]
        rest_speed=1e-4,  # rest threshold [rad/s]
        u_max=5.0,  # ground acceleration bound [m/s^2]
        dt=0.01,  # sample period [s]
        noise="gaussian",
        noise_std=0.0,  # [rad]
        randomize={"alpha": (0.2, 0.3)},  # drawn at every reset
        render_mode="rgb_array",
    )
    ```

    See :class:`~impulsive_gym.envs.base.ImpulsiveEnv` and
    :class:`~impulsive_gym.envs.base.ForcedPlantEnv` for ``backend``, ``dt``, ``noise``,
    ``noise_std``, ``randomize``, ``render_mode`` and ``u_max``, and
    :class:`RockingBlockParams` for the physical parameters.

    ## Version History

    * v0: Initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    params_class = RockingBlockParams
    backends = ("analytic", "pymunk")
    default_dt = 0.01
    default_u_max = 5.0
    max_substep = 5e-4  # [s], pymunk backend
    params: RockingBlockParams

    # drawing constants [px]
    _FLOOR_Y = 290
    _HALF_DIAGONAL_PX = 100.0

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if self.backend == "pymunk":
            from .pymunk_sims import BlockSim

            BlockSim.check_params(self.nominal_params)
        self.theta = 0.0
        self.theta_dot = 0.0
        self.tipped = False
        self._event_buffer = event_buffer()  # the events of a step, from its kernel

    # ------------------------------------------------------------------ state

    def _reset_state(self, options: dict[str, Any]) -> None:
        unknown = set(options) - {"theta0", "theta_dot0"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; RockingBlockEnv accepts "
                "'theta0', 'theta_dot0' and 'params'"
            )
        alpha = self.params.alpha
        if "theta0" in options:
            theta0 = real_value("options['theta0']", options["theta0"], unit="rad")
            if not abs(theta0) < alpha:
                raise ValueError(
                    f"options['theta0'] must satisfy |theta0| < alpha = {alpha!r} [rad], "
                    f"actual value: {options['theta0']!r}"
                )
        else:
            magnitude = self.np_random.uniform(0.3 * alpha, 0.6 * alpha)
            sign = 1.0 if self.np_random.integers(2) else -1.0
            theta0 = float(sign * magnitude)
        theta_dot0 = real_value(
            "options['theta_dot0']", options.get("theta_dot0", 0.0), unit="rad/s"
        )
        self.theta = theta0
        self.theta_dot = theta_dot0
        self.tipped = False

    model_name = "rocking-block"

    def estimator_kwargs(self) -> dict[str, Any]:
        """The preset's known constants (see :meth:`ImpulsiveEnv.estimator_kwargs`)."""
        return {"alpha": self.params.alpha, "g": self.params.g}

    def estimands(self) -> dict[str, float]:
        """True values of the estimator's parameters (see :meth:`ImpulsiveEnv.estimands`)."""
        return {"p2": self.params.p**2}

    def _state_dict(self) -> dict[str, float]:
        return {"theta": self.theta, "theta_dot": self.theta_dot}

    def _true_output(self) -> float:
        return self.theta

    @property
    def uplift_threshold(self) -> float:
        """Ground acceleration ``g tan(alpha)`` [m/s^2] above which a block at rest uplifts."""
        return self.params.g * math.tan(self.params.alpha)

    # ------------------------------------------------------------------ dynamics

    def _advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate exactly over ``[t0, t1]`` with the ground acceleration ``u`` held.

        One call of :func:`~impulsive_gym.envs._taylor.block_period` (the kernel that the
        vector env runs on each copy): the flow on one side ``s`` of ``theta = 0`` is
        integrated by its Taylor series to the first of two events, the return to
        ``theta = 0`` (an impact) and ``|theta| = alpha`` (tip-over); the impact law, the
        rest rule and the uplift rule are applied at their instants and the integration
        restarts.
        """
        if self.tipped:
            return 0.0, True
        par = self.params
        while True:
            theta, theta_dot, tipped, n = block_period(
                self.theta,
                self.theta_dot,
                par.alpha,
                par.p,
                par.r,
                par.g,
                par.rest_speed,
                u,
                t0,
                t1,
                self._event_buffer,
            )
            if n <= len(self._event_buffer):
                break
            self._event_buffer = event_buffer(n)  # more events than it held: run again
        if n:
            for event in block_events(self._event_buffer, n):
                self._record(*event)
        self.theta, self.theta_dot, self.tipped = theta, theta_dot, tipped
        if tipped:
            return 0.0, True
        return self._reward(), False

    def _reward(self) -> float:
        """The reward of a step ending in the current state: ``1 - (theta/alpha)^2``, 0 tipped."""
        if self.tipped:
            return 0.0
        return 1.0 - (self.theta / self.params.alpha) ** 2

    def _make_pymunk_sim(self) -> Any:
        from .pymunk_sims import BlockSim

        return BlockSim(self)

    # ------------------------------------------------------------------ rendering

    def _draw(self, surf: Any, pygame: Any) -> None:
        from pygame import gfxdraw

        width, _ = self.screen_size
        floor_y = self._FLOOR_Y
        cx = width / 2
        alpha = self.params.alpha
        half_w = self._HALF_DIAGONAL_PX * math.sin(alpha)
        half_h = self._HALF_DIAGONAL_PX * math.cos(alpha)
        theta = self.theta
        # Pivot: right bottom corner for theta >= 0, left one for theta < 0; the block turns
        # clockwise on screen by theta about it (theta > 0: top moves right).
        side = 1.0 if theta >= 0 else -1.0
        pivot = (side * half_w, 0.0)
        c, s = math.cos(theta), math.sin(theta)
        corners = []
        for x, y in ((-half_w, 0.0), (half_w, 0.0), (half_w, 2 * half_h), (-half_w, 2 * half_h)):
            dx, dy = x - pivot[0], y - pivot[1]
            xr = pivot[0] + dx * c + dy * s  # clockwise rotation by theta (y up)
            yr = pivot[1] - dx * s + dy * c
            corners.append((round(cx + xr), round(floor_y - yr)))
        pygame.draw.line(surf, (0, 0, 0), (0, floor_y), (width, floor_y), 2)
        gfxdraw.filled_polygon(surf, corners, (70, 110, 200))
        gfxdraw.aapolygon(surf, corners, (20, 40, 90))
        pivot_px = (round(cx + pivot[0]), floor_y)
        gfxdraw.filled_circle(surf, *pivot_px, 3, (200, 30, 30))
        # Ground acceleration of the last period: an arrow under the floor, length
        # proportional to u / u_max (100 px at the bound), pointing the way the ground
        # accelerates.
        u = 0.0 if self.last_action is None else float(self.last_action)
        length = 100.0 * u / self.u_max
        y_arrow = floor_y + 35
        if abs(length) >= 2:
            tip_x = round(cx + length)
            pygame.draw.line(surf, (200, 30, 30), (round(cx), y_arrow), (tip_x, y_arrow), 3)
            head = -8 if length > 0 else 8
            gfxdraw.filled_trigon(
                surf,
                tip_x,
                y_arrow,
                tip_x + head,
                y_arrow - 5,
                tip_x + head,
                y_arrow + 5,
                (200, 30, 30),
            )
        gfxdraw.filled_circle(surf, round(cx), y_arrow, 3, (200, 30, 30))
