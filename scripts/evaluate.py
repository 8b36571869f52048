"""``impulsive-gym evaluate``: identifiability of one env under one or more policies."""

from __future__ import annotations

from pathlib import Path

import click

from impulsive_gym.agents import POLICIES
from impulsive_gym.agents.evaluation import SCENARIOS, load_agent

from .report import (
    LEGEND,
    check,
    default_workers,
    episode_options,
    episode_seed,
    parse_seeds,
    run_all,
    table,
    write_outputs,
)


def _check_policy(value: str) -> str:
    if value.startswith(("agent:", "rllib:")):
        kind, _, path = value.partition(":")
        try:
            if kind == "agent":
                load_agent(path)
            else:
                from impulsive_gym.agents.rllib import load_rllib_policy

                load_rllib_policy(path)  # Ray missing: a TrainingError, a ValueError
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--policy") from None
        return value
    if value not in POLICIES:
        raise click.BadParameter(
            f"expected one of {list(POLICIES)}, agent:PATH or rllib:PATH, actual value: {value!r}",
            param_hint="--policy",
        )
    return value


@click.command()
@click.option(
    "--env",
    "env_id",
    required=True,
    type=click.Choice(sorted(SCENARIOS)),
    help="The env id.",
)
@click.option(
    "--policy",
    "policies",
    multiple=True,
    default=("sine",),
    show_default=True,
    help=f"One of {', '.join(POLICIES)}, agent:PATH (a saved SB3 model) or rllib:PATH (an "
    "RLlib checkpoint of 'train --backend rllib'); repeatable.",
)
@episode_options
@click.option(
    "--noise-std",
    type=click.FloatRange(min=0),
    default=None,
    help="Measurement noise std [output units] (default: the scenario's higher level).",
)
@click.option(
    "--input-rms",
    type=click.FloatRange(min=0),
    default=None,
    help="Input RMS of the named policies [input units] (default: the policy's).",
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Episode length [s] (default: the scenario's).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for episodes.csv, summary.{csv,json,md} and the plots.",
)
def evaluate(
    env_id,
    policies,
    seeds,
    episodes,
    workers,
    no_refine,
    backend,
    address,
    noise_std,
    input_rms,
    duration,
    out,
) -> None:
    """Run episodes of ENV under each --policy with the online estimator in the loop.

    Per episode: final relative error (stage 1, refined, naive), time until the online
    estimate stays within 2 %, fraction of time identifiable, switch detection recall,
    false alarms and timing error, input RMS and energy. Writes OUT/episodes.csv,
    summary.{csv,json,md}, estimates_*.png (estimate vs time, with the true value),
    switches_*.png (true vs detected instants) and policies.png (policies compared).
    """
    seed_list = parse_seeds(seeds)
    policies = [_check_policy(p) for p in policies]
    if input_rms is not None and any(p.startswith(("agent:", "rllib:")) for p in policies):
        raise click.BadParameter(
            f"--input-rms applies to the named policies, not agents, actual value: {input_rms!r}",
            param_hint="--input-rms",
        )
    tasks = [
        {
            "env_id": env_id,
            "policy": policy,
            "seed": episode_seed(seed, j),
            "noise_std": noise_std,
            "input_rms": None if policy == "zero" else input_rms,
            "duration": duration,
            "refine": not no_refine,
        }
        for policy in policies
        for seed in seed_list
        for j in range(episodes)
    ]
    check(tasks, backend, address)
    results = run_all(tasks, workers or default_workers(), "evaluate", backend, address)
    summary, files = write_outputs(results, out, None)
    click.echo(table(summary))
    click.echo("\n" + LEGEND)
    click.echo(f"\nwrote {', '.join(files)} to {out}/")
