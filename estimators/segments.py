r"""Piecewise-smooth output models of the four plants, with exact sensitivities.

Between two switches each plant is a smooth second-order ODE,

.. math::

    y'' = a(y, y', u; \theta, s_k) + F_k ,

and at a switch instant ``tau_k`` either the velocity jumps (``y'(tau_k^+) =
y'(tau_k^-) + sigma_k``: thermostat, ball, the impulses of class (8) in ``y''``, seed eq.
31-32), or the state restarts from ``(y, y')(tau_k^+) = (0, sigma_k)`` (the block, whose
impacts are where ``theta = 0``: each segment starts from its own impact, so that an
error does not grow through the unstable rocking motion from segment to segment, by
``e^{p T}`` over a record of length ``T``), or the level ``F`` jumps (the pendulum's
Coulomb force of eq. 36: the impulses of eq. 37 in ``y'''``). ``s_k`` is a per-segment
sign (the block's ``sgn theta``). Given the unknowns ``theta``, the initial state
``(y_0, y'_0[, F_0])`` and one nuisance per switch (``sigma_k`` or ``F_k``), the output on
the sample grid follows by integration; the input is held over each sample period
(zero-order hold, as the envs apply it).

Integration: classical Runge-Kutta on the sample grid, the step split at each switch
instant inside it (the local error is ``O((omega dt)^5)``: 1e-14 relative at 1 kHz for
the pendulum). The Jacobian of the sampled output with respect to every parameter is
the exact derivative of the same discrete map for ``theta`` and the initial state
(variational equations integrated by the same stages), and follows from the fundamental
matrix ``Phi(t, tau_k)`` of each segment for the nuisances and the instants:

.. math::

    \frac{\partial x(t)}{\partial \sigma_k} = \Phi(t, \tau_k) e_2, \qquad
    \frac{\partial x(t)}{\partial \tau_k} = \Phi(t, \tau_k)
        \left(f(\tau_k^-) - f(\tau_k^+)\right), \qquad t > \tau_k,

with ``f = (y', y'')`` the vector field on each side. On segment ``k`` every column of
the Jacobian is therefore a combination of a few *basis* functions of that segment (the
``theta`` sensitivities, the two columns of ``Phi(t, tau_k)`` and, for a level model,
``d x / d F_k``): ``J_k = B_k M_k`` with ``B_k`` of ``2 + n_theta (+1)`` columns and a
coefficient map ``M_k`` (:func:`coefficient_maps`). :func:`reduced` uses this to hand the
stage-2 fit an orthogonally reduced residual and Jacobian of a few rows per segment (the
same Gauss-Newton model as the full ``n``-row problem), so that its cost per iteration is
linear in the samples and independent of the number of switches, and no ``n x n_params``
matrix is ever formed. This is what the stage-2 fit, the oracle, the naive fit and the
Cramér-Rao bound of :mod:`.refine` share.

The per-sample arithmetic is one set of numba kernels: :func:`acc` (every plant's
right-hand side, dispatched on an integer model code), :func:`integrate` (the
trajectory with its variational columns) and :func:`segment_grams` (the per-segment
Gram matrices of the basis and its products with the residual).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from ._cache import configure

configure()  # a writable cache directory before the first @njit(cache=True) below

# Model codes of the kernels' right-hand side.
THERMOSTAT, BALL, BALL_FORCED, PENDULUM, BLOCK = 0, 1, 2, 3, 4


@njit(cache=True)
def acc(code, y, v, u, th, s, alpha, g):
    """Every plant's right-hand side ``a(y, y', u; theta, s)`` and its partial derivatives.

    Thermostat ``-a y'`` (eq. 8 with ``g_1 = y'``); ball ``-g`` (``-g + m_inv u`` with a
    force input; eq. 30); Housner's rocking block ``-p2 [sin(alpha s - y) + (u/g)
    cos(alpha s - y)]``; the friction pendulum's ``-a0 sin y + u`` (eq. 36, its friction
    level ``F`` added by the caller).

    Args:
        code: Model code (:data:`THERMOSTAT`, :data:`BALL`, :data:`BALL_FORCED`,
            :data:`PENDULUM`, :data:`BLOCK`).
        y: Output.
        v: Its derivative.
        u: Input (held value).
        th: Unknowns, float64 array in the model's order.
        s: Segment sign (the block's ``sgn theta``).
        alpha: The block's slenderness angle [rad] (read by the block only).
        g: Gravity [m/s^2] (read by the block only).

    Returns:
        ``(a, da/dy, da/dv, da/dtheta_0, da/dtheta_1)`` (0 for an absent unknown).
    """
    if code == THERMOSTAT:
        return -th[0] * v, 0.0, -th[0], -v, 0.0
    if code == BALL:
        return -th[0], 0.0, 0.0, -1.0, 0.0
    if code == BALL_FORCED:
        return -th[0] + th[1] * u, 0.0, 0.0, -1.0, u
    if code == PENDULUM:
        sn = math.sin(y)
        return -th[0] * sn + u, -th[0] * math.cos(y), 0.0, -sn, 0.0
    ph = alpha * s - y  # BLOCK
    sn, cs = math.sin(ph), math.cos(ph)
    r = u / g
    f = sn + r * cs
    return -th[0] * f, -th[0] * (-cs + r * sn), 0.0, -f, 0.0


@njit(cache=True)
def _column_rates(cols, ay, av, d0, d1, nth, level, out):
    """The variational equations ``d/dt (dy, dv) = (dv, a_y dy + a_v dv + forcing)``."""
    for j in range(cols.shape[0]):
        out[j, 0] = cols[j, 1]
        out[j, 1] = ay * cols[j, 0] + av * cols[j, 1]
    out[2, 1] += d0
    if nth > 1:
        out[3, 1] += d1
    if level:
        out[2 + nth, 1] += 1.0


@njit(cache=True)
def _rk4(code, th, alpha, g, nth, level, y, v, F, s, ui, h, jac, cols, k, tmp):
    """One classical Runge-Kutta step of the state and (with ``jac``) its columns.

    ``cols`` (updated in place): the variational columns ``(dy, dv)``: ``Phi``'s two,
    one per unknown, and ``d / d F`` for a level model. ``k`` (4, n_cols, 2) and ``tmp``
    are work arrays. Returns the new ``(y, v)``.
    """
    ky = kv = 0.0  # the previous stage's slopes
    sy = sv = 0.0  # their weighted sums
    for stage in range(4):
        c = 0.0 if stage == 0 else (h if stage == 3 else 0.5 * h)
        yy = y + c * ky
        vv = v + c * kv
        if jac and stage > 0:
            for j in range(cols.shape[0]):
                tmp[j, 0] = cols[j, 0] + c * k[stage - 1, j, 0]
                tmp[j, 1] = cols[j, 1] + c * k[stage - 1, j, 1]
        a, ay, av, d0, d1 = acc(code, yy, vv, ui, th, s, alpha, g)
        ky, kv = vv, a + F
        weight = 1.0 if stage == 0 or stage == 3 else 2.0
        sy += weight * ky
        sv += weight * kv
        if jac:
            _column_rates(cols if stage == 0 else tmp, ay, av, d0, d1, nth, level, k[stage])
    w = h / 6.0
    if jac:
        for j in range(cols.shape[0]):
            for q in range(2):
                cols[j, q] += w * (k[0, j, q] + 2.0 * k[1, j, q] + 2.0 * k[2, j, q] + k[3, j, q])
    return y + w * sy, v + w * sv


@njit(cache=True)
def integrate(code, th, alpha, g, level, reset, x0, eta, taus, signs, dt, u, t_start, n, jac):
    r"""The sampled trajectory of the piecewise-smooth model, with its variational columns.

    RK4 on the sample grid, each step split at a switch inside it; at ``tau_k`` the
    velocity jumps by ``eta_k`` (eq. 31-32), the level is set to ``eta_k`` (eq. 36-37) or
    (``reset``) the state is set to ``(0, eta_k)``, and the segment's fundamental matrix
    ``Phi(t, tau_k)`` restarts from the identity (with ``reset`` the ``theta`` columns
    restart from 0: the state after the switch does not depend on ``theta``).

    Args:
        code: Model code (see :func:`acc`).
        th: Unknowns (float64 array).
        alpha: The block's slenderness angle [rad].
        g: The block's gravity [m/s^2].
        level: Whether the model is a level model (``x0`` holds ``F_0``).
        reset: Whether a switch sets the state to ``(0, eta_k)`` (a ``"reset"`` model).
        x0: Initial state ``(y, y'[, F])`` at ``t_start``.
        eta: One nuisance per switch.
        taus: Switch instants [s], increasing.
        signs: Per-segment signs (``len(taus) + 1``).
        dt: Sample period [s].
        u: Input samples of the whole record (held over each period).
        t_start: Start time [s]; the first output is at it, the next ones at the grid
            points after it.
        n: Samples to return.
        jac: Also integrate the variational columns.

    Returns:
        ``(y, basis, n_applied, index, phi, w, z, after, final, before)``: the output
        ``(n,)``; the basis ``(n, 2 + n_theta [+ 1])`` (``Phi``'s first row, ``d y / d
        theta``, ``d y / d F`` of the segment; ``(0, .)`` without ``jac``); how many
        switches were applied; per applied switch the first sample after it, ``Phi`` at
        its end ``(2, 2)``, the state perturbation of a later instant (``f(tau^-) -
        f(tau^+)``, or ``-f(tau^+)`` with ``reset``) and ``(dy, dv) / d F`` at it; the
        state ``(y, y', F)`` just after each switch and after the last sample; the state
        just before each switch.
    """
    nth = th.shape[0]
    n_k = taus.shape[0]
    nc = 2 + nth + (1 if level else 0)
    y, v = x0[0], x0[1]
    F = x0[2] if level else 0.0
    cols = np.zeros((nc, 2))
    cols[0, 0] = 1.0
    cols[1, 1] = 1.0
    k4 = np.zeros((4, nc, 2))
    tmp = np.zeros((nc, 2))
    out = np.empty(n)
    basis = np.empty((n if jac else 0, nc))
    index = np.zeros(n_k, np.int64)
    phi = np.zeros((n_k, 2, 2))
    w = np.zeros((n_k, 2))
    z = np.zeros((n_k, 2))
    after = np.zeros((n_k, 3))
    before = np.zeros((n_k, 3))
    n_u = u.shape[0]
    k = 0
    s = signs[0]
    i0 = math.floor(t_start / dt + 1e-9) + 1  # the first grid point after t_start
    tcur = t_start
    out[0] = y
    if jac:
        for j in range(nc):
            basis[0, j] = cols[j, 0]
    for i in range(1, n):
        t1 = (i0 + i - 1) * dt
        ui = u[min(n_u - 1, max(0, math.floor(tcur / dt + 1e-9)))]
        while k < n_k and taus[k] <= t1 + 1e-9 * dt:  # (as refine's segment bounds round)
            h = taus[k] - tcur
            if h > 0:
                y, v = _rk4(code, th, alpha, g, nth, level, y, v, F, s, ui, h, jac, cols, k4, tmp)
            tcur = taus[k]
            a_minus = acc(code, y, v, ui, th, s, alpha, g)[0] + F
            v_minus = v
            before[k, 0], before[k, 1], before[k, 2] = y, v, F
            if level:
                F = eta[k]
            elif reset:
                y, v = 0.0, eta[k]
            else:
                v += eta[k]
            s = signs[k + 1]
            after[k, 0], after[k, 1], after[k, 2] = y, v, F
            if jac:
                a_plus = acc(code, y, v, ui, th, s, alpha, g)[0] + F
                index[k] = i
                for r in range(2):
                    for c in range(2):
                        phi[k, r, c] = cols[c, r]
                if reset:  # x(tau^+) = (0, eta_k) is held: the segment shifts with tau
                    w[k, 0], w[k, 1] = -v, -a_plus
                    for j in range(2, 2 + nth):
                        cols[j, 0] = cols[j, 1] = 0.0
                else:
                    w[k, 0], w[k, 1] = v_minus - v, a_minus - a_plus
                if level:
                    z[k, 0], z[k, 1] = cols[nc - 1, 0], cols[nc - 1, 1]
                    cols[nc - 1, 0] = cols[nc - 1, 1] = 0.0
                cols[0, 0], cols[0, 1], cols[1, 0], cols[1, 1] = 1.0, 0.0, 0.0, 1.0
            k += 1
        h = t1 - tcur
        if h > 0:
            y, v = _rk4(code, th, alpha, g, nth, level, y, v, F, s, ui, h, jac, cols, k4, tmp)
        tcur = t1
        out[i] = y
        if jac:
            for j in range(nc):
                basis[i, j] = cols[j, 0]
    final = np.array([y, v, F])
    return out, basis, k, index, phi, w, z, after, final, before


@njit(cache=True)
def segment_grams(basis, y_model, y_obs, bounds):
    r"""Per segment, the Gram matrix of the basis and its product with the residual.

    For segment ``k`` (samples ``bounds[k]`` to ``bounds[k + 1]``), with ``B_k`` its basis
    rows and ``r = y_model - y_obs`` (NaN samples of ``y_obs`` left out):
    ``G_k = B_k^T B_k``, ``b_k = B_k^T r`` and ``r^T r``; with the coefficient maps these
    give ``J^T J = sum_k M_k^T G_k M_k`` and ``J^T r = sum_k M_k^T b_k``.

    Returns:
        ``(G, b, rr)`` of shapes ``(K, nc, nc)``, ``(K, nc)``, ``(K,)``.
    """
    n_seg = bounds.shape[0] - 1
    nc = basis.shape[1]
    G = np.zeros((n_seg, nc, nc))
    b = np.zeros((n_seg, nc))
    rr = np.zeros(n_seg)
    for k in range(n_seg):
        for i in range(bounds[k], bounds[k + 1]):
            if not math.isfinite(y_obs[i]):
                continue
            r = y_model[i] - y_obs[i]
            rr[k] += r * r
            for p in range(nc):
                bp = basis[i, p]
                b[k, p] += bp * r
                for q in range(p + 1):
                    G[k, p, q] += bp * basis[i, q]
        for p in range(nc):
            for q in range(p):
                G[k, q, p] = G[k, p, q]
    return G, b, rr


@dataclasses.dataclass(frozen=True)
class SegmentModel:
    """A plant as a piecewise-smooth second-order ODE (see the module doc).

    Attributes:
        name: Model name (the :data:`~.presets.MODELS` names).
        theta: Names of the unknowns, in the order :func:`acc` reads them.
        jump: ``"velocity"`` (``y'`` jumps at a switch), ``"reset"`` (the state is set
            to ``(0, sigma_k)``: ``y`` is 0 at a switch, the velocity after it free) or
            ``"level"`` (``F`` jumps).
        code: The kernels' model code (see :func:`acc`).
        signed: Whether the right-hand side reads a per-segment sign (``sgn y``).
        uses_input: Whether the right-hand side reads the input.
        alpha: The block's slenderness angle [rad] (unused by the other plants).
        g: The block's gravity [m/s^2] (unused by the other plants).
    """

    name: str
    theta: tuple[str, ...]
    jump: str
    code: int
    signed: bool = False
    uses_input: bool = False
    alpha: float = 0.25
    g: float = 9.81

    @property
    def n_state(self) -> int:
        """Initial-state parameters: ``(y0, v0)``, plus ``F0`` for a level model."""
        return 3 if self.jump == "level" else 2

    @property
    def n_basis(self) -> int:
        """Basis functions per segment: ``Phi``'s two, one per unknown, ``d/dF`` (level)."""
        return 2 + len(self.theta) + (1 if self.jump == "level" else 0)

    def acc(self, y: float, v: float, u: float, theta: Sequence[float], s: float) -> tuple:
        """The right-hand side and its partial derivatives (:func:`acc`).

        Returns:
            ``(a, da/dy, da/dv, (da/dtheta_j, ...))``.
        """
        th = np.asarray(theta, dtype=np.float64)
        a, ay, av, d0, d1 = acc(
            self.code, float(y), float(v), float(u), th, float(s), self.alpha, self.g
        )
        return a, ay, av, (d0, d1)[: len(self.theta)]


@dataclasses.dataclass
class Trajectory:
    """What :func:`simulate` returns.

    Attributes:
        y: Model output at the samples, shape ``(n,)``.
        jac: ``d y / d p``, shape ``(n, n_params)`` (None unless asked), columns in the
            order of :func:`pack`: ``theta``, initial state, nuisances, then the instants
            when they are free.
        state: ``(y, y', F)`` after the last sample.
        after_switch: ``(y, y', F)`` just after each switch.
        before_switch: ``(y, y', F)`` just before each switch.
    """

    y: np.ndarray
    jac: np.ndarray | None
    state: tuple[float, float, float]
    after_switch: list[tuple[float, float, float]]
    before_switch: list[tuple[float, float, float]]


def pack(theta: Sequence[float], x0: Sequence[float], eta: Sequence[float], taus=()) -> np.ndarray:
    """One parameter vector ``[theta, x0, eta, taus]``."""
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in (theta, x0, eta, taus)])


def _f64(v) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(v, dtype=np.float64).reshape(-1))


