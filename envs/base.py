"""Shared machinery of the impulsive plants: parameters, noise, actions, events, rendering.

Every plant of this package follows one time convention, written here once:

* Samples are taken at ``t_k = k * dt`` [s], ``k = 0, 1, ...``; ``reset`` returns the
  sample at ``t_0 = 0`` and the ``k``-th call to ``step`` returns the sample at ``t_k``.
* The action given to ``step`` is held constant (zero-order hold) over
  ``[t_{k-1}, t_k)``.
* Between samples the plant is simulated exactly: every impact or switch inside the
  interval is located (in closed form where one exists, otherwise by Newton's method on
  the flow's Taylor series, :mod:`._taylor`) and applied at its own instant, so it may
  fall between samples.
* The measured output is the true output plus measurement noise from a generator seeded
  at ``reset`` by the env's ``np_random`` (:class:`NoiseStream`); the true output, state
  and parameters are returned in ``info`` so that estimators can be scored.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import DependencyNotInstalled

NOISE_KINDS = ("gaussian", "uniform")
BACKENDS = ("analytic", "pymunk")
NOISE_BLOCK = 256  # noise samples drawn at a time by a NoiseStream


class NoiseStream:
    """The measurement noise of one episode: a generator of its own, drawn in blocks.

    The noise has its own generator, seeded at ``reset`` by one draw from the env's
    ``np_random``, so that the draws a plant makes inside an episode (the thermostat's
    thresholds) and the noise do not interleave in one stream: the noise can then be
    drawn :data:`NOISE_BLOCK` samples at a time, here and in the vector envs
    (:mod:`.vector`), with the same values as one draw per sample.

    Args:
        rng: The env's ``np_random`` (one integer is drawn from it).
        kind: ``"gaussian"`` or ``"uniform"``.
        std: Standard deviation of the noise, in the output's units (> 0).
    """

    def __init__(self, rng: np.random.Generator, kind: str, std: float) -> None:
        self.rng = np.random.Generator(np.random.PCG64(int(rng.integers(2**63))))
        self.kind = kind
        self.std = std
        self.half_width = math.sqrt(3.0) * std
        self.values = self.draw()
        self.pos = 0

    def draw(self) -> np.ndarray:
        """The next :data:`NOISE_BLOCK` noise samples, in the output's units."""
        if self.kind == "gaussian":
            return self.std * self.rng.standard_normal(NOISE_BLOCK)
        return self.rng.uniform(-self.half_width, self.half_width, NOISE_BLOCK)

    def next(self) -> float:
        """One noise sample."""
        if self.pos == NOISE_BLOCK:
            self.values = self.draw()
            self.pos = 0
        self.pos += 1
        return float(self.values[self.pos - 1])


class Event(NamedTuple):
    """One true event of a plant: an impact, a switch, a stick or a lift-off.

    Attributes:
        t: Instant of the event [s].
        kind: What happened (``"impact"``, ``"switch_on"``, ``"stick"``, ...).
        before: True state just before the event (keys as in ``info["state"]``).
        after: True state just after the event.
        impulsive: Whether the event is a switching instant in the sense of the seed's
            class (8), i.e. whether it is reported in ``info["switch_times"]``.
    """

    t: float
    kind: str
    before: dict[str, float]
    after: dict[str, float]
    impulsive: bool = True


# --------------------------------------------------------------------------- checks


def real_value(
    label: str, value: Any, *, low: float | None = None, low_open: bool = False, unit: str = ""
) -> float:
    """``value`` as a float if it is a finite real number (above ``low``), else ``ValueError``.

    Args:
        label: How the error names the value, e.g. ``"dt"`` or ``"options['y0']"``.
        value: The value to check (``bool`` is refused although it is an ``int``).
        low: Optional lower bound.
        low_open: Whether the bound itself is excluded.
        unit: Unit for the message, e.g. ``"s"``.
    """
    ok = (
        not isinstance(value, bool)
        and isinstance(value, int | float | np.integer | np.floating)
        and math.isfinite(value)
    )
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if not ok:
        bound = "" if low is None else f" {'>' if low_open else '>='} {low:g}"
        unit_text = f" [{unit}]" if unit else ""
        raise ValueError(
            f"{label} must be a finite number{bound}{unit_text}, actual value: {value!r}"
        )
    return float(value)


