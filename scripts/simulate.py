"""``impulsive-gym simulate``: run one episode and write its samples and true events."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import click
import gymnasium as gym

from impulsive_gym.agents import POLICIES, make_policy
from impulsive_gym.envs import ENV_IDS, ENVS


def _parse_params(pairs: tuple[str, ...]) -> dict[str, float]:
    params: dict[str, float] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise click.BadParameter(
                f"expected NAME=VALUE, actual value: {pair!r}", param_hint="--param"
            )
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise click.BadParameter(
                f"the value of {name!r} must be a number, actual value: {value!r}",
                param_hint="--param",
            ) from None
    return params


@click.command()
@click.argument("env_id")
@click.option(
    "--steps",
    type=click.IntRange(min=1),
    default=500,
    show_default=True,
    help="Number of steps (rows of the CSV).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the episode.")
@click.option(
    "--param",
    "params",
    multiple=True,
    metavar="NAME=VALUE",
    help="A physical parameter of the plant (repeatable), e.g. --param e=0.7.",
)
@click.option(
    "--noise-std",
    type=click.FloatRange(min=0),
    default=0.0,
    show_default=True,
    help="Standard deviation of the measurement noise, in the output's units.",
)
@click.option(
    "--noise",
    type=click.Choice(["gaussian", "uniform"]),
    default="gaussian",
    show_default=True,
    help="Distribution of the measurement noise.",
)
@click.option(
    "--policy",
    type=click.Choice(POLICIES),
    default="zero",
    show_default=True,
    help="Open-loop input: none, or the seed's product of sines (or its analogue).",
)
@click.option(
    "--backend",
    type=click.Choice(["analytic", "pymunk"]),
    default="analytic",
    show_default=True,
    help="Exact event-driven simulation, or pymunk physics (ball, block, pendulum).",
)
@click.option(
    "--substeps",
    type=click.IntRange(min=1),
    default=None,
    help="pymunk steps per sample period (default: the plant's bound on the step).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="CSV file to write; the JSON sidecar goes next to it with suffix .json.",
)
def simulate(
    env_id: str,
    steps: int,
    seed: int,
    params: tuple[str, ...],
    noise_std: float,
    noise: str,
    policy: str,
    backend: str,
    substeps: int | None,
    out: Path,
) -> None:
    """Simulate ENV_ID for --steps samples and write a CSV and a JSON sidecar.

    The CSV has the header t,y,u,y_true: the sample time [s], the measured output, the
    input held from t over the next sample period (for the thermostat the request code
    0/1/2), and the noise-free output. The sidecar FILE.json holds the true parameters and
    every true switching/impact instant of the episode.
    """
    if env_id not in ENV_IDS:
        raise click.BadParameter(
            f"unknown env id {env_id!r}; known: {list(ENV_IDS)}", param_hint="ENV_ID"
        )
    backends = next(info.backends for info in ENVS if info.id == env_id)
    if backend not in backends:
        raise click.BadParameter(
            f"{env_id} has no {backend!r} backend (available: {list(backends)})",
            param_hint="--backend",
        )
    if substeps is not None and backend != "pymunk":
        raise click.BadParameter(
            f"--substeps applies to --backend pymunk only, actual value: {substeps!r}",
            param_hint="--substeps",
        )
    kwargs = _parse_params(params)
    if substeps is not None:
        kwargs["substeps"] = substeps
    try:
        env = gym.make(env_id, noise_std=noise_std, noise=noise, backend=backend, **kwargs)
    except (TypeError, ValueError) as exc:
        raise click.BadParameter(str(exc), param_hint="--param") from None
    base = env.unwrapped
    pol = make_policy(policy, env)
    obs, info = env.reset(seed=seed)
    rows = []
    for _ in range(steps):
        # float64 samples (the observation holds them rounded to float32).
        t, y, y_true = info["t"], info["y_measured"], info["y_true"]
        action = pol(obs, t)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append((t, y, info["input"], y_true))
        if terminated or truncated:
            break
    env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t", "y", "u", "y_true"])
        writer.writerows([repr(float(v)) for v in row] for row in rows)
    sidecar = {
        "env_id": env_id,
        "seed": seed,
        "steps": len(rows),
        "dt": base.dt,
        "backend": backend,
        "substeps": base.substeps,
        "noise": noise,
        "noise_std": noise_std,
        "policy": policy,
        "params": base.params.as_dict(),
        "switch_times": base.switch_times,
        "events": [{"t": e.t, "kind": e.kind, "impulsive": e.impulsive} for e in base.events],
    }
    json_path = out.with_suffix(".json")
    json_path.write_text(json.dumps(sidecar, indent=2) + "\n")
    click.echo(
        f"{env_id}: {len(rows)} samples over {len(rows) * base.dt:g} s, "
        f"{len(base.switch_times)} switching instants -> {out}, {json_path}"
    )
