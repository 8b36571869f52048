"""stable-baselines3 training on the impulsive plants: excitation and control agents.

Two tasks, both on the registered envs:

* ``"excite"``: learn an input that makes the plant identifiable. The env is the
  evaluation scenario of :data:`~.evaluation.SCENARIOS` (its ``dt``, duration, start,
  noise and dwell bound) wrapped in :class:`~impulsive_gym.envs.EstimatorWrapper` and
  :class:`~impulsive_gym.envs.ExcitationReward`; ``estimates=False`` hides the
  estimator's part of the observation from the agent (the reward still uses it).
* ``"control"``: the plant's own reward under parameter randomisation, with the
  estimates in the observation (``estimates=True``, :class:`EstimatorWrapper`) or
  without.

Hyperparameters ship as YAML in the style of RL Zoo (``agents/hyperparams/<algo>.yml``,
one section per env id; ``tasks.yml`` for the task settings) and can be overridden by a
user file. :func:`train` checkpoints as it goes (``CheckpointCallback``), so a killed run
continues with ``resume=True``; the output folder holds ``model.zip``, the resolved
``config.yml``, the checkpoints and ``evaluation.json``.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import impulsive_gym.envs  # noqa: F401  (registers the ids)
from impulsive_gym.envs import ENV_IDS, EstimatorWrapper, ExcitationReward

from .evaluation import (
    SCENARIOS,
    normalizer_path,
    run_episode,
    summarize,
    write_json,
)

ALGOS = ("ppo", "sac", "td3")
TASKS = ("excite", "control")
# The SB3 vector envs: a DummyVecEnv of single envs, or the plant's native vector env
# (envs/vector.py) through SB3VecEnv (the control task: ExcitationReward is per env).
VEC_ENVS = ("dummy", "native")
# The keys a task section of tasks.yml (or of a --config's task: section) may hold.
TASK_KEYS = {
    "excite": ("variant", "energy_weight"),
    "control": ("env_kwargs", "max_episode_steps", "dwell", "known", "hold"),
}
HYPERPARAMS = Path(__file__).with_name("hyperparams")
# Keys of an algorithm section that are not keyword arguments of the algorithm.
_META = ("n_timesteps", "policy", "n_envs", "action_noise_std", "normalize", "vec_env")


class TrainingError(ValueError):
    """A bad training request (unknown algorithm, bad config, nothing to resume, ...)."""


def _load_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise TrainingError(f"{path} is not valid YAML: {exc}") from None
    except OSError as exc:
        raise TrainingError(
            f"cannot read the config file, actual value: {str(path)!r} ({exc})"
        ) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise TrainingError(f"{path} must hold a mapping, actual value: {data!r}")
    return data


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


@dataclasses.dataclass
class TrainSpec:
    """A resolved training request (what ``config.yml`` holds).

    Attributes:
        env_id: A registered impulsive env.
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        task: ``"excite"`` or ``"control"``.
        estimates: Whether the agent observes the running estimates.
        timesteps: Total environment steps of the training.
        seed: Seed of the envs, the networks and the exploration.
        algo_config: The algorithm section (``policy``, ``n_envs``, its keyword arguments).
        task_config: The task section of ``tasks.yml``.
        checkpoint_freq: Environment steps between two checkpoints.
    """

    env_id: str
    algo: str
    task: str
    estimates: bool
    timesteps: int
    seed: int
    algo_config: dict[str, Any]
    task_config: dict[str, Any]
    checkpoint_freq: int

    def as_dict(self) -> dict[str, Any]:
        """The spec as plain data (YAML/JSON)."""
        return dataclasses.asdict(self)


def resolve(
    env_id: str,
    algo: str,
    task: str,
    *,
    estimates: bool = True,
    timesteps: int | None = None,
    seed: int = 0,
    config: Path | Mapping[str, Any] | None = None,
    checkpoint_freq: int | None = None,
    vec_env: str | None = None,
) -> TrainSpec:
    """The training spec from the shipped YAML, overridden by ``config``.

    Args:
        env_id: A registered impulsive env.
        algo: One of :data:`ALGOS`.
        task: One of :data:`TASKS`.
        estimates: Whether the agent observes the running estimates.
        timesteps: Total steps; ``None`` takes the section's ``n_timesteps``.
        seed: The seed.
        config: A YAML file or mapping with ``algo:`` and/or ``task:`` sections (each a
            mapping merged over the shipped one), e.g. ``{"algo": {"n_steps": 64}}``.
        checkpoint_freq: Steps between checkpoints; ``None``: a tenth of the budget.
        vec_env: One of :data:`VEC_ENVS` (stored as the section's ``vec_env``); ``None``
            keeps the section's (default ``"dummy"``).

    Raises:
        TrainingError: On an unknown name, a missing section or a bad value.
    """
    if env_id not in ENV_IDS:
        raise TrainingError(f"env_id must be one of {list(ENV_IDS)}, actual value: {env_id!r}")
    if algo not in ALGOS:
        raise TrainingError(f"algo must be one of {list(ALGOS)}, actual value: {algo!r}")
    if task not in TASKS:
        raise TrainingError(f"task must be one of {list(TASKS)}, actual value: {task!r}")
    shipped = _load_yaml(HYPERPARAMS / f"{algo}.yml")
    if env_id not in shipped:
        raise TrainingError(
            f"{algo} has no hyperparameters for {env_id} (its action space is "
            f"{gym.spec(env_id).make().action_space}; sections: "
            f"{[k for k in shipped if k != 'default']}), actual value: {algo!r}"
        )
    algo_config = dict(shipped[env_id])
    task_config = dict(_load_yaml(HYPERPARAMS / "tasks.yml")[env_id][task])
    if config is not None:
        user = _load_yaml(Path(config)) if not isinstance(config, Mapping) else dict(config)
        unknown = set(user) - {"algo", "task"}
        if unknown:
            raise TrainingError(
                f"config sections must be 'algo' and/or 'task', actual value: {sorted(unknown)}"
            )
        for key, section in user.items():
            if not isinstance(section, Mapping):
                raise TrainingError(f"config[{key!r}] must be a mapping, actual value: {section!r}")
        algo_config = _merge(algo_config, user.get("algo", {}))
        task_config = _merge(task_config, user.get("task", {}))
    unknown = sorted(set(task_config) - set(TASK_KEYS[task]))
    if unknown:
        raise TrainingError(
            f"the {task} task section takes {list(TASK_KEYS[task])} (the section itself, "
            f"not nested under {task!r}), actual keys: {unknown}"
        )
    _normalize_kwargs(algo_config.get("normalize", False))  # checked before any run
    if vec_env is not None:
        algo_config["vec_env"] = vec_env
    kind = algo_config.get("vec_env", "dummy")
    if kind not in VEC_ENVS:
        raise TrainingError(f"vec_env must be one of {list(VEC_ENVS)}, actual value: {kind!r}")
    if kind == "native" and task != "control":
        raise TrainingError(
            "vec_env 'native' trains the control task only (ExcitationReward wraps single "
            f"envs), actual task: {task!r}"
        )
    timesteps = algo_config["n_timesteps"] if timesteps is None else timesteps
    for name, value in (("timesteps", timesteps), ("n_envs", algo_config["n_envs"])):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise TrainingError(f"{name} must be an integer >= 1, actual value: {value!r}")
    freq = max(1, timesteps // 10) if checkpoint_freq is None else checkpoint_freq
    if isinstance(freq, bool) or not isinstance(freq, int) or freq < 1:
        raise TrainingError(f"checkpoint_freq must be an integer >= 1, actual value: {freq!r}")
    return TrainSpec(
        env_id,
        algo,
        task,
        bool(estimates),
        int(timesteps),
        int(seed),
        algo_config,
        task_config,
        int(freq),
    )


# --------------------------------------------------------------------------- envs


class ResetOptions(gym.Wrapper):
    """Reset with fixed ``options`` when the caller gives none (SB3's VecEnvs give none).

    Args:
        env: The env.
        options: The reset options, e.g. the scenario's start ``{"y0": 0.0}``.
    """

    def __init__(self, env: gym.Env, options: Mapping[str, Any] | None) -> None:
        super().__init__(env)
        self.options = dict(options) if options else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset with ``options``, or the fixed ones."""
        return self.env.reset(seed=seed, options=options if options is not None else self.options)


class HideEstimates(gym.ObservationWrapper):
    """Keep only the plant's own part of an :class:`EstimatorWrapper` observation.

    Args:
        env: An env with :class:`EstimatorWrapper` inside (the reward may need it).
        n_plant: Length of the plant's own observation.
    """

    def __init__(self, env: gym.Env, n_plant: int) -> None:
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, spaces.Box)
        self.n_plant = int(n_plant)
        self.observation_space = spaces.Box(
            box.low[: self.n_plant], box.high[: self.n_plant], dtype=box.dtype
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The first ``n_plant`` entries."""
        return observation[: self.n_plant]


def _estimator_options(task: Mapping[str, Any]) -> dict[str, Any]:
    """The control task's options of the (single or vector) estimator wrapper."""
    return {
        "dwell": task.get("dwell"),
        "known": tuple(task.get("known", ())),
        "hold": bool(task.get("hold", False)),
    }


def make_env(spec: TrainSpec) -> gym.Env:
    """One training env of ``spec`` (the task's wrappers, the estimates shown or hidden)."""
    task = spec.task_config
    if spec.task == "excite":
        sc = SCENARIOS[spec.env_id]
        steps = round(sc.duration / sc.dt)
        env = gym.make(
            spec.env_id,
            max_episode_steps=steps,
            dt=sc.dt,
            noise=sc.noise,
            noise_std=sc.noise_levels[1],
        )
        n_plant = env.observation_space.shape[0]
        env = EstimatorWrapper(env, dwell=sc.dwell)
        env = ExcitationReward(
            env,
            variant=task.get("variant", "truth-free"),
            energy_weight=float(task.get("energy_weight", 0.1)),
        )
        env = ResetOptions(env, sc.options)
        return env if spec.estimates else HideEstimates(env, n_plant)
    env = gym.make(
        spec.env_id, max_episode_steps=int(task["max_episode_steps"]), **task.get("env_kwargs", {})
    )
    if spec.estimates:
        env = EstimatorWrapper(env, **_estimator_options(task))
    return env


def make_vec(spec: TrainSpec, seed: int | None = None):
    """``spec``'s ``n_envs`` envs as an SB3 ``VecEnv``.

    ``vec_env: dummy`` (the default): a ``DummyVecEnv`` of :func:`make_env`'s envs with a
    ``Monitor`` each; ``vec_env: native``: the plant's native vector env (with
    :class:`~impulsive_gym.envs.vector_wrappers.VectorEstimatorWrapper` when the agent
    observes the estimates) through :class:`~.vec_env.SB3VecEnv`, in a ``VecMonitor``.
    """
    seed = spec.seed if seed is None else seed
    if spec.algo_config.get("vec_env", "dummy") == "native":
        from stable_baselines3.common.vec_env import VecMonitor

        from impulsive_gym.envs.vector_wrappers import VectorEstimatorWrapper

        from .vec_env import SB3VecEnv

        task = spec.task_config
        venv = gym.make_vec(
            spec.env_id,
            num_envs=int(spec.algo_config["n_envs"]),
            vectorization_mode="vector_entry_point",
            max_episode_steps=int(task["max_episode_steps"]),
            **task.get("env_kwargs", {}),
        )
        if spec.estimates:
            venv = VectorEstimatorWrapper(venv, **_estimator_options(task))
        env = VecMonitor(SB3VecEnv(venv))
        env.seed(seed)
        return env
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(
        lambda: make_env(spec),
        n_envs=int(spec.algo_config["n_envs"]),
        seed=seed,
    )


# --------------------------------------------------------------------------- training


def _normalize_kwargs(value: Any) -> dict[str, Any] | None:
    """``VecNormalize`` arguments from a section's ``normalize`` (RL Zoo: bool or mapping).

    ``true`` normalises the observations only (the rewards are already of order 1).
    """
    if value is False or value is None:
        return None
    if value is True:
        return {"norm_obs": True, "norm_reward": False}
    if isinstance(value, Mapping):
        return {"norm_obs": True, "norm_reward": False, **value}
    raise TrainingError(f"normalize must be true, false or a mapping, actual value: {value!r}")


def _algo_class(algo: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def _checkpoints(folder: Path) -> list[tuple[int, Path]]:
    """The checkpoints ``model_<steps>_steps.zip`` in ``folder``, by step count."""
    found = []
    for path in folder.glob("model_*_steps.zip"):
        m = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        model_path: The final model (``out/model.zip``).
        timesteps: Steps trained in all (this run and the resumed ones).
        resumed_from: Steps of the checkpoint the run continued from (0: a fresh run).
        seconds: Wall time of this run's training [s].
        evaluation: The evaluation summary (also in ``out/evaluation.json``).
    """

    model_path: Path
    timesteps: int
    resumed_from: int
    seconds: float
    evaluation: dict[str, Any]


def check_resumed_config(
    config_path: Path, spec: TrainSpec, may_change: tuple[str, ...] = ("timesteps",)
) -> None:
    """Refuse to resume a run whose ``config.yml`` differs from ``spec`` (but the budget).

    Raises:
        TrainingError: Naming the keys that differ (a missing file is no difference).
    """
    import yaml

    if not Path(config_path).is_file():
        return
    before = yaml.safe_load(Path(config_path).read_text())
    mine = spec.as_dict()
    diff = [k for k in mine if k not in may_change and before.get(k) != mine[k]]
    if diff:
        raise TrainingError(f"--resume with a different config than the checkpointed run's: {diff}")


def train(
    spec: TrainSpec,
    out: Path,
    *,
    resume: bool = False,
    progress_bar: bool = False,
    tensorboard: bool = False,
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002, 1003, 1004),
) -> TrainResult:
    """Train ``spec`` into ``out``; continue from the last checkpoint when ``resume``.

    Args:
        spec: The resolved request (:func:`resolve`).
        out: Output folder: ``model.zip``, ``config.yml``, ``checkpoints/``,
            ``evaluation.json`` (and ``tb/`` with ``tensorboard``).
        resume: Continue from the newest checkpoint of ``out/checkpoints`` (its steps
            count towards ``spec.timesteps``); without one, a ``TrainingError``. The envs
            start a new episode, and an off-policy replay buffer lacks the transition of
            the checkpoint's own step (SB3 saves it before storing that step).
        progress_bar: SB3's progress bar (rich).
        tensorboard: Write tensorboard logs to ``out/tb`` (needs ``tensorboard``).
        eval_seeds: Held-out seeds of the evaluation (not the training seed's); empty:
            no evaluation (``evaluation.json`` then holds the training figures only).

    Raises:
        TrainingError: Nothing to resume, a config that differs from the resumed run's,
            or tensorboard missing.
    """
    import time

    import torch
    import yaml
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    config_path = out / "config.yml"
    resumed_from, start_path = 0, None
    if resume:
        found = _checkpoints(ckpt_dir)
        if not found:
            raise TrainingError(f"nothing to resume: no checkpoint in {str(ckpt_dir)!r}")
        resumed_from, start_path = found[-1]
        check_resumed_config(config_path, spec)
    if tensorboard:
        try:
            import tensorboard as _  # noqa: F401
        except ImportError:
            raise TrainingError(
                'tensorboard is not installed, run `pip install "impulsive-gym[tensorboard]"`'
            ) from None
    out.mkdir(parents=True, exist_ok=True)
    config_path.write_text(yaml.safe_dump(spec.as_dict(), sort_keys=False))
    env = make_vec(spec)
    norm = _normalize_kwargs(spec.algo_config.get("normalize", False))
    if norm is not None:
        from stable_baselines3.common.vec_env import VecNormalize

        if start_path is not None and normalizer_path(start_path).is_file():
            env = VecNormalize.load(str(normalizer_path(start_path)), env)
            env.training = True
        else:
            env = VecNormalize(env, gamma=float(spec.algo_config.get("gamma", 0.99)), **norm)
    cls = _algo_class(spec.algo)
    kwargs = {k: v for k, v in spec.algo_config.items() if k not in _META}
    if spec.algo == "td3":
        n_act = env.action_space.shape[0]
        sigma = float(spec.algo_config.get("action_noise_std", 0.1))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n_act), sigma * np.ones(n_act))
    off_policy = spec.algo in ("sac", "td3")
    tb = str(out / "tb") if tensorboard else None
    if start_path is None:
        model = cls(
            spec.algo_config["policy"],
            env,
            seed=spec.seed,
            device="cpu",
            verbose=0,
            tensorboard_log=tb,
            **kwargs,
        )
    else:
        model = cls.load(start_path, env=env, device="cpu", tensorboard_log=tb)
        buffer = ckpt_dir / f"model_replay_buffer_{resumed_from}_steps.pkl"
        if off_policy and buffer.is_file():
            model.load_replay_buffer(buffer)
    n_envs = int(spec.algo_config["n_envs"])
    callback = CheckpointCallback(
        save_freq=max(1, spec.checkpoint_freq // n_envs),
        save_path=str(ckpt_dir),
        name_prefix="model",
        save_replay_buffer=off_policy,
        save_vecnormalize=norm is not None,
    )
    start = time.perf_counter()
    remaining = spec.timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=callback,
            reset_num_timesteps=start_path is None,
            progress_bar=progress_bar,
            tb_log_name=spec.algo,
        )
    seconds = time.perf_counter() - start
    model_path = out / "model.zip"
    model.save(model_path)
    if norm is not None:
        env.save(str(normalizer_path(model_path)))
    env.close()
    evaluation = evaluate_agent(spec, model_path, eval_seeds) if eval_seeds else {}
    evaluation.update(timesteps=int(model.num_timesteps), train_seconds=seconds)
    write_json(out / "evaluation.json", evaluation)
    return TrainResult(model_path, int(model.num_timesteps), resumed_from, seconds, evaluation)


def evaluate_agent(
    spec: TrainSpec, model_path: Path, seeds: tuple[int, ...], kind: str = "agent"
) -> dict[str, Any]:
    """The trained agent on held-out seeds.

    ``excite``: the identifiability metrics of :func:`~.evaluation.run_episode` with the
    estimator in the loop (medians over the seeds, as ``impulsive-gym evaluate``);
    ``control``: the mean and std of the task's return over one episode per seed.
    ``kind``: ``"agent"`` (an SB3 model file) or ``"rllib"`` (an RLlib checkpoint).
    """
    if spec.task == "excite":
        results = [run_episode(spec.env_id, f"{kind}:{model_path}", seed=s) for s in seeds]
        row = summarize(results)[0]
        return {"task": "excite", "seeds": list(seeds), **row}
    from .evaluation import cached_policy

    agent, normalize = cached_policy(f"{kind}:{model_path}")
    returns = []
    for s in seeds:
        env = make_env(spec)
        obs, _ = env.reset(seed=s)
        total, done = 0.0, False
        while not done:
            o = obs if normalize is None else normalize(obs)
            action = agent.predict(o, deterministic=True)[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        env.close()
        returns.append(total)
    return {
        "task": "control",
        "seeds": list(seeds),
        "returns": returns,
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
    }
