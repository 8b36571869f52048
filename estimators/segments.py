r"""Piecewise-smooth output models of the four plants, with exact sensitivities.

Between two switches each plant is a smooth second-order ODE,

.. math::

    y'' = a(y, y', u; \theta, s_k) + F_k ,

and at a switch instant ``tau_k`` either the velocity jumps (``y'(tau_k^+) =
y'(tau_k^-) + sigma_k``: thermostat, ball, block, the impulses of class (8) in ``y''``)
or the level ``F`` jumps (the pendulum's Coulomb force: the impulses of eq. (37) in
``y'''``). ``s_k`` is a per-segment sign (the block's ``sgn theta``). Given the
unknowns ``theta``, the initial state ``(y_0, y'_0[, F_0])`` and one nuisance per switch
(``sigma_k`` or ``F_k``), the output on the sample grid follows by integration; the
input is held over each sample period (zero-order hold, as the envs apply it).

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

with ``f = (y', y'')`` the vector field on each side. This is what the stage-2 fit,
the oracle, the naive fit and the Cramér-Rao bound of :mod:`.refine` share.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

# acc(y, v, u, theta, sign) -> (a, da/dy, da/dv, (da/dtheta_j, ...)), all floats.
AccFunction = Callable[[float, float, float, Sequence[float], float], tuple]


@dataclasses.dataclass(frozen=True)
class SegmentModel:
    """A plant as a piecewise-smooth second-order ODE (see the module doc).

    Attributes:
        name: Model name (the :data:`~.presets.MODELS` names).
        theta: Names of the unknowns, in the order ``acc`` reads them.
        jump: ``"velocity"`` (``y'`` jumps at a switch) or ``"level"`` (``F`` jumps).
        acc: The right-hand side and its partial derivatives.
        signed: Whether ``acc`` reads a per-segment sign (``sgn y`` on the segment).
        uses_input: Whether ``acc`` reads the input.
    """

    name: str
    theta: tuple[str, ...]
    jump: str
    acc: AccFunction
    signed: bool = False
    uses_input: bool = False

    @property
    def n_state(self) -> int:
        """Initial-state parameters: ``(y0, v0)``, plus ``F0`` for a level model."""
        return 3 if self.jump == "level" else 2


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
        index: Which of the ``n`` requested samples ``y`` holds (all unless ``stride``).
    """

    y: np.ndarray
    jac: np.ndarray | None
    state: tuple[float, float, float]
    after_switch: list[tuple[float, float, float]]
    index: np.ndarray


def pack(theta: Sequence[float], x0: Sequence[float], eta: Sequence[float], taus=()) -> np.ndarray:
    """One parameter vector ``[theta, x0, eta, taus]``."""
    return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in (theta, x0, eta, taus)])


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
    stride: int = 1,
) -> Trajectory:
    """Integrate the model over ``n`` samples at ``t_i = i dt`` from ``t_start``.

    Args:
        model: The plant.
        theta: Unknowns.
        x0: ``(y, y')`` (``(y, y', F)`` for a level model) at ``t_start``.
        eta: One nuisance per switch: the velocity jump ``sigma_k`` or the new level
            ``F_k``.
        taus: Switch instants [s], increasing, in ``(t_start, (n - 1) dt]``.
        signs: Per-segment sign, ``len(taus) + 1`` values (read by signed models).
        dt: Sample period [s].
        u: Input samples of the whole record, ``u[i]`` held over ``[i dt, (i+1) dt)``.
        n: Samples to return: the first at ``t_start`` (which need not lie on the grid),
            the next ones at the grid points after it.
        t_start: Start time [s].
        jac: Also return the Jacobian.
        time_columns: Add the columns of the instants (with ``jac``).
        stride: Output every ``stride``-th sample only (and the last), integrating with
            that step and the held input read at the RK4 stage times: a cheap
            approximation of the trajectory for Jacobians at high sample rates.

    Returns:
        The trajectory.
    """
    acc, level = model.acc, model.jump == "level"
    th = [float(v) for v in theta]
    taus = [float(v) for v in taus]
    nth, n_k = len(th), len(taus)
    y, v = float(x0[0]), float(x0[1])
    F = float(x0[2]) if level else 0.0
    # Columns of the variational system, each (dy, dv): Phi's two columns, theta, z.
    cols = [[1.0, 0.0], [0.0, 1.0]] + [[0.0, 0.0] for _ in range(nth)]
    if level:
        cols.append([0.0, 0.0])
    forcing = len(cols)
    switch_info = []
    after_switch = []
    k = 0
    sign = float(signs[0])
    i0 = math.floor(t_start / dt + 1e-9) + 1  # the first grid point after t_start
    tcur = float(t_start)

    def deriv(yy, vv, cc, ui):
        a, ay, av, ath = acc(yy, vv, ui, th, sign)
        if not jac:
            return vv, a + F, None
        dc = [[c[1], ay * c[0] + av * c[1]] for c in cc]
        for j in range(nth):
            dc[2 + j][1] += ath[j]
        if level:
            dc[2 + nth][1] += 1.0
        return vv, a + F, dc

    def rk4(h, ui, um=None, ue=None):
        nonlocal y, v, cols
        um = ui if um is None else um
        ue = ui if ue is None else ue
        k1y, k1v, c1 = deriv(y, v, cols, ui)
        hh = 0.5 * h
        if jac:
            m1 = [[c[0] + hh * d[0], c[1] + hh * d[1]] for c, d in zip(cols, c1, strict=True)]
        else:
            m1 = None
        k2y, k2v, c2 = deriv(y + hh * k1y, v + hh * k1v, m1, um)
        if jac:
            m2 = [[c[0] + hh * d[0], c[1] + hh * d[1]] for c, d in zip(cols, c2, strict=True)]
        else:
            m2 = None
        k3y, k3v, c3 = deriv(y + hh * k2y, v + hh * k2v, m2, um)
        if jac:
            m3 = [[c[0] + h * d[0], c[1] + h * d[1]] for c, d in zip(cols, c3, strict=True)]
        else:
            m3 = None
        k4y, k4v, c4 = deriv(y + h * k3y, v + h * k3v, m3, ue)
        s = h / 6.0
        y += s * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        v += s * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        if jac:
            cols = [
                [
                    c[0] + s * (a[0] + 2.0 * b[0] + 2.0 * d[0] + e[0]),
                    c[1] + s * (a[1] + 2.0 * b[1] + 2.0 * d[1] + e[1]),
                ]
                for c, a, b, d, e in zip(cols, c1, c2, c3, c4, strict=True)
            ]

    n_u = len(u)

    def u_at(tt, side):  # the held input at time tt (just after it, or just before)
        return float(u[min(n_u - 1, max(0, math.floor(tt / dt + side)))])

    def step(h):
        if stride == 1:
            rk4(h, ui)
        else:
            rk4(h, u_at(tcur, 1e-9), u_at(tcur + 0.5 * h, 1e-9), u_at(tcur + h, -1e-9))

    n_grid = n
    targets = [i0 + j for j in range(n_grid - 1)]
    if stride > 1:  # every stride-th sample, and the last one
        targets = targets[stride - 1 :: stride] + ([targets[-1]] if (n_grid - 1) % stride else [])
    n = len(targets) + 1
    index = np.array([0] + [j - i0 + 1 for j in targets])
    out = np.empty(n)
    out[0] = y
    if jac:
        rec = np.empty((len(cols), n))
        rec[:, 0] = [c[0] for c in cols]
    for i in range(1, n):
        t1 = targets[i - 1] * dt
        ui = u_at(tcur, 1e-9)
        while k < n_k and taus[k] <= t1 + 1e-9 * dt:  # (as _segment_bounds rounds)
            h = taus[k] - tcur
            if h > 0:
                step(h)
            tcur = float(taus[k])
            a_minus = acc(y, v, ui, th, sign)[0] + F
            v_minus = v
            if level:
                F = float(eta[k])
            else:
                v += float(eta[k])
            sign = float(signs[k + 1])
            after_switch.append((y, v, F))
            if jac:
                a_plus = acc(y, v, ui, th, sign)[0] + F
                phi = ((cols[0][0], cols[1][0]), (cols[0][1], cols[1][1]))
                w_tau = (v_minus - v, a_minus - a_plus)
                z = (cols[forcing - 1][0], cols[forcing - 1][1]) if level else None
                switch_info.append((i, phi, w_tau, z))
                cols[0], cols[1] = [1.0, 0.0], [0.0, 1.0]
                if level:
                    cols[forcing - 1] = [0.0, 0.0]
            k += 1
        h = t1 - tcur
        if h > 0:
            step(h)
        tcur = t1
        out[i] = y
        if jac:
            rec[:, i] = [c[0] for c in cols]
    if not jac:
        return Trajectory(out, None, (y, v, F), after_switch, index)
    # Every nuisance column is a state perturbation carried by the segment's own
    # fundamental matrix Phi_k(t) = Phi(t, tau_k) (reset at each switch; a global
    # Phi(t) Phi(tau)^-1 cancels catastrophically when the state decays, e.g. the
    # thermostat's e^{-a t}).
    n_state = model.n_state
    n_cols = nth + n_state + n_k + (n_k if time_columns else 0)
    J = np.zeros((n, n_cols))
    J[:, :nth] = rec[2 : 2 + nth].T
    vecs = {nth: (1.0, 0.0), nth + 1: (0.0, 1.0)}
    bounds = [0] + [info[0] for info in switch_info] + [n]
    for kk in range(n_k + 1):
        rows = slice(bounds[kk], bounds[kk + 1])
        r0, r1 = rec[0, rows], rec[1, rows]
        for col, (c0, c1) in vecs.items():
            J[rows, col] += r0 * c0 + r1 * c1
        if level:
            J[rows, nth + 2 + kk] += rec[forcing - 1, rows]
        if kk == n_k:
            break
        _, ((p11, p12), (p21, p22)), w_tau, z = switch_info[kk]
        vecs = {col: (p11 * c0 + p12 * c1, p21 * c0 + p22 * c1) for col, (c0, c1) in vecs.items()}
        if level:
            vecs[nth + 2 + kk] = z
        else:
            vecs[nth + n_state + kk] = (0.0, 1.0)
        if time_columns:
            vecs[nth + n_state + n_k + kk] = w_tau
    return Trajectory(out, J, (y, v, F), after_switch, index)


