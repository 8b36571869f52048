"""``impulsive-gym reproduce``: the seed paper's Figures 2-7, its settings beside ours.

Each figure is drawn from data of this library's plants (the thermostat's fixed switching
sequence in closed form, the ball and the pendulum from their envs) and estimated with
its estimators. Where the seed's own setting is inconsistent, the seed's setting and the
corrected one are drawn side by side and the panel titles say which is which:

* Sec. 4.1 (thermostat): ``b = 5`` with ``a = 1.3`` never reaches the upper band
  (``b / a = 3.85 < max1 = 4``), so the fixed sequence is impossible; ``b = 6.5`` makes
  every switch of it fall in its band. The filter ``((1 - e^{-1.5 s})/s)^4`` has support
  6 s for a 2 s dwell time: a window then holds up to three switches.
* Sec. 5.2 (pendulum): eq. (38) as printed drops the Leibniz term ``- h w_3`` and flips
  the sign of the input's terms; it is transcribed literally here and compared with the
  derived model.

The command writes the PNG files and ``REPRODUCTION.md`` (settings and final numbers)
into ``--out``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import click
import numpy as np

from impulsive_gym.agents.evaluation import settle_time
from impulsive_gym.envs.rollout import relative_noise, rollout
from impulsive_gym.estimators import (
    AnnihilationEstimator,
    BSplineFilter,
    EstimatorConfig,
    ModulatingFunction,
    identify,
    make_estimator,
    model_description,
)

DT = 0.02  # [s], the seed's sampling period (Sec. 5.3)
SEQUENCE = (0.0, 2.0, 5.0, 8.0, 10.0, 13.0, 15.0, 17.0, 20.0)  # [s], Sec. 4.1
BANDS = ((0.0, 1.0), (4.0, 5.0))  # [K], (min1, min2), (max1, max2)
A_TRUE = 1.3  # [1/s] (the seed writes a = -1.3 for the loss rate)


class _SeedAlpha(ModulatingFunction):
    """A seed modulating function that does not annihilate ``y(0)`` by itself.

    The seed sets ``y(0) = 0`` instead (end of Sec. 4.1; Sec. 5.2 assumes zero initial
    conditions), so the check of eq. (6) is waived for the records built that way.
    """

    def check_annihilates(self, n: int) -> None:
        """Waived: the record starts from zero initial conditions."""


def _seed_alpha(base: ModulatingFunction) -> _SeedAlpha:
    return _SeedAlpha(base.omega, base.coeffs, name=base.name)


@dataclasses.dataclass
class Outcome:
    """The final numbers of one estimate, for REPRODUCTION.md."""

    figure: str
    plant: str
    setting: str
    name: str  # the unknown, with its unit
    truth: float
    stage1: float
    refined: float | None
    t2: float  # [s], time after which the running estimate stays within 2 %
    target: float | None = None  # the estimator's accuracy target at this noise, if any

    def row(self) -> str:
        """The markdown table row."""
        err1 = self.stage1 / self.truth - 1
        if self.refined is None:
            ref = "-"
        else:
            ref = f"{self.refined:.5g} ({100 * (self.refined / self.truth - 1):+.2f} %)"
        t2 = "never" if math.isinf(self.t2) else f"{self.t2:.1f} s"
        target = "-" if self.target is None else f"{100 * self.target:g} %"
        return (
            f"| {self.figure} | {self.plant} | {self.setting} | {self.name} = {self.truth:g} "
            f"| {self.stage1:.5g} ({100 * err1:+.2f} %) | {ref} | {t2} | {target} |"
        )

    def meets(self, value: float | None) -> bool | None:
        """Whether ``value`` is within the target (None without a target or a value)."""
        if self.target is None or value is None:
            return None
        return abs(value / self.truth - 1) <= self.target


def _time_to_2pct(t: np.ndarray, est: np.ndarray, truth: float) -> float:
    return settle_time(t, np.abs(est / truth - 1))


def _units(base: str, power: int) -> str:
    """``base`` times ``s^power``, written for an axis label."""
    if power == 0:
        return base
    return f"{base} s" if power == 1 else f"{base} s^{power}"


def _estimate_axes(ax, truth, name, unit, ylim, title, refined=None) -> None:
    """Finish an estimate-over-time panel: the refined value, the truth, limits, labels."""
    if refined is not None:
        ax.axhline(refined, color="C3", ls="-.", lw=1, label=f"refined (stage 2) {refined:.4f}")
    ax.axhline(truth, color="k", ls="--", lw=1, label=f"true {name} = {truth:g}")
    ax.set_ylim(*ylim)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{name} [{unit}]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------- thermostat


def thermostat_record(b: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free samples of the heater switched at the seed's fixed sequence, ``y(0) = 0``.

    On over ``[t_1, t_2)``, off over ``[t_2, t_3)``, ... (eq. 10), in closed form:
    ``y' = -a y + b q``.
    """
    t = np.arange(round(duration / DT) + 1) * DT
    y = np.empty_like(t)
    times = [*SEQUENCE, math.inf]
    y_start, on = 0.0, True
    for k in range(len(SEQUENCE)):
        lo, hi = times[k], times[k + 1]
        eq = b / A_TRUE if on else 0.0
        sel = (t >= lo) & (t < hi)
        y[sel] = eq + (y_start - eq) * np.exp(-A_TRUE * (t[sel] - lo))
        if math.isfinite(hi):
            y_start = eq + (y_start - eq) * math.exp(-A_TRUE * (hi - lo))
        on = not on
    return t, y


