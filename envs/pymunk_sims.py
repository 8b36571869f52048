"""pymunk (Chipmunk2D) simulations of the mechanical plants, the ``backend="pymunk"`` envs.

Each simulation owns one :class:`pymunk.Space`, built from the env's true state when the
env is reset (so that no cached contact impulse or warm-started constraint survives an
episode), and advances it by ``env.substeps`` equal physics steps per sample period,
holding the input over the period as the analytic plants do. After every period it
writes the env's state attributes (``y``, ``v``, ``theta``, ...), so that the env's
observation, reward and ``info`` are computed exactly as for the analytic backend, and it
records the plant's events (``env.events``, ``info["switch_times"]``) from what the
physics did: contact callbacks, sign changes and velocity zeros, each instant refined
inside its substep.

Chipmunk2D's step, which sets the limits of these simulations: positions move with the
velocity of the previous step, contacts are found, the velocities are integrated (gravity
and the forces set for the step) and an iterative impulse solver enforces the contacts
and joints, a contact's bounce being its restitution times the normal velocity before the
step. A contact is therefore *soft*: it lasts at least one substep and lets the bodies
overlap by up to ``|v| h`` before the positional bias pushes them apart; an impact's
instant is known only to within a substep ``h = dt / substeps`` and is refined here by
the plant's free motion over that substep. These simulations are the model-mismatch data
of the estimators: the impulsive model holds only up to ``O(h)``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import pymunk

from .bouncing_ball import time_to_floor
from .friction_pendulum import slip_mode


def _world_transform(scale: float, x0: float, y0: float) -> pymunk.Transform:
    """World [m] to screen [px]: ``x_px = x0 + scale x``, ``y_px = y0 - scale y`` (y up)."""
    return pymunk.Transform(a=scale, b=0.0, c=0.0, d=-scale, tx=x0, ty=y0)


class PymunkSim:
    """Common machinery of the pymunk simulations: the space, the substep loop, drawing.

    Args:
        env: The env whose state the simulation starts from and writes back; its
            ``params``, ``dt`` and ``substeps`` fix the physics.
    """

    iterations: ClassVar[int] = 10  # Chipmunk solver iterations per step
    collision_slop: ClassVar[float] = 1e-6  # [m] overlap allowed before correction

    def __init__(self, env: Any) -> None:
        self.env = env
        self.substeps = int(env.substeps)
        self.h = env.dt / self.substeps  # [s], the physics step
        self.space = pymunk.Space()
        self.space.iterations = self.iterations
        self.space.collision_slop = self.collision_slop
        self._build()

    def _build(self) -> None:
        """Create the bodies, shapes and constraints from the env's true state."""
        raise NotImplementedError

    def advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate ``[t0, t1]`` with the input ``u`` held; return (reward, terminated)."""
        raise NotImplementedError

    def _transform(self) -> pymunk.Transform:
        """The world-to-screen transform of the current frame."""
        raise NotImplementedError

    def draw(self, surf: Any, pygame: Any) -> None:
        """Draw the space with pymunk's pygame utilities, then the plant's overlay."""
        from pymunk.pygame_util import DrawOptions

        options = DrawOptions(surf)
        options.transform = self._transform()
        options.flags = DrawOptions.DRAW_SHAPES | DrawOptions.DRAW_CONSTRAINTS
        self.space.debug_draw(options)
        self._overlay(surf, pygame)

    def _overlay(self, surf: Any, pygame: Any) -> None:
        """Draw what the space does not hold (the input, a target)."""

    def _input_arrow(self, surf: Any, pygame: Any, start: tuple[float, float], vertical: bool):
        """An arrow from ``start`` [px] of length ``60 px * u / u_max``, along y or x."""
        env = self.env
        u = 0.0 if env.last_action is None else float(env.last_action)
        length = 60.0 * u / env.u_max
        if abs(length) < 2:
            return
        x, y = start
        end = (x, y - length) if vertical else (x + length, y)
        pygame.draw.line(surf, (50, 90, 200), (round(x), round(y)), tuple(map(round, end)), 4)


class BallSim(PymunkSim):
    """The bouncing ball in pymunk: a circle falling on a static floor segment.

    The ball is a circle of radius :attr:`radius` [m] and mass ``m``; the env's height
    ``y`` is that of its lowest point. Gravity ``g`` is the space's; the force ``u`` [N] is
    set on the body at every substep (Chipmunk clears forces after each step). The
    restitution ``e`` is the product of the elasticities, ``e`` on the ball and 1 on the
    floor; friction is 0 on both, so the ball neither spins nor drifts. Impacts are the
    ``begin`` callbacks of ``space.on_collision``: each one with the ball moving down is an
    impact, dated by the exact flight parabola from the substep's start (the contact is
    found only after the overlap). As in the analytic plant, an impact whose rebound is
    slower than ``rest_speed``, or a contact that lasts while the ball is slower than that,
    leaves the ball resting (later touches are then not impacts) until it moves up faster
    than ``rest_speed`` (a ``"liftoff"``).
    """

    radius: ClassVar[float] = 0.05  # [m]

    def _build(self) -> None:
        env, p = self.env, self.env.params
        space = self.space
        space.gravity = (0.0, -p.g)
        body = pymunk.Body(p.m, pymunk.moment_for_circle(p.m, 0.0, self.radius))
        body.position = (0.0, env.y + self.radius)
        body.velocity = (0.0, env.v)
        ball = pymunk.Circle(body, self.radius)
        ball.elasticity = p.e
        ball.friction = 0.0
        ball.color = (204, 77, 77, 255)
        floor = pymunk.Segment(space.static_body, (-100.0, 0.0), (100.0, 0.0), 0.0)
        floor.elasticity = 1.0
        floor.friction = 0.0
        floor.color = (60, 60, 60, 255)
        space.add(body, ball, floor)
        space.on_collision(begin=self._begin, separate=self._separate)
        self.body = body
        self._touched = False  # a contact began in this substep
        self._contact = env.y == 0.0  # the ball touches the floor

    def _begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self._touched = self._contact = True

    def _separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self._contact = False

    def advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate ``[t0, t1]`` with the force ``u`` [N] held; return (reward, False)."""
        env, p, body = self.env, self.env.params, self.body
        a = -p.g + u / p.m  # [m/s^2], the free flight's acceleration
        h = (t1 - t0) / self.substeps
        for i in range(self.substeps):
            ts = t0 + i * h
            y_pre, v_pre = body.position.y - self.radius, body.velocity.y
            self._touched = False
            body.force = (0.0, u)
            self.space.step(h)
            y, v = body.position.y - self.radius, body.velocity.y
            if self._touched and v_pre < 0.0:
                if env.resting:
                    continue  # a resting ball's contact is not an impact
                tau = time_to_floor(max(y_pre, 0.0), v_pre, a)
                tau = h if tau is None else min(tau, h)
                before = {"y": 0.0, "v": v_pre + a * tau, "resting": 0.0}
                rest = v < p.rest_speed and a <= 0.0
                after = {"y": y, "v": v, "resting": float(rest)}
                env._record(ts + tau, "impact", before, after)
                if rest:
                    env.resting = True
                    env._record(ts + tau, "rest", after, after, impulsive=False)
            elif env.resting and v > p.rest_speed:
                env.resting = False
                state = {"y": y_pre, "v": v_pre, "resting": 1.0}
                env._record(ts, "liftoff", state, state, impulsive=False)
            elif not env.resting and self._contact and abs(v) < p.rest_speed and a <= 0.0:
                # The contact outlasted the rebound (shorter than a substep): at rest.
                env.resting = True
                state = {"y": y, "v": v, "resting": 1.0}
                env._record(ts + h, "rest", state, state, impulsive=False)
        env.y, env.v = body.position.y - self.radius, body.velocity.y
        return env._reward(u), False

    def _transform(self) -> pymunk.Transform:
        scale, floor_px = self.env._view()
        return _world_transform(scale, self.env.screen_size[0] / 2, floor_px)

    def _overlay(self, surf: Any, pygame: Any) -> None:
        env = self.env
        width = env.screen_size[0]
        scale, floor_px = env._view()
        env._draw_ground(surf, pygame)
        centre_px = floor_px - (env.y + self.radius) * scale
        self._input_arrow(surf, pygame, (width / 2 + 30, centre_px), vertical=True)


