"""The pymunk backends against the analytic plants, noise off, and the estimators on them."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import impulsive_gym.envs  # noqa: F401  (registers the ids)
from impulsive_gym.envs.rollout import rollout
from impulsive_gym.estimators import identify, make_estimator

BALL = "impulsive/BouncingBall-v0"
BLOCK = "impulsive/RockingBlock-v0"
PENDULUM = "impulsive/FrictionPendulum-v0"


def run(env_id, steps, backend, options, u=0.0, **kwargs):
    """The unwrapped env after ``steps`` steps of the constant normalised input ``u``."""
    env = gym.make(env_id, backend=backend, **kwargs).unwrapped
    env.reset(seed=0, options=options)
    outputs = [env._true_output()]
    for _ in range(steps):
        *_, terminated, _, _ = env.step(np.array([u]))
        outputs.append(env._true_output())
        if terminated:
            break
    return env, np.array(outputs)


def impacts(env, kind="impact"):
    return [e for e in env.events if e.kind == kind]


# --------------------------------------------------------------------------- interface


@pytest.mark.parametrize("env_id", [BALL, BLOCK, PENDULUM])
def test_pymunk_has_the_analytic_interface(env_id):
    envs = [gym.make(env_id, backend=b) for b in ("analytic", "pymunk")]
    infos = []
    for env in envs:
        env.action_space.seed(1)
        _, info = env.reset(seed=1)
        infos.append([info])
        for _ in range(50):
            *_, info = env.step(env.action_space.sample())
            infos[-1].append(info)
    analytic, pym = envs
    assert analytic.observation_space == pym.observation_space
    assert analytic.action_space == pym.action_space
    for a, b in zip(*infos, strict=True):
        assert set(a) == set(b)
        assert set(a["state"]) == set(b["state"])
        assert a["params"] == b["params"]
        assert a["input"] == b["input"]
    # switch times fall inside their own step
    for k, info in enumerate(infos[1][1:], start=1):
        dt = pym.unwrapped.dt
        assert all((k - 1) * dt - 1e-12 <= t <= k * dt + 1e-12 for t in info["switch_times"])


# --------------------------------------------------------------------------- ball


@pytest.mark.parametrize(("y0", "u"), [(1.0, 0.0), (2.0, 0.0), (1.0, -0.25), (1.0, 0.2)])
def test_ball_first_impact_within_1_percent(y0, u):
    env, _ = run(BALL, 150, "pymunk", {"y0": y0}, u=u)
    a = env.params.g - env.u_max * u / env.params.m  # downward acceleration [m/s^2]
    exact = math.sqrt(2 * y0 / a)
    first = impacts(env)[0]
    assert first.t == pytest.approx(exact, rel=0.01)
    analytic, _ = run(BALL, 150, "analytic", {"y0": y0}, u=u)
    assert first.t == pytest.approx(impacts(analytic)[0].t, rel=0.01)
    assert first.before["v"] == pytest.approx(-a * exact, rel=0.01)


@pytest.mark.parametrize("e", [0.5, 0.8, 0.9])
def test_ball_restitution_within_1_percent(e):
    env, _ = run(BALL, 400, "pymunk", {"y0": 1.0}, e=e)
    hits = impacts(env)[:4]
    assert len(hits) == 4
    for hit in hits:  # rebound over impact speed
        assert -hit.after["v"] / hit.before["v"] == pytest.approx(e, rel=0.01)
    flights = np.diff([hit.t for hit in hits])  # each flight is e times the previous one
    assert flights[1:] / flights[:-1] == pytest.approx(e, rel=0.01)
    analytic, _ = run(BALL, 400, "analytic", {"y0": 1.0}, e=e)
    assert [h.t for h in hits] == pytest.approx([h.t for h in impacts(analytic)[:4]], rel=0.01)


def test_ball_comes_to_rest_and_lifts_off():
    env, _ = run(BALL, 600, "pymunk", {"y0": 0.5})
    assert env.resting and abs(env.y) < 1e-6 and abs(env.v) < env.params.rest_speed
    assert impacts(env, "rest")
    rest_t = impacts(env, "rest")[0].t
    assert all(e.t <= rest_t for e in impacts(env))  # no impacts while resting
    env.step(np.array([1.0]))  # 20 N > m g: lifts off
    assert env.events[-1].kind == "liftoff" and env.v > 0


# --------------------------------------------------------------------------- block


def amplitudes(theta, n):
    """Largest |theta| of the release and of each of the first ``n`` rocking half-cycles."""
    sign = np.sign(theta)
    cuts = np.flatnonzero(sign[1:] * sign[:-1] < 0) + 1
    parts = np.split(np.abs(theta), cuts)
    assert len(parts) > n, f"only {len(parts) - 1} impacts"
    return np.array([p.max() for p in parts[: n + 1]])


@pytest.mark.parametrize(("theta0", "alpha"), [(0.125, 0.25), (0.18, 0.25), (0.08, 0.2)])
def test_block_amplitude_decay_within_5_percent(theta0, alpha):
    kwargs = {"dt": 0.002, "alpha": alpha}
    pym, th_p = run(BLOCK, 4000, "pymunk", {"theta0": theta0}, **kwargs)
    ana, th_a = run(BLOCK, 4000, "analytic", {"theta0": theta0}, **kwargs)
    amp_p, amp_a = amplitudes(th_p, 5), amplitudes(th_a, 5)
    decay_p, decay_a = amp_p[1:] / amp_p[0], amp_a[1:] / amp_a[0]
    assert decay_p == pytest.approx(decay_a, rel=0.05)
    assert decay_a[-1] < 0.5  # the decay is real: half the amplitude gone
    t_p = [e.t for e in impacts(pym)[:5]]
    t_a = [e.t for e in impacts(ana)[:5]]
    assert t_p == pytest.approx(t_a, rel=0.01)
    # The solver's plastic impact is Housner's restitution.
    for hit in impacts(pym)[:5]:
        ratio = hit.after["theta_dot"] / hit.before["theta_dot"]
        assert ratio == pytest.approx(ana.params.r, rel=0.02)


def test_block_refuses_an_explicit_restitution():
    with pytest.raises(ValueError, match=r"r=0\.5"):
        gym.make(BLOCK, backend="pymunk", r=0.5)
    env = gym.make(BLOCK, backend="pymunk", randomize={"r": (0.5, 0.6)})
    with pytest.raises(ValueError, match="Housner"):
        env.reset(seed=0)
    env = gym.make(BLOCK, backend="pymunk", randomize={"alpha": (0.2, 0.3)})
    env.reset(seed=0)  # r follows alpha by Housner's law: accepted
    assert env.unwrapped.params.r == pytest.approx(
        1 - 1.5 * math.sin(env.unwrapped.params.alpha) ** 2
    )


def test_block_tips_over_under_strong_ground_motion():
    env, _ = run(BLOCK, 400, "pymunk", {"theta0": 0.0}, u=-1.0, u_max=9.0)
    assert env.tipped and env.events[-1].kind == "tip"
    assert env.theta == env.params.alpha  # u < 0 throws it to theta > 0
    assert env.events[0].kind == "uplift"
    *_, terminated, _, _ = env.step(np.zeros(1))
    assert terminated and env.theta == env.params.alpha
    analytic, _ = run(BLOCK, 400, "analytic", {"theta0": 0.0}, u=-1.0, u_max=9.0)
    assert env.events[-1].t == pytest.approx(analytic.events[-1].t, rel=0.01)


@pytest.mark.parametrize("fraction", [0.0, 0.2, 0.4, 0.9])
def test_block_at_rest_stays_flat_below_the_uplift_threshold(fraction):
    block = gym.make(BLOCK).unwrapped
    threshold = block.uplift_threshold / block.u_max  # normalised input
    env, theta = run(BLOCK, 200, "pymunk", {"theta0": 0.0}, u=fraction * threshold)
    assert np.max(np.abs(theta)) < 1e-6 and not env.events


# --------------------------------------------------------------------------- pendulum


@pytest.mark.parametrize("a0", [0.2, 1.0])
def test_pendulum_small_oscillation_period_within_1_percent(a0):
    steps = int(2.2 * 2 * math.pi / math.sqrt(a0) / 0.05)
    kwargs = {"a0": a0, "c1": 0.0, "c2": 0.0}
    env, _ = run(PENDULUM, steps, "pymunk", {"y0": 0.05}, **kwargs)
    turns = [e.t for e in impacts(env, "reversal")]
    assert len(turns) >= 4
    period = 2 * np.mean(np.diff(turns))
    assert period == pytest.approx(2 * math.pi / math.sqrt(a0), rel=0.01)
    analytic, _ = run(PENDULUM, steps, "analytic", {"y0": 0.05}, **kwargs)
    turns_a = [e.t for e in impacts(analytic, "reversal")]
    assert period == pytest.approx(2 * np.mean(np.diff(turns_a)), rel=0.01)


def seed_input(t):
    return 0.12 * math.sin(0.2 * t) * math.cos(0.1 * t)


@pytest.mark.parametrize("case", ["free", "seed-input"])
def test_pendulum_reversals_within_2_samples_before_any_stick(case):
    policy = seed_input if case == "seed-input" else (lambda t: 0.0)
    envs, outputs = [], []
    for backend in ("analytic", "pymunk"):
        env = gym.make(PENDULUM, backend=backend).unwrapped
        env.reset(seed=0, options={"y0": 0.5})
        y = [env.y]
        for k in range(1200):
            env.step(np.array([policy(k * env.dt) / env.u_max]))
            y.append(env.y)
        envs.append(env)
        outputs.append(np.array(y))

    def until_stick(env):
        out = []
        for e in env.events:
            if e.kind != "reversal":
                break
            out.append(e.t)
        return np.array(out)

    ana, pym = (until_stick(env) for env in envs)
    assert len(ana) >= 2 and len(pym) == len(ana)
    assert np.max(np.abs(pym - ana)) <= 2 * envs[0].dt
    assert np.max(np.abs(outputs[1] - outputs[0])) < 0.02  # [rad], over the 60 s


def test_pendulum_sticks_like_the_analytic_plant():
    ana, _ = run(PENDULUM, 600, "analytic", {"y0": 0.5})
    pym, _ = run(PENDULUM, 600, "pymunk", {"y0": 0.5})
    kinds = [e.kind for e in pym.events]
    assert kinds == [e.kind for e in ana.events] == ["reversal", "reversal", "stick"]
    assert pym.mode == 0 and abs(pym.y_dot) < 1e-9
    assert pym.y == pytest.approx(ana.y, abs=1e-4)
    assert pym.friction == pytest.approx(ana.friction, rel=1e-3)  # static friction
    pym.step(np.array([1.0]))  # 0.5 rad/s^2 > c1 + a0 sin y: breaks away at the step start
    assert pym.events[-1].kind == "breakaway" and pym.events[-1].t == pytest.approx(30.0)
    assert pym.y_dot > 0 and pym.friction == pytest.approx(-pym.params.c1, rel=1e-3)


# --------------------------------------------------------------------------- estimators


CASES = {  # model-mismatch data: the benchmark's records, from pymunk (noise off)
    "bouncing-ball": (BALL, "g", 9.81, 0.02, 9.0, {"y0": 10.0}, None, 0.9, 0.01),
    "friction-pendulum": (PENDULUM, "a0", 0.2, 0.02, 60.0, {"y0": 0.5}, seed_input, 5.5, 0.02),
    "rocking-block": (BLOCK, "p2", 4.0, 0.005, 3.0, {"theta0": 0.15}, None, 0.8, 0.01),
}


@pytest.mark.parametrize("model", list(CASES))
def test_estimators_recover_the_parameters_from_pymunk_data(model):
    env_id, name, truth, dt, duration, options, policy, dwell, tol = CASES[model]
    rec = rollout(
        env_id, duration, seed=0, options=options, input_fn=policy, dt=dt, backend="pymunk"
    )
    stage1 = make_estimator(model, dt, dwell=dwell).run(rec.t, rec.y_true, rec.u)
    assert stage1.final.params[name] == pytest.approx(truth, rel=tol)
    stage2 = identify(model, rec.t, rec.y_true, rec.u, dwell=dwell)
    assert stage2.params[name] == pytest.approx(truth, rel=tol)
    assert len(stage2.switch_times) >= len(rec.switch_times) > 0


# --------------------------------------------------------------------------- in the loop


@pytest.mark.parametrize("env_id", [BALL, BLOCK, PENDULUM])
def test_estimator_wrapper_runs_on_the_pymunk_backend(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from impulsive_gym.envs import EstimatorWrapper

    env = EstimatorWrapper(gym.make(env_id, backend="pymunk", noise_std=0.01))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*(Box observation space|different from)")
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)


@pytest.mark.parametrize(("env_id", "tol"), [(BALL, 0.01), (PENDULUM, 1e-3)])
def test_run_episode_scores_pymunk_runs_like_analytic_ones(env_id, tol):
    from impulsive_gym.agents.evaluation import run_episode

    res = run_episode(env_id, "sine", seed=0, noise_std=1e-4, backend="pymunk")
    assert res.n_true > 0 and res.recall > 0.5
    assert res.error_refined < tol