def seed_thermostat_config() -> EstimatorConfig:
    """The seed's thermostat design (Sec. 4.1, 5.3).

    ``h_1 = ((1 - e^{-1.5 s})/s)^4``, ``h_2 = e^{-0.3 s} h_1``, ``alpha_1 = sin(2 t)``,
    ``alpha_2 = sin^2(2 t)``.
    """
    alphas = (
        _seed_alpha(ModulatingFunction.sin_power(2.0, 1)),
        _seed_alpha(ModulatingFunction.sin_power(2.0, 2)),
    )
    return EstimatorConfig(BSplineFilter(4, 1.5), (0.0, 0.3), (0, 1), alphas)


def _pencil(est: AnnihilationEstimator, t, y, u=None) -> np.ndarray:
    """The square pencil ``Q`` (groups, rows, columns, samples) of a whole record."""
    u = np.zeros_like(y) if u is None else u
    est.reset()  # the record from its start, whatever the estimator ran before
    Q = est.pencil(t, y, u, all_rows=False)
    est.reset()  # the estimator runs the record again from the start
    return Q


def figures_thermostat(out: Path, plt, rng_seed: int, refine: bool) -> list[Outcome]:
    """Figures 2 and 7."""
    duration = 24.0
    settings = [
        ("seed: b = 5, h = ((1-e^{-1.5s})/s)^4 (support 6.3 s)", 5.0, "seed"),
        ("corrected: b = 6.5, preset filters (support < 2 s dwell)", 6.5, "corrected"),
    ]
    outcomes = []
    fig2, ax2 = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    fig7, ax7 = plt.subplots(1, 2, figsize=(12, 3.8), sharey=True)
    for col, (title, b, kind) in enumerate(settings):
        t, y_true = thermostat_record(b, duration)
        y = y_true + relative_noise(np.random.default_rng(rng_seed), y_true, 0.03, "gaussian")
        if kind == "seed":
            model = model_description("thermostat")
            est = AnnihilationEstimator(model, seed_thermostat_config(), DT)
        else:
            est = make_estimator("thermostat", DT, dwell=2.0)
        # Fig. 2: the realisation of eq. (17) with a known: h * [alpha_k (y'' + a y')].
        Q = _pencil(est, t, y)
        P = Q[0] + A_TRUE * Q[1]
        ax = ax2[0, col]
        ax.plot(t, y, lw=0.6, color="0.6", label="measured (3 % noise)")
        ax.plot(t, y_true, lw=1.2, color="C0", label="true")
        for lo, hi in BANDS:
            ax.axhspan(lo, hi, color="C2", alpha=0.12)
        for tj in SEQUENCE:
            ax.axvline(tj, color="k", lw=0.5, ls=":")
        ax.set_ylabel("temperature y [K]")
        reach = b / A_TRUE * (1 - math.exp(-2 * A_TRUE))
        ax.set_title(
            f"{title}\nheater off at y(2 s) = {reach:.2f} K "
            + ("(below the band [4, 5]: impossible)" if reach < 4 else "(inside [4, 5])"),
            fontsize=9,
        )
        ax.legend(fontsize=8, loc="upper right")
        ax = ax2[1, col]
        for j in range(2):
            name = est.config.alphas[j].name
            ax.plot(
                t,
                P[0, j],
                lw=1.0,
                label=f"h_1 * [alpha_{j + 1} (y'' + a y')], alpha_{j + 1} = {name}",
            )
        for tj in SEQUENCE:
            ax.axvline(tj, color="k", lw=0.5, ls=":")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"eq. (17) [{_units('K', est.config.filt.order - 2)}]")
        ax.legend(fontsize=7, loc="upper right")
        support = est.config.support
        ax.set_title(
            f"filter support {support:.2f} s vs dwell 2 s: "
            + ("windows span several switches" if support > 2 else "one switch per window"),
            fontsize=9,
        )
        # Fig. 7: the estimate of a by the least squares of eq. (41)-(42).
        r = est.run(t, y)
        t2 = _time_to_2pct(t, r.params["a"], A_TRUE)
        refined = None
        if refine and kind != "seed":
            refined = identify("thermostat", t, y, dwell=2.0).params["a"]
        ax = ax7[col]
        ax.plot(t, r.params["a"], lw=1.2, label="running estimate (eq. 41-42)")
        heading = f"{title}\nfinal {r.final.params['a']:.4f}"
        _estimate_axes(ax, A_TRUE, "a", "1/s", (0, 2 * A_TRUE), heading, refined)
        label = "seed (b = 5, 6.3 s filter)" if kind == "seed" else "corrected (b = 6.5, preset)"
        outcomes.append(
            Outcome(
                "7",
                "thermostat, Gaussian 3 %",
                label,
                "a [1/s]",
                A_TRUE,
                r.final.params["a"],
                refined,
                t2,
                0.03 if kind != "seed" else None,
            )
        )
    fig2.suptitle("Figure 2: the thermostat's eq. (16)/(18), sequence {0, 2, 5, ..., 20} s")
    fig2.tight_layout()
    fig2.savefig(out / "fig2_thermostat_eq16.png", dpi=100)
    fig7.suptitle("Figure 7: estimate of the thermostat's a (3 % Gaussian noise)")
    fig7.tight_layout()
    fig7.savefig(out / "fig7_thermostat_a.png", dpi=100)
    plt.close(fig2)
    plt.close(fig7)
    return outcomes


