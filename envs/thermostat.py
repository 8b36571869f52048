"""The thermostat of the seed's Sec. 3.1: a hybrid automaton known only by its bands."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from .base import ImpulsiveEnv, PlantParams, real_value

NO_REQUEST, REQUEST_ON, REQUEST_OFF = 0, 1, 2
MAX_SWITCHES_PER_STEP = 10_000  # safety net; each dwell is bounded below by the band gap


@dataclasses.dataclass(frozen=True)
class ThermostatParams(PlantParams):
    """Physical parameters of the thermostat ``dy/dt = -a y + b q``.

    Attributes:
        a: Heat-loss rate [1/s], > 0 (the seed writes ``a = -1.3`` for the same plant with
            the opposite sign convention).
        b: Heating rate [K/s], > 0, with ``b / a > max1``: the heater's equilibrium
            ``b / a`` must lie above the lower edge of the off band, or the heater never
            turns off. The seed's value ``b = 5`` with ``a = 1.3`` gives ``b / a = 3.85 < 4``:
            its heater never reaches the upper band, so the default here is ``b = 6.5``
            (``b / a = 5``).
        min1: Lower edge of the band where the heater may turn on [K].
        min2: Upper edge of that band [K], ``min2 > 0`` (the heater-off equilibrium is 0).
        max1: Lower edge of the band where the heater may turn off [K], ``> min2``.
        max2: Upper edge of that band [K].
    """

    a: float = 1.3  # [1/s]
    b: float = 6.5  # [K/s]
    min1: float = 0.0  # [K]
    min2: float = 1.0  # [K]
    max1: float = 4.0  # [K]
    max2: float = 5.0  # [K]

    def _validate(self) -> None:
        self._require_positive("a", "b", "min2")
        if not self.min1 <= self.min2:
            self._fail("min1", f"<= min2 = {self.min2!r}")
        if not self.min2 < self.max1:
            self._fail("max1", f"> min2 = {self.min2!r}")
        if not self.max1 <= self.max2:
            self._fail("max2", f">= max1 = {self.max1!r}")
        if not self.b / self.a > self.max1:
            self._fail(
                "b",
                f"> a * max1 = {self.a * self.max1!r} (the heater's equilibrium b / a = "
                f"{self.b / self.a!r} never reaches the off band [{self.max1!r}, {self.max2!r}])",
            )

    @property
    def y_on(self) -> float:
        """Equilibrium temperature with the heater on, ``b / a`` [K]."""
        return self.b / self.a


class ThermostatEnv(ImpulsiveEnv):
    r"""A room heated through a thermostat whose switching rule is known only by bands.

    ## Description
    The non-deterministic hybrid automaton of the seed's Sec. 3.1 (Figure 1): the room
    temperature obeys ``dy/dt = -a y + b q`` with the heater ``q`` in {0, 1}. All that is
    known of the thermostat is that it turns the heater on somewhere in the band
    ``[min1, min2]`` and off somewhere in ``[max1, max2]``. In the seed's class (8),
    eq. (10)-(11): ``y'' + a y' = y_0 delta' - sum_j (-1)^j b delta(t - t_j)``, the
    switching instants ``t_j`` unknown. Between switches the temperature is the exact
    exponential; each switch instant is solved in closed form and may fall between
    samples.

    ## Action Space
    ``Discrete(3)``, a request to the thermostat, examined at the start of the step:

    | Num | Action                                                         |
    |-----|----------------------------------------------------------------|
    | 0   | no request: the automaton switches at its own drawn thresholds |
    | 1   | switch the heater on now (honoured while off and y in [min1, min2]) |
    | 2   | switch the heater off now (honoured while on and y in [max1, max2]) |

    A request outside its band, or for the state the heater is already in, is ignored.
    Anything but an integer 0, 1 or 2 raises ``ValueError``.

    ## Observation Space
    ``Box(2,)`` float32:

    | Num | Name         | Min  | Max | Unit |
    |-----|--------------|------|-----|------|
    | 0   | y (measured) | -inf | inf | K    |
    | 1   | t            | 0    | inf | s    |

    The heater state is not observed: it is what the estimators infer.

    ## Rewards
    Hold the setpoint ``y_ref`` [K] with few switches:
    ``reward = -dt (y - y_ref)^2 - switch_cost * n``, with ``y`` the true temperature at
    the end of the step and ``n`` the number of switches during the step.

    ## Starting State
    ``y_0 ~ U(min2, max1)`` K, heater on or off with probability 1/2;
    ``reset(options={"y0": ..., "q0": 0 or 1})`` sets them.

    ## Episode End
    The episode never terminates; the registered time limit is 1000 steps (20 s at the
    default ``dt = 0.02`` s, the seed's sampling period).

    ## Switching law
    With the heater off, ``y(t) = y_s e^{-a (t - t_s)}`` decays to 0; it turns on when
    ``y`` falls to a threshold drawn uniformly from ``[max(min1, 0), min2]`` when the
    heater turned off (the reachable part of the band), or at a granted request. With the
    heater on, ``y(t) = b/a + (y_s - b/a) e^{-a (t - t_s)}`` rises toward ``b/a``; it
    turns off at a threshold drawn uniformly from ``[max1, min(max2, b/a)]``. A threshold
    ``theta`` is reached after ``ln((y_s - y_eq) / (theta - y_eq)) / a`` seconds. Every
    switch is an impulsive event (``info["switch_times"]``, kinds ``"switch_on"`` and
    ``"switch_off"`` in ``env.unwrapped.events``).

    ## Arguments
    ```python
    import gymnasium as gym
    import impulsive_gym.envs  # registers the ids

    env = gym.make("impulsive/Thermostat-v0", a=1.3, b=6.5, min1=0.0, min2=1.0,
                   max1=4.0, max2=5.0, dt=0.02, noise_std=0.15, y_ref=2.5,
                   switch_cost=0.1, randomize={"a": (1.0, 1.6)})
    ```
    ``a``, ``b``, ``min1``, ``min2``, ``max1``, ``max2``: :class:`ThermostatParams`;
    ``y_ref`` [K], ``switch_cost`` [-]: the reward; ``dt``, ``noise``, ``noise_std``,
    ``randomize``, ``render_mode``: see :class:`~impulsive_gym.envs.base.ImpulsiveEnv`.
    The only backend is ``"analytic"``.

    ## Version History
    * v0: Initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    params_class = ThermostatParams
    params: ThermostatParams
    backends = ("analytic",)
    default_dt = 0.02
    screen_size = (240, 360)

    def __init__(self, *, y_ref: float = 2.5, switch_cost: float = 0.1, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.y_ref = real_value("y_ref", y_ref, unit="K")
        self.switch_cost = real_value("switch_cost", switch_cost, low=0.0)
        self.action_space = spaces.Discrete(3)
        self.observation_space = spaces.Box(
            low=np.array([-np.inf, 0.0], dtype=np.float32),
            high=np.array([np.inf, np.inf], dtype=np.float32),
            dtype=np.float32,
        )
        self.y = 0.0
        self.q = 0
        self.threshold = 0.0
        self.seg_t = 0.0
        self.seg_y = 0.0

    # ------------------------------------------------------------------ simulation

    def _reset_state(self, options: dict[str, Any]) -> None:
        y0 = options.pop("y0", None)
        q0 = options.pop("q0", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; known: y0, q0, params")
        p = self.params
        if y0 is None:
            y0 = float(self.np_random.uniform(p.min2, p.max1))
        y0 = real_value("options['y0']", y0, unit="K")
        if q0 is None:
            q0 = int(self.np_random.integers(2))
        if q0 not in (0, 1) or isinstance(q0, bool):
            raise ValueError(f"options['q0'] must be 0 or 1, actual value: {q0!r}")
        self.y, self.q = float(y0), int(q0)
        self.seg_t, self.seg_y = 0.0, self.y  # start of the current exponential segment
        self._draw_threshold()

    def _draw_threshold(self) -> None:
        """Draw the automaton's next switching threshold inside the reachable band."""
        p = self.params
        if self.q:
            self.threshold = float(self.np_random.uniform(p.max1, min(p.max2, p.y_on)))
        else:
            self.threshold = float(self.np_random.uniform(max(p.min1, 0.0), p.min2))

    model_name = "thermostat"

    def estimands(self) -> dict[str, float]:
        """True values of the estimator's parameters (see :meth:`ImpulsiveEnv.estimands`)."""
        return {"a": self.params.a}

    def _state_dict(self) -> dict[str, float]:
        return {"y": self.y, "q": float(self.q)}

    def _true_output(self) -> float:
        return self.y

    def _y_at(self, t: float) -> float:
        """Closed-form temperature at ``t`` [s] on the current segment [K]."""
        p = self.params
        y_eq = p.y_on if self.q else 0.0
        return y_eq + (self.seg_y - y_eq) * math.exp(-p.a * (t - self.seg_t))

    def _switch_time(self) -> float:
        """Closed-form instant [s] at which the current segment reaches the threshold.

        ``inf`` if it never does; the segment start if it starts past the threshold.
        """
        p = self.params
        y_eq = p.y_on if self.q else 0.0
        gap_now, gap_thr = self.seg_y - y_eq, self.threshold - y_eq
        if gap_now * gap_thr <= 0.0 or abs(gap_thr) >= abs(gap_now):
            # Already past the threshold (or exactly on it): switch now. A threshold on the
            # equilibrium itself is never reached.
            return self.seg_t if gap_thr != 0.0 else math.inf
        return self.seg_t + math.log(gap_now / gap_thr) / p.a

    def _switch(self, t: float, y: float, requested: bool) -> None:
        before = {"y": y, "q": float(self.q)}
        self.q = 1 - self.q
        self.seg_t, self.seg_y, self.y = t, y, y
        after = {**self._state_dict(), "requested": float(requested)}
        self._record(t, "switch_on" if self.q else "switch_off", before, after)
        self._draw_threshold()

    def _advance(self, u: int, t0: float, t1: float) -> tuple[float, bool]:
        # Every value is computed from the start (seg_t, seg_y) of its exponential segment,
        # never by stepping, so no rounding accumulates and the switch instants do not
        # depend on the sample period.
        p = self.params
        n_before = len(self.events)
        if (u == REQUEST_ON and not self.q and p.min1 <= self.y <= p.min2) or (
            u == REQUEST_OFF and self.q and p.max1 <= self.y <= p.max2
        ):
            self._switch(t0, self.y, requested=True)
        for _ in range(MAX_SWITCHES_PER_STEP):
            t_switch = self._switch_time()
            if not t_switch < t1:
                break
            # At the switch y(t) is the threshold, exactly.
            self._switch(t_switch, self.threshold, requested=False)
        else:  # pragma: no cover - the band gap bounds the dwell time from below
            raise RuntimeError(f"more than {MAX_SWITCHES_PER_STEP} switches in one step at t={t0}")
        self.y = self._y_at(t1)
        n_switches = len(self.events) - n_before
        reward = -self.dt * (self.y - self.y_ref) ** 2 - self.switch_cost * n_switches
        return reward, False

    # ------------------------------------------------------------------ rendering

    def _get_obs(self, y_measured: float) -> np.ndarray:
        return np.array([y_measured, self.t], dtype=np.float32)

    def _draw(self, surf: Any, pygame: Any) -> None:
        width, height = self.screen_size
        p = self.params
        y_lo, y_hi = min(p.min1, 0.0) - 0.5, max(p.max2, p.y_on) + 0.5
        top, bottom = 20, height - 20

        def px(y: float) -> int:
            frac = (min(max(y, y_lo), y_hi) - y_lo) / (y_hi - y_lo)
            return int(bottom - frac * (bottom - top))

        x0, x1 = width // 2 - 25, width // 2 + 25
        pygame.draw.rect(surf, (190, 210, 245), (x0 - 15, px(p.min2), 80, px(p.min1) - px(p.min2)))
        pygame.draw.rect(surf, (245, 200, 190), (x0 - 15, px(p.max2), 80, px(p.max1) - px(p.max2)))
        pygame.draw.rect(surf, (80, 80, 80), (x0, top, x1 - x0, bottom - top), 2)
        pygame.draw.rect(
            surf, (204, 77, 77), (x0 + 3, px(self.y), x1 - x0 - 6, bottom - px(self.y))
        )
        pygame.draw.line(
            surf, (60, 140, 60), (x0 - 20, px(self.y_ref)), (x1 + 20, px(self.y_ref)), 2
        )
        heater = (230, 120, 0) if self.q else (170, 170, 170)
        pygame.draw.circle(surf, heater, (width - 30, 30), 14)
