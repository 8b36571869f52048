"""Stage 1 on a stream: the annihilation estimate and the switch instants, sample by sample.

:class:`OnlineIdentifier` is what an env wrapper runs inside the loop: each sample
updates the annihilation estimator (seed Sec. 2-4, eq. 26-28 and 41-42: the same numbers
as its batch ``run``) and a switch detector, which reports each instant once its window
has passed:

* thermostat and ball: the matched filter on the ``alpha = 1`` residual
  (:class:`~.switching.OnlineSwitchDetector`), which needs the model's coefficients; it
  starts once the output has moved and every relative standard error is below
  :data:`DETECT_RTOL`, with those coefficients and the noise std estimated from the
  samples so far, replays them, and then follows the stream;
* rocking block and friction pendulum, whose switches the model itself places
  (``theta = 0``; ``y' = 0``, eq. 36): :class:`OnlineEventDetector`, the significant sign
  changes of a local mean or slope over a quarter of the dwell bound.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .annihilation import AnnihilationEstimator, Estimate
from .presets import DEFAULT_DWELL, MODELS, make_estimator
from .switching import (
    DEFAULT_THRESHOLD,
    OnlineSwitchDetector,
    _crossings,
    estimate_noise_std,
)

# Models whose switches are events of their own output (as in :mod:`.identify`).
EVENT_KINDS = {"friction-pendulum": "extremum", "rocking-block": "zero"}
NOISE_WINDOW = 4096  # samples behind the noise estimate of the event detector
GATE_MIN_SAMPLES = 200  # samples before the motion gate may open (its noise estimate)
# The matched filter starts once every relative standard error is below this: its
# threshold is in noise stds, so coefficients within ~10 % only cost a little score.
DETECT_RTOL = 0.1
GATE_THRESHOLD = 6.0  # stds of the local slope that count as motion
_NONE = np.array([])  # no instant decided (shared: never written to)
_NONE.flags.writeable = False


class OnlineEventDetector:
    """Significant sign changes of ``y`` (``"zero"``) or of ``y'`` (``"extremum"``), online.

    The streaming form of :func:`~.switching.level_crossings` and
    :func:`~.switching.velocity_reversals`: positions are decided in blocks of half a
    window once the local fit around them is complete, and an instant is reported as
    soon as the sign on its far side is significant. With ``noise_std`` given the
    instants are those of the batch functions on the same samples (tested); without it,
    the noise std is re-estimated from the last :data:`NOISE_WINDOW` samples at each
    block and the whole record is scanned again at that level, of which only the
    instants after the last one reported are new (a block costs O(n): the record is
    rescanned, not only its new positions).

    Args:
        kind: ``"zero"`` or ``"extremum"``.
        dt: Sample period [s].
        half_window: Half-width of the local fit [s].
        noise_std: Noise std of ``y``, or None to estimate it from the stream.
        threshold: Significance on each side, in stds.
    """

    def __init__(self, kind, dt, half_window, *, noise_std=None, threshold=DEFAULT_THRESHOLD):
        if kind not in ("zero", "extremum"):
            raise ValueError(f"kind must be 'zero' or 'extremum', actual value: {kind!r}")
        self.kind, self.dt = kind, float(dt)
        self.L = max(2, round(half_window / dt))
        self.first = 2 * self.L + 1  # the first decision's sample count
        self.every = max(1, self.L // 2)  # samples between decisions
        self.half_window = float(half_window)
        self.noise_std = None if noise_std is None else float(noise_std)
        self.threshold = float(threshold)
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.y: list[float] = []
        self.reported: list[float] = []

    def update(self, y) -> np.ndarray:
        """Add samples; return the instants [s, from the first sample] they decided."""
        if isinstance(y, float):
            self.y.append(y)
        else:
            self.y.extend(np.atleast_1d(np.asarray(y, dtype=np.float64)).tolist())
        if not self.due(len(self.y)):
            return _NONE
        return self.decide(np.asarray(self.y))

    def due(self, n: int) -> bool:
        """Whether the detector decides at its ``n``-th sample (a block boundary)."""
        return n >= self.first and (n - self.first) % self.every == 0

    def finish(self) -> np.ndarray:
        """Instants decided by the last samples."""
        return self.decide(np.asarray(self.y)) if len(self.y) >= 2 * self.L + 1 else np.array([])

    def decide(self, y: np.ndarray) -> np.ndarray:
        """The new instants [s] decided on the samples ``y`` (all of them so far)."""
        n = len(y)
        sigma = self.noise_std
        if sigma is None:
            sigma = max(estimate_noise_std(y[-NOISE_WINDOW:]), 1e-9 * float(np.max(np.abs(y))))
        t = np.arange(n) * self.dt
        last = self.reported[-1] if self.reported else -math.inf
        after = last + 0.5 * self.dt
        slope = self.kind == "extremum"
        times = _crossings(t, y, self.L * self.dt, sigma, self.threshold, slope, after)
        new = times[times > after]
        self.reported.extend(new.tolist())
        return new


class MotionGate:
    """Whether the output has moved beyond its noise yet: a significant local slope.

    The slope of a local line over ``+-half_window`` (as in
    :func:`~.switching.velocity_reversals`) is checked in blocks of half a window against
    ``threshold`` times its noise std (the noise std of ``y`` from the median absolute
    4th difference of the last :data:`NOISE_WINDOW` samples), from
    :data:`GATE_MIN_SAMPLES` samples on (the noise estimate of fewer is too rough).
    Before the output moves, every window holds noise only, and the least squares of
    eq. (41-42) can still return a small standard error around a meaningless value
    (measured: a pendulum at rest under noise reports ``a0`` 35x off with a 1 %
    standard error); the identifiability
    indicator of :class:`OnlineIdentifier` therefore also requires the gate to be open.
    """

    def __init__(self, dt, half_window, *, threshold=GATE_THRESHOLD):
        self.L = max(2, round(half_window / dt))
        self.first = max(2 * self.L + 1, GATE_MIN_SAMPLES)  # the first check's sample count
        self.every = max(1, self.L // 2)  # samples between checks
        s = np.arange(-self.L, self.L + 1) * float(dt)
        self.k = s / np.dot(s, s)
        self.threshold = float(threshold)
        self.reset()

    def reset(self) -> None:
        """Closed, no samples."""
        self.y: list[float] = []
        self.open = False
        self.checked = 0  # slopes known up to this centre index

    def update(self, y: float) -> bool:
        """Add a sample; return whether the gate is open."""
        self.y.append(float(y))
        if self.open or not self.due(len(self.y)):
            return self.open
        return self.check(np.asarray(self.y))

    def due(self, n: int) -> bool:
        """Whether the gate checks at its ``n``-th sample (a block boundary)."""
        return n >= self.first and n % self.every == 0

    def check(self, arr: np.ndarray) -> bool:
        """Check the samples ``arr`` (all of them so far); return whether the gate is open."""
        n, L = len(arr), self.L
        lo = max(0, self.checked - L)
        v = np.correlate(arr[lo:], self.k, "valid")
        sigma = max(estimate_noise_std(arr[-NOISE_WINDOW:]), 1e-9 * float(np.max(np.abs(arr))))
        self.open = bool(np.any(np.abs(v) > self.threshold * sigma * np.linalg.norm(self.k)))
        self.checked = n - L
        return self.open


@dataclasses.dataclass(frozen=True)
class OnlineEstimate:
    """The running stage-1 estimate with the switches detected so far.

    Attributes:
        estimate: The annihilation estimator's :class:`~.annihilation.Estimate`.
        identifiable: ``estimate.identifiable`` and the output has moved beyond its
            noise (:class:`MotionGate`).
        switch_times: Every instant detected so far [s].
        new_switches: The instants this sample decided [s].
        time_since_switch: Time from the last detected instant (or from ``t = 0``) to
            the last sample [s].
    """

    estimate: Estimate
    identifiable: bool
    switch_times: tuple[float, ...]
    new_switches: tuple[float, ...]
    time_since_switch: float


def motion_gate(dt: float, dwell: float) -> MotionGate:
    """The motion gate of a stream: slopes over a quarter of the dwell bound [s]."""
    return MotionGate(dt, 0.25 * min(dwell, 1e3))


def event_detector(
    name: str | None, dt: float, dwell: float, threshold: float = DEFAULT_THRESHOLD
) -> OnlineEventDetector | None:
    """The event detector of a model whose switches are events of its output, else None."""
    kind = EVENT_KINDS.get(name)
    return OnlineEventDetector(kind, dt, 0.25 * dwell, threshold=threshold) if kind else None


def may_start_matched_filter(moved: bool, est: Estimate) -> bool:
    """Whether the matched filter can start: motion and every unknown within DETECT_RTOL."""
    return (
        moved
        and all(r < DETECT_RTOL for r in est.rel_stderr.values())
        and all(math.isfinite(v) and v != 0 for v in est.params.values())
    )


def start_matched_filter(
    estimator: AnnihilationEstimator,
    params: dict[str, float],
    y: np.ndarray,
    u: np.ndarray,
    threshold: float = DEFAULT_THRESHOLD,
) -> tuple[OnlineSwitchDetector, np.ndarray]:
    """The matched filter with the estimated coefficients, replayed over ``y``, ``u``.

    Args:
        estimator: The annihilation estimator whose model and filter the detector uses.
        params: The reported estimates (the reporting map is undone, e.g. ``m_inv``).
        y: Every sample so far.
        u: The inputs held from each.
        threshold: Detection threshold (stds).

    Returns:
        The detector, fed with the samples, and the instants [s] they decided.
    """
    coefs = dict(estimator.core.known or {})
    for name in estimator.unknowns:  # undo the reporting map (e.g. m = m_inv^-1)
        shown, power = estimator.report.get(name, (name, 1.0))
        coefs[name] = params[shown] ** (1.0 / power)
    detector = OnlineSwitchDetector(
        estimator.model,
        coefs,
        estimator.dt,
        estimator.config.filt,
        estimate_noise_std(y),
        threshold=threshold,
        y_scale=y,
    )
    return detector, detector.update(y, u)


class OnlineIdentifier:
    """Annihilation estimate and switch detection of one plant on a stream of samples.

    Args:
        name: One of :data:`~.presets.MODELS`, or None for a model without preset
            detection (then ``estimator`` is required and no switch is detected).
        dt: Sample period [s].
        dwell: Lower bound on the dwell time [s] (default: the preset's).
        estimator: An annihilation estimator to use instead of the preset's.
        threshold: Detection threshold (stds).
        **preset: Passed to :func:`~.presets.make_estimator` (``with_input``,
            ``alpha``, ``g``, ``known``).
    """

    def __init__(
        self,
        name: str | None,
        dt: float,
        *,
        dwell: float | None = None,
        estimator: AnnihilationEstimator | None = None,
        threshold: float = DEFAULT_THRESHOLD,
        **preset,
    ) -> None:
        if name is not None and name not in MODELS:
            raise ValueError(f"model must be one of {MODELS} or None, actual value: {name!r}")
        if name is None and estimator is None:
            raise ValueError("an estimator is required when no preset model is named")
        self.name = name
        self.dt = float(dt)
        if dwell is None:
            dwell = DEFAULT_DWELL[name] if name is not None else math.inf
        self.dwell = float(dwell)
        preset.setdefault("switch_gate", False)  # stage 1 as in identify and the batched path
        self.estimator = (
            make_estimator(name, dt, dwell=self.dwell, **preset) if estimator is None else estimator
        )
        if not math.isclose(self.estimator.dt, self.dt, rel_tol=1e-12):
            raise ValueError(
                f"the estimator's dt ({self.estimator.dt!r} s) differs from dt = {dt!r} s"
            )
        self.threshold = float(threshold)
        self.uses_input = self.estimator.model.uses_input
        self.reset()

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the reported parameters, in observation order."""
        return tuple(self.estimator.report.get(n, (n, 1.0))[0] for n in self.estimator.unknowns)

    def reset(self) -> None:
        """Forget every sample."""
        self.estimator.reset()
        self.y: list[float] = []
        self.u: list[float] = []
        self.switch_times: list[float] = []
        self._switch_tuple: tuple[float, ...] = ()
        self.last: OnlineEstimate | None = None
        self.gate = motion_gate(self.dt, self.dwell)
        self.detector = event_detector(self.name, self.dt, self.dwell, self.threshold)

    def _start_matched_filter(self, params: dict[str, float]) -> np.ndarray:
        """Start the matched filter with the current coefficients; replay the samples."""
        self.detector, new = start_matched_filter(
            self.estimator, params, np.asarray(self.y), np.asarray(self.u), self.threshold
        )
        return new

    def update(self, t: float, y: float, u: float | None = None) -> OnlineEstimate:
        """Process the sample at ``t = n dt`` [s]; return the running estimate."""
        est = self.estimator.update(t, y, u)
        self.y.append(float(y))
        self.u.append(0.0 if u is None else float(u))
        moved = self.gate.update(y)
        identifiable = bool(est.identifiable and moved)
        new = _NONE
        if self.detector is not None:
            if self.name in EVENT_KINDS:
                new = self.detector.update(y)
            else:
                new = self.detector.update(y, 0.0 if u is None else u)
        elif self.name is not None and may_start_matched_filter(moved, est):
            new = self._start_matched_filter(est.params)
        fresh: tuple[float, ...] = ()
        if len(new):
            fresh = tuple(float(x) for x in new)
            self.switch_times.extend(fresh)
            self._switch_tuple = tuple(self.switch_times)
        since = t - (self.switch_times[-1] if self.switch_times else 0.0)
        self.last = OnlineEstimate(est, identifiable, self._switch_tuple, fresh, max(since, 0.0))
        return self.last