# --------------------------------------------------------------------- the plants


def _thermostat(y, v, u, th, s):
    a = th[0]
    return -a * v, 0.0, -a, (-v,)


def _ball(y, v, u, th, s):
    return -th[0], 0.0, 0.0, (-1.0,)


def _ball_forced(y, v, u, th, s):
    return -th[0] + th[1] * u, 0.0, 0.0, (-1.0, u)


def _pendulum(y, v, u, th, s):
    sn = math.sin(y)
    return -th[0] * sn + u, -th[0] * math.cos(y), 0.0, (-sn,)


def block_acc(alpha: float, g: float) -> AccFunction:
    """Housner's right-hand side ``-p2 [sin(alpha s - theta) + (u/g) cos(alpha s - theta)]``."""

    def acc(y, v, u, th, s):
        ph = alpha * s - y
        sn, cs = math.sin(ph), math.cos(ph)
        r = u / g
        f = sn + r * cs
        return -th[0] * f, -th[0] * (-cs + r * sn), 0.0, (-f,)

    return acc


def segment_model(
    name: str, *, with_input: bool = False, alpha: float = 0.25, g: float = 9.81
) -> SegmentModel:
    """The piecewise-smooth model of a plant (arguments as :func:`~.presets.model_description`).

    The unknowns are those of the annihilation preset: ``a``, ``g`` (and ``m_inv``),
    ``p2``, ``a0``.
    """
    if name == "thermostat":
        return SegmentModel(name, ("a",), "velocity", _thermostat)
    if name == "bouncing-ball":
        if with_input:
            return SegmentModel(name, ("g", "m_inv"), "velocity", _ball_forced, uses_input=True)
        return SegmentModel(name, ("g",), "velocity", _ball)
    if name == "rocking-block":
        if not (0 < alpha < math.pi / 2):
            raise ValueError(f"alpha must be in (0, pi/2) [rad], actual value: {alpha!r}")
        return SegmentModel(
            name, ("p2",), "velocity", block_acc(alpha, g), signed=True, uses_input=True
        )
    if name == "friction-pendulum":
        return SegmentModel(name, ("a0",), "level", _pendulum, uses_input=True)
    from .presets import MODELS

    raise ValueError(f"model must be one of {MODELS}, actual value: {name!r}")
