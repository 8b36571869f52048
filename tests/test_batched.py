"""The batched estimator: each stream equals its own single estimator, resets, errors."""

import math

import numpy as np
import pytest

from impulsive_gym.estimators import EstimatorInputError, make_estimator
from impulsive_gym.estimators.batched import BatchAnnihilationEstimator

RTOL = 1e-9
N = 4
# (preset, dt, preset kwargs, per-stream known constants or None, known at stream 2's reset)
CASES = {
    "thermostat": ("thermostat", 0.01, {}, None, None),
    "ball": ("bouncing-ball", 0.01, {}, None, None),
    "ball-g-m": ("bouncing-ball", 0.01, {"with_input": True}, None, None),
    "ball-known-m": (
        "bouncing-ball",
        0.01,
        {"with_input": True},
        [{"m": 1.0 + 0.25 * i} for i in range(N)],
        {"m": 3.5},
    ),
    "block": (
        "rocking-block",
        0.005,
        {},
        [{"alpha": 0.2 + 0.02 * i, "g": 9.81 - 0.05 * i} for i in range(N)],
        {"alpha": 0.31},
    ),
    "pendulum": ("friction-pendulum", 0.02, {}, None, None),
}


def signals(name, steps, dt, seed=0):
    """Per-stream records ``(steps, N)``: smooth, kinked (|sin|) and noisy, some NaN."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps)[:, None] * dt
    ph = rng.uniform(0, 6, N)
    y = 1 + 0.5 * np.sin(1.3 * t + ph) + 0.3 * np.abs(np.sin(0.7 * t + 2 * ph))
    if name == "rocking-block":
        y = 0.1 * np.sin(3 * t + ph) * np.abs(np.cos(0.8 * t + ph))
    y = y + 0.01 * rng.standard_normal((steps, N))
    u = 0.5 * np.sin(0.9 * t + ph) + 0.1 * rng.standard_normal((steps, N))
    u[:, 3] = 0.0  # a stream without excitation (the ball's m is then not identifiable)
    y[0, 1] = y[5, 1] = y[6, 1] = y[100, 3] = np.nan  # held (the first: at 0)
    u[7, 0] = np.inf
    return y, u


def singles_for(name, dt, kw, known):
    """The single estimators of the streams (the batch's reference)."""
    out = []
    for i in range(N):
        extra = dict(known[i]) if known else {}
        coefs = {k: extra.pop(k) for k in list(extra) if k == "m"}
        out.append(make_estimator(name, dt, known=coefs or None, **kw, **extra))
    return out


def run_both(name, dt, kw, known, reset_known, steps=None):
    """Run the batch and the single estimators; return both estimates per sample."""
    batch = BatchAnnihilationEstimator.from_preset(name, dt, N, known_per_env=known, **kw)
    singles = singles_for(name, dt, kw, known)
    n_switch = batch.n_switch
    # stream 0 resets in the rise of the others, stream 2 once all are past the rise
    resets = {37: 0, max(250, n_switch + 20): 2}
    steps = steps or max(resets) + n_switch + 30
    y, u = signals(name, steps, dt)
    uses_input = singles[0].model.uses_input
    got, want = [], []
    for k in range(steps):
        if k in resets:
            i = resets[k]
            mask = np.zeros(N, dtype=bool)
            mask[i] = True
            batch.reset(mask)
            singles[i].reset()
            if i == 2 and reset_known:
                batch.set_known(2, reset_known)
                new = {**(known[2] if known else {}), **reset_known}
                coefs = {k: new.pop(k) for k in list(new) if k == "m"}
                singles[2] = make_estimator(name, dt, known=coefs or None, **kw, **new)
        est = batch.update(y[k], u[k] if uses_input else None)
        got.append([est.stream(i) for i in range(N)])
        want.append(
            [
                s.update(s.n_samples * dt, y[k, i], u[k, i] if uses_input else None)
                for i, s in enumerate(singles)
            ]
        )
    return got, want, batch


def assert_same(got, want):
    names = list(want[0][0].params)
    for field in ("params", "rel_stderr"):
        for name in names:
            a = np.array([[getattr(e, field)[name] for e in row] for row in got])
            b = np.array([[getattr(e, field)[name] for e in row] for row in want])
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=0, err_msg=f"{field}[{name}]")
    for field in ("gamma", "zeta"):
        a = np.array([[getattr(e, field) for e in row] for row in got])
        b = np.array([[getattr(e, field) for e in row] for row in want])
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=1e-300, err_msg=field)
    for field in ("identifiable", "n_samples", "n_missing"):
        a = [[getattr(e, field) for e in row] for row in got]
        b = [[getattr(e, field) for e in row] for row in want]
        assert a == b, field


