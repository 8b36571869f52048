"""The two-stage identification of a record: annihilation, detection, refinement.

Stage 1 is the switch-agnostic annihilation estimator (:mod:`.annihilation`, seed
Sec. 2-4). Its coefficients feed the detector (:mod:`.switching`), whose instants feed the
output-error fit of the whole record (:mod:`.refine`); detection is then repeated with
the refined coefficients and the fit redone while the set of instants changes (at most
:data:`MAX_ROUNDS` rounds). The instants are free parameters of the fit where the
impulse is a velocity jump (a kink in ``y``, which times them to a fraction of a sample);
the pendulum's friction jumps only bend ``y''``, so its instants stay the detector's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .presets import DEFAULT_DWELL, DESIGN, design, make_estimator, model_description
from .refine import RefineError, SegmentFit, fit_segments
from .segments import segment_model
from .switching import DEFAULT_THRESHOLD, Detection, detect_switches, estimate_noise_std

MAX_ROUNDS = 3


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


def _report(name: str, values: dict[str, float]) -> dict[str, float]:
    out = dict(values)
    if "m_inv" in out:
        m_inv = out.pop("m_inv")
        out["m"] = 1.0 / m_inv if m_inv else math.inf
    return out


def identify(
    name: str,
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None = None,
    *,
    dwell: float | None = None,
    stage: int = 2,
    with_input: bool = False,
    threshold: float = DEFAULT_THRESHOLD,
    alpha: float = 0.25,
    g: float = 9.81,
) -> Identification:
    """Identify a plant from one record.

    Args:
        name: One of :data:`~.presets.MODELS`.
        t: Sample times [s], uniform (need not start at 0).
        y: Measured output.
        u: Input samples (held over each period), None for a plant without input.
        dwell: Lower bound on the dwell time [s] (default: the preset's).
        stage: 1 (annihilation only, with detection) or 2 (refined).
        with_input: Ball only: estimate ``m`` from the force input too.
        threshold: Detection threshold (in noise stds of the matched filter).
        alpha: Block only: slenderness angle [rad].
        g: Block only: gravity [m/s^2].

    Returns:
        The identification.
    """
    if stage not in (1, 2):
        raise ValueError(f"stage must be 1 or 2, actual value: {stage!r}")
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    dwell = DEFAULT_DWELL[name] if dwell is None else float(dwell)
    model = model_description(name, with_input=with_input, alpha=alpha, g=g)
    if u is None:
        u = np.zeros_like(y)
    est = make_estimator(name, dt, dwell=dwell, with_input=with_input, alpha=alpha, g=g)
    stage1 = est.run(t - t[0], y, u if model.uses_input else None, diagnostics=False).final
    coefs = dict(stage1.params)
    if "m" in coefs:
        coefs["m_inv"] = 1.0 / coefs.pop("m")
    filt = design(model.order, dt, dwell, *DESIGN[name]).filt
    sigma = estimate_noise_std(y)
    det = detect_switches(model, coefs, t, y, u, filt, noise_std=sigma, threshold=threshold)
    if stage == 1:
        return Identification(
            _report(name, coefs), _report(name, coefs), dict.fromkeys(coefs, math.nan),
            det.times, sigma, sigma, det, None, 1,
        )
    seg = segment_model(name, with_input=with_input, alpha=alpha, g=g)
    free = seg.jump == "velocity"
    theta0 = [coefs[k] for k in seg.theta]
    fit = None
    rounds = 0
    times = det.times
    while rounds < MAX_ROUNDS:
        rounds += 1
        inside = times[(times > t[0]) & (times < t[-1])]
        try:
            fit = fit_segments(seg, t, y, u, inside, theta0, free_times=free,
                               time_window=0.25 * filt.support)
        except RefineError:
            break
        theta0 = [fit.theta[k] for k in seg.theta]
        new = detect_switches(model, fit.theta, t, y, u, filt, noise_std=fit.noise_std,
                              threshold=threshold)
        same = len(new.times) == len(det.times) and np.all(
            np.abs(new.times - det.times) < 0.25 * filt.support
        )
        det = new
        times = fit.switch_times if free else det.times
        if same:
            break
        times = det.times
    if fit is None:
        return Identification(
            _report(name, coefs), _report(name, coefs), dict.fromkeys(coefs, math.nan),
            det.times, sigma, sigma, det, None, rounds,
        )
    return Identification(
        params_stage1=_report(name, coefs),
        params=_report(name, fit.theta),
        stderr=dict(fit.stderr),
        switch_times=fit.switch_times,
        noise_std=fit.noise_std,
        noise_std_data=sigma,
        detection=det,
        fit=fit,
        rounds=rounds,
    )
