"""RLlib PPO on the registered envs: the tasks of :mod:`.training`, trained on Ray.

The same request as the stable-baselines3 trainer (:func:`~.training.resolve`: env id,
task, estimates shown or hidden, budget, seed, the PPO section of ``ppo.yml``) becomes an
RLlib ``PPOConfig`` on the new API stack. The env is registered with
``ray.tune.register_env`` under a name per request; its creator rebuilds the request
from the env config and calls :func:`~.training.make_env`, so every env runner, local
or on another node, builds the same wrapped env (``impulsive-gym`` must be installed
there). Hyperparameters map as ``n_steps * n_envs`` -> ``train_batch_size_per_learner``,
``batch_size`` -> ``minibatch_size``, ``n_epochs`` -> ``num_epochs``, ``learning_rate``,
``gamma``, ``gae_lambda``, ``clip_range``, ``ent_coef`` and ``policy_kwargs.net_arch``;
``normalize`` (SB3's ``VecNormalize``) has no counterpart here and is not applied.

A trained policy is the RL module in the checkpoint; :func:`load_rllib_policy` gives it
the ``predict`` of an SB3 model (deterministic: the Gaussian's mean, clipped to the
action space, or the most likely discrete action), so ``impulsive-gym evaluate
--policy rllib:PATH`` scores it like an SB3 agent.

Needs the ``ray`` extra: ``pip install 'impulsive-gym[ray]'``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from .training import TrainingError, TrainSpec, check_resumed_config, make_env

CHECKPOINT = "checkpoint"  # the folder under --out that holds the RLlib checkpoint
MODULE = ("learner_group", "learner", "rl_module", "default_policy")


def _import_ray():
    try:
        import ray
    except ImportError:
        raise TrainingError("this needs Ray: pip install 'impulsive-gym[ray]'") from None
    return ray


@contextlib.contextmanager
def ray_session(cpus: int, address: str | None = None):
    """This process's Ray instance, or a new one for the block (then shut down after it).

    Args:
        cpus: CPUs of a new local instance.
        address: A cluster to join instead (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``).

    Raises:
        TrainingError: Ray is not installed (naming the extra).
    """
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=max(1, cpus), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def env_name(spec: TrainSpec) -> str:
    """The name the request's env is registered under with Tune."""
    shown = "estimates" if spec.estimates else "plain"
    return f"impulsive_gym:{spec.env_id}:{spec.task}:{shown}"


def _create_env(config: dict[str, Any]):
    """Tune's env creator: the request from the env config, then :func:`make_env`."""
    import impulsive_gym.envs  # noqa: F401  (registers the ids on a fresh worker)

    return make_env(TrainSpec(**config["spec"]))


def ppo_config(spec: TrainSpec, *, env_runners: int = 0):
    """The RLlib ``PPOConfig`` of a request (registers its env; see the module doc)."""
    _import_ray()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    if spec.algo != "ppo":
        raise TrainingError(f"the rllib backend trains PPO only, actual algo: {spec.algo!r}")
    if isinstance(env_runners, bool) or not isinstance(env_runners, int) or env_runners < 0:
        raise TrainingError(f"env_runners must be an integer >= 0, actual value: {env_runners!r}")
    register_env(env_name(spec), _create_env)
    a = spec.algo_config
    n_envs, n_steps = int(a.get("n_envs", 1)), int(a.get("n_steps", 256))
    hidden = list((a.get("policy_kwargs") or {}).get("net_arch", [64, 64]))
    return (
        PPOConfig()
        .environment(env_name(spec), env_config={"spec": spec.as_dict()})
        .framework("torch")
        .env_runners(
            num_env_runners=env_runners,
            num_envs_per_env_runner=n_envs,
            rollout_fragment_length=n_steps,
        )
        .training(
            train_batch_size_per_learner=n_steps * n_envs,
            minibatch_size=int(a.get("batch_size", 64)),
            num_epochs=int(a.get("n_epochs", 10)),
            lr=float(a.get("learning_rate", 3e-4)),
            gamma=float(a.get("gamma", 0.99)),
            lambda_=float(a.get("gae_lambda", 0.95)),
            clip_param=float(a.get("clip_range", 0.2)),
            entropy_coeff=float(a.get("ent_coef", 0.0)),
        )
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden))
        .debugging(seed=spec.seed)
    )


@dataclasses.dataclass
class RLlibResult:
    """What :func:`train_rllib` returns.

    Attributes:
        checkpoint: The checkpoint folder (``OUT/checkpoint``).
        timesteps: Environment steps sampled in all.
        iterations: Training iterations run by this call.
        resumed: Whether the run continued a checkpoint.
        seconds: Wall time of the training iterations [s].
        evaluation: What ``evaluation.json`` holds.
    """

    checkpoint: Path
    timesteps: int
    iterations: int
    resumed: bool
    seconds: float
    evaluation: dict[str, Any]