@pytest.mark.parametrize("case", list(CASES))
def test_streams_equal_single_estimators(case):
    name, dt, kw, known, reset_known = CASES[case]
    got, want, batch = run_both(name, dt, kw, known, reset_known)
    assert_same(got, want)
    finite = [math.isfinite(v) for row in want for e in row for v in e.params.values()]
    assert np.mean(finite) > 0.5  # the comparison covers estimates
    if reset_known:
        model_names = {
            ("m_inv" if k == "m" else k): (1 / v if k == "m" else v) for k, v in reset_known.items()
        }
        assert batch.known_of(2).items() >= model_names.items()


def test_random_resets_within_and_after_the_rise():
    """Streams reset at random (some twice within their rise) equal their singles."""
    rng = np.random.default_rng(3)
    dt, n, steps = 0.01, 7, 700
    batch = BatchAnnihilationEstimator.from_preset("thermostat", dt, n)
    singles = [make_estimator("thermostat", dt) for _ in range(n)]
    y = 1 + 0.4 * np.sin(np.arange(steps)[:, None] * 0.05 + np.arange(n)) ** 2
    y = y + 0.01 * rng.standard_normal((steps, n))
    got, want = [], []
    for k in range(steps):
        mask = rng.random(n) < (0.006 if k < 400 else 0.0)
        if k == 150:
            mask[:] = [True, False, True, False, False, False, True]
        if mask.any():
            batch.reset(mask)
            for i in np.flatnonzero(mask):
                singles[i].reset()
        est = batch.update(y[k])
        got.append([est.stream(i) for i in range(n)])
        want.append([s.update(s.n_samples * dt, y[k, i]) for i, s in enumerate(singles)])
    assert_same(got, want)


def test_nan_samples_are_held_and_counted():
    batch = BatchAnnihilationEstimator.from_preset("thermostat", 0.01, N)
    y = np.ones(N)
    est = batch.update(np.array([np.nan, 1.0, np.inf, 1.0]))
    assert est.n_missing.tolist() == [1, 0, 1, 0]
    assert est.n_samples.tolist() == [1, 1, 1, 1]
    batch.reset(np.array([True, False, False, False]))
    est = batch.update(y)
    assert est.n_missing.tolist() == [0, 0, 1, 0]
    assert est.n_samples.tolist() == [1, 2, 2, 2]


