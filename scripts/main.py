"""Entry point of the ``impulsive-gym`` command line."""

from __future__ import annotations

import click

from .bench import bench
from .estimate import estimate
from .evaluate import evaluate
from .list_cmd import list_cmd
from .reproduce import reproduce
from .simulate import simulate
from .train import train_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="impulsive-gym")
def cli() -> None:
    """Impulsive plants as Gymnasium environments, and their switch-agnostic estimators."""


cli.add_command(list_cmd)
cli.add_command(estimate)
cli.add_command(simulate)
cli.add_command(evaluate)
cli.add_command(bench)
cli.add_command(reproduce)
cli.add_command(train_cmd, name="train")


if __name__ == "__main__":  # pragma: no cover
    cli()