class BlockSim(PymunkSim):
    """The rocking block in pymunk: a box on a static floor, rocking on its corners.

    The block is a box ``2 R sin(alpha)`` wide and ``2 R cos(alpha)`` tall [m] with
    ``R = 3 g / (4 p^2)``, so that its rocking frequency parameter is ``p``, of unit mass
    (the motion does not depend on it). Both the block and the floor have elasticity 0,
    so an impact is perfectly plastic at the landing corner: the solver's angular-momentum
    balance then gives Housner's restitution ``1 - 1.5 sin^2(alpha)`` by itself, and an
    ``r`` given explicitly is refused (``ValueError``). The friction coefficient (product of the
    two shapes') is :attr:`friction`, far above what keeps the corners from sliding.

    The ground acceleration ``u`` [m/s^2] enters as the d'Alembert pseudo-force
    ``-m u`` (horizontal, at the centre of mass) in the floor's frame, set on the body at
    every substep; the floor itself stays still. ``theta`` is minus the body's angle
    (pymunk's angles are counter-clockwise). The contact arbiter persists while the block
    rocks from corner to corner, so impacts are found from the sign change of ``theta``
    between substeps (the landing corner touches down exactly then), dated by linear
    interpolation; a sign change slower than ``rest_speed`` is not an impact. An impact
    whose rebound is slower than ``rest_speed`` leaves the block resting until it turns
    faster than that again with a tilt beyond :attr:`lift_angle` (``"uplift"``). When
    ``|theta|`` reaches ``alpha`` the block tips over: the state is frozen there and the
    episode terminates, as in the analytic plant.
    """

    iterations = 30
    friction: ClassVar[float] = 10.0  # [-], block (the floor's is 1)
    # [rad] tilt beyond which a resting block has uplifted: the solver settles a new
    # contact within ~10 substeps, turning the block by up to 3e-7 rad meanwhile.
    lift_angle: ClassVar[float] = 1e-6

    @staticmethod
    def check_params(params: Any) -> None:
        """Refuse a restitution ``r`` given explicitly: the solver's impact fixes it."""
        if not getattr(params, "_r_from_housner", True):
            raise ValueError(
                "RockingBlockEnv(backend='pymunk') takes Housner's restitution "
                f"1 - 1.5 sin^2(alpha) = {1 - 1.5 * math.sin(params.alpha) ** 2!r} from the "
                "solver's plastic impact and cannot impose another; leave r=None, "
                f"actual value: r={params.r!r}"
            )

    def _build(self) -> None:
        env, p = self.env, self.env.params
        self.check_params(p)
        space = self.space
        space.gravity = (0.0, -p.g)
        self.R = 3.0 * p.g / (4.0 * p.p * p.p)  # [m], half-diagonal
        half_w, half_h = self.R * math.sin(p.alpha), self.R * math.cos(p.alpha)
        mass = 1.0
        body = pymunk.Body(mass, pymunk.moment_for_box(mass, (2 * half_w, 2 * half_h)))
        box = pymunk.Poly.create_box(body, (2 * half_w, 2 * half_h))
        box.elasticity = 0.0
        box.friction = self.friction
        box.color = (70, 110, 200, 255)
        floor = pymunk.Segment(space.static_body, (-100 * self.R, 0.0), (100 * self.R, 0.0), 0.0)
        floor.elasticity = 0.0
        floor.friction = 1.0
        floor.color = (0, 0, 0, 255)
        # The pose: rotated by theta (clockwise) about the pivot corner of its side.
        theta, theta_dot = env.theta, env.theta_dot
        side = 1.0 if (theta if theta != 0.0 else theta_dot) >= 0.0 else -1.0
        pivot = pymunk.Vec2d(side * half_w, 0.0)
        arm = pymunk.Vec2d(-side * half_w, half_h).rotated(-theta)  # pivot -> centre of mass
        body.angle = -theta
        body.position = pivot + arm
        body.angular_velocity = -theta_dot
        body.velocity = arm.perpendicular() * (-theta_dot)  # omega x arm
        space.add(body, box, floor)
        self.body = body
        self.mass = mass
        self.resting = theta == 0.0 and theta_dot == 0.0

    def advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate ``[t0, t1]`` with the ground acceleration ``u`` [m/s^2] held."""
        env, p, body = self.env, self.env.params, self.body
        if env.tipped:
            return 0.0, True
        h = (t1 - t0) / self.substeps
        for i in range(self.substeps):
            ts = t0 + i * h
            th_pre, w_pre = -body.angle, -body.angular_velocity
            body.force = (-self.mass * u, 0.0)
            self.space.step(h)
            th, w = -body.angle, -body.angular_velocity
            if abs(th) >= p.alpha:
                frac = (p.alpha - abs(th_pre)) / (abs(th) - abs(th_pre))
                env.theta, env.theta_dot = math.copysign(p.alpha, th), w
                env.tipped = True
                state = env._state_dict()
                env._record(ts + frac * h, "tip", state, state, impulsive=False)
                return 0.0, True
            if self.resting:
                if abs(w) > p.rest_speed and abs(th) > self.lift_angle:
                    self.resting = False
                    state = {"theta": th_pre, "theta_dot": w_pre}
                    env._record(ts, "uplift", state, state, impulsive=False)
            elif th_pre * th < 0.0 and abs(w_pre) >= p.rest_speed:
                t_imp = ts + h * th_pre / (th_pre - th)
                after = {"theta": th, "theta_dot": w}
                env._record(t_imp, "impact", {"theta": 0.0, "theta_dot": w_pre}, after)
                if abs(w) < p.rest_speed:
                    self.resting = True
                    env._record(t_imp, "rest", after, after, impulsive=False)
        env.theta, env.theta_dot = -body.angle, -body.angular_velocity
        return env._reward(), False

    def _transform(self) -> pymunk.Transform:
        env = self.env
        scale = env._HALF_DIAGONAL_PX / self.R
        return _world_transform(scale, env.screen_size[0] / 2, env._FLOOR_Y)

    def _overlay(self, surf: Any, pygame: Any) -> None:
        env = self.env
        width = env.screen_size[0]
        pygame.draw.line(surf, (0, 0, 0), (0, env._FLOOR_Y), (width, env._FLOOR_Y), 2)
        self._input_arrow(surf, pygame, (width / 2, env._FLOOR_Y + 35), vertical=False)


class PendulumSim(PymunkSim):
    """The friction pendulum in pymunk: a bob on a pivot joint, braked by a motor.

    The bob is a disc of mass ``m = 1`` kg and radius :attr:`bob_radius` [m] whose centre
    hangs ``l = 1`` m below a :class:`pymunk.PivotJoint`; its moment of inertia about the
    pivot is ``J = I_c + m l^2`` (``I_c = m r^2 / 2`` of the disc). The env's parameters
    are per unit inertia, so the space's gravity is ``a0 J / (m l)`` [m/s^2] (then
    ``m g l / J = a0``) and the input torque applied to the body is ``J u`` [N m].

    Dry friction is a :class:`pymunk.SimpleMotor` between the static body and the bob with
    rate 0, whose torque is limited to the Coulomb level of the direction at hand:
    ``max_force = J c1`` while the bob turns positively (counter-clockwise) and ``J c2``
    while it turns negatively; at rest the direction is that of the net drive
    ``u - a0 sin y``. The motor thus brakes a slipping bob by exactly the kinetic level and
    holds a stuck one while the drive lies in ``[-c2, c1]``: stick-slip comes out of the
    solver. Events, from the angular velocity ``w`` after each substep: a sign change is a
    ``"reversal"``; a slip that stops (``|w| <= eps``) is dated by the kinetic
    deceleration and classified by the env's stick-slip rule as a ``"reversal"`` or a
    ``"stick"``; a stuck bob that the step's new input sets slipping by the same rule is a
    ``"breakaway"`` at the step start (and one that moves faster than :attr:`slip_speed`
    otherwise, at the substep's start: the solver's drift of a stuck bob is far slower).
    A predicted slip may wait a few substeps at ``w = 0`` for the solver. The
    state's ``friction`` is the motor's last impulse over ``h J`` [rad/s^2].
    """

    iterations = 200  # the motor and the pivot converge slowly together (Gauss-Seidel)
    bob_radius: ClassVar[float] = 0.05  # [m]
    eps: ClassVar[float] = 1e-12  # [rad/s], |w| at or below it is rest
    slip_speed: ClassVar[float] = 1e-3  # [rad/s], unpredicted motion of a stuck bob

    def _build(self) -> None:
        env, p = self.env, self.env.params
        space = self.space
        mass, length = 1.0, 1.0
        inertia_c = pymunk.moment_for_circle(mass, 0.0, self.bob_radius)
        self.J = inertia_c + mass * length * length  # [kg m^2] about the pivot
        space.gravity = (0.0, -p.a0 * self.J / (mass * length))
        body = pymunk.Body(mass, inertia_c)
        body.angle = env.y
        body.position = (length * math.sin(env.y), -length * math.cos(env.y))
        body.angular_velocity = env.y_dot
        body.velocity = (length * env.y_dot * math.cos(env.y), length * env.y_dot * math.sin(env.y))
        bob = pymunk.Circle(body, self.bob_radius)
        bob.color = (204, 77, 77, 255)
        rod = pymunk.Segment(body, (0.0, 0.0), (0.0, length), 0.01)
        rod.sensor = True  # drawn only
        rod.color = (60, 60, 60, 255)
        pivot = pymunk.PivotJoint(space.static_body, body, (0.0, 0.0))
        self.motor = pymunk.SimpleMotor(space.static_body, body, 0.0)
        space.add(body, bob, rod, pivot, self.motor)
        self.body = body
        # A slip the stick-slip rule predicts that the solver has not started yet.
        self._awaiting = env.y_dot == 0.0 and env.mode != 0

    def _limit(self, w: float, tau: float) -> float:
        """The Coulomb level [rad/s^2] for angular velocity ``w`` and net drive ``tau``."""
        p = self.env.params
        direction = w if abs(w) > self.eps else tau
        return p.c1 if direction > 0.0 else p.c2

    def advance(self, u: float, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate ``[t0, t1]`` with the torque ``u`` [rad/s^2] held; return (reward, False)."""
        env, p, body = self.env, self.env.params, self.body
        h = (t1 - t0) / self.substeps
        if env.mode == 0:  # stuck at a step start: the new input decides, as analytic
            new = slip_mode(p, u - p.a0 * math.sin(body.angle))
            if new != 0:
                y, w = body.angle, body.angular_velocity
                self._switch(t0, "breakaway", new, y, w, y, w)
                self._awaiting = True
        for i in range(self.substeps):
            ts = t0 + i * h
            y_pre, w_pre = body.angle, body.angular_velocity
            tau = u - p.a0 * math.sin(y_pre)
            self.motor.max_force = self.J * self._limit(w_pre, tau)
            body.torque = self.J * u
            self.space.step(h)
            y, w = body.angle, body.angular_velocity
            s = 0 if abs(w) <= self.eps else (1 if w > 0.0 else -1)
            mode = env.mode
            if mode == 0:
                if abs(w) > self.slip_speed:
                    self._switch(ts, "breakaway", s, y_pre, w_pre, y, w)
                continue
            if s == mode:
                self._awaiting = False
            elif s == -mode:
                frac = w_pre / (w_pre - w) if w_pre * w < 0.0 else 0.0
                self._switch(ts + frac * h, "reversal", s, y_pre, w_pre, y, w)
                self._awaiting = False
            elif not self._awaiting:  # a slip came to rest in this substep
                decel = tau - p.c1 if mode > 0 else tau + p.c2
                frac = min(max(-w_pre / decel, 0.0), 1.0) if decel * w_pre < 0.0 else 1.0
                new = slip_mode(p, u - p.a0 * math.sin(y), exclude=mode)
                kind = "stick" if new == 0 else "reversal"
                self._switch(ts + frac * h, kind, new, y_pre, w_pre, y, w)
                self._awaiting = new != 0
        env.y, env.y_dot = body.angle, body.angular_velocity
        env.friction = self._friction(h)
        return env._reward(u), False

    def _friction(self, h: float) -> float:
        """The friction of the last substep per unit inertia [rad/s^2], from the motor."""
        return -self.motor.impulse / (h * self.J)

    def _switch(
        self, t: float, kind: str, mode: int, y_pre: float, w_pre: float, y: float, w: float
    ) -> None:
        env = self.env
        h = self.h
        before = {"y": y_pre, "y_dot": w_pre, "friction": env.friction}
        env.mode = mode
        env.friction = self._friction(h)
        after = {"y": y, "y_dot": w, "friction": env.friction}
        env._record(t, kind, before, after, impulsive=True)

    def _transform(self) -> pymunk.Transform:
        env = self.env
        width, height = env.screen_size
        return _world_transform(0.38 * min(width, height), width / 2, height / 2)

    def _overlay(self, surf: Any, pygame: Any) -> None:
        width, height = self.env.screen_size
        pygame.draw.circle(surf, (30, 30, 30), (width // 2, height // 2), 6)
        self._input_arrow(surf, pygame, (width / 2, height - 30), vertical=False)
