"""The ``impulsive-gym estimate`` command: on ``simulate``'s output, and on malformed CSVs."""

import csv
import json
import math

import pytest
from click.testing import CliRunner

from impulsive_gym.scripts.main import cli

KEYS = {
    "model",
    "stage",
    "status",
    "reason",
    "cut_at",
    "params",
    "params_stage1",
    "switch_times",
    "noise_std",
    "n_samples",
    "dt",
    "identifiable",
    "rel_stderr",
    "n_missing",
}


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def simulate(directory, env_id, *args, name="run"):
    out = directory / f"{name}.csv"
    result = invoke("simulate", env_id, *args, "--out", out)
    assert result.exit_code == 0, result.output
    return out, json.loads(out.with_suffix(".json").read_text())


def read_rows(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def write_rows(path, header, rows):
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def estimate_json(*args):
    result = invoke("estimate", *args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def assert_usage_error(result, *fragments):
    """Exit 2, click's usage lines, then exactly one ``Error:`` line naming the problem."""
    assert result.exit_code == 2, result.output
    assert result.stdout == ""  # nothing (no partial JSON) on stdout
    head, sep, tail = result.output.rpartition("\n\nError: ")
    assert sep, result.output
    assert head.startswith("Usage: ") and head.splitlines()[-1].startswith("Try "), head
    assert tail.endswith("\n") and "\n" not in tail[:-1], tail
    for fragment in fragments:
        assert fragment in tail, (fragment, tail)


@pytest.fixture(scope="module")
def thermostat(tmp_path_factory):
    """A zero-noise thermostat record (shared: tests write modified copies to tmp_path)."""
    path, sidecar = simulate(
        tmp_path_factory.mktemp("thermostat"), "impulsive/Thermostat-v0", "--steps", 1000
    )
    assert sidecar["steps"] == 1000 and sidecar["noise_std"] == 0.0
    return path, sidecar


# --------------------------------------------------------------------- simulate -> estimate

# Measured zero-noise relative errors at the envs' default dt (seed 0): thermostat -0.41 %,
# bouncing-ball -0.89 %, rocking-block -0.0015 %, friction-pendulum -0.41 %. The ball's bias
# is the sampling of the impacts' kinks (it falls as dt^2: -0.27 % at dt = 0.005, -0.067 % at
# 0.0025), not a dwell violation: 250 steps hold 4 impacts, flights 0.77, 0.62, 0.49 s, all
# above the preset's dwell bound 0.4 s; at 400 steps the ball has bounced 11 times, the last
# flights are 0.10-0.2 s, and the error is -3.3 %.
PLANTS = [
    # The thermostat's episode ends at 1000 samples (20 s): --steps 1500 writes 1000 rows.
    ("thermostat", "impulsive/Thermostat-v0", ["--steps", 1500], "a"),
    ("bouncing-ball", "impulsive/BouncingBall-v0", ["--steps", 250], "g"),
    ("rocking-block", "impulsive/RockingBlock-v0", ["--steps", 300], "p2"),
    (
        "friction-pendulum",
        "impulsive/FrictionPendulum-v0",
        ["--policy", "sine", "--steps", 1200],
        "a0",
    ),
]


@pytest.mark.parametrize(("model", "env_id", "args", "key"), PLANTS, ids=[p[0] for p in PLANTS])
def test_estimate_recovers_the_simulated_parameter(tmp_path, model, env_id, args, key):
    path, sidecar = simulate(tmp_path, env_id, *args)
    assert sidecar["noise_std"] == 0.0
    params = sidecar["params"]
    extra = []
    if model == "rocking-block":
        extra = ["--known", f"alpha={params['alpha']!r}"]
        truth = params["p"] ** 2
    else:
        truth = params[key]
    out = estimate_json(model, path, *extra)
    _, rows = read_rows(path)
    assert set(out) == KEYS
    assert out["model"] == model
    assert (out["status"], out["reason"]) == ("ok", "")
    assert set(out["params"]) == {key}  # the ball's zero input column u: no mass estimate
    assert set(out["rel_stderr"]) == {key}
    assert out["n_samples"] == len(rows) == sidecar["steps"]
    assert out["dt"] == pytest.approx(sidecar["dt"], rel=1e-9)
    assert out["identifiable"] is True
    assert 0 < out["rel_stderr"][key] < 0.02
    assert out["n_missing"] == 0
    assert abs(out["params"][key] / truth - 1) < 0.01, (out["params"][key], truth)


# ----------------------------------------------------------------------- malformed input


def _drop(header, rows, column):
    j = header.index(column)
    return [h for h in header if h != column], [r[:j] + r[j + 1 :] for r in rows]


def _set_cell(rows, i, j, value):
    rows = [list(r) for r in rows]
    rows[i][j] = value
    return rows


def _with_t(rows, ts):
    return [[repr(t), *r[1:]] for t, r in zip(ts, rows, strict=True)]


def _case_missing_t(header, rows):
    assert header[0] == "t"
    return [["time", *header[1:]], rows], [], ["no column 't'"]


def _case_missing_y(header, rows):
    return list(_drop(header, rows, "y")), [], ["no column 'y'"]


def _case_non_numeric_y(header, rows):
    # data row 41 is line 43 of the file (the header is line 1)
    return [header, _set_cell(rows, 41, 1, "1.2.3")], [], ["line 43", "'1.2.3'", "'y'"]


def _case_non_numeric_t(header, rows):
    return [header, _set_cell(rows, 7, 0, "abc")], [], ["line 9", "'abc'", "'t'"]


def _case_non_finite_t(header, rows):
    return [header, _set_cell(rows, 7, 0, "nan")], [], ["line 9", "finite"]


def _case_step_doubled(header, rows):
    ts = [float(r[0]) for r in rows]
    assert len(ts) > 501
    ts = ts[:500] + [t + 0.02 for t in ts[500:]]  # step 500 is 0.04 s, the others 0.02 s
    return [header, _with_t(rows, ts)], [], ["uniformly", "step 500 "]


def _case_decreasing_t(header, rows):
    ts = [-float(r[0]) for r in rows]
    return [header, _with_t(rows, ts)], [], ["increasing", "-0.02"]


def _case_constant_t(header, rows):
    return [header, _with_t(rows, [1.0] * len(rows))], [], ["increasing"]


def _case_too_short(header, rows):
    return [header, rows[:10]], [], ["too short for one filter window", "10 samples"]


def _case_header_only(header, rows):
    return [header, []], [], ["at least 2 samples", "0"]


def _case_bad_known_no_equals(header, rows):
    return [header, rows], ["--known", "a"], ["NAME=VALUE", "'a'"]


def _case_bad_known_not_a_number(header, rows):
    return [header, rows], ["--known", "a=fast"], ["NAME=VALUE", "'a=fast'"]


def _case_known_not_an_unknown(header, rows):
    return [header, rows], ["--known", "b=6.5"], ["'b'", "['a']"]


def _case_dwell_too_short(header, rows):
    return [header, rows], ["--dwell", 0.01], ["too coarse", "0.01"]


MALFORMED = {
    "missing-t": _case_missing_t,
    "missing-y": _case_missing_y,
    "non-numeric-y": _case_non_numeric_y,
    "non-numeric-t": _case_non_numeric_t,
    "non-finite-t": _case_non_finite_t,
    "step-doubled": _case_step_doubled,
    "decreasing-t": _case_decreasing_t,
    "constant-t": _case_constant_t,
    "too-short": _case_too_short,
    "header-only": _case_header_only,
    "known-no-equals": _case_bad_known_no_equals,
    "known-not-a-number": _case_bad_known_not_a_number,
    "known-not-an-unknown": _case_known_not_an_unknown,
    "dwell-too-short": _case_dwell_too_short,
}


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_thermostat_input_is_a_one_line_usage_error(tmp_path, thermostat, case):
    header, rows = read_rows(thermostat[0])
    (new_header, new_rows), options, fragments = MALFORMED[case](header, rows)
    path = write_rows(tmp_path / "in.csv", new_header, new_rows)
    assert_usage_error(invoke("estimate", "thermostat", path, *options), *fragments)


def test_the_unmodified_thermostat_input_is_accepted(thermostat):
    # the malformed cases above differ from a valid input only by what they name
    assert estimate_json("thermostat", thermostat[0])["identifiable"] is True


def test_empty_file_is_a_usage_error(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    assert_usage_error(invoke("estimate", "thermostat", path), "empty", "empty.csv")


def test_nonexistent_file_is_a_usage_error(tmp_path):
    path = tmp_path / "absent.csv"
    assert_usage_error(invoke("estimate", "thermostat", path), "cannot read", "absent.csv")


@pytest.mark.parametrize("model", ["rocking-block", "friction-pendulum"])
def test_models_with_an_input_need_the_u_column(tmp_path, thermostat, model):
    header, rows = _drop(*read_rows(thermostat[0]), "u")
    path = write_rows(tmp_path / "no_u.csv", header, rows)
    assert_usage_error(invoke("estimate", model, path), "input column u", repr(model))


# ------------------------------------------------------------------ tolerated input


def test_nan_samples_are_skipped_and_counted(tmp_path, thermostat):
    header, rows = read_rows(thermostat[0])
    for i, cell in ((200, ""), (450, "nan"), (700, "NaN")):
        rows = _set_cell(rows, i, 1, cell)
    path = write_rows(tmp_path / "gaps.csv", header, rows)
    out = estimate_json("thermostat", path)
    assert out["n_missing"] == 3
    assert out["n_samples"] == len(rows)
    truth = thermostat[1]["params"]["a"]
    assert abs(out["params"]["a"] / truth - 1) < 0.02, out["params"]


def test_extra_columns_and_column_order_do_not_matter(tmp_path, thermostat):
    header, rows = read_rows(thermostat[0])
    order = [header.index(c) for c in ("y", "u", "t")]
    new_rows = [[f"sample {i}, unchecked", *(r[j] for j in order)] for i, r in enumerate(rows)]
    path = write_rows(tmp_path / "shuffled.csv", ["comment", "y", "u", "t"], new_rows)
    assert "comment" in path.read_text().splitlines()[0]
    shuffled = invoke("estimate", "thermostat", path)
    original = invoke("estimate", "thermostat", thermostat[0])
    assert shuffled.exit_code == original.exit_code == 0, shuffled.output
    assert shuffled.stdout == original.stdout


def test_a_record_not_starting_at_zero_is_rebased(tmp_path, thermostat):
    header, rows = read_rows(thermostat[0])
    assert float(rows[0][0]) == 0.0
    path = write_rows(
        tmp_path / "late.csv", header, _with_t(rows, [float(r[0]) + 5.0 for r in rows])
    )
    shifted = estimate_json("thermostat", path)
    original = estimate_json("thermostat", thermostat[0])
    assert shifted["n_samples"] == original["n_samples"]
    assert shifted["dt"] == pytest.approx(original["dt"], rel=1e-9)
    assert shifted["identifiable"] is True
    assert math.isclose(shifted["params"]["a"], original["params"]["a"], rel_tol=1e-9)


def test_same_input_same_json_bytes(tmp_path):
    path, sidecar = simulate(tmp_path, "impulsive/RockingBlock-v0", "--steps", 300)
    args = ["estimate", "rocking-block", path, "--known", f"alpha={sidecar['params']['alpha']!r}"]
    first, second = invoke(*args), invoke(*args)
    assert first.exit_code == second.exit_code == 0, first.output
    assert first.stdout_bytes == second.stdout_bytes
    assert json.loads(first.stdout)["model"] == "rocking-block"


def test_byte_order_mark_and_trailing_blank_lines_are_accepted(tmp_path, thermostat):
    text = thermostat[0].read_text()
    path = tmp_path / "bom.csv"
    path.write_text("\ufeff" + text + "\n\n", encoding="utf-8")
    assert estimate_json("thermostat", path) == estimate_json("thermostat", thermostat[0])


def test_absolute_timestamps_are_accepted(tmp_path, thermostat):
    header, rows = read_rows(thermostat[0])
    epoch = 1.7e9
    path = write_rows(
        tmp_path / "epoch.csv", header, _with_t(rows, [epoch + 0.02 * i for i in range(len(rows))])
    )
    out = estimate_json("thermostat", path)
    assert math.isclose(
        out["params"]["a"], estimate_json("thermostat", thermostat[0])["params"]["a"], rel_tol=1e-6
    )


def test_all_nan_output_is_a_usage_error(tmp_path, thermostat):
    header, rows = read_rows(thermostat[0])
    for i in range(len(rows)):
        rows = _set_cell(rows, i, 1, "nan")
    path = write_rows(tmp_path / "nan.csv", header, rows)
    assert_usage_error(invoke("estimate", "thermostat", path), "no finite sample", "'y'")


def test_ball_with_a_force_reports_m_under_one_name(tmp_path):
    out, _ = simulate(tmp_path, "impulsive/BouncingBall-v0", "--steps", "150", "--policy", "sine")
    result = estimate_json("bouncing-ball", out)
    assert set(result["params"]) == set(result["rel_stderr"]) == {"g", "m"}
    fixed = estimate_json("bouncing-ball", out, "--known", "m=1.0")
    assert set(fixed["params"]) == {"g"}


def test_stage_two_reports_both_stages_the_instants_and_the_noise(tmp_path):
    path, sidecar = simulate(
        tmp_path, "impulsive/BouncingBall-v0", "--steps", 250, "--noise-std", 0.02
    )
    out = estimate_json("bouncing-ball", path)
    assert out["stage"] == 2
    true = [t for t in sidecar["switch_times"] if t < 2.5]
    assert len(out["switch_times"]) == len(true)
    assert max(abs(a - b) for a, b in zip(out["switch_times"], true, strict=True)) < 0.01
    assert out["noise_std"] == pytest.approx(0.02, rel=0.2)
    # within 4 of its own standard errors (one noise draw; the error is not a constant)
    assert abs(out["params"]["g"] / 9.81 - 1) < 4 * out["rel_stderr"]["g"] < 0.05
    assert set(out["params_stage1"]) == {"g"}
    one = estimate_json("bouncing-ball", path, "--stage", 1)
    assert one["stage"] == 1
    assert one["params"] == one["params_stage1"] == out["params_stage1"]


def test_bad_stage_is_refused(tmp_path):
    path, _ = simulate(tmp_path, "impulsive/BouncingBall-v0", "--steps", 100)
    result = invoke("estimate", "bouncing-ball", path, "--stage", 3)
    assert result.exit_code == 2
    assert "--stage" in result.output


# --------------------------------------------------------------------- warm-up


def test_the_warm_up_runs_stage_2_on_the_record_and_respects_its_switches(
    thermostat, tmp_path, monkeypatch
):
    """``estimate``'s background compilation: stage 2 runs; nothing spawns when told not to."""
    from impulsive_gym.scripts import warmup

    path, _ = thermostat
    kw = {"with_input": False, "alpha": 0.25, "g": 9.81}
    warmup.compile_stage2("thermostat", path, 1.0, kw)  # detection and stage 2, no error
    assert not warmup.cold()  # the detector is in numba's cache now
    monkeypatch.setattr(warmup, "cold", lambda: True)  # as on a fresh install
    monkeypatch.setenv("IMPULSIVE_GYM_NO_WARMUP", "1")
    assert warmup.spawn("thermostat", path, 1.0, kw) is None
    monkeypatch.delenv("IMPULSIVE_GYM_NO_WARMUP")
    monkeypatch.setattr(warmup, "lock_path", lambda: tmp_path / "warmup.lock")
    (tmp_path / "warmup.lock").touch()  # another warm-up is running
    assert warmup.spawn("thermostat", path, 1.0, kw) is None
    # a bad record makes the warm-up give up quietly (and free its lock)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,y\n0,1\n")
    warmup.main(["thermostat", str(bad), "1.0", json.dumps(kw)])
    assert not (tmp_path / "warmup.lock").exists()


def test_a_warm_up_locks_its_own_numba_cache_only(monkeypatch, tmp_path):
    """Two caches (the user's, a benchmark's temporary one) each get their warm-up."""
    from numba.core import config

    from impulsive_gym.scripts import warmup

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "one"))
    one = warmup.lock_path()
    assert warmup.lock_path() == one
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "two"))
    assert warmup.lock_path() != one
    assert warmup.lock_path().parent == one.parent


def test_estimate_says_where_it_cut_a_record_whose_switches_crowd(tmp_path):
    # the rocking-block family's record 150 of seed 1 (tests/test_families.py), on a time
    # axis that starts at 100 s
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_families as bf

    sc = bf.draw("rocking-block", bf.family_rng("rocking-block", 1, 150))
    rows = [[100.0 + a, b, c] for a, b, c in zip(sc.t, sc.y, sc.u, strict=True)]
    path = write_rows(tmp_path / "block.csv", ["t", "y", "u"], rows)
    alpha = f"alpha={sc.identify_kwargs['alpha']!r}"
    result = invoke("estimate", "rocking-block", path, "--dwell", sc.dwell, "--known", alpha)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["status"] == "ok"
    assert out["params"]["p2"] == pytest.approx(sc.truth["p2"], rel=0.01)
    assert 100.0 + sc.t[len(sc.t) // 2] < out["cut_at"] < 100.0 + sc.t[-1]
    assert f"crowd after t = {out['cut_at']:.6g} s" in result.stderr
