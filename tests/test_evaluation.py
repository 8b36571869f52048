"""Episodes with the estimator in the loop, their metrics, and the evaluate/bench commands."""

import csv
import math

import gymnasium as gym
import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.image import imread

from impulsive_gym.agents.evaluation import (
    SCENARIOS,
    check_episode,
    load_agent,
    match_switches,
    relative_error,
    run_episode,
    summarize,
)
from impulsive_gym.envs import EstimatorWrapper
from impulsive_gym.scripts.main import cli
from impulsive_gym.scripts.report import best_policies, episode_seed


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_metric_helpers():
    assert relative_error({"g": 9.0, "m": 1.1}, {"g": 10.0, "m": 1.0}) == pytest.approx(0.1)
    assert math.isnan(relative_error({"g": 9.0, "m": math.inf}, {"g": 10.0, "m": 1.0}))
    hits, false, errs = match_switches(np.array([1.0, 2.0, 3.0]), np.array([1.01, 2.5, 2.98]), 0.1)
    assert (hits, false) == (2, 1) and errs == pytest.approx([0.01, 0.02])
    assert episode_seed(7, 0) == 7 and episode_seed(7, 1) != episode_seed(7, 2)


def test_noise_free_thermostat_episode_is_exact_after_refinement():
    r = run_episode("impulsive/Thermostat-v0", "zero", seed=0, noise_std=0.0)
    assert r.error_refined < 1e-6
    assert r.error_stage1 < 1e-2
    assert r.error_naive > 0.2  # ignoring the switches is far off
    assert r.recall == 1.0 and r.false_alarms == 0 and r.timing_median < 0.5
    assert 0 < r.time_to_2pct < 2.0 and r.frac_identifiable > 0.5
    assert r.row() == run_episode("impulsive/Thermostat-v0", "zero", seed=0, noise_std=0.0).row()


@pytest.mark.parametrize("env_id", ["impulsive/RockingBlock-v0", "impulsive/FrictionPendulum-v0"])
def test_a_plant_at_rest_without_input_is_never_identifiable(env_id):
    for noise in SCENARIOS[env_id].noise_levels:
        r = run_episode(
            env_id, "zero", seed=1, noise_std=noise, duration=20 * SCENARIOS[env_id].dwell
        )
        assert r.frac_identifiable == 0.0 and r.input_energy == 0.0
        assert math.isnan(r.error_refined) and math.isnan(r.time_to_2pct)


def test_excited_pendulum_becomes_identifiable():
    r = run_episode("impulsive/FrictionPendulum-v0", "sine", seed=0, noise_std=0.0, input_rms=0.06)
    assert r.frac_identifiable > 0.5 and r.error_refined < 1e-3
    assert r.input_rms == pytest.approx(0.06, rel=0.02)
    assert r.input_energy == pytest.approx(0.06**2 * 60.0, rel=0.05)


@pytest.mark.parametrize("policy", ["sine", "chirp", "prbs", "random"])
def test_episode_input_rms_is_the_requested_one(policy):
    r = run_episode("impulsive/BouncingBall-v0", policy, seed=2, input_rms=3.0, refine=False)
    assert r.input_rms == pytest.approx(3.0, rel=0.02)


def test_summary_and_best_policy():
    rs = [
        run_episode("impulsive/Thermostat-v0", p, seed=s, noise_std=0.15, duration=6.0)
        for p in ("zero", "prbs")
        for s in (0, 1)
    ]
    summary = summarize(rs)
    assert [(r["policy"], r["episodes"]) for r in summary] == [("zero", 2), ("prbs", 2)]
    best = min(summary, key=lambda r: r["error_refined"])["policy"]
    assert best_policies(summary) == {"impulsive/Thermostat-v0": best}


def test_bad_episode_arguments():
    with pytest.raises(ValueError, match="CartPole"):
        run_episode("CartPole-v1")
    with pytest.raises(ValueError, match=r"duration.*-1"):
        check_episode("impulsive/Thermostat-v0", duration=-1.0)
    with pytest.raises(ValueError, match="input_rms"):
        check_episode("impulsive/RockingBlock-v0", "sine", input_rms=10.0)
    with pytest.raises(ValueError, match="not found"):
        load_agent("/nonexistent/agent.zip")


def test_sb3_agent_drops_in(tmp_path):
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = EstimatorWrapper(gym.make("impulsive/FrictionPendulum-v0", dt=0.1))
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=0).save(tmp_path / "ppo")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="archive"):
        load_agent(bad)
    r = run_episode(
        "impulsive/FrictionPendulum-v0", f"agent:{tmp_path / 'ppo.zip'}", duration=5.0, refine=False
    )
    assert r.policy.startswith("agent:") and len(r.t) == 50


def read(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_evaluate_writes_csv_json_and_plots(tmp_path):
    args = (
        "evaluate",
        "--env",
        "impulsive/FrictionPendulum-v0",
        "--policy",
        "zero",
        "--policy",
        "prbs",
        "--seeds",
        "0-1",
        "--duration",
        30,
        "--no-refine",
        "--workers",
        2,
    )
    result = invoke(*args, "--out", tmp_path / "a")
    assert result.exit_code == 0, result.output
    assert "prbs" in result.output and "stage 1" in result.output
    rows = read(tmp_path / "a" / "episodes.csv")
    assert [(r["policy"], r["seed"]) for r in rows] == [
        ("zero", "0"),
        ("zero", "1"),
        ("prbs", "0"),
        ("prbs", "1"),
    ]
    for png in (
        "policies.png",
        "estimates_friction_pendulum.png",
        "switches_friction_pendulum.png",
    ):
        assert imread(tmp_path / "a" / png).ndim == 3
    assert (tmp_path / "a" / "summary.json").read_text().startswith("{")
    invoke(*args, "--workers", 1, "--out", tmp_path / "b")
    for name in ("episodes.csv", "summary.csv", "summary.md"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_bench_runs_a_small_grid(tmp_path):
    result = invoke(
        "bench", "--plants", "thermostat", "--seeds", "0", "--no-refine", "--out", tmp_path
    )
    assert result.exit_code == 0, result.output
    assert result.output.count("thermostat") >= 10 and " *" in result.output
    assert len(read(tmp_path / "episodes.csv")) == 10  # 5 policies x 2 noise levels
    assert (tmp_path / "summary.md").read_text().startswith("| plant")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("bench", "--plants", "pogo"), "plants must be among"),
        (("bench", "--seeds", "4-1"), "expected seeds"),
        (("evaluate", "--env", "impulsive/Thermostat-v0", "--policy", "wobble"), "'wobble'"),
        (
            ("evaluate", "--env", "impulsive/Thermostat-v0", "--policy", "agent:/no/such.zip"),
            "not found",
        ),
        (("evaluate", "--env", "impulsive/RockingBlock-v0", "--input-rms", 9), "input_rms"),
        (("evaluate", "--env", "impulsive/Thermostat-v0", "--input-rms", 1), "input_rms"),
    ],
)
def test_bad_command_line_input_names_the_value(tmp_path, args, message):
    result = CliRunner().invoke(cli, [str(a) for a in (*args, "--out", tmp_path)])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not (tmp_path / "episodes.csv").exists()


def test_a_refit_round_that_makes_the_fit_worse_is_undone():
    # Measured: on this record an extra event in a stick phase made the next rounds of
    # stage 2 diverge (a0 = -38.8 for 0.2); the guard keeps the earlier round (0.1992).
    r = run_episode(
        "impulsive/FrictionPendulum-v0", "prbs", seed=0, noise_std=0.01, dt=0.05, input_rms=0.06
    )
    assert r.error_refined < 0.01
