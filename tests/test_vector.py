"""The native vector envs: the single env's trajectories, Gymnasium's conventions, SB3."""

from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

import impulsive_gym.envs as ienvs
from impulsive_gym.agents.vec_env import SB3VecEnv
from impulsive_gym.envs import EstimatorWrapper
from impulsive_gym.envs.vector import ImpulsiveVectorEnv
from impulsive_gym.envs.vector_wrappers import VectorEstimatorWrapper

VECTOR_IDS = [info.id for info in ienvs.ENVS if info.vector_entry_point]
# a randomised parameter per plant, so that the copies differ in more than their seed
RANDOMIZE = {
    "impulsive/Thermostat-v0": {"a": (1.0, 1.6)},
    "impulsive/BouncingBall-v0": {"g": (6.0, 12.0), "m": (0.5, 2.0)},
    "impulsive/RockingBlock-v0": {"p": (2.0, 3.0)},
    "impulsive/FrictionPendulum-v0": {"a0": (0.15, 0.4)},
}


# about 3 % of each plant's output amplitude
NOISE = {
    "impulsive/Thermostat-v0": 0.03,
    "impulsive/BouncingBall-v0": 0.03,
    "impulsive/RockingBlock-v0": 0.003,
    "impulsive/FrictionPendulum-v0": 0.005,
}


