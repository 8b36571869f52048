"""``impulsive-gym list``: the registered environments."""

from __future__ import annotations

import click

from impulsive_gym.envs import ENVS


@click.command("list")
def list_cmd() -> None:
    """List the registered env ids, their backends and what they simulate."""
    width = max(len(info.id) for info in ENVS)
    click.echo(f"{'id':<{width}}  {'backends':<10}  {'steps':>5}  description")
    for info in ENVS:
        click.echo(
            f"{info.id:<{width}}  {','.join(info.backends):<10}  "
            f"{info.max_episode_steps:>5}  {info.description}"
        )
