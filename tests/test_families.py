"""The scenario families of benchmarks/bench_families.py: draws, windows and metrics."""

import dataclasses
import math
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_families as bf

from impulsive_gym.estimators import identify
from impulsive_gym.estimators.filters import FilterDesignError
from impulsive_gym.estimators.identify import SUPPORT_LADDER, _worst_rel
from impulsive_gym.estimators.presets import (
    DESIGN,
    MODELS,
    SWITCH_GATE,
    design,
    make_estimator,
    model_description,
)
from impulsive_gym.estimators.segments import segment_model
from impulsive_gym.estimators.switching import DEFAULT_THRESHOLD


@pytest.mark.parametrize("model", MODELS)
def test_draw_is_deterministic(model):
    one = bf.draw(model, bf.family_rng(model, 7, 0))
    two = bf.draw(model, bf.family_rng(model, 7, 0))
    assert pickle.dumps(one) == pickle.dumps(two)
    other = bf.draw(model, bf.family_rng(model, 7, 1))
    assert pickle.dumps(one) != pickle.dumps(other)


@pytest.mark.parametrize("model", MODELS)
def test_drawn_scenarios_have_switches_and_a_valid_dwell_bound(model):
    for index in range(4):
        sc = bf.draw(model, bf.family_rng(model, 7, index))
        assert len(sc.switch_times) >= 2
        gaps = np.diff(sc.switch_times)
        assert gaps.min() > 0
        assert sc.dwell <= gaps.min()
        assert sc.dwell == pytest.approx(bf.MARGIN * gaps.min())
        assert sc.t[0] < sc.switch_times[0] and sc.switch_times[-1] < sc.t[-1]
        assert len(sc.t) == len(sc.y) == len(sc.y_clean) == len(sc.u)
        assert np.allclose(np.diff(sc.t), sc.dt)
        assert sc.noise_std > 0 and sc.noise in bf.NOISE_KINDS
        support = design(model_description(model).order, sc.dt, sc.dwell, *DESIGN[model]).support
        assert support < sc.dwell and sc.t[-1] - sc.t[0] > 2 * support


def test_window_by_hand():
    s = np.array([1.0, 2.0, 3.0, 3.5, 3.55])  # the last gap, 0.05 s, is < 0.1 x the longest
    # starts at 0, ends 30 % of the way from 3.5 s to the next switch 3.55 s
    assert bf._window(s, 10.0, 10, 0.01, np.array([0.9, 0.0, 0.9, 0.0])) == (0, 351)
    # near both ends: 2 samples + a quarter of the least gap (0.5 s) before and after
    first, last = bf._window(s, 10.0, 10, 0.01, np.array([0.1, 1.0, 0.1, 0.0]))
    assert (first, last) == (87, 352)  # 1 - 0.125 s, 3.5 + 0.02 s
    assert bf._window(s, 10.0, 2, 0.01, np.array([0.9, 0.0, 0.9, 1.0]))[1] == 290  # 2 + 0.9
    with pytest.raises(bf._Redraw):
        bf._window(np.array([1.0]), 10.0, 10, 0.01, np.zeros(4))
    with pytest.raises(bf._Redraw):  # the second switch lies after the usable part
        bf._window(s, 1.5, 10, 0.01, np.zeros(4))


def test_excitation_by_hand():
    assert bf.Excitation()(3.0) == 0.0
    assert bf.Excitation("sine", 2.0, 0.25)(1.0) == pytest.approx(2.0)
    prbs = bf.Excitation("prbs", 0.5, 2.0, bits=(1, 0, 0))
    assert [prbs(t) for t in (0.1, 0.6, 1.2, 1.6)] == [0.5, -0.5, -0.5, 0.5]
    chirp = bf.Excitation("chirp", 1.0, 1.0, 3.0, sweep=2.0)
    # cycles at the end of the sweep: f0 T + (f1 - f0) T / 2 = 2 + 2 = 4, then 3 Hz
    assert chirp(2.0 + 1 / 12) == pytest.approx(math.sin(2 * math.pi * 4.25))


def test_metrics_by_hand():
    hits, false, errors = bf.match(np.array([1.0, 2.0, 3.0]), np.array([1.01, 2.5, 2.98, 5.0]), 0.1)
    assert (hits, false) == (2, 2)
    assert errors == pytest.approx([0.01, 0.02])
    assert bf.rms([3.0, 4.0, math.nan]) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(bf.rms([math.nan]))
    assert bf.normalised(1.2, 1.0, 0.1) == pytest.approx(2.0)
    assert math.isnan(bf.normalised(1.2, 1.0, 0.0))
    assert math.isnan(bf.normalised(1.2, 1.0, math.nan))


