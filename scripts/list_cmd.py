"""``impulsive-gym list``: the registered environments."""

from __future__ import annotations

import click

from impulsive_gym.envs import ENVS


@click.command("list")
def list_cmd() -> None:
    """List the registered env ids, their backends and what they simulate."""
    width = max(len(info.id) for info in ENVS)
    b_width = max(len("backends"), *(len(",".join(info.backends)) for info in ENVS))
    click.echo(f"{'id':<{width}}  {'backends':<{b_width}}  {'steps':>5}  description")
    for info in ENVS:
        click.echo(
            f"{info.id:<{width}}  {','.join(info.backends):<{b_width}}  "
            f"{info.max_episode_steps:>5}  {info.description}"
        )