# --------------------------------------------------------------------------- ball

BALL_TRUTH = 9.81  # [m/s^2]


def _seed_ball_kernels(t: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Eq. (35): ``h_1 = ((1 - e^{-2 s / 3})/s)^3`` and ``h_2 = 1 / (1 + 0.25 s)^4``."""
    h1 = BSplineFilter(3, 2.0 / 3.0).kernel(t)
    h2 = 4.0**4 * t**3 * np.exp(-4.0 * t) / 6.0  # the impulse response of 1/(1 + s/4)^4
    return [("seed h_1 = ((1-e^{-2s/3})/s)^3", h1), ("seed h_2 = 1/(1+0.25s)^4", h2)]


def figures_ball(out: Path, plt, rng_seed: int, refine: bool) -> list[Outcome]:
    """Figures 3 and 4 (the benchmark's ball: dropped from 10 m, 3 % Gaussian noise)."""
    dwell = 0.9  # [s], flights are >= 0.93 s during the 9 s record
    rec = rollout("impulsive/BouncingBall-v0", 9.0, seed=0, options={"y0": 10.0}, dt=DT)
    t, y_true, u = rec.t, rec.y_true, rec.u
    y = y_true + relative_noise(np.random.default_rng(rng_seed), y_true, 0.03, "gaussian")
    est = make_estimator("bouncing-ball", DT, dwell=dwell)
    Q = _pencil(est, t, y, u)
    config = est.config
    fig3, ax3 = plt.subplots(1, 2, figsize=(12, 4))
    ax = ax3[0]
    ax.plot(t, y, lw=0.6, color="0.6", label="measured (3 % noise)")
    ax.plot(t, y_true, lw=1.2, label="true")
    for tk in rec.switch_times:
        ax.axvline(tk, color="k", lw=0.5, ls=":")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("height y [m]")
    ax.set_title("ball dropped from 10 m, e = 0.8 (dotted: true impacts)", fontsize=9)
    ax.legend(fontsize=8)
    ax = ax3[1]
    for r, _tau in enumerate(config.row_delays):
        for j, _alpha in enumerate(config.alphas):
            ax.plot(t, Q[0, r, j], lw=0.9, label=f"h_{r + 1} * [alpha_{j + 1} y'']")
    for tk in rec.switch_times:
        ax.axvline(tk, color="k", lw=0.5, ls=":")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"M_1(y) entries [{_units('m', config.filt.order - 2)}]")
    ax.set_title(
        "realisation of M_1(y) (eq. 34) from y alone, no derivative of the data\n"
        f"h_2 = h_1 delayed {config.row_delays[1]:.2f} s; alpha_j as in Figure 4",
        fontsize=9,
    )
    ax.legend(fontsize=7, ncol=3)
    fig3.suptitle("Figure 3: bouncing-ball trajectory and the realisation of M_1(y)")
    fig3.tight_layout()
    fig3.savefig(out / "fig3_ball_M1.png", dpi=100)
    plt.close(fig3)

    fig4, ax4 = plt.subplots(1, 3, figsize=(15, 4))
    tk = np.linspace(0.0, 3.0, 601)
    ax = ax4[0]
    for tau in config.row_delays:
        f = dataclasses.replace(config.filt, delay=tau)
        ax.plot(
            tk,
            f.kernel(tk),
            lw=1.2,
            label=f"ours: N = {f.order}, T = {f.knot:.2f} s, tau = {tau:.2f} s",
        )
    for name, h in _seed_ball_kernels(tk):
        ax.plot(tk, h, lw=1.0, ls="--", label=name)
    ax.axvline(dwell, color="k", lw=0.8, ls=":", label=f"dwell bound {dwell} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("h(t) [s^(N-1)]")
    ax.set_title("filters (ours inside the dwell bound; the seed's h_2 is not compact)", fontsize=9)
    ax.legend(fontsize=7)
    ax = ax4[1]
    ta = np.linspace(0.0, 6.0, 601)
    for alpha in config.alphas:
        ax.plot(ta, alpha(ta), lw=1.2, label=f"ours: {alpha.name}")
    ax.plot(ta, np.sin(ta) ** 2, ls="--", lw=1.0, label="seed alpha_1 = sin^2 t")
    ax.plot(ta, np.sin(ta) ** 3, ls="--", lw=1.0, label="seed alpha_2 = sin^3 t")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("alpha(t) [-]")
    ax.set_title("modulating functions (vanish at 0 with their first derivative)", fontsize=9)
    ax.legend(fontsize=7)
    r = est.run(t, y, u)
    refined = identify("bouncing-ball", t, y, u, dwell=dwell).params["g"] if refine else None
    ax = ax4[2]
    ax.plot(t, r.params["g"], lw=1.2, label="running estimate (stage 1)")
    title = "estimate of g (the seed's 'mass': the coefficient\nof the constant term of eq. 30)"
    ylim = (0.5 * BALL_TRUTH, 1.5 * BALL_TRUTH)
    _estimate_axes(ax, BALL_TRUTH, "g", "m/s^2", ylim, title, refined)
    fig4.suptitle("Figure 4: filters and modulating functions, and the estimate (3 % noise)")
    fig4.tight_layout()
    fig4.savefig(out / "fig4_ball_estimate.png", dpi=100)
    plt.close(fig4)
    t2 = _time_to_2pct(t, r.params["g"], BALL_TRUTH)
    return [
        Outcome(
            "4",
            "bouncing ball, Gaussian 3 %",
            "preset (dwell 0.9 s)",
            "g [m/s^2]",
            BALL_TRUTH,
            r.final.params["g"],
            refined,
            t2,
            0.05,
        )
    ]


# --------------------------------------------------------------------------- pendulum

A0_TRUE = 0.2  # [1/s^2]


def seed_input(t: float) -> float:
    """The seed's input ``u = 0.12 sin(0.2 t) cos(0.1 t)`` [rad/s^2] (Sec. 5.2)."""
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


def _filter(kernel: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``(h * x)(t_n)`` by the trapezoid rule on the grid, the first sample weighted 1/2."""
    x = x.copy()
    x[0] *= 0.5
    return np.convolve(x, kernel)[: len(x)] * DT


def eq38_estimate(
    t: np.ndarray, y: np.ndarray, u: np.ndarray, printed: bool
) -> tuple[np.ndarray, float]:
    """The seed's Sec. 5.2 estimator transcribed literally, with its filters and functions.

    ``alpha_1 = 1``, ``alpha_2 = sin(0.3 t)``, ``h_1 = ((1 - e^{-sT/5})/s)^5``,
    ``h_2 = e^{-sT/5} h_1``, ``T = 8`` s; ``M_0 = s h v_0 - h v_1`` (eq. 39) and
    ``M_1`` as printed in eq. (38), ``s^3 h w_0 - 3 s^2 h w_1 + 3 s h w_2 + s h z_0 - h z_1``
    (``printed=True``), or as derived from eq. (37),
    ``... + 3 s h w_2 - h w_3 - s h z_0 + h z_1``; then ``a0`` from the least squares of
    eq. (41)-(42) on ``det(M_1 + a0 M_0) = c_0 + a0 c_1 + a0^2 c_2``, running.

    Returns:
        The running estimate and its final value.
    """
    knot = 8.0 / 5.0
    filters = [BSplineFilter(5, knot), BSplineFilter(5, knot, delay=knot)]
    alphas = [ModulatingFunction.constant(1.0), ModulatingFunction.sin_power(0.3, 1)]
    grid = np.arange(round(filters[1].support / DT) + 1) * DT
    sin_y = np.sin(y)
    M1 = np.zeros((2, 2, len(t)))
    M0 = np.zeros((2, 2, len(t)))
    for i, f in enumerate(filters):
        sk = [f.kernel(grid, k) for k in range(4)]  # s^k h, k = 0..3
        for j, alpha in enumerate(alphas):
            da = [alpha(t, m) for m in range(4)]
            w = [d * y for d in da]
            v = [d * sin_y for d in da]
            z = [d * u for d in da]
            m1 = _filter(sk[3], w[0]) - 3 * _filter(sk[2], w[1]) + 3 * _filter(sk[1], w[2])
            if printed:
                m1 += _filter(sk[1], z[0]) - _filter(sk[0], z[1])
            else:
                m1 += -_filter(sk[0], w[3]) - _filter(sk[1], z[0]) + _filter(sk[0], z[1])
            M1[i, j] = m1
            M0[i, j] = _filter(sk[1], v[0]) - _filter(sk[0], v[1])
    c0 = M1[0, 0] * M1[1, 1] - M1[0, 1] * M1[1, 0]
    c2 = M0[0, 0] * M0[1, 1] - M0[0, 1] * M0[1, 0]
    c1 = M1[0, 0] * M0[1, 1] + M0[0, 0] * M1[1, 1] - M1[0, 1] * M0[1, 0] - M0[0, 1] * M1[1, 0]
    # eq. (42): [c_1 c_2] (a, a^2)^T = -c_0 in the least-squares sense, cumulatively.
    s11, s12, s22 = np.cumsum(c1 * c1), np.cumsum(c1 * c2), np.cumsum(c2 * c2)
    r1, r2 = np.cumsum(-c1 * c0), np.cumsum(-c2 * c0)
    det = s11 * s22 - s12 * s12
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(
            det > 1e-300 * np.maximum(s11 * s22, 1e-300), (s22 * r1 - s12 * r2) / det, np.nan
        )
    return a, float(a[-1])


def _row_directions(P: np.ndarray) -> np.ndarray:
    """Unit row direction of each pencil ``P[:, :, n]`` (top right singular vector), (J, n).

    While one switch ``t_j`` lies in the window every row of ``P`` is a multiple of
    ``(alpha_1(t_j), ..., alpha_J(t_j))``, so this direction is constant there; with two
    columns it is the seed's null vector ``(alpha_2, -alpha_1)(t_j)`` turned by 90 degrees.
    """
    _, _, vh = np.linalg.svd(np.moveaxis(P, -1, 0))
    xi = vh[:, 0, :].T
    return xi * np.where(xi[0] < 0, -1.0, 1.0)  # the sign is free: alpha_1 > 0 after its rise


def figures_pendulum(out: Path, plt, rng_seed: int, refine: bool) -> list[Outcome]:
    """Figures 5 (+-4 % noise) and 6 (+-1 %), zero initial conditions as in the seed."""
    dwell = 5.5  # [s], the reversals of this record are >= 7.9 s apart
    rec = rollout(
        "impulsive/FrictionPendulum-v0",
        60.0,
        seed=0,
        options={"y0": 0.0},
        input_fn=seed_input,
        dt=DT,
    )
    t, y_true, u = rec.t, rec.y_true, rec.u
    outcomes = []
    for figure, level in (("5", 0.04), ("6", 0.01)):
        y = y_true + relative_noise(np.random.default_rng(rng_seed), y_true, level, "uniform")
        est = make_estimator("friction-pendulum", DT, dwell=dwell)
        r = est.run(t, y, u)
        refined = (
            identify("friction-pendulum", t, y, u, dwell=dwell).params["a0"] if refine else None
        )
        final = r.final.params["a0"]
        t2 = _time_to_2pct(t, r.params["a0"], A0_TRUE)
        label = f"+-{100 * level:g} % of max y"
        outcomes.append(
            Outcome(
                figure,
                f"friction pendulum, uniform {label}",
                "corrected model, preset",
                "a0 [1/s^2]",
                A0_TRUE,
                final,
                refined,
                t2,
                0.01 if level == 0.04 else None,
            )
        )
        if figure == "5":
            seed_printed, seed_final = eq38_estimate(t, y, u, printed=True)
            seed_derived, derived_final = eq38_estimate(t, y, u, printed=False)
            for name, run_, fin in (
                ("seed filters, eq. (38) as printed", seed_printed, seed_final),
                ("seed filters, eq. (38) derived anew", seed_derived, derived_final),
            ):
                outcomes.append(
                    Outcome(
                        "5",
                        f"friction pendulum, uniform {label}",
                        name,
                        "a0 [1/s^2]",
                        A0_TRUE,
                        fin,
                        None,
                        _time_to_2pct(t, run_, A0_TRUE),
                    )
                )
            fig, axes = plt.subplots(1, 3, figsize=(16, 4))
            ax = axes[0]
            ax.plot(t, y, lw=0.6, color="0.6", label=f"measured ({label})")
            ax.plot(t, y_true, lw=1.2, label="true angle y")
            for tj in rec.switch_times:
                ax.axvline(tj, color="k", lw=0.5, ls=":")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("y [rad]")
            ax2 = ax.twinx()
            ax2.plot(t, u, lw=0.8, color="C2", label="u = 0.12 sin(0.2t) cos(0.1t)")
            ax2.set_ylabel("u [rad/s^2]", color="C2")
            ax.legend(fontsize=8, loc="upper left")
            ax2.legend(fontsize=8, loc="lower right")
            ax.set_title("pendulum from rest (dotted: reversals and sticks)", fontsize=9)
            ax = axes[1]
            ax.plot(
                t, r.params["a0"], lw=1.2, label=f"running estimate (stage 1), final {final:.4f}"
            )
            title = "corrected: the model derived from eq. (37), preset filters"
            _estimate_axes(ax, A0_TRUE, "a0", "1/s^2", (-0.1, 0.4), title, refined)
            ax = axes[2]
            ax.plot(
                t,
                seed_printed,
                lw=1.2,
                color="C1",
                label=f"eq. (38) as printed, final {seed_final:.4f}",
            )
            ax.plot(
                t,
                seed_derived,
                lw=1.2,
                color="C4",
                label=f"eq. (38) derived anew, final {derived_final:.4f}",
            )
            title = "seed's filters and functions (T = 8 s): printed vs derived"
            _estimate_axes(ax, A0_TRUE, "a0", "1/s^2", (-0.1, 0.4), title)
            fig.suptitle("Figure 5: pendulum trajectories and the estimate of a0 (+-4 % noise)")
            fig.tight_layout()
            fig.savefig(out / "fig5_pendulum_a0.png", dpi=100)
            plt.close(fig)
        else:
            Q = _pencil(est, t, y, u)
            xi = _row_directions(Q[0] + final * Q[1])
            fig, axes = plt.subplots(1, 2, figsize=(12, 4))
            ax = axes[0]
            config = est.config
            for k, tj in enumerate(rec.switch_times):
                ax.axvspan(
                    tj,
                    tj + config.support,
                    color="0.85",
                    label="a switch in the window" if k == 0 else None,
                )
            for j in range(len(config.alphas)):
                ax.plot(
                    t, xi[j], ".", ms=1.5, color=f"C{j}", label=f"xi_{j + 1} (column alpha_{j + 1})"
                )
            for k, tj in enumerate(rec.switch_times):
                true = np.array([float(alpha(tj)) for alpha in config.alphas])
                true *= np.sign(true[0]) / np.linalg.norm(true)
                for j in range(len(config.alphas)):
                    ax.plot(
                        [tj, tj + config.support],
                        [true[j]] * 2,
                        color=f"C{j}",
                        lw=1.5,
                        ls="--",
                        label="alpha_j(t_j) / |alpha(t_j)| (truth)" if k == j == 0 else None,
                    )
            ax.set_xlabel("t [s]")
            ax.set_ylabel("normalised eigenvector [-]")
            ax.set_title(
                "row direction of M_1 + a0 M_0 (carries zeta, eq. 15): constant while a switch\n"
                "lies in the window (shaded), random where the pencil vanishes",
                fontsize=9,
            )
            ax.legend(fontsize=8, markerscale=6)
            ax = axes[1]
            ax.plot(
                t, r.params["a0"], lw=1.2, label=f"running estimate (stage 1), final {final:.4f}"
            )
            title = "corrected model, preset filters"
            _estimate_axes(ax, A0_TRUE, "a0", "1/s^2", (0.1, 0.3), title, refined)
            fig.suptitle("Figure 6: normalised eigenvector and the estimate of a0 (+-1 % noise)")
            fig.tight_layout()
            fig.savefig(out / "fig6_pendulum_eigenvector.png", dpi=100)
            plt.close(fig)
    return outcomes


# --------------------------------------------------------------------------- report

FIGURES = {
    "fig2_thermostat_eq16.png": "Figure 2: eq. (16)/(18) for the thermostat, the seed's "
    "setting (b = 5, 6.3 s filter) beside the corrected one (b = 6.5, preset filters)",
    "fig3_ball_M1.png": "Figure 3: ball trajectory and the realisation of M_1(y), eq. (34)",
    "fig4_ball_estimate.png": "Figure 4: filters and modulating functions (ours and the "
    "seed's eq. 35), and the estimate of g",
    "fig5_pendulum_a0.png": "Figure 5: pendulum under u = 0.12 sin(0.2t) cos(0.1t), +-4 % "
    "noise; a0 from the corrected model, and from eq. (38) as printed vs derived",
    "fig6_pendulum_eigenvector.png": "Figure 6: normalised null vector of the pencil and a0 "
    "at +-1 % noise",
    "fig7_thermostat_a.png": "Figure 7: the thermostat's a by the least squares of eq. "
    "(41)-(42), seed's setting beside the corrected one",
}

SETTINGS = """\
All records are sampled at the seed's 0.02 s; noise seed {seed}. Stage 1 is the running
annihilation estimate (its final value), refined the two-stage `identify` (switch
detection and an output-error fit of the whole record); t -> 2 % is when the running
estimate enters 2 % of the truth for good.

* **Thermostat** (Sec. 4.1, 5.3): `y' = -a y + b q`, `a = 1.3` 1/s (the seed writes
  `-1.3`), bands `[0, 1]` and `[4, 5]` K, heater on at the fixed instants 0, 5, 10, 15 s
  and off at 2, 8, 13, 17, 20 s, `y(0) = 0`, Gaussian noise of std 3 % of max y. Seed's
  setting: `b = 5` (the heater then stops at 3.56 K, never in the upper band: the
  sequence is impossible), `h_1 = ((1 - e^{{-1.5 s}})/s)^4`, `h_2 = e^{{-0.3 s}} h_1`
  (support 6.3 s for a 2 s dwell time), `alpha = sin(2t), sin^2(2t)`. Corrected: `b = 6.5`
  (every switch of the sequence inside its band) and the preset filters for a 2 s dwell
  bound.
* **Bouncing ball** (Sec. 5.1): dropped from 10 m, `e = 0.8`, `g = 9.81` m/s^2, 9 s,
  Gaussian noise of std 3 % of max y; the preset for a 0.9 s dwell bound (the record's
  flights are >= 0.93 s). The seed's eq. (35) uses the IIR filter `1/(1 + 0.25 s)^4`,
  which this library's compactly supported bank does not realise: Figure 4 draws it for
  comparison only. The seed's "mass" is the coefficient of the constant term of its
  eq. (30), `g` here.
* **Friction pendulum** (Sec. 5.2): `y'' + a0 sin y = F + u`, `a0 = 0.2` 1/s^2,
  Coulomb levels `c1 = 0.02`, `c2 = 0.01` rad/s^2, zero initial conditions,
  `u = 0.12 sin(0.2t) cos(0.1t)`, 60 s, uniform noise of +-4 % (Figure 5) and +-1 %
  (Figure 6) of max|y|; the preset for a 5.5 s dwell bound. The seed's setting
  (`alpha = 1, sin(0.3t)`, `h_1 = ((1 - e^{{-sT/5}})/s)^5`, `h_2 = e^{{-sT/5}} h_1`,
  `T = 8` s, eq. 38-39 and the least squares of eq. 41-42) is transcribed literally, once
  with eq. (38) as printed and once with `M_1` derived from eq. (37)
  (`... + 3 s h w_2 - h w_3 - s h z_0 + h z_1`).
"""


def _accuracy(outcomes: list[Outcome]) -> str:
    """A sentence on the estimates against the estimator's targets (issue 3, criterion 2)."""
    scored = [o for o in outcomes if o.target is not None]
    parts = []
    for stage, pick in (("refined", lambda o: o.refined), ("stage-1", lambda o: o.stage1)):
        verdicts = [o.meets(pick(o)) for o in scored]
        if any(v is None for v in verdicts):
            continue
        if all(verdicts):
            parts.append(f"every {stage} estimate is within it")
        else:
            missed = [
                f"{o.plant.split(',')[0]} ({100 * (pick(o) / o.truth - 1):+.1f} %)"
                for o, v in zip(scored, verdicts, strict=True)
                if not v
            ]
            parts.append(f"the {stage} estimate misses it for the {', '.join(missed)}")
    return (
        "Target: the estimator's accuracy at these noise levels (median relative error "
        "over 20 seeds: thermostat 3 %, ball 5 %, pendulum 1 %), here on one seed: "
        + "; ".join(parts)
        + ". The medians over 20 seeds are in the README's estimator benchmark."
    )


def write_report(out: Path, outcomes: list[Outcome], seed: int, refine: bool) -> Path:
    """Write ``REPRODUCTION.md`` into ``out``."""
    lines = [
        "# Reproduction of the seed paper's Figures 2-7",
        "",
        "Written by `impulsive-gym reproduce`; the figures lie beside this file."
        + ("" if refine else " Run with `--quick`: no stage-2 refinement, small figures."),
        "",
        "## Settings",
        "",
        SETTINGS.format(seed=seed),
        "## Final numbers",
        "",
        "| figure | plant, noise | setting | truth | stage 1 (error) | refined (error) "
        "| t -> 2 % | target |",
        "|--------|--------------|---------|-------|-----------------|-----------------"
        "|----------|--------|",
        *(o.row() for o in outcomes),
        "",
        _accuracy(outcomes),
        "",
        "## Figures",
        "",
    ]
    for name, caption in FIGURES.items():
        lines += [f"### {caption.split(':')[0]}", "", caption + ".", "", f"![{name}]({name})", ""]
    path = out / "REPRODUCTION.md"
    path.write_text("\n".join(lines))
    return path


@click.command()
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("results/reproduction"),
    show_default=True,
    help="Folder for the PNG files and REPRODUCTION.md.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the noise.")
@click.option(
    "--quick",
    is_flag=True,
    help="Small figures and no stage-2 refinement (for tests); stage-1 numbers unchanged.",
)
def reproduce(out: Path, seed: int, quick: bool) -> None:
    """Regenerate the seed paper's Figures 2-7 and REPRODUCTION.md into --out."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    if quick:
        plt.rcParams["figure.dpi"] = 50
    outcomes: list[Outcome] = []
    steps: list[tuple[str, Callable[..., list[Outcome]]]] = [
        ("thermostat (Figures 2, 7)", figures_thermostat),
        ("bouncing ball (Figures 3, 4)", figures_ball),
        ("friction pendulum (Figures 5, 6)", figures_pendulum),
    ]
    for label, make in steps:
        outcomes += make(out, plt, seed, not quick)
        click.echo(f"{label}: done ({time.perf_counter() - start:.0f} s)")
    path = write_report(out, outcomes, seed, not quick)
    click.echo(f"wrote {len(FIGURES)} figures and {path} in {time.perf_counter() - start:.0f} s")