def make_vec(env_id, n, **kwargs):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def actions_for(space, n_steps, seed):
    """A reproducible action sequence: random, with held stretches of the neutral input."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_steps):
        if isinstance(space, gym.spaces.MultiDiscrete):
            a = rng.integers(0, space.nvec)
        else:
            a = rng.uniform(-1.2, 1.2, space.shape)  # out of bounds too: both saturate
        if (k // 25) % 2:
            a = a * 0
        out.append(a)
    return out


def assert_copies_follow_the_single_env(env_id, kwargs, n=4, limit=40, n_steps=130):
    """Step ``n`` copies and ``n`` single envs alike; return (switches, terminations)."""
    vec = make_vec(env_id, n, max_episode_steps=limit, **kwargs)
    singles = [gym.make(env_id, max_episode_steps=limit, **kwargs) for _ in range(n)]
    obs, info = vec.reset(seed=11)
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=11 + i)
        np.testing.assert_array_equal(obs[i], o)
        assert info["y_measured"][i] == inf["y_measured"]
    ended = [False] * n
    n_switches = n_resets = n_terminated = 0
    for k, a in enumerate(actions_for(vec.action_space, n_steps, seed=5)):
        obs, reward, term, trunc, info = vec.step(a)
        for i, env in enumerate(singles):
            if ended[i]:  # NEXT_STEP: this step resets the copy
                o, inf = env.reset()
                r, te, tr, times = 0.0, False, False, []
                n_resets += 1
            else:
                o, r, te, tr, inf = env.step(a[i])
                times = inf["switch_times"]
            ended[i] = te or tr
            np.testing.assert_array_equal(obs[i], o, err_msg=f"step {k}, copy {i}")
            assert reward[i] == pytest.approx(r, rel=1e-12, abs=1e-15), (k, i)
            assert (term[i], trunc[i]) == (te, tr), (k, i)
            assert info["y_true"][i] == pytest.approx(inf["y_true"], rel=1e-12, abs=1e-15)
            assert info["y_measured"][i] == pytest.approx(inf["y_measured"], rel=1e-12, abs=1e-15)
            assert info["n_switches"][i] == len(times), (k, i)
            if times:
                np.testing.assert_allclose(info["switch_times"][i], times, rtol=0, atol=1e-12)
            n_switches += len(times)
            n_terminated += te
    assert n_resets >= n * ((n_steps - 1) // (limit + 1))  # each copy autoreset
    return n_switches, n_terminated


@pytest.mark.parametrize("env_id", VECTOR_IDS)
@pytest.mark.parametrize("noise", ["gaussian", "uniform"])
def test_copies_follow_the_single_env_across_autoresets(env_id, noise):
    kwargs = {"noise": noise, "noise_std": 0.05, "randomize": RANDOMIZE[env_id]}
    n_switches, _ = assert_copies_follow_the_single_env(env_id, kwargs)
    assert n_switches > 0  # the comparison covered events inside periods


def test_tipped_blocks_terminate_and_reset_like_the_single_env():
    kwargs = {"noise_std": 0.01, "u_max": 20.0, "randomize": {"alpha": (0.1, 0.2)}}
    _, n_terminated = assert_copies_follow_the_single_env(
        "impulsive/RockingBlock-v0", kwargs, limit=100, n_steps=300
    )
    assert n_terminated >= 2  # terminations (not only truncations) were compared


@pytest.mark.parametrize("env_id", VECTOR_IDS)
def test_make_vec_gives_the_native_env(env_id):
    vec = make_vec(env_id, 3)
    assert isinstance(vec.unwrapped, ImpulsiveVectorEnv)
    assert vec.unwrapped.max_episode_steps == gym.spec(env_id).max_episode_steps
    assert vec.observation_space.shape == (3, *gym.make(env_id).observation_space.shape)
    obs, _ = vec.reset(seed=0)
    assert obs in vec.observation_space
    obs, *_ = vec.step(vec.action_space.sample())
    assert obs.dtype == np.float32 and obs.shape == vec.observation_space.shape


@pytest.mark.parametrize("env_id", VECTOR_IDS)
def test_seeds_list_and_reset_mask(env_id):
    vec = make_vec(env_id, 3, noise_std=0.05)
    obs_a, _ = vec.reset(seed=[7, 8, 9])
    obs_b, _ = vec.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)  # an int seed s gives s + i
    for _ in range(3):
        before, *_ = vec.step(vec.action_space.sample())
    mask = np.array([False, True, False])
    obs, _ = vec.reset(seed=[None, 21, None], options={"reset_mask": mask})
    single, _ = gym.make(env_id, noise_std=0.05).reset(seed=21)
    np.testing.assert_array_equal(obs[1], single)
    np.testing.assert_array_equal(obs[[0, 2]], before[[0, 2]])  # the others untouched


@pytest.mark.parametrize("env_id", VECTOR_IDS)
def test_same_seed_same_bytes(env_id):
    runs = []
    for _ in range(2):
        vec = make_vec(env_id, 4, noise_std=0.05, max_episode_steps=30)
        out = [vec.reset(seed=3)[0]]
        for a in actions_for(vec.action_space, 70, seed=1):
            out.extend(np.asarray(x, dtype=np.float64).ravel() for x in vec.step(a)[:4])
        runs.append(b"".join(np.asarray(x).tobytes() for x in out))
    assert runs[0] == runs[1]


def test_infos_are_not_changed_by_later_steps():
    vec = make_vec("impulsive/Thermostat-v0", 4, max_episode_steps=2)
    vec.reset(seed=0)
    _, _, _, _, info = vec.step(np.zeros(4, dtype=np.int64))
    saved = {k: np.copy(v) for k, v in info.items() if k != "switch_times"}
    for _ in range(3):
        vec.step(np.zeros(4, dtype=np.int64))
    for key, value in saved.items():
        np.testing.assert_array_equal(info[key], value)


@pytest.mark.parametrize("env_id", VECTOR_IDS)
def test_render_gives_each_copys_single_env_frame(env_id):
    pytest.importorskip("pygame")
    n, n_steps = 2, 40
    vec = make_vec(env_id, n, render_mode="rgb_array", noise_std=0.01)
    singles = [gym.make(env_id, render_mode="rgb_array", noise_std=0.01) for _ in range(n)]
    vec.reset(seed=5)
    for i, env in enumerate(singles):
        env.reset(seed=5 + i)
    for k, a in enumerate(actions_for(vec.action_space, n_steps, seed=6)):
        vec.step(a)
        for i, env in enumerate(singles):
            env.step(a[i])
        if k % 13 == 12:
            frames = vec.render()
            assert len(frames) == n
            for i, env in enumerate(singles):
                np.testing.assert_array_equal(frames[i], env.render(), err_msg=f"{k}, {i}")
    assert frames[0].ndim == 3 and frames[0].dtype == np.uint8 and frames[0].std() > 0
    plain = make_vec(env_id, 1)
    plain.reset(seed=0)
    assert plain.render() is None  # no render_mode: a warning, no frame


# ----------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs must be an integer >= 1, actual value: 0"),
        ({"num_envs": 2.5}, "num_envs must be an integer >= 1, actual value: 2.5"),
        ({"max_episode_steps": 0}, "max_episode_steps must be None or an integer >= 1"),
        ({"render_mode": "human"}, "render_mode None or 'rgb_array'.*actual value: 'human'"),
        ({"backend": "pymunk"}, "'analytic' backend only, actual value: 'pymunk'"),
        ({"noise_std": -1.0}, "noise_std must be a finite number >= 0.*-1.0"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    cls = ienvs.vector.BouncingBallVectorEnv
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)


def test_bad_actions_name_the_value():
    ball = make_vec("impulsive/BouncingBall-v0", 3)
    ball.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 1\) or \(3,\).*shape \(2,\)"):
        ball.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite, actual value at env 1: nan"):
        ball.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="real array"):
        ball.step(["a", "b", "c"])
    thermo = make_vec("impulsive/Thermostat-v0", 3)
    thermo.reset(seed=0)
    with pytest.raises(ValueError, match=r"integers in \[0, 2\], actual value at env 2: 3"):
        thermo.step(np.array([0, 1, 3]))
    with pytest.raises(ValueError, match="3 integers"):
        thermo.step(np.array([0.5, 1.0, 0.0]))
    # nothing was lost: the envs step on
    thermo.step(np.array([0, 1, 2]))
    ball.step(np.zeros((3, 1)))


def test_bad_reset_arguments():
    vec = make_vec("impulsive/Thermostat-v0", 3)
    with pytest.raises(ValueError, match=r"list of 3 seeds, actual value: \[1, 2\]"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"reset_mask.*shape \(3,\)"):
        vec.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(ValueError, match=r"options\['y0'\]"):
        vec.reset(options={"y0": "warm"})


# ----------------------------------------------------------------------- SB3


def test_sb3_adapter_resets_in_the_same_step():
    venv = make_vec("impulsive/BouncingBall-v0", 2, max_episode_steps=3)
    env = SB3VecEnv(venv)
    env.seed(4)
    first = env.reset()
    single, _ = gym.make("impulsive/BouncingBall-v0").reset(seed=4)
    np.testing.assert_array_equal(first[0], single)
    for _ in range(3):
        obs, reward, dones, infos = env.step(np.zeros((2, 1)))
    assert dones.all() and reward.dtype == np.float32
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert infos[0]["terminal_observation"][2] == pytest.approx(3 * venv.unwrapped.dt)
    assert obs[0][2] == 0.0  # the copies' first samples
    obs, _, dones, infos = env.step(np.zeros((2, 1)))
    assert not dones.any() and obs[0][2] == pytest.approx(venv.unwrapped.dt)


@pytest.mark.parametrize("env_id", VECTOR_IDS)
def test_ppo_trains_on_the_native_vector_env(env_id):
    torch.set_num_threads(1)
    venv = make_vec(env_id, 8, max_episode_steps=16, noise_std=0.05)
    env = VecMonitor(SB3VecEnv(venv))
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert model.num_timesteps == 128
    assert len(model.ep_info_buffer) == 8  # every copy finished an episode of 16 steps
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape[0] == 8


def test_sb3_adapter_refuses_same_step_autoreset():
    class Same(gym.vector.VectorWrapper):
        metadata: ClassVar = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    venv = Same(make_vec("impulsive/Thermostat-v0", 2))
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VecEnv(venv)


# ----------------------------------------------------------------------- estimator wrapper


def _wrapped_pair(env_id, n, limit, hold=False, **kwargs):
    vec = VectorEstimatorWrapper(make_vec(env_id, n, max_episode_steps=limit, **kwargs), hold=hold)
    singles = [
        EstimatorWrapper(gym.make(env_id, max_episode_steps=limit, **kwargs), hold=hold)
        for _ in range(n)
    ]
    return vec, singles


@pytest.mark.parametrize(
    ("env_id", "hold"),
    [(env_id, False) for env_id in VECTOR_IDS]
    + [("impulsive/BouncingBall-v0", True), ("impulsive/FrictionPendulum-v0", True)],
)
def test_vector_estimator_wrapper_equals_the_single_wrapper(env_id, hold):
    n, limit, n_steps = 3, 260, 560  # two autoresets; the detectors start and decide
    vec, singles = _wrapped_pair(env_id, n, limit, hold=hold, noise_std=NOISE[env_id])
    assert vec.single_observation_space == singles[0].observation_space
    obs, info = vec.reset(seed=2)
    for i, env in enumerate(singles):
        np.testing.assert_allclose(obs[i], env.reset(seed=2 + i)[0], rtol=1e-6)
    ended = [False] * n
    n_detected = n_identifiable = 0
    for k, a in enumerate(actions_for(vec.action_space, n_steps, seed=3)):
        obs, _, _, _, info = vec.step(a)
        for i, env in enumerate(singles):
            if ended[i]:
                o, inf = env.reset()
                te = tr = False
            else:
                o, _, te, tr, inf = env.step(a[i])
            ended[i] = te or tr
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-7, err_msg=f"{k}, {i}")
            e = inf["estimate"]
            for name in vec.param_names:
                np.testing.assert_allclose(
                    info["estimate"]["params"][name][i], e.params[name], rtol=1e-9, atol=1e-12
                )
            assert bool(info["estimate"]["identifiable"][i]) == e.identifiable, (k, i)
            assert (info["estimate"]["new_switches"][i] or ()) == pytest.approx(e.new_switches)
            n_detected += len(e.new_switches)
            n_identifiable += e.identifiable
    assert n_identifiable > 0  # the comparison reached identifiable estimates
    if env_id != "impulsive/BouncingBall-v0":  # the ball with a force input detects late
        assert n_detected > 0


def test_vector_estimator_wrapper_through_sb3_partial_resets():
    """SB3VecEnv resets ended copies by reset_mask: the others' estimates go on unchanged."""
    vec, singles = _wrapped_pair("impulsive/Thermostat-v0", 2, None, noise_std=0.03)
    sb3 = SB3VecEnv(vec)
    sb3.seed(1)
    obs = sb3.reset()
    np.testing.assert_allclose(obs[1], singles[1].reset(seed=2)[0], rtol=1e-6)
    singles[0].reset(seed=1)
    for k in range(120):
        if k == 40:
            obs, _ = vec.reset(options={"reset_mask": np.array([True, False])})
            o0, _ = singles[0].reset()
            np.testing.assert_allclose(obs[0], o0, rtol=1e-6)
        action = np.array([k % 3, 0])
        obs, _, _, _ = sb3.step(action)
        for i in range(2):
            o = singles[i].step(action[i])[0]
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-7, err_msg=f"{k}, {i}")