def test_two_records_give_every_column():
    results = bf.run(["thermostat"], 2, seed=2, workers=1)
    assert [r["index"] for r in results] == [0, 1]
    assert not any("failure" in r or "skipped" in r for r in results), results
    text = bf.tables(results, ["thermostat"])
    plant, params = text.split("\n\n")[:2]
    for table, columns in ((plant, bf.PLANT_COLUMNS), (params, bf.PARAM_COLUMNS)):
        header, _, *rows = table.splitlines()
        assert header == "| " + " | ".join(columns) + " |"
        assert rows and all(row.count("|") == len(columns) + 1 for row in rows)
    row = plant.splitlines()[2].split("|")[1:-1]
    assert row[0].strip() == "thermostat" and row[1].strip() == "2"
    assert all(cell.strip() for cell in row), row
    ok = [c for c in bf.PLANT_COLUMNS if "status ok" in c]  # "-" if no record is ok
    numbers = [
        cell for c, cell in zip(bf.PLANT_COLUMNS[4:19], row[4:19], strict=True) if c not in ok
    ]
    assert all(cell.strip() != "-" for cell in numbers), row


def test_page_head_names_the_run():
    head = bf.page_head("python benchmarks/bench_families.py --quick")
    assert head.startswith("# Identification on scenario families")
    for key in ("- command: `python benchmarks/bench_families.py --quick`", "- date:", "- commit:"):
        assert key in head
    assert "- machine:" in head and "cores" in head


def test_filter_support_is_the_design_s():
    assert bf.filter_support("thermostat", 0.01, 1.0) == design(2, 0.01, 1.0).support
    assert bf.filter_support("thermostat", 0.01, 1.0) < 1.0
    assert math.isnan(bf.filter_support("thermostat", 0.05, 0.2))
    with pytest.raises(FilterDesignError):
        design(2, 0.05, 0.2)


def test_a_pendulum_reversal_soon_after_the_start_is_found():
    # Family seed 1, record 29 (the tuning seed): a reversal 0.40 s after the record's
    # start (dwell bound 4.3 s). The round that added it, from the fitted trajectory's
    # extremum, started its nuisances afresh and ended above the last round's residual,
    # so the instant was dropped (9 of 10 found); the same instants by continuation fit.
    from impulsive_gym.estimators import identify

    sc = bf.draw("friction-pendulum", bf.family_rng("friction-pendulum", 1, 29))
    assert sc.switch_times[0] - sc.t[0] < 0.1 * sc.dwell
    res = identify(sc.model, sc.t, sc.y, sc.u, dwell=sc.dwell, **sc.identify_kwargs)
    support = bf.filter_support(sc.model, sc.dt, sc.dwell)
    hits, false, _ = bf.match(sc.switch_times, np.asarray(res.switch_times), 0.5 * support)
    assert (hits, false) == (len(sc.switch_times), 0)
    assert res.status == "ok"
    assert abs(res.params["a0"] / sc.truth["a0"] - 1) < 0.01


def test_no_instant_is_reported_past_the_record():
    # Family seed 3, record 62: the last fit, its instants free, moved the last reversal
    # 37 ms past the record's end, and it was reported (a false alarm outside the record).
    from impulsive_gym.estimators import identify

    sc = bf.draw("friction-pendulum", bf.family_rng("friction-pendulum", 3, 62))
    res = identify(sc.model, sc.t, sc.y, sc.u, dwell=sc.dwell, **sc.identify_kwargs)
    found = np.asarray(res.switch_times)
    assert np.all((found > sc.t[0]) & (found < sc.t[-1]))
    support = bf.filter_support(sc.model, sc.dt, sc.dwell)
    hits, false, _ = bf.match(sc.switch_times, found, 0.5 * support)
    assert (hits, false) == (len(sc.switch_times), 0)


@pytest.mark.parametrize(("model", "index"), [("rocking-block", 0), ("friction-pendulum", 1)])
def test_stage1_keeps_the_support_whose_estimate_knows_most(model, index):
    """identify's stage 1: the preset's or a gated rung's (longer filters), least stderr."""
    sc = bf.draw(model, bf.family_rng(model, 7, index))
    u = sc.u if sc.uses_input else np.zeros_like(sc.y)
    chosen = identify(model, sc.t, sc.y, u, dwell=sc.dwell, stage=1, **sc.identify_kwargs)
    t0 = sc.t - sc.t[0]
    preset = make_estimator(model, sc.dt, dwell=sc.dwell, **sc.identify_kwargs)
    candidates = [preset.run(t0, sc.y, u, diagnostics=False).final]
    for factor in SUPPORT_LADDER:
        est = make_estimator(model, sc.dt, dwell=factor * sc.dwell, switch_gate=SWITCH_GATE,
                             **sc.identify_kwargs)  # fmt: skip
        final = est.run(t0, sc.y, u, diagnostics=False).final
        if final.gated:
            candidates.append(final)
    best = min(candidates, key=_worst_rel)
    assert chosen.stage1.params == best.params
    assert best is not candidates[0]  # a longer support won on this record
    assert _worst_rel(best) < _worst_rel(candidates[0])


