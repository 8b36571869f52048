"""``impulsive-gym train``: a stable-baselines3 agent that excites or controls a plant."""

from __future__ import annotations

from pathlib import Path

import click

from impulsive_gym.agents.training import ALGOS, TASKS, VEC_ENVS, TrainingError, resolve, train


@click.command()
@click.argument("env_id")
@click.option("--algo", type=click.Choice(ALGOS), default="ppo", show_default=True)
@click.option(
    "--task",
    type=click.Choice(TASKS),
    default="excite",
    show_default=True,
    help="excite: reward the gain in identifiability; control: the plant's own reward "
    "under parameter randomisation.",
)
@click.option(
    "--estimates/--no-estimates",
    default=True,
    show_default=True,
    help="Whether the agent observes the running estimates (EstimatorWrapper).",
)
@click.option(
    "--timesteps",
    type=click.IntRange(min=1),
    default=None,
    help="Total environment steps (default: n_timesteps of the hyperparameter file).",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--config",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="YAML with 'algo:' and/or 'task:' sections merged over the shipped ones.",
)
@click.option(
    "--checkpoint-freq",
    type=click.IntRange(min=1),
    default=None,
    help="Steps between checkpoints (default: a tenth of the budget).",
)
@click.option(
    "--eval-episodes",
    type=click.IntRange(min=1),
    default=5,
    show_default=True,
    help="Held-out evaluation episodes (seeds 1000, 1001, ...).",
)
@click.option("--resume", is_flag=True, help="Continue from the newest checkpoint in --out.")
@click.option(
    "--backend",
    type=click.Choice(("sb3", "rllib")),
    default="sb3",
    show_default=True,
    help="sb3: stable-baselines3 here; rllib: RLlib PPO on Ray (needs the 'ray' extra; "
    "checkpoint in OUT/checkpoint, evaluate it with --policy rllib:OUT/checkpoint).",
)
@click.option(
    "--address",
    default=None,
    help="With --backend rllib: the Ray cluster to join (default: a local instance).",
)
@click.option(
    "--env-runners",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="With --backend rllib: remote env runners (0: sample in the driver).",
)
@click.option(
    "--vec-env",
    type=click.Choice(VEC_ENVS),
    default=None,
    help="SB3 vector env: dummy (one Python env per copy; the default) or native (the "
    "plant's numpy vector env, control task only). Default: the config's.",
)
@click.option("--progress/--no-progress", default=True, show_default=True)
@click.option("--tensorboard", is_flag=True, help="Write tensorboard logs to OUT/tb.")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for model.zip, config.yml, checkpoints/ and evaluation.json.",
)
def train_cmd(
    env_id: str,
    algo: str,
    task: str,
    estimates: bool,
    timesteps: int | None,
    seed: int,
    config: Path | None,
    checkpoint_freq: int | None,
    eval_episodes: int,
    resume: bool,
    backend: str,
    address: str | None,
    env_runners: int,
    vec_env: str | None,
    progress: bool,
    tensorboard: bool,
    out: Path,
) -> None:
    """Train an SB3 agent on ENV_ID and evaluate it on held-out seeds.

    Hyperparameters come from impulsive_gym/agents/hyperparams/<algo>.yml (RL Zoo style,
    one section per env id) and tasks.yml, overridden by --config. A killed run continues
    with the same command and --resume.
    """
    if backend == "rllib" and algo != "ppo":
        raise click.UsageError(f"the rllib backend trains PPO only, actual algo: {algo!r}")
    try:
        spec = resolve(
            env_id,
            algo,
            task,
            estimates=estimates,
            timesteps=timesteps,
            seed=seed,
            config=config,
            checkpoint_freq=checkpoint_freq,
            vec_env=vec_env,
        )
        eval_seeds = tuple(range(1000, 1000 + eval_episodes))
        if backend == "rllib":
            from impulsive_gym.agents.rllib import train_rllib

            if vec_env == "native":
                raise TrainingError("--vec-env native is for --backend sb3")

            done = train_rllib(
                spec,
                out,
                resume=resume,
                env_runners=env_runners,
                address=address,
                eval_seeds=eval_seeds,
            )
            click.echo(
                f"{env_id} rllib ppo {task} ({'with' if estimates else 'without'} estimates): "
                f"{done.timesteps} steps in {done.iterations} iterations, {done.seconds:.0f} s"
                f" -> {done.checkpoint}"
            )
            click.echo((out / "evaluation.json").read_text().rstrip("\n"))
            return
        if address is not None or env_runners:
            raise TrainingError("--address and --env-runners need --backend rllib")
        result = train(
            spec,
            out,
            resume=resume,
            progress_bar=progress,
            tensorboard=tensorboard,
            eval_seeds=eval_seeds,
        )
    except TrainingError as exc:
        raise click.UsageError(str(exc)) from None
    start = f" (resumed at {result.resumed_from})" if result.resumed_from else ""
    click.echo(
        f"{env_id} {algo} {task} ({'with' if estimates else 'without'} estimates): "
        f"{result.timesteps} steps{start} in {result.seconds:.0f} s -> {result.model_path}"
    )
    click.echo((out / "evaluation.json").read_text().rstrip("\n"))
