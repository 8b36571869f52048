"""``impulsive-gym estimate``: estimate a plant's parameters from a CSV of samples."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import click
import numpy as np

from impulsive_gym.estimators import (
    MODELS,
    EstimatorInputError,
    FilterDesignError,
    identify,
    make_estimator,
)
from impulsive_gym.estimators.presets import DEFAULT_DWELL
from impulsive_gym.estimators.refine import RefineError

from . import warmup

MODEL_CONSTANTS = {"rocking-block": ("alpha", "g")}  # known constants of a model, by name
NOT_IDENTIFIABLE = 3  # the exit status when nothing identifiable was found


def _fail(message: str) -> None:
    """Exit 2 with a one-line message (click's usage-error exit code)."""
    raise click.UsageError(message)


def read_samples(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read columns ``t``, ``y`` and optionally ``u`` of a CSV with a header.

    Other columns are ignored; empty or ``nan`` cells of ``y`` and ``u`` are NaN
    (the estimator holds the previous sample and counts them).
    """
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = [row for row in csv.reader(fh) if row]  # blank lines carry nothing
    except OSError as exc:
        _fail(f"cannot read {path}: {exc.strerror}")
    if not rows:
        _fail(f"{path} is empty: expected a header with columns t and y")
    header = [h.strip() for h in rows[0]]
    for col in ("t", "y"):
        if col not in header:
            _fail(f"{path} has no column {col!r} (header: {','.join(header)})")
    cols = {name: header.index(name) for name in ("t", "y", "u") if name in header}
    data = {name: np.empty(len(rows) - 1) for name in cols}
    for i, row in enumerate(rows[1:], start=2):
        for name, j in cols.items():
            cell = row[j].strip() if j < len(row) else ""
            if cell == "" and name != "t":
                data[name][i - 2] = math.nan
                continue
            try:
                data[name][i - 2] = float(cell)
            except ValueError:
                _fail(f"{path} line {i}: column {name!r} is not a number: {cell!r}")
    if not np.all(np.isfinite(data["t"])):
        i = int(np.argmin(np.isfinite(data["t"])))
        _fail(
            f"{path} line {i + 2}: t must be a finite number, actual value: {float(data['t'][i])!r}"
        )
    return data["t"], data["y"], data.get("u")


def _uniform_dt(t: np.ndarray) -> float:
    if len(t) < 2:
        _fail(f"need at least 2 samples, actual count: {len(t)}")
    steps = np.diff(t)
    dt = float(np.median(steps))
    # Tolerance: a millionth of a step, or the rounding of float64 at these magnitudes.
    tol = 1e-6 * abs(dt) + 8 * np.finfo(float).eps * float(np.max(np.abs(t)))
    worst = int(np.argmax(np.abs(steps - dt)))
    if dt <= 0 or abs(steps[worst] - dt) > tol:
        _fail(
            f"t must be uniformly sampled and increasing: step {worst + 1} (t = "
            f"{float(t[worst])!r} -> {float(t[worst + 1])!r}) is {float(steps[worst])!r} s, "
            f"the median step {dt!r} s"
        )
    return float((t[-1] - t[0]) / (len(t) - 1))  # the mean step: exact to the timestamps


def _finite_or_none(value: float) -> float | None:
    """JSON has no NaN or infinity: an undefined number is written as null."""
    return value if math.isfinite(value) else None


def _parse_known(pairs: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            _fail(f"--known expects NAME=VALUE with a number, actual value: {pair!r}")
    return out


@click.command()
@click.argument("model", type=click.Choice(MODELS))
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--dwell",
    type=float,
    default=None,
    help="Lower bound on the time between two switches [s] (default: the preset's).",
)
@click.option(
    "--known",
    "known",
    multiple=True,
    metavar="NAME=VALUE",
    help="Hold an unknown at a value (repeatable); for rocking-block also the "
    "constants alpha [rad] and g [m/s^2].",
)
@click.option(
    "--stage",
    type=click.IntRange(1, 2),
    default=2,
    show_default=True,
    help="1: the annihilation estimate only; 2: refined by detecting the switches and "
    "fitting the smooth segments.",
)
def estimate(
    model: str, file: Path, dwell: float | None, known: tuple[str, ...], stage: int
) -> None:
    """Estimate MODEL's parameters from FILE, a CSV with columns t, y and optionally u.

    Prints JSON: {"model", "stage", "status", "reason", "params", "params_stage1",
    "switch_times", "noise_std", "n_samples", "dt", "identifiable", "rel_stderr",
    "n_missing", "cut_at"}. "params" is the refined estimate (stage 2) or the
    annihilation estimate (--stage 1); "switch_times" [s, on FILE's time axis] are the
    detected instants and "noise_std" the noise level estimated from the data (the fit's
    residual std at stage 2). The switching instants need not be known. For
    bouncing-ball a non-zero input column u makes the mass m identifiable and is then
    used. "cut_at" [s, on FILE's time axis]: where the switches found crowd (closer than
    the filter's support), stage 2 estimates from the record before this instant (also
    said on stderr); null when it used the whole record.

    "status" is "ok", "refine_failed" (stage 2 failed, diverged or did not move:
    "params" are stage 1's) or "not_identifiable" (no stage gave a finite, physical
    estimate known to within 2 % relative standard error), with the "reason" in one
    line, also written to stderr. Exit status: 0 when an estimate was found ("ok" or
    "refine_failed"), 3 when nothing identifiable was found, 2 for bad input.
    """
    t, y, u = read_samples(file)
    dt = _uniform_dt(t)
    t_first = float(t[0])
    # The modulating functions refer to the start of the record; t is uniform (checked),
    # so the exact grid replaces it (absolute timestamps lose digits when re-based).
    t = np.arange(len(t)) * dt
    values = _parse_known(known)
    constants = {k: values.pop(k) for k in MODEL_CONSTANTS.get(model, ()) if k in values}
    if not np.any(np.isfinite(y)):
        _fail(f"{file} has no finite sample in column 'y'")
    with_input = (
        model == "bouncing-ball" and u is not None and bool(np.any(np.isfinite(u) & (u != 0)))
    )
    if dwell is None or dwell > 0:  # stage 2's kernels compile beside stage 1's
        model_kw = {"with_input": with_input, **constants}
        warmup.spawn(model, file, DEFAULT_DWELL[model] if dwell is None else dwell, model_kw)
    try:
        est = make_estimator(
            model, dt, dwell=dwell, known=values or None, with_input=with_input, **constants
        )
    except (ValueError, FilterDesignError) as exc:
        _fail(str(exc))
    if len(t) < est.min_samples:
        _fail(
            f"too short for one filter window: {len(t)} samples, the window needs "
            f"{est.min_samples} ({est.config.support:g} s at dt = {dt:g} s)"
        )
    if est.model.uses_input and u is None:
        _fail(f"model {model!r} needs an input column u")
    if u is not None:  # the plant held its input: so does the fit, over missing cells
        u = _hold(u)
    try:
        result = identify(
            model,
            t,
            y,
            u if est.model.uses_input else None,
            dwell=dwell,
            stage=stage,
            with_input=with_input,
            known=values or None,
            **constants,
        )
    except (EstimatorInputError, RefineError) as exc:
        _fail(str(exc))
    final = result.stage1
    rel = {k: v for k, v in result.rel_stderr.items() if k in final.params}
    params = {k: v for k, v in result.params.items() if k in final.params}
    click.echo(
        json.dumps(
            {
                "model": model,
                "stage": stage,
                "status": result.status,
                "reason": result.reason,
                "params": {k: _finite_or_none(v) for k, v in params.items()},
                "params_stage1": {k: _finite_or_none(v) for k, v in final.params.items()},
                "switch_times": [t_first + float(v) for v in result.switch_times],
                "noise_std": _finite_or_none(result.noise_std),
                "n_samples": len(t),
                "dt": dt,
                "identifiable": result.status != "not_identifiable",
                "rel_stderr": {k: _finite_or_none(v) for k, v in rel.items()},
                "n_missing": final.n_missing,
                "cut_at": None if result.cut_at is None else t_first + result.cut_at,
            },
            indent=2,
        )
    )
    if result.cut_at is not None:
        click.echo(
            f"note: the switches found crowd after t = {t_first + result.cut_at:.6g} s; "
            "the estimate is that of the record before it",
            err=True,
        )
    if result.status != "ok":
        click.echo(f"warning: {result.status}: {result.reason}", err=True)
    if result.status == "not_identifiable":
        raise SystemExit(NOT_IDENTIFIABLE)


def _hold(u: np.ndarray) -> np.ndarray:
    """Replace NaN cells by the previous finite value (the first finite one at the start)."""
    u = u.copy()
    ok = np.isfinite(u)
    if not ok.any():
        return np.zeros_like(u)
    idx = np.where(ok, np.arange(len(u)), 0)
    np.maximum.accumulate(idx, out=idx)
    u = u[idx]
    first = int(np.argmax(ok))
    u[:first] = u[first]
    return u