def _run(model, theta, x0, eta, taus, signs, dt, u, n, t_start, jac):
    """:func:`integrate` with its arguments in the kernel's dtypes (one specialisation)."""
    return integrate(
        int(model.code),
        _f64(theta),
        float(model.alpha),
        float(model.g),
        model.jump == "level",
        model.jump == "reset",
        _f64(x0),
        _f64(eta),
        _f64(taus),
        _f64(signs),
        float(dt),
        _f64(u),
        float(t_start),
        int(n),
        bool(jac),
    )


def _segment_maps(model, n_k, n, run, time_columns):
    """Each segment's first sample (and ``n``) and coefficient map, from a jac :func:`_run`.

    Returns:
        ``bounds`` (int64, ``n_applied + 2`` values) and the :func:`coefficient_maps`.
    """
    _, _, n_applied, index, phi, w, z, _, _, _ = run
    bounds = np.concatenate([[0], index[:n_applied], [n]]).astype(np.int64)
    return bounds, coefficient_maps(model, n_k, phi, w, z, n_applied, time_columns)


def coefficient_maps(
    model: SegmentModel,
    n_k: int,
    phi: np.ndarray,
    w: np.ndarray,
    z: np.ndarray,
    n_applied: int,
    time_columns: bool,
) -> list[np.ndarray]:
    """Each segment's map ``M_k`` from its basis to the Jacobian's columns (``J_k = B_k M_k``).

    Every nuisance column is a state perturbation carried by the segment's own
    fundamental matrix ``Phi_k(t) = Phi(t, tau_k)`` (reset at each switch; a global
    ``Phi(t) Phi(tau)^-1`` cancels catastrophically when the state decays, e.g. the
    thermostat's ``e^{-a t}``): ``(1, 0)`` and ``(0, 1)`` for ``(y_0, y'_0)``, ``e_2`` for
    a velocity jump, ``f(tau^-) - f(tau^+)`` for an instant, and ``d x / d F_k`` at the end
    of its segment for a level. A ``"reset"`` model's state after a switch depends on
    its own nuisance and instant alone (``e_2`` and ``-f(tau^+)``): nothing is carried
    over from the segments before.

    Args:
        model: The plant.
        n_k: Switches (nuisances) in the parameter vector.
        phi: ``Phi`` at the end of each segment, ``(n_applied, 2, 2)``.
        w: ``f(tau^-) - f(tau^+)`` at each switch (``-f(tau^+)`` for a reset model).
        z: ``(dy, dv) / d F`` at the end of each segment (level models).
        n_applied: Switches inside the simulated span.
        time_columns: Add the columns of the instants.

    Returns:
        ``n_applied + 1`` arrays of shape ``(n_basis, n_params)``.
    """
    nth, ns = len(model.theta), model.n_state
    level = model.jump == "level"
    reset = model.jump == "reset"
    n_cols = nth + ns + n_k + (n_k if time_columns else 0)
    V = np.zeros((2, n_cols))  # the (y, y') perturbation each column carries into a segment
    V[0, nth] = V[1, nth + 1] = 1.0
    maps = []
    for kk in range(n_applied + 1):
        M = np.zeros((model.n_basis, n_cols))
        M[:2] = V
        M[2 + np.arange(nth), np.arange(nth)] = 1.0
        if level:
            M[2 + nth, nth + 2 + kk] = 1.0  # F_0 (in x0), then F_1, F_2, ... (in eta)
        maps.append(M)
        if kk == n_applied:
            break
        V = np.zeros_like(V) if reset else phi[kk] @ V
        if level:
            V[:, nth + 2 + kk] = z[kk]
        else:
            V[:, nth + ns + kk] = (0.0, 1.0)
        if time_columns:
            V[:, nth + ns + n_k + kk] = w[kk]
    return maps


