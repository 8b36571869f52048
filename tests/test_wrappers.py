"""EstimatorWrapper and ExcitationReward: spaces, checkers, vector envs, online == batch."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env

import impulsive_gym.envs  # noqa: F401
from impulsive_gym.envs import ENV_IDS
from impulsive_gym.envs.wrappers import EstimatorWrapper, ExcitationReward, identifiability
from impulsive_gym.estimators import level_crossings, make_estimator, velocity_reversals
from impulsive_gym.estimators.online import OnlineEventDetector, OnlineIdentifier

# Short, informative episodes: (id, make kwargs, reset options, input [physical] of t)
CASES = {
    "impulsive/Thermostat-v0": ({"dt": 0.02}, None, None, 10.0),
    "impulsive/BouncingBall-v0": (
        {"dt": 0.01},
        {"y0": 10.0},
        lambda t: 5.0 * math.sin(2.0 * t),
        6.0,
    ),
    "impulsive/RockingBlock-v0": ({"dt": 0.005}, {"theta0": 0.15}, None, 4.0),
    "impulsive/FrictionPendulum-v0": (
        {"dt": 0.05},
        {"y0": 0.5},
        lambda t: 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t),
        40.0,
    ),
}


def run_wrapped(env_id, noise_std=0.0, seed=0):
    kwargs, options, fn, duration = CASES[env_id]
    env = EstimatorWrapper(gym.make(env_id, max_episode_steps=None, noise_std=noise_std, **kwargs))
    obs, info = env.reset(seed=seed, options=options)
    base = env.unwrapped
    ys, us, obs_all = [info["y_measured"]], [], [obs]
    for k in range(round(duration / base.dt)):
        if isinstance(env.action_space, gym.spaces.Discrete):
            action = 0
        else:
            u = 0.0 if fn is None else fn(k * base.dt)
            action = np.array([u / base.u_max], dtype=np.float32)
        obs, _, _, _, info = env.step(action)
        ys.append(info["y_measured"])
        us.append(info["input"])
        obs_all.append(obs)
    return env, np.array(ys), np.array([*us, us[-1]], dtype=float), np.array(obs_all), info


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_wrapped_env_passes_both_checkers(env_id):
    env = EstimatorWrapper(gym.make(env_id))
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(EstimatorWrapper(gym.make(env_id)), warn=True)
    n_base = env.env.observation_space.shape[0]
    assert env.observation_space.shape == (n_base + len(env.param_names) + 2,)
    assert env.get_wrapper_attr("time_index") == n_base - 1


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_wrapper_estimate_equals_the_batch_estimator(env_id):
    env, y, u, obs, info = run_wrapped(env_id, noise_std=0.01, seed=3)
    base = env.unwrapped
    # the wrapper's stage 1 is the preset's (gated where the preset says), as identify's
    est = make_estimator(base.model_name, base.dt, **base.estimator_kwargs())
    # with an input, the last sample waits for the input the next step would reveal
    n = len(y) - 1 if est.model.uses_input else len(y)
    t = np.arange(n) * base.dt
    batch = est.run(t, y[:n], u[:n] if est.model.uses_input else None).final
    for i, name in enumerate(env.param_names):
        assert info["estimate"].params[name] == pytest.approx(batch.params[name], rel=1e-9)
        assert obs[-1, len(env.env.observation_space.low) + i] == pytest.approx(
            batch.params[name], rel=1e-6
        )
    assert info["estimate"].n_samples == n
    assert info["estimate"].identifiable == batch.identifiable  # these outputs move


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_noise_free_switches_are_detected_online(env_id):
    env, _, _, obs, info = run_wrapped(env_id)
    base = env.unwrapped
    true = np.array([e.t for e in base.events if e.impulsive])
    found = np.array(info["estimate"].switch_times)
    decided = true[true < base.t - 2.0 * env.identifier.estimator.config.support]
    if env_id.endswith("BouncingBall-v0"):  # the detector starts once g, m are identifiable
        decided = decided[decided > 1.0]
    assert len(decided) >= 2
    for tk in decided:
        assert np.min(np.abs(found - tk)) < 3 * base.dt, (tk, found)
    assert np.all(np.diff(found) > 0)
    t_last = found[found <= base.t][-1]
    assert info["estimate"].time_since_switch == pytest.approx(base.t - t_last)
    assert obs[-1, -1] == 1.0  # identifiable


@pytest.mark.parametrize(
    ("kind", "batch"), [("zero", level_crossings), ("extremum", velocity_reversals)]
)
def test_online_event_detector_equals_batch(kind, batch):
    dt = 0.01
    t = np.arange(3000) * dt
    rng = np.random.default_rng(0)
    y = np.sin(1.3 * t) * np.exp(-0.05 * t) + 0.02 * rng.standard_normal(len(t))
    det = OnlineEventDetector(kind, dt, 0.3, noise_std=0.02)
    online = np.concatenate([det.update(v) for v in y] + [det.finish()])
    np.testing.assert_allclose(online, batch(t, y, 0.3, noise_std=0.02), atol=1e-12)
    assert len(online) > 5


@pytest.mark.parametrize("env_id", ["impulsive/RockingBlock-v0", "impulsive/FrictionPendulum-v0"])
def test_a_plant_at_rest_under_noise_is_never_identifiable(env_id):
    dt = CASES[env_id][0]["dt"]
    env = EstimatorWrapper(gym.make(env_id, dt=dt, noise_std=0.005, max_episode_steps=None))
    start = {"theta0": 0.0} if "Block" in env_id else {"y0": 0.0}
    env.reset(seed=0, options=start)
    infos = [env.step(np.zeros(1, np.float32))[4]["estimate"] for _ in range(800)]
    assert not any(e.identifiable for e in infos)
    assert infos[-1].n_samples > 700


def test_same_seed_same_bytes():
    a = run_wrapped("impulsive/Thermostat-v0", noise_std=0.1, seed=5)[3]
    b = run_wrapped("impulsive/Thermostat-v0", noise_std=0.1, seed=5)[3]
    c = run_wrapped("impulsive/Thermostat-v0", noise_std=0.1, seed=6)[3]
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_gymnasium_vector_envs(mode):
    envs = gym.make_vec(
        "impulsive/Thermostat-v0", num_envs=2, vectorization_mode=mode, wrappers=[EstimatorWrapper]
    )
    obs, info = envs.reset(seed=0)
    assert obs.shape == (2, 5) and obs.dtype == np.float32
    for _ in range(80):
        obs, *_, info = envs.step(np.zeros(2, dtype=np.int64))
    assert [e.n_samples for e in info["estimate"]] == [81, 81]
    assert np.all(obs[:, 2] > 0)  # an estimate of a
    envs.close()


def test_sb3_make_vec_env():
    venv = make_vec_env(
        "impulsive/FrictionPendulum-v0", n_envs=2, seed=0, wrapper_class=EstimatorWrapper
    )
    obs = venv.reset()
    assert obs.shape == (2, 6)
    for _ in range(5):
        obs, _, _, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert all("estimate" in i for i in infos)
    venv.close()


class _DictObs(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    def __init__(self, env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = gym.spaces.Dict({"y": env.observation_space})

    def observation(self, obs):
        return {"y": obs}


def test_dict_observation_gets_keys():
    env = EstimatorWrapper(_DictObs(gym.make("impulsive/RockingBlock-v0")))
    gym_check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"y", "estimate", "time_since_switch", "identifiable"}
    assert obs["estimate"].shape == (1,) and env.get_wrapper_attr("time_index") is None


def test_freeze_holds_the_estimate_across_reset():
    env, *_, info = run_wrapped("impulsive/Thermostat-v0", noise_std=0.05)
    held = info["estimate"].params["a"]
    env.update_estimator = False
    obs, info = env.reset(seed=1)
    for _ in range(20):
        obs, *_, info = env.step(0)
    assert info["estimate"].params["a"] == held
    assert obs[2] == np.float32(held)
    env.update_estimator = True
    obs, info = env.reset(seed=1)
    assert info["estimate"].n_samples == 1


def test_custom_estimator_and_bad_arguments():
    base = gym.make("impulsive/Thermostat-v0")
    custom = make_estimator("thermostat", 0.02, dwell=0.8)
    env = EstimatorWrapper(base, custom)
    assert env.identifier.estimator is custom
    with pytest.raises(ValueError, match="dt"):
        EstimatorWrapper(gym.make("impulsive/Thermostat-v0"), make_estimator("thermostat", 0.01))
    with pytest.raises(TypeError, match="actual value: 3"):
        EstimatorWrapper(gym.make("impulsive/Thermostat-v0"), 3)
    with pytest.raises(ValueError, match="no estimator preset"):
        EstimatorWrapper(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="1-D Box or a Dict"):
        EstimatorWrapper(
            gym.wrappers.TransformObservation(
                gym.make("impulsive/Thermostat-v0"),
                lambda o: o[None],
                gym.spaces.Box(-np.inf, np.inf, (1, 2), np.float32),
            )
        )
    with pytest.raises(ValueError, match="model must be one of"):
        OnlineIdentifier("pogo-stick", 0.01)
    with pytest.raises(ValueError, match="kind must be"):
        OnlineEventDetector("max", 0.01, 0.1)


def test_identifiability_score():
    assert identifiability({"a": math.inf}) == 0.0
    assert identifiability({"a": 2.0, "b": 1e-3}) == pytest.approx(3.0)
    assert identifiability({"a": 0.0}) == pytest.approx(6.0)


@pytest.mark.parametrize("variant", ExcitationReward.VARIANTS)
def test_excitation_reward_telescopes(variant):
    env = ExcitationReward(
        gym.make("impulsive/FrictionPendulum-v0", noise_std=0.001, max_episode_steps=None),
        variant=variant,
        energy_weight=0.5,
    )
    gym_check_env(env, skip_render_check=True)
    _, info = env.reset(seed=0, options={"y0": 0.5})
    first = info["identifiability"]
    total, energy = 0.0, 0.0
    drive = CASES["impulsive/FrictionPendulum-v0"][2]
    for k in range(600):  # 30 s of the seed's input
        action = drive(k * env.unwrapped.dt) / env.unwrapped.u_max
        _, r, _, _, info = env.step(np.array([action], dtype=np.float32))
        total += r
        energy += (info["input"] / env.unwrapped.u_max) ** 2 * env.unwrapped.dt
    assert total == pytest.approx(info["identifiability"] - first - 0.5 * energy, abs=1e-9)
    assert info["identifiability"] > 1.0  # a0 known to better than 10 %
    assert "task_reward" in info


def test_excitation_reward_bad_arguments():
    with pytest.raises(ValueError, match=r"variant.*'oracle'"):
        ExcitationReward(gym.make("impulsive/Thermostat-v0"), variant="oracle")
    with pytest.raises(ValueError, match=r"energy_weight.*-1"):
        ExcitationReward(gym.make("impulsive/Thermostat-v0"), energy_weight=-1)
    wrapped = EstimatorWrapper(gym.make("impulsive/Thermostat-v0"))
    assert ExcitationReward(wrapped).env is wrapped


def test_preset_follows_redrawn_known_constants():
    env = EstimatorWrapper(
        gym.make("impulsive/RockingBlock-v0", randomize={"alpha": (0.2, 0.3)}, noise_std=0.001)
    )
    first = env.identifier
    for seed in (0, 1):
        env.reset(seed=seed, options={"theta0": 0.1})
        assert env.get_wrapper_attr("_kwargs")["alpha"] == env.unwrapped.params.alpha
    assert env.identifier is not first
    for _ in range(300):
        *_, info = env.step(np.zeros(1, np.float32))
    assert info["estimate"].params["p2"] == pytest.approx(4.0, rel=0.1)


def test_known_parameters_come_from_the_env_and_leave_the_observation():
    # the ball's mass weighed: g alone is estimated, with the episode's true m
    env = EstimatorWrapper(
        gym.make("impulsive/BouncingBall-v0", randomize={"m": (0.5, 2.0)}, dt=0.01),
        known=("m",),
    )
    assert env.param_names == ("g",)
    assert env.observation_space.shape == (env.env.observation_space.shape[0] + 3,)
    for seed in (0, 1):
        env.reset(seed=seed, options={"y0": 10.0})
        m = env.unwrapped.params.m
        assert env.get_wrapper_attr("_kwargs")["known"] == {"m": m}
        ys, us = [], []
        for k in range(600):
            action = np.array([0.5 * math.sin(2.0 * k * 0.01)], dtype=np.float32)
            *_, info = env.step(action)
            ys.append(info["y_measured"])
            us.append(info["input"])
        # the numbers of the batch estimator told the same mass (the last sample waits)
        est = make_estimator("bouncing-ball", 0.01, with_input=True, known={"m": m})
        y = np.array([10.0, *ys[:-1]])
        batch = est.run(np.arange(600) * 0.01, y, np.array(us)).final
        assert info["estimate"].params["g"] == pytest.approx(batch.params["g"], rel=1e-9)
        assert info["estimate"].params["g"] == pytest.approx(9.81, rel=0.05)
    with pytest.raises(ValueError, match=r"known must name parameters.*'e'"):
        EstimatorWrapper(gym.make("impulsive/BouncingBall-v0"), known=("e",))
    with pytest.raises(ValueError, match="preset only"):
        EstimatorWrapper(
            gym.make("impulsive/BouncingBall-v0", dt=0.01),
            make_estimator("bouncing-ball", 0.01, with_input=True),
            known=("m",),
        )


def test_hold_shows_the_last_identifiable_estimate():
    # the ball with a force: m swings widely before it is identifiable
    make = lambda: gym.make("impulsive/BouncingBall-v0", dt=0.01, noise_std=0.01)  # noqa: E731
    running, held = EstimatorWrapper(make()), EstimatorWrapper(make(), hold=True)
    n_p = len(held.param_names)
    for env in (running, held):
        env.reset(seed=3, options={"y0": 10.0})
    last = np.zeros(n_p, dtype=np.float32)
    seen = {True: 0, False: 0}
    for k in range(500):
        action = np.array([0.5 * math.sin(2.0 * k * 0.01)], dtype=np.float32)
        o_run, *_, i_run = running.step(action)
        o_hold, *_, i_hold = held.step(action)
        assert i_hold["estimate"] == i_run["estimate"]  # the info is the running estimate
        np.testing.assert_array_equal(o_hold[-2:], o_run[-2:])  # time and indicator
        flag = bool(o_hold[-1])
        if flag:
            last = o_run[3 : 3 + n_p]
        np.testing.assert_array_equal(o_hold[3 : 3 + n_p], last)
        seen[flag] += 1
    assert seen[True] > 0 and seen[False] > 0  # both cases were exercised
    held.reset(seed=4)
    assert not held.step(np.zeros(1, dtype=np.float32))[0][3 : 3 + n_p].any()  # cleared
