"""The ``impulsive-gym`` command line: list and simulate."""

import csv
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from impulsive_gym.envs import ENV_IDS
from impulsive_gym.envs.bouncing_ball import BouncingBallParams
from impulsive_gym.scripts.main import cli


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_list_shows_every_id_with_its_backends():
    result = invoke("list")
    assert result.exit_code == 0
    lines = result.output.splitlines()
    for env_id in ENV_IDS:
        row = next(line for line in lines if line.startswith(env_id + " "))
        backends = "analytic" if "Thermostat" in env_id else "analytic,pymunk"
        assert row.split()[1] == backends
    # the columns line up: every row's step count starts where the header's does
    start = lines[0].index("steps")
    assert all(line[start : start + 5].strip().isdigit() for line in lines[1:])


def read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_ball_impact_instants_equal_the_exact_ones(tmp_path):
    out = tmp_path / "ball.csv"
    result = invoke(
        "simulate",
        "impulsive/BouncingBall-v0",
        "--steps",
        600,
        "--seed",
        3,
        "--param",
        "e=0.75",
        "--out",
        out,
    )
    assert result.exit_code == 0, result.output
    header, data = read_csv(out)
    assert header == ["t", "y", "u", "y_true"]
    assert data.shape == (600, 4)
    np.testing.assert_array_equal(data[:, 1], data[:, 3])  # zero noise: y == y_true
    np.testing.assert_allclose(data[:, 0], 0.01 * np.arange(600), rtol=0, atol=1e-12)
    sidecar = json.loads(out.with_suffix(".json").read_text())
    p = BouncingBallParams(**sidecar["params"])
    assert p.e == 0.75
    # Exact impact sequence of a ball dropped from rest at h0 = y_true(0).
    h0 = data[0, 3]
    v = math.sqrt(2 * p.g * h0)
    t = math.sqrt(2 * h0 / p.g)
    exact = [t]
    while p.e * v >= p.rest_speed:
        v *= p.e
        t += 2 * v / p.g
        exact.append(t)
    assert len(sidecar["switch_times"]) == len(exact) > 20
    assert np.max(np.abs(np.array(sidecar["switch_times"]) - exact)) < 1e-9


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("policy", ["zero", "sine"])
def test_simulate_every_env_and_policy(tmp_path, env_id, policy):
    out = tmp_path / "run.csv"
    result = invoke(
        "simulate", env_id, "--steps", 50, "--noise-std", 0.01, "--policy", policy, "--out", out
    )
    assert result.exit_code == 0, result.output
    _, data = read_csv(out)
    assert data.shape == (50, 4) and np.all(np.isfinite(data))
    assert np.any(data[:, 1] != data[:, 3])  # noise was added
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert sidecar["env_id"] == env_id and sidecar["policy"] == policy


@pytest.mark.parametrize(
    "env_id",
    ["impulsive/BouncingBall-v0", "impulsive/RockingBlock-v0", "impulsive/FrictionPendulum-v0"],
)
def test_simulate_pymunk_backend_writes_its_events(tmp_path, env_id):
    out = tmp_path / "run.csv"
    args = ["simulate", env_id, "--backend", "pymunk", "--substeps", 7, "--steps", 300]
    result = invoke(*args, "--policy", "sine", "--out", out)
    assert result.exit_code == 0, result.output
    _, data = read_csv(out)
    assert data.shape[1] == 4 and 0 < len(data) <= 300  # the block may tip over
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert sidecar["backend"] == "pymunk" and sidecar["substeps"] == 7
    assert all(0.0 <= t <= data[-1, 0] + sidecar["dt"] for t in sidecar["switch_times"])
    assert sidecar["switch_times"] == sorted(sidecar["switch_times"])


def test_simulate_same_seed_same_bytes(tmp_path):
    for name in ("a", "b"):
        invoke(
            "simulate",
            "impulsive/FrictionPendulum-v0",
            "--steps",
            100,
            "--seed",
            5,
            "--noise-std",
            0.02,
            "--policy",
            "sine",
            "--out",
            tmp_path / f"{name}.csv",
        )
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["impulsive/Nope-v0"], "Nope"),
        (["impulsive/BouncingBall-v0", "--param", "e=1.5"], "1.5"),
        (["impulsive/BouncingBall-v0", "--param", "e"], "NAME=VALUE"),
        (["impulsive/BouncingBall-v0", "--param", "e=abc"], "abc"),
        (["impulsive/BouncingBall-v0", "--param", "mass=2"], "mass"),
        (["impulsive/BouncingBall-v0", "--steps", "0"], "0"),
        (["impulsive/BouncingBall-v0", "--noise-std", "-1"], "-1"),
        (["impulsive/Thermostat-v0", "--backend", "pymunk"], "no 'pymunk' backend"),
        (["impulsive/BouncingBall-v0", "--backend", "bullet"], "bullet"),
        (["impulsive/BouncingBall-v0", "--substeps", "5"], "pymunk only"),
        (["impulsive/BouncingBall-v0", "--backend", "pymunk", "--substeps", "0"], "0"),
    ],
)
def test_simulate_bad_input_names_the_value(tmp_path, args, message):
    out = tmp_path / "x.csv"
    result = CliRunner().invoke(cli, ["simulate", *args, "--out", str(out)])
    assert result.exit_code == 2
    assert message in result.output
    assert not out.exists()