def simulate(
    model: SegmentModel,
    theta: Sequence[float],
    x0: Sequence[float],
    eta: Sequence[float],
    taus: Sequence[float],
    signs: Sequence[float],
    dt: float,
    u: np.ndarray,
    n: int,
    *,
    t_start: float = 0.0,
    jac: bool = False,
    time_columns: bool = False,
) -> Trajectory:
    """Integrate the model over ``n`` samples at ``t_i = i dt`` from ``t_start``.

    Args:
        model: The plant.
        theta: Unknowns.
        x0: ``(y, y')`` (``(y, y', F)`` for a level model) at ``t_start``.
        eta: One nuisance per switch: the velocity jump ``sigma_k``, the velocity after
            the switch (``"reset"``) or the new level ``F_k``.
        taus: Switch instants [s], increasing, in ``(t_start, (n - 1) dt]``.
        signs: Per-segment sign, ``len(taus) + 1`` values (read by signed models).
        dt: Sample period [s].
        u: Input samples of the whole record, ``u[i]`` held over ``[i dt, (i+1) dt)``.
        n: Samples to return: the first at ``t_start`` (which need not lie on the grid),
            the next ones at the grid points after it.
        t_start: Start time [s].
        jac: Also return the (dense) Jacobian; the fit itself uses :func:`reduced`.
        time_columns: Add the columns of the instants (with ``jac``).

    Returns:
        The trajectory.
    """
    run = _run(model, theta, x0, eta, taus, signs, dt, u, n, t_start, jac)
    out, basis, n_applied, _, _, _, _, after, final, before = run
    after_switch = [tuple(float(x) for x in row) for row in after[:n_applied]]
    before_switch = [tuple(float(x) for x in row) for row in before[:n_applied]]
    state = tuple(float(x) for x in final)
    if not jac:
        return Trajectory(out, None, state, after_switch, before_switch)
    bounds, maps = _segment_maps(model, len(eta), n, run, time_columns)
    J = np.empty((n, maps[0].shape[1]))
    for kk, M in enumerate(maps):
        J[bounds[kk] : bounds[kk + 1]] = basis[bounds[kk] : bounds[kk + 1]] @ M
    return Trajectory(out, J, state, after_switch, before_switch)