def test_ppo_trains_on_the_wrapped_vector_env():
    torch.set_num_threads(1)
    venv = VectorEstimatorWrapper(
        make_vec("impulsive/FrictionPendulum-v0", 8, max_episode_steps=16)
    )
    env = VecMonitor(SB3VecEnv(venv))
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert env.observation_space.shape == (3 + 1 + 2,)


def test_vector_estimator_wrapper_bad_input():
    with pytest.raises(ValueError, match="native impulsive vector env"):
        VectorEstimatorWrapper(gym.make_vec("CartPole-v1", num_envs=2))
    with pytest.raises(ValueError, match=r"known must name parameters.*\('k',\)"):
        VectorEstimatorWrapper(make_vec("impulsive/BouncingBall-v0", 2), known=("k",))


@pytest.mark.parametrize(
    ("env_id", "kwargs", "known"),
    [
        ("impulsive/RockingBlock-v0", {"randomize": {"alpha": (0.2, 0.3)}}, ()),
        ("impulsive/BouncingBall-v0", {"randomize": {"m": (0.5, 2.0)}}, ("m",)),
    ],
)
def test_vector_estimator_wrapper_follows_each_copys_constants(env_id, kwargs, known):
    """Per-copy known constants (the block's alpha, the weighed ball's m) at every reset."""
    n, limit = 3, 120
    kwargs = {"noise_std": NOISE[env_id], **kwargs}
    vec = VectorEstimatorWrapper(
        make_vec(env_id, n, max_episode_steps=limit, **kwargs), known=known
    )
    singles = [
        EstimatorWrapper(gym.make(env_id, max_episode_steps=limit, **kwargs), known=known)
        for _ in range(n)
    ]
    assert vec.param_names == singles[0].param_names
    obs, _ = vec.reset(seed=8)
    for i, env in enumerate(singles):
        np.testing.assert_allclose(obs[i], env.reset(seed=8 + i)[0], rtol=1e-6)
    ended = [False] * n
    n_plant = singles[0].env.observation_space.shape[0]
    estimated = 0
    for k, a in enumerate(actions_for(vec.action_space, 2 * limit + 20, seed=4)):
        obs, *_ = vec.step(a)
        estimated += int(np.count_nonzero(obs[:, n_plant]))
        for i, env in enumerate(singles):
            o = env.reset()[0] if ended[i] else None
            if o is None:
                o, _, te, tr, _ = env.step(a[i])
                ended[i] = te or tr
            else:
                ended[i] = False
            np.testing.assert_allclose(obs[i], o, rtol=1e-6, atol=1e-7, err_msg=f"{k}, {i}")
    assert estimated > n * limit  # the estimates were there to compare