def train_rllib(
    spec: TrainSpec,
    out: Path,
    *,
    resume: bool = False,
    env_runners: int = 0,
    address: str | None = None,
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002, 1003, 1004),
) -> RLlibResult:
    """Train ``spec`` with RLlib PPO into ``out`` until ``spec.timesteps`` steps.

    Each iteration samples ``n_steps * n_envs`` steps (the budget is rounded up to whole
    iterations); a checkpoint is written to ``OUT/checkpoint`` after every one, so a
    killed run continues with ``resume``.

    Args:
        spec: The resolved request (:func:`~.training.resolve`, algo ``ppo``).
        out: Output folder: ``checkpoint/``, ``config.yml``, ``evaluation.json``.
        resume: Continue from ``OUT/checkpoint`` (its steps count towards the budget).
        env_runners: Remote env runners (0: sample in this process).
        address: Ray cluster to join; None: this process's Ray instance, or a new local
            one (shut down afterwards).
        eval_seeds: Held-out seeds of the evaluation (as the SB3 trainer's).

    Raises:
        TrainingError: Ray missing, an algo other than PPO, nothing to resume, or a
            config that differs from the resumed run's.
    """
    import torch
    import yaml

    _import_ray()
    from ray.rllib.algorithms.algorithm import Algorithm

    torch.set_num_threads(1)
    out = Path(out)
    ckpt = out / CHECKPOINT
    config_path = out / "config.yml"
    if resume:
        if not (ckpt / "rllib_checkpoint.json").is_file():
            raise TrainingError(f"nothing to resume: no RLlib checkpoint in {str(ckpt)!r}")
        # the budget may grow; checkpoint_freq (SB3's) follows it and is unused here
        check_resumed_config(config_path, spec, ("timesteps", "checkpoint_freq"))
    config = ppo_config(spec, env_runners=env_runners)
    out.mkdir(parents=True, exist_ok=True)
    config_path.write_text(yaml.safe_dump({**spec.as_dict(), "backend": "rllib"}, sort_keys=False))
    with ray_session(env_runners + 1, address):
        algo = Algorithm.from_checkpoint(str(ckpt.resolve())) if resume else config.build_algo()
        # an iteration samples one batch: n_steps from each of the n_envs
        batch = config.train_batch_size_per_learner
        start, iterations = time.perf_counter(), 0
        while int(algo.iteration) * batch < spec.timesteps:
            algo.train()
            iterations += 1
            algo.save_to_path(str(ckpt.resolve()))
        steps = int(algo.iteration) * batch
        seconds = time.perf_counter() - start
        algo.stop()
    from .evaluation import write_json
    from .training import evaluate_agent

    evaluation = evaluate_agent(spec, ckpt, eval_seeds, kind="rllib") if eval_seeds else {}
    evaluation.update(timesteps=steps, train_seconds=seconds, backend="rllib")
    write_json(out / "evaluation.json", evaluation)
    return RLlibResult(ckpt, steps, iterations, resume, seconds, evaluation)


class RLlibPolicy:
    """A trained RLlib RL module with the ``predict`` of an SB3 model.

    Args:
        checkpoint: An algorithm checkpoint folder (:func:`train_rllib`'s), or the RL
            module's own folder inside one.
    """

    def __init__(self, checkpoint: str | Path) -> None:
        _import_ray()
        import gymnasium as gym
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint)
        if (path / "rllib_checkpoint.json").is_file() and (path / MODULE[0]).is_dir():
            path = path.joinpath(*MODULE)
        if not path.is_dir():
            raise ValueError(f"no RLlib checkpoint at {str(checkpoint)!r}")
        try:
            self.module = RLModule.from_checkpoint(str(path.resolve()))
        except Exception as exc:  # RLlib raises several kinds for a bad folder
            raise ValueError(f"no RLlib checkpoint at {str(checkpoint)!r}: {exc}") from None
        self.observation_space = self.module.observation_space
        self.action_space = self.module.action_space
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)

    def predict(self, observation: np.ndarray, deterministic: bool = True):
        """The action for one observation, and None (SB3's ``(action, state)``)."""
        import torch

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32)[None])
        with torch.no_grad():
            out = self.module.forward_inference({"obs": obs})
        logits = out["action_dist_inputs"][0].numpy()
        if self.discrete:
            return int(np.argmax(logits)), None
        n = int(np.prod(self.action_space.shape))
        mean = logits[:n].reshape(self.action_space.shape)
        low, high = self.action_space.low, self.action_space.high
        return np.clip(mean, low, high).astype(self.action_space.dtype), None


def load_rllib_policy(checkpoint: str | Path) -> RLlibPolicy:
    """:class:`RLlibPolicy` of a checkpoint (ValueError naming the path if there is none)."""
    return RLlibPolicy(checkpoint)
