"""``impulsive-gym bench``: every plant under every excitation policy, at two noise levels."""

from __future__ import annotations

import time
from pathlib import Path

import click

from impulsive_gym.agents import DEFAULT_INPUT_RMS, POLICIES
from impulsive_gym.agents.evaluation import SCENARIOS

from .report import (
    LEGEND,
    SHORT,
    check,
    default_workers,
    episode_options,
    episode_seed,
    parse_seeds,
    run_all,
    table,
    write_outputs,
)

PLANTS = {v.replace(" ", "-"): k for k, v in SHORT.items()}  # thermostat, bouncing-ball, ...


def _plants(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if p not in PLANTS]
    if bad or not names:
        raise click.BadParameter(
            f"plants must be among {sorted(PLANTS)} (comma separated), actual value: {text!r}",
            param_hint="--plants",
        )
    return [PLANTS[p] for p in names]


@click.command()
@episode_options
@click.option(
    "--plants",
    default=",".join(PLANTS),
    show_default=True,
    help="Comma-separated plants.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("results"),
    show_default=True,
    help="Folder for the CSV, the markdown table and the plots.",
)
@click.option(
    "--speed",
    is_flag=True,
    help="Measure steps per second instead (impulsive_gym.scripts.speed): every plant's "
    "single, wrapped, vector and pymunk envs and its batch estimator, as ratios to "
    "Gymnasium's Pendulum-v1 and CartPoleVectorEnv measured in the same run; writes "
    "OUT/speed.md.",
)
@click.option(
    "--seconds",
    type=click.FloatRange(min=0.05),
    default=1.0,
    show_default=True,
    help="With --speed: seconds of stepping behind each rate.",
)
@click.option(
    "--num-envs",
    type=click.IntRange(min=1),
    default=256,
    show_default=True,
    help="With --speed: copies of the native vector envs.",
)
def bench(
    seeds, episodes, workers, no_refine, backend, address, plants, out, speed, seconds, num_envs
) -> None:
    """Identifiability of every plant under zero, sine, chirp, PRBS and random inputs.

    Each plant runs its scenario (impulsive_gym.agents.evaluation.SCENARIOS: sampling,
    length, start) at two noise levels (none, and about the seed paper's), every policy
    at the same input RMS (DEFAULT_INPUT_RMS), with the online estimator in the loop
    (EstimatorWrapper), then the stage-2 refit and the naive fit. Prints the table
    (best policy per plant marked *) and writes OUT/episodes.csv, summary.{csv,md,json}
    and PNG plots. The same seeds give the same files.
    """
    _check_mode(click.get_current_context(), speed)
    if speed:
        _speed(out, seconds, num_envs)
        return
    seed_list = parse_seeds(seeds)
    env_ids = _plants(plants)
    tasks = []
    for env_id in env_ids:
        sc = SCENARIOS[env_id]
        for policy in POLICIES:
            rms = DEFAULT_INPUT_RMS.get(env_id) if policy != "zero" else None
            for noise in sc.noise_levels:
                for seed in seed_list:
                    for j in range(episodes):
                        tasks.append(
                            {
                                "env_id": env_id,
                                "policy": policy,
                                "seed": episode_seed(seed, j),
                                "noise_std": noise,
                                "input_rms": rms,
                                "refine": not no_refine,
                            }
                        )
    start = time.perf_counter()
    check(tasks, backend, address)
    results = run_all(tasks, workers or default_workers(), "bench", backend, address)
    summary, files = write_outputs(results, out, None)
    click.echo(table(summary))
    click.echo("\n" + LEGEND)
    click.echo(
        f"\n{len(results)} episodes in {time.perf_counter() - start:.0f} s; "
        f"wrote {', '.join(files)} to {out}/"
    )


SWEEP_ONLY = ("seeds", "episodes", "workers", "no_refine", "backend", "address", "plants")
SPEED_ONLY = ("seconds", "num_envs")


def _check_mode(ctx: click.Context, speed: bool) -> None:
    """Refuse options given on the command line that the chosen mode would ignore."""
    ignored = SWEEP_ONLY if speed else SPEED_ONLY
    given = [
        "--" + name.replace("_", "-")
        for name in ignored
        if ctx.get_parameter_source(name) is click.core.ParameterSource.COMMANDLINE
    ]
    if given:
        mode = "with --speed (it times every plant on fixed settings)"
        mode = mode if speed else "without --speed"
        raise click.UsageError(f"{', '.join(given)} has no effect {mode}, actual value: {given}")


def _speed(out: Path, seconds: float, num_envs: int) -> None:
    """``bench --speed``: print the speed table and write it to ``OUT/speed.md``."""
    from .speed import page_header, speed_rows, speed_table

    start = time.perf_counter()
    text = speed_table(speed_rows(seconds, num_envs))
    out.mkdir(parents=True, exist_ok=True)
    command = f"impulsive-gym bench --speed --seconds {seconds:g} --num-envs {num_envs}"
    (out / "speed.md").write_text(page_header(command) + text + "\n")
    click.echo(text)
    click.echo(f"\nmeasured in {time.perf_counter() - start:.0f} s; wrote speed.md to {out}/")