def test_bad_inputs_name_the_bad_value():
    batch = BatchAnnihilationEstimator.from_preset("bouncing-ball", 0.01, 3, with_input=True)
    with pytest.raises(
        EstimatorInputError, match=r"y must have shape \(3,\), actual shape: \(2,\)"
    ):
        batch.update(np.zeros(2), np.zeros(3))
    with pytest.raises(EstimatorInputError, match=r"u must have shape \(3,\).*\(3, 1\)"):
        batch.update(np.zeros(3), np.zeros((3, 1)))
    with pytest.raises(EstimatorInputError, match="needs the input u"):
        batch.update(np.zeros(3))
    with pytest.raises(ValueError, match=r"mask must be a bool array of shape \(3,\).*int64"):
        batch.reset(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match=r"stream index must be an integer in \[0, 3\).*5"):
        batch.set_known(5, {})
    with pytest.raises(ValueError, match=r"'alpha' is not a known constant.*\[\]"):
        batch.set_known(0, {"alpha": 0.2})
    known = BatchAnnihilationEstimator.from_preset(
        "bouncing-ball", 0.01, 2, known_per_env=[{"m": 1.0}, {"m": 2.0}], with_input=True
    )
    with pytest.raises(ValueError, match=r"known 'm' must be finite, actual value: nan"):
        known.set_known(0, {"m": math.nan})
    with pytest.raises(ValueError, match=r"known 'm' must be nonzero"):
        known.set_known(0, {"m": 0.0})
    assert known.known_of(1) == {"m_inv": 0.5}
    with pytest.raises(ValueError, match=r"known_per_env must have one mapping per stream \(3\)"):
        BatchAnnihilationEstimator.from_preset("thermostat", 0.01, 3, known_per_env=[{}])
    with pytest.raises(ValueError, match=r"known_per_env\[1\] holds the unknowns \[\] fixed"):
        BatchAnnihilationEstimator.from_preset(
            "bouncing-ball", 0.01, 2, known_per_env=[{"m": 1.0}, {}], with_input=True
        )
    with pytest.raises(ValueError, match=r"alpha must be in \(0, pi/2\).*2.0"):
        BatchAnnihilationEstimator.from_preset(
            "rocking-block", 0.005, 1, known_per_env=[{"alpha": 2.0}]
        )
    with pytest.raises(ValueError, match=r"num must be an integer >= 1, actual value: 0"):
        BatchAnnihilationEstimator.from_preset("thermostat", 0.01, 0)


def test_mismatched_estimators_are_refused():
    base = make_estimator("thermostat", 0.01, switch_gate=False)
    with pytest.raises(ValueError, match="at least one estimator"):
        BatchAnnihilationEstimator([])
    with pytest.raises(ValueError, match="estimator 1 is not an AnnihilationEstimator"):
        BatchAnnihilationEstimator([base, "thermostat"])
    with pytest.raises(
        ValueError, match=r"estimator 1 differs from estimator 0 in dt: 0.02 != 0.01"
    ):
        BatchAnnihilationEstimator([base, make_estimator("thermostat", 0.02, switch_gate=False)])
    with pytest.raises(ValueError, match=r"estimator 2 differs .* in config.filt"):
        BatchAnnihilationEstimator(
            [base, base, make_estimator("thermostat", 0.01, switch_gate=False, dwell=0.9)]
        )
    with pytest.raises(ValueError, match=r"in model\.name: 'bouncing-ball' != 'thermostat'"):
        BatchAnnihilationEstimator(
            [base, make_estimator("bouncing-ball", 0.01, switch_gate=False, dwell=1.0)]
        )
    ball = make_estimator("bouncing-ball", 0.01, switch_gate=False, with_input=True)
    ball_m = make_estimator(
        "bouncing-ball", 0.01, switch_gate=False, with_input=True, known={"m": 2.0}
    )
    with pytest.raises(ValueError, match=r"in known unknowns: \('m_inv',\) != \(\)"):
        BatchAnnihilationEstimator([ball, ball_m])
    # the same preset twice (distinct objects) and different known values are fine
    other = make_estimator(
        "bouncing-ball", 0.01, switch_gate=False, with_input=True, known={"m": 3.0}
    )
    batch = BatchAnnihilationEstimator([ball_m, other])
    assert [batch.known_of(i)["m_inv"] for i in range(2)] == [0.5, 1 / 3.0]
    blocks = [
        make_estimator("rocking-block", 0.005, switch_gate=False, alpha=a) for a in (0.2, 0.3)
    ]
    assert BatchAnnihilationEstimator(blocks).known_of(1) == {"alpha": 0.3, "g": 9.81}
    with pytest.raises(ValueError, match=r"in switch gate: 3.0 != None"):
        BatchAnnihilationEstimator([base, make_estimator("thermostat", 0.01)])


def test_gated_streams_equal_their_gated_singles():
    # the switch gate runs in the same kernel for every stream (noisy triangle waves)
    rng = np.random.default_rng(7)
    dt, steps = 0.02, 1500
    t = np.arange(steps)[:, None] * dt
    y = 2.5 + np.abs(((t / (1.5 + 0.2 * np.arange(N))) % 2.0) - 1.0)
    y = y + rng.normal(0, 0.02, (steps, N))
    batch = BatchAnnihilationEstimator([make_estimator("thermostat", dt)] * N)
    singles = [make_estimator("thermostat", dt) for _ in range(N)]
    got, want = [], []
    for k in range(steps):
        est = batch.update(y[k])
        got.append([est.stream(i) for i in range(N)])
        want.append([s.update(k * dt, y[k, i]) for i, s in enumerate(singles)])
    assert all(w.gated for w in want[-1])
    assert_same(got, want)