def test_bench_speed_prints_every_rate_as_a_ratio(tmp_path, monkeypatch):
    from impulsive_gym.scripts import speed

    # the long stage-2 record and the fresh-cache compilation are the slow rows: smaller here
    monkeypatch.setattr(speed, "STAGE2_LONG", (12_000, 0.001))
    monkeypatch.setattr(speed, "estimate_cli_seconds", lambda: (12.5, 1.5))
    result = invoke(
        "bench", "--speed", "--seconds", "0.05", "--num-envs", "4", "--out", str(tmp_path)
    )
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if line.startswith("| ")][1:]
    names = [r.split("|")[1].strip() for r in rows]
    assert names[:3] == [
        "Pendulum-v1 (gymnasium.make)",
        "CartPoleVectorEnv x64",
        "CartPoleVectorEnv x256",
    ]
    for env_id in ENV_IDS:
        name = env_id.split("/")[1]
        for what in ("analytic", "analytic + estimator", "vector x4", "vector x4 + estimator"):
            assert f"{name} {what}" in names
        assert f"{name} batch estimator" in names
        for what in ("online estimator, 1 stream", "online estimator, per stream of 4",
                     "stage 2, 5,000 samples"):  # fmt: skip
            assert f"{name} {what}" in names
    for row in rows[3:]:
        ratio, unit = row.split("|")[4].strip(), row.split("|")[3].strip()
        if unit in ("steps/s", "env-steps/s", "samples/s"):
            assert ratio.endswith("x") and float(ratio[:-1]) > 0
        else:  # a cost: us a sample or seconds, no reference
            assert unit in ("us/sample", "s") and ratio == "-"
            assert float(row.split("|")[2].replace(",", "")) > 0
    assert "FrictionPendulum stage 2, 12,000 samples at 1000 Hz" in names
    assert names[-2:] == [
        "impulsive-gym estimate, first call (compiles)",
        "impulsive-gym estimate, second call (cache)",
    ]
    page = (tmp_path / "speed.md").read_text()
    assert page.startswith("# Speed") and "- commit: " in page and "| measurement |" in page


def test_bench_speed_refuses_a_bad_value():
    result = invoke("bench", "--speed", "--num-envs", "0")
    assert result.exit_code == 2
    assert "--num-envs" in result.output and "0" in result.output


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--speed", "--plants", "thermostat"], "--plants"),
        (["--speed", "--seeds", "0-1", "--no-refine"], "--seeds, --no-refine"),
        (["--seconds", "2"], "--seconds"),
        (["--num-envs", "8", "--plants", "thermostat"], "--num-envs"),
    ],
)
def test_bench_refuses_options_its_mode_ignores(tmp_path, args, named):
    result = invoke("bench", *args, "--out", str(tmp_path / "out"))
    assert result.exit_code == 2
    assert f"{named} has no effect" in result.output
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_paired_ratios_divide_by_the_reference_blocks_beside_each_block(monkeypatch):
    """bench --speed's interleaved ratios, on a fake clock: reference 1 unit a call, 2 the other."""
    from impulsive_gym.scripts import speed

    clock = [0.0]
    monkeypatch.setattr(speed.time, "perf_counter", lambda: clock[0])

    def cost(units):
        def step(_k):
            clock[0] += units

        return step

    reference, slower = speed.Meter(cost(1e-4)), speed.Meter(cost(2e-4), per_call=3.0)
    rate, ratio = speed.paired(reference, slower, 1.0)
    assert ratio == pytest.approx(1.5, rel=1e-9)  # 3 counted a call, half the calls a second
    assert rate == pytest.approx(3.0 / 2e-4, rel=1e-9)


def test_a_command_imports_only_what_it_runs():
    # estimate needs the estimators: not the agents' stack, nor scipy.signal (a second)
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from click.testing import CliRunner\n"
        "from impulsive_gym.scripts.main import cli\n"
        "r = CliRunner().invoke(cli, ['estimate', '--help'])\n"
        "assert r.exit_code == 0, r.output\n"
        "print(sorted(m for m in ('impulsive_gym.agents', 'scipy.signal', "
        "'impulsive_gym.scripts.train') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_command_is_listed_and_an_unknown_one_is_refused_by_name():
    result = CliRunner().invoke(cli, ["--help"])
    assert result.exit_code == 0
    for name in ("bench", "estimate", "evaluate", "list", "reproduce", "simulate", "train"):
        assert f"  {name} " in result.output
    result = CliRunner().invoke(cli, ["estimat"])
    assert result.exit_code == 2
    assert "No such command 'estimat'" in result.output
