"""Ray: episodes as Ray tasks (== the local backend) and RLlib PPO on the registered envs.

Skipped only where the ``ray`` extra is not installed (``.ci/run`` installs it).
"""

import json
import sys

import click
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from impulsive_gym.scripts.main import cli
from impulsive_gym.scripts.report import run_all


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _run(args):
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def test_a_sweep_on_ray_equals_the_local_backend(ray_local, tmp_path):
    common = ["bench", "--plants", "thermostat,friction-pendulum", "--seeds", "0-1"]
    common += ["--no-refine", "--workers", "2"]
    _run([*common, "--out", str(tmp_path / "local")])
    _run([*common, "--backend", "ray", "--out", str(tmp_path / "ray")])
    for name in ("episodes.csv", "summary.csv", "summary.json", "summary.md"):
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_rllib_ppo_trains_checkpoints_restores_resumes_and_evaluates(ray_local, tmp_path):
    from ray.rllib.algorithms.algorithm import Algorithm

    from impulsive_gym.agents.rllib import load_rllib_policy
    from impulsive_gym.agents.training import TrainSpec, make_env

    config = tmp_path / "small.yml"
    config.write_text("algo: {n_steps: 64, n_envs: 1, n_epochs: 1, batch_size: 32}\n")
    out = tmp_path / "run"
    args = ["train", "impulsive/FrictionPendulum-v0", "--task", "control", "--estimates"]
    args += ["--config", str(config), "--eval-episodes", "1", "--backend", "rllib"]
    _run([*args, "--timesteps", "64", "--out", str(out)])
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["timesteps"] == 64 and evaluation["backend"] == "rllib"
    assert np.isfinite(evaluation["mean_return"])
    ckpt = out / "checkpoint"
    algo = Algorithm.from_checkpoint(str(ckpt))  # the whole algorithm restores
    assert algo.iteration == 1
    algo.stop()
    # the policy alone, on the wrapped env's observation (plant state + estimates)
    saved = yaml.safe_load((out / "config.yml").read_text())
    assert saved.pop("backend") == "rllib"
    env = make_env(TrainSpec(**saved))
    obs, _ = env.reset(seed=3)
    policy = load_rllib_policy(ckpt)
    assert policy.observation_space.shape == env.observation_space.shape
    assert env.observation_space.shape[0] > env.unwrapped.observation_space.shape[0]
    action, _ = policy.predict(obs)
    assert env.action_space.contains(action)
    # --resume continues the checkpointed run to the larger budget
    output = _run([*args, "--timesteps", "128", "--resume", "--out", str(out)])
    assert "128 steps in 1 iterations" in output
    # and impulsive-gym evaluate scores it like an SB3 agent
    table = _run(
        [
            "evaluate",
            "--env",
            "impulsive/FrictionPendulum-v0",
            "--policy",
            f"rllib:{ckpt}",
            "--seeds",
            "0",
            "--no-refine",
            "--workers",
            "1",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert f"rllib:{ckpt}" in table


def _fails(args, message):
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and message in result.output, result.output


def test_rllib_rejects_other_algorithms_and_missing_checkpoints(ray_local, tmp_path):
    train = ["train", "impulsive/Thermostat-v0", "--backend", "rllib", "--timesteps", "64"]
    _fails([*train, "--algo", "sac", "--out", str(tmp_path / "a")], "PPO only")
    _fails([*train, "--resume", "--out", str(tmp_path / "b")], "nothing to resume")
    evaluate = ["evaluate", "--env", "impulsive/Thermostat-v0", "--out", str(tmp_path / "c")]
    _fails([*evaluate, "--policy", f"rllib:{tmp_path}"], "no RLlib checkpoint")


def test_the_ray_options_are_checked_and_a_missing_ray_is_named(tmp_path, monkeypatch):
    evaluate = ["evaluate", "--env", "impulsive/Thermostat-v0", "--out", str(tmp_path / "a")]
    _fails([*evaluate, "--address", "auto"], "--address needs --backend ray")
    with pytest.raises(ValueError, match="backend must be one of"):
        run_all([], 1, "x", backend="dask")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    with pytest.raises(click.UsageError, match=r"impulsive-gym\[ray\]"):
        run_all([{"env_id": "impulsive/Thermostat-v0"}], 1, "x", backend="ray")
    train = ["train", "impulsive/Thermostat-v0", "--backend", "rllib", "--timesteps", "64"]
    _fails([*train, "--out", str(tmp_path / "b")], "impulsive-gym[ray]")