# ---------------------------------------------------------------------- active masks


def blank_like(est):
    """The estimate of a stream before any sample (update's for a skipped fresh stream)."""
    names = list(est.params)
    return type(est)(
        {k: math.nan for k in names},
        False,
        {k: math.inf for k in names},
        math.nan,
        math.nan,
        0,
        0,
    )


def run_masked(name, dt, kw, known, steps, seed=1):
    """The batch under random ``active`` masks and staggered resets; the references.

    Returns the batch's estimates per sample, the single estimators' (fed only the
    samples where their stream was active; a skipped stream's is its previous one), the
    masks, each stream's sample count before each step and the batch.
    """
    rng = np.random.default_rng(seed)
    batch = BatchAnnihilationEstimator.from_preset(name, dt, N, known_per_env=known, **kw)
    singles = singles_for(name, dt, kw, known)
    y, u = signals(name, steps, dt, seed)
    uses_input = singles[0].model.uses_input
    p_off = np.array([0.0, 0.15, 0.35, 0.6])  # stream 0: always fed
    late = int(0.85 * steps)
    resets = {37: [0, 3], 120: [1], int(0.4 * steps): [2], int(0.4 * steps) + 1: [2], late: [1, 3]}
    got, want, masks, counts = [], [], [], []
    prev = [None] * N
    for k in range(steps):
        reset = np.zeros(N, dtype=bool)
        reset[resets.get(k, [])] = True
        reset[[0, 3]] |= rng.random(2) < 0.004  # (streams 1, 2: the schedule only)
        active = rng.random(N) >= p_off
        if 150 <= k < 190:  # a long skip of stream 2 (and of all at 170)
            active[2] = False
        if k == 170:
            active[:] = False
        if k in (120, late):  # reset and not fed this step (a vector env's reset copies)
            active[reset] = False
        if reset.any():
            batch.reset(reset)
            for i in np.flatnonzero(reset):
                singles[i].reset()
                prev[i] = None
        counts.append([s.n_samples for s in singles])
        all_on = active.all()
        est = batch.update(y[k], u[k] if uses_input else None, None if all_on else active)
        row = []
        for i, s in enumerate(singles):
            if active[i]:
                prev[i] = s.update(s.n_samples * dt, y[k, i], u[k, i] if uses_input else None)
            row.append(prev[i])
        got.append([est.stream(i) for i in range(N)])
        blank = blank_like(got[-1][0])
        want.append([blank if e is None else e for e in row])
        masks.append(active)
    return got, want, np.array(masks), np.array(counts), batch


def same_bits(a, b):
    """Two estimates equal to the bit (NaN equal to NaN)."""
    scalars = ("identifiable", "gamma", "zeta", "n_samples", "n_missing")
    fa = [getattr(a, f) for f in scalars] + [*a.params.values(), *a.rel_stderr.values()]
    fb = [getattr(b, f) for f in scalars] + [*b.params.values(), *b.rel_stderr.values()]
    return list(a.params) == list(b.params) and np.array_equal(
        np.array(fa, dtype=float), np.array(fb, dtype=float), equal_nan=True
    )


MASKED = ["thermostat", "ball", "ball-g-m", "ball-known-m", "block", "pendulum"]


