r"""Switches the detection missed, found by the likelihood ratio of the stage-2 fit.

The matched filter of :mod:`.switching` scores each position by the residual of windows
of one support around it. Within a support of the record's end it has only the first
taps of its template (the windows holding the rest lie past the last sample): its score
there is still a valid test, divided by the noise std of the taps it has, but a weak
one, and its peak times the switch poorly (the impulse's residual is a slow rise there,
whichever tap it starts at). Measured on 20 ball records at 20 Hz-1 kHz (4 noise seeds
each), the filter with the true coefficients found 53 of the 72 impacts in the last
support, timed to 0.45 samples median and 8 at the 90th percentile. Inside the record a
window of one support also sees less than the whole record's fit does (the segments on
either side, the unknowns): a weak jump the filter misses pulls the fit's other
instants and unknowns (measured: the impact before it timed 3-13 samples late). At the
record's start the windows reading before the first sample are left out, and the
template is cut the same way: with an input, the boxes' smooth rule on its held
samples leaves a residual that drifts with ``u'`` on noise-free data, whose cut score
ended in an extra switch there (a forced ball at 1 kHz, 0.38 s).

So, once stage 2 has fitted the record, :func:`add_missed` takes out the instants found
within ``dwell`` of either end, refits the record without them (the instants held),
and scores one more velocity jump at every instant ``tau`` of a half-sample grid at
least ``dwell`` from every instant kept, by the likelihood ratio of the fit with it,

.. math::

    \Lambda(\tau) = \frac{(c_\tau^T P e)^2}{\sigma^2 \, c_\tau^T P c_\tau},

``e`` the residual of the fit, ``c_tau`` the output's response to a unit jump at ``tau``
(the model's own, from :func:`~.segments.simulate`), ``P`` the projection off the fit's
Jacobian (its parameters and instants follow the new jump) and ``sigma`` the data's
noise std: the whole record's evidence for a jump there, the record's ends included,
where the filter's windows are cut short. If the best ``Lambda`` exceeds the detection
threshold squared (the filter's score is in stds), the record is refitted with one
more instant there, the instants free, and the refit is kept if its residual sum of
squares fell by more than ``threshold^2 sigma^2`` (the likelihood ratio measured on the
refit itself); this is repeated while it adds an instant. The correlations over ``tau``
are FFTs, ``O(p n log n)`` a scan for ``p`` parameters and ``n`` samples.

The velocity-jump plants' (thermostat, ball) counterpart of the events stage's extra
events (:func:`~.identify._identify_events`); ``c_tau`` is exact for them, whose
dynamics are linear in the state.
"""

from __future__ import annotations

import math

import numpy as np

from .refine import RefineError, SegmentFit, fit_segments
from .segments import SegmentModel, simulate
from .switching import DEFAULT_THRESHOLD

ROUNDING = 1e-9  # noise std floor, relative to max |y| (as the detector's: noise-free data)
MAX_ADDED = 8  # instants one call may add (each costs a scan and a fit)