@dataclasses.dataclass
class Reduced:
    """The output-error residual and Jacobian, orthogonally reduced (:func:`reduced`).

    Attributes:
        residual: ``Q^T r`` and ``||(I - Q Q^T) r||``: a few values per segment whose
            sum of squares is the residual sum of squares.
        jac: ``Q^T J``, shape ``(len(residual), n_params)``: ``jac^T jac = J^T J``.
        rss: ``r^T r``.
        y: The model output at the samples.
    """

    residual: np.ndarray
    jac: np.ndarray
    rss: float
    y: np.ndarray


# Eigenvalues of a segment's scaled Gram matrix below this fraction of the largest are
# directions the segment's samples do not resolve (e.g. a segment of one sample).
RANK_TOLERANCE = 1e-15


def reduced(model, theta, x0, eta, taus, signs, dt, u, y_obs, *, time_columns=False) -> Reduced:
    r"""The residual ``r = y_model - y_obs`` and Jacobian ``J`` of the fit, reduced.

    On segment ``k`` the Jacobian is ``B_k M_k`` (module doc). With ``Q_k`` an orthonormal
    basis of ``B_k``'s columns (``B_k = Q_k R_k``, from the eigenvectors of the scaled
    Gram matrix ``G_k``), the block-diagonal ``Q`` spans every column of ``J``, so

    .. math::

        \|r + J \delta\|^2 = \|Q^T r + R M \delta\|^2 + \|(I - Q Q^T) r\|^2

    for every step ``delta``: the reduced pair has the Gauss-Newton model, the residual
    norm, ``J^T J`` and ``J^T r`` of the full one, in ``n_basis`` rows per segment plus
    one. NaN samples of ``y_obs`` are left out. Arguments as :func:`simulate` (the
    samples from ``t = 0``, ``n = len(y_obs)``).

    Returns:
        The reduced residual and Jacobian.
    """
    y_obs = _f64(y_obs)
    n = len(y_obs)
    run = _run(model, theta, x0, eta, taus, signs, dt, u, n, 0.0, True)
    out, basis = run[0], run[1]
    bounds, maps = _segment_maps(model, len(eta), n, run, time_columns)
    G, b, rr = segment_grams(basis, out, y_obs, bounds)
    nb = model.n_basis
    res = np.zeros(nb * (len(eta) + 1) + 1)  # (rows of switches past the end stay 0)
    jac = np.zeros((len(res), maps[0].shape[1]))
    if not (np.all(np.isfinite(G)) and np.all(np.isfinite(b)) and np.all(np.isfinite(rr))):
        return Reduced(np.full(len(res), np.inf), jac * np.nan, math.inf, out)
    # every segment at once (one eigh of the stack: a call per segment cost a tenth of a
    # fit); a direction the segment does not resolve is a zero row
    K = len(maps)
    Gk, bk = G[:K], b[:K]
    d = np.sqrt(np.diagonal(Gk, axis1=1, axis2=2))
    d = np.where(d > 0, d, 1.0)
    lam, vec = np.linalg.eigh(Gk / (d[:, :, None] * d[:, None, :]))
    keep = lam > RANK_TOLERANCE * np.maximum(lam[:, -1:], 0.0)
    root = np.sqrt(np.where(keep, lam, 1.0))
    vt = np.swapaxes(vec, 1, 2)  # rows: the eigenvectors
    # B = Q R with R = Lambda^1/2 V^T D; Q^T r = R^-T B^T r = Lambda^-1/2 V^T D^-1 b
    qtr = np.einsum("kij,kj->ki", vt, bk / d) / root
    rm = (root[:, :, None] * (vt * d[:, None, :])) @ np.stack(maps)
    qtr[~keep] = 0.0
    rm[~keep] = 0.0
    res[: nb * K] = qtr.reshape(-1)
    jac[: nb * K] = rm.reshape(nb * K, -1)
    rss = float(rr.sum())
    res[-1] = math.sqrt(max(rss - float(res @ res), 0.0))
    return Reduced(res, jac, rss, out)