def cut_to(sc, n):
    """The scenario's first ``n`` samples."""
    return dataclasses.replace(sc, t=sc.t[:n], y=sc.y[:n], y_clean=sc.y_clean[:n], u=sc.u[:n])


def test_a_switch_near_the_end_has_the_evidence_of_the_samples_after_it():
    """bench_families.evidence: a slope jump k samples before the end, seen by k samples.

    Without any fit its residual would be the ramp ``Delta dt i``, ``i = 1..k``, whose
    energy grows as ``k^3`` (x8 a doubling); the fit without the switch follows part of
    it with the last segment's state, so it grows by between 4 and 8 a doubling, from
    below the detection threshold squared at one sample to far above it.
    """
    sc = bf.draw("thermostat", bf.family_rng("thermostat", 7, 0))
    seg = segment_model("thermostat")
    last = len(sc.switch_times) - 1
    j = int(np.searchsorted(sc.t, sc.switch_times[-1]))
    values = [bf.evidence(cut_to(sc, j + k), seg, [sc.truth["a"]], None, last)
              for k in (1, 2, 4, 8, 16)]  # fmt: skip
    ratios = np.array(values[1:]) / np.array(values[:-1])
    assert np.all((ratios > 4) & (ratios < 8)), ratios
    assert values[0] < DEFAULT_THRESHOLD**2 < values[-1]
    # the whole record's: only its last switch, a sample from the end, is weak
    assert bf.weak_switches(cut_to(sc, j + 1), seg, [sc.truth["a"]], None) == [last]


def test_deciding_the_ends_again_keeps_a_fit_that_was_better():
    """Reproduction (thermostat family seed 8, record 64): the first and last switches,
    within a dwell of the ends, taken out and put back gave a = 0.515 (true 0.4385) and a
    residual std 1.55x the noise, status ok; the fit before it had 0.9 % and 1.0x."""
    sc = bf.draw("thermostat", bf.family_rng("thermostat", 8, 64))
    res = identify("thermostat", sc.t, sc.y, dwell=sc.dwell)
    assert res.status == "ok"
    assert res.params["a"] == pytest.approx(sc.truth["a"], rel=0.03)
    assert res.noise_std < 1.1 * sc.noise_std
    assert len(res.switch_times) == len(sc.switch_times) == 3


@pytest.mark.parametrize("index", [76, 150])
def test_where_switches_crowd_the_record_before_them_is_identified(index):
    """Reproduction (rocking-block family seed 1, records 76 and 150): the rocking decays,
    false detections in its fast tail crowd (0.028 s and 0.039 s apart, under the filter's
    support) and identify gave stage 1's p2, 15 % and 5 % off, status not_identifiable."""
    sc = bf.draw("rocking-block", bf.family_rng("rocking-block", 1, index))
    res = identify(sc.model, sc.t, sc.y, sc.u, dwell=sc.dwell, **sc.identify_kwargs)
    assert res.status == "ok"
    assert res.params["p2"] == pytest.approx(sc.truth["p2"], rel=0.01)
    assert res.cut_at is not None and sc.t[len(sc.t) // 2] < res.cut_at < sc.t[-1]
    # the instants after the cut are still reported (the first detection's)
    assert np.max(res.switch_times) > res.cut_at
    before = res.switch_times[res.switch_times < res.cut_at]
    assert np.all(np.diff(before) > 0) and len(before) == len(res.fit.switch_times)
    # the whole record, identified without a cut, crowds
    whole = sys.modules["impulsive_gym.estimators.identify"]._identify_part(
        sc.model,
        sc.t,
        sc.y,
        sc.u,
        2,
        sc.dwell,
        False,
        DEFAULT_THRESHOLD,
        sc.identify_kwargs["alpha"],
        9.81,
        None,
    )
    assert whole[1] is not None and whole[0].status == "not_identifiable"


@pytest.mark.parametrize(("index", "end_gap"), [(10, 0.099), (69, 0.131)])
def test_a_reversal_just_before_the_record_ends_is_found(index, end_gap):
    """Reproduction (friction-pendulum family seed 1, records 10 and 69): the last reversal,
    0.099 s and 0.131 s before the record's end (0.09 and 0.09 half-windows of the events'
    fits), was the fitted trajectory's own event but left out as too near the end."""
    sc = bf.draw("friction-pendulum", bf.family_rng("friction-pendulum", 1, index))
    assert sc.t[-1] - sc.switch_times[-1] == pytest.approx(end_gap, abs=1e-3)
    res = identify(sc.model, sc.t, sc.y, sc.u, dwell=sc.dwell, **sc.identify_kwargs)
    assert res.status == "ok"
    assert len(res.switch_times) == len(sc.switch_times)
    assert res.switch_times[-1] == pytest.approx(sc.switch_times[-1], abs=2 * sc.dt)
