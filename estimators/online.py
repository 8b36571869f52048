"""Stage 1 on a stream: the annihilation estimate and the switch instants, sample by sample.

:class:`OnlineIdentifier` is what an env wrapper runs inside the loop: each sample
updates the annihilation estimator (seed Sec. 2-4, eq. 26-28 and 41-42: the same numbers
as its batch ``run``) and the switch detection of :mod:`.switching` (one
:class:`~.switching.StreamDetector` stream; a vector env's wrapper runs one detector over
all its copies), which reports each instant once its window has passed:

* thermostat and ball: the matched filter on the ``alpha = 1`` residual (eq. 14), which
  needs the model's coefficients; it starts once the output has moved and every
  relative standard error is below :data:`DETECT_RTOL`, with those coefficients and the
  noise std estimated from the stream, replays the samples its bounded history holds
  (:data:`~.switching.REPLAY`), and then follows the stream;
* rocking block and friction pendulum, whose switches the model itself places
  (``theta = 0``; ``y' = 0``, eq. 36): the significant sign changes of a local mean or
  slope over a quarter of the dwell bound.

The detectors decide in blocks (every half window): between two blocks a sample only
goes into a preallocated buffer, and a block is one compiled call; memory and cost per
sample do not grow with the stream.
"""

from __future__ import annotations

import collections
import math
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np

from .annihilation import AnnihilationEstimator, Estimate, EstimatorInputError
from .presets import DEFAULT_DWELL, MODELS, make_estimator
from .switching import (
    DEFAULT_THRESHOLD,
    GATE_MIN_SAMPLES,
    GATE_THRESHOLD,
    MatchedSpec,
    StreamDetector,
)

# Models whose switches are events of their own output (as in :mod:`.identify`).
EVENT_KINDS = {"friction-pendulum": "extremum", "rocking-block": "zero"}
# The matched filter starts once every relative standard error is below this: its
# threshold is in noise stds, so coefficients within ~10 % only cost a little score.
DETECT_RTOL = 0.1
_BUFFER = 64  # samples a single stream buffers between two compiled calls
# Instants kept in the running estimate's history (memory stays flat on endless streams;
# an episode with fewer switches keeps every one).
MAX_SWITCHES = 4096
_NONE = np.array([])  # no instant decided (shared: never written to)
_NONE.flags.writeable = False

__all__ = [
    "DETECT_RTOL",
    "EVENT_KINDS",
    "GATE_MIN_SAMPLES",
    "GATE_THRESHOLD",
    "MotionGate",
    "OnlineEstimate",
    "OnlineEventDetector",
    "OnlineIdentifier",
    "detector_for",
    "event_detector",
    "matched_coefficients",
    "may_start_matched_filter",
    "motion_gate",
    "start_matched_filter",
]


class OnlineEventDetector:
    """Significant sign changes of ``y`` (``"zero"``) or of ``y'`` (``"extremum"``), online.

    The streaming form of :func:`~.switching.level_crossings` and
    :func:`~.switching.velocity_reversals` (one :class:`~.switching.StreamDetector`
    stream): centres are decided in blocks of half a window once the local fit around
    them is complete, and an instant is reported as soon as the sign on its far side is
    significant. With ``noise_std`` given the instants are those of the batch functions
    on the same samples (tested); without it, each block uses the stream's bounded
    noise estimate of that moment (see :mod:`.switching`).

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
        self.half_window = float(half_window)
        self.noise_std = None if noise_std is None else float(noise_std)
        self.threshold = float(threshold)
        self.core = StreamDetector(
            1, dt, events=(kind, half_window), noise_std=noise_std, threshold=threshold
        )
        self.L = self.core.event_L

    def reset(self) -> None:
        """Forget every sample."""
        self.core.reset()

    def update(self, y) -> np.ndarray:
        """Add samples; return the instants [s, from the first sample] they decided."""
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        return _feed(self.core, y, np.zeros_like(y))

    def finish(self) -> np.ndarray:
        """Instants decided by the last samples."""
        return self.core.finish(0)


class MotionGate:
    """Whether the output has moved beyond its noise yet: a significant local slope.

    The slope of a local line over ``+-half_window`` (as in
    :func:`~.switching.velocity_reversals`) is checked in blocks of half a window against
    ``threshold`` times its noise std (the stream's bounded noise estimate, see
    :mod:`.switching`), from :data:`~.switching.GATE_MIN_SAMPLES` samples on (the noise
    estimate of fewer is too rough). Before the output moves, every window holds noise
    only, and the least squares of eq. (41-42) can still return a small standard error
    around a meaningless value (measured: a pendulum at rest under noise reports ``a0``
    35x off with a 1 % standard error); the identifiability indicator of
    :class:`OnlineIdentifier` therefore also requires the gate to be open.
    """

    def __init__(self, dt, half_window, *, threshold=GATE_THRESHOLD):
        self.core = StreamDetector(1, dt, gate=half_window, gate_threshold=threshold)
        self.L = self.core.gate_L

    @property
    def open(self) -> bool:
        """Whether the gate has opened."""
        return bool(self.core.moved[0])

    def reset(self) -> None:
        """Closed, no samples."""
        self.core.reset()

    def update(self, y) -> bool:
        """Add a sample (or several); return whether the gate is open."""
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        _feed(self.core, y, np.zeros_like(y))
        return self.open


def _feed(core: StreamDetector, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Samples of stream 0 of ``core`` in one call; the instants they decided."""
    if len(y) == 0:
        return _NONE
    core.push_chunk(
        np.ascontiguousarray(y[None]), np.ascontiguousarray(u[None]), np.array([len(y)])
    )
    return core.new(0) if core.counts[0] else _NONE


