"""Entry point of the ``impulsive-gym`` command line."""

from __future__ import annotations

import importlib

import click

# each command's module and object, imported when the command runs (or when the help
# lists them): ``estimate`` needs the estimators only, ``train`` the agents' stack
COMMANDS = {
    "list": ("list_cmd", "list_cmd"),
    "estimate": ("estimate", "estimate"),
    "simulate": ("simulate", "simulate"),
    "evaluate": ("evaluate", "evaluate"),
    "bench": ("bench", "bench"),
    "reproduce": ("reproduce", "reproduce"),
    "train": ("train", "train_cmd"),
}


class LazyGroup(click.Group):
    """A group whose commands' modules are imported on first use (click's lazy loading).

    Importing every command made each one pay for all: ``estimate`` spent a second
    importing the agents and the benchmarks it never runs.
    """

    def list_commands(self, ctx: click.Context) -> list[str]:
        """The commands' names, sorted (as :class:`click.Group` lists them)."""
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        """The command ``cmd_name``, its module imported now; None for an unknown name."""
        if cmd_name not in COMMANDS:
            return None
        module, attr = COMMANDS[cmd_name]
        return getattr(importlib.import_module(f"{__package__}.{module}"), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="impulsive-gym")
def cli() -> None:
    """Impulsive plants as Gymnasium environments, and their switch-agnostic estimators."""


if __name__ == "__main__":  # pragma: no cover
    cli()
