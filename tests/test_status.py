"""Honest results: ``Identification.status`` / ``reason`` and the ``estimate`` exit status."""

import dataclasses
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from impulsive_gym.envs.rollout import rollout
from impulsive_gym.estimators import identify
from impulsive_gym.estimators.identify import _judge, _refine_note, run_stage1, unphysical
from impulsive_gym.estimators.segments import segment_model
from impulsive_gym.scripts.main import cli

PLANTS = ["thermostat", "bouncing-ball", "rocking-block", "friction-pendulum"]
USES_INPUT = {"rocking-block", "friction-pendulum"}
DT = {"thermostat": 0.02, "bouncing-ball": 0.02, "rocking-block": 0.005, "friction-pendulum": 0.02}


def ball_record(duration=6.0, dt=0.01, noise=0.0, seed=0, force=None):
    rec = rollout(
        "impulsive/BouncingBall-v0",
        duration,
        seed=seed,
        options={"y0": 10.0},
        dt=dt,
        input_fn=force,
    )
    rng = np.random.default_rng(seed)
    return rec.t, rec.y_true + noise * rng.standard_normal(len(rec.t)), rec.u


@pytest.mark.parametrize("model", PLANTS)
def test_white_noise_is_not_identifiable(model):
    """Reproduction: pure noise gave ball g = -0.46, block p2 = 14.4, pendulum a0 = 6.9."""
    rng = np.random.default_rng(1)
    n = 3000
    t = np.arange(n) * DT[model]
    u = 0.1 * rng.standard_normal(n) if model in USES_INPUT else None
    r = identify(model, t, rng.standard_normal(n), u)
    assert r.status == "not_identifiable"
    assert "no signal above the noise" in r.reason


def test_a_noise_free_record_is_ok_and_exact():
    t, y, _ = ball_record()
    r = identify("bouncing-ball", t, y)
    assert (r.status, r.reason) == ("ok", "")
    assert r.params["g"] == pytest.approx(9.81, rel=1e-6)
    assert 0 < r.rel_stderr["g"] < 1e-6


def test_the_ball_uses_its_force_or_refuses_naming_with_input():
    """Reproduction: ``identify("bouncing-ball", t, y, u)`` ignored ``u``."""
    t, y, u = ball_record(force=lambda t: 3.0 * math.sin(2.0 * t))
    assert np.any(u != 0)
    r = identify("bouncing-ball", t, y, u)
    assert set(r.params) == {"g", "m"}
    assert r.params["g"] == pytest.approx(9.81, rel=1e-4)
    with pytest.raises(ValueError, match="with_input"):
        identify("bouncing-ball", t, y, u, with_input=False)
    # a zero force column is no force: the model without input
    assert set(identify("bouncing-ball", t, y, np.zeros_like(u)).params) == {"g"}


def test_crowded_switches_break_the_dwell_bound():
    """Reproduction: the ball's default episode (38 impacts in 5 s, then at rest) gave
    g = -0.044 with exit 0; its flights are shorter than the preset's dwell bound."""
    rec = rollout("impulsive/BouncingBall-v0", 5.0, seed=0)
    r = identify("bouncing-ball", rec.t, rec.y_true)
    assert r.status == "not_identifiable"
    assert "the dwell bound" in r.reason


def _good():
    t, y, _ = ball_record(noise=0.02)
    r = identify("bouncing-ball", t, y)
    assert r.status == "ok", r.reason
    return t, y, r


def test_a_fit_that_fails_does_not_move_or_diverges_is_not_used():
    _, y, good = _good()
    seg = segment_model("bouncing-ball")
    coefs = dict(good.params_stage1)
    sigma = good.noise_std_data

    def note(fit, held=lambda: None):
        return _refine_note(seg, fit, coefs, [], sigma, y, "failed: boom", held)

    assert note(good.fit) == ""
    assert note(None) == "stage 2 failed: boom in every round"
    still = dataclasses.replace(good.fit, theta=dict(coefs))
    assert "did not move" in note(still)
    lost = dataclasses.replace(good.fit, noise_std=0.5 * float(np.std(y)))
    assert "diverged" in note(lost)
    # a large residual that beats stage 1's values held is the model's, not a divergence
    loose = dataclasses.replace(good.fit, noise_std=5 * sigma)
    assert note(loose, held=lambda: 2 * loose.rss) == ""
    assert "no lower than with stage 1" in note(loose, held=lambda: 0.5 * loose.rss)


def _rejudge(first, r, **changes):
    r = dataclasses.replace(r, **changes)
    _judge(r, first, 2)
    return r


def test_a_refine_note_or_an_unphysical_fit_falls_back_to_stage_one():
    t, y, good = _good()
    first = run_stage1("bouncing-ball", t, y)
    one = good.params_stage1
    noted = _rejudge(first, good, fit=None, refine_note="stage 2 failed: boom in every round")
    assert noted.status == "refine_failed" and noted.reason.startswith("stage 2 failed")
    assert noted.params == one and math.isnan(noted.stderr["g"])
    failed = _rejudge(first, good, fit=None)
    assert failed.status == "refine_failed" and "failed" in failed.reason
    bad = _rejudge(first, good, params={"g": -0.5})
    assert bad.status == "refine_failed" and "g = -0.5" in bad.reason
    assert bad.params == one


def test_unphysical_names_the_first_bad_value():
    assert unphysical({"g": 9.8, "m": 1.0}) == ""
    assert unphysical({"g": 9.8, "m": -2.0}) == "m = -2"
    assert unphysical({"a": math.nan}) == "a = nan"
    assert unphysical({"a": 0.0}) == "a = 0"


def test_estimate_exits_3_with_a_warning_when_nothing_is_identifiable(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "noise.csv"
    n = 2000
    np.savetxt(path, np.c_[np.arange(n) * 0.02, rng.standard_normal(n)], delimiter=",",
               header="t,y", comments="")  # fmt: skip
    result = CliRunner().invoke(cli, ["estimate", "thermostat", str(path)])
    assert result.exit_code == 3, result.output
    out = json.loads(result.stdout)
    assert out["status"] == "not_identifiable" and out["identifiable"] is False
    assert "no signal" in out["reason"]
    assert result.stderr.startswith("warning: not_identifiable: ")
    assert result.stderr.count("\n") == 1
