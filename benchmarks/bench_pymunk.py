"""The pymunk backends against the analytic plants: cross-check figures and step rates.

For each mechanical plant, noise off and matching parameters, the figures the tests
bound (``tests/test_pymunk_backends.py``): the ball's first impact time and restitution,
the block's amplitude decay over its first 5 impacts and its impact instants, the
pendulum's small-oscillation period and its reversal instants before any stick; then the
env step rate of both backends (one core, random actions, the default ``dt`` and
substeps), measured in one run so that their ratio is meaningful.
Run: ``python benchmarks/bench_pymunk.py``.
"""

from __future__ import annotations

import argparse
import math
import time

import gymnasium as gym
import numpy as np

import impulsive_gym.envs  # noqa: F401  (registers the ids)

BALL = "impulsive/BouncingBall-v0"
BLOCK = "impulsive/RockingBlock-v0"
PENDULUM = "impulsive/FrictionPendulum-v0"


def run(env_id, steps, backend, options, policy=lambda t: 0.0, **kwargs):
    """The unwrapped env and its true outputs after ``steps`` steps of ``policy(t)``."""
    env = gym.make(env_id, backend=backend, **kwargs).unwrapped
    env.reset(seed=0, options=options)
    out = [env._true_output()]
    for k in range(steps):
        *_, terminated, _, _ = env.step(np.array([policy(k * env.dt)]))
        out.append(env._true_output())
        if terminated:
            break
    return env, np.array(out)


def times(env, kind):
    """Instants [s] of the env's events of one kind."""
    return np.array([e.t for e in env.events if e.kind == kind])


def ball_rows():
    """First impact and restitution of the ball, three restitutions."""
    rows = []
    for e in (0.5, 0.8, 0.9):
        pym, _ = run(BALL, 400, "pymunk", {"y0": 1.0}, e=e)
        ana, _ = run(BALL, 400, "analytic", {"y0": 1.0}, e=e)
        first = times(pym, "impact")[0] / times(ana, "impact")[0] - 1
        flights = np.diff(times(pym, "impact")[:5])
        restitution = np.max(np.abs(flights[1:] / flights[:-1] / e - 1))
        rows.append((f"ball e={e:g}", "first impact time", first))
        rows.append((f"ball e={e:g}", "flight ratio / e, worst of 3", restitution))
    return rows


def amplitudes(theta, n):
    """Largest |theta| of the release and of each of the first n half-cycles."""
    sign = np.sign(theta)
    parts = np.split(np.abs(theta), np.flatnonzero(sign[1:] * sign[:-1] < 0) + 1)
    return np.array([p.max() for p in parts[: n + 1]])


def block_rows():
    """Amplitude decay and impact instants of three blocks."""
    rows = []
    for theta0, alpha in ((0.125, 0.25), (0.18, 0.25), (0.08, 0.2)):
        kwargs = {"dt": 0.002, "alpha": alpha}
        pym, th_p = run(BLOCK, 4000, "pymunk", {"theta0": theta0}, **kwargs)
        ana, th_a = run(BLOCK, 4000, "analytic", {"theta0": theta0}, **kwargs)
        a_p, a_a = amplitudes(th_p, 5), amplitudes(th_a, 5)
        decay = np.max(np.abs((a_p[1:] / a_p[0]) / (a_a[1:] / a_a[0]) - 1))
        t_p, t_a = times(pym, "impact")[:5], times(ana, "impact")[:5]
        label = f"block a={alpha:g} th0={theta0:g}"
        rows.append((label, "amplitude decay, worst of 5", decay))
        rows.append((label, "impact instants, worst of 5", np.max(np.abs(t_p / t_a - 1))))
    return rows


def pendulum_rows():
    """Small-oscillation period and reversal instants of the pendulum."""
    rows = []
    for a0 in (0.2, 1.0):
        steps = int(2.2 * 2 * math.pi / math.sqrt(a0) / 0.05)
        kwargs = {"a0": a0, "c1": 0.0, "c2": 0.0}
        pym, _ = run(PENDULUM, steps, "pymunk", {"y0": 0.05}, **kwargs)
        period = 2 * np.mean(np.diff(times(pym, "reversal")))
        rows.append(
            (
                f"pendulum a0={a0:g}",
                "period / 2 pi sqrt(1/a0)",
                period * math.sqrt(a0) / (2 * math.pi) - 1,
            )
        )

    def seed_input(t):
        return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t) / 0.5

    for name, policy in (("free", lambda t: 0.0), ("seed input", seed_input)):
        envs = [run(PENDULUM, 1200, b, {"y0": 0.5}, policy)[0] for b in ("analytic", "pymunk")]
        turns = []
        for env in envs:
            out = []
            for e in env.events:
                if e.kind != "reversal":
                    break
                out.append(e.t)
            turns.append(np.array(out))
        worst = np.max(np.abs(turns[1] - turns[0])) / envs[0].dt
        rows.append((f"pendulum {name}", f"reversals [dt], worst of {len(turns[0])}", worst))
    return rows


def step_rate(env_id, backend, steps):
    """Steps per second of random actions, and the env measured."""
    env = gym.make(env_id, backend=backend)
    env.action_space.seed(0)
    env.reset(seed=0)
    actions = [env.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        *_, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start), env.unwrapped


def main() -> None:
    """Print the cross-check table and the step rates."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="steps per rate measurement")
    args = parser.parse_args()
    print(f"{'case':28s} {'figure':32s} {'pymunk vs analytic':>20s}")
    for label, what, value in ball_rows() + block_rows() + pendulum_rows():
        text = f"{value:+.2e}" if "[dt]" not in what else f"{value:.2f} dt"
        print(f"{label:28s} {what:32s} {text:>20s}")
    print()
    print(
        f"{'env':32s} {'dt [s]':>7s} {'substeps':>8s} {'analytic [steps/s]':>19s} "
        f"{'pymunk [steps/s]':>17s} {'ratio':>6s}"
    )
    for env_id in (BALL, BLOCK, PENDULUM):
        analytic, _ = step_rate(env_id, "analytic", args.steps)
        pym, env = step_rate(env_id, "pymunk", args.steps)
        print(
            f"{env_id:32s} {env.dt:7g} {env.substeps:8d} {analytic:19.0f} {pym:17.0f} "
            f"{pym / analytic:6.2f}"
        )


if __name__ == "__main__":
    main()
