r"""The switch gate: the pencil's entrywise equations in the windows without a switch.

By eq. (14) the pencil ``P(theta, t) = Q_0(t) + sum_p theta_p Q_p(t)`` is a sum of one
rank-one term ``b_k h_r(t - t_k) alpha_j(t_k)`` per switch in the window: where the
window holds none, *every entry* vanishes at the true ``theta``,

.. math::

    Q_0(t) + \sum_p \theta_p Q_p(t) = 0 \quad \text{(entrywise, no switch in the window)},

``R J`` equations linear in ``theta``, where the ``2 x 2`` minors of eq. (28) are
quadratic in the error of ``theta`` and their squares quartic: a window without a
switch informs the minors' least squares only to fourth order. Where the unknowns'
matrices ``Q_p`` are data-free (the ball's ``g``: the filtered modulating functions),
these equations have no error in the variables either. The gate finds the windows
without a switch from the data and accumulates their normal equations:

1. every support (``S`` samples, at multiples of ``S``) the gate refreshes ``sigma``,
   the noise std of ``y``: the median, over the last :data:`NOISE_SUPPORTS` supports,
   of each support's median absolute 4th difference, over ``sqrt(70)`` times the
   Gaussian 0.6745 (as :func:`~.switching.estimate_noise_std`; a switch spoils only the
   few differences around it), and the ``theta`` that its test reads: the minors'
   running estimate (not the gate's own, so that the batch path vectorises);
2. the window at sample ``i`` is *flagged* when ``gamma^2 = ||P(theta, t_i)||_F^2``
   (the square rows, eq. 25) exceeds ``(c sigma)^2 theta~^T N theta~``, ``N`` the
   expected Gram matrix of the groups' noise part per unit noise variance (measured once
   at construction on a fixed white-noise record, :data:`~.annihilation.NOISE_CALIBRATION`
   supports; a term nonlinear in ``y``, the block's ``f``, saturates there, but the
   second-derivative filter of ``y`` dominates: 0.017 against < 1e-6 for the block) and
   ``c`` the threshold (3 by default);
3. a switch's term spans the windows ``(t_k, t_k + S dt)`` and is small at both ends,
   so a window counts as switch-free only when no window within ``spread S`` samples of
   it (0.3 by default) is flagged: it is decided ``spread S`` samples later, so the
   running estimate lags the data by that much.

The accepted windows' Gram matrices of ``(Q_0, Q_1, ...)`` are summed in ``A`` and the
estimate is the linear least squares ``A_{pq} theta_q = -A_{p0}`` (``p, q >= 1``), used
once :data:`MIN_ACCEPTED` supports of windows are accepted (half a support: a whole one
left the 3 s block record at the minors' 3.2 %, half gives 2.4 %, the ball and the
thermostat the same). All of it is O(1) a sample
(two medians each support, of ``S`` and of :data:`NOISE_SUPPORTS` values), computed by
the estimator's kernel (:func:`~._kernels._gate_sample`) on each stream's state. Noise-free
data gives ``sigma`` at the rounding level: every window is flagged and the minors'
estimate stays. Measured at the seed's noise over 20 seeds
(``benchmarks/bench_estimators.py``), median error of the ball 2.7 % against 12.6 % for
the minors alone (the known impact times, an oracle, give 1.4 %), thermostat 1.8 %
against 2.4 %.
"""

from __future__ import annotations

import math

import numpy as np

from ._kernels import FAR, MAD, NOISE_SUPPORTS

MIN_ACCEPTED = 0.5  # supports of accepted windows before the gate's estimate is used

__all__ = ["FAR", "MAD", "MIN_ACCEPTED", "NOISE_SUPPORTS", "SwitchGate"]


class SwitchGate:
    """The gate's settings; its per-stream state lives in the estimator's arrays.

    Args:
        n_groups: ``P + 1`` (the known group ``Q_0`` and one per unknown).
        n_entries: Entries of the square pencil, ``R J``.
        support: The filter support in samples.
        noise_gram: ``(P + 1, P + 1)`` expected Gram matrix of the groups' noise part
            per unit noise variance of ``y`` (summed over the entries).
        threshold: ``c`` of the flag test, in noise standard deviations.
        spread: Flag dilation as a fraction of the support.
    """

    def __init__(
        self,
        n_groups: int,
        n_entries: int,
        support: int,
        noise_gram: np.ndarray,
        threshold: float = 3.0,
        spread: float = 0.3,
    ) -> None:
        if not (0 < threshold < math.inf):
            raise ValueError(f"threshold must be finite and > 0, actual value: {threshold!r}")
        if not (0 <= spread <= 1):
            raise ValueError(f"spread must be in [0, 1], actual value: {spread!r}")
        self.n_groups = int(n_groups)
        self.n_entries = int(n_entries)
        self.support = max(int(support), 1)
        self.noise_gram = np.array(noise_gram, dtype=np.float64)
        if self.noise_gram.shape != (self.n_groups, self.n_groups):
            raise ValueError(
                f"noise_gram must have shape ({self.n_groups}, {self.n_groups}), actual "
                f"shape: {self.noise_gram.shape}"
            )
        self.threshold = float(threshold)
        self.spread = float(spread)
        self.lag = max(1, round(spread * self.support))  # samples from flag to decision
        self.min_accepted = max(1, round(MIN_ACCEPTED * self.support))