# --------------------------------------------------------------------- the plants


def segment_model(
    name: str, *, with_input: bool = False, alpha: float = 0.25, g: float = 9.81
) -> SegmentModel:
    """The piecewise-smooth model of a plant (arguments as :func:`~.presets.model_description`).

    The unknowns are those of the annihilation preset: ``a``, ``g`` (and ``m_inv``),
    ``p2``, ``a0``.
    """
    if name == "thermostat":
        return SegmentModel(name, ("a",), "velocity", THERMOSTAT)
    if name == "bouncing-ball":
        if with_input:
            return SegmentModel(name, ("g", "m_inv"), "velocity", BALL_FORCED, uses_input=True)
        return SegmentModel(name, ("g",), "velocity", BALL)
    if name == "rocking-block":
        if not (0 < alpha < math.pi / 2):
            raise ValueError(f"alpha must be in (0, pi/2) [rad], actual value: {alpha!r}")
        return SegmentModel(
            name,
            ("p2",),
            "reset",
            BLOCK,
            signed=True,
            uses_input=True,
            alpha=float(alpha),
            g=float(g),
        )
    if name == "friction-pendulum":
        return SegmentModel(name, ("a0",), "level", PENDULUM, uses_input=True)
    from .presets import MODELS

    raise ValueError(f"model must be one of {MODELS}, actual value: {name!r}")
