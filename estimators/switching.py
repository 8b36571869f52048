r"""Switch detection from the filtered residual, with a threshold set by the data's own noise.

With the coefficients known (the stage-1 estimate), the class-(8) model filtered by a
B-spline kernel ``h`` **without** modulating function (``alpha = 1``) leaves the residual

.. math::

    r(t) = \sum_\ell c_\ell \, (s^{n_\ell} h) * g_\ell(u, y) = \sum_k b_k \, h(t - t_k),

zero on windows without a switch and a copy of the kernel, scaled by the impulse weight,
wherever a switch lies in the window (eq. 14 with ``alpha = 1``). A matched filter,
``m(tau) = sum_i r_i h(t_i - tau)``, peaks at each switch (the kernel's autocorrelation
is symmetric); its noise std follows from the noise std of ``y`` and the composite
kernel (the residual's linear response to one sample of ``y``, correlated with ``h``).
A switch is declared where ``|m| / std(m)`` exceeds the threshold and is the largest
within one support; the instant is timed to sub-sample precision by a parabola through
the three samples around the peak. Windows reaching before the first sample are left
out, and near the ends the matched filter uses the part of ``h`` inside the record, so
switches close to either end are still seen.

Because ``alpha = 1`` has no zeros, there is no blind spot: the seed's ``zeta(t) =
alpha_1(t_k) / alpha_2(t_k)`` is undefined wherever ``alpha(t_k) = 0``; this detector
does not use ``zeta``.

The noise std of ``y`` is estimated from the data alone: the median absolute fourth
difference (the smooth signal's fourth differences are negligible at these rates, and
the few windows holding a switch do not move a median), ``sigma = MAD / 0.6745 /
sqrt(70)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from .filters import BSplineFilter, bspline_bank
from .model import ModelDescription

DEFAULT_THRESHOLD = 4.5  # |m| / std(m) at a switch (7e-6 two-sided Gaussian tail)


def estimate_noise_std(y: np.ndarray) -> float:
    """Noise std of a sampled smooth signal from its median absolute 4th difference."""
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(y) < 10:
        raise ValueError(f"need at least 10 samples to estimate the noise, got {len(y)}")
    d4 = np.diff(y, 4)
    return float(np.median(np.abs(d4 - np.median(d4))) / 0.6744897501960817 / math.sqrt(70.0))


@dataclasses.dataclass
class Detection:
    """Detected switches.

    Attributes:
        times: Instants [s], increasing, to sub-sample precision.
        weights: Estimated impulse weights ``b_k`` (units of the model's top derivative).
        scores: ``|m| / std(m)`` at each detection.
        threshold: The threshold used.
        noise_std: The noise std of ``y`` used.
        score: ``m / std(m)`` at every sample (for plots).
    """

    times: np.ndarray
    weights: np.ndarray
    scores: np.ndarray
    threshold: float
    noise_std: float
    score: np.ndarray


def residual(
    model: ModelDescription,
    coefs: Mapping[str, float],
    y: np.ndarray,
    u: np.ndarray,
    dt: float,
    filt: BSplineFilter,
) -> np.ndarray:
    """The filtered residual ``sum_l c_l (s^{n_l} h) * g_l(u, y)`` at every sample."""
    out = np.zeros(len(y))
    for label in model.labels:
        g = model.g_of(label)(u, y)
        orders = sorted({t.order for t in model.terms if t.label == label})
        bank = bspline_bank(g, dt, filt, orders)
        for term in model.terms:
            if term.label == label:
                c = coefs[term.coef] if isinstance(term.coef, str) else term.coef
                out += c * bank[term.order]
    return out


def detect_switches(
    model: ModelDescription,
    coefs: Mapping[str, float],
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None,
    filt: BSplineFilter,
    *,
    noise_std: float | None = None,
    threshold: float = DEFAULT_THRESHOLD,
) -> Detection:
    """Detect and time the switches of a record (batch).

    Args:
        model: The class-(8) model.
        coefs: Values of its unknowns (e.g. the stage-1 estimate).
        t: Sample times [s], uniform.
        y: Measured output.
        u: Input samples or None.
        filt: The kernel (support shorter than the dwell time).
        noise_std: Noise std of ``y``; default: estimated from ``y``.
        threshold: Detection threshold on ``|m| / std(m)``.

    Returns:
        The detections.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    u = np.zeros_like(y) if u is None else np.asarray(u, dtype=np.float64).reshape(-1)
    n = len(y)
    dt = (t[-1] - t[0]) / (n - 1)
    sigma = estimate_noise_std(y) if noise_std is None else float(noise_std)
    L = round(filt.support / dt)
    if n < 2 * L + 3:
        raise ValueError(
            f"the record ({n} samples) must be longer than two filter supports ({2 * L})"
        )
    r = residual(model, coefs, y, u, dt, filt)
    r[:L] = 0.0  # windows reaching before the first sample
    # The residual's linear response to one sample of y, by a finite difference.
    i0 = n // 2 - L // 2
    eps = 1e-6 * max(1.0, float(np.max(np.abs(y))))
    yp = y.copy()
    yp[i0] += eps
    K = (residual(model, coefs, yp, u, dt, filt)[i0 : i0 + L + 1] - residual(
        model, coefs, y, u, dt, filt)[i0 : i0 + L + 1]) / eps
    H = filt.kernel(np.arange(L + 1) * dt, 0)
    C = np.correlate(np.concatenate([np.zeros(L), K, np.zeros(L)]), H, "valid")
    c_norm = float(np.sqrt(np.dot(C, C)))
    e_full = float(np.dot(H, H))
    # m_j = sum_i r_i H_{i-j}; the valid part of the template for each j.
    rp = np.concatenate([r, np.zeros(L)])
    m = np.correlate(rp, H, "valid")[:n]
    valid = np.concatenate([np.zeros(L), np.ones(n), np.zeros(L)])
    valid[L : 2 * L] = 0.0
    energy = np.correlate(valid, H * H, "valid")[L : L + n]
    energy = np.maximum(energy, 1e-300)
    std = sigma * c_norm * np.sqrt(energy / e_full)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(std > 0, m / std, 0.0)
    # Positions whose template lies (almost) wholly outside the record say nothing.
    z[energy < 1e-9 * e_full] = 0.0
    times, weights, scores = _peaks(z, m / energy, L, threshold, dt)
    return Detection(times + t[0], weights, scores, float(threshold), sigma, z)


def _peaks(z: np.ndarray, b: np.ndarray, w: int, threshold: float, dt: float):
    """Local maxima of ``|z|`` above ``threshold``, the largest within ``w`` samples."""
    a = np.abs(z)
    n = len(a)
    cand = np.flatnonzero(a > threshold)
    times, weights, scores = [], [], []
    for j in cand:
        lo, hi = max(0, j - w), min(n, j + w + 1)
        if int(lo + np.argmax(a[lo:hi])) != j:
            continue
        delta = 0.0
        if 0 < j < n - 1:
            zm, z0, zp = a[j - 1], a[j], a[j + 1]
            den = zm - 2 * z0 + zp
            if den < 0:
                delta = float(np.clip(0.5 * (zm - zp) / den, -0.5, 0.5))
        times.append((j + delta) * dt)
        weights.append(float(b[j]))
        scores.append(float(a[j]))
    return np.array(times), np.array(weights), np.array(scores)
