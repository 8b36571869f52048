"""Every registered env: Gymnasium's and SB3's checkers, rendering, seeding, bad input."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impulsive_gym.envs as ienvs
from impulsive_gym.envs import ENV_IDS, register_envs

MECHANICAL = [i for i in ENV_IDS if "Thermostat" not in i]
# Every registered (id, backend) pair: the checks below hold for each simulation.
VARIANTS = [pytest.param(i.id, b, id=f"{i.id}-{b}") for i in ienvs.ENVS for b in i.backends]


@pytest.mark.parametrize(("env_id", "backend"), VARIANTS)
def test_gymnasium_check_env(env_id, backend):
    env = gym.make(env_id, backend=backend, render_mode="rgb_array")  # the checker renders too
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here...
        # ...except this one: the measured output carries unbounded (Gaussian) noise and
        # the time grows without bound, so infinite observation bounds are the truth.
        warnings.filterwarnings("ignore", message=r".*Box observation space (min|max)imum")
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize(("env_id", "backend"), VARIANTS)
def test_sb3_check_env(env_id, backend):
    env = gym.make(env_id, backend=backend)
    sb3_check_env(env, warn=True)
    env.close()


@pytest.mark.parametrize(("env_id", "backend"), VARIANTS)
def test_render_rgb_array(env_id, backend):
    env = gym.make(env_id, backend=backend, render_mode="rgb_array")
    env.reset(seed=0)
    env.action_space.seed(0)
    frames = [env.render()]
    for _ in range(5):
        env.step(env.action_space.sample())
        frames.append(env.render())
    for frame in frames:
        assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
        assert frame.ndim == 3 and frame.shape[2] == 3
        assert frame.shape[:2] == env.unwrapped.screen_size[::-1]
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 2  # something was drawn
    env.close()


def rollout(env_id, seed, steps=200, **kwargs):
    env = gym.make(env_id, noise_std=0.05, **kwargs)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    out = [obs.tobytes()]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out.append(
            obs.tobytes() + np.float64(reward).tobytes() + repr(info["switch_times"]).encode()
        )
        if terminated or truncated:
            obs, info = env.reset()
            out.append(obs.tobytes())
    env.close()
    return out


@pytest.mark.parametrize(("env_id", "backend"), VARIANTS)
def test_same_seed_same_bytes_over_200_random_steps(env_id, backend):
    first = rollout(env_id, 7, backend=backend)
    assert rollout(env_id, 7, backend=backend) == first
    assert rollout(env_id, 8, backend=backend) != first


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_carries_truth(env_id):
    env = gym.make(env_id)
    _, info = env.reset(seed=0)
    assert set(info) >= {"params", "switch_times", "state", "y_true", "t"}
    assert info["params"] == env.unwrapped.params.as_dict()
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["t"] == pytest.approx(env.unwrapped.dt)
    assert all(0 <= t <= info["t"] for t in info["switch_times"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_randomized_parameters_are_drawn_in_range_at_reset(env_id):
    env = gym.make(env_id)
    name = env.unwrapped.params_class.field_names()[0]
    nominal = getattr(env.unwrapped.params, name)
    lo, hi = 0.9 * nominal, 1.1 * nominal
    env = gym.make(env_id, randomize={name: (lo, hi)})
    draws = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        draws.append(info["params"][name])
    assert all(lo <= d <= hi for d in draws) and len(set(draws)) == 20
    _, info = env.reset(seed=0, options={"params": {name: nominal}})
    assert info["params"][name] == nominal


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    ("randomize", "match"),
    [
        ({"nope": (0, 1)}, "nope"),
        ({"__first__": (2.0, 1.0)}, "low <= high"),
        ({"__first__": 3.0}, "pair"),
        ([("a", 1)], "mapping"),
    ],
)
def test_bad_randomize_is_rejected(env_id, randomize, match):
    if isinstance(randomize, dict) and "__first__" in randomize:
        name = gym.make(env_id).unwrapped.params_class.field_names()[0]
        randomize = {name: randomize["__first__"]}
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, randomize=randomize)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"noise": "pink"}, "pink"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"backend": "mujoco"}, "mujoco"),
        ({"render_mode": "ansi"}, "ansi"),
    ],
)
def test_bad_env_arguments_are_rejected(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_unknown_keyword_is_a_type_error(env_id):
    with pytest.raises(TypeError, match="colour"):
        gym.make(env_id, colour="red")


def test_registered_backends_are_the_classes_backends():
    for info in ienvs.ENVS:
        env = gym.make(info.id)
        assert type(env.unwrapped).backends == info.backends
        env.close()
    assert all("pymunk" in gym.spec(i).make().unwrapped.backends for i in MECHANICAL)


@pytest.mark.parametrize("env_id", MECHANICAL)
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "2.5"),
        ({"substeps": True}, "True"),
        ({"substeps": "10"}, "'10'"),
        ({"backend": "analytic", "substeps": 10}, "pymunk"),
    ],
)
def test_bad_substeps_are_rejected(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, **{"backend": "pymunk", **kwargs})


@pytest.mark.parametrize("env_id", MECHANICAL)
def test_pymunk_substeps_default_to_the_plants_bound(env_id):
    env = gym.make(env_id, backend="pymunk", dt=0.01).unwrapped
    assert env.substeps == math.ceil(0.01 / type(env).max_substep - 1e-9)
    assert gym.make(env_id, backend="pymunk", substeps=3).unwrapped.substeps == 3
    assert gym.make(env_id).unwrapped.substeps is None


@pytest.mark.parametrize("env_id", MECHANICAL)
def test_pymunk_space_is_rebuilt_on_reset(env_id):
    env = gym.make(env_id, backend="pymunk").unwrapped
    env.reset(seed=3)
    first = env._sim.space
    for _ in range(20):
        env.step(env.action_space.sample())
    env.reset(seed=3)
    assert env._sim.space is not first
    assert not set(env._sim.space.bodies) & set(first.bodies)


def test_thermostat_has_no_pymunk_backend():
    with pytest.raises(ValueError, match="has no 'pymunk' backend"):
        gym.make("impulsive/Thermostat-v0", backend="pymunk")


@pytest.mark.parametrize("env_id", MECHANICAL)
@pytest.mark.parametrize(
    "action", [[float("nan")], [float("inf")], np.zeros(2), np.zeros((1, 1)), "x", None]
)
def test_bad_continuous_actions_raise(env_id, action):
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@pytest.mark.parametrize("env_id", MECHANICAL)
def test_out_of_bounds_actions_saturate(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    u_max = env.unwrapped.u_max
    _, _, _, _, info = env.step([10.0])
    assert info["input"] == u_max
    _, _, _, _, info = env.step(-3.0)  # a scalar is accepted too
    assert info["input"] == -u_max
    _, _, _, _, info = env.step(np.array([0.25], dtype=np.float32))
    assert info["input"] == 0.25 * u_max


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("noise", ["gaussian", "uniform"])
def test_measurement_noise_has_the_requested_std(env_id, noise):
    std = 0.02
    env = gym.make(env_id, noise=noise, noise_std=std)
    obs, info = env.reset(seed=1)
    errors = [obs[0] - info["y_true"]]
    for _ in range(2000):
        obs, _, terminated, truncated, info = env.step(env.action_space.sample() * 0)
        errors.append(obs[0] - info["y_true"])
        if terminated or truncated:
            obs, info = env.reset()
    errors = np.asarray(errors, dtype=np.float64)
    assert np.std(errors) == pytest.approx(std, rel=0.1)
    if noise == "uniform":
        assert np.max(np.abs(errors)) <= math.sqrt(3) * std * (1 + 1e-5)


def test_registration_is_idempotent_and_the_module_form_works():
    register_envs()
    register_envs()
    env = gym.make("impulsive_gym.envs:impulsive/Thermostat-v0")
    assert env.spec.id == "impulsive/Thermostat-v0"
    assert env.spec.max_episode_steps == 1000


@pytest.mark.parametrize("info", ienvs.ENVS, ids=lambda i: i.id)
def test_time_limit_truncates(info):
    env = gym.make(info.id, dt=1.0 if "Thermostat" in info.id else None)
    env.reset(seed=0)
    for k in range(info.max_episode_steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample() * 0)
        if terminated:
            break
        assert truncated == (k == info.max_episode_steps - 1)


@pytest.mark.parametrize(("env_id", "backend"), VARIANTS)
def test_human_render_on_a_virtual_display(env_id, backend, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # no screen on CI machines
    env = gym.make(env_id, backend=backend, render_mode="human")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    assert env.render() is None
    env.close()


def test_render_without_pygame_names_the_pip_command(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pygame(name, *args, **kwargs):
        if name == "pygame" or name.startswith("pygame."):
            raise ImportError("No module named 'pygame'")
        return real_import(name, *args, **kwargs)

    env = gym.make("impulsive/BouncingBall-v0", render_mode="rgb_array")
    env.reset(seed=0)
    monkeypatch.setattr(builtins, "__import__", no_pygame)
    with pytest.raises(gym.error.DependencyNotInstalled, match=r"pip install"):
        env.render()


def test_rollout_returns_the_episode_as_arrays():
    from impulsive_gym.envs.rollout import rollout

    rec = rollout("impulsive/BouncingBall-v0", 3.0, seed=0, options={"y0": 10.0}, dt=0.01)
    assert len(rec.t) == len(rec.y) == len(rec.y_true) == len(rec.u) == 301
    assert rec.t[-1] == pytest.approx(3.0)
    assert rec.switch_times[0] == pytest.approx(math.sqrt(2 * 10.0 / 9.81), rel=1e-9)
    assert rec.params["g"] == 9.81
    with pytest.raises(ValueError, match="input_fn"):
        rollout("impulsive/Thermostat-v0", 1.0, input_fn=lambda t: 1.0)
    with pytest.raises(ValueError, match="duration"):
        rollout("impulsive/BouncingBall-v0", -1.0)


def test_relative_noise_has_the_seed_papers_scale():
    from impulsive_gym.envs.rollout import relative_noise, relative_noise_std

    y = np.concatenate([np.zeros(50_000), [-2.0], np.ones(49_999)])  # max|y| = 2
    gauss = relative_noise(np.random.default_rng(0), y, 0.03, "gaussian")
    assert np.std(gauss) == pytest.approx(0.06, rel=0.02)
    unif = relative_noise(np.random.default_rng(0), y, 0.04, "uniform")
    assert np.max(np.abs(unif)) <= 0.08 and np.max(np.abs(unif)) > 0.0799
    with pytest.raises(ValueError, match="pink"):
        relative_noise(np.random.default_rng(0), y, 0.03, "pink")
    # the std it states matches the samples' for both kinds
    assert np.std(gauss) == pytest.approx(relative_noise_std(y, 0.03, "gaussian"), rel=0.02)
    assert np.std(unif) == pytest.approx(relative_noise_std(y, 0.04, "uniform"), rel=0.02)
    with pytest.raises(ValueError, match="pink"):
        relative_noise_std(y, 0.03, "pink")
