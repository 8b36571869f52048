"""SB3 training: 64-step smoke runs of every algorithm, save/load, resume, bad input."""

import json

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from impulsive_gym.agents.evaluation import (
    _cached_agent,
    load_agent,
    load_normalizer,
    normalizer_path,
)
from impulsive_gym.agents.training import (
    TrainingError,
    _checkpoints,
    make_env,
    make_vec,
    resolve,
    train,
)
from impulsive_gym.agents.vec_env import SB3VecEnv
from impulsive_gym.envs.vector_wrappers import VectorEstimatorWrapper
from impulsive_gym.scripts.main import cli

BLOCK = "impulsive/RockingBlock-v0"
SMALL = {  # 64-step budgets: tiny rollouts and batches, learning from the first steps
    "ppo": {"algo": {"n_steps": 16, "batch_size": 16, "n_envs": 2, "n_epochs": 2}},
    "sac": {"algo": {"learning_starts": 16, "batch_size": 16, "buffer_size": 1000}},
    "td3": {"algo": {"learning_starts": 16, "batch_size": 16, "buffer_size": 1000}},
}


def small_spec(algo="ppo", task="excite", timesteps=64, **kwargs):
    return resolve(BLOCK, algo, task, timesteps=timesteps, config=SMALL[algo], **kwargs)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_64_step_training_saves_a_model_that_loads_and_predicts_the_same(tmp_path, algo):
    spec = small_spec(algo, checkpoint_freq=32)
    result = train(spec, tmp_path, eval_seeds=(1000,))
    assert result.timesteps == 64 and result.resumed_from == 0
    assert (tmp_path / "model.zip").is_file()
    config = yaml.safe_load((tmp_path / "config.yml").read_text())
    assert config["algo"] == algo and config["algo_config"]["batch_size"] == 16
    evaluation = json.loads((tmp_path / "evaluation.json").read_text())
    assert evaluation["task"] == "excite" and evaluation["episodes"] == 1
    assert evaluation["timesteps"] == 64
    assert [s for s, _ in _checkpoints(tmp_path / "checkpoints")] == [32, 64]
    # save/load round trip: the reloaded agent acts as the trained one
    import stable_baselines3 as sb3

    trained = getattr(sb3, algo.upper()).load(tmp_path / "model.zip", device="cpu")
    loaded = load_agent(tmp_path / "model.zip")
    normalize = load_normalizer(tmp_path / "model.zip")  # the shipped configs normalise
    assert normalize is not None and (tmp_path / "model_vecnormalize.pkl").is_file()
    env = make_env(spec)
    obs, _ = env.reset(seed=3)
    for _ in range(10):
        o = normalize(obs)
        assert np.all(np.abs(o) <= 10.0)  # VecNormalize's clip
        a = trained.predict(o, deterministic=True)[0]
        np.testing.assert_array_equal(a, loaded.predict(o, deterministic=True)[0])
        obs, *_ = env.step(a)


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_resume_continues_a_checkpointed_run(tmp_path, algo):
    first = train(small_spec(algo, checkpoint_freq=32), tmp_path, eval_seeds=(1000,))
    assert first.timesteps == 64
    (tmp_path / "model.zip").unlink()  # as if killed after the last checkpoint
    if algo == "sac":
        assert (tmp_path / "checkpoints" / "model_replay_buffer_64_steps.pkl").is_file()
    second = train(
        small_spec(algo, timesteps=128, checkpoint_freq=32),
        tmp_path,
        resume=True,
        eval_seeds=(1000,),
    )
    assert second.resumed_from == 64 and second.timesteps == 128
    assert _checkpoints(tmp_path / "checkpoints")[-1][0] == 128
    # the observation statistics continued from the checkpoint's (64 + 64 samples)
    import pickle

    stats = pickle.loads(normalizer_path(tmp_path / "model.zip").read_bytes())
    assert stats.obs_rms.count > 120
    model = load_agent(tmp_path / "model.zip")
    assert model.num_timesteps == 128
    # evaluate's cache (filled by the first run's evaluation) serves the new file
    assert _cached_agent(str(tmp_path / "model.zip")).num_timesteps == 128
    if algo == "sac":
        import stable_baselines3 as sb3

        full = sb3.SAC.load(tmp_path / "model.zip", device="cpu")
        full.load_replay_buffer(tmp_path / "checkpoints" / "model_replay_buffer_128_steps.pkl")
        # More than this run's 64 steps: the checkpoint's transitions were kept (SB3 saves
        # the buffer before storing a step's transition, so one per run is missing).
        assert full.replay_buffer.size() >= 126


def test_resume_needs_a_checkpoint_and_the_same_config(tmp_path):
    with pytest.raises(TrainingError, match="nothing to resume"):
        train(small_spec(), tmp_path, resume=True)
    train(small_spec(checkpoint_freq=32), tmp_path, eval_seeds=(1000,))
    other = resolve(BLOCK, "ppo", "excite", timesteps=128, config={"algo": {"n_steps": 32}})
    with pytest.raises(TrainingError, match="different config"):
        train(other, tmp_path, resume=True)


