"""Stable-Baselines3 on the native vector envs: a ``VecEnv`` over a Gymnasium ``VectorEnv``.

SB3 algorithms step a :class:`stable_baselines3.common.vec_env.VecEnv`, whose
semantics differ from Gymnasium 1.x's ``NEXT_STEP`` autoreset: a copy that ends is
reset in the same step, its last observation goes to
``infos[i]["terminal_observation"]`` and a time-limit end is flagged by
``infos[i]["TimeLimit.truncated"]``. :class:`SB3VecEnv` gives those semantics over any
vector env that resets a subset of its copies through ``options["reset_mask"]`` (the
native ones of :mod:`impulsive_gym.envs.vector`, wrapped or not), so that the
numpy-vectorised plants train without one Python env per copy::

    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from impulsive_gym.agents.vec_env import SB3VecEnv

    venv = gym.make_vec("impulsive/BouncingBall-v0", num_envs=64,
                        vectorization_mode="vector_entry_point")
    model = PPO("MlpPolicy", VecMonitor(SB3VecEnv(venv)), n_steps=64).learn(10_000)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` over a Gymnasium vector env with ``NEXT_STEP`` autoreset.

    ``seed`` and ``set_options`` apply at the next ``reset`` (as in SB3's own vector
    envs); the copies that end in a step are reset in that step by
    ``reset(options={"reset_mask": ...})``. ``infos`` hold only the SB3 keys (wrap in
    ``VecMonitor`` for the episode statistics). ``get_attr``, ``set_attr`` and
    ``env_method`` act on the vector env itself (one value for all copies).

    Args:
        venv: The vector env, e.g. ``gymnasium.make_vec(id, n,
            vectorization_mode="vector_entry_point")``, possibly wrapped.

    Raises:
        ValueError: If the vector env's autoreset mode is not ``NEXT_STEP``.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(
                "SB3VecEnv needs a vector env with autoreset_mode NEXT_STEP, "
                f"actual value: {mode!r}"
            )
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        """Reset every copy with the seeds and options set since the last reset."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options and self._options[0] else None
        obs, _ = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step every copy; reset those that ended, in the same step."""
        obs, reward, terminated, truncated, _ = self.venv.step(self._actions)
        dones = np.logical_or(terminated, truncated)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            for i in np.flatnonzero(dones).tolist():
                infos[i]["terminal_observation"] = obs[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            first, _ = self.venv.reset(options={"reset_mask": dones})
            obs = obs.copy()
            obs[dones] = first[dones]  # the ended copies' first samples, the others' as they were
        return obs, np.asarray(reward, dtype=np.float32), dones, infos

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The vector env's attribute, once per selected copy."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the vector env (all copies share it)."""
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the vector env once; its result, once per selected copy."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """Whether the vector env is wrapped in ``wrapper_class`` (per selected copy)."""
        env, found = self.venv, False
        while env is not None and not found:
            found = isinstance(env, wrapper_class)
            env = getattr(env, "env", None)
        return [found for _ in self._indices(indices)]

    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)