def add_missed(
    model: SegmentModel,
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None,
    fit: SegmentFit,
    dwell: float,
    *,
    noise_std: float,
    threshold: float = DEFAULT_THRESHOLD,
    fix_theta=(),
    time_window: float | None = None,
) -> SegmentFit:
    """The fit with its ends' ``dwell`` decided again and the missed jumps added (module doc).

    Args:
        model: The plant (a velocity-jump model; other models' fits are returned as given).
        t: Sample times [s], uniform.
        y: Measured output (NaN where missing).
        u: Input samples, or None.
        fit: The stage-2 fit of the whole record.
        dwell: Lower bound on the dwell time [s]: the ends' spans decided again, and the
            least gap between two instants.
        noise_std: Noise std of ``y`` (floored at :data:`ROUNDING` of ``max |y|``).
        threshold: Detection threshold, in stds (:data:`~.switching.DEFAULT_THRESHOLD`).
        fix_theta: The unknowns held at their values (as :func:`~.refine.fit_segments`).
        time_window: How far a refit may move each instant [s] (default one sample).

    Returns:
        ``fit`` itself if nothing changed or the change does not pay for its instants
        (the residual sum of squares plus ``threshold^2 sigma^2`` an instant is not
        lower), else the refitted record.
    """
    if model.jump != "velocity" or model.signed:
        return fit
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    n = len(t)
    dt = (t[-1] - t[0]) / (n - 1)
    u = np.zeros(n) if u is None else np.asarray(u, dtype=np.float64).reshape(-1)
    ok = np.isfinite(y)
    sigma = max(float(noise_std), ROUNDING * float(np.max(np.abs(y[ok]))))
    fixed = list(fix_theta)
    window = dt if time_window is None else float(time_window)
    taus = np.asarray(fit.switch_times, dtype=np.float64)
    keep = taus[(taus > t[0] + dwell) & (taus < t[-1] - dwell)]
    price = threshold**2 * sigma**2  # what an instant must lower the RSS by
    best = fit
    if len(keep) < len(taus):  # the ends' instants: decided again below
        try:
            best = fit_segments(
                model, t, y, u, keep, fit.theta, free_times=False, spread=(1.0,), fix_theta=fixed
            )
        except RefineError:
            return fit
    for _ in range(MAX_ADDED):
        lam, tau = _scan(model, best, t, y, u, ok, dwell, sigma, fixed)
        if not lam > threshold**2:
            break
        times = np.sort(np.concatenate([best.switch_times, [tau]]))
        try:
            new = fit_segments(
                model,
                t,
                y,
                u,
                times,
                best.theta,
                free_times=True,
                time_window=window,
                spread=(1.0,),
                fix_theta=fixed,
            )
        except RefineError:
            break
        if not best.rss - new.rss > price:
            break
        best = new
    # Deciding the ends again starts from a refit without their instants, which can lead
    # the fit elsewhere: kept only where it is worth its instants, at the price that
    # adding one must pay (measured: a thermostat's first and last switch taken out and
    # put back, a 17 % error and a residual std 1.5x the noise, from 0.9 % and 1.0x).
    if best.rss + price * len(best.switch_times) > fit.rss + price * len(fit.switch_times):
        return fit
    return best


def _scan(model, base, t, y, u, ok, dwell, sigma, fixed):
    """The best likelihood ratio of one more jump on the half-sample grid (module doc).

    Candidates ``(i + 1/2) dt`` at least ``dwell`` from every instant of ``base``.

    Returns:
        ``(Lambda, tau)``: the ratio (0 without a candidate) and its instant [s].
    """
    n = len(t)
    dt = (t[-1] - t[0]) / (n - 1)
    theta = [base.theta[k] for k in model.theta]
    zero = np.zeros(n + 1)
    # the response to a unit jump in y' at 0, at (k + 1/2) dt: the first sample is at the
    # jump, the next ones on the grid after it (linear dynamics: the input cancels)
    one = simulate(model, theta, (0.0, 1.0), [], [], [1.0], dt, zero, n + 1, t_start=0.5 * dt)
    rest = simulate(model, theta, (0.0, 0.0), [], [], [1.0], dt, zero, n + 1, t_start=0.5 * dt)
    phi = (one.y - rest.y)[1:]
    rel = base.switch_times - t[0]
    jac = simulate(
        model, theta, base.x0, base.eta, rel, base.signs, dt, u, n, jac=True, time_columns=True
    ).jac
    cols = np.ones(jac.shape[1], bool)
    cols[: len(model.theta)] = [name not in fixed for name in model.theta]
    q = np.zeros((n, int(cols.sum())))
    q[ok] = np.linalg.qr(jac[ok][:, cols])[0]  # the fit's directions; 0 where y is missing
    e = np.where(ok, y - base.y_fit, 0.0)

    ce, qc = _ahead(e, phi), _ahead(q, phi)  # c_i^T e, c_i^T q for every candidate i
    cc = _ahead(ok.astype(np.float64), phi**2)  # ||c_i||^2
    num = ce - qc @ (q.T @ e)
    den = cc - np.einsum("kp,kp->k", qc, qc)
    tau = t[0] + (np.arange(n - 1) + 0.5) * dt
    allowed = np.ones(n - 1, bool)
    for s in base.switch_times:
        allowed &= np.abs(tau - s) >= dwell
    good = allowed & (den > 1e-9 * cc)
    if not good.any():
        return 0.0, math.nan
    lam = np.where(good, num**2 / (sigma**2 * np.where(good, den, 1.0)), 0.0)
    k = int(np.argmax(lam))
    return float(lam[k]), float(tau[k])


def _ahead(x, kernel):
    """``sum_k kernel_k x_{i + 1 + k}`` for ``i = 0 .. n - 2`` (along ``x``'s first axis)."""
    # imported here: scipy.signal (with scipy.stats) costs a second at import, more than
    # the rest of the package, and only this search uses it
    from scipy.signal import fftconvolve

    n = len(x)
    full = fftconvolve(x, kernel[::-1].reshape((-1,) + (1,) * (x.ndim - 1)), axes=0)
    return full[n : 2 * n - 1]
