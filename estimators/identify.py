"""The two-stage identification of a record: annihilation, detection, refinement.

Stage 1 is the switch-agnostic annihilation estimator (:mod:`.annihilation`, seed
Sec. 2-4). Its coefficients feed the detector (:mod:`.switching`), whose instants feed the
output-error fit of the whole record (:mod:`.refine`); detection is then repeated with
the refined coefficients and the fit redone while the set of instants changes (at most
:data:`MAX_ROUNDS` rounds), the instants free parameters of the fit near their detected
values (a velocity jump is a kink in ``y``, which times it to a fraction of a sample).
Where the model itself places the switches (:data:`EVENTS`: the pendulum's friction
flips at ``y' = 0``, whose jumps only bend ``y''`` and no window sees at the seed's
noise; the block's impacts at ``theta = 0``), the instants start from the data's sign
changes and are made consistent with the fitted trajectory instead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._kernels import INCREMENT_REACH
from .annihilation import Estimate
from .filters import FilterDesignError
from .missed import add_missed
from .presets import (
    DEFAULT_DWELL,
    GATE,
    SWITCH_GATE,
    make_estimator,
    model_description,
    model_values,
    reported_values,
)
from .refine import RefineError, SegmentFit, fit_segments
from .segments import segment_model, simulate
from .switching import (
    DEFAULT_THRESHOLD,
    Detection,
    detect_switches,
    estimate_noise_std,
    level_crossings,
    residual,
    velocity_reversals,
)

MAX_ROUNDS = 3
# Plants whose switches the model itself places: the pendulum's friction flips where
# y' = 0 (eq. 36), the block's impacts are where theta = 0 (sgn theta in Housner's law).
EVENTS = {"friction-pendulum": "extremum", "rocking-block": "zero"}
# How far from the record's ends the fitted trajectory's own events count as instants, in
# half-windows of the events' fits: an event nearer an end than its timing error may lie
# past it in truth (a false alarm), one farther is found as often as it is real.
EVENT_EDGE = 0.02
POLISH_WINDOW = 0.05  # how far the final fit may move an event, in half-windows
POLISH_SIGNIFICANCE = 3.0  # stds of chi^2_K by which the freed instants must lower the RSS
SPREAD = (1.0, 0.9, 1.1)  # the multi-start of the first round (later rounds start from it)
REFIT_ROUNDS = 3  # matched-filter refits and detections after the first (stage 1's) one
REFIT_CLIP = 4.0  # robust stds of the residual beyond which a sample holds a missed switch
REFIT_MIN_WINDOWS = 2  # clean samples needed per unknown, in filter windows
# Stage 1's gated estimators of longer supports, in dwell bounds (select_support); their
# gate's threshold is the presets' (presets.SWITCH_GATE)
SUPPORT_LADDER = (1.0, 1.5, 2.0, 2.5)


@dataclasses.dataclass
class Identification:
    """What :func:`identify` returns.

    Attributes:
        params_stage1: The annihilation estimate (reported names, e.g. ``m``).
        params: The refined estimate (stage 2), or stage 1's when ``stage == 1``.
        stderr: Standard errors of ``params`` (stage 2 only; NaN otherwise).
        switch_times: Detected instants [s] (refined by the fit where free).
        noise_std: Noise std: the fit's residual std (stage 2) or the data estimate.
        noise_std_data: The noise std estimated from the data before any fit.
        detection: The last detection.
        fit: The stage-2 fit (None for ``stage == 1``).
        rounds: Detection/fit rounds run.
        stage1: The annihilation estimator's final estimate (its statistics).
        status: ``"ok"``; ``"not_identifiable"`` (no stage gave an estimate that is
            finite, physical and known to within ``identifiable_rtol`` relative standard
            error); or ``"refine_failed"`` (stage 2 failed, diverged, did not move, or
            left residuals the noise does not explain: ``params`` are then stage 1's).
        reason: Why the status is not ``"ok"`` (one line; empty when it is).
        rel_stderr: Relative standard error of each entry of ``params`` (stage 2's from
            the fit, stage 1's from the estimator).
        refine_note: Why stage 2's fit was not used (empty when it was, or at stage 1).
        cut_at: Where the switches found crowd (closer than the filter's support), the
            estimate is that of the record before this instant [s], cut half a support
            before the first crowded pair (again where they crowd in the part kept, up
            to :data:`MAX_CUTS` times, keeping at least :data:`CUT_KEEPS` of the
            samples); ``switch_times`` after it are the first detection's. None: the
            whole record was used.
    """

    params_stage1: dict[str, float]
    params: dict[str, float]
    stderr: dict[str, float]
    switch_times: np.ndarray
    noise_std: float
    noise_std_data: float
    detection: Detection
    fit: SegmentFit | None
    rounds: int
    stage1: Estimate | None = None
    status: str = "ok"
    reason: str = ""
    rel_stderr: dict[str, float] = dataclasses.field(default_factory=dict)
    refine_note: str = ""
    cut_at: float | None = None


def identify(
    name: str,
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None = None,
    *,
    dwell: float | None = None,
    stage: int = 2,
    with_input: bool | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    alpha: float = 0.25,
    g: float = 9.81,
    known: dict[str, float] | None = None,
) -> Identification:
    """Identify a plant from one record.

    Args:
        name: One of :data:`~.presets.MODELS`.
        t: Sample times [s], uniform (need not start at 0).
        y: Measured output.
        u: Input samples (held over each period), None for a plant without input.
        dwell: Lower bound on the dwell time [s] (default: the preset's).
        stage: 1 (annihilation only, with detection) or 2 (refined).
        with_input: Ball only: estimate ``m`` from the force input ``u`` too. None:
            when ``u`` holds a non-zero force. False with such a ``u`` raises (the
            model without input would read the force as gravity).
        threshold: Detection threshold (in noise stds of the matched filter).
        alpha: Block only: slenderness angle [rad].
        g: Block only: gravity [m/s^2].
        known: Unknowns to hold at given values (reported names, e.g. ``m``), in both
            stages.

    Returns:
        The identification; its ``status`` says whether to trust it (see
        :class:`Identification`). Where the switches found at stage 2 crowd (closer
        than the filter's support), the record is cut before them and identified again
        (``cut_at``).
    """
    if stage not in (1, 2):
        raise ValueError(f"stage must be 1 or 2, actual value: {stage!r}")
    with_input = _ball_input(u, with_input) if name == "bouncing-ball" else bool(with_input)
    args = (dwell, with_input, threshold, alpha, g, known)
    result, crowded, support = _identify_part(name, t, y, u, stage, *args)
    if stage == 1 or crowded is None:
        return result
    # switches crowd: refine on the record before them (again where they crowd there)
    t, y = np.asarray(t, dtype=float), np.asarray(y)
    u = None if u is None else np.asarray(u)
    for _ in range(MAX_CUTS):
        end = crowded - 0.5 * support
        keep = t < end
        if not keep.sum() >= CUT_KEEPS * len(t):
            break
        part, crowded, _ = _identify_part(
            name, t[keep], y[keep], None if u is None else u[keep], stage, *args
        )
        if crowded is None:
            if part.status == "ok":
                later = np.sort(np.asarray(result.switch_times, dtype=float))
                part.switch_times = np.concatenate([part.switch_times, later[later >= end]])
                part.cut_at = float(end)
                return part
            break
    return result


MAX_CUTS = 4  # cuts of a record where switches crowd, each before the first crowded pair
CUT_KEEPS = 0.5  # the least part of the record (in samples) that a cut may keep


def _identify_part(name, t, y, u, stage, dwell, with_input, threshold, alpha, g, known):
    """Stages 1 (and 2) and the judgement on one record.

    Returns:
        The identification, the first crowded switch instant [s] (None unless the
        switches crowd, :func:`_judge`), and the filter's support [s].
    """
    first = run_stage1(name, t, y, u, dwell, with_input, threshold, alpha, g, known)
    if stage == 1:
        result = _result(name, first.coefs, None, first.det.times, first.sigma, first.det, 1)
    else:
        result = run_stage2(first)
    result.stage1 = first.stage1
    crowded = _judge(result, first, stage)
    return result, crowded, first.filt.support


def _ball_input(u: np.ndarray | None, with_input: bool | None) -> bool:
    """The ball's ``with_input``: the force is used when it is given and not all zero."""
    forced = u is not None and bool(np.any(np.isfinite(u) & (np.asarray(u) != 0)))
    if with_input is None:
        return forced
    if forced and not with_input:
        raise ValueError(
            "u holds a non-zero force but with_input=False: the ball's model without "
            "input would ignore it and misread the force as gravity; pass "
            "with_input=True (or None) to estimate m from it, or u=None"
        )
    return bool(with_input)


DWELL_BROKEN = 0.9  # the least gap between found switches that holds, in filter supports
NO_SIGNAL = 4.0  # variance of y / noise variance below which the record holds no signal


def unphysical(values: dict[str, float]) -> str:
    """The first value that is not a finite positive number, as ``"g = -0.4"`` (or "").

    Every unknown the presets report is a positive physical constant: a rate [1/s]
    (thermostat), gravity [m/s^2] and a mass [kg] (ball), p^2 [1/s^2] (block), g/l
    [1/s^2] (pendulum).
    """
    for k, v in values.items():
        if not (math.isfinite(v) and v > 0):
            return f"{k} = {v:.6g}"
    return ""


def _judge(result: Identification, first: StageOne, stage: int) -> float | None:
    """Set ``status``, ``reason`` and ``rel_stderr`` (:class:`Identification`).

    From ``first`` (stage 1 and the record): a record whose variance is below
    :data:`NO_SIGNAL` noise variances is noise, nothing is identifiable. Two switches
    found, after the first filter support (the rise of the modulating functions, which
    annihilate what precedes it), closer than :data:`DWELL_BROKEN` supports break the
    method's assumption (a window then holds both): nothing is identifiable. Where
    stage 2 failed, ``params`` fall back to stage 1's.

    Returns:
        The first of the first two switches that crowd [s], None where none do.
    """
    rtol, sigma, support = first.rtol, first.sigma, first.filt.support
    var = float(np.nanvar(first.y_det))
    signal = var / sigma**2 if sigma > 0 else math.inf
    stage1 = result.stage1
    rel1 = dict(stage1.rel_stderr) if stage1 is not None else {}

    def to_stage1() -> None:
        result.params = dict(result.params_stage1)
        result.stderr = dict.fromkeys(result.params, math.nan)
        result.rel_stderr = rel1

    if not signal >= NO_SIGNAL:
        result.rel_stderr = rel1 if stage == 1 or result.fit is None else _fit_rel(result)
        result.status = "not_identifiable"
        result.reason = (
            f"the record's variance is {signal:.3g}x its noise variance: no signal above the noise"
        )
        return
    times = np.sort(np.asarray(result.switch_times, dtype=float))
    times = times[times >= float(first.t[0]) + support]
    gaps = np.diff(times)
    crowd = np.flatnonzero(~(gaps >= DWELL_BROKEN * support))
    if len(crowd):
        k = int(crowd[0])
        to_stage1()
        result.status = "not_identifiable"
        result.reason = (
            f"switches found {gaps[k]:.3g} s apart (at {times[k]:.6g} s), closer than the "
            f"filter's support {support:.3g} s (the dwell bound) allows: pass a smaller "
            "dwell, or cut the record where the switches crowd"
        )
        return float(times[k])
    ok1 = stage1 is not None and stage1.identifiable and not unphysical(stage1.params)
    why1 = "" if ok1 else _not_identifiable(result.params_stage1, rel1, rtol, "stage 1")
    if stage == 1:
        result.rel_stderr = rel1
        result.status, result.reason = ("ok", "") if ok1 else ("not_identifiable", why1)
        return
    fit = result.fit
    problem = result.refine_note  # the fit's own failure (_refine_note)
    if not problem and fit is None:
        problem = "the output-error fit failed from every start"
    if not problem:
        bad = unphysical(result.params)
        problem = f"the fit gave {bad}" if bad else ""
    if problem:
        to_stage1()
        if ok1:
            result.status, result.reason = "refine_failed", f"{problem}; stage 1 reported"
        else:
            result.status, result.reason = "not_identifiable", f"{problem}; {why1}"
        return
    result.rel_stderr = rel = _fit_rel(result)
    estimated = {k: v for k, v in result.params.items() if k in rel1}  # not the held ones
    why = _not_identifiable(estimated, {k: rel[k] for k in estimated}, rtol, "stage 2")
    result.status, result.reason = ("not_identifiable", why) if why else ("ok", "")


def _fit_rel(result: Identification) -> dict[str, float]:
    """The relative standard errors of stage 2's ``params`` (from the fit's ``stderr``)."""
    rel = {}
    for k, v in result.params.items():
        if k == "m":  # the fit's unknown is m_inv = 1 / m: the same relative error
            rel[k] = result.stderr.get("m_inv", math.nan) * abs(v)
        else:
            se = result.stderr.get(k, math.nan)
            rel[k] = se / abs(v) if v != 0 else math.inf
    return rel


def _not_identifiable(values, rel, rtol, stage) -> str:
    """Why ``values`` with relative standard errors ``rel`` are not an estimate ("")."""
    bad = unphysical(values)
    if bad:
        return f"{stage} gave {bad}"
    for k, r in rel.items():
        if not r < rtol:
            return f"{stage}'s {k} has a relative standard error of {r:.3g} (>= {rtol:g})"
    return ""


@dataclasses.dataclass
class StageOne:
    """What stage 2 starts from (:func:`run_stage1`): the record, stage 1, the detection.

    Attributes:
        name: The plant.
        t: Sample times [s].
        y: Measured output (NaN where missing).
        y_det: ``y`` with its gaps bridged (what detection filters).
        u: Input samples (zeros for a plant without input).
        model: The model description of class (8).
        coefs: Stage 1's coefficients (the held ones at their given values).
        held: The held unknowns (model names).
        det: The detection from ``start``.
        start: The detector's coefficients and stage 2's start: stage 1's, refitted
            on the windows without a detected switch (:func:`refit_coefficients`)
            for the matched-filter plants.
        sigma: The noise std estimated from the data.
        filt: Stage 1's filter.
        dwell: The dwell-time bound [s].
        threshold: The detection threshold.
        model_kw: ``with_input``, ``alpha``, ``g``.
        stage1: The annihilation estimator's final estimate.
        rtol: The estimator's ``identifiable_rtol``.
    """

    name: str
    t: np.ndarray
    y: np.ndarray
    y_det: np.ndarray
    u: np.ndarray
    model: object
    coefs: dict
    held: dict
    det: Detection
    start: dict
    sigma: float
    filt: object
    dwell: float
    threshold: float
    model_kw: dict
    stage1: Estimate
    rtol: float


def run_stage1(
    name,
    t,
    y,
    u=None,
    dwell=None,
    with_input=False,
    threshold=DEFAULT_THRESHOLD,
    alpha=0.25,
    g=9.81,
    known=None,
) -> StageOne:
    """Stage 1 of :func:`identify` and the first detection (arguments as there).

    With :func:`run_stage2` this is :func:`identify` in two calls: the way to time stage
    2 alone (``benchmarks/bench_identify.py --stage2-speed``).
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    dwell = DEFAULT_DWELL[name] if dwell is None else float(dwell)
    model_kw = {"with_input": with_input, "alpha": alpha, "g": g}
    model = model_description(name, **model_kw)
    if u is None:
        u = np.zeros_like(y)
    # stage 1: the preset's estimator (the switch gate where it helps, presets.GATE), the
    # same as the wrappers' and the batched estimator's, or a gated one of a longer
    # support where that knows the unknowns better (select_support)
    est = make_estimator(name, dt, dwell=dwell, known=known, **model_kw)
    t0, u_est = t - t[0], (u if model.uses_input else None)
    stage1 = est.run(t0, y, u_est, diagnostics=False).final
    stage1 = select_support(name, t0, dt, y, u_est, dwell, known, model_kw, stage1)
    coefs = model_values(stage1.params)
    held = model_values(known or {})
    coefs.update(held)
    filt = est.config.filt  # the preset's design for this dt and dwell
    return first_detection(name, t, y, u, model, model_kw, coefs, held, filt, dwell, threshold,
                           stage1, est.identifiable_rtol)  # fmt: skip


def _worst_rel(estimate: Estimate) -> float:
    """The largest relative standard error of an estimate (inf where one is not finite)."""
    values = list(estimate.rel_stderr.values())
    return max(values) if values and all(math.isfinite(v) for v in values) else math.inf


def select_support(name, t0, dt, y, u, dwell, known, model_kw, preset: Estimate) -> Estimate:
    """Stage 1's estimate: the preset's, or a gated one of longer filters that knows more.

    The rungs of :data:`SUPPORT_LADDER` are gated estimators whose filters are that many
    dwell bounds long.

    The dwell bound keeps every window of the preset's filters to one switch at most
    (eq. 28 needs no more). The switch gate (:mod:`.gate`) instead takes the windows that
    hold no switch, tested on the data, so its filters may be longer than the dwell
    bound: a longer support lowers the noise the derivatives of the filter bank amplify
    (their gain falls as a power of the support), at the cost of fewer switch-free
    windows. Which trade is best depends on the record (its switches' spacing, its
    length, its noise), so each rung of the ladder is run on the whole record and the
    estimate with the least worst relative standard error is kept, among the preset's
    and those of the rungs whose gate took enough windows to report (``gated``; a
    record whose switches all lie closer than a rung's support leaves that rung's gate
    closed). The ladder was chosen on the scenario families' tuning seed
    (``benchmarks/bench_families.py``; its page reports the held-out seed).

    Arguments as :func:`run_stage1`'s (``t0``: the sample times from 0 [s]; ``dt``: their
    period [s]; ``u``: None for a model without input); ``preset``: the preset
    estimator's final estimate.
    """
    best, best_rel = preset, _worst_rel(preset)
    for factor in SUPPORT_LADDER:
        if factor == 1.0 and name in GATE:
            continue  # that is the preset
        try:
            est = make_estimator(name, dt, dwell=factor * dwell, known=known,
                                 switch_gate=SWITCH_GATE, **model_kw)  # fmt: skip
        except FilterDesignError:
            continue
        if len(t0) < est.min_samples:
            break  # the longer rungs need more samples still
        final = est.run(t0, y, u, diagnostics=False).final
        rel = _worst_rel(final)
        if final.gated and rel < best_rel:
            best, best_rel = final, rel
    return best


def first_detection(
    name, t, y, u, model, model_kw, coefs, held, filt, dwell, threshold, stage1, rtol
) -> StageOne:
    """The record made ready for :func:`run_stage2` from the coefficients ``coefs``.

    The gaps of ``y`` bridged, its noise std, the detection from ``coefs`` and, for the
    matched-filter plants, the rounds of :func:`refit_coefficients` and detection
    (:data:`REFIT_ROUNDS`). Arguments as the :class:`StageOne` fields (``stage1``: the
    annihilation estimate ``coefs`` come from, or None).
    """
    ok = np.isfinite(y)
    # Detection filters every sample: bridge any gaps (the fit leaves them out).
    y_det = y if ok.all() else np.interp(np.arange(len(y)), np.flatnonzero(ok), y[ok])
    sigma = estimate_noise_std(y_det)
    det = detect_switches(model, coefs, t, y_det, u, filt, noise_std=sigma, threshold=threshold)
    start = coefs
    if name not in EVENTS:  # a matched filter: its coefficients refitted where it saw no switch
        for _ in range(REFIT_ROUNDS):
            refit = refit_coefficients(model, start, held, t, y_det, u, filt, det.times)
            if refit is None:
                break
            start = refit
            new = detect_switches(
                model, start, t, y_det, u, filt, noise_std=sigma, threshold=threshold
            )
            same = _same_instants(new.times, det.times, 0.25 * filt.support)
            det = new
            if same:
                break
    return StageOne(name, t, y, y_det, u, model, coefs, held, det, start, sigma, filt, dwell,
                    threshold, model_kw, stage1, rtol)  # fmt: skip


def _same_instants(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Whether two detections found the same instants, each within ``tol`` [s]."""
    return len(a) == len(b) and bool(np.all(np.abs(a - b) < tol))


def refit_coefficients(model, coefs, held, t, y, u, filt, times) -> dict[str, float] | None:
    """The matched filter's coefficients refitted on the samples whose window holds no switch.

    The filtered residual ``r(t) = sum_l c_l (s^{n_l} h) * g_l(u, y)`` (eq. 14 with
    ``alpha = 1``, :func:`~.switching.residual`) vanishes at the true coefficients on
    every window without a switch, and is affine in the unknowns: ``r = r_0 + sum_p
    theta_p r_p``. Its least squares over the samples whose window
    ``(t - support, t]`` holds no detected instant (nor the record's start) gives the
    coefficients; the samples beyond :data:`REFIT_CLIP` robust stds of the residual (a
    switch the detector missed) are dropped and the fit is repeated once. For the ball
    the unknowns multiply data-free signals (``h * 1``, ``h * u``): no errors in the
    variables. Stage 1 estimates from windows that the gate judged, or from all of
    them; on a short record with a weak input (the forced ball's ``1 / m``) that
    estimate can be far off, and the detector that reads it then misses impacts or
    finds the input's wiggles.

    Returns:
        The coefficients (``held`` ones unchanged), or None where too few samples
        remain, the fit is singular or a value is not finite and positive.
    """
    free = [k for k in model.unknowns if k not in held]
    if not free:
        return None
    dt = (t[-1] - t[0]) / (len(t) - 1)
    base = {**coefs, **dict.fromkeys(free, 0.0)}
    r0 = residual(model, base, y, u, dt, filt)
    cols = [residual(model, {**base, k: 1.0}, y, u, dt, filt) - r0 for k in free]
    n_win = math.ceil(filt.support / dt) + INCREMENT_REACH + 1  # samples a window reads
    clean = np.ones(len(y), dtype=bool)
    clean[:n_win] = False
    for tau in np.asarray(times, dtype=float) - t[0]:
        lo = max(math.floor(tau / dt), 0)
        clean[lo : lo + n_win + 1] = False
    A = np.stack(cols, axis=1)
    for _ in range(2):
        if clean.sum() < REFIT_MIN_WINDOWS * n_win * len(free):
            return None
        theta, *_ = np.linalg.lstsq(A[clean], -r0[clean], rcond=None)
        res = r0 + A @ theta
        scale = 1.4826 * np.median(np.abs(res[clean]))
        clean &= np.abs(res) <= REFIT_CLIP * scale
    if not np.all(np.isfinite(theta)) or not np.all(theta > 0):
        return None  # every unknown of the matched-filter plants is a positive constant
    return {**coefs, **{k: float(v) for k, v in zip(free, theta, strict=True)}}


def run_stage2(first: StageOne) -> Identification:
    """Stage 2 of :func:`identify`: the output-error fits and the rounds of detection."""
    name, t, y, y_det, u = first.name, first.t, first.y, first.y_det, first.u
    model, coefs, held, det, sigma = first.model, first.coefs, first.held, first.det, first.sigma
    filt, dwell, threshold = first.filt, first.dwell, first.threshold
    seg = segment_model(name, **first.model_kw)
    if name in EVENTS:
        result = _identify_events(
            seg, t, y, y_det, u, coefs, det, sigma, dwell, threshold, name, sorted(held)
        )
        result.stage1 = first.stage1
        return result
    free = True
    theta0 = [first.start[k] for k in seg.theta]
    fit = None
    rounds = 0
    times = det.times
    failure = ""
    while rounds < MAX_ROUNDS:
        rounds += 1
        _, fit, kept = _fit_round(
            seg, t, y, u, times, theta0, sorted(held), fit, rounds == 1, free, 0.25 * filt.support
        )
        failure = kept if kept.startswith("failed") else failure
        if kept:  # the fit failed, or the redetected instants made it worse
            break
        theta0 = [fit.theta[k] for k in seg.theta]
        new = detect_switches(
            model, fit.theta, t, y_det, u, filt, noise_std=fit.noise_std, threshold=threshold
        )
        same = _same_instants(new.times, det.times, 0.25 * filt.support)
        det = new
        times = fit.switch_times
        if same:
            break
        times = det.times
    if fit is not None:  # the jumps the filter missed (its windows cut at the end): the fit's
        fit = add_missed(
            seg, t, y, u, fit, dwell, noise_std=sigma, threshold=threshold,
            fix_theta=sorted(held), time_window=0.25 * filt.support,
        )  # fmt: skip
    times = fit.switch_times if fit else det.times
    result = _checked(name, seg, t, y, y_det, u, coefs, fit, sorted(held), sigma, failure,
                      False, times, det, rounds, first.start)  # fmt: skip
    result.stage1 = first.stage1
    return result


def _result(name, coefs, fit, times, sigma, det, rounds) -> Identification:
    """The identification from a stage-2 fit (or stage 1's coefficients when it is None)."""
    if fit is None:
        values = reported_values(coefs)
        return Identification(
            values,
            dict(values),
            dict.fromkeys(values, math.nan),
            np.asarray(times),
            sigma,
            sigma,
            det,
            None,
            rounds,
        )
    return Identification(
        reported_values(coefs),
        reported_values(fit.theta),
        dict(fit.stderr),
        np.asarray(times),
        fit.noise_std,
        sigma,
        det,
        fit,
        rounds,
    )


def _identify_events(seg, t, y, y_det, u, coefs, det, sigma, dwell, threshold, name, fixed):
    """Stage 2 for a model whose switches are events of its own state (:data:`EVENTS`).

    The instants start from the data (significant sign changes of a local slope, or of
    a local mean) and are then made consistent with the fit: each round fits the record
    with the instants fixed, moves each by a Newton step towards the event of the
    fitted trajectory (``y'(tau^-) = 0`` or ``y(tau) = 0``) and adds the fitted output's
    other events, until they move by less than 1e-3 sample (at most
    :data:`MAX_ROUNDS` + 2 rounds). A round whose fit ends :func:`_worse` than the last
    one's is tried once more by continuation where the state couples the segments (its
    nuisances fitted afresh from local fits can start a short end segment badly;
    measured: a reversal 0.4 s after the start, 9 of 10 instants kept) before its
    instants are dropped. A last fit frees the instants near these values and is kept
    only if it lowers the residual by more than freeing them would by chance (a
    likelihood-ratio test at :data:`POLISH_SIGNIFICANCE` stds): on noise-free data it
    always does, on noisy data rarely.
    """
    kind = EVENTS[name]
    dt = (t[-1] - t[0]) / (len(t) - 1)
    half = 0.25 * dwell
    if kind == "extremum":
        times = velocity_reversals(t, y_det, half, noise_std=sigma, threshold=threshold)
    else:
        times = level_crossings(t, y_det, half, noise_std=sigma, threshold=threshold)
    theta0 = [coefs[k] for k in seg.theta]
    fit, rounds, failure = None, 0, ""
    while rounds < MAX_ROUNDS + 2:
        rounds += 1
        # From stage 1 through growing windows (refine._grown_start) where the state
        # couples the segments; a reset model's (the block's) share only theta.
        first = rounds == 1
        grow = first and seg.jump != "reset"
        inside, fit, kept = _fit_round(
            seg, t, y, u, times, theta0, fixed, fit, first, False, grow=grow
        )
        if kept == "worse" and seg.jump != "reset":
            # its start may be what failed: once more by continuation (the doc above)
            inside, fit, kept = _fit_round(
                seg, t, y, u, times, theta0, fixed, fit, False, False, grow=True
            )
        failure = kept if kept.startswith("failed") else failure
        if kept == "worse":  # the new instants made the fit worse: back to the last ones
            times = fit.switch_times
        if kept:
            break
        theta0 = [fit.theta[k] for k in seg.theta]
        new = _newton_events(kind, seg, t, u, fit, inside, 0.25 * half)
        moved = np.max(np.abs(new - inside)) if len(inside) else 0.0
        # The fitted trajectory may cross where the data showed no significant change
        # (near the ends of the record): its events join the instants. One within half
        # the dwell bound of an instant is that instant's event, which its Newton steps
        # (of a limited size) are still moving towards: two events cannot be so close.
        extra = [
            tau
            for tau in _events(kind, t, fit.y_fit)
            if (not len(new) or np.min(np.abs(new - tau)) > 2 * half)
            and t[0] + EVENT_EDGE * half < tau < t[-1] - EVENT_EDGE * half
        ]
        times = np.sort(np.concatenate([new, extra]))
        # Instants moved towards one event are merged, for the same reason.
        n_times = len(times)
        times = _merge_close(times, 2 * half)
        if moved < 1e-3 * dt and not extra and len(times) == n_times:
            break
    if fit is not None and len(times):
        # One start, and no previous fit to be worse than: judged by chance below.
        inside, polished, _ = _fit_round(
            seg, t, y, u, times, theta0, fixed, None, False, True, POLISH_WINDOW * half
        )
        chance = len(inside) + POLISH_SIGNIFICANCE * math.sqrt(2.0 * len(inside))
        if polished is not None and fit.rss - polished.rss > chance * fit.noise_std**2:
            fit, times = polished, polished.switch_times
    det = Detection(
        times,
        np.full(len(times), np.nan),
        np.full(len(times), np.nan),
        float(threshold),
        sigma,
        det.score,
    )

    grow = seg.jump != "reset"
    return _checked(name, seg, t, y, y_det, u, coefs, fit, fixed, sigma, failure, grow, times,
                    det, rounds)  # fmt: skip


def _checked(name, seg, t, y, y_det, u, coefs, fit, fixed, sigma, failure, grow, times, det,
             rounds, start=None) -> Identification:  # fmt: skip
    """The result of a stage-2 ``fit``, or stage 1's with ``refine_note``.

    Stage 1's where :func:`_refine_note` finds that the fit cannot replace it;
    ``start``: where the fit started (default: stage 1's ``coefs``). The instants
    reported are those inside the record: a fit with free instants can move one past
    its end (measured: 37 ms past a pendulum record's), where no sample follows it and
    the fit is the same without it.
    """
    times = np.asarray(times, dtype=float)
    times = times[(times > t[0]) & (times < t[-1])]

    def held():
        """The residual with stage 1's values held (the nuisances fitted), or None."""
        try:
            theta1 = [coefs[k] for k in seg.theta]
            return fit_segments(seg, t, y, u, fit.switch_times, theta1, free_times=False,
                                fix_theta=True, grow=grow).rss  # fmt: skip
        except RefineError:
            return None

    start = coefs if start is None else start
    note = _refine_note(seg, fit, start, fixed, sigma, y_det, failure, held)
    if note:  # stage 2 cannot do better than stage 1: its values are kept, and why
        result = _result(name, coefs, None, times, sigma, det, rounds)
        result.refine_note = note
        return result
    return _result(name, coefs, fit, times, sigma, det, rounds)


def _merge_close(times: np.ndarray, gap: float) -> np.ndarray:
    """``times`` (sorted) with each run of instants less than ``gap`` apart as its mean.

    Measured (before extra events this close were left out): a pendulum fit's extra
    extremum 0.41 s after a detected reversal (whose Newton steps of at most 0.19 s had
    not reached it) and that reversal converged on one event, 0.17 s apart after two
    rounds (dwell bound 3 s).
    """
    if len(times) < 2:
        return times
    groups = [[times[0]]]
    for tau in times[1:]:
        if tau - groups[-1][-1] < gap:
            groups[-1].append(tau)
        else:
            groups.append([tau])
    return np.array([float(np.mean(g)) for g in groups])


DIVERGED = 3.0  # residual std / the data's noise std above which a fit may have diverged
UNEXPLAINED = 0.1  # residual std / the data's std above which the fit has left the data


def _refine_note(seg, fit, coefs, fixed, sigma, y, failure, held) -> str:
    """Why the stage-2 ``fit`` cannot replace stage 1 (one line; "" if it can).

    It failed in every round (``failure``: :func:`_fit_round`'s last ``"failed: ..."``),
    gave a non-finite value, did not move from where it started (``coefs``, every free
    unknown exactly as started: a fit that cannot see them), or diverged: its residual std is over
    :data:`DIVERGED` times the data's noise std ``sigma`` (floored at 1e-9 of ``y``'s
    std, the rounding of a noise-free record; measured: diverged pendulum fits left
    10-400 times) and either over :data:`UNEXPLAINED` of ``y``'s std (the fitted
    trajectory has left the data: measured 0.5-1.5 where it had) or its residual sum
    of squares is no lower than ``held()``'s, the fit with stage 1's values held. A
    large residual alone can be the model's: a noise-free pendulum that sticks at
    times left 1400 times its noise std and 1e-3 of its std, with a0 5e-3 closer
    than stage 1.
    """
    if fit is None:
        return f"stage 2 {failure or 'failed'} in every round"
    free = [k for k in seg.theta if k not in fixed]
    bad = [k for k in free if not math.isfinite(fit.theta[k])]
    if bad:
        return f"stage 2 gave {bad[0]} = {fit.theta[bad[0]]!r}"
    if free and all(fit.theta[k] == coefs[k] for k in free):
        return "the output-error fit did not move from its start"
    spread = float(np.nanstd(y))
    floor = max(sigma, 1e-9 * spread)
    if fit.noise_std <= DIVERGED * floor:
        return ""
    why = f"{fit.noise_std / floor:.3g}x the data's noise std {sigma:.3g}"
    if fit.noise_std > UNEXPLAINED * spread:
        why += f" and {fit.noise_std / spread:.3g}x the data's std"
    else:
        rss1 = held()
        if rss1 is None or fit.rss < rss1:
            return ""
        why += " and no lower than with stage 1's values held"
    return f"the output-error fit diverged: its residual std {fit.noise_std:.3g} is {why}"


def _fit_round(
    seg, t, y, u, times, theta0, fixed, prev, first, free_times, time_window=None, grow=False
):
    """One round's output-error fit at the instants ``times`` that lie inside the record.

    The ``first`` round tries the starts :data:`SPREAD`, later ones start from the
    previous round's estimate alone; with ``grow`` one start, continued over growing
    windows of the record (:func:`~.refine.fit_segments`' ``grow``, in place of the
    spread). Other arguments as :func:`~.refine.fit_segments` (``fixed``: its
    ``fix_theta``).

    Returns:
        ``(inside, fit, kept)``: the instants fitted at, the fit and ``""``; or, where the
        fit fails (``"failed: "`` and why) or is :func:`_worse` than ``prev``
        (``"worse"``), ``prev`` kept instead.
    """
    inside = times[(times > t[0]) & (times < t[-1])]
    try:
        fit = fit_segments(
            seg,
            t,
            y,
            u,
            inside,
            theta0,
            free_times=free_times,
            time_window=time_window,
            spread=SPREAD if first and not grow else (1.0,),
            fix_theta=fixed,
            grow=grow,
        )
    except RefineError as exc:
        return inside, prev, f"failed: {exc}"
    if _worse(fit, prev, len(t)):
        return inside, prev, "worse"
    return inside, fit, ""


def _worse(fit: SegmentFit, prev: SegmentFit | None, n: int) -> bool:
    """Whether ``fit`` has a larger residual than ``prev`` by more than chance.

    The residual sum of squares of ``n`` samples has a relative std of ``sqrt(2 / n)``;
    a round whose instants raise it by more than :data:`POLISH_SIGNIFICANCE` of those
    made the fit worse (measured: an extra event placed in a stick phase, where the
    model does not hold, made the next rounds diverge).
    """
    if prev is None:
        return False
    return not fit.rss <= prev.rss * (1.0 + POLISH_SIGNIFICANCE * math.sqrt(2.0 / n))


def _newton_events(kind, seg, t, u, fit, taus, limit):
    """One Newton step per instant towards its event on the fitted model (``<= limit`` s).

    ``extremum``: ``tau - y'(tau^-) / y''(tau^-)``; ``zero``: ``tau - y(tau) / y'(tau^-)``.
    """
    if not len(taus):
        return taus
    dt = (t[-1] - t[0]) / (len(t) - 1)
    theta = [fit.theta[k] for k in seg.theta]
    rel = np.asarray(taus) - t[0]
    tr = simulate(seg, theta, fit.x0, fit.eta, rel, fit.signs, dt, u, len(t))
    levels = [fit.x0[2], *fit.eta] if seg.jump == "level" else None
    out = []
    for k, (tau, (yk, vk, _), (yb, vb, _)) in enumerate(
        zip(rel, tr.after_switch, tr.before_switch, strict=True)
    ):
        if kind == "extremum":
            uk = float(u[min(len(u) - 1, math.floor(tau / dt + 1e-9))])
            a = seg.acc(yk, vk, uk, theta, fit.signs[k])[0] + levels[k]
            step = vk / a if a else 0.0
        else:  # the zero of the segment before (a reset model's y restarts from 0)
            step = yb / vb if vb else 0.0
        out.append(tau - float(np.clip(step, -limit, limit)))
    return np.array(out) + t[0]


def _events(kind, t: np.ndarray, y_fit: np.ndarray) -> list[float]:
    """The events of a noise-free fitted output [s]: its extrema or its zeros."""
    if kind == "extremum":
        d = np.diff(y_fit)
        idx = np.flatnonzero(np.sign(d[1:]) * np.sign(d[:-1]) < 0) + 1
        return [float(t[j]) for j in idx]
    idx = np.flatnonzero(np.sign(y_fit[1:]) * np.sign(y_fit[:-1]) < 0)
    return [float(t[j] + (t[j + 1] - t[j]) * y_fit[j] / (y_fit[j] - y_fit[j + 1])) for j in idx]