class OnlineEstimate(NamedTuple):
    """The running stage-1 estimate with the switches detected so far (immutable).

    A named tuple (built at every sample: a frozen dataclass costs 1.2 us to build, this
    0.3 us).

    Attributes:
        estimate: The annihilation estimator's :class:`~.annihilation.Estimate`.
        identifiable: ``estimate.identifiable`` and the output has moved beyond its
            noise (:class:`MotionGate`).
        switch_times: Every instant detected so far [s], the last :data:`MAX_SWITCHES`
            of them on a longer stream.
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


def detector_for(
    name: str | None,
    n_streams: int,
    dt: float,
    dwell: float,
    estimator: AnnihilationEstimator,
    threshold: float = DEFAULT_THRESHOLD,
) -> StreamDetector:
    """The detection of ``n_streams`` streams of a plant: the motion gate and its detector.

    The gate's slopes and the events' fits span a quarter of the dwell bound; the
    matched filter (a preset model whose switches are not events of its output) uses
    the estimator's model and first filter. ``name`` None: the gate alone.
    """
    kind = EVENT_KINDS.get(name)
    matched = None
    if name is not None and kind is None:
        matched = MatchedSpec(estimator.model, estimator.config.filt)
    return StreamDetector(
        n_streams,
        dt,
        gate=0.25 * min(dwell, 1e3),
        events=(kind, 0.25 * dwell) if kind else None,
        matched=matched,
        threshold=threshold,
    )


def may_start_matched_filter(moved: bool, est: Estimate) -> bool:
    """Whether the matched filter can start: motion and every unknown within DETECT_RTOL."""
    return moved and _known_well(est.params.values(), est.rel_stderr.values())


def _known_well(values, rels) -> bool:
    """Every value finite and nonzero, every relative standard error below DETECT_RTOL."""
    return all(r < DETECT_RTOL for r in rels) and all(math.isfinite(v) and v != 0 for v in values)


def matched_coefficients(
    estimator: AnnihilationEstimator, params: dict[str, float], known=None
) -> dict[str, float]:
    """The model's coefficients from the reported estimates (the reporting map undone).

    Args:
        estimator: The annihilation estimator (its unknowns, report and known values).
        params: The reported estimates (e.g. ``m``, reported for ``m_inv``).
        known: The known values of the stream (default: the estimator's).
    """
    coefs = dict(estimator.known if known is None else known)
    for name in estimator.unknowns:  # undo the reporting map (e.g. m = m_inv^-1)
        shown, power = estimator.report.get(name, (name, 1.0))
        coefs[name] = params[shown] ** (1.0 / power)
    return coefs


def start_matched_filter(
    detector: StreamDetector,
    i: int,
    estimator: AnnihilationEstimator,
    params: dict[str, float],
    known=None,
) -> np.ndarray:
    """Start stream ``i``'s matched filter with the estimated coefficients; replay.

    Args:
        detector: The detection of the streams (:func:`detector_for`).
        i: The stream.
        estimator: The annihilation estimator whose model the detector uses (with the
            stream's constants).
        params: The reported estimates (the reporting map is undone, e.g. ``m_inv``).
        known: The stream's known values (default: the estimator's).

    Returns:
        The instants [s] decided by the samples the detector's history holds.
    """
    coefs = matched_coefficients(estimator, params, known)
    return detector.start(i, coefs, model=estimator.model)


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

    @property
    def moved(self) -> bool:
        """Whether the output has moved beyond its noise (the motion gate is open)."""
        return self._moved

    @property
    def gate(self) -> SimpleNamespace:
        """The motion gate's state: ``gate.open`` (as :attr:`moved`)."""
        return SimpleNamespace(open=self._moved)

    def reset(self) -> None:
        """Forget every sample."""
        self.estimator.reset()
        if not hasattr(self, "detector"):
            self.detector = detector_for(
                self.name, 1, self.dt, self.dwell, self.estimator, self.threshold
            )
            self._yb = np.zeros((1, _BUFFER))  # the samples since the last compiled call
            self._ub = np.zeros((1, _BUFFER))
            self._y0, self._u0 = self._yb[0], self._ub[0]
            self._count = np.zeros(1, dtype=np.int64)
            self._push = self.detector.feeder(self._yb, self._ub, self._count)
            matched = self.detector.model is not None
            self._matched = matched
            self._reads_u = matched and self.detector.model.uses_input
        self.detector.reset()
        self._k = 0  # samples buffered
        self._left = 1  # samples until the next compiled call
        self._moved = False
        self._waiting = self._matched  # the matched filter has yet to start
        self._last_switch = 0.0
        self.switch_times: collections.deque[float] = collections.deque(maxlen=MAX_SWITCHES)
        self.n_switches = 0  # every instant detected since the reset
        self._switch_tuple: tuple[float, ...] = ()

    def _flush(self) -> tuple[float, ...]:
        """Hand the buffered samples to the detector; the instants they decided."""
        self._count[0] = self._k
        self._push()
        self._k = 0
        return self._decided()

    def _decided(self) -> tuple[float, ...]:
        """After a detector call: when the next one is due, the gate, the new instants."""
        det = self.detector
        n, due, self._moved, k = det.status(0)
        self._left = min(due - n, _BUFFER)
        return tuple(det.times[0, :k].tolist()) if k else ()

    def update(self, t: float, y: float, u: float | None = None) -> OnlineEstimate:
        """Process the sample at ``t = n dt`` [s]; return the running estimate.

        The detector takes the sample into a buffer; a compiled call decides once a
        block is due (or the buffer is full), so most samples cost a few stores.
        """
        est = self.estimator
        if u is None and self.uses_input:
            raise EstimatorInputError(f"model {est.model.name!r} needs the input u")
        est.check_time(t)
        fresh = self.push(y, 0.0 if u is None else u)
        e = est.estimate(0)
        return OnlineEstimate(
            e, bool(e.identifiable and self._moved), self._switch_tuple, fresh,
            self.time_since_switch(t),
        )  # fmt: skip

    def push(self, y: float, u: float = 0.0) -> tuple[float, ...]:
        """:meth:`update` without the time check and the result object (the fast path).

        The running estimate is then in :meth:`~.annihilation.AnnihilationEstimator.out_row`
        of :attr:`estimator`, the switches in :attr:`switch_times`.

        Returns:
            The instants this sample decided [s].
        """
        est = self.estimator
        est.step(y, u)
        k = self._k
        self._y0[k] = y
        if self._reads_u:
            self._u0[k] = u
        self._k = k + 1
        self._left -= 1
        fresh: tuple[float, ...] = ()
        if self._left <= 0:
            fresh = self._flush()
        if self._waiting and self._moved:
            params, rel = est.row_params(est.out_row())
            if _known_well(params.values(), rel.values()):
                if self._k:
                    fresh += self._flush()
                start_matched_filter(self.detector, 0, est, params)
                self._waiting = False
                fresh += self._decided()
        if fresh:
            self.switch_times.extend(fresh)
            self.n_switches += len(fresh)
            self._switch_tuple = tuple(self.switch_times)
            self._last_switch = fresh[-1]
        return fresh

    @property
    def switch_tuple(self) -> tuple[float, ...]:
        """:attr:`switch_times` as a tuple (made once a switch is detected, not per read)."""
        return self._switch_tuple

    def time_since_switch(self, t: float) -> float:
        """Time from the last detected instant (or ``t = 0``) to ``t`` [s], at least 0."""
        since = t - self._last_switch
        return since if since > 0.0 else 0.0