def test_control_task_with_and_without_estimates(tmp_path):
    spaces = {}
    for estimates in (True, False):
        spec = small_spec(task="control", estimates=estimates)
        env = make_env(spec)
        spaces[estimates] = env.observation_space.shape[0]
        result = train(spec, tmp_path / str(estimates), eval_seeds=(1000, 1001))
        assert result.evaluation["task"] == "control"
        assert np.isfinite(result.evaluation["mean_return"])
        assert len(result.evaluation["returns"]) == 2
    assert spaces[True] > spaces[False] == 3  # the plant's [y, u_last, t]


def test_excite_without_estimates_hides_them_from_the_agent():
    shown = make_env(small_spec(estimates=True))
    hidden = make_env(small_spec(estimates=False))
    assert hidden.observation_space.shape == (3,)
    assert shown.observation_space.shape[0] > 3
    hidden.reset(seed=0)
    *_, info = hidden.step(hidden.action_space.sample())
    assert "estimate" in info  # the reward still runs on the estimator


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"env_id": "impulsive/Nope-v0"}, "Nope"),
        ({"algo": "a2c"}, "a2c"),
        ({"task": "balance"}, "balance"),
        ({"env_id": "impulsive/Thermostat-v0", "algo": "sac"}, "no hyperparameters"),
        ({"config": {"algorithm": {}}}, "algorithm"),
        ({"config": {"algo": 3}}, "3"),
        ({"timesteps": 0}, "timesteps"),
        ({"checkpoint_freq": 0}, "checkpoint_freq"),
        ({"config": {"algo": {"normalize": "yes"}}}, "normalize"),
        ({"config": {"task": {"excite": {"variant": "truth-free"}}}}, r"actual keys: \['excite'\]"),
        ({"task": "control", "config": {"task": {"dwel": 1.0}}}, r"actual keys: \['dwel'\]"),
    ],
)
def test_bad_requests_name_the_value(kwargs, match):
    args = {"env_id": BLOCK, "algo": "ppo", "task": "excite", **kwargs}
    with pytest.raises(TrainingError, match=match):
        resolve(args.pop("env_id"), args.pop("algo"), args.pop("task"), **args)


def test_bad_yaml_config_is_refused(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("algo: [unclosed\n")
    with pytest.raises(TrainingError, match="not valid YAML"):
        resolve(BLOCK, "ppo", "excite", config=bad)


def test_cli_trains_and_resume_without_checkpoint_exits_2(tmp_path):
    config = tmp_path / "small.yml"
    config.write_text(yaml.safe_dump(SMALL["ppo"]))
    args = ["train", BLOCK, "--algo", "ppo", "--timesteps", "32", "--config", str(config)]
    args += ["--no-progress", "--eval-episodes", "1"]
    result = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    assert "32 steps" in result.output and (tmp_path / "run" / "model.zip").is_file()
    result = CliRunner().invoke(cli, [*args, "--resume", "--out", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "nothing to resume" in result.output


def test_tensorboard_missing_names_the_pip_command(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name == "tensorboard":
            raise ImportError("No module named 'tensorboard'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    with pytest.raises(TrainingError, match=r"pip install"):
        train(small_spec(), tmp_path, tensorboard=True)


@pytest.mark.parametrize("estimates", [True, False])
def test_native_vector_env_trains_the_control_task(tmp_path, estimates):
    spec = small_spec("ppo", task="control", estimates=estimates, vec_env="native")
    assert spec.algo_config["vec_env"] == "native"
    env = make_vec(spec)
    assert isinstance(env.unwrapped, SB3VecEnv) and env.num_envs == 2
    wrapped = isinstance(env.unwrapped.venv, VectorEstimatorWrapper)
    assert wrapped == estimates
    assert env.observation_space == make_env(spec).observation_space
    env.close()
    result = train(spec, tmp_path, eval_seeds=(1000,))
    assert result.timesteps == 64
    config = yaml.safe_load((tmp_path / "config.yml").read_text())
    assert config["algo_config"]["vec_env"] == "native"
    assert json.loads((tmp_path / "evaluation.json").read_text())["task"] == "control"


def test_native_vector_env_refuses_the_excite_task_and_bad_names():
    with pytest.raises(TrainingError, match=r"control task only.*'excite'"):
        small_spec("ppo", task="excite", vec_env="native")
    with pytest.raises(TrainingError, match=r"vec_env must be one of \['dummy', 'native'\]"):
        small_spec("ppo", task="control", vec_env="subproc")


def test_cli_vec_env_native(tmp_path):
    config = tmp_path / "small.yml"
    config.write_text(yaml.safe_dump(SMALL["ppo"]))
    args = ["train", BLOCK, "--task", "control", "--vec-env", "native", "--timesteps", "32"]
    args += ["--config", str(config), "--no-progress", "--eval-episodes", "1"]
    result = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(cli, [*args, "--backend", "rllib", "--out", str(tmp_path / "rl")])
    assert result.exit_code == 2 and "--vec-env native is for --backend sb3" in result.output
