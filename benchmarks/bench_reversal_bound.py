"""The least timing error of the pendulum's reversal instants, placed by its own model.

The pendulum's switches are its velocity reversals, ``y'(tau_k) = 0`` (eq. 36): the
instants are functions of the parameters (``a0``, the initial state, the friction level
of each segment), not parameters of their own, so :func:`switch_time_crlb` (instants
free) does not bound them. Here: the Fisher information of those parameters for the
sampled output with the instants following them (the implicit function theorem on
``y'(tau_k) = 0``, see :func:`bound`), and the delta method ``cov(tau) = T cov(p) T^T``
with ``T = d tau / d p``. It prints, per rate, the median bound on the instants' std in
sample periods and 0.674 times it: the least median timing error of an unbiased
estimator with Gaussian errors, for Gaussian noise of the benchmark's std. (The
benchmark's noise is uniform, whose Fisher information is unbounded: for it this is the
asymptotic spread of a least-squares fit, as the refinement is, not a bound on every
estimator.)

Run: ``python benchmarks/bench_reversal_bound.py [--seeds 3]``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import bench_estimators as be
import bench_identify as bi

from impulsive_gym.envs.rollout import relative_noise_std
from impulsive_gym.estimators.refine import fit_segments
from impulsive_gym.estimators.segments import segment_model, simulate

MODEL = "friction-pendulum"


def _velocities(seg, th, x0, eta, taus, signs, dt, u, n) -> np.ndarray:
    """The velocity at each instant (continuous across it: the level jumps, not ``y'``)."""
    tr = simulate(seg, th, x0, eta, taus, signs, dt, u, n)
    return np.array([v for _, v, _ in tr.after_switch])


def bound(dt: float, seed: int) -> np.ndarray:
    """The delta-method bound on each instant's std [sample periods] of one record.

    Parameters ``p = (a0, y0, y'0, F0, F_1..F_K)``, instants ``tau``. The exact Jacobian
    of the samples, ``J_p`` and ``J_tau`` (:func:`~.segments.simulate`); the constraints
    ``g_k = y'(tau_k) = 0`` differentiated by central differences, ``G_p`` and ``G_tau``
    (lower triangular; its diagonal is ``y''(tau_k^-)``); then ``T = -G_tau^-1 G_p``,
    the Jacobian ``J = J_p + J_tau T`` and ``cov(tau) = T (J^T J)^-1 T^T sigma^2``.
    """
    case = be.CASES[MODEL]
    t, y, u, true = bi.record(MODEL, dt, seed)
    sigma = relative_noise_std(y, case.level, case.noise)
    seg = segment_model(MODEL)
    fit = fit_segments(seg, t, y, u, true, [case.truth], free_times=False, fix_theta=True)
    th, x0, eta = [case.truth], np.array(fit.x0), np.array(fit.eta)
    taus = np.asarray(fit.switch_times) - t[0]
    n, k = len(t), len(taus)
    tr = simulate(seg, th, x0, eta, taus, fit.signs, dt, u, n, jac=True, time_columns=True)
    n_p = 1 + len(x0) + k
    J_p, J_tau = tr.jac[:, :n_p], tr.jac[:, n_p:]
    base = np.concatenate([th, x0, eta, taus])
    G = np.empty((k, len(base)))
    for j in range(len(base)):
        h = 1e-7 * max(1.0, abs(base[j]))
        sides = []
        for sgn in (1.0, -1.0):
            q = base.copy()
            q[j] += sgn * h
            sides.append(_velocities(seg, q[:1], q[1:4], q[4:n_p], q[n_p:], fit.signs, dt, u, n))
        G[:, j] = (sides[0] - sides[1]) / (2 * h)
    G_p, G_tau = G[:, :n_p], G[:, n_p:]
    T = -np.linalg.solve(G_tau, G_p)
    Jt = J_p + J_tau @ T
    cov = np.linalg.pinv(Jt.T @ Jt) * sigma**2
    return np.sqrt(np.diag(T @ cov @ T.T)) / dt


def main() -> None:
    """Print the bound per rate."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    print(
        f"{'rate':>6s} {'bound std [dt], median over switches (per seed)':>48s} {'t50 bound':>10s}"
    )
    for dt in bi.RATES[MODEL]:
        meds = [float(np.median(bound(dt, s))) for s in range(args.seeds)]
        print(
            f"{1 / dt:5.0f}H {' '.join(f'{m:.2f}' for m in meds):>48s} "
            f"{0.674 * np.median(meds):10.2f}"
        )


if __name__ == "__main__":
    main()