# --------------------------------------------------------------------------- parameters


@dataclasses.dataclass(frozen=True)
class PlantParams:
    """Base of the frozen, validated parameter dataclasses of the plants.

    Subclasses declare float fields with SI units in comments and implement
    :meth:`_validate`, using the ``_require_*`` helpers so that every error is a
    ``ValueError`` that names the field and the bad value.
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                value = real_value(f"{type(self).__name__}.{f.name}", value)
                object.__setattr__(self, f.name, value)
        self._validate()

    def _validate(self) -> None:
        """Check the relations between fields; raise ``ValueError`` on failure."""

    def _fail(self, name: str, requirement: str) -> None:
        raise ValueError(
            f"{type(self).__name__}.{name} must be {requirement}, "
            f"actual value: {getattr(self, name)!r}"
        )

    def _require_positive(self, *names: str) -> None:
        for name in names:
            if not getattr(self, name) > 0:
                self._fail(name, "> 0")

    def _require_in(
        self, name: str, low: float, high: float, *, low_open: bool = False, high_open: bool = False
    ) -> None:
        value = getattr(self, name)
        ok_low = value > low if low_open else value >= low
        ok_high = value < high if high_open else value <= high
        if not (ok_low and ok_high):
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
            self._fail(name, f"in {interval}")

    def as_dict(self) -> dict[str, float]:
        """The parameters as a plain ``{name: value}`` dict (JSON-serialisable)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def replace(self, **changes: float) -> PlantParams:
        """A copy with some fields changed, validated again."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of the parameters, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))


def _check_randomize(
    params_class: type[PlantParams], nominal: PlantParams, randomize: Mapping[str, Any] | None
) -> dict[str, tuple[float, float]]:
    """Validate ``randomize = {name: (low, high)}`` against a parameter class."""
    if randomize is None:
        return {}
    if not isinstance(randomize, Mapping):
        raise ValueError(
            "randomize must be a mapping {parameter name: (low, high)}, "
            f"actual value: {randomize!r}"
        )
    names = params_class.field_names()
    ranges: dict[str, tuple[float, float]] = {}
    for name, bounds in randomize.items():
        if name not in names:
            raise ValueError(
                f"randomize names an unknown parameter {name!r}; "
                f"the parameters of {params_class.__name__} are {list(names)}"
            )
        try:
            low, high = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(
                f"randomize[{name!r}] must be a pair (low, high), actual value: {bounds!r}"
            ) from None
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(
                f"randomize[{name!r}] must be finite with low <= high, actual value: {bounds!r}"
            )
        ranges[name] = (low, high)
    # Both corners must be valid parameter sets; the draws lie between them.
    if ranges:
        nominal.replace(**{n: lo for n, (lo, _) in ranges.items()})
        nominal.replace(**{n: hi for n, (_, hi) in ranges.items()})
    return ranges


# --------------------------------------------------------------------------------- env


class ImpulsiveEnv(gym.Env[np.ndarray, Any]):
    """Base class of the impulsive plants (see the module docstring for the time convention).

    Subclasses set the class attributes, build their spaces in ``__init__`` after calling
    ``super().__init__``, and implement :meth:`_reset_state`, :meth:`_advance`,
    :meth:`_true_output`, :meth:`_state_dict`, :meth:`_get_obs` and :meth:`_draw`.

    Args:
        backend: ``"analytic"`` (exact event-driven simulation) or, for the mechanical
            plants, ``"pymunk"`` (a rigid-body simulation in pymunk/Chipmunk2D with soft,
            one-substep contacts; see the env's *Backends* section).
        dt: Sample period [s]; ``None`` takes the plant's default.
        substeps: pymunk physics steps per sample period (an int >= 1); ``None`` takes
            ``ceil(dt / max_substep)`` with the plant's ``max_substep`` [s]. Only for
            ``backend="pymunk"``: the analytic simulation has no time step.
        noise: ``"gaussian"`` or ``"uniform"`` measurement noise on the output.
        noise_std: Standard deviation of the measurement noise, in the output's units.
            Uniform noise of standard deviation ``s`` is drawn on ``[-sqrt(3) s, sqrt(3) s]``
            (the seed's "+/- 4 % max(y)" is ``noise="uniform"``,
            ``noise_std = 0.04 max|y| / sqrt(3)``).
        randomize: ``{parameter name: (low, high)}``; each listed parameter is drawn
            uniformly from its range at every ``reset`` (from ``np_random``), the others keep
            their nominal value.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        **params: The physical parameters of the plant, by name.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    params_class: ClassVar[type[PlantParams]]
    backends: ClassVar[tuple[str, ...]] = ("analytic",)
    default_dt: ClassVar[float] = 0.01
    max_substep: ClassVar[float] = 1e-3  # [s], the pymunk backend's default step bound
    screen_size: ClassVar[tuple[int, int]] = (480, 360)

    def __init__(
        self,
        *,
        backend: str = "analytic",
        dt: float | None = None,
        substeps: int | None = None,
        noise: str = "gaussian",
        noise_std: float = 0.0,
        randomize: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        **params: float,
    ) -> None:
        name = type(self).__name__
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, actual value: {backend!r}")
        if backend not in self.backends:
            raise ValueError(
                f"{name} has no {backend!r} backend (available: "
                f"{', '.join(map(repr, self.backends))}), actual value: {backend!r}"
            )
        self.backend = backend
        self.dt = real_value(
            "dt", self.default_dt if dt is None else dt, low=0.0, low_open=True, unit="s"
        )
        if substeps is not None and backend != "pymunk":
            raise ValueError(
                f"substeps applies to backend='pymunk' only ({name} has backend={backend!r}), "
                f"actual value: {substeps!r}"
            )
        if backend == "pymunk":
            if substeps is None:
                substeps = max(1, math.ceil(self.dt / self.max_substep - 1e-9))
            if (
                isinstance(substeps, bool)
                or not isinstance(substeps, int | np.integer)
                or substeps < 1
            ):
                raise ValueError(f"substeps must be an integer >= 1, actual value: {substeps!r}")
        self.substeps = None if substeps is None else int(substeps)
        self._sim: Any = None  # the pymunk simulation of the episode (backend="pymunk")
        if noise not in NOISE_KINDS:
            raise ValueError(f"noise must be one of {NOISE_KINDS}, actual value: {noise!r}")
        self.noise = noise
        self.noise_std = real_value("noise_std", noise_std, low=0.0)
        unknown = set(params) - set(self.params_class.field_names())
        if unknown:
            raise TypeError(
                f"{name} got unknown keyword argument(s) {sorted(unknown)}; its physical "
                f"parameters are {list(self.params_class.field_names())}"
            )
        self.nominal_params = self.params_class(**params)
        self.randomize = _check_randomize(self.params_class, self.nominal_params, randomize)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"actual value: {render_mode!r}"
            )
        self.render_mode = render_mode
        self.params = self.nominal_params
        self._params_dict = self.params.as_dict()
        self.k = 0
        self.t = 0.0
        self.events: list[Event] = []
        self.last_action: Any = None
        self._y_true = 0.0
        self._y_measured = 0.0
        self._noise: NoiseStream | None = None
        self._screen = None
        self._clock = None

    # ------------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw the parameters and the initial state; return the first sample.

        Args:
            seed: Seed of ``np_random``.
            options: Plant-specific initial state (see the env's *Starting State*) and
                ``"params"``: a mapping of parameter values to use for this episode,
                overriding both the nominal values and the randomisation.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        params = self.nominal_params
        if self.randomize:
            draws = {
                n: float(self.np_random.uniform(lo, hi)) for n, (lo, hi) in self.randomize.items()
            }
            params = params.replace(**draws)
        if "params" in options:
            overrides = options.pop("params")
            if not isinstance(overrides, Mapping):
                raise ValueError(
                    f"options['params'] must be a mapping, actual value: {overrides!r}"
                )
            unknown = set(overrides) - set(self.params_class.field_names())
            if unknown:
                raise ValueError(
                    f"options['params'] names unknown parameter(s) {sorted(unknown)}; "
                    f"known: {list(self.params_class.field_names())}"
                )
            params = params.replace(**overrides)
        self.params = params
        self._params_dict = params.as_dict()
        self.k = 0
        self.t = 0.0
        self.events = []
        self.last_action = None
        self._reset_state(options)
        self._noise = (
            NoiseStream(self.np_random, self.noise, self.noise_std) if self.noise_std > 0 else None
        )
        if self.backend == "pymunk":
            self._sim = self._make_pymunk_sim()  # a fresh Space: no cached impulses survive
        self._y_true = self._true_output()
        self._y_measured = self._measure(self._y_true)
        obs = self._get_obs(self._y_measured)
        if self.render_mode == "human":
            self.render()
        return obs, self._info([], 0.0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` over one sample period and return the next sample."""
        u = self._check_action(action)
        t0 = self.t
        t1 = (self.k + 1) * self.dt
        n_before = len(self.events)
        advance = self._advance if self._sim is None else self._sim.advance
        reward, terminated = advance(u, t0, t1)
        self.k += 1
        self.t = t1
        self.last_action = u
        self._y_true = self._true_output()
        self._y_measured = self._measure(self._y_true)
        obs = self._get_obs(self._y_measured)
        events = self.events
        switch_times = (
            [e.t for e in events[n_before:] if e.impulsive] if len(events) > n_before else []
        )
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), bool(terminated), False, self._info(switch_times, u)

    def render(self) -> np.ndarray | None:
        """Draw the scene; an ``(H, W, 3)`` uint8 array for ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                "You can specify the render_mode at initialization, "
                f'e.g. gym.make("{self.spec.id if self.spec else "..."}", render_mode="rgb_array")'
            )
            return None
        try:
            import pygame
        except ImportError as e:
            raise DependencyNotInstalled(
                'pygame is not installed, run `pip install "impulsive-gym[render]"`'
            ) from e
        width, height = self.screen_size
        if self._screen is None:
            if self.render_mode == "human":
                pygame.display.init()
                self._screen = pygame.display.set_mode((width, height))
            else:
                self._screen = pygame.Surface((width, height))
        if self._clock is None:
            self._clock = pygame.time.Clock()
        surf = pygame.Surface((width, height))
        surf.fill((255, 255, 255))
        if self._sim is None:
            self._draw(surf, pygame)
        else:
            self._sim.draw(surf, pygame)
        self._screen.blit(surf, (0, 0))
        if self.render_mode == "human":
            pygame.event.pump()
            self._clock.tick(self.metadata["render_fps"])
            pygame.display.flip()
            return None
        return np.transpose(np.array(pygame.surfarray.pixels3d(self._screen)), axes=(1, 0, 2))

    def close(self) -> None:
        """Close the pygame window, if one was opened."""
        if self._screen is not None and self.render_mode == "human":
            import pygame

            pygame.display.quit()
        self._y_true = 0.0
        self._y_measured = 0.0
        self._screen = None
        self._clock = None

    # ------------------------------------------------------------------ helpers

    @property
    def switch_times(self) -> list[float]:
        """All true switching/impact instants since the last reset [s]."""
        return [e.t for e in self.events if e.impulsive]

    def _measure(self, y: float) -> float:
        """Measured output: the true output plus the episode's noise (:class:`NoiseStream`)."""
        if self._noise is None:
            return y
        return y + self._noise.next()

    def _info(self, switch_times: list[float], u: Any) -> dict[str, Any]:
        return {
            "t": self.t,
            "params": dict(self._params_dict),
            "switch_times": switch_times,
            "state": self._state_dict(),
            "y_true": self._y_true,
            "y_measured": self._y_measured,
            "input": u,
        }

    def _check_action(self, action: Any) -> Any:
        """Validate an action; return the value the plant applies (see ``## Action Space``)."""
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            arr = np.asarray(action)
            if arr.shape not in ((), (1,)):
                raise ValueError(
                    f"action must be a scalar integer in [0, {space.n - 1}], "
                    f"actual value: {action!r} (shape {arr.shape})"
                )
            value = arr.reshape(()).item()
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"action must be finite, actual value: {action!r}")
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or value != int(value)
                or not 0 <= value < space.n
            ):
                raise ValueError(
                    f"action must be an integer in [0, {space.n - 1}], actual value: {action!r}"
                )
            return int(value)
        assert isinstance(space, spaces.Box)
        if (
            type(action) is np.ndarray
            and action.shape == (1,)
            and action.dtype.kind == "f"
            and space.shape == (1,)
        ):  # the usual case, without numpy's per-call overhead (the same values)
            x = float(action[0])
            if not math.isfinite(x):
                raise ValueError(f"action must be finite, actual value: {action!r}")
            low, high = float(space.low[0]), float(space.high[0])
            return low if x < low else high if x > high else x
        try:
            arr = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be a real array, actual value: {action!r}") from None
        if arr.shape == ():
            arr = arr.reshape(space.shape)
        if arr.shape != space.shape:
            raise ValueError(
                f"action must have shape {space.shape}, actual value: {action!r} "
                f"(shape {arr.shape})"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"action must be finite, actual value: {action!r}")
        # Out-of-bounds actions saturate: the actuator delivers at most its bound.
        return float(np.clip(arr, space.low.astype(np.float64), space.high.astype(np.float64))[0])

    def _record(
        self,
        t: float,
        kind: str,
        before: dict[str, float],
        after: dict[str, float],
        impulsive: bool = True,
    ) -> None:
        self.events.append(Event(float(t), kind, dict(before), dict(after), impulsive))

    # ------------------------------------------------------------------ to implement

    # ------------------------------------------------------------------ estimation

    model_name: ClassVar[str | None] = None  # the estimator preset (estimators.MODELS)

    def estimator_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the plant's estimator preset beyond its name and ``dt``.

        The known constants of the current episode's parameters (e.g. the block's
        ``alpha`` and ``g``); see :func:`impulsive_gym.estimators.make_estimator`.
        """
        return {}

    def estimands(self) -> dict[str, float]:
        """True values of the preset estimator's parameters in this episode (its names)."""
        raise NotImplementedError

    def _reset_state(self, options: dict[str, Any]) -> None:
        """Set the initial true state from ``options`` or draws from ``np_random``."""
        raise NotImplementedError

    def _advance(self, u: Any, t0: float, t1: float) -> tuple[float, bool]:
        """Simulate exactly from ``t0`` to ``t1`` with input ``u``; return (reward, terminated)."""
        raise NotImplementedError

    def _true_output(self) -> float:
        """The noise-free measured output ``y`` of the current state."""
        raise NotImplementedError

    def _state_dict(self) -> dict[str, float]:
        """The true state as ``{name: value}``."""
        raise NotImplementedError

    def _get_obs(self, y_measured: float) -> np.ndarray:
        """The float32 observation built from the measured output."""
        raise NotImplementedError

    def _draw(self, surf: Any, pygame: Any) -> None:
        """Draw the current scene on a pygame ``Surface`` of size ``screen_size``."""
        raise NotImplementedError

    def _make_pymunk_sim(self) -> Any:
        """A new pymunk simulation started from the current true state (pymunk backends)."""
        raise NotImplementedError


class ForcedPlantEnv(ImpulsiveEnv):
    """An impulsive plant driven by one bounded, continuous input (the mechanical plants).

    Action: the *normalised* input ``a`` in ``Box(-1, 1, (1,), float32)``; the plant
    applies ``u = u_max * a`` in the input's physical units (``info["input"]`` reports
    ``u``). A scalar is accepted too. Non-finite or wrongly shaped actions raise
    ``ValueError``; finite actions outside ``[-1, 1]`` are clipped to it (the actuator
    saturates at ``u_max``).

    Observation: ``[y_measured, u_last, t]`` as float32, where ``u_last`` is the physical
    input applied over the last sample period (0 after ``reset``) and ``t`` the time [s]:
    the estimators need the input that drove the output, and the time makes the
    finite-horizon control task Markov in its clock.

    Args:
        u_max: Bound of the physical input, in its units (> 0).
        **kwargs: Passed to :class:`ImpulsiveEnv`.
    """

    default_u_max: ClassVar[float] = 1.0

    def __init__(self, *, u_max: float | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.u_max = real_value(
            "u_max", self.default_u_max if u_max is None else u_max, low=0.0, low_open=True
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(
            low=np.array([-np.inf, -self.u_max, 0.0], dtype=np.float32),
            high=np.array([np.inf, self.u_max, np.inf], dtype=np.float32),
            dtype=np.float32,
        )

    def _check_action(self, action: Any) -> float:
        return self.u_max * super()._check_action(action)

    def _get_obs(self, y_measured: float) -> np.ndarray:
        u_last = 0.0 if self.last_action is None else self.last_action
        return np.array([y_measured, u_last, self.t], dtype=np.float32)