@pytest.mark.parametrize("case", MASKED)
def test_active_masks_skip_samples_exactly(case):
    """Each stream equals a single estimator fed only the samples where it was active."""
    name, dt, kw, known, _ = CASES[case]
    n_switch = BatchAnnihilationEstimator.from_preset(name, dt, 1, **kw).n_switch
    steps = max(600, 2 * n_switch + 100)
    got, want, masks, counts, _ = run_masked(name, dt, kw, known, steps)
    assert_same(got, want)
    # a skipped stream returns its previous estimate to the bit (blank after its reset)
    for k in range(1, steps):
        for i in np.flatnonzero(~masks[k]):
            previous = got[k - 1][i] if counts[k][i] else blank_like(got[k][i])
            assert same_bits(got[k][i], previous), (k, i)
    # the cases covered: skips in the rise, rises ended after skips, skips past the rise
    off = ~masks
    assert (off & (counts > 0) & (counts < n_switch)).any()
    assert (off & (counts >= n_switch)).any()
    for i in range(1, N):
        fed = counts[:, i]
        skipped_in_rise = off[:, i] & (fed > 0) & (fed < n_switch)
        if skipped_in_rise.any() and (fed >= n_switch).any():
            break
    else:
        pytest.fail("no stream ended its rise after skipping samples in it")
    finite = [math.isfinite(v) for row in want for e in row for v in e.params.values()]
    assert np.mean(finite) > 0.3


def test_active_all_true_is_the_plain_update():
    y, _ = signals("thermostat", 300, 0.01)
    a = BatchAnnihilationEstimator.from_preset("thermostat", 0.01, N)
    b = BatchAnnihilationEstimator.from_preset("thermostat", 0.01, N)
    for k in range(300):
        ea = a.update(y[k])
        eb = b.update(y[k], None, np.ones(N, dtype=bool))
        assert all(same_bits(ea.stream(i), eb.stream(i)) for i in range(N))


def test_skipped_streams_keep_their_estimate_and_fresh_ones_are_blank():
    batch = BatchAnnihilationEstimator.from_preset("thermostat", 0.01, N)
    y, _ = signals("thermostat", 250, 0.01)
    off = np.array([False, True, False, False])
    est = batch.update(y[0], None, ~np.ones(N, dtype=bool))  # nothing fed: all blank
    assert est.n_samples.tolist() == [0] * N
    assert np.isnan(est.params["a"]).all() and np.isinf(est.rel_stderr["a"]).all()
    assert not est.identifiable.any() and np.isnan(est.gamma).all() and np.isnan(est.zeta).all()
    for k in range(1, 240):
        est = batch.update(y[k])
    before = est.stream(1)
    for k in range(240, 245):
        est = batch.update(y[k], None, ~off)
        assert same_bits(est.stream(1), before)
        assert est.n_samples.tolist() == [k, 239, k, k]
    again = batch.update(y[0], None, np.zeros(N, dtype=bool))
    assert all(same_bits(again.stream(i), est.stream(i)) for i in range(N))  # nothing moves
    batch.reset(off)
    est2 = batch.update(y[245], None, ~off)
    assert same_bits(est2.stream(1), blank_like(before))
    assert same_bits(est.stream(1), before)  # the estimate returned before is not changed


@pytest.mark.parametrize(
    "active, what",
    [
        (np.array([1, 0, 1]), r"int64, \(3,\)"),
        (np.ones(4, dtype=bool), r"bool, \(4,\)"),
        (np.ones((3, 1), dtype=bool), r"bool, \(3, 1\)"),
        ([1.0, 0.0, 1.0], r"float64, \(3,\)"),
    ],
)
def test_bad_active_masks_name_the_value(active, what):
    batch = BatchAnnihilationEstimator.from_preset("thermostat", 0.01, 3)
    batch.update(np.ones(3))
    n = batch.stream_samples
    with pytest.raises(
        ValueError,
        match=r"active must be a bool array of shape \(3,\), actual dtype and "
        r"shape: " + what,
    ):
        batch.update(np.ones(3), None, active)
    assert batch.stream_samples.tolist() == n.tolist() == [1, 1, 1]
    with pytest.raises(EstimatorInputError, match=r"u must have shape \(3,\)"):
        batch.update(np.full(3, np.nan), np.zeros(2), np.array([True, False, True]))
    assert batch.estimates().n_missing.tolist() == [0, 0, 0]  # checked before any change
    est = batch.update(np.ones(3), None, [True, False, True])  # a list of bools is a mask
    assert est.n_samples.tolist() == [2, 1, 2]
