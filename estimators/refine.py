r"""Stage 2: output-error fit on the smooth segments, the oracle, the naive fit and the CRLB.

Given switch instants, the whole record is fitted by the model of :mod:`.segments`
(simulate-and-fit: maximum likelihood under white Gaussian noise): the unknowns
``theta``, the initial state and one nuisance per switch (velocity jump or new level),
and optionally the instants themselves. ``y`` (and for the pendulum ``y'``) is continuous
across switches, so every segment informs its neighbours: the pendulum needs this to
approach its bound (per-segment fits leave the slow swing's two constants free on each
segment).

The nuisances are initialised segment by segment (each segment starts from where the
previous one ended; Gauss-Newton steps on its one nuisance), then everything is fitted
jointly by trust-region least squares (:func:`scipy.optimize.least_squares`, analytic
Jacobian) on the orthogonally reduced residual and Jacobian of :func:`~.segments.reduced`:
a few rows per segment with the Gauss-Newton model, residual norm and ``J^T J`` of the
whole record's, so that an iteration costs one pass over the samples and no
``samples x parameters`` matrix is formed. Several starts for ``theta`` (the stage-1
estimate and values around it) each get a few iterations; the one with the smallest
residual is fitted to convergence. Where the record is long for its start (a few
percent off ``theta`` drifts the phase of the late segments), a continuation gives the
start instead: fits of windows of the first switches, each window twice the last.

Baselines: :func:`oracle_fit` is the same fit told the true instants (held fixed);
:func:`naive_fit` ignores the impulses (one smooth segment); :func:`crlb` is the
Cramér-Rao bound ``sqrt([(J^T J)^{-1}]_{theta theta}) sigma`` for Gaussian noise of std
``sigma``, with the instants fixed and the initial state and jump sizes as nuisance
parameters, ``J`` the Jacobian of the noise-free output.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from .segments import SegmentModel, pack, reduced, simulate


class RefineError(ValueError):
    """Bad input to a stage-2 fit."""


@dataclasses.dataclass
class SegmentFit:
    """The result of an output-error fit.

    Attributes:
        theta: Fitted unknowns ``{name: value}``.
        stderr: Their standard errors from the fit (``sigma_hat^2 (J^T J)^{-1}``).
        x0: Fitted initial state ``(y0, y'0[, F0])`` at the first sample.
        eta: One nuisance per switch (velocity jump or new level).
        switch_times: The instants used [s] (fitted when they were free), absolute.
        signs: The per-segment signs used.
        rss: Residual sum of squares.
        noise_std: ``sqrt(rss / (n - n_params))``, the noise level the fit leaves.
        y_fit: Model output at the samples.
        n_starts: Starts tried.
    """

    theta: dict[str, float]
    stderr: dict[str, float]
    x0: tuple[float, ...]
    eta: np.ndarray
    switch_times: np.ndarray
    signs: np.ndarray
    rss: float
    noise_std: float
    y_fit: np.ndarray
    n_starts: int


def _check_record(t, y, u, model: SegmentModel):
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if len(t) < 4 or len(t) != len(y):
        raise RefineError(f"t and y must have one length >= 4, actual lengths: {len(t)}, {len(y)}")
    if u is None:
        if model.uses_input:
            raise RefineError(f"model {model.name!r} needs the input u")
        u = np.zeros_like(y)
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    if len(u) != len(y):
        raise RefineError(f"u must have the length of y ({len(y)}), actual length: {len(u)}")
    if np.count_nonzero(np.isfinite(y)) < 4:
        raise RefineError("y must hold at least 4 finite samples")
    for name, arr in (("t", t), ("u", u)):
        if not np.all(np.isfinite(arr)):
            i = int(np.argmax(~np.isfinite(arr)))
            raise RefineError(f"{name} must be finite, sample {i} is {arr[i]!r}")
    dt = (t[-1] - t[0]) / (len(t) - 1)
    if not dt > 0 or np.max(np.abs(np.diff(t) - dt)) > 1e-6 * dt:
        raise RefineError("t must be uniformly sampled and increasing")
    return t, y, u, float(dt)


def _segment_bounds(taus_rel: np.ndarray, n: int, dt: float) -> np.ndarray:
    """First sample index of each segment (and ``n``): sample ``i`` follows ``tau <= t_i``."""
    first = np.ceil(taus_rel / dt - 1e-9).astype(int)
    return np.concatenate([[0], np.clip(first, 0, n), [n]])


def segment_signs(y: np.ndarray, taus_rel: np.ndarray, dt: float) -> np.ndarray:
    """``sgn y`` on each segment (from the mean of its samples; alternating if empty)."""
    bounds = _segment_bounds(taus_rel, len(y), dt)
    signs = np.empty(len(bounds) - 1)
    for k in range(len(signs)):
        seg = y[bounds[k] : bounds[k + 1]]
        seg = seg[np.isfinite(seg)]
        if len(seg) and np.mean(seg) != 0:
            signs[k] = np.sign(np.mean(seg))
        else:
            signs[k] = -signs[k - 1] if k else 1.0
    return signs


def _local_state(model: SegmentModel, t: np.ndarray, y: np.ndarray, u, theta) -> list[float]:
    """A quadratic through the first samples: ``(y0, y'0[, F0])`` to start the fit from."""
    m = min(len(y), max(3, len(y) // 2))
    c = np.polyfit(t[:m] - t[0], y[:m], 2)
    y0, v0, a0 = float(c[2]), float(c[1]), float(2 * c[0])
    if model.jump == "level":
        return [y0, v0, a0 - model.acc(y0, v0, float(u[0]), theta, 1.0)[0]]
    return [y0, v0]


INIT_SAMPLES = 400  # samples behind the naive fit's initial-state start value


def _initial_nuisance(model, theta, y, u, taus, signs, dt, known=None):
    """Segment-by-segment start values for the initial state and the nuisances.

    Segment 0: a quadratic through its samples, then Gauss-Newton on ``x0``. Segment
    ``k``: it starts from where segment ``k - 1`` ended (a ``"reset"`` model from ``y = 0``
    and the velocity it ended with); Gauss-Newton steps on its one nuisance over its own
    samples (one step is exact where the output is linear in it). ``known``: ``(x0,
    eta)`` of the first ``len(eta)`` switches, taken as they are (the segments after
    them are started as above).
    """
    n = len(y)
    bounds = _segment_bounds(taus, n, dt)
    t = np.arange(n) * dt
    nth = len(theta)
    level = model.jump == "level"
    reset = model.jump == "reset"
    jump_col = nth + (2 if level else 1)
    e0 = max(int(bounds[1]), min(n, 3))
    x0 = _local_state(model, t[:e0], y[:e0], u, theta) if known is None else list(known[0])
    # The naive fit (no switch) would fit the initial state on the whole record here, a
    # full fit of the wrong model: its start takes the first samples only. With switches
    # the first segment is used whole (capping it too, at 400 samples, made a 1 kHz
    # pendulum's oracle fit end 12 % off instead of 6e-5).
    if not len(taus):
        e0 = min(e0, max(INIT_SAMPLES, len(x0) + 1))
    if known is None and e0 >= len(x0) + 1:
        cols = slice(nth, nth + model.n_state)

        def fun0(x):
            return simulate(model, theta, x, [], [], signs[:1], dt, u, e0).y - y[:e0]

        def jac0(x):
            return jacobian(model, theta, x, [], [], signs[:1], dt, u, e0)[:, cols]

        try:
            fitted = least_squares(fun0, x0, jac=jac0, method="lm", max_nfev=100).x
        except (ValueError, np.linalg.LinAlgError):  # a start that blows the state up
            fitted = x0
        x0 = list(fitted) if np.all(np.isfinite(fitted)) else x0

    def segment(j, state, start_t, first, last):
        """Arguments to simulate segment ``j`` and the slice of its own samples.

        From ``state`` at ``start_t`` until the next switch has been applied.
        """
        off = 0 if abs(first * dt - start_t) <= 1e-12 * max(1.0, start_t) else 1
        n_sim = off + (last - first) + (1 if last < n else 0)
        nxt = [float(v) for v in taus[j : j + 1]]
        dummy = [state[2] if level else 0.0] if nxt else []
        args = (model, theta, state, dummy, nxt, signs[j : j + 2], dt, u, n_sim)
        return args, slice(off, off + last - first)

    args, _ = segment(0, x0, 0.0, 0, int(bounds[1]))
    tr = simulate(*args)
    etas = []
    for k, tau in enumerate(taus):
        tau = float(tau)
        before = list(tr.before_switch[0])
        first, last = int(bounds[k + 1]), int(bounds[k + 2])
        obs = y[first:last]

        def run(eta, before=before, k=k, tau=tau, first=first, last=last):
            state = list(before)
            if level:
                state[2] = eta
            elif reset:
                state[0], state[1] = 0.0, eta
            else:
                state[1] += eta
            return segment(k + 1, state, tau, first, last)

        eta = before[2] if level else (before[1] if reset else 0.0)
        if known is not None and k < len(known[1]):
            eta = float(known[1][k])
        elif len(obs):
            for _ in range(2 if model.signed or level else 1):
                args, sl = run(eta)
                tr = simulate(*args, t_start=tau, jac=True)
                r = tr.y[sl] - obs
                jcol = tr.jac[sl, jump_col]
                den = float(jcol @ jcol)
                step = float(jcol @ r) / den if den > 0 else 0.0
                if math.isfinite(step):
                    eta -= step
        etas.append(eta)
        args, _ = run(eta)
        tr = simulate(*args, t_start=tau)
    return x0, etas


GROW_FIRST = 3  # switches in the first window of the continuation (_grown_start)
GROW = 2.0  # each further window holds this many times the switches of the one before


def _grown_start(model, theta, y, y_init, u, taus, signs, dt, fixed):
    """Start values from a continuation over the record (:func:`fit_segments`' ``grow``).

    A long record's output-error fit has a narrow basin: an error in a frequency-like
    unknown shifts the late segments' phase in proportion to their time from the start,
    and the segment-by-segment nuisances of :func:`_initial_nuisance` drift with it
    (measured: 100 s friction-pendulum records of 12-20 reversals, swinging to 1-2.4
    rad, diverged from a stage-1 ``a0`` 1.5 % off and converged from 1 % off). The
    windows hold the first :data:`GROW_FIRST` switches, then :data:`GROW` times as many
    each, until the next would hold them all: each is fitted from the last one's
    estimate, its new segments started where the fitted ones end. A window whose fit
    fails ends the continuation there.

    Returns:
        ``(theta, x0, eta)``: start values for the whole record.
    """
    nth, ns, n_k = len(theta), model.n_state, len(taus)
    bounds = _segment_bounds(taus, len(y), dt)
    known = None
    k = GROW_FIRST
    while k < n_k:
        end = int(bounds[k + 1])
        sub = (taus[:k], signs[: k + 1])
        try:
            with np.errstate(all="ignore"):
                x0, eta = _initial_nuisance(model, theta, y_init[:end], u[:end], *sub, dt, known)
            p = _fit_once(model, theta, x0, eta, *sub, y[:end], u[:end], dt, False, fixed)[0]
        except RefineError:
            break
        theta, known = p[:nth], (p[nth : nth + ns], p[nth + ns :])
        k = max(k + 1, math.ceil(GROW * k))
    with np.errstate(all="ignore"):
        x0, eta = _initial_nuisance(model, theta, y_init, u, taus, signs, dt, known)
    return theta, x0, eta


PROBE_ITERATIONS = 4  # iterations each start gets before the best one is pursued


def jacobian(model, theta, x0, eta, taus, signs, dt, u, n, *, t_start=0.0, time_columns=False):
    """``d y / d p`` at the ``n`` samples (dense: for the short fits of the start values)."""
    return simulate(
        model,
        theta,
        x0,
        eta,
        taus,
        signs,
        dt,
        u,
        n,
        jac=True,
        t_start=t_start,
        time_columns=time_columns,
    ).jac


def _split(p, nth, ns, n_k, free_times, taus):
    """``(theta, x0, eta, taus)`` of a parameter vector (``taus`` when not in it)."""
    return (
        p[:nth],
        p[nth : nth + ns],
        p[nth + ns : nth + ns + n_k],
        p[nth + ns + n_k :] if free_times else taus,
    )


def _fit_once(
    model, theta0, x0, eta0, taus0, signs, y, u, dt, free_times, fixed, max_nfev=60, window=None
):
    """Joint fit from one start (``fixed``: a flag per unknown); ``(p, rss, jac, free)``."""
    nth, ns, n_k = len(theta0), model.n_state, len(taus0)
    n = len(y)
    p0 = pack(theta0, x0, eta0, taus0 if free_times else ())
    free = np.ones(len(p0), bool)
    free[:nth] = ~np.asarray(fixed, bool)

    def full(q):
        p = p0.copy()
        p[free] = q
        return p

    last: dict = {}  # scipy asks for the Jacobian at the point it just evaluated

    def evaluate(q):
        key = q.tobytes()
        if key not in last:
            last.clear()
            parts = _split(full(q), nth, ns, n_k, free_times, taus0)
            with np.errstate(all="ignore"):
                red = reduced(model, *parts, signs, dt, u, y, time_columns=free_times)
            finite = np.all(np.isfinite(red.residual)) and np.all(np.isfinite(red.jac))
            last[key] = red if finite else None  # None: a trial step that blew the state up
        return last[key]

    n_rows = model.n_basis * (n_k + 1) + 1

    def fun(q):
        red = evaluate(q)
        return np.full(n_rows, np.inf) if red is None else red.residual

    def jac(q):
        red = evaluate(q)
        return np.full((n_rows, len(q)), np.nan) if red is None else red.jac[:, free]

    lo = np.full(len(p0), -np.inf)
    hi = np.full(len(p0), np.inf)
    if free_times and n_k:
        edges = np.concatenate([[0.0], taus0, [(n - 1) * dt]])
        mids = 0.5 * (edges[1:] + edges[:-1])
        w = 2 * dt if window is None else window
        lo[nth + ns + n_k :] = np.maximum(mids[:-1], taus0 - w)
        hi[nth + ns + n_k :] = np.minimum(mids[1:], taus0 + w)
        lo[nth + ns + n_k :] = np.minimum(lo[nth + ns + n_k :], taus0 - 1e-9)
        hi[nth + ns + n_k :] = np.maximum(hi[nth + ns + n_k :], taus0 + 1e-9)
    q0 = p0[free]
    if not np.all(np.isfinite(q0)):
        raise RefineError(f"the fit's start values must be finite, actual value: {p0.tolist()!r}")
    # A trial step can overflow scipy's trust-region arithmetic: its NaN would reach
    # scipy.linalg's finite check as a bare ValueError (and warn on the way).
    try:
        with np.errstate(all="ignore"):
            res = least_squares(
                fun,
                q0,
                jac=jac,
                bounds=(lo[free], hi[free]),
                method="trf",
                x_scale="jac",
                ftol=1e-10,
                xtol=1e-10,
                gtol=1e-10,
                max_nfev=max_nfev,
            )
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise RefineError(f"the least-squares fit failed: {exc}") from exc
    rss = float(np.dot(res.fun, res.fun))
    if not (np.all(np.isfinite(res.x)) and math.isfinite(rss)):
        raise RefineError("the least-squares fit ended at a non-finite point")
    return full(res.x), rss, res.jac, free


def fit_segments(
    model: SegmentModel,
    t: np.ndarray,
    y: np.ndarray,
    u: np.ndarray | None,
    switch_times: Sequence[float],
    theta0: Sequence[float] | dict,
    *,
    free_times: bool = True,
    spread: Sequence[float] = (1.0, 0.9, 1.1),
    fix_theta: bool | Sequence[str] = False,
    time_window: float | None = None,
    max_nfev: int = 60,
    grow: bool = False,
) -> SegmentFit:
    """Output-error fit of the whole record with the given switch instants.

    Args:
        model: The plant (:func:`~.segments.segment_model`).
        t: Sample times [s], uniform.
        y: Measured output.
        u: Input samples (held over each period), or None for a plant without input.
        switch_times: Switch instants [s] (absolute, as ``t``), increasing.
        theta0: Start value of the unknowns (sequence in ``model.theta`` order or dict).
        free_times: Fit the instants too (each within ``time_window`` of its start).
        spread: Starts ``theta0 * c`` for each ``c``: each gets a few iterations, the one
            with the smallest residual is fitted to convergence.
        fix_theta: Hold ``theta`` at ``theta0``: all of it (True) or the named unknowns.
            NaN samples of ``y`` are left out of the fit.
        time_window: How far a free instant may move [s] (default two samples).
        max_nfev: Most residual evaluations of the final (converging) fit.
        grow: Start each ``theta`` from a continuation over the record instead
            (:func:`_grown_start`: fits of the first switches, then of growing windows;
            for a long record whose ``theta0`` is a few percent off).

    Returns:
        The fit.

    Raises:
        RefineError: On a malformed record, instants outside it or not increasing, or a
            non-finite start; where the least-squares fit fails.
    """
    t, y, u, dt = _check_record(t, y, u, model)
    if isinstance(theta0, dict):
        theta0 = [theta0[name] for name in model.theta]
    theta0 = np.asarray(theta0, dtype=np.float64).reshape(-1)
    if len(theta0) != len(model.theta) or not np.all(np.isfinite(theta0)):
        raise RefineError(
            f"theta0 must hold {len(model.theta)} finite values {model.theta}, "
            f"actual value: {theta0.tolist()!r}"
        )
    taus = np.asarray(switch_times, dtype=np.float64).reshape(-1) - t[0]
    if len(taus) and (
        not np.all(np.isfinite(taus))
        or np.any(np.diff(taus) <= 0)
        or taus[0] <= 0
        or taus[-1] >= t[-1] - t[0]
    ):
        raise RefineError(
            "switch_times must be finite, increasing and inside the record "
            f"({t[0]!r}, {t[-1]!r}) s, actual value: {(taus + t[0]).tolist()!r}"
        )
    signs = segment_signs(y, taus, dt) if model.signed else np.ones(len(taus) + 1)
    best = None
    if fix_theta is True or fix_theta is False:
        fixed = np.full(len(model.theta), bool(fix_theta))
    else:
        unknown = set(fix_theta) - set(model.theta)
        if unknown:
            raise RefineError(f"fix_theta names unknowns not in {model.theta}: {sorted(unknown)}")
        fixed = np.array([name in fix_theta for name in model.theta])
    starts = [1.0] if fixed.all() else list(spread)
    ok = np.isfinite(y)
    y_init = y if ok.all() else np.interp(np.arange(len(y)), np.flatnonzero(ok), y[ok])
    if not grow:
        with np.errstate(all="ignore"):
            x0, eta = _initial_nuisance(model, theta0, y_init, u, taus, signs, dt)
    nth, ns, n_k = len(theta0), model.n_state, len(taus)

    def attempt(theta, x0, eta, taus_start, nfev):
        return _fit_once(
            model, theta, x0, eta, taus_start, signs, y, u, dt, free_times, fixed, nfev, time_window
        )

    # Every start gets a few iterations; the one with the smallest residual is then
    # fitted to convergence (and kept only if it did not get worse).
    # A start whose fit fails is passed over; the error is raised if every one fails.
    failure = None
    record = (y, y_init, u, taus, signs, dt, fixed)
    for c in starts:
        theta_c = theta0 * c
        try:
            if grow:
                theta_c, x0, eta = _grown_start(model, theta_c, *record)
            fit = attempt(theta_c, x0, eta, taus, PROBE_ITERATIONS if len(starts) > 1 else max_nfev)
        except RefineError as exc:
            failure = exc
            continue
        if best is None or fit[1] < best[1]:
            best = fit
    if best is None:
        raise failure
    if len(starts) > 1:
        try:
            fit = attempt(*_split(best[0], nth, ns, n_k, free_times, taus), max_nfev)
        except RefineError:
            fit = best
        if fit[1] <= best[1]:
            best = fit
    p, rss, J, free = best
    dof = max(1, int(ok.sum()) - int(free.sum()))
    noise = math.sqrt(rss / dof)
    stderr = dict.fromkeys(model.theta, math.nan)
    with np.errstate(all="ignore"):  # a diverged fit's J^T J can overflow: NaN stderr
        JtJ = J.T @ J
    if np.all(np.isfinite(JtJ)):
        try:
            cov = _inverse_information(JtJ) * noise**2  # inf where J cannot tell
            for i, name in enumerate(np.asarray(model.theta)[~fixed]):
                stderr[str(name)] = float(math.sqrt(max(cov[i, i], 0.0)))
        except np.linalg.LinAlgError:
            pass
    parts = _split(p, nth, ns, n_k, free_times, taus)
    taus_fit = parts[3]
    tr = simulate(model, *parts, signs, dt, u, len(y))
    return SegmentFit(
        theta={name: float(p[i]) for i, name in enumerate(model.theta)},
        stderr=stderr,
        x0=tuple(float(v) for v in p[nth : nth + ns]),
        eta=np.array(p[nth + ns : nth + ns + n_k]),
        switch_times=np.asarray(taus_fit) + t[0],
        signs=signs,
        rss=rss,
        noise_std=noise,
        y_fit=tr.y,
        n_starts=len(starts),
    )


def oracle_fit(model, t, y, u, true_switch_times, theta0, **kwargs) -> SegmentFit:
    """The stage-2 fit told the true instants (held fixed): the baseline it should match."""
    return fit_segments(model, t, y, u, true_switch_times, theta0, free_times=False, **kwargs)


def naive_fit(model, t, y, u, theta0, **kwargs) -> SegmentFit:
    """The same output-error fit ignoring the impulses: one smooth segment, one start."""
    kwargs.setdefault("spread", (1.0,))
    return fit_segments(model, t, y, u, [], theta0, free_times=False, **kwargs)


def crlb(
    model: SegmentModel,
    t: np.ndarray,
    y_clean: np.ndarray,
    u: np.ndarray | None,
    switch_times: Sequence[float],
    theta: Sequence[float] | dict,
    noise_std: float,
    *,
    free_times: bool = False,
) -> dict[str, float]:
    """Cramér-Rao bound on the std of each unknown, for white Gaussian noise.

    The instants are fixed (known); the initial state and the jump sizes (levels) are
    nuisance parameters, taken from a fit of the noise-free record ``y_clean`` with
    ``theta`` held at its true value. Fisher information ``J^T J / sigma^2`` with ``J``
    the Jacobian of the sampled output with respect to all parameters.

    Args:
        model: The plant.
        t: Sample times [s].
        y_clean: The noise-free output.
        u: Input samples or None.
        switch_times: The true instants [s].
        theta: The true unknowns.
        noise_std: Noise std, in the units of ``y``, > 0.
        free_times: Count the instants as unknowns too (the bound for an estimator
            that must time the switches itself; by default they are known).

    Returns:
        ``{name: bound on the std}``.
    """
    cov = _crlb_covariance(model, t, y_clean, u, switch_times, theta, noise_std, free_times)
    return {name: float(math.sqrt(cov[i, i])) for i, name in enumerate(model.theta)}


def switch_time_crlb(model, t, y_clean, u, switch_times, theta, noise_std) -> np.ndarray:
    """Cramér-Rao bound on the std of each switch instant [s], the instants unknown.

    The same Fisher information as :func:`crlb` with ``free_times=True`` (the unknowns,
    the initial state, one jump or level per switch and the instants all estimated);
    the bound of an unbiased estimator that times the switches from the output alone.
    For Gaussian errors the median absolute timing error is then at least ``0.674``
    times it. Arguments as :func:`crlb`.

    Returns:
        The bound of each instant [s], shape ``(len(switch_times),)``.
    """
    cov = _crlb_covariance(model, t, y_clean, u, switch_times, theta, noise_std, True)
    n_k = len(switch_times)
    return np.sqrt(np.diag(cov)[len(cov) - n_k :]) if n_k else np.empty(0)


def _crlb_covariance(model, t, y_clean, u, switch_times, theta, noise_std, free_times):
    """Inverse Fisher information of every parameter (order of :func:`~.segments.pack`)."""
    if not (0 < noise_std < math.inf):
        raise RefineError(f"noise_std must be finite and > 0, actual value: {noise_std!r}")
    fit = fit_segments(model, t, y_clean, u, switch_times, theta, free_times=False, fix_theta=True)
    t_arr, y_arr, u_arr, dt = _check_record(t, y_clean, u, model)
    th = [fit.theta[name] for name in model.theta] if isinstance(theta, dict) else list(theta)
    taus = fit.switch_times - t_arr[0]
    J = reduced(
        model, th, fit.x0, fit.eta, taus, fit.signs, dt, u_arr, y_arr, time_columns=free_times
    ).jac
    return _inverse_information(J.T @ J / noise_std**2)


FISHER_RANK_RTOL = 1e-10  # eigenvalue of the unit-diagonal information, relative, that is 0


def _inverse_information(info: np.ndarray) -> np.ndarray:
    """The inverse of a Fisher information matrix; inf for what it does not determine.

    Scaled to a unit diagonal, eigenvalues below :data:`FISHER_RANK_RTOL` of the largest
    are a rank deficiency (e.g. a ball's force constant over the whole record: ``g`` and
    ``1 / m`` enter the output alike): the parameters that such a direction moves get an
    infinite variance, where a pseudo-inverse would give them a finite, wrong one.
    """
    d = np.sqrt(np.clip(np.diag(info), 0.0, None))
    n = len(d)
    seen = d > 0
    cov = np.zeros((n, n))
    if seen.any():
        scaled = info[np.ix_(seen, seen)] / np.outer(d[seen], d[seen])
        w, v = np.linalg.eigh(scaled)
        keep = w > FISHER_RANK_RTOL * w.max()
        inner = (v[:, keep] / w[keep]) @ v[:, keep].T / np.outer(d[seen], d[seen])
        cov[np.ix_(seen, seen)] = inner
        moved = np.zeros(n, dtype=bool)
        moved[np.flatnonzero(seen)] = np.any(np.abs(v[:, ~keep]) > 1e-6, axis=1)
        seen &= ~moved
    lost = ~seen
    cov[lost, :] = np.nan
    cov[:, lost] = np.nan
    cov[lost, lost] = np.inf
    return cov
